"""Gripper-versus-point-cloud collision: boxes for fingers, palm and wrist against a cloud.

The gripper is modelled in its **TCP frame** (see :mod:`graspview.robots.base`): origin at the
pinch point between the fingertips, +z along the approach, +-x the closing direction (the sim's
``T_EE_TCP``; the wrist camera sits on the -y side). Every box is
axis-aligned in that frame, so a point hits the gripper when its TCP-frame coordinates fall inside
one of them. A straight-line approach from a pre-grasp ``sweep`` metres back along -z sweeps each
box into a longer box, so the approach *path* check is exact with the same test.

The test is a hand-written numba loop with an early exit per pose: DESIGN.md measured 3.6 ms for
100 grasps x 50k points, where the alternatives were either over-cautious (coal octree) or broken
(python-fcl octree from points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from graspview.errors import GraspInputError
from graspview.geometry.se3 import inv_pose, transform_points


def check_points(points: object, name: str, *, allow_empty: bool = False) -> NDArray[np.float64]:
    """Return ``points`` as a finite (N, 3) float64 array or raise :class:`GraspInputError`."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise GraspInputError(f"{name} must have shape (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int((~np.isfinite(arr).all(axis=1)).sum())
        raise GraspInputError(f"{name} contains {bad} point(s) with NaN or infinite coordinates")
    if not allow_empty and arr.shape[0] == 0:
        raise GraspInputError(f"{name} is empty")
    return arr


@dataclass(frozen=True)
class GripperGeometry:
    """Collision boxes of a parallel gripper in its TCP frame (metres).

    Defaults are the Robotiq 2F-85 as modelled in MuJoCo Menagerie (pads 22 mm wide, 37.5 mm long,
    pinch site 4.4 mm behind the pad tips), otherwise rounded outwards, plus boxes for the Kinova
    wrist and the wrist camera behind the coupling.
    """

    max_width: float = 0.085
    tip_beyond_pinch: float = (
        0.0045  # pad tips past the TCP along +z (sim/objects.py measured 4.4 mm)
    )
    finger_length: float = 0.055  # finger boxes span z in [tip - finger_length, tip]
    finger_thickness: float = 0.014  # along the closing axis x, outside the inner pad surface
    finger_half_breadth: float = 0.012  # along y (pads are 22 mm wide)
    palm_half_across: float = 0.032  # palm half-thickness across the closing axis (TCP y)
    palm_half_closing: float = 0.046  # palm half-width along the closing axis (TCP x)
    palm_length: float = 0.11  # palm box spans z in [tip - finger_length - palm_length, ...]
    wrist_half_xy: float = 0.05
    wrist_length: float = 0.14
    # Wrist camera housing (sim/world.py CameraConfig: 0.07 m off the tool axis on -y, 0.03 m in
    # front of the flange, i.e. ~0.126 m behind the TCP).
    camera_lo: tuple[float, float, float] = (-0.03, -0.095, -0.16)
    camera_hi: tuple[float, float, float] = (0.03, -0.045, -0.10)
    pad_centre_behind_tip: float = 0.02  # where an object should sit between the pads
    pad_length: float = 0.0375  # contact pads' length along the approach (Menagerie 2F-85)

    @property
    def finger_base_z(self) -> float:
        return self.tip_beyond_pinch - self.finger_length

    @property
    def palm_base_z(self) -> float:
        return self.finger_base_z - self.palm_length

    def boxes(
        self,
        open_width: float | None = None,
        *,
        sweep: float = 0.0,
        margin: float = 0.0,
        include_wrist: bool = True,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lo, hi) corners, each (B, 3), of the gripper's boxes in the TCP frame.

        ``open_width`` is the finger opening (defaults to ``max_width``: the gripper travels fully
        open); ``sweep`` extends every box back along -z (a linear approach from ``sweep`` metres);
        ``margin`` inflates every box.
        """
        w = self.max_width if open_width is None else float(open_width)
        if not (0.0 <= w <= self.max_width + 1e-9):
            raise GraspInputError(f"open_width must be in [0, {self.max_width}] m, got {w}")
        if sweep < 0 or margin < 0:
            raise GraspInputError("sweep and margin must be non-negative")
        tip, fb, pb = self.tip_beyond_pinch, self.finger_base_z, self.palm_base_z
        fb_, ft = self.finger_half_breadth, self.finger_thickness
        lo = [
            [w / 2, -fb_, fb],  # +x finger
            [-w / 2 - ft, -fb_, fb],  # -x finger
            [
                -self.palm_half_closing,
                -self.palm_half_across,
                pb,
            ],  # palm (body and linkages), wide along x
        ]
        hi = [
            [w / 2 + ft, fb_, tip],
            [-w / 2, fb_, tip],
            [self.palm_half_closing, self.palm_half_across, fb],
        ]
        if include_wrist:
            lo.append([-self.wrist_half_xy, -self.wrist_half_xy, pb - self.wrist_length])
            hi.append([self.wrist_half_xy, self.wrist_half_xy, pb])
            lo.append(list(self.camera_lo))
            hi.append(list(self.camera_hi))
        lo_arr = np.asarray(lo, dtype=np.float64) - margin
        hi_arr = np.asarray(hi, dtype=np.float64) + margin
        lo_arr[:, 2] -= sweep
        return lo_arr, hi_arr


ROBOTIQ_2F85 = GripperGeometry()


@njit(cache=True)
def _poses_colliding(
    points: NDArray[np.float64],
    rotations: NDArray[np.float64],
    translations: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    min_points: int,
) -> NDArray[np.bool_]:
    n_poses = rotations.shape[0]
    n_boxes = lo.shape[0]
    hit = np.zeros(n_poses, dtype=np.bool_)
    # Union bounds of all boxes: most points fail the first (x) test after three multiply-adds.
    x0, x1 = lo[:, 0].min(), hi[:, 0].max()
    y0, y1 = lo[:, 1].min(), hi[:, 1].max()
    z0, z1 = lo[:, 2].min(), hi[:, 2].max()
    for n in range(n_poses):
        R = rotations[n]
        tx, ty, tz = translations[n, 0], translations[n, 1], translations[n, 2]
        count = 0
        for i in range(points.shape[0]):
            dx = points[i, 0] - tx
            dy = points[i, 1] - ty
            dz = points[i, 2] - tz
            # Local coordinates: R^T d, one axis at a time.
            lx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
            if lx < x0 or lx > x1:
                continue
            ly = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
            if ly < y0 or ly > y1:
                continue
            lz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
            if lz < z0 or lz > z1:
                continue
            inside = False
            for b in range(n_boxes):
                if (
                    lo[b, 0] <= lx <= hi[b, 0]
                    and lo[b, 1] <= ly <= hi[b, 1]
                    and lo[b, 2] <= lz <= hi[b, 2]
                ):
                    inside = True
                    break
            if inside:
                count += 1
                if count >= min_points:
                    hit[n] = True
                    break
    return hit


def gripper_collisions(
    T_frame_tcp: ArrayLike,
    points_frame: ArrayLike,
    *,
    geometry: GripperGeometry = ROBOTIQ_2F85,
    open_width: float | None = None,
    sweep: float = 0.0,
    margin: float = 0.0,
    include_wrist: bool = True,
    min_points: int = 1,
) -> NDArray[np.bool_]:
    """Which TCP poses put a gripper box around at least ``min_points`` points.

    ``T_frame_tcp`` is (4, 4) or (N, 4, 4); ``points_frame`` (M, 3) in the same frame. Returns an
    (N,) bool array (True = collision). ``min_points`` > 1 asks for support: a lone stray point
    (a flying pixel) is not a wall. See :meth:`GripperGeometry.boxes` for the other arguments.
    """
    if min_points < 1:
        raise GraspInputError(f"min_points must be >= 1, got {min_points}")
    T = np.asarray(T_frame_tcp, dtype=np.float64)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
        raise GraspInputError(f"T_frame_tcp must be finite (4, 4) or (N, 4, 4), got {T.shape}")
    pts = check_points(points_frame, "points_frame", allow_empty=True)
    lo, hi = geometry.boxes(open_width, sweep=sweep, margin=margin, include_wrist=include_wrist)
    if pts.shape[0] == 0 or T.shape[0] == 0:
        return np.zeros(T.shape[0], dtype=bool)
    return _poses_colliding(
        np.ascontiguousarray(pts),
        np.ascontiguousarray(T[:, :3, :3]),
        np.ascontiguousarray(T[:, :3, 3]),
        lo,
        hi,
        int(min_points),
    )


def points_in_gripper(
    points: NDArray[np.float64],
    T_frame_tcp: NDArray[np.float64],
    geometry: GripperGeometry = ROBOTIQ_2F85,
    margin: float = 0.01,
) -> NDArray[np.bool_]:
    """Mask of ``points`` (N, 3) inside the open gripper's (inflated) boxes at ``T_frame_tcp``.

    A wrist camera sees its own fingers; those points must leave the scene cloud before it is used
    as an obstacle map, or the gripper collides with itself.
    """
    local = transform_points(inv_pose(T_frame_tcp), points)
    lo, hi = geometry.boxes(margin=margin)
    inside = np.zeros(points.shape[0], dtype=bool)
    for b in range(lo.shape[0]):
        inside |= np.all((local >= lo[b]) & (local <= hi[b]), axis=1)
    return inside


@dataclass(frozen=True, eq=False)
class SupportPlane:
    """The surface a target stands on (a table), for collision tests that must not mistake its
    noise for obstacles.

    Points ``p`` on it satisfy ``up . p = height`` (``up`` a unit vector in the frame of use).
    Cloud points up to ``band`` above it (or below it) are the support itself, measured with noise:
    :meth:`obstacles` leaves them out, and :meth:`below` tests the gripper against the plane
    instead. WHY: a fingertip that must pass a few millimetres above a table (a flat ruler) always
    grazes some of the table's noisy points, and a wall of such points rejects every grasp.
    """

    up: NDArray[np.float64]
    height: float
    band: float = 0.004

    def __post_init__(self) -> None:
        u = np.asarray(self.up, dtype=np.float64).reshape(3)
        n = float(np.linalg.norm(u))
        if not np.isfinite(n) or n < 1e-9 or not np.isfinite(self.height):
            raise GraspInputError("SupportPlane needs a finite non-zero up and a finite height")
        if not (np.isfinite(self.band) and self.band >= 0):
            raise GraspInputError(f"SupportPlane band must be >= 0, got {self.band}")
        object.__setattr__(self, "up", u / n)

    @classmethod
    def from_plane(cls, normal: ArrayLike, offset: float, band: float = 0.004) -> SupportPlane:
        """From ``normal . p + offset = 0`` (a :class:`~graspview.pointcloud.plane.PlaneFit`)."""
        nrm = np.asarray(normal, dtype=np.float64).reshape(3)
        scale = float(np.linalg.norm(nrm))
        return cls(nrm / scale, -float(offset) / scale, band)

    def transformed(self, T_a_b: ArrayLike) -> SupportPlane:
        """The same plane in frame ``a``, given in frame ``b`` now."""
        T = np.asarray(T_a_b, dtype=np.float64)
        up_a = T[:3, :3] @ self.up
        # a point on the plane: height * up (frame b)
        return SupportPlane(up_a, float(up_a @ (T[:3, :3] @ (self.height * self.up) + T[:3, 3])),
                            self.band)  # fmt: skip

    def elevation(self, points: ArrayLike) -> NDArray[np.float64]:
        """Height of each point above the plane (metres)."""
        return np.asarray(points, dtype=np.float64).reshape(-1, 3) @ self.up - self.height

    def obstacles(self, points: ArrayLike) -> NDArray[np.float64]:
        """The points that are not the support itself (higher than ``band`` above it)."""
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return P[self.elevation(P) > self.band]

    def below(
        self,
        T_frame_tcp: ArrayLike,
        geometry: GripperGeometry = ROBOTIQ_2F85,
        *,
        sweep: float = 0.0,
        clearance: float = 0.0,
        include_wrist: bool = True,
    ) -> NDArray[np.bool_]:
        """Which TCP poses (4x4 or N x 4 x 4) put a corner of the open gripper's boxes (swept back
        ``sweep`` along the approach) lower than ``clearance`` above the plane."""
        lo, hi = geometry.boxes(sweep=sweep, include_wrist=include_wrist)
        corners = np.stack(
            [np.where([(k >> i) & 1 for i in range(3)], hi, lo) for k in range(8)], axis=1
        ).reshape(-1, 3)  # (B * 8, 3) in the TCP frame
        T = np.asarray(T_frame_tcp, dtype=np.float64).reshape(-1, 4, 4)
        rot_up = np.einsum("nij,i->nj", T[:, :3, :3], self.up)  # R^T up per pose
        heights = rot_up @ corners.T + (T[:, :3, 3] @ self.up)[:, None]
        return heights.min(axis=1) < self.height + clearance


def support_band(signed_distance: ArrayLike, limits: tuple[float, float] = (0.004, 0.008)) -> float:
    """A support plane's noise band from its points' signed distances: 2.5 robust sigmas (median
    absolute deviation) of those within 2 cm of it, clipped to ``limits`` (metres)."""
    d = np.asarray(signed_distance, dtype=np.float64).reshape(-1)
    near = d[np.abs(d) <= 0.02]
    sigma = 1.4826 * float(np.median(np.abs(near - np.median(near)))) if near.size else 0.0
    return float(np.clip(2.5 * sigma, *limits))
