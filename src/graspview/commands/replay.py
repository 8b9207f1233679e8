"""``graspview replay DIR``: the command's part of a replay, what a user reads and gets back.

The replay itself is :func:`graspview.recording.replay.replay_episode`; this room turns its
outcome into the three output files, the printed summary and the exit code, and a recording that
cannot be replayed into one red line.
"""

from __future__ import annotations

import json
from pathlib import Path

from graspview.errors import GraspViewError
from graspview.recording.compare import summary_text
from graspview.recording.replay import replay_episode

#: Everything :func:`replay_command` writes into ``--out``.
REPLAY_OUTPUTS: tuple[str, ...] = ("result.json", "replay_report.json", "summary.txt")


def replay_command(
    recording: Path,
    out: Path,
    *,
    geometry: str | None = None,
    scorer: str | None = None,
    segmentation: str | None = None,
    grounding: str | None = None,
    planner: str | None = None,
    quiet: bool = False,
) -> int:
    """``graspview replay DIR``: writes OUT/result.json, replay_report.json and summary.txt.

    Exit code 0 when the replay ran (whatever changed), 2 when the recording cannot be read, a
    backend is unavailable or ``out`` cannot be used (the recording itself, or inside it: a replay
    never writes into the recording it reads), 1 when the replayed episode ended in an unexpected
    error. The three files are written together or not at all.
    """
    from rich.console import Console

    from graspview.episode import EpisodeStatus
    from graspview.outputs import StagedOutput, check_output_dir

    console = Console(stderr=True, quiet=quiet)
    try:
        check_output_dir(out, protected=[(Path(recording), "recording")])
        outcome = replay_episode(
            recording,
            geometry=geometry,
            scorer=scorer,
            segmentation=segmentation,
            grounding=grounding,
            planner=planner,
            progress=lambda message: console.print(f"[dim]{message}[/dim]"),
        )
    except (GraspViewError, ImportError, ValueError) as exc:
        from rich.markup import escape

        hint = ""
        if isinstance(exc, ImportError):
            hint = (
                "\n(a recorded backend is not installed here: --geometry/--grounding/"
                "--segmentation recorded serve the recorded outputs instead)"
            )
        Console(stderr=True).print(
            f"[red]cannot replay {escape(str(recording))}[/red]: {escape(str(exc))}{hint}"
        )
        return 2
    out = Path(out)
    text = summary_text(outcome.report)
    staged = StagedOutput(out, REPLAY_OUTPUTS)
    with staged as stage:
        (stage / "result.json").write_text(json.dumps(outcome.result.to_dict(), indent=2))
        (stage / "replay_report.json").write_text(json.dumps(outcome.report, indent=2))
        (stage / "summary.txt").write_text(text + "\n")
        staged.commit()
    if not quiet:
        print(text)
    return 1 if outcome.result.status is EpisodeStatus.ERROR else 0
