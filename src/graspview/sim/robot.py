"""``SimRobot``: the :class:`~graspview.robots.base.Robot` protocol over a MuJoCo ``SimWorld``.

Perception moves (``move_camera_to``) are kinematic: IK, joint limits, workspace and a collision
check at the solution, then a teleport. Grasp moves (``move_tcp_to``) and the gripper are physical:
servo targets are stepped through the simulation along an interpolated joint path (or, with
``linear=True``, along IK solutions of a straight Cartesian line), so contacts push back and a
motion that stops short of its goal returns ``BLOCKED``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import check_pose, make_pose
from graspview.hardware.gen3 import CONTINUOUS_LIMIT, EE_SITE, HOME_Q, T_EE_TCP
from graspview.robots.base import GripperState, GroundTruth, MotionResult, MotionStatus, Observation
from graspview.robots.ik import DLSIK, IKResult, rotation_error
from graspview.robots.kinematics import ArmContacts

if TYPE_CHECKING:
    from graspview.hardware.gripper import SupportPlane
    from graspview.sim.sensors import D455DepthModel
    from graspview.sim.world import SimWorld

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box in the base frame (metres) that a commanded point must stay inside."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def contains(self, p: NDArray[np.float64]) -> bool:
        return bool(np.all(p >= np.array(self.lower)) and np.all(p <= np.array(self.upper)))


# In front of and beside the arm, above the table top (z = 0), within the Gen3's ~0.9 m reach.
TCP_WORKSPACE = Workspace((0.10, -0.70, 0.0), (1.00, 0.70, 1.00))
CAMERA_WORKSPACE = Workspace((-0.10, -0.80, 0.03), (1.05, 0.80, 1.20))

JOINT_SPEED_RAD_S = 0.9  # below the Gen3's 1.39 / 1.22 rad/s joint limits (user guide)
LINEAR_SPEED_M_S = 0.15
CONTROL_SUBSTEPS = 5  # physics steps per servo-target update (10 ms at 2 ms steps)
BLOCKED_TOL_M = 0.01
PAD_HALF_THICKNESS_M = 0.004  # Menagerie 2F-85 pad box half-size across the gap
MAX_WAYPOINT_JUMP_RAD = 0.35
PATH_CHECK_STEP_RAD = 0.03  # joint-path collision sampling (the gripper moves < 3 cm per sample)
PATH_CLEARANCE_M = 0.01  # transit paths keep this distance from the scene (servo lag, sampling)
PATH_TAPER_RAD = 0.15  # a linear-path IK branch flip is refused rather than executed
# A perception pose keeps the arm this far from the table and the cloud: no reason to touch
# anything while looking, and a parked gripper a few millimetres above the table leaves no joint
# path out that keeps PATH_CLEARANCE_M.
CAMERA_CLEARANCE_M = 0.02
ESCAPE_LIFT_M = 0.12  # first leg of a joint path out of a pose close to the scene: TCP straight up
COLLISION_MODELS = ("truth", "cloud")
# Cloud checks (collision_model="cloud"), as the real cell's safety envelope does them: the open
# gripper's boxes against the latest fused cloud. Points near what the gripper holds move with it.
HELD_OBJECT_RADIUS_M = 0.12
# Before any cloud is known, only this short a TCP move is allowed (the mvs stereo partner view).
UNMAPPED_MOTION_M = 0.06
CLOUD_SUPPORT_POINTS = 3  # a lone stray point is not an obstacle


def _interp_pose(T0: FloatArray, T1: FloatArray, s: float) -> FloatArray:
    import mujoco

    w = rotation_error(T1[:3, :3], T0[:3, :3])  # R1 = exp(w) R0
    quat = np.empty(4)
    mujoco.mju_axisAngle2Quat(quat, w / (np.linalg.norm(w) + 1e-300), s * float(np.linalg.norm(w)))
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, quat)
    return make_pose(R.reshape(3, 3) @ T0[:3, :3], (1 - s) * T0[:3, 3] + s * T1[:3, 3])


class SimRobot:
    """Simulated Gen3 + 2F-85 + wrist RGB camera. See the module docstring.

    ``depth_sensor``: attach a depth sensor model (e.g. ``D455DepthModel()``) to get
    ``Observation.depth``; without one, observations are RGB-only. ``with_truth`` attaches the
    simulator's :class:`GroundTruth` (true depth, segmentation) to every observation.

    ``collision_model``: what motions are checked against. ``"truth"``: the simulator's scene, the
    exact geometry of every object (tools that need it: the physics bench, calibration captures).
    ``"cloud"``: what a real robot knows: its own links, the table it is mounted at, and the latest
    fused scene cloud given by :meth:`set_scene_cloud` (the gripper's boxes against it, as the real
    cell's safety envelope does). Physics then judges what the cloud missed: a grasp move that hits
    an unseen object is pushed back (``BLOCKED``); a kinematic perception move whose goal would put
    the arm inside an object is refused as ``BLOCKED`` without moving.
    """

    def __init__(
        self,
        world: SimWorld,
        *,
        depth_sensor: D455DepthModel | None = None,
        seed: int = 0,
        with_truth: bool = True,
        tcp_workspace: Workspace = TCP_WORKSPACE,
        camera_workspace: Workspace = CAMERA_WORKSPACE,
        ik_restarts: int = 6,
        collision_model: str = "truth",
    ) -> None:
        self.world = world
        self.depth_sensor = depth_sensor
        self.with_truth = with_truth
        self.tcp_workspace = tcp_workspace
        self.camera_workspace = camera_workspace
        self.ik_restarts = ik_restarts
        if collision_model not in COLLISION_MODELS:
            raise ValueError(
                f"collision_model must be one of {COLLISION_MODELS}, got {collision_model!r}"
            )
        self.collision_model = collision_model
        self._scene_cloud: FloatArray | None = None
        self._held_at: FloatArray | None = None  # TCP position where the gripper closed on sth
        self.rng = np.random.default_rng(seed)
        self._sensor_rng = np.random.default_rng(seed + 1)
        self.home_q = np.array(HOME_Q)
        continuous = np.isclose(world.arm_upper, CONTINUOUS_LIMIT)
        self.ik = DLSIK(
            world.model, world.arm_joint_ids, world.arm_lower, world.arm_upper, continuous
        )
        import mujoco

        self._check_data = mujoco.MjData(world.model)  # scratch state for collision checks
        self.last_ik: IKResult | None = None
        self.contacts = ArmContacts(world.model, world.geom_is_robot, world.body_is_gripper)

    # --- protocol properties -------------------------------------------------------------------
    @property
    def name(self) -> str:
        return "gen3-2f85-sim"

    @property
    def K(self) -> FloatArray:
        return self.world.camera.K

    @property
    def image_hw(self) -> tuple[int, int]:
        return self.world.camera.height, self.world.camera.width

    @property
    def T_ee_cam(self) -> FloatArray:
        return self.world.camera.T_ee_cam_array

    @property
    def T_ee_tcp(self) -> FloatArray:
        return T_EE_TCP.copy()

    # --- state ----------------------------------------------------------------------------------
    def joint_positions(self) -> FloatArray:
        return self.world.arm_q()

    def set_joint_positions(self, q: NDArray[np.float64]) -> None:
        """Teleport the arm (sim only). Raises ``ValueError`` outside the joint limits."""
        q = np.asarray(q, dtype=np.float64).reshape(7)
        if np.any(q < self.world.arm_lower - 1e-9) or np.any(q > self.world.arm_upper + 1e-9):
            raise ValueError(f"joint positions {np.round(q, 3).tolist()} violate the joint limits")
        self.world.set_arm_q(q)

    def home(self) -> None:
        self.world.set_arm_q(self.home_q)

    def T_base_ee(self) -> FloatArray:
        return self.world.site_pose(self.world.model.site(EE_SITE).id)

    def T_base_cam(self) -> FloatArray:
        return self.T_base_ee() @ self.T_ee_cam

    def T_base_tcp(self) -> FloatArray:
        return self.world.site_pose(self.world.tcp_site_id)

    def fk(self, q: NDArray[np.float64], frame: str = "tcp") -> FloatArray:
        """Forward kinematics of ``frame`` ("tcp" or "cam") at ``q`` without moving the arm."""
        site = {"tcp": self.world.tcp_site_id, "cam": self.world.cam_site_id}[frame]
        return self.ik.forward(np.asarray(q, dtype=np.float64), site)

    # --- feasibility ------------------------------------------------------------------------------
    def solve_ik(self, T_goal: NDArray[np.float64], frame: str = "tcp") -> IKResult:
        site = {"tcp": self.world.tcp_site_id, "cam": self.world.cam_site_id}[frame]
        res = self.ik.solve(
            np.asarray(T_goal, dtype=np.float64),
            site,
            self.joint_positions(),
            extra_seeds=(self.home_q,),
            restarts=self.ik_restarts,
            rng=self.rng,
        )
        self.last_ik = res
        return res

    def collisions_at(
        self,
        q: NDArray[np.float64],
        *,
        ignore_objects: Sequence[str] = (),
        clearance_m: float = 0.0,
    ) -> list[str]:
        """Names of the collisions the robot would be in at arm configuration ``q`` (scene as now,
        gripper as now): robot geoms closer than ``clearance_m`` (0: penetrating) to the scene or
        to non-adjacent robot links. Contacts of the gripper with ``ignore_objects`` are allowed."""
        import mujoco

        w, m, d = self.world, self.world.model, self._check_data
        d.qpos[:] = w.data.qpos
        d.qpos[w.arm_qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        if clearance_m > 0:
            # WHY: a margin makes MuJoCo report near-contacts; restored at once (same model).
            saved = m.geom_margin.copy()
            m.geom_margin[w.geom_is_robot] = clearance_m
            try:
                mujoco.mj_collision(m, d)
            finally:
                m.geom_margin[:] = saved
        else:
            mujoco.mj_collision(m, d)
        n = d.ncon
        hits: list[str] = []
        if self.collision_model == "cloud":
            cloud_hit = self._cloud_hit(q, max(clearance_m, 0.001))
            if cloud_hit:
                hits.append(cloud_hit)
        if n == 0:
            return hits
        ignored = {w.object_index[o] for o in ignore_objects}
        return hits + self.contacts.hits(
            d, clearance_m, lambda rg, other: self._allowed_contact(rg, other, ignored)
        )

    def _allowed_contact(self, rg: int, other: int, ignored: set[int]) -> bool:
        """Whether robot geom ``rg`` may touch scene geom ``other`` (``ignored``: object ids)."""
        w, m = self.world, self.world.model
        obj = int(w.geom_object[other])
        if obj >= 0 and self.collision_model == "cloud":
            return True  # objects are known only through the cloud
        return bool(obj >= 0 and obj in ignored and w.body_is_gripper[m.geom_bodyid[rg]])

    def held_objects(self) -> tuple[str, ...]:
        """Objects touched by both fingers right now."""
        out = []
        for info in self.world.objects:
            left, right = self.world.finger_contacts(info.name)
            if left and right:
                out.append(info.name)
        return tuple(out)

    # --- what the robot knows of the scene (collision_model="cloud") ----------------------------
    def set_scene_cloud(
        self, points_base: NDArray[np.float64] | None, support: SupportPlane | None = None
    ) -> None:
        """The latest fused scene cloud (N, 3) in the base frame, metres (``None`` forgets it).

        ``support``: the plane the scene stands on; its own noisy points are left out (the robot
        knows its table as geometry). Thinned to 4 mm voxels: the gripper's boxes are centimetres
        wide, and the check runs on every sample of every joint path.
        """
        if points_base is None:
            self._scene_cloud = None
            return
        from graspview.grasping.antipodal import voxel_downsample

        pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if support is not None:
            pts = support.obstacles(pts)

        self._scene_cloud = np.ascontiguousarray(voxel_downsample(pts, 0.004))

    def _cloud_obstacles(self) -> FloatArray | None:
        cloud = self._scene_cloud
        if cloud is None or self._held_at is None or not len(cloud):
            return cloud
        far = np.sum((cloud - self._held_at) ** 2, axis=1) > HELD_OBJECT_RADIUS_M**2
        return cloud[far]

    def _cloud_hit(self, q: NDArray[np.float64], margin: float) -> str | None:
        """The open gripper at configuration ``q`` against the scene cloud."""
        from graspview.hardware.gripper import gripper_collisions

        cloud = self._cloud_obstacles()
        if cloud is None or not len(cloud):
            return None
        hit = gripper_collisions(
            self.fk(q, "tcp"), cloud, margin=margin, min_points=CLOUD_SUPPORT_POINTS
        )
        return "gripper / scene cloud" if bool(hit[0]) else None

    def _check(
        self, T: NDArray[np.float64], frame: str, ignore_objects: Sequence[str] = ()
    ) -> MotionResult:
        try:
            T = check_pose(T, f"T_base_{frame}")
        except ValueError as exc:
            return MotionResult(MotionStatus.INVALID_POSE, str(exc))
        ws = self.tcp_workspace if frame == "tcp" else self.camera_workspace
        p = T[:3, 3]
        if not ws.contains(p):
            return MotionResult(
                MotionStatus.OUT_OF_WORKSPACE,
                f"{frame} position {np.round(p, 3).tolist()} is outside the workspace box "
                f"{ws.lower} - {ws.upper}",
            )
        res = self.solve_ik(T, frame)
        if not res.success:
            return MotionResult(
                MotionStatus.IK_FAILED,
                f"no IK solution within joint limits for the {frame} pose (best residual "
                f"{res.position_error_m * 1000:.1f} mm, {math.degrees(res.rotation_error_rad):.1f} "
                f"deg after {res.restarts + 1} seeds)",
                res.q,
            )
        w = self.world
        if np.any(res.q < w.arm_lower - 1e-9) or np.any(res.q > w.arm_upper + 1e-9):
            return MotionResult(
                MotionStatus.JOINT_LIMITS, "IK solution violates joint limits", res.q
            )
        if self.collision_model == "cloud" and self._scene_cloud is None:
            travel = float(np.linalg.norm(self.fk(res.q, "tcp")[:3, 3] - self.T_base_tcp()[:3, 3]))
            if travel > UNMAPPED_MOTION_M:
                return MotionResult(
                    MotionStatus.COLLISION,
                    f"no scene cloud is known yet: a {travel * 1000:.0f} mm move is refused "
                    f"(up to {UNMAPPED_MOTION_M * 1000:.0f} mm is allowed before the first cloud)",
                    res.q,
                )
        hits = self.collisions_at(
            res.q,
            ignore_objects=(*self.held_objects(), *ignore_objects),
            clearance_m=CAMERA_CLEARANCE_M if frame == "cam" else 0.0,
        )
        if hits:
            return MotionResult(
                MotionStatus.COLLISION,
                "collision at the IK solution: " + "; ".join(hits[:4]),
                res.q,
            )
        return MotionResult(MotionStatus.OK, "", res.q)

    def check_camera_pose(self, T_base_cam: NDArray[np.float64]) -> MotionResult:
        return self._check(T_base_cam, "cam")

    def check_tcp_pose(
        self, T_base_tcp: NDArray[np.float64], *, ignore_objects: Sequence[str] = ()
    ) -> MotionResult:
        """IK + limits + workspace + collision at the solution. Gripper contacts with
        ``ignore_objects`` (and with whatever it holds now) are allowed."""
        return self._check(T_base_tcp, "tcp", ignore_objects)

    # --- motion -----------------------------------------------------------------------------------
    def move_camera_to(self, T_base_cam: NDArray[np.float64]) -> MotionResult:
        """Kinematic perception move: checked, then teleported (objects are not disturbed)."""
        res = self.check_camera_pose(T_base_cam)
        if res.ok and res.q is not None:
            if self.collision_model == "cloud":
                unseen = self._truth_object_contacts(res.q)
                if unseen:
                    return MotionResult(
                        MotionStatus.BLOCKED,
                        "the arm would hit an object the fused cloud does not show ("
                        + "; ".join(unseen[:3])
                        + "); stopped before moving",
                        res.q,
                    )
            self.world.set_arm_q(res.q)
        return res

    def _truth_object_contacts(self, q: NDArray[np.float64]) -> list[str]:
        """Robot-object penetrations at ``q`` in the true scene (what physics would meet)."""
        saved = self.collision_model
        self.collision_model = "truth"
        try:
            hits = self.collisions_at(q, ignore_objects=self.held_objects())
        finally:
            self.collision_model = saved
        return [h for h in hits if not h.startswith("self:")]

    def plan_joint_path(self, q_goal: NDArray[np.float64]) -> list[FloatArray] | None:
        """A collision-free joint path from the current configuration to ``q_goal``: the straight
        joint-space line, else via home (high above the table), else via home and a point 20 cm
        above the goal TCP. Segments are checked every ``PATH_CHECK_STEP_RAD``. ``None``: none."""
        q0 = self.joint_positions()
        q_goal = np.asarray(q_goal, dtype=np.float64)
        held = self.held_objects()
        candidates: list[list[FloatArray]] = [[q0, q_goal], [q0, self.home_q, q_goal]]
        # Out of a pose close to the scene (a low grasp view, a failed grasp): up first.
        T_up = self.fk(q0, "tcp")
        T_up[2, 3] += ESCAPE_LIFT_M
        up = self.ik.solve(T_up, self.world.tcp_site_id, q0, restarts=0)
        if up.success and np.abs(up.q - q0).max() <= 1.0:
            candidates.append([q0, up.q, self.home_q, q_goal])
        T_above = self.fk(q_goal, "tcp")
        T_above[2, 3] += 0.20
        ik = self.ik.solve(T_above, self.world.tcp_site_id, q_goal, restarts=0)
        if ik.success:
            candidates.append([q0, self.home_q, ik.q, q_goal])
            if up.success and np.abs(up.q - q0).max() <= 1.0:
                candidates.append([q0, up.q, self.home_q, ik.q, q_goal])
        for path in candidates:
            if all(self._segment_free(a, b, held) for a, b in itertools.pairwise(path)):
                return path
        return None

    def _segment_free(self, qa: FloatArray, qb: FloatArray, held: Sequence[str]) -> bool:
        span = float(np.abs(qb - qa).max())
        n = max(1, math.ceil(span / PATH_CHECK_STEP_RAD))
        for i in range(1, n + 1):
            s = i / n
            # The clearance tapers to 0 at both ends: start and goal may be close to the scene by
            # design (a pre-grasp above the table); the goal pose was checked already.
            taper = min(1.0, min(s, 1.0 - s) * span / PATH_TAPER_RAD)
            hits = self.collisions_at(
                qa + (qb - qa) * s, ignore_objects=held, clearance_m=PATH_CLEARANCE_M * taper
            )
            if hits:
                return False
        return True

    def move_joints(self, q_goal: NDArray[np.float64]) -> MotionResult:
        """Physical joint-space move to ``q_goal`` along a collision-checked path."""
        path = self.plan_joint_path(q_goal)
        if path is None:
            return MotionResult(
                MotionStatus.COLLISION, "no collision-free joint path found", q_goal
            )
        return self._execute(path, None)

    def move_tcp_to(self, T_base_tcp: NDArray[np.float64], *, linear: bool = False) -> MotionResult:
        """Physical move of the TCP. ``linear``: straight Cartesian line (approach, lift); otherwise
        a collision-checked joint-space path (see :meth:`plan_joint_path`)."""
        res = self.check_tcp_pose(T_base_tcp)
        if not res.ok or res.q is None:
            return res
        T_goal = np.asarray(T_base_tcp, dtype=np.float64)
        q0 = self.joint_positions()
        if not linear:
            path = self.plan_joint_path(res.q)
            if path is None:
                return MotionResult(
                    MotionStatus.COLLISION, "no collision-free joint path to the goal", res.q
                )
            return self._execute(path, T_goal)
        T0 = self.T_base_tcp()
        dist = float(np.linalg.norm(T_goal[:3, 3] - T0[:3, 3]))
        ang = float(np.linalg.norm(rotation_error(T_goal[:3, :3], T0[:3, :3])))
        n = max(2, math.ceil(max(dist / 0.01, ang / 0.05)))
        path = [q0]
        for i in range(1, n + 1):
            Ti = _interp_pose(T0, T_goal, i / n)
            ik = self.ik.solve(Ti, self.world.tcp_site_id, path[-1], restarts=0)
            if not ik.success or np.abs(ik.q - path[-1]).max() > MAX_WAYPOINT_JUMP_RAD:
                return MotionResult(
                    MotionStatus.IK_FAILED,
                    f"straight-line path has no continuous IK solution at {i}/{n}",
                    ik.q,
                )
            path.append(ik.q)
        return self._execute(path, T_goal, linear_m=dist)

    def _execute(
        self, path: list[FloatArray], T_goal: FloatArray | None, *, linear_m: float = 0.0
    ) -> MotionResult:
        w = self.world
        dt = w.model.opt.timestep * CONTROL_SUBSTEPS
        seg_dq = [float(np.abs(b - a).max()) for a, b in itertools.pairwise(path)]
        total = max(sum(seg_dq) / JOINT_SPEED_RAD_S, linear_m / LINEAR_SPEED_M_S, 0.05)
        cum = np.concatenate([[0.0], np.cumsum(np.maximum(seg_dq, 1e-12))])
        s_knots = cum / cum[-1]
        Q = np.array(path)
        n_ctrl = math.ceil(total / dt)
        for k in range(1, n_ctrl + 1):
            s = _smoothstep(k / n_ctrl)
            w.data.ctrl[w.arm_actuator_ids] = _interp_path(Q, s_knots, s)
            w.step(CONTROL_SUBSTEPS)
        q_goal = Q[-1]
        for _ in range(int(0.5 / dt)):  # let the servos converge (or stay blocked)
            if np.abs(self.joint_positions() - q_goal).max() < 2e-3:
                break
            w.step(CONTROL_SUBSTEPS)
        if T_goal is None:
            err_q = float(np.abs(self.joint_positions() - q_goal).max())
            if err_q > 0.02:
                return MotionResult(MotionStatus.BLOCKED, f"stopped {err_q:.3f} rad short", q_goal)
            return MotionResult(MotionStatus.OK, "", q_goal)
        err = float(np.linalg.norm(self.T_base_tcp()[:3, 3] - T_goal[:3, 3]))
        if err > BLOCKED_TOL_M:
            return MotionResult(
                MotionStatus.BLOCKED, f"TCP stopped {err * 1000:.0f} mm short of its goal", q_goal
            )
        return MotionResult(MotionStatus.OK, "", q_goal)

    def hold(self, duration_s: float) -> None:
        """Keep the current servo targets for ``duration_s`` of simulated time."""
        self.world.step(round(duration_s / self.world.model.opt.timestep))

    # --- gripper ----------------------------------------------------------------------------------
    def gripper_width(self) -> float:
        """Distance between the two pad faces (metres), measured along the TCP x axis."""
        w = self.world
        x_axis = self.T_base_tcp()[:3, 0]
        pl = w.data.geom_xpos[w.left_pad_geom_id]
        pr = w.data.geom_xpos[w.right_pad_geom_id]
        return max(0.0, float(abs(np.dot(pl - pr, x_axis))) - 2.0 * PAD_HALF_THICKNESS_M)

    def _actuate_gripper(self, ctrl: float, max_time_s: float = 1.0) -> GripperState:
        w = self.world
        w.data.ctrl[w.gripper_actuator_id] = ctrl
        steps = 0
        prev = self.gripper_width()
        dt = w.model.opt.timestep
        while steps * dt < max_time_s:
            w.step(10)
            steps += 10
            width = self.gripper_width()
            if steps * dt > 0.15 and abs(width - prev) < 2e-5:
                break
            prev = width
        holding = bool(ctrl > 0 and self.held_objects())
        if ctrl > 0 and holding and self._held_at is None:
            self._held_at = self.T_base_tcp()[:3, 3].copy()
        elif not holding:
            self._held_at = None
        return GripperState(width_m=self.gripper_width(), holding=holding)

    def open_gripper(self) -> GripperState:
        from graspview.sim.world import GRIPPER_OPEN_CTRL

        return self._actuate_gripper(GRIPPER_OPEN_CTRL)

    def close_gripper(self) -> GripperState:
        from graspview.sim.world import GRIPPER_CLOSED_CTRL

        return self._actuate_gripper(GRIPPER_CLOSED_CTRL)

    # --- sensing ----------------------------------------------------------------------------------
    def capture(self) -> Observation:
        w = self.world
        T = self.T_base_cam()
        rgb = w.render_rgb(T)
        truth = None
        if self.with_truth:
            truth = GroundTruth(
                depth=w.render_depth(T),
                segmentation=w.render_segmentation(T),
                object_names=tuple(o.name for o in w.objects),
            )
        depth = label = None
        if self.depth_sensor is not None:
            seen = w.render_depth(T, hide_transparent=self.depth_sensor.transparent_invisible)
            depth = self.depth_sensor.simulate(seen, self.K, self._sensor_rng)
            label = self.depth_sensor.label
        return Observation(
            rgb=rgb, K=self.K, T_base_cam=T, timestamp=float(w.data.time),
            depth=depth, depth_model=label, truth=truth,
        )  # fmt: skip


def _smoothstep(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


def _interp_path(Q: FloatArray, s_knots: FloatArray, s: float) -> FloatArray:
    i = int(np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(Q) - 2))
    span = s_knots[i + 1] - s_knots[i]
    a = 0.0 if span <= 0 else (s - s_knots[i]) / span
    return (1 - a) * Q[i] + a * Q[i + 1]


__all__ = ["CAMERA_WORKSPACE", "TCP_WORKSPACE", "SimRobot", "Workspace"]
