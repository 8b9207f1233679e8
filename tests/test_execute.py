"""Checked, best-view-anchored execution with fallbacks, against a fake Robot that records calls."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from graspview.geometry.se3 import make_pose
from graspview.grasping.base import GraspExecutionError
from graspview.grasping.execute import (
    AttemptReason,
    ExecutionConfig,
    ExecutionStatus,
    execute_grasps,
)
from graspview.grasping.postprocess import RankedGrasps
from graspview.hardware.gripper import SupportPlane
from graspview.robots.base import GripperState, MotionResult, MotionStatus, Observation, Robot

DOWN = np.diag([1.0, -1.0, -1.0])  # TCP approach (+z) pointing along base -z


class FakeRobot:
    """Records every call; feasibility and gripper outcomes are scripted."""

    def __init__(
        self,
        feasible: Callable[[np.ndarray], MotionResult] | None = None,
        holding: list[bool] | None = None,
        move_ok: Callable[[np.ndarray, bool], bool] | None = None,
    ) -> None:
        self.calls: list[tuple[str, object]] = []
        self._feasible = feasible or (lambda T: MotionResult(MotionStatus.OK))
        self._holding = list(holding) if holding is not None else []
        self._move_ok = move_ok or (lambda T, linear: True)
        self._tcp = make_pose(DOWN, [0.4, 0.0, 0.4])
        self.checked: list[np.ndarray] = []

    name = "fake"
    K = np.eye(3)
    image_hw = (480, 640)
    T_ee_cam = np.eye(4)

    def joint_positions(self) -> np.ndarray:
        return np.zeros(7)

    def T_base_cam(self) -> np.ndarray:
        return self._tcp.copy()

    def T_base_tcp(self) -> np.ndarray:
        return self._tcp.copy()

    def check_camera_pose(self, T_base_cam: np.ndarray) -> MotionResult:
        return MotionResult(MotionStatus.OK)

    def check_tcp_pose(self, T_base_tcp: np.ndarray) -> MotionResult:
        self.calls.append(("check", T_base_tcp.copy()))
        self.checked.append(T_base_tcp.copy())
        return self._feasible(T_base_tcp)

    def move_camera_to(self, T_base_cam: np.ndarray) -> MotionResult:
        raise AssertionError("execution must not move the camera")

    def move_tcp_to(self, T_base_tcp: np.ndarray, *, linear: bool = False) -> MotionResult:
        self.calls.append(("move_linear" if linear else "move", T_base_tcp.copy()))
        if not self._move_ok(T_base_tcp, linear):
            return MotionResult(MotionStatus.BLOCKED, "blocked")
        self._tcp = T_base_tcp.copy()
        return MotionResult(MotionStatus.OK)

    def open_gripper(self) -> GripperState:
        self.calls.append(("open", None))
        return GripperState(0.085, False)

    def close_gripper(self) -> GripperState:
        self.calls.append(("close", None))
        held = self._holding.pop(0) if self._holding else True
        return GripperState(0.04 if held else 0.0, held)

    def capture(self) -> Observation:
        raise AssertionError("execution must not capture")

    def moves(self) -> list[tuple[str, np.ndarray]]:
        return [(k, T) for k, T in self.calls if k.startswith("move")]  # type: ignore[misc]


def ranked(xs: list[float], widths: float = 0.05) -> RankedGrasps:
    T = np.stack([make_pose(DOWN, [x, 0.0, 0.05]) for x in xs])
    n = len(xs)
    scores = np.linspace(1.0, 0.5, n)
    return RankedGrasps(T, np.full(n, widths), scores, scores, np.ones(n), np.arange(n))


def assert_every_motion_was_checked(robot: FakeRobot) -> None:
    for kind, T in robot.moves():
        assert any(np.allclose(T, c) for c in robot.checked), f"{kind} to an unchecked pose"


def test_success_runs_pregrasp_linear_approach_close_lift_in_order() -> None:
    robot = FakeRobot()
    assert isinstance(robot, Robot)
    cfg = ExecutionConfig(pregrasp_offset=0.1, lift_height=0.12)
    res = execute_grasps(robot, ranked([0.5]), np.zeros((0, 3)), cfg)
    assert res.status is ExecutionStatus.SUCCESS and res.success and res.grasp_rank == 0
    kinds = [k for k, _ in robot.calls]
    assert kinds == [
        "check",
        "check",
        "check",
        "open",
        "move",
        "move_linear",
        "close",
        "move_linear",
        "close",
    ]
    (_, pre), (_, grasp), (_, lift) = robot.moves()
    np.testing.assert_allclose(pre[:3, 3], [0.5, 0.0, 0.15])  # 0.1 back along the approach (up)
    np.testing.assert_allclose(grasp[:3, 3], [0.5, 0.0, 0.05])
    np.testing.assert_allclose(lift[:3, 3], [0.5, 0.0, 0.17])
    assert_every_motion_was_checked(robot)


def test_unreachable_grasp_is_skipped_without_any_motion() -> None:
    def feasible(T: np.ndarray) -> MotionResult:
        if abs(T[0, 3] - 0.5) < 1e-9 and T[2, 3] > 0.1:  # rank 0's pre-grasp
            return MotionResult(MotionStatus.IK_FAILED, "no IK")
        return MotionResult(MotionStatus.OK)

    robot = FakeRobot(feasible)
    res = execute_grasps(robot, ranked([0.5, 0.6]), np.zeros((0, 3)))
    assert res.success and res.grasp_rank == 1
    assert res.attempts[0].reason is AttemptReason.IK_FAILED and not res.attempts[0].moved
    assert "pre-grasp" in res.attempts[0].detail
    assert all(abs(T[0, 3] - 0.5) > 1e-9 for _, T in robot.moves())
    assert_every_motion_was_checked(robot)


def test_robot_reported_collision_is_recorded_as_collision() -> None:
    def feasible(T: np.ndarray) -> MotionResult:
        if abs(T[0, 3] - 0.5) < 1e-9:
            return MotionResult(MotionStatus.COLLISION, "finger / table")
        return MotionResult(MotionStatus.OK)

    res = execute_grasps(FakeRobot(feasible), ranked([0.5, 0.6]), np.zeros((0, 3)))
    assert [a.reason for a in res.attempts] == [AttemptReason.COLLISION, AttemptReason.SUCCESS]


def test_approach_path_blocked_in_the_global_cloud_falls_back_to_the_next_grasp() -> None:
    robot = FakeRobot()
    # A small object (a few points, 2 mm apart) 6 cm above rank 0's grasp, beside the tool axis
    # where the finger sweeps down.
    cloud = np.array([0.5 + 0.05, 0.0, 0.11]) + 0.002 * np.arange(4)[:, None] * [0, 1, 0]
    res = execute_grasps(robot, ranked([0.5, 0.7]), cloud)
    assert res.attempts[0].reason is AttemptReason.COLLISION and not res.attempts[0].moved
    assert res.success and res.grasp_rank == 1
    assert all(abs(T[0, 3] - 0.5) > 1e-9 for _, T in robot.moves())


def test_a_lone_stray_point_is_not_an_obstacle() -> None:
    # One flying pixel where the finger sweeps: not a wall (collision_min_points = 3).
    robot = FakeRobot()
    res = execute_grasps(robot, ranked([0.5, 0.7]), np.array([[0.55, 0.0, 0.11]]))
    assert res.success and res.grasp_rank == 0
    strict = execute_grasps(
        FakeRobot(), ranked([0.5, 0.7]), np.array([[0.55, 0.0, 0.11]]),
        ExecutionConfig(collision_min_points=1),
    )  # fmt: skip
    assert strict.attempts[0].reason is AttemptReason.COLLISION


def test_the_support_plane_is_checked_as_a_plane_not_as_points() -> None:
    # Table noise right under the fingertips (rank 0 sits 5 mm above the table): not obstacles.
    xs = np.linspace(0.45, 0.55, 21)
    table = np.stack(np.meshgrid(xs, np.linspace(-0.05, 0.05, 21)), -1).reshape(-1, 2)
    noisy = np.c_[table, 0.003 * np.random.default_rng(0).random(len(table))]
    grasp = RankedGrasps(
        make_pose(DOWN, [0.5, 0.0, 0.005])[None], np.full(1, 0.05), np.ones(1), np.ones(1),
        np.ones(1), np.arange(1),
    )  # fmt: skip
    blocked = execute_grasps(FakeRobot(), grasp, noisy)
    assert blocked.attempts[0].reason is AttemptReason.COLLISION
    support = SupportPlane(np.array([0.0, 0.0, 1.0]), 0.0, band=0.004)
    res = execute_grasps(FakeRobot(), grasp, noisy, support=support)
    assert res.success
    # A grasp whose fingertips would go under the table is refused by the plane, without motion.
    deep = RankedGrasps(
        make_pose(DOWN, [0.5, 0.0, -0.01])[None], np.full(1, 0.05), np.ones(1), np.ones(1),
        np.ones(1), np.arange(1),
    )  # fmt: skip
    robot = FakeRobot()
    under = execute_grasps(robot, deep, noisy, support=support)
    assert (
        under.attempts[0].reason is AttemptReason.COLLISION and "below" in under.attempts[0].detail
    )
    assert robot.moves() == []


def test_empty_grasp_and_slip_are_recorded_then_the_next_grasp_runs() -> None:
    # close #1: nothing (empty); close #2 held, close #3 after lift lost (slipped); then success.
    robot = FakeRobot(holding=[False, True, False, True, True])
    res = execute_grasps(robot, ranked([0.5, 0.6, 0.7]), np.zeros((0, 3)))
    assert [a.reason for a in res.attempts] == [
        AttemptReason.EMPTY_GRASP,
        AttemptReason.SLIPPED,
        AttemptReason.SUCCESS,
    ]
    assert all(a.moved for a in res.attempts)
    assert res.grasp_rank == 2
    # After each failed contact the gripper opened and backed out before the next attempt.
    kinds = [k for k, _ in robot.calls]
    first_close = kinds.index("close")
    assert kinds[first_close + 1] == "open"
    assert_every_motion_was_checked(robot)


def test_blocked_approach_is_a_motion_failure() -> None:
    robot = FakeRobot(
        move_ok=lambda T, linear: (
            not (linear and abs(T[2, 3] - 0.05) < 1e-9 and abs(T[0, 3] - 0.5) < 1e-9)
        )
    )
    res = execute_grasps(robot, ranked([0.5, 0.6]), np.zeros((0, 3)))
    assert (
        res.attempts[0].reason is AttemptReason.MOTION_FAILED
        and "approach" in res.attempts[0].detail
    )
    assert res.success


def test_after_k_failures_it_asks_for_another_view() -> None:
    robot = FakeRobot(lambda T: MotionResult(MotionStatus.IK_FAILED, "no IK"))
    res = execute_grasps(
        robot,
        ranked([0.5, 0.6, 0.7, 0.8]),
        np.zeros((0, 3)),
        ExecutionConfig(max_attempts=3, max_checked=3),
    )
    assert res.status is ExecutionStatus.NEEDS_ANOTHER_VIEW and not res.success
    assert len(res.attempts) == 3 and all(a.reason is AttemptReason.IK_FAILED for a in res.attempts)
    assert "ik_failed" in res.reason
    assert robot.moves() == []


def test_refused_grasps_do_not_use_up_the_attempts() -> None:
    # The first four are unreachable (no motion); the fifth is tried even with K = 2.
    robot = FakeRobot(
        lambda T: (
            MotionResult(MotionStatus.IK_FAILED, "no IK")
            if T[0, 3] < 0.85
            else MotionResult(MotionStatus.OK)
        )
    )
    res = execute_grasps(
        robot, ranked([0.5, 0.6, 0.7, 0.8, 0.9]), np.zeros((0, 3)), ExecutionConfig(max_attempts=2)
    )
    assert res.success and res.grasp_rank == 4
    assert [a.moved for a in res.attempts] == [False] * 4 + [True]
    assert_every_motion_was_checked(robot)


def test_near_copies_of_a_failed_grasp_are_passed_over() -> None:
    # Ranks 0-2 are the same grasp within millimetres; after 0 closes on nothing, 3 is tried next.
    robot = FakeRobot(holding=[False, True])
    res = execute_grasps(robot, ranked([0.5, 0.503, 0.506, 0.6]), np.zeros((0, 3)))
    assert res.success and res.grasp_rank == 3
    assert [a.rank for a in res.attempts] == [0, 3]
    assert res.attempts[0].reason is AttemptReason.EMPTY_GRASP


def test_k_physical_failures_end_the_execution() -> None:
    robot = FakeRobot(holding=[False, False, False])
    res = execute_grasps(
        robot, ranked([0.5, 0.6, 0.7, 0.8]), np.zeros((0, 3)), ExecutionConfig(max_attempts=2)
    )
    assert not res.success and [a.rank for a in res.attempts] == [0, 1]
    assert "2 tried" in res.reason


def test_no_grasps_means_no_motion_and_another_view() -> None:
    robot = FakeRobot()
    empty = RankedGrasps(
        np.zeros((0, 4, 4)),
        *(np.zeros(0) for _ in range(4)),
        np.zeros(0, np.int64),
        "too_wide: 85 mm",
    )
    res = execute_grasps(robot, empty, np.zeros((0, 3)))
    assert res.status is ExecutionStatus.NEEDS_ANOTHER_VIEW and "too_wide" in res.reason
    assert robot.calls == []


def test_invalid_grasps_are_never_sent_to_the_robot() -> None:
    robot = FakeRobot()
    bad = ranked([0.5, 0.6])
    T = bad.T_base_tcp.copy()
    T[0, :3, :3] *= 1.5  # not a rotation
    bad = RankedGrasps(
        T, np.array([0.05, 0.2]), bad.scores, bad.planner_scores, bad.top_down, bad.source_index
    )
    res = execute_grasps(robot, bad, np.zeros((0, 3)))
    assert [a.reason for a in res.attempts] == [
        AttemptReason.INVALID_GRASP,
        AttemptReason.INVALID_GRASP,
    ]
    assert robot.calls == []


def test_config_is_validated() -> None:
    with pytest.raises(GraspExecutionError):
        ExecutionConfig(max_attempts=0)
    with pytest.raises(GraspExecutionError):
        ExecutionConfig(pregrasp_offset=-0.1)
