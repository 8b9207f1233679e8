"""graspview clear: queries, the round logic (stop rules, knocked-off objects, crashes, resume)
with a fake table and fake episodes, the simulated table with fake episodes, bad input."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest

from graspview import clear as CL
from graspview.demo import demo_config
from graspview.errors import GraspViewError, UsageError

# ---------------------------------------------------------------------------------- queries


def test_queries() -> None:
    anything = CL.parse_clear_query("everything")
    assert anything.any and anything.matches("book")
    assert CL.parse_clear_query("Whatever is most graspable now").any
    fruit = CL.parse_clear_query("every fruit")
    assert fruit.kinds == frozenset({"carambola", "banana", "mango", "apple"})
    assert fruit.matches("mango") and not fruit.matches("mug")
    cans = CL.parse_clear_query("all cans")
    assert cans.kinds == frozenset({"soda_can", "chips_can"})
    red = CL.parse_clear_query("every red can")
    assert red.matches("soda_can", "red") and not red.matches("soda_can", "blue")
    assert CL.parse_clear_query("the mango").kinds == frozenset({"mango"})
    assert CL.parse_clear_query("all the boxes").matches("cereal_box")
    assert CL.parse_clear_query("every target").matches("ruler")
    assert CL.object_query("soda_can", "red") == "the red soda can"


@pytest.mark.parametrize(
    "text", ["the spaceship", "every unicorn", "colourful things", "", "  ?! "]
)
def test_unknown_query_is_a_typed_error(text) -> None:
    with pytest.raises(CL.UnknownQueryError, match="names no object") as info:
        CL.parse_clear_query(text)
    assert isinstance(info.value, GraspViewError) and isinstance(info.value, ValueError)


# ------------------------------------------------------------------------ a fake table


class FakeTable:
    """Objects on a table; each attempt's outcome comes from ``script(name, index, k)``:
    ``(status, executed, knocked)``. The state is the set of objects present (as floats)."""

    def __init__(self, objects: dict[str, tuple[str, str]], script, visible=None) -> None:
        self.objects = objects
        self.names = list(objects)
        self.on = set(objects)
        self.script = script
        self.visible = visible or (lambda names: names)
        self.calls: list[tuple[str, int, int]] = []

    def present(self) -> tuple[str, ...]:
        return tuple(n for n in self.names if n in self.on)

    def describe(self, name: str) -> tuple[str, str]:
        return self.objects[name]

    def candidates(self, names: Sequence[str]) -> list[CL.Candidate]:
        # "Size" order: the order of the names.
        seen = self.visible([n for n in self.names if n in names])
        return [CL.Candidate(n, *self.objects[n], pixels=1000 - i) for i, n in enumerate(seen)]

    def attempt(self, target: CL.Candidate, index: int, k: int = 0) -> CL.Attempt:
        self.calls.append((target.name, index, k))
        status, executed, knocked = self.script(target.name, index, k)
        removed = (target.name,) if status == CL.SUCCESS else ()
        for n in (*removed, *knocked):
            self.on.discard(n)
        return CL.Attempt(status, "fake", removed, tuple(knocked), executed=executed)

    def state(self) -> list[float]:
        return [float(n in self.on) for n in self.names]

    def restore(self, state: Sequence[float]) -> None:
        self.on = {n for n, v in zip(self.names, state, strict=True) if v}


OBJECTS = {
    "mango": ("mango", "orange"),
    "mug": ("mug", "white"),
    "banana": ("banana", "yellow"),
    "jar": ("jar", "red"),
}
ANY = CL.parse_clear_query("everything")


def rules(budget: int = 9, **kw) -> CL.ClearRules:
    return CL.ClearRules(budget, **kw)


def always(status: str, executed: bool = True, knocked=()):
    return lambda name, index, k: (status, executed, knocked)


def test_stops_on_an_empty_table() -> None:
    table = FakeTable(OBJECTS, always(CL.SUCCESS))
    out = CL.clear_rounds(table, ANY, rules())
    assert out.stopped == CL.CLEARED and table.present() == ()
    assert [r.target.name for r in out.rounds] == list(OBJECTS)
    assert all(r.success and r.episodes == 1 for r in out.rounds)


def test_stops_after_two_consecutive_failures() -> None:
    table = FakeTable(OBJECTS, always("grasp_failed"))
    out = CL.clear_rounds(table, ANY, rules())
    assert out.stopped == CL.CONSECUTIVE and len(out.rounds) == 2
    # the second round does not try the object that just failed while another is visible
    assert [r.target.name for r in out.rounds] == ["mango", "mug"]
    assert len(table.present()) == 4


def test_a_success_resets_the_failure_count_and_the_budget_stops() -> None:
    outcomes = iter(["grasp_failed", CL.SUCCESS] * 5)
    table = FakeTable(OBJECTS, lambda n, i, k: (next(outcomes), True, ()))
    out = CL.clear_rounds(table, ANY, rules(budget=3))
    assert out.stopped == CL.BUDGET and len(out.rounds) == 3
    assert [r.status for r in out.rounds] == ["grasp_failed", CL.SUCCESS, "grasp_failed"]


def test_default_budget_never_binds_before_the_failure_rule() -> None:
    options = CL.ClearOptions(objects=4)
    assert options.budget == 9  # 2 n + 1: a success between every two failures, n successes
    outcomes = iter(["grasp_failed", CL.SUCCESS] * 10)
    table = FakeTable(OBJECTS, lambda n, i, k: (next(outcomes), True, ()))
    out = CL.clear_rounds(table, ANY, rules(budget=options.budget))
    assert out.stopped == CL.CLEARED and len(out.rounds) == 8


def test_knocked_off_objects_are_not_removed_and_count_against_dr() -> None:
    def script(name, index, k):
        return (CL.SUCCESS, True, ("banana",)) if name == "mango" else (CL.SUCCESS, True, ())

    table = FakeTable(OBJECTS, script)
    out = CL.clear_rounds(table, ANY, rules())
    result = _result(out, table, OBJECTS)
    assert out.stopped == CL.CLEARED
    assert result.knocked_off == ("banana",) and "banana" not in result.removed
    assert result.dr == pytest.approx(3 / 4) and result.gsr == 1.0


def test_a_query_that_matches_nothing_ends_the_run() -> None:
    table = FakeTable({"mug": ("mug", "white"), "jar": ("jar", "red")}, always(CL.SUCCESS))
    out = CL.clear_rounds(table, CL.parse_clear_query("every fruit"), rules())
    assert out.stopped == CL.NOTHING_MATCHES and out.rounds == ()
    # once every fruit is gone the run ends although other objects remain
    table = FakeTable(OBJECTS, always(CL.SUCCESS))
    out = CL.clear_rounds(table, CL.parse_clear_query("every fruit"), rules())
    assert out.stopped == CL.CLEARED
    assert {r.target.name for r in out.rounds} == {"mango", "banana"}
    assert set(table.present()) == {"mug", "jar"}


def test_nothing_visible_stops() -> None:
    table = FakeTable(OBJECTS, always(CL.SUCCESS), visible=lambda names: [])
    out = CL.clear_rounds(table, ANY, rules())
    assert out.stopped == CL.NOTHING_VISIBLE and out.rounds == ()


def test_graspable_policy_passes_to_the_next_object_within_a_round() -> None:
    def script(name, index, k):
        if name in ("mango", "mug"):
            return ("no_grasp", False, ())  # the planner found nothing: no motion
        return (CL.SUCCESS, True, ())

    table = FakeTable(OBJECTS, script)
    out = CL.clear_rounds(table, ANY, rules(targets_per_round=3))
    first = out.rounds[0]
    assert first.success and first.target.name == "banana" and first.episodes == 3
    assert [p["name"] for p in first.passed] == ["mango", "mug"]
    assert table.calls[:3] == [("mango", 0, 0), ("mug", 0, 1), ("banana", 0, 2)]
    # the next round tries the objects that just yielded nothing last
    assert out.rounds[1].target.name == "jar"
    # with the largest policy a round is one episode, and the same table fails twice
    table = FakeTable(OBJECTS, script)
    out = CL.clear_rounds(table, ANY, rules(policy=CL.LARGEST))
    assert out.stopped == CL.CONSECUTIVE and [r.episodes for r in out.rounds] == [1, 1]


def test_a_crashed_round_is_recorded_and_the_run_goes_on_from_the_last_state() -> None:
    def script(name, index, k):
        if index == 1:
            table.on.discard("banana")  # half a round's damage before the crash
            raise RuntimeError("renderer lost")
        return (CL.SUCCESS, True, ())

    table = FakeTable(OBJECTS, script)
    out = CL.clear_rounds(table, ANY, rules())
    crashed = out.rounds[1]
    assert crashed.status == CL.ERROR and "RuntimeError: renderer lost" in crashed.reason
    assert out.stopped == CL.CLEARED and len(out.rounds) == 5
    result = _result(out, table, OBJECTS)
    # the crash's damage was undone: the banana was removed later by a grasp, not lost
    assert "banana" in result.removed and result.knocked_off == ()
    assert result.crashed == 1 and result.to_dict()["status"] == CL.ERROR
    assert result.to_dict()["stopped"] == CL.CLEARED
    assert result.dr == 1.0 and result.gsr == pytest.approx(4 / 5)


def test_resume_from_a_finished_round_gives_the_uninterrupted_run() -> None:
    def script(name, index, k):
        return ("grasp_failed", True, ()) if (name, index) == ("mug", 1) else (CL.SUCCESS, True, ())

    saved: list[tuple[CL.RoundRecord, list[float]]] = []
    full = CL.clear_rounds(
        FakeTable(OBJECTS, script), ANY, rules(), on_round=lambda r, s: saved.append((r, list(s)))
    )
    for k in range(1, len(saved)):
        table = FakeTable(OBJECTS, script)
        table.restore(saved[k - 1][1])
        done = [CL.RoundRecord.from_dict(r.to_dict()) for r, _ in saved[:k]]
        resumed = CL.clear_rounds(table, ANY, rules(), done=done)
        assert [_strip(r.to_dict()) for r in resumed.rounds] == [
            _strip(r.to_dict()) for r in full.rounds
        ]
        assert resumed.stopped == full.stopped


def _strip(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "round_s"}


def _result(outcome: CL.ClearOutcome, table: FakeTable, objects: dict) -> CL.ClearResult:
    return CL.ClearResult(
        options=CL.ClearOptions(objects=len(objects)),
        stopped=outcome.stopped,
        reason=outcome.reason,
        rounds=outcome.rounds,
        present=tuple(objects),
        matching=tuple(objects),
        left=table.present(),
    )


def test_round_records_round_trip() -> None:
    record = CL.RoundRecord(
        index=2,
        target=CL.Candidate("mug", "mug", "white", 321),
        status="grasp_failed",
        reason="slipped",
        moved=("jar",),
        round_s=4.25,
        episode={"status": "grasp_failed", "views": [{"index": 0}], "chosen_grasp": None},
        executed=True,
        passed=({"name": "mango", "status": "no_grasp", "reason": "r"},),
    )
    d = record.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert CL.RoundRecord.from_dict(d).to_dict() == d
    assert d["target"]["query"] == "the white mug" and d["episodes"] == 2


# ------------------------------------------------------------------------------- options


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"layout": "heap"}, "unknown clutter layout"),
        ({"objects": 0}, "at least 1 object"),
        ({"max_rounds": 0}, "max_rounds"),
        ({"policy": "closest"}, "policy"),
        ({"episode": demo_config(planner="magic")}, "unknown planner backend"),
    ],
)
def test_bad_options_are_typed_errors(kwargs, match) -> None:
    with pytest.raises(CL.ClearInputError, match=match):
        CL.ClearOptions(**kwargs)


@pytest.mark.parametrize(
    ("flags", "match"),
    [({"geometry_noise": "loud"}, "geometry_noise"), ({"mode": "mv", "nbv": 0}, "--nbv")],
)
def test_bad_episode_settings_are_refused_when_the_configuration_is_built(flags, match) -> None:
    with pytest.raises(UsageError, match=match):
        demo_config(**flags)


def test_run_refuses_before_generating_anything(monkeypatch) -> None:
    import graspview.sim.clutter as C

    def never(*a, **k):
        raise AssertionError("the scene was generated")

    monkeypatch.setattr(C, "make_clutter_scene", never)
    with pytest.raises(CL.UnknownQueryError):
        CL.run_clear(CL.ClearOptions(query="the spaceship"))
    with pytest.raises(CL.ClearInputError, match="grabcut"):
        CL.run_clear(CL.ClearOptions(episode=demo_config(segmentation="grabcut")))


# -------------------------------------------------------------------- the simulated table


def _knock_off(system, robot, query, scene):
    """A fake episode that pushes the target off the table and reports a failed grasp."""
    from graspview.episode import EpisodeResult, EpisodeStatus
    from graspview.sim.clutter import set_object_pose

    world = robot.world
    T = world.object_pose(scene["target"])
    T[:3, 3] = (T[0, 3], 0.95, 0.3)  # beyond the table's edge (0.70 m): it falls to the floor
    set_object_pose(world, scene["target"], T)
    return EpisodeResult(EpisodeStatus.GRASP_FAILED, "fake: pushed it", query, "mv", {})


def _claims_success(system, robot, query, scene):
    """A fake episode that says it lifted the target without touching anything."""
    from graspview.episode import EpisodeResult, EpisodeStatus

    return EpisodeResult(EpisodeStatus.SUCCESS, "fake: lifted", query, "mv", {})


def _push(system, robot, query, scene):
    """A fake episode that shoves the target sideways (physics decides where it ends)."""
    from graspview.episode import EpisodeResult, EpisodeStatus

    world = robot.world
    body = world.object_body_ids[world.object_index[scene["target"]]]
    dof = int(world.model.jnt_dofadr[world.model.body_jntadr[body]])
    world.data.qvel[dof : dof + 2] = (0.0, 0.4 if scene["round"] % 2 else -0.4)
    world.step(100)
    return EpisodeResult(EpisodeStatus.GRASP_FAILED, "fake: pushed it", query, "mv", {})


FAST = demo_config(mode="sv", nbv=0, candidate_truth=False)
# The fakes move no gripper: with the graspable policy each round would pass to the next object.
ONE = {"policy": CL.LARGEST, "episode": FAST}


def test_sim_table_judges_by_the_truth() -> None:
    options = CL.ClearOptions(objects=3, seed=4, max_consecutive_failures=9, **ONE)
    result = CL.run_clear(options, episode_fn=_knock_off)
    assert result.stopped == CL.CLEARED and result.attempts == 3
    assert all(r.status == CL.KNOCKED_OFF for r in result.rounds)
    assert sorted(result.knocked_off) == sorted(result.present)
    assert result.removed == () and result.dr == 0.0 and result.gsr == 0.0
    record = result.to_dict()
    assert record["left_on_table"] == [] and record["success"] is True  # the table is clear
    # an episode that claims success but holds nothing is no success
    result = CL.run_clear(replace(options, max_rounds=1), episode_fn=_claims_success)
    assert result.rounds[0].status == CL.NOT_LIFTED and result.removed == ()
    assert "nothing is held" in result.rounds[0].reason


def test_sim_run_resumes_from_its_checkpoint_after_being_killed(tmp_path) -> None:
    options = CL.ClearOptions(objects=3, seed=5, max_consecutive_failures=9, max_rounds=4, **ONE)
    full = CL.run_clear(options, episode_fn=_push, checkpoint=tmp_path / "full.jsonl")
    assert full.attempts == 4 and all(r.status == "grasp_failed" for r in full.rounds)
    moved = {n for r in full.rounds for n in r.moved}
    assert moved  # the pushes moved objects: the rounds depend on the restored physics

    calls = {"n": 0}

    def killed(system, robot, query, scene):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # not an Exception: the process dies mid-round
        return _push(system, robot, query, scene)

    path = tmp_path / "run.jsonl"
    with pytest.raises(KeyboardInterrupt):
        CL.run_clear(options, episode_fn=killed, checkpoint=path)
    with path.open("a") as f:
        f.write('{"kind": "round", "rec')  # and its last write was torn
    resumed = CL.run_clear(options, episode_fn=_push, checkpoint=path)
    assert resumed.resumed_rounds == 2
    strip = [_strip(r.to_dict()) for r in resumed.rounds]
    assert strip == [_strip(r.to_dict()) for r in full.rounds]
    assert resumed.left == full.left
    # a checkpoint of other options is refused, not mixed in
    with pytest.raises(CL.CheckpointMismatchError):
        CL.run_clear(replace(options, seed=6), episode_fn=_push, checkpoint=path)


@pytest.mark.slow
def test_clear_end_to_end_with_the_pipeline(tmp_path) -> None:
    """graspview clear on a 2-object packed table, GraspView MV, the real pipeline."""
    from typer.testing import CliRunner

    from graspview.cli import app

    out = tmp_path / "clear"
    res = CliRunner().invoke(
        app, ["clear", "--objects", "2", "--seed", "1", "--out", str(out), "--quiet"]
    )
    assert res.exit_code == 0, res.output
    record = json.loads((out / "result.json").read_text())
    assert record["stopped"] in CL.STOPS and record["attempts"] >= 1
    assert record["successes"] == sum(r["success"] for r in record["rounds"])
    assert record["dr"] == len(record["removed"]) / 2
    assert record["backends"]["geometry"].startswith("emulated")
    first = record["rounds"][0]
    assert first["target"]["name"] in record["objects_present"] and first["views"]
    assert first["episode_status"] is not None and first["round_s"] > 0
    page = (out / "report.html").read_text()
    assert 'id="round-1"' in page and "data:image/png;base64" in page
    assert (out / "rounds" / "01" / "report.html").is_file()
    # a second run resumes: every round comes from the checkpoint
    res = CliRunner().invoke(app, ["clear", "--objects", "2", "--seed", "1", "--out", str(out)])
    again = json.loads((out / "result.json").read_text())
    assert again["resumed_rounds"] == record["attempts"]
    assert [r["status"] for r in again["rounds"]] == [r["status"] for r in record["rounds"]]
    assert math.isfinite(again["gsr"])


def test_clear_cli_bad_input(tmp_path) -> None:
    from typer.testing import CliRunner

    from graspview.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["clear", "--query", "the spaceship", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "names no object" in res.output
    res = runner.invoke(app, ["clear", "--objects", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "at least 1 object" in res.output
    res = runner.invoke(app, ["clear", "--layout", "heap", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert not (tmp_path / "result.json").exists()
    # Nothing is created before the inputs are checked: no output folder is left behind.
    fresh = tmp_path / "new" / "out"
    res = runner.invoke(app, ["clear", "--query", "the spaceship", "--out", str(fresh)])
    assert res.exit_code == 2 and not (tmp_path / "new").exists()
    res = runner.invoke(app, ["clear", "--segmentation", "grabcut", "--out", str(fresh)])
    assert res.exit_code == 2 and "oracle" in res.output and not (tmp_path / "new").exists()
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me")
    res = runner.invoke(app, ["clear", "--out", str(a_file)])
    assert res.exit_code == 2 and "is a file" in res.output and a_file.read_text() == "keep me"


# ----------------------------------------------------------------------------- the page


def _page_fixture(tmp_path):
    """A run record with two rounds, and the images the first round left."""
    from PIL import Image

    long = "gen3/spherical_wrist_2_link/collision_mesh_" + "x" * 40
    rounds = [
        CL.RoundRecord(
            index=0,
            target=CL.Candidate("mug", "mug", "white", 4321),
            status=CL.SUCCESS,
            reason="lifted the mug",
            removed=("mug",),
            round_s=6.5,
            episode={
                "status": "success",
                "nbv_count": 1,
                "views": [{"index": 0, "role": "initial"}, {"index": 1, "role": "nbv"}],
                "grasp_view": 1,
                "chosen_grasp": {"rank": 0, "width_m": 0.05, "score": 0.8, "status": "success"},
                "attempts": [{"status": "success"}],
            },
            executed=True,
        ),
        CL.RoundRecord(
            index=1,
            target=CL.Candidate("jar", "jar", "red", 999),
            status="grasp_failed",
            reason=f"no grasp succeeded ({long})",
            knocked_off=("banana",),
            round_s=9.0,
            passed=({"name": "kettle", "status": "no_grasp", "reason": long},),
        ),
    ]
    result = CL.ClearResult(
        options=CL.ClearOptions(objects=3),
        stopped=CL.CONSECUTIVE,
        reason="2 consecutive failed rounds; 1 object(s) left",
        rounds=tuple(rounds),
        present=("mug", "jar", "banana"),
        matching=("mug", "jar", "banana"),
        left=("jar",),
        backends={"geometry": "emulated (sim)", "planner": "antipodal"},
        chooser="largest visible object",
    )
    d = tmp_path / "rounds" / "01"
    d.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for name, w in (("overview.png", 480), ("view_0.png", 240), ("view_1.png", 240)):
        Image.fromarray(rng.integers(0, 255, (w * 3 // 4, w, 3), dtype=np.uint8)).save(d / name)
    (d / "report.html").write_text("<html></html>")
    return result.to_dict()


def test_clear_page_shows_every_round(tmp_path) -> None:
    from graspview.report.clear import write_clear_report

    record = _page_fixture(tmp_path)
    assert record["gsr"] == 0.5 and record["dr"] == pytest.approx(1 / 3)
    page = write_clear_report(record, tmp_path).read_text()
    for section in ('id="summary"', 'id="rounds"', 'id="round-1"', 'id="round-2"'):
        assert section in page
    assert page.count("data:image/png;base64") == 3  # overview and both views of round 1
    assert 'href="rounds/01/report.html"' in page and "rounds/02/report.html" not in page
    assert "No images for this round" in page  # round 2 left none, and the page says so
    assert "50 %" in page and "33 %" in page and "banana" in page
    assert "stopped after consecutive failed rounds" in page


def test_clear_page_fits_800_to_1600_px(chromium: str, tmp_path) -> None:
    from graspview.report.browser import check_layout
    from graspview.report.clear import write_clear_report

    page = write_clear_report(_page_fixture(tmp_path), tmp_path)
    for width in (800, 1600):
        report = check_layout(page, width)
        assert report.images > 0
        assert report.ok, f"clear page at {width} px:\n" + "\n".join(report.problems())
