"""``KinovaRobot``: the :class:`~graspview.robots.base.Robot` protocol on a Kinova Gen3 (Kortex).

Layers, from the driver up:

- :class:`~graspview.robots.kortex.KortexSession` (:mod:`graspview.robots.kortex`) is the only code
  that touches Kinova's Python API (``kortex_api``): transport, session, actions and feedback.
- :class:`~graspview.robots.kinematics.Gen3Kinematics` is GraspView's own model of the arm (the
  Gen3 of :mod:`graspview.hardware.gen3`, built from Kinova's published URDF offsets + the 2F-85,
  on an empty table): forward kinematics, DLS IK, self- and table-collision. Every ``check_*`` is
  answered with it (and, with ``ik = "kortex"``, the arm's IK service, whose answer is verified on
  the model), so a check never moves the arm.
- :class:`~graspview.robots.safety.SafetyEnvelope` approves each motion (workspace, joint and speed
  limits, the gripper's path against the global scene cloud) before the session sends anything.
- :class:`KinovaRobot` ties them together with the wrist :class:`~graspview.cameras.Camera`.

Faults: an ``ACTION_ABORT``, a missing ``ACTION_END`` within the timeout, a driver error or an arm
that reports ``ARMSTATE_IN_FAULT`` ends the motion with ``MotionStatus.FAULT`` and the reason, sends
``Stop`` (``ApplyEmergencyStop`` when ``Stop`` fails or the arm still moves), and *latches*: every
later motion is refused with ``FAULT`` until :meth:`KinovaRobot.clear_faults` is called by a person
who has looked at the arm.

Conventions: those of the Kortex API (:mod:`graspview.robots.kortex`), verified at connect time
(see :meth:`KinovaRobot.verify`). Joint targets are sent in [0, 360) with continuous joints chosen
within 180 deg of where they are, and the envelope checks that shortest path: this assumes the
controller turns continuous joints the short way (untested on an arm; the joints reached are
verified after every motion).

Nothing here was run against an arm: it is tested against a recording fake of the Kortex API only.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.geometry.se3 import inv_pose, make_pose, rotation_angle
from graspview.robots.base import GripperState, MotionResult, MotionStatus, Observation
from graspview.robots.kinematics import Gen3Kinematics, wrap_near
from graspview.robots.kortex import (
    DriverError,
    KortexSession,
    kortex_deg_to_rad,
    kortex_euler_to_matrix,
    kortex_pose_to_matrix,
    matrix_to_kortex_pose,
    rad_to_kortex_deg,
)
from graspview.robots.safety import ApprovedMotion, SafetyEnvelope, SafetyLimits

if TYPE_CHECKING:
    from graspview.cameras import Camera
    from graspview.cell import CellConfig
    from graspview.hardware.gripper import SupportPlane

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

IK_VERIFY_POSITION_M = 0.002  # a Kortex IK answer must land this close on GraspView's model
IK_VERIFY_ROTATION_RAD = math.radians(0.5)
FK_AGREEMENT_POSITION_M = 0.005  # Kortex FK vs GraspView FK at connect time
FK_AGREEMENT_ROTATION_RAD = math.radians(1.0)
REACHED_JOINT_TOL_RAD = math.radians(1.0)
REACHED_TCP_TOL_M = 0.005
STILL_JOINT_SPEED_DEG_S = 0.5  # the arm counts as stopped below this on every joint
CAPTURE_MOTION_TOL_RAD = math.radians(0.2)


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


__all__ = ["KinovaRobot", "interpolate_pose"]
