"""The simulated hand-eye rig: a printed ChArUco board on the sim table, seen by the sim arm.

Honest by construction: the wrist camera is mounted at a *perturbed* ``T_ee_cam`` (a few mm and
degrees off the nominal CAD mount, seeded), images are rendered at the sim camera's resolution,
the board is found in those RGB pixels by the same detector as on the real robot, the arm is
moved by IK and the flange poses come from forward kinematics. The true board pose and mount are
used only to measure the errors afterwards.

The board is a 1 mm box on the table top whose top face carries the board image as a MuJoCo 2D
texture (the box's +z face shows the whole texture, rows along the box's -y axis: checked against
PnP in tests/test_calibration.py), with a white quiet zone around the squares.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.calibration.charuco import CharucoBoardSpec
from graspview.calibration.handeye import DEFAULT_METHODS, HandEyeResult, SolveBudget, pose_error
from graspview.geometry.se3 import axis_angle_to_matrix, make_pose

if TYPE_CHECKING:
    import mujoco

    from graspview.calibration.capture_loop import ViewPlan
    from graspview.calibration.procedure import CalibrationView, CapturedFrame
    from graspview.robots.base import MotionResult
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import CameraConfig, SimWorld

FloatArray = NDArray[np.float64]

BOARD_GEOM = "calibration_board"


@dataclass(frozen=True)
class BoardPlacement:
    """Where the board lies on the table: centre (x, y) in the base frame, yaw of its x axis about
    the base z axis, the white quiet zone around the squares, and the texture resolution."""

    center_xy: tuple[float, float] = (0.50, 0.0)
    yaw_rad: float = 0.3
    margin_m: float = 0.02
    thickness_m: float = 0.001
    pixels_per_m: float = 2500.0


def board_pose(board: CharucoBoardSpec, placement: BoardPlacement) -> FloatArray:
    """True ``T_base_board`` as placed (printed face up, so ``z_board`` points down)."""
    from graspview.sim.world import TABLE_TOP_Z

    c, s = math.cos(placement.yaw_rad), math.sin(placement.yaw_rad)
    x = np.array([c, s, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    R = np.column_stack([x, np.cross(z, x), z])
    top = np.array([*placement.center_xy, TABLE_TOP_Z + placement.thickness_m])
    return make_pose(R, top - R @ board.center_board)


def board_adder(
    board: CharucoBoardSpec, placement: BoardPlacement
) -> Callable[[mujoco.MjSpec], None]:
    """A ``build_world(extras=...)`` hook that puts the textured board on the table."""

    def add(spec: mujoco.MjSpec) -> None:
        import mujoco

        from graspview.hardware.gen3 import quat_from_matrix
        from graspview.sim.types import GROUP_STATIC

        img = board.image(placement.pixels_per_m, margin_m=placement.margin_m)
        h_px, w_px = img.shape
        rgb = np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
        tex = spec.add_texture(
            name="calibration_board_tex",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            width=w_px,
            height=h_px,
            nchannel=3,
        )
        tex.data = rgb.tobytes()
        spec.add_material(
            name="calibration_board_mat",
            textures=["", "calibration_board_tex"],
            texrepeat=[1, 1],
            texuniform=False,
        )
        T = board_pose(board, placement)
        # Geom frame: x = board x, y = -board y, z = up (= -board z); centred on the printed face.
        R_geom = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
        center = T[:3, :3] @ board.center_board + T[:3, 3]
        half_t = 0.5 * placement.thickness_m
        w, h = board.size_m
        spec.worldbody.add_geom(
            name=BOARD_GEOM,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * w + placement.margin_m, 0.5 * h + placement.margin_m, half_t],
            pos=(center - np.array([0.0, 0.0, half_t])).tolist(),
            quat=quat_from_matrix(R_geom),
            material="calibration_board_mat",
            rgba=[1, 1, 1, 1],
            group=GROUP_STATIC,
            contype=0,  # WHY: a decal; it must not make the gripper "collide" with the table twice
            conaffinity=0,
        )

    return add


def perturbed_mount(
    nominal: FloatArray,
    rng: np.random.Generator,
    *,
    translation_m: float = 0.008,
    rotation_deg: float = 3.0,
) -> FloatArray:
    """A mount ``translation_m`` and ``rotation_deg`` away from ``nominal`` in random directions
    (what a real bracket and camera housing do to the CAD mount)."""
    axis = rng.normal(size=3)
    offset = rng.normal(size=3)
    R = axis_angle_to_matrix(axis / np.linalg.norm(axis), math.radians(rotation_deg))
    t = translation_m * offset / np.linalg.norm(offset)
    return nominal @ make_pose(R, t)


def make_rig(
    *,
    board: CharucoBoardSpec | None = None,
    placement: BoardPlacement | None = None,
    camera: CameraConfig | None = None,
    T_ee_cam_true: FloatArray | None = None,
) -> tuple[SimWorld, SimRobot]:
    """Build the workcell with the board and the wrist camera at ``T_ee_cam_true``."""
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import CameraConfig, build_world

    board = board or CharucoBoardSpec()
    placement = placement or BoardPlacement()
    camera = camera or CameraConfig()
    if T_ee_cam_true is not None:
        mount = tuple(tuple(float(v) for v in row) for row in np.asarray(T_ee_cam_true))
        camera = CameraConfig(
            width=camera.width, height=camera.height, fovy_deg=camera.fovy_deg, T_ee_cam=mount
        )
    world = build_world([], camera=camera, extras=board_adder(board, placement))
    return world, SimRobot(world, with_truth=False)


def noise_transform(
    std: float, rng: np.random.Generator
) -> Callable[[NDArray[np.uint8]], NDArray[np.uint8]] | None:
    """Additive Gaussian pixel noise (grey levels), or ``None`` for ``std == 0``."""
    if std <= 0:
        return None

    def add_noise(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
        noisy = rgb.astype(np.float32) + rng.normal(0.0, std, size=rgb.shape).astype(np.float32)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)

    return add_noise


class EncoderNoiseRobot:
    """A :class:`SimRobot` whose *reported* joint angles carry Gaussian noise (``std_rad``, one
    draw per move), as encoders and an imperfect kinematic model do; it renders from the true
    ones. ``T_base_ee`` is forward kinematics of the reported angles. Everything else delegates."""

    def __init__(self, robot: SimRobot, std_rad: float, rng: np.random.Generator) -> None:
        self._robot = robot
        self._std = float(std_rad)
        self._rng = rng
        self._offset = np.zeros(7)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._robot, name)

    def move_camera_to(self, T_base_cam: FloatArray) -> MotionResult:
        res = self._robot.move_camera_to(T_base_cam)
        self._offset = self._rng.normal(0.0, self._std, size=7)
        return res

    def joint_positions(self) -> FloatArray:
        return np.asarray(self._robot.joint_positions() + self._offset, dtype=np.float64)

    def T_base_ee(self) -> FloatArray:
        from graspview.geometry.se3 import inv_pose
        from graspview.hardware.gen3 import T_EE_TCP

        return np.asarray(
            self._robot.fk(self.joint_positions(), "tcp") @ inv_pose(T_EE_TCP), dtype=np.float64
        )


@dataclass(frozen=True)
class SimCalibrationRun:
    """A sim calibration and its truth: per-method ``(translation mm, rotation deg)`` errors of
    ``T_ee_cam`` against the true mount. ``frames``: every capture, with the board or not (what
    a views folder saves)."""

    result: HandEyeResult
    views: tuple[CalibrationView, ...]
    skipped: tuple[str, ...]
    T_ee_cam_true: FloatArray
    T_ee_cam_nominal: FloatArray
    T_base_board_true: FloatArray
    K: FloatArray
    errors: dict[str, tuple[float, float]]
    seconds: float
    frames: tuple[CapturedFrame, ...] = ()


def _jittered(placement: BoardPlacement, rng: np.random.Generator) -> BoardPlacement:
    """``placement`` moved by up to +-4 cm in x and y and turned by up to +-0.5 rad."""
    return BoardPlacement(
        center_xy=(
            placement.center_xy[0] + rng.uniform(-0.04, 0.04),
            placement.center_xy[1] + rng.uniform(-0.04, 0.04),
        ),
        yaw_rad=placement.yaw_rad + rng.uniform(-0.5, 0.5),
        margin_m=placement.margin_m,
        thickness_m=placement.thickness_m,
        pixels_per_m=placement.pixels_per_m,
    )


def run_sim_calibration(
    views: int = 15,
    seed: int = 0,
    *,
    board: CharucoBoardSpec | None = None,
    placement: BoardPlacement | None = None,
    camera: CameraConfig | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    plan: ViewPlan | None = None,
    image_noise_std: float = 2.0,
    joint_noise_deg: float = 0.0,
    mount_translation_m: float = 0.008,
    mount_rotation_deg: float = 3.0,
    board_jitter: bool = True,
    budget: SolveBudget | None = None,
) -> SimCalibrationRun:
    """Calibrate the sim arm end to end with ``views`` views; ``seed`` picks the true mount, the
    board's place (with ``board_jitter``: +-4 cm, +-0.5 rad yaw), the view plan and the noise.

    ``image_noise_std``: Gaussian pixel noise (grey levels) added to each render, as a sensor.
    ``joint_noise_deg``: Gaussian noise on the joint angles the solver is given (see
    :class:`EncoderNoiseRobot`); 0 = exact kinematics.
    """
    from graspview.calibration.capture_loop import calibrate_robot
    from graspview.sim.world import CameraConfig

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    board = board or CharucoBoardSpec()
    camera = camera or CameraConfig()
    placement = placement or BoardPlacement()
    if board_jitter:
        placement = _jittered(placement, rng)
    nominal = camera.T_ee_cam_array
    true_mount = perturbed_mount(
        nominal, rng, translation_m=mount_translation_m, rotation_deg=mount_rotation_deg
    )
    world, robot = make_rig(
        board=board, placement=placement, camera=camera, T_ee_cam_true=true_mount
    )
    driven: Any = robot
    if joint_noise_deg > 0:
        driven = EncoderNoiseRobot(robot, math.radians(joint_noise_deg), rng)
    frames: list[CapturedFrame] = []
    try:
        result, collected, skipped = calibrate_robot(
            driven,
            board,
            views,
            rng,
            methods=methods,
            plan=plan,
            image_transform=noise_transform(image_noise_std, rng),
            budget=budget,
            frames=frames,
        )
    finally:
        world.close()
    errors = {e.method: pose_error(e.T_ee_cam, true_mount) for e in result.estimates}
    return SimCalibrationRun(
        result=result,
        views=tuple(collected),
        skipped=tuple(skipped),
        T_ee_cam_true=true_mount,
        T_ee_cam_nominal=nominal,
        T_base_board_true=board_pose(board, placement),
        K=camera.K,
        errors=errors,
        seconds=time.perf_counter() - t0,
        frames=tuple(frames),
    )


__all__ = [
    "BOARD_GEOM",
    "BoardPlacement",
    "EncoderNoiseRobot",
    "SimCalibrationRun",
    "board_adder",
    "board_pose",
    "make_rig",
    "noise_transform",
    "perturbed_mount",
    "run_sim_calibration",
]
