"""Sensor models. RGB is the render itself; this module holds the D455-like depth model used by the
RGB-D baseline.

``D455DepthModel`` turns a rendered z-depth (with transparent geoms hidden, so the sensor "sees"
what lies behind a transparent bottle, as active IR stereo does) into a labelled sensor depth:

* stereo noise: disparity ``d = f b / z`` with Gaussian sub-pixel noise ``sigma_d``, so depth noise
  ``sigma_z = z^2 sigma_d / (f b)`` grows with the square of distance. Parameters: baseline
  ``b = 95 mm`` and depth-imager focal ``f = 0.5 * 848 / tan(87 deg / 2) = 447 px`` (Intel
  RealSense D455 datasheet: 95 mm baseline, 87 x 58 deg depth FOV at 848x480); ``sigma_d = 0.08 px``
  (Intel's "subpixel RMS" figure for D4xx cameras, typically 0.05-0.1).
* no valid depth below ``min_depth_m = 0.42`` (datasheet minimum depth ~0.42 m at 848x480) and
  beyond ``max_depth_m = 6``.
* dropout at depth edges: pixels within ``edge_band_px`` of a relative depth jump larger than
  ``edge_jump`` are invalid with probability ``edge_dropout`` (stereo matching fails at occluding
  boundaries, where one imager sees a surface the other cannot).
* an invalid pixel is ``0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class D455DepthModel:
    """D455-like active-stereo depth; see the module docstring for the sources of each number."""

    baseline_m: float = 0.095
    stereo_focal_px: float = 0.5 * 848 / math.tan(math.radians(87.0) / 2.0)
    disparity_noise_px: float = 0.08
    min_depth_m: float = 0.42
    max_depth_m: float = 6.0
    edge_jump: float = 0.04
    edge_band_px: int = 2
    edge_dropout: float = 0.7
    transparent_invisible: bool = True
    label: str = "d455-like"

    def __post_init__(self) -> None:
        if self.baseline_m <= 0 or self.stereo_focal_px <= 0:
            raise ValueError("baseline_m and stereo_focal_px must be positive")
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise ValueError("need 0 <= min_depth_m < max_depth_m")
        if not 0.0 <= self.edge_dropout <= 1.0:
            raise ValueError("edge_dropout must be in [0, 1]")

    def depth_sigma_m(self, z_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Standard deviation of the depth noise at true depth ``z_m``."""
        z = np.asarray(z_m, dtype=np.float64)
        return z * z * self.disparity_noise_px / (self.stereo_focal_px * self.baseline_m)

    def simulate(
        self,
        depth_true_m: NDArray[np.float32],
        K: NDArray[np.float64] | None,
        rng: np.random.Generator,
    ) -> NDArray[np.float32]:
        """Sensor depth (H, W) float32 metres, 0 = invalid, from a rendered true z-depth.

        ``K`` (the image's intrinsics) is accepted for API symmetry; the noise uses the depth
        imager's own focal length because the D455 aligns depth to colour after matching.
        """
        z = np.asarray(depth_true_m, dtype=np.float32)
        if z.ndim != 2:
            raise ValueError(f"depth must be (H, W), got shape {z.shape}")
        valid = (z >= self.min_depth_m) & (z <= self.max_depth_m)
        fb = np.float32(self.stereo_focal_px * self.baseline_m)
        disparity = fb / np.where(valid, z, np.float32(1.0))
        disparity += np.float32(self.disparity_noise_px) * rng.standard_normal(
            z.shape, dtype=np.float32
        )
        valid &= disparity > 1e-6
        out = np.where(valid, fb / np.where(valid, disparity, np.float32(1.0)), np.float32(0.0))
        edges = self._edge_mask(z)
        if self.edge_dropout >= 1.0:
            out[edges] = 0.0
        elif self.edge_dropout > 0.0:
            out[edges & (rng.random(z.shape, dtype=np.float32) < self.edge_dropout)] = 0.0
        return out.astype(np.float32, copy=False)

    def _edge_mask(self, z: NDArray[np.float32]) -> NDArray[np.bool_]:
        """Pixels within ``edge_band_px`` of a relative depth jump (or a no-return boundary)."""
        import cv2

        # WHY cv2: 3x3 max/min filters are ~20x faster than numpy neighbour differences here.
        kernel = np.ones((3, 3), np.uint8)
        zmax = cv2.dilate(z, kernel)
        zmin = cv2.erode(z, kernel)
        # An edge: a relative jump within 3x3, or a no-return pixel (0) next to a return.
        jump = ((zmax - zmin) > self.edge_jump * zmin) & (zmax > 0)
        if self.edge_band_px > 1:
            k = 2 * (self.edge_band_px - 1) + 1
            jump = cv2.dilate(jump.view(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
        return jump
