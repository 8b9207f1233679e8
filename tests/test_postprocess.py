"""Post-processing: the GraspNet -> 2F-85 TCP constant, frames, symmetry, top-down preference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.geometry.camera import look_at
from graspview.geometry.se3 import axis_angle_to_matrix, is_rigid, make_pose, rot_z, rotation_angle
from graspview.grasping.base import GraspInputError, GraspSet
from graspview.grasping.postprocess import (
    T_GRASPNET_TCP,
    PostprocessConfig,
    grasp_to_tcp,
    postprocess,
    resolve_symmetry,
    tcp_to_grasp,
    top_down_alignment,
)
from graspview.hardware.gripper import ROBOTIQ_2F85


def test_constant_maps_approach_to_tcp_z_and_closing_to_tcp_x() -> None:
    assert is_rigid(T_GRASPNET_TCP)
    R = T_GRASPNET_TCP[:3, :3]
    # Columns are the TCP axes in the GraspNet frame (x approach, y closing, z = x cross y).
    np.testing.assert_array_equal(R[:, 2], [1, 0, 0])  # TCP +z (approach) = grasp +x
    np.testing.assert_array_equal(R[:, 0], [0, 1, 0])  # TCP +x (closing)  = grasp +y
    np.testing.assert_array_equal(R[:, 1], [0, 0, 1])
    np.testing.assert_array_equal(T_GRASPNET_TCP[:3, 3], 0.0)


def test_constant_agrees_with_the_sim_tcp_convention() -> None:
    objects = pytest.importorskip("graspview.sim.objects", reason="the simulator is not importable")
    # The sim's scripted top-down grasp: approach down, closing along (cos yaw, sin yaw, 0).
    yaw = 0.7
    T_sim = objects.top_down_grasp(0.5, 0.1, 0.03, yaw)
    grasp = make_pose(
        np.stack(
            [
                [0, 0, -1.0],
                [np.cos(yaw), np.sin(yaw), 0.0],
                np.cross([0, 0, -1.0], [np.cos(yaw), np.sin(yaw), 0]),
            ],
            1,
        ),
        [0.5, 0.1, 0.03],
    )
    T = grasp_to_tcp(grasp, ROBOTIQ_2F85.tip_beyond_pinch)[0]
    np.testing.assert_allclose(T, T_sim, atol=1e-12)


def test_depth_shift_puts_the_fingertips_where_graspnet_puts_them() -> None:
    T_grasp = make_pose(axis_angle_to_matrix([1, 2, 3], 0.8), [0.1, 0.2, 0.3])
    depth = 0.03
    T_tcp = grasp_to_tcp(T_grasp, depth)[0]
    tips_tcp = T_tcp[:3, 3] + ROBOTIQ_2F85.tip_beyond_pinch * T_tcp[:3, 2]
    tips_graspnet = T_grasp[:3, 3] + depth * T_grasp[:3, 0]
    np.testing.assert_allclose(tips_tcp, tips_graspnet, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-3, 3), st.floats(0.0, 0.05), st.integers(0, 1000))
def test_tcp_to_grasp_inverts_grasp_to_tcp(angle: float, depth: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = make_pose(axis_angle_to_matrix(rng.normal(size=3) + 1e-3, angle), rng.uniform(-1, 1, 3))
    np.testing.assert_allclose(tcp_to_grasp(grasp_to_tcp(T, depth), depth)[0], T, atol=1e-12)


def test_base_frame_is_best_view_pose_times_camera_grasp() -> None:
    T_base_cam = look_at([0.3, 0.1, 0.5], [0.55, 0.0, 0.02], [0, 0, -1])
    # A grasp in the camera frame approaching along the optical axis.
    R_cam_grasp = np.stack([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]], axis=1)
    g = GraspSet.from_arrays([0.9], [0.04], R_cam_grasp[None], [[0.01, 0.02, 0.45]], depths=0.02)
    ranked = postprocess(g, T_base_cam, T_base_cam, PostprocessConfig(top_down_weight=0.0))
    expected = grasp_to_tcp(T_base_cam @ g.poses[0], 0.02)[0]
    got = ranked.T_base_tcp[0]
    np.testing.assert_allclose(got[:3, 3], expected[:3, 3], atol=1e-12)
    np.testing.assert_allclose(got[:3, 2], expected[:3, 2], atol=1e-12)  # same approach
    assert abs(abs(got[:3, 0] @ expected[:3, 0]) - 1.0) < 1e-12  # same closing line (maybe flipped)


def test_symmetry_picks_the_flip_closest_to_the_current_wrist() -> None:
    current = make_pose(rot_z(0.1) @ np.diag([1.0, -1.0, -1.0]), [0.4, 0, 0.3])
    grasp = make_pose(rot_z(0.1 + np.pi) @ np.diag([1.0, -1.0, -1.0]), [0.5, 0, 0.05])
    out = resolve_symmetry(grasp[None], current)[0]
    assert rotation_angle(out[:3, :3], current[:3, :3]) < 1e-9  # turned back by 180 degrees
    np.testing.assert_allclose(out[:3, 2], grasp[:3, 2])  # approach unchanged
    np.testing.assert_allclose(out[:3, 3], grasp[:3, 3])
    # A grasp already close to the wrist is left alone.
    near = make_pose(rot_z(0.3) @ np.diag([1.0, -1.0, -1.0]), [0.5, 0, 0.05])
    np.testing.assert_allclose(resolve_symmetry(near[None], current)[0], near)


def _down_and_side_grasps() -> GraspSet:
    down = np.stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]], axis=1)  # approach -z
    side = np.stack([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], axis=1)  # approach +x
    below = np.stack([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]], axis=1)  # approach +z, from under
    return GraspSet.from_arrays(
        [0.6, 0.9, 0.95], 0.04, np.stack([down, side, below]), [[0.5, 0, 0.05]] * 3, frame="cam"
    )


def test_top_down_preference_is_configurable() -> None:
    g = _down_and_side_grasps()
    eye = np.eye(4)
    strong = postprocess(g, eye, eye, PostprocessConfig(top_down_weight=0.8))
    assert strong.top_down[0] == pytest.approx(1.0)  # the -z approach wins despite its lower score
    none = postprocess(g, eye, eye, PostprocessConfig(top_down_weight=0.0))
    assert none.planner_scores[0] == pytest.approx(0.9)  # planner order
    # Approaches from below the horizontal are dropped by default.
    assert len(strong) == 2 and np.all(top_down_alignment(strong.T_base_tcp) >= -1e-12)
    tight = postprocess(g, eye, eye, PostprocessConfig(max_tilt_deg=30.0))
    assert len(tight) == 1 and tight.source_index.tolist() == [0]


def test_postprocess_reports_why_nothing_is_left() -> None:
    eye = np.eye(4)
    empty = postprocess(GraspSet.empty("all_colliding: 12"), eye, eye)
    assert len(empty) == 0 and empty.reason == "all_colliding: 12"
    wide = GraspSet.from_arrays([0.9], [0.1], np.eye(3)[None], [[0, 0, 0.5]])
    out = postprocess(wide, eye, eye)
    assert len(out) == 0 and "wider" in out.reason
    with pytest.raises(GraspInputError):
        postprocess(wide.transformed(eye, frame="base"), eye, eye)
    with pytest.raises(GraspInputError):
        PostprocessConfig(top_down_weight=1.5)
