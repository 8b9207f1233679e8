"""``graspview demo``: the main job — one simulated episode end to end, with a report.

A seeded cluttered scene (hard occlusion by default) is generated, the query picks one of the
paper's eight targets, and the GraspView pipeline runs with the CPU backends. Everything that
produced a number is labelled in ``result.json`` and ``report.html``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graspview.episode import EpisodeArtifacts, EpisodeResult
from graspview.errors import UsageError
from graspview.pipeline import (
    BackendsConfig,
    GraspConfig,
    GraspView,
    NBVConfig,
    PipelineConfig,
    ScaleConfig,
    ViewFusionConfig,
)

MAX_NBV = 20  # each NBV is a move, a capture and a reconstruction: more is a typo, not a budget


@dataclass(frozen=True)
class DemoOptions:
    query: str = "the mango"
    mode: str = "mv"
    nbv: int = 2
    occlusion: str = "hard"
    distance_m: float = 0.5
    seed: int = 0
    geometry: str = "emulated"
    grounding: str = "oracle"
    segmentation: str = "oracle"
    scorer: str = "heuristic"
    planner: str = "antipodal"
    scale: str = "auto"
    # Emulated geometry's errors: "default" (VGGT-sized), "none", "pose" (pose errors only) or
    # "depth" (depth errors only); the ladder benchmark's rungs.
    geometry_noise: str = "default"
    # How the views are fused (PipelineConfig.fusion): "kinematic" (robot poses, one surface) or
    # "model" (the paper's: the model's own poses, stacked); refinement: capped ICP per view.
    fusion: str = "kinematic"
    fusion_refine: bool = False
    # What the simulated robot checks motions against: "cloud" (the fused cloud, as a real robot's
    # safety envelope; physics judges what it missed) or "truth" (the simulator's scene: ablation).
    robot_checks: str = "cloud"
    # "truth": the planner gets the target's true surface and the true scene (ladder's top rung).
    planner_input: str = "perceived"
    # Sim only: each NBV candidate's true visible fraction in the report (benchmarks skip it).
    candidate_truth: bool = True
    # Keyword arguments of the scorer backend, e.g. the ``vlm`` scorer's server and model.
    scorer_options: dict[str, Any] | None = None
    # Record the episode there (docs/recording-format.md) for ``graspview replay``.
    record_dir: Path | None = None


GEOMETRY_NOISE: tuple[str, ...] = ("default", "none", "pose", "depth")


def emulation_noise(name: str) -> Any:
    """The :class:`~graspview.perception.emulated.EmulationNoise` that ``name`` stands for."""
    from dataclasses import replace

    from graspview.perception.emulated import EmulationNoise

    if name not in GEOMETRY_NOISE:
        raise ValueError(f"geometry_noise must be one of {GEOMETRY_NOISE}, got {name!r}")
    default, none = EmulationNoise(), EmulationNoise.none()
    if name == "default":
        return default
    if name == "none":
        return none
    pose_fields = (
        "rotation_sigma_deg",
        "translation_direction_sigma_deg",
        "translation_length_rel",
    )
    if name == "pose":
        return replace(none, **{f: getattr(default, f) for f in pose_fields})
    return replace(default, **{f: 0.0 for f in pose_fields})


def target_kind_for_query(query: str) -> str:
    """The paper target a query names (scene generation needs to know which to occlude)."""
    from graspview.sim.objects import TARGETS
    from graspview.sim.query import query_score

    if not isinstance(query, str) or not query.strip():
        raise UsageError(f"the query is empty; name one of the eight targets: {', '.join(TARGETS)}")
    scores = {kind: query_score(query, kind) for kind in TARGETS}
    best = max(scores, key=lambda k: scores[k])
    if scores[best] <= 0:
        raise UsageError(
            f"the query {query!r} names none of the eight targets: {', '.join(TARGETS)}"
        )
    return best


def check_options(options: DemoOptions) -> str:
    """Check every option before anything runs or is written; returns the target kind.

    Raises :class:`~graspview.errors.UsageError` naming the option (an unknown backend name is an
    :class:`~graspview.errors.UnknownBackendError`, a backend whose extra is not installed a
    :class:`~graspview.errors.MissingExtraError`).
    """
    import math

    from graspview import registry
    from graspview.sim.scene import check_scene_request

    kind = target_kind_for_query(options.query)
    distance = options.distance_m
    if isinstance(distance, bool) or not isinstance(distance, (int, float)):
        raise UsageError(f"--distance must be a number of metres, got {distance!r}")
    if not math.isfinite(distance):
        raise UsageError(f"--distance must be a finite number of metres, got {distance}")
    check_scene_request(kind, options.occlusion, float(distance))
    if isinstance(options.seed, bool) or not isinstance(options.seed, int) or options.seed < 0:
        raise UsageError(f"--seed must be a whole number >= 0, got {options.seed!r}")
    if not 0 <= options.nbv <= MAX_NBV or (options.mode == "mv" and options.nbv < 1):
        raise UsageError(
            f"--nbv must be between 1 and {MAX_NBV} in mode mv, got {options.nbv} (mode sv "
            "takes no next-best view)"
        )
    from graspview.sim.robot import COLLISION_MODELS

    if options.robot_checks not in COLLISION_MODELS:
        raise UsageError(
            f"robot_checks must be one of {COLLISION_MODELS}, got {options.robot_checks!r}"
        )
    if options.geometry_noise not in GEOMETRY_NOISE:
        raise UsageError(
            f"geometry_noise must be one of {GEOMETRY_NOISE}, got {options.geometry_noise!r}"
        )
    try:
        pipeline_config(options, ())
    except ValueError as exc:
        raise UsageError(f"{exc}") from exc
    stages = {
        "grounding": options.grounding,
        "segmentation": options.segmentation,
        "planner": options.planner,
    }
    if options.mode != "rgbd":
        stages.update(geometry=options.geometry, scorer=options.scorer)
    for stage, name in stages.items():
        registry.check_available(stage, name)
    return kind


def pipeline_config(options: DemoOptions, objects: Sequence[Any]) -> PipelineConfig:
    """The pipeline configuration ``options`` stand for, in a simulated world holding ``objects``
    (``SimWorld.objects``: the oracle grounder and the emulated geometry read their records)."""
    return PipelineConfig(
        mode=options.mode,
        seed=options.seed,
        backends=BackendsConfig(
            geometry=options.geometry,
            grounding=options.grounding,
            segmentation=options.segmentation,
            scorer=options.scorer,
            planner=options.planner,
            options={
                "geometry": {
                    "seed": options.seed,
                    "objects": objects,
                    "noise": emulation_noise(options.geometry_noise),
                }
                if options.geometry == "emulated"
                else {},
                "grounding": {"objects": objects} if options.grounding == "oracle" else {},
                "scorer": {
                    **({"seed": options.seed} if options.scorer == "random" else {}),
                    **(options.scorer_options or {}),
                },
            },
        ),
        scale=ScaleConfig(source=options.scale),
        nbv=NBVConfig(
            budget=options.nbv if options.mode == "mv" else 0,
            candidate_truth=options.candidate_truth,
        ),
        fusion=ViewFusionConfig(mode=options.fusion, refine=options.fusion_refine),
        grasp=GraspConfig(planner_input=options.planner_input),
    )


def run_episode(
    options: DemoOptions, *, progress: Callable[[str], None] | None = None
) -> tuple[EpisodeResult, EpisodeArtifacts]:
    """Generate the scene for ``options`` and run one episode on it."""
    from graspview.sim.scene import make_scene, visible_fraction
    from graspview.sim.sensors import D455DepthModel

    say = progress or (lambda message: None)
    kind = check_options(options)
    say(f"generating a {options.occlusion}-occlusion scene for the {kind} (seed {options.seed})")
    # Timed by make_scene itself (scene.generation_s, kept in the scene record): it comes before
    # the episode and is not part of the episode's total.
    scene = make_scene(kind, options.occlusion, options.distance_m, options.seed)
    robot = scene.robot
    robot.collision_model = options.robot_checks
    if options.mode == "rgbd":
        robot.depth_sensor = D455DepthModel()
    config = pipeline_config(options, scene.world.objects)
    from graspview.sim.truth import true_clouds

    system = GraspView(
        config,
        truth_visible_fraction=lambda T: visible_fraction(scene.world, T, scene.target),
        truth_clouds=lambda: true_clouds(scene.world, scene.target),
        progress=say,
    )
    info = scene.to_dict()
    if options.record_dir is not None:
        from graspview.recording import record_episode

        result, summary = record_episode(
            system, robot, options.query, options.record_dir, scene=info
        )
        say(
            f"recorded {summary.views} views and {summary.calls} calls to {summary.root} "
            f"({summary.size_bytes / 1e6:.1f} MB; the episode waited {summary.overhead_s:.2f} s "
            f"for it, {summary.background_s:.2f} s of writing in the background)"
        )
    else:
        result = system.run(robot, options.query, scene=info)
    return result, system.last_artifacts
