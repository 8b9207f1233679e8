"""Checks of a single depth view's grasps against what that view can have measured.

A depth image measures the surfaces that face its camera. Two consequences for the grasps planned
on one RGB-D frame (:mod:`graspview.capture.grasp`):

- :func:`one_sided_grasps`: a grasp whose far pad (the one away from the camera) would close on a
  surface that faces the camera closes on the back of the noise of the one face the view sees, not
  on a second, opposite face. The object's depth there is unmeasured: a tissue box seen head-on is
  a 10-20 mm thick "plate" of sensor noise to a planner whose antipodality ignores the normals'
  sign, and the far pad would go down inside the box.
- :func:`unseen_sides`: a grasp whose pad closes on a side of the object that the view did not
  see end (behind a nearer surface, outside the image, or on the target's mask without depth)
  may close on an object that goes on under the pad.
- :func:`implied_support`: an object rests on something at or below its lowest measured point. A
  support the sensor did not measure (a mirror-like floor returns no depth, or the depth of the
  reflection below it) is still there: without that plane a planner approaches from below.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from graspview.hardware.gripper import ROBOTIQ_2F85, GripperGeometry, SupportPlane

__all__ = ["OneSided", "UnseenSides", "implied_support", "one_sided_grasps", "unseen_sides"]

#: Friction coefficient of the 2F-85's pads (as the antipodal planner's friction cone).
PAD_FRICTION = 0.7
#: A surface seen closer than this to grazing (|cos| of normal and line of sight) has no
#: trustworthy facing: its normal's sign is left unjudged.
GRAZING_COS = float(np.cos(np.deg2rad(75.0)))


@dataclass(frozen=True)
class OneSided:
    """Which grasps close on one seen face from both sides (``mask``) and how many far contacts
    could be judged at all (``judged``: a far contact with measured points)."""

    mask: NDArray[np.bool_]
    judged: int


def camera_facing_normals(
    points_cam: NDArray[np.float64], voxel: float = 0.004, radius: float = 0.012
) -> NDArray[np.float64]:
    """Normals of a single view's points, each turned towards the camera (the origin): the side
    the sensor measured it from, the only sign a depth image knows.

    Each point gets its ``voxel`` cell's normal: the smallest-variance direction of the cell
    centroids within ``radius`` of the cell's (the planner's 4 mm grid; the extraction's 12 mm
    outlier radius). WHY not the k nearest raw points: a sensor's depth noise (several mm at a
    metre) is wider than a dense cloud's k-neighbourhood, whose "normal" is then the noise's."""
    from scipy.spatial import cKDTree

    from graspview.pointcloud.filters import voxel_downsample

    P = np.asarray(points_cam, dtype=np.float64)
    grid = voxel_downsample(P, voxel)
    centres = grid.points
    cell_normals = np.zeros_like(centres)
    cell_normals[:, 2] = -1.0
    for i, nbr in enumerate(cKDTree(centres).query_ball_point(centres, radius)):
        if len(nbr) >= 3:
            local = centres[nbr] - centres[nbr].mean(axis=0)
            cell_normals[i] = np.linalg.eigh(local.T @ local)[1][:, 0]
    flip = np.sum(cell_normals * centres, axis=1) > 0
    cell_normals[flip] *= -1.0
    return cell_normals[grid.inverse]


def one_sided_grasps(
    grasps: object,
    object_points_cam: NDArray[np.float64],
    geometry: GripperGeometry = ROBOTIQ_2F85,
    *,
    contact_band: float = 0.003,
    friction: float = PAD_FRICTION,
) -> OneSided:
    """Which grasps (a :class:`~graspview.grasping.base.GraspSet`, camera frame of one depth view)
    put their far pad on a measured surface facing back at the near pad.

    For each grasp the object's points between the pads (along the approach: the pads' length up
    to the fingertips; across: the pads' breadth) are taken; their extreme along the closing axis
    turned away from the camera is the far contact (points within ``contact_band`` of it). A pad
    holds there only if the surface's outward normal lies in the friction cone around the closing
    direction; a measured surface faces the camera, so its outward normal is known. Where most of
    the far contact's points (those not seen near grazing, whose sign is unknown) have that normal
    in the cone around the *opposite* direction, the far "contact" is the same face as the near
    one (its noise thickness): the grasp is flagged. A far contact with no such points is not
    judged (completed volume under a seen top, or a rim whose top bounds it).
    """
    n = len(grasps)  # type: ignore[arg-type]
    flagged = np.zeros(n, bool)
    if n == 0 or len(object_points_cam) < 3:
        return OneSided(flagged, 0)
    P = np.asarray(object_points_cam, dtype=np.float64)
    normals = camera_facing_normals(P)
    cos_cone = float(np.cos(np.arctan(friction)))
    R_all = np.asarray(grasps.rotations)  # type: ignore[attr-defined]
    t_all = np.asarray(grasps.translations)  # type: ignore[attr-defined]
    w_all = np.asarray(grasps.widths)  # type: ignore[attr-defined]
    d_all = np.asarray(grasps.depths)  # type: ignore[attr-defined]
    judged = 0
    for i in range(n):
        R, t = R_all[i], t_all[i]
        approach, closing = R[:, 0], R[:, 1]
        if closing @ t < 0:  # +closing points away from the camera: the far pad's side
            closing = -closing
        rel = P - t
        x, y, z = rel @ approach, rel @ closing, rel @ np.cross(approach, closing)
        between = (
            (x <= d_all[i])
            & (x >= d_all[i] - geometry.pad_length)
            & (np.abs(z) <= geometry.finger_half_breadth)
            & (np.abs(y) <= 0.5 * w_all[i] + contact_band)
        )
        if not between.any():
            continue
        far = between & (y >= y[between].max() - contact_band)
        sight = P[far] / np.maximum(np.linalg.norm(P[far], axis=1, keepdims=True), 1e-12)
        facing = np.abs(np.sum(normals[far] * sight, axis=1)) >= GRAZING_COS
        if not facing.any():
            continue
        judged += 1
        back = normals[far][facing] @ closing < -cos_cone
        flagged[i] = float(np.mean(back)) > 0.5
    return OneSided(flagged, judged)


def implied_support(
    object_points_cam: NDArray[np.float64], up_cam: NDArray[np.float64]
) -> SupportPlane:
    """The support an object with no measured support stands on, at the latest: the plane normal
    to ``up_cam`` through its lowest measured point, with no noise band (nothing of it was
    measured). Conservative for collisions: the real support is at or below it."""
    up = np.asarray(up_cam, dtype=np.float64) / float(np.linalg.norm(up_cam))
    height = float(np.min(np.asarray(object_points_cam, dtype=np.float64) @ up))
    return SupportPlane(up, height, 0.0)


@dataclass(frozen=True)
class UnseenSides:
    """Which grasps have a contact side the view did not see past (``mask``) and, of those, how
    many such sides lay behind a nearer surface (``occluded``), outside the image (``outside``) or
    on the target's own mask where the view has no depth (``on_target``)."""

    mask: NDArray[np.bool_]
    occluded: int
    outside: int
    on_target: int = 0


#: Where the depth image has no valid depth at a pixel: unknown whether the view saw past it.
_NO_DEPTH = np.nan
#: A point that projects outside the image (or behind the camera): the view cannot have seen it.
_OUTSIDE = -np.inf


def _pixels(
    q_cam: NDArray[np.float64], K: NDArray[np.float64], hw: tuple[int, int]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Each point's pixel (column, row) and whether it lies in the image, in front of the camera."""
    uvw = q_cam @ np.asarray(K, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(uvw[:, 0] / uvw[:, 2])
        v = np.round(uvw[:, 1] / uvw[:, 2])
    inside = (q_cam[:, 2] > 0) & (u >= 0) & (u < hw[1]) & (v >= 0) & (v < hw[0])
    return np.where(inside, u, 0).astype(np.int64), np.where(inside, v, 0).astype(np.int64), inside


def _observed_depth(
    q_cam: NDArray[np.float64], depth: NDArray[np.floating], K: NDArray[np.float64], half: int
) -> NDArray[np.float64]:
    """The depth image's median valid depth in a ``(2 half + 1)^2`` window at each point's pixel;
    ``_OUTSIDE`` where the point projects outside the image, ``_NO_DEPTH`` (NaN) where the window
    holds no valid depth. A sparse sensor (a dot pattern) measures only some pixels, and the median
    does not take one noisy return for the surface."""
    u, v, inside = _pixels(q_cam, K, depth.shape[:2])
    out = np.full(len(q_cam), _OUTSIDE)
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float64)
    for i in np.flatnonzero(inside):
        ui, vi = int(u[i]), int(v[i])
        win = d[max(0, vi - half) : vi + half + 1, max(0, ui - half) : ui + half + 1]
        out[i] = float(np.nanmedian(win)) if np.isfinite(win).any() else _NO_DEPTH
    return out


def unseen_sides(
    grasps: object,
    object_points_cam: NDArray[np.float64],
    depth: NDArray[np.floating],
    K: NDArray[np.float64],
    geometry: GripperGeometry = ROBOTIQ_2F85,
    *,
    target_mask: NDArray[np.bool_] | None = None,
    contact_band: float = 0.003,
    gap: float = 0.01,
    tolerance: float = 0.005,
    window_px: int = 2,
) -> UnseenSides:
    """Which grasps (a :class:`~graspview.grasping.base.GraspSet` in the camera frame of the
    depth image ``depth``, metres, intrinsics ``K``) close on a side of the object that this view
    did not see end.

    The object's points in the fingers' slab (the pads' breadth, from the fingertips up) are taken;
    on each side along the closing axis, those within ``contact_band`` of the extreme are moved
    ``gap`` further out. The view saw the object end there where the depth image measured a
    surface farther than a moved point (by ``tolerance``, the sensor's noise) at its pixel: the
    line of sight passed through it. A side where no moved point was seen through, and some lay
    behind a nearer surface (an end hidden behind a book, or behind the one face the view sees)
    or outside the image (an object cut off by the image border), is unmeasured: the object may
    go on there, under the pad. A pixel without depth says nothing by itself (a stereo sensor's
    shadow beside an edge) unless it lies on the target's own mask (``target_mask``, the image's
    size): then the object goes on there, only unmeasured (a shiny or dark part); a side seen
    only on other pixels without depth is not judged.
    """
    n = len(grasps)  # type: ignore[arg-type]
    flagged = np.zeros(n, bool)
    if n == 0 or len(object_points_cam) == 0:
        return UnseenSides(flagged, 0, 0)
    P = np.asarray(object_points_cam, dtype=np.float64)
    R_all = np.asarray(grasps.rotations)  # type: ignore[attr-defined]
    t_all = np.asarray(grasps.translations)  # type: ignore[attr-defined]
    w_all = np.asarray(grasps.widths)  # type: ignore[attr-defined]
    d_all = np.asarray(grasps.depths)  # type: ignore[attr-defined]
    occluded = outside = on_target = 0
    for i in range(n):
        approach, closing = R_all[i][:, 0], R_all[i][:, 1]
        rel = P - t_all[i]
        x, y, z = rel @ approach, rel @ closing, rel @ np.cross(approach, closing)
        slab = (x <= d_all[i]) & (np.abs(z) <= geometry.finger_half_breadth)
        slab &= np.abs(y) <= 0.5 * w_all[i] + contact_band
        if not slab.any():
            continue
        for side in (-1.0, 1.0):
            ys = side * y
            edge = slab & (ys >= ys[slab].max() - contact_band)
            q = P[edge] + side * gap * closing
            why = _unseen_side(q, depth, K, target_mask, tolerance, window_px)
            if why:
                flagged[i] = True
                occluded += why == "occluded"
                outside += why == "outside"
                on_target += why == "on_target"
                break
    return UnseenSides(flagged, occluded, outside, on_target)


def _unseen_side(
    q: NDArray[np.float64],
    depth: NDArray[np.floating],
    K: NDArray[np.float64],
    target_mask: NDArray[np.bool_] | None,
    tolerance: float,
    window_px: int,
) -> str:
    """Why the view did not see past the moved contact points ``q`` (see :func:`unseen_sides`):
    ``"occluded"``, ``"outside"``, ``"on_target"``, or ``""`` (it did, or cannot tell)."""
    seen = _observed_depth(q, depth, K, window_px)
    measured = np.isfinite(seen)
    if np.any(seen[measured] > q[measured, 2] + tolerance):
        return ""  # the line of sight passed this side
    if measured.any():
        return "occluded"
    if np.any(seen == _OUTSIDE):
        return "outside"
    if target_mask is not None:
        u, v, inside = _pixels(q, K, depth.shape[:2])
        if np.any(inside & target_mask[v, u]):
            return "on_target"
    return ""
