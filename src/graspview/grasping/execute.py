"""Best-view-anchored grasp execution with checks before every motion and ranked fallbacks.

Starting at the grasp-view wrist pose, for each ranked grasp (at most ``max_attempts``):

1. checks without moving: pre-grasp ``pregrasp_offset`` back along the TCP approach (-z), the
   grasp and the lift pose must be reachable within the joint limits (``robot.check_tcp_pose``);
   the open gripper, swept along the straight approach from the pre-grasp, must miss every point
   of the GLOBAL cloud (:func:`graspview.hardware.gripper.gripper_collisions`);
2. only then motion: open, move to the pre-grasp, straight-line approach, close, straight-line lift
   along base +z, re-squeeze to read whether the object is still held.

Any failure records an attempt with its reason and moves on to the next-ranked grasp; after a
failure that touched the scene the gripper opens and backs out first. Only grasps the robot moved
for count against ``max_attempts`` (K); a grasp refused by its checks costs no motion, so the next
ranked grasp is examined, up to ``max_checked`` of them. After a grasp failed physically (closed on
nothing, slipped, was blocked), ranked grasps within ``similar_translation_m`` and
``similar_rotation_deg`` of it are passed over: the planner's ranks often hold several near-copies
of one grasp, and trying the same grasp five times is one attempt. When every allowed attempt fails
the result asks for another view. No motion is ever commanded for a grasp that failed (or skipped)
its checks.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.se3 import is_rigid, make_pose
from graspview.grasping.base import GraspExecutionError
from graspview.grasping.postprocess import RankedGrasps
from graspview.hardware.gripper import (
    ROBOTIQ_2F85,
    GripperGeometry,
    SupportPlane,
    check_points,
    gripper_collisions,
)
from graspview.robots.base import MotionResult, MotionStatus, Robot


class AttemptReason(str, enum.Enum):
    """Why an attempt ended. Values are stable strings used in results and reports."""

    SUCCESS = "success"
    INVALID_GRASP = "invalid_grasp"  # non-rigid pose, width beyond the gripper
    IK_FAILED = "ik_failed"  # pre-grasp, grasp or lift unreachable within the joint limits
    COLLISION = "collision"  # gripper or approach path hits the global cloud (or the robot says so)
    MOTION_FAILED = "motion_failed"  # a checked motion still failed (blocked, path IK, fault)
    EMPTY_GRASP = "empty_grasp"  # closed on nothing
    SLIPPED = "slipped"  # held after closing, lost during the lift


class ExecutionStatus(str, enum.Enum):
    SUCCESS = "success"
    NEEDS_ANOTHER_VIEW = "needs_another_view"


@dataclass(frozen=True)
class ExecutionConfig:
    """``max_attempts`` is K; distances in metres."""

    pregrasp_offset: float = 0.10
    lift_height: float = 0.10
    max_attempts: int = 5  # grasps the robot moves for
    max_checked: int = 40  # ranked grasps examined at most (checks cost no motion)
    similar_translation_m: float = 0.015
    similar_rotation_deg: float = 30.0
    collision_margin: float = 0.002
    collision_min_points: int = 3  # a lone stray point (a flying pixel) is not an obstacle
    check_wrist: bool = True  # include the wrist and camera boxes in the cloud check
    retreat_height: float = 0.10  # after a failed contact, back out along -approach this far

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise GraspExecutionError(f"max_attempts must be >= 1, got {self.max_attempts}")
        if self.max_checked < 1:
            raise GraspExecutionError(f"max_checked must be >= 1, got {self.max_checked}")
        if self.similar_translation_m < 0 or self.similar_rotation_deg < 0:
            raise GraspExecutionError("the similarity thresholds must be non-negative")
        if (
            min(self.pregrasp_offset, self.lift_height, self.collision_margin, self.retreat_height)
            < 0
        ):
            raise GraspExecutionError("offsets, lift height and margin must be non-negative")


@dataclass(frozen=True, eq=False)
class GraspAttempt:
    """One ranked grasp tried: its rank, pose, outcome and whether the robot moved for it."""

    rank: int
    T_base_tcp: NDArray[np.float64]
    reason: AttemptReason
    detail: str = ""
    moved: bool = False


@dataclass(frozen=True, eq=False)
class ExecutionResult:
    status: ExecutionStatus
    attempts: tuple[GraspAttempt, ...]
    reason: str = ""

    @property
    def success(self) -> bool:
        return self.status is ExecutionStatus.SUCCESS

    @property
    def grasp_rank(self) -> int | None:
        """Rank of the grasp that succeeded, if any."""
        for a in self.attempts:
            if a.reason is AttemptReason.SUCCESS:
                return a.rank
        return None


def _reason_from_check(res: MotionResult) -> AttemptReason:
    if res.status is MotionStatus.COLLISION:
        return AttemptReason.COLLISION
    if res.status is MotionStatus.INVALID_POSE:
        return AttemptReason.INVALID_GRASP
    return AttemptReason.IK_FAILED  # ik_failed, joint_limits, out_of_workspace


def plan_attempt_poses(
    T_base_tcp: NDArray[np.float64], config: ExecutionConfig
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(pre-grasp, lift) TCP poses of a grasp: back along the approach; up along base +z."""
    T_pre = T_base_tcp @ make_pose(np.eye(3), [0.0, 0.0, -config.pregrasp_offset])
    T_lift = T_base_tcp.copy()
    T_lift[2, 3] += config.lift_height
    return T_pre, T_lift


def check_grasp(
    robot: Robot,
    T_base_tcp: NDArray[np.float64],
    width: float,
    global_points_base: NDArray[np.float64],
    config: ExecutionConfig,
    geometry: GripperGeometry = ROBOTIQ_2F85,
    support: SupportPlane | None = None,
) -> tuple[AttemptReason | None, str]:
    """Every check of one grasp without moving; ``(None, "")`` when it may be executed.

    ``support``: the plane the target stands on (base frame). Its points are not obstacles; the
    open gripper and its approach path must stay above the plane instead.
    """
    if not is_rigid(T_base_tcp):
        return AttemptReason.INVALID_GRASP, "grasp pose is not a finite rigid transform"
    if not np.isfinite(width) or width > geometry.max_width + 1e-9:
        return (
            AttemptReason.INVALID_GRASP,
            f"width {width:.3f} m exceeds the {geometry.max_width} m opening",
        )
    T_pre, T_lift = plan_attempt_poses(T_base_tcp, config)
    for label, pose in (("pre-grasp", T_pre), ("grasp", T_base_tcp), ("lift", T_lift)):
        res = robot.check_tcp_pose(pose)
        if not res.ok:
            return _reason_from_check(res), f"{label}: {res.status.value} {res.reason}".strip()
    cloud = global_points_base if support is None else support.obstacles(global_points_base)
    hit = gripper_collisions(
        T_base_tcp,
        cloud,
        geometry=geometry,
        sweep=config.pregrasp_offset,
        margin=config.collision_margin,
        include_wrist=config.check_wrist,
        min_points=config.collision_min_points,
    )
    if bool(hit[0]):
        return AttemptReason.COLLISION, "open gripper or its approach path hits the global cloud"
    if support is not None and bool(
        support.below(
            T_base_tcp, geometry, sweep=config.pregrasp_offset, include_wrist=config.check_wrist
        )[0]
    ):
        return AttemptReason.COLLISION, "open gripper or its approach path dips below the support"
    return None, ""


def execute_grasps(
    robot: Robot,
    grasps: RankedGrasps,
    global_points_base: ArrayLike,
    config: ExecutionConfig | None = None,
    geometry: GripperGeometry = ROBOTIQ_2F85,
    *,
    support: SupportPlane | None = None,
) -> ExecutionResult:
    """Try the ranked grasps in order from the current (grasp-view) pose; see the module docstring.

    ``global_points_base``: the fused scene cloud (metres, base frame) the gripper must not hit;
    ``support``: the plane the target stands on (see :func:`check_grasp`).
    """
    cfg = config or ExecutionConfig()
    cloud = check_points(global_points_base, "global_points_base", allow_empty=True)
    attempts: list[GraspAttempt] = []
    if len(grasps) == 0:
        return ExecutionResult(
            ExecutionStatus.NEEDS_ANOTHER_VIEW,
            (),
            f"no grasps to execute: {grasps.reason or 'empty set'}",
        )
    failed: list[NDArray[np.float64]] = []  # poses of grasps that failed physically
    moved = passed_over = 0
    for rank in range(min(len(grasps), cfg.max_checked)):
        if moved >= cfg.max_attempts:
            break
        T = np.asarray(grasps.T_base_tcp[rank], dtype=np.float64)
        if any(_similar(T, F, cfg) for F in failed):
            passed_over += 1
            continue
        reason, detail = check_grasp(
            robot, T, float(grasps.widths[rank]), cloud, cfg, geometry, support
        )
        if reason is not None:
            attempts.append(GraspAttempt(rank, T, reason, detail, moved=False))
            continue
        attempt = _run_checked_grasp(robot, rank, T, cfg)
        attempts.append(attempt)
        moved += 1
        if attempt.reason is AttemptReason.SUCCESS:
            return ExecutionResult(ExecutionStatus.SUCCESS, tuple(attempts), "")
        failed.append(T)
    # Numbered from 1 for people (1 = the best-ranked grasp); GraspAttempt.rank stays 0-based.
    summary = ", ".join(f"#{a.rank + 1}: {a.reason.value}" for a in attempts)
    similar = f"; {passed_over} near-copies of failed grasps passed over" if passed_over else ""
    return ExecutionResult(
        ExecutionStatus.NEEDS_ANOTHER_VIEW,
        tuple(attempts),
        f"no grasp succeeded: {moved} tried, {len(attempts) - moved} refused by the checks "
        f"({summary}){similar}",
    )


def _similar(T_a: NDArray[np.float64], T_b: NDArray[np.float64], cfg: ExecutionConfig) -> bool:
    """Whether two TCP poses are the same grasp: close, and the same approach and closing line
    (the 2F-85 is symmetric about its approach axis, so a half turn is the same grasp)."""
    if np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) > cfg.similar_translation_m:
        return False
    cos_lim = np.cos(np.deg2rad(cfg.similar_rotation_deg))
    approach = float(T_a[:3, 2] @ T_b[:3, 2])
    closing = abs(float(T_a[:3, 0] @ T_b[:3, 0]))
    return approach >= cos_lim and closing >= cos_lim


def _run_checked_grasp(
    robot: Robot, rank: int, T: NDArray[np.float64], cfg: ExecutionConfig
) -> GraspAttempt:
    """Motion for a grasp that passed :func:`check_grasp`."""
    T_pre, T_lift = plan_attempt_poses(T, cfg)
    robot.open_gripper()
    res = robot.move_tcp_to(T_pre)
    if not res.ok:
        return GraspAttempt(
            rank,
            T,
            AttemptReason.MOTION_FAILED,
            f"pre-grasp: {res.status.value} {res.reason}",
            True,
        )
    res = robot.move_tcp_to(T, linear=True)
    if not res.ok:
        _retreat(robot, cfg)
        return GraspAttempt(
            rank, T, AttemptReason.MOTION_FAILED, f"approach: {res.status.value} {res.reason}", True
        )
    state = robot.close_gripper()
    if not state.holding:
        _retreat(robot, cfg)
        return GraspAttempt(
            rank,
            T,
            AttemptReason.EMPTY_GRASP,
            f"closed to {state.width_m * 1000:.1f} mm on nothing",
            True,
        )
    res = robot.move_tcp_to(T_lift, linear=True)
    if not res.ok:
        _retreat(robot, cfg)
        return GraspAttempt(
            rank, T, AttemptReason.MOTION_FAILED, f"lift: {res.status.value} {res.reason}", True
        )
    state = robot.close_gripper()  # re-squeeze: reads whether the object is still between the pads
    if not state.holding:
        _retreat(robot, cfg)
        return GraspAttempt(rank, T, AttemptReason.SLIPPED, "object lost during the lift", True)
    return GraspAttempt(rank, T, AttemptReason.SUCCESS, "", True)


def _retreat(robot: Robot, cfg: ExecutionConfig) -> None:
    """Open and back out along -approach so the next attempt starts clear of the scene."""
    robot.open_gripper()
    T_now = robot.T_base_tcp()
    T_back = T_now @ make_pose(np.eye(3), [0.0, 0.0, -cfg.retreat_height])
    if robot.check_tcp_pose(T_back).ok:
        robot.move_tcp_to(T_back, linear=True)
