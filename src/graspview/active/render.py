"""Z-buffered point splatting: render a coloured point cloud into an RGB, depth and index image.

Conventions (docs/conventions.md): points are in the OpenCV camera frame (x right, y down, z
forward, metres); pixel centres sit at integer coordinates, so a point projecting to ``(u, v)``
lands in ``column = floor(u + 0.5)``, ``row = floor(v + 0.5)`` (round half up, the same rule in the
numba kernel and in the numpy reference so the two agree bit for bit).

Each pixel keeps the point with the smallest depth among those that cover it, depth compared as
the float32 value that the ``depth`` image stores (z is computed in float64, then rounded once).
Ties (equal float32 depth in the same pixel) go to the point with the smallest index.
``radius=r`` makes every point cover the ``(2r+1) x (2r+1)`` square of pixels centred on its own
pixel, each at the point's own depth.

Why numba: the serial numba kernel measured 4 ms for 100k points at 640x480 on this 2-core
machine, against 12-15 ms for the numpy ``minimum.at`` reference below and 33 ms for an argsort
z-buffer (DESIGN.md; ``graspview perf`` re-measures the speed-up). The kernel compiles lazily on
the first call and is cached on disk (``cache=True``), so importing this module compiles nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.camera import check_intrinsics

__all__ = ["RenderResult", "render_points", "render_points_numpy", "render_view"]


@dataclass(frozen=True)
class RenderResult:
    """One rendered view.

    ``rgb`` (H,W,3) uint8 (background colour where empty), ``depth`` (H,W) float32 metres along the
    camera z axis (0 where empty), ``index`` (H,W) int64 index into the input points (-1 where
    empty).
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    index: NDArray[np.int64]

    @property
    def hit_mask(self) -> NDArray[np.bool_]:
        """Pixels covered by at least one point."""
        return self.index >= 0

    @property
    def coverage(self) -> float:
        """Fraction of pixels covered by at least one point."""
        return float(np.count_nonzero(self.index >= 0)) / max(1, self.index.size)


# --------------------------------------------------------------------------------------------
# Input checking shared by the numba and numpy paths


def _check_hw(hw: tuple[int, int]) -> tuple[int, int]:
    if len(hw) != 2:
        raise ValueError(f"hw must be (height, width), got {hw!r}")
    H, W = int(hw[0]), int(hw[1])
    if H <= 0 or W <= 0:
        raise ValueError(f"image size must be positive, got hw={hw!r}")
    return H, W


def _check_points(points: ArrayLike, name: str) -> NDArray[Any]:
    P = np.asarray(points)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {P.shape}")
    if P.dtype not in (np.float32, np.float64):
        P = P.astype(np.float64)
    return np.ascontiguousarray(P)


def _check_colors(colors: ArrayLike | None, n: int) -> NDArray[np.uint8]:
    """Colours as contiguous (N,3) uint8. Floats are read as [0, 1]; integers as [0, 255]."""
    if colors is None:
        return np.full((n, 3), 255, dtype=np.uint8)
    C = np.asarray(colors)
    if C.shape != (n, 3):
        raise ValueError(f"colors must have shape ({n}, 3) to match the points, got {C.shape}")
    if C.dtype == np.uint8:
        return np.ascontiguousarray(C)
    if np.issubdtype(C.dtype, np.floating):
        if n and (not np.all(np.isfinite(C)) or C.min() < 0.0 or C.max() > 1.0):
            raise ValueError("float colors must be finite and within [0, 1]")
        return np.ascontiguousarray(np.rint(C * 255.0).astype(np.uint8))
    if np.issubdtype(C.dtype, np.integer):
        if n and (C.min() < 0 or C.max() > 255):
            raise ValueError("integer colors must be within [0, 255]")
        return np.ascontiguousarray(C.astype(np.uint8))
    raise ValueError(f"colors must be uint8, integer or float, got dtype {C.dtype}")


def _check_background(background: ArrayLike) -> NDArray[np.uint8]:
    B = np.asarray(background)
    if B.shape != (3,):
        raise ValueError(f"background must be an RGB triple, got shape {B.shape}")
    if np.issubdtype(B.dtype, np.floating) and B.min() >= 0.0 and B.max() <= 1.0:
        # Floats in [0, 1] follow the colour convention of `colors`.
        B = np.rint(B * 255.0)
    if not np.all(np.isfinite(B)) or B.min() < 0 or B.max() > 255:
        raise ValueError(f"background must be within [0, 255] (or [0, 1] floats), got {B.tolist()}")
    return B.astype(np.uint8)


def _check_clip(radius: int, near: float, far: float) -> tuple[int, float, float]:
    if int(radius) != radius or radius < 0:
        raise ValueError(f"radius must be a non-negative integer, got {radius!r}")
    if not (np.isfinite(near) and np.isfinite(far)) or near <= 0.0 or far <= near:
        raise ValueError(f"need 0 < near < far (finite), got near={near}, far={far}")
    return int(radius), float(near), float(far)


# --------------------------------------------------------------------------------------------
# numba kernel (compiled lazily on first use)

_KERNEL: Any = None
#: The kernel packs a point index into 32 bits.
_MAX_POINTS = 2**32


def _kernel() -> Any:
    """Compile (or load from the on-disk cache) the splat kernel the first time it is needed."""
    global _KERNEL
    if _KERNEL is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def splat(P, R, t, transform, colors, K, H, W, radius, near, far, bg, rgb, depth, index):
            # One uint64 key per pixel: float32 depth bits (monotonic for positive floats) in the
            # high word, point index in the low word. A single `min` then picks the nearest point
            # and breaks depth ties by the smallest index; one array instead of a z-buffer plus an
            # index buffer measured ~20% faster at 1M points (fewer cache misses), and the
            # unconditional `keys = min(key, keys)` store another ~25% (no mispredicted branch).
            fx = K[0, 0]
            s = K[0, 1]
            cx = K[0, 2]
            fy = K[1, 1]
            cy = K[1, 2]
            empty = np.uint64(0xFFFFFFFFFFFFFFFF)
            low = np.uint64(0xFFFFFFFF)
            shift = np.uint64(32)
            keys = np.empty((H, W), dtype=np.uint64)
            keys[:] = empty
            z32 = np.empty(1, dtype=np.float32)
            z32_bits = z32.view(np.uint32)
            for i in range(P.shape[0]):
                px = np.float64(P[i, 0])
                py = np.float64(P[i, 1])
                pz = np.float64(P[i, 2])
                if transform:  # (R, t) maps the input frame to the camera (render_view)
                    x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
                    y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
                    z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
                else:
                    x = px
                    y = py
                    z = pz
                if not (z >= near and z <= far):  # also rejects NaN
                    continue
                inv_z = 1.0 / z
                u = (fx * x + s * y) * inv_z + cx
                v = (fy * y) * inv_z + cy
                cu = np.floor(u + 0.5)
                cv = np.floor(v + 0.5)
                # Compare as floats before the int cast so huge or NaN coordinates are skipped.
                if not (cu >= -radius and cu <= W - 1 + radius):
                    continue
                if not (cv >= -radius and cv <= H - 1 + radius):
                    continue
                col = int(cu)
                row = int(cv)
                z32[0] = np.float32(z)
                key = (np.uint64(z32_bits[0]) << shift) | np.uint64(i)
                if radius == 0:
                    keys[row, col] = min(key, keys[row, col])
                    continue
                for rr in range(max(row - radius, 0), min(row + radius, H - 1) + 1):
                    for cc in range(max(col - radius, 0), min(col + radius, W - 1) + 1):
                        keys[rr, cc] = min(key, keys[rr, cc])
            for rr in range(H):
                for cc in range(W):
                    key = keys[rr, cc]
                    if key != empty:
                        k = np.int64(key & low)
                        z32_bits[0] = np.uint32(key >> shift)
                        depth[rr, cc] = z32[0]
                        index[rr, cc] = k
                        rgb[rr, cc, 0] = colors[k, 0]
                        rgb[rr, cc, 1] = colors[k, 1]
                        rgb[rr, cc, 2] = colors[k, 2]
                    else:
                        depth[rr, cc] = 0.0
                        index[rr, cc] = -1
                        rgb[rr, cc, 0] = bg[0]
                        rgb[rr, cc, 1] = bg[1]
                        rgb[rr, cc, 2] = bg[2]

        _KERNEL = splat
    return _KERNEL


def _render(
    P: NDArray[Any],
    R: NDArray[np.float64],
    t: NDArray[np.float64] | None,
    colors: ArrayLike | None,
    K: ArrayLike,
    hw: tuple[int, int],
    radius: int,
    near: float,
    far: float,
    background: ArrayLike,
) -> RenderResult:
    H, W = _check_hw(hw)
    A = check_intrinsics(K)
    r, near_f, far_f = _check_clip(radius, near, far)
    C = _check_colors(colors, P.shape[0])
    bg = _check_background(background)
    if P.shape[0] >= _MAX_POINTS:
        raise ValueError(f"at most {_MAX_POINTS - 1} points can be rendered, got {P.shape[0]}")
    # The kernel writes every pixel of the outputs, so they need no initialisation here.
    rgb = np.empty((H, W, 3), dtype=np.uint8)
    depth = np.empty((H, W), dtype=np.float32)
    index = np.empty((H, W), dtype=np.int64)
    transform = t is not None
    if t is None:
        t = np.zeros(3)
    _kernel()(P, R, t, transform, C, A, H, W, r, near_f, far_f, bg, rgb, depth, index)
    return RenderResult(rgb=rgb, depth=depth, index=index)


def render_points(
    points_cam: ArrayLike,
    colors: ArrayLike | None,
    K: ArrayLike,
    hw: tuple[int, int],
    *,
    radius: int = 0,
    near: float = 0.01,
    far: float = 10.0,
    background: ArrayLike = (0, 0, 0),
) -> RenderResult:
    """Render camera-frame points ``points_cam`` (N,3) with a z-buffer.

    ``colors`` (N,3) are uint8 / integers in [0, 255] or floats in [0, 1] (``None``: white).
    ``hw = (height, width)``. Points with ``near <= z <= far`` are drawn; non-finite points are
    skipped. ``background`` is the RGB of empty pixels. See the module docstring for the pixel and
    tie rules.
    """
    P = _check_points(points_cam, "points_cam")
    return _render(P, np.eye(3), None, colors, K, hw, radius, near, far, background)


def render_view(
    points_base: ArrayLike,
    colors: ArrayLike | None,
    T_base_cam: ArrayLike,
    K: ArrayLike,
    hw: tuple[int, int],
    *,
    radius: int = 0,
    near: float = 0.01,
    far: float = 10.0,
    background: ArrayLike = (0, 0, 0),
) -> RenderResult:
    """Render base-frame points as seen by a camera at ``T_base_cam`` (OpenCV optical frame).

    Same result as ``render_points(transform_points(inv_pose(T_base_cam), points_base), ...)`` up
    to floating-point rounding of the transform, without the (N,3) temporary: the kernel applies
    ``T_cam_base`` per point, which matters when scoring many candidate views of one cloud.
    """
    from graspview.geometry.se3 import check_pose, inv_pose

    T_cam_base = inv_pose(check_pose(T_base_cam, "T_base_cam"))
    P = _check_points(points_base, "points_base")
    R = np.ascontiguousarray(T_cam_base[:3, :3])
    t = np.ascontiguousarray(T_cam_base[:3, 3])
    return _render(P, R, t, colors, K, hw, radius, near, far, background)


# --------------------------------------------------------------------------------------------
# Plain-numpy reference (tests' oracle and the baseline of `graspview perf`)


def render_points_numpy(
    points_cam: ArrayLike,
    colors: ArrayLike | None,
    K: ArrayLike,
    hw: tuple[int, int],
    *,
    radius: int = 0,
    near: float = 0.01,
    far: float = 10.0,
    background: ArrayLike = (0, 0, 0),
) -> RenderResult:
    """Reference z-buffer in plain numpy with the same rules as ``render_points``.

    Each (point, covered pixel) pair gets the kernel's packed (float32 depth, index) key and
    ``np.minimum.at`` keeps the smallest key per pixel. Slower than the numba kernel; it is
    the tests' oracle and the baseline of the speed-up reported by ``graspview perf``.
    """
    H, W = _check_hw(hw)
    A = check_intrinsics(K)
    r, near_f, far_f = _check_clip(radius, near, far)
    P = _check_points(points_cam, "points_cam").astype(np.float64, copy=False)
    C = _check_colors(colors, P.shape[0])
    bg = _check_background(background)

    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        keep = (z >= near_f) & (z <= far_f)
        idx = np.flatnonzero(keep)
        x, y, z = x[idx], y[idx], z[idx]
        inv_z = 1.0 / z
        u = (A[0, 0] * x + A[0, 1] * y) * inv_z + A[0, 2]
        v = (A[1, 1] * y) * inv_z + A[1, 2]
        cu = np.floor(u + 0.5)
        cv = np.floor(v + 0.5)
        ok = (cu >= -r) & (cu <= W - 1 + r) & (cv >= -r) & (cv <= H - 1 + r)
    idx, z = idx[ok], z[ok]
    col, row = cu[ok].astype(np.int64), cv[ok].astype(np.int64)
    if r > 0:
        offsets = np.arange(-r, r + 1)
        dr, dc = np.meshgrid(offsets, offsets, indexing="ij")
        row = (row[:, None] + dr.reshape(1, -1)).reshape(-1)
        col = (col[:, None] + dc.reshape(1, -1)).reshape(-1)
        n_off = dr.size
        idx = np.repeat(idx, n_off)
        z = np.repeat(z, n_off)
        inside = (row >= 0) & (row < H) & (col >= 0) & (col < W)
        row, col, idx, z = row[inside], col[inside], idx[inside], z[inside]
    # Same packed key as the kernel: float32 depth bits high, point index low; min per pixel.
    key = (z.astype(np.float32).view(np.uint32).astype(np.uint64) << np.uint64(32)) | idx.astype(
        np.uint64
    )
    keys = np.full(H * W, np.iinfo(np.uint64).max, dtype=np.uint64)
    np.minimum.at(keys, row * W + col, key)
    hit = keys != np.iinfo(np.uint64).max
    winner = (keys[hit] & np.uint64(0xFFFFFFFF)).astype(np.int64)

    index = np.full(H * W, -1, dtype=np.int64)
    depth = np.zeros(H * W, dtype=np.float32)
    rgb = np.empty((H * W, 3), dtype=np.uint8)
    rgb[:] = bg
    index[hit] = winner
    depth[hit] = (keys[hit] >> np.uint64(32)).astype(np.uint32).view(np.float32)
    rgb[hit] = C[winner]
    return RenderResult(
        rgb=rgb.reshape(H, W, 3), depth=depth.reshape(H, W), index=index.reshape(H, W)
    )
