"""Least-squares metric scale between two sequences of camera poses: the robot's (metres) and a
geometry model's (its own units), with both relative motions in the reference (index 0) camera
frame. Plain pose maths, below both the perception backends that refine poses and the alignment
stage that scales reconstructions (:mod:`graspview.alignment.scale` explains the convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.errors import DegenerateMotionError
from graspview.geometry.se3 import inv_pose, is_rigid

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ScaleFit:
    """``scale`` (metres per model unit), the RMS residual ``|dt_robot - scale * dt_model|`` in
    metres over the motions, and the per-motion translations used (M, 3)."""

    scale: float
    residual_rms_m: float
    dt_robot_m: FloatArray
    dt_model: FloatArray


def _check_sequence(T: ArrayLike, name: str) -> FloatArray:
    A = np.asarray(T, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (M+1, 4, 4), got {A.shape}")
    if A.shape[0] < 2:
        raise ValueError(f"{name} needs the reference pose and at least one more (M >= 1)")
    if not np.all(np.isfinite(A)):
        raise DegenerateMotionError(f"{name} contains NaN or infinite values")
    if not is_rigid(A):
        raise DegenerateMotionError(f"{name} contains a non-rigid transform")
    return A


def relative_translations(
    T_base_cam: ArrayLike, T_cam_model: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Translations (M, 3) of camera k in the reference camera frame: robot (metres), model."""
    Tb = _check_sequence(T_base_cam, "T_base_cam")
    Tm = _check_sequence(T_cam_model, "T_cam_model")
    if Tb.shape != Tm.shape:
        raise ValueError(f"pose sequences differ in length: {Tb.shape[0]} vs {Tm.shape[0]}")
    robot = inv_pose(Tb[0]) @ Tb[1:]  # T_cam0_camk
    model = Tm[0] @ inv_pose(Tm[1:])  # T_cam0_model @ T_model_camk
    return robot[:, :3, 3], model[:, :3, 3]


def fit_scale(
    T_base_cam: ArrayLike,
    T_cam_model: ArrayLike,
    *,
    min_model_motion: float = 1e-9,
    min_robot_motion_m: float = 1e-6,
) -> ScaleFit:
    """Closed-form least-squares scale with diagnostics; see ``recover_scale``."""
    dt_robot, dt_model = relative_translations(T_base_cam, T_cam_model)
    den = float(np.sum(dt_model**2))
    if den <= min_model_motion**2:
        raise DegenerateMotionError(
            "the model's cameras do not move (sum |dt_model|^2 ~ 0); the scale is undefined"
        )
    if float(np.sum(dt_robot**2)) <= min_robot_motion_m**2:
        raise DegenerateMotionError("the robot camera did not move; the scale is undefined")
    scale = float(np.sum(dt_model * dt_robot)) / den
    if not scale > 0:
        raise DegenerateMotionError(
            f"least-squares scale {scale:.3g} is not positive: model and robot motions disagree"
        )
    residual = dt_robot - scale * dt_model
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    return ScaleFit(scale=scale, residual_rms_m=rms, dt_robot_m=dt_robot, dt_model=dt_model)


def recover_scale(T_base_cam: ArrayLike, T_cam_model: ArrayLike) -> float:
    """Metric scale lambda (metres per model unit) from (M+1, 4, 4) pose sequences.

    ``T_base_cam[k]``: camera k from robot kinematics; ``T_cam_model[k]``: the geometry model's
    camera-from-world pose of the same image. Index 0 is the reference (first-input, best-view)
    camera. Raises ``DegenerateMotionError`` (a ``ValueError``) when the model motion is ~0, the
    robot did not move, the fitted scale is not positive, or a pose is NaN / non-rigid.
    """
    return fit_scale(T_base_cam, T_cam_model).scale


def predict_base_cam(T_base_cam0: ArrayLike, T_cam_model: ArrayLike, scale: float) -> FloatArray:
    """Base-frame camera poses (M+1, 4, 4) predicted from the model and a scale.

    ``T_base_camk = T_base_cam0 @ T_cam0_camk`` with the model's relative motion, translation
    multiplied by ``scale``; entry 0 is ``T_base_cam0`` itself.
    """
    from graspview.geometry.se3 import check_pose

    T0 = check_pose(T_base_cam0, "T_base_cam0")
    Tm = _check_sequence(T_cam_model, "T_cam_model")
    rel = Tm[0] @ inv_pose(Tm)
    rel[:, :3, 3] *= float(scale)
    return T0 @ rel
