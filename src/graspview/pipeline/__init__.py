"""The GraspView episode: single view (SV), multi-view with an NBV budget (MV), the RGB-D baseline.

``GraspView(config).run(robot, query)`` follows the paper's METHOD section:

1. capture the initial wrist view, ground the query, segment the target;
2. reconstruct the view (up to scale), give it a metric scale, extract the object cloud and its
   centroid in the base frame;
3. NBV loop (``mv``): conical candidates around the centroid -> feasibility (IK, limits, collision,
   through the robot) -> render every feasible candidate from the coloured cloud -> score -> move to
   the best -> capture -> multi-view reconstruction with the best view first -> fused masks ->
   object cloud -> metric alignment from the robot's motion; stop early when no candidate is
   expected to show more than the current view;
4. re-score the traversed views with visibility-first weights (S') to pick the grasp view, plan
   grasps in that camera's frame, post-process to base-frame TCP poses and execute with fallbacks;
   when every grasp fails and NBV budget remains, re-enter the NBV loop once.

``rgbd`` is the paper's baseline: one view, depth from the robot's depth sensor model, the same
object extraction, planning and execution.

An episode never raises: every failure becomes an :class:`~graspview.episode.EpisodeResult` with a
status and a human reason. No motion is commanded that the robot has not checked first.
"""

from graspview.pipeline.checks import (
    EpisodeFailure,
    check_mask,
    check_observation,
    checked_view_target,
)
from graspview.pipeline.config import (
    MODES,
    PLANNER_INPUTS,
    BackendsConfig,
    GraspConfig,
    NBVConfig,
    PerceptionConfig,
    PipelineConfig,
    ScaleConfig,
    ViewFusionConfig,
    config_from_dict,
    config_to_dict,
    config_with,
    shareable,
)
from graspview.pipeline.system import GraspView, ProgressFn

__all__ = [
    "MODES",
    "PLANNER_INPUTS",
    "BackendsConfig",
    "EpisodeFailure",
    "GraspConfig",
    "GraspView",
    "NBVConfig",
    "PerceptionConfig",
    "PipelineConfig",
    "ProgressFn",
    "ScaleConfig",
    "ViewFusionConfig",
    "check_mask",
    "check_observation",
    "checked_view_target",
    "config_from_dict",
    "config_to_dict",
    "config_with",
    "shareable",
]
