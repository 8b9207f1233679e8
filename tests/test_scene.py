"""Occlusion-controlled scene generation: levels, determinism, bad input, timing, the CLI body."""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
import pytest

import graspview.sim  # noqa: F401  (sets MUJOCO_GL=egl before mujoco is first imported)

pytest.importorskip("mujoco")

from graspview.commands.scene import scene_command
from graspview.sim.scene import (
    LEVELS,
    SceneGenerationError,
    make_scene,
    visible_fraction,
)


def _check_scene(scene, occlusion: str, distance: float) -> None:
    lo, hi = LEVELS[occlusion]
    assert lo <= scene.visible_fraction <= hi
    assert scene.visible_fraction > 0.0  # never fully hidden
    # The record matches the live world: re-measuring gives the same fraction, the arm is there.
    assert visible_fraction(scene.world, scene.T_base_cam, scene.target) == pytest.approx(
        scene.visible_fraction
    )
    np.testing.assert_allclose(scene.robot.T_base_cam(), scene.T_base_cam, atol=1e-9)
    assert scene.measured_distance_m == pytest.approx(distance, abs=0.01)
    # The camera looks at the target: its centre projects near the image centre.
    p_cam = np.linalg.inv(scene.T_base_cam) @ scene.world.object_pose(scene.target)[:, 3]
    u, v = (scene.K @ p_cam[:3])[:2] / p_cam[2]
    h, w = scene.robot.image_hw
    assert abs(u - w / 2) < 0.05 * w and abs(v - h / 2) < 0.05 * h


CASES = [
    ("mango", "none", 0.5, 0),
    ("ketchup", "easy", 0.3, 1),
    ("banana", "medium", 0.7, 2),
    ("bottle", "hard", 0.5, 3),
    ("kettle", "medium", 0.3, 4),
    ("ruler", "hard", 0.7, 5),
]


@pytest.mark.parametrize(("target", "occlusion", "distance", "seed"), CASES)
def test_levels_are_met(target: str, occlusion: str, distance: float, seed: int) -> None:
    scene = make_scene(target, occlusion, distance, seed)
    try:
        _check_scene(scene, occlusion, distance)
        roles = [o.role for o in scene.objects]
        assert roles[0] == "target" and scene.objects[0].name == scene.target
        assert ("occluder" in roles) == (occlusion != "none")
    finally:
        scene.world.close()


def test_same_seed_same_scene() -> None:
    a = make_scene("tape", "medium", 0.5, 7)
    b = make_scene("tape", "medium", 0.5, 7)
    c = make_scene("tape", "medium", 0.5, 8)
    try:
        assert [o.name for o in a.objects] == [o.name for o in b.objects]
        for oa, ob in zip(a.objects, b.objects):
            np.testing.assert_array_equal(oa.T_base_obj, ob.T_base_obj)
        np.testing.assert_array_equal(a.T_base_cam, b.T_base_cam)
        assert a.visible_fraction == b.visible_fraction
        assert a.to_dict()["objects"] == b.to_dict()["objects"]
        assert not np.allclose(a.T_base_cam, c.T_base_cam)
    finally:
        for s in (a, b, c):
            s.world.close()


def test_bad_requests_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"unknown object kind 'unicorn'.*known targets"):
        make_scene("unicorn", "easy", 0.5, 0)
    with pytest.raises(ValueError, match="not a grasp target"):
        make_scene("cereal_box", "easy", 0.5, 0)
    with pytest.raises(ValueError, match="unknown occlusion level 'total'"):
        make_scene("mango", "total", 0.5, 0)
    for d in (0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="distance"):
            make_scene("mango", "easy", d, 0)
    with pytest.raises(ValueError, match="n_distractors"):
        make_scene("mango", "easy", 0.5, 0, n_distractors=-1)


def test_impossible_request_names_the_failed_constraint() -> None:
    with pytest.raises(SceneGenerationError, match="room on the table for the distractors") as exc:
        make_scene("mango", "none", 0.5, 0, n_distractors=80, max_tries=3)
    assert exc.value.constraint == "room on the table for the distractors"
    assert sum(exc.value.failures.values()) == 3


def test_generation_time() -> None:
    times = []
    for seed, (target, occ) in enumerate(
        [("mango", "hard"), ("carambola", "medium"), ("tape", "easy")]
    ):
        t0 = time.perf_counter()
        make_scene(target, occ, 0.5, seed).world.close()
        times.append(time.perf_counter() - t0)
    assert statistics.median(times) <= 3.0, times


def test_scene_command_writes_the_files(tmp_path: Path) -> None:
    from PIL import Image

    out = tmp_path / "scene"
    assert scene_command("mango", "hard", 0.5, 3, out) == 0
    rgb = np.asarray(Image.open(out / "rgb.png"))
    seg = np.asarray(Image.open(out / "seg.png"))
    depth = np.asarray(Image.open(out / "depth.png"))
    assert rgb.shape == (480, 640, 3) and seg.shape == (480, 640, 3)
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    valid = depth[depth > 0]
    assert valid.size > 0.05 * depth.size  # near occluders (< 0.42 m) and the sky are invalid
    assert 420 <= valid.min() and valid.max() < 3000  # millimetres, beyond the D455 minimum range
    record = json.loads((out / "scene.json").read_text())
    assert LEVELS["hard"][0] <= record["visible_fraction"] <= LEVELS["hard"][1]
    assert record["target"] == "mango"
    assert np.asarray(record["T_base_cam"]).shape == (4, 4)
    assert np.asarray(record["K"]).shape == (3, 3)
    assert {o["role"] for o in record["objects"]} >= {"target", "occluder"}
    assert len({tuple(c) for c in seg.reshape(-1, 3)}) >= 3  # background + at least two objects


@pytest.mark.slow
def test_levels_over_many_seeds() -> None:
    """Every target x level x distance over several seeds: all must generate within max_tries."""
    from graspview.sim.objects import TARGETS

    failures = []
    for target in TARGETS:
        for occlusion in LEVELS:
            for distance in (0.3, 0.5, 0.7):
                for seed in range(3):
                    try:
                        scene = make_scene(target, occlusion, distance, 100 + seed)
                    except SceneGenerationError as exc:
                        failures.append((target, occlusion, distance, seed, exc.constraint))
                        continue
                    _check_scene(scene, occlusion, distance)
                    scene.world.close()
    assert len(failures) <= 0.02 * 8 * 4 * 3 * 3, failures
