"""Eye-in-hand calibration: solve ``T_ee_cam`` from flange poses and board poses, with residuals.

Input per view ``i``: ``T_base_ee[i]`` (flange pose from the robot's forward kinematics) and
``T_cam_board[i]`` (the calibration board seen by the wrist camera, e.g. ChArUco + PnP). The board
is fixed in the base frame, so for the true mount ``X = T_ee_cam`` every view implies the same
board pose ``T_base_board = T_base_ee[i] @ X @ T_cam_board[i]``. The spread of these implied poses
is the residual we report (translation in mm, rotation in degrees, and the spread of the board's
own points in mm, which weighs both by the board's size); with pixel observations also the
reprojection RMS of a single consensus board pose through every view.

Closed-form solvers are OpenCV's ``cv2.calibrateHandEye`` methods (Tsai-Lenz, Park-Martin,
Horaud, Andreff, Daniilidis). ``"reprojection"`` refines the best closed-form answer jointly with
the board pose by Levenberg-Marquardt on the corner reprojection errors (the maximum-likelihood
estimate when the kinematics are exact and the corner noise is Gaussian); it needs pixel data.

Solving is bounded (:class:`SolveBudget`): the refinement has an iteration cap, the whole solve a
wall-time budget, and the leave-one-out folds start their refinement from the full solution, so a
hopeless input (flange poses inverted, say) is answered in seconds and then refused by the quality
gate (:mod:`graspview.calibration.gate`) rather than ground on for minutes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.errors import DegenerateMotionError, GraspViewError
from graspview.geometry.se3 import check_pose, inv_pose, make_pose

FloatArray = NDArray[np.float64]

CLOSED_FORM_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
REFINED_METHOD = "reprojection"
DEFAULT_METHODS = (*CLOSED_FORM_METHODS, REFINED_METHOD)

MIN_VIEWS = 3
#: Relative motions that rotate less than this carry no rotation information.
MIN_MOTION_ROTATION_DEG = 2.0
#: RMS sine of the angle between the motion axes and their dominant axis below which all motions
#: count as rotations about parallel axes (the mount's translation along that axis is unobservable).
MIN_AXIS_SPREAD = math.sin(math.radians(2.0))


@dataclass(frozen=True)
class SolveBudget:
    """How much work :func:`solve_hand_eye` may do.

    max_iterations: Levenberg-Marquardt iterations of the full-data reprojection refinement.
    holdout_iterations: iterations of each leave-one-out fold's refinement, which starts from the
    full-data solution (one view fewer barely moves the optimum, so a few iterations converge).
    time_s: wall-time budget of the whole solve. When it runs out the refinement keeps its best
    iterate and the hold-out uses the folds finished so far; both are said in ``result.notes``.
    The caps are what bound the work; the time budget is a backstop for a very slow machine.
    """

    max_iterations: int = 100
    holdout_iterations: int = 20
    time_s: float = 20.0

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.holdout_iterations < 1:
            raise CalibrationError(
                f"iteration caps must be >= 1, got {self.max_iterations} / "
                f"{self.holdout_iterations}"
            )
        if not (math.isfinite(self.time_s) and self.time_s > 0):
            raise CalibrationError(f"the time budget must be > 0 s, got {self.time_s}")


class CalibrationError(GraspViewError, ValueError):
    """Calibration input or result is unusable; the message says why."""


class TooFewViewsError(CalibrationError):
    """Fewer views than a hand-eye solve needs."""


class InvalidPoseError(CalibrationError):
    """A pose is NaN/infinite, not rigid or of the wrong shape."""


class BoardNotDetectedError(CalibrationError):
    """The calibration board was not found (well enough) in an image."""


class BoardObservation(Protocol):
    """Pixel data of one view: board corners in the board frame and where they were seen."""

    @property
    def points_board(self) -> FloatArray: ...

    @property
    def corners_px(self) -> FloatArray: ...


@dataclass(frozen=True)
class HandEyeResiduals:
    """How consistently one ``T_ee_cam`` explains all views (see the module docstring).

    translation_*_mm / rotation_*_deg: spread of the implied ``T_base_board`` about their
    consensus. board_point_rms_mm: RMS distance of the board's points (its corners) between each
    view's implied board and the consensus. reprojection_rms_px: RMS corner reprojection error of
    the consensus board through ``T_base_ee[i] @ T_ee_cam`` (``None`` without pixel data).
    holdout_*: the same board-point / reprojection errors for each view predicted by the solution
    of the *other* views (leave-one-out, RMS over views; ``None`` with 3 views or no pixel data).
    """

    translation_rms_mm: float
    translation_max_mm: float
    rotation_rms_deg: float
    rotation_max_deg: float
    board_point_rms_mm: float
    reprojection_rms_px: float | None = None
    holdout_board_point_rms_mm: float | None = None
    holdout_reprojection_rms_px: float | None = None

    def as_dict(self) -> dict[str, float]:
        out = {
            "translation_rms_mm": self.translation_rms_mm,
            "translation_max_mm": self.translation_max_mm,
            "rotation_rms_deg": self.rotation_rms_deg,
            "rotation_max_deg": self.rotation_max_deg,
            "board_point_rms_mm": self.board_point_rms_mm,
        }
        for key in (
            "reprojection_rms_px",
            "holdout_board_point_rms_mm",
            "holdout_reprojection_rms_px",
        ):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


@dataclass(frozen=True)
class HandEyeEstimate:
    """One method's answer: the mount ``T_ee_cam``, the consensus board pose and residuals."""

    method: str
    T_ee_cam: FloatArray
    T_base_board: FloatArray
    residuals: HandEyeResiduals


@dataclass(frozen=True)
class HandEyeResult:
    """Every method's estimate, the chosen one and the methods that failed (with reasons).

    ``best_method`` predicts left-out views best: lowest hold-out reprojection RMS with pixel
    data, else lowest hold-out board-point RMS; with only 3 views, lowest board-point spread.
    holdout_folds: leave-one-out folds that were solved (``n_views`` unless a fold's other views
    were degenerate or the time budget ran out). notes: what the budget cut short, if anything.
    seconds: wall time of the solve.
    """

    estimates: tuple[HandEyeEstimate, ...]
    best_method: str
    n_views: int
    failures: Mapping[str, str] = field(default_factory=dict)
    holdout_folds: int = 0
    notes: tuple[str, ...] = ()
    seconds: float = 0.0

    @property
    def best(self) -> HandEyeEstimate:
        return self[self.best_method]

    def __getitem__(self, method: str) -> HandEyeEstimate:
        for est in self.estimates:
            if est.method == method:
                return est
        raise KeyError(
            f"no estimate for method {method!r}; have {[e.method for e in self.estimates]}"
        )

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(e.method for e in self.estimates)

    def table(self) -> str:
        """Plain-text side-by-side table of every method's residuals and mount translation.

        Columns: implied-board spread (translation mm, rotation deg, board points mm), corner
        reprojection px, and the hold-out (leave-one-out) board-point mm / reprojection px.
        """

        def num(value: float | None, width: int, digits: int) -> str:
            return f"{'-':>{width}}" if value is None else f"{value:>{width}.{digits}f}"

        head = f"{'method':<13}{'t rms mm':>9}{'t max mm':>9}{'R rms deg':>10}{'R max deg':>10}"
        head += f"{'board mm':>9}{'reproj px':>10}{'ho mm':>8}{'ho px':>8}"
        head += "   T_ee_cam translation (mm)"
        lines = [head]
        for e in self.estimates:
            r = e.residuals
            row = f"{e.method:<13}{r.translation_rms_mm:>9.3f}{r.translation_max_mm:>9.3f}"
            row += f"{r.rotation_rms_deg:>10.4f}{r.rotation_max_deg:>10.4f}"
            row += f"{r.board_point_rms_mm:>9.3f}{num(r.reprojection_rms_px, 10, 3)}"
            row += num(r.holdout_board_point_rms_mm, 8, 3) + num(
                r.holdout_reprojection_rms_px, 8, 3
            )
            t = e.T_ee_cam[:3, 3] * 1000.0
            row += f"   [{t[0]:8.2f} {t[1]:8.2f} {t[2]:8.2f}]"
            row += "  <- best" if e.method == self.best_method else ""
            lines.append(row)
        for method, reason in self.failures.items():
            lines.append(f"{method:<13}failed: {reason}")
        lines.extend(f"note: {note}" for note in self.notes)
        return "\n".join(lines)


def _rotation_angle_deg(R: FloatArray) -> FloatArray:
    """Rotation angle(s) of (..., 3, 3) rotations in degrees."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _rotvec(R: FloatArray) -> FloatArray:
    """Rotation vectors of (3, 3) or (N, 3, 3) rotations."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(R).as_rotvec(), dtype=np.float64)


def _exp_so3(w: FloatArray) -> FloatArray:
    """Rotation matrix of a rotation vector (Rodrigues). Written out: scipy's ``Rotation`` costs
    ~30x more per call, and the refinement calls this twice per residual evaluation."""
    theta = math.sqrt(float(w @ w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-8:
        return np.eye(3) + W
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / (theta * theta)
    return np.eye(3) + a * W + b * (W @ W)


def mean_rotation(Rs: FloatArray) -> FloatArray:
    """Chordal L2 mean of (N, 3, 3) rotations: the rotation nearest to their arithmetic mean."""
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return np.asarray(U @ D @ Vt, dtype=np.float64)


def _check_poses(poses: Sequence[ArrayLike] | ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InvalidPoseError(f"{name} must be a list of 4x4 poses, got shape {arr.shape}")
    for i, T in enumerate(arr):
        try:
            check_pose(T, f"{name}[{i}]")
        except ValueError as exc:
            raise InvalidPoseError(str(exc)) from exc
    return arr


def check_motion_diversity(T_base_ee: FloatArray) -> None:
    """Raise :class:`DegenerateMotionError` unless the flange rotates about >= 2 distinct axes.

    Uses every pair of views: the relative flange motions ``inv(T_i) @ T_j`` must include
    rotations of at least :data:`MIN_MOTION_ROTATION_DEG` whose axes are not all parallel.
    """
    _check_pair_rotations(_pair_rotations(T_base_ee)[2])


def _pair_rotations(T_base_ee: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray]:
    """``(i, j, w)``: for every pair ``i < j`` of views the rotation vector of ``R_i^T R_j``."""
    n = T_base_ee.shape[0]
    i, j = np.triu_indices(n, 1)
    R = T_base_ee[:, :3, :3]
    # One batched conversion: a Python loop over the n(n-1)/2 pairs cost ~0.25 s per call at 40
    # views, and the hold-out repeats the check in every fold.
    w = _rotvec(np.einsum("nji,njk->nik", R[i], R[j])).reshape(-1, 3)
    return i, j, w


def _check_pair_rotations(w: FloatArray) -> None:
    angles = np.linalg.norm(w, axis=1)
    max_angle = float(angles.max()) if angles.size else 0.0
    moving = np.degrees(angles) >= MIN_MOTION_ROTATION_DEG
    axes = w[moving] / angles[moving, None]
    if len(axes) < 2:
        raise DegenerateMotionError(
            f"the flange barely rotates between views (largest relative rotation "
            f"{math.degrees(max_angle):.2f} deg, need >= {MIN_MOTION_ROTATION_DEG} deg between "
            "several pairs): tilt the wrist about different axes"
        )
    s = np.linalg.svd(axes, compute_uv=False)
    spread = float(s[1] / math.sqrt(len(axes)))
    if spread < MIN_AXIS_SPREAD:
        raise DegenerateMotionError(
            f"all {len(axes)} relative flange rotations are about (nearly) parallel axes (RMS "
            f"deviation {math.degrees(math.asin(min(spread, 1.0))):.2f} deg): the mount is "
            "unobservable along that axis; rotate the wrist about at least two different axes"
        )


def implied_board_poses(
    T_base_ee: FloatArray, T_cam_board: FloatArray, T_ee_cam: FloatArray
) -> FloatArray:
    """(N, 4, 4) ``T_base_ee[i] @ T_ee_cam @ T_cam_board[i]``."""
    return np.einsum("nij,jk,nkl->nil", T_base_ee, T_ee_cam, T_cam_board)


def consensus_pose(Ts: FloatArray) -> FloatArray:
    """Mean pose of (N, 4, 4): chordal mean rotation and mean translation."""
    return make_pose(mean_rotation(Ts[:, :3, :3]), Ts[:, :3, 3].mean(axis=0))


def _reprojection_rms(
    T_base_ee: FloatArray,
    T_ee_cam: FloatArray,
    T_base_board: FloatArray,
    observations: Sequence[BoardObservation],
    K: FloatArray,
    dist: FloatArray | None,
) -> float:
    err = _reprojection_errors(T_base_ee, T_ee_cam, T_base_board, observations, K, dist)
    return float(np.sqrt(np.mean(err.reshape(-1, 2) ** 2) * 2.0))


class _Reprojection:
    """Corner reprojection errors of every view for a candidate ``(T_ee_cam, T_base_board)``.

    The views' corners are stacked once; each call moves them into the cameras with numpy and
    projects them with the pinhole model in numpy or, with distortion, in *one*
    ``cv2.projectPoints`` call (identity pose, so OpenCV's full distortion model applies). A
    per-view projection loop made each call ~15x slower, and the refinement calls this thousands
    of times.
    """

    def __init__(
        self,
        T_base_ee: FloatArray,
        observations: Sequence[BoardObservation],
        K: FloatArray,
        dist: FloatArray | None,
    ) -> None:
        if len(observations) != len(T_base_ee):
            raise CalibrationError(
                f"got {len(observations)} observations for {len(T_base_ee)} views"
            )
        pts = [np.asarray(o.points_board, dtype=np.float64).reshape(-1, 3) for o in observations]
        uv = [np.asarray(o.corners_px, dtype=np.float64).reshape(-1, 2) for o in observations]
        self.points_board = np.concatenate(pts)
        self.corners_px = np.concatenate(uv)
        self.view = np.repeat(np.arange(len(pts)), [len(p) for p in pts])
        self.T_ee_base = inv_pose(np.asarray(T_base_ee, dtype=np.float64))
        self.K = K
        self.dist = None if dist is None or not np.any(dist) else dist

    def __call__(self, T_ee_cam: FloatArray, T_base_board: FloatArray) -> FloatArray:
        T_cam_board = inv_pose(T_ee_cam) @ self.T_ee_base @ T_base_board
        T = T_cam_board[self.view]
        p_cam = np.einsum("nij,nj->ni", T[:, :3, :3], self.points_board) + T[:, :3, 3]
        if self.dist is None:
            uv = p_cam[:, :2] / p_cam[:, 2:3] * self.K[[0, 1], [0, 1]] + self.K[:2, 2]
            uv[:, 0] += self.K[0, 1] * p_cam[:, 1] / p_cam[:, 2]  # skew, 0 for most cameras
        else:
            import cv2

            zero = np.zeros(3)
            uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), zero, zero, self.K, self.dist)
        return np.asarray((uv.reshape(-1, 2) - self.corners_px).reshape(-1), dtype=np.float64)


def _reprojection_errors(
    T_base_ee: FloatArray,
    T_ee_cam: FloatArray,
    T_base_board: FloatArray,
    observations: Sequence[BoardObservation],
    K: FloatArray,
    dist: FloatArray | None,
) -> FloatArray:
    return _Reprojection(T_base_ee, observations, K, dist)(T_ee_cam, T_base_board)


def evaluate_mount(
    T_base_ee: FloatArray,
    T_cam_board: FloatArray,
    T_ee_cam: FloatArray,
    *,
    points_board: FloatArray,
    observations: Sequence[BoardObservation] | None = None,
    K: FloatArray | None = None,
    dist: FloatArray | None = None,
    T_base_board: FloatArray | None = None,
) -> tuple[FloatArray, HandEyeResiduals]:
    """Residuals of a candidate mount; returns ``(T_base_board, residuals)``.

    ``T_base_board``: the board pose to measure against (default: the consensus of the views).
    """
    implied = implied_board_poses(T_base_ee, T_cam_board, T_ee_cam)
    board = consensus_pose(implied) if T_base_board is None else T_base_board
    dt_mm = np.linalg.norm(implied[:, :3, 3] - board[:3, 3], axis=1) * 1000.0
    dR_deg = _rotation_angle_deg(np.einsum("ji,njk->nik", board[:3, :3], implied[:, :3, :3]))
    P = np.asarray(points_board, dtype=np.float64).reshape(-1, 3)
    P_views = np.einsum("nij,kj->nki", implied[:, :3, :3], P) + implied[:, None, :3, 3]
    P_ref = P @ board[:3, :3].T + board[:3, 3]
    board_mm = float(np.sqrt(np.mean(np.sum((P_views - P_ref) ** 2, axis=2)))) * 1000.0
    reproj = None
    if observations is not None and K is not None:
        reproj = _reprojection_rms(T_base_ee, T_ee_cam, board, observations, K, dist)
    res = HandEyeResiduals(
        translation_rms_mm=float(np.sqrt(np.mean(dt_mm**2))),
        translation_max_mm=float(dt_mm.max()),
        rotation_rms_deg=float(np.sqrt(np.mean(dR_deg**2))),
        rotation_max_deg=float(dR_deg.max()),
        board_point_rms_mm=board_mm,
        reprojection_rms_px=reproj,
    )
    return board, res


def _closed_form(method: str, T_base_ee: FloatArray, T_cam_board: FloatArray) -> FloatArray:
    import cv2

    codes = {
        "tsai": cv2.CALIB_HAND_EYE_TSAI,
        "park": cv2.CALIB_HAND_EYE_PARK,
        "horaud": cv2.CALIB_HAND_EYE_HORAUD,
        "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
        "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }
    # OpenCV names: gripper2base = T_base_ee, target2cam = T_cam_board, cam2gripper = T_ee_cam.
    R, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_base_ee],
        [T[:3, 3].reshape(3, 1) for T in T_base_ee],
        [T[:3, :3] for T in T_cam_board],
        [T[:3, 3].reshape(3, 1) for T in T_cam_board],
        method=codes[method],
    )
    X = make_pose(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).reshape(3))
    check_pose(X, f"T_ee_cam from {method}")
    return X


class _Stop(Exception):
    """Raised inside the optimiser to end it early; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class _Refined:
    T_ee_cam: FloatArray
    T_base_board: FloatArray
    iterations: int
    stopped: str | None  # None: converged; else why it stopped early


_N_PARAMS = 12
_FD_STEP = math.sqrt(np.finfo(np.float64).eps)


def _refine_reprojection(
    T_base_ee: FloatArray,
    X0: FloatArray,
    B0: FloatArray,
    observations: Sequence[BoardObservation],
    K: FloatArray,
    dist: FloatArray | None,
    *,
    max_iterations: int = 100,
    deadline: float = math.inf,
) -> _Refined:
    """Joint LM refinement of ``T_ee_cam`` and ``T_base_board`` on corner reprojection errors,
    at most ``max_iterations`` iterations and until ``deadline`` (``time.perf_counter()``);
    stopped early, it keeps the best iterate seen."""
    from scipy.optimize import least_squares

    errors = _Reprojection(T_base_ee, observations, K, dist)

    def unpack(p: FloatArray) -> tuple[FloatArray, FloatArray]:
        X = X0 @ make_pose(_exp_so3(p[0:3]), p[3:6])
        B = B0 @ make_pose(_exp_so3(p[6:9]), p[9:12])
        return X, B

    best: list[Any] = [math.inf, np.zeros(_N_PARAMS)]
    jacobians = [0]

    def fun(p: FloatArray) -> FloatArray:
        r = errors(*unpack(p))
        cost = float(r @ r)
        if cost < best[0]:
            best[0], best[1] = cost, p.copy()
        return r

    def jac(p: FloatArray) -> FloatArray:
        # Forward differences written here (not jac="2-point") so that one call = one LM
        # iteration whatever the SciPy version: max_nfev counts Jacobian evaluations in some
        # versions and not in others, so it cannot serve as an iteration cap.
        if jacobians[0] >= max_iterations:
            raise _Stop(f"iteration cap ({max_iterations})")
        if time.perf_counter() > deadline:
            raise _Stop("time budget")
        jacobians[0] += 1
        r0 = errors(*unpack(p))
        J = np.empty((r0.size, _N_PARAMS))
        for j in range(_N_PARAMS):
            q = p.copy()
            h = _FD_STEP * max(1.0, abs(q[j]))
            q[j] += h
            J[:, j] = (errors(*unpack(q)) - r0) / h
        return J

    try:
        sol = least_squares(fun, np.zeros(_N_PARAMS), jac=jac, method="lm", x_scale="jac")
        x = sol.x
        stopped = None if sol.status > 0 else "evaluation cap"
    except _Stop as stop:
        x, stopped = best[1], stop.reason
    if not np.all(np.isfinite(x)):
        raise CalibrationError("reprojection refinement diverged")
    X, B = unpack(x)
    return _Refined(X, B, jacobians[0], stopped)


def default_board_points(extent_m: float = 0.2) -> FloatArray:
    """Corners of an ``extent_m`` square board in its frame, for the board-point residual."""
    e = extent_m
    return np.array([[0, 0, 0], [e, 0, 0], [e, e, 0], [0, e, 0]], dtype=np.float64)


def solve_hand_eye(
    T_base_ee: Sequence[ArrayLike] | ArrayLike,
    T_cam_board: Sequence[ArrayLike] | ArrayLike,
    methods: Sequence[str] = DEFAULT_METHODS,
    *,
    points_board: ArrayLike | None = None,
    observations: Sequence[BoardObservation] | None = None,
    K: ArrayLike | None = None,
    dist: ArrayLike | None = None,
    budget: SolveBudget | None = None,
) -> HandEyeResult:
    """Solve the eye-in-hand mount ``T_ee_cam`` with each of ``methods``; see the module docstring.

    points_board: (M, 3) board points for the board-point residual (default: a 0.2 m square).
    observations + K (+ dist): per-view pixel data (e.g. :class:`CharucoDetection`) for the
    reprojection residual and the ``"reprojection"`` refinement (skipped, and listed in
    ``failures``, without them). budget: iteration caps and time budget (:class:`SolveBudget`).

    This only solves; whether the answer is good enough to use is the quality gate's call
    (:func:`graspview.calibration.gate.check_calibration`).

    Raises :class:`TooFewViewsError` (< 3 views), :class:`InvalidPoseError` (NaN or non-rigid
    pose, length mismatch), :class:`~graspview.errors.DegenerateMotionError` (no rotation /
    parallel axes) and :class:`CalibrationError` for unknown methods or when every method fails.
    """
    t0 = time.perf_counter()
    budget = budget or SolveBudget()
    ee, cb, extra = _checked_inputs(
        T_base_ee, T_cam_board, methods, points_board, observations, K, dist
    )
    deadline = t0 + budget.time_s
    notes: list[str] = []
    estimates, failures, stopped = _solve_all(
        ee, cb, methods, extra, max_iterations=budget.max_iterations, deadline=deadline
    )
    if stopped:
        notes.append(f"the reprojection refinement stopped at its {stopped}")
    n = int(ee.shape[0])
    folds = 0
    if n > MIN_VIEWS:
        estimates, folds, capped, cut = _with_holdout(
            ee, cb, methods, extra, estimates, budget, deadline
        )
        notes.extend(_holdout_notes(budget, n, folds, capped, cut))
    best = min(estimates, key=_selection_score)
    return HandEyeResult(
        tuple(estimates),
        best.method,
        n,
        failures,
        holdout_folds=folds,
        notes=tuple(notes),
        seconds=time.perf_counter() - t0,
    )


def _checked_inputs(
    T_base_ee: Sequence[ArrayLike] | ArrayLike,
    T_cam_board: Sequence[ArrayLike] | ArrayLike,
    methods: Sequence[str],
    points_board: ArrayLike | None,
    observations: Sequence[BoardObservation] | None,
    K: ArrayLike | None,
    dist: ArrayLike | None,
) -> tuple[FloatArray, FloatArray, dict[str, Any]]:
    """Check :func:`solve_hand_eye`'s inputs: the flange and board poses as arrays, and the
    residuals' board points and pixel data (``extra``: points_board, observations, K, dist)."""
    unknown = [m for m in methods if m not in DEFAULT_METHODS]
    if unknown or not methods:
        raise CalibrationError(f"unknown hand-eye methods {unknown}; choose from {DEFAULT_METHODS}")
    ee = _check_poses(T_base_ee, "T_base_ee")
    cb = _check_poses(T_cam_board, "T_cam_board")
    if ee.shape[0] != cb.shape[0]:
        raise InvalidPoseError(
            f"got {ee.shape[0]} flange poses but {cb.shape[0]} board poses; need one of each"
        )
    if ee.shape[0] < MIN_VIEWS:
        raise TooFewViewsError(
            f"hand-eye calibration needs at least {MIN_VIEWS} views, got {ee.shape[0]}"
        )
    check_motion_diversity(ee)
    P = default_board_points() if points_board is None else np.asarray(points_board, float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 1 or not np.all(np.isfinite(P)):
        raise CalibrationError(f"points_board must be finite (M, 3), got shape {P.shape}")
    Kc: FloatArray | None = None
    D: FloatArray | None = None
    if observations is not None:
        if K is None:
            raise CalibrationError("observations need the intrinsics K")
        if len(observations) != ee.shape[0]:
            raise CalibrationError(f"got {len(observations)} observations for {ee.shape[0]} views")
        from graspview.geometry.camera import check_intrinsics

        Kc = check_intrinsics(K)
        D = None if dist is None else np.asarray(dist, dtype=np.float64)
    extra: dict[str, Any] = {"points_board": P, "observations": observations, "K": Kc, "dist": D}
    return ee, cb, extra


def _holdout_notes(budget: SolveBudget, n: int, folds: int, capped: int, cut: bool) -> list[str]:
    """What the budget cut short in the hold-out: folds stopped at their cap, folds not run."""
    notes = []
    if capped:
        notes.append(
            f"{capped} of {folds} hold-out refinements stopped at their iteration cap "
            f"({budget.holdout_iterations})"
        )
    if cut:
        notes.append(
            f"the time budget ({budget.time_s:g} s) ran out after {folds} of {n} hold-out folds"
        )
    return notes


def _in_sample_score(e: HandEyeEstimate) -> float:
    px = e.residuals.reprojection_rms_px
    return px if px is not None else e.residuals.board_point_rms_mm


def _selection_score(e: HandEyeEstimate) -> float:
    # WHY hold-out: the refinement minimises the in-sample reprojection error, so that error always
    # prefers it, even when kinematic noise makes it worse than Tsai/Park (measured in the sim rig:
    # 0.05 deg joint noise, 3.5 mm vs 0.8 mm). Predicting each left-out view is fair to all methods.
    r = e.residuals
    for value in (r.holdout_reprojection_rms_px, r.holdout_board_point_rms_mm):
        if value is not None:
            return value
    return r.board_point_rms_mm


def _solve_all(
    ee: FloatArray,
    cb: FloatArray,
    methods: Sequence[str],
    extra: dict[str, Any],
    *,
    max_iterations: int,
    deadline: float,
    warm: HandEyeEstimate | None = None,
) -> tuple[list[HandEyeEstimate], dict[str, str], str | None]:
    """Every method's estimate, the failures, and why the refinement stopped early (or None).

    ``warm``: start the refinement there instead of at the best closed-form answer."""
    observations = extra["observations"]
    Kc, D = extra["K"], extra["dist"]
    estimates: list[HandEyeEstimate] = []
    failures: dict[str, str] = {}
    for method in methods:
        if method == REFINED_METHOD:
            continue
        try:
            X = _closed_form(method, ee, cb)
        except (ValueError, np.linalg.LinAlgError) as exc:
            failures[method] = str(exc)
            continue
        except Exception as exc:  # cv2.error is not a subclass of anything more specific
            failures[method] = f"{type(exc).__name__}: {exc}"
            continue
        board, res = evaluate_mount(ee, cb, X, **extra)
        estimates.append(HandEyeEstimate(method, X, board, res))
    if not estimates:
        raise CalibrationError(f"every hand-eye method failed: {failures}")
    stopped = None
    if REFINED_METHOD in methods:
        if observations is None or Kc is None:
            failures[REFINED_METHOD] = "needs pixel observations and K"
        else:
            start = warm or min(estimates, key=_in_sample_score)
            ref = _refine_reprojection(
                ee,
                start.T_ee_cam,
                start.T_base_board,
                observations,
                Kc,
                D,
                max_iterations=max_iterations,
                deadline=deadline,
            )
            stopped = ref.stopped
            _, res = evaluate_mount(ee, cb, ref.T_ee_cam, T_base_board=ref.T_base_board, **extra)
            estimates.append(HandEyeEstimate(REFINED_METHOD, ref.T_ee_cam, ref.T_base_board, res))
    return estimates, failures, stopped


def _with_holdout(
    ee: FloatArray,
    cb: FloatArray,
    methods: Sequence[str],
    extra: dict[str, Any],
    estimates: list[HandEyeEstimate],
    budget: SolveBudget,
    deadline: float,
) -> tuple[list[HandEyeEstimate], int, int, bool]:
    """Add leave-one-out residuals: solve without view ``k``, predict view ``k`` (board points in
    mm and, with pixel data, corner reprojection in px); RMS over the folds. A fold whose other
    views are degenerate is skipped for every method; a method failing in a fold scores inf.

    Each fold's refinement starts from the full-data refined solution (capped at
    ``budget.holdout_iterations``): the fold's optimum is close to it, so this converges in a few
    iterations where a cold start from the fold's closed-form answers took tens. Returns the
    estimates, the folds solved, how many of them stopped at the iteration cap and whether
    the time budget cut the folds short."""
    n = ee.shape[0]
    warm = next((e for e in estimates if e.method == REFINED_METHOD), None)
    sq_mm: dict[str, list[float]] = {e.method: [] for e in estimates}
    sq_px: dict[str, list[float]] = {e.method: [] for e in estimates}
    folds = capped = 0
    cut = False
    pairs = _pair_rotations(ee)  # once; each fold drops the pairs with view k
    for k in range(n):
        if time.perf_counter() > deadline:
            cut = True
            break
        solved = _solve_fold(k, ee, cb, methods, extra, pairs, budget, deadline, warm)
        if solved is None:
            continue
        fold, stopped = solved
        if stopped == "time budget":
            cut = True
            break
        folds += 1
        capped += stopped is not None
        _score_fold(k, fold, ee, cb, extra, sq_mm, sq_px)
    return _holdout_estimates(estimates, sq_mm, sq_px), folds, capped, cut


def _solve_fold(
    k: int,
    ee: FloatArray,
    cb: FloatArray,
    methods: Sequence[str],
    extra: dict[str, Any],
    pairs: tuple[NDArray[np.intp], NDArray[np.intp], FloatArray],
    budget: SolveBudget,
    deadline: float,
    warm: HandEyeEstimate | None,
) -> tuple[list[HandEyeEstimate], str | None] | None:
    """Every method solved without view ``k``, and why its refinement stopped early (or None);
    ``None`` when the other views are degenerate or every method fails."""
    observations = extra["observations"]
    pair_i, pair_j, pair_w = pairs
    keep = [i for i in range(ee.shape[0]) if i != k]
    sub_extra = dict(extra)
    if observations is not None:
        sub_extra["observations"] = [observations[i] for i in keep]
    try:
        _check_pair_rotations(pair_w[(pair_i != k) & (pair_j != k)])
        fold, _, stopped = _solve_all(
            ee[keep],
            cb[keep],
            methods,
            sub_extra,
            max_iterations=budget.holdout_iterations,
            deadline=deadline,
            warm=warm,
        )
    except (CalibrationError, DegenerateMotionError):
        return None
    return fold, stopped


def _score_fold(
    k: int,
    fold: list[HandEyeEstimate],
    ee: FloatArray,
    cb: FloatArray,
    extra: dict[str, Any],
    sq_mm: dict[str, list[float]],
    sq_px: dict[str, list[float]],
) -> None:
    """Append each method's squared errors predicting view ``k`` from ``fold`` to ``sq_mm`` and
    ``sq_px`` (inf for a method that failed in the fold)."""
    observations = extra["observations"]
    by_method = {e.method: e for e in fold}
    for method in sq_mm:
        e = by_method.get(method)
        if e is None:
            sq_mm[method].append(math.inf)
            sq_px[method].append(math.inf)
            continue
        _, r = evaluate_mount(
            ee[[k]],
            cb[[k]],
            e.T_ee_cam,
            points_board=extra["points_board"],
            T_base_board=e.T_base_board,
        )
        sq_mm[method].append(r.board_point_rms_mm**2)
        if observations is not None:
            px = _reprojection_rms(
                ee[[k]],
                e.T_ee_cam,
                e.T_base_board,
                [observations[k]],
                extra["K"],
                extra["dist"],
            )
            sq_px[method].append(px**2)


def _holdout_estimates(
    estimates: list[HandEyeEstimate],
    sq_mm: dict[str, list[float]],
    sq_px: dict[str, list[float]],
) -> list[HandEyeEstimate]:
    """``estimates`` with their hold-out residuals: the RMS over the folds (``None``: no fold)."""
    out = []
    for e in estimates:
        fold_mm = sq_mm[e.method]
        fold_px = sq_px[e.method]
        out.append(
            replace(
                e,
                residuals=replace(
                    e.residuals,
                    holdout_board_point_rms_mm=float(np.sqrt(np.mean(fold_mm)))
                    if fold_mm
                    else None,
                    holdout_reprojection_rms_px=float(np.sqrt(np.mean(fold_px)))
                    if fold_px
                    else None,
                ),
            )
        )
    return out


def pose_error(T_est: ArrayLike, T_true: ArrayLike) -> tuple[float, float]:
    """``(translation error mm, rotation error deg)`` between two poses."""
    A = np.asarray(T_est, dtype=np.float64)
    B = np.asarray(T_true, dtype=np.float64)
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3])) * 1000.0
    dR = float(_rotation_angle_deg(B[:3, :3].T @ A[:3, :3]))
    return dt, dR


__all__ = [
    "CLOSED_FORM_METHODS",
    "DEFAULT_METHODS",
    "MIN_VIEWS",
    "REFINED_METHOD",
    "BoardNotDetectedError",
    "BoardObservation",
    "CalibrationError",
    "HandEyeEstimate",
    "HandEyeResiduals",
    "HandEyeResult",
    "InvalidPoseError",
    "SolveBudget",
    "TooFewViewsError",
    "check_motion_diversity",
    "consensus_pose",
    "default_board_points",
    "evaluate_mount",
    "implied_board_poses",
    "mean_rotation",
    "pose_error",
    "solve_hand_eye",
]
