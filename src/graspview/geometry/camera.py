"""Pinhole camera helpers in the OpenCV optical frame (x right, y down, z forward), metres.

Pixel convention: pixel centres sit at integer coordinates, ``u`` is the column and ``v`` the row,
so the pixel at ``image[row, col]`` has centre ``(u, v) = (col, row)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def check_intrinsics(K: ArrayLike, name: str = "K") -> FloatArray:
    """Return ``K`` as float64 3x3 after checking it is a finite pinhole matrix, fx, fy > 0."""
    A = np.asarray(K, dtype=np.float64)
    if A.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if A[0, 0] <= 0 or A[1, 1] <= 0:
        raise ValueError(f"{name} must have positive focal lengths, got fx={A[0, 0]}, fy={A[1, 1]}")
    if abs(A[2, 2] - 1.0) > 1e-9 or abs(A[2, 0]) > 1e-9 or abs(A[2, 1]) > 1e-9:
        raise ValueError(f"{name} must have last row [0, 0, 1], got {A[2].tolist()}")
    return A


def intrinsics_from_fov(width: int, height: int, fovy_deg: float) -> FloatArray:
    """Square-pixel intrinsics for an image of ``width`` x ``height`` and a vertical field of view.

    The principal point is the image centre ``((W-1)/2, (H-1)/2)`` under the integer-centre
    convention, which is what MuJoCo's renderer produces.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg}")
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def fov_deg(K: ArrayLike, width: int, height: int) -> tuple[float, float]:
    """Horizontal and vertical field of view (degrees) of ``K`` for a given image size."""
    A = check_intrinsics(K)
    fovx = 2.0 * math.degrees(math.atan(width / (2.0 * A[0, 0])))
    fovy = 2.0 * math.degrees(math.atan(height / (2.0 * A[1, 1])))
    return fovx, fovy


def project(points_cam: ArrayLike, K: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Project (N,3) camera-frame points; returns ``(uv (N,2), z (N,))``.

    Points with ``z <= 0`` get ``uv = NaN`` (they are behind the camera).
    """
    P = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    A = np.asarray(K, dtype=np.float64)
    z = P[:, 2]
    uv = np.full((P.shape[0], 2), np.nan)
    front = z > 0
    if np.any(front):
        Pf = P[front]
        uv[front, 0] = A[0, 0] * Pf[:, 0] / Pf[:, 2] + A[0, 1] * Pf[:, 1] / Pf[:, 2] + A[0, 2]
        uv[front, 1] = A[1, 1] * Pf[:, 1] / Pf[:, 2] + A[1, 2]
    return uv, z


def unproject(uv: ArrayLike, depth: ArrayLike, K: ArrayLike) -> FloatArray:
    """Back-project pixel coordinates (N,2) with depths (N,) (metres along z) to camera points."""
    U = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    A = np.asarray(K, dtype=np.float64)
    if U.shape[0] != z.shape[0]:
        raise ValueError(f"uv has {U.shape[0]} rows but depth has {z.shape[0]} values")
    y = (U[:, 1] - A[1, 2]) / A[1, 1] * z
    x = (U[:, 0] - A[0, 2] - A[0, 1] * y / np.where(z == 0, 1.0, z)) / A[0, 0] * z
    return np.stack([x, y, z], axis=1)


def scale_intrinsics(K: ArrayLike, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> FloatArray:
    """Intrinsics for an image resized from ``src_hw`` to ``dst_hw`` (integer-centre convention)."""
    A = check_intrinsics(K).copy()
    sy = dst_hw[0] / src_hw[0]
    sx = dst_hw[1] / src_hw[1]
    A[0, 0] *= sx
    A[0, 1] *= sx
    A[1, 1] *= sy
    # Pixel centres at integers: the continuous edge is at -0.5, so centres scale about it.
    A[0, 2] = (A[0, 2] + 0.5) * sx - 0.5
    A[1, 2] = (A[1, 2] + 0.5) * sy - 0.5
    return A


def look_at(position: ArrayLike, target: ArrayLike, up_ref: ArrayLike) -> FloatArray:
    """OpenCV camera pose ``T_base_cam`` at ``position`` whose +z looks at ``target``.

    Roll follows the paper's stabilisation: ``x = up_ref x f / |.|``, ``y = f x x``, so the camera's
    +y (image down) stays as close to ``up_ref`` as the viewing direction allows. Raises
    ``ValueError`` when position equals target or ``up_ref`` is parallel to the viewing direction.
    """
    p = np.asarray(position, dtype=np.float64).reshape(3)
    c = np.asarray(target, dtype=np.float64).reshape(3)
    u = np.asarray(up_ref, dtype=np.float64).reshape(3)
    d = c - p
    dist = np.linalg.norm(d)
    if not np.isfinite(dist) or dist < 1e-9:
        raise ValueError("look_at: camera position coincides with the target")
    f = d / dist
    x = np.cross(u, f)
    nx = np.linalg.norm(x)
    if nx < 1e-9 * max(1.0, float(np.linalg.norm(u))):
        raise ValueError("look_at: up_ref is parallel to the viewing direction; roll is undefined")
    x = x / nx
    y = np.cross(f, x)
    T = np.eye(4)
    T[:3, 0] = x
    T[:3, 1] = y
    T[:3, 2] = f
    T[:3, 3] = p
    return T
