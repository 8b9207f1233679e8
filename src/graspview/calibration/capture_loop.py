"""The capture loop shared by the simulated and the real arm: find the board, plan camera poses on
a cap above it, move there through the robot's own checked motions and keep the views where the
board is found; then solve them (:mod:`graspview.calibration.procedure`).

A room of its own because it drives a robot (:class:`~graspview.robots.base.Robot`): the sim rig
(:mod:`graspview.calibration.sim_capture`) and ``graspview calibrate --cell`` both run it, and
neither the procedure after capture nor the views folder needs a robot. Nothing here prints or
writes files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.calibration.charuco import (
    MIN_CORNERS,
    CharucoBoardSpec,
    detect_charuco,
)
from graspview.calibration.handeye import (
    DEFAULT_METHODS,
    BoardNotDetectedError,
    CalibrationError,
    HandEyeResult,
    SolveBudget,
)
from graspview.calibration.procedure import (
    CalibrationView,
    CapturedFrame,
    solve_views,
)
from graspview.geometry.camera import look_at
from graspview.geometry.se3 import inv_pose, rot_z
from graspview.robots.base import MotionStatus

if TYPE_CHECKING:
    from graspview.robots.base import Robot

FloatArray = NDArray[np.float64]
ImageTransform = Callable[[NDArray[np.uint8]], NDArray[np.uint8]]


@dataclass(frozen=True)
class ViewPlan:
    """Where calibration views go: camera distance to the board centre (m), tilt of the viewing
    direction from the board normal (deg), roll about the optical axis (deg, +-), and how far the
    aim point wanders from the board centre (m)."""

    distance_m: tuple[float, float] = (0.30, 0.48)
    tilt_deg: tuple[float, float] = (12.0, 38.0)
    roll_deg: float = 35.0
    aim_jitter_m: float = 0.03

    def __post_init__(self) -> None:
        if not 0 < self.distance_m[0] <= self.distance_m[1]:
            raise CalibrationError(f"distance_m must be 0 < lo <= hi, got {self.distance_m}")
        if not 0 <= self.tilt_deg[0] <= self.tilt_deg[1] < 80:
            raise CalibrationError(f"tilt_deg must be 0 <= lo <= hi < 80, got {self.tilt_deg}")
        if not 0 <= self.roll_deg <= 90 or self.aim_jitter_m < 0:
            raise CalibrationError("roll_deg must be in [0, 90] and aim_jitter_m >= 0")


def flange_pose(robot: Any) -> FloatArray:
    """``T_base_ee`` of ``robot`` from its kinematics: ``robot.T_base_ee()`` when it has one,
    else ``T_base_cam() @ inv(T_ee_cam)`` (exact whatever ``T_ee_cam`` currently holds, as the
    robot composes its camera pose from the flange pose and that same mount)."""
    if callable(getattr(robot, "T_base_ee", None)):
        return np.asarray(robot.T_base_ee(), dtype=np.float64)
    return np.asarray(robot.T_base_cam() @ inv_pose(robot.T_ee_cam), dtype=np.float64)


def plan_views(
    T_base_board: FloatArray,
    board: CharucoBoardSpec,
    n: int,
    rng: np.random.Generator,
    *,
    up_ref: FloatArray,
    plan: ViewPlan | None = None,
) -> list[FloatArray]:
    """``n`` camera poses ``T_base_cam`` looking at the board from above its printed face.

    Azimuths follow the golden angle (even cover for any ``n``), tilts and distances are
    stratified over their ranges, rolls and aim points are random: the relative rotations then
    have axes in every direction. ``up_ref`` keeps the image's "down" near a reachable direction
    (e.g. the current camera's +y axis), as in the paper's look-at.
    """
    plan = plan or ViewPlan()
    if n < 1:
        raise CalibrationError(f"need at least one view, got {n}")
    center = T_base_board[:3, :3] @ board.center_board + T_base_board[:3, 3]
    normal = -T_base_board[:3, 2]  # the printed face looks along -z_board
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.1:
        e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    phase = rng.uniform(0.0, 2.0 * math.pi)
    poses = []
    for k in range(n):
        s = (k + rng.uniform()) / n
        tilt = math.radians(plan.tilt_deg[0] + (plan.tilt_deg[1] - plan.tilt_deg[0]) * s)
        dist = plan.distance_m[0] + (plan.distance_m[1] - plan.distance_m[0]) * rng.uniform()
        az = phase + golden * k
        direction = math.cos(tilt) * normal + math.sin(tilt) * (
            math.cos(az) * e1 + math.sin(az) * e2
        )
        aim = center + plan.aim_jitter_m * (rng.uniform(-1, 1) * e1 + rng.uniform(-1, 1) * e2)
        T = look_at(center + dist * direction, aim, up_ref)
        roll = math.radians(rng.uniform(-plan.roll_deg, plan.roll_deg))
        T = T.copy()
        T[:3, :3] = T[:3, :3] @ rot_z(roll)
        poses.append(T)
    return poses


def locate_board(
    robot: Robot,
    board: CharucoBoardSpec,
    *,
    dist: FloatArray | None = None,
    image_transform: ImageTransform | None = None,
) -> FloatArray:
    """Rough ``T_base_board`` from one capture at the current pose (for planning only)."""
    obs = robot.capture()
    rgb = obs.rgb if image_transform is None else image_transform(obs.rgb)
    try:
        det = detect_charuco(rgb, board, obs.K, dist)
    except BoardNotDetectedError as exc:
        raise BoardNotDetectedError(
            f"the board is not in view at the start pose ({exc}); move the arm so the wrist "
            "camera sees the whole board, then run again"
        ) from exc
    return np.asarray(obs.T_base_cam @ det.T_cam_board, dtype=np.float64)


def collect_views(
    robot: Robot,
    board: CharucoBoardSpec,
    poses: Sequence[FloatArray],
    *,
    max_views: int | None = None,
    dist: FloatArray | None = None,
    min_corners: int = MIN_CORNERS,
    image_transform: ImageTransform | None = None,
    frames: list[CapturedFrame] | None = None,
) -> tuple[list[CalibrationView], list[str]]:
    """Move to each pose in turn, capture, detect; returns the accepted views and, for every
    skipped pose, why (motion refused, board not found). Stops after ``max_views`` views.

    ``frames``: every capture (with the board or not) is appended to it, named
    ``images/NNN.png`` in capture order, for the views folder."""
    views: list[CalibrationView] = []
    skipped: list[str] = []
    for i, T in enumerate(poses):
        if max_views is not None and len(views) >= max_views:
            break
        res = robot.move_camera_to(T)
        if res.status is MotionStatus.FAULT:
            raise CalibrationError(f"the robot reported a fault at pose {i}: {res.reason}")
        if not res.ok:
            skipped.append(f"pose {i}: {res.status.value}: {res.reason}")
            continue
        obs = robot.capture()
        rgb = obs.rgb if image_transform is None else image_transform(obs.rgb)
        T_base_ee = flange_pose(robot)
        q = np.asarray(robot.joint_positions(), dtype=np.float64)
        name = ""
        if frames is not None:
            name = f"images/{len(frames):03d}.png"
            frames.append(CapturedFrame(rgb, T_base_ee, q, name))
        try:
            det = detect_charuco(rgb, board, obs.K, dist, min_corners=min_corners)
        except BoardNotDetectedError as exc:
            skipped.append(f"pose {i}: board not found: {exc}")
            continue
        views.append(CalibrationView(T_base_ee, det, q, rgb, name))
    return views, skipped


def capture_views(
    robot: Robot,
    board: CharucoBoardSpec,
    views: int,
    rng: np.random.Generator,
    *,
    plan: ViewPlan | None = None,
    dist: FloatArray | None = None,
    image_transform: ImageTransform | None = None,
    candidates_per_view: int = 4,
    frames: list[CapturedFrame] | None = None,
) -> tuple[list[CalibrationView], list[str], int]:
    """Locate the board, plan ``candidates_per_view * views`` poses and collect up to ``views``
    views. Returns ``(views, skipped reasons, poses planned)``; ``frames`` as in
    :func:`collect_views`."""
    if views < 3:
        raise CalibrationError(f"hand-eye calibration needs at least 3 views, got {views}")
    T_base_board = locate_board(robot, board, dist=dist, image_transform=image_transform)
    set_cloud = getattr(robot, "set_scene_cloud", None)
    if callable(set_cloud):
        # The real arm moves only once it knows its surroundings (safety envelope). The board is
        # the one thing calibration knows to be there: the operator clears the rest of the table.
        set_cloud(board_cloud(T_base_board, board))
    up_ref = np.asarray(robot.T_base_cam(), dtype=np.float64)[:3, 1]
    poses = plan_views(
        T_base_board, board, candidates_per_view * views, rng, up_ref=up_ref, plan=plan
    )
    # Visit the planned poses in an order that keeps consecutive moves short on the real arm:
    # greedy nearest neighbour on camera position, from the current camera.
    poses = _nearest_neighbour_order(np.asarray(robot.T_base_cam())[:3, 3], poses)
    collected, skipped = collect_views(
        robot,
        board,
        poses,
        max_views=views,
        dist=dist,
        image_transform=image_transform,
        frames=frames,
    )
    return collected, skipped, len(poses)


def calibrate_robot(
    robot: Robot,
    board: CharucoBoardSpec,
    views: int,
    rng: np.random.Generator,
    *,
    methods: Sequence[str] = DEFAULT_METHODS,
    plan: ViewPlan | None = None,
    dist: FloatArray | None = None,
    image_transform: ImageTransform | None = None,
    candidates_per_view: int = 4,
    budget: SolveBudget | None = None,
    frames: list[CapturedFrame] | None = None,
) -> tuple[HandEyeResult, list[CalibrationView], list[str]]:
    """:func:`capture_views`, then solve. Returns ``(result, views, skipped reasons)``; raises
    :class:`CalibrationError` with fewer than 3 usable views. Judging the result is the quality
    gate's job (:func:`graspview.calibration.procedure.assess`)."""
    collected, skipped, planned = capture_views(
        robot,
        board,
        views,
        rng,
        plan=plan,
        dist=dist,
        image_transform=image_transform,
        candidates_per_view=candidates_per_view,
        frames=frames,
    )
    if len(collected) < 3:
        raise CalibrationError(
            f"only {len(collected)} usable views out of {planned} planned poses; reasons: "
            + "; ".join(skipped[:6])
        )
    result = solve_views(collected, board, robot.K, dist, methods=methods, budget=budget)
    return result, collected, skipped


def board_cloud(
    T_base_board: FloatArray,
    board: CharucoBoardSpec,
    *,
    margin_m: float = 0.03,
    step_m: float = 0.01,
) -> FloatArray:
    """(N, 3) base-frame points covering the board plus ``margin_m`` (its quiet zone, slack)."""
    w, h = board.size_m
    xs = np.arange(-margin_m, w + margin_m + 1e-9, step_m)
    ys = np.arange(-margin_m, h + margin_m + 1e-9, step_m)
    gx, gy = np.meshgrid(xs, ys)
    P = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    return np.asarray(P @ T_base_board[:3, :3].T + T_base_board[:3, 3], dtype=np.float64)


def _nearest_neighbour_order(start: FloatArray, poses: list[FloatArray]) -> list[FloatArray]:
    """``poses`` in greedy nearest-neighbour order of camera position, from ``start``."""
    left = list(poses)
    out: list[FloatArray] = []
    p = start
    while left:
        k = int(np.argmin([np.linalg.norm(T[:3, 3] - p) for T in left]))
        out.append(left.pop(k))
        p = out[-1][:3, 3]
    return out


__all__ = [
    "ImageTransform",
    "ViewPlan",
    "board_cloud",
    "calibrate_robot",
    "capture_views",
    "collect_views",
    "flange_pose",
    "locate_board",
    "plan_views",
]
