"""``graspview demo``: the main job, one simulated episode end to end; writes ``result.json``,
``report.html`` (and ``episode.rrd`` with the viz extra). The episode is :mod:`graspview.demo`."""

from __future__ import annotations

import json
import time
from pathlib import Path

from graspview.demo import DemoConfig, check_options, load_demo_config, run_episode, with_flags
from graspview.episode import EpisodeStatus
from graspview.errors import UsageError
from graspview.pipeline import config_to_dict, shareable

#: Everything ``demo_command`` writes into ``--out`` (one run's set; see graspview.outputs).
DEMO_OUTPUTS: tuple[str, ...] = ("result.json", "report.html", "episode.rrd")

#: ``graspview demo``'s options that set the episode, and the episode flag each one sets
#: (:data:`graspview.demo.DEMO_FLAGS` says where that lives in the tree). tests/test_cli_config.py
#: checks every option is here or is one of the command's own (out, record, quiet, config), and
#: that each default is the tree's.
DEMO_CLI_FLAGS: dict[str, str] = {
    "query": "query",
    "mode": "mode",
    "nbv": "nbv",
    "occlusion": "occlusion",
    "distance": "distance_m",
    "seed": "seed",
    "geometry": "geometry",
    "grounding": "grounding",
    "segmentation": "segmentation",
    "scorer": "scorer",
    "planner": "planner",
    "scale": "scale",
    "fusion": "fusion",
    "refine": "fusion_refine",
    "robot_checks": "robot_checks",
}


def demo_config_from_cli(
    values: dict[str, object], given: set[str], config_file: Path | None
) -> DemoConfig:
    """The episode the command line asks for: every option's value, or with ``--config``, that
    file's tree with only the options ``given`` on the command line set over it."""
    base = DemoConfig() if config_file is None else load_demo_config(config_file)
    chosen = values if config_file is None else {k: v for k, v in values.items() if k in given}
    return with_flags(base, **{DEMO_CLI_FLAGS[k]: v for k, v in chosen.items()})


def demo_command(
    config: DemoConfig, out: Path, *, quiet: bool = False, record_dir: Path | None = None
) -> int:
    """Run the demo, write ``result.json`` (with the ``config`` that produced it) and
    ``report.html`` (and ``episode.rrd`` with viz); ``record_dir``: also record the episode."""
    from rich.console import Console

    console = Console(stderr=True, quiet=quiet)
    t0 = time.perf_counter()

    def progress(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - t0:6.1f}s[/dim] {message}")

    from graspview.outputs import StagedOutput, check_output_dir

    # Everything is checked before anything runs or is created (nothing is left on a bad option).
    out = Path(out)
    record = None if record_dir is None else Path(record_dir)
    check_output_dir(out, protected=[(record, "recording folder --record")])
    if record is not None:
        if record.resolve() == out.resolve():
            raise UsageError("the recording folder --record must differ from the output folder")
        from graspview.recording.format import check_recording_dir

        check_recording_dir(record)
    check_options(config)
    result, artifacts = run_episode(config, progress=progress, record_dir=record)
    staged = StagedOutput(out, DEMO_OUTPUTS)
    with staged as stage:
        record_json = {**result.to_dict(), "config": shareable(config_to_dict(config))}
        (stage / "result.json").write_text(json.dumps(record_json, indent=2))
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
