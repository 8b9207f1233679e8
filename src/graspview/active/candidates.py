"""Conical next-best-view candidates with the paper's roll-stabilised look-at (METHOD, NBV).

Sampling: with the initial camera centre ``p0``, the target centre ``c``, the axis
``a = (p0 - c)/|p0 - c|`` and the radius ``r = |p0 - c|``, candidate positions are
``p = c + r (cos(alpha) u0 + sin(alpha) (cos(beta) u1 + sin(beta) u2))`` with ``u0 = a``,
``alpha_i = i/n_alpha * alpha_max`` (i = 1..n_alpha), ``beta_j = 2 pi j / n_beta``
(j = 0..n_beta-1) and the axial sample ``alpha_0 = 0`` once. Order: index 0 is the axial sample,
then rings of increasing alpha, each with beta increasing.

The in-plane basis is tied to the initial camera so it is reproducible: ``u1`` is the initial
camera's x axis (image right) made orthogonal to ``a`` (its y axis when x is parallel to ``a``) and
``u2 = u0 x u1``. For a camera looking straight at ``c``, beta = 0 moves the camera to its right
and beta = pi/2 moves it towards image-up (``u2 = -y0``).

Orientation: OpenCV optical frame, ``f = (c - p)/|c - p|``, ``x = (u_ref x f)/|.|``, ``y = f x x``,
``R_base_cam = [x y f]`` with ``u_ref = R_base_cam0 e_y``. Fallback (documented, not an error):
where ``u_ref`` is parallel to ``f`` (possible only at alpha = pi/2 for a centred initial camera)
the roll is undefined; there ``x`` is the initial camera's x axis made orthogonal to ``f``, which is
the limit of the stabilised look-at when approaching along the meridian (alpha -> pi/2 at fixed
beta), so a candidate there is rolled like its neighbours on the same meridian.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.se3 import check_pose

__all__ = ["candidate_angles", "conical_candidates"]

FloatArray = NDArray[np.float64]

#: Below this norm of ``u_ref x f`` (unit vectors) the roll reference counts as parallel.
PARALLEL_TOL = 1e-6


def _check_counts(n_alpha: int, n_beta: int) -> tuple[int, int]:
    for name, value in (("n_alpha", n_alpha), ("n_beta", n_beta)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(n_alpha), int(n_beta)


def _check_alpha_max(alpha_max: float) -> float:
    a = float(alpha_max)
    if not math.isfinite(a) or not 0.0 < a <= math.pi / 2:
        raise ValueError(f"alpha_max must be in (0, pi/2] radians, got {alpha_max!r}")
    return a


def candidate_angles(alpha_max: float, n_alpha: int, n_beta: int) -> tuple[FloatArray, FloatArray]:
    """Cone angle ``alpha`` and azimuth ``beta`` (radians) of every candidate, in sampler order.

    Both arrays have shape ``(1 + n_alpha*n_beta,)``; entry 0 is the axial sample (0, 0).
    """
    n_a, n_b = _check_counts(n_alpha, n_beta)
    a_max = _check_alpha_max(alpha_max)
    alphas = np.arange(1, n_a + 1, dtype=np.float64) / n_a * a_max
    betas = 2.0 * np.pi * np.arange(n_b, dtype=np.float64) / n_b
    alpha = np.concatenate([[0.0], np.repeat(alphas, n_b)])
    beta = np.concatenate([[0.0], np.tile(betas, n_a)])
    return alpha, beta


def conical_candidates(
    T_base_cam0: ArrayLike,
    center_base: ArrayLike,
    alpha_max: float,
    n_alpha: int,
    n_beta: int,
) -> FloatArray:
    """Candidate camera poses ``T_base_cam`` (1 + n_alpha*n_beta, 4, 4) on a spherical cap.

    ``T_base_cam0`` is the initial (OpenCV) camera pose, ``center_base`` (3,) the target centre in
    the base frame (metres), ``alpha_max`` the cap half-angle in (0, pi/2] radians. Every candidate
    lies at the initial distance from the centre and its +z axis looks at the centre. Raises
    ``ValueError`` on a non-rigid pose, a non-finite centre, a camera at the centre, ``alpha_max``
    outside (0, pi/2] or non-positive counts. See the module docstring for order, basis and the
    parallel-``u_ref`` fallback.
    """
    T0 = check_pose(T_base_cam0, "T_base_cam0")
    c = np.asarray(center_base, dtype=np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center_base must be a finite 3-vector, got {np.asarray(center_base)!r}")
    alpha, beta = candidate_angles(alpha_max, n_alpha, n_beta)

    p0 = T0[:3, 3]
    offset = p0 - c
    r = float(np.linalg.norm(offset))
    if r <= 1e-9 * max(1.0, float(np.linalg.norm(c))):
        raise ValueError(
            "the initial camera centre coincides with center_base; the cone is undefined"
        )
    u0 = offset / r
    x0, y0 = T0[:3, 0], T0[:3, 1]

    # In-plane basis from the initial camera's x axis (y axis if x is along the cone axis).
    u1 = x0 - np.dot(x0, u0) * u0
    if np.linalg.norm(u1) < PARALLEL_TOL:
        u1 = y0 - np.dot(y0, u0) * u0
    u1 = u1 / np.linalg.norm(u1)
    u2 = np.cross(u0, u1)

    sin_a = np.sin(alpha)[:, None]
    d = np.cos(alpha)[:, None] * u0 + sin_a * (
        np.cos(beta)[:, None] * u1 + np.sin(beta)[:, None] * u2
    )
    # Re-normalise: keeps |p - c| = r to rounding even after the trigonometric sums.
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    positions = c + r * d
    forward = -d

    u_ref = y0
    right = np.cross(u_ref, forward)
    norm = np.linalg.norm(right, axis=1)
    parallel = norm < PARALLEL_TOL
    if np.any(parallel):
        f_par = forward[parallel]
        right[parallel] = x0 - (f_par @ x0)[:, None] * f_par
        norm[parallel] = np.linalg.norm(right[parallel], axis=1)
    right /= norm[:, None]
    down = np.cross(forward, right)

    poses = np.zeros((alpha.shape[0], 4, 4))
    poses[:, :3, 0] = right
    poses[:, :3, 1] = down
    poses[:, :3, 2] = forward
    poses[:, :3, 3] = positions
    poses[:, 3, 3] = 1.0
    return poses
