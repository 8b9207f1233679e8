"""Conical NBV sampler: count, radius, ring angles, look-at, rotations, roll, degenerate input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from graspview.active import candidate_angles, conical_candidates
from graspview.geometry import is_rigid, look_at, make_pose


def rotation_from_quaternion(q):
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


vec3 = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)
quat = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1
)
cone = st.tuples(st.floats(0.05, math.pi / 2), st.integers(1, 4), st.integers(1, 9))


@settings(max_examples=60, deadline=None)
@given(q=quat, p0=vec3, c=vec3, params=cone)
def test_sampler_invariants(q, p0, c, params):
    alpha_max, n_alpha, n_beta = params
    assume(np.linalg.norm(p0 - c) > 0.05)
    T0 = make_pose(rotation_from_quaternion(q), p0)
    poses = conical_candidates(T0, c, alpha_max, n_alpha, n_beta)
    assert poses.shape == (1 + n_alpha * n_beta, 4, 4)

    r = np.linalg.norm(p0 - c)
    positions = poses[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(positions - c, axis=1), r, rtol=1e-9)
    np.testing.assert_allclose(positions[0], p0, atol=1e-9)

    # Ring angles: angle between each candidate direction and the axis is alpha_i.
    axis = (p0 - c) / r
    d = (positions - c) / r
    alpha, beta = candidate_angles(alpha_max, n_alpha, n_beta)
    cone_angle = np.arccos(np.clip(d @ axis, -1.0, 1.0))
    np.testing.assert_allclose(cone_angle, alpha, atol=1e-6)
    expected_alpha = np.repeat(np.arange(1, n_alpha + 1) / n_alpha * alpha_max, n_beta)
    np.testing.assert_allclose(alpha[1:], expected_alpha)
    np.testing.assert_allclose(beta[1:], np.tile(2 * np.pi * np.arange(n_beta) / n_beta, n_alpha))
    assert alpha[0] == 0.0 and beta[0] == 0.0

    # Beta increases counter-clockwise about the axis in steps of 2 pi / n_beta within a ring.
    if n_beta > 1:
        ring = d[1 : 1 + n_beta] - np.outer(d[1 : 1 + n_beta] @ axis, axis)
        ring /= np.linalg.norm(ring, axis=1, keepdims=True)
        nxt = np.roll(ring, -1, axis=0)
        step = np.arctan2(np.cross(ring, nxt) @ axis, np.sum(ring * nxt, axis=1))
        np.testing.assert_allclose(np.mod(step, 2 * np.pi), 2 * np.pi / n_beta, atol=1e-6)

    # Look-at: +z points at the centre. Rotations are orthonormal and right-handed.
    forward = (c - positions) / np.linalg.norm(c - positions, axis=1, keepdims=True)
    np.testing.assert_allclose(poses[:, :3, 2], forward, atol=1e-9)
    R = poses[:, :3, :3]
    np.testing.assert_allclose(
        np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert is_rigid(poses)

    # Roll stabilisation: x is orthogonal to u_ref and y leans towards it (non-degenerate views).
    u_ref = T0[:3, 1]
    regular = np.linalg.norm(np.cross(u_ref, forward), axis=1) > 1e-3
    np.testing.assert_allclose(poses[regular, :3, 0] @ u_ref, 0.0, atol=1e-9)
    assert np.all(poses[regular, :3, 1] @ u_ref > 0.0)


@settings(max_examples=40, deadline=None)
@given(p0=vec3, c=vec3, up=vec3)
def test_candidate_zero_reproduces_centred_initial_pose(p0, c, up):
    assume(np.linalg.norm(p0 - c) > 0.05)
    f = (c - p0) / np.linalg.norm(c - p0)
    assume(np.linalg.norm(np.cross(up, f)) > 0.1)
    T0 = look_at(p0, c, up)
    poses = conical_candidates(T0, c, math.radians(30), 2, 6)
    np.testing.assert_allclose(poses[0], T0, atol=1e-9)


def test_centred_camera_ring_directions():
    # Camera 0.5 m above the centre looking down, image right = +x (base), image down = -y.
    T0 = look_at([0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    np.testing.assert_allclose(T0[:3, 0], [1, 0, 0], atol=1e-12)
    poses = conical_candidates(T0, [0.0, 0.0, 0.0], math.radians(30), 1, 4)
    s, co = 0.5 * math.sin(math.radians(30)), 0.5 * math.cos(math.radians(30))
    # beta = 0: towards the camera's right; beta = pi/2: towards image-up (base +y).
    np.testing.assert_allclose(poses[1, :3, 3], [s, 0, co], atol=1e-12)
    np.testing.assert_allclose(poses[2, :3, 3], [0, s, co], atol=1e-12)
    np.testing.assert_allclose(poses[3, :3, 3], [-s, 0, co], atol=1e-12)


def test_parallel_reference_fallback_at_ninety_degrees():
    # alpha = pi/2 with beta = pi/2 puts the camera where it looks along its own initial y axis.
    T0 = look_at([0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    poses = conical_candidates(T0, [0.0, 0.0, 0.0], math.pi / 2, 2, 4)
    u_ref = T0[:3, 1]
    parallel = np.abs(poses[:, :3, 2] @ u_ref) > 1 - 1e-9
    assert parallel.sum() == 2  # beta = pi/2 and 3 pi/2 on the outer ring
    assert is_rigid(poses)
    # The fallback x axis is the initial x axis (the limit along the meridian).
    np.testing.assert_allclose(poses[parallel, :3, 0], np.tile(T0[:3, 0], (2, 1)), atol=1e-12)
    inner = conical_candidates(T0, [0.0, 0.0, 0.0], math.pi / 2 - 1e-4, 1, 4)
    np.testing.assert_allclose(inner[2, :3, :3], poses[6, :3, :3], atol=1e-3)


def test_degenerate_inputs_raise():
    T0 = look_at([0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    with pytest.raises(ValueError, match="coincides"):
        conical_candidates(T0, [0.0, 0.0, 0.5], 0.5, 2, 4)
    bad = T0.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rigid"):
        conical_candidates(bad, [0.0, 0.0, 0.0], 0.5, 2, 4)
    for alpha_max in (0.0, -0.1, math.pi / 2 + 1e-6, float("nan")):
        with pytest.raises(ValueError, match="alpha_max"):
            conical_candidates(T0, [0.0, 0.0, 0.0], alpha_max, 2, 4)
    with pytest.raises(ValueError, match="n_alpha"):
        conical_candidates(T0, [0.0, 0.0, 0.0], 0.5, 0, 4)
    with pytest.raises(ValueError, match="n_beta"):
        conical_candidates(T0, [0.0, 0.0, 0.0], 0.5, 2, 2.5)
    with pytest.raises(ValueError, match="center_base"):
        conical_candidates(T0, [0.0, np.nan, 0.0], 0.5, 2, 4)
    assert conical_candidates(T0, [0.0, 0.0, 0.0], math.pi / 2, 1, 1).shape == (2, 4, 4)
