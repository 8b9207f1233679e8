"""The episode record: ``EpisodeResult.from_dict`` inverts ``to_dict`` (``result.json``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from graspview.episode import (
    AttemptRecord,
    CandidateRecord,
    EpisodeResult,
    EpisodeStatus,
    NBVStep,
    ViewRecord,
)

POSE = np.eye(4).tolist()


def _full_record() -> EpisodeResult:
    """A record with every field set, NaN scores (an infeasible candidate) included."""
    grasp = AttemptRecord(0, 0.8, 0.04, POSE, "ok", "held")
    return EpisodeResult(
        status=EpisodeStatus.SUCCESS,
        reason="lifted",
        query="the mango",
        mode="mv",
        backends={"geometry": "emulated (sim)", "planner": "antipodal"},
        nbv_count=1,
        views=(
            ViewRecord(0, "initial", POSE, true_visible_fraction=0.25, mask_area_px=900),
            ViewRecord(1, "nbv", POSE, true_visible_fraction=0.7, regrasp_score=0.4),
        ),
        nbv_steps=(
            NBVStep(
                0,
                (
                    CandidateRecord(POSE, True, "ok", 0.5, 0.2, 0.1, 0.6, 0.7),
                    CandidateRecord(POSE, False, "ik_failed"),  # scores NaN
                ),
                chosen=0,
            ),
        ),
        grasp_view=1,
        scale=0.83,
        scale_source="motion",
        scale_true=0.8,
        pose_errors={"rot_deg_median": 1.25, "trans_m_median": 0.004},
        fusion={"mode": "kinematic", "views": [{"flagged": False}]},
        chosen_grasp=grasp,
        attempts=(AttemptRecord(1, 0.9, 0.05, POSE, "collision", "hits the bowl"), grasp),
        object_points=1234,
        timings_ms={"capture": 12.5, "plan": 40.0, "other": 1.5, "total": 54.0},
        scene={"target": "mango", "occlusion": "medium", "generation_s": 0.9},
        seed=42,
        score_weights={"S": {"w_vis": 1.0, "w_grasp": 0.5, "w_occl": 0.5}},
    )


def test_from_dict_inverts_to_dict() -> None:
    record = _full_record()
    d = record.to_dict()
    back = EpisodeResult.from_dict(d)
    assert back == record  # NaN defaults come back as the same NaN
    assert back.to_dict() == d
    # through JSON text, as result.json and episodes.jsonl hold it
    again = EpisodeResult.from_dict(json.loads(json.dumps(d)))
    assert again.to_dict() == d
    assert math.isnan(again.nbv_steps[0].candidates[1].score)
    assert again.scale_error == pytest.approx(abs(0.83 - 0.8) / 0.8)
    assert again.success and again.chosen_grasp == record.chosen_grasp


def test_from_dict_of_a_failed_episode_and_an_older_record() -> None:
    failed = EpisodeResult(EpisodeStatus.NO_GRASP, "no grasp", "the tape", "sv", {})
    assert EpisodeResult.from_dict(failed.to_dict()) == failed
    # keys written by later versions (fusion, scene, score_weights, ...) take their defaults
    older = {"status": "grasp_failed", "reason": "slipped", "query": "the kettle", "mode": "mv",
             "backends": {"geometry": "fake"}, "lambda": 1.0}  # fmt: skip
    record = EpisodeResult.from_dict(older)
    assert record.status is EpisodeStatus.GRASP_FAILED and not record.success
    assert record.scale == 1.0 and record.scale_error is None and record.views == ()
    with pytest.raises(ValueError):
        EpisodeResult.from_dict({**older, "status": "scene_failed"})  # the harness's, not a status
