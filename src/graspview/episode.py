"""What one episode returns: a JSON-serialisable result, and the images and clouds a report shows.

``EpisodeResult`` is the record (``result.json``); ``EpisodeArtifacts`` holds arrays for the report
and recordings and is never serialised into ``result.json``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray


class EpisodeStatus(str, enum.Enum):
    SUCCESS = "success"
    GRASP_FAILED = "grasp_failed"  # grasps were executed and none held the target
    TARGET_NOT_FOUND = "target_not_found"
    NO_FEASIBLE_VIEW = "no_feasible_view"  # no NBV candidate passed IK / limits / collision
    NO_GRASP = "no_grasp"  # the planner found no collision-free grasp
    NO_FEASIBLE_GRASP = "no_feasible_grasp"  # grasps exist but none passed IK / collision checks
    NO_VALID_DEPTH = "no_valid_depth"  # RGB-D baseline: the sensor returned (almost) no depth
    # The geometry backend refused, raised, or returned malformed / non-finite geometry.
    RECONSTRUCTION_FAILED = "reconstruction_failed"
    SCALE_FAILED = "scale_failed"  # metric alignment undefined (no motion, no table plane)
    # The grounding or segmentation backend raised or returned a malformed mask (wrong size).
    SEGMENTATION_FAILED = "segmentation_failed"
    # The view scorer raised or returned malformed scores (wrong count, NaN or infinite).
    SCORING_FAILED = "scoring_failed"
    # The grasp planner (or post-processing of its grasps) raised or returned malformed grasps.
    PLANNING_FAILED = "planning_failed"
    INVALID_INPUT = "invalid_input"  # the query, or the robot's own data (NaN pose, bad image)
    ERROR = "error"  # an unexpected exception (a bug), caught at the episode boundary


@dataclass(frozen=True)
class CandidateRecord:
    """One NBV candidate: pose, feasibility and scores (scores are NaN when infeasible)."""

    T_base_cam: list[list[float]]
    feasible: bool
    reason: str
    s_vis: float = math.nan
    s_grasp: float = math.nan
    s_occl: float = math.nan
    score: float = math.nan
    true_visible_fraction: float | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CandidateRecord:
        """The record from its ``to_dict`` form (a null score, written for NaN, is NaN again)."""
        return cls(
            T_base_cam=d["T_base_cam"],
            feasible=bool(d["feasible"]),
            reason=str(d["reason"]),
            s_vis=_float(d.get("s_vis")),
            s_grasp=_float(d.get("s_grasp")),
            s_occl=_float(d.get("s_occl")),
            score=_float(d.get("score")),
            true_visible_fraction=d.get("true_visible_fraction"),
        )


@dataclass(frozen=True)
class NBVStep:
    step: int
    candidates: tuple[CandidateRecord, ...]
    chosen: int | None  # index into candidates, None when nothing was feasible

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NBVStep:
        """The step from its ``to_dict`` form."""
        return cls(
            step=int(d["step"]),
            candidates=tuple(CandidateRecord.from_dict(c) for c in d.get("candidates") or ()),
            chosen=d.get("chosen"),
        )


@dataclass(frozen=True)
class ViewRecord:
    """A captured view; ``role`` is ``initial``, ``nbv`` or ``stereo`` (small-baseline partner)."""

    index: int
    role: str
    T_base_cam: list[list[float]]
    true_visible_fraction: float | None = None
    mask_area_px: int | None = None
    regrasp_score: float | None = None  # S' used to choose the grasp view

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ViewRecord:
        """The view from its ``to_dict`` form."""
        return cls(
            index=int(d["index"]),
            role=str(d["role"]),
            T_base_cam=d["T_base_cam"],
            true_visible_fraction=d.get("true_visible_fraction"),
            mask_area_px=d.get("mask_area_px"),
            regrasp_score=d.get("regrasp_score"),
        )


@dataclass(frozen=True)
class AttemptRecord:
    """One grasp tried. ``rank`` counts from 0: the grasp's place in the planner's ranking, best
    first (grasps are tried in that order; a second plan after a re-entered NBV continues the
    count). It stays 0-based in ``result.json`` and recordings; text for people (reasons, reports)
    numbers grasps from 1: :func:`ranked_grasp` gives "the 1st ranked grasp" for rank 0."""

    rank: int
    score: float
    width_m: float
    T_base_tcp: list[list[float]]
    status: str  # ok, ik_failed, collision, empty_grasp, slipped, ...
    reason: str

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AttemptRecord:
        """The attempt from its ``to_dict`` form (a null score or width, written for NaN, is NaN
        again)."""
        return cls(
            rank=int(d["rank"]),
            score=_float(d.get("score")),
            width_m=_float(d.get("width_m")),
            T_base_tcp=d["T_base_tcp"],
            status=str(d["status"]),
            reason=str(d["reason"]),
        )


@dataclass(frozen=True)
class EpisodeResult:
    """The episode record. ``to_dict()`` gives ``result.json``."""

    status: EpisodeStatus
    reason: str
    query: str
    mode: str
    backends: dict[str, str]
    nbv_count: int = 0
    views: tuple[ViewRecord, ...] = ()
    nbv_steps: tuple[NBVStep, ...] = ()
    grasp_view: int | None = None
    scale: float | None = None  # lambda: model units -> metres
    scale_source: str = ""  # motion, table_plane, fixed, metric
    scale_true: float | None = None  # sim only: the true lambda
    pose_errors: dict[str, float] = field(default_factory=dict)
    # How the views were fused (graspview.alignment.view_fusion.SceneFusion.summary): mode, per
    # view the model-vs-kinematic pose disagreement, refinement and whether it was flagged/used.
    fusion: dict[str, Any] = field(default_factory=dict)
    chosen_grasp: AttemptRecord | None = None
    attempts: tuple[AttemptRecord, ...] = ()
    object_points: int = 0
    # Milliseconds per stage, exclusive (graspview.timing): the stages, "other" (time in no stage)
    # and "total" (the episode's wall time), stages + other = total. Scene generation comes
    # before the episode and is not in it: it is the scene record's generation_s.
    timings_ms: dict[str, float] = field(default_factory=dict)
    scene: dict[str, Any] = field(default_factory=dict)  # sim: target, occlusion, seed, ...
    seed: int | None = None
    # The weights of the view scores: "S" chooses the next-best views, "S'" the grasp view
    # (S = w_vis s_vis + w_grasp s_grasp - w_occl s_occl, the paper's eq. for S(p)).
    score_weights: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status is EpisodeStatus.SUCCESS

    @property
    def scale_error(self) -> float | None:
        if self.scale is None or self.scale_true is None or self.scale_true == 0:
            return None
        return abs(self.scale - self.scale_true) / abs(self.scale_true)

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(
            {
                "status": self.status.value,
                "success": self.success,
                "reason": self.reason,
                "query": self.query,
                "mode": self.mode,
                "backends": self.backends,
                "nbv_count": self.nbv_count,
                "views": self.views,
                "nbv_steps": self.nbv_steps,
                "grasp_view": self.grasp_view,
                "lambda": self.scale,
                "lambda_source": self.scale_source,
                "lambda_true": self.scale_true,
                "lambda_rel_error": self.scale_error,
                "pose_errors": self.pose_errors,
                "fusion": self.fusion,
                "chosen_grasp": self.chosen_grasp,
                "attempts": self.attempts,
                "object_points": self.object_points,
                "timings_ms": self.timings_ms,
                "scene": self.scene,
                "seed": self.seed,
                "score_weights": self.score_weights,
            }
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeResult:
        """The record back from :meth:`to_dict`'s dict (``result.json``, a bench row's
        ``result``): ``from_dict(r.to_dict()).to_dict() == r.to_dict()``.

        The derived keys (``success``, ``lambda_rel_error``) are recomputed from the fields, not
        read. Keys that older records lack take the field's default.
        """
        grasp = d.get("chosen_grasp")
        return cls(
            status=EpisodeStatus(d["status"]),
            reason=str(d["reason"]),
            query=str(d["query"]),
            mode=str(d["mode"]),
            backends=dict(d["backends"]),
            nbv_count=int(d.get("nbv_count") or 0),
            views=tuple(ViewRecord.from_dict(v) for v in d.get("views") or ()),
            nbv_steps=tuple(NBVStep.from_dict(n) for n in d.get("nbv_steps") or ()),
            grasp_view=d.get("grasp_view"),
            scale=d.get("lambda"),
            scale_source=str(d.get("lambda_source") or ""),
            scale_true=d.get("lambda_true"),
            pose_errors=dict(d.get("pose_errors") or {}),
            fusion=dict(d.get("fusion") or {}),
            chosen_grasp=None if grasp is None else AttemptRecord.from_dict(grasp),
            attempts=tuple(AttemptRecord.from_dict(a) for a in d.get("attempts") or ()),
            object_points=int(d.get("object_points") or 0),
            timings_ms=dict(d.get("timings_ms") or {}),
            scene=dict(d.get("scene") or {}),
            seed=d.get("seed"),
            score_weights=dict(d.get("score_weights") or {}),
        )

    @property
    def scene_generation_s(self) -> float | None:
        """Seconds the simulator took to generate the scene, before the episode (sim only)."""
        value = self.scene.get("generation_s") if isinstance(self.scene, dict) else None
        if value is None and "scene_generation" in self.timings_ms:  # records before 2026-12-16
            value = float(self.timings_ms["scene_generation"]) / 1e3
        try:
            f = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return None
        return f if math.isfinite(f) else None

    def time_summary(self, wall_s: float | None = None) -> str:
        """One line for a terminal: the episode's total (the one in result.json and the report),
        scene generation apart from it, and the process's wall time when given."""
        total = self.timings_ms.get("total")
        parts = [
            "episode n/a"
            if total is None
            else f"episode {float(total) / 1e3:.1f} s (the total in result.json and the report)"
        ]
        generation = self.scene_generation_s
        if generation is not None:
            parts.append(f"scene generation {generation:.1f} s before it")
        if wall_s is not None:
            parts.append(f"{wall_s:.1f} s wall clock with start-up and writing the outputs")
        return ", ".join(parts)


def ordinal(n: int) -> str:
    """1 -> "1st", 2 -> "2nd", 11 -> "11th", 23 -> "23rd"."""
    n = int(n)
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def ranked_grasp(rank: int) -> str:
    """Plain words for a 0-based grasp rank: 0 -> "the 1st ranked grasp"."""
    return f"the {ordinal(int(rank) + 1)} ranked grasp"


def _float(value: Any) -> float:
    """A float field read back from JSON: null (written for NaN) is NaN."""
    return math.nan if value is None else float(value)


def _jsonable(value: Any) -> Any:
    """Dataclasses, enums, numpy scalars/arrays and NaN (-> None) to plain JSON values."""
    import dataclasses

    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return None if not math.isfinite(f) else f
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


@dataclass(frozen=True)
class CandidateImage:
    """A candidate's rendering for the report, with its scores (NaN when infeasible)."""

    rgb: NDArray[np.uint8]
    feasible: bool
    score: float
    s_vis: float
    s_grasp: float
    s_occl: float
    chosen: bool


@dataclass(frozen=True)
class EpisodeArtifacts:
    """Arrays an episode produced, for the report and recordings (not part of result.json).

    captured_rgb[i] / captured_masks[i]: each captured view and its target mask (image size).
    candidate_images[step]: the renderings of NBV step ``step``. fused_points_base / fused_colors:
    the fused scene cloud (N,3) metres / (N,3) uint8; object_points_base: the target cloud.
    grasp_overlay: the grasp view with the chosen grasp drawn, when a grasp was planned.
    """

    captured_rgb: tuple[NDArray[np.uint8], ...] = ()
    captured_masks: tuple[NDArray[np.bool_], ...] = ()
    candidate_images: tuple[tuple[CandidateImage, ...], ...] = ()
    fused_points_base: NDArray[np.float64] | None = None
    fused_colors: NDArray[np.uint8] | None = None
    object_points_base: NDArray[np.float64] | None = None
    grasp_overlay: NDArray[np.uint8] | None = None
    grasp_T_base_tcp: NDArray[np.float64] | None = None
    K: NDArray[np.float64] | None = None
    T_base_cam: tuple[NDArray[np.float64], ...] = ()
    grasp_view: int | None = None  # index into the captured views of the grasp view
    grasp_width_m: float | None = None
