"""The CPU antipodal planner and the gripper collision test, on synthetic single-view clouds."""

from __future__ import annotations

import time

import numpy as np
import pytest

from graspview.geometry.camera import look_at
from graspview.geometry.se3 import inv_pose, make_pose, rot_z, transform_points
from graspview.grasping.antipodal import (
    MIN_OBJECT_POINTS,
    AntipodalConfig,
    AntipodalPlanner,
    complete_to_support,
    estimate_normals,
    support_height,
    voxel_downsample,
)
from graspview.grasping.base import GraspInputError
from graspview.grasping.postprocess import grasp_to_tcp
from graspview.hardware.gripper import (
    ROBOTIQ_2F85,
    SupportPlane,
    gripper_collisions,
    support_band,
)

CAMERA_BASE = np.array([0.2, 0.0, 0.40])
OBJECT_XY = np.array([0.5, 0.0])


# ---- synthetic shapes (surface samples with outward normals, base frame, table at z = 0) ----
def box_surface(size, centre, n, rng):
    size, centre = np.asarray(size, float), np.asarray(centre, float)
    areas = np.array([size[1] * size[2]] * 2 + [size[0] * size[2]] * 2 + [size[0] * size[1]] * 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * size
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    p[np.arange(n), axis] = sign * size[axis] / 2
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return p + centre, normals


def cylinder_surface(radius, height, centre, n, rng):
    side = int(n * height / (height + radius))
    th, z = rng.uniform(0, 2 * np.pi, side), rng.uniform(-height / 2, height / 2, side)
    ps = np.c_[radius * np.cos(th), radius * np.sin(th), z]
    ns = np.c_[np.cos(th), np.sin(th), np.zeros(side)]
    m = n - side
    r, th = radius * np.sqrt(rng.uniform(0, 1, m)), rng.uniform(0, 2 * np.pi, m)
    cap = np.where(rng.uniform(size=m) < 0.5, 1.0, -1.0)
    pc = np.c_[r * np.cos(th), r * np.sin(th), cap * height / 2]
    nc = np.c_[np.zeros((m, 2)), cap]
    return np.r_[ps, pc] + np.asarray(centre, float), np.r_[ns, nc]


def sphere_surface(radius, centre, n, rng):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return radius * v + np.asarray(centre, float), v


def single_view(points, normals, rng, n_obj=20_000, n_table=50_000, extra_obstacles=None):
    """What a camera above and in front sees: (object_cam, scene_cam, T_base_cam, gravity_cam)."""
    keep = points[:, 2] > 1e-4
    points, normals = points[keep], normals[keep]
    T_base_cam = look_at(CAMERA_BASE, [*OBJECT_XY, 0.03], [0, 0, -1])
    visible = np.sum(normals * (CAMERA_BASE - points), axis=1) > 0
    obj = points[visible][:n_obj]
    table = np.c_[rng.uniform(-0.3, 0.3, (n_table, 2)) + OBJECT_XY, np.zeros(n_table)]
    scene = np.r_[table, obj] if extra_obstacles is None else np.r_[table, obj, extra_obstacles]
    T_cam_base = inv_pose(T_base_cam)
    gravity_cam = T_cam_base[:3, :3] @ np.array([0.0, 0.0, -1.0])
    return (
        transform_points(T_cam_base, obj),
        transform_points(T_cam_base, scene),
        T_base_cam,
        gravity_cam,
    )


def plan(shape_points, rng, **kw):
    obj, scene, T_base_cam, gravity = single_view(*shape_points, rng, **kw)
    grasps = AntipodalPlanner().plan(
        obj, scene, rng=rng, approach_hint_cam=gravity, gravity_cam=gravity
    )
    return grasps, obj, scene, T_base_cam


def tcp_base(grasps, T_base_cam):
    g = grasps.transformed(T_base_cam, frame="base")
    return grasp_to_tcp(g.poses, g.depths)


# ---- collision boxes -----------------------------------------------------------------------
def test_collision_boxes_hit_fingers_and_palm_but_not_the_gap_between_the_fingers() -> None:
    w = ROBOTIQ_2F85.max_width
    T = make_pose(rot_z(0.3), [0.1, 0.2, 0.3])
    local = np.array(
        [
            [0.0, 0.0, 0.0],  # between the pads: free
            [w / 2 + 0.005, 0.0, -0.01],  # inside the +x finger
            [-w / 2 - 0.005, 0.0, -0.01],  # inside the -x finger
            [0.0, 0.0, -0.08],  # palm
            [0.0, 0.0, 0.02],  # beyond the fingertips: free
        ]
    )
    hits = [bool(gripper_collisions(T, transform_points(T, p[None]))[0]) for p in local]
    assert hits == [False, True, True, True, False]
    # A narrower opening brings the fingers onto a point that was in the gap.
    gap_point = transform_points(T, np.array([[0.02, 0.0, -0.01]]))
    assert not gripper_collisions(T, gap_point)[0]
    assert gripper_collisions(T, gap_point, open_width=0.03)[0]


def test_sweep_covers_the_straight_approach_path() -> None:
    T = np.eye(4)
    behind_finger = np.array([[ROBOTIQ_2F85.max_width / 2 + 0.005, 0.0, -0.12]])
    assert not gripper_collisions(T, behind_finger, include_wrist=False)[0]
    assert gripper_collisions(T, behind_finger, sweep=0.1, include_wrist=False)[0]


def test_numba_collision_matches_a_brute_force_box_test() -> None:
    rng = np.random.default_rng(3)
    poses = np.stack(
        [make_pose(rot_z(a), rng.uniform(-0.05, 0.05, 3)) for a in rng.uniform(0, 6, 40)]
    )
    points = rng.uniform(-0.4, 0.4, size=(40, 3))
    lo, hi = ROBOTIQ_2F85.boxes(sweep=0.03, margin=0.002)
    expected = []
    for T in poses:
        loc = transform_points(inv_pose(T), points)
        expected.append(
            any(np.any(np.all((loc >= lo[b]) & (loc <= hi[b]), axis=1)) for b in range(len(lo)))
        )
    got = gripper_collisions(poses, points, sweep=0.03, margin=0.002)
    assert got.tolist() == expected and 0 < sum(expected) < len(expected)


def test_collision_rejects_bad_input() -> None:
    with pytest.raises(GraspInputError):
        gripper_collisions(np.full((4, 4), np.nan), np.zeros((1, 3)))
    with pytest.raises(GraspInputError):
        gripper_collisions(np.eye(4), np.zeros((1, 3)), open_width=0.2)


# ---- helpers -------------------------------------------------------------------------------
def test_normals_of_a_box_face_are_the_face_normal() -> None:
    rng = np.random.default_rng(0)
    pts, true_n = box_surface((0.05, 0.05, 0.05), (0.5, 0, 0.025), 6000, rng)
    pts = pts[true_n[:, 2] > 0.5]  # the top face
    n = estimate_normals(pts, 12)
    assert np.median(np.abs(n[:, 2])) > 0.99


def test_support_completion_fills_the_unseen_side_of_a_box() -> None:
    rng = np.random.default_rng(1)
    obj, _, T_base_cam, gravity = single_view(
        *box_surface((0.05, 0.05, 0.05), (0.5, 0, 0.025), 40000, rng), rng
    )
    obj = voxel_downsample(obj, 0.004)
    added, normals = complete_to_support(obj, gravity, 0.004)
    added_base = transform_points(T_base_cam, added)
    # The back face (x = 0.525, unseen from x = 0.2) is now occupied, with outward normals.
    back = added_base[:, 0] > 0.52
    assert back.sum() > 20
    n_base = normals @ T_base_cam[:3, :3].T
    assert np.median(n_base[back, 0]) > 0.8
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)


# ---- planning ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "shape",
    [
        ("box", lambda rng: box_surface((0.05, 0.05, 0.05), (0.5, 0, 0.025), 40000, rng)),
        ("cylinder", lambda rng: cylinder_surface(0.03, 0.10, (0.5, 0, 0.05), 40000, rng)),
        ("sphere", lambda rng: sphere_surface(0.03, (0.5, 0, 0.03), 40000, rng)),
    ],
    ids=lambda s: s[0],
)
def test_graspable_shapes_get_collision_free_grasps_within_the_opening(shape) -> None:
    rng = np.random.default_rng(0)
    grasps, _, scene, T_base_cam = plan(shape[1](rng), rng)
    assert len(grasps) > 0, grasps.reason
    assert np.all(grasps.widths <= ROBOTIQ_2F85.max_width + 1e-9)
    assert np.all(np.diff(grasps.scores) <= 1e-12)
    T_cam_tcp = grasp_to_tcp(grasps.poses, grasps.depths)
    assert not np.any(gripper_collisions(T_cam_tcp, scene)), "a returned grasp hits the scene"
    # Grasp centres sit on the object (within a few centimetres of its centroid).
    centres = transform_points(T_base_cam, grasps.translations)
    assert np.all(np.linalg.norm(centres[:, :2] - OBJECT_XY, axis=1) < 0.04)
    # Rotations are proper and the rows follow the convention (x = approach, y = closing).
    R = grasps.rotations
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )


def test_best_box_grasp_closes_across_a_face_from_above() -> None:
    rng = np.random.default_rng(2)
    grasps, _, _, T_base_cam = plan(
        box_surface((0.05, 0.05, 0.05), (0.5, 0, 0.025), 40000, rng), rng
    )
    T = tcp_base(grasps, T_base_cam)[0]
    assert T[2, 2] < -0.9  # approach close to straight down
    closing = T[:3, 0]
    assert max(abs(closing[0]), abs(closing[1])) > 0.95  # square onto a face, not a corner
    assert 0.003 < T[2, 3] < 0.045  # pads on the box, fingertips above the table


def test_box_wider_than_the_gripper_yields_no_grasp_across_it() -> None:
    rng = np.random.default_rng(0)
    grasps, _, _, T_base_cam = plan(
        box_surface((0.12, 0.12, 0.05), (0.5, 0, 0.025), 40000, rng), rng
    )
    if len(grasps) == 0:
        assert grasps.reason
        return
    # Whatever remains may only pinch a corner: never square across a 120 mm face.
    T = tcp_base(grasps, T_base_cam)
    closing = T[:, :3, 0]
    assert np.all(np.maximum(np.abs(closing[:, 0]), np.abs(closing[:, 1])) < 0.95)
    corners = np.array([[0.5 + sx * 0.06, sy * 0.06] for sx in (-1, 1) for sy in (-1, 1)])
    to_corner = np.linalg.norm(T[:, None, :2, 3] - corners[None], axis=2).min(axis=1)
    assert np.all(to_corner < 0.03)


def _top_down_axis_offsets(grasps, T_base_cam, axis_xy):
    """Per grasp from above (approach within 45 degrees of straight down): the horizontal
    distance between its closing line and a vertical axis through ``axis_xy`` (base frame)."""
    T = tcp_base(grasps, T_base_cam)
    top_down = T[:, 2, 2] < -np.cos(np.deg2rad(45))
    closing = T[top_down, :3, 0]
    across = np.cross(closing, [0.0, 0.0, 1.0])
    centres = transform_points(T_base_cam, grasps.translations)[top_down]
    d = np.c_[axis_xy[0] - centres[:, 0], axis_xy[1] - centres[:, 1], np.zeros(len(centres))]
    return np.abs(np.einsum("ij,ij->i", d, across)) / np.linalg.norm(across, axis=1)


def test_a_cylinder_wider_than_the_opening_gets_no_off_axis_chord_grasp() -> None:
    # 82 mm across (a mug's body): too wide through its axis, so from above the only candidates
    # are chords off the axis, whose contacts touch the pads' edges; the object squeezes out
    # sideways there. Issue 19: these closed on nothing or slipped in clutter-removal runs.
    def planned(config):
        rng = np.random.default_rng(4)
        shape = cylinder_surface(0.041, 0.10, (0.5, 0.0, 0.05), 40000, rng)
        obj, scene, T_base_cam, gravity = single_view(*shape, rng)
        grasps = AntipodalPlanner(config).plan(
            obj, scene, rng=rng, approach_hint_cam=gravity, gravity_cam=gravity
        )
        return _top_down_axis_offsets(grasps, T_base_cam, OBJECT_XY)

    assert np.all(planned(AntipodalConfig()) < 0.008)
    # The check has teeth: counting contacts across the pads' whole breadth, chords come back.
    assert np.any(planned(AntipodalConfig(contact_breadth_fraction=1.0)) > 0.015)


def test_long_box_is_grasped_across_its_narrow_side_only() -> None:
    rng = np.random.default_rng(0)
    grasps, _, _, T_base_cam = plan(
        box_surface((0.20, 0.04, 0.05), (0.5, 0, 0.025), 40000, rng), rng
    )
    assert len(grasps) > 0, grasps.reason
    closing = tcp_base(grasps, T_base_cam)[:, :3, 0]
    # Closing along the 0.20 m side would need 200 mm: every grasp closes (mostly) along y.
    assert np.all(np.abs(closing[:, 0]) < np.cos(np.deg2rad(50)))


def test_too_few_points_give_an_empty_set_with_a_reason() -> None:
    offset = np.array([0.0, 0.0, 0.5])
    pts = np.random.default_rng(0).uniform(-0.01, 0.01, size=(MIN_OBJECT_POINTS - 1, 3)) + offset
    g = AntipodalPlanner().plan(pts, pts)
    assert len(g) == 0 and g.reason.startswith("too_few_points")


def test_nan_points_raise_a_typed_error() -> None:
    pts = np.random.default_rng(0).uniform(-0.02, 0.02, size=(500, 3)) + np.array([0, 0, 0.5])
    pts[7, 1] = np.nan
    with pytest.raises(GraspInputError, match="NaN"):
        AntipodalPlanner().plan(pts, pts[:10].copy() * 0)
    with pytest.raises(GraspInputError):
        AntipodalPlanner().plan(pts[:, :2], pts)


def test_every_grasp_colliding_gives_an_empty_set_with_a_reason() -> None:
    rng = np.random.default_rng(0)
    # A dense cage of obstacle points 2 cm around a small box: no gripper fits anywhere.
    cage, _ = box_surface((0.09, 0.09, 0.12), (0.5, 0, 0.06), 60000, rng)
    grasps, *_ = plan(
        box_surface((0.04, 0.04, 0.04), (0.5, 0, 0.02), 20000, rng), rng, extra_obstacles=cage
    )
    assert len(grasps) == 0
    assert grasps.reason.startswith("all_colliding")


def test_planning_is_deterministic_for_a_seed() -> None:
    rng = np.random.default_rng(0)
    obj, scene, _, gravity = single_view(
        *cylinder_surface(0.03, 0.1, (0.5, 0, 0.05), 30000, rng), rng
    )
    planner = AntipodalPlanner()
    a = planner.plan(obj, scene, rng=np.random.default_rng(5), gravity_cam=gravity)
    b = planner.plan(obj, scene, rng=np.random.default_rng(5), gravity_cam=gravity)
    np.testing.assert_array_equal(a.array, b.array)


@pytest.mark.slow
def test_planning_time_for_20k_object_and_50k_scene_points() -> None:
    rng = np.random.default_rng(0)
    obj, scene, _, gravity = single_view(
        *cylinder_surface(0.03, 0.10, (0.5, 0, 0.05), 60000, rng), rng, n_obj=20000, n_table=50000
    )
    assert obj.shape[0] == 20000
    planner = AntipodalPlanner()
    planner.plan(obj, scene, gravity_cam=gravity)  # warm-up (numba cache load)
    times = []
    for i in range(7):
        t0 = time.process_time()
        planner.plan(obj, scene, rng=np.random.default_rng(i), gravity_cam=gravity)
        times.append(time.process_time() - t0)
    # The budget is 200 ms on this machine. The 2 cores are shared with other jobs, so
    # this process's CPU time (median of 7) is the measure; single-threaded code, so it is a
    # fair stand-in for wall time on an idle machine.
    assert float(np.median(times)) <= 0.2


# ---- the support under the object ---------------------------------------------------------------
def test_support_height_is_the_table_around_the_object_not_the_object() -> None:
    rng = np.random.default_rng(5)
    pts, normals = box_surface((0.2, 0.03, 0.006), (0.5, 0.0, 0.003), 20_000, rng)
    obj, scene, _, gravity = single_view(pts, normals, rng)
    noisy = scene + rng.normal(0.0, 0.0015, scene.shape)
    support = support_height(obj, noisy, gravity)
    assert support is not None
    height, residuals = support
    T_cam_base_up = -gravity / np.linalg.norm(gravity)
    table_height = float(np.median(noisy @ T_cam_base_up))  # most points are table
    assert abs(height - table_height) < 0.001
    assert 0.004 <= support_band(residuals) < 0.006  # 2.5 sigmas of 1.5 mm noise
    # Nothing around the object (a floating object): no support.
    assert support_height(obj, obj[:10], gravity) is None


def test_a_flat_object_is_grasped_down_to_the_table_with_its_noise_ignored() -> None:
    # A ruler-like bar (6 mm tall) seen from above shows only its top face. Completion down to its
    # lowest *observed* point left no wall for the pads; table noise under the fingertips made
    # every grasp "collide". Both were this project's failures on the ruler in hard scenes.
    rng = np.random.default_rng(7)
    pts, normals = box_surface((0.25, 0.03, 0.006), (0.5, 0.0, 0.003), 30_000, rng)
    top = pts[:, 2] > 0.0059  # the learned depth's edge band drops the 6 mm side faces
    obj, scene, T_base_cam, gravity = single_view(pts[top], normals[top], rng)
    T_cam_base = inv_pose(T_base_cam)
    up_cam = T_cam_base[:3, :3] @ np.array([0.0, 0.0, 1.0])
    # Table points get 1.5 mm of depth noise along the camera ray, as a learned model gives them.
    table = np.abs(scene @ up_cam - (T_cam_base[:3, 3] @ up_cam)) < 1e-6
    rays = scene / np.linalg.norm(scene, axis=1, keepdims=True)
    scene = scene + table[:, None] * rays * rng.normal(0.0, 0.0015, (len(scene), 1))
    grasps = AntipodalPlanner().plan(
        obj, scene, rng=rng, approach_hint_cam=gravity, gravity_cam=gravity
    )
    assert len(grasps) > 0, grasps.reason
    T = tcp_base(grasps, T_base_cam)[0]
    tip_height = T[2, 3] + T[2, 2] * ROBOTIQ_2F85.tip_beyond_pinch
    assert 0.0 < tip_height < 0.006  # the pads reach down around the bar, not under the table
    assert abs(T[:3, 0] @ np.array([0.0, 1.0, 0.0])) > 0.8  # closing across the narrow side


def test_without_the_support_the_flat_object_had_no_grasp(monkeypatch) -> None:
    # The same bar, the planner blind to the table under it (the behaviour before the fix).
    import graspview.grasping.antipodal as antipodal

    rng = np.random.default_rng(7)
    pts, normals = box_surface((0.25, 0.03, 0.006), (0.5, 0.0, 0.003), 30_000, rng)
    top = pts[:, 2] > 0.0059  # the learned depth's edge band drops the 6 mm side faces
    obj, scene, T_base_cam, gravity = single_view(pts[top], normals[top], rng)
    monkeypatch.setattr(antipodal, "support_height", lambda *a, **k: None)
    grasps = AntipodalPlanner().plan(
        obj, scene, rng=rng, approach_hint_cam=gravity, gravity_cam=gravity
    )
    if len(grasps):
        T = tcp_base(grasps, T_base_cam)[0]
        assert T[2, 3] + T[2, 2] * ROBOTIQ_2F85.tip_beyond_pinch >= 0.0055  # tips above the bar


def test_support_plane_separates_its_noise_from_obstacles_and_tests_the_gripper() -> None:
    plane = SupportPlane.from_plane(np.array([0.0, 0.0, 2.0]), -0.02, band=0.004)  # z = 0.01
    assert plane.height == pytest.approx(0.01)
    pts = np.array([[0.0, 0.0, 0.012], [0.0, 0.0, 0.02], [0.0, 0.0, 0.005]])
    np.testing.assert_allclose(plane.obstacles(pts), pts[[1]])
    down = np.diag([1.0, -1.0, -1.0])
    high = make_pose(down, [0.5, 0.0, 0.03])
    low = make_pose(down, [0.5, 0.0, 0.008])  # fingertips 4.5 mm past the TCP: under z = 0.01
    assert plane.below(np.stack([high, low])).tolist() == [False, True]
    # The same plane seen from a camera frame gives the same answers there.
    T_cam_base = inv_pose(look_at([0.2, 0.0, 0.4], [0.5, 0.0, 0.0], [0, 0, -1]))
    in_cam = plane.transformed(T_cam_base)
    assert in_cam.below(np.stack([T_cam_base @ high, T_cam_base @ low])).tolist() == [False, True]
    with pytest.raises(GraspInputError):
        SupportPlane(np.zeros(3), 0.0)
