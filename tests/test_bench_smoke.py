"""The bench end to end through the real scene generator and pipeline."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from graspview.bench import protocols as P
from graspview.bench.runner import EPISODES_FILE, execute_task, read_rows
from graspview.demo import with_flags


def _without_timings(result: dict) -> dict:
    """The result without wall-clock measurements (the only fields that may differ)."""
    scene = {k: v for k, v in result["scene"].items() if k != "generation_s"}
    return {**{k: v for k, v in result.items() if k != "timings_ms"}, "scene": scene}


def test_real_episode_is_deterministic(monkeypatch) -> None:
    # The premise of resuming and of Ray giving the local pool's results: same task, same row.
    monkeypatch.setenv("MUJOCO_GL", "egl")
    task = next(t for t in P.tasks("distance", 1) if t.options.pipeline.mode == "rgbd")
    first = execute_task(task)
    second = execute_task(task)
    assert first["harness_error"] is None, first["result"]["reason"]
    assert _without_timings(first["result"]) == _without_timings(second["result"])
    assert first["result"]["backends"]["geometry"].startswith("depth-sensor")
    other = replace(task, options=with_flags(task.options, seed=task.seed + 1))
    assert execute_task(other)["result"]["scene"] != first["result"]["scene"]


def test_real_rgbd_cells_through_runner_and_report(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.bench.report import report_protocol
    from graspview.bench.runner import run_tasks

    tasks = [t for t in P.tasks("distance", 1) if t.options.pipeline.mode == "rgbd"][:2]
    stats = run_tasks(tasks, tmp_path, progress=False)
    assert stats.ran == 2
    report_protocol("distance", tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [c["distance_m"] for c in summary["cells"]] == [0.3, 0.5]
    assert all(c["n"] == 1 and c["method"] == "RealSense (RGB-D)" for c in summary["cells"])
    assert "depth-sensor" in (tmp_path / "tables.md").read_text()


@pytest.mark.slow
def test_alignment_protocol_end_to_end(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.commands.bench import bench_command

    assert bench_command("alignment", trials=2, workers=1, out=tmp_path, progress=False) == 0
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 4
    assert {r["options"]["pipeline"]["scale"]["source"] for r in rows} == {"fixed", "auto"}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["protocol"] == "alignment"
    assert [c["method"] for c in summary["cells"]] == ["w/o align", "w align"]
    assert sum(c["n"] for c in summary["cells"]) == sum(not r["harness_error"] for r in rows)
    tables = (tmp_path / "tables.md").read_text()
    assert "paper, real robot" in tables and "geometry=emulated" in tables
    # a second run resumes: nothing runs again
    assert bench_command("alignment", trials=2, workers=1, out=tmp_path, progress=False) == 0
    assert len((tmp_path / EPISODES_FILE).read_text().splitlines()) == 4
