"""One episode's state and stages: capture, ground and segment, reconstruct and fuse, the NBV
loop, the grasp view, planning and execution (the paper's METHOD; see :mod:`graspview.pipeline`).

The maths lives below (alignment, pointcloud, active, grasping); this module orders the stages,
times them, records what happened and turns every failure into a status.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol, TypeGuard

import numpy as np
from numpy.typing import NDArray

from graspview.active.candidates import conical_candidates
from graspview.active.nbv import NoFeasibleViewError, select_next_best_view
from graspview.alignment import (
    ScaleError,
    pose_errors,
    scale_for_reconstruction,
    table_plane_scale,
)
from graspview.alignment.view_fusion import SceneFusion, fuse_scene
from graspview.episode import (
    AttemptRecord,
    CandidateImage,
    CandidateRecord,
    EpisodeArtifacts,
    EpisodeResult,
    EpisodeStatus,
    NBVStep,
    ViewRecord,
    ranked_grasp,
)
from graspview.geometry.motion_scale import predict_base_cam
from graspview.geometry.se3 import inv_pose, transform_points
from graspview.hardware.gripper import SupportPlane, points_in_gripper, support_band
from graspview.perception.base import (
    EmptyMaskError,
    InvalidImageError,
    Mask,
    Reconstruction,
    ReconstructionFailedError,
    ReconstructionHints,
    ScoringContext,
    TargetNotFound,
    confident_pixels,
)
from graspview.pipeline.checks import (
    STAGE_FAILURES,
    EpisodeFailure,
    SparseTargetFailure,
    attempt_summary,
    check_mask,
    check_observation,
    checked_view_target,
    failed_stage,
    reason_summary,
)
from graspview.pipeline.config import PipelineConfig
from graspview.pointcloud.extract import extract_target
from graspview.pointcloud.fusion import FusionError
from graspview.pointcloud.rough_target import rough_target
from graspview.robots.base import Observation, Robot
from graspview.timing import StageTimer

log = logging.getLogger(__name__)


class System(Protocol):
    """What an episode reads from the configured system (:class:`~graspview.pipeline.GraspView`)."""

    config: PipelineConfig
    grounder: Any
    segmenter: Any
    reconstructor: Any
    scorer: Any
    planner: Any
    truth_visible_fraction: Callable[[NDArray[np.float64]], float] | None
    truth_clouds: Callable[[], tuple[NDArray[np.float64], NDArray[np.float64]]] | None
    progress: Callable[[str], None]

    def backend_labels(self) -> Mapping[str, str]: ...


@dataclass
class _Capture:
    observation: Observation
    role: str
    mask: Mask | None = None
    true_visible_fraction: float | None = None  # sim truth, measured when the view was captured
    T_cam_tcp: NDArray[np.float64] | None = None  # where the camera saw its own gripper


@dataclass
class _Fused:
    """The current reconstruction in the base frame (metres)."""

    points_base: NDArray[np.float64]
    colors: NDArray[np.uint8]
    target: NDArray[np.bool_]  # which points belong to the extracted target cloud
    object_points_base: NDArray[np.float64]
    center_base: NDArray[np.float64]
    scale: float
    scale_source: str
    support: SupportPlane | None = None  # the plane the target stands on (base frame)
    # Set when the target's own points were too few: object_points_base are then samples of
    # where it may be (for choosing a view), never planned on; this is why.
    rough: SparseTargetFailure | None = None


#: Moves to next-best views refused in one step before a target without points gives up.
MAX_REFUSED_VIEWS = 3


def _planned_on(fused: _Fused | None) -> TypeGuard[_Fused]:
    """Whether ``fused`` holds the target's own points (not a rough stand-in for its place)."""
    return fused is not None and fused.rough is None


@dataclass(frozen=True)
class _ViewBatch:
    """The captures one reconstruction takes, in its order (the anchor view first)."""

    order: list[int]  # capture indices
    images: list[NDArray[np.uint8]]
    hints: ReconstructionHints
    T_base_cams: NDArray[np.float64]


class Episode:
    """The state of one episode; methods are the pipeline's stages."""

    def __init__(self, system: System, robot: Robot, query: str, scene: dict[str, Any]) -> None:
        self.system = system
        self.cfg = system.config
        self.robot = robot
        self.query = query
        self.scene = scene
        self.rng = np.random.default_rng(self.cfg.seed)
        self.captures: list[_Capture] = []
        self.nbv_steps: list[NBVStep] = []
        self.candidate_images: list[tuple[CandidateImage, ...]] = []
        self.timer = StageTimer()
        self.attempts: list[AttemptRecord] = []
        self._fused: _Fused | None = None
        self.grasp_view: int | None = None
        self.regrasp_scores: dict[int, float] = {}
        self.pose_errors: dict[str, float] = {}
        self.fusion: dict[str, Any] = {}
        self.scale_true: float | None = None
        self.chosen: AttemptRecord | None = None
        self.grasp_T_base_tcp: NDArray[np.float64] | None = None
        self.stage_errors: list[tuple[BaseException, str]] = []
        self.nbv_end = ""  # why the NBV loop ended early, when a move or the candidates failed

    @property
    def fused(self) -> _Fused | None:
        return self._fused

    @fused.setter
    def fused(self, value: _Fused | None) -> None:
        self._fused = value
        # A real robot's safety envelope checks every motion against the latest global cloud.
        publish = getattr(self.robot, "set_scene_cloud", None)
        if value is not None and callable(publish):
            publish(value.points_base, value.support)

    # --- bookkeeping ------------------------------------------------------------------------
    @contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        # Exclusive of stages nested in it: the stages add up to the total (graspview.timing).
        with self.timer(stage):
            try:
                yield
            except Exception as exc:
                # The innermost stage an exception left names the backend that failed (run()).
                self.stage_errors.append((exc, stage))
                raise

    def say(self, message: str) -> None:
        self.system.progress(message)
        log.info(message)

    def result(self, status: EpisodeStatus, reason: str) -> EpisodeResult:
        views = []
        for i, cap in enumerate(self.captures):
            T = cap.observation.T_base_cam
            views.append(
                ViewRecord(
                    index=i,
                    role=cap.role,
                    T_base_cam=T.tolist(),
                    true_visible_fraction=cap.true_visible_fraction,
                    mask_area_px=None if cap.mask is None else cap.mask.area,
                    regrasp_score=self.regrasp_scores.get(i),
                )
            )
        fused = self.fused
        return EpisodeResult(
            status=status,
            reason=reason,
            query=self.query,
            mode=self.cfg.mode,
            backends=self.system.backend_labels(),
            nbv_count=sum(1 for c in self.captures if c.role == "nbv"),
            views=tuple(views),
            nbv_steps=tuple(self.nbv_steps),
            grasp_view=self.grasp_view,
            scale=None if fused is None else fused.scale,
            scale_source="" if fused is None else fused.scale_source,
            scale_true=self.scale_true,
            pose_errors=dict(self.pose_errors),
            fusion=dict(self.fusion),
            chosen_grasp=self.chosen,
            attempts=tuple(self.attempts),
            object_points=len(fused.object_points_base) if _planned_on(fused) else 0,
            timings_ms=self.timer.as_dict(),
            scene=self.scene,
            seed=self.cfg.seed,
            score_weights={
                "S": asdict(self.cfg.nbv.weights),
                "S'": asdict(self.cfg.nbv.regrasp_weights),
            },
        )

    def artifacts(self) -> EpisodeArtifacts:
        fused = self.fused
        return EpisodeArtifacts(
            captured_rgb=tuple(c.observation.rgb for c in self.captures),
            captured_masks=tuple(
                c.mask.mask if c.mask is not None else np.zeros(c.observation.hw, bool)
                for c in self.captures
            ),
            candidate_images=tuple(self.candidate_images),
            fused_points_base=None if fused is None else fused.points_base,
            fused_colors=None if fused is None else fused.colors,
            object_points_base=fused.object_points_base if _planned_on(fused) else None,
            grasp_T_base_tcp=self.grasp_T_base_tcp,
            K=self.robot.K,
            T_base_cam=tuple(c.observation.T_base_cam for c in self.captures),
            grasp_view=self.grasp_view,
            grasp_width_m=None if self.chosen is None else self.chosen.width_m,
        )

    def _true_visible(self, T_base_cam: NDArray[np.float64]) -> float | None:
        fn = self.system.truth_visible_fraction
        if fn is None:
            return None
        try:
            # Its own stage: a sim-only measurement that is no part of the method (ray casts).
            with self.timed("sim_truth"):
                return float(fn(T_base_cam))
        except Exception:  # a sim-only measurement must never end an episode
            log.exception("true visible fraction failed")
            return None

    # --- the episode ------------------------------------------------------------------------
    def run(self) -> EpisodeResult:
        self.timer.start()
        try:
            if not isinstance(self.query, str) or not self.query.strip():
                raise EpisodeFailure(EpisodeStatus.INVALID_INPUT, "the query is empty")
            if self.cfg.mode == "rgbd":
                status, reason = self._run_rgbd()
            else:
                status, reason = self._run_rgb()
        except EpisodeFailure as failure:
            status, reason = failure.status, failure.reason
        except TargetNotFound as exc:
            status, reason = EpisodeStatus.TARGET_NOT_FOUND, str(exc)
        except ReconstructionFailedError as exc:
            status, reason = EpisodeStatus.RECONSTRUCTION_FAILED, str(exc)
        except Exception as exc:  # the episode boundary: report, never crash the caller
            status, reason = self._failure_status(exc)
        self.stage_errors.clear()  # they hold tracebacks (and through them, arrays)
        self.timer.stop()
        self.say(f"episode ended: {status.value} ({reason})")
        return self.result(status, reason)

    def _failure_status(self, exc: Exception) -> tuple[EpisodeStatus, str]:
        """The status of an exception that reached the episode boundary: the stage whose backend
        raised it (reconstruction, segmentation, scoring, planning), else invalid input or, for
        anything unexpected, ``error`` (a bug; the traceback goes to the log)."""
        stage = failed_stage(exc, self.stage_errors)
        if stage is not None and stage in STAGE_FAILURES:
            status, backend = STAGE_FAILURES[stage]
            log.error("%s failed", stage, exc_info=exc)
            label = self.system.backend_labels().get(backend, backend)
            what = f"{stage} ({backend} backend {label!r})"
            return status, f"{what} failed: {type(exc).__name__}: {exc}"
        if isinstance(exc, (InvalidImageError, ValueError)):
            log.error("invalid input", exc_info=exc)
            return EpisodeStatus.INVALID_INPUT, f"{type(exc).__name__}: {exc}"
        log.error("episode failed", exc_info=exc)
        return EpisodeStatus.ERROR, f"{type(exc).__name__}: {exc}"

    def _capture(self, role: str) -> _Capture:
        with self.timed("capture"):
            obs = self.robot.capture()
        check_observation(obs)
        for backend in (self.system.grounder, self.system.segmenter):
            observe = getattr(backend, "observe", None)
            if callable(observe):  # simulator stand-ins read the truth of each capture
                observe(obs)
        # Measured now: the scene changes later (the grasp moves the target).
        cap = _Capture(
            obs,
            role,
            true_visible_fraction=self._true_visible(obs.T_base_cam),
            T_cam_tcp=inv_pose(obs.T_base_cam) @ self.robot.T_base_tcp(),
        )
        self.captures.append(cap)
        return cap

    def _segment(self, cap: _Capture, *, required: bool) -> Mask | None:
        """Ground and segment one capture; the initial view must contain the target."""
        try:
            with self.timed("grounding"):
                prompts = self.system.grounder.ground(cap.observation.rgb, self.query)
            with self.timed("segmentation"):
                mask = self.system.segmenter.segment(cap.observation.rgb, prompts)
        except (TargetNotFound, EmptyMaskError) as exc:
            if required:
                if isinstance(exc, TargetNotFound):
                    raise
                raise EpisodeFailure(EpisodeStatus.TARGET_NOT_FOUND, str(exc)) from exc
            self.say(f"target not segmented in view {len(self.captures) - 1}: {exc}")
            return None
        check_mask(mask, cap.observation.hw, self.system.backend_labels().get("segmentation", ""))
        cap.mask = mask
        return mask

    def _capture_stereo_partner(self, *, required: bool = True) -> _Capture | None:
        """Move the wrist ``stereo_baseline_m`` sideways (camera x, else -x, y, -y) and capture the
        partner of the current view, for geometry that triangulates (``requires_baseline``): the
        initial view's is ``required``; a next-best view without one is matched against the
        others (``None``)."""
        from graspview.geometry.se3 import make_pose

        baseline = self.cfg.perception.stereo_baseline_m
        T0 = self.robot.T_base_cam()
        refusals = []
        for axis in ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0)):
            T = T0 @ make_pose(np.eye(3), baseline * np.asarray(axis))
            check = self.robot.check_camera_pose(T)
            if not check.ok:
                refusals.append(f"{check.status.value}: {check.reason}")
                continue
            self.say(f"moving the wrist {100 * baseline:g} cm for the stereo partner view")
            with self.timed("move"):
                motion = self.robot.move_camera_to(T)
            if not motion.ok:
                refusals.append(f"{motion.status.value}: {motion.reason}")
                continue
            cap = self._capture("stereo")
            self._segment(cap, required=False)
            return cap
        what = (
            f"no feasible {100 * baseline:g} cm stereo partner of the {self.captures[-1].role} view"
        )
        if not required:
            self.say(f"{what} ({reason_summary(refusals)})")
            return None
        raise EpisodeFailure(
            EpisodeStatus.RECONSTRUCTION_FAILED, f"{what} ({reason_summary(refusals)})"
        )

    # --- RGB-only: SV and MV --------------------------------------------------------------------
    def _run_rgb(self) -> tuple[EpisodeStatus, str]:
        cfg = self.cfg
        self.say("capturing the initial view")
        first = self._capture("initial")
        self._segment(first, required=True)
        if getattr(self.system.reconstructor, "requires_baseline", False):
            self._capture_stereo_partner()
        self.say("reconstructing the initial view")
        self.fused = self._reconstruct()
        budget = cfg.effective_budget
        reentered = False
        while True:
            while self._nbv_count() < budget:
                if not self._nbv_step():
                    break
            status, reason = self._grasp()
            if status is EpisodeStatus.SUCCESS:
                return status, reason
            # Another view can complete the cloud, so planning failures count too.
            retryable = status in (
                EpisodeStatus.GRASP_FAILED,
                EpisodeStatus.NO_FEASIBLE_GRASP,
                EpisodeStatus.NO_GRASP,
            )
            if (
                cfg.nbv.reenter_on_failure
                and retryable
                and not reentered
                and self._nbv_count() < budget
                and self._nbv_step(force=True)
            ):
                reentered = True
                self.say("every grasp failed: re-entering NBV once")
                continue
            return status, reason

    def _nbv_count(self) -> int:
        return sum(1 for c in self.captures if c.role == "nbv")

    def _scoring_context(self, fused: _Fused) -> ScoringContext:
        return ScoringContext(
            query=self.query,
            K=np.asarray(self.robot.K, dtype=np.float64),
            hw=self.robot.image_hw,
            points_base=fused.points_base,
            colors=fused.colors,
            target_index=fused.target,
            center_base=fused.center_base,
            observed_T_base_cam=np.stack([c.observation.T_base_cam for c in self.captures]),
            truth_visible_fraction=self.system.truth_visible_fraction,
        )

    def _nbv_step(self, *, force: bool = False) -> bool:
        """Choose, move to and capture one next-best view; False when the loop should stop.

        ``force`` (re-entry after failed grasps) moves to the best candidate even when it is not
        expected to beat the current view: what was seen from here was not enough.
        """
        fused = self.fused
        assert fused is not None  # set by _reconstruct before any NBV step
        step = len(self.nbv_steps)
        current = self.robot.T_base_cam()
        candidates, feasible, reasons = self._sample_candidates(step, current, fused)
        if not feasible.any():
            return self._no_feasible_candidate(step, candidates, reasons)
        choice = self._score_candidates(step, candidates, feasible, current, fused)
        n = len(candidates)
        combined = choice.combined[:n]
        best = int(np.nanargmax(np.where(feasible, combined, -np.inf)))
        current_score = float(choice.combined[n])
        records, images = self._candidate_records(candidates, feasible, reasons, choice, combined)
        gain = float(combined[best]) - current_score
        # Without the target's points the current view is known not to do: always look again.
        stop = gain < self.cfg.nbv.early_stop_min_gain and not force and fused.rough is None
        chosen = None if stop else best
        if chosen is not None:
            images[chosen] = replace(images[chosen], chosen=True)
        self.nbv_steps.append(NBVStep(step, tuple(records), chosen))
        self.candidate_images.append(tuple(images))
        if stop:
            self.say(
                f"NBV {step + 1}: no candidate beats the current view (gain {gain:+.3f}): stopping"
            )
            return False
        self.say(f"NBV {step + 1}: moving to candidate {best} (S={combined[best]:.3f})")
        if self._move_to_view(checked_view_target(candidates, feasible, combined, best), best):
            return True
        if fused.rough is None:
            return False
        # Without the target's points a refused view must not end the episode: the next ones.
        return self._next_feasible_view(step, candidates, feasible, combined, best)

    def _next_feasible_view(
        self,
        step: int,
        candidates: NDArray[np.float64],
        feasible: NDArray[np.bool_],
        combined: NDArray[np.float64],
        refused: int,
    ) -> bool:
        """Move to the best-scored feasible candidates after ``refused``, in turn, until one move
        is accepted (True; the step records it as chosen) or ``MAX_REFUSED_VIEWS`` were refused."""
        order = np.argsort(-np.where(feasible, combined, -np.inf), kind="stable")
        tried = 1
        for i in (int(k) for k in order if feasible[k] and k != refused):
            if tried >= MAX_REFUSED_VIEWS:
                break
            tried += 1
            self.say(f"NBV {step + 1}: moving to candidate {i} instead (S={combined[i]:.3f})")
            if self._move_to_view(checked_view_target(candidates, feasible, combined, i), i):
                return True
        return False

    def _mark_chosen(self, index: int) -> None:
        """Record candidate ``index`` as the current step's chosen view (the one moved to)."""
        last = self.nbv_steps[-1]
        if last.chosen == index:
            return
        images = list(self.candidate_images[-1])
        if last.chosen is not None:
            images[last.chosen] = replace(images[last.chosen], chosen=False)
        images[index] = replace(images[index], chosen=True)
        self.candidate_images[-1] = tuple(images)
        self.nbv_steps[-1] = replace(last, chosen=index)

    def _sample_candidates(
        self, step: int, current: NDArray[np.float64], fused: _Fused
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], list[str]]:
        """The conical candidates around the target, and which of them the robot can reach."""
        nbv = self.cfg.nbv
        self.say(f"NBV {step + 1}: sampling candidates")
        with self.timed("candidates"):
            candidates = conical_candidates(
                current, fused.center_base, math.radians(nbv.alpha_max_deg), nbv.n_alpha, nbv.n_beta
            )
        with self.timed("feasibility"):
            feasible, reasons = self._feasibility(candidates)
        return candidates, feasible, reasons

    def _no_feasible_candidate(
        self, step: int, candidates: NDArray[np.float64], reasons: list[str]
    ) -> bool:
        """Record a step whose candidates were all refused; without any NBV yet, end the episode."""
        self.nbv_steps.append(
            NBVStep(
                step,
                tuple(CandidateRecord(T.tolist(), False, r) for T, r in zip(candidates, reasons)),
                None,
            )
        )
        rough = self.fused.rough if self.fused is not None else None
        if rough is not None and self._nbv_count() == 0 and step == 0:
            raise EpisodeFailure(
                rough.status,
                f"{rough.reason}; no view could be taken to look again: none of the "
                f"{len(candidates)} NBV candidates is feasible ({reason_summary(reasons)})",
            )
        if self._nbv_count() == 0 and step == 0:
            raise EpisodeFailure(
                EpisodeStatus.NO_FEASIBLE_VIEW,
                f"none of the {len(candidates)} NBV candidates is feasible "
                f"({reason_summary(reasons)})",
            )
        self.say("no feasible candidate: NBV loop ends")
        self.nbv_end = "no NBV candidate was feasible"
        return False

    def _score_candidates(
        self,
        step: int,
        candidates: NDArray[np.float64],
        feasible: NDArray[np.bool_],
        current: NDArray[np.float64],
        fused: _Fused,
    ) -> Any:
        """Render and score the feasible candidates; the current view is scored last, with them,
        so the loop can stop when nothing beats it."""
        context = self._scoring_context(fused)
        poses = np.concatenate([candidates, current[None]], axis=0)
        feasible_all = np.concatenate([feasible, [True]])
        self.say(f"NBV {step + 1}: rendering and scoring {int(feasible.sum())} candidates")
        with self.timed("render_score"):
            try:
                return select_next_best_view(
                    self.system.scorer,
                    poses,
                    context,
                    weights=self.cfg.nbv.weights,
                    feasible=feasible_all,
                    radius=self.cfg.nbv.render_radius,
                )
            except NoFeasibleViewError as exc:  # pragma: no cover - guarded by the caller
                raise EpisodeFailure(EpisodeStatus.NO_FEASIBLE_VIEW, str(exc)) from exc

    def _candidate_records(
        self,
        candidates: NDArray[np.float64],
        feasible: NDArray[np.bool_],
        reasons: list[str],
        choice: Any,
        combined: NDArray[np.float64],
    ) -> tuple[list[CandidateRecord], list[CandidateImage]]:
        """What the result and the report keep of each candidate: scores, truth, rendering."""
        records = []
        images = []
        for i in range(len(candidates)):
            s = choice.scores[i]
            measure = feasible[i] and self.cfg.nbv.candidate_truth
            truth = self._true_visible(candidates[i]) if measure else None
            records.append(
                CandidateRecord(
                    T_base_cam=candidates[i].tolist(),
                    feasible=bool(feasible[i]),
                    reason=reasons[i],
                    s_vis=math.nan if s is None else s.s_vis,
                    s_grasp=math.nan if s is None else s.s_grasp,
                    s_occl=math.nan if s is None else s.s_occl,
                    score=float(combined[i]),
                    true_visible_fraction=truth,
                )
            )
            view = choice.views[i]
            images.append(
                CandidateImage(
                    rgb=view.rgb
                    if view is not None
                    else np.zeros((*self.robot.image_hw, 3), np.uint8),
                    feasible=bool(feasible[i]),
                    score=float(combined[i]),
                    s_vis=records[-1].s_vis,
                    s_grasp=records[-1].s_grasp,
                    s_occl=records[-1].s_occl,
                    chosen=False,
                )
            )
        return records, images

    def _move_to_view(self, target_pose: NDArray[np.float64], best: int) -> bool:
        """Move to the chosen (checked) view, capture it and reconstruct all views again."""
        with self.timed("move"):
            motion = self.robot.move_camera_to(target_pose)
        if not motion.ok:
            # Checked moments ago; a refusal now is reported and ends the NBV loop, nothing moves.
            self.say(f"move to the chosen view refused: {motion.status.value} {motion.reason}")
            self.nbv_end = f"the move to a chosen view was refused ({motion.status.value})"
            return False
        self._mark_chosen(best)
        cap = self._capture("nbv")
        self._segment(cap, required=False)
        nbv_view = len(self.captures) - 1
        if getattr(self.system.reconstructor, "requires_baseline", False):
            # Stereo needs a short baseline: the views before are tens of degrees away.
            self._capture_stereo_partner(required=False)
        step = len(self.nbv_steps)
        self.say(f"NBV {step}: multi-view reconstruction of {len(self.captures)} views")
        self.fused = self._reconstruct(best_view=nbv_view)
        return True

    def _feasibility(self, candidates: NDArray[np.float64]) -> tuple[NDArray[np.bool_], list[str]]:
        observed = np.stack([c.observation.T_base_cam[:3, 3] for c in self.captures])
        feasible = np.zeros(len(candidates), dtype=bool)
        reasons: list[str] = []
        for i, T in enumerate(candidates):
            if (
                np.min(np.linalg.norm(observed - T[:3, 3], axis=1))
                < self.cfg.nbv.revisit_distance_m
            ):
                reasons.append("already observed from here")
                continue
            check = self.robot.check_camera_pose(T)
            feasible[i] = check.ok
            reasons.append("ok" if check.ok else f"{check.status.value}: {check.reason}")
        return feasible, reasons

    # --- reconstruction, scale and the object cloud ---------------------------------------------
    def _reconstruct(self, best_view: int | None = None) -> _Fused:
        """Reconstruct every capture, best view first, and build the base-frame clouds."""
        batch = self._view_batch(best_view)
        recon = self._run_geometry(batch)
        masks_grid = [
            recon.mask_to_grid(
                self.captures[i].mask.mask if self.captures[i].mask is not None else None
            )
            for i in batch.order
        ]
        scale, source = self._metric_scale(recon, batch, masks_grid)
        if len(batch.order) > 1:
            errs = pose_errors(
                batch.T_base_cams, predict_base_cam(batch.T_base_cams[0], recon.T_cam_model, scale)
            )
            self.pose_errors = {
                "rot_deg_median": float(errs.median_rot_deg),
                "trans_m_median": float(errs.median_trans_m),
            }
        with self.timed("fusion"):
            scene = self._fuse_views(recon, scale, batch, masks_grid)
        self.fusion = scene.summary()
        self.fusion["order"] = list(batch.order)
        for r in scene.views:
            if r.flagged:
                self.say(f"view {batch.order[r.view]} flagged: {r.note}")
        with self.timed("object_cloud"):
            try:
                return self._object_cloud(scene, masks_grid, recon, scale, source)
            except SparseTargetFailure as failure:
                return self._after_sparse_target(failure, scene, recon, (scale, source), batch)

    def _after_sparse_target(
        self,
        failure: SparseTargetFailure,
        scene: SceneFusion,
        recon: Reconstruction,
        scale_and_source: tuple[float, str],
        batch: _ViewBatch,
    ) -> _Fused:
        """Too few target points in this reconstruction: keep the previous views' cloud when it
        held the target, else stand in a rough target location for the next view while NBV
        budget is left; else the failure ends the episode."""
        previous = self.fused
        if previous is not None and previous.rough is None:
            self.say(f"{failure.reason}: keeping the reconstruction of the earlier views")
            return previous
        looked = self._nbv_count()
        if looked >= self.cfg.effective_budget:
            if looked == 0:
                raise failure
            raise EpisodeFailure(
                failure.status, f"{failure.reason} (still so after {looked} next-best views)"
            )
        self.say(f"{failure.reason}: looking again from a rough target location")
        return self._rough_fused(failure, scene, recon, scale_and_source, batch)

    def _rough_fused(
        self,
        failure: SparseTargetFailure,
        scene: SceneFusion,
        recon: Reconstruction,
        scale_and_source: tuple[float, str],
        batch: _ViewBatch,
    ) -> _Fused:
        """The scene with samples of the target's possible place (the rays of the largest mask,
        bounded by the confident surfaces around it and the table) as its target."""
        scale, source = scale_and_source
        masks = [self.captures[i].mask for i in batch.order]
        grids = [recon.mask_to_grid(None if m is None else m.mask) for m in masks]
        s = int(np.argmax([0 if g is None else int(g.sum()) for g in grids]))
        mask = grids[s]
        assert mask is not None  # the initial view's mask is required
        confident = confident_pixels(
            recon.confidence[s], self.cfg.perception.min_relative_confidence
        )
        depth = np.where(confident, recon.depth[s].astype(np.float64) * scale, 0.0)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
        guess = rough_target(
            mask, depth, recon.K[s], batch.T_base_cams[s], table_z=self.cfg.scale.table_height_base
        )
        rgb = recon.sample_to_grid(batch.images[s])
        colour = np.median(rgb[mask].reshape(-1, 3), axis=0).astype(np.uint8)
        n, m = len(scene.points_base), len(guess.points_base)
        return _Fused(
            points_base=np.concatenate([scene.points_base, guess.points_base]),
            colors=np.concatenate([scene.colors, np.tile(colour, (m, 1))]).astype(np.uint8),
            target=np.concatenate([np.zeros(n, bool), np.ones(m, bool)]),
            object_points_base=guess.points_base,
            center_base=guess.center_base,
            scale=scale,
            scale_source=source,
            rough=failure,
        )

    def _view_batch(self, best_view: int | None) -> _ViewBatch:
        """The captures in reconstruction order (the anchor first) with their poses and hints."""
        n = len(self.captures)
        anchor = 0 if best_view is None else best_view
        order = [anchor] + [i for i in range(n) if i != anchor]
        obs = [self.captures[i].observation for i in order]
        truth = tuple(o.truth for o in obs) if all(o.truth is not None for o in obs) else None
        hints = ReconstructionHints(
            K=np.stack([o.K for o in obs]),
            T_base_cam=np.stack([o.T_base_cam for o in obs]),
            truth=truth,  # type: ignore[arg-type]
        )
        return _ViewBatch(
            order=order,
            images=[o.rgb for o in obs],
            hints=hints,
            T_base_cams=np.stack([o.T_base_cam for o in obs]),
        )

    def _run_geometry(self, batch: _ViewBatch) -> Reconstruction:
        """The geometry backend on the batch's images, checked at the stage boundary."""
        with self.timed("reconstruction"):
            emulate = getattr(self.system.reconstructor, "emulate", None)
            if callable(emulate):  # the emulator also reports the true scale (sim-only truth)
                emulated = emulate(batch.images, batch.hints)
                recon = emulated.reconstruction
                self.scale_true = float(emulated.scale_m_per_unit)
            else:
                recon = self.system.reconstructor.reconstruct(batch.images, batch.hints)
            return recon.validate()

    def _metric_scale(
        self,
        recon: Reconstruction,
        batch: _ViewBatch,
        masks_grid: list[NDArray[np.bool_] | None],
    ) -> tuple[float, str]:
        """Lambda (model units to metres) and where it came from: the robot's motion or the
        table plane (:func:`graspview.alignment.scale_for_reconstruction`)."""
        cfg = self.cfg
        T_base_cams = batch.T_base_cams
        with self.timed("scale"):
            try:
                return scale_for_reconstruction(
                    T_base_cams,
                    recon.T_cam_model,
                    is_metric=recon.is_metric,
                    source=cfg.scale.source,
                    table_plane=lambda: table_plane_scale(
                        recon.points_model[0],
                        recon.confidence[0],
                        T_base_cams[0],
                        cfg.scale.table_height_base,
                        rng=self.rng,
                        exclude=masks_grid[0],
                        min_relative_confidence=cfg.perception.min_relative_confidence,
                    ),
                )
            except ScaleError as exc:
                raise EpisodeFailure(EpisodeStatus.SCALE_FAILED, str(exc)) from exc

    def _own_gripper_filter(
        self, order: list[int]
    ) -> Callable[[int, NDArray[np.float64]], NDArray[np.bool_]]:
        """Which points of view ``s`` (in its own camera frame) are the wrist camera's own
        fingers: dropped, or they linger as obstacles after the arm moves."""
        gripper_views = [self.captures[i].T_cam_tcp for i in order]

        def own_gripper(s: int, point_map_cam: NDArray[np.float64]) -> NDArray[np.bool_]:
            T_cam_tcp = gripper_views[s]
            flat = point_map_cam.reshape(-1, 3)
            gone = np.zeros(len(flat), bool)
            finite = np.isfinite(flat).all(axis=1)
            if T_cam_tcp is not None and finite.any():
                gone[finite] = points_in_gripper(flat[finite], T_cam_tcp)
            return gone.reshape(point_map_cam.shape[:-1])

        return own_gripper

    def _fuse_views(
        self,
        recon: Reconstruction,
        scale: float,
        batch: _ViewBatch,
        masks_grid: list[NDArray[np.bool_] | None],
    ) -> SceneFusion:
        """One scene cloud from all views; when too few target points are confident, again with
        the target's own pixels taken down to the fallback confidence."""
        cfg = self.cfg
        perception = cfg.perception
        own_gripper = self._own_gripper_filter(batch.order)

        def fuse(target_confidence: float | None) -> SceneFusion:
            previous = self.fused
            try:
                return fuse_scene(
                    recon,
                    scale,
                    batch.T_base_cams,
                    batch.images,
                    masks_grid,
                    mode=cfg.fusion.mode,
                    refine=cfg.fusion.refine,
                    min_relative_confidence=perception.min_relative_confidence,
                    target_min_relative_confidence=target_confidence,
                    drop=own_gripper,
                    roi_center_base=None if previous is None else previous.center_base,
                    fusion_config=cfg.fusion.tsdf,
                    refine_config=cfg.fusion.refinement,
                    pose_check=cfg.fusion.pose_check,
                )
            except FusionError as exc:
                raise EpisodeFailure(
                    EpisodeStatus.RECONSTRUCTION_FAILED, f"fusing the views: {exc}"
                ) from exc

        scene = fuse(None)
        fallback = perception.fallback_target_confidence
        if (
            int(scene.target.sum()) < perception.min_object_points
            and fallback < perception.min_relative_confidence
        ):
            scene = fuse(fallback)
            if int(scene.target.sum()) >= perception.min_object_points:
                self.say(
                    "too few confident target points: using the target's low-confidence "
                    f"pixels (>= {fallback:g} of the view's confidence)"
                )
        return scene

    def _object_cloud(
        self,
        scene: SceneFusion,
        masks_grid: list[NDArray[np.bool_] | None],
        recon: Reconstruction,
        scale: float,
        source: str,
    ) -> _Fused:
        cfg = self.cfg
        points_base, masked = scene.points_base, scene.target
        if masked.sum() < cfg.perception.min_object_points:
            mask_px = sum(int(m.sum()) for m in masks_grid if m is not None)
            if recon.is_metric and mask_px >= cfg.perception.min_object_points:
                # Posed stereo leaves unmatched pixels empty: the target was segmented but has
                # (almost) no confident depth, e.g. a textureless surface.
                raise SparseTargetFailure(
                    EpisodeStatus.RECONSTRUCTION_FAILED,
                    f"{recon.source}: only {int(masked.sum())} of the target mask's {mask_px} "
                    "pixels have confident depth (textureless or unmatched target)",
                )
            raise SparseTargetFailure(
                EpisodeStatus.TARGET_NOT_FOUND,
                f"only {int(masked.sum())} reconstructed points fall inside the target mask",
            )
        kept, support = self._extract_target(points_base, masked)
        if len(kept) < cfg.perception.min_object_points:
            raise SparseTargetFailure(
                EpisodeStatus.NO_GRASP,
                f"object extraction kept {len(kept)} of {int(masked.sum())} target "
                "points (too few to plan a grasp)",
            )
        target = np.zeros(len(points_base), bool)
        target[kept] = True
        obj = points_base[target]
        return _Fused(
            points_base=points_base,
            colors=scene.colors,
            target=target,
            object_points_base=obj,
            center_base=obj.mean(axis=0),
            scale=scale,
            scale_source=source,
            support=support,
        )

    def _extract_target(
        self, points_base: NDArray[np.float64], masked: NDArray[np.bool_]
    ) -> tuple[NDArray[np.int64], SupportPlane | None]:
        """Indices of the target's cloud (see :func:`graspview.pointcloud.extract_target`) and
        the plane it stands on, whose noise band is 2.5 robust sigmas of its points' distances
        (4-8 mm)."""
        with self.timed("support_plane"):
            extraction = extract_target(points_base, masked, self.cfg.extraction)
        plane = extraction.support
        if plane is None:
            return extraction.indices, None
        band = support_band(plane.signed_distance)
        return extraction.indices, SupportPlane.from_plane(plane.normal, plane.offset, band)

    # --- grasping --------------------------------------------------------------------------------
    def _choose_grasp_view(self) -> int:
        """S': re-score the traversed views on the final cloud, visibility first."""
        fused = self.fused
        assert fused is not None
        if len(self.captures) == 1:
            return 0
        poses = np.stack([c.observation.T_base_cam for c in self.captures])
        context = self._scoring_context(fused)
        with self.timed("regrasp_score"):
            choice = select_next_best_view(
                self.system.scorer,
                poses,
                context,
                weights=self.cfg.nbv.regrasp_weights,
                feasible=np.ones(len(poses), bool),
                radius=self.cfg.nbv.render_radius,
            )
        self.regrasp_scores = {i: float(s) for i, s in enumerate(choice.combined)}
        return int(choice.index)

    def _grasp(self) -> tuple[EpisodeStatus, str]:
        fused = self.fused
        assert fused is not None
        if fused.rough is not None:
            raise EpisodeFailure(
                fused.rough.status,
                f"{fused.rough.reason} (still so after {self._nbv_count()} next-best views"
                + (f"; {self.nbv_end})" if self.nbv_end else ")"),
            )
        view = self._choose_grasp_view()
        self.grasp_view = view
        T_base_cam = self.captures[view].observation.T_base_cam
        if not np.allclose(self.robot.T_base_cam(), T_base_cam, atol=1e-3):
            self.say(f"moving back to the grasp view {view}")
            with self.timed("move"):
                motion = self.robot.move_camera_to(T_base_cam)
            if not motion.ok:
                self.say(f"could not return to the grasp view: {motion.reason}; grasping from here")
                T_base_cam = self.robot.T_base_cam()
        if self.cfg.grasp.planner_input == "truth" and self.system.truth_clouds is not None:
            # The ladder's privileged rung: the planner sees the true scene (sim only).
            object_points, scene_points = self.system.truth_clouds()
            publish = getattr(self.robot, "set_scene_cloud", None)
            if callable(publish):
                publish(scene_points)
            return self._plan_and_execute(T_base_cam, object_points, scene_points)
        return self._plan_and_execute(
            T_base_cam, fused.object_points_base, fused.points_base, fused.support
        )

    def _plan_and_execute(
        self,
        T_base_cam: NDArray[np.float64],
        object_points_base: NDArray[np.float64],
        scene_points_base: NDArray[np.float64],
        support: SupportPlane | None = None,
    ) -> tuple[EpisodeStatus, str]:
        from graspview.grasping.base import check_planner_output
        from graspview.grasping.execute import ExecutionConfig, execute_grasps
        from graspview.grasping.postprocess import postprocess

        T_cam_base = inv_pose(T_base_cam)
        # Base -z in the camera: the planner completes the unseen side down to the support and
        # prefers approaches from above.
        gravity_cam = T_cam_base[:3, :3] @ np.array([0.0, 0.0, -1.0])
        self.say(f"planning grasps on {len(object_points_base)} object points")
        with self.timed("plan"):
            grasps = self.system.planner.plan(
                transform_points(T_cam_base, object_points_base),
                transform_points(T_cam_base, scene_points_base),
                rng=self.rng,
                approach_hint_cam=gravity_cam,
                gravity_cam=gravity_cam,
            )
            check_planner_output(grasps, self.system.backend_labels().get("planner", ""))
        if len(grasps) == 0:
            return EpisodeStatus.NO_GRASP, f"the planner found no grasp: {grasps.reason}"
        with self.timed("postprocess"):
            ranked = postprocess(grasps, T_base_cam, self.robot.T_base_tcp())
        if len(ranked) == 0:
            return EpisodeStatus.NO_GRASP, f"no grasp survived post-processing: {ranked.reason}"
        self.say(f"executing up to {self.cfg.grasp.max_attempts} of {len(ranked)} ranked grasps")
        exec_cfg = ExecutionConfig(
            pregrasp_offset=self.cfg.grasp.pregrasp_offset_m,
            max_attempts=self.cfg.grasp.max_attempts,
        )
        with self.timed("execute"):
            outcome = execute_grasps(
                self.robot, ranked, scene_points_base, exec_cfg, support=support
            )
        offset = len(self.attempts)
        for a in outcome.attempts:
            record = AttemptRecord(
                rank=offset + a.rank,
                score=float(ranked.scores[a.rank]),
                width_m=float(ranked.widths[a.rank]),
                T_base_tcp=np.asarray(ranked.T_base_tcp[a.rank]).tolist(),
                status=a.reason.value,
                reason=a.detail,
            )
            self.attempts.append(record)
        if outcome.success:
            rank = outcome.grasp_rank
            assert rank is not None
            self.chosen = next(r for r in self.attempts[offset:] if r.status == "success")
            self.grasp_T_base_tcp = np.asarray(ranked.T_base_tcp[rank])
            return EpisodeStatus.SUCCESS, f"grasped and lifted the target with {ranked_grasp(rank)}"
        if self.attempts[offset:]:
            top = self.attempts[offset]
            self.grasp_T_base_tcp = np.asarray(top.T_base_tcp)
            self.chosen = top
        moved = any(a.moved for a in outcome.attempts)
        status = EpisodeStatus.GRASP_FAILED if moved else EpisodeStatus.NO_FEASIBLE_GRASP
        return status, f"{outcome.reason} ({attempt_summary(outcome.attempts)})"

    # --- RGB-D baseline --------------------------------------------------------------------------
    def _run_rgbd(self) -> tuple[EpisodeStatus, str]:
        from graspview.pointcloud.unproject import depth_to_points

        cfg = self.cfg
        self.say("capturing the RGB-D view")
        cap = self._capture("initial")
        obs = cap.observation
        if obs.depth is None:
            raise EpisodeFailure(
                EpisodeStatus.INVALID_INPUT,
                "mode 'rgbd' needs a robot with a depth sensor (observation.depth is None)",
            )
        mask = self._segment(cap, required=True)
        assert mask is not None
        depth = np.asarray(obs.depth, dtype=np.float64)
        valid = np.isfinite(depth) & (depth > 0)
        on_target = mask.mask & valid
        if on_target.sum() < cfg.perception.min_object_points:
            frac = float(on_target.sum()) / max(1, mask.area)
            raise EpisodeFailure(
                EpisodeStatus.NO_VALID_DEPTH,
                f"the depth sensor returned valid depth on {frac:.0%} of the target mask "
                f"({int(on_target.sum())} px; too close, transparent or out of range)",
            )
        with self.timed("object_cloud"):
            points_cam = depth_to_points(depth, obs.K, valid)
            if cap.T_cam_tcp is not None:
                own = points_in_gripper(points_cam, cap.T_cam_tcp)
                valid[valid] = ~own
                points_cam = points_cam[~own]
            colors = obs.rgb[valid]
            target_px = mask.mask[valid]
            points_base = transform_points(obs.T_base_cam, points_cam)
            kept, support = self._extract_target(points_base, target_px)
        if len(kept) < cfg.perception.min_object_points:
            raise EpisodeFailure(
                EpisodeStatus.NO_VALID_DEPTH,
                f"object extraction kept {len(kept)} depth points of the target",
            )
        target = np.zeros(len(points_base), bool)
        target[kept] = True
        obj = points_base[target]
        self.fused = _Fused(
            points_base, colors, target, obj, obj.mean(axis=0), 1.0, "metric", support
        )
        self.grasp_view = 0
        return self._plan_and_execute(obs.T_base_cam, obj, points_base, support)
