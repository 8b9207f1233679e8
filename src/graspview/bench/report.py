"""Turn ``episodes.jsonl`` into ``summary.json``, ``metrics.json``, ``tables.md`` and PNG plots.

``summary.json`` is exactly ``{"protocol": str, "cells": [{factor: value, ..., "n", "successes",
"success_rate", "ci95": [lo, hi]}]}`` (95 % Wilson score intervals). Everything else a table shows
(lambda and pose errors, revealed visibility, per-stage timings, failure statuses, backends) goes
to ``metrics.json`` so the summary's schema stays fixed.

Episodes the harness could not run (the scene generator gave up, or an exception outside the
pipeline) are not counted in ``n``; each table says how many there were.
"""

from __future__ import annotations

import json
import math
import statistics
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graspview.bench import protocols as P
from graspview.bench.runner import EPISODES_FILE, read_rows
from graspview.bench.stats import finite_json, paired_difference_interval, wilson_interval
from graspview.episode import EpisodeResult

# The paper's published numbers (Tables I-IV of graspview-paper.tex), success rates in %.
PAPER_OBJECTS: dict[str, dict[str, tuple[float, ...]]] = {
    # occlusion -> method -> (kettle, bottle, carambola, banana, mango, tape, ruler, ketchup, avg)
    "none": {
        "RGB-D (SV)": (60, 50, 65, 65, 60, 55, 60, 70, 60.625),
        "GraspView (SV)": (70, 80, 70, 80, 85, 75, 65, 90, 76.875),
        "GraspView (MV)": (75, 90, 70, 80, 90, 75, 70, 90, 80),
    },
    "occluded": {
        "RGB-D (SV)": (30, 10, 30, 20, 30, 15, 15, 35, 23.125),
        "GraspView (SV)": (40, 30, 45, 30, 35, 30, 20, 35, 33.125),
        "GraspView (MV)": (75, 85, 60, 75, 80, 75, 70, 80, 75),
    },
}
PAPER_OBJECT_ORDER: tuple[str, ...] = (
    "kettle", "bottle", "carambola", "banana", "mango", "tape", "ruler", "ketchup",
)  # fmt: skip
PAPER_NBV: dict[int, tuple[str, float, float, float]] = {  # budget -> (index, easy, medium, hard)
    0: ("A", 80, 65, 20),
    1: ("B", 90, 80, 55),
    2: ("C", 95, 85, 70),
    3: ("D", 95, 90, 70),
}
PAPER_DISTANCE: dict[str, tuple[float, float, float]] = {  # method -> (30, 50, 70 cm)
    "RealSense (RGB-D)": (10, 40, 85),
    "GraspView": (80, 85, 85),
}
PAPER_ALIGNMENT: dict[str, tuple[float, float, float]] = {  # setting -> (lambda, rot deg, trans m)
    "w/o align": (1.00, 3.46, 0.13),
    "w align": (0.85, 0.72, 0.11),
}
PAPER_LABEL = "paper, real robot"
SIM_LABEL = "sim (this run)"
MVS_LABEL = "sim, mvs geometry (posed stereo from RGB, stereo-pair start)"


@dataclass(frozen=True)
class BenchRow:
    """One ``episodes.jsonl`` row as the report reads it: the runner's fields and the episode's
    typed record. ``result`` is None when the harness could not run the episode (the row's
    ``harness_error``); ``harness_reason`` then says why."""

    protocol: str
    cell: str
    factors: dict[str, Any]
    trial: int
    wall_s: float
    result: EpisodeResult | None
    harness_reason: str = ""

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> BenchRow:
        """The typed row of a row written by :func:`graspview.bench.runner.execute_task`."""
        excluded = bool(row.get("harness_error"))
        return cls(
            protocol=str(row.get("protocol")),
            cell=str(row["cell"]),
            factors=dict(row["factors"]),
            trial=int(row["trial"]),
            wall_s=float(row["wall_s"]),
            result=None if excluded else EpisodeResult.from_dict(row["result"]),
            harness_reason=str(row["result"].get("reason", "")) if excluded else "",
        )

    @property
    def counted(self) -> bool:
        """Whether the row counts towards success rates (the harness ran the episode)."""
        return self.result is not None


def bench_rows(rows: Iterable[dict[str, Any]], protocol: str) -> list[BenchRow]:
    """The typed rows of ``protocol`` among ``episodes.jsonl`` rows, in their order."""
    return [BenchRow.from_row(r) for r in rows if r.get("protocol") == protocol]


def _results(rows: Iterable[BenchRow]) -> list[EpisodeResult]:
    """The episode records of the counted rows."""
    return [r.result for r in rows if r.result is not None]


def paired_outcomes(first: list[BenchRow], second: list[BenchRow]) -> tuple[int, int, int, int]:
    """Pair two cells' counted rows by trial (the same scene) and count (both, only first, only
    second, neither) successes."""
    a = {r.trial: r.result.success for r in first if r.result is not None}
    b = {r.trial: r.result.success for r in second if r.result is not None}
    common = sorted(set(a) & set(b))
    both = sum(a[t] and b[t] for t in common)
    only_a = sum(a[t] and not b[t] for t in common)
    only_b = sum(b[t] and not a[t] for t in common)
    return both, only_a, only_b, len(common) - both - only_a - only_b


# --------------------------------------------------------------------------------------- grouping


def _factors(row: BenchRow) -> dict[str, Any]:
    # "*" marks a factor cycled over trials (the target): it is not a table coordinate.
    return {k: v for k, v in row.factors.items() if v != "*"}


def _grid_order(protocol: str) -> dict[str, int]:
    try:
        grid = P.cells(protocol, scorers=(*P.SCORERS, "vlm"))
    except ValueError:
        return {}
    return {cell.cell_id: i for i, cell in enumerate(grid)}


def group_rows(protocol: str, rows: Iterable[BenchRow]) -> list[list[BenchRow]]:
    """Rows of ``protocol`` grouped by cell, in the protocol's grid order."""
    groups: dict[str, list[BenchRow]] = defaultdict(list)
    for row in rows:
        if row.protocol == protocol:
            groups[row.cell].append(row)
    order = _grid_order(protocol)
    keys = sorted(groups, key=lambda c: (order.get(c, len(order)), c))
    return [sorted(groups[k], key=lambda r: r.trial) for k in keys]


def cell_summary(rows: list[BenchRow]) -> dict[str, Any]:
    """One ``summary.json`` cell: the factors, n, successes, rate and Wilson 95 % interval."""
    results = _results(rows)
    n = len(results)
    successes = sum(res.success for res in results)
    lo, hi = wilson_interval(successes, n)
    return {
        **_factors(rows[0]),
        "n": n,
        "successes": successes,
        "success_rate": successes / n if n else math.nan,
        "ci95": [lo, hi],
    }


def summarize(protocol: str, rows: Iterable[BenchRow]) -> dict[str, Any]:
    """The ``summary.json`` object of ``protocol``."""
    return {"protocol": protocol, "cells": [cell_summary(g) for g in group_rows(protocol, rows)]}


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def revealed_visible_fraction(result: EpisodeResult) -> float | None:
    """The best true visible fraction over the captured views (how much NBV revealed)."""
    fractions = [
        v.true_visible_fraction for v in result.views if v.true_visible_fraction is not None
    ]
    return max(fractions) if fractions else None


def initial_visible_fraction(result: EpisodeResult) -> float | None:
    """The true visible fraction of the first view."""
    return result.views[0].true_visible_fraction if result.views else None


def backend_labels(rows: Iterable[BenchRow]) -> Counter[str]:
    """Distinct backend label sets (``stage=label, ...``) and how many episodes used each."""
    out: Counter[str] = Counter()
    for res in _results(rows):
        if res.backends:
            out[", ".join(f"{k}={v}" for k, v in sorted(res.backends.items()))] += 1
    return out


def _values(results: list[EpisodeResult], get: Callable[[EpisodeResult], Any]) -> list[float]:
    """``get`` of each record, as floats, leaving out the missing (None or NaN) ones."""
    out = []
    for res in results:
        v = get(res)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            out.append(float(v))
    return out


def _stage_times(results: list[EpisodeResult]) -> dict[str, list[float]]:
    """Milliseconds per stage over the records, in the pipeline's stage order."""
    stages: dict[str, list[float]] = {}  # insertion order: the pipeline's stage order
    for res in results:
        for stage, ms in res.timings_ms.items():
            if ms is not None:
                stages.setdefault(stage, []).append(float(ms))
        # Scene generation precedes the episode: the scene record's own time, not an episode
        # stage (older rows carried it in timings_ms, read above).
        generation_s = res.scene.get("generation_s")
        if generation_s is not None and "scene_generation" not in res.timings_ms:
            stages.setdefault("scene_generation", []).append(1e3 * float(generation_s))
    return stages


def cell_metrics(rows: list[BenchRow]) -> dict[str, Any]:
    """What a table shows beyond the success rate, for one cell."""
    used = [r for r in rows if r.counted]
    results = _results(rows)
    stages = _stage_times(results)
    return {
        **_factors(rows[0]),
        "n": len(used),
        "excluded": len(rows) - len(used),
        "excluded_reasons": dict(Counter(r.harness_reason for r in rows if not r.counted)),
        "statuses": dict(Counter(res.status.value for res in results)),
        "lambda_median": _median(_values(results, lambda r: r.scale)),
        "lambda_true_median": _median(_values(results, lambda r: r.scale_true)),
        "lambda_rel_error_median": _median(_values(results, lambda r: r.scale_error)),
        "rot_deg_median": _median(_values(results, lambda r: r.pose_errors.get("rot_deg_median"))),
        "trans_m_median": _median(_values(results, lambda r: r.pose_errors.get("trans_m_median"))),
        "nbv_count_mean": statistics.fmean(_values(results, lambda r: r.nbv_count))
        if results
        else None,
        "revealed_visible_fraction_median": _median(_values(results, revealed_visible_fraction)),
        "initial_visible_fraction_median": _median(_values(results, initial_visible_fraction)),
        "timings_ms_median": {k: round(statistics.median(v), 1) for k, v in stages.items()},
        "wall_s_median": _median([r.wall_s for r in used]),
        "backends": dict(backend_labels(used)),
    }


# ------------------------------------------------------------------------------------------ tables


def _pct(x: float | None) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.0f}"


def _rate_ci(cell: dict[str, Any] | None) -> str:
    if not cell or cell["n"] == 0:
        return "–"
    lo, hi = cell["ci95"]
    return f"{_pct(cell['success_rate'])} [{_pct(lo)}–{_pct(hi)}] (n={cell['n']})"


def _paper(x: float) -> str:
    return f"{x:g}"


def _num(x: float | None, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def _md_table(header: list[str], body: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return lines


def _pooled(cells: list[dict[str, Any]]) -> dict[str, Any] | None:
    n = sum(c["n"] for c in cells)
    if n == 0:
        return None
    s = sum(c["successes"] for c in cells)
    lo, hi = wilson_interval(s, n)
    return {"n": n, "successes": s, "success_rate": s / n, "ci95": [lo, hi]}


def _footer(rows: list[BenchRow], notes: list[str] = ()) -> list[str]:  # type: ignore[assignment]
    lines = [""]
    excluded = [r for r in rows if not r.counted]
    lines.append(
        f"Episodes: {sum(r.counted for r in rows)} counted"
        + (f", {len(excluded)} excluded (harness could not run them)" if excluded else "")
        + "."
    )
    lines.append("Backends that produced this table:")
    for labels, count in sorted(backend_labels(rows).items(), key=lambda kv: -kv[1]):
        lines.append(f"- `{labels}` ({count} episodes)")
    statuses = Counter(res.status.value for res in _results(rows))
    lines.append(
        "Outcomes: "
        + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items(), key=lambda kv: -kv[1]))
    )
    lines += list(notes)
    return lines


def _index(summary: dict[str, Any]) -> dict[tuple[tuple[str, Any], ...], dict[str, Any]]:
    out = {}
    for cell in summary["cells"]:
        key = tuple(
            sorted(
                (k, v)
                for k, v in cell.items()
                if k not in {"n", "successes", "success_rate", "ci95"}
            )
        )
        out[key] = cell
    return out


def _get(index: dict[Any, dict[str, Any]], **factors: Any) -> dict[str, Any] | None:
    return index.get(tuple(sorted(factors.items())))


def _objects_table(summary: dict[str, Any], rows: list[BenchRow]) -> list[str]:
    index = _index(summary)
    lines = ["## Table I: success rate per object, without / with occlusion", ""]
    lines.append(
        "Cells: success rate % [95 % Wilson interval] (n). Avg SR pools the eight objects' "
        "episodes (equal n per object, so it equals the mean of the per-object rates). "
        '"w/ occ." alternates medium (even trials) and hard (odd trials) occlusion.'
    )
    for occ, title in (("none", "w/o occ."), ("occluded", "w/ occ.")):
        lines += ["", f"### {title}", ""]
        body = []
        for method in P.METHOD_MODES:
            cells = [
                _get(index, method=method, occlusion=occ, object=o) for o in PAPER_OBJECT_ORDER
            ]
            present = [c for c in cells if c]
            body.append(
                [
                    f"{method}, {SIM_LABEL}",
                    *(_rate_ci(c) for c in cells),
                    _rate_ci(_pooled(present)),
                ]
            )
            body.append(
                [f"{method}, {PAPER_LABEL}", *(_paper(x) for x in PAPER_OBJECTS[occ][method])]
            )
            stereo = [
                _get(index, method=method, geometry="mvs", occlusion=occ, object=o)
                for o in PAPER_OBJECT_ORDER
            ]
            if any(stereo):
                body.append(
                    [
                        f"{method}, {MVS_LABEL}",
                        *(_rate_ci(c) for c in stereo),
                        _rate_ci(_pooled([c for c in stereo if c])),
                    ]
                )
        lines += _md_table(["Method", *PAPER_OBJECT_ORDER, "Avg SR"], body)
    return lines + _footer(rows)


def _nbv_table(summary: dict[str, Any], rows: list[BenchRow]) -> list[str]:
    index = _index(summary)
    lines = ["## Table II: success rate vs NBV budget and occlusion level", ""]
    lines.append(
        "Cells: success rate % [95 % Wilson interval] (n), pooled over the eight targets "
        "(trial t uses target t mod 8). NBV 0 is GraspView SV."
    )
    lines.append("")
    body = []
    for budget, (letter, *paper) in PAPER_NBV.items():
        cells = [_get(index, nbv=budget, occlusion=lvl) for lvl in P.NBV_LEVELS]
        body.append([letter, str(budget), SIM_LABEL, *(_rate_ci(c) for c in cells)])
        body.append([letter, str(budget), PAPER_LABEL, *(_paper(x) for x in paper)])
        stereo = [_get(index, nbv=budget, geometry="mvs", occlusion=lvl) for lvl in P.NBV_LEVELS]
        if any(stereo):
            body.append([letter, str(budget), MVS_LABEL, *(_rate_ci(c) for c in stereo)])
    lines += _md_table(["Index", "NBVs", "Source", "Easy", "Medium", "Hard"], body)
    return lines + _footer(rows)


def _distance_table(summary: dict[str, Any], rows: list[BenchRow]) -> list[str]:
    index = _index(summary)
    lines = ["## Table III: success rate vs working distance", ""]
    lines.append(
        "Cells: success rate % [95 % Wilson interval] (n), no occlusion, pooled over the eight "
        "targets. RGB-D uses the D455-like depth sensor model; GraspView is MV with two NBVs."
    )
    lines.append("")
    body = []
    for method, paper in PAPER_DISTANCE.items():
        cells = [_get(index, method=method, distance_m=d) for d in P.DISTANCES_M]
        body.append([f"{method}, {SIM_LABEL}", *(_rate_ci(c) for c in cells)])
        body.append([f"{method}, {PAPER_LABEL}", *(_paper(x) for x in paper)])
    lines += _md_table(["Perception", "30 cm", "50 cm", "70 cm"], body)
    return lines + _footer(rows)


def _alignment_table(
    summary: dict[str, Any], metrics: list[dict[str, Any]], rows: list[BenchRow]
) -> list[str]:
    index = _index(summary)
    by_method = {m.get("method"): m for m in metrics}
    lines = ["## Table IV: effect of world-coordinate alignment on pose accuracy", ""]
    lines.append(
        "lambda: median recovered scale (sim: also its true value); rot / trans: medians over "
        "episodes of each episode's median frame-wise error between predicted and observed "
        "base-to-camera poses. MV, two NBVs, medium occlusion, pooled over the eight targets."
    )
    lines.append("")
    body = []
    for setting, paper in PAPER_ALIGNMENT.items():
        m = by_method.get(setting, {})
        cell = _get(index, method=setting, occlusion="medium")
        body.append(
            [
                f"{setting}, {SIM_LABEL}",
                _num(m.get("lambda_median"), ".3f"),
                _num(m.get("lambda_true_median"), ".3f"),
                _num(m.get("lambda_rel_error_median"), ".3f"),
                _num(m.get("rot_deg_median"), ".2f"),
                _num(m.get("trans_m_median"), ".3f"),
                _rate_ci(cell),
            ]
        )
        body.append(
            [
                f"{setting}, {PAPER_LABEL}",
                f"{paper[0]:.2f}",
                "–",
                "–",
                f"{paper[1]:.2f}",
                f"{paper[2]:.2f}",
                "–",
            ]
        )
    lines += _md_table(
        ["Setting", "lambda", "lambda true", "lambda rel. error", "rot (deg)", "trans (m)", "SR %"],
        body,
    )
    return lines + _footer(rows)


def _scorers_table(
    summary: dict[str, Any], metrics: list[dict[str, Any]], rows: list[BenchRow]
) -> list[str]:
    by_scorer = {m.get("scorer"): m for m in metrics}
    lines = ["## Scorers (beyond the paper): hard occlusion, MV with two NBVs", ""]
    lines.append(
        "Revealed visible fraction: the best true visible fraction of the target over the captured "
        "views (median over episodes); initial: the first view's. No paper numbers exist for this."
    )
    lines.append("")
    body = []
    for cell in summary["cells"]:
        m = by_scorer.get(cell.get("scorer"), {})
        body.append(
            [
                str(cell.get("scorer")),
                _rate_ci(cell),
                _num(m.get("initial_visible_fraction_median"), ".2f"),
                _num(m.get("revealed_visible_fraction_median"), ".2f"),
                _num(m.get("nbv_count_mean"), ".2f"),
            ]
        )
    lines += _md_table(
        ["Scorer", "SR %", "initial visible", "revealed visible", "NBVs (mean)"], body
    )
    return lines + _footer(rows)


def _ladder_table(
    summary: dict[str, Any], metrics: list[dict[str, Any]], rows: list[BenchRow]
) -> list[str]:
    index = _index(summary)
    by_cell = {
        (g[0].factors["rung"], g[0].factors["occlusion"]): g for g in group_rows("ladder", rows)
    }
    statuses = {(m["rung"], m["occlusion"]): m["statuses"] for m in metrics}
    lines = ["## Ladder: where success goes", ""]
    lines.append(
        "The same scenes (paired by trial: one target, seed and layout per trial, the eight "
        "targets in turn) through rungs of decreasing privilege. Success % [95 % Wilson "
        "interval] (n); "
        f"Δ: the rung minus the product's default ({P.DEFAULT_RUNG}), paired by scene, in points "
        "[95 % Newcombe interval]; then how the episodes that did not succeed ended."
    )
    for level in P.LADDER_LEVELS:
        lines += ["", f"### Occlusion: {level}", ""]
        body = []
        default_rows = by_cell.get((P.DEFAULT_RUNG, level), [])
        for rung in P.LADDER_RUNGS:
            cell = _get(index, rung=rung, occlusion=level)
            if cell is None:
                continue
            pairs = paired_outcomes(by_cell.get((rung, level), []), default_rows)
            diff, lo, hi = paired_difference_interval(*pairs)
            delta = (
                "–"
                if rung == P.DEFAULT_RUNG or math.isnan(diff)
                else f"{100 * diff:+.0f} [{100 * lo:+.0f}, {100 * hi:+.0f}]"
            )
            fails = {k: v for k, v in statuses.get((rung, level), {}).items() if k != "success"}
            ordered = sorted(fails.items(), key=lambda kv: -kv[1])
            failed = ", ".join(f"{k} {v}" for k, v in ordered)

            body.append([rung, _rate_ci(cell), delta, failed or "–"])
        lines += _md_table(["Rung", "Success", "Δ vs default", "Failures"], body)
    return lines + _footer(rows)


def _timing_table(protocol: str, rows: list[BenchRow]) -> list[str]:
    """Median ms per stage, per cell with the target pooled (the object rarely matters)."""
    groups: dict[tuple[tuple[str, Any], ...], list[BenchRow]] = {}
    for cell_rows in group_rows(protocol, rows):
        for row in cell_rows:
            key = tuple((k, v) for k, v in _factors(row).items() if k != "object")
            groups.setdefault(key, []).append(row)
    metrics = [(key, cell_metrics(g)) for key, g in groups.items()]
    stages: list[str] = ["scene_generation"]
    # the cell with the most stages gives the pipeline's order; others add what it lacks
    for _, m in sorted(metrics, key=lambda km: -len(km[1]["timings_ms_median"])):
        for stage in m["timings_ms_median"]:
            if stage not in stages:
                stages.append(stage)
    # total last; the rest in the pipeline's order of first appearance
    stages = [s for s in stages if s != "total"] + (["total"] if "total" in stages else [])
    if not any("scene_generation" in m["timings_ms_median"] for _, m in metrics):
        stages.remove("scene_generation")
    lines = ["", "### Per-stage timing (median ms per episode)", ""]
    body = []
    for key, m in metrics:
        body.append(
            [
                ", ".join(f"{k}={v}" for k, v in key) or "all",
                str(m["n"]),
                *(_num(m["timings_ms_median"].get(s), ".0f") for s in stages),
                _num(m["wall_s_median"], ".1f"),
                ", ".join(
                    f"{k} {v}" for k, v in sorted(m["statuses"].items(), key=lambda kv: -kv[1])
                ),
            ]
        )
    lines += _md_table(["Cell (targets pooled)", "n", *stages, "wall s", "outcomes"], body)
    lines.append("")
    lines.append(
        "Stage times are medians over the episodes (a stage absent from an episode is not "
        "counted as 0). In each episode the stages, other (time in no stage) and sim_truth (the "
        "simulator's visible-fraction measurement, no part of the method) add up to total; "
        "scene_generation comes before the episode and is not in total. "
        "wall s: the whole episode in its worker, scene generation included; "
        "workers share the machine's cores, so wall times depend on --workers."
    )
    return lines


# ------------------------------------------------------------------------------------------- plots


def _plot_lines(
    path: Path, series: dict[str, list[tuple[float, dict[str, Any]]]], xlabel: str, title: str,
    paper: dict[str, list[tuple[float, float]]] | None = None,
) -> Path:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    for i, (name, points) in enumerate(series.items()):
        colour = f"C{i}"
        # dodge the series sideways a little so overlapping interval bars stay readable
        all_x = [x for pts in series.values() for x, _ in pts] or [0.0, 1.0]
        dodge = 0.012 * (max(all_x) - min(all_x) or 1.0) * (i - (len(series) - 1) / 2)
        xs = [x + dodge for x, c in points]
        ys = [100 * c["success_rate"] for x, c in points]
        err = [
            [max(0.0, 100 * (c["success_rate"] - c["ci95"][0])) for x, c in points],
            [max(0.0, 100 * (c["ci95"][1] - c["success_rate"])) for x, c in points],
        ]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, color=colour, label=f"{name} (sim)")
        if paper and name in paper:
            px, py = zip(*paper[name], strict=True)
            ax.plot(
                px,
                py,
                linestyle="--",
                marker="x",
                color=colour,
                alpha=0.6,
                label=f"{name} ({PAPER_LABEL})",
            )
    ax.set_xticks(sorted({x for pts in series.values() for x, _ in pts}))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plot_objects(path: Path, summary: dict[str, Any]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    index = _index(summary)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), dpi=120, sharey=True)
    width = 0.8 / len(P.METHOD_MODES)
    x = np.arange(len(PAPER_OBJECT_ORDER))
    for ax, (occ, title) in zip(
        axes, (("none", "w/o occlusion"), ("occluded", "w/ occlusion")), strict=True
    ):
        for i, method in enumerate(P.METHOD_MODES):
            cells = [
                _get(index, method=method, occlusion=occ, object=o) for o in PAPER_OBJECT_ORDER
            ]
            rate = [100 * c["success_rate"] if c else 0.0 for c in cells]
            lo = [max(0.0, 100 * (c["success_rate"] - c["ci95"][0])) if c else 0.0 for c in cells]
            hi = [max(0.0, 100 * (c["ci95"][1] - c["success_rate"])) if c else 0.0 for c in cells]
            ax.bar(
                x + (i - 1) * width,
                rate,
                width,
                yerr=[lo, hi],
                capsize=2,
                error_kw={"ecolor": "0.55", "elinewidth": 0.8},
                label=f"{method} (sim, 95 % Wilson)",
                color=f"C{i}",
            )
            ax.scatter(
                x + (i - 1) * width,
                PAPER_OBJECTS[occ][method][:8],
                marker="D",
                s=14,
                color="crimson",
                zorder=3,
            )
        ax.set_xticks(x, PAPER_OBJECT_ORDER, rotation=30, fontsize=8)
        ax.set_title(f"{title} (red diamonds: {PAPER_LABEL})", fontsize=9)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success rate (%)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plots(protocol: str, summary: dict[str, Any], out: Path) -> list[Path]:
    cells = summary["cells"]
    if not cells:
        return []
    if protocol == "objects":
        return [_plot_objects(out / "objects.png", summary)]
    if protocol == "nbv":
        series = {
            lvl: [(c["nbv"], c) for c in cells if c["occlusion"] == lvl and c["n"]]
            for lvl in P.NBV_LEVELS
        }
        paper: dict[str, list[tuple[float, float]]] = {
            lvl: [(float(b), float(PAPER_NBV[b][1 + i])) for b in P.NBV_BUDGETS]
            for i, lvl in enumerate(P.NBV_LEVELS)
        }
        return [
            _plot_lines(
                out / "nbv.png",
                series,
                "NBV budget",
                "Success vs NBV budget per occlusion level",
                paper,
            )
        ]
    if protocol == "distance":
        series = {
            m: [(100 * c["distance_m"], c) for c in cells if c["method"] == m and c["n"]]
            for m in P.DISTANCE_METHODS
        }
        paper = {
            m: [(100 * d, v[i]) for i, d in enumerate(P.DISTANCES_M)]
            for m, v in PAPER_DISTANCE.items()
        }
        return [
            _plot_lines(
                out / "distance.png",
                series,
                "camera distance (cm)",
                "Success vs working distance",
                paper,
            )
        ]
    return []


# ------------------------------------------------------------------------------------------ driver


def report_protocol(
    protocol: str, out: Path, rows: list[dict[str, Any]] | None = None
) -> list[Path]:
    """Write summary.json, metrics.json, tables.md and plots of ``protocol`` from ``out``'s rows
    (``rows``: ``episodes.jsonl`` rows, read from ``out`` when not given)."""
    if protocol == P.CLEAR:
        from graspview.bench.clear import report_clear

        return report_clear(out, rows)
    out = Path(out)
    records = bench_rows(read_rows(out / EPISODES_FILE) if rows is None else rows, protocol)
    summary = summarize(protocol, records)
    metrics = [cell_metrics(g) for g in group_rows(protocol, records)]
    (out / "summary.json").write_text(json.dumps(finite_json(summary), indent=2))
    (out / "metrics.json").write_text(
        json.dumps(finite_json({"protocol": protocol, "cells": metrics}), indent=2)
    )
    (out / "tables.md").write_text(_tables_md(protocol, summary, metrics, records))
    written = [out / "summary.json", out / "metrics.json", out / "tables.md"]
    return written + _plots(protocol, summary, out)


def _tables_md(
    protocol: str, summary: dict[str, Any], metrics: list[dict[str, Any]], rows: list[BenchRow]
) -> str:
    """``tables.md`` of an episode protocol: the paper's table beside ours, then the timings."""
    tables = {
        "objects": lambda: _objects_table(summary, rows),
        "nbv": lambda: _nbv_table(summary, rows),
        "distance": lambda: _distance_table(summary, rows),
        "alignment": lambda: _alignment_table(summary, metrics, rows),
        "scorers": lambda: _scorers_table(summary, metrics, rows),
        "ladder": lambda: _ladder_table(summary, metrics, rows),
    }

    lines = [f"# graspview bench {protocol}", ""]
    lines += [
        f'Simulation results, {len(rows)} episodes. Numbers labelled "{PAPER_LABEL}" are copied '
        "from the paper's tables (a Kinova Gen3 with VGGT, GraspNet and a VLM); ours come from the "
        "backends listed under each table, so the two are comparable in shape, not in value.",
        "",
    ]
    lines += tables[protocol]() if protocol in tables else []
    if rows:
        lines += _timing_table(protocol, rows)
    return "\n".join(lines) + "\n"
