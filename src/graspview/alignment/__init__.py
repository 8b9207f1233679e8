"""Alignment: metric scale recovery from robot kinematics and pose-error metrics."""

from graspview.alignment.errors import PoseErrors, pose_errors
from graspview.alignment.scale import (
    DegenerateMotionError,
    ScaleFit,
    fit_scale,
    predict_base_cam,
    recover_scale,
    relative_translations,
)

__all__ = [
    "DegenerateMotionError",
    "PoseErrors",
    "ScaleFit",
    "fit_scale",
    "pose_errors",
    "predict_base_cam",
    "recover_scale",
    "relative_translations",
]
