"""The simulated workcell: Kinova Gen3 + Robotiq 2F-85 + wrist camera + table, built with MjSpec.

Public API (kept stable for the object library and the scene generator)::

    cfg = CameraConfig()                       # 640x480, D455-colour-like, T_ee_cam mount
    world = build_world(placements, camera=cfg, textured=True, seed=0)
    world.model, world.data                    # mujoco.MjModel / MjData (the live simulation)
    world.objects                              # tuple[ObjectInfo, ...], index = segmentation id
    world.settle(max_time_s=2.0, tol=1e-3)     # step physics until objects rest
    world.object_pose(name) -> T_base_obj      # 4x4, body frame of the object
    world.render_rgb(T_base_cam)               # (H, W, 3) uint8
    world.render_depth(T_base_cam, hide_transparent=False)  # (H, W) float32 m, z-depth, 0 = none
    world.render_segmentation(T_base_cam, only=None)  # (H, W) int32 object index, -1 elsewhere
    world.set_arm_q(q) / world.arm_q()         # kinematic arm state (7,) radians

Frames: the MuJoCo world frame *is* the robot ``base`` frame (DESIGN.md). The table top is the
plane ``z = TABLE_TOP_Z`` (= 0: the arm stands on the table), the table spans ``TABLE_X`` x
``TABLE_Y`` (:mod:`graspview.hardware.table`); objects go in front of the robot (x > 0.25 m).
Camera poses are OpenCV optical frames (x right, y down, z forward); conversion to MuJoCo's OpenGL
camera happens only inside this module.

The arm (Gen3 + 2F-85 + camera mount, its names, ``HOME_Q`` and ``T_EE_TCP``) is described in
:mod:`graspview.hardware.gen3` and the table's footprint in :mod:`graspview.hardware.table`, both
shared with the real driver's kinematics model; this module adds them to its scene.

Geom groups follow :mod:`graspview.sim.types`; group 3 (collision-only) is never rendered.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.camera import intrinsics_from_fov
from graspview.geometry.se3 import check_pose, gl_from_cam, make_pose
from graspview.hardware.gen3 import (
    ARM_JOINTS,
    ARM_PREFIX,
    CAM_SITE,
    FLANGE_BODY,
    GRIPPER_ACTUATOR,
    GRIPPER_PREFIX,
    HOME_Q,
    LEFT_FINGER_BODIES,
    RIGHT_FINGER_BODIES,
    TCP_SITE,
    add_gen3,
    bracelet_T_cam,
    gripper_bodies,
    quat_from_matrix,
    robot_geoms,
)
from graspview.hardware.table import add_table
from graspview.sim.types import (
    GROUP_COLLISION,
    GROUP_ROBOT,
    GROUP_STATIC,
    GROUP_TRANSPARENT,
    ObjectInfo,
    ObjectPlacement,
)

if TYPE_CHECKING:
    import mujoco

FloatArray = NDArray[np.float64]

# --- workcell layout (metres, base frame) -------------------------------------------------------
TABLE_TOP_Z = 0.0
TIMESTEP_S = 0.002

# --- naming -------------------------------------------------------------------------------------
WRIST_CAMERA = f"{ARM_PREFIX}wrist_camera"  # the MuJoCo (OpenGL) camera rigidly on the flange
RENDER_CAMERA = "render_camera"  # world camera moved to any pose before each render
GRIPPER_OPEN_CTRL = 0.0
GRIPPER_CLOSED_CTRL = 255.0
GRIPPER_MAX_WIDTH_M = 0.085

_HIDDEN_GROUP = 5  # geoms moved here are skipped by every render


@dataclass(frozen=True)
class CameraConfig:
    """Wrist RGB camera: image size, vertical field of view and the flange mount ``T_ee_cam``.

    Default: 640x480 with a 65 deg vertical FOV, the RealSense D455 colour imager's vertical FOV
    (Intel datasheet: 90 x 65 deg at 16:9); at 4:3 the horizontal FOV is then 80.7 deg (use e.g.
    848x480 for the full 90 deg). The camera sits 0.07 m off the tool axis on the flange's -y side,
    0.03 m above the flange face, optical axis parallel to the approach axis, image x = flange x,
    so the open fingers appear at the bottom edge of the image and the TCP axis is in view.
    """

    width: int = 640
    height: int = 480
    fovy_deg: float = 65.0
    T_ee_cam: tuple[tuple[float, ...], ...] = (
        (1.0, 0.0, 0.0, 0.0),
        (0.0, 1.0, 0.0, -0.07),
        (0.0, 0.0, 1.0, 0.03),
        (0.0, 0.0, 0.0, 1.0),
    )

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width}x{self.height}")
        if not 10.0 < self.fovy_deg < 150.0:
            raise ValueError(f"fovy_deg must be in (10, 150), got {self.fovy_deg}")
        check_pose(np.asarray(self.T_ee_cam), "T_ee_cam")

    @property
    def K(self) -> FloatArray:
        return intrinsics_from_fov(self.width, self.height, self.fovy_deg)

    @property
    def T_ee_cam_array(self) -> FloatArray:
        return np.array(self.T_ee_cam, dtype=np.float64)


def _add_table(spec: mujoco.MjSpec, textured: bool) -> None:
    """The table (checker-textured or plain) and the floor, the table's top at ``TABLE_TOP_Z``."""
    import mujoco

    if textured:
        spec.add_texture(
            name="table_tex",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            mark=mujoco.mjtMark.mjMARK_RANDOM,
            random=0.08,
            rgb1=[0.62, 0.50, 0.36],
            rgb2=[0.55, 0.43, 0.30],
            markrgb=[0.35, 0.26, 0.18],
            width=512,
            height=512,
        )
        spec.add_material(name="table_mat", textures=["", "table_tex"], texrepeat=[6, 6])
        add_table(
            spec, top_z=TABLE_TOP_Z, group=GROUP_STATIC, rgba=(1, 1, 1, 1), material="table_mat"
        )
    else:
        add_table(spec, top_z=TABLE_TOP_Z, group=GROUP_STATIC)


def _add_wrist_camera(flange: Any, camera: CameraConfig) -> None:
    """The MuJoCo (OpenGL) camera at the wrist camera's optical frame, for renders from the arm."""
    T_brace_camgl = gl_from_cam(bracelet_T_cam(camera.T_ee_cam_array))
    flange.add_camera(
        name=WRIST_CAMERA,
        pos=T_brace_camgl[:3, 3].tolist(),
        quat=quat_from_matrix(T_brace_camgl[:3, :3]),
        fovy=camera.fovy_deg,
    )


def _new_spec(camera: CameraConfig) -> mujoco.MjSpec:
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "graspview_workcell"
    spec.compiler.degree = False  # every angle in this module is in radians
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.visual.quality.offsamples = 0  # DESIGN: multisampling off, 10x faster on llvmpipe
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = max(camera.width, 640)
    spec.visual.global_.offheight = max(camera.height, 480)
    spec.stat.extent = 2.0
    spec.stat.center = [0.4, 0.0, 0.2]
    spec.visual.map.znear = 0.005  # x extent = 1 cm near plane
    spec.visual.map.zfar = 5.0
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]
    spec.worldbody.add_light(
        name="sun", pos=[0.4, 0.0, 2.0], dir=[0.0, 0.1, -1.0],
        diffuse=[0.55, 0.55, 0.55], specular=[0.1, 0.1, 0.1], castshadow=False,
    )  # fmt: skip
    spec.worldbody.add_camera(name=RENDER_CAMERA, pos=[0, 0, 1], fovy=camera.fovy_deg)
    return spec


ObjectAdder = Callable[["mujoco.MjSpec", ObjectPlacement, np.random.Generator], ObjectInfo]


def _default_object_adder() -> ObjectAdder:
    from graspview.sim import objects  # the object library (separate module)

    return objects.add_object


def build_world(
    placements: Sequence[ObjectPlacement],
    *,
    camera: CameraConfig | None = None,
    textured: bool = True,
    seed: int = 0,
    object_adder: ObjectAdder | None = None,
    extras: Callable[[mujoco.MjSpec], None] | None = None,
) -> SimWorld:
    """Assemble table, Gen3 + 2F-85 + wrist camera and the placed objects; return the live world.

    ``object_adder(spec, placement, rng) -> ObjectInfo`` adds one object body named
    ``placement.name`` (default: :func:`graspview.sim.objects.add_object`); it receives one
    ``numpy.random.Generator`` seeded with ``seed``. The arm starts at :data:`HOME_Q`, gripper open.
    ``extras(spec)`` may add static props (e.g. a calibration board on the table) before compiling.
    """

    camera = camera or CameraConfig()
    names = [p.name for p in placements]
    if len(set(names)) != len(names):
        raise ValueError(f"object names must be unique, got {names}")
    spec = _new_spec(camera)
    _add_table(spec, textured)
    flange = add_gen3(spec, camera.T_ee_cam_array, group=GROUP_ROBOT)
    _add_wrist_camera(flange, camera)
    adder = object_adder or _default_object_adder()
    rng = np.random.default_rng(seed)
    infos = tuple(adder(spec, p, rng) for p in placements)
    if extras is not None:
        extras(spec)
    model = spec.compile()
    return SimWorld(model=model, objects=infos, camera=camera, spec=spec)


@dataclass
class SimWorld:
    """A compiled workcell and its live state; see the module docstring for the API."""

    model: Any
    objects: tuple[ObjectInfo, ...]
    camera: CameraConfig
    spec: Any = None
    data: Any = field(init=False)

    def __post_init__(self) -> None:
        import mujoco

        m = self.model
        self.data = mujoco.MjData(m)
        self.arm_joint_ids = np.array([m.joint(n).id for n in ARM_JOINTS])
        self.arm_qpos_adr = m.jnt_qposadr[self.arm_joint_ids].copy()
        self.arm_dof_adr = m.jnt_dofadr[self.arm_joint_ids].copy()
        self.arm_lower = m.jnt_range[self.arm_joint_ids, 0].copy()
        self.arm_upper = m.jnt_range[self.arm_joint_ids, 1].copy()
        self.arm_actuator_ids = np.array(
            [m.actuator(f"{ARM_PREFIX}servo_{i}").id for i in range(1, 8)]
        )
        self.gripper_actuator_id = m.actuator(GRIPPER_ACTUATOR).id
        self.flange_body_id = m.body(FLANGE_BODY).id
        self.tcp_site_id = m.site(TCP_SITE).id
        self.cam_site_id = m.site(CAM_SITE).id
        self.render_camera_id = m.camera(RENDER_CAMERA).id
        m.cam_fovy[self.render_camera_id] = self.camera.fovy_deg
        self.geom_is_robot = robot_geoms(m)
        self.body_is_gripper = gripper_bodies(m)
        # Menagerie puts its visuals in group 2 (our "object" group): move them to the robot group.
        gripper_geoms = self.body_is_gripper[m.geom_bodyid]
        vis = gripper_geoms & (m.geom_group == 2)
        m.geom_group[vis] = GROUP_ROBOT
        # Object index of every geom (-1: robot, table, floor).
        self.object_index = {info.name: i for i, info in enumerate(self.objects)}
        self.object_body_ids = np.array([m.body(info.name).id for info in self.objects], dtype=int)
        self.geom_object = np.full(m.ngeom, -1, dtype=np.int32)
        roots = m.body_rootid[m.geom_bodyid]
        for i, bid in enumerate(self.object_body_ids):
            self.geom_object[roots == bid] = i
        self._base_geom_group = m.geom_group.copy()
        self.left_pad_geom_id = m.geom(f"{GRIPPER_PREFIX}left_pad1").id
        self.right_pad_geom_id = m.geom(f"{GRIPPER_PREFIX}right_pad1").id
        self.left_finger_body_ids = {m.body(n).id for n in LEFT_FINGER_BODIES}
        self.right_finger_body_ids = {m.body(n).id for n in RIGHT_FINGER_BODIES}
        self._renderer: Any = None
        self.set_arm_q(np.array(HOME_Q))
        self.data.ctrl[self.gripper_actuator_id] = GRIPPER_OPEN_CTRL

    # --- state ----------------------------------------------------------------------------------
    def arm_q(self) -> FloatArray:
        return self.data.qpos[self.arm_qpos_adr].copy()

    def set_arm_q(self, q: NDArray[np.float64]) -> None:
        """Teleport the arm to ``q`` (zero velocity, servo targets = q) and update kinematics."""
        import mujoco

        q = np.asarray(q, dtype=np.float64).reshape(7)
        if not np.all(np.isfinite(q)):
            raise ValueError("joint positions contain NaN or infinite values")
        self.data.qpos[self.arm_qpos_adr] = q
        self.data.qvel[self.arm_dof_adr] = 0.0
        self.data.ctrl[self.arm_actuator_ids] = q
        mujoco.mj_forward(self.model, self.data)

    def site_pose(self, site_id: int) -> FloatArray:
        return make_pose(self.data.site_xmat[site_id].reshape(3, 3), self.data.site_xpos[site_id])

    def object_pose(self, name: str) -> FloatArray:
        """``T_base_obj``: pose of object ``name``'s body frame."""
        if name not in self.object_index:
            raise KeyError(f"unknown object {name!r}; objects: {sorted(self.object_index)}")
        bid = self.object_body_ids[self.object_index[name]]
        return make_pose(self.data.xmat[bid].reshape(3, 3), self.data.xpos[bid])

    def step(self, n: int = 1) -> None:
        import mujoco

        mujoco.mj_step(self.model, self.data, nstep=int(n))

    def settle(self, max_time_s: float = 2.0, tol: float = 1e-3, min_time_s: float = 0.1) -> float:
        """Step physics (arm servos holding) until every object moves slower than ``tol`` (m/s and
        rad/s) or ``max_time_s`` of sim time passed; returns the sim time spent."""
        block = 25
        t0 = self.data.time
        while True:
            self.step(block)
            elapsed = self.data.time - t0
            if elapsed >= min_time_s and self.max_object_speed() < tol:
                return elapsed
            if elapsed >= max_time_s:
                return elapsed

    def max_object_speed(self) -> float:
        if len(self.object_body_ids) == 0:
            return 0.0
        return float(np.abs(self.data.cvel[self.object_body_ids]).max())

    # --- rendering ------------------------------------------------------------------------------
    def _get_renderer(self) -> Any:
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.camera.height, self.camera.width)
            self._option = mujoco.MjvOption()
            self._option.geomgroup[:] = 1
            self._option.geomgroup[GROUP_COLLISION] = 0
            self._option.geomgroup[_HIDDEN_GROUP] = 0
            self._option.sitegroup[:] = 0
        return self._renderer

    def _render(self, T_base_cam: NDArray[np.float64], mode: str) -> NDArray[Any]:
        import mujoco

        T = gl_from_cam(check_pose(T_base_cam, "T_base_cam"))
        r = self._get_renderer()
        cid = self.render_camera_id
        self.data.cam_xpos[cid] = T[:3, 3]
        self.data.cam_xmat[cid] = T[:3, :3].reshape(9)
        if mode == "rgb":
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
        elif mode == "depth":
            r.disable_segmentation_rendering()
            r.enable_depth_rendering()
        else:
            r.disable_depth_rendering()
            r.enable_segmentation_rendering()
        r.update_scene(self.data, camera=cid, scene_option=self._option)
        flags = r.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        return r.render()

    def render_rgb(self, T_base_cam: NDArray[np.float64]) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 colour image from OpenCV camera pose ``T_base_cam``."""
        self._get_renderer()
        self._option.geomgroup[GROUP_TRANSPARENT] = 1
        return np.asarray(self._render(T_base_cam, "rgb"), dtype=np.uint8)

    def render_depth(
        self, T_base_cam: NDArray[np.float64], *, hide_transparent: bool = False
    ) -> NDArray[np.float32]:
        """(H, W) float32 true z-depth in metres (0 where nothing is hit).

        ``hide_transparent`` skips geom group 4 so the depth sees through transparent objects
        (what an active-stereo sensor does).
        """
        self._get_renderer()
        self._option.geomgroup[GROUP_TRANSPARENT] = 0 if hide_transparent else 1
        depth = np.array(self._render(T_base_cam, "depth"), dtype=np.float32)
        self._option.geomgroup[GROUP_TRANSPARENT] = 1
        far = self.model.vis.map.zfar * self.model.stat.extent
        depth[depth >= 0.999 * far] = 0.0
        return depth

    def render_segmentation(
        self, T_base_cam: NDArray[np.float64], *, only: Sequence[str] | None = None
    ) -> NDArray[np.int32]:
        """(H, W) int32 object index (into ``objects``), -1 for robot, table and background.

        ``only``: render just these objects (everything else hidden), e.g. for visible fractions.
        """
        import mujoco

        self._get_renderer()
        self._option.geomgroup[GROUP_TRANSPARENT] = 1
        m = self.model
        if only is not None:
            keep = np.zeros(len(self.objects), dtype=bool)
            for name in only:
                if name not in self.object_index:
                    raise KeyError(f"unknown object {name!r}; objects: {sorted(self.object_index)}")
                keep[self.object_index[name]] = True
            shown = np.zeros(m.ngeom, dtype=bool)
            is_obj = self.geom_object >= 0
            shown[is_obj] = keep[self.geom_object[is_obj]]
            m.geom_group[:] = np.where(shown, self._base_geom_group, _HIDDEN_GROUP)
        try:
            seg = self._render(T_base_cam, "seg")
        finally:
            if only is not None:
                m.geom_group[:] = self._base_geom_group
        ids = seg[..., 0].astype(np.int64)
        types = seg[..., 1]
        out = np.full(ids.shape, -1, dtype=np.int32)
        is_geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
        out[is_geom] = self.geom_object[ids[is_geom]]
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- contacts -------------------------------------------------------------------------------
    def finger_contacts(self, name: str) -> tuple[bool, bool]:
        """Whether object ``name`` touches the (left, right) finger in the current contacts."""
        idx = self.object_index[name]
        d, m = self.data, self.model
        n = d.ncon
        if n == 0:
            return False, False
        g = d.contact.geom[:n]
        b = m.geom_bodyid[g]
        obj = self.geom_object[g] == idx
        left = right = False
        for k in range(n):
            for a, o in ((0, 1), (1, 0)):
                if obj[k, a]:
                    left |= int(b[k, o]) in self.left_finger_body_ids
                    right |= int(b[k, o]) in self.right_finger_body_ids
        return left, right
