"""``KinovaRobot``: the :class:`~graspview.robots.base.Robot` protocol on a Kinova Gen3 (Kortex).

Layers, from the driver up:

- :class:`KortexSession` is the only code that touches Kinova's Python API (``kortex_api``): the
  TCP transport, router and session (create / close), the ``BaseClient`` and ``BaseCyclicClient``
  calls (``ExecuteAction`` with ``ReachJointAngles`` / ``ReachPose``, ``OnNotificationActionTopic``
  waited on for ``ACTION_END`` / ``ACTION_ABORT``, ``SendGripperCommand`` in ``GRIPPER_POSITION``
  mode, ``Stop``, ``ApplyEmergencyStop``, ``ClearFaults``, ``GetArmState``,
  ``ComputeInverseKinematics`` / ``ComputeForwardKinematics``). It is given its clients and the
  ``Base_pb2`` message module, so tests inject a recording fake with the same names.
- :class:`Gen3Kinematics` is GraspView's own model of the arm (the simulator's Gen3 built from
  Kinova's published URDF offsets + the 2F-85, on an empty table): forward kinematics, DLS IK,
  self- and table-collision. Every ``check_*`` is answered with it (and, with ``ik = "kortex"``,
  the arm's IK service, whose answer is verified on the model), so a check never moves the arm.
- :class:`~graspview.robots.safety.SafetyEnvelope` approves each motion (workspace, joint and speed
  limits, the gripper's path against the global scene cloud) before the session sends anything.
- :class:`KinovaRobot` ties them together with the wrist :class:`~graspview.cameras.Camera`.

Faults: an ``ACTION_ABORT``, a missing ``ACTION_END`` within the timeout, a driver error or an arm
that reports ``ARMSTATE_IN_FAULT`` ends the motion with ``MotionStatus.FAULT`` and the reason, sends
``Stop`` (``ApplyEmergencyStop`` when ``Stop`` fails or the arm still moves), and *latches*: every
later motion is refused with ``FAULT`` until :meth:`KinovaRobot.clear_faults` is called by a person
who has looked at the arm.

Conventions taken from the Kortex API (verified at connect time, see :meth:`KinovaRobot.verify`):
joint angles in degrees (reported in [0, 360)); Cartesian poses in metres with Euler angles
``theta_x, theta_y, theta_z`` in degrees, extrinsic X-Y-Z (``R = Rz @ Ry @ Rx``), of the tool frame
configured on the arm; gripper position 0 (open) .. 1 (closed). Joint targets are sent in
[0, 360) with continuous joints chosen within 180 deg of where they are, and the envelope checks
that shortest path: this assumes the controller turns continuous joints the short way (untested on
an arm; the joints reached are verified after every motion).

Nothing here was run against an arm: it is tested against a recording fake of the Kortex API only.
"""

from __future__ import annotations

import importlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.errors import GraspViewError, MissingExtraError
from graspview.geometry.se3 import (
    check_pose,
    inv_pose,
    make_pose,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
)
from graspview.robots.base import GripperState, MotionResult, MotionStatus, Observation
from graspview.robots.safety import ApprovedMotion, SafetyEnvelope, SafetyLimits

if TYPE_CHECKING:
    from graspview.cameras import Camera
    from graspview.cell import CellConfig, RobotConfig
    from graspview.hardware.gripper import SupportPlane
    from graspview.robots.ik import IKResult

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

KORTEX_HINT = (
    "kortex_api is not on PyPI (no extra can install it): Kinova ships it as a wheel (e.g. "
    "kortex_api-2.6.0.post3-py3-none-any.whl) linked from its Kortex GitHub repository "
    "(Kinovarobotics/Kinova-kortex2_Gen3_G3L, formerly Kinovarobotics/kortex); on Python >= 3.10 "
    "install it as Kinova advises: `pip install protobuf==3.20 deprecated==1.2.7`, then "
    "`pip install kortex_api-2.6.0.post3-py3-none-any.whl --no-deps`"
)
N_JOINTS = 7
GRIPPER_FINGER_ID = 1
IK_VERIFY_POSITION_M = 0.002  # a Kortex IK answer must land this close on GraspView's model
IK_VERIFY_ROTATION_RAD = math.radians(0.5)
FK_AGREEMENT_POSITION_M = 0.005  # Kortex FK vs GraspView FK at connect time
FK_AGREEMENT_ROTATION_RAD = math.radians(1.0)
REACHED_JOINT_TOL_RAD = math.radians(1.0)
REACHED_TCP_TOL_M = 0.005
STILL_JOINT_SPEED_DEG_S = 0.5  # the arm counts as stopped below this on every joint
CAPTURE_MOTION_TOL_RAD = math.radians(0.2)


class MissingDriverError(MissingExtraError):
    """``kortex_api`` is absent. A :class:`MissingExtraError` whose remedy is the wheel, not an
    extra (the ``real`` extra installs the camera side only)."""

    def __init__(self) -> None:
        ImportError.__init__(
            self, f"the Kinova Gen3 driver needs the 'kortex_api' package: {KORTEX_HINT}"
        )
        self.feature, self.extra, self.package = "the Kinova Gen3 driver", "real", "kortex_api"


def import_kortex() -> ModuleType:
    """Import ``kortex_api`` or raise :class:`MissingDriverError` saying how to install it."""
    try:
        return importlib.import_module("kortex_api")
    except ImportError as exc:
        raise MissingDriverError() from exc


# --- Kortex conventions ---------------------------------------------------------------------------
def kortex_euler_to_matrix(theta_deg: Sequence[float]) -> FloatArray:
    """Rotation of Kortex Euler angles (degrees, extrinsic X then Y then Z: ``Rz @ Ry @ Rx``)."""
    tx, ty, tz = (math.radians(float(a)) for a in theta_deg)
    return rot_z(tz) @ rot_y(ty) @ rot_x(tx)


def matrix_to_kortex_euler(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """Inverse of :func:`kortex_euler_to_matrix` (degrees); at gimbal lock theta_x is 0."""
    R = np.asarray(R, dtype=np.float64)
    sy = -float(R[2, 0])
    if abs(sy) < 1.0 - 1e-9:
        ty = math.asin(sy)
        tx = math.atan2(R[2, 1], R[2, 2])
        tz = math.atan2(R[1, 0], R[0, 0])
    else:  # theta_y = +-90 deg: only theta_z - theta_x (or the sum) is defined
        ty = math.copysign(math.pi / 2, sy)
        tx = 0.0
        tz = math.atan2(-R[0, 1], R[1, 1])
    return math.degrees(tx), math.degrees(ty), math.degrees(tz)


def kortex_pose_to_matrix(pose: Sequence[float]) -> FloatArray:
    """``(x, y, z, theta_x, theta_y, theta_z)`` (m, deg) -> 4x4."""
    x, y, z, *theta = (float(v) for v in pose)
    return make_pose(kortex_euler_to_matrix(theta), [x, y, z])


def matrix_to_kortex_pose(T: NDArray[np.float64]) -> tuple[float, ...]:
    """4x4 -> ``(x, y, z, theta_x, theta_y, theta_z)`` (m, deg)."""
    T = np.asarray(T, dtype=np.float64)
    return (*(float(v) for v in T[:3, 3]), *matrix_to_kortex_euler(T[:3, :3]))


def kortex_deg_to_rad(q_deg: ArrayLike) -> FloatArray:
    """Kortex joint angles (degrees, reported in [0, 360)) -> radians in (-pi, pi]."""
    q = np.radians(np.asarray(q_deg, dtype=np.float64))
    return np.pi - np.mod(np.pi - q, 2.0 * np.pi)


def rad_to_kortex_deg(q: ArrayLike) -> list[float]:
    """Radians -> degrees in [0, 360), as the Kortex examples send them."""
    return [float(v) for v in np.mod(np.degrees(np.asarray(q, dtype=np.float64)), 360.0)]


def wrap_near(q: FloatArray, q_ref: FloatArray, continuous: NDArray[np.bool_]) -> FloatArray:
    """Continuous joints of ``q`` shifted by multiples of 2 pi to within pi of ``q_ref``."""
    out = np.asarray(q, dtype=np.float64).copy()
    c = continuous
    out[c] = q_ref[c] + np.mod(out[c] - q_ref[c] + np.pi, 2.0 * np.pi) - np.pi
    return out


# --- the driver session -------------------------------------------------------------------------
class DriverError(GraspViewError):
    """A Kortex call failed (connection lost, server error)."""


@dataclass(frozen=True)
class ActionOutcome:
    """How an action ended: ``end``, ``abort`` (with the Kortex abort details) or ``timeout``."""

    event: str
    detail: str = ""


def _enum_name(modules: Sequence[Any], enum: str, value: Any) -> str:
    """``value``'s name in the first of ``modules`` that defines the enum ``enum``."""
    for module in modules:
        wrapper = getattr(module, enum, None)
        if wrapper is None:
            continue
        try:
            return str(wrapper.Name(value))
        except Exception:  # a value this enum does not know
            continue
    return str(value)


class KortexSession:
    """The driver-facing calls, nothing else. See the module docstring.

    ``base`` is a ``BaseClient``, ``base_cyclic`` a ``BaseCyclicClient``, ``messages`` the
    ``kortex_api.autogen.messages.Base_pb2`` module; ``enums`` further message modules searched
    for enum names (``Common_pb2`` holds ``ArmState``, ``Errors_pb2`` ``SubErrorCodes``);
    ``control_config`` an optional ``ControlConfigClient``; ``on_close`` tears down the
    transport. Every method converts driver exceptions into :class:`DriverError`.
    """

    def __init__(
        self,
        base: Any,
        base_cyclic: Any,
        messages: ModuleType | Any,
        *,
        control_config: Any = None,
        on_close: Callable[[], None] | None = None,
        enums: Sequence[Any] = (),
    ) -> None:
        self.base = base
        self.base_cyclic = base_cyclic
        self.pb = messages
        self.enum_modules = (messages, *enums)
        self.control_config = control_config
        self._on_close = on_close
        self.closed = False

    @classmethod
    def connect(cls, robot: RobotConfig) -> KortexSession:
        """Open a TCP transport, router and Kortex session to ``robot`` (needs ``kortex_api``)."""
        import_kortex()
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.client_stubs.ControlConfigClientRpc import ControlConfigClient
        from kortex_api.autogen.messages import Base_pb2, Common_pb2, Errors_pb2, Session_pb2
        from kortex_api.RouterClient import RouterClient
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport

        transport = TCPTransport()
        router = RouterClient(transport, lambda exc: log.error("Kortex router error: %s", exc))
        try:
            transport.connect(robot.address, robot.port)
        except Exception as exc:
            raise DriverError(
                f"cannot reach the arm at {robot.address}:{robot.port}: {exc}"
            ) from exc
        info = Session_pb2.CreateSessionInfo()
        info.username = robot.username
        info.password = robot.resolved_password()
        info.session_inactivity_timeout = int(robot.session_inactivity_timeout_s * 1000)
        info.connection_inactivity_timeout = int(robot.connection_inactivity_timeout_s * 1000)
        manager = SessionManager(router)
        try:
            manager.CreateSession(info)
        except Exception as exc:
            transport.disconnect()
            raise DriverError(f"the arm refused the session for {robot.username!r}: {exc}") from exc

        def close() -> None:
            try:
                manager.CloseSession()
            finally:
                router.SetActivationStatus(False)
                transport.disconnect()

        session = cls(
            BaseClient(router),
            BaseCyclicClient(router),
            Base_pb2,
            control_config=ControlConfigClient(router),
            on_close=close,
            enums=(Common_pb2, Errors_pb2),
        )
        try:
            session.set_single_level_servoing()
        except BaseException:
            session.close()
            raise
        return session

    def close(self) -> None:
        """Close the Kortex session, deactivate the router and disconnect (once)."""
        if self.closed:
            return
        self.closed = True
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> KortexSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:
            raise DriverError(f"Kortex {what} failed: {exc}") from exc

    # --- reads --------------------------------------------------------------------------------
    def set_single_level_servoing(self) -> None:
        info = self.pb.ServoingModeInformation()
        info.servoing_mode = self.pb.SINGLE_LEVEL_SERVOING
        self._call("SetServoingMode", self.base.SetServoingMode, info)

    def arm_state(self) -> tuple[str, bool]:
        """(state name, in fault) from ``GetArmState``."""
        state = self._call("GetArmState", self.base.GetArmState)
        value = state.active_state
        name = _enum_name(self.enum_modules, "ArmState", value)
        return name, name == "ARMSTATE_IN_FAULT"

    def joint_angles_deg(self) -> list[float]:
        angles = self._call("GetMeasuredJointAngles", self.base.GetMeasuredJointAngles)
        out = {int(a.joint_identifier): float(a.value) for a in angles.joint_angles}
        if len(out) != N_JOINTS:
            raise DriverError(f"the arm reported {len(out)} joint angles, expected {N_JOINTS}")
        return [out[k] for k in sorted(out)]

    def joint_speeds_deg_s(self) -> list[float]:
        feedback = self._call("RefreshFeedback", self.base_cyclic.RefreshFeedback)
        return [float(a.velocity) for a in feedback.actuators]

    def tool_configuration(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """The arm's tool transform (xyz m, theta deg); ``None`` without a ControlConfig client."""
        if self.control_config is None:
            return None
        cfg = self._call("GetToolConfiguration", self.control_config.GetToolConfiguration)
        t = cfg.tool_transform
        return (t.x, t.y, t.z), (t.theta_x, t.theta_y, t.theta_z)

    def forward_kinematics(self, q_deg: Sequence[float]) -> tuple[float, ...]:
        angles = self.pb.JointAngles()
        for i, value in enumerate(q_deg):
            angle = angles.joint_angles.add()
            angle.joint_identifier = i
            angle.value = float(value)
        pose = self._call("ComputeForwardKinematics", self.base.ComputeForwardKinematics, angles)
        return (pose.x, pose.y, pose.z, pose.theta_x, pose.theta_y, pose.theta_z)

    def inverse_kinematics(self, pose: Sequence[float], guess_deg: Sequence[float]) -> list[float]:
        data = self.pb.IKData()
        p = data.cartesian_pose
        p.x, p.y, p.z, p.theta_x, p.theta_y, p.theta_z = (float(v) for v in pose)
        for value in guess_deg:
            angle = data.guess.joint_angles.add()
            angle.value = float(value)
        angles = self._call("ComputeInverseKinematics", self.base.ComputeInverseKinematics, data)
        return [float(a.value) for a in angles.joint_angles]

    def gripper_position(self) -> float:
        request = self.pb.GripperRequest()
        request.mode = self.pb.GRIPPER_POSITION
        gripper = self._call(
            "GetMeasuredGripperMovement", self.base.GetMeasuredGripperMovement, request
        )
        if len(gripper.finger) == 0:
            raise DriverError("the arm reported no gripper finger (is the 2F-85 configured?)")
        return float(gripper.finger[0].value)

    # --- commands -----------------------------------------------------------------------------
    def execute_action(self, action: Any, timeout_s: float) -> ActionOutcome:
        """``ExecuteAction`` and wait for its ``ACTION_END`` / ``ACTION_ABORT`` notification."""
        pb = self.pb
        done = threading.Event()
        seen: dict[str, Any] = {}

        def on_action(notification: Any) -> None:
            event = notification.action_event
            if event in (pb.ACTION_END, pb.ACTION_ABORT) and not done.is_set():
                seen["event"] = event
                seen["abort"] = getattr(notification, "abort_details", 0)
                done.set()

        handle = self._call(
            "OnNotificationActionTopic",
            self.base.OnNotificationActionTopic,
            on_action,
            pb.NotificationOptions(),
        )
        try:
            self._call("ExecuteAction", self.base.ExecuteAction, action)
            finished = done.wait(timeout_s)
        except KeyboardInterrupt:
            # Ctrl-C while the arm moves: the action would go on without us, so stop it first.
            self._stop_quietly()
            raise
        finally:
            try:
                self.base.Unsubscribe(handle)
            except Exception:  # the action's result matters more than a lost subscription
                log.warning("Kortex Unsubscribe failed", exc_info=True)
        if not finished:
            return ActionOutcome("timeout", f"no ACTION_END or ACTION_ABORT within {timeout_s:g} s")
        if seen["event"] == pb.ACTION_ABORT:
            return ActionOutcome(
                "abort", _enum_name(self.enum_modules, "SubErrorCodes", seen["abort"])
            )
        return ActionOutcome("end")

    def reach_joint_angles(
        self, q_deg: Sequence[float], duration_s: float, timeout_s: float
    ) -> ActionOutcome:
        pb = self.pb
        action = pb.Action()
        action.name = "graspview reach joint angles"
        action.application_data = ""
        for i, value in enumerate(q_deg):
            angle = action.reach_joint_angles.joint_angles.joint_angles.add()
            angle.joint_identifier = i
            angle.value = float(value)
        action.reach_joint_angles.constraint.type = pb.JOINT_CONSTRAINT_DURATION
        action.reach_joint_angles.constraint.value = float(duration_s)
        return self.execute_action(action, timeout_s)

    def reach_pose(
        self,
        pose: Sequence[float],
        translation_m_s: float,
        orientation_deg_s: float,
        timeout_s: float,
    ) -> ActionOutcome:
        pb = self.pb
        action = pb.Action()
        action.name = "graspview reach pose"
        action.application_data = ""
        target = action.reach_pose.target_pose
        target.x, target.y, target.z, target.theta_x, target.theta_y, target.theta_z = (
            float(v) for v in pose
        )
        action.reach_pose.constraint.speed.translation = float(translation_m_s)
        action.reach_pose.constraint.speed.orientation = float(orientation_deg_s)
        return self.execute_action(action, timeout_s)

    def send_gripper_position(self, value: float) -> None:
        command = self.pb.GripperCommand()
        command.mode = self.pb.GRIPPER_POSITION
        finger = command.gripper.finger.add()
        finger.finger_identifier = GRIPPER_FINGER_ID
        finger.value = float(min(1.0, max(0.0, value)))
        self._call("SendGripperCommand", self.base.SendGripperCommand, command)

    def _stop_quietly(self) -> None:
        try:
            self.base.Stop()
        except Exception:
            try:
                self.base.ApplyEmergencyStop()
            except Exception:
                log.critical("neither Stop nor ApplyEmergencyStop reached the arm")

    def stop(self) -> None:
        self._call("Stop", self.base.Stop)

    def emergency_stop(self) -> None:
        self._call("ApplyEmergencyStop", self.base.ApplyEmergencyStop)

    def clear_faults(self) -> None:
        self._call("ClearFaults", self.base.ClearFaults)


# --- GraspView's own Gen3 model -----------------------------------------------------------------
class Gen3Kinematics:
    """FK, IK and self/table collision of a Gen3 + 2F-85 with the cell's ``T_ee_cam``/``T_ee_tcp``.

    Built on the simulator's MuJoCo model (an empty table at ``table_z``); never the live arm.
    Joint vectors are radians in GraspView's convention (continuous joints in +-2 pi).
    """

    def __init__(
        self,
        T_ee_cam: NDArray[np.float64],
        T_ee_tcp: NDArray[np.float64],
        joint_lower: NDArray[np.float64],
        joint_upper: NDArray[np.float64],
        *,
        table_z: float = 0.0,
        ik_restarts: int = 6,
        seed: int = 0,
    ) -> None:
        import mujoco

        from graspview.sim.robot import SimRobot
        from graspview.sim.world import (
            CONTINUOUS_LIMIT,
            EE_SITE,
            HOME_Q,
            TABLE_GEOM,
            TABLE_THICKNESS,
            TCP_SITE,
            CameraConfig,
            SimWorld,
            build_world,
        )

        T_cam = check_pose(T_ee_cam, "T_ee_cam")
        T_tcp = check_pose(T_ee_tcp, "T_ee_tcp")
        camera = CameraConfig(T_ee_cam=tuple(tuple(float(x) for x in row) for row in T_cam))
        spec = build_world([], camera=camera, textured=False).spec
        # Edit the spec and compile again (not the compiled model: MuJoCo's collision mid-phase
        # keeps the bounding volumes computed at compile time).
        ee_site, tcp_site = spec.site(EE_SITE), spec.site(TCP_SITE)
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, np.asarray(ee_site.quat, dtype=np.float64))
        T_flange_tcp = make_pose(R.reshape(3, 3), ee_site.pos) @ T_tcp
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T_flange_tcp[:3, :3]).reshape(9))
        tcp_site.pos, tcp_site.quat = T_flange_tcp[:3, 3].tolist(), quat.tolist()
        table = spec.geom(TABLE_GEOM)
        table.pos = [table.pos[0], table.pos[1], table_z - 0.5 * TABLE_THICKNESS]
        world = SimWorld(model=spec.compile(), objects=(), camera=camera, spec=spec)
        ee = world.model.site(EE_SITE).id
        self.world = world
        self.sim = SimRobot(world, with_truth=False, ik_restarts=ik_restarts, seed=seed)
        lo = np.maximum(np.asarray(joint_lower, dtype=np.float64), world.arm_lower)
        hi = np.minimum(np.asarray(joint_upper, dtype=np.float64), world.arm_upper)
        self.sim.ik.lower, self.sim.ik.upper = lo, hi
        self.lower, self.upper = lo, hi
        self.continuous = np.isclose(world.arm_upper, CONTINUOUS_LIMIT)
        self.home_q = np.array(HOME_Q)
        self.ee_site_id = ee
        self.rng = np.random.default_rng(seed)
        self.ik_restarts = ik_restarts
        world.set_arm_q(self.home_q)

    def fk(self, q: NDArray[np.float64], frame: str = "tcp") -> FloatArray:
        """``T_base_<frame>`` at ``q``; frame is ``tcp``, ``cam`` or ``ee`` (the flange)."""
        q = np.asarray(q, dtype=np.float64)
        if frame == "ee":
            return self.sim.ik.forward(q, self.ee_site_id)
        return self.sim.fk(q, frame)

    def solve(
        self, T_goal: NDArray[np.float64], frame: str, q_seed: NDArray[np.float64]
    ) -> IKResult:
        site = {"tcp": self.world.tcp_site_id, "cam": self.world.cam_site_id}[frame]
        return self.sim.ik.solve(
            np.asarray(T_goal, dtype=np.float64),
            site,
            np.asarray(q_seed, dtype=np.float64),
            extra_seeds=(self.home_q,),
            restarts=self.ik_restarts,
            rng=self.rng,
        )

    def solve_near(self, T_goal: NDArray[np.float64], q_seed: NDArray[np.float64]) -> IKResult:
        """TCP IK from ``q_seed`` only (no restarts): straight-line path sampling."""
        return self.sim.ik.solve(
            np.asarray(T_goal, dtype=np.float64), self.world.tcp_site_id, q_seed, restarts=0
        )

    def collisions_at(self, q: NDArray[np.float64]) -> list[str]:
        """Self- and table/floor-collisions of the model at ``q`` (gripper open)."""
        return self.sim.collisions_at(np.asarray(q, dtype=np.float64))


# --- the robot ------------------------------------------------------------------------------------
def interpolate_pose(T0: FloatArray, T1: FloatArray, s: float) -> FloatArray:
    """The pose a fraction ``s`` along the straight line (and rotation geodesic) from T0 to T1."""
    from scipy.spatial.transform import Rotation

    R0 = Rotation.from_matrix(T0[:3, :3])
    delta = (Rotation.from_matrix(T1[:3, :3]) * R0.inv()).as_rotvec()
    R = Rotation.from_rotvec(s * delta) * R0
    return make_pose(R.as_matrix(), (1.0 - s) * T0[:3, 3] + s * T1[:3, 3])


class KinovaRobot:
    """A Kinova Gen3 + Robotiq 2F-85 + wrist camera. See the module docstring.

    Construct with :meth:`connect` (real arm) or directly with a session (tests, custom
    transports). Use as a context manager so the session and camera are closed.
    """

    def __init__(
        self,
        session: KortexSession,
        camera: Camera,
        cell: CellConfig,
        *,
        kinematics: Gen3Kinematics | None = None,
        envelope: SafetyEnvelope | None = None,
        sleep: Callable[[float], None] = time.sleep,
        poll_s: float = 0.05,
        verify: bool = True,
        timeout_factor: float = 1.5,
        timeout_margin_s: float = 5.0,
    ) -> None:
        self.session = session
        self.camera = camera
        self.cell = cell
        lo, hi = cell.limits.joint_limits_rad()
        self.kin = kinematics or Gen3Kinematics(
            cell.T_ee_cam, cell.T_ee_tcp, lo, hi, table_z=cell.workspace.table_z
        )
        self.envelope = envelope or SafetyEnvelope(SafetyLimits.from_cell(cell))
        self._sleep = sleep
        self._poll_s = poll_s
        self.timeout_factor, self.timeout_margin_s = timeout_factor, timeout_margin_s
        self.fault: str | None = None
        self.T_ee_tool = make_pose(
            kortex_euler_to_matrix(cell.robot.tool_theta_deg), cell.robot.tool_xyz_m
        )
        self._T_tcp_tool = inv_pose(cell.T_ee_tcp) @ self.T_ee_tool
        if verify:
            self.verify()

    @classmethod
    def connect(cls, cell: CellConfig, camera: Camera, **kwargs: Any) -> KinovaRobot:
        """Connect to the cell's arm (``kortex_api`` needed) and check its tool and kinematics."""
        session = KortexSession.connect(cell.robot)
        try:
            return cls(session, camera, cell, **kwargs)
        except BaseException:
            session.close()
            raise

    @classmethod
    def from_cell(cls, cell: CellConfig | str | Path, **kwargs: Any) -> KinovaRobot:
        """Open the cell's wrist camera (:func:`graspview.cameras.make_camera`), then connect its
        arm; the camera is closed again when the connection fails."""
        from graspview.cameras import make_camera
        from graspview.cell import CellConfig, load_cell

        cfg = cell if isinstance(cell, CellConfig) else load_cell(cell)
        camera = make_camera(cfg.camera)
        try:
            return cls.connect(cfg, camera, **kwargs)
        except BaseException:
            camera.close()
            raise

    def close(self) -> None:
        try:
            self.session.close()
        finally:
            close = getattr(self.camera, "close", None)
            if callable(close):
                close()

    def __enter__(self) -> KinovaRobot:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            if exc_type is not None:  # leaving on an error or Ctrl-C: no motion may go on
                self.stop_motion("leaving the robot context on an exception")
        finally:
            self.close()

    def stop_motion(self, why: str = "stop requested") -> str:
        """Stop any motion now (``Stop``, escalating to ``ApplyEmergencyStop``); what was done."""
        return self._stop_arm(why)

    def verify(self) -> None:
        """Connect-time agreement checks; raise :class:`GraspViewError` on a mismatch.

        The arm's tool transform must equal the cell's ``tool_xyz_m``/``tool_theta_deg``, and the
        arm's own forward kinematics at the current joints must match GraspView's model within
        5 mm and 1 deg: this catches a wrong tool frame, Euler convention or kinematic model
        before anything moves.
        """
        tool = self.session.tool_configuration()
        if tool is not None:
            T_arm_tool = make_pose(kortex_euler_to_matrix(tool[1]), tool[0])
            if not np.allclose(T_arm_tool, self.T_ee_tool, atol=1e-3):
                raise GraspViewError(
                    f"the arm's tool transform (xyz {np.round(tool[0], 4).tolist()} m, theta "
                    f"{np.round(tool[1], 2).tolist()} deg) differs from the cell file's robot."
                    f"tool_xyz_m / tool_theta_deg ({list(self.cell.robot.tool_xyz_m)}, "
                    f"{list(self.cell.robot.tool_theta_deg)})"
                )
        q_deg = self.session.joint_angles_deg()
        T_kortex = kortex_pose_to_matrix(self.session.forward_kinematics(q_deg))
        T_model = self.kin.fk(kortex_deg_to_rad(q_deg), "ee") @ self.T_ee_tool
        dp = float(np.linalg.norm(T_kortex[:3, 3] - T_model[:3, 3]))
        dr = float(rotation_angle(T_kortex[:3, :3], T_model[:3, :3]))
        if dp > FK_AGREEMENT_POSITION_M or dr > FK_AGREEMENT_ROTATION_RAD:
            raise GraspViewError(
                f"the arm's forward kinematics and GraspView's Gen3 model disagree by "
                f"{dp * 1000:.1f} mm / {math.degrees(dr):.2f} deg at the current joints: check "
                "the tool transform and that this is a 7-DoF Gen3"
            )

    # --- protocol properties --------------------------------------------------------------------
    @property
    def name(self) -> str:
        return "kinova-gen3"

    @property
    def K(self) -> FloatArray:
        return np.asarray(self.camera.K, dtype=np.float64)

    @property
    def image_hw(self) -> tuple[int, int]:
        return self.camera.image_hw

    @property
    def T_ee_cam(self) -> FloatArray:
        return self.cell.T_ee_cam.copy()

    @property
    def T_ee_tcp(self) -> FloatArray:
        return self.cell.T_ee_tcp.copy()

    # --- state ----------------------------------------------------------------------------------
    def joint_positions(self) -> FloatArray:
        """Measured joints (radians; continuous joints in (-pi, pi])."""
        return kortex_deg_to_rad(self.session.joint_angles_deg())

    def T_base_ee(self) -> FloatArray:
        return self.kin.fk(self.joint_positions(), "ee")

    def T_base_cam(self) -> FloatArray:
        return self.T_base_ee() @ self.cell.T_ee_cam

    def T_base_tcp(self) -> FloatArray:
        return self.T_base_ee() @ self.cell.T_ee_tcp

    def set_scene_cloud(
        self, points_base: NDArray[np.float64] | None, support: SupportPlane | None = None
    ) -> None:
        """The current global scene cloud (base frame, m) and the plane it stands on; every
        motion's path must miss the cloud and stay above the plane."""
        self.envelope.set_scene_cloud(points_base, support)

    # --- faults -----------------------------------------------------------------------------------
    def _latch(self, reason: str) -> MotionResult:
        self.fault = reason
        log.error("Kinova fault: %s", reason)
        return MotionResult(MotionStatus.FAULT, reason)

    def _stop_arm(self, why: str) -> str:
        """Stop the arm after ``why``; escalate to the emergency stop. Returns what was done."""
        try:
            self.session.stop()
        except DriverError as exc:
            try:
                self.session.emergency_stop()
            except DriverError as exc2:
                return (
                    f"{why}; Stop failed ({exc}) and ApplyEmergencyStop failed ({exc2}): "
                    "USE THE E-STOP BUTTON"
                )
            return f"{why}; Stop failed ({exc}): emergency stop applied"
        try:
            still = max(abs(v) for v in self.session.joint_speeds_deg_s()) < STILL_JOINT_SPEED_DEG_S
        except (DriverError, ValueError):
            still = False
        if not still:
            try:
                self.session.emergency_stop()
            except DriverError as exc:
                return (
                    f"{why}; Stop sent but the arm may still move and ApplyEmergencyStop "
                    f"failed ({exc})"
                )
            return f"{why}; Stop sent, the arm still moved: emergency stop applied"
        return f"{why}; arm stopped"

    def emergency_stop(self, reason: str = "emergency stop requested") -> MotionResult:
        """Apply the emergency stop now and latch the fault."""
        try:
            self.session.emergency_stop()
        except DriverError as exc:
            return self._latch(
                f"{reason}; ApplyEmergencyStop failed ({exc}): USE THE E-STOP BUTTON"
            )
        return self._latch(f"{reason}; emergency stop applied")

    def clear_faults(self) -> None:
        """Clear the arm's faults (``ClearFaults``) and the latch: for a person who saw the arm."""
        self.session.clear_faults()
        self.fault = None

    def _fault_before_motion(self) -> MotionResult | None:
        if self.fault is not None:
            return MotionResult(
                MotionStatus.FAULT, f"a fault is latched ({self.fault}); clear_faults() first"
            )
        try:
            state, in_fault = self.session.arm_state()
        except DriverError as exc:
            return self._latch(f"cannot read the arm state: {exc}")
        if in_fault:
            return self._latch(f"the arm reports {state}: nothing was sent")
        return None

    # --- feasibility ------------------------------------------------------------------------------
    def _ik(self, T: FloatArray, frame: str, q_seed: FloatArray) -> MotionResult:
        T_frame_ee = inv_pose(self.cell.T_ee_tcp if frame == "tcp" else self.cell.T_ee_cam)
        if self.cell.robot.ik == "kortex":
            T_base_tool = T @ T_frame_ee @ self.T_ee_tool
            try:
                q_deg = self.session.inverse_kinematics(
                    matrix_to_kortex_pose(T_base_tool), rad_to_kortex_deg(q_seed)
                )
            except DriverError as exc:
                return MotionResult(MotionStatus.IK_FAILED, f"Kortex IK found no solution ({exc})")
            q = wrap_near(kortex_deg_to_rad(q_deg), q_seed, self.kin.continuous)
            T_got = self.kin.fk(q, frame)
            dp = float(np.linalg.norm(T_got[:3, 3] - T[:3, 3]))
            dr = float(rotation_angle(T_got[:3, :3], T[:3, :3]))
            if dp > IK_VERIFY_POSITION_M or dr > IK_VERIFY_ROTATION_RAD:
                return MotionResult(
                    MotionStatus.IK_FAILED,
                    f"the Kortex IK solution misses the pose by {dp * 1000:.1f} mm / "
                    f"{math.degrees(dr):.2f} deg on GraspView's model (tool transform?)",
                    q,
                )
            return MotionResult(MotionStatus.OK, "", q)
        res = self.kin.solve(T, frame, q_seed)
        if not res.success:
            return MotionResult(
                MotionStatus.IK_FAILED,
                f"no IK solution within joint limits for the {frame} pose (best residual "
                f"{res.position_error_m * 1000:.1f} mm, "
                f"{math.degrees(res.rotation_error_rad):.1f} deg)",
                res.q,
            )
        return MotionResult(MotionStatus.OK, "", wrap_near(res.q, q_seed, self.kin.continuous))

    def _check(self, T: NDArray[np.float64], frame: str) -> MotionResult:
        if self.fault is not None:
            return MotionResult(MotionStatus.FAULT, f"a fault is latched ({self.fault})")
        refused = self.envelope.check_target(T, frame)
        if refused is not None:
            return refused
        T = np.asarray(T, dtype=np.float64)
        try:
            q_seed = self.joint_positions()
        except DriverError as exc:
            return MotionResult(MotionStatus.FAULT, f"cannot read the joints: {exc}")
        res = self._ik(T, frame, q_seed)
        if not res.ok or res.q is None:
            return res
        q = res.q
        refused = self.envelope.check_joint_limits(q)
        if refused is not None:
            return refused
        hits = self.kin.collisions_at(q)
        if hits:
            return MotionResult(
                MotionStatus.COLLISION, "collision on the arm model: " + "; ".join(hits[:4]), q
            )
        T_tcp = T if frame == "tcp" else self.kin.fk(q, "tcp")
        refused = self.envelope.check_gripper_at(T_tcp)
        if refused is not None:
            return MotionResult(refused.status, refused.reason, q)
        return MotionResult(MotionStatus.OK, "", q)

    def check_camera_pose(self, T_base_cam: NDArray[np.float64]) -> MotionResult:
        """IK, joint limits, workspace, model self/table collision, scene cloud; never moves."""
        return self._check(T_base_cam, "cam")

    def check_tcp_pose(self, T_base_tcp: NDArray[np.float64]) -> MotionResult:
        return self._check(T_base_tcp, "tcp")

    # --- motion -----------------------------------------------------------------------------------
    def _model_path_collisions(self, q_path: FloatArray) -> list[str]:
        for q in q_path[1:]:
            hits = self.kin.collisions_at(q)
            if hits:
                return hits
        return []

    def _send(self, approved: ApprovedMotion) -> MotionResult:
        """Send an approved motion and turn the driver's answer into a MotionResult."""
        # A slow planned motion must not time out: by default 1.5x its planned duration + 5 s, at
        # least the cell's action_timeout_s.
        timeout = max(
            self.cell.robot.action_timeout_s,
            self.timeout_factor * approved.duration_s + self.timeout_margin_s,
        )
        try:
            if approved.kind == "joints":
                outcome = self.session.reach_joint_angles(
                    rad_to_kortex_deg(approved.q_goal), approved.duration_s, timeout
                )
            else:
                T_tool = approved.T_base_tcp_goal @ self._T_tcp_tool
                outcome = self.session.reach_pose(
                    matrix_to_kortex_pose(T_tool),
                    approved.linear_speed,
                    math.degrees(approved.angular_speed),
                    timeout,
                )
        except DriverError as exc:
            return self._latch(self._stop_arm(f"driver error during the motion: {exc}"))
        if outcome.event == "abort":
            detail = outcome.detail
            try:
                state, _ = self.session.arm_state()
                detail += f", arm state {state}"
            except DriverError:
                pass
            return self._latch(self._stop_arm(f"the arm aborted the motion ({detail})"))
        if outcome.event == "timeout":
            return self._latch(self._stop_arm(outcome.detail))
        try:
            q_now = self.joint_positions()
        except DriverError as exc:
            return self._latch(self._stop_arm(f"cannot read the joints after the motion: {exc}"))
        if approved.kind == "joints":
            err = float(np.abs(wrap_near(q_now, approved.q_goal, self.kin.continuous)
                               - approved.q_goal).max())  # fmt: skip
            if err > REACHED_JOINT_TOL_RAD:
                return MotionResult(
                    MotionStatus.BLOCKED,
                    f"stopped {math.degrees(err):.1f} deg short of the goal",
                    approved.q_goal,
                )
        else:
            err = float(np.linalg.norm(self.kin.fk(q_now, "tcp")[:3, 3]
                                       - approved.T_base_tcp_goal[:3, 3]))  # fmt: skip
            if err > REACHED_TCP_TOL_M:
                return MotionResult(
                    MotionStatus.BLOCKED,
                    f"TCP stopped {err * 1000:.0f} mm short of its goal",
                    approved.q_goal,
                )
        return MotionResult(MotionStatus.OK, "", approved.q_goal)

    def _joint_move(self, q_goal: FloatArray, speed: float | None) -> MotionResult:
        q0 = self.joint_positions()
        approved = self.envelope.approve_joint_move(
            q0, q_goal, lambda q: self.kin.fk(q, "tcp"), speed=speed
        )
        if isinstance(approved, MotionResult):
            return approved
        hits = self._model_path_collisions(approved.q_path)
        if hits:
            return MotionResult(
                MotionStatus.COLLISION,
                "the joint path collides on the arm model: " + hits[0],
                q_goal,
            )
        return self._send(approved)

    def move_joints(
        self, q_goal: NDArray[np.float64], *, speed: float | None = None
    ) -> MotionResult:
        """Joint-space move to ``q_goal`` (radians); ``speed`` in rad/s overrides the cell's."""
        refused = self._fault_before_motion()
        if refused is not None:
            return refused
        q = np.asarray(q_goal, dtype=np.float64).reshape(-1)
        refused = self.envelope.check_joint_limits(q)
        if refused is not None:
            return refused
        q_wrapped = wrap_near(q, self.joint_positions(), self.kin.continuous)
        if self.kin.collisions_at(q_wrapped):
            return MotionResult(MotionStatus.COLLISION, "the goal collides on the arm model", q)
        return self._joint_move(q_wrapped, speed)

    def move_camera_to(self, T_base_cam: NDArray[np.float64]) -> MotionResult:
        """Perception move: checked (see :meth:`check_camera_pose`), then a joint-space move."""
        refused = self._fault_before_motion()
        if refused is not None:
            return refused
        res = self.check_camera_pose(T_base_cam)
        if not res.ok or res.q is None:
            return res
        return self._joint_move(res.q, None)

    def move_tcp_to(
        self, T_base_tcp: NDArray[np.float64], *, linear: bool = False, speed: float | None = None
    ) -> MotionResult:
        """Move the TCP: joint-space (default) or a straight Cartesian line (``linear``, Kortex
        ``ReachPose``). ``speed``: rad/s (joint) or m/s (linear) instead of the cell's."""
        refused = self._fault_before_motion()
        if refused is not None:
            return refused
        res = self.check_tcp_pose(T_base_tcp)
        if not res.ok or res.q is None:
            return res
        if not linear:
            return self._joint_move(res.q, speed)
        T_goal = np.asarray(T_base_tcp, dtype=np.float64)
        q0 = self.joint_positions()
        T0 = self.kin.fk(q0, "tcp")
        dist = float(np.linalg.norm(T_goal[:3, 3] - T0[:3, 3]))
        ang = float(rotation_angle(T0[:3, :3], T_goal[:3, :3]))
        step_m = self.envelope.limits.path_step_m
        n = max(2, math.ceil(max(dist / step_m, ang / math.radians(3.0))))
        q_path, T_path = [q0], [T0]
        for i in range(1, n + 1):
            Ti = interpolate_pose(T0, T_goal, i / n)
            ik = self.kin.solve_near(Ti, q_path[-1])
            if not ik.success:
                return MotionResult(
                    MotionStatus.IK_FAILED,
                    f"the straight line has no IK solution at sample {i}/{n}",
                    res.q,
                )
            q_path.append(wrap_near(ik.q, q_path[-1], self.kin.continuous))
            T_path.append(Ti)
        approved = self.envelope.approve_linear_move(
            np.stack(q_path), np.stack(T_path), speed=speed
        )
        if isinstance(approved, MotionResult):
            return approved
        hits = self._model_path_collisions(approved.q_path)
        if hits:
            return MotionResult(
                MotionStatus.COLLISION, "the straight line collides on the arm model: " + hits[0],
                res.q,
            )  # fmt: skip
        return self._send(approved)

    # --- gripper ----------------------------------------------------------------------------------
    def _gripper_to(self, value: float) -> float | None:
        """Command the 2F-85 and wait until it stops; the final position, ``None`` on a fault."""
        if self.fault is not None:
            return None
        try:
            self.session.send_gripper_position(value)
            deadline = self.cell.gripper.timeout_s
            waited, stable, previous = 0.0, 0, self.session.gripper_position()
            while waited < deadline:
                self._sleep(self._poll_s)
                waited += self._poll_s
                position = self.session.gripper_position()
                stable = stable + 1 if abs(position - previous) < 2e-3 else 0
                previous = position
                if stable >= 3:
                    break
            return previous
        except DriverError as exc:
            self._latch(self._stop_arm(f"gripper command failed: {exc}"))
            return None

    def _state(self, position: float | None, closing: bool) -> GripperState:
        g = self.cell.gripper
        if position is None:
            return GripperState(width_m=math.nan, holding=False)
        # WHY linear: the 2F-85 position (0-1) maps about linearly onto its 0-85 mm stroke.
        width = max(0.0, (1.0 - position) * g.max_width_m)
        holding = closing and position < g.empty_position
        return GripperState(width_m=width, holding=holding)

    def open_gripper(self) -> GripperState:
        position = self._gripper_to(0.0)
        if position is not None:
            self.envelope.set_held(None)
        return self._state(position, closing=False)

    def close_gripper(self) -> GripperState:
        position = self._gripper_to(1.0)
        state = self._state(position, closing=True)
        if not state.holding:
            self.envelope.set_held(None)
        elif not self.envelope.holding:
            # The grasp point, not where a re-squeeze after the lift happens: the object's points
            # in the cloud stay where they were seen.
            self.envelope.set_held(self.T_base_tcp())
        return state

    # --- sensing ----------------------------------------------------------------------------------
    def capture(self) -> Observation:
        """One wrist image with the camera pose from the joints read around it."""
        q_before = self.joint_positions()
        rgb, timestamp = self.camera.capture()
        q_after = self.joint_positions()
        moved = float(np.abs(wrap_near(q_after, q_before, self.kin.continuous) - q_before).max())
        if moved > CAPTURE_MOTION_TOL_RAD:
            raise GraspViewError(
                f"the arm moved {math.degrees(moved):.2f} deg during the capture: the camera pose "
                "is unknown"
            )
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise GraspViewError(
                f"the camera returned {rgb.dtype} {rgb.shape}, not (H, W, 3) uint8"
            )
        if tuple(rgb.shape[:2]) != tuple(self.image_hw):
            raise GraspViewError(
                f"the camera returned {rgb.shape[1]}x{rgb.shape[0]} images; its intrinsics are "
                f"for {self.image_hw[1]}x{self.image_hw[0]}"
            )
        T_base_cam = self.kin.fk(q_after, "ee") @ self.cell.T_ee_cam
        return Observation(rgb=rgb, K=self.K, T_base_cam=T_base_cam, timestamp=float(timestamp))


__all__ = [
    "KORTEX_HINT",
    "ActionOutcome",
    "DriverError",
    "Gen3Kinematics",
    "KinovaRobot",
    "KortexSession",
    "MissingDriverError",
    "import_kortex",
    "interpolate_pose",
    "kortex_deg_to_rad",
    "kortex_euler_to_matrix",
    "kortex_pose_to_matrix",
    "matrix_to_kortex_euler",
    "matrix_to_kortex_pose",
    "rad_to_kortex_deg",
    "wrap_near",
]
