"""Alignment: metric scale recovery from robot kinematics (``scale``), pose metrics
(``pose_metrics``), and placing views: capped ICP (``refine``), scene fusion (``view_fusion``)."""

from graspview.alignment.pose_metrics import PoseErrors, pose_errors
from graspview.alignment.scale import (
    SCALE_SOURCES,
    ScaleError,
    ScaleFit,
    fit_scale,
    predict_base_cam,
    recover_scale,
    relative_translations,
    scale_for_reconstruction,
    table_plane_scale,
)

__all__ = [
    "SCALE_SOURCES",
    "PoseErrors",
    "ScaleError",
    "ScaleFit",
    "fit_scale",
    "pose_errors",
    "predict_base_cam",
    "recover_scale",
    "relative_translations",
    "scale_for_reconstruction",
    "table_plane_scale",
]
