"""``graspview calibrate``: capture wrist views of a ChArUco board (or read them from a folder),
solve, judge and save ``T_ee_cam``.

The same capture loop (:mod:`graspview.calibration.capture_loop`) drives the simulated arm
(``--sim``) and a real Kinova (``--cell F``); ``--from DIR`` reads views captured earlier
(docs/calibration-format.md):

1. capture at the current pose and find the board (it must be in view when the command starts);
   its rough pose uses the robot's current (nominal) ``T_ee_cam``, for *planning only*;
2. plan ``views`` camera poses on a cap above the board: distances, tilts, azimuths and rolls
   spread so that the flange rotates about many axes (what Tsai/Park need);
3. move there through the robot's own checked motions (IK, limits, workspace, collisions), skip
   unreachable poses and images where the board is not found;
4. save every captured frame as a views folder (so the run can be solved again with
   ``--from``), then solve with every hand-eye method from the flange poses (forward kinematics)
   and the board poses (ChArUco + PnP), print them side by side and pick the one that best
   predicts held-out views (:func:`graspview.calibration.handeye.solve_hand_eye`);
5. apply the quality gate (:mod:`graspview.calibration.gate`) in every mode: a rejected
   calibration writes its record marked ``"status": "rejected"`` with the failed criteria and
   hints, exits 1 and never touches the cell file's ``T_ee_cam``.

This module is the command only: it checks the options, builds the robot from a cell file, prints
and chooses the exit code. The procedure is in :mod:`graspview.calibration`.

Exit codes: 0 accepted (and saved), 1 calibration failed or rejected by the gate, 2 usage error
or an unreadable views folder (board.json, intrinsics.json, poses.json).

A robot fault (``MotionStatus.FAULT``: e-stop, driver error) ends the run at once; the robot has
stopped itself. On the real arm, clear the table except for the board: the board is the only
obstacle calibration declares to the safety envelope.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.calibration.capture_loop import capture_views
from graspview.calibration.charuco import CharucoBoardSpec
from graspview.calibration.gate import GateLimits
from graspview.calibration.handeye import DEFAULT_METHODS, SolveBudget
from graspview.calibration.procedure import CalibrationOutcome, CapturedFrame, assess
from graspview.calibration.record import (
    CALIBRATION_OUTPUTS,
    calibration_record,
    missed_frames,
    save_detection_images,
    save_frames,
)
from graspview.errors import GraspViewError

if TYPE_CHECKING:
    from graspview.outputs import StagedOutput
    from graspview.robots.base import Robot

FloatArray = NDArray[np.float64]


def _default_robot_factory(cell: Path) -> Robot:
    """Open the cell's wrist camera, then connect its Kinova (needs the ``real`` extra and
    ``kortex_api``), as ``graspview real`` does."""
    from graspview.cameras import make_camera
    from graspview.cell import load_cell
    from graspview.robots.kinova import KinovaRobot

    cfg = load_cell(cell)
    camera = make_camera(cfg.camera)
    try:
        robot: Robot = KinovaRobot.connect(cfg, camera)
    except BaseException:
        camera.close()
        raise
    return robot


def calibrate_command(
    cell: Path | None,
    sim: bool,
    views: int,
    out: Path,
    *,
    from_dir: Path | None = None,
    board: CharucoBoardSpec | None = None,
    board_file: Path | None = None,
    seed: int = 0,
    methods: Sequence[str] = DEFAULT_METHODS,
    limits: GateLimits | None = None,
    budget: SolveBudget | None = None,
    save_images: bool = True,
    robot_factory: Callable[[Path], Robot] | None = None,
    echo: Callable[[str], None] = print,
) -> int:
    """Run ``graspview calibrate``; returns the exit code (0 accepted, 1 calibration failed or
    rejected by the quality gate, 2 usage error or unreadable input).

    Sources of views, exactly one: ``sim=True``, the simulated rig
    (:mod:`graspview.calibration.sim_capture`; the true mount is known there, so every method's
    error is printed and saved too); ``cell`` alone, the real robot built by
    ``robot_factory(cell)`` (default: the cell's camera and Kinova); ``from_dir``, a views folder
    (:mod:`graspview.calibration.folder`), with ``cell`` then only naming where to save.

    Writes ``out/handeye.json`` (accepted or rejected,
    :func:`~graspview.calibration.record.calibration_record`) and ``out/views/*.png`` (detections
    drawn) with ``save_images``; a live or sim run also writes its frames as a views folder into
    ``out``. ``T_ee_cam`` goes into ``cell`` (with ``graspview.cell.write_hand_eye``) only when
    the gate (``limits``) passes.
    """
    out = Path(out)
    board, problem = _check_usage(cell, sim, views, out, from_dir, board, board_file)
    if problem is not None:
        echo(f"error: {problem}")
        return 2
    from graspview.outputs import StagedOutput

    # Written into a staging folder, renamed into ``out`` at the end: all files of a run or none.
    staged = StagedOutput(out, CALIBRATION_OUTPUTS)
    stage = staged.__enter__()
    try:
        return _calibrate(
            _Run(staged, stage, out, cell, views, from_dir, board, seed, methods, limits,
                 budget, save_images, robot_factory, echo)
        )  # fmt: skip
    finally:
        staged.discard()


def _check_usage(
    cell: Path | None,
    sim: bool,
    views: int,
    out: Path,
    from_dir: Path | None,
    board: CharucoBoardSpec | None,
    board_file: Path | None,
) -> tuple[CharucoBoardSpec | None, str | None]:
    """The board to use (read from ``board_file`` when given) and what is wrong with the options
    (``None``: nothing), checked in the order the user reads them."""
    if from_dir is not None and sim:
        return board, "give only one of --sim and --from DIR"
    if from_dir is None and sim == (cell is not None):
        return board, "give exactly one of --sim, --cell FILE or --from DIR"
    if from_dir is None and views < 3:
        return board, f"--views must be >= 3, got {views}"
    if board_file is not None:
        from graspview.calibration.folder import CalibrationInputError, read_board

        if board is not None:
            return board, "give a board spec or a board file, not both"
        try:
            board = read_board(Path(board_file))
        except CalibrationInputError as exc:
            return board, str(exc)
    if from_dir is not None and cell is not None:
        from graspview.cell import load_cell

        try:
            load_cell(cell)  # before the solve: a result must have somewhere valid to go
        except GraspViewError as exc:
            return board, str(exc)
    from graspview.outputs import check_output_dir

    try:
        check_output_dir(out)
    except GraspViewError as exc:
        return board, str(exc)
    return board, None


@dataclass(frozen=True)
class _Run:
    """One ``graspview calibrate`` run after its usage checks: files go to ``stage`` and are
    committed into ``out`` (``staged.commit()``) once the run has something to keep. The source
    of views is ``from_dir``, else ``cell``, else the sim rig."""

    staged: StagedOutput
    stage: Path
    out: Path
    cell: Path | None
    views: int
    from_dir: Path | None
    board: CharucoBoardSpec | None
    seed: int
    methods: Sequence[str]
    limits: GateLimits | None
    budget: SolveBudget | None
    save_images: bool
    robot_factory: Callable[[Path], Robot] | None
    echo: Callable[[str], None]


@dataclass(frozen=True)
class _Judged:
    """What one source of views came to: the gate's outcome, the board, intrinsics and distortion
    it was judged with, the record's source fields and, in the sim, each method's
    ``(translation mm, rotation deg)`` error against the true mount."""

    outcome: CalibrationOutcome
    board: CharucoBoardSpec
    K: FloatArray
    dist: FloatArray | None
    extra: dict[str, Any]
    truth_errors: dict[str, tuple[float, float]] | None = None


def _calibrate(run: _Run) -> int:
    """:func:`calibrate_command` after its usage checks: get the views judged, print the
    outcome, write the record and save the mount when the gate passes."""
    t0 = time.perf_counter()
    try:
        if run.from_dir is not None:
            judged: _Judged | int = _judge_folder(run, run.from_dir)
        elif run.cell is None:  # --sim (the usage checks leave no other case)
            judged = _judge_sim(run)
        else:
            judged = _judge_cell(run, run.cell)
    except GraspViewError as exc:  # CalibrationError, a missing extra, a bad cell file
        run.echo(f"calibration failed: {exc}")
        return 1
    if isinstance(judged, int):
        return judged
    _print_outcome(run.echo, judged, time.perf_counter() - t0)
    _write_record(run, judged)
    return _verdict(run, judged.outcome)


def _judge_folder(run: _Run, from_dir: Path) -> _Judged | int:
    """Read, detect, solve and judge a views folder; 2 when it cannot be read or would be
    overwritten."""
    from graspview.calibration.folder import CalibrationInputError, load_view_folder
    from graspview.calibration.procedure import calibrate_folder
    from graspview.errors import OutputError
    from graspview.outputs import check_not_overwriting

    try:
        folder = load_view_folder(from_dir, board=run.board)
        check_not_overwriting(run.out, CALIBRATION_OUTPUTS, folder.images)
    except (CalibrationInputError, OutputError) as exc:
        run.echo(f"error: {exc}")
        return 2
    run.echo(f"{len(folder.names)} images in {from_dir}")
    outcome = calibrate_folder(folder, methods=run.methods, limits=run.limits, budget=run.budget)
    extra: dict[str, Any] = {"source": {"mode": "from", "folder": str(from_dir)}}
    return _Judged(outcome, folder.board, folder.K, folder.dist, extra)


def _judge_sim(run: _Run) -> _Judged:
    """Calibrate the sim rig, save its frames and judge the result; the truth goes in the
    record."""
    from graspview.calibration.sim_capture import run_sim_calibration

    board = run.board or CharucoBoardSpec()
    sim = run_sim_calibration(
        views=run.views, seed=run.seed, board=board, methods=run.methods, budget=run.budget
    )
    K = sim.K
    frames = list(sim.frames)
    save_frames(run.stage, board, K, frames)
    outcome = assess(
        sim.views,
        board,
        K,
        result=sim.result,
        limits=run.limits,
        skipped=sim.skipped,
        missed=missed_frames(frames, sim.views),
    )
    errors = {m: {"translation_mm": e[0], "rotation_deg": e[1]} for m, e in sim.errors.items()}
    extra = {
        "source": {"mode": "sim"},
        "sim": {
            "seed": run.seed,
            "T_ee_cam_true": sim.T_ee_cam_true.tolist(),
            "T_base_board_true": sim.T_base_board_true.tolist(),
            "errors_vs_truth": errors,
        },
    }
    return _Judged(outcome, board, K, None, extra, truth_errors=sim.errors)


def _judge_cell(run: _Run, cell: Path) -> _Judged:
    """Capture views with the cell's robot, save the frames and judge them. On a failure after
    frames were captured (a fault mid-run) they are kept, solvable later with ``--from``."""
    board = run.board or CharucoBoardSpec()
    frames: list[CapturedFrame] = []
    frames_K: FloatArray | None = None
    try:
        robot = (run.robot_factory or _default_robot_factory)(cell)
        try:
            # Pinhole, like the pipeline: the cameras deliver undistorted images (OpenCV
            # cameras undistort with the cell's coefficients; the D4xx colour stream is
            # near-distortion-free and used as is).
            K = frames_K = np.asarray(robot.K, dtype=np.float64)
            rng = np.random.default_rng(run.seed)
            collected, skipped, _ = capture_views(robot, board, run.views, rng, frames=frames)
            extra = {"source": {"mode": "cell"}, "cell": str(cell), "robot": robot.name}
        finally:
            close = getattr(robot, "close", None)
            if callable(close):
                close()
        save_frames(run.stage, board, K, frames)
        outcome = assess(
            collected,
            board,
            K,
            methods=run.methods,
            limits=run.limits,
            budget=run.budget,
            skipped=skipped,
            missed=missed_frames(frames, collected),
        )
    except GraspViewError:
        if frames and frames_K is not None:
            save_frames(run.stage, board, frames_K, frames)
            run.staged.commit()
            run.echo(
                f"the {len(frames)} frames captured are in {run.out} (graspview calibrate --from)"
            )
        raise
    return _Judged(outcome, board, K, None, extra)


def _print_outcome(echo: Callable[[str], None], judged: _Judged, elapsed: float) -> None:
    """Views used and skipped, every method's residuals, the sim's truth errors, the gate."""
    outcome = judged.outcome
    echo(f"{len(outcome.views)} views used, {len(outcome.skipped)} skipped, {elapsed:.1f} s")
    for reason in outcome.skipped[:10]:
        echo(f"  skipped {reason}")
    if outcome.result is not None:
        echo(outcome.result.table())
    if judged.truth_errors is not None:
        echo("errors against the true sim mount:")
        for m, e in judged.truth_errors.items():
            echo(f"  {m:<13} {e[0]:7.3f} mm  {e[1]:7.4f} deg")
    for line in outcome.gate.lines():
        echo(line)


def _write_record(run: _Run, judged: _Judged) -> None:
    """``handeye.json`` and the detection images into the stage, then commit it into ``out``."""
    record = calibration_record(
        judged.outcome, judged.board, judged.K, judged.dist, extra=judged.extra
    )
    (run.stage / "handeye.json").write_text(json.dumps(record, indent=2))
    if run.save_images:
        save_detection_images(run.stage, judged.outcome.views)
    run.staged.commit()


def _verdict(run: _Run, outcome: CalibrationOutcome) -> int:
    """Save the mount into the cell file when the gate passed; say what was written; the exit
    code."""
    result = outcome.result
    if run.cell is not None and result is not None and outcome.accepted:
        from graspview.cell import write_hand_eye

        try:
            write_hand_eye(
                run.cell,
                result.best.T_ee_cam,
                method=result.best_method,
                residuals=result.best.residuals.as_dict(),
            )
        except GraspViewError as exc:
            run.echo(
                f"could not save T_ee_cam to {run.cell}: {exc} (the result is in handeye.json)"
            )
            return 1
        run.echo(f"saved T_ee_cam ({result.best_method}) to {run.cell}")
    elif run.cell is not None:
        run.echo(f"T_ee_cam NOT saved to {run.cell}: the quality gate rejected this calibration")
    if outcome.accepted:
        run.echo(f"wrote {run.out / 'handeye.json'}")
        return 0
    failed = ", ".join(c.name for c in outcome.gate.failed)
    run.echo(f"wrote {run.out / 'handeye.json'} (rejected: {failed})")
    return 1


__all__ = ["calibrate_command"]
