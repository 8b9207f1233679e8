"""Smoke test of ``graspview bench planner`` in the MuJoCo workcell (the full run is reported, not
run here: 8 objects x 10 placements + clutter take minutes)."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported: headless rendering
pytest.importorskip("mujoco", reason="the simulator needs mujoco")


def test_clutter_placements_do_not_overlap_the_target() -> None:
    from graspview.bench.planner import _placements
    from graspview.sim import objects

    rng = np.random.default_rng(0)
    for _ in range(5):
        placed = _placements("mango", rng, 3)
        assert placed[0].kind == "mango" and len(placed) >= 2
        sx, sy, _ = objects.object_spec("mango").size_m
        r_target = 0.5 * np.hypot(sx, sy)
        for p in placed[1:]:
            assert p.kind in objects.DISTRACTORS
            dx, dy, _ = objects.object_spec(p.kind).size_m
            d = np.hypot(
                p.position[0] - placed[0].position[0], p.position[1] - placed[0].position[1]
            )
            assert d > r_target + 0.5 * np.hypot(dx, dy)


def test_planner_bench_smoke() -> None:
    try:
        from graspview.bench.planner import planner_bench

        result = planner_bench(
            "antipodal", placements=1, clutter_scenes=1, kinds=("ketchup",), seed=0
        )
    except Exception as exc:  # rendering needs an EGL/OSMesa stack
        if "gl" in str(exc).lower() or "egl" in str(exc).lower():
            pytest.skip(f"headless rendering unavailable: {exc}")
        raise
    assert {
        "success_rate",
        "clutter_success_rate",
        "trials",
        "per_object",
        "plan_ms_median",
    } <= set(result)
    assert result["trials"] == 2
    assert set(result["per_object"]) == {"ketchup"}
    assert 0.0 <= result["success_rate"] <= 1.0 and 0.0 <= result["clutter_success_rate"] <= 1.0
    assert result["plan_ms_median"] > 0
    # The upright ketchup bottle is the easy case: at least one of the two trials must succeed.
    assert result["success_rate"] + result["clutter_success_rate"] >= 0.5, result["failure_reasons"]


def test_bench_judges_physically_a_planner_that_misses_fails() -> None:
    from graspview.bench.planner import run_trial
    from graspview.grasping.antipodal import AntipodalPlanner
    from graspview.grasping.base import GraspSet

    class Beside:
        """The antipodal grasps moved 6 cm sideways (along each grasp's z): the pads miss."""

        name = "beside"

        def __init__(self) -> None:
            self.inner = AntipodalPlanner()

        def plan(self, obj, scene, **kw):  # type: ignore[no-untyped-def]
            rows = self.inner.plan(obj, scene, **kw).array.copy()
            rows[:, 13:16] += 0.06 * rows[:, 4:13].reshape(-1, 3, 3)[:, :, 2]
            return GraspSet(rows, frame="cam")

    try:
        result = run_trial(Beside(), "ketchup", np.random.default_rng(0))
    except Exception as exc:
        if "gl" in str(exc).lower():
            pytest.skip(f"headless rendering unavailable: {exc}")
        raise
    assert not result.success
    # Judged physically: the pads closed on nothing (checks may refuse others before any motion).
    assert "empty_grasp" in result.reasons
    assert set(result.reasons) <= {
        "empty_grasp", "slipped", "collision", "ik_failed", "motion_failed"
    }  # fmt: skip
