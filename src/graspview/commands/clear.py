"""``graspview clear``: clear a simulated cluttered table and write its result and report (the
rounds themselves are :mod:`graspview.clear`)."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

from graspview.clear import (
    CLEARED,
    ClearOptions,
    artifact_writer,
    make_chooser,
    parse_clear_query,
    run_clear,
)

#: ``graspview clear``'s options that set each round's episode, and the episode flag each one sets
#: (:data:`graspview.demo.DEMO_FLAGS`); tests/test_cli_config.py checks them against the tree.
CLEAR_CLI_FLAGS: dict[str, str] = {
    "mode": "mode",
    "nbv": "nbv",
    "geometry": "geometry",
    "geometry_noise": "geometry_noise",
    "grounding": "grounding",
    "segmentation": "segmentation",
    "scorer": "scorer",
    "planner": "planner",
    "fusion": "fusion",
    "robot_checks": "robot_checks",
}


def clear_command(
    options: ClearOptions, out: Path, *, quiet: bool = False, fresh: bool = False
) -> int:
    """Run ``options``, write ``result.json``, ``report.html``, ``rounds/NN/`` (each round's
    episode report and images) and the checkpoint ``rounds.jsonl`` to ``out``. Re-running with
    the same ``out`` resumes from the last finished round (``fresh``: start over)."""
    from rich.console import Console

    from graspview.report.clear import write_clear_report

    console = Console(stderr=True, quiet=quiet)
    t0 = time.perf_counter()

    def progress(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - t0:6.1f}s[/dim] {message}")

    from graspview.outputs import check_output_dir

    # Everything is checked before the output folder is created (a bad query leaves nothing).
    out = check_output_dir(out)
    parse_clear_query(options.query)
    make_chooser(options.episode.pipeline.backends.segmentation)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "rounds.jsonl"
    if fresh:
        checkpoint.unlink(missing_ok=True)
        shutil.rmtree(out / "rounds", ignore_errors=True)
    result = run_clear(
        options, checkpoint=checkpoint, on_artifacts=artifact_writer(out), progress=progress
    )
    record = result.to_dict()
    (out / "result.json").write_text(json.dumps(record, indent=2))
    page = write_clear_report(record, out)
    colour = "green" if result.stopped == CLEARED else "yellow"
    console.print(
        f"[{colour}]{result.stopped}[/{colour}]: {record['reason']}\n"
        f"rounds {result.attempts}, successes {result.successes}: GSR {_pct(result.gsr)}, "
        f"DR {_pct(result.dr)} ({len(result.removed_matching)} of {len(result.matching)} removed"
        + (f", {len(result.knocked_off)} knocked off" if result.knocked_off else "")
        + ")\n"
        f"target choice: {result.chooser}\n"
        f"backends: {', '.join(f'{k}={v}' for k, v in sorted(result.backends.items()))}\n"
        f"round time: median {_secs(record['round_s_median'])}, max {_secs(record['round_s_max'])}"
        f"; run {result.wall_s:.1f} s\n"
        f"wrote {out / 'result.json'}\nwrote {page}"
    )
    return 1 if result.crashed else 0


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.0f} %"


def _secs(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f} s"
