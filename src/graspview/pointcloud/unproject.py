"""Depth images to camera-frame points (OpenCV optical frame, metres, integer pixel centres)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.camera import check_intrinsics

__all__ = ["depth_mask", "depth_to_points", "point_map"]

FloatArray = NDArray[np.float64]


def _check_depth(depth: ArrayLike) -> FloatArray:
    D = np.asarray(depth, dtype=np.float64)
    if D.ndim != 2:
        raise ValueError(f"depth must be a 2-D (H, W) image, got shape {D.shape}")
    return D


def depth_mask(depth: ArrayLike, mask: ArrayLike | None = None) -> NDArray[np.bool_]:
    """Pixels with a usable depth (finite and > 0), restricted to ``mask`` when given."""
    D = _check_depth(depth)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(D) & (D > 0.0)
    if mask is not None:
        M = np.asarray(mask, dtype=bool)
        if M.shape != D.shape:
            raise ValueError(f"mask shape {M.shape} does not match depth shape {D.shape}")
        valid &= M
    return valid


def point_map(depth: ArrayLike, K: ArrayLike) -> FloatArray:
    """Per-pixel camera-frame points (H, W, 3) from a z-depth image; NaN where depth is unusable.

    Pixel ``[row, col]`` has centre ``(u, v) = (col, row)``; ``depth`` is metres along the optical
    axis (z), not the ray length.
    """
    D = _check_depth(depth)
    A = check_intrinsics(K)
    H, W = D.shape
    z = np.where(depth_mask(D), D, np.nan)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    y = (v - A[1, 2]) / A[1, 1] * z
    x = (u - A[0, 2] - A[0, 1] * y / np.where(np.isnan(z), 1.0, z)) / A[0, 0] * z
    return np.stack([x, y, z], axis=-1)


def depth_to_points(depth: ArrayLike, K: ArrayLike, mask: ArrayLike | None = None) -> FloatArray:
    """Camera-frame points (N, 3) of the pixels where ``depth_mask(depth, mask)`` is True.

    Points come in row-major pixel order, so ``colors = rgb[depth_mask(depth, mask)]`` lines up.
    """
    valid = depth_mask(depth, mask)
    D = _check_depth(depth)
    A = check_intrinsics(K)
    rows, cols = np.nonzero(valid)
    z = D[rows, cols]
    y = (rows - A[1, 2]) / A[1, 1] * z
    x = (cols - A[0, 2] - A[0, 1] * y / z) / A[0, 0] * z
    return np.stack([x, y, z], axis=1)
