"""Backends of the grasping stage, registered by name (see graspview.registry)."""

from __future__ import annotations

from graspview.registry import register

register(
    "planner",
    "antipodal",
    "graspview.grasping.antipodal:AntipodalPlanner",
    "CPU antipodal planner: friction-cone pairs and surface approaches, box collision check",
)
register(
    "planner",
    "graspnet",
    "graspview.grasping.graspnet:GraspNetPlanner",
    "graspnet-baseline on a GPU (user-installed repository and checkpoint)",
    extra="graspnet",
    requires=("torch", "graspnetAPI"),
)
