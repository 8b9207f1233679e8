"""Bounded, robust refinement of one view's placement against a reference cloud (point-to-plane
ICP with a smooth depth-scale term and priors).

WHY: after the metric scale is recovered, each view's depth is placed with the robot's camera pose
(kinematics + hand-eye, far more accurate than a feed-forward model's pose). What remains is small:
hand-eye residuals, and a depth scale that differs a little from view to view because a learned
model's depth errors are not shared between views. The correction modelled here is

    x' = G (c + f(u, v) (x - c)),    f(u, v) = 1 + a + b u + c_v v

for a point x of the view (base frame) seen at normalised image coordinates (u, v) = (x/z, y/z) of
its camera. c is the view's camera centre, f scales the view's depth along its rays (a learned
model's depth errors are smooth across the image: an offset and a tilt absorb most of them), and G
is a small rigid motion about the view's centroid. Gaussian priors keep each parameter near zero
unless the data insist (a tilted depth field and a rotation of a plane are hard to tell apart; the
robot's rotation is the better known of the two). The correction is capped.
A refinement that exceeds the cap, or does not converge, is refused, and the caller keeps the
kinematic placement. A bad alignment must never move a view further than the robot's own error
could.

Hand-written (numpy + scipy's cKDTree) because the scale term about the camera centre, the caps and
the refusal reasons are what matter here, and Open3D's ICP (rigid only, 1.1 GB install) has none of
them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from graspview.geometry.se3 import axis_angle_to_matrix, make_pose, orthonormalize
from graspview.pointcloud.filters import voxel_downsample
from graspview.pointcloud.normals import estimate_normals

__all__ = ["ReferenceCloud", "RefineConfig", "RefineResult", "refine_view"]

FloatArray = NDArray[np.float64]

STATUSES = ("converged", "capped", "not_converged", "too_few_points")


@dataclass(frozen=True)
class RefineConfig:
    """Priors, caps and robustness of :func:`refine_view` (metres, degrees; depth terms relative).

    ``prior_*``: one-sigma sizes of the expected correction (robot pose residuals: a fraction of a
    degree, a few millimetres; learned depth: a few percent). ``max_*``: beyond these the correction
    is refused. ``huber_m`` is also the residual scale the data term is weighted by.
    """

    max_iterations: int = 30
    sample_voxel_m: float = 0.004  # both clouds are voxel-thinned to this first
    max_source_points: int = 2000
    normal_neighbours: int = 12
    max_correspondence_m: float = 0.02
    final_correspondence_m: float = 0.006  # the gate shrinks to this as the fit converges
    huber_m: float = 0.002
    prior_rotation_deg: float = 0.5
    prior_translation_m: float = 0.003
    prior_depth_offset: float = 0.02
    prior_depth_tilt: float = 0.02  # per unit of normalised image coordinate
    max_rotation_deg: float = 3.0
    max_translation_m: float = 0.02
    max_depth_change: float = 0.05  # largest change of the depth factor inside the image
    estimate_depth: bool = True
    min_inliers: int = 150
    converged_step: float = 0.01  # largest update, in prior sigmas
    # The residuals of one view are strongly correlated (a learned model's depth error is a smooth
    # field), so thousands of correspondences carry the information of far fewer independent
    # ones: the data term counts as this many, or the priors would never matter.
    effective_correspondences: float = 100.0

    def __post_init__(self) -> None:
        positive = ("sample_voxel_m", "max_correspondence_m", "final_correspondence_m", "huber_m",
                    "prior_rotation_deg", "prior_translation_m", "prior_depth_offset",
                    "prior_depth_tilt", "max_rotation_deg", "max_translation_m",
                    "max_depth_change", "converged_step",
                    "effective_correspondences")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"RefineConfig.{name} must be positive, got {value}")
        if self.max_iterations < 1 or self.min_inliers < 3 or self.max_source_points < 3:
            raise ValueError("max_iterations, min_inliers and max_source_points must be positive")


@dataclass(frozen=True)
class RefineResult:
    """The refinement of one view and what became of it.

    ``status``: ``converged`` (applied), ``capped`` (it wanted more than the caps allow: not
    applied), ``not_converged`` (not applied) or ``too_few_points`` (no overlap: not applied).
    ``G`` (4x4 rigid, base frame) and ``depth_coeffs`` ``(a, b, c)`` describe the correction
    ``x' = G (c + (1 + a + b u + c v) (x - c))``; they are the identity and zeros unless
    ``applied``. ``rotation_deg``/``translation_m``/``depth_change`` are the sizes of the correction
    that was found (applied or not): the translation is that of the view's centroid, the depth
    change the largest change of the depth factor over the view's points.
    ``rmse_before_m``/``rmse_after_m`` are point-to-plane residuals over the final inliers.
    """

    status: str
    G: FloatArray
    depth_coeffs: tuple[float, float, float]
    iterations: int
    inliers: int
    rotation_deg: float
    translation_m: float
    depth_change: float
    rmse_before_m: float
    rmse_after_m: float
    reason: str = ""

    @property
    def applied(self) -> bool:
        return self.status == "converged"

    def depth_factor(self, K: ArrayLike, hw: tuple[int, int]) -> FloatArray:
        """(H, W) factor the view's depth image (intrinsics ``K``) is multiplied by."""
        A = np.asarray(K, dtype=np.float64)
        H, W = hw
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        yn = (v - A[1, 2]) / A[1, 1]
        xn = (u - A[0, 2] - A[0, 1] * yn) / A[0, 0]
        a, b, c = self.depth_coeffs
        return 1.0 + a + b * xn + c * yn

    def corrected_pose(self, T_base_cam: ArrayLike) -> FloatArray:
        """The view's corrected pose (its depth is also multiplied by :meth:`depth_factor`)."""
        return self.G @ np.asarray(T_base_cam, dtype=np.float64)

    def apply(self, points_base: ArrayLike, T_base_cam: ArrayLike) -> FloatArray:
        """The corrected points of the view whose pose is ``T_base_cam`` (identity if not
        applied)."""
        P = np.asarray(points_base, dtype=np.float64)
        T = np.asarray(T_base_cam, dtype=np.float64)
        f = _depth_factor_at(P, T, self.depth_coeffs)
        c = T[:3, 3]
        scaled = c + f[:, None] * (P - c)
        return scaled @ self.G[:3, :3].T + self.G[:3, 3]

    def to_dict(self) -> dict[str, object]:
        return {
            "status": self.status,
            "applied": self.applied,
            "iterations": self.iterations,
            "inliers": self.inliers,
            "rotation_deg": round(self.rotation_deg, 4),
            "translation_mm": round(1e3 * self.translation_m, 3),
            "depth_change_pct": round(100 * self.depth_change, 4),
            "rmse_before_mm": round(1e3 * self.rmse_before_m, 3),
            "rmse_after_mm": round(1e3 * self.rmse_after_m, 3),
            "reason": self.reason,
        }


def _normalised_coords(P: FloatArray, T_base_cam: FloatArray) -> tuple[FloatArray, FloatArray]:
    cam = (P - T_base_cam[:3, 3]) @ T_base_cam[:3, :3]
    z = np.where(np.abs(cam[:, 2]) > 1e-9, cam[:, 2], 1e-9)
    return cam[:, 0] / z, cam[:, 1] / z


def _depth_factor_at(
    P: FloatArray, T_base_cam: FloatArray, coeffs: tuple[float, float, float]
) -> FloatArray:
    xn, yn = _normalised_coords(P, T_base_cam)
    return 1.0 + coeffs[0] + coeffs[1] * xn + coeffs[2] * yn


def _identity_result(status: str, reason: str, **sizes: float) -> RefineResult:
    values = {"rotation_deg": 0.0, "translation_m": 0.0, "depth_change": 0.0,
              "rmse_before_m": math.nan, "rmse_after_m": math.nan, **sizes}  # fmt: skip
    iterations = int(values.pop("iterations", 0))
    inliers = int(values.pop("inliers", 0))
    return RefineResult(
        status, np.eye(4), (0.0, 0.0, 0.0), iterations, inliers, reason=reason, **values
    )


def _thin(points: FloatArray, voxel: float, cap: int, rng: np.random.Generator) -> FloatArray:
    if len(points) > 20 * cap:
        # A random subset first: voxel-thinning a whole 500k-point view costs more than the ICP.
        points = points[np.sort(rng.choice(len(points), 20 * cap, replace=False))]
    P = voxel_downsample(points, voxel).points if len(points) else points
    if len(P) > cap:
        P = P[np.sort(rng.choice(len(P), cap, replace=False))]
    return P


@dataclass(frozen=True, eq=False)
class ReferenceCloud:
    """The cloud views are aligned to, thinned, with normals and a k-d tree (built once, used for
    every view)."""

    points: FloatArray
    normals: FloatArray
    tree: cKDTree

    @classmethod
    def build(
        cls, points_base: ArrayLike, config: RefineConfig | None = None, *, seed: int = 0
    ) -> ReferenceCloud:
        cfg = config or RefineConfig()
        P = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
        P = _thin(P[np.isfinite(P).all(axis=1)], cfg.sample_voxel_m, 4 * cfg.max_source_points,
                  np.random.default_rng(seed))  # fmt: skip
        normals = estimate_normals(P, cfg.normal_neighbours) if len(P) >= 3 else np.zeros((0, 3))
        return cls(P, normals, cKDTree(P) if len(P) else cKDTree(np.zeros((1, 3))))


def _rotation_vector(R: FloatArray) -> FloatArray:
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0)))
    if angle < 1e-12:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (angle / (2.0 * math.sin(angle)))


@dataclass(frozen=True, eq=False)
class _View:
    """The thinned view as the fit moves it: its points, the camera centre its depth scales about,
    the centroid its rotation pivots on, each point's ray from the camera and image coordinates."""

    src: FloatArray
    cam: FloatArray
    centroid: FloatArray
    ray: FloatArray
    xn: FloatArray
    yn: FloatArray

    @classmethod
    def of(cls, src: FloatArray, T: FloatArray) -> _View:
        """The view of the points ``src`` seen by the camera at ``T``."""
        cam = T[:3, 3]
        centroid = src.mean(axis=0)
        xn, yn = _normalised_coords(src, T)
        return cls(src, cam, centroid, src - cam, xn, yn)

    def placed(self, c: _Correction) -> tuple[FloatArray, FloatArray]:
        """Each point's depth factor and its place under the correction ``c``."""
        depth = c.depth
        f = 1.0 + depth[0] + depth[1] * self.xn + depth[2] * self.yn
        x = (self.cam + f[:, None] * self.ray - self.centroid) @ c.R.T + self.centroid + c.t
        return f, x


@dataclass(frozen=True, eq=False)
class _Correction:
    """The accumulated correction x' = R (cam + f (x - cam) - centroid) + centroid + t, with
    ``depth`` the coefficients (a, b, c) of f."""

    R: FloatArray
    t: FloatArray
    depth: FloatArray


@dataclass(frozen=True, eq=False)
class _Matches:
    """The view's points within the gate: which (``ok``), where they are (``x``), the normals
    ``n`` of their reference points and the point-to-plane residuals ``r``."""

    ok: NDArray[np.bool_]
    x: FloatArray
    n: FloatArray
    r: FloatArray


@dataclass(frozen=True, eq=False)
class _Fit:
    """Where the iterations ended: the correction, the final gate, the rmse and inliers of the last
    iteration, whether it converged, and the iterations run."""

    correction: _Correction
    gate: float
    rmse: float
    inliers: int
    converged: bool
    iterations: int


def _prior_sigmas(cfg: RefineConfig) -> FloatArray:
    """One-sigma sizes of the estimated parameters (rotation, translation, depth terms)."""
    n_params = 9 if cfg.estimate_depth else 6
    return np.array(
        [math.radians(cfg.prior_rotation_deg)] * 3
        + [cfg.prior_translation_m] * 3
        + [cfg.prior_depth_offset, cfg.prior_depth_tilt, cfg.prior_depth_tilt]
    )[:n_params]


def _normal_equations(
    view: _View, m: _Matches, c: _Correction, prior: FloatArray, cfg: RefineConfig
) -> tuple[FloatArray, FloatArray]:
    """The Huber-weighted Gauss-Newton system ``A delta = b`` of the matches, priors included."""
    n_in, n_params = len(m.r), len(prior)
    w = np.where(np.abs(m.r) <= cfg.huber_m, 1.0, cfg.huber_m / np.maximum(np.abs(m.r), 1e-12))
    J = np.empty((n_in, n_params))
    J[:, 0:3] = np.cross(m.x - view.centroid - c.t, m.n)
    J[:, 3:6] = m.n
    if cfg.estimate_depth:
        along = np.sum(m.n * (view.ray[m.ok] @ c.R.T), axis=1)
        J[:, 6] = along
        J[:, 7] = along * view.xn[m.ok]
        J[:, 8] = along * view.yn[m.ok]
    theta = np.concatenate([_rotation_vector(c.R), c.t, c.depth])[:n_params]
    inv_var = 1.0 / cfg.huber_m**2
    data_weight = inv_var * min(1.0, cfg.effective_correspondences / n_in)
    Jw = J * (w * data_weight)[:, None]
    A = Jw.T @ J + prior
    b = -Jw.T @ m.r - prior @ theta
    return A, b


def _updated(c: _Correction, delta: NDArray[np.floating], estimate_depth: bool) -> _Correction:
    """The correction after the Gauss-Newton step ``delta``."""
    omega, dt = delta[0:3], delta[3:6]
    angle = float(np.linalg.norm(omega))
    dR = np.eye(3) if angle < 1e-12 else axis_angle_to_matrix(omega / angle, angle)
    # Compose: new x' = dR (x' - centroid - t) + centroid + t + dt
    depth = c.depth + delta[6:9] if estimate_depth else c.depth
    return _Correction(orthonormalize(dR @ c.R), c.t + dt, depth)


def _iterate(
    view: _View, reference: ReferenceCloud, sigma: FloatArray, cfg: RefineConfig
) -> _Fit | RefineResult:
    """Gauss-Newton from no correction with a shrinking gate; a refusal when overlap runs out."""
    prior = np.diag(1.0 / sigma**2)
    c = _Correction(np.eye(3), np.zeros(3), np.zeros(3))
    gate = cfg.max_correspondence_m
    rmse = math.nan
    n_in = 0
    converged = False
    it = 0
    for it in range(1, cfg.max_iterations + 1):
        x = view.placed(c)[1]
        dist, idx = reference.tree.query(x, distance_upper_bound=gate)
        ok = np.isfinite(dist)
        n_in = int(ok.sum())
        if n_in < cfg.min_inliers:
            return _identity_result(
                "too_few_points",
                f"{n_in} correspondences within {gate * 1000:.0f} mm (need {cfg.min_inliers})",
                iterations=it,
                inliers=n_in,
            )
        xi, yi, ni = x[ok], reference.points[idx[ok]], reference.normals[idx[ok]]
        m = _Matches(ok, xi, ni, np.sum(ni * (xi - yi), axis=1))
        rmse = float(np.sqrt(np.mean(m.r**2)))
        A, b = _normal_equations(view, m, c, prior, cfg)
        try:
            delta = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            break
        c = _updated(c, delta, cfg.estimate_depth)
        small = float(np.max(np.abs(delta) / sigma)) < cfg.converged_step
        if small and gate <= cfg.final_correspondence_m + 1e-12:
            converged = True
            break
        gate = max(cfg.final_correspondence_m, 0.7 * gate)
    return _Fit(c, gate, rmse, n_in, converged, it)


def _rmse_before(view: _View, reference: ReferenceCloud, gate: float) -> float:
    """The residual of the uncorrected placement, over the same gate the fit ended with."""
    ref, normals, src = reference.points, reference.normals, view.src
    rmse_before = math.nan
    d0, i0 = reference.tree.query(src, distance_upper_bound=gate)
    ok0 = np.isfinite(d0)
    if ok0.any():
        r0 = np.sum(normals[i0[ok0]] * (src[ok0] - ref[i0[ok0]]), axis=1)
        rmse_before = float(np.sqrt(np.mean(r0**2)))
    return rmse_before


def _verdict(view: _View, fit: _Fit, rmse_before: float, cfg: RefineConfig) -> RefineResult:
    """The sizes of the correction found, and whether it is applied, capped or not converged."""
    c = fit.correction
    rotation_deg = math.degrees(float(np.linalg.norm(_rotation_vector(c.R))))
    f, x = view.placed(c)
    moved = x - view.src
    translation = float(np.linalg.norm(moved.mean(axis=0)))
    depth_change = float(np.max(np.abs(f - 1.0)))
    sizes = {
        "rotation_deg": rotation_deg,
        "translation_m": translation,
        "depth_change": depth_change,
        "rmse_before_m": rmse_before,
        "rmse_after_m": fit.rmse,
        "iterations": float(fit.iterations),
        "inliers": float(fit.inliers),
    }
    if not fit.converged:
        return _identity_result(
            "not_converged", f"no convergence in {cfg.max_iterations} iterations", **sizes
        )
    over = []
    if rotation_deg > cfg.max_rotation_deg:
        over.append(f"rotation {rotation_deg:.2f} > {cfg.max_rotation_deg} deg")
    if translation > cfg.max_translation_m:
        over.append(f"translation {translation * 1e3:.1f} > {cfg.max_translation_m * 1e3:.0f} mm")
    if depth_change > cfg.max_depth_change:
        over.append(f"depth change {100 * depth_change:.1f} % > {100 * cfg.max_depth_change:.0f} %")
    if over:
        return _identity_result("capped", "correction beyond its cap: " + ", ".join(over), **sizes)
    # x' = R (cam + f (x - cam)) + (centroid + t - R centroid)
    G = make_pose(c.R, view.centroid + c.t - c.R @ view.centroid)
    coeffs = (float(c.depth[0]), float(c.depth[1]), float(c.depth[2]))
    return RefineResult(
        "converged", G, coeffs, fit.iterations, fit.inliers, rotation_deg, translation,
        depth_change, rmse_before, fit.rmse, "",
    )  # fmt: skip


def refine_view(
    source_base: ArrayLike,
    reference: ReferenceCloud | ArrayLike,
    T_base_cam: ArrayLike,
    config: RefineConfig | None = None,
    *,
    seed: int = 0,
) -> RefineResult:
    """Align a view's points ``source_base`` (N, 3) to ``reference`` (a :class:`ReferenceCloud` or
    (M, 3) points), both metres in the base frame; ``T_base_cam``: the view's camera pose (the depth
    terms pivot about its centre and vary over its image).

    Point-to-plane Gauss-Newton with Huber weights, Gaussian priors on every parameter and a
    distance gate shrinking from ``max_correspondence_m`` to ``final_correspondence_m``. Never
    raises for a poor fit: the result's ``status`` says whether the correction may be applied.
    """
    cfg = config or RefineConfig()
    src_all = np.asarray(source_base, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(T_base_cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError("T_base_cam must be a finite 4x4 pose")
    if not isinstance(reference, ReferenceCloud):
        reference = ReferenceCloud.build(reference, cfg, seed=seed)
    src_all = src_all[np.isfinite(src_all).all(axis=1)]
    rng = np.random.default_rng(seed)
    src = _thin(src_all, cfg.sample_voxel_m, cfg.max_source_points, rng)
    ref = reference.points
    if len(src) < cfg.min_inliers or len(ref) < cfg.min_inliers:
        return _identity_result(
            "too_few_points", f"{len(src)} view and {len(ref)} reference points after thinning"
        )
    view = _View.of(src, T)
    fit = _iterate(view, reference, _prior_sigmas(cfg), cfg)
    if isinstance(fit, RefineResult):
        return fit
    return _verdict(view, fit, _rmse_before(view, reference, fit.gate), cfg)
