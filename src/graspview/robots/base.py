"""The ``Robot`` protocol shared by the simulated Gen3 and the real Kinova, and its small results.

Poses follow ``T_a_b`` naming (see docs/conventions.md): ``T_base_cam`` is the wrist camera's
OpenCV optical frame in the robot base frame, ``T_base_tcp`` the gripper's tool centre point
(between the fingertips, +z along the approach direction).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


class MotionStatus(str, enum.Enum):
    """Why a motion was (not) executed. Values are stable strings used in results and reports."""

    OK = "ok"
    INVALID_POSE = "invalid_pose"  # NaN, non-rigid, wrong shape
    OUT_OF_WORKSPACE = "out_of_workspace"
    IK_FAILED = "ik_failed"
    JOINT_LIMITS = "joint_limits"
    VELOCITY_LIMITS = "velocity_limits"
    COLLISION = "collision"
    BLOCKED = "blocked"  # physical motion stopped short (contact) of its goal
    FAULT = "fault"  # driver/robot fault (real robot), e-stop


@dataclass(frozen=True)
class MotionResult:
    """Outcome of a motion request or a feasibility check. ``q`` is the IK solution when found."""

    status: MotionStatus
    reason: str = ""
    q: NDArray[np.float64] | None = None

    @property
    def ok(self) -> bool:
        return self.status is MotionStatus.OK


@dataclass(frozen=True)
class GripperState:
    """Gripper opening (metres between the fingertips) and whether it closed on something."""

    width_m: float
    holding: bool


@dataclass(frozen=True)
class GroundTruth:
    """Simulator-only truth attached to an observation (real robots leave it ``None``).

    ``segmentation`` holds an object index per pixel (-1 for background, table and robot);
    ``object_names[i]`` is the name of object ``i``. ``depth`` is the exact render depth in metres
    (z along the optical axis), including surfaces an RGB-D sensor could not see.
    """

    depth: NDArray[np.float32]
    segmentation: NDArray[np.int32]
    object_names: tuple[str, ...]


@dataclass(frozen=True)
class Observation:
    """One wrist capture. ``depth`` is present only when a depth sensor model is attached.

    rgb: (H, W, 3) uint8. K: (3, 3) intrinsics of ``rgb``. T_base_cam: camera pose from kinematics
    at capture time. depth: (H, W) float32 metres, 0 where invalid. depth_model: label of the depth
    sensor model that produced ``depth`` (e.g. ``"d455-like"``).
    """

    rgb: NDArray[np.uint8]
    K: NDArray[np.float64]
    T_base_cam: NDArray[np.float64]
    timestamp: float
    depth: NDArray[np.float32] | None = None
    depth_model: str | None = None
    truth: GroundTruth | None = field(default=None, repr=False)

    @property
    def hw(self) -> tuple[int, int]:
        return int(self.rgb.shape[0]), int(self.rgb.shape[1])


@runtime_checkable
class Robot(Protocol):
    """A 7-DoF arm with a wrist RGB camera and a parallel gripper.

    Motions solve IK, respect joint limits, refuse poses that leave the workspace or collide, and
    return a :class:`MotionResult` saying why instead of raising. ``check_*`` methods answer the
    same question without moving.
    """

    @property
    def name(self) -> str: ...

    @property
    def K(self) -> NDArray[np.float64]: ...

    @property
    def image_hw(self) -> tuple[int, int]: ...

    @property
    def T_ee_cam(self) -> NDArray[np.float64]:
        """Hand-eye calibration: the camera's pose in the flange (end-effector) frame."""
        ...

    def joint_positions(self) -> NDArray[np.float64]: ...

    def T_base_cam(self) -> NDArray[np.float64]:
        """Current camera pose from forward kinematics and ``T_ee_cam``."""
        ...

    def T_base_tcp(self) -> NDArray[np.float64]: ...

    def check_camera_pose(self, T_base_cam: NDArray[np.float64]) -> MotionResult: ...

    def check_tcp_pose(self, T_base_tcp: NDArray[np.float64]) -> MotionResult: ...

    def move_camera_to(self, T_base_cam: NDArray[np.float64]) -> MotionResult: ...

    def move_tcp_to(self, T_base_tcp: NDArray[np.float64], *, linear: bool = False) -> MotionResult:
        """Move the TCP; ``linear`` follows a straight Cartesian line (approach and lift)."""
        ...

    def open_gripper(self) -> GripperState: ...

    def close_gripper(self) -> GripperState: ...

    def capture(self) -> Observation: ...
