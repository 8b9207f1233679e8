"""Pose metrics of the paper's alignment table: per-frame rotation and translation errors of
predicted camera poses against the kinematic ones."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.se3 import is_rigid, rotation_angle

__all__ = ["PoseErrors", "pose_errors"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseErrors:
    """Per-frame errors (N,) and their medians: rotation in degrees, translation in metres."""

    rot_deg: FloatArray
    trans_m: FloatArray
    median_rot_deg: float
    median_trans_m: float


def _as_batch(T: ArrayLike, name: str) -> FloatArray:
    A = np.asarray(T, dtype=np.float64)
    if A.shape == (4, 4):
        A = A[None]
    if A.ndim != 3 or A.shape[1:] != (4, 4) or A.shape[0] == 0:
        raise ValueError(f"{name} must have shape (N, 4, 4) or (4, 4), got {A.shape}")
    if not is_rigid(A):
        raise ValueError(f"{name} contains a non-finite or non-rigid transform")
    return A


def pose_errors(T_base_cam_observed: ArrayLike, T_base_cam_predicted: ArrayLike) -> PoseErrors:
    """Geodesic rotation error ``angle(R_obs^T R_pred)`` and camera-centre distance per frame.

    Both inputs are base-to-camera poses ``T_base_cam`` (N, 4, 4) (or a single 4x4), observed
    from kinematics and predicted from the aligned reconstruction.
    """
    obs = _as_batch(T_base_cam_observed, "T_base_cam_observed")
    pred = _as_batch(T_base_cam_predicted, "T_base_cam_predicted")
    if obs.shape != pred.shape:
        raise ValueError(f"pose counts differ: {obs.shape[0]} vs {pred.shape[0]}")
    rot = np.degrees(np.atleast_1d(rotation_angle(obs[:, :3, :3], pred[:, :3, :3])))
    trans = np.linalg.norm(obs[:, :3, 3] - pred[:, :3, 3], axis=1)
    return PoseErrors(
        rot_deg=rot,
        trans_m=trans,
        median_rot_deg=float(np.median(rot)),
        median_trans_m=float(np.median(trans)),
    )
