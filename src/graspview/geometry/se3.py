"""Rigid transforms (SE(3)) as 4x4 float64 arrays.

Convention: ``T_a_b`` is the pose of frame ``b`` expressed in frame ``a``, so that
``p_a = T_a_b @ p_b`` and ``T_a_c = T_a_b @ T_b_c``. Functions never mutate their inputs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Tolerance on ``R^T R - I`` and ``det(R) - 1`` for a matrix to count as a rotation.
RIGID_TOL = 1e-6


def make_pose(R: ArrayLike | None = None, t: ArrayLike | None = None) -> FloatArray:
    """Build a 4x4 pose from a 3x3 rotation and a 3-vector translation (either may be omitted)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def is_rigid(T: ArrayLike, tol: float = RIGID_TOL) -> bool:
    """True when ``T`` is a finite 4x4 (or batch of 4x4) proper rigid transform."""
    A = np.asarray(T, dtype=np.float64)
    if A.shape[-2:] != (4, 4) or not np.all(np.isfinite(A)):
        return False
    R = A[..., :3, :3]
    eye = np.eye(3)
    ortho = np.abs(np.swapaxes(R, -1, -2) @ R - eye).max(axis=(-1, -2))
    det = np.linalg.det(R)
    bottom = np.abs(A[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    return bool(np.all(ortho < tol) and np.all(np.abs(det - 1.0) < tol) and np.all(bottom < tol))


def check_pose(T: ArrayLike, name: str = "pose", *, batch: bool = False) -> FloatArray:
    """Return ``T`` as float64 after checking it is a rigid 4x4 (or (N,4,4) when ``batch``).

    Raises ``ValueError`` naming ``name`` and the problem (shape, non-finite, non-rigid).
    """
    A = np.asarray(T, dtype=np.float64)
    if batch:
        if A.ndim != 3 or A.shape[1:] != (4, 4):
            raise ValueError(f"{name} must have shape (N, 4, 4), got {A.shape}")
    elif A.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if not is_rigid(A):
        raise ValueError(f"{name} is not a rigid transform (rotation not orthonormal or det != 1)")
    return A


def inv_pose(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid transform (or a batch), using ``R^T`` rather than a general inverse."""
    A = np.asarray(T, dtype=np.float64)
    R = A[..., :3, :3]
    t = A[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(A)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T_a_b: ArrayLike, points_b: ArrayLike) -> FloatArray:
    """Map (N,3) points from frame b to frame a: ``points_a = R points_b + t``."""
    A = np.asarray(T_a_b, dtype=np.float64)
    P = np.asarray(points_b, dtype=np.float64)
    if P.shape[-1] != 3:
        raise ValueError(f"points must have a last dimension of 3, got shape {P.shape}")
    # Column arithmetic: a multithreaded BLAS call for an (N,3)@(3,3) product was 4x slower here.
    R, t = A[:3, :3], A[:3, 3]
    return P[..., 0, None] * R[:, 0] + P[..., 1, None] * R[:, 1] + P[..., 2, None] * R[:, 2] + t


def rotation_angle(R_a: ArrayLike, R_b: ArrayLike | None = None) -> NDArray[np.float64] | float:
    """Geodesic angle (radians) of ``R_a`` or of the relative rotation ``R_a^T R_b``.

    Works on single 3x3 matrices and on batches; clipped so rounding never yields NaN.
    """
    Ra = np.asarray(R_a, dtype=np.float64)
    Rrel = Ra if R_b is None else np.swapaxes(Ra, -1, -2) @ np.asarray(R_b, dtype=np.float64)
    cos = (np.trace(Rrel, axis1=-2, axis2=-1) - 1.0) / 2.0
    angle = np.arccos(np.clip(cos, -1.0, 1.0))
    return float(angle) if np.ndim(angle) == 0 else angle


def rot_x(angle: float) -> FloatArray:
    """Rotation by ``angle`` radians about x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> FloatArray:
    """Rotation by ``angle`` radians about y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> FloatArray:
    """Rotation by ``angle`` radians about z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle_to_matrix(axis: ArrayLike, angle: float) -> FloatArray:
    """Rodrigues' formula for a unit rotation axis (normalised here) and an angle in radians."""
    k = np.asarray(axis, dtype=np.float64).reshape(3)
    n = np.linalg.norm(k)
    if n < 1e-12:
        raise ValueError("rotation axis has zero length")
    k = k / n
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * Kx + (1.0 - np.cos(angle)) * (Kx @ Kx)


def orthonormalize(R: ArrayLike) -> FloatArray:
    """Nearest proper rotation to ``R`` in the Frobenius norm (SVD projection)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


# OpenCV optical frame (x right, y down, z forward) vs OpenGL/MuJoCo camera frame
# (x right, y up, looking along -z): a rotation of pi about x maps one to the other.
T_CAM_GL_CAM: FloatArray = make_pose(rot_x(np.pi).round(12))
"""``T_camgl_cam``: pose of the OpenCV camera frame in the OpenGL camera frame (its own inverse)."""


def cam_from_gl(T_base_camgl: ArrayLike) -> FloatArray:
    """Convert a MuJoCo/OpenGL camera pose ``T_base_camgl`` to the OpenCV pose ``T_base_cam``."""
    return np.asarray(T_base_camgl, dtype=np.float64) @ T_CAM_GL_CAM


def gl_from_cam(T_base_cam: ArrayLike) -> FloatArray:
    """Convert an OpenCV camera pose ``T_base_cam`` to the MuJoCo/OpenGL pose ``T_base_camgl``."""
    return np.asarray(T_base_cam, dtype=np.float64) @ T_CAM_GL_CAM
