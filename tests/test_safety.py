"""The safety envelope on its own: boxes, joint and speed limits, the scene-cloud path check.

Robot-level "refused before reaching the driver" checks (with the recording Kortex fake) are in
tests/test_kinova.py; here the envelope is driven with a simple analytic forward kinematics so
properties can be checked on many random motions quickly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.geometry.se3 import make_pose, rot_x, rot_z, rotation_angle
from graspview.hardware.gripper import SupportPlane
from graspview.robots.base import MotionStatus
from graspview.robots.safety import (
    PEAK_TO_MEAN_SPEED,
    ApprovedMotion,
    Box,
    SafetyEnvelope,
    SafetyLimits,
)

DOWN = rot_x(math.pi)  # TCP approach (+z) pointing down


def limits(**overrides) -> SafetyLimits:
    base = dict(
        tcp_box=Box((0.0, -0.8, 0.0), (1.0, 0.8, 1.0)),
        camera_box=Box((-0.1, -0.9, 0.05), (1.1, 0.9, 1.2)),
        joint_lower=(-math.pi,) * 7,
        joint_upper=(math.pi,) * 7,
        max_joint_speed=(math.radians(40.0),) * 7,
        joint_speed=math.radians(20.0),
        linear_speed=0.05,
        max_cartesian_speed=0.10,
        max_angular_speed=math.radians(30.0),
        collision_margin=0.005,
    )
    base.update(overrides)
    return SafetyLimits(**base)


def planar_fk(q: np.ndarray) -> np.ndarray:
    """A toy arm: joint 0 swings a 0.5 m radius about base z at 0.4 m height, joint 1 rolls the
    tool about its approach axis; the other joints do not move the TCP."""
    x, y = 0.5 * math.cos(q[0]), 0.5 * math.sin(q[0])
    return make_pose(rot_z(q[0]) @ DOWN @ rot_z(q[1]), [x, y, 0.4])


def test_box_and_limits_validation():
    with pytest.raises(ValueError, match="below"):
        Box((0.0, 0.0, 0.0), (1.0, -1.0, 1.0))
    assert Box((0, 0, 0), (1, 1, 1)).contains([0.5, 0.5, 1.0])
    assert not Box((0, 0, 0), (1, 1, 1)).contains([0.5, 0.5, 1.01])
    with pytest.raises(ValueError, match="linear_speed"):
        limits(linear_speed=0.2)
    with pytest.raises(ValueError, match="joint_speed"):
        limits(joint_speed=math.radians(50.0))
    with pytest.raises(ValueError, match="positive"):
        limits(max_angular_speed=0.0)


def test_goal_checks():
    env = SafetyEnvelope(limits())
    T = make_pose(DOWN, [0.5, 0.0, 0.3])
    assert env.check_target(T, "tcp") is None
    bad = T.copy()
    bad[:3, :3] *= 1.1
    assert env.check_target(bad, "tcp").status is MotionStatus.INVALID_POSE
    nan = T.copy()
    nan[0, 3] = np.nan
    assert env.check_target(nan, "cam").status is MotionStatus.INVALID_POSE
    out = env.check_target(make_pose(DOWN, [0.5, 0.0, -0.01]), "tcp")
    assert out.status is MotionStatus.OUT_OF_WORKSPACE and "tcp workspace box" in out.reason
    assert env.check_target(make_pose(DOWN, [-0.05, 0.0, 0.5]), "cam") is None
    assert env.check_target(make_pose(DOWN, [-0.05, 0.0, 0.5]), "tcp") is not None
    q = np.zeros(7)
    q[3] = 3.2
    res = env.check_joint_limits(q)
    assert res.status is MotionStatus.JOINT_LIMITS and "joint 4" in res.reason
    assert env.check_joint_limits(np.zeros(6)).status is MotionStatus.INVALID_POSE


def test_motion_needs_a_scene_cloud_and_an_empty_one_declares_a_clear_scene():
    env = SafetyEnvelope(limits())
    q0, q1 = np.zeros(7), np.full(7, 0.1)
    res = env.approve_joint_move(q0, q1, planar_fk)
    assert res.status is MotionStatus.COLLISION and "no scene cloud" in res.reason
    env.set_scene_cloud(np.zeros((0, 3)))
    assert isinstance(env.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)
    env.set_scene_cloud(None)
    assert not isinstance(env.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)
    relaxed = SafetyEnvelope(limits(require_scene_cloud=False))
    assert isinstance(relaxed.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)
    with pytest.raises(ValueError, match="shape"):
        env.set_scene_cloud(np.zeros((4, 2)))


def test_a_point_on_the_path_is_found_and_one_already_in_the_gripper_is_not():
    env = SafetyEnvelope(limits())
    q0, q1 = np.zeros(7), np.zeros(7)
    q1[0] = 0.6
    T_mid = planar_fk(0.5 * (q0 + q1))
    palm_mid = (T_mid @ np.array([0.0, 0.0, -0.08, 1.0]))[:3]
    env.set_scene_cloud(palm_mid[None])
    res = env.approve_joint_move(q0, q1, planar_fk)
    assert res.status is MotionStatus.COLLISION and "path sample" in res.reason
    # a point on the palm where the gripper starts (what it just let go of) does not block
    palm_start = (planar_fk(q0) @ np.array([0.0, 0.0, -0.08, 1.0]))[:3]
    env.set_scene_cloud(palm_start[None])
    assert isinstance(env.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)
    # a point 0.3 m below the path is clear
    env.set_scene_cloud((palm_mid - [0, 0, 0.3])[None])
    assert isinstance(env.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)


def test_held_points_move_with_the_gripper():
    env = SafetyEnvelope(limits())
    T_grasp = make_pose(DOWN, [0.5, 0.0, 0.1])
    obj = np.array([[0.5, 0.0, 0.1], [0.5, 0.02, 0.12]])
    far = np.array([[0.9, 0.5, 0.1]])
    env.set_scene_cloud(np.vstack([obj, far]))
    env.set_held(T_grasp)
    assert env.holding
    assert np.allclose(env.obstacle_points(), far)
    env.set_held(None)
    assert len(env.obstacle_points()) == 3


def test_goal_gripper_check_uses_the_margin():
    env = SafetyEnvelope(limits(collision_margin=0.01))
    T = make_pose(DOWN, [0.5, 0.0, 0.3])
    finger_outside = (T @ np.array([0.085 / 2 + 0.014 + 0.006, 0.0, -0.02, 1.0]))[:3]
    env.set_scene_cloud(finger_outside[None])  # 6 mm outside the finger: inside a 10 mm margin
    assert env.check_gripper_at(T).status is MotionStatus.COLLISION
    env2 = SafetyEnvelope(limits(collision_margin=0.002))
    env2.set_scene_cloud(finger_outside[None])
    assert env2.check_gripper_at(T) is None


@settings(max_examples=60, deadline=None)
@given(
    dq=st.lists(st.floats(-1.5, 1.5), min_size=7, max_size=7),
    speed_deg=st.one_of(st.none(), st.floats(1.0, 20.0)),
)
def test_approved_joint_moves_never_exceed_a_speed_limit(dq, speed_deg):
    lim = limits()
    env = SafetyEnvelope(lim)
    env.set_scene_cloud(np.zeros((0, 3)))
    q0 = np.zeros(7)
    q1 = q0 + np.array(dq)
    speed = None if speed_deg is None else math.radians(speed_deg)
    res = env.approve_joint_move(q0, q1, planar_fk, speed=speed)
    assert isinstance(res, ApprovedMotion), res
    T = res.duration_s
    peak_joint = PEAK_TO_MEAN_SPEED * np.abs(q1 - q0) / T
    assert np.all(peak_joint <= np.array(lim.max_joint_speed) + 1e-9)
    # the toy TCP moves on a 0.5 m circle (joint 0) and rolls (joints 0 and 1)
    assert PEAK_TO_MEAN_SPEED * 0.5 * abs(dq[0]) / T <= lim.max_cartesian_speed * 1.001
    roll = rotation_angle(planar_fk(q0)[:3, :3], planar_fk(q1)[:3, :3])
    assert PEAK_TO_MEAN_SPEED * roll / T <= lim.max_angular_speed * 1.001
    assert T >= 0.5


def test_explicit_speed_above_a_limit_is_refused():
    env = SafetyEnvelope(limits())
    env.set_scene_cloud(np.zeros((0, 3)))
    res = env.approve_joint_move(np.zeros(7), np.full(7, 0.1), planar_fk, speed=math.radians(25))
    assert res.status is MotionStatus.VELOCITY_LIMITS  # 2 x 25 deg/s peaks above 40
    res = env.approve_joint_move(np.zeros(7), np.full(7, 0.1), planar_fk, speed=-1.0)
    assert res.status is MotionStatus.VELOCITY_LIMITS


def _line(n: int, p0, p1, q_of_s):
    s = np.linspace(0, 1, n)
    T = np.stack([make_pose(DOWN, (1 - a) * np.array(p0) + a * np.array(p1)) for a in s])
    Q = np.stack([q_of_s(a) for a in s])
    return Q, T


def test_linear_moves_speed_jumps_and_singularities():
    lim = limits()
    env = SafetyEnvelope(lim)
    env.set_scene_cloud(np.zeros((0, 3)))
    smooth = lambda a: np.full(7, 0.1 * a)  # noqa: E731
    Q, T = _line(11, [0.5, 0, 0.3], [0.5, 0, 0.2], smooth)
    ok = env.approve_linear_move(Q, T)
    assert isinstance(ok, ApprovedMotion) and ok.linear_speed == pytest.approx(lim.linear_speed)
    assert env.approve_linear_move(Q, T, speed=0.2).status is MotionStatus.VELOCITY_LIMITS
    # a 0.1 m line during which a joint turns 2 rad: at 0.05 m/s it would turn at 57 deg/s, so the
    # speed is lowered to keep it at the 40 deg/s limit
    fast = lambda a: np.array([a * 2.0, 0, 0, 0, 0, 0, 0])  # noqa: E731
    Q, T = _line(31, [0.5, 0, 0.3], [0.5, 0, 0.2], fast)
    slowed = env.approve_linear_move(Q, T)
    assert isinstance(slowed, ApprovedMotion)
    joint_speed = 2.0 * slowed.linear_speed / 0.1  # rad/s at the cruise speed
    assert joint_speed == pytest.approx(lim.max_joint_speed[0], rel=1e-6)
    assert slowed.linear_speed < lim.linear_speed
    # near a singularity: a joint would need to turn 0.3 rad per millimetre
    sing = lambda a: np.array([a * 0.3, 0, 0, 0, 0, 0, 0])  # noqa: E731
    Q, T = _line(2, [0.5, 0, 0.3], [0.5, 0, 0.299], sing)
    res = env.approve_linear_move(Q, T)
    assert res.status is MotionStatus.VELOCITY_LIMITS and "singularity" in res.reason
    # an IK branch flip between samples
    Q, T = _line(5, [0.5, 0, 0.3], [0.5, 0, 0.25], smooth)
    Q[3, 2] += 1.0
    assert env.approve_linear_move(Q, T).status is MotionStatus.IK_FAILED
    # a line that leaves the TCP box
    Q, T = _line(5, [0.5, 0, 0.05], [0.5, 0, -0.05], smooth)
    res = env.approve_linear_move(Q, T)
    assert res.status is MotionStatus.OUT_OF_WORKSPACE and "path sample" in res.reason


def test_limits_from_the_example_cell():
    from pathlib import Path

    from graspview.cell import load_cell

    cell = load_cell(Path(__file__).resolve().parents[1] / "examples" / "cell.example.toml")
    lim = SafetyLimits.from_cell(cell)
    assert lim.joint_upper[1] == pytest.approx(math.radians(128.9))
    assert lim.max_joint_speed[0] == pytest.approx(math.radians(40.0))
    assert lim.max_cartesian_speed == cell.limits.max_cartesian_speed_m_s
    assert lim.tcp_box.lower == cell.workspace.tcp_lower


def test_a_mostly_rotating_line_is_slow_but_not_a_singularity():
    lim = limits()
    env = SafetyEnvelope(lim)
    env.set_scene_cloud(np.zeros((0, 3)))
    n = 21
    s = np.linspace(0, 1, n)
    # 5 mm of travel while the tool rolls 60 deg about its approach axis (joint 6 follows it)
    T = np.stack([make_pose(DOWN @ rot_z(a * math.pi / 3), [0.5, 0.0, 0.3 - 0.005 * a]) for a in s])
    Q = np.stack([np.array([0, 0, 0, 0, 0, 0, a * math.pi / 3]) for a in s])
    res = env.approve_linear_move(Q, T)
    assert isinstance(res, ApprovedMotion), res
    assert res.angular_speed <= lim.max_angular_speed + 1e-12
    assert res.linear_speed < lim.min_linear_speed  # paced by the rotation
    # position and orientation finish together
    assert 0.005 / res.linear_speed == pytest.approx((math.pi / 3) / res.angular_speed, rel=1e-6)


def test_short_moves_before_any_cloud_only_when_the_cell_allows_them():
    q0, q1 = np.zeros(7), np.zeros(7)
    q1[0] = 0.06  # the toy TCP travels 3 cm on its 0.5 m circle
    strict = SafetyEnvelope(limits())
    res = strict.approve_joint_move(q0, q1, planar_fk)
    assert res.status is MotionStatus.COLLISION and "30 mm" in res.reason
    allowing = SafetyEnvelope(limits(unmapped_motion_m=0.05))
    assert isinstance(allowing.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)
    q1[0] = 0.3  # 15 cm: still refused
    assert allowing.approve_joint_move(q0, q1, planar_fk).status is MotionStatus.COLLISION


def test_the_support_plane_is_tested_as_a_plane():
    # The toy arm's TCP stays at 0.4 m; a "table" at 0.39 m puts its fingertips under it.
    env = SafetyEnvelope(limits())
    q0, q1 = np.zeros(7), np.zeros(7)
    q1[0] = 0.6
    noise = np.array([[0.5, 0.0, 0.401], [0.49, 0.01, 0.402], [0.48, 0.0, 0.398]])
    low = SupportPlane(np.array([0.0, 0.0, 1.0]), 0.30, band=0.004)
    env.set_scene_cloud(noise - np.array([0.0, 0.0, 0.1]), support=low)
    assert isinstance(env.approve_joint_move(q0, q1, planar_fk), ApprovedMotion)
    # The plane's own noisy points (within its band) are not obstacles ...
    table = SupportPlane(np.array([0.0, 0.0, 1.0]), 0.398, band=0.006)
    env.set_scene_cloud(noise, support=table)
    assert len(env.obstacle_points()) == 0
    # ... but the plane itself is: the fingertips (4.5 mm past the TCP at 0.4 m) are under it.
    res = env.approve_joint_move(q0, q1, planar_fk)
    assert res.status is MotionStatus.COLLISION and "support plane" in res.reason
    assert env.check_gripper_at(planar_fk(q1)).status is MotionStatus.COLLISION
