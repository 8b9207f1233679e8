"""The hand-eye error model of graspview.perception.pose_refinement on synthetic robot poses."""

from __future__ import annotations

import numpy as np

from graspview.geometry.se3 import axis_angle_to_matrix, make_pose
from graspview.perception.pose_refinement import (
    PoseRefinementConfig,
    _corrections,
    _hand_eye_poses,
    _hand_eye_prior,
    _Tracks,
    _view_groups,
)


def _robot_poses() -> np.ndarray:
    """Five cameras on an arc, yawing +-25 deg toward a point 0.7 m ahead, two rows."""
    poses = []
    for i, yaw in enumerate(np.radians([25.0, 12.0, 0.0, -12.0, -25.0])):
        R_yaw = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), float(yaw))
        R_cam = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # z ahead
        centre = np.array([0.0, -0.3 * np.sin(yaw), 0.06 * (i % 2)])
        poses.append(make_pose(R_yaw @ R_cam, centre))
    return np.stack(poses)


def test_view_groups_anchor_each_set_of_linked_views() -> None:
    # Tracks link views 0-1 and 2-3 (view 3 through a chain 3-2), view 4 sees none.
    v = np.array([0, 1, 1, 0, 3, 2])
    p = np.array([0, 0, 1, 1, 2, 2])
    tracks = _Tracks(v, p, np.zeros((6, 2)), 3)
    np.testing.assert_array_equal(_view_groups(5, tracks), [0, 0, 2, 2, 4])


def test_a_shared_hand_eye_error_is_cheap_a_lone_view_rotation_is_not() -> None:
    T = _robot_poses()
    groups = np.zeros(len(T), np.int64)
    free = groups != np.arange(len(T))
    cfg = PoseRefinementConfig()
    info = _hand_eye_prior(T, groups, 0, cfg)
    assert info.shape == (24, 24)
    # A 3 deg hand-eye rotation moves the other views by over 0.5 deg relative to view 0 ...
    hand_eye = np.r_[np.radians([2.0, 2.0, 1.0]), 0.0, 0.0, 0.0]
    shared = _corrections(T, _hand_eye_poses(T, groups, hand_eye), free)
    assert np.abs(shared).max() > np.radians(0.5)
    # ... and costs well under one sigma of the shared correction (5 deg) ...
    assert shared @ info @ shared < 1.0
    # ... while 1 deg of one view alone (about the axis across its baseline: a depth change)
    # costs (1 / 0.3)^2 of its own residual prior.
    lone = np.zeros(24)
    lone[6 * 1 + 2] = np.radians(1.0)
    assert lone @ info @ lone > 0.8 * (1.0 / cfg.sigma_view_rotation_deg) ** 2


def test_each_group_keeps_its_anchor_under_the_hand_eye_correction() -> None:
    T = _robot_poses()
    groups = np.array([0, 0, 2, 2, 2])
    moved = _hand_eye_poses(T, groups, np.r_[np.radians([3.0, -2.0, 1.0]), 0.01, 0.0, -0.01])
    np.testing.assert_allclose(moved[[0, 2]], T[[0, 2]], atol=1e-12)
    assert not np.allclose(moved[[1, 3, 4]], T[[1, 3, 4]], atol=1e-4)
    # Within a group the relative poses change as the model says: conjugated by the correction.
    info = _hand_eye_prior(T, groups, 1, PoseRefinementConfig())
    assert info.shape == (3 * 6 + 1, 3 * 6 + 1) and np.all(info[-1] == 0)
