"""The ``recorded`` backends: each serves a recording's model outputs for the same inputs.

A room of its own because these stand in for the perception and planning backends (grounding,
segmentation, geometry, scorer, planner), not for the robot: a replay with ``--geometry recorded``
(say) reruns everything else on the outputs the recorded models gave, so an episode recorded with
VGGT and SAM 2 on a GPU replays on a laptop. :func:`recorded_backend` picks the one of a stage.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.perception.base import (
    EmptyMaskError,
    Mask,
    Prompts,
    Reconstruction,
    ReconstructionHints,
    TargetNotFound,
    ViewScore,
)
from graspview.recording.format import Recording, RecordingError, image_crc32
from graspview.recording.replay_robot import ReplayMissingError, same_pose

FloatArray = NDArray[np.float64]

RECORDED = "recorded"  # backend name that serves the recorded model outputs


def _recorded_error(entry: dict[str, Any], query: str = "") -> Exception:
    error = entry["error"]
    message = f"recorded {error.get('type')}: {error.get('message')}"
    if error.get("type") == "TargetNotFound":
        return TargetNotFound(query, message)
    if error.get("type") == "EmptyMaskError":
        return EmptyMaskError(message)
    import graspview.perception.base as perception

    # Errors the pipeline turns into a status are raised as the same type.
    typed = getattr(perception, str(error.get("type")), None)
    if isinstance(typed, type) and issubclass(typed, GraspViewError):
        try:
            return typed(message)
        except TypeError:
            pass
    return GraspViewError(message)


class _RecordedBackend:
    stage = ""

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self.calls = recording.model_calls(self.stage)
        label = recording.manifest.get("backend_labels", {}).get(self.stage, "?")
        self.name = f"{RECORDED} ({label})"
        # Flags the pipeline reads off the backend (e.g. ``requires_baseline``) as recorded.
        attributes = recording.manifest.get("backend_attributes", {}).get(self.stage, {})
        for key, value in attributes.items():
            setattr(self, key, value)

    def _find(self, key: str, value: Any) -> dict[str, Any]:
        for entry in self.calls:
            if entry.get(key) == value:
                return entry
        raise ReplayMissingError(
            f"the recording holds no {self.stage} output for these inputs ({key} {value}); "
            "the recorded backend serves only what was recorded"
        )

    def _arrays(self, entry: dict[str, Any]) -> dict[str, NDArray[Any]]:
        if not entry.get("arrays"):
            raise ReplayMissingError(
                f"the recording kept no {self.stage} arrays (recorded with model_outputs=False)"
            )
        return self.recording.arrays(entry["arrays"])


class RecordedGrounder(_RecordedBackend):
    """Serves the recorded grounding prompts of each recorded image."""

    stage = "grounding"

    def ground(self, image: NDArray[np.uint8], query: str) -> Prompts:
        entry = self._find("image_crc32", image_crc32(image))
        if "error" in entry:
            raise _recorded_error(entry, query)
        p = entry["prompts"]
        return Prompts(
            boxes=np.asarray(p["boxes"], dtype=np.float64).reshape(-1, 4),
            points=np.asarray(p["points"], dtype=np.float64).reshape(-1, 2),
            point_labels=np.asarray(p["point_labels"], dtype=np.int64).reshape(-1),
            scores=np.asarray(p["scores"], dtype=np.float64).reshape(-1),
            label=str(p.get("label", "")),
            source=str(p.get("source", "")),
        )


class RecordedSegmenter(_RecordedBackend):
    """Serves the recorded target mask of each recorded image (whatever the prompts)."""

    stage = "segmentation"

    def segment(self, image: NDArray[np.uint8], prompts: Prompts) -> Mask:
        entry = self._find("image_crc32", image_crc32(image))
        if "error" in entry:
            raise _recorded_error(entry)
        mask = self._arrays(entry)["mask"].astype(bool)
        return Mask(mask=mask, score=float(entry["score"]), source=str(entry.get("source", "")))


class RecordedGeometry(_RecordedBackend):
    """Serves the recorded reconstruction of each recorded image sequence (same order)."""

    stage = "geometry"

    def reconstruct(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> Reconstruction:
        return self._reconstruction(images)[0]

    def _reconstruction(
        self, images: Sequence[NDArray[np.uint8]]
    ) -> tuple[Reconstruction, dict[str, Any], dict[str, NDArray[Any]]]:
        entry = self._find("image_crc32s", [image_crc32(im) for im in images])
        if "error" in entry:
            raise _recorded_error(entry)
        a = self._arrays(entry)
        recon = Reconstruction(
            depth=a["depth"].astype(np.float32),
            confidence=a["confidence"].astype(np.float32),
            points_model=a["points_model"].astype(np.float32),
            T_cam_model=a["T_cam_model"].astype(np.float64),
            K=a["K"].astype(np.float64),
            grid_hw=(int(entry["grid_hw"][0]), int(entry["grid_hw"][1])),
            input_hw=(int(entry["input_hw"][0]), int(entry["input_hw"][1])),
            is_metric=bool(entry["is_metric"]),
            source=str(entry.get("source", "")),
            input_to_grid=a.get("input_to_grid"),
        )
        return recon, entry, a


@dataclass(frozen=True)
class _EmulatedOutput:
    reconstruction: Reconstruction
    scale_m_per_unit: float
    T_cam_model_true: FloatArray


class RecordedEmulatedGeometry(RecordedGeometry):
    """Recorded emulated geometry: also serves the true scale the emulator reported."""

    def emulate(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> _EmulatedOutput:
        recon, entry, arrays = self._reconstruction(images)
        return _EmulatedOutput(
            recon,
            float(entry["scale_m_per_unit"]),
            arrays.get("T_cam_model_true", np.tile(np.eye(4), (recon.num_views, 1, 1))),
        )


class RecordedScorer(_RecordedBackend):
    """Serves the recorded view scores when the same candidate poses are scored again (a VLM
    episode replayed without the VLM, e.g. to change the planner)."""

    stage = "scorer"

    def score(self, views: Sequence[Any], context: Any) -> list[ViewScore]:
        poses = [np.asarray(v.T_base_cam, dtype=np.float64) for v in views]
        for entry in self.calls:
            recorded = entry.get("poses") or []
            if len(recorded) == len(poses) and all(
                same_pose(T, R) for T, R in zip(poses, recorded)
            ):
                if "error" in entry:
                    raise _recorded_error(entry)
                return [
                    ViewScore(
                        float(s["s_vis"]),
                        float(s["s_grasp"]),
                        float(s["s_occl"]),
                        str(s.get("note", "")),
                    )
                    for s in entry["scores"]
                ]
        raise ReplayMissingError(
            f"the recording holds no scores for these {len(poses)} candidate poses; the recorded "
            "scorer serves only the candidates that were scored when recording"
        )


class RecordedPlanner(_RecordedBackend):
    """Serves the recorded grasp set when the same object cloud is planned on again."""

    stage = "planner"

    def plan(
        self,
        object_points_cam: NDArray[np.float64],
        scene_points_cam: NDArray[np.float64],
        **kwargs: Any,
    ) -> Any:
        from graspview.grasping.base import GraspSet

        key = image_crc32(np.asarray(object_points_cam, dtype=np.float64))
        entry = self._find("object_points_crc32", key)
        if "error" in entry:
            raise _recorded_error(entry)
        rows = self._arrays(entry)["grasp_rows"]
        return GraspSet(rows, frame=str(entry.get("frame", "cam")), reason=entry.get("reason", ""))


def recorded_backend(stage: str, recording: Recording) -> Any:
    """The backend of ``stage`` that serves ``recording``'s model outputs."""
    if stage in ("geometry", "segmentation", "planner") and not recording.manifest.get(
        "model_outputs"
    ):
        raise RecordingError(
            f"{recording.root} was recorded without model outputs (model_outputs=False): "
            f"there is no recorded {stage} output to serve"
        )
    if stage == "grounding":
        return RecordedGrounder(recording)
    if stage == "segmentation":
        return RecordedSegmenter(recording)
    if stage == "geometry":
        emulated = any(c["method"] == "emulate" for c in recording.model_calls("geometry"))
        return (RecordedEmulatedGeometry if emulated else RecordedGeometry)(recording)
    if stage == "scorer":
        return RecordedScorer(recording)
    if stage == "planner":
        return RecordedPlanner(recording)
    raise ValueError(f"there is no '{RECORDED}' backend for the {stage} stage")
