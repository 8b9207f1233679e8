"""Backends of the active stage, registered by name (see graspview.registry)."""

from __future__ import annotations

from graspview.registry import register

register(
    "scorer",
    "heuristic",
    "graspview.active.scorers:make_heuristic_scorer",
    "unknown-voxel visibility, clutter occlusion and coverage from renderings of the current cloud "
    "(CPU default)",
    requires=("numba",),
)
register(
    "scorer",
    "oracle",
    "graspview.active.scorers:make_oracle_scorer",
    "true visible fraction of the target at each candidate (simulation upper bound)",
    label="oracle (sim)",
)
register(
    "scorer",
    "random",
    "graspview.active.scorers:make_random_scorer",
    "seeded uniform scores (lower bound)",
    label="random (lower bound)",
)
