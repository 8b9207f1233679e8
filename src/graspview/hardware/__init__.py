"""What the robot is, below everything that uses it: the gripper's collision geometry (used by
the planners, the execution checks, the safety envelope and the simulator), the Gen3 + 2F-85 as a
MuJoCo model and the table it stands on (used by the simulator and the real driver's kinematics).
"""
