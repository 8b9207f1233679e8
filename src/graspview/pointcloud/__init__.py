"""pointcloud"""
