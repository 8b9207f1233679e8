"""The safety envelope every real-robot motion passes BEFORE anything reaches the driver.

The envelope is robot-agnostic: it sees joint configurations (radians) and the TCP poses they give
(base frame, metres; ``T_base_tcp`` as in :mod:`graspview.robots.base`), never a driver. A real
robot asks it to *approve* a motion and may only send an :class:`ApprovedMotion` to its driver;
a refusal is a :class:`~graspview.robots.base.MotionResult` saying why:

- ``INVALID_POSE``: the goal is not a finite rigid transform;
- ``OUT_OF_WORKSPACE``: the goal (TCP or camera) or any sampled TCP point of the path leaves its
  axis-aligned box;
- ``JOINT_LIMITS``: the goal or any path configuration leaves the joint ranges;
- ``VELOCITY_LIMITS``: an explicitly requested speed exceeds a limit, or a straight line can only be
  followed below a useful speed (near a singularity). Planned speeds never exceed a limit: the
  envelope chooses the duration (joint moves) or the speed (straight lines) that respects every
  joint's peak speed, the maximum Cartesian speed and the maximum angular speed;
- ``COLLISION``: the gripper (fingers fully open, palm, wrist and camera boxes of
  :mod:`graspview.hardware.gripper`, inflated by a margin) along the sampled TCP path contains a
  point of the current global scene cloud; or no scene cloud was ever given (a motion is only
  allowed once the robot knows what is around it: ``set_scene_cloud`` with an empty array declares
  an empty scene; ``unmapped_motion_m`` allows short moves before that);
- ``IK_FAILED``: consecutive configurations of a straight-line path jump (IK branch flip).

What the cloud test does not cover: the arm's links above the wrist (the robot adds its own
self/table check on its kinematic model) and anything the cloud never saw.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.se3 import check_pose, rotation_angle
from graspview.hardware.gripper import (
    ROBOTIQ_2F85,
    GripperGeometry,
    SupportPlane,
    gripper_collisions,
)
from graspview.robots.base import MotionResult, MotionStatus

if TYPE_CHECKING:
    from graspview.cell import CellConfig

FloatArray = NDArray[np.float64]
FkFn = Callable[[FloatArray], FloatArray]

# A duration-constrained point-to-point trajectory peaks above its mean speed: 1.875x for a
# quintic, 1.5x for a trapezoid with thirds. 2x bounds both without knowing the controller's
# profile.
PEAK_TO_MEAN_SPEED = 2.0
MAX_WAYPOINT_JUMP_RAD = 0.35  # between consecutive straight-line IK samples (1 cm apart)
MIN_DURATION_S = 0.5


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the base frame (metres)."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def __post_init__(self) -> None:
        if any(a >= b for a, b in zip(self.lower, self.upper)):
            raise ValueError(f"box lower {self.lower} must be below upper {self.upper}")

    def contains(self, p: ArrayLike) -> bool:
        q = np.asarray(p, dtype=np.float64)
        return bool(np.all(q >= np.array(self.lower)) and np.all(q <= np.array(self.upper)))

    def __str__(self) -> str:
        return f"{list(self.lower)} - {list(self.upper)}"


@dataclass(frozen=True)
class SafetyLimits:
    """Every limit of the envelope. Angles in radians, speeds per second, lengths in metres.

    ``joint_speed`` is the speed joint moves are planned at (mean over the slowest joint);
    ``linear_speed`` the default speed of straight lines.
    """

    tcp_box: Box
    camera_box: Box
    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]
    max_joint_speed: tuple[float, ...]
    joint_speed: float
    linear_speed: float
    max_cartesian_speed: float
    max_angular_speed: float
    collision_margin: float = 0.005
    held_object_radius: float = 0.12
    path_step_rad: float = 0.03
    path_step_m: float = 0.01
    min_linear_speed: float = 0.005
    require_scene_cloud: bool = True
    # Before any scene cloud is known, motions whose TCP stays this close to where it starts are
    # allowed (e.g. the small sideways move of a stereo partner view); 0 refuses them all.
    unmapped_motion_m: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.joint_lower)
        if len(self.joint_upper) != n or len(self.max_joint_speed) != n:
            raise ValueError("joint_lower, joint_upper and max_joint_speed must have equal lengths")
        if any(a >= b for a, b in zip(self.joint_lower, self.joint_upper)):
            raise ValueError("every joint_lower must be below its joint_upper")
        speeds = (self.joint_speed, self.linear_speed, self.max_cartesian_speed,
                  self.max_angular_speed, *self.max_joint_speed)  # fmt: skip
        if min(speeds) <= 0:
            raise ValueError("speeds and speed limits must be positive")
        if self.linear_speed > self.max_cartesian_speed:
            raise ValueError("linear_speed exceeds max_cartesian_speed")
        if self.joint_speed > min(self.max_joint_speed):
            raise ValueError("joint_speed exceeds the slowest joint's max_joint_speed")

    @classmethod
    def from_cell(cls, cell: CellConfig) -> SafetyLimits:
        """The limits a cell file sets (converted to radians)."""
        lo, hi = cell.limits.joint_limits_rad()
        lim, ws = cell.limits, cell.workspace
        return cls(
            tcp_box=Box(ws.tcp_lower, ws.tcp_upper),
            camera_box=Box(ws.camera_lower, ws.camera_upper),
            joint_lower=tuple(lo.tolist()),
            joint_upper=tuple(hi.tolist()),
            max_joint_speed=tuple(math.radians(v) for v in lim.max_joint_speed_deg_s),
            joint_speed=math.radians(lim.joint_speed_deg_s),
            linear_speed=lim.linear_speed_m_s,
            max_cartesian_speed=lim.max_cartesian_speed_m_s,
            max_angular_speed=math.radians(lim.max_angular_speed_deg_s),
            collision_margin=lim.collision_margin_m,
            held_object_radius=cell.gripper.held_object_radius_m,
            unmapped_motion_m=lim.unmapped_motion_m,
        )


@dataclass(frozen=True, eq=False)
class ApprovedMotion:
    """A motion the envelope approved; the only thing a real robot may send to its driver.

    ``kind``: ``"joints"`` (joint-space interpolation to ``q_goal`` in ``duration_s``) or
    ``"linear"`` (straight TCP line at ``linear_speed`` m/s, ``angular_speed`` rad/s).
    ``q_path`` / ``T_path``: the sampled configurations and TCP poses that were checked.
    """

    kind: str
    q_goal: FloatArray
    T_base_tcp_goal: FloatArray
    q_path: FloatArray
    T_path: FloatArray
    duration_s: float = 0.0
    linear_speed: float = 0.0
    angular_speed: float = 0.0


def _refuse(status: MotionStatus, reason: str, q: FloatArray | None = None) -> MotionResult:
    return MotionResult(status, reason, q)


class SafetyEnvelope:
    """Workspace, joint, speed and scene-cloud checks; see the module docstring."""

    def __init__(self, limits: SafetyLimits, gripper: GripperGeometry = ROBOTIQ_2F85) -> None:
        self.limits = limits
        self.gripper = gripper
        self._lower = np.array(limits.joint_lower, dtype=np.float64)
        self._upper = np.array(limits.joint_upper, dtype=np.float64)
        self._max_speed = np.array(limits.max_joint_speed, dtype=np.float64)
        self._cloud: FloatArray | None = None
        self._support: SupportPlane | None = None
        self._held_center: FloatArray | None = None

    # --- scene --------------------------------------------------------------------------------
    def set_scene_cloud(
        self, points_base: ArrayLike | None, support: SupportPlane | None = None
    ) -> None:
        """The current global scene cloud (N, 3) in the base frame, metres; ``None`` forgets it.

        An empty (0, 3) array declares an empty scene (motions are then allowed). ``support``:
        the plane the scene stands on (the table, base frame): its own noisy points are left out
        of the point test, and the gripper is tested against the plane instead.
        """
        self._support = support
        if points_base is None:
            self._cloud = None
            return
        pts = np.asarray(points_base, dtype=np.float64)
        if pts.size == 0:
            self._cloud = np.zeros((0, 3))
            return
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points_base must have shape (N, 3), got {pts.shape}")
        pts = pts[np.isfinite(pts).all(axis=1)]
        self._cloud = np.ascontiguousarray(pts)

    @property
    def scene_cloud(self) -> FloatArray | None:
        return None if self._cloud is None else self._cloud.copy()

    def set_held(self, T_base_tcp_at_grasp: ArrayLike | None) -> None:
        """Declare the gripper holds what is around ``T_base_tcp_at_grasp`` (``None``: nothing).

        Scene points within ``held_object_radius`` of that grasp point move with the gripper, so
        they are left out of every collision test until the gripper opens.
        """
        if T_base_tcp_at_grasp is None:
            self._held_center = None
        else:
            self._held_center = np.asarray(T_base_tcp_at_grasp, dtype=np.float64)[:3, 3].copy()

    @property
    def holding(self) -> bool:
        return self._held_center is not None

    def obstacle_points(self) -> FloatArray | None:
        """The cloud the gripper must miss now (held points removed); ``None`` if never given."""
        if self._cloud is None:
            return None
        pts = self._cloud
        if self._support is not None and len(pts):
            pts = self._support.obstacles(pts)
        if self._held_center is not None and len(pts):
            far = np.linalg.norm(pts - self._held_center, axis=1) > self.limits.held_object_radius
            pts = pts[far]
        return pts

    def _below_support(self, T_path: FloatArray) -> MotionResult | None:
        if self._support is None:
            return None
        below = self._support.below(T_path, self.gripper)
        if not below.any():
            return None
        i = int(np.flatnonzero(below)[0])
        return _refuse(
            MotionStatus.COLLISION,
            f"the gripper reaches below the support plane (the table) at path sample {i}/"
            f"{len(T_path) - 1} (TCP at {np.round(T_path[i][:3, 3], 3).tolist()})",
        )

    # --- single checks --------------------------------------------------------------------------
    def check_target(self, T: ArrayLike, frame: str) -> MotionResult | None:
        """Goal pose checks: rigid, and inside the TCP (``frame="tcp"``) or camera box."""
        try:
            T = check_pose(T, f"T_base_{frame}")
        except ValueError as exc:
            return _refuse(MotionStatus.INVALID_POSE, str(exc))
        box = self.limits.tcp_box if frame == "tcp" else self.limits.camera_box
        p = T[:3, 3]
        if not box.contains(p):
            return _refuse(
                MotionStatus.OUT_OF_WORKSPACE,
                f"{frame} position {np.round(p, 3).tolist()} is outside the {frame} workspace box "
                f"{box}",
            )
        return None

    def check_joint_limits(self, q: ArrayLike) -> MotionResult | None:
        qq = np.asarray(q, dtype=np.float64).reshape(-1)
        if qq.shape != self._lower.shape or not np.all(np.isfinite(qq)):
            return _refuse(
                MotionStatus.INVALID_POSE, f"joint vector must be {len(self._lower)} finite values"
            )
        bad = np.flatnonzero((qq < self._lower - 1e-9) | (qq > self._upper + 1e-9))
        if bad.size:
            j = int(bad[0])
            return _refuse(
                MotionStatus.JOINT_LIMITS,
                f"joint {j + 1} at {math.degrees(qq[j]):.1f} deg leaves its range "
                f"[{math.degrees(self._lower[j]):.1f}, {math.degrees(self._upper[j]):.1f}] deg",
                qq,
            )
        return None

    def check_gripper_at(self, T_base_tcp: ArrayLike) -> MotionResult | None:
        """The open gripper at one TCP pose against the scene cloud (no cloud: nothing to test)."""
        refused = self._below_support(np.asarray(T_base_tcp, dtype=np.float64)[None])
        if refused is not None:
            return refused
        cloud = self.obstacle_points()
        if cloud is None or len(cloud) == 0:
            return None
        hit = gripper_collisions(
            np.asarray(T_base_tcp, dtype=np.float64), cloud, geometry=self.gripper,
            margin=self.limits.collision_margin,
        )  # fmt: skip
        if bool(hit[0]):
            return _refuse(
                MotionStatus.COLLISION,
                "the gripper at the goal pose hits the scene cloud "
                f"(margin {self.limits.collision_margin * 1000:.0f} mm)",
            )
        return None

    # --- path checks ------------------------------------------------------------------------
    def _check_path(self, q_path: FloatArray, T_path: FloatArray) -> MotionResult | None:
        for q in q_path:
            refused = self.check_joint_limits(q)
            if refused is not None:
                return refused
        box = self.limits.tcp_box
        for i, T in enumerate(T_path):
            if not box.contains(T[:3, 3]):
                where = "the arm is already outside it" if i == 0 else f"at path sample {i}"
                return _refuse(
                    MotionStatus.OUT_OF_WORKSPACE,
                    f"the TCP path leaves the TCP workspace box {box} ({where}: "
                    f"{np.round(T[:3, 3], 3).tolist()})",
                )
        refused = self._below_support(T_path[1:])  # where it starts is where it already is
        if refused is not None:
            return refused
        cloud = self.obstacle_points()
        if cloud is None:
            travel = float(np.linalg.norm(T_path[:, :3, 3] - T_path[0, :3, 3], axis=1).max())
            if self.limits.require_scene_cloud and travel > self.limits.unmapped_motion_m:
                return _refuse(
                    MotionStatus.COLLISION,
                    f"no scene cloud is known: a motion of {travel * 1000:.0f} mm is refused until "
                    "set_scene_cloud() gives one (an empty array declares an empty scene; "
                    f"unmapped_motion_m = {self.limits.unmapped_motion_m:g} allows shorter ones)",
                )
            return None
        if len(cloud) == 0:
            return None
        lo, hi = self.gripper.boxes(margin=self.limits.collision_margin)
        # Points already inside the gripper where it starts (the object it releases, noise on
        # its own fingers) cannot be avoided by moving; the rest of the path must miss the cloud.
        from graspview.geometry.se3 import inv_pose, transform_points

        local = transform_points(inv_pose(T_path[0]), cloud)
        at_start = np.zeros(len(cloud), dtype=bool)
        for b in range(lo.shape[0]):
            at_start |= np.all((local >= lo[b]) & (local <= hi[b]), axis=1)
        obstacles = cloud[~at_start]
        if len(obstacles) == 0:
            return None
        hits = gripper_collisions(
            T_path, obstacles, geometry=self.gripper, margin=self.limits.collision_margin
        )
        if hits.any():
            i = int(np.flatnonzero(hits)[0])
            return _refuse(
                MotionStatus.COLLISION,
                f"the gripper hits the scene cloud at path sample {i}/{len(T_path) - 1} "
                f"(TCP at {np.round(T_path[i][:3, 3], 3).tolist()}, margin "
                f"{self.limits.collision_margin * 1000:.0f} mm)",
            )
        return None

    def sample_joint_path(self, q_start: ArrayLike, q_goal: ArrayLike) -> FloatArray:
        """Joint-space straight line from start to goal, at most ``path_step_rad`` apart."""
        q0 = np.asarray(q_start, dtype=np.float64)
        q1 = np.asarray(q_goal, dtype=np.float64)
        n = max(1, math.ceil(float(np.abs(q1 - q0).max()) / self.limits.path_step_rad))
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        return q0 + s * (q1 - q0)

    def approve_joint_move(
        self,
        q_start: ArrayLike,
        q_goal: ArrayLike,
        fk_tcp: FkFn,
        *,
        speed: float | None = None,
    ) -> ApprovedMotion | MotionResult:
        """Approve a joint-space move (interpolated linearly in joint space by the controller).

        ``fk_tcp(q) -> T_base_tcp``. ``speed`` (rad/s, mean of the slowest joint) overrides the
        planned ``joint_speed``; one above a joint's peak limit is refused.
        """
        lim = self.limits
        q0 = np.asarray(q_start, dtype=np.float64).reshape(-1)
        q1 = np.asarray(q_goal, dtype=np.float64).reshape(-1)
        refused = self.check_joint_limits(q1)
        if refused is not None:
            return refused
        if speed is not None and (not math.isfinite(speed) or speed <= 0):
            return _refuse(
                MotionStatus.VELOCITY_LIMITS, f"joint speed must be positive, got {speed}"
            )
        if speed is not None and np.any(PEAK_TO_MEAN_SPEED * speed > self._max_speed + 1e-12):
            return _refuse(
                MotionStatus.VELOCITY_LIMITS,
                f"requested joint speed {math.degrees(speed):.1f} deg/s peaks above the limit "
                f"{math.degrees(float(self._max_speed.min())):.1f} deg/s",
                q1,
            )
        q_path = self.sample_joint_path(q0, q1)
        T_path = np.stack([fk_tcp(q) for q in q_path])
        refused = self._check_path(q_path, T_path)
        if refused is not None:
            return MotionResult(refused.status, refused.reason, q1)
        dq = np.abs(q1 - q0)
        planned = speed if speed is not None else lim.joint_speed
        duration = float(dq.max()) / planned
        duration = max(duration, PEAK_TO_MEAN_SPEED * float(np.max(dq / self._max_speed)))
        n = len(q_path) - 1
        if n > 0:
            seg_m = np.linalg.norm(np.diff(T_path[:, :3, 3], axis=0), axis=1)
            seg_rad = np.array(
                [rotation_angle(T_path[i, :3, :3], T_path[i + 1, :3, :3]) for i in range(n)]
            )
            # Local TCP speed on segment i is seg_i * n / duration (each segment takes 1/n of the
            # time at the mean rate); its peak must stay under the Cartesian limits.
            duration = max(
                duration,
                PEAK_TO_MEAN_SPEED * float(seg_m.max()) * n / lim.max_cartesian_speed,
                PEAK_TO_MEAN_SPEED * float(seg_rad.max()) * n / lim.max_angular_speed,
            )
        duration = max(duration, MIN_DURATION_S)
        return ApprovedMotion("joints", q1, T_path[-1], q_path, T_path, duration_s=duration)

    def approve_linear_move(
        self,
        q_path: ArrayLike,
        T_path: ArrayLike,
        *,
        speed: float | None = None,
    ) -> ApprovedMotion | MotionResult:
        """Approve a straight TCP line sampled as ``T_path`` (N, 4, 4) with IK ``q_path`` (N, 7).

        ``speed`` (m/s) overrides ``linear_speed``; above ``max_cartesian_speed`` it is refused.
        The approved speed is lowered until no joint exceeds its peak speed along the line.
        """
        lim = self.limits
        Q = np.asarray(q_path, dtype=np.float64)
        T = np.asarray(T_path, dtype=np.float64)
        if Q.ndim != 2 or T.ndim != 3 or len(Q) != len(T) or len(Q) < 2:
            raise ValueError("q_path (N, 7) and T_path (N, 4, 4) must have the same N >= 2")
        v = lim.linear_speed if speed is None else float(speed)
        if not math.isfinite(v) or v <= 0:
            return _refuse(MotionStatus.VELOCITY_LIMITS, f"linear speed must be positive, got {v}")
        if v > lim.max_cartesian_speed + 1e-12:
            return _refuse(
                MotionStatus.VELOCITY_LIMITS,
                f"requested linear speed {v:.3f} m/s exceeds the limit "
                f"{lim.max_cartesian_speed:.3f} m/s",
                Q[-1],
            )
        jumps = np.abs(np.diff(Q, axis=0)).max(axis=1)
        if jumps.max() > MAX_WAYPOINT_JUMP_RAD:
            i = int(np.argmax(jumps))
            return _refuse(
                MotionStatus.IK_FAILED,
                f"the straight line has no continuous IK solution (a {math.degrees(jumps[i]):.0f} "
                f"deg jump at sample {i + 1}/{len(Q) - 1})",
                Q[-1],
            )
        refused = self._check_path(Q, T)
        if refused is not None:
            return MotionResult(refused.status, refused.reason, Q[-1])
        seg_m = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
        seg_rad = np.array(
            [rotation_angle(T[i, :3, :3], T[i + 1, :3, :3]) for i in range(len(T) - 1)]
        )
        total_m, total_rad = float(seg_m.sum()), float(seg_rad.sum())
        w = lim.max_angular_speed
        if total_m > 1e-9 and total_rad > 0:
            # The controller moves position and orientation together: keep them in step.
            w = min(w, v * total_rad / total_m)
            v = min(v, w * total_m / total_rad)
        # Time per segment at the cruise speeds (v, w). The controller cruises at the speed it is
        # given (no peak above it, unlike a duration-constrained joint move), so the joint speed
        # over each segment at cruise must stay under the limits.
        seg_t = np.maximum(seg_m / v, seg_rad / max(w, 1e-12))
        dq = np.abs(np.diff(Q, axis=0))
        ratio = float(np.max(dq / self._max_speed[None, :] / np.maximum(seg_t[:, None], 1e-12)))
        if ratio > 1.0:
            v, w = v / ratio, w / ratio
        # Slow because a joint would race (not because the line mostly rotates): a singularity.
        if ratio > 1.0 and total_m > 1e-9 and v < lim.min_linear_speed:
            return _refuse(
                MotionStatus.VELOCITY_LIMITS,
                f"the straight line passes close to a singularity: the joints would exceed their "
                f"speed limits above {v * 1000:.1f} mm/s (minimum "
                f"{lim.min_linear_speed * 1000:.0f} mm/s)",
                Q[-1],
            )
        return ApprovedMotion(
            "linear", Q[-1], T[-1], Q, T, duration_s=float(seg_t.sum()) * max(ratio, 1.0),
            linear_speed=v, angular_speed=w,
        )  # fmt: skip


__all__ = [
    "PEAK_TO_MEAN_SPEED",
    "ApprovedMotion",
    "Box",
    "SafetyEnvelope",
    "SafetyLimits",
]
