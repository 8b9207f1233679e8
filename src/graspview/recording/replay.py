"""Replay a recorded episode through perception and planning offline, and report what changed.

:func:`replay_episode` runs the pipeline on a
:class:`~graspview.recording.replay_robot.ReplayRobot` (optionally with other backends, or with
the ``recorded`` backends of :mod:`graspview.recording.recorded_backends` that serve the recorded
model outputs for the same inputs) and compares the result with the recording
(:func:`~graspview.recording.compare.compare_to_recording`): per NBV step the chosen candidate and
scores, lambda, the target mask IoU, the planned grasp and the final status.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from graspview.recording.compare import compare_to_recording
from graspview.recording.format import (
    Recording,
    RecordingError,
    code_fingerprint,
    from_json_value,
    is_unserialisable,
)
from graspview.recording.recorded_backends import RECORDED, recorded_backend
from graspview.recording.replay_robot import Divergence, ReplayRobot, ReplayTruth


@dataclass
class ReplayOutcome:
    result: Any  # EpisodeResult
    artifacts: Any  # EpisodeArtifacts
    report: dict[str, Any]
    divergences: list[Divergence] = field(default_factory=list)


def _scene_objects(recording: Recording, config: Any) -> Any:
    """The scene's object records (name, kind, colour, transparent) for sim backends."""
    for stage in ("geometry", "grounding"):
        objects = config.backends.options.get(stage, {}).get("objects")
        if objects:
            return objects
    from types import SimpleNamespace

    scene_objects = (recording.manifest.get("scene") or {}).get("objects") or []
    return tuple(
        SimpleNamespace(
            name=o.get("name", ""),
            kind=o.get("kind", ""),
            colour=o.get("colour", ""),
            transparent=bool(o.get("transparent", False)),
        )
        for o in scene_objects
    )


def _options_for(stage: str, name: str, recording: Recording, config: Any) -> dict[str, Any]:
    """Keyword arguments a newly chosen backend gets (the demo's choices for the sim ones)."""
    if stage == "geometry" and name == "emulated":
        return {"seed": config.seed, "objects": _scene_objects(recording, config)}
    if stage == "grounding" and name == "oracle":
        return {"objects": _scene_objects(recording, config)}
    if stage == "scorer" and name == "random":
        return {"seed": config.seed}
    return {}


def _note_injected(stage: str, name: str, recorded_label: str | None, notes: list[str]) -> None:
    """Say so when the recorded backend was not the registry's ``name`` (it was injected)."""
    from graspview import registry

    if recorded_label is None:
        return
    try:
        label = registry.spec(stage, name).label
    except ValueError:
        label = None
    if label != recorded_label:
        notes.append(
            f"the recorded {stage} backend was {recorded_label!r}, not the registry's {name!r}: "
            f"the replay builds {name!r}"
        )


@dataclass(frozen=True)
class _BackendChoice:
    """Each stage's backend name, the recorded backends injected and every stage's options."""

    names: dict[str, str]
    injected: dict[str, Any]
    options: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class _ReplayPlan:
    """The configuration a replay runs, the recorded backends it injects and the notes on both."""

    config: Any  # PipelineConfig
    injected: dict[str, Any]
    notes: list[str]


def _open_replayable(recording: Recording | Path | str) -> tuple[Recording, str]:
    """Open and verify the recording, and return it with its query; refuse one with no query."""
    rec = recording if isinstance(recording, Recording) else Recording.open(recording)
    rec.verify()  # every view and arrays file readable: a damaged recording is refused now
    query = rec.manifest.get("query")
    if not isinstance(query, str) or not query.strip():
        # Without it the replay would "run" to invalid_input and report that as a replay.
        raise RecordingError(f"{rec.root / 'manifest.json'} holds no query (got {query!r})")
    return rec, query


def _choose_backends(
    rec: Recording, config: Any, wanted: dict[str, str | None], notes: list[str]
) -> _BackendChoice:
    """Each stage's backend: the recorded one, a ``recorded`` one injected, or a new one."""
    options = {k: dict(v) for k, v in config.backends.options.items()}
    injected: dict[str, Any] = {}
    names: dict[str, str] = {}
    recorded_labels = rec.manifest.get("backend_labels", {})
    for stage, name in wanted.items():
        recorded_name = getattr(config.backends, stage)
        if name is None or name == recorded_name:
            names[stage] = recorded_name
            if not (config.mode == "rgbd" and stage in ("geometry", "scorer")):  # not built
                _note_injected(stage, recorded_name, recorded_labels.get(stage), notes)
            continue
        names[stage] = name
        if name == RECORDED:
            injected[stage] = recorded_backend(stage, rec)
        else:
            options[stage] = _options_for(stage, name, rec, config)
    return _BackendChoice(names, injected, options)


def _drop_unserialisable(options: dict[str, dict[str, Any]], notes: list[str]) -> None:
    """Leave out (and note) the backend options the recording could not hold."""
    for stage, kwargs in options.items():
        for key in [k for k, v in kwargs.items() if is_unserialisable(v)]:
            notes.append(f"{stage} option {key!r} could not be recorded and is left out")
            del kwargs[key]


def _note_provenance(rec: Recording, notes: list[str]) -> None:
    """Note an incomplete recording, and sources other than those that recorded it."""
    if not rec.complete:
        notes.append("the recording is incomplete (the recorded episode did not finish)")
    recorded_code = rec.manifest.get("code_fingerprint")
    if recorded_code is not None and recorded_code != code_fingerprint():
        notes.append(
            "the graspview sources differ from those that recorded this episode (code fingerprint "
            f"{recorded_code} vs {code_fingerprint()}): changes may come from the code alone"
        )


def _plan_replay(
    rec: Recording,
    wanted: dict[str, str | None],
    backend_options: dict[str, dict[str, Any]] | None,
) -> _ReplayPlan:
    """The recorded configuration with the wanted backends and options, and the notes on it."""
    config = rec.config()
    notes: list[str] = []
    choice = _choose_backends(rec, config, wanted, notes)
    options = choice.options
    for stage, kwargs in (backend_options or {}).items():
        options[stage] = dict(kwargs)
    _drop_unserialisable(options, notes)
    config = replace(config, backends=replace(config.backends, **choice.names, options=options))
    _note_provenance(rec, notes)
    return _ReplayPlan(config, choice.injected, notes)


def replay_episode(
    recording: Recording | Path | str,
    *,
    geometry: str | None = None,
    scorer: str | None = None,
    segmentation: str | None = None,
    grounding: str | None = None,
    planner: str | None = None,
    backend_options: dict[str, dict[str, Any]] | None = None,
    kinematics: bool = True,
    progress: Callable[[str], None] | None = None,
) -> ReplayOutcome:
    """Re-run the recorded episode's perception and planning; see the module docstring.

    A backend left ``None`` is the recorded one (built again from the registry with the recorded
    options); ``"recorded"`` serves the recorded outputs for the same inputs (every stage).
    ``backend_options`` replaces a stage's keyword arguments.
    """
    from graspview.pipeline import GraspView

    rec, query = _open_replayable(recording)
    wanted = {
        "geometry": geometry,
        "scorer": scorer,
        "segmentation": segmentation,
        "grounding": grounding,
        "planner": planner,
    }
    plan = _plan_replay(rec, wanted, backend_options)
    robot = ReplayRobot(rec, kinematics=kinematics)
    truth = (
        ReplayTruth(rec, robot.divergences) if rec.manifest.get("truth_visible_fraction") else None
    )
    system = GraspView(
        plan.config,
        grounder=plan.injected.get("grounding"),
        segmenter=plan.injected.get("segmentation"),
        reconstructor=plan.injected.get("geometry"),
        scorer=plan.injected.get("scorer"),
        planner=plan.injected.get("planner"),
        truth_visible_fraction=truth,
        progress=progress,
    )
    scene = from_json_value(rec.manifest.get("scene")) or {}
    result = system.run(robot, query, scene=scene)
    artifacts = system.last_artifacts
    report = compare_to_recording(rec, result, artifacts, robot.divergences, robot.served_views)
    report["notes"] = plan.notes
    return ReplayOutcome(result, artifacts, report, list(robot.divergences))
