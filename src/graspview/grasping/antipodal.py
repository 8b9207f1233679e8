"""A CPU antipodal grasp planner emitting GraspNet-convention grasps (x = approach, y = closing).

Candidates come from two generators on a downsampled object cloud with PCA normals:

1. **Antipodal pairs**: point pairs whose connecting line lies inside the friction cone of both
   normals, no further apart than the gripper opening; approach directions are sampled around the
   closing axis (the pair's line).
2. **Surface approaches**: from one view the far side of an object is unseen, so pairs are rare;
   here the approach runs against a surface normal into the object (and, when gravity is known,
   straight down onto upward-facing surface), with closing axes sampled around the approach (plus
   the object's own wall directions and footprint axes for top-down approaches) and the pad centre
   a few millimetres to centimetres under the surface, never so deep that the fingertips reach the
   support.

With gravity known, the unseen volume under the observed surface is filled first
(:func:`complete_to_support`), so a visible front face is not mistaken for a thin wall.

Each candidate is evaluated on the object points between the pads (required width, at most the
opening less ``width_clearance`` each side; centring; antipodality: the normals at the two extreme
contacts must lie in the friction cone; and those extremes must be reached by the material under
the middle of the pads, not only under their edges, as on a chord off the axis of a cylinder
wider than the opening), re-centred
along the closing axis, and checked best-first against the scene cloud with the finger, palm,
wrist and camera boxes of :mod:`graspview.hardware.gripper` (gripper fully open, short approach
sweep). The score blends antipodality, centring, balance about the centre of mass and approach
direction; greedy NMS keeps distinct grasps.

Every grasp row has ``t`` = the contact centre (where the pads' centres should close) and
``depth`` = the geometry's ``pad_centre_behind_tip`` so post-processing places the TCP correctly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from graspview.grasping.base import GraspInputError, GraspSet, grasp_rotations
from graspview.grasping.postprocess import grasp_to_tcp
from graspview.hardware.gripper import (
    ROBOTIQ_2F85,
    GripperGeometry,
    SupportPlane,
    check_points,
    gripper_collisions,
    support_band,
)
from graspview.pointcloud.normals import estimate_normals as pointcloud_normals

#: Below this many object points there is no surface to estimate normals or contacts from.
MIN_OBJECT_POINTS = 20

# Codes returned by the numba evaluator.
_OK, _FEW_POINTS, _TOO_WIDE, _OUTSIDE_CONE, _PRUNED, _EDGE_CONTACT = 0, 1, 2, 3, 4, 5
_STATUS_NAMES = {
    _FEW_POINTS: "too few points",
    _TOO_WIDE: "too wide",
    _OUTSIDE_CONE: "outside cone",
    _PRUNED: "pruned (coarse pass)",
    _EDGE_CONTACT: "contact only at the pads' edges",
}


@dataclass(frozen=True)
class AntipodalConfig:
    """Tuning of :class:`AntipodalPlanner` (lengths in metres)."""

    object_voxel: float = 0.004
    max_object_points: int = 1200
    complete_support: bool = True  # with gravity known, fill the unseen volume under the surface
    max_completed_points: int = 2000
    # Drop completed points the camera saw through. Assumes the scene cloud was observed from the
    # camera frame's origin (one view); switch off for clouds fused from several views.
    carve_seen_free_space: bool = True
    free_space_tolerance: float = 0.01
    coarse_points: int = 800  # points used by the first (coarse) evaluation pass
    coarse_cone_slack: float = 0.15  # coarse antipodality may fall this far below the cone
    fine_fraction: float = 0.35  # share of the promising candidates evaluated on all points
    fine_min_candidates: int = 300
    scene_voxel: float = 0.006
    scene_crop_margin: float = 0.25  # keep scene points within this of the object's bounding box
    normal_neighbours: int = 12
    friction_coef: float = 0.7  # contacts must lie in the friction cone (2F-85 pads: mu ~0.7)
    n_pair_anchors: int = 64
    n_approaches: int = 8  # approach directions around each pair's closing axis
    n_surface_anchors: int = 64
    anchor_spacing: float = 0.015  # surface anchors: one per voxel of this size first
    n_closing_axes: int = 6  # closing axes around each surface approach (half circle)
    # Pad centre below the surface; negative values keep the tips high enough for flat objects.
    surface_depths: tuple[float, ...] = (-0.014, -0.002, 0.01, 0.022, 0.034)
    # Opening beyond the object's extent, each side. 4 mm lets the 2F-85 (85 mm) take objects up to
    # 77 mm across (a jar lid, a chips can, a cereal box's 70 mm side); with 8 mm they were "too
    # wide" and only off-axis grasps were left (issue 19).
    width_clearance: float = 0.004
    min_region_points: int = 8
    contact_band: float = 0.002  # points this close to an extreme count as its contact
    # The material under this middle share of the pads' breadth must reach both extremes along
    # the closing axis (within contact_band). WHY: an object wider than the opening (an 80 mm jar)
    # otherwise yields chords off its axis, touched only by the pads' edges with normals at the
    # edge of the friction cone: in clutter-removal runs these closed on nothing or slipped as
    # the object squeezed out sideways (issue 19). A bar across the pads (a kettle's handle) or a
    # face reaches its extremes under the middle too, so it keeps its grasps.
    contact_breadth_fraction: float = 0.5
    collision_margin: float = 0.002  # as execution checks it (grasping.execute)
    # A stray point (a flying pixel) is not a wall: this many points inside a box make a hit.
    collision_min_points: int = 2
    tip_clearance: float = 0.0025  # fingertips stop this far above the support
    approach_sweep: float = 0.10  # the pre-grasp offset: the path execution checks too
    # The support under the object: estimated from the scene around the object's footprint; its
    # points are not obstacles, the gripper's lowest corner is checked against its height instead.
    support_ring_m: float = 0.05
    # Scene points this close above the support are the support itself (its noise): 2.5 robust
    # sigmas of the support's measured height spread, clipped to this range.
    support_band_limits: tuple[float, float] = (0.004, 0.008)
    support_min_points: int = 30
    weight_antipodal: float = 0.35
    weight_centring: float = 0.2  # material centred between the pads
    weight_balance: float = 0.2  # closing line near the centre of mass
    weight_approach: float = 0.25
    balance_sigma: float = 0.025
    nms_translation: float = 0.01
    nms_rotation_deg: float = 30.0
    max_grasps: int = 32
    collision_chunk: int = 64


def voxel_downsample(points: NDArray[np.float64], voxel: float) -> NDArray[np.float64]:
    """One point (the first) per occupied voxel; order-stable so results are deterministic."""
    if points.shape[0] == 0 or voxel <= 0:
        return points
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return points[np.sort(first)]


def estimate_normals(points: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    """Unit PCA normals (smallest-eigenvalue direction of the k-neighbourhood), oriented away from
    the cloud's centroid (right for convex parts; the planner's antipodality uses |n . axis| so a
    wrong sign there costs nothing)."""
    return pointcloud_normals(points, k, outward_from=points.mean(axis=0))


def support_height(
    object_points: NDArray[np.float64],
    scene_points: NDArray[np.float64],
    gravity: NDArray[np.float64],
    *,
    ring: float = 0.05,
    min_points: int = 30,
    bin_size: float = 0.002,
) -> tuple[float, NDArray[np.float64]] | None:
    """Height (along ``-gravity``) of the surface the object stands on and its own points'
    heights relative to it (for :func:`~graspview.hardware.gripper.support_band`), or ``None``
    if unseen.

    The scene around the object's footprint (within ``ring`` horizontally, not on the object) at
    or below the object's lowest observed point: the most populated height there (a 2 mm histogram
    mode) is the support, normally the table. WHY: from one view the object's own lowest point is
    rarely its bottom (a flat ruler shows only its top face; a tall object's foot is often
    occluded), and a grasp that stops there never closes around the object.

    """
    g = gravity / np.linalg.norm(gravity)
    up = -g
    if len(scene_points) == 0 or len(object_points) == 0:
        return None
    u, v = _perpendicular_basis(up[None, :])
    foot = np.c_[object_points @ u[0], object_points @ v[0]]
    h_obj = float((object_points @ up).min())
    h = scene_points @ up
    low = (h <= h_obj + 0.005) & (h >= h_obj - 0.3)
    if int(low.sum()) < min_points:
        return None
    cand = scene_points[low]
    footprint = voxel_downsample(np.c_[foot, np.zeros(len(foot))], 0.005)[:, :2]
    d, _ = cKDTree(footprint).query(np.c_[cand @ u[0], cand @ v[0]], distance_upper_bound=ring)
    # The object's own points are in the scene cloud too; they are not its support.
    d_obj, _ = cKDTree(object_points).query(cand, distance_upper_bound=0.008)
    near = np.isfinite(d) & ~np.isfinite(d_obj)
    if int(near.sum()) < min_points:
        return None
    heights = h[low][near]
    lo = float(heights.min())
    bins = np.floor((heights - lo) / bin_size).astype(np.int64)
    mode = int(np.argmax(np.bincount(bins)))
    support = float(np.median(heights[bins == mode]))
    return support, heights - support


def complete_to_support(
    points: NDArray[np.float64],
    gravity: NDArray[np.float64],
    voxel: float,
    footprint_neighbours: int = 12,
    dilation: float = 0.004,
    floor_height: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fill the space under every observed point down to the support (``floor_height`` along
    ``-gravity``, else the object's lowest point) and return the added points with horizontal
    normals.

    WHY: from one view the far side of an object is unseen, so the observed front face alone looks
    like a thin wall that any grasp can pinch. Objects rest on a support, so the column under each
    observed surface point is (conservatively) taken as occupied. The added points get the outward
    normal of the nearest edge of the footprint's convex hull (vertical walls), which is what
    antipodality needs at a hidden contact.
    """
    g = gravity / np.linalg.norm(gravity)
    up = -g
    height = points @ up
    floor = float(height.min())
    if floor_height is not None:
        floor = min(floor, float(floor_height))
    u, v = _perpendicular_basis(up[None, :])
    u, v = u[0], v[0]
    seeds = voxel_downsample(points, 1.5 * voxel)
    seed_h = seeds @ up
    # Half-voxel vertical steps: even a few-millimetre-thin object (a ruler) gets wall points.
    step_h = 0.5 * voxel
    n_steps = np.floor((seed_h - floor) / step_h).astype(np.int64)
    total = int(n_steps.sum())
    if total == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    owner = np.repeat(np.arange(seeds.shape[0]), n_steps)
    step = np.arange(total) - np.repeat(np.cumsum(n_steps) - n_steps, n_steps) + 1
    added = seeds[owner] - (step * step_h)[:, None] * up[None, :]
    added = voxel_downsample(added, step_h)
    # Horizontal outward normals from the local footprint: in the plane normal to gravity, a cell
    # on the footprint's boundary lies away from the centroid of its neighbouring cells. Interior
    # points (short vectors) are dropped: only a shell can be a contact or stop a finger, and the
    # fingers are thicker than the shell.
    foot = np.c_[points @ u, points @ v]
    added_2d = np.c_[added @ u, added @ v]
    cells = np.unique(np.floor(np.concatenate([foot, added_2d]) / voxel).astype(np.int64), axis=0)
    centres = (cells + 0.5) * voxel
    k = int(min(footprint_neighbours, centres.shape[0]))
    _, nbr = cKDTree(centres).query(added_2d, k=k)
    n2 = added_2d - centres[nbr.reshape(added_2d.shape[0], -1)].mean(axis=1)
    length = np.linalg.norm(n2, axis=1)
    shell = length > 0.3 * voxel
    added, n2 = added[shell], n2[shell] / length[shell, None]
    # The far silhouette seen from above lies inside an object's widest section (a fruit's
    # equator), so the hidden walls are pushed out a little: conservative for collisions.
    added = added + dilation * (n2[:, [0]] * u[None, :] + n2[:, [1]] * v[None, :])
    added_normals = n2[:, [0]] * u[None, :] + n2[:, [1]] * v[None, :]
    return added, added_normals


def seen_free(
    points_cam: NDArray[np.float64],
    observed_cam: NDArray[np.float64],
    voxel: float,
    tolerance: float,
) -> NDArray[np.bool_]:
    """Which ``points_cam`` lie in space the camera (at the frame's origin) saw through: along the
    ray to the point it observed a surface more than ``tolerance`` beyond the point.

    WHY: support completion fills the space under a handle's arch too; the camera seeing the lid
    through the arch proves that space empty. Rays are binned on (x/z, y/z) with bins about one
    voxel wide at the points' depth; rays with no observation prove nothing.
    """
    z_obs = observed_cam[:, 2]
    front = z_obs > 1e-6
    obs = observed_cam[front]
    if obs.shape[0] == 0 or points_cam.shape[0] == 0:
        return np.zeros(points_cam.shape[0], dtype=bool)
    depth = float(np.median(points_cam[:, 2]))
    if depth <= 1e-6:
        return np.zeros(points_cam.shape[0], dtype=bool)
    bin_size = voxel / depth
    uv_pts = points_cam[:, :2] / np.maximum(points_cam[:, 2:3], 1e-6)
    lo = uv_pts.min(axis=0) - bin_size
    hi = uv_pts.max(axis=0) + bin_size
    uv_obs = obs[:, :2] / obs[:, 2:3]
    inside = np.all((uv_obs >= lo) & (uv_obs <= hi), axis=1)
    uv_obs, z_in = uv_obs[inside], obs[inside, 2]
    dims = np.floor((hi - lo) / bin_size).astype(np.int64) + 1
    nearest = np.full(int(dims[0] * dims[1]), np.inf)
    cell_obs = np.floor((uv_obs - lo) / bin_size).astype(np.int64)
    np.minimum.at(nearest, cell_obs[:, 0] * dims[1] + cell_obs[:, 1], z_in)
    cell_pts = np.clip(np.floor((uv_pts - lo) / bin_size).astype(np.int64), 0, dims - 1)
    seen_depth = nearest[cell_pts[:, 0] * dims[1] + cell_pts[:, 1]]
    return np.isfinite(seen_depth) & (seen_depth > points_cam[:, 2] + tolerance)


def complete_unseen(
    points: NDArray[np.float64],
    gravity: NDArray[np.float64],
    observed: NDArray[np.float64],
    voxel: float,
    *,
    carve_seen_free_space: bool,
    free_space_tolerance: float,
    max_points: int,
    rng: np.random.Generator,
    floor_height: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points (and horizontal normals) filling the unseen volume under ``points`` down to the
    support (:func:`complete_to_support`; ``floor_height`` is its height when known), minus those
    in space the camera saw through (:func:`seen_free` against ``observed``, when
    ``carve_seen_free_space``), at most ``max_points`` of them (a random subset)."""
    added, added_normals = complete_to_support(points, gravity, voxel, floor_height=floor_height)
    if carve_seen_free_space and added.shape[0]:
        free = seen_free(added, observed, voxel, free_space_tolerance)
        added, added_normals = added[~free], added_normals[~free]
    if added.shape[0] > max_points:
        pick = np.sort(rng.choice(added.shape[0], max_points, replace=False))
        added, added_normals = added[pick], added_normals[pick]
    return added, added_normals


def _stratified_anchors(
    points: NDArray[np.float64], spacing: float, max_count: int, rng: np.random.Generator
) -> NDArray[np.int64]:
    """Indices of up to ``max_count`` anchor points, one per ``spacing`` voxel first (coverage of
    small parts such as handles), topped up at random."""
    keys = np.floor((points - points.min(axis=0)) / spacing).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    first = rng.permutation(first)[:max_count]
    if first.size < max_count:
        rest = np.setdiff1d(np.arange(points.shape[0]), first)
        extra = rng.choice(rest, size=min(max_count - first.size, rest.size), replace=False)
        first = np.concatenate([first, extra])
    return np.sort(first)


def _perpendicular_basis(
    axis: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors (N, 3) completing each unit ``axis`` (N, 3) to an orthonormal basis."""
    helper = np.where(
        np.abs(axis[:, [0]]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    )
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axis, u)
    return u, v


def _use_object_axes(
    pts: NDArray[np.float64],
    normals: NDArray[np.float64],
    approach: NDArray[np.float64],
    closing: NDArray[np.float64],
    gravity: NDArray[np.float64],
) -> None:
    """Put the object's own horizontal axes among the top-down approaches' ``closing`` axes."""
    # For the top-down approaches, use the object's own horizontal axes: the two dominant
    # directions of the side-wall normals (a box's faces) and the footprint's principal
    # axes (an elongated object wants closing across). Each replaces the nearest of the
    # uniformly sampled axes.
    g = gravity / np.linalg.norm(gravity)
    gu, gv = _perpendicular_basis(g[None, :])
    gu, gv = gu[0], gv[0]
    foot = np.c_[pts @ gu, pts @ gv]
    _, vecs = np.linalg.eigh(np.cov(foot.T))
    axes_2d = [vecs[:, 1], vecs[:, 0]]
    n_h = np.c_[normals @ gu, normals @ gv]
    wall = np.linalg.norm(n_h, axis=1) > 0.7
    if int(wall.sum()) >= 10:
        ang = np.mod(np.arctan2(n_h[wall, 1], n_h[wall, 0]), np.pi)
        hist, edges = np.histogram(ang, bins=36, range=(0.0, np.pi))
        for b in np.argsort(-hist)[:2]:
            if hist[b] > 0:
                a = 0.5 * (edges[b] + edges[b + 1])
                axes_2d.insert(0, np.array([np.cos(a), np.sin(a)]))
    is_down = np.flatnonzero(approach @ g > np.cos(np.deg2rad(1.0)))
    replaced = np.zeros((is_down.size, closing.shape[1]), dtype=bool)
    for a2 in axes_2d[: closing.shape[1]]:
        axis3 = a2[0] * gu + a2[1] * gv
        align = np.abs(closing[is_down] @ axis3)
        align[replaced] = -1.0
        best = np.argmax(align, axis=1)
        closing[is_down, best] = axis3
        replaced[np.arange(is_down.size), best] = True


@njit(cache=True)
def _pad_window_extent(
    points: NDArray[np.float64],
    R: NDArray[np.float64],
    cx: float,
    cy: float,
    cz: float,
    x_lo: float,
    x_hi: float,
    half_height: float,
    half_open: float,
    reach_sq: float,
) -> tuple[int, float, float, float, float]:
    """Points inside one candidate's open pad window: count, sums of x and z, y range."""
    y_min = 1e9
    y_max = -1e9
    count = 0
    sum_x = 0.0
    sum_z = 0.0
    for i in range(points.shape[0]):
        dx = points[i, 0] - cx
        dy = points[i, 1] - cy
        dz = points[i, 2] - cz
        if dx * dx + dy * dy + dz * dz > reach_sq:
            continue
        lx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
        if lx < x_lo or lx > x_hi:
            continue
        lz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
        if lz < -half_height or lz > half_height:
            continue
        ly = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
        if ly < -half_open or ly > half_open:
            continue
        count += 1
        sum_x += lx
        sum_z += lz
        if ly < y_min:
            y_min = ly
        if ly > y_max:
            y_max = ly
    return count, sum_x, sum_z, y_min, y_max


@njit(cache=True)
def _extreme_contact_alignment(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    R: NDArray[np.float64],
    cx: float,
    cy: float,
    cz: float,
    x_lo: float,
    x_hi: float,
    half_height: float,
    reach_sq: float,
    y_min: float,
    y_max: float,
    band: float,
) -> float:
    """Antipodality of one candidate: the worse of the best-aligned normals at its two extremes."""
    # Antipodality: how well the normals at each extreme contact line up with the closing axis.
    lo_best = 0.0
    hi_best = 0.0
    for i in range(points.shape[0]):
        dx = points[i, 0] - cx
        dy = points[i, 1] - cy
        dz = points[i, 2] - cz
        if dx * dx + dy * dy + dz * dz > reach_sq:
            continue
        lx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
        lz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
        if lx < x_lo or lx > x_hi or lz < -half_height or lz > half_height:
            continue
        ly = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
        ny = abs(R[0, 1] * normals[i, 0] + R[1, 1] * normals[i, 1] + R[2, 1] * normals[i, 2])
        # The best-aligned normal near each extreme: PCA normals at edges of thin parts mix in
        # the adjacent face, so a mean would reject good edge contacts.
        if y_min <= ly <= y_min + band and ny > lo_best:
            lo_best = ny
        if y_max - band <= ly <= y_max and ny > hi_best:
            hi_best = ny
    return min(lo_best, hi_best)


@njit(cache=True)
def _edge_contact(
    points: NDArray[np.float64],
    R: NDArray[np.float64],
    cx: float,
    cy: float,
    cz: float,
    x_lo: float,
    x_hi: float,
    middle_half_breadth: float,
    half_open: float,
    reach_sq: float,
    y_min: float,
    y_max: float,
    band: float,
) -> bool:
    """Whether either extreme along the closing axis is reached only near the pads' edges: the
    material under the middle of the pads (``middle_half_breadth`` of their z) stops short of it
    by more than ``band``."""
    _, _, _, lo, hi = _pad_window_extent(
        points, R, cx, cy, cz, x_lo, x_hi, middle_half_breadth, half_open, reach_sq
    )
    return lo - y_min > band or y_max - hi > band


@njit(cache=True)
def _evaluate_candidates(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    rotations: NDArray[np.float64],
    centres: NDArray[np.float64],
    x_lo: float,
    x_hi: float,
    half_height: float,
    half_open: float,
    max_extent: float,
    min_points: int,
    band: float,
    contact_half_breadth: float,
    with_contacts: bool,
) -> tuple[
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """For each candidate frame: status, object extent along y, y shift to centre it, antipodality
    of the extreme contacts, and centring (1 = material centred between the pads)."""
    n_cand = rotations.shape[0]
    status = np.zeros(n_cand, dtype=np.int64)
    extent = np.zeros(n_cand)
    shift = np.zeros(n_cand)
    antipodal = np.zeros(n_cand)
    centring = np.zeros(n_cand)
    reach_sq = half_open * half_open + max(x_lo * x_lo, x_hi * x_hi) + half_height * half_height
    for c in range(n_cand):
        R = rotations[c]
        cx, cy, cz = centres[c, 0], centres[c, 1], centres[c, 2]
        count, sum_x, sum_z, y_min, y_max = _pad_window_extent(
            points, R, cx, cy, cz, x_lo, x_hi, half_height, half_open, reach_sq
        )
        if count < min_points:
            status[c] = _FEW_POINTS
            continue
        extent[c] = y_max - y_min
        if extent[c] > max_extent:
            status[c] = _TOO_WIDE
            continue
        shift[c] = 0.5 * (y_min + y_max)
        if not with_contacts:
            continue
        antipodal[c] = _extreme_contact_alignment(
            points,
            normals,
            R,
            cx,
            cy,
            cz,
            x_lo,
            x_hi,
            half_height,
            reach_sq,
            y_min,
            y_max,
            band,
        )
        if contact_half_breadth < half_height and _edge_contact(
            points, R, cx, cy, cz, x_lo, x_hi, contact_half_breadth, half_open, reach_sq,
            y_min, y_max, band,
        ):  # fmt: skip
            status[c] = _EDGE_CONTACT
            continue
        mid_x = 0.5 * (x_lo + x_hi)
        half_x = 0.5 * (x_hi - x_lo)
        off_x = abs(sum_x / count - mid_x) / half_x
        off_z = abs(sum_z / count) / half_height
        centring[c] = max(0.0, 1.0 - 0.5 * (off_x + off_z))
    return status, extent, shift, antipodal, centring


def centre_between_pads(
    points: NDArray[np.float64],
    rotations: NDArray[np.float64],
    centres: NDArray[np.float64],
    geometry: GripperGeometry = ROBOTIQ_2F85,
    *,
    max_extent: float | None = None,
    min_points: int = 8,
) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """Centre grasps on the material their open pads would close on.

    For each grasp (GraspNet rotation (N, 3, 3) and pad-centre point (N, 3)), the ``points`` inside
    the fully open gripper's pad window (the pads' length along the approach, their breadth across
    it, the whole opening along the closing axis) give the extent along the closing axis; the
    grasp moves along that axis to the extent's middle. Returns ``(ok, centred, extent)``: ``ok``
    is False where fewer than ``min_points`` points lie in the window or the extent exceeds
    ``max_extent`` (default: the opening).
    """
    geo = geometry
    n = rotations.shape[0]
    if n == 0 or points.shape[0] == 0:
        return np.zeros(n, dtype=bool), np.asarray(centres, dtype=np.float64), np.zeros(n)
    R = np.ascontiguousarray(rotations, dtype=np.float64)
    t = np.ascontiguousarray(centres, dtype=np.float64)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    status, extent, shift, _, _ = _evaluate_candidates(
        pts,
        np.zeros_like(pts),
        R,
        t,
        geo.pad_centre_behind_tip - geo.pad_length,
        geo.pad_centre_behind_tip,
        geo.finger_half_breadth,
        geo.max_width / 2.0,
        geo.max_width if max_extent is None else float(max_extent),
        int(min_points),
        0.0,
        geo.finger_half_breadth,
        False,
    )
    return status == _OK, t + shift[:, None] * R[:, :, 1], extent


@dataclass(frozen=True)
class _ObjectModel:
    """The object as the planner models it: its downsampled points with normals, the solid (those
    plus the completed unseen volume, with normals) and, with gravity known, the support under it
    (``floor``: its height along ``-gravity``; ``plane``: None where it was not seen)."""

    pts: NDArray[np.float64]
    normals: NDArray[np.float64]
    solid: NDArray[np.float64]
    solid_normals: NDArray[np.float64]
    gravity: NDArray[np.float64] | None
    floor: float | None
    plane: SupportPlane | None


@dataclass(frozen=True)
class _Evaluated:
    """The candidates that passed both evaluation passes, re-centred between the pads: frames,
    pad centres, the object's extent along the closing axis, antipodality and centring."""

    rotations: NDArray[np.float64]
    centres: NDArray[np.float64]
    extent_y: NDArray[np.float64]
    antipodal: NDArray[np.float64]
    centring: NDArray[np.float64]


class AntipodalPlanner:
    """CPU grasp planner (see the module docstring); a :class:`~.base.GraspPlanner`."""

    name = "antipodal"

    def __init__(
        self, config: AntipodalConfig | None = None, geometry: GripperGeometry = ROBOTIQ_2F85
    ) -> None:
        self.config = config or AntipodalConfig()
        self.geometry = geometry

    # -- candidate generators -----------------------------------------------------------------
    def _pair_candidates(
        self, pts: NDArray[np.float64], normals: NDArray[np.float64], rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        cfg, geo = self.config, self.geometry
        n_anchor = min(cfg.n_pair_anchors, pts.shape[0])
        anchors = rng.choice(pts.shape[0], size=n_anchor, replace=False)
        p, n = pts[anchors], normals[anchors]
        d = pts[None, :, :] - p[:, None, :]  # (A, N, 3)
        dist = np.linalg.norm(d, axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            d_hat = d / dist[..., None]
        cos_cone = np.cos(np.arctan(cfg.friction_coef))
        max_sep = geo.max_width - 2.0 * cfg.width_clearance
        ok = (dist > 0.005) & (dist < max_sep)
        ok &= np.abs(np.einsum("anj,aj->an", d_hat, n)) >= cos_cone
        ok &= np.abs(np.einsum("anj,nj->an", d_hat, normals)) >= cos_cone
        ok &= np.abs(normals @ n.T).T >= cos_cone
        rows, cols = np.nonzero(ok)
        if rows.size == 0:
            return np.zeros((0, 3, 3)), np.zeros((0, 3))
        # One partner per anchor: the best aligned (ties -> the first).
        quality = np.abs(np.einsum("kj,kj->k", d_hat[rows, cols], n[rows]))
        order = np.lexsort((-quality, rows))
        first = np.r_[True, rows[order][1:] != rows[order][:-1]]
        rows, cols = rows[order][first], cols[order][first]
        axis = d_hat[rows, cols]
        centre = 0.5 * (p[rows] + pts[cols])
        u, v = _perpendicular_basis(axis)
        angles = 2.0 * np.pi * np.arange(cfg.n_approaches) / cfg.n_approaches
        approach = (
            np.cos(angles)[None, :, None] * u[:, None, :]
            + np.sin(angles)[None, :, None] * v[:, None, :]
        )
        closing = np.repeat(axis[:, None, :], cfg.n_approaches, axis=1)
        R = grasp_rotations(approach.reshape(-1, 3), closing.reshape(-1, 3))
        return R, np.repeat(centre, cfg.n_approaches, axis=0)

    def _surface_candidates(
        self,
        pts: NDArray[np.float64],
        normals: NDArray[np.float64],
        rng: np.random.Generator,
        gravity: NDArray[np.float64] | None,
        floor_height: float | None = None,
        tip_clearance: float | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        cfg, geo = self.config, self.geometry
        tip_clearance = cfg.tip_clearance if tip_clearance is None else tip_clearance
        anchors = _stratified_anchors(pts, cfg.anchor_spacing, cfg.n_surface_anchors, rng)
        approach = -normals[anchors]
        if gravity is not None:
            # Also approach straight along gravity from upward-facing anchors: top-down grasps are
            # the preferred kind, and PCA normals on small curved parts (a handle bar) tilt.
            g = gravity / np.linalg.norm(gravity)
            facing_up = (normals[anchors] @ -g > 0.3) & (approach @ g < np.cos(np.deg2rad(20.0)))
            anchors = np.concatenate([anchors, anchors[facing_up]])
            approach = np.concatenate([approach, np.tile(g, (int(facing_up.sum()), 1))])
        n_anchor = anchors.size
        u, v = _perpendicular_basis(approach)
        angles = np.pi * np.arange(cfg.n_closing_axes) / cfg.n_closing_axes
        closing = (
            np.cos(angles)[None, :, None] * u[:, None, :]
            + np.sin(angles)[None, :, None] * v[:, None, :]
        )
        if gravity is not None:
            _use_object_axes(pts, normals, approach, closing, gravity)
        depths = np.asarray(cfg.surface_depths)
        n_a, n_c, n_d = n_anchor, cfg.n_closing_axes, depths.size
        app = np.broadcast_to(approach[:, None, None, :], (n_a, n_c, n_d, 3)).reshape(-1, 3)
        clo = np.broadcast_to(closing[:, :, None, :], (n_a, n_c, n_d, 3)).reshape(-1, 3)
        depth = np.broadcast_to(depths[None, :], (n_a, n_d)).copy()
        if gravity is not None:
            # Never deeper than keeps the fingertips just above the support (else the object's
            # lowest point along gravity): flat objects get their deepest feasible grasp.
            g = gravity / np.linalg.norm(gravity)
            down = approach @ g
            height = pts @ -g
            floor = float(height.min()) if floor_height is None else floor_height
            clearance = height[anchors] - floor - tip_clearance
            with np.errstate(divide="ignore", invalid="ignore"):
                s_max = np.where(down > 0.2, clearance / down - geo.pad_centre_behind_tip, np.inf)
            depth = np.minimum(depth, s_max[:, None])
        centre = pts[anchors][:, None, :] + depth[:, :, None] * approach[:, None, :]
        centre = np.broadcast_to(centre[:, None, :, :], (n_a, n_c, n_d, 3)).reshape(-1, 3)
        return grasp_rotations(app, clo), np.ascontiguousarray(centre)

    # -- planning -----------------------------------------------------------------------------
    def plan(
        self,
        object_points_cam: NDArray[np.float64],
        scene_points_cam: NDArray[np.float64],
        *,
        rng: np.random.Generator | None = None,
        approach_hint_cam: NDArray[np.float64] | None = None,
        gravity_cam: NDArray[np.float64] | None = None,
    ) -> GraspSet:
        """Grasps on the object, camera frame, best first (see the GraspPlanner protocol).

        ``approach_hint_cam``: a preferred approach direction (e.g. base -z in the camera frame);
        without it approaches along the camera's line of sight score best, since that side of the
        object is the observed, free one. ``gravity_cam``: base -z in the camera frame; with it the
        unseen volume under the observed surface is taken as occupied (see
        :func:`complete_to_support`).
        """
        rng = np.random.default_rng(0) if rng is None else rng
        obj = check_points(object_points_cam, "object_points_cam", allow_empty=True)
        scene = check_points(scene_points_cam, "scene_points_cam", allow_empty=True)
        pts = self._object_points(obj, rng)
        if isinstance(pts, GraspSet):
            return pts
        model = self._object_model(pts, obj, scene, gravity_cam, rng)
        rotations, centres = self._candidates(model, rng)
        evaluated = self._evaluate(model, rotations, centres, rng)
        if isinstance(evaluated, GraspSet):
            return evaluated
        cands = self._scored(model, evaluated, approach_hint_cam)
        return self._collision_free(cands, model, scene)

    def _object_points(
        self, obj: NDArray[np.float64], rng: np.random.Generator
    ) -> NDArray[np.float64] | GraspSet:
        """The object cloud downsampled for planning, or an empty set saying why there is none."""
        cfg = self.config
        if obj.shape[0] < MIN_OBJECT_POINTS:
            return GraspSet.empty(
                f"too_few_points: {obj.shape[0]} object points (need >= {MIN_OBJECT_POINTS})"
            )
        pts = voxel_downsample(obj, cfg.object_voxel)
        if pts.shape[0] > cfg.max_object_points:
            pts = pts[np.sort(rng.choice(pts.shape[0], cfg.max_object_points, replace=False))]
        if pts.shape[0] < MIN_OBJECT_POINTS:
            return GraspSet.empty(
                f"too_few_points: {pts.shape[0]} object points after {cfg.object_voxel} m voxels "
                f"(need >= {MIN_OBJECT_POINTS})"
            )
        extent = np.ptp(pts, axis=0)
        if float(np.max(extent)) < 0.004:
            return GraspSet.empty("degenerate_object: the object points span less than 4 mm")
        return pts

    def _object_model(
        self,
        pts: NDArray[np.float64],
        obj: NDArray[np.float64],
        scene: NDArray[np.float64],
        gravity_cam: NDArray[np.float64] | None,
        rng: np.random.Generator,
    ) -> _ObjectModel:
        """Normals, gravity, the support under the object and the solid completed down to it."""
        cfg = self.config
        normals = estimate_normals(pts, cfg.normal_neighbours)
        solid, solid_normals = pts, normals
        gravity = None
        if gravity_cam is not None:
            gravity = np.asarray(gravity_cam, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(gravity)) or np.linalg.norm(gravity) < 1e-9:
                raise GraspInputError("gravity_cam must be a finite non-zero 3-vector")
        floor = None
        plane: SupportPlane | None = None
        if gravity is not None:
            support = support_height(
                pts, scene, gravity, ring=cfg.support_ring_m, min_points=cfg.support_min_points
            )
            if support is not None:
                floor = support[0]
                band = support_band(support[1], cfg.support_band_limits)
                plane = SupportPlane(-gravity, floor, band)
        if gravity is not None and cfg.complete_support:
            added, added_normals = complete_unseen(
                pts,
                gravity,
                np.concatenate([scene, obj]) if scene.shape[0] else obj,
                cfg.object_voxel,
                carve_seen_free_space=cfg.carve_seen_free_space,
                free_space_tolerance=cfg.free_space_tolerance,
                max_points=cfg.max_completed_points,
                rng=rng,
                floor_height=floor,
            )
            solid = np.concatenate([pts, added])
            solid_normals = np.concatenate([normals, added_normals])
        return _ObjectModel(pts, normals, solid, solid_normals, gravity, floor, plane)

    def _candidates(
        self, model: _ObjectModel, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pair candidates, then surface candidates: rotations (N, 3, 3) and pad centres (N, 3)."""
        cfg, plane = self.config, model.plane
        R_pair, c_pair = self._pair_candidates(model.pts, model.normals, rng)
        # Fingertips stay above the support's noise too, not only above its fitted plane.
        clearance = cfg.tip_clearance if plane is None else max(cfg.tip_clearance, 0.5 * plane.band)
        R_surf, c_surf = self._surface_candidates(
            model.pts, model.normals, rng, model.gravity, model.floor, clearance
        )
        rotations = np.ascontiguousarray(np.concatenate([R_pair, R_surf]))
        centres = np.ascontiguousarray(np.concatenate([c_pair, c_surf]))
        return rotations, centres

    def _pad_window(self) -> tuple[float, float, float, float, float, int, float, float]:
        """The evaluator's window and limits: the pads' x range, half breadth and half opening,
        the widest extent that fits, the fewest points between the pads, the contact band and the
        half breadth of the pads' middle, whose material must reach the extremes."""
        cfg, geo = self.config, self.geometry
        depth = geo.pad_centre_behind_tip
        x_hi = depth
        x_lo = depth - geo.pad_length
        return (
            x_lo,
            x_hi,
            geo.finger_half_breadth,
            geo.max_width / 2.0,
            geo.max_width - 2.0 * cfg.width_clearance,
            cfg.min_region_points,
            cfg.contact_band,
            cfg.contact_breadth_fraction * geo.finger_half_breadth,
        )

    def _evaluate(
        self,
        model: _ObjectModel,
        rotations: NDArray[np.float64],
        centres: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> _Evaluated | GraspSet:
        """Both evaluation passes: the candidates that pass, or an empty set saying why none did."""
        evaluate_args = self._pad_window()
        solid_c = np.ascontiguousarray(model.solid)
        solid_n = np.ascontiguousarray(model.solid_normals)
        # Coarse-to-fine: every candidate is first evaluated on a subsample (rough extent to
        # re-centre, rough antipodality and centring); only the most promising ones are evaluated
        # again on all points, re-centred (the first window may have cut the object off).
        cos_cone = np.cos(np.arctan(self.config.friction_coef))
        status, shift = self._coarse_pass(
            solid_c, solid_n, rotations, centres, evaluate_args, cos_cone, rng
        )
        centres = np.ascontiguousarray(centres + shift[:, None] * rotations[:, :, 1])
        first_ok = status == _OK
        status2, extent_y, _, antip, centring = _evaluate_candidates(
            solid_c, solid_n, rotations[first_ok], centres[first_ok], *evaluate_args, True
        )
        status[first_ok] = status2
        antip_all = np.zeros(status.size)
        antip_all[first_ok] = antip
        outside_cone = (status == _OK) & (antip_all < cos_cone)
        status[outside_cone] = _OUTSIDE_CONE
        valid = status == _OK
        if not np.any(valid):
            return self._none_valid(status)
        ok_local = valid[first_ok]
        idx = np.flatnonzero(valid)
        return _Evaluated(
            rotations[idx], centres[idx], extent_y[ok_local], antip[ok_local], centring[ok_local]
        )

    def _coarse_pass(
        self,
        solid_c: NDArray[np.float64],
        solid_n: NDArray[np.float64],
        rotations: NDArray[np.float64],
        centres: NDArray[np.float64],
        evaluate_args: tuple[float, float, float, float, float, int, float, float],
        cos_cone: float,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Every candidate on a subsample, all but the most promising pruned: status, y shift."""
        cfg = self.config
        pick = np.arange(solid_c.shape[0])
        if pick.size > cfg.coarse_points:
            pick = np.sort(rng.choice(pick.size, cfg.coarse_points, replace=False))
        coarse_args = (
            *evaluate_args[:5],
            max(2, cfg.min_region_points * pick.size // solid_c.shape[0]),
        )
        status, _, shift, antip_c, centring_c = _evaluate_candidates(
            np.ascontiguousarray(solid_c[pick]),
            np.ascontiguousarray(solid_n[pick]),
            rotations,
            centres,
            *coarse_args,
            cfg.contact_band,
            self.geometry.finger_half_breadth,  # the edge test needs every point: fine pass only
            True,
        )
        status[(status == _OK) & (antip_c < cos_cone - cfg.coarse_cone_slack)] = _OUTSIDE_CONE
        promising = np.flatnonzero(status == _OK)
        n_fine = max(cfg.fine_min_candidates, int(cfg.fine_fraction * promising.size))
        if promising.size > n_fine:
            prelim = (
                cfg.weight_antipodal * antip_c[promising]
                + cfg.weight_centring * centring_c[promising]
            )
            dropped = promising[np.argsort(-prelim, kind="stable")[n_fine:]]
            status[dropped] = _PRUNED
        return status, shift

    def _none_valid(self, status: NDArray[np.int64]) -> GraspSet:
        """The empty set when no candidate passed, its reason counting why each one failed."""
        counts = {name: int(np.sum(status == code)) for code, name in _STATUS_NAMES.items()}
        detail = ", ".join(f"{n} {name}" for name, n in counts.items() if n)
        if counts["too wide"] > 0:
            return GraspSet.empty(
                f"too_wide: no candidate fits the {self.geometry.max_width * 1000:.0f} mm opening "
                f"with clearance and contacts in the friction cone ({detail})"
            )
        return GraspSet.empty(f"no_contact: no candidate closes on enough object points ({detail})")

    def _scored(
        self,
        model: _ObjectModel,
        evaluated: _Evaluated,
        approach_hint_cam: NDArray[np.float64] | None,
    ) -> GraspSet:
        """The evaluated candidates as grasp rows, best score first."""
        cfg, geo = self.config, self.geometry
        R = evaluated.rotations
        centre = evaluated.centres
        approach = R[:, :, 0]
        # Balance: the closing line should pass near the centre of mass (less torque to slip).
        com_offset = model.solid.mean(axis=0) - centre
        com_perp = com_offset - np.sum(com_offset * R[:, :, 1], axis=1, keepdims=True) * R[:, :, 1]
        balance = np.exp(-np.sum(com_perp**2, axis=1) / (2.0 * cfg.balance_sigma**2))
        if approach_hint_cam is None:
            ray = centre / np.maximum(np.linalg.norm(centre, axis=1, keepdims=True), 1e-9)
            approach_term = np.clip(np.sum(approach * ray, axis=1), 0.0, 1.0)
        else:
            hint = np.asarray(approach_hint_cam, dtype=np.float64).reshape(3)
            hint = hint / max(float(np.linalg.norm(hint)), 1e-12)
            approach_term = np.clip(approach @ hint, 0.0, 1.0)
        score = (
            cfg.weight_antipodal * evaluated.antipodal
            + cfg.weight_centring * evaluated.centring
            + cfg.weight_balance * balance
            + cfg.weight_approach * approach_term
        )
        widths = np.minimum(evaluated.extent_y + 2.0 * cfg.width_clearance, geo.max_width)
        return GraspSet.from_arrays(
            score,
            widths,
            R,
            centre,
            heights=2.0 * geo.finger_half_breadth,
            depths=geo.pad_centre_behind_tip,
            frame="cam",
        ).sorted()

    def _collision_free(
        self, cands: GraspSet, model: _ObjectModel, scene: NDArray[np.float64]
    ) -> GraspSet:
        """The distinct candidates, best first, whose open gripper clears the scene and support."""
        cfg, geo, solid, plane = self.config, self.geometry, model.solid, model.plane
        # Collision against the scene (and the object itself: fingers must not land on it).
        lo = solid.min(axis=0) - cfg.scene_crop_margin
        hi = solid.max(axis=0) + cfg.scene_crop_margin
        if scene.shape[0]:
            scene = voxel_downsample(
                scene[np.all((scene >= lo) & (scene <= hi), axis=1)], cfg.scene_voxel
            )
        if plane is not None and scene.shape[0]:
            # The support is checked as a plane (below), not as noisy points a fingertip grazes.
            scene = plane.obstacles(scene)

        obstacles = np.concatenate([scene, solid])
        # Best first, in chunks: collision-check a chunk, then suppress near-duplicates among the
        # free grasps found so far; stop once enough distinct free grasps exist. Checking before
        # suppressing means a colliding grasp never hides a free neighbour.
        free_rows: list[NDArray[np.float64]] = []
        kept = GraspSet.empty("", frame="cam")
        n_checked = 0
        for start in range(0, len(cands), cfg.collision_chunk):
            chunk = cands[start : start + cfg.collision_chunk]
            T_tcp = grasp_to_tcp(chunk.poses, chunk.depths, geo)
            colliding = gripper_collisions(
                T_tcp,
                obstacles,
                geometry=geo,
                sweep=cfg.approach_sweep,
                margin=cfg.collision_margin,
                min_points=cfg.collision_min_points,
            )
            if plane is not None:
                colliding |= plane.below(T_tcp, geo, sweep=cfg.approach_sweep)

            n_checked += len(chunk)
            free_rows.append(chunk.array[~colliding])
            kept = GraspSet(np.concatenate(free_rows), frame="cam").nms(
                cfg.nms_translation, np.deg2rad(cfg.nms_rotation_deg)
            )
            if len(kept) >= cfg.max_grasps:
                break
        if len(kept) == 0:
            return GraspSet.empty(
                f"all_colliding: every one of {n_checked} candidates hits the scene cloud"
            )
        return GraspSet(kept.array[: cfg.max_grasps], frame="cam")
