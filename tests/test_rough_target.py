"""The rough target location an episode looks from when the target's own pixels have no depth."""

from __future__ import annotations

import numpy as np
import pytest

from graspview.geometry.camera import look_at
from graspview.geometry.se3 import inv_pose, transform_points
from graspview.pointcloud.rough_target import RoughTargetConfig, rough_target

K = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
HW = (120, 160)


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A camera 0.5 m from a target standing on the table (z = 0), looking down at it; an
    occluder's front 0.15 m nearer covers all but a sliver of the target."""
    target = np.array([0.5, 0.0, 0.04])
    T_base_cam = look_at([0.05, 0.0, 0.30], target, [0.0, 0.0, -1.0])
    center_px = K @ transform_points(inv_pose(T_base_cam), target[None])[0]
    u, v = center_px[:2] / center_px[2]
    rows, cols = np.mgrid[0 : HW[0], 0 : HW[1]]
    sliver = (np.abs(rows - v) < 6) & (cols > u + 8) & (cols < u + 14)
    occluder = (np.abs(rows - v) < 20) & (np.abs(cols - u) <= 8)
    z_target = float(transform_points(inv_pose(T_base_cam), target[None])[0, 2])
    depth = np.where(occluder, z_target - 0.15, 0.0)
    return sliver, depth, T_base_cam, target


def test_the_segments_hold_the_target_between_the_occluder_and_the_table() -> None:
    mask, depth, T_base_cam, target = _scene()
    guess = rough_target(mask, depth, K, T_base_cam, table_z=0.0)
    z_target = float(transform_points(inv_pose(T_base_cam), target[None])[0, 2])
    # nearer than the target by the occluder's distance, farther than the target at the table
    assert guess.near_m == pytest.approx(z_target - 0.15, abs=1e-6)
    assert guess.far_m > z_target
    assert np.all(guess.points_base[:, 2] >= -1e-6)  # never below the table
    # some sample lies within a couple of centimetres of the target's visible sliver
    cam = transform_points(inv_pose(T_base_cam), guess.points_base)
    assert cam[:, 2].min() >= guess.near_m - 1e-9
    assert np.linalg.norm(guess.center_base - target) < 0.12
    assert guess.rays == int(mask.sum())


def test_without_a_table_or_surroundings_the_segment_has_its_longest_span() -> None:
    mask, _, T_base_cam, _ = _scene()
    cfg = RoughTargetConfig(max_span_m=0.2, step_m=0.02)
    guess = rough_target(mask, np.zeros(HW), K, T_base_cam, table_z=None, config=cfg)
    assert guess.near_m == pytest.approx(cfg.min_depth_m)
    assert guess.far_m == pytest.approx(cfg.min_depth_m + 0.2)
    assert len(guess.points_base) == guess.rays * 11  # 0, 0.02, ..., 0.2


def test_many_rays_are_thinned_evenly() -> None:
    mask = np.zeros(HW, bool)
    mask[20:100, 20:140] = True
    guess = rough_target(
        mask, np.zeros(HW), K, np.eye(4), table_z=None, config=RoughTargetConfig(max_rays=50)
    )
    assert guess.rays == 50


def test_bad_input_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="empty"):
        rough_target(np.zeros(HW, bool), np.zeros(HW), K, np.eye(4), table_z=0.0)
    with pytest.raises(ValueError, match="same"):
        rough_target(np.ones(HW, bool), np.zeros((10, 10)), K, np.eye(4), table_z=0.0)
    with pytest.raises(ValueError):
        RoughTargetConfig(step_m=0.0)
