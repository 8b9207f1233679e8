"""``graspview real`` and ``graspview cell check``: the pipeline on a real Kinova cell.

``real_command`` reads the cell file, opens the wrist camera, connects to the arm
(:class:`~graspview.robots.kinova.KinovaRobot`), runs one :class:`~graspview.pipeline.GraspView`
episode from wherever the arm is (put it at the initial view first) and writes ``result.json`` and
``report.html`` like ``graspview demo``. Simulator-only backends (labelled ``(sim)``: they read the
simulator's truth) are refused.

The safety envelope needs the current global cloud before the arm may move: the pipeline hands
every new fused cloud to ``robot.set_scene_cloud`` (see ``pipeline.episode.Episode.fused``).

Commands, not robot code: they drive the pipeline and write its report, so they live on the top
floor (:mod:`graspview.commands`) and the robots below know nothing of them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from graspview.errors import GraspViewError
from graspview.pipeline import PipelineConfig

if TYPE_CHECKING:
    from rich.console import Console

    from graspview.episode import EpisodeArtifacts, EpisodeResult

SIM_ONLY_SUFFIX = "(sim)"

#: Everything :func:`real_command` writes into ``--out``.
REAL_OUTPUTS: tuple[str, ...] = ("result.json", "report.html")


@dataclass(frozen=True)
class RealConfig:
    """One real episode, completely: the cell it runs in, the query and the pipeline.
    ``result.json`` holds it (``config``), beside the cell's own record."""

    cell: Path
    """The cell file (TOML): camera, arm, hand-eye, workspace and safety limits."""
    query: str
    """The language query naming the target."""
    pipeline: PipelineConfig
    """The method (the table's height comes from the cell)."""


def _check_real_backend(stage: str, name: str) -> str:
    from graspview import registry

    try:
        spec = registry.spec(stage, name)
    except Exception as exc:
        raise GraspViewError(f"unknown {stage} backend {name!r}: {exc}") from exc
    if spec.label.endswith(SIM_ONLY_SUFFIX):
        raise GraspViewError(
            f"the {stage} backend {name!r} is simulator-only (it reads the simulator's truth); "
            f"choose a real one (graspview backends)"
        )
    return spec.label


def real_command(
    cell: Path,
    query: str,
    out: Path,
    nbv: int = 2,
    scorer: str = "heuristic",
    geometry: str = "vggt",
    *,
    grounding: str = "owlv2",
    segmentation: str = "sam2",
    planner: str = "antipodal",
    mode: str = "mv",
    scale: str = "auto",
    seed: int = 0,
    backend_options: dict[str, dict[str, Any]] | None = None,
    quiet: bool = False,
    connect: Callable[[Any], Any] | None = None,
    backends: dict[str, Any] | None = None,
) -> int:
    """One real episode; writes ``result.json`` and ``report.html`` into ``out``.

    Returns 0 when the episode ran (whatever its status), 1 when it ended in ``error``, 2 when the
    cell, the backends, ``out`` or the connection failed before it started (nothing is written
    and the arm is not touched). ``connect(cell_config) -> robot`` replaces the camera + Kinova
    connection (tests); ``backends`` injects stage -> instance (tests, custom models).
    ``result.json`` and ``report.html`` are written together (staged, renamed into ``out``).
    """
    from rich.console import Console
    from rich.markup import escape

    from graspview.cell import CellConfigError
    from graspview.episode import EpisodeStatus

    console = Console(stderr=True, quiet=quiet)
    errors = Console(stderr=True, soft_wrap=True)  # errors are printed even with --quiet
    t0 = time.perf_counter()

    def progress(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - t0:6.1f}s[/dim] {message}")

    injected = dict(backends or {})
    stages = {"geometry": geometry, "grounding": grounding, "segmentation": segmentation,
              "scorer": scorer, "planner": planner}  # fmt: skip
    try:
        cfg, config = _episode_config(
            cell, out, stages, injected, mode, nbv, scale, seed, backend_options
        )
        run = RealConfig(Path(cell), query, config)
    except (CellConfigError, GraspViewError, ValueError) as exc:
        errors.print(f"[red]error[/red]: {escape(str(exc))}")
        return 2
    # Models load before the arm is touched: a missing extra or weight file fails here.
    progress("loading the backends")
    try:
        built = _build_backends(stages, injected, config)
    except (GraspViewError, ImportError, OSError, ValueError) as exc:
        errors.print(f"[red]cannot load the backends[/red]: {escape(str(exc))}")
        return 2
    out = Path(out)
    try:
        robot = connect(cfg) if connect is not None else _connect(cfg)
    except (GraspViewError, ImportError, OSError) as exc:
        errors.print(
            f"[red]cannot start the cell[/red] {escape(repr(cfg.name))}: {escape(str(exc))}"
        )
        return 2
    result, artifacts = _run_episode(robot, cfg, config, built, query, progress, console)
    fault = getattr(robot, "fault", None)
    if fault:
        result = replace(result, reason=f"{result.reason} [robot fault latched: {fault}]")
    written = _write_outputs(out, result, artifacts, run)
    _print_summary(console, result, written, t0)
    return 0 if result.status is not EpisodeStatus.ERROR else 1


def _episode_config(
    cell: Path,
    out: Path,
    stages: dict[str, str],
    injected: dict[str, Any],
    mode: str,
    nbv: int,
    scale: str,
    seed: int,
    backend_options: dict[str, dict[str, Any]] | None,
) -> tuple[Any, PipelineConfig]:
    """Check ``out``, read the cell file, refuse RGB-D and simulator-only backends: the cell's
    configuration and the episode's."""
    from graspview.cell import load_cell
    from graspview.outputs import check_output_dir
    from graspview.pipeline import BackendsConfig, NBVConfig, PipelineConfig, ScaleConfig

    check_output_dir(out)
    cfg = load_cell(cell)
    if mode == "rgbd":
        raise GraspViewError("mode 'rgbd' needs a depth sensor; the real cell is RGB-only")
    for stage, name in stages.items():
        if stage not in injected:
            _check_real_backend(stage, name)  # refuses simulator-only backends
    config = PipelineConfig(
        mode=mode,
        seed=seed,
        backends=BackendsConfig(**stages, options=backend_options or {}),
        scale=ScaleConfig(source=scale, table_height_base=cfg.workspace.table_z),
        nbv=NBVConfig(budget=nbv if mode == "mv" else 0),
    )
    return cfg, config


def _build_backends(
    stages: dict[str, str], injected: dict[str, Any], config: PipelineConfig
) -> dict[str, Any]:
    """Every stage's backend: the injected instance, else built from the registry."""
    from graspview import registry

    return {
        stage: injected[stage]
        if stage in injected
        else registry.build(stage, name, **config.backends.options.get(stage, {}))
        for stage, name in stages.items()
    }


def _run_episode(
    robot: Any,
    cfg: Any,
    config: PipelineConfig,
    built: dict[str, Any],
    query: str,
    progress: Callable[[str], None],
    console: Console,
) -> tuple[EpisodeResult, EpisodeArtifacts]:
    """One episode on the connected arm: its result and artifacts. The arm is stopped on Ctrl-C
    or a crash, and closed in every case."""
    from rich.markup import escape

    from graspview.pipeline import GraspView

    try:
        progress(f"connected to {robot.name} ({cfg.name})")
        system = GraspView(
            config,
            grounder=built["grounding"],
            segmenter=built["segmentation"],
            reconstructor=built["geometry"],
            scorer=built["scorer"],
            planner=built["planner"],
            progress=progress,
        )
        result = system.run(robot, query, scene={"cell": cfg.name, "robot": robot.name})
        artifacts = system.last_artifacts
    except BaseException:  # Ctrl-C or a crash outside the episode boundary: stop the arm first
        stop = getattr(robot, "stop_motion", None)
        if callable(stop):
            console.print(escape(stop("real_command interrupted")))
        raise
    finally:
        close = getattr(robot, "close", None)
        if callable(close):
            close()
    return result, artifacts


def _write_outputs(
    out: Path, result: EpisodeResult, artifacts: EpisodeArtifacts, run: RealConfig
) -> list[Path]:
    """``result.json`` (with the configuration that produced it) and ``report.html``, staged and
    renamed into ``out`` together."""
    from graspview.outputs import StagedOutput
    from graspview.pipeline import config_to_dict, shareable
    from graspview.report import write_report

    staged = StagedOutput(out, REAL_OUTPUTS)
    with staged as stage:
        record = {**result.to_dict(), "config": shareable(config_to_dict(run))}
        (stage / "result.json").write_text(json.dumps(record, indent=2))
        write_report(result, artifacts, stage)
        written = staged.commit()
    return written


def _print_summary(
    console: Console, result: EpisodeResult, written: Sequence[Path], t0: float
) -> None:
    """The episode's status and reason, backends, NBVs, time and the files written."""
    from rich.markup import escape

    colour = "green" if result.success else "red"
    console.print(
        f"[{colour}]{result.status.value}[/{colour}]: {escape(result.reason)}\n"
        f"backends: {', '.join(f'{k}={v}' for k, v in sorted(result.backends.items()))}\n"
        f"NBVs: {result.nbv_count}\ntime: {result.time_summary(time.perf_counter() - t0)}\n"
        + "\n".join(f"wrote {p}" for p in written)
    )


def _connect(cfg: Any) -> Any:
    from graspview.robots.kinova import KinovaRobot

    return KinovaRobot.from_cell(cfg)


def reachability(cfg: Any, n: int = 3) -> tuple[int, int]:
    """How many of an n x n x n grid of top-down TCP poses in the TCP box the Gen3 model reaches
    (IK within the joint limits and no self/table collision): a sanity figure for the box."""
    from graspview.geometry.se3 import make_pose, rot_x
    from graspview.robots.kinematics import Gen3Kinematics

    lo, hi = cfg.limits.joint_limits_rad()
    kin = Gen3Kinematics(cfg.T_ee_cam, cfg.T_ee_tcp, lo, hi, table_z=cfg.workspace.table_z)
    ws = cfg.workspace
    axes = [np.linspace(a, b, n + 2)[1:-1] for a, b in zip(ws.tcp_lower, ws.tcp_upper)]
    down = rot_x(np.pi)  # approach (+z of the TCP) pointing down
    ok = total = 0
    for x in axes[0]:
        for y in axes[1]:
            for z in axes[2]:
                total += 1
                res = kin.solve(make_pose(down, [x, y, z]), "tcp", kin.home_q)
                if res.success and not kin.collisions_at(res.q):
                    ok += 1
    return ok, total


def check_cell_command(cell: Path) -> int:
    """Validate a cell file and report what it sets up; no hardware needed.

    0 when valid; 2 when the file cannot be read or is invalid (the message names the file and
    the key), including a workspace the arm cannot reach: the reach check of the cell file, and
    none of a grid of top-down TCP poses in the TCP box solvable on the Gen3 model."""
    from rich.console import Console
    from rich.markup import escape

    from graspview.cell import CellConfigError, load_cell
    from graspview.robots.safety import SafetyLimits

    console = Console()
    try:
        cfg = load_cell(cell)
        SafetyLimits.from_cell(cfg)
    except (CellConfigError, GraspViewError, ValueError) as exc:
        console.print(f"[red]invalid[/red]: {escape(str(exc))}", soft_wrap=True)
        return 2
    lines = _cell_summary(cell, cfg)
    try:
        ok, total = reachability(cfg)
        lines.append(f"model: {ok}/{total} top-down TCP grid poses in the TCP box are reachable")
    except Exception as exc:  # no model (mujoco missing): the file's own reach check stands
        ok, total = -1, 0
        lines.append(f"model: not built ({type(exc).__name__}: {exc})")
    if ok == 0:
        ws = cfg.workspace
        console.print(
            escape(
                f"invalid: {cell}: [workspace] the arm reaches none of {total} top-down TCP "
                f"poses on a grid in the TCP box {list(ws.tcp_lower)} - {list(ws.tcp_upper)} "
                "(IK within the joint limits, no self or table collision): the workspace cannot "
                "be reached"
            ),
            highlight=False,
            soft_wrap=True,
        )
        return 2
    lines.extend(_driver_lines(cfg.camera.kind))
    console.print(escape("\n".join(lines)), highlight=False, soft_wrap=True)
    return 0


def _cell_summary(cell: Path, cfg: Any) -> list[str]:
    """One line per section of a valid cell file: robot, camera, mount, workspace, limits,
    gripper."""
    r, c, he, ws, lim, g = (
        cfg.robot,
        cfg.camera,
        cfg.hand_eye,
        cfg.workspace,
        cfg.limits,
        cfg.gripper,
    )
    T = cfg.T_ee_cam
    residuals = ", ".join(f"{k} {v:g}" for k, v in he.residuals.items()) or "none recorded"
    password = f"from ${r.password_env}" if r.password_env else ("set" if r.password else "empty")
    camera = (f"realsense {c.serial or '(first found)'}" if c.kind == "realsense"
              else f"opencv {c.device}")  # fmt: skip
    return [
        f"valid: {cell} (cell {cfg.name!r})",
        f"robot: Kortex {r.address}:{r.port} as {r.username!r} (password {password}), IK {r.ik}, "
        f"tool xyz {list(r.tool_xyz_m)} m theta {list(r.tool_theta_deg)} deg",
        f"camera: {camera} {c.width}x{c.height}@{c.fps}"
        + (
            f", K fx={c.intrinsics[0]:g} fy={c.intrinsics[1]:g}"
            if c.intrinsics
            else ", factory intrinsics from the device"
        ),
        f"T_ee_cam: {he.method} ({he.calibrated_at or 'no date'}), t = "
        f"{np.round(T[:3, 3], 4).tolist()} m; residuals: {residuals}",
        f"workspace: TCP {list(ws.tcp_lower)} - {list(ws.tcp_upper)}, camera "
        f"{list(ws.camera_lower)} - {list(ws.camera_upper)}, table z {ws.table_z}",
        f"limits: joints at {lim.joint_speed_deg_s:g} deg/s (peak <= "
        f"{min(lim.max_joint_speed_deg_s):g}), lines at {lim.linear_speed_m_s:g} m/s (TCP <= "
        f"{lim.max_cartesian_speed_m_s:g} m/s, {lim.max_angular_speed_deg_s:g} deg/s), margin "
        f"{lim.collision_margin_m * 1000:g} mm",
        f"gripper: {g.kind}, {g.max_width_m * 1000:g} mm, TCP {g.tcp_offset_m:g} m from the flange",
    ]


def _driver_lines(camera_kind: str) -> list[str]:
    """Whether the Kinova driver (and, for a RealSense cell, its SDK) is installed."""
    import importlib.util

    lines = []
    for module, what in (("kortex_api", "Kinova driver"), ("pyrealsense2", "RealSense")):
        if module == "pyrealsense2" and camera_kind != "realsense":
            continue
        found = importlib.util.find_spec(module) is not None
        lines.append(f"{what} ({module}): {'installed' if found else 'NOT installed'}")
    if importlib.util.find_spec("kortex_api") is None:
        from graspview.robots.kortex import KORTEX_HINT

        lines.append(f"  {KORTEX_HINT}")
    return lines


__all__ = [
    "check_cell_command",
    "reachability",
    "real_command",
]
