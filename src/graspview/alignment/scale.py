"""Metric scale of an up-to-scale reconstruction from robot kinematics (paper: online metric
consistency), with both relative motions in the reference (index 0) camera frame.

Robot: ``T_cam0_camk = inv(T_base_cam0) @ T_base_camk`` (metres). Model: the adapters return
``T_camk_model`` (camera-from-model-world, the model's "extrinsics" already converted), so the
same motion in model units is ``T_cam0_camk = T_cam0_model @ inv(T_camk_model)``; for an
identity-anchored model (``T_cam0_model = I``) that is ``inv(T_camk_model)``. The paper writes the
model term as the translation of ``inv(T_cam0_model) @ T_camk_model``, which lives in the model
world frame rotated by each camera; DESIGN.md explains why that is corrected here. Then
``lambda* = sum <dt_model, dt_robot> / sum |dt_model|^2`` (metres per model unit).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.errors import DegenerateMotionError, GraspViewError
from graspview.geometry.motion_scale import fit_scale

__all__ = [
    "SCALE_SOURCES",
    "ScaleError",
    "scale_for_reconstruction",
    "table_plane_scale",
]

FloatArray = NDArray[np.float64]


class ScaleError(GraspViewError, ValueError):
    """No metric scale for a reconstruction: no motion, no table plane, a metric backend whose
    frames disagree with the robot's. The message says which."""


SCALE_SOURCES: tuple[str, ...] = ("auto", "motion", "table_plane", "fixed")


def table_plane_scale(
    points_model: ArrayLike,
    confidence: ArrayLike,
    T_base_cam0: ArrayLike,
    table_height_base: float | None,
    *,
    rng: np.random.Generator,
    exclude: ArrayLike | None = None,
    min_relative_confidence: float = 0.3,
) -> float:
    """lambda = (camera height above the known table) / (camera-to-plane distance in the model).

    ``points_model`` (H, W, 3) / ``confidence`` (H, W): the reference view, whose camera frame is
    the model frame up to scale, so the table normal in it is base +z rotated into that camera.
    ``exclude`` (H, W): pixels not to fit the plane on (the target's mask).
    """
    from graspview.perception.base import confident_pixels
    from graspview.pointcloud.plane import fit_plane_ransac

    if table_height_base is None:
        raise ScaleError("single-view metric scale needs table_height_base (or use scale='fixed')")
    T0 = np.asarray(T_base_cam0, dtype=np.float64)
    height = float(T0[2, 3] - table_height_base)
    if height <= 0.02:
        raise ScaleError("the camera is not above the table")
    pts = np.asarray(points_model).reshape(-1, 3).astype(np.float64)
    conf = np.asarray(confidence).reshape(-1)
    keep = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    if exclude is not None:
        keep &= ~np.asarray(exclude, dtype=bool).reshape(-1)
    keep &= confident_pixels(conf, min_relative_confidence)
    pts = pts[keep]
    if len(pts) < 100:
        raise ScaleError("too few points to find the table plane")
    up_model = T0[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    typical = float(np.median(pts[:, 2]))
    plane = fit_plane_ransac(
        pts,
        distance=0.01 * typical,
        rng=rng,
        iterations=300,
        up=up_model,
        max_tilt_deg=20.0,
        # Learned depth bends a plane by more than the 1% inlier band (the emulator's smooth
        # error is 1%), so a fifth of the table may sit just "below" the fitted plane.
        max_below_fraction=0.2,
    )
    if plane is None or plane.inlier_fraction < 0.15:
        raise ScaleError("no table plane found in the initial view for the scale")
    distance_model = abs(float(plane.offset))
    if distance_model <= 1e-9:
        raise ScaleError("degenerate table plane (through the camera)")
    return height / distance_model


def scale_for_reconstruction(
    T_base_cams: ArrayLike,
    T_cam_model: ArrayLike,
    *,
    is_metric: bool,
    source: str = "auto",
    table_plane: Callable[[], float] | None = None,
    metric_tolerance: float = 1e-6,
) -> tuple[float, str]:
    """The metric scale of a reconstruction and where it came from (``motion``, ``table_plane``,
    ``fixed`` or ``metric``).

    ``source``: ``auto`` uses the robot's motion with two or more views (the paper's online
    alignment) and ``table_plane`` with one; ``fixed`` keeps lambda = 1 (the "w/o align" ablation).
    ``table_plane``: computes the table-plane scale (see :func:`table_plane_scale`) when needed.
    A metric backend given several views must agree with the poses: its fitted lambda must be 1 to
    within ``metric_tolerance``, or its frames disagree with the robot's and its output is not
    metric. Raises :class:`ScaleError`.
    """
    if source not in SCALE_SOURCES:
        raise ScaleError(f"scale source must be one of {SCALE_SOURCES}, got {source!r}")
    T = np.asarray(T_base_cams, dtype=np.float64)
    n = T.shape[0]
    if is_metric:
        if n > 1:
            try:
                fit = fit_scale(T, T_cam_model)
            except DegenerateMotionError as exc:
                raise ScaleError(f"metric alignment check: {exc}") from exc
            if abs(fit.scale - 1.0) > metric_tolerance:
                raise ScaleError(f"metric reconstruction gives lambda = {fit.scale:.6f}, not 1")
            return float(fit.scale), "metric"
        return 1.0, "metric"
    if source == "auto":
        source = "motion" if n > 1 else "table_plane"
    if source == "fixed":
        return 1.0, "fixed"
    if source == "motion" and n > 1:
        try:
            return float(fit_scale(T, T_cam_model).scale), "motion"
        except DegenerateMotionError as exc:
            raise ScaleError(f"metric alignment: {exc}") from exc
    if table_plane is None:
        raise ScaleError("a single view needs the table-plane scale, and none was given")
    return float(table_plane()), "table_plane"
