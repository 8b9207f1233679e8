"""Physical grasp execution, the success judge, and the physics bench.

Execution (the issue's protocol): open, move to a pre-grasp ``pre_offset_m`` back along the TCP
approach axis (+z), straight-line approach, close, straight-line lift by ``lift_m`` along base +z,
hold ``hold_s``. Every motion is stepped through MuJoCo physics (``SimRobot.move_tcp_to``).

Success: the target ends at least ``SUCCESS_LIFT_M`` = 5 cm above its resting height *and* is
touched by both fingers (held between them, not balanced on one finger or stuck on the palm).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import check_pose, make_pose
from graspview.robots.base import MotionResult, MotionStatus

if TYPE_CHECKING:
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import SimWorld

SUCCESS_LIFT_M = 0.05


@dataclass(frozen=True)
class GraspOutcome:
    """Result of one physical grasp attempt.

    status: the motion status of the stage that ended the attempt (``OK`` when all stages ran).
    stage: "pre_grasp", "approach", "close", "lift", "hold" or "done". success: the judge's verdict
    (``None`` when no target was named). lift_m: the target's height gain over its rest height.
    """

    status: MotionStatus
    stage: str
    success: bool | None
    reason: str = ""
    lift_m: float = float("nan")
    gripper_width_m: float = float("nan")
    wall_s: float = 0.0
    sim_s: float = 0.0


def judge_grasp(world: SimWorld, target_name: str, rest_z: float) -> bool:
    """The issue's success definition: >= 5 cm above ``rest_z`` and held between both fingers."""
    z = float(world.object_pose(target_name)[2, 3])
    left, right = world.finger_contacts(target_name)
    return bool(z - rest_z >= SUCCESS_LIFT_M and left and right)


def check_grasp(
    robot: SimRobot,
    T_base_tcp: NDArray[np.float64],
    *,
    pre_offset_m: float = 0.10,
    lift_m: float = 0.10,
) -> MotionResult:
    """Refuse before moving: pre-grasp, grasp and lift poses must each be reachable, inside the
    workspace and collision-free. The reason starts with the failing stage ("approach: ...")."""
    try:
        T = check_pose(T_base_tcp, "T_base_tcp")
    except ValueError as exc:
        return MotionResult(MotionStatus.INVALID_POSE, f"pre_grasp: {exc}")
    T_pre = T @ make_pose(np.eye(3), [0.0, 0.0, -pre_offset_m])
    T_lift = T.copy()
    T_lift[2, 3] += lift_m
    everything = tuple(o.name for o in robot.world.objects)  # at the lift, objects will have moved
    for stage, pose, ignore in (
        ("pre_grasp", T_pre, ()),
        ("approach", T, ()),
        ("lift", T_lift, everything),
    ):
        check = robot.check_tcp_pose(pose, ignore_objects=ignore)
        if not check.ok:
            return MotionResult(check.status, f"{stage}: {check.reason}", check.q)
    return MotionResult(MotionStatus.OK)


def execute_grasp(
    robot: SimRobot,
    T_base_tcp: NDArray[np.float64],
    *,
    target: str | None = None,
    pre_offset_m: float = 0.10,
    lift_m: float = 0.10,
    hold_s: float = 1.0,
) -> GraspOutcome:
    """Run one physical grasp at ``T_base_tcp``; judge it when ``target`` names the object."""
    t_wall = time.perf_counter()
    world = robot.world
    t_sim = float(world.data.time)
    rest_z = float(world.object_pose(target)[2, 3]) if target is not None else float("nan")

    def outcome(status: MotionStatus, stage: str, reason: str = "") -> GraspOutcome:
        lift = (
            float(world.object_pose(target)[2, 3]) - rest_z if target is not None else float("nan")
        )
        success = None
        if target is not None:
            success = stage == "done" and judge_grasp(world, target, rest_z)
        return GraspOutcome(
            status, stage, success, reason, lift, robot.gripper_width(),
            time.perf_counter() - t_wall, float(world.data.time) - t_sim,
        )  # fmt: skip

    try:
        T = check_pose(T_base_tcp, "T_base_tcp")
    except ValueError as exc:
        return outcome(MotionStatus.INVALID_POSE, "pre_grasp", str(exc))
    if pre_offset_m < 0 or lift_m < 0 or hold_s < 0:
        raise ValueError("pre_offset_m, lift_m and hold_s must be non-negative")
    check = check_grasp(robot, T, pre_offset_m=pre_offset_m, lift_m=lift_m)
    if not check.ok:
        return outcome(check.status, check.reason.split(":", 1)[0], check.reason)
    T_pre = T @ make_pose(np.eye(3), [0.0, 0.0, -pre_offset_m])
    T_lift = T.copy()
    T_lift[2, 3] += lift_m
    robot.open_gripper()
    res = robot.move_tcp_to(T_pre)
    if not res.ok:
        return outcome(res.status, "pre_grasp", res.reason)
    res = robot.move_tcp_to(T, linear=True)
    if not res.ok:
        return outcome(res.status, "approach", res.reason)
    robot.close_gripper()
    res = robot.move_tcp_to(T_lift, linear=True)
    if not res.ok:
        return outcome(res.status, "lift", res.reason)
    robot.hold(hold_s)
    return outcome(MotionStatus.OK, "done")


def _bench_placement(kind: str, rng: np.random.Generator) -> Any:
    from graspview.sim import objects
    from graspview.sim.types import ObjectPlacement
    from graspview.sim.world import TABLE_TOP_Z

    x = float(rng.uniform(0.45, 0.60))
    y = float(rng.uniform(-0.15, 0.15))
    z = TABLE_TOP_Z + objects.rest_height(kind) + 0.002
    return ObjectPlacement(
        kind=kind, name=kind, position=(x, y, z), yaw=float(rng.uniform(-np.pi, np.pi))
    )


def bench_attempt(kind: str, rng: np.random.Generator, seed: int = 0) -> GraspOutcome:
    """One physics-bench trial: ``kind`` alone on a clear table at a random pose, settled; the first
    feasible scripted grasp (true object pose @ canonical ``T_obj_tcp``) is executed and judged."""
    from graspview.sim import objects
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import build_world

    world = build_world([_bench_placement(kind, rng)], seed=seed)
    try:
        world.settle(max_time_s=1.5, tol=5e-3)
        robot = SimRobot(world, seed=seed, with_truth=False)
        T_base_obj = world.object_pose(kind)
        last = None
        for T_obj_tcp, _width in objects.scripted_grasps(kind):
            T_base_tcp = T_base_obj @ T_obj_tcp
            check = check_grasp(robot, T_base_tcp)
            if check.ok:
                return execute_grasp(robot, T_base_tcp, target=kind)
            last = check
        reason = last.reason if last is not None else "no scripted grasps"
        status = last.status if last is not None else MotionStatus.IK_FAILED
        return GraspOutcome(status, "pre_grasp", False, f"no feasible scripted grasp: {reason}")
    finally:
        world.close()


def physics_bench(
    trials: int, seed: int = 0, kinds: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """Scripted grasps from the true pose for each target on a clear table, ``trials`` per kind.

    Returns ``{"success_rate": float, "trials": int (per kind), "per_object": {kind: rate}}``.
    """
    from graspview.sim import objects

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    kinds = tuple(kinds) if kinds is not None else tuple(objects.TARGETS)
    rng = np.random.default_rng(seed)
    per_object: dict[str, float] = {}
    successes = 0
    for kind in kinds:
        ok = 0
        for _ in range(trials):
            ok += bool(bench_attempt(kind, rng, seed).success)
        per_object[kind] = ok / trials
        successes += ok
    return {
        "success_rate": successes / (trials * len(kinds)),
        "trials": trials,
        "per_object": per_object,
    }


def physics_bench_command(trials: int = 5, seed: int = 0, as_json: bool = True) -> int:
    """CLI body of ``graspview bench physics --trials N [--seed S] --json``; prints the result."""
    import json

    result = physics_bench(trials, seed)
    if as_json:
        print(json.dumps(result))
    else:
        for kind, rate in result["per_object"].items():
            print(f"{kind:12s} {rate:.2f}")
        print(f"{'overall':12s} {result['success_rate']:.2f} ({trials} trials per object)")
    return 0
