"""GraspView's own kinematics of the Gen3 + 2F-85: the model a check is answered on, never the arm.

A room of its own, between the arm's description (:mod:`graspview.hardware.gen3`, the table in
:mod:`graspview.hardware.table`) and its two users: the real driver
(:class:`~graspview.robots.kinova.KinovaRobot` asks :class:`Gen3Kinematics` for FK, IK and
self-/table-collision) and the simulated robot (:class:`~graspview.sim.robot.SimRobot` shares
:class:`ArmContacts`, the rule of which contacts of the arm are collisions). The solver itself is
:class:`~graspview.robots.ik.DLSIK`.

Joint vectors are radians in GraspView's convention (continuous joints in +-2 pi).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import check_pose, make_pose
from graspview.hardware.gen3 import (
    ARM_JOINTS,
    ARM_PREFIX,
    CAM_SITE,
    CONTINUOUS_LIMIT,
    EE_SITE,
    HOME_Q,
    TCP_SITE,
    WRIST_LINKS,
    add_gen3,
    gripper_bodies,
    robot_geoms,
)
from graspview.hardware.table import add_table
from graspview.robots.ik import DLSIK

if TYPE_CHECKING:
    import mujoco

    from graspview.robots.ik import IKResult

FloatArray = NDArray[np.float64]


def wrap_near(q: FloatArray, q_ref: FloatArray, continuous: NDArray[np.bool_]) -> FloatArray:
    """Continuous joints of ``q`` shifted by multiples of 2 pi to within pi of ``q_ref``."""
    out = np.asarray(q, dtype=np.float64).copy()
    c = continuous
    out[c] = q_ref[c] + np.mod(out[c] - q_ref[c] + np.pi, 2.0 * np.pi) - np.pi
    return out


def geom_name(m: Any, g: int) -> str:
    """Geom ``g``'s name, or its body's name and index when the geom has none."""
    import mujoco

    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
    if name:
        return name
    body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
    return f"{body}[geom {g}]"


class ArmContacts:
    """Which contacts of a compiled model holding the Gen3 + 2F-85 are the robot's collisions.

    ``geom_is_robot`` (per geom) and ``body_is_gripper`` (per body) mark the robot's parts.
    """

    def __init__(
        self, model: Any, geom_is_robot: NDArray[np.bool_], body_is_gripper: NDArray[np.bool_]
    ) -> None:
        self.model = model
        self.geom_is_robot = geom_is_robot
        self.body_is_gripper = body_is_gripper
        self.wrist_body_ids = {model.body(f"{ARM_PREFIX}{n}").id for n in WRIST_LINKS}

    def is_self_collision(self, g1: int, g2: int) -> bool:
        """Whether a contact between robot geoms ``g1`` and ``g2`` is a self-collision."""
        m = self.model
        b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
        grip1, grip2 = bool(self.body_is_gripper[b1]), bool(self.body_is_gripper[b2])
        if grip1 and grip2:
            return False  # the gripper's own linkage touches itself by design
        if grip1 or grip2:
            arm_body = b2 if grip1 else b1
            # The gripper is mounted on the bracelet and sits against the wrist links.
            return arm_body not in self.wrist_body_ids
        return True

    def hits(
        self,
        data: Any,
        clearance_m: float = 0.0,
        allowed: Callable[[int, int], bool] | None = None,
    ) -> list[str]:
        """Names of the robot's collisions among ``data``'s contacts (after ``mj_collision``).

        Robot geoms closer than ``clearance_m`` (0: penetrating) to the scene, or penetrating
        non-adjacent robot links. ``allowed(robot_geom, scene_geom)`` exempts a scene contact.
        """
        m = self.model
        n = data.ncon
        hits: list[str] = []
        if n == 0:
            return hits
        geoms = data.contact.geom[:n]
        dist = data.contact.dist[:n]
        for k in range(n):
            g1, g2 = int(geoms[k, 0]), int(geoms[k, 1])
            r1, r2 = bool(self.geom_is_robot[g1]), bool(self.geom_is_robot[g2])
            if not (r1 or r2) or dist[k] > clearance_m - 1e-4:
                continue
            if r1 and r2:
                if dist[k] > -1e-4:
                    continue  # clearance applies to the scene, not between the robot's own links
                if self.is_self_collision(g1, g2):
                    hits.append(f"self: {geom_name(m, g1)} / {geom_name(m, g2)}")
                continue
            rg, other = (g1, g2) if r1 else (g2, g1)
            if allowed is not None and allowed(rg, other):
                continue
            hits.append(f"{geom_name(m, rg)} / {geom_name(m, other)}")
        return hits


def _mount_tcp(spec: mujoco.MjSpec, T_ee_tcp: FloatArray) -> None:
    """Put the TCP site at the cell's ``T_ee_tcp`` from the flange (ee) site."""
    import mujoco

    ee_site, tcp_site = spec.site(EE_SITE), spec.site(TCP_SITE)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(ee_site.quat, dtype=np.float64))
    T_flange_tcp = make_pose(R.reshape(3, 3), ee_site.pos) @ T_ee_tcp
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T_flange_tcp[:3, :3]).reshape(9))
    tcp_site.pos, tcp_site.quat = T_flange_tcp[:3, 3].tolist(), quat.tolist()


def build_arm_model(T_ee_cam: FloatArray, T_ee_tcp: FloatArray, table_z: float) -> Any:
    """The compiled Gen3 + 2F-85 with the cell's camera and TCP on an empty table at ``table_z``."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.compiler.degree = False  # every angle of the arm's description is in radians
    # The Menagerie 2F-85 asks for these contact options; a parent without them warns on attach.
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    add_table(spec, top_z=table_z)
    add_gen3(spec, T_ee_cam)
    # Edit the spec, then compile (not the compiled model: MuJoCo's collision mid-phase keeps the
    # bounding volumes computed at compile time).
    _mount_tcp(spec, T_ee_tcp)
    return spec.compile()


class Gen3Kinematics:
    """FK, IK and self/table collision of a Gen3 + 2F-85 with the cell's ``T_ee_cam``/``T_ee_tcp``.

    Built on the arm's MuJoCo description (an empty table at ``table_z``); never the live arm.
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

        T_cam = check_pose(T_ee_cam, "T_ee_cam")
        T_tcp = check_pose(T_ee_tcp, "T_ee_tcp")
        m = build_arm_model(T_cam, T_tcp, table_z)
        self.model = m
        joint_ids = np.array([m.joint(n).id for n in ARM_JOINTS])
        self.qpos_adr = m.jnt_qposadr[joint_ids].copy()
        arm_lower = m.jnt_range[joint_ids, 0].copy()
        arm_upper = m.jnt_range[joint_ids, 1].copy()
        lo = np.maximum(np.asarray(joint_lower, dtype=np.float64), arm_lower)
        hi = np.minimum(np.asarray(joint_upper, dtype=np.float64), arm_upper)
        self.lower, self.upper = lo, hi
        self.continuous = np.isclose(arm_upper, CONTINUOUS_LIMIT)
        self.ik = DLSIK(m, joint_ids, lo, hi, self.continuous)
        self.contacts = ArmContacts(m, robot_geoms(m), gripper_bodies(m))
        self._check_data = mujoco.MjData(m)  # scratch state for collision checks
        self.home_q = np.array(HOME_Q)
        self.ee_site_id = m.site(EE_SITE).id
        self.tcp_site_id = m.site(TCP_SITE).id
        self.cam_site_id = m.site(CAM_SITE).id
        self.rng = np.random.default_rng(seed)
        self.ik_restarts = ik_restarts

    def fk(self, q: NDArray[np.float64], frame: str = "tcp") -> FloatArray:
        """``T_base_<frame>`` at ``q``; frame is ``tcp``, ``cam`` or ``ee`` (the flange)."""
        q = np.asarray(q, dtype=np.float64)
        if frame == "ee":
            return self.ik.forward(q, self.ee_site_id)
        site = {"tcp": self.tcp_site_id, "cam": self.cam_site_id}[frame]
        return self.ik.forward(np.asarray(q, dtype=np.float64), site)

    def solve(
        self, T_goal: NDArray[np.float64], frame: str, q_seed: NDArray[np.float64]
    ) -> IKResult:
        site = {"tcp": self.tcp_site_id, "cam": self.cam_site_id}[frame]
        return self.ik.solve(
            np.asarray(T_goal, dtype=np.float64),
            site,
            np.asarray(q_seed, dtype=np.float64),
            extra_seeds=(self.home_q,),
            restarts=self.ik_restarts,
            rng=self.rng,
        )

    def solve_near(self, T_goal: NDArray[np.float64], q_seed: NDArray[np.float64]) -> IKResult:
        """TCP IK from ``q_seed`` only (no restarts): straight-line path sampling."""
        return self.ik.solve(
            np.asarray(T_goal, dtype=np.float64), self.tcp_site_id, q_seed, restarts=0
        )

    def collisions_at(self, q: NDArray[np.float64]) -> list[str]:
        """Self- and table/floor-collisions of the model at ``q`` (gripper open)."""
        import mujoco

        m, d = self.model, self._check_data
        d.qpos[:] = m.qpos0
        d.qpos[self.qpos_adr] = np.asarray(q, dtype=np.float64)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        return self.contacts.hits(d)


__all__ = ["ArmContacts", "Gen3Kinematics", "build_arm_model", "geom_name", "wrap_near"]
