"""Where a target may be when its own pixels have no trustworthy depth: the rays of its mask,
between the surfaces seen around it and the table it stands on.

WHY: posed stereo leaves a hard occluder's sliver of the target (a few hundred pixels, all near the
occluder's edge, often hidden in the stereo partner) unmatched. The next-best-view step needs only
a rough idea of where to look: the target is somewhere along its mask's rays, no nearer than the
surfaces confidently seen around the mask (the occluder in front of it) and no farther than where
those rays meet the table. Samples of those ray segments stand in for the target while a view is
chosen; they are never planned on (:mod:`graspview.pipeline.episode` keeps them apart).

Conventions: OpenCV camera frames, z-depth in metres, ``T_base_cam`` the view's pose, the table a
plane ``z = table_z`` of the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from graspview.geometry.camera import check_intrinsics
from graspview.geometry.se3 import check_pose

__all__ = ["RoughTarget", "RoughTargetConfig", "rough_target"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RoughTargetConfig:
    """How the mask's rays are bounded and sampled (metres, pixels of the mask's grid)."""

    ring_px: int = 6  # the band around the mask whose confident depth bounds the target in front
    near_percentile: float = 10.0  # of the ring's depths: the occluder's front, not its far edge
    min_depth_m: float = 0.1  # nearest a target can be (the gripper's fingertips)
    max_span_m: float = 0.25  # longest ray segment (a ray that misses the table, or no table)
    step_m: float = 0.01
    max_rays: int = 300

    def __post_init__(self) -> None:
        if self.ring_px < 1 or self.max_rays < 1:
            raise ValueError("ring_px and max_rays must be >= 1")
        if not 0.0 <= self.near_percentile <= 100.0:
            raise ValueError(f"near_percentile must be in [0, 100], got {self.near_percentile}")
        if not (self.min_depth_m > 0 and self.max_span_m > 0 and self.step_m > 0):
            raise ValueError("min_depth_m, max_span_m and step_m must be positive")


@dataclass(frozen=True, eq=False)
class RoughTarget:
    """Samples (N, 3, base frame) of where the target may be, their mean, and the depth bounds
    used (``near_m``: one value for the view; ``far_m``: the median over the rays)."""

    points_base: FloatArray
    center_base: FloatArray
    near_m: float
    far_m: float
    rays: int


def _near_bound(mask: NDArray[np.bool_], depth_m: FloatArray, cfg: RoughTargetConfig) -> float:
    """The depth the target cannot be nearer than: the confident surfaces around (and on) it."""
    kernel = np.ones((2 * cfg.ring_px + 1, 2 * cfg.ring_px + 1), np.uint8)
    around = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
    seen = depth_m[around & (depth_m > 0)]
    if len(seen) == 0:
        return cfg.min_depth_m
    return max(cfg.min_depth_m, float(np.percentile(seen, cfg.near_percentile)))


def rough_target(
    mask: NDArray[np.bool_],
    depth_m: NDArray[np.floating],
    K: NDArray[np.floating],
    T_base_cam: NDArray[np.floating],
    *,
    table_z: float | None,
    config: RoughTargetConfig | None = None,
) -> RoughTarget:
    """The ray segments of ``mask``'s pixels (see the module docstring), sampled.

    ``depth_m``: the view's confident z-depth on the mask's grid, 0 where unknown. ``table_z``: the
    table's height in the base frame (``None``: unknown; each segment is ``max_span_m`` long).
    Raises ``ValueError`` on an empty mask or mismatched shapes.
    """
    cfg = config or RoughTargetConfig()
    m = np.asarray(mask, dtype=bool)
    depth = np.asarray(depth_m, dtype=np.float64)
    if m.ndim != 2 or m.shape != depth.shape:
        raise ValueError(f"mask {m.shape} and depth {depth.shape} must be the same (H, W)")
    if not m.any():
        raise ValueError("the target mask is empty: no rays to bound")
    A = check_intrinsics(K)
    T = check_pose(T_base_cam, "T_base_cam")
    rows, cols = np.nonzero(m)
    if len(rows) > cfg.max_rays:  # evenly spread over the mask, deterministic
        pick = np.linspace(0, len(rows) - 1, cfg.max_rays).round().astype(np.int64)
        rows, cols = rows[pick], cols[pick]
    # Ray directions with unit z (so a distance along them is a z-depth), in the base frame.
    y = (rows - A[1, 2]) / A[1, 1]
    x = (cols - A[0, 2] - A[0, 1] * y) / A[0, 0]
    rays_base = np.stack([x, y, np.ones_like(x)], axis=1) @ T[:3, :3].T
    eye = T[:3, 3]
    near = _near_bound(m, depth, cfg)
    far = np.full(len(rows), near + cfg.max_span_m)
    if table_z is not None:
        down = rays_base[:, 2] < -1e-9
        hit = np.where(down, (table_z - eye[2]) / np.where(down, rays_base[:, 2], -1.0), np.inf)
        far = np.minimum(far, hit)
    far = np.maximum(far, near + cfg.step_m)  # a ray that meets the table before the occluder
    steps = np.arange(0.0, cfg.max_span_m + cfg.step_m, cfg.step_m)
    z = near + steps[None, :]  # (rays, samples)
    inside = z <= far[:, None] + 1e-9
    points = eye + z[..., None] * rays_base[:, None, :]
    samples = points[inside]
    return RoughTarget(
        points_base=samples,
        center_base=samples.mean(axis=0),
        near_m=near,
        far_m=float(np.median(far)),
        rays=len(rows),
    )
