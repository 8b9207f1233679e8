"""The Kortex session: the only code that touches Kinova's Python API (``kortex_api``).

A room of its own so the transport can be read, faked and replaced without the robot's logic:
:class:`KortexSession` holds the TCP transport, router and session (create / close), the
``BaseClient`` and ``BaseCyclicClient`` calls (``ExecuteAction`` with ``ReachJointAngles`` /
``ReachPose``, ``OnNotificationActionTopic`` waited on for ``ACTION_END`` / ``ACTION_ABORT``,
``SendGripperCommand`` in ``GRIPPER_POSITION`` mode, ``Stop``, ``ApplyEmergencyStop``,
``ClearFaults``, ``GetArmState``, ``ComputeInverseKinematics`` / ``ComputeForwardKinematics``). It
is given its clients and the ``Base_pb2`` message module, so tests inject a recording fake with the
same names. Beside it: the Kortex conventions (angles, Euler poses) and the driver's errors.

Conventions taken from the Kortex API (verified at connect time, see
:meth:`~graspview.robots.kinova.KinovaRobot.verify`): joint angles in degrees (reported in
[0, 360)); Cartesian poses in metres with Euler angles ``theta_x, theta_y, theta_z`` in degrees,
extrinsic X-Y-Z (``R = Rz @ Ry @ Rx``), of the tool frame configured on the arm; gripper position
0 (open) .. 1 (closed). Joint targets are sent in [0, 360).

Nothing here was run against an arm: it is tested against a recording fake of the Kortex API only.
"""

from __future__ import annotations

import importlib
import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.errors import GraspViewError, MissingExtraError
from graspview.geometry.se3 import make_pose, rot_x, rot_y, rot_z

if TYPE_CHECKING:
    from graspview.cell import RobotConfig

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


__all__ = [
    "KORTEX_HINT",
    "ActionOutcome",
    "DriverError",
    "KortexSession",
    "MissingDriverError",
    "import_kortex",
    "kortex_deg_to_rad",
    "kortex_euler_to_matrix",
    "kortex_pose_to_matrix",
    "matrix_to_kortex_euler",
    "matrix_to_kortex_pose",
    "rad_to_kortex_deg",
]
