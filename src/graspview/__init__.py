"""GraspView: RGB-only, active-perception robotic grasping in clutter.

Heavy dependencies (mujoco, torch, transformers) are imported only inside the modules and
backend factories that need them, so ``import graspview`` and ``graspview --help`` stay fast.
"""

__version__ = "0.1.0"
