"""What the robot is, below everything that uses it: the gripper's collision geometry (used by
the planners, the execution checks, the safety envelope and the simulator).
"""
