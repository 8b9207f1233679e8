"""Checks at the episode's stage boundaries, and the failure that ends an episode with a status.

Whatever a backend or the robot hands on is checked here before the next stage uses it; the
last check before any motion (:func:`checked_view_target`) refuses a view the feasibility check
rejected. :class:`EpisodeFailure` carries the status and the human reason into the result.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.episode import EpisodeStatus
from graspview.errors import GraspViewError
from graspview.robots.base import Observation


class EpisodeFailure(GraspViewError):
    """Raised inside an episode to end it with a status; caught by
    :meth:`graspview.pipeline.GraspView.run`."""

    def __init__(self, status: EpisodeStatus, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


class SparseTargetFailure(EpisodeFailure):
    """The reconstruction holds too little of the target to plan on. Another view may reveal it:
    in ``mv`` mode with budget left the episode looks again (a rough target location stands in)
    and this becomes the episode's status only when no view can be taken or none helps."""


def reason_summary(reasons: Sequence[str]) -> str:
    """Refusal reasons counted by kind, most common first (``unreachable: 5, collision: 2``)."""
    counts = Counter(r.split(":")[0] for r in reasons)
    return ", ".join(f"{k}: {v}" for k, v in counts.most_common())


def attempt_summary(attempts: Sequence[Any]) -> str:
    """Grasp attempts counted by outcome (``slipped x2, collision x1``)."""
    counts = Counter(a.reason.value for a in attempts)
    return ", ".join(f"{k} x{v}" for k, v in counts.most_common()) or "no attempt"


# --- checks at the stage boundaries ---------------------------------------------------------------
#: Stage (as timed) -> the status an exception leaving it ends the episode with, and the backend.
STAGE_FAILURES: dict[str, tuple[EpisodeStatus, str]] = {
    "reconstruction": (EpisodeStatus.RECONSTRUCTION_FAILED, "geometry"),
    "grounding": (EpisodeStatus.SEGMENTATION_FAILED, "grounding"),
    "segmentation": (EpisodeStatus.SEGMENTATION_FAILED, "segmentation"),
    "render_score": (EpisodeStatus.SCORING_FAILED, "scorer"),
    "regrasp_score": (EpisodeStatus.SCORING_FAILED, "scorer"),
    "plan": (EpisodeStatus.PLANNING_FAILED, "planner"),
    "postprocess": (EpisodeStatus.PLANNING_FAILED, "planner"),
}


def failed_stage(
    exc: BaseException, stage_errors: Sequence[tuple[BaseException, str]]
) -> str | None:
    """The innermost timed stage ``exc`` (or an exception it was raised from) left, if any."""
    chain: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and e not in chain:
        chain.append(e)
        e = e.__cause__ or e.__context__
    for candidate in chain:
        for err, stage in stage_errors:  # innermost first: appended as the exception unwinds
            if err is candidate:
                return stage
    return None


def check_observation(obs: Observation) -> None:
    """Refuse a capture whose image, intrinsics or pose cannot be used (a robot or camera fault:
    a NaN pose would place every point at NaN and every motion nowhere)."""
    from graspview.geometry.se3 import is_rigid
    from graspview.perception.base import check_image

    check_image(obs.rgb, "the captured image")
    K = np.asarray(obs.K, dtype=np.float64)
    T = np.asarray(obs.T_base_cam, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise EpisodeFailure(
            EpisodeStatus.INVALID_INPUT, f"the robot's camera intrinsics are not a finite 3x3: {K}"
        )
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not is_rigid(T, tol=1e-5):
        raise EpisodeFailure(
            EpisodeStatus.INVALID_INPUT,
            f"the robot reported a camera pose that is not a finite rigid transform: {T.tolist()}",
        )


def check_mask(mask: Any, hw: tuple[int, int], backend: str) -> None:
    """:func:`graspview.perception.base.check_mask`, ending the episode as segmentation_failed."""
    from graspview.perception.base import MaskOutputError
    from graspview.perception.base import check_mask as check_mask_output

    try:
        check_mask_output(mask, hw, backend)
    except MaskOutputError as exc:
        raise EpisodeFailure(EpisodeStatus.SEGMENTATION_FAILED, str(exc)) from exc


def checked_view_target(
    candidates: NDArray[np.float64],
    feasible: NDArray[np.bool_],
    combined: NDArray[np.float64],
    index: int,
) -> NDArray[np.float64]:
    """The pose of the chosen NBV candidate, after checking that the feasibility mask accepted it
    and its score is finite. The last check before a motion command: whatever chose ``index``,
    no motion is ever built from a view the feasibility check rejected."""
    i = int(index)
    if not (0 <= i < len(candidates)) or not bool(feasible[i]):
        raise EpisodeFailure(
            EpisodeStatus.ERROR,
            f"internal error: candidate {i} was chosen although the feasibility check rejected "
            "it; no motion was commanded",
        )
    if not np.isfinite(combined[i]):
        raise EpisodeFailure(
            EpisodeStatus.SCORING_FAILED,
            f"candidate {i} was chosen with a non-finite score ({combined[i]}); no motion was "
            "commanded",
        )
    T = np.asarray(candidates[i], dtype=np.float64)
    if not np.all(np.isfinite(T)):
        raise EpisodeFailure(
            EpisodeStatus.ERROR, f"internal error: candidate {i}'s pose is not finite; no motion"
        )
    return T
