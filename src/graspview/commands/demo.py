"""``graspview demo``: the main job, one simulated episode end to end; writes ``result.json``,
``report.html`` (and ``episode.rrd`` with the viz extra). The episode is :mod:`graspview.demo`."""

from __future__ import annotations

import json
import time
from pathlib import Path

from graspview.demo import DemoOptions, check_options, run_episode
from graspview.episode import EpisodeStatus
from graspview.errors import UsageError

#: Everything ``demo_command`` writes into ``--out`` (one run's set; see graspview.outputs).
DEMO_OUTPUTS: tuple[str, ...] = ("result.json", "report.html", "episode.rrd")


def demo_command(options: DemoOptions, out: Path, *, quiet: bool = False) -> int:
    """Run the demo, write ``result.json`` and ``report.html`` (and ``episode.rrd`` with viz)."""
    from rich.console import Console

    console = Console(stderr=True, quiet=quiet)
    t0 = time.perf_counter()

    def progress(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - t0:6.1f}s[/dim] {message}")

    from graspview.outputs import StagedOutput, check_output_dir

    # Everything is checked before anything runs or is created (nothing is left on a bad option).
    out = Path(out)
    record = None if options.record_dir is None else Path(options.record_dir)
    check_output_dir(out, protected=[(record, "recording folder --record")])
    if record is not None:
        if record.resolve() == out.resolve():
            raise UsageError("the recording folder --record must differ from the output folder")
        from graspview.recording.format import check_recording_dir

        check_recording_dir(record)
    check_options(options)
    result, artifacts = run_episode(options, progress=progress)
    staged = StagedOutput(out, DEMO_OUTPUTS)
    with staged as stage:
        (stage / "result.json").write_text(json.dumps(result.to_dict(), indent=2))
        from graspview.report import write_report

        write_report(result, artifacts, stage)
        try:
            from graspview.report import write_rerun

            write_rerun(result, artifacts, stage / "episode.rrd")
        except ImportError:
            pass  # the viz extra is optional; the HTML report is complete without it
        written = staged.commit()
    if record is not None:
        written.append(record / "manifest.json")
    colour = "green" if result.success else "red"
    console.print(
        f"[{colour}]{result.status.value}[/{colour}]: {result.reason}\n"
        f"backends: {', '.join(f'{k}={v}' for k, v in sorted(result.backends.items()))}\n"
        f"NBVs: {result.nbv_count}, lambda: {_fmt(result.scale)} (true {_fmt(result.scale_true)})\n"
        f"time: {result.time_summary(time.perf_counter() - t0)}\n"
        + "\n".join(f"wrote {p}" for p in written)
    )
    return 0 if result.status is not EpisodeStatus.ERROR else 1


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"
