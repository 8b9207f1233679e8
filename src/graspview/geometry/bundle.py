"""Triangulation and a small bundle adjustment of posed pinhole cameras (numpy + scipy).

Used to correct robot camera poses from image matches before posed stereo (see
:mod:`graspview.perception.pose_refinement`): a few to a few dozen cameras, a few thousand points.
The cameras are ``T_base_cam`` (OpenCV camera pose in the base frame, metres); observations are
pixel positions ``uv`` of point ``obs_point[i]`` in camera ``obs_view[i]``.

Why hand-written: the problem is tiny and has the classic block structure (6 parameters per
camera, 3 per point), so Levenberg-Marquardt on the reduced camera system (Schur complement, the
points eliminated analytically) converges in a few dozen iterations and a fraction of a second;
``scipy.optimize.least_squares`` on the same sparse problem (measured here: 50 evaluations, 10 s,
no visible progress) has no Schur solver, and pycolmap / Ceres would be large compiled
dependencies for a ten-camera problem.

The robot's poses enter as a Gaussian prior on every free camera (``sigma_centre_m`` on the
camera centre, ``sigma_rotation_rad`` on the rotation): images fix the shape, the prior fixes the
gauge (the metric scale) and keeps cameras without matches where the robot put them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["BundleResult", "bundle_adjust", "reprojection_errors", "triangulate_tracks"]


def _world_to_cam(T_base_cam: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotations base -> camera (S, 3, 3) and camera centres in the base frame (S, 3)."""
    R = np.swapaxes(T_base_cam[:, :3, :3], 1, 2).copy()
    C = T_base_cam[:, :3, 3].copy()
    return R, C


def _poses(R: FloatArray, C: FloatArray) -> FloatArray:
    T = np.tile(np.eye(4), (len(R), 1, 1))
    T[:, :3, :3] = np.swapaxes(R, 1, 2)
    T[:, :3, 3] = C
    return T


def _project(
    K: FloatArray, R: FloatArray, C: FloatArray, X: FloatArray, v: IntArray, p: IntArray
) -> tuple[FloatArray, FloatArray]:
    """Pixels (N, 2) and camera-frame points (N, 3) of observations (view v, point p)."""
    Xc = np.einsum("nij,nj->ni", R[v], X[p] - C[v])
    q = np.einsum("nij,nj->ni", K[v], Xc)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = q[:, :2] / q[:, 2:3]
    return uv, Xc


def reprojection_errors(
    K: FloatArray,
    T_base_cam: FloatArray,
    points_base: FloatArray,
    obs_view: IntArray,
    obs_point: IntArray,
    obs_uv: FloatArray,
) -> FloatArray:
    """Pixel distance (N,) between each observation and its point's projection (inf behind)."""
    R, C = _world_to_cam(np.asarray(T_base_cam, dtype=np.float64))
    uv, Xc = _project(np.asarray(K, np.float64), R, C, points_base, obs_view, obs_point)
    err = np.linalg.norm(uv - obs_uv, axis=1)
    return np.where(Xc[:, 2] > 1e-6, err, np.inf)


def triangulate_tracks(
    K: FloatArray,
    T_base_cam: FloatArray,
    obs_view: IntArray,
    obs_point: IntArray,
    obs_uv: FloatArray,
    n_points: int,
) -> FloatArray:
    """Linear (DLT) triangulation of every point from all its observations, (P, 3) base frame.

    Each observation adds the two rows ``u P_3 - P_1``, ``v P_3 - P_2`` (rows normalised); the
    point is the smallest eigenvector of the summed ``A^T A``, one batched ``eigh`` for all.
    """
    K = np.asarray(K, np.float64)
    R, C = _world_to_cam(np.asarray(T_base_cam, dtype=np.float64))
    t = -np.einsum("sij,sj->si", R, C)
    P = np.einsum("sij,sjk->sik", K, np.concatenate([R, t[..., None]], axis=2))
    Pv = P[obs_view]
    rows = np.stack(
        [obs_uv[:, 0:1] * Pv[:, 2] - Pv[:, 0], obs_uv[:, 1:2] * Pv[:, 2] - Pv[:, 1]], axis=1
    )
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    AtA = np.zeros((n_points, 4, 4))
    np.add.at(AtA, obs_point, np.einsum("nri,nrj->nij", rows, rows))
    _, vecs = np.linalg.eigh(AtA)
    Xh = vecs[:, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = Xh[:, :3] / Xh[:, 3:4]
    return np.where(np.isfinite(X), X, 0.0)


@dataclass(frozen=True)
class BundleResult:
    """Adjusted cameras, points and intrinsics ``K`` (S, 3, 3; the given ones unless refined);
    ``errors_px`` (N,) per observation after adjustment, ``cost`` the robust cost before and
    after, ``iterations`` the accepted steps; ``image_information``: what the images alone
    determine of the stacked corrections (the order of ``extra_prior``)."""

    T_base_cam: FloatArray
    points_base: FloatArray
    errors_px: FloatArray
    cost: tuple[float, float]
    iterations: int
    K: FloatArray
    image_information: FloatArray | None = None


def _skew(v: FloatArray) -> FloatArray:
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def _scaled(K: FloatArray, focal_scale: float, shift: FloatArray | None = None) -> FloatArray:
    out = K.copy()
    out[:, 0, :2] *= focal_scale
    out[:, 1, 1] *= focal_scale
    if shift is not None:
        out[:, :2, 2] += shift
    return out


def _linearise(
    K0: FloatArray,
    K: FloatArray,
    R: FloatArray,
    C: FloatArray,
    X: FloatArray,
    obs_view: IntArray,
    obs_point: IntArray,
    obs_uv: FloatArray,
    h2: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Residuals (N, 2), Cauchy IRLS weights (N,), and the Jacobians of each observation with
    respect to its 9 parameters (N, 2, 9: camera rotation, centre, focal scale, principal point
    shift) and to its point (N, 2, 3)."""
    N = len(obs_view)
    uv, Xc = _project(K, R, C, X, obs_view, obs_point)
    r = uv - obs_uv
    w = 1.0 / (1.0 + np.sum(r * r, axis=1) / h2)
    z = np.where(np.abs(Xc[:, 2]) > 1e-9, Xc[:, 2], 1e-9)
    Kv = K[obs_view]
    J_pi = np.zeros((N, 2, 3))
    J_pi[:, 0, 0] = Kv[:, 0, 0] / z
    J_pi[:, 0, 1] = Kv[:, 0, 1] / z
    J_pi[:, 0, 2] = -(Kv[:, 0, 0] * Xc[:, 0] + Kv[:, 0, 1] * Xc[:, 1]) / z**2
    J_pi[:, 1, 1] = Kv[:, 1, 1] / z
    J_pi[:, 1, 2] = -Kv[:, 1, 1] * Xc[:, 1] / z**2
    J_point = np.einsum("nij,njk->nik", J_pi, R[obs_view])
    J_par = np.zeros((N, 2, 9))
    J_par[:, :, :3] = -np.einsum("nij,njk->nik", J_pi, _skew(Xc))
    J_par[:, :, 3:6] = -J_point
    K0v = K0[obs_view]
    J_par[:, 0, 6] = (K0v[:, 0, 0] * Xc[:, 0] + K0v[:, 0, 1] * Xc[:, 1]) / z
    J_par[:, 1, 6] = K0v[:, 1, 1] * Xc[:, 1] / z
    J_par[:, 0, 7] = 1.0
    J_par[:, 1, 8] = 1.0
    return r, w, J_par, J_point


def _reduced(
    r: FloatArray,
    w: FloatArray,
    J_par: FloatArray,
    J_point: FloatArray,
    obs_point: IntArray,
    cols: IntArray,
    pairs: tuple[IntArray, IntArray],
    M: int,
    P: int,
    lam: float = 0.0,
    H_extra: FloatArray | None = None,
    g_extra: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The reduced camera system: points eliminated by the Schur complement, ``lam`` the
    Levenberg-Marquardt damping of both blocks, ``H_extra`` / ``g_extra`` (M + 1) the priors.
    Returns ``(A, b, H_pp_inv, B_cp, g_p)`` (A and b of size M + 1; index M collects what is
    held fixed)."""
    wr = w[:, None] * r
    B_cc = np.einsum("nki,n,nkj->nij", J_par, w, J_par)
    B_cp = np.einsum("nki,n,nkj->nij", J_par, w, J_point)
    H_pp = np.zeros((P, 3, 3))
    np.add.at(H_pp, obs_point, np.einsum("nki,n,nkj->nij", J_point, w, J_point))
    g_p = np.zeros((P, 3))
    np.add.at(g_p, obs_point, np.einsum("nki,nk->ni", J_point, wr))
    H = np.zeros((M + 1, M + 1))
    np.add.at(H, (cols[:, :, None], cols[:, None, :]), B_cc)
    g = np.zeros(M + 1)
    np.add.at(g, cols, np.einsum("nki,nk->ni", J_par, wr))
    if H_extra is not None:
        H += H_extra
    if g_extra is not None:
        g += g_extra
    diag_p = np.einsum("nii->ni", H_pp)
    H_pp_inv = np.linalg.inv(H_pp + (lam * diag_p + 1e-9)[:, :, None] * np.eye(3))
    E = np.einsum("nij,njk->nik", B_cp, H_pp_inv[obs_point])
    A = H + lam * np.diag(np.diag(H))
    p1, p2 = pairs
    np.add.at(
        A, (cols[p1][:, :, None], cols[p2][:, None, :]), -np.einsum("nij,nkj->nik", E[p1], B_cp[p2])
    )
    b = g.copy()
    np.add.at(b, cols, -np.einsum("nij,nj->ni", E, g_p[obs_point]))
    return A, b, H_pp_inv, B_cp, g_p


@dataclass(frozen=True, eq=False)
class _Layout:
    """Where the refined parameters sit in the reduced system: 6 per free camera (rotation,
    centre), then the refined shared intrinsics; index ``M`` collects what is held fixed."""

    free: NDArray[np.bool_]  # (S,) the cameras that move
    index: IntArray  # (S,) a free camera's rank among the free ones
    nc: int  # free cameras
    active: NDArray[np.bool_]  # (3,) refined intrinsics: focal scale, principal shift x, y
    n_intr: int
    M: int  # reduced parameters
    cols: IntArray  # (N, 9) the column each observation's 9 parameters land in
    pairs: tuple[IntArray, IntArray]  # observations of the same point, pairwise


def _point_pairs(obs_point: IntArray) -> tuple[IntArray, IntArray]:
    """Every ordered pair of observations of the same point (the Schur complement's blocks)."""
    order = np.argsort(obs_point, kind="stable")
    sorted_p = obs_point[order]
    bounds = np.flatnonzero(np.r_[True, sorted_p[1:] != sorted_p[:-1], True])
    first, second = [], []
    for a in range(len(bounds) - 1):
        idx = order[bounds[a] : bounds[a + 1]]
        g1, g2 = np.meshgrid(idx, idx, indexing="ij")
        first.append(g1.ravel())
        second.append(g2.ravel())
    pair1 = np.concatenate(first) if first else np.zeros(0, np.int64)
    pair2 = np.concatenate(second) if second else np.zeros(0, np.int64)
    return pair1, pair2


def _layout(
    S: int,
    fixed: Sequence[int],
    active: NDArray[np.bool_],
    obs_view: IntArray,
    obs_point: IntArray,
) -> _Layout:
    """The reduced system's layout for ``S`` cameras, those in ``fixed`` held where they are."""
    N = len(obs_view)
    free = np.ones(S, bool)
    free[list(fixed)] = False
    index = -np.ones(S, np.int64)
    index[free] = np.arange(int(free.sum()))
    nc = int(free.sum())
    n_intr = int(active.sum())
    M = 6 * nc + n_intr  # reduced parameters; index M collects what is held fixed
    # Columns of the reduced system each observation's 9 parameters (its camera, the shared
    # intrinsics) land in.
    cols = np.full((N, 9), M, np.int64)
    moving = free[obs_view]
    cols[moving, :6] = 6 * index[obs_view[moving], None] + np.arange(6)
    cols[:, 6 + np.flatnonzero(active)] = 6 * nc + np.arange(n_intr)
    return _Layout(free, index, nc, active, n_intr, M, cols, _point_pairs(obs_point))


@dataclass(frozen=True, eq=False)
class _Estimate:
    """One estimate: rotations base -> camera ``R`` (S, 3, 3), camera centres ``C`` (S, 3),
    points ``X`` (P, 3) and the shared intrinsics ``intr`` (focal scale, principal shift x, y)."""

    R: FloatArray
    C: FloatArray
    X: FloatArray
    intr: FloatArray


@dataclass(frozen=True, eq=False)
class _Problem:
    """What one adjustment holds fixed: the given cameras and intrinsics, the observations, the
    priors and the layout."""

    K0: FloatArray
    R0: FloatArray
    C0: FloatArray
    obs_view: IntArray
    obs_point: IntArray
    obs_uv: FloatArray
    h2: float  # squared Cauchy scale
    sigma_centre_m: float
    sigma_rotation_rad: float
    sig_intr: FloatArray  # (3,) prior sigmas of the intrinsics, 0 where not refined
    extra_prior: FloatArray | None
    layout: _Layout

    def priors(self, R: FloatArray, C: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Every camera's rotation and centre change from its given pose, in prior sigmas."""
        rot = Rotation.from_matrix(R @ np.swapaxes(self.R0, 1, 2)).as_rotvec()
        return rot / self.sigma_rotation_rad, (C - self.C0) / self.sigma_centre_m

    def intrinsics(self, intr: FloatArray) -> FloatArray:
        """The cameras' intrinsics (S, 3, 3) under the shared intrinsics ``intr``."""
        return _scaled(self.K0, float(intr[0]), intr[1:])

    def correction(self, e: _Estimate) -> FloatArray:
        """The stacked corrections ``extra_prior`` is an information matrix on."""
        rot = Rotation.from_matrix(e.R @ np.swapaxes(self.R0, 1, 2)).as_rotvec()
        cams = np.concatenate([rot, e.C - self.C0], axis=1)[self.layout.free].ravel()
        return np.concatenate([cams, (e.intr - np.array([1.0, 0.0, 0.0]))[self.layout.active]])

    def cost(self, e: _Estimate) -> float:
        """The robust reprojection cost plus every prior's."""
        free, active, h2 = self.layout.free, self.layout.active, self.h2
        uv, Xc = _project(self.intrinsics(e.intr), e.R, e.C, e.X, self.obs_view, self.obs_point)
        e2 = np.sum((uv - self.obs_uv) ** 2, axis=1)
        rho = 0.5 * h2 * np.log1p(e2 / h2)
        rho = np.where((Xc[:, 2] > 1e-6) & np.isfinite(rho), rho, 1e12)
        pr, pc = self.priors(e.R, e.C)
        total = rho.sum() + 0.5 * np.sum(pr[free] ** 2) + 0.5 * np.sum(pc[free] ** 2)
        dev = (e.intr - np.array([1.0, 0.0, 0.0]))[active] / self.sig_intr[active]
        total += 0.5 * np.sum(dev**2)
        if self.extra_prior is not None:
            delta = self.correction(e)
            total += 0.5 * float(delta @ self.extra_prior @ delta)
        return float(total)

    def linearise(
        self, e: _Estimate, K: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:func:`_linearise` at the estimate ``e`` with intrinsics ``K``."""
        return _linearise(
            self.K0, K, e.R, e.C, e.X, self.obs_view, self.obs_point, self.obs_uv, self.h2
        )


def _prior_system(pb: _Problem, e: _Estimate) -> tuple[FloatArray, FloatArray]:
    """The priors' Hessian and gradient in the reduced system (size M + 1) at the estimate."""
    lay = pb.layout
    M, nc = lay.M, lay.nc
    H_prior = np.zeros((M + 1, M + 1))
    g_prior = np.zeros(M + 1)
    pr, pc = pb.priors(e.R, e.C)
    for v in np.flatnonzero(lay.free):
        i = 6 * lay.index[v]
        H_prior[i : i + 3, i : i + 3] += np.eye(3) / pb.sigma_rotation_rad**2
        H_prior[i + 3 : i + 6, i + 3 : i + 6] += np.eye(3) / pb.sigma_centre_m**2
        g_prior[i : i + 3] += pr[v] / pb.sigma_rotation_rad
        g_prior[i + 3 : i + 6] += pc[v] / pb.sigma_centre_m
    for j, k in enumerate(np.flatnonzero(lay.active)):
        H_prior[6 * nc + j, 6 * nc + j] += 1.0 / pb.sig_intr[k] ** 2
        g_prior[6 * nc + j] += (e.intr[k] - (1.0 if k == 0 else 0.0)) / pb.sig_intr[k] ** 2
    if pb.extra_prior is not None:
        H_prior[:M, :M] += pb.extra_prior
        g_prior[:M] += pb.extra_prior @ pb.correction(e)
    return H_prior, g_prior


def _damped_step(
    pb: _Problem,
    e: _Estimate,
    linear: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    prior: tuple[FloatArray, FloatArray],
    lam: float,
) -> _Estimate:
    """The estimate one Levenberg-Marquardt step (damping ``lam``) away from ``e``."""
    lay = pb.layout
    M, nc, cols, obs_point = lay.M, lay.nc, lay.cols, pb.obs_point
    r, w, J_par, J_point = linear
    A, b, H_pp_inv, B_cp, g_p = _reduced(
        r, w, J_par, J_point, obs_point, cols, lay.pairs, M, len(e.X), lam, prior[0], prior[1]
    )
    step = np.zeros(M + 1)
    if M:
        step[:M] = -np.linalg.solve(A[:M, :M], b[:M])
    rhs = g_p.copy()
    np.add.at(rhs, obs_point, np.einsum("nji,nj->ni", B_cp, step[cols]))
    dX = -np.einsum("nij,nj->ni", H_pp_inv, rhs)
    cam_step = np.zeros((len(pb.R0), 6))
    cam_step[lay.free] = step[: 6 * nc].reshape(nc, 6)
    R_new = Rotation.from_rotvec(cam_step[:, :3]).as_matrix() @ e.R
    C_new, X_new = e.C + cam_step[:, 3:], e.X + dX
    intr_new = e.intr.copy()
    intr_new[lay.active] += step[6 * nc : 6 * nc + lay.n_intr]
    return _Estimate(R_new, C_new, X_new, intr_new)


@dataclass(frozen=True, eq=False)
class _Solved:
    """The adjusted estimate, the cost before and after, and the accepted steps."""

    estimate: _Estimate
    cost: tuple[float, float]
    iterations: int


def _levenberg_marquardt(
    pb: _Problem, e: _Estimate, max_iterations: int, rel_tol: float
) -> _Solved:
    """Damped Gauss-Newton steps from ``e`` until the cost stops falling by ``rel_tol``."""
    start = current = pb.cost(e)
    lam = 1e-3
    accepted = 0
    for _ in range(max_iterations):
        linear = pb.linearise(e, pb.intrinsics(e.intr))
        prior = _prior_system(pb, e)
        improved = False
        while lam < 1e8:
            trial = _damped_step(pb, e, linear, prior, lam)
            new = pb.cost(trial)
            if new < current:
                done = (current - new) <= rel_tol * current
                e, current = trial, new
                lam = max(lam / 3.0, 1e-9)
                accepted += 1
                improved = not done
                break
            lam *= 4.0
        if not improved:
            break
    return _Solved(e, (start, current), accepted)


def bundle_adjust(
    K: FloatArray,
    T_base_cam: FloatArray,
    points_base: FloatArray,
    obs_view: IntArray,
    obs_point: IntArray,
    obs_uv: FloatArray,
    *,
    fixed: Sequence[int] = (0,),
    sigma_centre_m: float = 0.003,
    sigma_rotation_rad: float = np.radians(1.0),
    sigma_focal: float | None = None,
    sigma_principal_px: float | None = None,
    extra_prior: FloatArray | None = None,
    robust_px: float = 2.0,
    max_iterations: int = 30,
    rel_tol: float = 1e-6,
) -> BundleResult:
    """Levenberg-Marquardt on reprojection error (Cauchy loss of scale ``robust_px``) plus the
    prior that every camera not in ``fixed`` stays near its given pose (see the module docstring).

    With ``sigma_focal`` one focal-length scale shared by all cameras (one physical camera) is
    refined too, with that prior on its relative change, and with ``sigma_principal_px`` one
    shift of the principal point (self-calibration, as SfM tools do). ``extra_prior`` is an
    information matrix on the stacked corrections (the F free cameras' rotation vector in radians
    and centre shift in metres, camera by camera, then the refined intrinsics: focal scale - 1,
    principal point shift in pixels) added to the diagonal priors.
    Camera updates are left rotations ``R <- exp(d) R`` of the base -> camera rotation and shifts
    of the centre; points are eliminated by the Schur complement each iteration.
    """
    K0 = np.asarray(K, np.float64)
    T0 = np.asarray(T_base_cam, np.float64)
    R0, C0 = _world_to_cam(T0)
    X = np.asarray(points_base, np.float64).copy()
    # Shared intrinsics: focal scale, principal point shift (x, y); which of them are refined.
    intr = np.array([1.0, 0.0, 0.0])
    sig_intr = np.array([sigma_focal or 0.0, sigma_principal_px or 0.0, sigma_principal_px or 0.0])
    layout = _layout(len(R0), fixed, sig_intr > 0, obs_view, obs_point)
    pb = _Problem(
        K0, R0, C0, obs_view, obs_point, obs_uv, float(robust_px) ** 2, sigma_centre_m,
        sigma_rotation_rad, sig_intr, extra_prior, layout,
    )  # fmt: skip
    solved = _levenberg_marquardt(
        pb, _Estimate(R0.copy(), C0.copy(), X, intr), max_iterations, rel_tol
    )
    e = solved.estimate
    T = _poses(e.R, e.C)
    K_out = pb.intrinsics(e.intr)
    errors = reprojection_errors(K_out, T, e.X, obs_view, obs_point, obs_uv)
    # What the images alone say about the reduced parameters at the solution (unit pixel noise).
    r, w, J_par, J_point = pb.linearise(e, K_out)
    A = _reduced(r, w, J_par, J_point, obs_point, layout.cols, layout.pairs, layout.M, len(e.X))[0]
    info = A[: layout.M, : layout.M]
    return BundleResult(T, e.X, errors, solved.cost, solved.iterations, K_out, info)
