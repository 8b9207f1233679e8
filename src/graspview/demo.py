"""``graspview demo``: the main job — one simulated episode end to end, with a report.

A seeded cluttered scene (hard occlusion by default) is generated, the query picks one of the
paper's eight targets, and the GraspView pipeline runs with the CPU backends. Everything that
produced a number is labelled in ``result.json`` and ``report.html``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from graspview.episode import EpisodeArtifacts, EpisodeResult
from graspview.errors import UsageError
from graspview.pipeline import GraspView, PipelineConfig, config_from_dict, config_with

MAX_NBV = 20  # each NBV is a move, a capture and a reconstruction: more is a typo, not a budget


@dataclass(frozen=True)
class SceneConfig:
    """The seeded simulated scene an episode runs in (its seed is the pipeline's)."""

    occlusion: str = "hard"
    """Occlusion of the target in the initial view: none, medium or hard."""
    distance_m: float = 0.5
    """Initial camera-to-target distance."""


@dataclass(frozen=True)
class SimConfig:
    """What the simulator stands in for, and how faithfully."""

    geometry_noise: str = "default"
    """Emulated geometry's errors: default (VGGT-sized), none, pose (pose errors only) or depth
    (depth errors only): the ladder benchmark's rungs."""
    robot_checks: str = "cloud"
    """What the simulated robot checks motions against: cloud (its fused cloud, as a real robot's
    safety envelope; physics judges what it missed) or truth (the simulator's scene: ablation)."""


@dataclass(frozen=True)
class DemoConfig:
    """One simulated episode, completely: the query, the scene, the simulator and the pipeline.
    ``result.json`` holds it (``config``); ``graspview demo --config`` runs it again."""

    query: str = "the mango"
    """The language query; it names one of the paper's eight targets."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """The seeded scene."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The simulator's stand-ins."""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    """The method (its seed is the scene's and the episode's)."""

    @property
    def seed(self) -> int:
        """The scene's and the episode's seed."""
        return self.pipeline.seed


#: The episode flags (``graspview demo``'s options, the benchmarks' cells and their ``--set``
#: overrides) and where each lives in the :class:`DemoConfig` tree: a knob is set by one path.
DEMO_FLAGS: dict[str, str] = {
    "query": "query",
    "mode": "pipeline.mode",
    "nbv": "pipeline.nbv.budget",
    "occlusion": "scene.occlusion",
    "distance_m": "scene.distance_m",
    "seed": "pipeline.seed",
    "geometry": "pipeline.backends.geometry",
    "grounding": "pipeline.backends.grounding",
    "segmentation": "pipeline.backends.segmentation",
    "scorer": "pipeline.backends.scorer",
    "planner": "pipeline.backends.planner",
    "scale": "pipeline.scale.source",
    "geometry_noise": "sim.geometry_noise",
    "fusion": "pipeline.fusion.mode",
    "fusion_refine": "pipeline.fusion.refine",
    "robot_checks": "sim.robot_checks",
    "planner_input": "pipeline.grasp.planner_input",
    "candidate_truth": "pipeline.nbv.candidate_truth",
    "scorer_options": "pipeline.backends.options.scorer",
}


def flag_value(config: DemoConfig, flag: str) -> Any:
    """The value of one episode flag in ``config`` (:data:`DEMO_FLAGS`)."""
    value: Any = config
    for part in _flag_path(flag):
        value = value.get(part) if isinstance(value, Mapping) else getattr(value, part)
    return value


def with_flags(config: DemoConfig, **flags: Any) -> DemoConfig:
    """``config`` with episode flags set (e.g. ``nbv=3, geometry_noise="none"``), checked once
    they are all set: an unknown flag or a bad value is a :class:`~graspview.errors.UsageError`
    that names the option."""
    paths = {flag: ".".join(_flag_path(flag)) for flag in flags}
    _check_episode_values(lambda f: flags[f] if f in flags else flag_value(config, f))
    return config_with(config, {paths[flag]: value for flag, value in flags.items()})


def demo_config(**flags: Any) -> DemoConfig:
    """The default :class:`DemoConfig` with episode flags set (:func:`with_flags`)."""
    return with_flags(DemoConfig(), **flags)


def load_demo_config(path: Path) -> DemoConfig:
    """The :class:`DemoConfig` in ``path``: a ``result.json`` (its ``config``), a JSON file of the
    tree, or a TOML file of it; settings it leaves out keep their defaults. A file that cannot be
    read or holds an unknown setting is a :class:`~graspview.errors.UsageError` naming it."""
    import json

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        if path.suffix.lower() == ".toml":
            try:
                import tomllib
            except ImportError:  # pragma: no cover - Python 3.10, where tomli stands in
                import tomli as tomllib
            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UsageError(f"--config {path}: cannot read it: {exc}") from exc
    if isinstance(data, dict) and "config" in data and "status" in data:
        data = data["config"]  # a result.json
    try:
        return config_from_dict(DemoConfig, data, where="config")
    except UsageError as exc:
        raise UsageError(f"--config {path}: {exc}") from exc


def _flag_path(flag: str) -> list[str]:
    if flag not in DEMO_FLAGS:
        raise UsageError(f"unknown episode option {flag!r}; known: {', '.join(DEMO_FLAGS)}")
    return DEMO_FLAGS[flag].split(".")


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


def _check_episode_values(get: Callable[[str], Any]) -> None:
    """The episode's own checks, by option (``get(flag)`` reads one), before the configuration's
    dataclasses check their fields: the messages name the command-line option."""
    import math

    distance = get("distance_m")
    if isinstance(distance, bool) or not isinstance(distance, (int, float)):
        raise UsageError(f"--distance must be a number of metres, got {distance!r}")
    if not math.isfinite(distance):
        raise UsageError(f"--distance must be a finite number of metres, got {distance}")
    seed = get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UsageError(f"--seed must be a whole number >= 0, got {seed!r}")
    mode, nbv = get("mode"), get("nbv")
    if isinstance(nbv, bool) or not isinstance(nbv, int):
        raise UsageError(f"--nbv must be a whole number, got {nbv!r}")
    if not 0 <= nbv <= MAX_NBV or (mode == "mv" and nbv < 1):
        raise UsageError(
            f"--nbv must be between 1 and {MAX_NBV} in mode mv, got {nbv} (mode sv "
            "takes no next-best view)"
        )
    from graspview.sim.robot import COLLISION_MODELS

    if get("robot_checks") not in COLLISION_MODELS:
        raise UsageError(
            f"robot_checks must be one of {COLLISION_MODELS}, got {get('robot_checks')!r}"
        )
    if get("geometry_noise") not in GEOMETRY_NOISE:
        raise UsageError(
            f"geometry_noise must be one of {GEOMETRY_NOISE}, got {get('geometry_noise')!r}"
        )


def check_options(config: DemoConfig) -> str:
    """Check every option before anything runs or is written; returns the target kind.

    Raises :class:`~graspview.errors.UsageError` naming the option (an unknown backend name is an
    :class:`~graspview.errors.UnknownBackendError`, a backend whose extra is not installed a
    :class:`~graspview.errors.MissingExtraError`).
    """
    from graspview import registry
    from graspview.sim.scene import check_scene_request

    kind = target_kind_for_query(config.query)
    _check_episode_values(lambda flag: flag_value(config, flag))
    check_scene_request(kind, config.scene.occlusion, float(config.scene.distance_m))
    mode = config.pipeline.mode
    backends = config.pipeline.backends
    stages = {
        "grounding": backends.grounding,
        "segmentation": backends.segmentation,
        "planner": backends.planner,
    }
    if mode != "rgbd":
        stages.update(geometry=backends.geometry, scorer=backends.scorer)
    for stage, name in stages.items():
        registry.check_available(stage, name)
        registry.check_options(stage, name, backends.options.get(stage, {}))
    return kind


def pipeline_config(config: DemoConfig, objects: Sequence[Any]) -> PipelineConfig:
    """The pipeline configuration of ``config`` in a simulated world holding ``objects``
    (``SimWorld.objects``): the simulator's stand-ins get the scene's records and the seed."""
    pipeline = config.pipeline
    backends = pipeline.backends
    seed = pipeline.seed
    given = {stage: dict(options) for stage, options in backends.options.items()}
    sim_options: dict[str, dict[str, Any]] = {
        "geometry": {
            "seed": seed,
            "objects": objects,
            "noise": emulation_noise(config.sim.geometry_noise),
        }
        if backends.geometry == "emulated"
        else {},
        "grounding": {"objects": objects} if backends.grounding == "oracle" else {},
        "scorer": {"seed": seed} if backends.scorer == "random" else {},
    }
    options = {stage: {**sim_options.get(stage, {}), **given.get(stage, {})} for stage in
               {**sim_options, **given}}  # fmt: skip
    budget = pipeline.nbv.budget if pipeline.mode == "mv" else 0
    return replace(
        pipeline,
        backends=replace(backends, options=options),
        nbv=replace(pipeline.nbv, budget=budget),
    )


def run_episode(
    config: DemoConfig,
    *,
    progress: Callable[[str], None] | None = None,
    record_dir: Path | None = None,
) -> tuple[EpisodeResult, EpisodeArtifacts]:
    """Generate the scene of ``config`` and run one episode on it (recorded to ``record_dir``
    for ``graspview replay`` when given; docs/recording-format.md)."""
    from graspview.sim.scene import make_scene, visible_fraction
    from graspview.sim.sensors import D455DepthModel

    say = progress or (lambda message: None)
    kind = check_options(config)
    occlusion, seed = config.scene.occlusion, config.seed
    say(f"generating a {occlusion}-occlusion scene for the {kind} (seed {seed})")
    # Timed by make_scene itself (scene.generation_s, kept in the scene record): it comes before
    # the episode and is not part of the episode's total.
    scene = make_scene(kind, occlusion, config.scene.distance_m, seed)
    robot = scene.robot
    robot.collision_model = config.sim.robot_checks
    if config.pipeline.mode == "rgbd":
        robot.depth_sensor = D455DepthModel()
    from graspview.sim.truth import true_clouds

    system = GraspView(
        pipeline_config(config, scene.world.objects),
        truth_visible_fraction=lambda T: visible_fraction(scene.world, T, scene.target),
        truth_clouds=lambda: true_clouds(scene.world, scene.target),
        progress=say,
    )
    info = scene.to_dict()
    if record_dir is not None:
        from graspview.recording import record_episode

        result, summary = record_episode(system, robot, config.query, record_dir, scene=info)
        say(
            f"recorded {summary.views} views and {summary.calls} calls to {summary.root} "
            f"({summary.size_bytes / 1e6:.1f} MB; the episode waited {summary.overhead_s:.2f} s "
            f"for it, {summary.background_s:.2f} s of writing in the background)"
        )
    else:
        result = system.run(robot, config.query, scene=info)
    return result, system.last_artifacts
