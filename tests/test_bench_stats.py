"""Bench statistics, summary schema and the runner's resumability (fast fake episodes)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from graspview.bench import protocols as P
from graspview.bench.report import bench_rows, report_protocol, summarize
from graspview.bench.runner import EPISODES_FILE, ResumeMismatchError, read_rows, run_tasks
from graspview.bench.stats import paired_difference_interval, wilson_interval
from graspview.demo import DemoConfig, flag_value
from graspview.episode import EpisodeResult, EpisodeStatus, ViewRecord


def fake_episode(options: DemoConfig) -> dict:
    """Deterministic in the seed; MV succeeds more than SV, so tables have structure. The row's
    ``result`` has the real record's shape (``EpisodeResult.to_dict``)."""
    p = {"rgbd": 0.3, "sv": 0.5, "mv": 0.8}[options.pipeline.mode]
    success = (options.seed % 1000) / 1000 < p
    pose = np.eye(4).tolist()
    return EpisodeResult(
        status=EpisodeStatus.SUCCESS if success else EpisodeStatus.GRASP_FAILED,
        reason="fake",
        query=options.query,
        mode=options.pipeline.mode,
        backends={"geometry": "fake", "scorer": options.pipeline.backends.scorer},
        nbv_count=options.pipeline.nbv.budget if options.pipeline.mode == "mv" else 0,
        views=(
            ViewRecord(0, "initial", pose, true_visible_fraction=0.2),
            ViewRecord(1, "nbv", pose, true_visible_fraction=0.7),
        ),
        scale=1.0 if options.pipeline.scale.source == "fixed" else 0.9,
        scale_true=0.9,
        pose_errors={"rot_deg_median": 1.0, "trans_m_median": 0.01},
        timings_ms={"capture": 10.0, "plan": 5.0, "total": 15.0},
    ).to_dict()


def interrupting_episode(options: DemoConfig) -> dict:
    if options.seed % 3 == 0:
        raise KeyboardInterrupt  # not an Exception: escapes the runner like Ctrl-C
    return fake_episode(options)


@pytest.mark.parametrize(
    ("s", "n", "lo", "hi"),
    [
        # Wilson (1927) score interval, z = 1.959964. s = 0 has the closed form
        # upper = z^2 / (n + z^2) (0.161125 for n = 20); the others are scipy 1.x
        # binomtest(s, n).proportion_ci(method="wilson"), rounded to 6 digits.
        (5, 10, 0.236593, 0.763407),
        (0, 20, 0.0, 0.161125),
        (20, 20, 0.838875, 1.0),
        (16, 20, 0.583983, 0.919342),
        (1, 8, 0.022417, 0.470888),
    ],
)
def test_wilson_known_values(s: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(s, n)
    assert got[0] == pytest.approx(lo, abs=1e-6)
    assert got[1] == pytest.approx(hi, abs=1e-6)


def test_wilson_matches_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    for n in (1, 7, 20, 160):
        for s in range(0, n + 1, max(1, n // 7)):
            ci = stats.binomtest(s, n).proportion_ci(confidence_level=0.95, method="wilson")
            assert wilson_interval(s, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_wilson_contains_the_estimate_and_hits_the_ends_exactly() -> None:
    for n in range(1, 200):
        for s in range(n + 1):
            lo, hi = wilson_interval(s, n)
            assert 0.0 <= lo <= s / n <= hi <= 1.0
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


def test_wilson_rejects_bad_counts() -> None:
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_seeds_are_paired_and_stable() -> None:
    tasks = P.tasks("objects", 2)
    assert len(tasks) == 2 * 2 * (3 + 2) * 8  # RGB-D, SV, MV emulated; SV, MV mvs
    by_scene: dict = {}
    for t in tasks:
        by_scene.setdefault((t.extra["target"], t.factors["occlusion"], t.trial), set()).add(t.seed)
    # the three methods of one (object, occlusion, trial) share one scene seed
    assert all(len(seeds) == 1 for seeds in by_scene.values())
    assert len({t.key for t in tasks}) == len(tasks)
    assert [t.seed for t in P.tasks("objects", 2)] == [t.seed for t in tasks]
    assert {t.seed for t in P.tasks("objects", 2, base_seed=1)}.isdisjoint({t.seed for t in tasks})
    occluded = [t.options.scene.occlusion for t in tasks if t.factors["occlusion"] == "occluded"]
    assert set(occluded) == {"medium", "hard"}


def test_protocol_grids() -> None:
    assert len(P.cells("nbv")) == 24  # emulated and mvs
    assert {c.options.pipeline.mode for c in P.cells("nbv") if c.factor_dict["nbv"] == 0} == {"sv"}
    assert len(P.cells("distance")) == 6
    assert [c.options.pipeline.scale.source for c in P.cells("alignment")] == ["fixed", "auto"]
    assert [c.factor_dict["scorer"] for c in P.cells("scorers")] == [
        "random",
        "heuristic",
        "oracle",
    ]
    assert P.expand("all") == P.PROTOCOLS
    with pytest.raises(ValueError, match="unknown protocol"):
        P.cells("tables")


def test_summary_schema_and_resume(tmp_path) -> None:
    tasks = P.tasks("nbv", 3)
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, tmp_path, episode_fn=interrupting_episode, progress=False)
    first = read_rows(tmp_path / EPISODES_FILE)
    assert 0 < len(first) < len(tasks)
    # a torn line from a killed writer is dropped, not counted
    with (tmp_path / EPISODES_FILE).open("a") as f:
        f.write('{"key": "nbv/torn')
    stats = run_tasks(tasks, tmp_path, episode_fn=fake_episode, progress=False)
    assert stats.skipped == len(first) and stats.ran == len(tasks) - len(first)
    again = run_tasks(tasks, tmp_path, episode_fn=fake_episode, progress=False)
    assert again.ran == 0 and again.skipped == len(tasks)
    lines = (tmp_path / EPISODES_FILE).read_text().splitlines()
    keys = [json.loads(line)["key"] for line in lines]
    assert sorted(keys) == sorted(t.key for t in tasks)  # each episode exactly once

    report_protocol("nbv", tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) == {"protocol", "cells"} and summary["protocol"] == "nbv"
    assert len(summary["cells"]) == 24
    for cell in summary["cells"]:
        assert set(cell) - {"geometry"} == {
            "nbv",
            "occlusion",
            "n",
            "successes",
            "success_rate",
            "ci95",
        }
        assert cell["n"] == 3
        assert cell["success_rate"] == pytest.approx(cell["successes"] / 3)
        lo, hi = cell["ci95"]
        assert lo <= cell["success_rate"] <= hi
        assert (lo, hi) == pytest.approx(wilson_interval(cell["successes"], 3))
    # the fake's rates, recomputed from the rows
    rows = read_rows(tmp_path / EPISODES_FILE)
    expect = sum(fake_episode(P.tasks("nbv", 3)[i].options)["success"] for i in range(len(tasks)))
    assert sum(c["successes"] for c in summary["cells"]) == expect
    tables = (tmp_path / "tables.md").read_text()
    assert "paper, real robot" in tables and "geometry=fake" in tables
    assert (tmp_path / "nbv.png").stat().st_size > 1000
    assert summarize("nbv", bench_rows(rows, "nbv")) == summary


def test_resume_refuses_changed_options(tmp_path) -> None:
    run_tasks(P.tasks("alignment", 1), tmp_path, episode_fn=fake_episode, progress=False)
    with pytest.raises(ResumeMismatchError, match="fresh --out"):
        run_tasks(
            P.tasks("alignment", 1, base_seed=7), tmp_path, episode_fn=fake_episode, progress=False
        )


def test_harness_failures_are_recorded_not_counted(tmp_path) -> None:
    def broken(options: DemoConfig) -> dict:
        from graspview.sim.scene import SceneGenerationError

        raise SceneGenerationError("no scene", "reach", {"reach": 3})

    tasks = P.tasks("alignment", 2)
    run_tasks(tasks, tmp_path, episode_fn=broken, progress=False)
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert {r["harness_error"] for r in rows} == {"scene_failed"}
    summary = summarize("alignment", bench_rows(rows, "alignment"))
    assert all(c["n"] == 0 and math.isnan(c["success_rate"]) for c in summary["cells"])


def test_every_table_renders(tmp_path) -> None:
    # clear's unit is a clearing run, not an episode: its tables are tested in test_bench_clear.
    for name in (p for p in P.PROTOCOLS if p != P.CLEAR):
        d = tmp_path / name
        run_tasks(P.tasks(name, 2), d, episode_fn=fake_episode, progress=False)
        report_protocol(name, d)
        text = (d / "tables.md").read_text()
        assert "Per-stage timing" in text and "Backends that produced this table" in text
    objects = (tmp_path / "objects" / "tables.md").read_text()
    assert "60.625" in objects and "76.875" in objects  # the paper's Table I averages
    assert "3.46" in (tmp_path / "alignment" / "tables.md").read_text()
    assert (tmp_path / "objects" / "objects.png").exists()
    assert (tmp_path / "distance" / "distance.png").exists()


def test_process_pool_matches_serial(tmp_path) -> None:
    tasks = P.tasks("alignment", 2)
    run_tasks(tasks, tmp_path / "serial", episode_fn=fake_episode, progress=False)
    run_tasks(tasks, tmp_path / "pool", workers=2, episode_fn=fake_episode, progress=False)

    def outcome(path):
        return {r["key"]: (r["seed"], r["result"]) for r in read_rows(path / EPISODES_FILE)}

    assert outcome(tmp_path / "serial") == outcome(tmp_path / "pool")


def test_ray_engine_names_the_extra(tmp_path, monkeypatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    from graspview.errors import MissingExtraError

    with pytest.raises(MissingExtraError, match=r"graspview\[ray\]"):
        run_tasks(
            P.tasks("alignment", 1), tmp_path, engine="ray", episode_fn=fake_episode, progress=False
        )


@pytest.mark.slow
def test_ray_matches_local(tmp_path, monkeypatch) -> None:
    ray = pytest.importorskip("ray")
    # Ray's workers import the episode function by module name: let them find this test module.
    here = str(Path(__file__).resolve().parent)
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)
    )
    tasks = P.tasks("alignment", 2)
    run_tasks(tasks, tmp_path / "local", episode_fn=fake_episode, progress=False)
    try:
        run_tasks(
            tasks,
            tmp_path / "ray",
            engine="ray",
            workers=2,
            episode_fn=fake_episode,
            progress=False,
        )
    finally:
        ray.shutdown()

    def outcome(path):
        return {r["key"]: (r["seed"], r["result"]) for r in read_rows(path / EPISODES_FILE)}

    assert outcome(tmp_path / "local") == outcome(tmp_path / "ray")


# ---- the ladder and paired differences ----------------------------------------------------------
def test_ladder_rungs_run_the_same_scenes_and_hard_gets_the_full_count() -> None:
    tasks = P.tasks("ladder", 4)
    hard = [t for t in tasks if t.factors["occlusion"] == "hard"]
    easy = [t for t in tasks if t.factors["occlusion"] == "none"]
    assert len(hard) == 4 * len(P.LADDER_RUNGS) and len(easy) == 1 * len(P.LADDER_RUNGS)
    by_trial: dict = {}
    for t in tasks:
        by_trial.setdefault((t.factors["occlusion"], t.trial), set()).add(t.seed)
    assert all(len(seeds) == 1 for seeds in by_trial.values())  # every rung: the same scene
    rungs = {t.factors["rung"]: t.options for t in hard if t.trial == 0}
    default = rungs[P.DEFAULT_RUNG]
    assert tuple(flag_value(default, f) for f in ("mode", "nbv", "fusion", "geometry_noise")) == (
        "mv",
        2,
        "kinematic",
        "default",
    )
    assert flag_value(rungs["model fusion (the paper's)"], "fusion") == "model"
    assert flag_value(rungs["privileged planner (true surfaces, SV)"], "planner_input") == "truth"
    assert flag_value(rungs["mvs geometry (posed stereo)"], "geometry") == "mvs"


def test_overrides_apply_where_a_cell_does_not_fix_the_option() -> None:
    tasks = P.tasks("ladder", 1, overrides={"fusion": "model", "planner": "contact-graspnet"})
    opts = {t.factors["rung"]: t.options for t in tasks if t.factors["occlusion"] == "hard"}
    assert flag_value(opts[P.DEFAULT_RUNG], "fusion") == "model"
    assert flag_value(opts["kinematic fusion + refinement"], "fusion") == "model"
    assert all(flag_value(o, "planner") == "contact-graspnet" for o in opts.values())
    objects = P.tasks("objects", 1, overrides={"fusion_refine": False})
    assert all(not flag_value(t.options, "fusion_refine") for t in objects)
    with pytest.raises(ValueError, match="unknown episode option"):
        P.tasks("objects", 1, overrides={"fusoin": "model"})


def newcombe_independent(x1: int, n1: int, x2: int, n2: int) -> tuple[float, float]:
    """Newcombe's hybrid score interval for two independent proportions (method 10 with the
    correlation term zero), written out from its published formula."""
    p1, p2 = x1 / n1, x2 / n2
    l1, u1 = wilson_interval(x1, n1)
    l2, u2 = wilson_interval(x2, n2)
    d = p1 - p2
    return d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt(
        (u1 - p1) ** 2 + (p2 - l2) ** 2
    )


def test_paired_interval_reduces_to_newcombe_without_correlation() -> None:
    # a d == b c makes phi zero: the paired interval is then the independent hybrid interval.
    diff, lo, hi = paired_difference_interval(6, 6, 4, 4)
    ref_lo, ref_hi = newcombe_independent(12, 20, 10, 20)
    assert diff == pytest.approx(0.1)
    assert lo == pytest.approx(ref_lo) and hi == pytest.approx(ref_hi)


def test_paired_interval_properties() -> None:
    # Positive correlation (most pairs agree) narrows the interval around the same difference.
    _, lo_ind, hi_ind = paired_difference_interval(6, 6, 4, 4)
    _, lo_cor, hi_cor = paired_difference_interval(11, 2, 0, 7)
    assert hi_cor - lo_cor < hi_ind - lo_ind
    for counts in [(0, 0, 0, 20), (20, 0, 0, 0), (0, 10, 0, 0), (3, 0, 9, 2), (5, 5, 5, 5)]:
        d, lo, hi = paired_difference_interval(*counts)
        assert -1.0 <= lo <= d <= hi <= 1.0
    assert paired_difference_interval(10, 0, 0, 10)[0] == 0.0
    with pytest.raises(ValueError):
        paired_difference_interval(-1, 0, 0, 0)


def test_paired_interval_covers_the_true_difference() -> None:
    # Monte Carlo coverage of the 95 % interval on correlated pairs (80 pairs, as the ladder).
    import numpy as np

    rng = np.random.default_rng(0)
    true_first, true_second, covered, runs = 0.7, 0.55, 0, 400
    for _ in range(runs):
        u = rng.random(80)
        first = u < true_first
        second = (u < true_second) ^ (rng.random(80) < 0.1)  # correlated with the first
        truth = true_first - (true_second * 0.9 + (1 - true_second) * 0.1)
        a = int(np.sum(first & second))
        b = int(np.sum(first & ~second))
        c = int(np.sum(~first & second))
        _, lo, hi = paired_difference_interval(a, b, c, 80 - a - b - c)
        covered += lo <= truth <= hi
    assert 0.92 <= covered / runs <= 0.99
