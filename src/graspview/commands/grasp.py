"""``graspview grasp``, the command: check ``--out``, load the capture, run
:func:`graspview.capture.grasp.grasp_from_capture`, write its outputs, say what came of it and
return the exit code.

The library procedure below it (:mod:`graspview.capture.grasp`) neither prints nor knows exit
codes; this module is the only place that does both for the grasp command.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from graspview.capture.grasp import GRASP_OUTPUTS, grasp_from_capture, write_outputs
from graspview.capture.io import load_capture
from graspview.capture.result import CaptureGraspConfig, CaptureGraspResult

__all__ = ["EXIT_BAD_INPUT", "EXIT_NO_GRASP", "EXIT_OK", "grasp_command"]

#: Exit codes of :func:`grasp_command` (the boundary adds 3 for an internal error).
EXIT_OK, EXIT_NO_GRASP, EXIT_BAD_INPUT = 0, 1, 2


def grasp_command(
    rgb: list[Path],
    depth: Path | None,
    depth_scale: float,
    intrinsics: Path | None,
    poses: Path | None,
    prompt_box: Sequence[float] | None,
    prompt_point: Sequence[float] | None,
    query: str | None,
    segmenter: str,
    planner: str,
    geometry: str,
    workspace_mask: Path | None,
    force: bool,
    out: Path,
    *,
    grounder: str | None = None,
    backend_options: dict[str, dict[str, Any]] | None = None,
    quiet: bool = False,
    config: CaptureGraspConfig | None = None,
) -> int:
    """The body of ``graspview grasp``; returns the exit code.

    0: grasps found and written; 1: inputs fine but no collision-free grasp (outputs written with
    the reason), or a backend returned malformed output (nothing written); 2: bad input, or an
    unusable ``--out`` (the message, naming the file, goes to stderr; nothing written). Anything
    else reaches the CLI's boundary (exit 3, the traceback in a log file).
    """
    from graspview.errors import GraspViewError
    from graspview.outputs import check_not_overwriting, check_output_dir

    def say(message: str) -> None:
        if not quiet:
            print(message, file=sys.stderr)

    try:
        inputs = [*rgb, depth, intrinsics, poses, workspace_mask]
        check_output_dir(out)
        check_not_overwriting(out, GRASP_OUTPUTS, [p for p in inputs if p is not None])
        capture = load_capture(
            rgb,
            intrinsics=intrinsics,
            depth=depth,
            depth_scale=depth_scale,
            poses=poses,
            workspace_mask=workspace_mask,
            force=force,
        )
        result = grasp_from_capture(
            capture,
            prompt_box=prompt_box,
            prompt_point=prompt_point,
            query=query,
            segmenter=segmenter,
            planner=planner,
            geometry=geometry,
            grounder=grounder,
            backend_options=backend_options,
            config=config,
        )
    except GraspViewError as exc:  # bad input, a missing extra, a backend's malformed output
        say(f"error: {exc}")
        return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
    try:
        paths = write_outputs(result, out)
    except (GraspViewError, OSError) as exc:  # a full disk, --out removed meanwhile
        say(f"error: nothing written to {out}: {exc}")
        return EXIT_BAD_INPUT
    say(_outcome(result))
    say(f"wrote {', '.join(str(p) for p in paths.values())}")
    return EXIT_OK if result.ok else EXIT_NO_GRASP


def _outcome(result: CaptureGraspResult) -> str:
    """The line that says what the run found: the best grasp, or why there is none."""
    if not result.ok:
        return f"no grasp: {result.reason}"
    best = result.grasps_cam[0]
    t = best.translations[0]
    return (
        f"{len(result.grasps_cam)} grasps on {len(result.object_points_cam)} object points; "
        f"best: score {best.scores[0]:.3f}, width {best.widths[0] * 1000:.0f} mm, "
        f"at ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) m in the camera frame; "
        f"{result.timings_ms['total']:.0f} ms"
    )
