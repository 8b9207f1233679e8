"""The single-depth-view grasp checks (graspview.capture.grasp_checks) and the support fixes of the
capture path's extraction, on synthetic clouds and depth images whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from graspview.capture.grasp_checks import implied_support, one_sided_grasps, unseen_sides
from graspview.grasping.base import GraspSet, grasp_rotations

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _grasp(centre, approach, closing, width: float, depth: float = 0.02) -> GraspSet:
    R = grasp_rotations(np.asarray(approach, float)[None], np.asarray(closing, float)[None])[0]
    row = np.r_[1.0, width, 0.02, depth, R.reshape(-1), np.asarray(centre, float), -1.0]
    return GraspSet(row[None])


def _face(z: float, noise: float, rng: np.random.Generator, n: int = 4000) -> np.ndarray:
    """A 10 x 10 cm face at depth ``z`` facing the camera, with ``noise`` (m) of depth noise."""
    xy = rng.uniform(-0.05, 0.05, (n, 2))
    return np.c_[xy, z + rng.normal(0.0, noise, n)]


def test_a_grasp_across_the_noise_of_the_one_seen_face_is_one_sided() -> None:
    # A box seen head-on: one face at 0.6 m with 4 mm of depth noise (a ~16 mm thick "plate").
    # Closing along the line of sight across it, the far pad lands on the face's back noise.
    rng = np.random.default_rng(0)
    face = _face(0.6, 0.004, rng)
    # Camera y is down: approach from above (+y), closing along the optical axis.
    grasp = _grasp([0.0, -0.04, 0.6], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 0.02)
    result = one_sided_grasps(grasp, face)
    assert result.judged == 1 and result.mask.tolist() == [True]


def test_a_grasp_whose_far_contact_is_a_seen_top_edge_is_not_one_sided() -> None:
    # A 4 cm wide bar seen from above at 45 deg: its top (normal up) and its near side (facing
    # the camera). Closing front-back from above, the far contact is the top's far edge: the top
    # was measured across, so the bar's depth is known.
    rng = np.random.default_rng(1)
    up = np.array([0.0, -np.sqrt(0.5), -np.sqrt(0.5)])  # towards the camera and up
    toward = np.array([0.0, np.sqrt(0.5), -np.sqrt(0.5)])  # horizontal, towards the camera
    centre = np.array([0.0, 0.0, 0.6])
    a, b = rng.uniform(-0.05, 0.05, 3000), rng.uniform(-0.02, 0.02, 3000)
    top = centre + np.outer(a, [1.0, 0.0, 0.0]) + np.outer(b, -toward) + 0.02 * up
    c, h = rng.uniform(-0.05, 0.05, 1500), rng.uniform(-0.02, 0.02, 1500)
    near = centre + np.outer(c, [1.0, 0.0, 0.0]) + np.outer(h, up) + 0.02 * toward
    cloud = np.vstack([top, near]) + rng.normal(0.0, 0.0005, (4500, 3))
    grasp = _grasp(centre + 0.01 * up, -up, -toward, 0.048)
    assert one_sided_grasps(grasp, cloud).mask.tolist() == [False]


def _depth_image(fill: float) -> np.ndarray:
    return np.full((480, 640), fill, dtype=np.float32)


def _object_on_background(u0: int, u1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 0.5 m deep, 3 cm tall block between columns u0 and u1 on a 0.8 m background, its depth
    image, its points (camera frame) and its mask."""
    depth = _depth_image(0.8)
    mask = np.zeros(depth.shape, bool)
    mask[220:260, u0:u1] = True
    depth[mask] = 0.5
    v, u = np.nonzero(mask)
    x, y = (u - K[0, 2]) * 0.5 / K[0, 0], (v - K[1, 2]) * 0.5 / K[1, 1]
    points = np.c_[x, y, np.full(u.size, 0.5)]
    return depth, points, mask


def _sideways_grasp(points: np.ndarray) -> GraspSet:
    """Closing along camera x across the block, approaching along the optical axis."""
    centre = points.mean(axis=0) - np.array([0.0, 0.0, 0.01])
    width = float(np.ptp(points[:, 0])) + 0.008
    return _grasp(centre, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], width)


def test_a_grasp_whose_sides_the_view_saw_past_is_kept() -> None:
    depth, points, mask = _object_on_background(300, 340)
    result = unseen_sides(_sideways_grasp(points), points, depth, K, target_mask=mask)
    assert result.mask.tolist() == [False]


def test_a_side_hidden_behind_a_nearer_object_is_unseen() -> None:
    depth, points, mask = _object_on_background(300, 340)
    depth[200:280, 340:380] = 0.4  # a nearer object right beside the block's right side
    result = unseen_sides(_sideways_grasp(points), points, depth, K, target_mask=mask)
    assert result.mask.tolist() == [True] and result.occluded == 1


def test_a_side_cut_off_by_the_image_border_is_unseen() -> None:
    depth, points, mask = _object_on_background(600, 640)
    result = unseen_sides(_sideways_grasp(points), points, depth, K, target_mask=mask)
    assert result.mask.tolist() == [True] and result.outside == 1


def test_missing_depth_beside_a_side_counts_only_on_the_targets_mask() -> None:
    depth, points, mask = _object_on_background(300, 340)
    depth[:, 340:380] = 0.0  # no return right of the block (a stereo shadow, or a shiny part)
    grasp = _sideways_grasp(points)
    assert unseen_sides(grasp, points, depth, K, target_mask=mask).mask.tolist() == [False]
    on_target = mask.copy()
    on_target[220:260, 340:380] = True  # the segmenter says the object goes on there
    result = unseen_sides(grasp, points, depth, K, target_mask=on_target)
    assert result.mask.tolist() == [True] and result.on_target == 1


def test_an_implied_support_lies_at_the_lowest_point_and_stops_a_grasp_from_below() -> None:
    from graspview.grasping.postprocess import grasp_to_tcp

    rng = np.random.default_rng(2)
    up = np.array([0.0, -1.0, 0.0])  # camera y points down
    pack = np.c_[rng.uniform(-0.04, 0.04, 500), rng.uniform(-0.015, 0.0, 500), 0.5 + rng.uniform(
        -0.04, 0.04, 500
    )]  # fmt: skip
    support = implied_support(pack, up)
    assert support.band == 0.0
    assert support.elevation(pack).min() == pytest.approx(0.0, abs=1e-12)
    # Tips 1 cm above the lowest point (approaching down, +y), and from under it (approaching up).
    from_above = _grasp([0.0, -0.03, 0.5], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], 0.06)
    from_below = _grasp([0.0, 0.005, 0.5], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], 0.06)
    below = [support.below(grasp_to_tcp(g.poses, g.depths))[0] for g in (from_above, from_below)]
    assert below == [False, True]


def test_a_plane_made_mostly_of_the_target_is_fitted_again_without_it() -> None:
    from graspview.pointcloud.extract import ExtractionConfig, extract_target

    # Base frame, z up: a 20 x 8 cm flat pack 15 mm tall whose top dominates the view, on a floor
    # of which only a sparse strip was measured, and a wall.
    rng = np.random.default_rng(3)
    top = np.c_[rng.uniform(0, 0.2, 6000), rng.uniform(0, 0.08, 6000), 0.015 + rng.normal(
        0, 0.001, 6000
    )]  # fmt: skip
    floor = np.c_[rng.uniform(-0.1, 0.3, 1500), rng.uniform(0.12, 0.2, 1500), rng.normal(
        0, 0.001, 1500
    )]  # fmt: skip
    wall = np.c_[rng.uniform(-0.1, 0.3, 3000), np.full(3000, 0.25), rng.uniform(0, 0.3, 3000)]
    points = np.vstack([top, floor, wall])
    masked = np.r_[np.ones(len(top), bool), np.zeros(len(floor) + len(wall), bool)]
    cfg = ExtractionConfig(workspace_radius=None, plane_distance=0.006, seed=0)
    as_fitted = extract_target(points, masked, cfg, up=[0, 0, 1.0], max_tilt_deg=25.0)
    assert as_fitted.support is not None and as_fitted.above < 100  # the pack was its own support
    refitted = extract_target(
        points, masked, cfg, up=[0, 0, 1.0], max_tilt_deg=25.0, refit_support_without_target=True
    )
    assert refitted.support is not None
    assert np.abs(refitted.support.signed_distance[len(top) : len(top) + len(floor)]).max() < 0.006
    assert refitted.above == len(top)
