"""Masks on the model grid: nearest-neighbour resizing and two-view fusion.

The paper resizes both views' segmentation masks to the geometry model's grid, fuses them by
logical OR and lets the best view (BV) decide near mask boundaries, where a mask that was drawn in
another image and resampled is least trustworthy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from graspview.geometry.camera import check_intrinsics

__all__ = ["boundary_band", "fuse_masks", "fuse_view_masks", "resize_mask_nearest"]

BoolArray = NDArray[np.bool_]


def _as_mask(mask: ArrayLike, name: str) -> BoolArray:
    M = np.asarray(mask)
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (H, W) mask, got shape {M.shape}")
    return M.astype(bool, copy=False)


def resize_mask_nearest(mask: ArrayLike, hw: tuple[int, int]) -> BoolArray:
    """Resize a boolean mask to ``hw = (height, width)`` by nearest neighbour.

    Integer pixel centres (as in ``geometry.scale_intrinsics``): destination pixel ``j`` samples the
    source pixel whose area contains its centre, ``floor((j + 0.5) * src / dst)``. This keeps the
    mask aligned with intrinsics rescaled by ``scale_intrinsics`` (no half-pixel drift).
    """
    M = _as_mask(mask, "mask")
    H, W = int(hw[0]), int(hw[1])
    if H <= 0 or W <= 0:
        raise ValueError(f"target size must be positive, got hw={hw!r}")
    rows = np.minimum(((np.arange(H) + 0.5) * M.shape[0] / H).astype(np.int64), M.shape[0] - 1)
    cols = np.minimum(((np.arange(W) + 0.5) * M.shape[1] / W).astype(np.int64), M.shape[1] - 1)
    return M[np.ix_(rows, cols)]


def boundary_band(mask: ArrayLike, width: int) -> BoolArray:
    """Pixels within ``width`` pixels (Chebyshev distance) of a pixel with the other label.

    ``width=0`` gives an empty band. The image border is not a boundary.
    """
    M = _as_mask(mask, "mask")
    if int(width) != width or width < 0:
        raise ValueError(f"width must be a non-negative integer, got {width!r}")
    if width == 0:
        return np.zeros_like(M)
    size = 2 * int(width) + 1
    m8 = M.astype(np.uint8)
    dilated = ndimage.maximum_filter(m8, size=size, mode="nearest").astype(bool)
    eroded = ndimage.minimum_filter(m8, size=size, mode="nearest").astype(bool)
    return dilated & ~eroded


def fuse_masks(mask_bv: ArrayLike, mask_other: ArrayLike, *, boundary_px: int = 2) -> BoolArray:
    """Fuse two masks on the same grid: OR, except near the BV mask's boundary where BV decides."""
    bv = _as_mask(mask_bv, "mask_bv")
    other = _as_mask(mask_other, "mask_other")
    if bv.shape != other.shape:
        raise ValueError(f"mask shapes differ: {bv.shape} vs {other.shape}; resize them first")
    band = boundary_band(bv, boundary_px)
    return np.where(band, bv, bv | other)


def fuse_view_masks(
    mask_bv: ArrayLike,
    mask_other: ArrayLike,
    points_other_bv: ArrayLike,
    K_bv: ArrayLike,
    *,
    boundary_px: int = 2,
) -> tuple[BoolArray, BoolArray]:
    """Which pixels of each view's point map belong to the fused object cloud.

    ``mask_bv`` (H, W) and ``mask_other`` (H', W') are the two views' masks on the model grid;
    ``points_other_bv`` (H', W', 3) is the other view's point map expressed in the BV camera frame
    and ``K_bv`` the BV intrinsics on the model grid. The fused cloud is the union (OR) of both
    views' masked points, except that an other-view point whose projection lands within
    ``boundary_px`` of the BV mask's boundary takes BV's label there (BV wins near boundaries).
    Returns ``(keep_bv, keep_other)``.
    """
    bv = _as_mask(mask_bv, "mask_bv")
    other = _as_mask(mask_other, "mask_other")
    P = np.asarray(points_other_bv, dtype=np.float64)
    if P.shape != (*other.shape, 3):
        raise ValueError(f"points_other_bv must have shape {(*other.shape, 3)}, got {P.shape}")
    A = check_intrinsics(K_bv, "K_bv")
    band = boundary_band(bv, boundary_px)
    H, W = bv.shape
    z = P[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        front = np.isfinite(z) & (z > 0)
        zs = np.where(front, z, 1.0)
        u = (A[0, 0] * P[..., 0] + A[0, 1] * P[..., 1]) / zs + A[0, 2]
        v = A[1, 1] * P[..., 1] / zs + A[1, 2]
        col = np.floor(u + 0.5)
        row = np.floor(v + 0.5)
        inside = front & (col >= 0) & (col <= W - 1) & (row >= 0) & (row <= H - 1)
    keep_other = other.copy()
    rr = row[inside].astype(np.int64)
    cc = col[inside].astype(np.int64)
    in_band = band[rr, cc]
    idx = np.flatnonzero(inside.ravel())[in_band]
    keep_other.ravel()[idx] = bv[rr[in_band], cc[in_band]]
    return bv.copy(), keep_other
