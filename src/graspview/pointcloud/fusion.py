"""Fusing posed depth views into one surface: a truncated signed distance field (TSDF) near the
target, every view's points projected onto its zero level, and a target label voted per voxel.

WHY: stacking the points of several views keeps every view's depth error as its own surface. Two
views of one face, 5 mm apart (1 % depth error at 0.5 m), become a 5 mm thick shell, and a pose
error of one degree tilts a copy of the object a centimetre away: ghost surfaces that the grasp
planner has to treat as obstacles. A TSDF averages the views' signed distances along their rays, so
a surface seen twice becomes one surface at the weighted mean. Space that one view sees through
wipes out another view's stray points (flying pixels at depth edges).

The output keeps the views' own sampling density. Each input point moves along the field's gradient
onto the zero level (a few Newton steps). A point that cannot reach the zero level within
``max_snap_m`` lies in space the fused views call free, and is dropped. Rendering (the NBV scorer)
and the planner's contact model need a dense cloud, and a marching-cubes mesh at the TSDF's 4 mm
voxels would leave holes between its vertices when seen from nearby.

The TSDF covers a box around the region of interest (the target), where grasping needs accuracy.
Points outside that box are passed through untouched, which keeps the volume small (about 2 M
voxels; 4 views integrate in tens of milliseconds). The kernels are hand-written numba loops:
Open3D's ``ScalableTSDFVolume`` would do the integration but costs a 1.1 GB install (DESIGN.md), has
no per-pixel weights or label channel, and gives meshes or voxel points, not projected input points.

Conventions: camera frames are OpenCV optical frames; depths are metric z along the optical axis;
``T_base_cam`` is each view's pose in the base frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.camera import check_intrinsics
from graspview.geometry.se3 import check_pose, inv_pose
from graspview.pointcloud.filters import voxel_downsample

__all__ = ["DepthView", "FusedCloud", "FusionConfig", "FusionError", "fuse_depth_views"]

FloatArray = NDArray[np.float64]


class FusionError(ValueError):
    """Views that cannot be fused: mismatched shapes, NaN poses, no valid depth, a huge volume."""


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of :func:`fuse_depth_views` (metres).

    ``truncation_m`` should exceed the views' residual misalignment plus their depth noise, and stay
    below the thickness of the gaps that matter (a finger's width). ``anchor_label_weight`` gives
    view 0, the best view, the larger say in the target label, as the paper does with "BV wins".
    """

    voxel_m: float = 0.004
    truncation_m: float = 0.012
    # Around the target: the planner's scene crop (0.25 m) and the gripper; beyond it the views'
    # points pass through unfused.
    roi_half_extent_m: tuple[float, float, float] = (0.22, 0.22, 0.2)
    max_voxels: int = 8_000_000
    max_snap_m: float = 0.008
    snap_tolerance_m: float = 0.0015
    newton_steps: int = 3
    anchor_label_weight: float = 2.0
    # Merge points closer than this (several views' samples of one spot); None keeps them all
    # (they lie on the same fused surface, and merging costs ~0.2 s for 4 views).
    output_voxel_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("voxel_m", "truncation_m", "max_snap_m", "snap_tolerance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise FusionError(f"FusionConfig.{name} must be positive, got {value}")
        if self.truncation_m < 2 * self.voxel_m:
            raise FusionError("FusionConfig.truncation_m must be at least two voxels")
        if min(self.roi_half_extent_m) <= 0:
            raise FusionError("FusionConfig.roi_half_extent_m must be positive")
        if self.newton_steps < 1 or self.anchor_label_weight <= 0 or self.max_voxels < 1:
            raise FusionError("newton_steps, anchor_label_weight and max_voxels must be positive")
        if self.output_voxel_m is not None and not self.output_voxel_m > 0:
            raise FusionError("FusionConfig.output_voxel_m must be positive or None")


@dataclass(frozen=True, eq=False)
class DepthView:
    """One metric depth view placed in the base frame.

    depth_m: (H, W) z-depth in metres, 0 where the view has no usable depth. weight: (H, W) >= 0,
    how much each pixel counts (e.g. relative model confidence). target: (H, W) bool target mask on
    the same grid, or ``None`` when the view has no mask (it adds geometry but no label votes).
    rgb: (H, W, 3) uint8 colours. K: (3, 3) intrinsics of the grid. T_base_cam: the view's pose.
    """

    depth_m: NDArray[np.floating]
    weight: NDArray[np.floating]
    target: NDArray[np.bool_] | None
    rgb: NDArray[np.uint8]
    K: FloatArray
    T_base_cam: FloatArray

    def __post_init__(self) -> None:
        depth = np.asarray(self.depth_m)
        if depth.ndim != 2:
            raise FusionError(f"depth_m must be (H, W), got shape {depth.shape}")
        hw = depth.shape
        if np.asarray(self.weight).shape != hw:
            raise FusionError(f"weight has shape {np.asarray(self.weight).shape}, depth {hw}")
        if self.target is not None and np.asarray(self.target).shape != hw:
            raise FusionError(f"target has shape {np.asarray(self.target).shape}, depth {hw}")
        if np.asarray(self.rgb).shape != (*hw, 3):
            raise FusionError(f"rgb has shape {np.asarray(self.rgb).shape}, expected {(*hw, 3)}")
        try:
            check_intrinsics(self.K, "K")
            check_pose(self.T_base_cam, "T_base_cam")
        except ValueError as exc:
            raise FusionError(str(exc)) from exc
        if not np.all(np.isfinite(depth[depth != 0])) or np.any(depth < 0):
            raise FusionError("depth_m must be finite and >= 0 (0 marks pixels without depth)")
        w = np.asarray(self.weight)
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise FusionError("weight must be finite and >= 0")

    @cached_property
    def valid(self) -> NDArray[np.bool_]:
        """Pixels that contribute: depth > 0 and weight > 0."""
        return (np.asarray(self.depth_m) > 0) & (np.asarray(self.weight) > 0)

    @cached_property
    def _points_base(self) -> FloatArray:
        return _unproject_to_base(
            np.ascontiguousarray(self.depth_m, dtype=np.float32),
            np.ascontiguousarray(self.weight, dtype=np.float32),
            np.asarray(self.K, dtype=np.float64),
            np.asarray(self.T_base_cam, dtype=np.float64),
        )

    def points_base(self) -> FloatArray:
        """(N, 3) base-frame points of the valid pixels, row-major (computed once; a copy)."""
        return self._points_base.copy()


@dataclass(frozen=True, eq=False)
class FusedCloud:
    """The fused scene: points (N, 3) base frame, colours (N, 3) uint8, target (N,) bool.

    ``roi_lower``/``roi_upper``: the TSDF box (base frame); ``input_points``: valid points of all
    views; ``dropped_points``: those the fused field calls free space; ``view_points``: how many of
    the output's points came from each view (before merging duplicates).
    """

    points_base: FloatArray
    colors: NDArray[np.uint8]
    target: NDArray[np.bool_]
    roi_lower: FloatArray
    roi_upper: FloatArray
    input_points: int
    dropped_points: int
    view_points: tuple[int, ...] = field(default=())


# ------------------------------------------------------------------------------------------ numba


@njit(cache=True)
def _unproject_to_base(
    depth: NDArray[np.float32],
    weight: NDArray[np.float32],
    K: NDArray[np.float64],
    T_base_cam: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Base-frame points (N, 3) of the pixels with depth > 0 and weight > 0, row-major (what
    ``transform_points(T, point_map(depth, K)[valid])`` gives, without the full-image arrays)."""
    H, W = depth.shape
    n = 0
    for r in range(H):
        for c in range(W):
            if depth[r, c] > 0.0 and weight[r, c] > 0.0:
                n += 1
    out = np.empty((n, 3))
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    i = 0
    for r in range(H):
        for c in range(W):
            z = float(depth[r, c])
            if z <= 0.0 or weight[r, c] <= 0.0:
                continue
            y = (r - cy) / fy * z
            x = (c - cx - skew * y / z) / fx * z
            for k in range(3):
                out[i, k] = (
                    T_base_cam[k, 0] * x + T_base_cam[k, 1] * y + T_base_cam[k, 2] * z
                    + T_base_cam[k, 3]
                )  # fmt: skip
            i += 1
    return out


@njit(cache=True, parallel=True)
def _integrate(
    tsdf_sum: NDArray[np.float32],
    weight_sum: NDArray[np.float32],
    label_sum: NDArray[np.float32],
    label_weight: NDArray[np.float32],
    origin: NDArray[np.float64],
    voxel: float,
    depth: NDArray[np.float32],
    weight: NDArray[np.float32],
    label: NDArray[np.int8],
    K: NDArray[np.float64],
    T_cam_base: NDArray[np.float64],
    truncation: float,
    view_label_weight: float,
) -> None:
    """Add one view's projective truncated signed distances to the running sums (in place)."""
    nx, ny, nz = tsdf_sum.shape
    H, W = depth.shape
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    for i in prange(nx):  # each i writes its own slab
        px = origin[0] + (i + 0.5) * voxel
        for j in range(ny):
            py = origin[1] + (j + 0.5) * voxel
            bx = T_cam_base[0, 0] * px + T_cam_base[0, 1] * py + T_cam_base[0, 3]
            by = T_cam_base[1, 0] * px + T_cam_base[1, 1] * py + T_cam_base[1, 3]
            bz = T_cam_base[2, 0] * px + T_cam_base[2, 1] * py + T_cam_base[2, 3]
            for k in range(nz):
                pz = origin[2] + (k + 0.5) * voxel
                x = bx + T_cam_base[0, 2] * pz
                y = by + T_cam_base[1, 2] * pz
                z = bz + T_cam_base[2, 2] * pz
                if z <= 1e-3:
                    continue
                u = (fx * x + skew * y) / z + cx
                v = fy * y / z + cy
                col = int(np.floor(u + 0.5))
                row = int(np.floor(v + 0.5))
                if col < 0 or row < 0 or col >= W or row >= H:
                    continue
                d = depth[row, col]
                w = weight[row, col]
                if d <= 0.0 or w <= 0.0:
                    continue
                sdf = d - z
                if sdf < -truncation:
                    continue  # behind the observed surface: this view knows nothing here
                value = sdf / truncation
                if value > 1.0:
                    value = 1.0
                tsdf_sum[i, j, k] += w * value
                weight_sum[i, j, k] += w
                lab = label[row, col]
                if lab >= 0 and sdf < truncation:
                    lw = w * view_label_weight
                    label_weight[i, j, k] += lw
                    if lab == 1:
                        label_sum[i, j, k] += lw


@njit(cache=True)
def _trilinear(
    tsdf: NDArray[np.float32],
    weight: NDArray[np.float32],
    g0: float,
    g1: float,
    g2: float,
) -> tuple[bool, float, float, float, float]:
    """Field value and gradient (per voxel) at continuous voxel coordinates; False when any of
    the 8 corners is unobserved."""
    nx, ny, nz = tsdf.shape
    i0 = int(np.floor(g0))
    j0 = int(np.floor(g1))
    k0 = int(np.floor(g2))
    if i0 < 0 or j0 < 0 or k0 < 0 or i0 + 1 >= nx or j0 + 1 >= ny or k0 + 1 >= nz:
        return False, 0.0, 0.0, 0.0, 0.0
    a = g0 - i0
    b = g1 - j0
    c = g2 - k0
    val = 0.0
    dx = 0.0
    dy = 0.0
    dz = 0.0
    for di in range(2):
        wa = a if di == 1 else 1.0 - a
        sa = 1.0 if di == 1 else -1.0
        for dj in range(2):
            wb = b if dj == 1 else 1.0 - b
            sb = 1.0 if dj == 1 else -1.0
            for dk in range(2):
                wc = c if dk == 1 else 1.0 - c
                sc = 1.0 if dk == 1 else -1.0
                if weight[i0 + di, j0 + dj, k0 + dk] <= 0.0:
                    return False, 0.0, 0.0, 0.0, 0.0
                f = tsdf[i0 + di, j0 + dj, k0 + dk]
                val += wa * wb * wc * f
                dx += sa * wb * wc * f
                dy += wa * sb * wc * f
                dz += wa * wb * sc * f
    return True, val, dx, dy, dz


@njit(cache=True)
def _snap_and_label(
    points: NDArray[np.float64],
    tsdf: NDArray[np.float32],
    weight: NDArray[np.float32],
    label_sum: NDArray[np.float32],
    label_weight: NDArray[np.float32],
    origin: NDArray[np.float64],
    upper: NDArray[np.float64],
    voxel: float,
    truncation: float,
    steps: int,
    max_snap: float,
    tolerance: float,
) -> tuple[NDArray[np.float64], NDArray[np.int8], NDArray[np.int8]]:
    """Move each point onto the zero level and read its voxel's label vote.

    status: 1 snapped, 0 left as it is (outside the box or the observed field), -1 no zero level
    within ``max_snap`` (dropped). vote: 1 target, 0 not, -1 no view with a mask observed it.
    """
    n = points.shape[0]
    nx, ny, nz = tsdf.shape
    out = points.copy()
    status = np.zeros(n, dtype=np.int8)
    vote = np.full(n, -1, dtype=np.int8)
    scale = truncation / voxel  # d(sdf in metres) / d(voxel coordinate), per unit of tsdf
    for p in range(n):
        x0 = points[p, 0]
        y0 = points[p, 1]
        z0 = points[p, 2]
        if (x0 < origin[0] or y0 < origin[1] or z0 < origin[2] or x0 > upper[0]
                or y0 > upper[1] or z0 > upper[2]):  # fmt: skip
            continue
        x, y, z = x0, y0, z0
        observed = True
        converged = False
        for _ in range(steps + 1):
            inside, val, dx, dy, dz = _trilinear(
                tsdf, weight, (x - origin[0]) / voxel - 0.5, (y - origin[1]) / voxel - 0.5,
                (z - origin[2]) / voxel - 0.5,
            )  # fmt: skip
            if not inside:
                observed = False
                break
            sdf = val * truncation
            if abs(sdf) <= tolerance:
                converged = True
                break
            gx = dx * scale
            gy = dy * scale
            gz = dz * scale
            g2n = gx * gx + gy * gy + gz * gz
            if g2n < 1e-6:
                break
            x -= sdf * gx / g2n
            y -= sdf * gy / g2n
            z -= sdf * gz / g2n
        if not observed and not converged:
            x, y, z = x0, y0, z0  # status 0: the field knows nothing here
        else:
            moved = math.sqrt((x - x0) ** 2 + (y - y0) ** 2 + (z - z0) ** 2)
            if not (converged and moved <= max_snap):
                status[p] = -1
                continue
            out[p, 0] = x
            out[p, 1] = y
            out[p, 2] = z
            status[p] = 1
        i = int(np.floor((x - origin[0]) / voxel))
        j = int(np.floor((y - origin[1]) / voxel))
        k = int(np.floor((z - origin[2]) / voxel))
        if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
            lw = label_weight[i, j, k]
            if lw > 0.0:
                vote[p] = 1 if label_sum[i, j, k] >= 0.5 * lw else 0
    return out, status, vote


# ------------------------------------------------------------------------------------------- API


def _roi_box(
    points: Sequence[FloatArray], center: ArrayLike | None, config: FusionConfig
) -> tuple[FloatArray, FloatArray]:
    """The TSDF box: ``roi_half_extent_m`` around ``center`` (default: the points' median), shrunk
    to the points' bounds when no centre is given."""
    half = np.asarray(config.roi_half_extent_m, dtype=np.float64)
    if center is not None:
        c = np.asarray(center, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(c)):
            raise FusionError(f"roi_center_base must be finite, got {c.tolist()}")
        return c - half, c + half
    stacked = np.concatenate([p for p in points if len(p)])
    c = np.median(stacked, axis=0)
    lo = np.maximum(c - half, stacked.min(axis=0) - config.truncation_m)
    hi = np.minimum(c + half, stacked.max(axis=0) + config.truncation_m)
    return lo, hi


@dataclass(frozen=True, eq=False)
class _Field:
    """The fused TSDF over the box from ``origin`` to ``upper``: the field, the views' summed
    weights, and the target votes (summed target weight, summed weight of views with a mask)."""

    tsdf: NDArray[np.float32]
    weight_sum: NDArray[np.float32]
    label_sum: NDArray[np.float32]
    label_weight: NDArray[np.float32]
    origin: FloatArray
    upper: FloatArray


def _volume_shape(lo: FloatArray, hi: FloatArray, cfg: FusionConfig) -> tuple[int, int, int]:
    """The TSDF's voxels per axis over the box; a typed error beyond ``max_voxels``."""
    dims = np.maximum(np.ceil((hi - lo) / cfg.voxel_m).astype(np.int64), 2)
    if int(np.prod(dims)) > cfg.max_voxels:
        raise FusionError(
            f"the fusion volume would have {int(np.prod(dims))} voxels (max {cfg.max_voxels}); "
            "use a smaller region or larger voxels"
        )
    return (int(dims[0]), int(dims[1]), int(dims[2]))


def _integrate_views(
    views: Sequence[DepthView], lo: FloatArray, hi: FloatArray, cfg: FusionConfig
) -> _Field:
    """Every view's truncated signed distances and target votes, averaged into one field."""
    shape = _volume_shape(lo, hi, cfg)
    tsdf_sum = np.zeros(shape, np.float32)
    weight_sum = np.zeros(shape, np.float32)
    label_sum = np.zeros(shape, np.float32)
    label_weight = np.zeros(shape, np.float32)
    origin = lo.astype(np.float64)
    for s, view in enumerate(views):
        label = np.full(view.depth_m.shape, -1, np.int8)
        if view.target is not None:
            label = np.asarray(view.target, dtype=np.int8)
        _integrate(
            tsdf_sum, weight_sum, label_sum, label_weight, origin, float(cfg.voxel_m),
            np.ascontiguousarray(view.depth_m, dtype=np.float32),  # 0 where invalid
            np.ascontiguousarray(view.weight, dtype=np.float32), label,

            np.asarray(view.K, dtype=np.float64), inv_pose(view.T_base_cam),
            float(cfg.truncation_m), float(cfg.anchor_label_weight if s == 0 else 1.0),
        )  # fmt: skip
    with np.errstate(invalid="ignore", divide="ignore"):
        tsdf = np.where(weight_sum > 0, tsdf_sum / np.maximum(weight_sum, 1e-12), 1.0)
    tsdf = tsdf.astype(np.float32)
    return _Field(tsdf, weight_sum, label_sum, label_weight, origin, hi.astype(np.float64))


@dataclass(frozen=True, eq=False)
class _Snapped:
    """The views' points on the fused surface: points, colours and target flags (N total), how
    many came from each view, and how many the field dropped as free space."""

    points: FloatArray
    colors: NDArray[np.uint8]
    target: NDArray[np.bool_]
    counts: tuple[int, ...]
    dropped: int


def _snap_views(
    views: Sequence[DepthView], per_view: Sequence[FloatArray], f: _Field, cfg: FusionConfig
) -> _Snapped:
    """Each view's points moved onto the field's zero level and labelled by its voxels' votes."""
    points, colors, targets, counts = [], [], [], []
    dropped = 0
    for view, pts in zip(views, per_view):
        valid = view.valid
        rgb = np.asarray(view.rgb)[valid]
        own = (
            np.asarray(view.target)[valid]
            if view.target is not None
            else np.zeros(len(pts), dtype=bool)
        )
        out, status, vote = _snap_and_label(
            np.ascontiguousarray(pts), f.tsdf, f.weight_sum, f.label_sum, f.label_weight, f.origin,
            f.upper, float(cfg.voxel_m), float(cfg.truncation_m),
            int(cfg.newton_steps), float(cfg.max_snap_m), float(cfg.snap_tolerance_m),
        )  # fmt: skip
        keep = status >= 0
        dropped += int(len(pts) - keep.sum())
        label = np.where(vote >= 0, vote == 1, own)
        points.append(out[keep])
        colors.append(rgb[keep])
        targets.append(label[keep])
        counts.append(int(keep.sum()))
    P = np.concatenate(points)
    C = np.concatenate(colors).astype(np.uint8)
    T = np.concatenate(targets).astype(bool)
    return _Snapped(P, C, T, tuple(counts), dropped)


def fuse_depth_views(
    views: Sequence[DepthView],
    config: FusionConfig | None = None,
    *,
    roi_center_base: ArrayLike | None = None,
) -> FusedCloud:
    """Fuse ``views`` (view 0 is the anchor: the best view) into one cloud (see the module doc).

    ``roi_center_base``: the centre of the TSDF box (the target's estimated centre); ``None`` uses
    the median of all points. Labels: a point's target flag is its voxel's weighted vote over the
    views with a mask that observed that voxel (the anchor counts ``anchor_label_weight`` times);
    where no such view observed it, the point keeps its own view's label.
    """
    cfg = config or FusionConfig()
    if len(views) == 0:
        raise FusionError("no views to fuse")
    per_view = [v._points_base for v in views]  # read-only here: no copies
    n_input = int(sum(len(p) for p in per_view))
    if n_input == 0:
        raise FusionError("no view has a valid depth pixel")
    lo, hi = _roi_box(per_view, roi_center_base, cfg)
    snapped = _snap_views(views, per_view, _integrate_views(views, lo, hi, cfg), cfg)
    P, C, T = snapped.points, snapped.colors, snapped.target
    if cfg.output_voxel_m is not None and len(P):
        P, C, T = _merge_duplicates(P, C, T, cfg.output_voxel_m)
    return FusedCloud(
        points_base=P, colors=C, target=T, roi_lower=lo, roi_upper=hi,
        input_points=n_input, dropped_points=snapped.dropped, view_points=snapped.counts,
    )  # fmt: skip


def _merge_duplicates(
    points: FloatArray, colors: NDArray[np.uint8], target: NDArray[np.bool_], voxel: float
) -> tuple[FloatArray, NDArray[np.uint8], NDArray[np.bool_]]:
    """One point per ``voxel`` cube: mean position and colour, majority label."""
    grid = voxel_downsample(points, voxel)
    n = len(grid.counts)
    mean_rgb = (
        np.stack(
            [np.bincount(grid.inverse, weights=colors[:, c], minlength=n) for c in range(3)], axis=1
        )
        / grid.counts[:, None]
    )
    votes = np.bincount(grid.inverse, weights=target.astype(np.float64), minlength=n)
    return (
        grid.points,
        np.clip(np.rint(mean_rgb), 0, 255).astype(np.uint8),
        votes * 2 >= grid.counts,
    )
