"""The calibration procedure after capture, the same for every source of views: find the board
in each image, solve every hand-eye method, judge the answer with the quality gate and, when it
fails, look for the mistake behind it.

A live or sim run (:mod:`graspview.calibration.capture_loop`) captures frames and hands them here; a
views folder (:mod:`graspview.calibration.folder`) is read and handed here; so re-solving a saved
run gives the result it gave live. Nothing here prints or writes files.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from graspview.calibration.charuco import MIN_CORNERS, CharucoBoardSpec, CharucoDetection
from graspview.calibration.folder import ViewFolder
from graspview.calibration.gate import GateLimits, GateReport, check_calibration, diagnose
from graspview.calibration.handeye import (
    DEFAULT_METHODS,
    MIN_VIEWS,
    BoardNotDetectedError,
    CalibrationError,
    HandEyeResult,
    SolveBudget,
    solve_hand_eye,
)
from graspview.errors import DegenerateMotionError

FloatArray = NDArray[np.float64]

#: Images without the board kept in memory for the board-description hints.
_MISSED_KEPT = 6


@dataclass(frozen=True)
class CapturedFrame:
    """One capture: the RGB image, the flange pose ``T_base_ee`` when it was taken, the joints
    (``None`` when unknown) and the image's name in a views folder (``images/000.png``)."""

    rgb: NDArray[np.uint8]
    T_base_ee: FloatArray
    q: FloatArray | None = None
    name: str = ""


@dataclass(frozen=True)
class CalibrationView:
    """One accepted view: flange pose from kinematics, the board detection, joints (``None`` when
    unknown), the image, and its name in the views folder."""

    T_base_ee: FloatArray
    detection: CharucoDetection
    q: FloatArray | None
    rgb: NDArray[np.uint8]
    image: str = ""


@dataclass(frozen=True)
class CalibrationOutcome:
    """What a calibration came to: the solve (``None`` when it could not run), the views used,
    why the other images were not, and the gate's verdict (with hints when it failed)."""

    result: HandEyeResult | None
    views: tuple[CalibrationView, ...]
    skipped: tuple[str, ...]
    gate: GateReport
    n_frames: int
    seconds: float

    @property
    def accepted(self) -> bool:
        return self.result is not None and self.gate.passed


def detect_frames(
    frames: Sequence[CapturedFrame],
    board: CharucoBoardSpec,
    K: FloatArray,
    dist: FloatArray | None = None,
    *,
    min_corners: int = MIN_CORNERS,
) -> tuple[list[CalibrationView], list[str], list[tuple[str, NDArray[np.uint8]]]]:
    """Find the board in each frame: ``(views, skipped reasons, a few frames without it)``."""
    from graspview.calibration.charuco import detect_charuco

    views: list[CalibrationView] = []
    skipped: list[str] = []
    missed: list[tuple[str, NDArray[np.uint8]]] = []
    for i, f in enumerate(frames):
        name = f.name or f"frame {i}"
        try:
            det = detect_charuco(f.rgb, board, K, dist, min_corners=min_corners)
        except BoardNotDetectedError as exc:
            skipped.append(f"{name}: board not found: {exc}")
            if len(missed) < _MISSED_KEPT:
                missed.append((name, f.rgb))
            continue
        views.append(CalibrationView(f.T_base_ee, det, f.q, f.rgb, f.name))
    return views, skipped, missed


def solve_views(
    views: Sequence[CalibrationView],
    board: CharucoBoardSpec,
    K: FloatArray,
    dist: FloatArray | None = None,
    *,
    methods: Sequence[str] = DEFAULT_METHODS,
    budget: SolveBudget | None = None,
) -> HandEyeResult:
    """:func:`solve_hand_eye` on the views' flange poses, board poses and corner pixels."""
    return solve_hand_eye(
        [v.T_base_ee for v in views],
        [v.detection.T_cam_board for v in views],
        methods,
        points_board=board.corner_points_board(),
        observations=[v.detection for v in views],
        K=K,
        dist=dist,
        budget=budget,
    )


def assess(
    views: Sequence[CalibrationView],
    board: CharucoBoardSpec,
    K: FloatArray,
    dist: FloatArray | None = None,
    *,
    result: HandEyeResult | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    limits: GateLimits | None = None,
    budget: SolveBudget | None = None,
    skipped: Sequence[str] = (),
    missed: Sequence[tuple[str, NDArray[np.uint8]]] = (),
    unreadable: Sequence[str] = (),
    n_frames: int | None = None,
) -> CalibrationOutcome:
    """Solve ``views`` (unless ``result`` is given: already solved) and judge the answer.

    A solve that cannot run (fewer than 3 views, motions about parallel axes, every method
    failing) is a failed gate criterion, not an exception: the outcome still says what was seen.
    ``n_frames``: images given (``None``: not from files, no ``images`` criterion).
    """
    t0 = time.perf_counter()
    earlier = 0.0 if result is None else result.seconds  # solved before: count that time too
    error: CalibrationError | DegenerateMotionError | None = None
    if result is None and len(views) >= MIN_VIEWS:
        try:
            result = solve_views(views, board, K, dist, methods=methods, budget=budget)
        except (CalibrationError, DegenerateMotionError) as exc:
            error = exc
    report = check_calibration(
        result,
        len(views),
        limits,
        n_frames=n_frames,
        unreadable=unreadable,
        solve_error=error,
    )
    if not report.passed:
        hints = diagnose(
            report,
            np.array([v.T_base_ee for v in views]).reshape(-1, 4, 4),
            np.array([v.detection.T_cam_board for v in views]).reshape(-1, 4, 4),
            board,
            missed_images=missed,
            n_frames=n_frames if n_frames is not None else len(views) + len(skipped),
            K=K,
            dist=dist,
        )
        report = replace(report, hints=hints)
    return CalibrationOutcome(
        result,
        tuple(views),
        tuple(skipped),
        report,
        n_frames if n_frames is not None else len(views) + len(skipped),
        earlier + time.perf_counter() - t0,
    )


def read_frames(folder: ViewFolder) -> tuple[list[CapturedFrame], list[str]]:
    """The frames of a views folder, and for each image that
    cannot be used as given ``"name: why"`` (missing, unreadable, not the intrinsics' size)."""
    from graspview.capture.io import CaptureInputError, load_rgb

    frames: list[CapturedFrame] = []
    unreadable: list[str] = []
    for i, (name, path) in enumerate(zip(folder.names, folder.images, strict=True)):
        try:
            rgb = load_rgb(path)
        except CaptureInputError as exc:
            unreadable.append(f"{name}: {exc.problem}")
            continue
        if folder.image_size is not None and (rgb.shape[1], rgb.shape[0]) != folder.image_size:
            w, h = folder.image_size
            unreadable.append(
                f"{name}: is {rgb.shape[1]}x{rgb.shape[0]} px, intrinsics.json is for {w}x{h}"
            )
            continue
        q = folder.q[i] if folder.q is not None else None
        frames.append(CapturedFrame(rgb, folder.T_base_ee[i], q, name))
    return frames, unreadable


def calibrate_folder(
    folder: ViewFolder,
    *,
    methods: Sequence[str] = DEFAULT_METHODS,
    limits: GateLimits | None = None,
    budget: SolveBudget | None = None,
) -> CalibrationOutcome:
    """Calibrate from a views folder (:func:`~graspview.calibration.folder.load_view_folder`):
    read the images, detect, solve, judge."""
    frames, unreadable = read_frames(folder)
    views, skipped, missed = detect_frames(frames, folder.board, folder.K, folder.dist)
    return assess(
        views,
        folder.board,
        folder.K,
        folder.dist,
        methods=methods,
        limits=limits,
        budget=budget,
        skipped=[*unreadable, *skipped],
        missed=missed,
        unreadable=unreadable,
        n_frames=len(folder.names),
    )


__all__ = [
    "CalibrationOutcome",
    "CalibrationView",
    "CapturedFrame",
    "assess",
    "calibrate_folder",
    "detect_frames",
    "read_frames",
    "solve_views",
]
