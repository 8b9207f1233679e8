"""The clear bench protocol: its grid, paired seeds, the runner (one row per clearing run,
resumable), the statistics and tables with the published numbers, `bench all`'s smoke grid."""

from __future__ import annotations

import json
import math

import pytest

from graspview import clear as CL
from graspview.bench import clear as BC
from graspview.bench import protocols as P
from graspview.bench.runner import EPISODES_FILE, read_rows, run_tasks


def _fake_run(options: CL.ClearOptions) -> dict:
    """A clearing run on a fake table: MV succeeds more than RGB-D; deterministic in the seed.
    Built with the real round logic and result record, so the rows have the real shape."""
    import random

    rng = random.Random(options.seed)
    names = [f"obj{i}" for i in range(options.objects)]
    p = {"mv": 0.9, "sv": 0.6, "rgbd": 0.5}[options.episode.pipeline.mode]
    on = set(names)
    outcomes = {n: rng.random() for n in names}

    class Table:
        def present(self):
            return tuple(n for n in names if n in on)

        def describe(self, name):
            return ("mug", "white")

        def candidates(self, wanted):
            return [CL.Candidate(n, "mug", "white", 100) for n in names if n in wanted]

        def attempt(self, target, index, k=0):
            ok = (outcomes[target.name] + 0.37 * index) % 1.0 < p
            knocked = ("obj0",) if index == 1 and "obj0" in on and target.name != "obj0" else ()
            if ok:
                on.discard(target.name)
            for n in knocked:
                on.discard(n)
            status = CL.SUCCESS if ok else ("grasp_failed" if index % 2 else "no_grasp")
            return CL.Attempt(
                status,
                "fake",
                (target.name,) if ok else (),
                knocked,
                episode={
                    "status": status,
                    "timings_ms": {"total": 1000.0},
                    # a success after an empty grasp; a failed grasp; no motion without a grasp
                    "attempts": [{"status": "empty_grasp"}, {"status": "collision"}]
                    + ([{"status": "success"}] if ok else [])
                    if status != "no_grasp"
                    else [],
                },
                executed=status != "no_grasp",
            )

        def state(self):
            return [float(n in on) for n in names]

        def restore(self, state):
            on.clear()
            on.update(n for n, v in zip(names, state, strict=True) if v)

    query = CL.parse_clear_query(options.query)
    out = CL.clear_rounds(
        Table(), query, CL.ClearRules(options.budget, options.max_consecutive_failures)
    )
    result = CL.ClearResult(
        options=options,
        stopped=out.stopped,
        reason=out.reason,
        rounds=out.rounds,
        present=tuple(names),
        matching=tuple(names),
        left=tuple(n for n in names if n in on),
        backends={"geometry": "fake", "planner": options.episode.pipeline.backends.planner},
        chooser="fake",
    )
    return result.to_dict()


def test_grid_and_paired_seeds() -> None:
    tasks = BC.clear_tasks(3, planners=("antipodal",))
    assert len(tasks) == 3 * 2 * 3  # trials x layouts x methods
    assert len({t.key for t in tasks}) == len(tasks)
    by_scene: dict = {}
    for t in tasks:
        by_scene.setdefault((t.factors["layout"], t.trial), set()).add(t.seed)
        assert t.options.seed == t.seed and t.options.objects == 5
        assert t.options.episode.pipeline.nbv.candidate_truth is False
    assert all(len(s) == 1 for s in by_scene.values())  # every method clears the same scene
    assert len({next(iter(s)) for s in by_scene.values()}) == len(by_scene)
    modes = {t.factors["method"]: t.options.episode.pipeline.mode for t in tasks}
    assert modes == {"GraspView (MV)": "mv", "GraspView (SV)": "sv", "RGB-D (SV)": "rgbd"}
    cgn = BC.clear_tasks(1, methods=("mv",), planners=("contact-graspnet",), layouts=("pile",))
    assert [t.options.episode.pipeline.backends.planner for t in cgn] == ["contact-graspnet"]
    # overrides reach the episodes, except what a method fixes itself
    over = BC.clear_tasks(1, methods=("rgbd",), overrides={"fusion": "model", "mode": "mv"})
    assert {t.options.episode.pipeline.fusion.mode for t in over} == {"model"}
    assert {t.options.episode.pipeline.mode for t in over} == {"rgbd"}
    with pytest.raises(CL.ClearInputError, match="unknown method"):
        BC.clear_tasks(1, methods=("teleport",))
    with pytest.raises(CL.ClearInputError, match="unknown episode option"):
        BC.clear_tasks(1, overrides={"warp": 9})


def test_bench_all_runs_a_small_smoke_grid() -> None:
    assert P.CLEAR in P.PROTOCOLS and P.expand("all")[-1] == P.CLEAR
    tasks = P.tasks(P.CLEAR, 2)
    assert [t.factors["layout"] for t in tasks] == ["packed", "pile"]
    assert {t.options.objects for t in tasks} == {BC.SMOKE_OBJECTS}
    assert {t.factors["method"] for t in tasks} == {"GraspView (MV)"}
    with pytest.raises(ValueError, match="clearing runs"):
        P.cells(P.CLEAR)


def test_runner_report_and_resume(tmp_path) -> None:
    tasks = BC.clear_tasks(4, planners=("antipodal",), layouts=("packed",))
    stats = run_tasks(tasks, tmp_path, episode_fn=_fake_run, progress=False)
    assert stats.ran == len(tasks)
    again = run_tasks(tasks, tmp_path, episode_fn=_fake_run, progress=False)
    assert again.ran == 0 and again.skipped == len(tasks)
    rows = read_rows(tmp_path / EPISODES_FILE)
    BC.report_clear(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["protocol"] == "clear"
    cells = {c["method"]: c for c in summary["cells"]}
    assert list(cells) == ["GraspView (MV)", "GraspView (SV)", "RGB-D (SV)"]
    for method, cell in cells.items():
        mine = [r["result"] for r in rows if r["factors"]["method"] == method]
        attempts = sum(r["attempts"] for r in mine)
        successes = sum(r["successes"] for r in mine)
        removed = sum(len(r["removed"]) for r in mine)
        executed = sum(r["executed"] for r in mine)
        assert cell["runs"] == 4 and cell["attempts"] == attempts
        assert cell["gsr"] == pytest.approx(successes / attempts)
        assert cell["dr"] == pytest.approx(removed / (4 * 5))
        assert cell["gsr_executed"] == pytest.approx(successes / executed)
        moved = sum(rd["grasps_moved_for"] for r in mine for rd in r["rounds"])
        assert moved == sum(2 if rd["success"] else 1 for r in mine for rd in r["rounds"]
                            if rd["executed"])  # fmt: skip
        assert cell["grasps_moved"] == moved and moved > executed
        assert cell["gsr_per_grasp"] == pytest.approx(successes / moved)
        lo, hi = cell["gsr_ci95"]
        assert lo <= cell["gsr"] <= hi
        gsrs = [r["gsr"] for r in mine]
        assert cell["gsr_run_mean"] == pytest.approx(sum(gsrs) / 4)
        assert cell["knocked_off"] == sum(len(r["knocked_off"]) for r in mine)
    assert cells["GraspView (MV)"]["dr"] > cells["RGB-D (SV)"]["dr"]
    tables = (tmp_path / "tables.md").read_text()
    assert "87.9 ± 3" in tables and "GIGA (HR) (published)" in tables  # GIGA's Table I
    assert "another simulator (PyBullet)" in tables
    assert "GraspView (MV) − RGB-D (SV), antipodal, same scenes" in tables
    assert "no_grasp" in tables and "consecutive_failures" in tables
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert all(m["failed_rounds"] for m in metrics["cells"])


def test_paired_objects_pair_by_scene() -> None:
    def row(trial, removed, method):
        return {
            "trial": trial,
            "factors": {"method": method},
            "result": {"objects_matching": ["a", "b"], "removed": removed},
        }

    a = [row(0, ["a", "b"], "x"), row(1, ["a"], "x"), row(2, [], "x")]
    b = [row(0, ["a"], "y"), row(1, ["b"], "y")]  # trial 2 has no partner: left out
    assert BC.paired_objects(a, b) == (1, 2, 1, 0)


def test_a_crashed_round_fails_the_command(tmp_path, monkeypatch) -> None:
    def crashing(options):
        record = _fake_run(options)
        record["status"] = CL.ERROR
        record["crashed_rounds"] = 1
        return record

    from graspview.commands.bench import bench_clear_command

    code = bench_clear_command(
        layouts=("packed",), objects=3, trials=1, methods=("rgbd",), planners=("antipodal",),
        out=tmp_path, progress=False, quiet=True, episode_fn=crashing,
    )  # fmt: skip
    assert code == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["cells"][0]["crashed_rounds"] == 1
    assert "crashed" in (tmp_path / "tables.md").read_text()


def test_bench_command_runs_clear_through_the_generic_path(tmp_path) -> None:
    from graspview.commands.bench import bench_command

    assert bench_command("clear", trials=2, out=tmp_path, progress=False, quiet=True,
                         episode_fn=_fake_run) == 0  # fmt: skip
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 2 and {r["protocol"] for r in rows} == {"clear"}
    assert (tmp_path / "tables.md").read_text().startswith("# graspview bench clear")


def test_scene_failures_are_excluded_and_counted(tmp_path) -> None:
    def no_scene(options):
        from graspview.sim.clutter import ClutterGenerationError

        raise ClutterGenerationError("no room", "room", {"room": 8})

    run_tasks(BC.smoke_tasks(2), tmp_path, episode_fn=no_scene, progress=False)
    BC.report_clear(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert all(c["runs"] == 0 and c["excluded_runs"] == 1 for c in summary["cells"])
    assert all(c["gsr"] is None or math.isnan(c["gsr"]) for c in summary["cells"])
    assert "excluded" in (tmp_path / "tables.md").read_text()


def test_cli_commands_exist() -> None:
    from typer.testing import CliRunner

    from graspview.cli import app

    for args in (["bench", "clear", "--help"], ["clear", "--help"]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["bench", "clear", "--methods", "teleport", "--trials", "1"])
    assert res.exit_code == 2 and "unknown method" in res.output
