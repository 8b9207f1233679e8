"""Scale recovery from kinematics and pose-error metrics on synthetic motions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.alignment import pose_errors
from graspview.errors import DegenerateMotionError
from graspview.geometry import axis_angle_to_matrix, inv_pose, make_pose
from graspview.geometry.motion_scale import fit_scale, predict_base_cam, recover_scale


def random_rotation(rng, max_angle):
    return axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, max_angle))


def synthetic_sequence(rng, m, *, baseline_m=0.05, scale=0.37, noise_m=0.0, anchor=None):
    """Robot poses T_base_cam (m+1) and model poses T_cam_model of the same cameras.

    Metric = scale * model units. ``anchor`` is the model world's pose in the reference camera
    (``T_cam0_model``); ``None`` is the identity anchoring of VGGT/DA3. ``noise_m`` (metres, per
    axis) perturbs the model's camera centres.
    """
    T_base_cam0 = make_pose(random_rotation(rng, math.pi), rng.uniform(-0.5, 0.5, 3))
    rel = [np.eye(4)]
    for _ in range(m):
        d = rng.normal(size=3)
        rel.append(
            make_pose(random_rotation(rng, math.radians(35)), baseline_m * d / np.linalg.norm(d))
        )
    rel = np.array(rel)  # T_cam0_camk, metres
    T_base_cam = T_base_cam0 @ rel
    rel_model = rel.copy()
    rel_model[1:, :3, 3] += rng.normal(0.0, noise_m, (m, 3))
    rel_model[:, :3, 3] /= scale
    T_cam0_model = np.eye(4) if anchor is None else anchor
    # T_camk_model = T_camk_cam0 @ T_cam0_model
    T_cam_model = inv_pose(rel_model) @ T_cam0_model
    return T_base_cam, T_cam_model


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 5), scale=st.floats(0.01, 100.0))
def test_exact_scale_without_noise_any_anchor(seed, m, scale):
    rng = np.random.default_rng(seed)
    anchor = make_pose(random_rotation(rng, math.pi), rng.uniform(-3, 3, 3))
    for a in (None, anchor):
        T_base_cam, T_cam_model = synthetic_sequence(rng, m, scale=scale, anchor=a)
        assert recover_scale(T_base_cam, T_cam_model) == pytest.approx(scale, rel=1e-9)


def test_relative_error_below_one_percent_at_1mm_noise_and_5cm_baselines():
    # 1 mm (per axis) noise on the model's camera centres, 5 cm baselines, M = 3 NBV motions (the
    # paper uses one to three). One fit has a relative standard error of about
    # 1 mm / (5 cm * sqrt(3)) = 1.2%; the claim is about the typical (median) fit over 200 seeds.
    errors = []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        T_base_cam, T_cam_model = synthetic_sequence(rng, 3, scale=0.37, noise_m=0.001)
        errors.append(abs(recover_scale(T_base_cam, T_cam_model) / 0.37 - 1.0))
    errors = np.array(errors)
    assert np.median(errors) < 0.01
    assert np.percentile(errors, 95) < 0.03
    fit = fit_scale(*synthetic_sequence(np.random.default_rng(0), 3, noise_m=0.001))
    assert fit.residual_rms_m < 0.005 and fit.dt_robot_m.shape == (3, 3)


def test_paper_formula_is_biased_by_rotation_and_the_corrected_one_is_not():
    rng = np.random.default_rng(11)
    T_base_cam, T_cam_model = synthetic_sequence(rng, 3, scale=0.5)
    # The paper's literal model term: translation of inv(T_cam0_model) @ T_camk_model.
    naive = np.array([(inv_pose(T_cam_model[0]) @ T)[:3, 3] for T in T_cam_model[1:]])
    robot = np.array([(inv_pose(T_base_cam[0]) @ T)[:3, 3] for T in T_base_cam[1:]])
    lam_naive = np.sum(naive * robot) / np.sum(naive**2)
    assert abs(lam_naive / 0.5 - 1.0) > 0.02
    assert recover_scale(T_base_cam, T_cam_model) == pytest.approx(0.5, rel=1e-9)


def test_degenerate_motion_raises():
    rng = np.random.default_rng(12)
    T_base_cam, T_cam_model = synthetic_sequence(rng, 2)
    still = np.repeat(T_cam_model[:1], 3, axis=0)
    with pytest.raises(DegenerateMotionError, match="do not move"):
        recover_scale(T_base_cam, still)
    with pytest.raises(DegenerateMotionError, match="robot"):
        recover_scale(np.repeat(T_base_cam[:1], 3, axis=0), T_cam_model)
    nan = T_cam_model.copy()
    nan[1, 0, 3] = np.nan
    with pytest.raises(DegenerateMotionError, match="NaN"):
        recover_scale(T_base_cam, nan)
    skew = T_base_cam.copy()
    skew[2, :3, :3] *= 1.1
    with pytest.raises(DegenerateMotionError, match="rigid"):
        recover_scale(skew, T_cam_model)
    rel = T_cam_model[0] @ inv_pose(T_cam_model)
    rel[1:, :3, 3] *= -1.0  # model motion opposite to the robot's: negative scale
    flipped = inv_pose(rel) @ T_cam_model[0]
    with pytest.raises(DegenerateMotionError, match="not positive"):
        recover_scale(T_base_cam, flipped)
    assert issubclass(DegenerateMotionError, ValueError)


def test_shape_errors():
    rng = np.random.default_rng(13)
    T_base_cam, T_cam_model = synthetic_sequence(rng, 2)
    with pytest.raises(ValueError, match="M >= 1"):
        recover_scale(T_base_cam[:1], T_cam_model[:1])
    with pytest.raises(ValueError, match="length"):
        recover_scale(T_base_cam, T_cam_model[:2])
    with pytest.raises(ValueError, match="shape"):
        recover_scale(T_base_cam[0], T_cam_model[0])


def test_pose_errors_known_values():
    obs = np.stack([np.eye(4)] * 3)
    pred = obs.copy()
    pred[1, :3, :3] = axis_angle_to_matrix([0, 0, 1], math.radians(10))
    pred[1, :3, 3] = [0.03, 0.0, 0.04]
    pred[2, :3, :3] = axis_angle_to_matrix([1, 1, 0], math.radians(2))
    err = pose_errors(obs, pred)
    np.testing.assert_allclose(err.rot_deg, [0.0, 10.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(err.trans_m, [0.0, 0.05, 0.0], atol=1e-12)
    assert err.median_rot_deg == pytest.approx(2.0)
    assert err.median_trans_m == pytest.approx(0.0)
    single = pose_errors(np.eye(4), pred[1])
    assert single.rot_deg.shape == (1,) and single.median_trans_m == pytest.approx(0.05)
    with pytest.raises(ValueError):
        pose_errors(obs, pred[:2])
    with pytest.raises(ValueError):
        pose_errors(obs * 2.0, pred)


def test_predicted_poses_with_recovered_scale_match_observed():
    rng = np.random.default_rng(14)
    T_base_cam, T_cam_model = synthetic_sequence(rng, 4, scale=0.2, noise_m=0.001)
    lam = recover_scale(T_base_cam, T_cam_model)
    aligned = pose_errors(T_base_cam, predict_base_cam(T_base_cam[0], T_cam_model, lam))
    unscaled = pose_errors(T_base_cam, predict_base_cam(T_base_cam[0], T_cam_model, 1.0))
    assert aligned.median_rot_deg < 1e-4  # exact rotations (arccos resolves ~1e-6 deg)
    assert aligned.median_trans_m < 0.003
    assert unscaled.median_trans_m > 0.1  # 5 cm baselines read as 25 cm at scale 1
