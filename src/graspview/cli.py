"""The ``graspview`` command line.

Each command's body imports what it needs, so ``graspview --help`` loads no numerical or
simulation library (checked by tests/test_cli.py). Every command runs inside one error boundary
(:class:`GuardedGroup`, :mod:`graspview.boundary`): an expected error is one line and a documented
exit code, a bug is one line and a log file with the traceback; never a traceback on the terminal.
"""

from __future__ import annotations

import json
import sys
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from graspview.boundary import EXIT_CODES_TEXT, EXIT_INTERRUPTED

# The names of the (sub)commands being run, for the boundary's messages and log file names.
_COMMAND_PATH: list[str] = []
_GUARD_ACTIVE: list[bool] = []


class GuardedGroup(TyperGroup):
    """A command group whose invocation is the error boundary of every command below it.

    Typer's own exits (``typer.Exit``, usage errors, ``--help``) pass through; any other exception
    becomes one line and an exit code (:func:`graspview.boundary.report_exception`).
    """

    def resolve_command(self, ctx: typer.Context, args: list[str]) -> tuple[Any, Any, list[str]]:
        name, command, rest = super().resolve_command(ctx, args)
        if name:
            _COMMAND_PATH.append(name)
        return name, command, rest

    def invoke(self, ctx: typer.Context) -> Any:
        if _GUARD_ACTIVE:  # a nested group (bench, cell): the outermost one guards
            return super().invoke(ctx)
        from graspview.boundary import LogCapture, finish, report_exception

        _COMMAND_PATH.clear()
        _GUARD_ACTIVE.append(True)

        def echo(message: str) -> None:
            typer.echo(message, err=True)

        capture = LogCapture(" ".join(_COMMAND_PATH) or "graspview")
        try:
            with capture:
                try:
                    result = super().invoke(ctx)
                except typer.Exit as done:
                    capture.command = " ".join(_COMMAND_PATH) or "graspview"
                    finish(done.exit_code, capture, echo)
                    raise
                except (typer.Abort, typer.TyperException):
                    raise  # usage errors and aborts: click's own message and exit code
                except KeyboardInterrupt:
                    # Click would turn it into "Aborted!" and exit 1, the code of a failed run.
                    echo("interrupted")
                    raise typer.Exit(EXIT_INTERRUPTED) from None
                except Exception as exc:
                    capture.command = " ".join(_COMMAND_PATH) or "graspview"
                    code = report_exception(exc, capture, echo)
                    raise typer.Exit(code) from None
                capture.command = " ".join(_COMMAND_PATH) or "graspview"
                finish(0, capture, echo)
                return result
        finally:
            _GUARD_ACTIVE.clear()


app = typer.Typer(
    name="graspview",
    help="RGB-only active-perception robotic grasping in clutter: simulator, pipeline, benchmarks.",
    epilog=EXIT_CODES_TEXT,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=GuardedGroup,
)
bench_app = typer.Typer(
    help="Benchmarks that measure the simulator and the pipeline's parts.", cls=GuardedGroup
)
app.add_typer(bench_app, name="bench")
cell_app = typer.Typer(
    help="Robot cell files: one per real setup (robot, camera, hand-eye, limits).",
    cls=GuardedGroup,
)
app.add_typer(cell_app, name="cell")


class Occlusion(str, Enum):
    none = "none"
    easy = "easy"
    medium = "medium"
    hard = "hard"


def _emit_json(payload: object) -> None:
    typer.echo(json.dumps(payload, indent=2, sort_keys=True))


@app.command()
def perf(
    as_json: Annotated[bool, typer.Option("--json", help="Print the medians as JSON.")] = False,
    quick: Annotated[bool, typer.Option(help="Small sizes: a smoke run, not the figures.")] = False,
    sim: Annotated[bool, typer.Option(help="Also time the simulator and one demo episode.")] = True,
    repeats: Annotated[int, typer.Option(help="Repeats per figure (medians).", min=1)] = 7,
) -> None:
    """Time the geometry core, the simulator and one episode on this machine (medians)."""
    from graspview.commands.perf import perf_command

    raise typer.Exit(perf_command(as_json=as_json, quick=quick, repeats=repeats, sim=sim))


@app.command()
def backends(
    as_json: Annotated[bool, typer.Option("--json", help="Print the list as JSON.")] = False,
) -> None:
    """List every registered backend per stage, whether it is available here, and its extra."""
    from graspview import registry

    rows = [
        {
            "stage": s.stage,
            "name": s.name,
            "available": s.available(),
            "missing": s.missing(),
            "extra": s.extra,
            "summary": s.summary,
        }
        for s in registry.all_specs()
    ]
    if as_json:
        _emit_json(rows)
        return
    width = max((len(r["stage"]) + len(r["name"]) for r in rows), default=10) + 3
    for r in rows:
        state = "yes" if r["available"] else f"no (pip install 'graspview[{r['extra']}]')"
        key = f"{r['stage']}/{r['name']}"
        typer.echo(f"{key:<{width}} {state:<40} {r['summary']}")


@app.command()
def scene(
    target: Annotated[
        str, typer.Option(help="One of the eight paper targets, e.g. mango.")
    ] = "mango",
    occlusion: Annotated[Occlusion, typer.Option(help="Occlusion level of the initial view.")] = (
        Occlusion.hard
    ),
    distance: Annotated[float, typer.Option(help="Camera-to-target distance (m).")] = 0.5,
    seed: Annotated[int, typer.Option(help="Scene seed (same seed, same scene).")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/scene"),
) -> None:
    """Generate a simulated scene; write rgb.png, seg.png, depth.png and scene.json."""
    from graspview.commands.scene import scene_command

    raise typer.Exit(scene_command(target, occlusion.value, distance, seed, out))


class Mode(str, Enum):
    mv = "mv"
    sv = "sv"
    rgbd = "rgbd"


class Fusion(str, Enum):
    kinematic = "kinematic"
    model = "model"


class SegmentViews(str, Enum):
    all = "all"
    reference = "reference"


class ViewVote(str, Enum):
    off = "off"
    others = "others"
    all = "all"


class RobotChecks(str, Enum):
    cloud = "cloud"
    truth = "truth"


FUSION_HELP = (
    "How views are fused: kinematic (robot camera poses, one TSDF surface) or model (the model's "
    "own poses, stacked: the paper's)."
)
REFINE_HELP = "kinematic fusion: a capped ICP of each view against the best view (off by default)."


@app.command()
def demo(
    ctx: typer.Context,
    query: Annotated[str, typer.Option(help="Language query naming one of the eight targets.")] = (
        "the mango"
    ),
    mode: Annotated[Mode, typer.Option(help="mv (NBV), sv (single view) or rgbd (baseline).")] = (
        Mode.mv
    ),
    nbv: Annotated[int, typer.Option(help="NBV budget in mv mode.")] = 2,
    occlusion: Annotated[Occlusion, typer.Option(help="Occlusion level of the initial view.")] = (
        Occlusion.hard
    ),
    distance: Annotated[float, typer.Option(help="Initial camera-to-target distance (m).")] = 0.5,
    seed: Annotated[int, typer.Option(help="Scene and episode seed.")] = 0,
    geometry: Annotated[str, typer.Option(help="Geometry backend (graspview backends).")] = (
        "emulated"
    ),
    grounding: Annotated[str, typer.Option(help="Grounding backend.")] = "oracle",
    segmentation: Annotated[str, typer.Option(help="Segmentation backend.")] = "oracle",
    scorer: Annotated[str, typer.Option(help="View scorer backend.")] = "heuristic",
    planner: Annotated[str, typer.Option(help="Grasp planner backend.")] = "antipodal",
    scale: Annotated[str, typer.Option(help="Metric scale: auto, motion, table_plane, fixed.")] = (
        "auto"
    ),
    fusion: Annotated[Fusion, typer.Option(help=FUSION_HELP)] = Fusion.kinematic,
    refine: Annotated[bool, typer.Option(help=REFINE_HELP)] = False,
    robot_checks: Annotated[
        RobotChecks,
        typer.Option(
            help="What the simulated robot checks motions against: cloud (its fused cloud, as a "
            "real robot) or truth (the simulator's scene: an ablation)."
        ),
    ] = RobotChecks.cloud,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/demo"),
    record: Annotated[
        Path | None,
        typer.Option("--record", help="Also record the episode to this folder (graspview replay)."),
    ] = None,
    quiet: Annotated[bool, typer.Option(help="No progress display.")] = False,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="Run the configuration in this file again: a result.json, or a JSON / TOML "
            "file of the tree; options given on the command line override it.",
        ),
    ] = None,
) -> None:
    """The main job: one simulated episode end to end; writes result.json and report.html."""
    from graspview.commands.demo import DEMO_CLI_FLAGS, demo_command, demo_config_from_cli

    values = {name: _plain(ctx.params[name]) for name in DEMO_CLI_FLAGS}
    given = {name for name in DEMO_CLI_FLAGS if _on_command_line(ctx, name)}
    episode = demo_config_from_cli(values, given, config)
    raise typer.Exit(demo_command(episode, out, quiet=quiet, record_dir=record))


def _plain(value: Any) -> Any:
    """An option's value without its Enum wrapper."""
    return value.value if isinstance(value, Enum) else value


def _on_command_line(ctx: typer.Context, name: str) -> bool:
    from click.core import ParameterSource

    return ctx.get_parameter_source(name) is ParameterSource.COMMANDLINE


class Layout(str, Enum):
    packed = "packed"
    pile = "pile"


@app.command()
def clear(
    ctx: typer.Context,
    query: Annotated[
        str,
        typer.Option(
            help="What to remove: 'everything', a kind ('the mango', 'every can') or a category "
            "(fruit, food, container, target, distractor)."
        ),
    ] = "everything",
    layout: Annotated[
        Layout, typer.Option(help="packed (upright, side by side) or pile (dropped from a box).")
    ] = Layout.packed,
    objects: Annotated[int, typer.Option(help="Objects on the table.")] = 5,
    seed: Annotated[int, typer.Option(help="Scene and run seed.")] = 0,
    rounds: Annotated[
        int | None, typer.Option(help="Attempt budget (rounds); default 2 x objects + 1.")
    ] = None,
    max_failures: Annotated[
        int, typer.Option(help="Stop after this many failed rounds in a row.")
    ] = 2,
    policy: Annotated[
        str,
        typer.Option(
            help="How a round picks its object: graspable (largest visible first, the next one "
            "while an episode finds no grasp to execute) or largest (one episode)."
        ),
    ] = "graspable",
    mode: Annotated[Mode, typer.Option(help="mv (NBV), sv (single view) or rgbd (baseline).")] = (
        Mode.mv
    ),
    nbv: Annotated[int, typer.Option(help="NBV budget per round in mv mode.")] = 2,
    geometry: Annotated[str, typer.Option(help="Geometry backend.")] = "emulated",
    geometry_noise: Annotated[
        str, typer.Option(help="Emulated geometry's errors: default, none, pose or depth.")
    ] = "default",
    grounding: Annotated[str, typer.Option(help="Grounding backend.")] = "oracle",
    segmentation: Annotated[str, typer.Option(help="Segmentation backend.")] = "oracle",
    scorer: Annotated[str, typer.Option(help="View scorer backend.")] = "heuristic",
    planner: Annotated[str, typer.Option(help="Grasp planner backend.")] = "antipodal",
    fusion: Annotated[Fusion, typer.Option(help=FUSION_HELP)] = Fusion.kinematic,
    robot_checks: Annotated[
        RobotChecks, typer.Option(help="What the simulated robot checks motions against.")
    ] = RobotChecks.cloud,
    out: Annotated[Path, typer.Option(help="Output folder (re-run to resume).")] = Path(
        "out/clear"
    ),
    fresh: Annotated[bool, typer.Option(help="Start over instead of resuming from --out.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress display.")] = False,
) -> None:
    """Clear a simulated cluttered table: rounds of choose a target, GraspView episode, remove
    what was lifted; writes result.json and report.html (the VGN / GIGA clutter-removal rules)."""
    from graspview.clear import ClearInputError, ClearOptions
    from graspview.commands.clear import CLEAR_CLI_FLAGS, clear_command
    from graspview.demo import demo_config

    try:
        options = ClearOptions(
            layout=layout.value,
            objects=objects,
            query=query,
            seed=seed,
            max_rounds=rounds,
            max_consecutive_failures=max_failures,
            policy=policy,
            episode=demo_config(
                **{flag: _plain(ctx.params[name]) for name, flag in CLEAR_CLI_FLAGS.items()}
            ),
        )
        code = clear_command(options, out, quiet=quiet, fresh=fresh)
    except ClearInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    raise typer.Exit(code)


GRASP_RGB_HELP = (
    "Colour image(s); repeat for posed RGB-only views. The first is the reference view: grasps "
    "are in its camera frame."
)
SEGMENT_VIEWS_HELP = (
    "RGB-only path: all segments every view, its prompt carried from the first image's mask "
    "through the poses and the reconstruction (a view the target is not visible in gets no mask, "
    "noted in grasps.json), and the fusion votes the target over all masks; reference segments "
    "the first image only."
)
VIEW_VOTE_HELP = (
    "RGB-only path with --segment-views all: cut the views' masks again under the vote of the "
    "other views' masks, carried through the reconstruction's depth (grabcut only): others the "
    "views cut from transferred prompts, all the first image too, off none."
)


@app.command()
def grasp(
    rgb: Annotated[list[Path], typer.Option("--rgb", help=GRASP_RGB_HELP)],
    intrinsics: Annotated[
        Path | None, typer.Option(help="K.json (3x3 'K' or fx/fy/cx/cy) or a GraspNet meta.mat.")
    ] = None,
    out: Annotated[
        Path, typer.Option(help="Output folder (grasps.json, grasps_cam.npy, mask.png, report).")
    ] = Path("out/grasp"),
    depth: Annotated[
        Path | None,
        typer.Option(help="Depth image registered to --rgb (16-bit PNG or .npy): the RGB-D path."),
    ] = None,
    depth_scale: Annotated[
        float, typer.Option(help="Stored depth units per metre (1000: millimetres).")
    ] = 1000.0,
    poses: Annotated[
        Path | None, typer.Option(help="poses.json with T_base_cam (4x4, metres) per --rgb image.")
    ] = None,
    prompt_box: Annotated[
        tuple[float, float, float, float] | None,
        typer.Option(help="Target box x0 y0 x1 y1 in pixels of the first image."),
    ] = None,
    prompt_point: Annotated[
        tuple[float, float] | None, typer.Option(help="A target pixel u v of the first image.")
    ] = None,
    query: Annotated[
        str | None, typer.Option(help="Text query (needs --grounder with model weights).")
    ] = None,
    grounder: Annotated[
        str | None, typer.Option(help="Grounding backend for --query (owlv2, grounding-dino, vlm).")
    ] = None,
    grounder_model: Annotated[str | None, typer.Option(help="Local model_path for --grounder.")] = (
        None
    ),
    segmenter: Annotated[
        str, typer.Option(help="Segmentation backend (grabcut: CPU, no weights; sam2: weights).")
    ] = "grabcut",
    planner: Annotated[
        str, typer.Option(help="Grasp planner backend (antipodal; graspnet where installed).")
    ] = "antipodal",
    geometry: Annotated[str, typer.Option(help="Reconstruction backend, RGB-only path.")] = "mvs",
    workspace_mask: Annotated[
        Path | None, typer.Option(help="Mask image of the workspace (non-zero = inside).")
    ] = None,
    force: Annotated[
        bool, typer.Option(help="Go on when the depth looks like the wrong units.")
    ] = False,
    fusion: Annotated[Fusion, typer.Option(help=FUSION_HELP + " RGB-only path.")] = (
        Fusion.kinematic
    ),
    refine: Annotated[bool, typer.Option(help=REFINE_HELP)] = False,
    segment_views: Annotated[SegmentViews, typer.Option(help=SEGMENT_VIEWS_HELP)] = (
        SegmentViews.all
    ),
    view_vote: Annotated[ViewVote, typer.Option(help=VIEW_VOTE_HELP)] = ViewVote.off,
) -> None:
    """Grasps on your own capture: one RGB-D frame, or posed RGB views."""
    from graspview.capture.result import CaptureGraspConfig
    from graspview.commands.grasp import grasp_command

    options = {"grounding": {"model_path": grounder_model}} if grounder_model else None
    config = CaptureGraspConfig(
        fusion=fusion.value,
        fusion_refine=refine,
        segment_views=segment_views.value,
        view_vote=view_vote.value,
    )
    code = grasp_command(
        rgb, depth, depth_scale, intrinsics, poses, prompt_box, prompt_point, query, segmenter,
        planner, geometry, workspace_mask, force, out, grounder=grounder, backend_options=options,
        config=config,
    )  # fmt: skip
    raise typer.Exit(code)


@app.command()
def calibrate(
    out: Annotated[Path, typer.Option(help="Output folder (handeye.json, views/).")] = Path(
        "out/calibration"
    ),
    cell: Annotated[
        Path | None,
        typer.Option(
            help="Cell file: drive its robot (alone) or, with --from, only save T_ee_cam into it."
        ),
    ] = None,
    sim: Annotated[bool, typer.Option(help="Calibrate the simulated arm (a test rig).")] = False,
    from_dir: Annotated[
        Path | None,
        typer.Option(
            "--from",
            help="Solve views captured earlier: a folder with board.json, intrinsics.json, "
            "poses.json and the images (docs/calibration-format.md); any run's --out is one.",
        ),
    ] = None,
    board: Annotated[
        Path | None,
        typer.Option(help="board.json of the ChArUco board (default: 7x5 40 mm DICT_5X5_100)."),
    ] = None,
    views: Annotated[int, typer.Option(help="Board views to capture (--sim / --cell).")] = 15,
    seed: Annotated[int, typer.Option(help="Seed of the view poses (and of the sim mount).")] = 0,
    no_images: Annotated[
        bool, typer.Option(help="Do not save the views with detections drawn (views/).")
    ] = False,
    min_views: Annotated[int, typer.Option(help="Gate: fewest views with the board.")] = 6,
    max_mount_distance: Annotated[
        float, typer.Option(help="Gate: largest camera-to-flange distance (m).")
    ] = 0.25,
    max_spread: Annotated[
        float, typer.Option(help="Gate: largest RMS spread of the implied board corners (mm).")
    ] = 10.0,
    max_holdout_px: Annotated[
        float, typer.Option(help="Gate: largest leave-one-out reprojection RMS (px).")
    ] = 3.0,
    max_disagreement_mm: Annotated[
        float, typer.Option(help="Gate: how far (mm) agreeing methods may be from the chosen.")
    ] = 10.0,
    max_disagreement_deg: Annotated[
        float, typer.Option(help="Gate: how far (deg) agreeing methods may be from the chosen.")
    ] = 2.0,
    time_budget: Annotated[float, typer.Option(help="Wall-time budget of the solve (s).")] = 20.0,
) -> None:
    """Hand-eye calibration (T_ee_cam) from ChArUco board views; Tsai, Park and others compared,
    judged by a quality gate before anything is saved (exit 1 when it refuses)."""
    from graspview.calibration.gate import GateLimits
    from graspview.calibration.handeye import CalibrationError, SolveBudget
    from graspview.commands.calibrate import calibrate_command

    try:
        limits = GateLimits(
            min_views=min_views,
            max_mount_distance_m=max_mount_distance,
            max_board_spread_mm=max_spread,
            max_holdout_reprojection_px=max_holdout_px,
            max_disagreement_mm=max_disagreement_mm,
            max_disagreement_deg=max_disagreement_deg,
        )
        budget = SolveBudget(time_s=time_budget)
    except CalibrationError as exc:
        typer.echo(f"error: {exc}")
        raise typer.Exit(2) from exc
    raise typer.Exit(
        calibrate_command(
            cell,
            sim,
            views,
            out,
            from_dir=from_dir,
            board_file=board,
            seed=seed,
            limits=limits,
            budget=budget,
            save_images=not no_images,
        )
    )


class RealMode(str, Enum):
    mv = "mv"
    sv = "sv"


@app.command()
def replay(
    recording: Annotated[Path, typer.Argument(help="A recording folder (demo --record DIR).")],
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/replay"),
    geometry: Annotated[
        str | None,
        typer.Option(
            help="Geometry backend; default the recorded one; 'recorded' serves its outputs."
        ),
    ] = None,
    grounding: Annotated[
        str | None, typer.Option(help="Grounding backend (or 'recorded').")
    ] = None,
    segmentation: Annotated[
        str | None, typer.Option(help="Segmentation backend (or 'recorded').")
    ] = None,
    scorer: Annotated[str | None, typer.Option(help="View scorer backend (or 'recorded').")] = None,
    planner: Annotated[
        str | None, typer.Option(help="Grasp planner backend (or 'recorded').")
    ] = None,
    quiet: Annotated[bool, typer.Option(help="Print nothing.")] = False,
) -> None:
    """Re-run a recorded episode's perception and planning offline; report what changed."""
    from graspview.commands.replay import replay_command

    raise typer.Exit(
        replay_command(
            recording,
            out,
            geometry=geometry,
            grounding=grounding,
            segmentation=segmentation,
            scorer=scorer,
            planner=planner,
            quiet=quiet,
        )
    )


@cell_app.command("check")
def cell_check(cell: Annotated[Path, typer.Argument(help="Cell file (TOML).")]) -> None:
    """Validate a cell file and summarise it (no hardware needed)."""
    from graspview.commands.real import check_cell_command

    raise typer.Exit(check_cell_command(cell))


@app.command()
def real(
    query: Annotated[str, typer.Argument(help="Language query naming the target.")],
    cell: Annotated[Path, typer.Option(help="Cell file (TOML): robot, camera, T_ee_cam, limits.")],
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/real"),
    mode: Annotated[RealMode, typer.Option(help="mv (NBV) or sv (single view).")] = RealMode.mv,
    nbv: Annotated[int, typer.Option(help="NBV budget in mv mode.")] = 2,
    geometry: Annotated[str, typer.Option(help="Geometry backend (vggt, mvs, ...).")] = "vggt",
    grounding: Annotated[str, typer.Option(help="Grounding backend.")] = "owlv2",
    segmentation: Annotated[str, typer.Option(help="Segmentation backend.")] = "sam2",
    scorer: Annotated[str, typer.Option(help="View scorer backend.")] = "heuristic",
    planner: Annotated[str, typer.Option(help="Grasp planner backend.")] = "antipodal",
    scale: Annotated[str, typer.Option(help="Metric scale: auto, motion, table_plane.")] = "auto",
    seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
    quiet: Annotated[bool, typer.Option(help="No progress display.")] = False,
) -> None:
    """Run one episode on a real Kinova Gen3 (kortex_api) with its wrist camera."""
    from graspview.commands.real import real_command

    raise typer.Exit(
        real_command(
            cell,
            query,
            out,
            nbv,
            scorer,
            geometry,
            grounding=grounding,
            segmentation=segmentation,
            planner=planner,
            mode=mode.value,
            scale=scale,
            seed=seed,
            quiet=quiet,
        )
    )


@bench_app.command("physics")
def bench_physics(
    trials: Annotated[int, typer.Option(help="Grasps per object.", min=1)] = 5,
    seed: Annotated[int, typer.Option(help="Base seed.", min=0)] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON only.")] = False,
) -> None:
    """Scripted grasps from true object poses on a clear table (gripper, friction, objects)."""
    from graspview.sim.physics import physics_bench

    result = physics_bench(trials=trials, seed=seed)
    if as_json:
        _emit_json(result)
    else:
        typer.echo(f"success rate {result['success_rate']:.2f} over {result['trials']} trials")
        for name, rate in sorted(result["per_object"].items()):
            typer.echo(f"  {name:<20} {rate:.2f}")


@bench_app.command("planner")
def bench_planner(
    planner: Annotated[str, typer.Option(help="Grasp planner backend.")] = "antipodal",
    trials: Annotated[int, typer.Option(help="Isolated placements per object.", min=0)] = 10,
    clutter_trials: Annotated[int, typer.Option(help="Cluttered scenes per object.", min=0)] = 10,
    seed: Annotated[int, typer.Option(help="Base seed.", min=0)] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON only.")] = False,
) -> None:
    """Grasp planner + physical execution from one true-depth view: isolated and cluttered."""
    from graspview.bench.planner import planner_bench_command
    from graspview.errors import UsageError

    if trials + clutter_trials == 0:
        raise UsageError("--trials and --clutter-trials are both 0: nothing to run")
    raise typer.Exit(
        planner_bench_command(
            planner=planner,
            placements=trials,
            clutter_scenes=clutter_trials,
            seed=seed,
            as_json=as_json,
        )
    )


@bench_app.command("perception-quality")
def bench_perception_quality(
    n_nbv: Annotated[
        int, typer.Option(help="Hard-occlusion scenes for the scorer bar.", min=1)
    ] = 40,
    n_scale: Annotated[int, typer.Option(help="Two-view scenes for the scale bar.", min=1)] = 16,
    seed: Annotated[int, typer.Option(help="Base seed.", min=0)] = 0,
    out: Annotated[Path | None, typer.Option(help="Write the JSON here too.")] = None,
) -> None:
    """The perception bars: emulated scale recovery, heuristic vs random vs oracle view choice."""
    from graspview.bench.perception_quality import perception_quality_command

    raise typer.Exit(
        perception_quality_command(n_nbv_scenes=n_nbv, n_scale_scenes=n_scale, seed=seed, out=out)
    )


@bench_app.command("mvs-quality")
def bench_mvs_quality(
    scenes: Annotated[
        int, typer.Option(help="Sim scenes (target i % 8, no occlusion).", min=1)
    ] = 16,
    width: Annotated[
        int, typer.Option(help="Image width of the two views.", min=16, max=4096)
    ] = 320,
    height: Annotated[
        int, typer.Option(help="Image height of the two views.", min=16, max=4096)
    ] = 240,
    data: Annotated[
        Path | None,
        typer.Option(
            help="A folder of real posed views (docs/posed-folder.md): measure against its depth "
            "instead of simulating."
        ),
    ] = None,
    depth_scale: Annotated[
        float, typer.Option(help="With --data: stored depth units per metre.", min=1e-9)
    ] = 1000.0,
    out: Annotated[
        Path | None,
        typer.Option(help="With --data: write report.html, results.json and pictures here."),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Posed-stereo depth error, completeness and time: on sim scenes (textured and untextured
    objects) or, with --data, on real posed views against their depth."""
    if data is not None:
        from graspview.bench.mvs_quality import mvs_quality_folder_command

        raise typer.Exit(mvs_quality_folder_command(data, depth_scale, out, json_out))
    from graspview.bench.mvs_quality import mvs_quality_command

    raise typer.Exit(mvs_quality_command(scenes, width, height, json_out))


@bench_app.command("segment-quality")
def bench_segment_quality(
    data: Annotated[
        Path | None,
        typer.Option(
            help="A folder of real posed views with reference masks (docs/posed-folder.md); "
            "without it, seeded sim scenes against the simulator's masks."
        ),
    ] = None,
    reference: Annotated[
        Path | None,
        typer.Option(help="With --data: reference polygons (data/annotations/README.md)."),
    ] = None,
    label: Annotated[
        list[str] | None,
        typer.Option(help="With --data: NAME=VALUE, reference masks from labels/<id>*.png."),
    ] = None,
    scenes: Annotated[int, typer.Option(help="Sim scenes (target i % 8).")] = 8,
    depth_scale: Annotated[float, typer.Option(help="Stored depth units per metre.")] = 1000.0,
    out: Annotated[Path | None, typer.Option(help="Write results.json here.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    posed: Annotated[
        bool,
        typer.Option(
            help="With --data: also the posed inputs (mvs depth from the folder's poses, the "
            "cross-view vote); costs one mvs reconstruction of the folder."
        ),
    ] = True,
) -> None:
    """IoU / precision / recall of the CPU segmenters from a box and from a point prompt, on real
    posed views (--data) or on sim scenes."""
    from graspview.bench.segment_quality import segment_quality_command

    raise typer.Exit(
        segment_quality_command(
            data, reference=reference, labels=tuple(label or ()), scenes=scenes,
            depth_scale=depth_scale, json_out=json_out, out=out, posed=posed,
        )
    )  # fmt: skip


# The paper's protocols (names kept in sync with graspview.bench.protocols.PROTOCOLS by a test).
PAPER_PROTOCOLS = {
    "objects": "Table I: the eight targets x w/o, w/ occlusion x RGB-D SV, GraspView SV, MV.",
    "nbv": "Table II: NBV budget 0-3 x easy, medium, hard occlusion.",
    "distance": "Table III: camera at 0.30, 0.50, 0.70 m x RGB-D, GraspView.",
    "alignment": "Table IV: lambda fixed at 1 vs recovered: lambda, pose errors.",
    "scorers": "Random / heuristic / oracle (/ vlm) scorers on hard occlusion.",
    "ladder": "Where success goes: the same scenes through rungs from true surfaces to mvs.",
    "clear": "Clutter removal (VGN / GIGA): GSR and DR per method and planner, pile and packed.",
    "all": "Every protocol above, one folder each, plus one tables.md (clear: a smoke grid).",
}
# Protocols with a command of their own below (their options differ from the episode grids').
OWN_COMMANDS = frozenset({"clear"})


def _protocol_command(protocol: str, summary: str) -> None:
    def command(
        trials: Annotated[int, typer.Option(help="Episodes per cell.")] = 20,
        workers: Annotated[int, typer.Option(help="Parallel episode processes.")] = 1,
        out: Annotated[Path, typer.Option(help="Output folder (re-run to resume).")] = Path(
            f"bench-out/{protocol}"
        ),
        engine: Annotated[str, typer.Option(help="local (process pool) or ray.")] = "local",
        seed: Annotated[int, typer.Option(help="Base seed.")] = 0,
        ray_address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
        vlm_base_url: Annotated[
            str | None, typer.Option(help="OpenAI-compatible server for the vlm scorer.")
        ] = None,
        vlm_model: Annotated[str | None, typer.Option(help="Model name on that server.")] = None,
        fusion: Annotated[
            Fusion | None, typer.Option(help=FUSION_HELP + " Default: each cell's own.")
        ] = None,
        refine: Annotated[
            bool | None, typer.Option(help=REFINE_HELP + " Default: each cell's own.")
        ] = None,
        planner: Annotated[
            str | None, typer.Option(help="Grasp planner of every cell (graspview backends).")
        ] = None,
        geometries: Annotated[
            str, typer.Option(help="Geometry backends of the objects and nbv RGB cells.")
        ] = "emulated,mvs",
        only: Annotated[
            list[str] | None,
            typer.Option(help="Run only the cells whose id contains this (repeatable)."),
        ] = None,
    ) -> None:
        from graspview.commands.bench import bench_command

        overrides: dict[str, object] = {}
        if fusion is not None:
            overrides["fusion"] = fusion.value
        if refine is not None:
            overrides["fusion_refine"] = refine
        if planner is not None:
            overrides["planner"] = planner
        raise typer.Exit(
            bench_command(
                protocol,
                trials=trials,
                workers=workers,
                out=out,
                engine=engine,
                seed=seed,
                ray_address=ray_address,
                vlm_base_url=vlm_base_url,
                vlm_model=vlm_model,
                overrides=overrides,
                geometries=tuple(g.strip() for g in geometries.split(",") if g.strip()),
                only=tuple(only or ()),
            )
        )

    command.__doc__ = summary + " Writes episodes.jsonl, summary.json, tables.md and plots."
    bench_app.command(protocol)(command)


for _name, _summary in PAPER_PROTOCOLS.items():
    if _name not in OWN_COMMANDS:
        _protocol_command(_name, _summary)


class BenchLayout(str, Enum):
    packed = "packed"
    pile = "pile"
    both = "both"


@bench_app.command("clear")
def bench_clear(
    layout: Annotated[BenchLayout, typer.Option(help="packed, pile or both.")] = BenchLayout.both,
    objects: Annotated[int, typer.Option(help="Objects per scene.")] = 5,
    rounds: Annotated[
        int | None, typer.Option(help="Attempt budget per run; default 2 x objects + 1.")
    ] = None,
    trials: Annotated[int, typer.Option(help="Clearing runs (scenes) per cell.")] = 20,
    workers: Annotated[int, typer.Option(help="Parallel run processes.")] = 1,
    out: Annotated[Path, typer.Option(help="Output folder (re-run to resume).")] = Path(
        "bench-out/clear"
    ),
    seed: Annotated[int, typer.Option(help="Base seed.")] = 0,
    methods: Annotated[str, typer.Option(help="Methods: mv, sv, rgbd (comma-separated).")] = (
        "mv,sv,rgbd"
    ),
    planners: Annotated[str, typer.Option(help="Grasp planners (comma-separated).")] = (
        "antipodal,contact-graspnet"
    ),
    query: Annotated[str, typer.Option(help="What each run removes (graspview clear).")] = (
        "everything"
    ),
    policy: Annotated[
        str, typer.Option(help="How a round picks its object: graspable or largest.")
    ] = "graspable",
    geometry_noise: Annotated[
        str | None, typer.Option(help="Emulated geometry's errors (default, none, pose, depth).")
    ] = None,
    fusion: Annotated[Fusion | None, typer.Option(help=FUSION_HELP)] = None,
    engine: Annotated[str, typer.Option(help="local (process pool) or ray.")] = "local",
    ray_address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
) -> None:
    """Clutter removal as VGN and GIGA report it: GSR and DR per method x planner x layout, with
    GIGA's published numbers beside ours. Writes episodes.jsonl (one row per run), summary.json,
    metrics.json and tables.md."""
    from graspview.clear import ClearInputError
    from graspview.commands.bench import bench_clear_command

    overrides: dict[str, object] = {}
    if geometry_noise is not None:
        overrides["geometry_noise"] = geometry_noise
    if fusion is not None:
        overrides["fusion"] = fusion.value
    layouts = ("packed", "pile") if layout is BenchLayout.both else (layout.value,)
    try:
        code = bench_clear_command(
            layouts=layouts, objects=objects, rounds=rounds, trials=trials, workers=workers,
            out=out, seed=seed, methods=_csv(methods), planners=_csv(planners), query=query,
            overrides=overrides, engine=engine, ray_address=ray_address, policy=policy,
        )  # fmt: skip
    except ClearInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    raise typer.Exit(code)


def _csv(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


# Every command's --help ends with the exit codes (one list for all commands).
for _typer in (app, bench_app, cell_app):
    for _info in _typer.registered_commands:
        if _info.epilog is None:
            _info.epilog = EXIT_CODES_TEXT


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:  # between commands (the boundary handles it inside one)
        typer.echo("interrupted", err=True)
        sys.exit(EXIT_INTERRUPTED)


if __name__ == "__main__":
    main()
