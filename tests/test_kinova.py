"""KinovaRobot against a recording fake of the Kortex API (no hardware, no kortex_api).

The fake mirrors the names of Kinova's Python API: ``BaseClient`` methods (``ExecuteAction``,
``OnNotificationActionTopic``, ``Unsubscribe``, ``Stop``, ``ApplyEmergencyStop``, ``ClearFaults``,
``GetArmState``, ``GetMeasuredJointAngles``, ``ComputeInverseKinematics``,
``ComputeForwardKinematics``, ``SendGripperCommand``, ``GetMeasuredGripperMovement``,
``SetServoingMode``), ``BaseCyclicClient.RefreshFeedback``, ``ControlConfigClient.
GetToolConfiguration`` and the ``Base_pb2`` messages and constants the driver builds. It records
every call, so tests assert both what was sent and that nothing was sent.
"""

from __future__ import annotations

import importlib.util
import json
import math
import threading
from collections import deque
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from graspview.cell import load_cell
from graspview.geometry.se3 import inv_pose, make_pose, rot_x, rotation_angle
from graspview.robots.base import MotionStatus, Robot
from graspview.robots.kinematics import Gen3Kinematics
from graspview.robots.kinova import KinovaRobot
from graspview.robots.kortex import (
    KortexSession,
    kortex_deg_to_rad,
    kortex_euler_to_matrix,
    kortex_pose_to_matrix,
    matrix_to_kortex_euler,
    matrix_to_kortex_pose,
    rad_to_kortex_deg,
)

REPO = Path(__file__).resolve().parents[1]
EXAMPLE_CELL = REPO / "examples" / "cell.example.toml"


# --- a protobuf-like message and the fake Base_pb2 module ---------------------------------------
class Msg:
    """Fields appear on first access (like nested protobuf messages); ``add`` appends to a
    repeated field; iteration and indexing go over the added items."""

    def __init__(self, **fields: Any) -> None:
        object.__setattr__(self, "_fields", {})
        object.__setattr__(self, "_items", [])
        for k, v in fields.items():
            setattr(self, k, v)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        fields = object.__getattribute__(self, "_fields")
        if name not in fields:
            fields[name] = Msg()
        return fields[name]

    def __setattr__(self, name: str, value: Any) -> None:
        object.__getattribute__(self, "_fields")[name] = value

    def add(self) -> Msg:
        item = Msg()
        self._items.append(item)
        return item

    def __iter__(self) -> Any:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, i: int) -> Msg:
        return self._items[i]


class _Enum:
    def __init__(self, **values: int) -> None:
        self.values = values

    def Name(self, value: int) -> str:
        for k, v in self.values.items():
            if v == value:
                return k
        raise ValueError(value)


ACTION_EVENTS = {"ACTION_END": 0, "ACTION_START": 1, "ACTION_PAUSE": 2, "ACTION_ABORT": 3}
ARM_STATES = {"ARMSTATE_IDLE": 2, "ARMSTATE_IN_FAULT": 4, "ARMSTATE_SERVOING_READY": 7}
SUB_ERRORS = {"SUB_ERROR_NONE": 0, "JOINT_POSITION_LIMIT_VIOLATION": 52}
# ArmState lives in Common_pb2 and SubErrorCodes in Errors_pb2 in the real API.
Common_pb2 = SimpleNamespace(ArmState=_Enum(**ARM_STATES), **ARM_STATES)
Errors_pb2 = SimpleNamespace(SubErrorCodes=_Enum(**SUB_ERRORS))
Base_pb2 = SimpleNamespace(
    Action=Msg,
    JointAngles=Msg,
    IKData=Msg,
    GripperCommand=Msg,
    GripperRequest=Msg,
    ServoingModeInformation=Msg,
    NotificationOptions=Msg,
    ActionEvent=_Enum(**ACTION_EVENTS),
    JOINT_CONSTRAINT_DURATION=1,
    GRIPPER_POSITION=3,
    SINGLE_LEVEL_SERVOING=2,
    **ACTION_EVENTS,
)
ENUMS = (Common_pb2, Errors_pb2)


class FakeKServerException(Exception):
    """Stands in for kortex_api.Exceptions.KServerException."""


class FakeBase:
    """A recording ``BaseClient``. ``outcomes``: what the next actions do (``end``, ``abort``,
    ``silent`` (no notification), ``raise``, ``stuck`` (END without moving))."""

    def __init__(self, kin: Gen3Kinematics, T_ee_tool: np.ndarray, q0_rad: np.ndarray) -> None:
        self.kin = kin
        self.T_ee_tool = T_ee_tool
        self.calls: list[tuple[str, Any]] = []
        self.q_deg = rad_to_kortex_deg(q0_rad)
        self.arm_state = ARM_STATES["ARMSTATE_SERVOING_READY"]
        self.outcomes: deque[str] = deque()
        self.subscribers: dict[int, Any] = {}
        self.gripper = 0.0
        self.gripper_block_at: float | None = None
        self.ik_mode = "model"  # model | fail | wrong
        self.fk_offset_m = 0.0
        self.stop_raises = False
        self.estop_raises = False
        self.on_execute: Any = None  # called with every action as it is executed
        self._handle = 0

    def names(self) -> list[str]:
        return [name for name, _ in self.calls]

    def _record(self, name: str, arg: Any = None) -> None:
        self.calls.append((name, arg))

    # reads
    def SetServoingMode(self, info: Msg) -> None:
        self._record("SetServoingMode", info)

    def GetArmState(self) -> Msg:
        self._record("GetArmState")
        return Msg(active_state=self.arm_state)

    def GetMeasuredJointAngles(self) -> Msg:
        self._record("GetMeasuredJointAngles")
        out = Msg()
        for i, v in enumerate(self.q_deg):
            a = out.joint_angles.add()
            a.joint_identifier = i
            a.value = v
        return out

    def ComputeForwardKinematics(self, angles: Msg) -> Msg:
        self._record("ComputeForwardKinematics", angles)
        q = kortex_deg_to_rad([a.value for a in angles.joint_angles])
        T = self.kin.fk(q, "ee") @ self.T_ee_tool
        x, y, z, tx, ty, tz = matrix_to_kortex_pose(T)
        return Msg(x=x + self.fk_offset_m, y=y, z=z, theta_x=tx, theta_y=ty, theta_z=tz)

    def ComputeInverseKinematics(self, data: Msg) -> Msg:
        self._record("ComputeInverseKinematics", data)
        if self.ik_mode == "fail":
            raise FakeKServerException("Server error name=ERROR_DEVICE, sub name=INVALID_PARAM")
        p = data.cartesian_pose
        T_tool = kortex_pose_to_matrix([p.x, p.y, p.z, p.theta_x, p.theta_y, p.theta_z])
        T_ee = T_tool @ inv_pose(self.T_ee_tool)
        seed = kortex_deg_to_rad([a.value for a in data.guess.joint_angles])
        T_tcp = T_ee @ make_pose(np.eye(3), [0, 0, 0.1558])
        res = self.kin.solve(T_tcp, "tcp", seed)
        if not res.success:
            raise FakeKServerException("no solution")
        q = res.q + (0.2 if self.ik_mode == "wrong" else 0.0)
        out = Msg()
        for v in rad_to_kortex_deg(q):
            out.joint_angles.add().value = v
        return out

    def GetMeasuredGripperMovement(self, request: Msg) -> Msg:
        self._record("GetMeasuredGripperMovement", request)
        g = Msg()
        g.finger.add().value = self.gripper
        return g

    # commands
    def OnNotificationActionTopic(self, callback: Any, options: Msg) -> int:
        self._record("OnNotificationActionTopic", options)
        self._handle += 1
        self.subscribers[self._handle] = callback
        return self._handle

    def Unsubscribe(self, handle: int) -> None:
        self._record("Unsubscribe", handle)
        self.subscribers.pop(handle, None)

    def _notify(self, event: str, abort: int = 0) -> None:
        notification = Msg(action_event=ACTION_EVENTS[event], abort_details=abort)
        threads = [
            threading.Thread(target=cb, args=(notification,)) for cb in self.subscribers.values()
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    def ExecuteAction(self, action: Msg) -> None:
        self._record("ExecuteAction", action)
        if self.on_execute is not None:
            self.on_execute(action)
        outcome = self.outcomes.popleft() if self.outcomes else "end"
        if outcome == "raise":
            raise ConnectionError("connection to the arm lost")
        self._notify("ACTION_START")
        if outcome == "silent":
            return
        if outcome == "abort":
            self._notify("ACTION_ABORT", SUB_ERRORS["JOINT_POSITION_LIMIT_VIOLATION"])
            return
        if outcome == "end":
            fields = object.__getattribute__(action, "_fields")
            if "reach_joint_angles" in fields:
                self.q_deg = [a.value for a in action.reach_joint_angles.joint_angles.joint_angles]
            elif "reach_pose" in fields:
                t = action.reach_pose.target_pose
                T_tool = kortex_pose_to_matrix([t.x, t.y, t.z, t.theta_x, t.theta_y, t.theta_z])
                T_tcp = T_tool @ inv_pose(self.T_ee_tool) @ make_pose(np.eye(3), [0, 0, 0.1558])
                res = self.kin.solve(T_tcp, "tcp", kortex_deg_to_rad(self.q_deg))
                assert res.success
                self.q_deg = rad_to_kortex_deg(res.q)
        self._notify("ACTION_END")

    def SendGripperCommand(self, command: Msg) -> None:
        self._record("SendGripperCommand", command)
        target = command.gripper.finger[0].value
        if self.gripper_block_at is not None and target > self.gripper_block_at:
            target = self.gripper_block_at
        self.gripper = target

    def Stop(self) -> None:
        self._record("Stop")
        if self.stop_raises:
            raise ConnectionError("Stop lost")

    def ApplyEmergencyStop(self) -> None:
        self._record("ApplyEmergencyStop")
        if self.estop_raises:
            raise ConnectionError("e-stop lost")

    def ClearFaults(self) -> None:
        self._record("ClearFaults")
        self.arm_state = ARM_STATES["ARMSTATE_SERVOING_READY"]


class FakeCyclic:
    def __init__(self, base: FakeBase) -> None:
        self.base = base
        self.moving_deg_s = 0.0

    def RefreshFeedback(self) -> Msg:
        self.base._record("RefreshFeedback")
        fb = Msg()
        for _ in range(7):
            fb.actuators.add().velocity = self.moving_deg_s
        return fb


class FakeControlConfig:
    def __init__(self, xyz: tuple[float, ...] = (0, 0, 0), theta: tuple[float, ...] = (0, 0, 0)):
        self.xyz, self.theta = xyz, theta

    def GetToolConfiguration(self) -> Msg:
        x, y, z = self.xyz
        tx, ty, tz = self.theta
        return Msg(tool_transform=Msg(x=x, y=y, z=z, theta_x=tx, theta_y=ty, theta_z=tz))


class FakeCamera:
    def __init__(self, hw: tuple[int, int] = (48, 64), during: Any = None) -> None:
        self._hw = hw
        self.during = during
        self.frames = 0

    @property
    def K(self) -> np.ndarray:
        return np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])

    @property
    def image_hw(self) -> tuple[int, int]:
        return self._hw

    def capture(self) -> tuple[np.ndarray, float]:
        self.frames += 1
        if self.during is not None:
            self.during()
        return np.full((*self._hw, 3), 128, np.uint8), 1234.5

    def close(self) -> None:
        pass


# --- fixtures -------------------------------------------------------------------------------------
READ_ONLY = {
    "GetArmState", "GetMeasuredJointAngles", "ComputeForwardKinematics",
    "ComputeInverseKinematics", "GetMeasuredGripperMovement", "RefreshFeedback",
    "SetServoingMode",
}  # fmt: skip
MOTION = {"ExecuteAction", "SendGripperCommand"}


@pytest.fixture(scope="module")
def cell():
    return load_cell(EXAMPLE_CELL)


@pytest.fixture(scope="module")
def kin(cell):
    lo, hi = cell.limits.joint_limits_rad()
    return Gen3Kinematics(cell.T_ee_cam, cell.T_ee_tcp, lo, hi, table_z=cell.workspace.table_z)


def make_robot(cell, kin, *, ik="model", q0=None, camera=None, tool=(0.0, 0.0, 0.0), **kwargs):
    from dataclasses import replace

    cell = replace(cell, robot=replace(cell.robot, ik=ik, tool_xyz_m=tool))
    T_ee_tool = make_pose(np.eye(3), tool)
    base = FakeBase(kin, T_ee_tool, kin.home_q if q0 is None else q0)
    cyclic = FakeCyclic(base)
    session = KortexSession(
        base, cyclic, Base_pb2, control_config=FakeControlConfig(xyz=tool), enums=ENUMS
    )
    robot = KinovaRobot(
        session, camera or FakeCamera(), cell, kinematics=kin, sleep=lambda s: None, poll_s=0.01,
        **kwargs,
    )  # fmt: skip
    return robot, base, cyclic


@pytest.fixture
def rig(cell, kin):
    return make_robot(cell, kin)


def near_camera_goal(robot: KinovaRobot, dx: float = 0.05) -> np.ndarray:
    T = robot.T_base_cam().copy()
    T[0, 3] += dx
    return T


# --- conventions ----------------------------------------------------------------------------------
def test_kortex_euler_is_extrinsic_xyz_and_round_trips():
    assert np.allclose(kortex_euler_to_matrix([90, 0, 0]), rot_x(math.pi / 2))
    R = kortex_euler_to_matrix([10, 20, 30])
    Rz, Ry, Rx = (kortex_euler_to_matrix(t) for t in ([0, 0, 30], [0, 20, 0], [10, 0, 0]))
    assert np.allclose(R, Rz @ Ry @ Rx)
    rng = np.random.default_rng(0)
    for theta in rng.uniform(-179, 179, size=(50, 3)):
        theta[1] = theta[1] / 2.1  # keep theta_y inside (-90, 90): the angles are unique there
        back = matrix_to_kortex_euler(kortex_euler_to_matrix(theta))
        assert np.allclose(back, theta, atol=1e-9)
    R_lock = kortex_euler_to_matrix([30, 90, 10])  # gimbal lock: only the matrix must survive
    assert np.allclose(kortex_euler_to_matrix(matrix_to_kortex_euler(R_lock)), R_lock, atol=1e-9)


def test_joint_angle_conversion_wraps_kortex_degrees():
    q = kortex_deg_to_rad([350.0, 10.0, 180.0, 0.0, 231.1, 90.0, 359.9])
    assert np.allclose(np.degrees(q), [-10, 10, 180, 0, -128.9, 90, -0.1])
    assert np.allclose(kortex_deg_to_rad(rad_to_kortex_deg(q)), q)
    assert all(0 <= v < 360 for v in rad_to_kortex_deg([-3.0, 3.0, 0, 1, -1, 6.0, -6.0]))


def test_missing_kortex_api_names_the_wheel():
    if importlib.util.find_spec("kortex_api") is not None:
        pytest.skip("kortex_api is installed here")
    from graspview.errors import MissingExtraError
    from graspview.robots.kortex import import_kortex

    with pytest.raises(MissingExtraError, match=r"not on PyPI.*wheel.*Kinovarobotics/kortex"):
        import_kortex()
    with pytest.raises(MissingExtraError):
        KortexSession.connect(load_cell(EXAMPLE_CELL).robot)


# --- connect-time checks -------------------------------------------------------------------------
def test_robot_satisfies_protocol_and_verifies_kinematics(rig, kin):
    robot, base, _ = rig
    assert isinstance(robot, Robot)
    assert "ComputeForwardKinematics" in base.names()
    assert not MOTION & set(base.names())
    assert np.allclose(robot.joint_positions(), kin.home_q, atol=1e-9)
    assert np.allclose(robot.T_base_cam(), kin.fk(kin.home_q, "cam"), atol=1e-9)
    assert np.allclose(robot.T_base_tcp(), kin.fk(kin.home_q, "tcp"), atol=1e-9)


def test_verify_refuses_disagreeing_forward_kinematics(cell, kin):
    from graspview.errors import GraspViewError

    base = FakeBase(kin, np.eye(4), kin.home_q)
    base.fk_offset_m = 0.01
    session = KortexSession(base, FakeCyclic(base), Base_pb2)
    with pytest.raises(GraspViewError, match=r"disagree by 10\.0 mm"):
        KinovaRobot(session, FakeCamera(), cell, kinematics=kin)


def test_verify_refuses_a_tool_transform_other_than_the_cell_file(cell, kin):
    from graspview.errors import GraspViewError

    base = FakeBase(kin, np.eye(4), kin.home_q)
    session = KortexSession(
        base, FakeCyclic(base), Base_pb2, control_config=FakeControlConfig(xyz=(0, 0, 0.12))
    )
    with pytest.raises(GraspViewError, match="tool transform"):
        KinovaRobot(session, FakeCamera(), cell, kinematics=kin)


# --- checked motion -----------------------------------------------------------------------------
def test_camera_move_sends_one_reach_joint_angles_after_the_checks(rig, kin):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    goal = near_camera_goal(robot)
    check = robot.check_camera_pose(goal)
    assert check.ok, check.reason
    assert not MOTION & set(base.names()), "a check must never move the arm"
    res = robot.move_camera_to(goal)
    assert res.ok, res.reason
    actions = [a for n, a in base.calls if n == "ExecuteAction"]
    assert len(actions) == 1
    reach = actions[0].reach_joint_angles
    angles = [a.value for a in reach.joint_angles.joint_angles]
    assert [a.joint_identifier for a in reach.joint_angles.joint_angles] == list(range(7))
    assert all(0 <= v < 360 for v in angles)
    assert reach.constraint.type == Base_pb2.JOINT_CONSTRAINT_DURATION
    assert reach.constraint.value >= 0.5
    # subscribed before the action, unsubscribed after it
    names = base.names()
    i = names.index("ExecuteAction")
    assert "OnNotificationActionTopic" in names[:i] and "Unsubscribe" in names[i:]
    assert not base.subscribers
    T = robot.T_base_cam()
    assert np.linalg.norm(T[:3, 3] - goal[:3, 3]) < 1e-4
    assert rotation_angle(T[:3, :3], goal[:3, :3]) < 1e-3


def test_joint_move_duration_respects_joint_and_cartesian_limits(rig, kin):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    q0 = robot.joint_positions()
    q1 = q0.copy()
    q1[0] += 0.6
    assert robot.move_joints(q1).ok
    duration = next(a for n, a in base.calls if n == "ExecuteAction").reach_joint_angles.constraint
    lim = robot.envelope.limits
    peak_joint = 2.0 * 0.6 / duration.value
    assert peak_joint <= min(lim.max_joint_speed) + 1e-9
    # the TCP swings about the base: its mean speed over the move must stay under the limit
    r = np.linalg.norm(kin.fk(q0, "tcp")[:2, 3])
    assert 2.0 * r * 0.6 / duration.value <= lim.max_cartesian_speed * 1.001  # chords vs arc


@pytest.mark.parametrize(
    ("mutate", "status"),
    [
        (lambda T: T + np.diag([0.0, 0, 0, 0.1]), MotionStatus.INVALID_POSE),
        (lambda T: make_pose(T[:3, :3], [2.0, 0.0, 0.5]), MotionStatus.OUT_OF_WORKSPACE),
        (lambda T: make_pose(T[:3, :3], [0.5, 0.0, 0.01]), MotionStatus.OUT_OF_WORKSPACE),
    ],
)
def test_pose_outside_the_envelope_never_reaches_the_driver(rig, mutate, status):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    before = len(base.calls)
    res = robot.move_camera_to(mutate(robot.T_base_cam()))
    assert res.status is status, res.reason
    assert not MOTION & {n for n, _ in base.calls[before:]}


def test_no_scene_cloud_no_motion(rig):
    robot, base, _ = rig
    goal = near_camera_goal(robot)
    assert robot.check_camera_pose(goal).ok  # checks work before any cloud ...
    res = robot.move_camera_to(goal)  # ... motions do not
    assert res.status is MotionStatus.COLLISION and "no scene cloud" in res.reason
    assert "ExecuteAction" not in base.names()


def test_cloud_at_the_goal_or_on_the_path_is_refused(rig, kin):
    robot, base, _ = rig
    goal = near_camera_goal(robot, dx=0.10)
    q_goal = robot.check_camera_pose(goal).q
    T_tcp_goal = kin.fk(q_goal, "tcp")
    # a point on the palm at the goal
    palm = T_tcp_goal @ np.array([0.0, 0.0, -0.1, 1.0])
    robot.set_scene_cloud(palm[None, :3])
    check = robot.check_camera_pose(goal)
    assert check.status is MotionStatus.COLLISION
    assert robot.move_camera_to(goal).status is MotionStatus.COLLISION
    # a point on the palm halfway along the path (clear of start and goal)
    T_mid = kin.fk(0.5 * (robot.joint_positions() + q_goal), "tcp")
    mid = T_mid @ np.array([0.0, 0.0, -0.1, 1.0])
    robot.set_scene_cloud(mid[None, :3])
    assert robot.check_camera_pose(goal).ok
    res = robot.move_camera_to(goal)
    assert res.status is MotionStatus.COLLISION and "path sample" in res.reason
    assert "ExecuteAction" not in base.names()


def test_joint_limits_and_speed_limits_are_refused_before_the_driver(rig):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    q = robot.joint_positions()
    q_bad = q.copy()
    q_bad[1] = math.radians(130.0)  # J2 range is +-128.9 deg
    res = robot.move_joints(q_bad)
    assert res.status is MotionStatus.JOINT_LIMITS and "joint 2" in res.reason
    q_ok = q.copy()
    q_ok[0] += 0.2
    res = robot.move_joints(q_ok, speed=math.radians(60.0))  # peak 120 > 40 deg/s
    assert res.status is MotionStatus.VELOCITY_LIMITS
    T = robot.T_base_tcp()
    T[2, 3] -= 0.02
    res = robot.move_tcp_to(T, linear=True, speed=0.5)  # max_cartesian_speed is 0.10
    assert res.status is MotionStatus.VELOCITY_LIMITS
    assert not MOTION & set(base.names())


def test_linear_move_sends_reach_pose_of_the_tool_frame(cell, kin):
    robot, base, _ = make_robot(cell, kin, tool=(0.0, 0.0, 0.12))
    robot.set_scene_cloud(np.zeros((0, 3)))
    T = robot.T_base_tcp()
    T[2, 3] -= 0.05
    res = robot.move_tcp_to(T, linear=True)
    assert res.ok, res.reason
    action = next(a for n, a in base.calls if n == "ExecuteAction")
    target = action.reach_pose.target_pose
    T_tool = kortex_pose_to_matrix(
        [target.x, target.y, target.z, target.theta_x, target.theta_y, target.theta_z]
    )
    expected = T @ inv_pose(cell.T_ee_tcp) @ make_pose(np.eye(3), [0, 0, 0.12])
    assert np.allclose(T_tool, expected, atol=1e-9)
    speed = action.reach_pose.constraint.speed
    assert 0 < speed.translation <= cell.limits.linear_speed_m_s + 1e-12
    assert 0 < speed.orientation <= cell.limits.max_angular_speed_deg_s + 1e-9
    assert np.linalg.norm(robot.T_base_tcp()[:3, 3] - T[:3, 3]) < 1e-3


# --- faults ---------------------------------------------------------------------------------
def test_abort_stops_latches_and_reports_why(rig):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    base.outcomes.append("abort")
    res = robot.move_camera_to(near_camera_goal(robot))
    assert res.status is MotionStatus.FAULT
    assert "aborted" in res.reason and "JOINT_POSITION_LIMIT_VIOLATION" in res.reason
    assert "Stop" in base.names() and "ApplyEmergencyStop" not in base.names()
    assert robot.fault is not None
    n_actions = base.names().count("ExecuteAction")
    res = robot.move_camera_to(near_camera_goal(robot, dx=-0.03))
    assert res.status is MotionStatus.FAULT and "latched" in res.reason
    assert robot.check_camera_pose(near_camera_goal(robot)).status is MotionStatus.FAULT
    assert base.names().count("ExecuteAction") == n_actions
    robot.clear_faults()
    assert "ClearFaults" in base.names() and robot.fault is None
    assert robot.move_camera_to(near_camera_goal(robot, dx=-0.03)).ok


def test_timeout_stops_and_escalates_to_the_emergency_stop_when_still_moving(cell, kin):
    from dataclasses import replace

    fast = replace(cell, robot=replace(cell.robot, action_timeout_s=0.05))
    robot, base, cyclic = make_robot(fast, kin, timeout_factor=0.0, timeout_margin_s=0.0)
    robot.set_scene_cloud(np.zeros((0, 3)))
    base.outcomes.append("silent")
    cyclic.moving_deg_s = 5.0
    res = robot.move_camera_to(near_camera_goal(robot))
    assert res.status is MotionStatus.FAULT and "no ACTION_END" in res.reason
    assert "emergency stop applied" in res.reason
    names = base.names()
    assert names.index("Stop") < names.index("ApplyEmergencyStop")
    assert not base.subscribers


def test_driver_error_during_motion_stops_the_arm(rig):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    base.outcomes.append("raise")
    base.stop_raises = True
    res = robot.move_camera_to(near_camera_goal(robot))
    assert res.status is MotionStatus.FAULT
    assert "connection to the arm lost" in res.reason and "emergency stop applied" in res.reason
    names = base.names()
    assert names.index("ExecuteAction") < names.index("Stop") < names.index("ApplyEmergencyStop")
    base.estop_raises = True
    robot.clear_faults()
    base.outcomes.append("raise")
    res = robot.move_camera_to(near_camera_goal(robot))
    assert "USE THE E-STOP BUTTON" in res.reason


def test_arm_in_fault_is_reported_and_nothing_is_sent(rig):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    base.arm_state = ARM_STATES["ARMSTATE_IN_FAULT"]
    res = robot.move_camera_to(near_camera_goal(robot))
    assert res.status is MotionStatus.FAULT and "ARMSTATE_IN_FAULT" in res.reason
    assert not ({"ExecuteAction", "Stop"} & set(base.names()))


def test_motion_that_stops_short_is_blocked(rig):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))
    base.outcomes.append("stuck")
    res = robot.move_camera_to(near_camera_goal(robot))
    assert res.status is MotionStatus.BLOCKED and "short" in res.reason


# --- Kortex IK ------------------------------------------------------------------------------------
def test_kortex_ik_is_used_and_verified_on_the_model(cell, kin):
    robot, base, _ = make_robot(cell, kin, ik="kortex")
    goal = near_camera_goal(robot)
    res = robot.check_camera_pose(goal)
    assert res.ok, res.reason
    data = next(a for n, a in base.calls if n == "ComputeInverseKinematics")
    assert len(data.guess.joint_angles) == 7
    assert np.allclose(kin.fk(res.q, "cam"), goal, atol=1e-3)
    base.ik_mode = "fail"
    res = robot.check_camera_pose(goal)
    assert res.status is MotionStatus.IK_FAILED and "Kortex IK" in res.reason
    base.ik_mode = "wrong"
    res = robot.check_camera_pose(goal)
    assert res.status is MotionStatus.IK_FAILED and "misses the pose" in res.reason
    assert not MOTION & set(base.names())


# --- gripper and camera -------------------------------------------------------------------------
def test_gripper_position_commands_and_holding(rig):
    robot, base, _ = rig
    base.gripper_block_at = 0.6  # closes on an object at 60 % of the stroke
    state = robot.close_gripper()
    cmd = next(a for n, a in base.calls if n == "SendGripperCommand")
    assert cmd.mode == Base_pb2.GRIPPER_POSITION
    assert cmd.gripper.finger[0].finger_identifier == 1 and cmd.gripper.finger[0].value == 1.0
    assert state.holding and math.isclose(state.width_m, 0.4 * 0.085)
    assert robot.envelope.holding
    state = robot.open_gripper()
    assert not state.holding and math.isclose(state.width_m, 0.085)
    assert not robot.envelope.holding
    base.gripper_block_at = None
    state = robot.close_gripper()
    assert not state.holding and state.width_m == 0.0


def test_capture_uses_the_joints_around_the_frame(rig, kin):
    robot, _, _ = rig
    obs = robot.capture()
    assert obs.rgb.shape == (48, 64, 3) and obs.timestamp == 1234.5
    assert np.allclose(obs.T_base_cam, kin.fk(kin.home_q, "cam"), atol=1e-9)
    assert np.allclose(obs.K, robot.camera.K)


def test_capture_refuses_motion_during_the_frame_and_wrong_sizes(cell, kin):
    from graspview.errors import GraspViewError

    holder: dict[str, Any] = {}

    def nudge() -> None:
        holder["base"].q_deg[0] += 1.0

    robot, base, _ = make_robot(cell, kin, camera=FakeCamera(during=nudge))
    holder["base"] = base
    with pytest.raises(GraspViewError, match="moved"):
        robot.capture()

    class WrongSize(FakeCamera):
        def capture(self):
            return np.zeros((10, 10, 3), np.uint8), 0.0

    robot, _, _ = make_robot(cell, kin, camera=WrongSize())
    with pytest.raises(GraspViewError, match="intrinsics"):
        robot.capture()


# --- the pipeline on the fake arm ------------------------------------------------------------
class NoTargetGrounder:
    name = "no-target"

    def ground(self, rgb, query):
        from graspview.perception.base import TargetNotFound

        raise TargetNotFound(f"nothing matches {query!r} in this fake image")


class Unused:
    name = "unused"


def test_real_command_runs_the_pipeline_on_the_fake_arm(tmp_path, cell, kin):
    from graspview.commands.real import real_command

    holder: dict[str, Any] = {}

    def connect(cfg):
        robot, base, _ = make_robot(cfg, kin)
        holder["base"] = base
        return robot

    backends = {
        "grounding": NoTargetGrounder(),
        "segmentation": Unused(),
        "geometry": Unused(),
        "scorer": Unused(),
        "planner": Unused(),
    }
    code = real_command(
        EXAMPLE_CELL, "the mango", tmp_path, nbv=2, scorer="heuristic", geometry="vggt",
        quiet=True, connect=connect, backends=backends,
    )  # fmt: skip
    assert code == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["status"] == "target_not_found" and "nothing matches" in result["reason"]
    assert len(result["views"]) == 1
    assert (tmp_path / "report.html").is_file()
    assert not MOTION & set(holder["base"].names())


def test_real_command_refuses_simulator_only_backends(tmp_path):
    from graspview.commands.real import real_command

    code = real_command(
        EXAMPLE_CELL, "the mango", tmp_path, geometry="emulated", quiet=True,
        connect=lambda cfg: pytest.fail("must not connect"),
    )  # fmt: skip
    assert code == 2


def test_check_cell_command_reports_a_valid_and_an_invalid_file(tmp_path, capsys):
    from graspview.commands.real import check_cell_command

    assert check_cell_command(EXAMPLE_CELL) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "kortex_api" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(EXAMPLE_CELL.read_text().replace("port = 10000", "port = 0"))
    assert check_cell_command(bad) == 2
    assert "robot.port" in capsys.readouterr().out


def test_checked_grasp_execution_on_the_fake_arm(rig, kin):
    """execute_grasps drives open -> pre-grasp -> straight approach -> close -> straight lift ->
    re-squeeze through the envelope; the held object's points do not block the lift."""
    from graspview.grasping.execute import ExecutionConfig, execute_grasps
    from graspview.grasping.postprocess import RankedGrasps

    robot, base, _ = rig
    T_grasp = robot.T_base_tcp()
    T_grasp[:3, 3] = [0.5, 0.0, 0.06]
    T_grasp[:3, :3] = kin.fk(kin.home_q, "tcp")[:3, :3]  # the home orientation, 0.06 m high
    # a 4 cm cube centred between the pads and a table patch below it
    g = np.linspace(-0.02, 0.02, 5)
    cube = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3) + T_grasp[:3, 3]
    tx, ty = np.meshgrid(np.linspace(0.3, 0.7, 21), np.linspace(-0.2, 0.2, 21))
    table = np.stack([tx.ravel(), ty.ravel(), np.zeros(tx.size)], 1)
    cloud = np.vstack([cube, table])
    robot.set_scene_cloud(cloud)
    base.gripper_block_at = 0.5
    ranked = RankedGrasps(
        T_base_tcp=T_grasp[None], widths=np.array([0.04]), scores=np.array([1.0]),
        planner_scores=np.array([1.0]), top_down=np.array([1.0]), source_index=np.array([0]),
    )  # fmt: skip
    outcome = execute_grasps(robot, ranked, cloud, ExecutionConfig(collision_margin=0.002))
    assert outcome.success, outcome.reason
    sent = [a for n, a in base.calls if n in ("ExecuteAction", "SendGripperCommand")]
    kinds = []
    for a in sent:
        fields = object.__getattribute__(a, "_fields")
        if "gripper" in fields:
            kinds.append(f"gripper {a.gripper.finger[0].value:g}")
        else:
            kinds.append("joints" if "reach_joint_angles" in fields else "line")
    assert kinds == ["gripper 0", "joints", "line", "gripper 1", "line", "gripper 1"]
    assert np.linalg.norm(robot.T_base_tcp()[:3, 3] - (T_grasp[:3, 3] + [0, 0, 0.10])) < 2e-3
    assert robot.envelope.holding  # the grasp point's neighbourhood travels with the gripper


# --- a whole episode on the fake arm, with an analytic scene -------------------------------------
class RaycastScene:
    """A table (z = 0) and a red 5 cm cube, ray-cast exactly from any camera pose."""

    def __init__(self, center=(0.5, 0.0, 0.025), half=0.025) -> None:
        self.lo = np.array(center) - half
        self.hi = np.array(center) + half

    def cast(self, T_base_cam, K, hw):
        H, W = hw
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        d = rays_cam.reshape(-1, 3) @ T_base_cam[:3, :3].T
        c = T_base_cam[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_table = np.where(d[:, 2] < 0, -c[2] / d[:, 2], np.inf)
            t1, t2 = (self.lo - c) / d, (self.hi - c) / d
            t_near = np.nanmax(np.minimum(t1, t2), axis=1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        t_cube = np.where((t_far >= t_near) & (t_near > 0), t_near, np.inf)
        cube = t_cube < t_table
        t = np.minimum(t_cube, t_table)
        depth = np.where(np.isfinite(t), t, 0.0)  # z-depth: rays have unit z in the camera
        return depth.reshape(H, W), cube.reshape(H, W)


class RaycastCamera(FakeCamera):
    def __init__(self, scene, kin, hw=(120, 160)) -> None:
        super().__init__(hw)
        self.scene, self.kin, self.base = scene, kin, None

    @property
    def K(self):
        return np.array([[125.0, 0, 80.0], [0, 125.0, 60.0], [0, 0, 1]])

    def capture(self):
        T = self.kin.fk(kortex_deg_to_rad(self.base.q_deg), "cam")
        _, cube = self.scene.cast(T, self.K, self._hw)
        rgb = np.full((*self._hw, 3), 150, np.uint8)
        rgb[cube] = (220, 30, 30)
        return rgb, 0.0


class RedGrounder:
    name = "red-box"

    def ground(self, rgb, query):
        from graspview.perception.base import Prompts, TargetNotFound

        red = (rgb[..., 0] > 200) & (rgb[..., 1] < 60)
        if not red.any():
            raise TargetNotFound("no red pixel")
        v, u = np.nonzero(red)
        return Prompts(boxes=np.array([[u.min(), v.min(), u.max() + 1, v.max() + 1]], float))


class RedSegmenter:
    name = "red-mask"

    def segment(self, rgb, prompts):
        from graspview.perception.base import Mask

        return Mask((rgb[..., 0] > 200) & (rgb[..., 1] < 60), 1.0)


class MovingScorer:
    """Scores every view not yet taken above the views already taken, so the NBV step moves even
    when the target is already in full view (the analytic cube is)."""

    name = "moving"

    def score(self, views, context):
        from graspview.perception.base import ViewScore

        taken = context.observed_T_base_cam[:, :3, 3]
        scores = []
        for v in views:
            new = np.min(np.linalg.norm(taken - v.T_base_cam[:3, 3], axis=1)) > 1e-3
            scores.append(ViewScore(1.0 if new else 0.5, 0.5, 0.0))
        return scores


class RaycastGeometry:
    """Metric geometry from the same analytic scene (stands in for VGGT on the fake arm)."""

    name = "raycast"

    def __init__(self, scene) -> None:
        self.scene = scene

    def reconstruct(self, images, hints):
        from graspview.geometry.se3 import transform_points
        from graspview.perception.base import Reconstruction

        S = len(images)
        H, W = images[0].shape[:2]
        T0 = hints.T_base_cam[0]
        depths, points, poses = [], [], []
        for s in range(S):
            T = hints.T_base_cam[s]
            depth, _ = self.scene.cast(T, hints.K[s], (H, W))
            v, u = np.mgrid[0:H, 0:W].astype(np.float64)
            K = hints.K[s]
            pc = np.stack(
                [(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth], -1
            )
            pb = transform_points(T, pc.reshape(-1, 3))
            points.append(transform_points(inv_pose(T0), pb).reshape(H, W, 3))
            depths.append(depth)
            poses.append(inv_pose(T) @ T0)
        return Reconstruction(
            depth=np.array(depths, np.float32), confidence=np.ones((S, H, W), np.float32),
            points_model=np.array(points, np.float32), T_cam_model=np.array(poses),
            K=np.array(hints.K, np.float64), grid_hw=(H, W), input_hw=(H, W), is_metric=True,
            source="raycast",
        )  # fmt: skip


def test_a_whole_episode_on_the_fake_arm_moves_only_after_checks(tmp_path, cell, kin):
    """Ground, reconstruct, one NBV (feasibility by check_camera_pose, the scorer hands the cloud
    to the envelope, ReachJointAngles), grasp planning and checked execution, on the fake arm."""
    from graspview.commands.real import real_command

    scene = RaycastScene()
    holder: dict[str, Any] = {}

    def connect(cfg):
        camera = RaycastCamera(scene, kin)
        robot, base, _ = make_robot(cfg, kin, camera=camera)
        camera.base = base
        base.gripper_block_at = 0.45
        holder["base"], holder["robot"] = base, robot
        clouds: list[int] = []
        base.on_execute = lambda action: clouds.append(len(robot.envelope.scene_cloud))
        holder["clouds"] = clouds
        return robot

    backends = {"grounding": RedGrounder(), "segmentation": RedSegmenter(),
                "geometry": RaycastGeometry(scene), "scorer": MovingScorer()}  # fmt: skip
    code = real_command(
        EXAMPLE_CELL, "the red cube", tmp_path, nbv=1, scorer="heuristic", geometry="vggt",
        quiet=True, connect=connect, backends=backends,
    )  # fmt: skip

    assert code == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["status"] == "success", result["reason"]
    base = holder["base"]
    # the envelope held the fused cloud (table + cube) whenever an action was executed
    actions = [a for n, a in base.calls if n == "ExecuteAction"]
    assert len(holder["clouds"]) == len(actions) >= 4
    assert min(holder["clouds"]) > 1000
    # the NBV move first (a joint move), then pre-grasp (joints), approach and lift (lines)
    kinds = ["joints" if "reach_joint_angles" in object.__getattribute__(a, "_fields") else "line"
             for a in actions]  # fmt: skip
    assert result["nbv_count"] == 1
    assert kinds[0] == "joints" and kinds[-3:] == ["joints", "line", "line"]
    assert (tmp_path / "report.html").is_file()


def test_real_command_without_drivers_fails_before_touching_anything(tmp_path):
    from graspview.commands.real import real_command

    if importlib.util.find_spec("pyrealsense2") is not None:
        pytest.skip("pyrealsense2 is installed here")
    stages = ("grounding", "segmentation", "geometry", "scorer", "planner")
    code = real_command(
        EXAMPLE_CELL, "the mango", tmp_path, quiet=True, backends={s: Unused() for s in stages}
    )
    assert code == 2 and not (tmp_path / "result.json").exists()
    if importlib.util.find_spec("vggt") is None:  # the default geometry backend is not installed
        assert real_command(EXAMPLE_CELL, "the mango", tmp_path / "b", quiet=True) == 2


def test_ctrl_c_during_a_motion_stops_the_arm(rig):
    robot, base, _ = rig
    robot.set_scene_cloud(np.zeros((0, 3)))

    def interrupt(action):
        raise KeyboardInterrupt

    base.on_execute = interrupt
    with pytest.raises(KeyboardInterrupt):
        robot.move_camera_to(near_camera_goal(robot))
    assert base.names()[-3:] == ["ExecuteAction", "Stop", "Unsubscribe"]
    assert not base.subscribers
    with pytest.raises(RuntimeError), robot:
        raise RuntimeError("crash in user code")
    assert base.names().count("Stop") == 2


def test_model_frames_follow_the_cell_mount_and_table_height():
    from graspview.geometry.se3 import rot_y

    T_ee_cam = make_pose(rot_y(0.2), [0.01, -0.08, 0.02])
    T_ee_tcp = make_pose(np.eye(3), [0.0, 0.0, 0.20])
    lo, hi = np.full(7, -2 * np.pi), np.full(7, 2 * np.pi)
    kin = Gen3Kinematics(T_ee_cam, T_ee_tcp, lo, hi, table_z=0.45)
    q = kin.home_q + np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.1, 0.4])
    T_ee = kin.fk(q, "ee")
    assert np.allclose(kin.fk(q, "cam"), T_ee @ T_ee_cam, atol=1e-9)
    assert np.allclose(kin.fk(q, "tcp"), T_ee @ T_ee_tcp, atol=1e-9)
    res = kin.solve(kin.fk(q, "tcp"), "tcp", kin.home_q)
    assert res.success and np.allclose(kin.fk(res.q, "tcp"), kin.fk(q, "tcp"), atol=1e-3)
    # the Gen3 limits are never widened by the cell's
    assert np.isclose(kin.upper[1], math.radians(128.9), atol=1e-3)
    # a table top raised to 0.45 m cuts through the home pose's gripper (TCP at z ~ 0.36 m)
    assert not Gen3Kinematics(T_ee_cam, T_ee_tcp, lo, hi).collisions_at(kin.home_q)
    assert any("table" in hit for hit in kin.collisions_at(kin.home_q))


def test_session_closes_once_as_a_context_manager(kin):
    closed: list[int] = []
    base = FakeBase(kin, np.eye(4), kin.home_q)
    with KortexSession(base, FakeCyclic(base), Base_pb2, on_close=lambda: closed.append(1)) as s:
        assert s.joint_angles_deg() == base.q_deg
    s.close()
    assert closed == [1] and s.closed


def test_from_cell_closes_the_camera_when_the_arm_is_missing(monkeypatch, cell):
    import graspview.cameras as cameras
    from graspview.errors import MissingExtraError

    if importlib.util.find_spec("kortex_api") is not None:
        pytest.skip("kortex_api is installed here")
    closed: list[bool] = []

    class Closing(FakeCamera):
        def close(self):
            closed.append(True)

    monkeypatch.setattr(cameras, "make_camera", lambda settings: Closing())
    with pytest.raises(MissingExtraError):
        KinovaRobot.from_cell(EXAMPLE_CELL)
    assert closed == [True]
