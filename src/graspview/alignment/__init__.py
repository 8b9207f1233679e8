"""Alignment: metric scale of a reconstruction from robot kinematics or the table (``scale``; the
least-squares fit between pose sequences is :mod:`graspview.geometry.motion_scale`), pose metrics
(``pose_metrics``), and placing views: capped ICP (``refine``), scene fusion (``view_fusion``)."""

from graspview.alignment.pose_metrics import PoseErrors, pose_errors
from graspview.alignment.scale import (
    SCALE_SOURCES,
    ScaleError,
    scale_for_reconstruction,
    table_plane_scale,
)

__all__ = [
    "SCALE_SOURCES",
    "PoseErrors",
    "ScaleError",
    "pose_errors",
    "scale_for_reconstruction",
    "table_plane_scale",
]
