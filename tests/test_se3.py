"""Property tests for the SE(3) and pinhole helpers of graspview.geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.geometry import (
    T_CAM_GL_CAM,
    axis_angle_to_matrix,
    cam_from_gl,
    check_pose,
    gl_from_cam,
    intrinsics_from_fov,
    inv_pose,
    is_rigid,
    make_pose,
    orthonormalize,
    project,
    rotation_angle,
    scale_intrinsics,
    transform_points,
    unproject,
)

finite = st.floats(-10.0, 10.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
axis = vec3.filter(lambda v: np.linalg.norm(v) > 1e-3)
angle = st.floats(-math.pi, math.pi)
pose = st.builds(lambda a, t, th: make_pose(axis_angle_to_matrix(a, th), t), axis, vec3, angle)
points = st.integers(1, 20).flatmap(lambda n: st.lists(vec3, min_size=n, max_size=n).map(np.array))


@settings(max_examples=100, deadline=None)
@given(T=pose)
def test_inverse_is_two_sided(T):
    assert is_rigid(T)
    np.testing.assert_allclose(T @ inv_pose(T), np.eye(4), atol=1e-10)
    np.testing.assert_allclose(inv_pose(T) @ T, np.eye(4), atol=1e-10)
    np.testing.assert_allclose(inv_pose(inv_pose(T)), T, atol=1e-12)
    np.testing.assert_allclose(inv_pose(T), np.linalg.inv(T), atol=1e-10)


@settings(max_examples=100, deadline=None)
@given(T_a_b=pose, T_b_c=pose, P=points)
def test_composition_matches_sequential_transforms(T_a_b, T_b_c, P):
    T_a_c = T_a_b @ T_b_c
    assert is_rigid(T_a_c)
    np.testing.assert_allclose(
        transform_points(T_a_c, P), transform_points(T_a_b, transform_points(T_b_c, P)), atol=1e-9
    )
    np.testing.assert_allclose(inv_pose(T_a_c), inv_pose(T_b_c) @ inv_pose(T_a_b), atol=1e-10)
    np.testing.assert_allclose(
        transform_points(inv_pose(T_a_b), transform_points(T_a_b, P)), P, atol=1e-9
    )


@settings(max_examples=100, deadline=None)
@given(T=pose)
def test_batch_inverse_matches_single(T):
    batch = np.stack([T, inv_pose(T), np.eye(4)])
    inv = inv_pose(batch)
    for k in range(3):
        np.testing.assert_allclose(inv[k], inv_pose(batch[k]), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(a=axis, th=st.floats(0.0, math.pi - 1e-3), T=pose)
def test_rotation_angle_is_the_axis_angle_and_invariant(a, th, T):
    R = axis_angle_to_matrix(a, th)
    assert rotation_angle(R) == pytest.approx(th, abs=1e-6)
    Q = T[:3, :3]
    # angle(Q^T (Q R)) is the angle of R, whatever Q.
    assert rotation_angle(Q, Q @ R) == pytest.approx(th, abs=1e-6)


@settings(max_examples=50, deadline=None)
@given(T=pose, noise=st.floats(0.0, 0.05), seed=st.integers(0, 1000))
def test_orthonormalize_returns_a_rotation_near_the_input(T, noise, seed):
    R = T[:3, :3] + noise * np.random.default_rng(seed).normal(size=(3, 3))
    Q = orthonormalize(R)
    assert is_rigid(make_pose(Q))
    assert np.abs(Q - T[:3, :3]).max() < 10 * noise + 1e-9


@settings(max_examples=50, deadline=None)
@given(T=pose)
def test_gl_cv_conversion_round_trip_and_axes(T):
    np.testing.assert_allclose(gl_from_cam(cam_from_gl(T)), T, atol=1e-12)
    T_gl = gl_from_cam(T)
    # The GL camera looks along its -z (= OpenCV +z) and its +y is OpenCV's -y.
    np.testing.assert_allclose(-T_gl[:3, 2], T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(-T_gl[:3, 1], T[:3, 1], atol=1e-12)
    np.testing.assert_allclose(T_gl[:3, 3], T[:3, 3])
    np.testing.assert_allclose(T_CAM_GL_CAM @ T_CAM_GL_CAM, np.eye(4), atol=1e-12)


intrinsics = st.builds(
    lambda w, h, fov: intrinsics_from_fov(w, h, fov),
    st.integers(8, 1280),
    st.integers(8, 960),
    st.floats(20.0, 120.0),
)


@settings(max_examples=100, deadline=None)
@given(K=intrinsics, P=points, skew=st.floats(-2.0, 2.0))
def test_project_unproject_round_trip(K, P, skew):
    K = K.copy()
    K[0, 1] = skew
    P = P.copy()
    P[:, 2] = np.abs(P[:, 2]) + 0.1  # in front of the camera
    uv, z = project(P, K)
    np.testing.assert_allclose(unproject(uv, z, K), P, rtol=1e-9, atol=1e-9)
    # And pixel -> point -> pixel.
    uv2, _ = project(unproject(uv, np.full(len(uv), 2.5), K), K)
    np.testing.assert_allclose(uv2, uv, atol=1e-6)


def test_project_marks_points_behind_the_camera():
    K = intrinsics_from_fov(64, 48, 60.0)
    uv, z = project([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]], K)
    assert np.all(np.isnan(uv[0])) and np.allclose(uv[1], [31.5, 23.5]) and z[0] == -1.0


@settings(max_examples=50, deadline=None)
@given(K=intrinsics, P=points, sx=st.floats(0.2, 3.0), sy=st.floats(0.2, 3.0))
def test_scaled_intrinsics_preserve_continuous_image_coordinates(K, P, sx, sy):
    W, H = round(2 * K[0, 2] + 1), round(2 * K[1, 2] + 1)
    dst = (max(1, round(H * sy)), max(1, round(W * sx)))
    K2 = scale_intrinsics(K, (H, W), dst)
    P = P.copy()
    P[:, 2] = np.abs(P[:, 2]) + 0.1
    uv, _ = project(P, K)
    uv2, _ = project(P, K2)
    # Edges at -0.5 map to -0.5: (u + 0.5) scales by dst/src.
    ratio = np.array([dst[1] / W, dst[0] / H])
    np.testing.assert_allclose(uv2 + 0.5, (uv + 0.5) * ratio, rtol=1e-9, atol=1e-6)


def test_check_pose_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        check_pose(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        check_pose(bad)
    with pytest.raises(ValueError, match="rigid"):
        check_pose(np.diag([1.0, 1.0, -1.0, 1.0]))
