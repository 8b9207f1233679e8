"""``graspview bench planner``: a planner's grasp success in the MuJoCo workcell from one view.

Protocol (per trial): place the object(s) on a clear table at a random position and yaw, let them
settle, move the wrist camera to a view looking at the target from above and in front, capture
the simulator's true depth and segmentation, unproject the target's pixels (object cloud) and all
pixels minus the robot's own gripper (scene cloud), plan in the camera frame, post-process to base
TCP poses, execute with checks and fallbacks (:mod:`graspview.grasping.execute`), and judge with
the simulator's criterion (:func:`graspview.sim.physics.judge_grasp`: >= 5 cm lifted, held between
both fingers). Isolated trials: each target alone; clutter trials: the target among distractors
placed without overlap (none hides it from the view).

It is a bench beside the others rather than part of :mod:`graspview.grasping`: it drives the
simulator, which stands above the planners it tests.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import inv_pose, transform_points
from graspview.grasping.base import GraspInputError, GraspPlanner, GraspSet
from graspview.grasping.execute import ExecutionConfig, execute_grasps
from graspview.grasping.postprocess import PostprocessConfig, postprocess
from graspview.hardware.gripper import points_in_gripper

#: Camera placement relative to the target for the single grasp view: back towards the robot and up.
VIEW_OFFSETS = ((-0.22, 0.0, 0.36), (-0.15, 0.12, 0.38), (-0.15, -0.12, 0.38), (-0.05, 0.0, 0.42))
SCENE_VOXEL_M = 0.003


@dataclass(frozen=True)
class TrialResult:
    kind: str
    clutter: bool
    success: bool
    first_attempt_success: bool
    plan_ms: float
    n_grasps: int
    reasons: tuple[str, ...]
    detail: str = ""


def _voxel(points: NDArray[np.float64], voxel: float) -> NDArray[np.float64]:
    from graspview.grasping.antipodal import voxel_downsample

    return voxel_downsample(points, voxel)


def _placements(kind: str, rng: np.random.Generator, n_distractors: int) -> list[Any]:
    from graspview.sim import objects
    from graspview.sim.types import ObjectPlacement
    from graspview.sim.world import TABLE_TOP_Z

    def place(k: str, name: str, xy: tuple[float, float]) -> Any:
        z = TABLE_TOP_Z + objects.rest_height(k) + 0.002
        return ObjectPlacement(
            kind=k, name=name, position=(xy[0], xy[1], z), yaw=float(rng.uniform(-np.pi, np.pi))
        )

    target_xy = (float(rng.uniform(0.45, 0.60)), float(rng.uniform(-0.12, 0.12)))
    out = [place(kind, kind, target_xy)]
    if n_distractors == 0:
        return out

    def radius(k: str) -> float:
        sx, sy, _ = objects.object_spec(k).size_m
        return 0.5 * float(np.hypot(sx, sy))

    taken = [(target_xy, radius(kind))]
    pool = list(objects.DISTRACTORS)
    for i in range(n_distractors):
        k = pool[int(rng.integers(len(pool)))]
        r = radius(k)
        for _ in range(50):
            # Beside the target (left/right or behind), never between it and the camera.
            ang = float(rng.uniform(-0.6 * np.pi, 0.6 * np.pi))
            d = taken[0][1] + r + float(rng.uniform(0.01, 0.05))
            xy = (target_xy[0] + d * np.cos(ang), target_xy[1] + d * np.sin(ang))
            if all(np.hypot(xy[0] - c[0], xy[1] - c[1]) > rc + r + 0.01 for c, rc in taken):
                out.append(place(k, f"distractor_{i}_{k}", xy))
                taken.append((xy, r))
                break
    return out


def _grasp_view(robot: Any, target_pos: NDArray[np.float64]) -> bool:
    from graspview.geometry.camera import look_at

    for off in VIEW_OFFSETS:
        T = look_at(target_pos + np.asarray(off), target_pos, [0.0, 0.0, -1.0])
        if robot.move_camera_to(T).ok:
            return True
    return False


@dataclass(frozen=True)
class _View:
    """One trial's grasp view: the target's and the scene's clouds (camera frame), the camera's
    pose and gravity in the camera frame."""

    obj_cam: NDArray[np.float64]
    scene_cam: NDArray[np.float64]
    T_base_cam: NDArray[np.float64]
    gravity_cam: NDArray[np.float64]


@dataclass(frozen=True)
class _Plan:
    """What the planner returned (None: it refused the input, ``detail`` says why) and how long
    its ``plan`` took."""

    grasps: GraspSet | None
    plan_ms: float
    detail: str = ""


@dataclass(frozen=True)
class _Stage:
    """A trial's settled world: the simulator, its robot, the target and its resting height."""

    world: Any
    robot: Any
    kind: str
    clutter: bool
    rest_z: float


def run_trial(
    planner: GraspPlanner,
    kind: str,
    rng: np.random.Generator,
    *,
    n_distractors: int = 0,
    seed: int = 0,
    execution: ExecutionConfig | None = None,
    post: PostprocessConfig | None = None,
    plan_rng: np.random.Generator | None = None,
) -> TrialResult:
    """One bench trial (see the module docstring). ``rng`` places the objects; ``plan_rng``
    (default: ``rng``) is the planner's, so that planners drawing different amounts of randomness
    still meet the same scenes when each trial gets its own pair."""
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import build_world

    clutter = n_distractors > 0
    world = build_world(_placements(kind, rng, n_distractors), seed=seed)
    try:
        world.settle(max_time_s=1.5, tol=5e-3)
        robot = SimRobot(world, seed=seed, with_truth=True)
        T_obj = world.object_pose(kind)
        stage = _Stage(world, robot, kind, clutter, float(T_obj[2, 3]))
        if not _grasp_view(robot, T_obj[:3, 3]):
            return TrialResult(
                kind, clutter, False, False, float("nan"), 0, (), "no reachable grasp view"
            )
        view = _observe(robot, kind)
        plan = _timed_plan(planner, view, rng if plan_rng is None else plan_rng)
        if plan.grasps is None:
            return TrialResult(kind, clutter, False, False, plan.plan_ms, 0, (), plan.detail)
        ranked = postprocess(plan.grasps, view.T_base_cam, robot.T_base_tcp(), post)
        if len(ranked) == 0:
            return TrialResult(kind, clutter, False, False, plan.plan_ms, 0, (), ranked.reason)
        return _execute_and_judge(stage, view, ranked, len(plan.grasps), plan.plan_ms, execution)
    finally:
        world.close()


def _observe(robot: Any, kind: str) -> _View:
    """Capture the true depth and segmentation: the target's cloud and the scene's (less the
    robot's own gripper, voxelised), camera frame."""
    from graspview.pointcloud.unproject import depth_to_points

    obs = robot.capture()
    if obs.truth is None:
        raise RuntimeError("the simulated robot returned no ground truth (with_truth=True was set)")
    target_index = obs.truth.object_names.index(kind)
    depth = obs.truth.depth
    obj_cam = depth_to_points(depth, obs.K, obs.truth.segmentation == target_index)
    scene_cam = depth_to_points(depth, obs.K)
    T_base_cam = obs.T_base_cam
    # Drop the robot's own gripper (in view at the image bottom) from the scene cloud.
    T_cam_tcp = inv_pose(T_base_cam) @ robot.T_base_tcp()
    own = points_in_gripper(scene_cam, T_cam_tcp)
    scene_cam = _voxel(scene_cam[~own], SCENE_VOXEL_M)
    gravity_cam = T_base_cam[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    return _View(obj_cam, scene_cam, T_base_cam, gravity_cam)


def _timed_plan(planner: GraspPlanner, view: _View, rng: np.random.Generator) -> _Plan:
    """Plan on the view, timing the planner's ``plan`` call."""
    t0 = time.perf_counter()
    try:
        grasps = planner.plan(
            view.obj_cam,
            view.scene_cam,
            rng=rng,
            approach_hint_cam=view.gravity_cam,
            gravity_cam=view.gravity_cam,
        )
    except GraspInputError as exc:  # e.g. too few target points for a learned planner
        plan_ms = 1000.0 * (time.perf_counter() - t0)
        return _Plan(None, plan_ms, f"planner_input: {exc}")
    plan_ms = 1000.0 * (time.perf_counter() - t0)
    return _Plan(grasps, plan_ms)


def _execute_and_judge(
    stage: _Stage,
    view: _View,
    ranked: Any,
    n_grasps: int,
    plan_ms: float,
    execution: ExecutionConfig | None,
) -> TrialResult:
    """Execute the ranked grasps with checks and fallbacks; judge the lift as the simulator does."""
    from graspview.sim.physics import judge_grasp

    robot, kind = stage.robot, stage.kind
    cloud_base = transform_points(view.T_base_cam, view.scene_cam)
    result = execute_grasps(robot, ranked, cloud_base, execution)
    if result.success:
        robot.hold(1.0)  # the judge's criterion must still hold after a second in the air
    success = bool(result.success and judge_grasp(stage.world, kind, stage.rest_z))
    detail = result.reason
    if result.success and not success:
        detail = "judge_failed: held after the lift, but not 5 cm up between both fingers after 1 s"
    moved = [a for a in result.attempts if a.moved]
    first = bool(success and len(moved) == 1 and moved[0].reason.value == "success")
    return TrialResult(
        kind,
        stage.clutter,
        success,
        first,
        plan_ms,
        n_grasps,
        tuple(a.reason.value for a in result.attempts),
        detail,
    )


def _outcome(t: TrialResult) -> str:
    """A failed trial's cause: the last attempt's reason, or the planner's / judge's."""
    if t.detail.startswith("judge_failed") or not t.reasons:
        return t.detail.split(":")[0] or "unknown"
    return t.reasons[-1]


@dataclass(frozen=True)
class _Protocol:
    """What every trial of one bench run shares: the target kinds, trials per kind (isolated and
    cluttered), distractors per cluttered scene, the world's seed and the execution settings."""

    kinds: tuple[str, ...]
    placements: int
    clutter_scenes: int
    n_distractors: int
    seed: int
    execution: ExecutionConfig


def planner_bench(
    planner: str = "antipodal",
    *,
    placements: int = 10,
    clutter_scenes: int = 10,
    n_distractors: int = 3,
    seed: int = 0,
    kinds: tuple[str, ...] | None = None,
    max_attempts: int = 5,
) -> dict[str, Any]:
    """Run the planner bench; returns the issue's JSON keys plus details.

    ``success_rate``: isolated trials (``placements`` per target kind); ``clutter_success_rate``:
    ``clutter_scenes`` trials per target kind among ``n_distractors`` distractors (0 scenes -> NaN);
    ``trials``: total trials; ``per_object``: per-kind isolated and clutter rates;
    ``plan_ms_median``: median wall time of ``planner.plan`` over all trials; ``planner_label``:
    how the planner's results are labelled (e.g. learned or hand-written). Scenes depend only on
    ``seed`` and the trial's index, so planners are compared on the same scenes.
    """
    from graspview import registry
    from graspview.sim import objects

    if placements < 0 or clutter_scenes < 0 or placements + clutter_scenes == 0:
        raise ValueError("need placements >= 0, clutter_scenes >= 0 and at least one trial")
    impl: GraspPlanner = registry.build("planner", planner)
    label = registry.spec("planner", planner).label
    kinds = tuple(kinds) if kinds is not None else tuple(objects.TARGETS)
    protocol = _Protocol(
        kinds,
        placements,
        clutter_scenes,
        n_distractors,
        seed,
        ExecutionConfig(max_attempts=max_attempts),
    )
    # One (scene, planner) generator pair per trial, from the seed and the trial's index: every
    # planner meets the same scenes whatever randomness it draws.
    streams = iter(np.random.SeedSequence(seed).spawn(len(kinds) * (placements + clutter_scenes)))
    t_start = time.perf_counter()
    trials = _run_trials(impl, protocol, streams)
    iso = [t for t in trials if not t.clutter]
    clu = [t for t in trials if t.clutter]
    per_object = _per_object(iso, clu, protocol)
    plan_ms = [t.plan_ms for t in trials if np.isfinite(t.plan_ms)]
    failures = _failure_reasons(trials)
    return {
        "success_rate": _rate(iso),
        "clutter_success_rate": _rate(clu),
        "trials": len(trials),
        "per_object": per_object,
        "plan_ms_median": float(np.median(plan_ms)) if plan_ms else float("nan"),
        "plan_ms_p90": float(np.percentile(plan_ms, 90)) if plan_ms else float("nan"),
        "planner": planner,
        "planner_label": label,
        "first_attempt_success_rate": float(np.mean([t.first_attempt_success for t in iso]))
        if iso
        else float("nan"),
        "failure_reasons": failures,
        "placements_per_object": placements,
        "clutter_scenes_per_object": clutter_scenes,
        "seed": seed,
        "wall_s": time.perf_counter() - t_start,
        # Per trial, in order (the same scenes for every planner at one seed): paired comparisons.
        "trial_results": _trial_rows(trials),
    }


def _run_trials(
    impl: GraspPlanner, protocol: _Protocol, streams: Iterator[np.random.SeedSequence]
) -> list[TrialResult]:
    """Every trial in order: per kind, its isolated placements, then its cluttered scenes."""
    trials: list[TrialResult] = []

    def trial(kind: str, n_distractors_: int) -> TrialResult:
        scene_ss, plan_ss = next(streams).spawn(2)
        return run_trial(
            impl,
            kind,
            np.random.default_rng(scene_ss),
            n_distractors=n_distractors_,
            seed=protocol.seed,
            execution=protocol.execution,
            plan_rng=np.random.default_rng(plan_ss),
        )

    for kind in protocol.kinds:
        for _ in range(protocol.placements):
            trials.append(trial(kind, 0))
        for _ in range(protocol.clutter_scenes):
            trials.append(trial(kind, protocol.n_distractors))
    return trials


def _rate(items: list[TrialResult]) -> float:
    """The share of successful trials (NaN for none)."""
    return float(np.mean([t.success for t in items])) if items else float("nan")


def _per_object(
    iso: list[TrialResult], clu: list[TrialResult], protocol: _Protocol
) -> dict[str, dict[str, float]]:
    """Per target kind: the isolated, cluttered and first-attempt success rates."""
    per_object: dict[str, dict[str, float]] = {}
    for kind in protocol.kinds:
        per_object[kind] = {
            "success_rate": _rate([t for t in iso if t.kind == kind]),
            "clutter_success_rate": _rate([t for t in clu if t.kind == kind]),
            "first_attempt_success_rate": float(
                np.mean([t.first_attempt_success for t in iso if t.kind == kind])
            )
            if protocol.placements
            else float("nan"),
        }
    return per_object


def _failure_reasons(trials: list[TrialResult]) -> dict[str, int]:
    """How many trials failed for each cause (:func:`_outcome`), in order of first occurrence."""
    failures: dict[str, int] = {}
    for t in trials:
        if not t.success:
            failures[_outcome(t)] = failures.get(_outcome(t), 0) + 1
    return failures


def _trial_rows(trials: list[TrialResult]) -> list[dict[str, Any]]:
    """Each trial's JSON row: kind, clutter, success, plan time, grasps and outcome."""
    return [
        {
            "kind": t.kind,
            "clutter": t.clutter,
            "success": t.success,
            "plan_ms": round(t.plan_ms, 1),
            "n_grasps": t.n_grasps,
            "outcome": "success" if t.success else _outcome(t),
        }
        for t in trials
    ]


def planner_bench_command(
    planner: str = "antipodal",
    placements: int = 10,
    clutter_scenes: int = 10,
    seed: int = 0,
    as_json: bool = True,
) -> int:
    """CLI body of ``graspview bench planner [--planner P] [--placements N] [--clutter N]``."""
    import json

    result = planner_bench(planner, placements=placements, clutter_scenes=clutter_scenes, seed=seed)
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print(f"planner {planner}: isolated {result['success_rate']:.1%}, clutter "
              f"{result['clutter_success_rate']:.1%} over {result['trials']} trials, "
              f"plan {result['plan_ms_median']:.0f} ms median")  # fmt: skip
    return 0
