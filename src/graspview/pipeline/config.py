"""The episode's configuration: one tree of small frozen dataclasses, each knob in one place.

``PipelineConfig`` holds what the method needs (backends, perception, scale, NBV, fusion,
extraction, grasping); a simulated episode wraps it in :class:`graspview.demo.DemoConfig` and a
real one in the real command's configuration. Angles in degrees, distances in metres. Every field
carries a one-line docstring (read by ``graspview demo --help`` checks and docs).

:func:`config_to_dict` / :func:`config_from_dict` turn any of these trees into plain JSON and back
(``result.json`` holds the configuration that produced it; ``--config FILE`` reads it back), with
unknown keys and wrong types refused by name.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from graspview.alignment.refine import RefineConfig
from graspview.alignment.scale import SCALE_SOURCES
from graspview.alignment.view_fusion import FUSION_MODES, PoseCheck
from graspview.errors import UsageError
from graspview.perception.base import ScoreWeights
from graspview.pointcloud.extract import ExtractionConfig
from graspview.pointcloud.fusion import FusionConfig

MODES = ("mv", "sv", "rgbd")
PLANNER_INPUTS = ("perceived", "truth")


@dataclass(frozen=True)
class BackendsConfig:
    """Which registered backend runs each stage (``graspview backends`` lists them)."""

    geometry: str = "emulated"
    """Multi-view geometry: points and camera poses from RGB (unused in ``rgbd`` mode)."""
    grounding: str = "oracle"
    """Grounding: the language query to a box and seed points in the image."""
    segmentation: str = "oracle"
    """Segmentation: the grounded prompt to the target's mask."""
    scorer: str = "heuristic"
    """View scorer of the NBV loop and of the grasp view (unused in ``rgbd`` mode)."""
    planner: str = "antipodal"
    """Grasp planner."""
    options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Keyword arguments of each stage's backend factory, by stage (e.g. a model's model_path)."""


@dataclass(frozen=True)
class PerceptionConfig:
    """How much of each reconstructed view is trusted, and how the first view is taken."""

    # Geometry that triangulates from posed views (``mvs``) cannot start from one image: the
    # initial observation becomes a stereo pair. A documented deviation from the paper, labelled
    # in results.
    stereo_baseline_m: float = 0.05
    """Wrist motion along the camera's x (or -x, y, -y) for a triangulating geometry's partner."""
    # Flying pixels at depth edges otherwise wall the target in and every grasp "collides", while
    # a plain percentile cut would also drop whole surfaces the model is merely less sure of (the
    # translucent bottle).
    min_relative_confidence: float = 0.3
    """Keep a view's points of at least this fraction of its 90th-percentile confidence."""
    # A sliver behind an occluder is all depth edge: without this the NBV loop has no target to
    # look at; the extraction chain still cleans the points.
    fallback_target_confidence: float = 0.05
    """Relative confidence the target's own pixels fall back to when too few are confident."""
    min_object_points: int = 30
    """Fewest target points an episode plans on."""

    def __post_init__(self) -> None:
        if not 0.0 < self.stereo_baseline_m <= 0.3:
            raise ValueError(f"stereo_baseline_m must be in (0, 0.3], got {self.stereo_baseline_m}")


@dataclass(frozen=True)
class ScaleConfig:
    """How model units become metres (the paper's online metric alignment)."""

    source: str = "auto"
    """``auto`` (the robot's motion in mv, the table plane in sv), ``motion``, ``table_plane`` or
    ``fixed`` (lambda = 1: the paper's "w/o align" ablation)."""
    table_height_base: float | None = 0.0
    """The table top's z in the base frame, known from the cell (for ``table_plane``)."""

    def __post_init__(self) -> None:
        if self.source not in SCALE_SOURCES:
            raise ValueError(f"scale must be one of {SCALE_SOURCES}, got {self.source!r}")


@dataclass(frozen=True)
class NBVConfig:
    """The next-best-view loop: candidates, scores and when to stop."""

    budget: int = 2
    """Next-best views in ``mv`` mode (the paper's NBV budget)."""
    alpha_max_deg: float = 35.0
    """Largest polar angle of the conical candidates around the target."""
    n_alpha: int = 3
    """Polar rings of candidates."""
    n_beta: int = 8
    """Candidates per ring."""
    weights: ScoreWeights = field(default_factory=ScoreWeights)
    """S: the weights that choose the next-best views."""
    regrasp_weights: ScoreWeights = field(
        default_factory=lambda: ScoreWeights(w_vis=1.0, w_grasp=0.25, w_occl=1.0)
    )
    """S': the weights that choose the grasp view (complete visibility first, occlusion
    penalised)."""
    early_stop_min_gain: float = 0.02
    """Stop when no candidate beats the current view by this much."""
    revisit_distance_m: float = 0.03
    """Candidates this close to a captured view add nothing."""
    render_radius: int = 1
    """Splat radius (pixels) of the candidate renderings."""
    reenter_on_failure: bool = True
    """When every grasp fails and budget remains, take one more view and try again."""
    # About a tenth of an episode's time; benchmarks switch it off, captured views are always
    # measured.
    candidate_truth: bool = True
    """Sim only: measure every feasible candidate's true visible fraction for the report."""

    def __post_init__(self) -> None:
        if self.budget < 0:
            raise ValueError(f"nbv_budget must be >= 0, got {self.budget}")
        if not 0.0 < self.alpha_max_deg <= 90.0:
            raise ValueError(f"alpha_max_deg must be in (0, 90], got {self.alpha_max_deg}")


@dataclass(frozen=True)
class ViewFusionConfig:
    """How the views become one cloud (:mod:`graspview.alignment.view_fusion`)."""

    mode: str = "kinematic"
    """``kinematic``: each view's metric depth placed with the robot's camera pose, fused into one
    surface (a TSDF); ``model``: the model's point maps stacked in its own frame (the paper's)."""
    # Off by default: it absorbs hand-eye and depth-scale residuals relative to the best view, but
    # the best view's own depth error is as large as the others', so in simulation (exact
    # kinematics) it made the views no more accurate against the truth (README, the ladder's
    # refinement rung) and costs ~0.2 s.
    refine: bool = False
    """``kinematic``: a capped ICP of each view against the best view."""
    tsdf: FusionConfig = field(default_factory=FusionConfig)
    """The TSDF volume of kinematic fusion."""
    refinement: RefineConfig = field(default_factory=RefineConfig)
    """The capped ICP of ``refine``."""
    pose_check: PoseCheck = field(default_factory=PoseCheck)
    """When a view's model pose disagrees with the robot's too much to be used."""

    def __post_init__(self) -> None:
        if self.mode not in FUSION_MODES:
            raise ValueError(f"fusion must be one of {FUSION_MODES}, got {self.mode!r}")


@dataclass(frozen=True)
class GraspConfig:
    """Planning input and the execution of ranked grasps."""

    planner_input: str = "perceived"
    """``perceived`` clouds, or ``truth`` (sim only, the ladder's privileged rung: the target's
    true complete surface and the true scene)."""
    max_attempts: int = 5
    """Ranked grasps tried before the episode gives up (K: only attempts that moved count)."""
    pregrasp_offset_m: float = 0.10
    """Pre-grasp distance back along the approach."""

    def __post_init__(self) -> None:
        if self.planner_input not in PLANNER_INPUTS:
            raise ValueError(
                f"planner_input must be one of {PLANNER_INPUTS}, got {self.planner_input!r}"
            )


@dataclass(frozen=True)
class PipelineConfig:
    """Everything an episode needs to know (the paper's METHOD, with this project's knobs)."""

    mode: str = "mv"
    """``mv`` (NBV loop), ``sv`` (single view) or ``rgbd`` (the depth-sensor baseline)."""
    seed: int = 0
    """The episode's random stream (scale fits, planning)."""
    backends: BackendsConfig = field(default_factory=BackendsConfig)
    """Which backend runs each stage."""
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    """How much of each view is trusted."""
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    """How model units become metres."""
    nbv: NBVConfig = field(default_factory=NBVConfig)
    """The next-best-view loop."""
    fusion: ViewFusionConfig = field(default_factory=ViewFusionConfig)
    """How the views become one cloud."""
    extraction: ExtractionConfig = field(default_factory=ExtractionConfig)
    """The target cloud's clean-up chain (support plane, clusters, outliers)."""
    grasp: GraspConfig = field(default_factory=GraspConfig)
    """Planning input and execution."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "mv" and self.nbv.budget < 1:
            raise ValueError("mode 'mv' needs nbv_budget >= 1 (use mode 'sv' for no NBV)")

    @property
    def effective_budget(self) -> int:
        """The NBV budget this mode spends (none outside ``mv``)."""
        return self.nbv.budget if self.mode == "mv" else 0


# --- plain JSON, both ways -----------------------------------------------------------------------
C = TypeVar("C")


def config_to_dict(config: Any) -> Any:
    """A configuration tree as plain JSON values (nested dicts; tuples become lists)."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: config_to_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, Mapping):
        return {str(k): config_to_dict(v) for k, v in config.items()}
    if isinstance(config, (list, tuple)):
        return [config_to_dict(v) for v in config]
    if isinstance(config, float) and not math.isfinite(config):
        raise UsageError(f"a configuration value is not finite: {config}")
    if config is None or isinstance(config, (bool, int, float, str)):
        return config
    return str(config)  # paths


#: Setting names whose values are secrets (a VLM server's ``api_key``): never written out.
SECRET_KEY = re.compile(r"(?:.*_)?(?:api_?key|token|secret|password|authorization)", re.IGNORECASE)


def shareable(tree: Any, redacted: Any = "<redacted>") -> Any:
    """A JSON tree (:func:`config_to_dict`, a recording's manifest) with the values of secrets (a
    VLM server's ``api_key``) replaced by ``redacted``, so that it can be shared; a run read back
    from it takes them from its environment."""
    if isinstance(tree, dict):
        return {
            k: redacted if SECRET_KEY.fullmatch(k) and v is not None else shareable(v, redacted)
            for k, v in tree.items()
        }
    if isinstance(tree, list):
        return [shareable(v, redacted) for v in tree]
    return tree


def config_from_dict(cls: type[C], data: Any, where: str = "config") -> C:
    """The ``cls`` tree that ``data`` (from :func:`config_to_dict`) describes; fields it leaves out
    keep their defaults. :class:`~graspview.errors.UsageError` names an unknown key or a value of
    the wrong type by its path (``config.nbv.budget``)."""
    if not isinstance(data, Mapping):
        raise UsageError(f"{where} must be a table of settings, got {type(data).__name__}")
    hints = _type_hints(cls)
    for name in sorted(data):
        _check_known(name, hints, where)
    values = {name: _value(hints[name], data[name], f"{where}.{name}") for name in data}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{where}: {exc}") from exc


def config_with(config: C, changes: Mapping[str, Any], where: str = "config") -> C:
    """``config`` with the settings at dotted paths (``nbv.budget``) set, each checked against
    its annotation, every node rebuilt once with all its changes (so checks that relate fields,
    such as mv needing an NBV budget, see the final values); a bad value is a
    :class:`~graspview.errors.UsageError` naming its path."""
    return _changed(config, {tuple(path.split(".")): v for path, v in changes.items()}, where)


def _changed(node: Any, changes: dict[tuple[str, ...], Any], where: str) -> Any:
    grouped: dict[str, dict[tuple[str, ...], Any]] = {}
    direct: dict[str, Any] = {}
    for path, value in changes.items():
        if len(path) == 1:
            direct[path[0]] = value
        else:
            grouped.setdefault(path[0], {})[path[1:]] = value
    if isinstance(node, Mapping):  # backend options: stage -> keyword arguments
        out = dict(node)
        out.update({k: dict(v or {}) for k, v in direct.items()})
        for head, sub in grouped.items():
            out[head] = _changed(out.get(head, {}), sub, f"{where}.{head}")
        return out
    hints = _type_hints(type(node))
    fields = {}
    for name, value in direct.items():
        _check_known(name, hints, where)
        fields[name] = _value(hints[name], config_to_dict(value), f"{where}.{name}")
    for head, sub in grouped.items():
        _check_known(head, hints, where)
        fields[head] = _changed(getattr(node, head), sub, f"{where}.{head}")
    try:
        return dataclasses.replace(node, **fields)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{where}: {exc}") from exc


def _check_known(name: str, hints: dict[str, Any], where: str) -> None:
    if name not in hints:
        raise UsageError(f"{where} has no setting {name!r}; known: {', '.join(hints)}")


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """A dataclass's fields and their resolved annotations, in field order (cached: resolving
    string annotations costs more than building the whole tree)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}  # type: ignore[arg-type]


def _value(hint: Any, value: Any, where: str) -> Any:
    """One field's value, checked against its annotation."""
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return config_from_dict(hint, value, where)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in (o for o in options if o is not type(None)):
            try:
                return _value(option, value, where)
            except UsageError as exc:
                errors.append(str(exc))
        raise UsageError(errors[0] if errors else f"{where} cannot be {value!r}")
    if origin is not None and issubclass(origin, Mapping):
        if not isinstance(value, Mapping):
            raise UsageError(f"{where} must be a table, got {value!r}")
        return {str(k): dict(v) if isinstance(v, Mapping) else v for k, v in value.items()}
    if hint is bool:
        if not isinstance(value, bool):
            raise UsageError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{where} must be a whole number, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"{where} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise UsageError(f"{where} must be finite, got {value}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise UsageError(f"{where} must be text, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise UsageError(f"{where} must be a list, got {value!r}")
        args = typing.get_args(hint)
        item = args[0] if args else Any
        return tuple(_value(item, v, f"{where}[{i}]") for i, v in enumerate(value))
    if hint is Any:
        return value
    if isinstance(hint, type):
        try:
            return hint(value)  # e.g. a Path
        except (TypeError, ValueError) as exc:
            raise UsageError(f"{where}: {exc}") from exc
    return value
