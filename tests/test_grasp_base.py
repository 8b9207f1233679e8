"""GraspSet (GraspGroup rows), the planner protocol, the catalogue and the graspnet adapter."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview import registry
from graspview.errors import MissingExtraError
from graspview.geometry.se3 import axis_angle_to_matrix, inv_pose, make_pose, rot_x
from graspview.grasping.base import (
    GRASP_ROW_SIZE,
    GraspInputError,
    GraspPlanner,
    GraspSet,
)
from graspview.hardware.gripper import check_points


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _grasps(n: int = 5, seed: int = 0) -> GraspSet:
    rng = np.random.default_rng(seed)
    return GraspSet.from_arrays(
        scores=rng.uniform(size=n),
        widths=rng.uniform(0.01, 0.08, size=n),
        rotations=_random_rotations(rng, n),
        translations=rng.uniform(-0.3, 0.3, size=(n, 3)),
        depths=0.02,
        object_ids=3,
    )


def test_rows_follow_the_graspgroup_layout() -> None:
    g = _grasps(4)
    assert g.array.shape == (4, GRASP_ROW_SIZE)
    row = g.array[0]
    assert row[0] == g.scores[0] and row[1] == g.widths[0]
    assert row[3] == pytest.approx(0.02)
    np.testing.assert_array_equal(row[4:13].reshape(3, 3), g.rotations[0])
    np.testing.assert_array_equal(row[13:16], g.translations[0])
    assert g.object_ids.tolist() == [3, 3, 3, 3]
    np.testing.assert_array_equal(g.approaches, g.rotations[:, :, 0])
    np.testing.assert_array_equal(g.closing_axes, g.rotations[:, :, 1])
    T = g.poses
    np.testing.assert_allclose(T[:, :3, :3], g.rotations)
    np.testing.assert_allclose(T[:, :3, 3], g.translations)


def test_set_is_immutable_and_copies_its_input() -> None:
    arr = _grasps(3).array.copy()
    g = GraspSet(arr)
    arr[0, 0] = 99.0
    assert g.scores[0] != 99.0
    with pytest.raises(ValueError):
        g.array[0, 0] = 1.0


def test_nan_rows_and_bad_points_raise_typed_errors() -> None:
    arr = _grasps(2).array.copy()
    arr[1, 5] = np.nan
    with pytest.raises(GraspInputError):
        GraspSet(arr)
    with pytest.raises(GraspInputError, match="NaN"):
        check_points(np.array([[0.0, 0.0, np.nan]]), "pts")
    with pytest.raises(GraspInputError, match="shape"):
        check_points(np.zeros((4, 2)), "pts")
    with pytest.raises(GraspInputError, match="empty"):
        check_points(np.zeros((0, 3)), "pts")


def test_empty_set_carries_its_reason() -> None:
    g = GraspSet.empty("too_few_points: 3")
    assert len(g) == 0 and not g and g.reason.startswith("too_few_points")
    assert g.sorted().reason == g.reason and len(g.nms()) == 0


def test_sorted_and_top() -> None:
    g = _grasps(6)
    s = g.sorted()
    assert np.all(np.diff(s.scores) <= 0)
    assert len(g.top(2)) == 2 and g.top(2).scores[0] == g.scores.max()


def test_concatenate_refuses_mixed_frames() -> None:
    a = _grasps(2)
    b = a.transformed(np.eye(4), frame="base")
    assert len(GraspSet.concatenate([a, a])) == 4
    with pytest.raises(GraspInputError, match="frames"):
        GraspSet.concatenate([a, b])


def test_nms_suppresses_duplicates_and_flipped_twins_but_keeps_distinct_grasps() -> None:
    R = np.eye(3)
    flipped = R @ rot_x(np.pi)  # the same parallel-jaw grasp, fingers swapped
    turned = R @ rot_x(np.pi / 2)  # closing axis rotated 90 degrees: a different grasp
    rots = np.stack([R, R, flipped, turned, R])
    t = np.array([[0, 0, 0], [0.003, 0, 0], [0, 0.002, 0], [0, 0, 0], [0.05, 0, 0]], dtype=float)
    g = GraspSet.from_arrays([0.9, 0.8, 0.7, 0.6, 0.5], 0.05, rots, t)
    kept = g.nms(translation_m=0.01, rotation_rad=np.deg2rad(30))
    assert kept.scores.tolist() == [0.9, 0.6, 0.5]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(-np.pi, np.pi))
def test_transformed_composes_poses(seed: int, angle: float) -> None:
    g = _grasps(3, seed)
    T = make_pose(axis_angle_to_matrix([0.3, -1.0, 0.5], angle), [0.1, -0.2, 0.4])
    gb = g.transformed(T, frame="base")
    assert gb.frame == "base"
    np.testing.assert_allclose(gb.poses, T @ g.poses, atol=1e-12)
    back = gb.transformed(inv_pose(T), frame="cam")
    np.testing.assert_allclose(back.array, g.array, atol=1e-12)
    np.testing.assert_array_equal(gb.widths, g.widths)


def test_planners_are_registered_and_the_antipodal_one_satisfies_the_protocol() -> None:
    assert {"antipodal", "graspnet"} <= set(registry.names("planner"))
    planner = registry.build("planner", "antipodal")
    assert isinstance(planner, GraspPlanner) and planner.name == "antipodal"


@pytest.mark.skipif(
    importlib.util.find_spec("graspnetAPI") is not None, reason="graspnetAPI is installed here"
)
def test_graspnet_backend_names_what_to_install_when_absent() -> None:
    with pytest.raises(MissingExtraError, match="graspnet"):
        registry.build("planner", "graspnet", checkpoint="missing.tar")
    from graspview.grasping.graspnet import GraspNetPlanner

    with pytest.raises(MissingExtraError, match="graspnet-baseline"):
        GraspNetPlanner("missing.tar", device="cpu")


def test_graspnet_adapter_runs_with_a_checkpoint() -> None:
    pytest.importorskip("graspnetAPI", reason="graspnet-baseline + graspnetAPI are not installed")
    import os

    ckpt = os.environ.get("GRASPNET_CHECKPOINT")
    if not ckpt:
        pytest.skip("set GRASPNET_CHECKPOINT (and GRASPNET_BASELINE_DIR) to test the adapter")
    torch = pytest.importorskip("torch")
    if not torch.cuda.is_available():
        pytest.skip("graspnet-baseline needs a CUDA GPU")
    from graspview.grasping.graspnet import GraspNetPlanner

    rng = np.random.default_rng(0)
    obj = rng.uniform(-0.025, 0.025, size=(3000, 3)) + np.array([0.0, 0.0, 0.5])
    table = np.c_[rng.uniform(-0.2, 0.2, size=(20000, 2)), np.full(20000, 0.53)]
    g = GraspNetPlanner(ckpt).plan(obj, np.r_[obj, table], rng=rng)
    assert g.frame == "cam"
    if len(g):
        assert np.all(np.diff(g.scores) <= 1e-9)
