"""What changed between a recorded episode and its replay: the ``replay_report.json`` and its
short human summary.

A room of its own because it only reads two finished episodes (the recorded result and the
replayed one, with the replay robot's divergences) and runs nothing: per NBV step the chosen
candidate and scores, lambda, the target mask IoU per view, the planned grasp and the final status.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import rotation_angle
from graspview.recording.format import Recording
from graspview.recording.replay_robot import Divergence, as_pose, same_pose

SAME_TOL = 1e-9  # "identical" in the report: relative float tolerance for scores and lambda


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=SAME_TOL, abs_tol=1e-12)


def _chosen_summary(step: dict[str, Any] | None) -> dict[str, Any] | None:
    if step is None:
        return None
    candidates = step["candidates"]
    chosen = step["chosen"]
    scored = [c for c in candidates if c["feasible"]]
    best = candidates[chosen] if chosen is not None else None
    return {
        "chosen": chosen,
        "chosen_score": None if best is None else best["score"],
        "chosen_T_base_cam": None if best is None else best["T_base_cam"],
        "candidates": len(candidates),
        "feasible": len(scored),
    }


def _compare_steps(recorded: list[dict[str, Any]], replayed: list[dict[str, Any]]) -> list[Any]:
    rows = []
    for k in range(max(len(recorded), len(replayed))):
        a = recorded[k] if k < len(recorded) else None
        b = replayed[k] if k < len(replayed) else None
        row: dict[str, Any] = {
            "step": k,
            "recorded": _chosen_summary(a),
            "replay": _chosen_summary(b),
        }
        same_candidates = (
            a is not None
            and b is not None
            and len(a["candidates"]) == len(b["candidates"])
            and all(
                same_pose(as_pose(x["T_base_cam"]), y["T_base_cam"], 1e-9)
                for x, y in zip(a["candidates"], b["candidates"])
            )
        )
        row["same_candidates"] = bool(same_candidates)
        if same_candidates and a is not None and b is not None:
            diffs = [
                abs(x["score"] - y["score"])
                for x, y in zip(a["candidates"], b["candidates"])
                if x["score"] is not None and y["score"] is not None
            ]
            row["max_score_diff"] = max(diffs, default=0.0)
            row["same_feasibility"] = all(
                x["feasible"] == y["feasible"] for x, y in zip(a["candidates"], b["candidates"])
            )
        ra, rb = row["recorded"], row["replay"]
        row["same_choice"] = bool(
            ra is not None
            and rb is not None
            and (
                (ra["chosen"] is None and rb["chosen"] is None)
                or (
                    ra["chosen_T_base_cam"] is not None
                    and rb["chosen_T_base_cam"] is not None
                    and same_pose(as_pose(ra["chosen_T_base_cam"]), rb["chosen_T_base_cam"], 1e-9)
                )
            )
        )
        if (
            ra is not None
            and rb is not None
            and ra["chosen_T_base_cam"] is not None
            and rb["chosen_T_base_cam"] is not None
        ):
            Ta, Tb = as_pose(ra["chosen_T_base_cam"]), as_pose(rb["chosen_T_base_cam"])
            row["chosen_view_diff"] = {
                "translation_m": float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])),
                "rotation_deg": math.degrees(float(rotation_angle(Ta[:3, :3], Tb[:3, :3]))),
            }
        # Same candidates, feasibility and every score to float tolerance.
        row["same_scores"] = bool(
            same_candidates
            and row.get("same_feasibility", False)
            and a is not None
            and b is not None
            and all(
                _close(x["score"], y["score"]) for x, y in zip(a["candidates"], b["candidates"])
            )
        )
        rows.append(row)
    return rows


def _mask_iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float | None:
    if a.shape != b.shape:
        return None
    union = int(np.logical_or(a, b).sum())
    if union == 0:
        return 1.0  # both empty: the same (absent) target
    return int(np.logical_and(a, b).sum()) / union


def _grasp_summary(grasp: dict[str, Any] | None) -> dict[str, Any] | None:
    if grasp is None:
        return None
    return {k: grasp.get(k) for k in ("rank", "score", "width_m", "status", "T_base_tcp")}


def _compare_grasps(a: dict[str, Any] | None, b: dict[str, Any] | None) -> dict[str, Any]:
    out: dict[str, Any] = {"recorded": _grasp_summary(a), "replay": _grasp_summary(b)}
    if a is None or b is None:
        out["same"] = a is None and b is None
        return out
    Ta, Tb = as_pose(a["T_base_tcp"]), as_pose(b["T_base_tcp"])
    out["translation_diff_m"] = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    out["rotation_diff_deg"] = math.degrees(float(rotation_angle(Ta[:3, :3], Tb[:3, :3])))
    out["width_diff_m"] = float(b["width_m"] - a["width_m"])
    out["same"] = bool(
        same_pose(Ta, Tb, 1e-9)
        and _close(a["width_m"], b["width_m"])
        and a.get("rank") == b.get("rank")
    )
    return out


@dataclass(frozen=True)
class _Compared:
    """The per-step, per-view and grasp comparisons the report and its verdict share."""

    steps: list[Any]
    views: list[dict[str, Any]]
    grasp: dict[str, Any]


def _compare_views(
    recording: Recording, artifacts: Any, served_views: Sequence[int]
) -> list[dict[str, Any]]:
    """Per replayed view, the recorded view it was served and the target masks' IoU."""
    masks = recording.final_arrays().get("captured_masks")
    views = []
    for i, replay_mask in enumerate(artifacts.captured_masks if artifacts is not None else ()):
        source = served_views[i] if i < len(served_views) else i
        iou = None
        if masks is not None and source < len(masks):
            iou = _mask_iou(np.asarray(masks[source], bool), np.asarray(replay_mask, bool))
        views.append({"replay_view": i, "recorded_view": source, "mask_iou": iou})
    return views


def _changed_backends(recorded: dict[str, Any], replayed: dict[str, Any]) -> dict[str, Any]:
    """The stages whose backend label differs between the recording and the replay."""
    return {
        stage: {
            "recorded": recorded["backends"].get(stage),
            "replay": replayed["backends"].get(stage),
        }
        for stage in sorted(set(recorded.get("backends", {})) | set(replayed.get("backends", {})))
        if recorded["backends"].get(stage) != replayed["backends"].get(stage)
    }


def _identical_decisions(
    recording: Recording,
    recorded: dict[str, Any],
    replayed: dict[str, Any],
    compared: _Compared,
    divergences: Sequence[Divergence],
) -> bool:
    """Whether the replay decided as the recording did, at every step and to float tolerance."""
    return bool(
        all(row["same_choice"] and row["same_scores"] for row in compared.steps)
        and _close(recorded.get("lambda"), replayed.get("lambda"))
        and recorded.get("grasp_view") == replayed.get("grasp_view")
        and compared.grasp["same"]
        and recorded.get("status") == replayed.get("status")
        and all(v["mask_iou"] in (None, 1.0) for v in compared.views)
        and not divergences
        and recording.result is not None
    )


def _lambda_report(recorded: dict[str, Any], replayed: dict[str, Any]) -> dict[str, Any]:
    """The recorded and replayed lambda, their differences and where each came from."""
    lam_a, lam_b = recorded.get("lambda"), replayed.get("lambda")
    return {
        "recorded": lam_a,
        "replay": lam_b,
        "abs_diff": None if lam_a is None or lam_b is None else abs(lam_b - lam_a),
        "rel_diff": None
        if lam_a is None or lam_b is None or lam_a == 0
        else abs(lam_b - lam_a) / abs(lam_a),
        "source": {
            "recorded": recorded.get("lambda_source"),
            "replay": replayed.get("lambda_source"),
        },
    }


def _status_report(
    recorded: dict[str, Any], replayed: dict[str, Any], counts: Counter[str]
) -> dict[str, Any]:
    """The recorded and replayed final status, and whether execution followed the recording."""
    execution_followed = counts["execution_unrecorded"] == 0 and counts["gripper_unrecorded"] == 0
    return {
        "recorded": recorded.get("status"),
        "replay": replayed.get("status"),
        "replay_reason": replayed.get("reason"),
        "same": recorded.get("status") == replayed.get("status"),
        # False: the replay tried grasps the recording never executed; its status then says
        # only that they could not be replayed, not what would have happened physically.
        "execution_followed_recording": execution_followed,
    }


def compare_to_recording(
    recording: Recording,
    result: Any,
    artifacts: Any,
    divergences: Sequence[Divergence] = (),
    served_views: Sequence[int] = (),
) -> dict[str, Any]:
    """What changed between the recorded episode and its replay (``replay_report.json``)."""
    # A recording cut short (a crash on the real robot) has no result: compare with nothing.
    recorded = recording.result or {"backends": recording.manifest.get("backend_labels", {})}
    replayed = result.to_dict()
    compared = _Compared(
        steps=_compare_steps(recorded.get("nbv_steps", []), replayed.get("nbv_steps", [])),
        views=_compare_views(recording, artifacts, served_views),
        grasp=_compare_grasps(recorded.get("chosen_grasp"), replayed.get("chosen_grasp")),
    )
    changed = _changed_backends(recorded, replayed)
    counts = Counter(d.kind for d in divergences)
    identical = _identical_decisions(recording, recorded, replayed, compared, divergences)
    return {
        "recording": str(recording.root),
        "schema_version": recording.manifest.get("schema_version"),
        "recorded_with": recording.manifest.get("graspview_version"),
        "recorded_result_available": recording.result is not None,
        "query": recording.manifest.get("query"),
        "backends": {"recorded": recorded.get("backends"), "replay": replayed.get("backends")},
        "changed_backends": changed,
        "identical_decisions": identical,
        "nbv_steps": compared.steps,
        "nbv_count": {"recorded": recorded.get("nbv_count"), "replay": replayed.get("nbv_count")},
        "lambda": _lambda_report(recorded, replayed),
        "views": compared.views,
        "grasp_view": {
            "recorded": recorded.get("grasp_view"),
            "replay": replayed.get("grasp_view"),
        },
        "grasp": compared.grasp,
        "status": _status_report(recorded, replayed, counts),
        "divergence_counts": dict(counts),
        "divergences": [d.to_dict() for d in divergences],
    }


def _ranked(rank: Any) -> str:
    """A stored 0-based rank as people count it ("1st" for 0); "?" when absent."""
    from graspview.episode import ordinal

    return "?" if rank is None else ordinal(int(rank) + 1)


def _f(x: float | None, spec: str = ".4f") -> str:
    return "n/a" if x is None else format(x, spec)


def summary_text(report: dict[str, Any]) -> str:
    """A short human summary of :func:`compare_to_recording`'s report."""
    lines = [f"replay of {report['recording']} (query {report['query']!r})"]
    for stage, pair in report["changed_backends"].items():
        lines.append(f"backend {stage}: {pair['recorded']} -> {pair['replay']}")
    for row in report["nbv_steps"]:
        a, b = row["recorded"], row["replay"]
        fa = "none" if a is None else f"candidate {a['chosen']} (S={_f(a['chosen_score'], '.3f')})"
        fb = "none" if b is None else f"candidate {b['chosen']} (S={_f(b['chosen_score'], '.3f')})"
        moved = row.get("chosen_view_diff")
        if moved is not None and not row["same_choice"]:
            fb += f", {100 * moved['translation_m']:.1f} cm / {moved['rotation_deg']:.0f} deg away"
        lines.append(
            f"NBV {row['step'] + 1}: recorded {fa}, replay {fb}"
            + ("" if row["same_choice"] else "  CHANGED")
            + ("" if row["same_scores"] or not row["same_choice"] else "  (scores changed)")
        )
    lam = report["lambda"]
    lines.append(
        f"lambda: recorded {_f(lam['recorded'])}, replay {_f(lam['replay'])} "
        f"(relative difference {_f(lam['rel_diff'], '.2e')})"
    )
    ious = [v["mask_iou"] for v in report["views"]]
    lines.append("target mask IoU per view: " + (", ".join(_f(x, ".3f") for x in ious) or "none"))
    g = report["grasp"]
    gv = report["grasp_view"]
    if g["recorded"] is not None and g["replay"] is not None:
        lines.append(
            f"grasp (view {gv['recorded']} -> {gv['replay']}): the "
            f"{_ranked(g['recorded']['rank'])} -> {_ranked(g['replay']['rank'])} ranked grasp, "
            f"position diff {1e3 * g['translation_diff_m']:.1f} mm, "
            f"rotation diff {g['rotation_diff_deg']:.1f} deg, width "
            f"{_f(g['recorded']['width_m'], '.3f')} -> {_f(g['replay']['width_m'], '.3f')} m"
        )
    else:
        lines.append(
            f"grasp: recorded {'none' if g['recorded'] is None else 'planned'}, "
            f"replay {'none' if g['replay'] is None else 'planned'}"
        )
    s = report["status"]
    lines.append(
        f"status: recorded {s['recorded']}, replay {s['replay']}"
        + ("" if s["execution_followed_recording"] else " (replay tried unrecorded grasps)")
    )
    counts = report["divergence_counts"]
    lines.append(
        "divergences: "
        + (", ".join(f"{k} x{v}" for k, v in sorted(counts.items())) if counts else "none")
    )
    for note in report.get("notes", []):
        lines.append(f"note: {note}")
    lines.append(
        "verdict: IDENTICAL decisions" if report["identical_decisions"] else "verdict: CHANGED"
    )
    return "\n".join(lines)
