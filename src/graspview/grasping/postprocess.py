"""From planner grasps (GraspNet convention, camera frame) to ranked TCP poses in the base frame.

Steps, as in the paper: ``T_base_grasp = T_base_cam(best view) @ T_cam_grasp``; map GraspNet's
gripper frame to the gripper's TCP with one constant; pick, of the two orientations a parallel
gripper reaches the same grasp with (180 degrees about the approach), the one closest to the current
wrist; favour approaches near base -z (configurable).

TCP convention (matches :mod:`graspview.robots.base`, ``T_EE_TCP`` of :mod:`graspview.hardware.gen3`
and the scripted grasps of :mod:`graspview.sim.objects`; the TCP is the Menagerie 2F-85 ``pinch``
site): origin midway between the fingertip pads, **+z along the approach** (out of the palm), the
fingers closing along **+-x**, y = z cross x. GraspNet's grasp frame has x = approach, y = closing,
z = x cross y, so the TCP axes expressed in the grasp frame are x_tcp = y_g, y_tcp = z_g,
z_tcp = x_g:

    T_graspnet_tcp = [[0, 0, 1, 0],
                      [1, 0, 0, 0],
                      [0, 1, 0, 0],
                      [0, 0, 0, 1]]

GraspNet's ``depth`` is where the fingertips reach beyond ``t`` along the approach; the 2F-85's tips
reach ``tip_beyond_pinch`` past its TCP, so a grasp row maps to
``T_x_tcp = T_x_grasp @ Trans_x(depth - tip_beyond_pinch) @ T_graspnet_tcp``: the per-row depth
shift is part of the row, the rotation is the one constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.se3 import check_pose, rotation_angle
from graspview.grasping.base import GraspInputError, GraspSet
from graspview.hardware.gripper import ROBOTIQ_2F85, GripperGeometry

T_GRASPNET_TCP: NDArray[np.float64] = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
"""Pose of the 2F-85 TCP frame in GraspNet's gripper frame (rotation part; see module docstring)."""
T_GRASPNET_TCP.setflags(write=False)

#: 180 degrees about the TCP approach (z): the parallel gripper's symmetry.
_FLIP_ABOUT_APPROACH = np.diag([-1.0, -1.0, 1.0, 1.0])


def grasp_to_tcp(
    T_frame_grasp: ArrayLike, depths: ArrayLike, geometry: GripperGeometry = ROBOTIQ_2F85
) -> NDArray[np.float64]:
    """``T_frame_tcp`` (N, 4, 4) of grasp poses (N, 4, 4) with GraspNet depths (N,)."""
    T = np.asarray(T_frame_grasp, dtype=np.float64).reshape(-1, 4, 4)
    d = np.broadcast_to(np.asarray(depths, dtype=np.float64), (T.shape[0],))
    shift = np.tile(np.eye(4), (T.shape[0], 1, 1))
    shift[:, 0, 3] = d - geometry.tip_beyond_pinch
    return T @ shift @ T_GRASPNET_TCP


def tcp_to_grasp(
    T_frame_tcp: ArrayLike, depths: ArrayLike, geometry: GripperGeometry = ROBOTIQ_2F85
) -> NDArray[np.float64]:
    """Inverse of :func:`grasp_to_tcp`."""
    T = np.asarray(T_frame_tcp, dtype=np.float64).reshape(-1, 4, 4)
    d = np.broadcast_to(np.asarray(depths, dtype=np.float64), (T.shape[0],))
    shift_inv = np.tile(np.eye(4), (T.shape[0], 1, 1))
    shift_inv[:, 0, 3] = -(d - geometry.tip_beyond_pinch)
    return T @ T_GRASPNET_TCP.T @ shift_inv


def resolve_symmetry(T_base_tcp: ArrayLike, T_base_tcp_current: ArrayLike) -> NDArray[np.float64]:
    """Per grasp, the orientation (itself or rotated 180 degrees about the approach) closest to the
    current wrist orientation, so the wrist turns as little as possible."""
    T = np.asarray(T_base_tcp, dtype=np.float64).reshape(-1, 4, 4)
    current = check_pose(T_base_tcp_current, "T_base_tcp_current")
    flipped = T @ _FLIP_ABOUT_APPROACH
    ang = np.asarray(rotation_angle(current[:3, :3], T[:, :3, :3])).reshape(-1)
    ang_flip = np.asarray(rotation_angle(current[:3, :3], flipped[:, :3, :3])).reshape(-1)
    return np.where((ang_flip < ang)[:, None, None], flipped, T)


def top_down_alignment(T_base_tcp: ArrayLike) -> NDArray[np.float64]:
    """cos of the angle between each approach (TCP z) and base -z: 1 = straight down."""
    T = np.asarray(T_base_tcp, dtype=np.float64).reshape(-1, 4, 4)
    return -T[:, 2, 2]


@dataclass(frozen=True)
class PostprocessConfig:
    """``top_down_weight`` in [0, 1] blends the planner score with top-down alignment;
    ``max_tilt_deg`` drops approaches tilted further than this from base -z (90 keeps everything
    that does not come from below); ``max_width`` drops grasps the gripper cannot open for."""

    top_down_weight: float = 0.5
    max_tilt_deg: float = 90.0
    max_width: float = ROBOTIQ_2F85.max_width

    def __post_init__(self) -> None:
        if not 0.0 <= self.top_down_weight <= 1.0:
            raise GraspInputError(f"top_down_weight must be in [0, 1], got {self.top_down_weight}")
        if not 0.0 < self.max_tilt_deg <= 180.0:
            raise GraspInputError(f"max_tilt_deg must be in (0, 180], got {self.max_tilt_deg}")


@dataclass(frozen=True, eq=False)
class RankedGrasps:
    """Executable grasps, best first: TCP poses in the base frame and what ranked them.

    ``source_index[i]`` is the row of the planner's GraspSet that grasp ``i`` came from.
    """

    T_base_tcp: NDArray[np.float64]  # (N, 4, 4)
    widths: NDArray[np.float64]
    scores: NDArray[np.float64]  # final ranking score
    planner_scores: NDArray[np.float64]
    top_down: NDArray[np.float64]  # cos(angle to base -z)
    source_index: NDArray[np.int64]
    reason: str = ""

    def __len__(self) -> int:
        return int(self.T_base_tcp.shape[0])


def postprocess(
    grasps_cam: GraspSet,
    T_base_cam: ArrayLike,
    T_base_tcp_current: ArrayLike,
    config: PostprocessConfig | None = None,
    geometry: GripperGeometry = ROBOTIQ_2F85,
) -> RankedGrasps:
    """Planner grasps in the best-view camera frame -> ranked base-frame TCP poses."""
    cfg = config or PostprocessConfig()
    if grasps_cam.frame != "cam":
        raise GraspInputError(
            f"postprocess expects grasps in the camera frame, got {grasps_cam.frame!r}"
        )
    T_bc = check_pose(T_base_cam, "T_base_cam")
    empty = np.zeros((0,))

    def _empty(reason: str) -> RankedGrasps:
        return RankedGrasps(
            np.zeros((0, 4, 4)), empty, empty, empty, empty, np.zeros(0, np.int64), reason
        )

    if len(grasps_cam) == 0:
        return _empty(grasps_cam.reason or "planner returned no grasps")
    grasps_base = grasps_cam.transformed(T_bc, frame="base")
    T_base_tcp = grasp_to_tcp(grasps_base.poses, grasps_base.depths, geometry)
    T_base_tcp = resolve_symmetry(T_base_tcp, T_base_tcp_current)
    align = top_down_alignment(T_base_tcp)
    keep = (align >= np.cos(np.deg2rad(cfg.max_tilt_deg)) - 1e-12) & (
        grasps_base.widths <= cfg.max_width + 1e-9
    )
    if not np.any(keep):
        return _empty(
            f"all {len(grasps_cam)} grasps dropped: approach tilted more than "
            f"{cfg.max_tilt_deg} deg from base -z or wider than {cfg.max_width} m"
        )
    w = cfg.top_down_weight
    final = (1.0 - w) * grasps_base.scores + w * np.clip(align, 0.0, 1.0)
    idx = np.flatnonzero(keep)
    order = idx[np.argsort(-final[idx], kind="stable")]
    return RankedGrasps(
        T_base_tcp=T_base_tcp[order],
        widths=grasps_base.widths[order],
        scores=final[order],
        planner_scores=grasps_base.scores[order],
        top_down=align[order],
        source_index=order.astype(np.int64),
    )
