"""`graspview perf` smoke test in quick mode: the keys exist and the values are finite (no timing
assertions: this machine is shared)."""

from __future__ import annotations

import importlib.util
import json
import math

import pytest

from graspview.commands.perf import perf_command
from graspview.perf import (
    OPTIONAL_KEYS,
    PERF_TARGETS,
    format_perf_table,
    run_model_perf,
    run_perf,
    run_sim_perf,
)

KEYS = {
    "render_100k_ms",
    "render_1m_ms",
    "render_speedup_vs_numpy",
    "candidates_25x100k_ms",
    "extract_200k_ms",
    "extract_20k_ms",
    "fusion_4views_ms",
    "fusion_4views_refine_ms",
}
SIM_KEYS = {
    "sim_rgb_fps",
    "sim_depth_fps",
    "sim_segmentation_fps",
    "scene_generation_s",
    "grasp_attempt_s",
    "episode_mv_s",
}


def test_quick_perf_keys_and_finite_values(capsys):
    results = run_perf(quick=True, repeats=1)
    assert set(results) == KEYS
    assert set(PERF_TARGETS) == KEYS | SIM_KEYS | OPTIONAL_KEYS
    assert all(math.isfinite(v) and v > 0 for v in results.values())
    table = format_perf_table(results)
    for key in KEYS:
        assert key in table
    assert perf_command(as_json=True, quick=True, repeats=1, sim=False, models=False) == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed) == KEYS


def test_table_judges_targets_only_for_full_runs():
    values = dict.fromkeys(KEYS, 1.0)
    values["candidates_25x100k_ms"] = 160.0
    full = format_perf_table(values)
    assert "MISSED" in full and full.count(" ok") == 6
    quick = format_perf_table(values, quick=True)
    assert "MISSED" not in quick and "quick mode" in quick


def test_quick_sim_perf_measures_the_simulator():
    results = run_sim_perf(quick=True, repeats=1)
    # The episode is timed in full runs only (it is the demo itself).
    assert set(results) == SIM_KEYS - {"episode_mv_s"}
    assert all(math.isfinite(v) and v > 0 for v in results.values())


@pytest.mark.skipif(
    any(importlib.util.find_spec(m) is None for m in ("torch", "cgn_pytorch")),
    reason="needs the [cgn] extra and cgn-pytorch",
)
def test_quick_model_perf_times_the_learned_planner():
    results = run_model_perf(quick=True, repeats=1)
    assert set(results) == OPTIONAL_KEYS
    assert all(math.isfinite(v) and v > 0 for v in results.values())
    assert "cgn_plan_20k_s" in format_perf_table(results)
