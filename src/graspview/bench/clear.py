"""``graspview bench clear``: the clutter-removal protocol of VGN and GIGA on the bench runner.

The runner's unit (one ``episodes.jsonl`` row, resumable by key) is one *clearing run*: one seeded
scene cleared round by round (:func:`graspview.clear.run_clear`). Inside a run, each finished
round is checkpointed with the simulation's state (``runs/<digest>.jsonl`` under the output
folder), so a run killed mid-way resumes from its last finished round, and a round that crashed
is recorded and the run goes on (see :mod:`graspview.clear`).

Cells are (method, planner, layout, objects); trial ``t`` of every method runs the same scene
(the seed depends on the layout, the object count and the trial only), so methods are compared
scene by scene. Reported per cell (``summary.json``, ``tables.md``):

- GSR = successful rounds / rounds and DR = objects removed / objects present, pooled over the
  cell's runs with 95 % Wilson intervals (rounds of one run are not independent trials: read the
  intervals as descriptive), and the mean and standard deviation over runs (the papers report
  mean +- sd over seeds, each seed 100 scenes; here a run is one scene, so the spread over runs is
  wider than theirs would be);
- the paired difference of GraspView (MV) and the RGB-D baseline in objects removed, object by
  object on the same scenes (Newcombe's interval);
- how the failed rounds ended (statuses), why the runs stopped, and round times.

Published numbers beside ours are GIGA's Table I (Jiang et al., RSS 2021, arXiv:2104.01542v2),
which also lists VGN retrained by GIGA's authors on the same single-view data: PyBullet, one depth
image from a fixed side view with additive noise, a free-floating Panda gripper, 5 objects, 100
scenes per seed. That is another simulator, another sensor and another gripper, so the numbers
are comparable in kind, not in value. (VGN's own paper used six depth views; GIGA quotes 88.8 % /
69.6 % GSR for GIGA with multi-view input, packed / pile.)

Naming: what VGN and GIGA call a *round* (one scene cleared) is a *run* here; their *grasp
attempt* is a *round* here (one target, one GraspView episode).
"""

from __future__ import annotations

import functools
import json
import math
import statistics
from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from graspview.bench.episode_task import EpisodeTask, derive_seed
from graspview.bench.stats import finite_json, paired_difference_interval, wilson_interval
from graspview.clear import GRASPABLE, UNMOVED_ATTEMPTS, ClearOptions, options_key, run_clear
from graspview.demo import DEMO_FLAGS, DemoConfig, with_flags

PROTOCOL = "clear"
LAYOUTS: tuple[str, ...] = ("packed", "pile")
METHODS: dict[str, dict[str, Any]] = {
    "GraspView (MV)": {"mode": "mv", "nbv": 2},
    "GraspView (SV)": {"mode": "sv", "nbv": 0},
    "RGB-D (SV)": {"mode": "rgbd", "nbv": 0},
}
METHOD_NAMES: dict[str, str] = {
    "mv": "GraspView (MV)",
    "sv": "GraspView (SV)",
    "rgbd": "RGB-D (SV)",
}
PLANNERS: tuple[str, ...] = ("antipodal", "contact-graspnet")
DEFAULT_OBJECTS = 5
DEFAULT_TRIALS = 20
# What `bench all` (CI's smoke run) runs of this protocol: GraspView (MV) with the default
# planner on small scenes, the layouts alternating by trial (2 trials: one packed, one pile).
SMOKE_OBJECTS = 3
RUNS_DIR = "runs"

# GIGA, Table I: method -> layout -> (GSR mean, sd, DR mean, sd), percent.
PUBLISHED: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "SHAF": {"packed": (56.6, 2.0, 58.0, 3.0), "pile": (50.7, 1.7, 42.6, 2.8)},
    "GPD": {"packed": (35.4, 1.9, 30.7, 2.0), "pile": (17.7, 2.3, 9.2, 1.3)},
    "VGN (single view, retrained by GIGA)": {
        "packed": (74.5, 1.3, 79.2, 2.3),
        "pile": (60.7, 4.2, 44.0, 4.9),
    },
    "GIGA-Aff": {"packed": (77.2, 2.3, 78.9, 1.7), "pile": (67.8, 3.0, 49.7, 1.9)},
    "GIGA": {"packed": (83.5, 2.4, 84.3, 2.2), "pile": (69.3, 3.3, 49.8, 3.9)},
    "GIGA (HR)": {"packed": (87.9, 3.0, 86.0, 3.2), "pile": (69.8, 3.2, 51.1, 2.8)},
}
PUBLISHED_LABEL = (
    "published (GIGA, Jiang et al. 2021, Table I): another simulator (PyBullet), another sensor "
    "(one depth image, fixed side view, with noise), a free Panda gripper; 5 objects, 100 scenes "
    "per seed, mean ± sd over seeds"
)
OURS_LABEL = (
    "this run: MuJoCo, Kinova Gen3 + Robotiq 2F-85, wrist RGB camera (RGB-D: a D455-like depth "
    "model); pooled over runs [95 % Wilson], then mean ± sd over runs"
)


def _options(
    method: str,
    planner: str,
    layout: str,
    objects: int,
    seed: int,
    rounds: int | None,
    query: str,
    overrides: dict[str, Any] | None,
    policy: str = GRASPABLE,
) -> ClearOptions:
    fixed = METHODS[method]
    own = {*fixed, "planner", "candidate_truth"}
    episode = with_flags(
        DemoConfig(),
        **{k: v for k, v in (overrides or {}).items() if k not in own},
        **fixed,
        planner=planner,
        candidate_truth=False,  # a per-candidate measurement for reports; no table reads it
    )
    return ClearOptions(
        layout=layout,
        objects=objects,
        query=query,
        seed=seed,
        max_rounds=rounds,
        policy=policy,
        episode=episode,
    )


def _task(
    method: str,
    planner: str,
    layout: str,
    objects: int,
    trial: int,
    base_seed: int,
    rounds: int | None,
    query: str,
    overrides: dict[str, Any] | None,
    policy: str = GRASPABLE,
) -> EpisodeTask:
    factors = {"method": method, "planner": planner, "layout": layout, "objects": objects}
    cell_id = ",".join(f"{k}={v}" for k, v in factors.items())
    seed = derive_seed(base_seed, PROTOCOL, {"layout": layout, "objects": objects}, trial)
    return EpisodeTask(
        key=f"{PROTOCOL}/{cell_id}/trial={trial}",
        protocol=PROTOCOL,
        cell_id=cell_id,
        factors=factors,
        trial=trial,
        seed=seed,
        options=_options(method, planner, layout, objects, seed, rounds, query, overrides, policy),
        extra={"layout": layout, "objects": objects},
    )


def clear_tasks(
    trials: int,
    *,
    base_seed: int = 0,
    layouts: Sequence[str] = LAYOUTS,
    objects: int = DEFAULT_OBJECTS,
    rounds: int | None = None,
    methods: Sequence[str] = tuple(METHODS),
    planners: Sequence[str] = PLANNERS,
    query: str = "everything",
    overrides: dict[str, Any] | None = None,
    policy: str = GRASPABLE,
) -> list[EpisodeTask]:
    """Every clearing run of the grid methods x planners x layouts, trial-major (a partial run
    covers every cell). ``methods``: display names or mode names (mv, sv, rgbd)."""
    from graspview.clear import ClearInputError

    if trials < 1:
        raise ClearInputError(f"trials must be >= 1, got {trials}")
    names = [METHOD_NAMES.get(m, m) for m in methods]
    for m in names:
        if m not in METHODS:
            known = ", ".join([*METHOD_NAMES, *METHODS])
            raise ClearInputError(f"unknown method {m!r}; known: {known}")
    known_fields = set(DEMO_FLAGS)
    unknown = set(overrides or {}) - known_fields
    if unknown:
        raise ClearInputError(f"unknown episode option(s) {sorted(unknown)}")
    return [
        _task(m, p, layout, objects, t, base_seed, rounds, query, overrides, policy)
        for t in range(trials)
        for layout in layouts
        for m in names
        for p in planners
    ]


def smoke_tasks(
    trials: int, *, base_seed: int = 0, overrides: dict[str, Any] | None = None
) -> list[EpisodeTask]:
    """What ``bench all`` runs: GraspView (MV), antipodal, ``SMOKE_OBJECTS`` objects, the layouts
    alternating by trial."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    return [
        _task(
            "GraspView (MV)", PLANNERS[0], LAYOUTS[t % len(LAYOUTS)], SMOKE_OBJECTS, t,
            base_seed, None, "everything", overrides,
        )
        for t in range(trials)
    ]  # fmt: skip


def run_clear_task(options: Any, checkpoint_root: str | None = None) -> dict[str, Any]:
    """The runner's episode function for a clearing run: its ``result`` is the run's record.
    ``checkpoint_root``: where each run keeps its round checkpoint (resume inside a run)."""
    checkpoint = (
        None if checkpoint_root is None else Path(checkpoint_root) / f"{options_key(options)}.jsonl"
    )
    return run_clear(options, checkpoint=checkpoint).to_dict()


def clear_episode_fn(out: Path) -> Any:
    """``run_clear_task`` bound to ``out``'s checkpoint folder (picklable for worker processes)."""
    return functools.partial(run_clear_task, checkpoint_root=str(Path(out) / RUNS_DIR))


# ------------------------------------------------------------------------------------ statistics

# A cell of the grid: (method, planner, layout, objects).
CellKey = tuple[str, str, str, int]


def _counted(row: dict[str, Any]) -> bool:
    return not row.get("harness_error")


def _mean_sd(values: list[float]) -> tuple[float, float]:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return (math.nan, math.nan)
    return (statistics.fmean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0)


def _cell_key(row: dict[str, Any]) -> CellKey:
    f = row["factors"]
    return (str(f["method"]), str(f["planner"]), str(f["layout"]), int(f["objects"]))


def _order(key: tuple[str, str, str, int]) -> tuple[int, int, int, int]:
    method, planner, layout, objects = key
    return (
        LAYOUTS.index(layout) if layout in LAYOUTS else len(LAYOUTS),
        objects,
        list(METHODS).index(method) if method in METHODS else len(METHODS),
        PLANNERS.index(planner) if planner in PLANNERS else len(PLANNERS),
    )


def group_runs(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, str, str, int], list[dict]]:
    groups: dict[tuple[str, str, str, int], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        if row.get("protocol") == PROTOCOL:
            groups[_cell_key(row)].append(row)
    return {k: sorted(groups[k], key=lambda r: r["trial"]) for k in sorted(groups, key=_order)}


def cell_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One ``summary.json`` cell (see the module docstring)."""
    used = [r["result"] for r in rows if _counted(r)]
    attempts = sum(int(r.get("attempts") or 0) for r in used)
    successes = sum(int(r.get("successes") or 0) for r in used)
    executed = sum(int(r.get("executed") or 0) for r in used)
    episodes = sum(int(r.get("episodes") or 0) for r in used)
    # Grasps the robot moved for, every round's episode counted: a round may try up to K ranked
    # grasps where VGN and GIGA try one, so this is their unit of an attempt.
    moved = sum(int(rd.get("grasps_moved_for") or 0) for r in used for rd in r.get("rounds") or [])
    present = sum(len(r.get("objects_matching") or []) for r in used)
    removed = sum(
        len(set(r.get("removed") or []) & set(r.get("objects_matching") or [])) for r in used
    )
    gsr_mean, gsr_sd = _mean_sd([r.get("gsr") for r in used])
    dr_mean, dr_sd = _mean_sd([r.get("dr") for r in used])
    times = [
        float(rd["round_s"])
        for r in used
        for rd in r.get("rounds") or []
        if rd.get("round_s") is not None
    ]
    f = rows[0]["factors"]
    return {
        "method": f["method"],
        "planner": f["planner"],
        "layout": f["layout"],
        "objects": f["objects"],
        "runs": len(used),
        "excluded_runs": len(rows) - len(used),
        "attempts": attempts,
        "successes": successes,
        "gsr": successes / attempts if attempts else math.nan,
        "gsr_ci95": list(wilson_interval(successes, attempts)),
        "executed": executed,
        "gsr_executed": successes / executed if executed else math.nan,
        "gsr_executed_ci95": list(wilson_interval(min(successes, executed), executed)),
        "grasps_moved": moved,
        "gsr_per_grasp": successes / moved if moved else math.nan,
        "gsr_per_grasp_ci95": list(wilson_interval(min(successes, moved), moved)),
        "episodes_per_round": episodes / attempts if attempts else math.nan,
        "objects_present": present,
        "removed": removed,
        "dr": removed / present if present else math.nan,
        "dr_ci95": list(wilson_interval(removed, present)),
        "gsr_run_mean": gsr_mean,
        "gsr_run_sd": gsr_sd,
        "dr_run_mean": dr_mean,
        "dr_run_sd": dr_sd,
        "knocked_off": sum(len(r.get("knocked_off") or []) for r in used),
        "crashed_rounds": sum(int(r.get("crashed_rounds") or 0) for r in used),
        "round_s_median": statistics.median(times) if times else math.nan,
        "round_s_p90": _quantile(times, 0.9),
        "round_s_max": max(times) if times else math.nan,
    }


def _quantile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def cell_metrics(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """How the cell's failed rounds ended and why its runs stopped."""
    used = [r["result"] for r in rows if _counted(r)]
    statuses = Counter(
        rd.get("status") for r in used for rd in r.get("rounds") or [] if not rd.get("success")
    )
    grasps = Counter(
        a.get("status")
        for r in used
        for rd in r.get("rounds") or []
        if not rd.get("success")
        for a in (rd.get("episode") or {}).get("attempts") or []
        if a.get("status") not in UNMOVED_ATTEMPTS
    )
    by_kind: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for r in used:
        for rd in r.get("rounds") or []:
            kind = (rd.get("target") or {}).get("kind")
            if kind:
                by_kind[kind][0] += bool(rd.get("success"))
                by_kind[kind][1] += 1
    f = rows[0]["factors"]
    backends: Counter[str] = Counter(
        ", ".join(f"{k}={v}" for k, v in sorted((r.get("backends") or {}).items())) for r in used
    )
    return {
        "method": f["method"],
        "planner": f["planner"],
        "layout": f["layout"],
        "objects": f["objects"],
        "failed_rounds": dict(statuses.most_common()),
        # Grasps the robot moved for in the failed rounds, by how each ended.
        "failed_round_grasps": dict(grasps.most_common()),
        "rounds_by_kind": {
            k: {"successes": v[0], "rounds": v[1]} for k, v in sorted(by_kind.items())
        },
        "stops": dict(Counter(r.get("stopped") for r in used).most_common()),
        "excluded_reasons": dict(
            Counter(r["result"].get("reason", "") for r in rows if not _counted(r))
        ),
        "backends": dict(backends),
        "chooser": sorted({str(r.get("chooser")) for r in used}),
        "wall_s_median": statistics.median([float(r["wall_s"]) for r in rows if _counted(r)])
        if used
        else None,
    }


def paired_objects(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> tuple[int, int, int, int]:
    """Object-by-object outcomes of two cells on the same scenes (paired by trial): (removed by
    both, only by the first, only by the second, by neither)."""
    ra = {r["trial"]: r["result"] for r in a if _counted(r)}
    rb = {r["trial"]: r["result"] for r in b if _counted(r)}
    both = first = second = neither = 0
    for t in sorted(set(ra) & set(rb)):
        objs = set(ra[t].get("objects_matching") or []) & set(rb[t].get("objects_matching") or [])
        gone_a, gone_b = set(ra[t].get("removed") or []), set(rb[t].get("removed") or [])
        for o in objs:
            x, y = o in gone_a, o in gone_b
            both += x and y
            first += x and not y
            second += y and not x
            neither += not x and not y
    return both, first, second, neither


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    return {
        "protocol": PROTOCOL,
        "cells": [cell_summary(g) for g in group_runs(rows).values()],
    }


# ---------------------------------------------------------------------------------------- tables


def _pct(x: Any) -> str:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return "–"
    return "–" if not math.isfinite(f) else f"{100 * f:.1f}"


def _rate(p: float, ci: list[float], n: int, unit: str) -> str:
    if not n:
        return "–"
    return f"{_pct(p)} [{_pct(ci[0])}–{_pct(ci[1])}] ({n} {unit})"


def _pm(mean: float, sd: float) -> str:
    if not math.isfinite(mean):
        return "–"
    return f"{100 * mean:.1f} ± {100 * sd:.1f}"


def _secs(x: Any) -> str:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return "–"
    return "–" if not math.isfinite(f) else f"{f:.1f}"


def _md(header: list[str], body: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in body]


def tables_md(rows: Sequence[dict[str, Any]]) -> str:
    """``tables.md`` of the clear protocol."""
    groups = group_runs(rows)
    cells = {k: cell_summary(g) for k, g in groups.items()}
    metrics = {k: cell_metrics(g) for k, g in groups.items()}
    lines = _intro_lines()
    layouts = sorted({k[2] for k in cells}, key=lambda x: LAYOUTS.index(x) if x in LAYOUTS else 9)
    for layout in layouts:
        for objects in sorted({k[3] for k in cells if k[2] == layout}):
            lines += _scene_table(groups, cells, layout, objects)
    lines += _failures_table(metrics)
    lines += _kinds_table(metrics)
    lines += _backends_and_runs(cells, metrics)
    return "\n".join(lines) + "\n"


def _intro_lines() -> list[str]:
    """The page's title and what its numbers mean, ours beside the published ones."""
    return [
        "# graspview bench clear",
        "",
        "Clutter removal as VGN and GIGA define it: a pile or packed scene, rounds of one target "
        "and one grasp until nothing is left, two consecutive failures, or the attempt budget. "
        "GSR = successful rounds / rounds, DR = objects removed / objects present. A round is "
        "one GraspView episode on the object chosen from the overview view (VGN/GIGA's *grasp "
        "attempt*); a run is one scene (their *round*).",
        "",
        f"Ours: {OURS_LABEL}.",
        "",
        f"Beside them, {PUBLISHED_LABEL}. Comparable in kind, not in value.",
        "",
        "GSR pooled counts every round, a round that found no grasp to execute as a failure; "
        "GSR of rounds that moved counts only rounds that moved for a grasp (VGN and GIGA's "
        "'no grasp detected' ends the scene uncounted); GSR per grasp moved for divides the "
        "successes by every grasp the robot moved for, since a round's episode tries up to K "
        "ranked grasps where VGN and GIGA try one: it is their unit of an attempt. Mean ± sd: "
        "of the per-run GSR and DR over runs (published: over seeds of 100 scenes each).",
    ]


def _scene_table(
    groups: dict[CellKey, list[dict[str, Any]]],
    cells: dict[CellKey, dict[str, Any]],
    layout: str,
    objects: int,
) -> list[str]:
    """The GSR / DR table of one layout and object count, the published rows and the paired
    difference beneath."""
    lines = ["", f"## {layout}, {objects} objects", ""]
    body = []
    for k, c in cells.items():
        if k[2] != layout or k[3] != objects:
            continue
        body.append(
            [
                f"{c['method']}, {c['planner']}",
                str(c["runs"]),
                _rate(c["gsr"], c["gsr_ci95"], c["attempts"], "rounds"),
                _rate(c["dr"], c["dr_ci95"], c["objects_present"], "objects"),
                _rate(c["gsr_executed"], c["gsr_executed_ci95"], c["executed"], "rounds"),
                _rate(c["gsr_per_grasp"], c["gsr_per_grasp_ci95"], c["grasps_moved"], "grasps"),
                _pm(c["gsr_run_mean"], c["gsr_run_sd"]),
                _pm(c["dr_run_mean"], c["dr_run_sd"]),
                str(c["knocked_off"]),
                f"{_secs(c['round_s_median'])} / {_secs(c['round_s_max'])}",
                _secs(c["episodes_per_round"]),
            ]
        )
    if objects == DEFAULT_OBJECTS:
        for name, per_layout in PUBLISHED.items():
            if layout in per_layout:
                g, gs, d, ds = per_layout[layout]
                body.append(
                    [f"{name} (published)", "–", "–", "–", "–", "–", f"{g:g} ± {gs:g}",
                     f"{d:g} ± {ds:g}", "–", "–", "–"]
                )  # fmt: skip
    lines += _md(
        [
            "Method, planner",
            "runs",
            "GSR % pooled",
            "DR % pooled",
            "GSR % of rounds that moved",
            "GSR % per grasp moved for",
            "GSR % mean ± sd",
            "DR % mean ± sd",
            "knocked off",
            "round s median / max",
            "episodes / round",
        ],
        body,
    )
    lines += _paired(groups, layout, objects, paired_difference_interval)
    return lines


def _failures_table(metrics: dict[CellKey, dict[str, Any]]) -> list[str]:
    """How the failed rounds of each cell ended, and why its runs stopped."""
    lines = ["", "## How the failed rounds ended, and why runs stopped", ""]
    body = []
    for k, m in metrics.items():
        fails = ", ".join(f"{s} {n}" for s, n in m["failed_rounds"].items()) or "–"
        grasps = ", ".join(f"{s} {n}" for s, n in m["failed_round_grasps"].items()) or "–"
        stops = ", ".join(f"{s} {n}" for s, n in m["stops"].items()) or "–"
        body.append([f"{k[0]}, {k[1]}", f"{k[2]}, {k[3]}", fails, grasps, stops])
    lines += _md(
        ["Method, planner", "scene", "failed rounds", "grasps executed in them", "runs stopped by"],
        body,
    )
    lines += [
        "",
        "Grasps executed in failed rounds: empty_grasp (closed on nothing: the grasp missed the "
        "object or it had moved), slipped (lost during the lift), motion_failed (the approach "
        "was blocked by something the cloud did not show, or the path had no IK).",
    ]
    return lines


def _kinds_table(metrics: dict[CellKey, dict[str, Any]]) -> list[str]:
    """Successes / rounds of each cell by the kind of the round's target."""
    lines = ["", "## Rounds by the kind of their target (successes / rounds)", ""]
    kinds = sorted({k for m in metrics.values() for k in m["rounds_by_kind"]})
    body = []
    for k, m in metrics.items():
        rk = m["rounds_by_kind"]
        body.append(
            [f"{k[0]}, {k[1]}", f"{k[2]}, {k[3]}"]
            + [f"{rk[x]['successes']}/{rk[x]['rounds']}" if x in rk else "–" for x in kinds]
        )
    return lines + _md(["Method, planner", "scene", *kinds], body)


def _backends_and_runs(
    cells: dict[CellKey, dict[str, Any]], metrics: dict[CellKey, dict[str, Any]]
) -> list[str]:
    """The round statuses' legend, the backends and target choosers, and the runs counted."""
    lines = [
        "",
        "Round statuses: the episode's own (graspview.episode.EpisodeStatus: grasp_failed, "
        "no_grasp, no_feasible_grasp, target_not_found, ...), or wrong_object (lifted something "
        "the query does not name), not_lifted (the episode reported success, but by the "
        "simulator's truth nothing was held off the table), knocked_off (the target left the "
        "table), error (the round crashed).",
        "",
        "Backends and target choice:",
    ]
    seen: Counter[str] = Counter()
    choosers: set[str] = set()
    for m in metrics.values():
        seen.update(m["backends"])
        choosers.update(m["chooser"])
    lines += [f"- `{b}` ({n} runs)" for b, n in seen.most_common()]
    lines += [f"- next target: {c}" for c in sorted(choosers)]
    excluded = sum(c["excluded_runs"] for c in cells.values())
    crashed = sum(c["crashed_rounds"] for c in cells.values())
    lines += [
        "",
        f"Runs: {sum(c['runs'] for c in cells.values())} counted"
        + (f", {excluded} excluded (the scene could not be generated or the harness failed)"
           if excluded else "")
        + (f"; {crashed} round(s) crashed (recorded, counted as failed rounds)" if crashed else "")
        + ". Round times exclude scene generation and report writing; they are wall times on "
        "the machine that ran the bench, with --workers runs sharing its cores.",
    ]  # fmt: skip
    return lines


def _paired(
    groups: dict[tuple[str, str, str, int], list[dict[str, Any]]],
    layout: str,
    objects: int,
    interval: Any,
) -> list[str]:
    """GraspView (MV) minus the RGB-D baseline, object by object on the same scenes."""
    lines: list[str] = []
    for planner in PLANNERS:
        mv = groups.get(("GraspView (MV)", planner, layout, objects))
        rgbd = groups.get(("RGB-D (SV)", planner, layout, objects))
        if not mv or not rgbd:
            continue
        pairs = paired_objects(mv, rgbd)
        diff, lo, hi = interval(*pairs)
        if math.isnan(diff):
            continue
        both, first, second, neither = pairs
        lines += [
            "",
            f"GraspView (MV) − RGB-D (SV), {planner}, same scenes, object by object: "
            f"{100 * diff:+.1f} points of DR [95 % Newcombe {100 * lo:+.1f}, {100 * hi:+.1f}] "
            f"(removed by both {both}, only by MV {first}, only by RGB-D {second}, "
            f"by neither {neither}).",
        ]
    return lines


def report_clear(out: Path, rows: list[dict[str, Any]] | None = None) -> list[Path]:
    """Write summary.json, metrics.json and tables.md of the clear protocol from ``out``'s rows."""
    from graspview.bench.runner import EPISODES_FILE, read_rows

    out = Path(out)
    if rows is None:
        rows = read_rows(out / EPISODES_FILE)
    rows = [r for r in rows if r.get("protocol") == PROTOCOL]
    groups = group_runs(rows)
    summary = {"protocol": PROTOCOL, "cells": [cell_summary(g) for g in groups.values()]}
    metrics = {"protocol": PROTOCOL, "cells": [cell_metrics(g) for g in groups.values()]}
    (out / "summary.json").write_text(json.dumps(finite_json(summary), indent=2))
    (out / "metrics.json").write_text(json.dumps(finite_json(metrics), indent=2))
    (out / "tables.md").write_text(tables_md(rows))
    return [out / "summary.json", out / "metrics.json", out / "tables.md"]
