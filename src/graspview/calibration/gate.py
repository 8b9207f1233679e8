"""The quality gate a hand-eye calibration passes before its ``T_ee_cam`` may be saved, and hints
for the mistakes that make it fail.

A solver always returns *some* mount; whether it is one to drive an arm with is a separate
question. :func:`check_calibration` answers it with named criteria, each with its figure and its
limit (:class:`GateLimits`):

- ``images``: every listed image could be read (a truncated copy, a missing file);
- ``views``: enough views show the board;
- ``motion_diversity`` / ``solve``: the views could be solved at all (the wrist rotated about
  several axes; a solver worked);
- ``solver_agreement``: independent methods (Tsai, Park, ...) land near the chosen mount;
- ``mount_distance``: the camera sits within a plausible distance of the flange;
- ``board_spread``: the board, fixed on the table, is implied at the same place by every view;
- ``holdout_reprojection``: the mount predicts views it was not solved from (leave-one-out).

When the gate fails, :func:`diagnose` tries the common mistakes on the same data and says which
one fits: flange poses inverted (``T_ee_base`` given for ``T_base_ee``) or in millimetres, a wrong
square length (the board-pose spread is smallest at another size), a board description that does
not match the markers in the images. Each try is a closed-form solve (milliseconds), not a refit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.calibration.handeye import (
    CalibrationError,
    HandEyeResult,
    evaluate_mount,
    pose_error,
)
from graspview.errors import DegenerateMotionError
from graspview.geometry.se3 import inv_pose

if TYPE_CHECKING:
    from graspview.calibration.charuco import CharucoBoardSpec

FloatArray = NDArray[np.float64]

#: A flange farther than this from the robot base (in the poses' units) is no arm's: the
#: translations are probably millimetres. The largest common industrial arms reach ~3.5 m.
MAX_PLAUSIBLE_FLANGE_DISTANCE_M = 4.0


@dataclass(frozen=True)
class GateLimits:
    """Limits of the quality gate. Defaults are sanity bounds for a wrist camera on a tabletop arm,
    meant to refuse broken calibrations, not to grade good ones:

    min_views: views with the board (hold-out needs several; 15+ is better).
    max_disagreement_mm / max_disagreement_deg: how far another method's mount may be from the
    chosen one and still count as agreeing; ``min_agreeing`` methods must (fewer if fewer ran).
    max_mount_distance_m: camera origin to flange origin.
    max_board_spread_mm: RMS spread of the board's corners implied by the views (each view's
    flange pose, mount and board pose put the fixed board somewhere; they should coincide).
    max_holdout_reprojection_px: leave-one-out corner reprojection RMS; ``max_holdout_board_mm``
    stands in for it when there is no pixel data (the Python API without observations).
    """

    min_views: int = 6
    max_disagreement_mm: float = 10.0
    max_disagreement_deg: float = 2.0
    min_agreeing: int = 2
    max_mount_distance_m: float = 0.25
    max_board_spread_mm: float = 10.0
    max_holdout_reprojection_px: float = 3.0
    max_holdout_board_mm: float = 10.0

    def __post_init__(self) -> None:
        if self.min_views < 3:
            raise CalibrationError(f"min_views must be >= 3 (the solvers' minimum), got {self}")
        if self.min_agreeing < 1:
            raise CalibrationError(f"min_agreeing must be >= 1, got {self.min_agreeing}")
        for name in (
            "max_disagreement_mm",
            "max_disagreement_deg",
            "max_mount_distance_m",
            "max_board_spread_mm",
            "max_holdout_reprojection_px",
            "max_holdout_board_mm",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise CalibrationError(f"gate limit {name} must be > 0, got {value}")


@dataclass(frozen=True)
class GateCriterion:
    """One named check: its figure (``None`` when it could not be measured), limit and unit, and
    a sentence saying what was measured."""

    name: str
    passed: bool
    value: float | None
    limit: float | None
    unit: str
    detail: str

    def line(self) -> str:
        state = "ok  " if self.passed else "FAIL"
        return f"{state}  {self.name:<21} {self.detail}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "passed": self.passed,
            "value": self.value,
            "limit": self.limit,
            "unit": self.unit,
            "detail": self.detail,
        }


@dataclass(frozen=True)
class GateReport:
    """Every criterion (in a fixed order), the limits used, and hints when something failed."""

    criteria: tuple[GateCriterion, ...]
    limits: GateLimits
    hints: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.criteria)

    @property
    def failed(self) -> tuple[GateCriterion, ...]:
        return tuple(c for c in self.criteria if not c.passed)

    def __getitem__(self, name: str) -> GateCriterion:
        for c in self.criteria:
            if c.name == name:
                return c
        raise KeyError(f"no gate criterion {name!r}; have {[c.name for c in self.criteria]}")

    def lines(self) -> list[str]:
        head = "quality gate: PASSED" if self.passed else "quality gate: REJECTED"
        if not self.passed:
            head += " (" + ", ".join(c.name for c in self.failed) + ")"
        out = [head, *("  " + c.line() for c in self.criteria)]
        if self.hints:
            out.append("hints:")
            out.extend(f"  - {h}" for h in self.hints)
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "passed": self.passed,
            "failed": [c.name for c in self.failed],
            "criteria": [c.as_dict() for c in self.criteria],
            "limits": {k: getattr(self.limits, k) for k in self.limits.__dataclass_fields__},
            "hints": list(self.hints),
        }


def _not_measured(name: str, unit: str, limit: float | None, why: str) -> GateCriterion:
    return GateCriterion(name, False, None, limit, unit, f"not measured: {why}")


def check_calibration(
    result: HandEyeResult | None,
    n_views: int,
    limits: GateLimits | None = None,
    *,
    n_frames: int | None = None,
    unreadable: Sequence[str] = (),
    solve_error: CalibrationError | DegenerateMotionError | None = None,
) -> GateReport:
    """Judge a calibration. ``result``: the solve (``None`` when it could not run, with
    ``solve_error`` saying why); ``n_views``: views with the board; ``n_frames``: images given;
    ``unreadable``: images that could not be read (``"name: why"``)."""
    lim = limits or GateLimits()
    crit: list[GateCriterion] = []
    if n_frames is not None:
        crit.append(_images_criterion(n_frames, unreadable))
    crit.append(_views_criterion(n_views, n_frames, lim))
    if result is None:
        # No mount to measure: the figures of the criteria below do not exist, so they are left
        # out rather than listed as failures of their own.
        crit.append(_no_solution_criterion(n_views, solve_error))
        return GateReport(tuple(crit), lim)
    crit.append(_agreement(result, lim))
    crit.append(_mount_distance_criterion(result, lim))
    crit.append(_board_spread_criterion(result, lim))
    crit.append(_holdout_criterion(result, lim))
    return GateReport(tuple(crit), lim)


def _images_criterion(n_frames: int, unreadable: Sequence[str]) -> GateCriterion:
    """``images``: every listed image could be read."""
    bad = len(unreadable)
    detail = f"{n_frames - bad} of {n_frames} images read"
    if bad:
        detail += "; unreadable: " + "; ".join(unreadable[:5])
        detail += f" (and {bad - 5} more)" if bad > 5 else ""
    return GateCriterion("images", bad == 0, float(bad), 0.0, "images", detail)


def _views_criterion(n_views: int, n_frames: int | None, lim: GateLimits) -> GateCriterion:
    """``views``: enough views show the board."""
    of = f" of {n_frames} images" if n_frames is not None else ""
    return GateCriterion(
        "views",
        n_views >= lim.min_views,
        float(n_views),
        float(lim.min_views),
        "views",
        f"{n_views} views with the board{of} (need >= {lim.min_views})",
    )


def _no_solution_criterion(
    n_views: int, solve_error: CalibrationError | DegenerateMotionError | None
) -> GateCriterion:
    """``motion_diversity`` (the wrist did not rotate about several axes) or ``solve``: why
    there is no mount."""
    from graspview.calibration.handeye import MIN_VIEWS

    if solve_error is not None:
        why = str(solve_error)
    else:
        why = f"{n_views} views with the board; the solvers need {MIN_VIEWS}"
    name = "motion_diversity" if isinstance(solve_error, DegenerateMotionError) else "solve"
    return GateCriterion(name, False, None, None, "", f"no solution: {why}")


def _mount_distance_criterion(result: HandEyeResult, lim: GateLimits) -> GateCriterion:
    """``mount_distance``: the camera sits within a plausible distance of the flange."""
    dist_m = float(np.linalg.norm(result.best.T_ee_cam[:3, 3]))
    return GateCriterion(
        "mount_distance",
        dist_m <= lim.max_mount_distance_m,
        dist_m,
        lim.max_mount_distance_m,
        "m",
        f"camera {dist_m * 1000:.1f} mm from the flange (limit "
        f"{lim.max_mount_distance_m * 1000:.0f} mm)",
    )


def _board_spread_criterion(result: HandEyeResult, lim: GateLimits) -> GateCriterion:
    """``board_spread``: every view implies the fixed board at the same place."""
    r = result.best.residuals
    return GateCriterion(
        "board_spread",
        r.board_point_rms_mm <= lim.max_board_spread_mm,
        r.board_point_rms_mm,
        lim.max_board_spread_mm,
        "mm",
        f"implied board corners spread {r.board_point_rms_mm:.2f} mm RMS (board origin "
        f"{r.translation_rms_mm:.2f} mm, {r.rotation_rms_deg:.3f} deg RMS; limit "
        f"{lim.max_board_spread_mm:g} mm)",
    )


def _holdout_criterion(result: HandEyeResult, lim: GateLimits) -> GateCriterion:
    """``holdout_reprojection``: the mount predicts views it was not solved from (corner pixels,
    else board points without pixel data)."""
    r = result.best.residuals
    folds = f"{result.holdout_folds} of {result.n_views} views held out"
    if r.holdout_reprojection_rms_px is not None:
        v = r.holdout_reprojection_rms_px
        return GateCriterion(
            "holdout_reprojection",
            v <= lim.max_holdout_reprojection_px,
            v,
            lim.max_holdout_reprojection_px,
            "px",
            f"held-out corners reproject at {v:.2f} px RMS ({folds}; limit "
            f"{lim.max_holdout_reprojection_px:g} px)",
        )
    if r.holdout_board_point_rms_mm is not None:
        v = r.holdout_board_point_rms_mm
        return GateCriterion(
            "holdout_reprojection",
            v <= lim.max_holdout_board_mm,
            v,
            lim.max_holdout_board_mm,
            "mm",
            f"no pixel data: held-out board corners off by {v:.2f} mm RMS ({folds}; limit "
            f"{lim.max_holdout_board_mm:g} mm)",
        )
    return _not_measured(
        "holdout_reprojection",
        "px",
        lim.max_holdout_reprojection_px,
        "no hold-out fold could be solved"
        + (f" ({'; '.join(result.notes)})" if result.notes else ""),
    )


def _agreement(result: HandEyeResult, lim: GateLimits) -> GateCriterion:
    best = result.best
    others = [e for e in result.estimates if e.method != best.method]
    need = min(lim.min_agreeing, len(others))
    if need == 0:
        return GateCriterion(
            "solver_agreement",
            False,
            0.0,
            float(lim.min_agreeing),
            "methods",
            f"only {best.method} ran: agreement needs at least two methods",
        )
    diffs = sorted(
        ((e.method, *pose_error(e.T_ee_cam, best.T_ee_cam)) for e in others),
        key=lambda d: d[1],
    )
    agreeing = [
        d for d in diffs if d[1] <= lim.max_disagreement_mm and d[2] <= lim.max_disagreement_deg
    ]
    listed = ", ".join(f"{m} {dt:.1f} mm {dR:.2f} deg" for m, dt, dR in diffs)
    return GateCriterion(
        "solver_agreement",
        len(agreeing) >= need,
        float(len(agreeing)),
        float(need),
        "methods",
        f"{len(agreeing)} other method(s) within {lim.max_disagreement_mm:g} mm / "
        f"{lim.max_disagreement_deg:g} deg of {best.method} (need {need}): {listed}",
    )


# --- hints ---------------------------------------------------------------------------------------
#: Closed-form methods for comparing variants of the same data, most robust first (Tsai and
#: Andreff were 35-46 mm off on the real eye-in-hand frames where these three agree).
_QUICK_METHODS = ("park", "horaud", "daniilidis", "tsai", "andreff")


def quick_spread_mm(
    T_base_ee: FloatArray, T_cam_board: FloatArray, points_board: FloatArray
) -> tuple[float, float, float]:
    """``(board-corner spread mm, board-origin spread mm, mount distance m)`` of the first
    closed-form method that solves (Park, else Horaud, ...); ``inf`` when none does. A cheap
    figure (one solve, milliseconds) to compare variants of the same data by."""
    from graspview.calibration.handeye import _closed_form

    for method in _QUICK_METHODS:
        try:
            X = _closed_form(method, T_base_ee, T_cam_board)
        except Exception:  # cv2.error, a non-rigid answer: try the next method
            continue
        _, r = evaluate_mount(T_base_ee, T_cam_board, X, points_board=points_board)
        return r.board_point_rms_mm, r.translation_rms_mm, float(np.linalg.norm(X[:3, 3]))
    return math.inf, math.inf, math.inf


def square_length_scan(
    T_base_ee: FloatArray,
    T_cam_board: FloatArray,
    points_board: FloatArray,
    *,
    scales: FloatArray | None = None,
) -> tuple[float, float, float]:
    """``(best scale, its board-origin spread mm, spread at scale 1)`` over board sizes.

    A square length wrong by a factor ``s`` scales every PnP translation by ``s`` (the rotation is
    unchanged), so the true size is the one whose board poses agree best. The board-origin
    spread is compared (it is in the base frame's units whatever the scale); a coarse log grid
    (1/4 to 4, 9 % steps) is refined by a bounded 1-D search around its best point.
    """
    from scipy.optimize import minimize_scalar

    grid = np.geomspace(0.25, 4.0, 33) if scales is None else np.asarray(scales, float)
    P = np.asarray(points_board, dtype=np.float64)

    def spread(s: float) -> float:
        cb = T_cam_board.copy()
        cb[:, :3, 3] *= s
        return quick_spread_mm(T_base_ee, cb, P * s)[1]

    values = np.array([spread(float(s)) for s in grid])
    k = int(np.argmin(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best_s, best_v = float(grid[k]), float(values[k])
    if hi > lo:
        res = minimize_scalar(
            lambda u: spread(math.exp(u)),
            bounds=(math.log(lo), math.log(hi)),
            method="bounded",
            options={"xatol": 1e-3, "maxiter": 20},
        )
        if float(res.fun) < best_v:
            best_s, best_v = math.exp(float(res.x)), float(res.fun)
    return best_s, best_v, spread(1.0)


def diagnose(
    report: GateReport,
    T_base_ee: FloatArray,
    T_cam_board: FloatArray,
    board: CharucoBoardSpec,
    *,
    missed_images: Sequence[tuple[str, NDArray[np.uint8]]] = (),
    n_frames: int | None = None,
    K: FloatArray | None = None,
    dist: FloatArray | None = None,
) -> tuple[str, ...]:
    """Hints for a failed gate, from the views' flange poses ``T_base_ee`` and board poses
    ``T_cam_board`` (views with the board) and up to a few images where the board was *not*
    found (``(name, rgb)``, for the board-description check)."""
    lim = report.limits
    hints: list[str] = []
    failed = {c.name for c in report.failed}
    ee = np.asarray(T_base_ee, dtype=np.float64).reshape(-1, 4, 4)
    cb = np.asarray(T_cam_board, dtype=np.float64).reshape(-1, 4, 4)
    P = board.corner_points_board()
    if "images" in failed:
        hints.append(
            "some listed images cannot be read: replace them, or remove them (and their poses) "
            "from poses.json to calibrate without them"
        )
    if len(ee) >= 3:
        hints.extend(_pose_hints(ee, cb, P, lim))
    if (
        len(ee) >= 3
        and not any("millimetres" in h or "inverted" in h for h in hints)
        and failed & {"board_spread", "holdout_reprojection", "solver_agreement"}
    ):
        s, v, v1 = square_length_scan(ee, cb, P)
        if abs(s - 1.0) > 0.03 and v < 0.7 * v1:
            given_mm = board.square_length_m * 1000
            hints.append(
                f"the board poses agree best at a square length of {s * given_mm:.1f} mm, not "
                f"the {given_mm:g} mm given (board-origin spread {v:.1f} mm there, {v1:.1f} mm "
                "at the given size): measure a printed square and fix square_length_m (and "
                f"marker_length_m, ~{s * board.marker_length_m * 1000:.1f} mm at the same "
                "scale) in board.json"
            )
    few_views = "views" in failed
    mostly_missed = n_frames is not None and n_frames > 0 and len(ee) < 0.5 * n_frames
    spec_hints = []
    if missed_images and (few_views or mostly_missed):
        spec_hints = board_spec_hints(board, missed_images, K, dist)
        hints.extend(spec_hints)
    if few_views and not spec_hints:
        hints.append(
            f"capture at least {lim.min_views} views (15 or more is better) with the whole board "
            "in view, tilting and turning the wrist about different axes between them"
        )
    only_distance = failed == {"mount_distance"}
    if only_distance:
        hints.append(
            "the views agree with each other, but the camera comes out far from the flange: if "
            "the poses are of a tool point rather than the flange, or the bracket really is that "
            "long, raise the limit (--max-mount-distance)"
        )
    return tuple(hints)


def _pose_hints(ee: FloatArray, cb: FloatArray, P: FloatArray, lim: GateLimits) -> list[str]:
    """Inverted / millimetre flange poses: the variant that makes the views agree, if any."""
    reach = float(np.linalg.norm(ee[:, :3, 3], axis=1).max())
    now = quick_spread_mm(ee, cb, P)
    variants: list[tuple[str, FloatArray]] = []
    mm = reach > MAX_PLAUSIBLE_FLANGE_DISTANCE_M
    if mm:
        scaled = ee.copy()
        scaled[:, :3, 3] /= 1000.0
        variants += [("divided by 1000", scaled), ("divided by 1000, inverted", inv_pose(scaled))]
    else:
        variants.append(("inverted", inv_pose(ee)))
    tried = [(label, quick_spread_mm(T, cb, P)) for label, T in variants]
    label, (spread, _, dist_m) = min(tried, key=lambda t: t[1][0])
    fits = spread < 0.5 * now[0] and spread <= 3.0 * lim.max_board_spread_mm
    hints = []
    if mm:
        text = (
            f"the flange poses put the flange up to {reach:.3g} units from the robot base: their "
            "translations look like millimetres (poses.json is in metres)"
        )
        if fits:
            text += (
                f"; {label}, the views agree ({spread:.1f} mm board spread against {now[0]:.3g} mm"
                f", camera {dist_m * 1000:.0f} mm from the flange)"
            )
        hints.append(text)
        if fits and "inverted" in label:
            hints.append("they also look inverted (T_ee_base given where T_base_ee is expected)")
    elif fits:
        hints.append(
            "the flange poses look inverted (T_ee_base given where T_base_ee, the flange pose in "
            f"the base frame, is expected): inverted, the views agree ({spread:.1f} mm board "
            f"spread against {now[0]:.3g} mm, camera {dist_m * 1000:.0f} mm from the flange); "
            "invert each matrix in poses.json"
        )
    return hints


#: One large dictionary per marker family: smaller predefined dictionaries of a family are its
#: prefixes (DICT_4X4_50 = the first 50 markers of DICT_4X4_1000), so these cover them all.
_FAMILIES = (
    "DICT_4X4_1000",
    "DICT_5X5_1000",
    "DICT_6X6_1000",
    "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL",
    "DICT_APRILTAG_36h11",
    "DICT_APRILTAG_25h9",
)


def _family(dictionary: str) -> str:
    """``DICT_4X4_*`` for ``DICT_4X4_250``; other dictionaries are their own family."""
    parts = dictionary.split("_")
    if len(parts) == 3 and "X" in parts[1]:
        return f"DICT_{parts[1]}_*"
    return dictionary


def _markers(rgb: NDArray[np.uint8], dictionary: str) -> NDArray[np.int32]:
    import cv2

    from graspview.calibration.charuco import _as_gray

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    _, ids, _ = cv2.aruco.ArucoDetector(d).detectMarkers(_as_gray(rgb))
    return np.zeros(0, np.int32) if ids is None else np.asarray(ids, np.int32).reshape(-1)


def board_spec_hints(
    board: CharucoBoardSpec,
    missed_images: Sequence[tuple[str, NDArray[np.uint8]]],
    K: FloatArray | None = None,
    dist: FloatArray | None = None,
    *,
    max_images: int = 6,
) -> list[str]:
    """Why the board was not found in these images, when its description is the cause: markers
    of another dictionary, marker ids beyond the board's, or a board found with the squares
    swapped or the legacy pattern flag flipped."""
    picked = list(missed_images)
    if len(picked) > max_images:
        picked = [picked[i] for i in np.linspace(0, len(picked) - 1, max_images).astype(int)]
    if not picked:
        return []
    n_board = (board.squares_x * board.squares_y) // 2
    ids = [_markers(rgb, board.dictionary) for _, rgb in picked]
    with_markers = [i for i in ids if i.size >= 4]
    if not with_markers:
        return _dictionary_hints(board, picked, n_board)
    top = max(int(i.max()) for i in with_markers)
    if top >= n_board:
        return [
            f"markers with ids up to {top} are in view, but a {board.squares_x} x "
            f"{board.squares_y} board holds ids 0-{n_board - 1}: squares_x / squares_y in "
            "board.json look too small for the printed board"
        ]
    if K is None:
        return []
    hints = _variant_hints(board, picked, K, dist)
    if not hints:
        hints.append(
            f"{board.dictionary} markers are found in {len(with_markers)} of {len(picked)} "
            "images without the board, but too few corners: check squares_x / squares_y and "
            "legacy_pattern in board.json against the printed board, and that the whole board is "
            "in view"
        )
    return hints


def _dictionary_hints(
    board: CharucoBoardSpec, picked: Sequence[tuple[str, NDArray[np.uint8]]], n_board: int
) -> list[str]:
    """No markers of the board's dictionary: the family whose markers are in the images, if
    any."""
    found = []
    for name in _FAMILIES:
        if _family(name) == _family(board.dictionary):
            continue  # the given dictionary's own family: already tried
        got = [_markers(rgb, name) for _, rgb in picked]
        hits = sum(g.size >= 4 for g in got)
        if hits:
            top = max(int(g.max()) for g in got if g.size)
            found.append((hits, name, top))
    if not found:
        return []
    hits, name, top = max(found)
    family = _family(name)
    example = name
    if family.endswith("_*"):
        size = next(n for n in (50, 100, 250, 1000) if n > max(top, n_board - 1))
        example = f"{family[:-2]}_{size}"
    return [
        f"no {board.dictionary} markers in {len(picked)} images without the board, but "
        f"{family} markers (ids up to {top}) in {hits} of them: set the dictionary in "
        f"board.json to that family (e.g. {example})"
    ]


def _variant_hints(
    board: CharucoBoardSpec,
    picked: Sequence[tuple[str, NDArray[np.uint8]]],
    K: FloatArray,
    dist: FloatArray | None,
) -> list[str]:
    """The board found with squares_x / squares_y swapped or the legacy pattern flag flipped."""
    from dataclasses import replace

    from graspview.calibration.charuco import detect_charuco

    variants = [
        ("squares_x and squares_y swapped", replace(board, squares_x=board.squares_y,
                                                    squares_y=board.squares_x)),
        (f"legacy_pattern = {not board.legacy_pattern}",
         replace(board, legacy_pattern=not board.legacy_pattern)),
    ]  # fmt: skip
    hints = []
    for label, spec in variants:
        hits = 0
        for _, rgb in picked:
            try:
                detect_charuco(rgb, spec, K, dist)
                hits += 1
            except CalibrationError:
                pass
        if hits:
            hints.append(
                f"{board.dictionary} markers are found but not the board's corners; with "
                f"{label} the board is found in {hits} of {len(picked)} of these images: fix "
                "board.json"
            )
    return hints


__all__ = [
    "MAX_PLAUSIBLE_FLANGE_DISTANCE_M",
    "GateCriterion",
    "GateLimits",
    "GateReport",
    "board_spec_hints",
    "check_calibration",
    "diagnose",
    "quick_spread_mm",
    "square_length_scan",
]
