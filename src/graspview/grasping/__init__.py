"""Grasp planning (GraspNet's GraspGroup convention), post-processing and checked execution.

Modules: :mod:`~graspview.grasping.base` (GraspSet, GraspPlanner, errors),
:mod:`~graspview.grasping.antipodal` (CPU planner), :mod:`~graspview.grasping.graspnet` (GPU
adapter), :mod:`~graspview.hardware.gripper` (gripper boxes vs clouds),
:mod:`~graspview.grasping.postprocess` (camera grasps -> ranked base TCP poses),
:mod:`~graspview.grasping.execute` (checked execution with fallbacks). The planner bench
(``graspview bench planner``) drives the simulator, so it is :mod:`graspview.bench.planner`, above
both. Only the light base names are imported here so that listing backends does not load numba or
scipy.
"""

from graspview.grasping.base import (
    GraspExecutionError,
    GraspInputError,
    GraspPlanner,
    GraspPlanningError,
    GraspSet,
)

__all__ = [
    "GraspExecutionError",
    "GraspInputError",
    "GraspPlanner",
    "GraspPlanningError",
    "GraspSet",
]
