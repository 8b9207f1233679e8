"""Episode recording and replay (issue 8): format, errors, record -> replay round trips."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from graspview.commands.replay import replay_command
from graspview.recording import (
    SCHEMA_VERSION,
    Recording,
    RecordingError,
    RecordingSchemaError,
    ReplayRobot,
    record_episode,
    replay_episode,
    summary_text,
)
from graspview.recording.format import from_json_value, to_json_value
from graspview.recording.replay_robot import KINEMATICS_LABEL
from graspview.robots.base import MotionStatus

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):
    """The demo's sim episode (2 NBVs, ~5 s), recorded; returns (root, result, system, summary).

    With one NBV the seeded scenes tried end before any grasp is executed (every grasp collides),
    which would leave the gripper replay untested.
    """
    from graspview.pipeline import BackendsConfig, GraspView, NBVConfig, PipelineConfig
    from graspview.sim.scene import make_scene, visible_fraction

    scene = make_scene("mango", "hard", 0.5, 0)
    objects = scene.world.objects
    config = PipelineConfig(
        mode="mv",
        nbv=NBVConfig(budget=2),
        seed=0,
        backends=BackendsConfig(
            options={
                "geometry": {"seed": 0, "objects": objects},
                "grounding": {"objects": objects},
            }
        ),
    )
    system = GraspView(
        config, truth_visible_fraction=lambda T: visible_fraction(scene.world, T, scene.target)
    )
    root = tmp_path_factory.mktemp("recording") / "episode"
    result, summary = record_episode(system, scene.robot, "the mango", root, scene=scene.to_dict())
    return root, result, system, summary


def _copy(recorded, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(recorded[0], dst)
    return dst


# --- the format ---------------------------------------------------------------------------------
def test_recording_reads_back_what_the_episode_saw(recorded) -> None:
    root, result, system, summary = recorded
    rec = Recording.open(root)
    assert rec.complete
    assert rec.manifest["schema_version"] == SCHEMA_VERSION
    assert rec.manifest["backend_labels"] == result.backends
    assert rec.result == json.loads(json.dumps(result.to_dict()))
    assert len(rec) == len(result.views) == summary.views
    artifacts = system.last_artifacts
    for i in range(len(rec)):
        view = rec.view(i)
        np.testing.assert_array_equal(view.observation.rgb, artifacts.captured_rgb[i])
        np.testing.assert_array_equal(view.observation.T_base_cam, artifacts.T_base_cam[i])
        assert view.observation.truth is not None
        assert view.observation.truth.segmentation.dtype == np.int32
        assert view.T_base_tcp is not None and view.joint_positions is not None
    masks = rec.final_arrays()["captured_masks"]
    np.testing.assert_array_equal(masks, np.stack(artifacts.captured_masks))
    # The configuration (with the scene's ObjectInfo records) round-trips exactly.
    assert rec.config() == system.config
    methods = {c["method"] for c in rec.robot_calls()}
    assert {"capture", "check_camera_pose", "move_camera_to"} <= methods
    stages = {c["stage"] for c in rec.calls if c["kind"] == "model"}
    assert {"grounding", "segmentation", "geometry", "scorer", "planner"} <= stages
    assert summary.size_bytes > 0 and summary.overhead_s >= 0


def test_json_values_round_trip_dataclasses_and_tuples() -> None:
    from graspview.perception.base import ScoreWeights
    from graspview.sim.types import ObjectInfo

    value = {
        "w": ScoreWeights(1.0, 0.25, 1.0),
        "objects": (ObjectInfo("mango", "mango_0", 0.2, (0.1, 0.07, 0.07), True),),
        "nan": math.nan,
        "array": np.eye(2),
    }
    back = from_json_value(json.loads(json.dumps(to_json_value(value))))
    assert back["w"] == value["w"]
    assert back["objects"] == value["objects"]
    assert back["nan"] is None
    assert back["array"] == [[1.0, 0.0], [0.0, 1.0]]
    # Only graspview's own dataclasses are rebuilt: nothing else is ever imported.
    foreign = {"__dataclass__": "os:PathLike", "fields": {}}
    assert from_json_value(foreign) == foreign


def test_secrets_in_backend_options_are_not_recorded() -> None:
    from graspview.pipeline import shareable

    options = {"scorer": {"api_key": "sk-123", "max_tokens": 64, "access_token": "t"}}
    # as the recorder writes a manifest's configuration
    redacted = shareable(to_json_value(options), {"__unserialisable__": "<redacted>"})
    assert redacted["scorer"]["api_key"] == {"__unserialisable__": "<redacted>"}
    assert "sk-123" not in json.dumps(redacted) and '"t"' not in json.dumps(redacted)
    assert redacted["scorer"]["max_tokens"] == 64


def test_schema_version_mismatch_is_a_clear_error(recorded, tmp_path: Path) -> None:
    root = _copy(recorded, tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["schema_version"] = SCHEMA_VERSION + 98
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RecordingSchemaError, match=f"version {SCHEMA_VERSION + 98}"):
        Recording.open(root)
    manifest["schema"] = "something.else"
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RecordingSchemaError, match="not a graspview recording"):
        Recording.open(root)


def test_missing_and_corrupted_files_name_the_file(recorded, tmp_path: Path) -> None:
    root = _copy(recorded, tmp_path)
    with pytest.raises(RecordingError, match="no recording folder"):
        Recording.open(tmp_path / "nowhere")

    # A pixel changed in a PNG: the checksum recorded with the view catches it.
    from PIL import Image

    png = root / "views" / "001.png"
    rgb = np.asarray(Image.open(png)).copy()
    rgb[0, 0] ^= 1
    Image.fromarray(rgb).save(png)
    with pytest.raises(RecordingError, match=r"001\.png does not match the checksum"):
        Recording.open(root).view(1)

    # A truncated array file.
    npz = root / "arrays" / "view_000.npz"
    npz.write_bytes(npz.read_bytes()[:100])
    with pytest.raises(RecordingError, match=r"view_000\.npz is not a readable NPZ"):
        Recording.open(root).view(0)

    # A damaged call log, then a missing view record, then a missing result.
    calls = root / "calls.jsonl"
    good = calls.read_text()
    calls.write_text(good + '{"kind": "robot", "meth\n')
    with pytest.raises(RecordingError, match=r"calls\.jsonl line \d+ is not valid JSON"):
        Recording.open(root)
    calls.write_text(good)
    (root / "views" / "000.json").unlink()
    with pytest.raises(RecordingError, match=r"missing .*000\.json"):
        Recording.open(root)
    shutil.rmtree(root)
    root = _copy(recorded, tmp_path)
    (root / "result.json").unlink()
    with pytest.raises(RecordingError, match=r"result\.json is missing"):
        Recording.open(root)
    (root / "manifest.json").unlink()
    with pytest.raises(RecordingError, match=r"missing .*manifest\.json"):
        Recording.open(root)


def test_recording_never_clears_a_folder_that_is_not_a_recording(tmp_path: Path) -> None:
    from graspview.recording.format import RecordingWriter

    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(RecordingError, match="not empty and holds no recording"):
        RecordingWriter(tmp_path)
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_a_cut_short_recording_still_opens(recorded, tmp_path: Path) -> None:
    from graspview.recording.recorded_backends import recorded_backend

    root = _copy(recorded, tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["complete"] = False
    manifest["model_outputs"] = False
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / "result.json").unlink()
    n = len(Recording.open(recorded[0]))
    (root / "views" / f"{n - 1:03d}.json").unlink()  # the crash hit while writing the last view
    rec = Recording.open(root)
    assert not rec.complete and rec.result is None
    assert len(rec) == n - 1
    assert rec.view(0).observation.rgb.shape == (*rec.manifest["robot"]["image_hw"], 3)
    with pytest.raises(RecordingError, match="without model outputs"):
        recorded_backend("geometry", rec)


# --- the replay robot ---------------------------------------------------------------------------
def test_replay_robot_answers_from_the_recording_and_never_moves(recorded) -> None:
    from graspview.robots.base import Robot

    rec = Recording.open(recorded[0])
    robot = ReplayRobot(rec)
    assert isinstance(robot, Robot)
    first = rec.view(0).observation
    np.testing.assert_array_equal(robot.T_base_cam(), first.T_base_cam)
    np.testing.assert_array_equal(robot.capture().rgb, first.rgb)
    checked = rec.robot_calls("check_camera_pose")[0]
    answer = robot.check_camera_pose(np.asarray(checked["T"]))
    assert answer.status.value == checked["status"] and answer.reason == checked["reason"]
    assert robot.divergences == []

    # A grasp motion the recording never made is refused: its physical outcome is unknown.
    far = np.eye(4)
    far[:3, 3] = [0.5, 0.0, 0.3]
    moved = robot.move_tcp_to(far)
    assert moved.status is MotionStatus.FAULT
    assert robot.divergences[-1].kind == "execution_unrecorded"
    np.testing.assert_array_equal(robot.T_base_cam(), first.T_base_cam)  # nothing moved

    # An unrecorded check is answered by the Gen3 kinematics and labelled.
    probe = first.T_base_cam.copy()
    probe[2, 3] += 0.013
    res = robot.check_camera_pose(probe)
    assert res.reason.startswith(KINEMATICS_LABEL)
    assert robot.divergences[-1].kind == "check_unrecorded"


# --- record -> replay round trips ---------------------------------------------------------------
def _assert_identical(recorded_result: dict, replay: dict, report: dict) -> None:
    assert report["identical_decisions"], summary_text(report)
    assert report["divergences"] == []
    a, b = recorded_result, replay
    assert [s["chosen"] for s in a["nbv_steps"]] == [s["chosen"] for s in b["nbv_steps"]]
    for sa, sb in zip(a["nbv_steps"], b["nbv_steps"]):
        for ca, cb in zip(sa["candidates"], sb["candidates"]):
            assert ca["T_base_cam"] == cb["T_base_cam"]
            assert ca["feasible"] == cb["feasible"]
            if ca["score"] is not None:
                assert math.isclose(ca["score"], cb["score"], rel_tol=1e-12)
    assert math.isclose(a["lambda"], b["lambda"], rel_tol=1e-12)
    assert a["grasp_view"] == b["grasp_view"]
    assert a["chosen_grasp"]["T_base_tcp"] == b["chosen_grasp"]["T_base_tcp"]
    assert a["chosen_grasp"]["width_m"] == b["chosen_grasp"]["width_m"]
    assert [x["status"] for x in a["attempts"]] == [x["status"] for x in b["attempts"]]
    assert a["status"] == b["status"]
    assert all(v["mask_iou"] == 1.0 for v in report["views"])


def test_replay_with_the_same_backends_gives_identical_decisions(recorded, tmp_path: Path) -> None:
    root, result, _, _ = recorded
    assert result.nbv_count >= 1 and result.chosen_grasp is not None  # something to compare
    assert Recording.open(root).robot_calls("close_gripper"), "no grasp was executed"

    out = tmp_path / "replay"
    assert replay_command(root, out, quiet=True) == 0
    report = json.loads((out / "replay_report.json").read_text())
    replayed = json.loads((out / "result.json").read_text())
    _assert_identical(result.to_dict(), replayed, report)
    assert "verdict: IDENTICAL decisions" in (out / "summary.txt").read_text()


def test_replay_with_recorded_model_outputs_gives_identical_decisions(recorded) -> None:
    root, result, _, _ = recorded
    outcome = replay_episode(
        root,
        geometry="recorded",
        grounding="recorded",
        segmentation="recorded",
        scorer="recorded",
        planner="recorded",
    )
    assert outcome.result.backends["geometry"] == "recorded (emulated (sim))"
    assert outcome.result.backends["scorer"] == "recorded (heuristic)"
    assert outcome.result.scale_true == result.scale_true
    _assert_identical(
        json.loads(json.dumps(result.to_dict())), outcome.result.to_dict(), outcome.report
    )


def test_replay_with_another_scorer_reports_the_divergence(recorded, tmp_path: Path) -> None:
    root = _copy(recorded, tmp_path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["code_fingerprint"] = "0" * 16  # as if recorded by other sources
    (root / "manifest.json").write_text(json.dumps(manifest))
    outcome = replay_episode(root, scorer="random")
    report = outcome.report
    assert outcome.result.status.value != "error", outcome.result.reason
    assert report["changed_backends"]["scorer"]["replay"] == "random (lower bound)"
    assert not report["identical_decisions"]
    step = report["nbv_steps"][0]
    # The candidates and their feasibility come from the same recorded views and answers...
    assert step["same_candidates"] and step["same_feasibility"]
    # ... the random scorer chose another one, so the next capture was not recorded there.
    assert not step["same_choice"]
    assert report["divergence_counts"]["capture_pose_mismatch"] >= 1
    text = summary_text(report)
    assert "CHANGED" in text and "random" in text
    assert any("sources differ" in note for note in report["notes"])


def test_unknown_recording_is_refused_by_the_command(tmp_path: Path) -> None:
    assert replay_command(tmp_path / "absent", tmp_path / "out", quiet=True) == 2


def test_demo_records_when_asked(tmp_path: Path) -> None:
    from graspview.demo import demo_config, run_episode

    result, _ = run_episode(demo_config(mode="sv"), record_dir=tmp_path / "rec")
    rec = Recording.open(tmp_path / "rec")
    assert rec.complete and rec.result is not None
    assert rec.result["status"] == result.status.value
    assert rec.manifest["backends"]["geometry"] == "emulated"
    assert len(rec) == len(result.views) == 1


def test_a_recording_with_a_configuration_this_version_does_not_know_is_refused(
    small_recording: Path, tmp_path: Path
) -> None:
    # A flat configuration of an older GraspView: replaying it with defaults in place of the
    # settings it would drop would not be the recorded episode.
    from graspview.recording.format import Recording, RecordingError

    root = tmp_path / "old"
    shutil.copytree(small_recording, root)
    manifest = json.loads((root / "manifest.json").read_text())
    flat = {"mode": "sv", "nbv_budget": 0, "geometry": "vggt"}
    manifest["config"] = {"__dataclass__": "graspview.pipeline:PipelineConfig", "fields": flat}
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RecordingError, match=r"does not know \(geometry, nbv_budget\)"):
        Recording.open(root).config()
    assert Recording.open(small_recording).config().mode == "sv"
