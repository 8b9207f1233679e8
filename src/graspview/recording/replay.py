"""Replay a recorded episode through perception and planning offline, and report what changed.

:class:`ReplayRobot` implements the :class:`~graspview.robots.base.Robot` protocol from a
:class:`~graspview.recording.format.Recording`:

- ``capture`` serves the recorded view taken at the robot's (virtual) current pose; when the
  pipeline asks from a pose that was never captured (another backend chose another NBV) it serves
  the recorded view of that step, so perception still runs, and records the divergence;
- ``check_*`` answer from the recorded answers for the same pose; for a pose the recording never
  checked they answer with our Gen3 kinematics in an empty cell (IK, joint limits, workspace, table
  and self collision, NO scene collision), labelled as such in the answer and the divergences;
- ``move_*`` never move anything: a recorded move returns its recorded answer and the robot state
  recorded after it. A perception move the recording did not make is answered by the kinematics;
  a grasp motion it did not make is refused (``fault``), because its physical outcome is unknown;
- gripper calls are answered from the recording while execution follows it.

:func:`replay_episode` runs the pipeline on it (optionally with other backends, or with the
``recorded`` backends that serve the recorded model outputs for the same inputs) and
:func:`compare_to_recording` reports per NBV step the chosen candidate and scores, lambda, the
target mask IoU, the planned grasp and the final status against the recording.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.geometry.se3 import inv_pose, rotation_angle
from graspview.perception.base import (
    EmptyMaskError,
    Mask,
    Prompts,
    Reconstruction,
    ReconstructionHints,
    TargetNotFound,
    ViewScore,
)
from graspview.recording.format import (
    Recording,
    RecordingError,
    code_fingerprint,
    from_json_value,
    image_crc32,
    is_unserialisable,
    plain_json,
)
from graspview.robots.base import GripperState, MotionResult, MotionStatus, Observation

FloatArray = NDArray[np.float64]
POSE_TOL = 1e-7  # recorded poses are exact float64 JSON; this only absorbs nothing-but-rounding
SAME_TOL = 1e-9  # "identical" in the report: relative float tolerance for scores and lambda
KINEMATICS_LABEL = "replay kinematics (Gen3 in an empty cell: no scene collision)"
RECORDED = "recorded"  # backend name that serves the recorded model outputs


class ReplayMissingError(GraspViewError):
    """The replay needs something the recording does not hold."""


@dataclass(frozen=True)
class Divergence:
    """A place where the replayed episode asked for something the recording did not do."""

    kind: str  # capture_pose_mismatch, check_unrecorded, move_unrecorded, execution_unrecorded,
    #            gripper_unrecorded, truth_unrecorded, no_view_left
    method: str
    detail: str
    T_requested: list[list[float]] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "method": self.method,
            "detail": self.detail,
            "T_requested": self.T_requested,
        }


def _pose(value: Any) -> FloatArray:
    return np.asarray(value, dtype=np.float64)


def _checked_pose(value: Any, what: str) -> FloatArray:
    T = _pose(value)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{what} is not a finite 4x4 pose")
    return T


def _same_pose(A: FloatArray, B: Any, tol: float = POSE_TOL) -> bool:
    return B is not None and float(np.max(np.abs(A - _pose(B)))) <= tol


class _CallBook:
    """Recorded calls of one method, matched by pose; each is served once before it is reused."""

    def __init__(self, entries: Sequence[dict[str, Any]]) -> None:
        self.entries = [e for e in entries if e.get("T") is not None]
        self.poses = np.array([e["T"] for e in self.entries], dtype=np.float64).reshape(-1, 4, 4)
        self.used: set[int] = set()

    def match(self, T: FloatArray, **extra: Any) -> dict[str, Any] | None:
        close = np.max(np.abs(self.poses - T), axis=(1, 2)) <= POSE_TOL
        hits = [
            self.entries[i]
            for i in np.flatnonzero(close)
            if all(self.entries[i].get(k) == v for k, v in extra.items())
        ]
        if not hits:
            return None
        for e in hits:
            if e["seq"] not in self.used:
                self.used.add(e["seq"])
                return e
        return hits[-1]


def _motion(entry: dict[str, Any]) -> MotionResult:
    q = entry.get("q")
    return MotionResult(
        MotionStatus(entry["status"]),
        str(entry.get("reason", "")),
        None if q is None else np.asarray(q, dtype=np.float64),
    )


class ReplayRobot:
    """A :class:`Robot` answering from a recording (see the module docstring)."""

    def __init__(self, recording: Recording, *, kinematics: bool = True) -> None:
        self.recording = recording
        robot = recording.manifest.get("robot") or {}
        if not isinstance(robot, dict) or "initial" not in robot or "K" not in robot:
            raise RecordingError(f"{recording.root}/manifest.json lacks the robot description")
        self._robot = robot
        where = recording.root / "manifest.json"
        try:
            initial = robot["initial"]
            self._T_cam = _checked_pose(initial["T_base_cam"], "robot.initial.T_base_cam")
            self._T_tcp = _checked_pose(initial["T_base_tcp"], "robot.initial.T_base_tcp")
            self._q = _pose(initial["q"]).reshape(-1)
            K = _pose(robot["K"])
            h, w = (int(v) for v in robot["image_hw"])
            if K.shape != (3, 3) or not np.all(np.isfinite(K)) or h < 1 or w < 1:
                raise ValueError(f"K {K.shape} / image_hw ({h}, {w}) unusable")
            # The TCP is rigidly mounted w.r.t. the camera: unrecorded moves keep this offset.
            self._T_cam_tcp = inv_pose(self._T_cam) @ self._T_tcp
            self._books = {
                m: _CallBook(recording.robot_calls(m))
                for m in ("check_camera_pose", "check_tcp_pose", "move_camera_to", "move_tcp_to")
            }
        except RecordingError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise RecordingError(
                f"{where}: the robot description or a robot call is malformed "
                f"({type(exc).__name__}: {exc})"
            ) from exc
        self._grippers = {m: recording.robot_calls(m) for m in ("open_gripper", "close_gripper")}
        self._cursor = -1  # seq of the last recorded execution call served
        self._execution_diverged = False
        self._use_kinematics = kinematics
        self._kinematics: Any = None
        self._kinematics_error = ""
        self.divergences: list[Divergence] = []
        self.served_views: list[int] = []  # replay capture i served recorded view served_views[i]

    # --- protocol properties and queries ---------------------------------------------------------
    @property
    def name(self) -> str:
        return f"replay of {self._robot.get('name', 'robot')}"

    @property
    def K(self) -> FloatArray:
        return _pose(self._robot["K"])

    @property
    def image_hw(self) -> tuple[int, int]:
        h, w = self._robot["image_hw"]
        return int(h), int(w)

    @property
    def T_ee_cam(self) -> FloatArray:
        return _pose(self._robot["T_ee_cam"])

    def joint_positions(self) -> FloatArray:
        return self._q.copy()

    def T_base_cam(self) -> FloatArray:
        return self._T_cam.copy()

    def T_base_tcp(self) -> FloatArray:
        return self._T_tcp.copy()

    # --- state ---------------------------------------------------------------------------------
    def _set_state(self, state: dict[str, Any] | None) -> None:
        if not state:
            return
        self._T_cam = _pose(state["T_base_cam"])
        self._T_tcp = _pose(state["T_base_tcp"])
        if state.get("q") is not None:
            self._q = _pose(state["q"])

    def _diverge(self, kind: str, method: str, detail: str, T: FloatArray | None = None) -> None:
        self.divergences.append(
            Divergence(kind, method, detail, None if T is None else np.asarray(T).tolist())
        )

    # --- kinematics for unrecorded checks --------------------------------------------------------
    def _kinematic_check(self, T: FloatArray, frame: str) -> MotionResult:
        if not self._use_kinematics:
            return MotionResult(
                MotionStatus.FAULT, f"replay: this {frame} pose was not checked in the recording"
            )
        robot = self._kinematic_robot()
        if robot is None:
            return MotionResult(
                MotionStatus.FAULT,
                f"replay: this {frame} pose was not checked in the recording and no kinematics "
                f"are available ({self._kinematics_error})",
            )
        try:
            robot.set_joint_positions(self._q)  # seed IK from where the recorded arm was
        except ValueError:
            robot.home()
        res = robot.check_camera_pose(T) if frame == "camera" else robot.check_tcp_pose(T)
        return replace(res, reason=f"{KINEMATICS_LABEL}: {res.reason}".rstrip(": "))

    def _kinematic_robot(self) -> Any:
        if self._kinematics is None and not self._kinematics_error:
            try:
                from graspview.geometry.camera import fov_deg
                from graspview.sim.robot import SimRobot
                from graspview.sim.world import CameraConfig, build_world

                h, w = self.image_hw
                _, fovy = fov_deg(self.K, w, h)
                camera = CameraConfig(
                    width=w,
                    height=h,
                    fovy_deg=fovy,
                    T_ee_cam=tuple(tuple(float(x) for x in row) for row in self.T_ee_cam),
                )
                self._kinematics = SimRobot(
                    build_world([], camera=camera, textured=False), with_truth=False
                )
            except Exception as exc:  # no mujoco or no assets: unrecorded checks are refused
                self._kinematics_error = f"{type(exc).__name__}: {exc}"
        return self._kinematics

    # --- checks --------------------------------------------------------------------------------
    def _check(
        self, method: str, T_in: FloatArray, frame: str, options: dict[str, Any] | None = None
    ) -> MotionResult:
        T = _pose(T_in)
        entry = self._books[method].match(T, options=plain_json(options) if options else None)
        if entry is not None:
            return _motion(entry)
        res = self._kinematic_check(T, frame)
        self._diverge("check_unrecorded", method, f"answered by kinematics: {res.status.value}", T)
        return res

    def check_camera_pose(self, T_base_cam: FloatArray) -> MotionResult:
        return self._check("check_camera_pose", T_base_cam, "camera")

    def check_tcp_pose(self, T_base_tcp: FloatArray, **options: Any) -> MotionResult:
        """``options``: robot-specific keywords, matched against those recorded with the call."""
        return self._check("check_tcp_pose", T_base_tcp, "tcp", options)

    # --- moves -----------------------------------------------------------------------------------
    def move_camera_to(self, T_base_cam: FloatArray) -> MotionResult:
        T = _pose(T_base_cam)
        entry = self._books["move_camera_to"].match(T)
        if entry is not None:
            self._set_state(entry.get("after"))
            return _motion(entry)
        for i, record in enumerate(self.recording.view_records):
            if _same_pose(T, record["T_base_cam"]):
                self._diverge("move_unrecorded", "move_camera_to", f"back to recorded view {i}", T)
                view = self.recording.view(i)
                self._set_state(self._view_state(view))
                return MotionResult(MotionStatus.OK, f"replay: returned to recorded view {i}")
        if len(set(self.served_views)) >= len(self.recording):
            self._diverge("no_view_left", "move_camera_to", "every recorded view was served", T)
            return MotionResult(
                MotionStatus.FAULT, "replay: the recording holds no further view to capture"
            )
        res = self._kinematic_check(T, "camera")
        self._diverge(
            "move_unrecorded", "move_camera_to", f"answered by kinematics: {res.status.value}", T
        )
        if res.ok:
            self._T_cam = T.copy()
            self._T_tcp = T @ self._T_cam_tcp
            if res.q is not None:
                self._q = np.asarray(res.q, dtype=np.float64)
        return res

    def move_tcp_to(self, T_base_tcp: FloatArray, *, linear: bool = False) -> MotionResult:
        T = _pose(T_base_tcp)
        entry = None
        if not self._execution_diverged:
            entry = self._books["move_tcp_to"].match(T, linear=bool(linear))
        if entry is not None:
            self._set_state(entry.get("after"))
            self._cursor = max(self._cursor, int(entry["seq"]))
            return _motion(entry)
        self._execution_diverged = True
        self._diverge(
            "execution_unrecorded",
            "move_tcp_to",
            "a grasp motion the recording did not make: refused (physical outcome unknown)",
            T,
        )
        return MotionResult(
            MotionStatus.FAULT,
            "replay: this motion was not executed in the recording, its outcome is unknown",
        )

    # --- gripper ---------------------------------------------------------------------------------
    def _gripper(self, method: str) -> GripperState:
        if not self._execution_diverged:
            for entry in self._grippers[method]:
                if int(entry["seq"]) > self._cursor:
                    self._cursor = int(entry["seq"])
                    self._set_state(entry.get("after"))
                    return GripperState(float(entry["width_m"]), bool(entry["holding"]))
        self._diverge("gripper_unrecorded", method, "answered as empty (outcome unknown)")
        widths = [float(e["width_m"]) for e in self._grippers["open_gripper"]]
        if method == "open_gripper":
            return GripperState(max(widths, default=0.085), False)
        return GripperState(0.0, False)

    def open_gripper(self) -> GripperState:
        return self._gripper("open_gripper")

    def close_gripper(self) -> GripperState:
        return self._gripper("close_gripper")

    # --- capture ---------------------------------------------------------------------------------
    @staticmethod
    def _view_state(view: Any) -> dict[str, Any]:
        return {
            "T_base_cam": view.observation.T_base_cam,
            "T_base_tcp": view.T_base_tcp,
            "q": view.joint_positions,
        }

    def capture(self) -> Observation:
        records = self.recording.view_records
        served = set(self.served_views)
        at_pose = [i for i, r in enumerate(records) if _same_pose(self._T_cam, r["T_base_cam"])]
        fresh = [i for i in at_pose if i not in served]
        if fresh:
            index = fresh[0]
        else:
            unserved = [i for i in range(len(records)) if i not in served]
            if not unserved:
                if at_pose:
                    index = at_pose[0]
                else:
                    self._diverge("no_view_left", "capture", "every recorded view was served")
                    raise ReplayMissingError(
                        f"the recording has {len(records)} views and every one was served; "
                        "there is no image for this capture"
                    )
            else:
                index = unserved[0]
                self._diverge(
                    "capture_pose_mismatch",
                    "capture",
                    f"no recorded view at the requested pose: served recorded view {index}",
                    self._T_cam,
                )
        view = self.recording.view(index)
        self.served_views.append(index)
        state = self._view_state(view)
        if state["T_base_tcp"] is None:  # the camera pose always holds; the TCP follows rigidly
            state["T_base_tcp"] = view.observation.T_base_cam @ self._T_cam_tcp
        self._set_state(state)
        return view.observation


class ReplayTruth:
    """The sim-only ``truth_visible_fraction`` answered from the recording's truth calls."""

    def __init__(self, recording: Recording, divergences: list[Divergence]) -> None:
        self._book = _CallBook(
            [c for c in recording.calls if c["kind"] == "truth" and "value" in c]
        )
        self._divergences = divergences

    def __call__(self, T_base_cam: FloatArray) -> float:
        T = _pose(T_base_cam)
        entry = self._book.match(T)
        if entry is None:
            self._divergences.append(
                Divergence(
                    "truth_unrecorded",
                    "truth_visible_fraction",
                    "the true visible fraction of this pose was not recorded",
                    T.tolist(),
                )
            )
            # NaN, not an exception: the pipeline records it as unknown (null), and the oracle
            # scorer refuses it with a clear error, without a logged traceback per candidate.
            return math.nan
        return float(entry["value"])


# --- recorded model outputs ---------------------------------------------------------------------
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
                _same_pose(T, R) for T, R in zip(poses, recorded)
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


# --- running a replay ----------------------------------------------------------------------------
@dataclass
class ReplayOutcome:
    result: Any  # EpisodeResult
    artifacts: Any  # EpisodeArtifacts
    report: dict[str, Any]
    divergences: list[Divergence] = field(default_factory=list)


def _scene_objects(recording: Recording, config: Any) -> Any:
    """The scene's object records (name, kind, colour, transparent) for sim backends."""
    for stage in ("geometry", "grounding"):
        objects = config.backend_options.get(stage, {}).get("objects")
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

    rec = recording if isinstance(recording, Recording) else Recording.open(recording)
    rec.verify()  # every view and arrays file readable: a damaged recording is refused now
    query = rec.manifest.get("query")
    if not isinstance(query, str) or not query.strip():
        # Without it the replay would "run" to invalid_input and report that as a replay.
        raise RecordingError(f"{rec.root / 'manifest.json'} holds no query (got {query!r})")
    config = rec.config()
    wanted = {
        "geometry": geometry,
        "scorer": scorer,
        "segmentation": segmentation,
        "grounding": grounding,
        "planner": planner,
    }
    options = {k: dict(v) for k, v in config.backend_options.items()}
    notes: list[str] = []
    injected: dict[str, Any] = {}
    names: dict[str, str] = {}
    recorded_labels = rec.manifest.get("backend_labels", {})
    for stage, name in wanted.items():
        recorded_name = getattr(config, stage)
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
    for stage, kwargs in (backend_options or {}).items():
        options[stage] = dict(kwargs)
    for stage, kwargs in options.items():
        for key in [k for k, v in kwargs.items() if is_unserialisable(v)]:
            notes.append(f"{stage} option {key!r} could not be recorded and is left out")
            del kwargs[key]
    config = replace(config, **names, backend_options=options)
    if not rec.complete:
        notes.append("the recording is incomplete (the recorded episode did not finish)")
    recorded_code = rec.manifest.get("code_fingerprint")
    if recorded_code is not None and recorded_code != code_fingerprint():
        notes.append(
            "the graspview sources differ from those that recorded this episode (code fingerprint "
            f"{recorded_code} vs {code_fingerprint()}): changes may come from the code alone"
        )
    robot = ReplayRobot(rec, kinematics=kinematics)
    truth = (
        ReplayTruth(rec, robot.divergences) if rec.manifest.get("truth_visible_fraction") else None
    )
    system = GraspView(
        config,
        grounder=injected.get("grounding"),
        segmenter=injected.get("segmentation"),
        reconstructor=injected.get("geometry"),
        scorer=injected.get("scorer"),
        planner=injected.get("planner"),
        truth_visible_fraction=truth,
        progress=progress,
    )
    scene = from_json_value(rec.manifest.get("scene")) or {}
    result = system.run(robot, query, scene=scene)
    artifacts = system.last_artifacts
    report = compare_to_recording(rec, result, artifacts, robot.divergences, robot.served_views)
    report["notes"] = notes
    return ReplayOutcome(result, artifacts, report, list(robot.divergences))


# --- comparing -----------------------------------------------------------------------------------
def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=SAME_TOL, abs_tol=1e-12)


def _chosen_summary(step: dict[str, Any] | None) -> dict[str, Any] | None:
    if step is None:
        return None
    candidates = step["candidates"]
    chosen = step["chosen"]
    scored = [c for c in candidates if c["feasible"]]
    best = candidates[chosen] if chosen is not None else None
    return {
        "chosen": chosen,
        "chosen_score": None if best is None else best["score"],
        "chosen_T_base_cam": None if best is None else best["T_base_cam"],
        "candidates": len(candidates),
        "feasible": len(scored),
    }


def _compare_steps(recorded: list[dict[str, Any]], replayed: list[dict[str, Any]]) -> list[Any]:
    rows = []
    for k in range(max(len(recorded), len(replayed))):
        a = recorded[k] if k < len(recorded) else None
        b = replayed[k] if k < len(replayed) else None
        row: dict[str, Any] = {
            "step": k,
            "recorded": _chosen_summary(a),
            "replay": _chosen_summary(b),
        }
        same_candidates = (
            a is not None
            and b is not None
            and len(a["candidates"]) == len(b["candidates"])
            and all(
                _same_pose(_pose(x["T_base_cam"]), y["T_base_cam"], 1e-9)
                for x, y in zip(a["candidates"], b["candidates"])
            )
        )
        row["same_candidates"] = bool(same_candidates)
        if same_candidates and a is not None and b is not None:
            diffs = [
                abs(x["score"] - y["score"])
                for x, y in zip(a["candidates"], b["candidates"])
                if x["score"] is not None and y["score"] is not None
            ]
            row["max_score_diff"] = max(diffs, default=0.0)
            row["same_feasibility"] = all(
                x["feasible"] == y["feasible"] for x, y in zip(a["candidates"], b["candidates"])
            )
        ra, rb = row["recorded"], row["replay"]
        row["same_choice"] = bool(
            ra is not None
            and rb is not None
            and (
                (ra["chosen"] is None and rb["chosen"] is None)
                or (
                    ra["chosen_T_base_cam"] is not None
                    and rb["chosen_T_base_cam"] is not None
                    and _same_pose(_pose(ra["chosen_T_base_cam"]), rb["chosen_T_base_cam"], 1e-9)
                )
            )
        )
        if (
            ra is not None
            and rb is not None
            and ra["chosen_T_base_cam"] is not None
            and rb["chosen_T_base_cam"] is not None
        ):
            Ta, Tb = _pose(ra["chosen_T_base_cam"]), _pose(rb["chosen_T_base_cam"])
            row["chosen_view_diff"] = {
                "translation_m": float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])),
                "rotation_deg": math.degrees(float(rotation_angle(Ta[:3, :3], Tb[:3, :3]))),
            }
        # Same candidates, feasibility and every score to float tolerance.
        row["same_scores"] = bool(
            same_candidates
            and row.get("same_feasibility", False)
            and a is not None
            and b is not None
            and all(
                _close(x["score"], y["score"]) for x, y in zip(a["candidates"], b["candidates"])
            )
        )
        rows.append(row)
    return rows


def _mask_iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float | None:
    if a.shape != b.shape:
        return None
    union = int(np.logical_or(a, b).sum())
    if union == 0:
        return 1.0  # both empty: the same (absent) target
    return int(np.logical_and(a, b).sum()) / union


def _grasp_summary(grasp: dict[str, Any] | None) -> dict[str, Any] | None:
    if grasp is None:
        return None
    return {k: grasp.get(k) for k in ("rank", "score", "width_m", "status", "T_base_tcp")}


def _compare_grasps(a: dict[str, Any] | None, b: dict[str, Any] | None) -> dict[str, Any]:
    out: dict[str, Any] = {"recorded": _grasp_summary(a), "replay": _grasp_summary(b)}
    if a is None or b is None:
        out["same"] = a is None and b is None
        return out
    Ta, Tb = _pose(a["T_base_tcp"]), _pose(b["T_base_tcp"])
    out["translation_diff_m"] = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    out["rotation_diff_deg"] = math.degrees(float(rotation_angle(Ta[:3, :3], Tb[:3, :3])))
    out["width_diff_m"] = float(b["width_m"] - a["width_m"])
    out["same"] = bool(
        _same_pose(Ta, Tb, 1e-9)
        and _close(a["width_m"], b["width_m"])
        and a.get("rank") == b.get("rank")
    )
    return out


def compare_to_recording(
    recording: Recording,
    result: Any,
    artifacts: Any,
    divergences: Sequence[Divergence] = (),
    served_views: Sequence[int] = (),
) -> dict[str, Any]:
    """What changed between the recorded episode and its replay (``replay_report.json``)."""
    # A recording cut short (a crash on the real robot) has no result: compare with nothing.
    recorded = recording.result or {"backends": recording.manifest.get("backend_labels", {})}
    replayed = result.to_dict()
    steps = _compare_steps(recorded.get("nbv_steps", []), replayed.get("nbv_steps", []))
    lam_a, lam_b = recorded.get("lambda"), replayed.get("lambda")
    masks = recording.final_arrays().get("captured_masks")
    views = []
    for i, replay_mask in enumerate(artifacts.captured_masks if artifacts is not None else ()):
        source = served_views[i] if i < len(served_views) else i
        iou = None
        if masks is not None and source < len(masks):
            iou = _mask_iou(np.asarray(masks[source], bool), np.asarray(replay_mask, bool))
        views.append({"replay_view": i, "recorded_view": source, "mask_iou": iou})
    grasp = _compare_grasps(recorded.get("chosen_grasp"), replayed.get("chosen_grasp"))
    changed = {
        stage: {
            "recorded": recorded["backends"].get(stage),
            "replay": replayed["backends"].get(stage),
        }
        for stage in sorted(set(recorded.get("backends", {})) | set(replayed.get("backends", {})))
        if recorded["backends"].get(stage) != replayed["backends"].get(stage)
    }
    counts = Counter(d.kind for d in divergences)
    execution_followed = counts["execution_unrecorded"] == 0 and counts["gripper_unrecorded"] == 0
    identical = (
        all(row["same_choice"] and row["same_scores"] for row in steps)
        and _close(lam_a, lam_b)
        and recorded.get("grasp_view") == replayed.get("grasp_view")
        and grasp["same"]
        and recorded.get("status") == replayed.get("status")
        and all(v["mask_iou"] in (None, 1.0) for v in views)
        and not divergences
        and recording.result is not None
    )
    return {
        "recording": str(recording.root),
        "schema_version": recording.manifest.get("schema_version"),
        "recorded_with": recording.manifest.get("graspview_version"),
        "recorded_result_available": recording.result is not None,
        "query": recording.manifest.get("query"),
        "backends": {"recorded": recorded.get("backends"), "replay": replayed.get("backends")},
        "changed_backends": changed,
        "identical_decisions": bool(identical),
        "nbv_steps": steps,
        "nbv_count": {"recorded": recorded.get("nbv_count"), "replay": replayed.get("nbv_count")},
        "lambda": {
            "recorded": lam_a,
            "replay": lam_b,
            "abs_diff": None if lam_a is None or lam_b is None else abs(lam_b - lam_a),
            "rel_diff": None
            if lam_a is None or lam_b is None or lam_a == 0
            else abs(lam_b - lam_a) / abs(lam_a),
            "source": {
                "recorded": recorded.get("lambda_source"),
                "replay": replayed.get("lambda_source"),
            },
        },
        "views": views,
        "grasp_view": {
            "recorded": recorded.get("grasp_view"),
            "replay": replayed.get("grasp_view"),
        },
        "grasp": grasp,
        "status": {
            "recorded": recorded.get("status"),
            "replay": replayed.get("status"),
            "replay_reason": replayed.get("reason"),
            "same": recorded.get("status") == replayed.get("status"),
            # False: the replay tried grasps the recording never executed; its status then says
            # only that they could not be replayed, not what would have happened physically.
            "execution_followed_recording": execution_followed,
        },
        "divergence_counts": dict(counts),
        "divergences": [d.to_dict() for d in divergences],
    }


def _ranked(rank: Any) -> str:
    """A stored 0-based rank as people count it ("1st" for 0); "?" when absent."""
    from graspview.episode import ordinal

    return "?" if rank is None else ordinal(int(rank) + 1)


def _f(x: float | None, spec: str = ".4f") -> str:
    return "n/a" if x is None else format(x, spec)


def summary_text(report: dict[str, Any]) -> str:
    """A short human summary of :func:`compare_to_recording`'s report."""
    lines = [f"replay of {report['recording']} (query {report['query']!r})"]
    for stage, pair in report["changed_backends"].items():
        lines.append(f"backend {stage}: {pair['recorded']} -> {pair['replay']}")
    for row in report["nbv_steps"]:
        a, b = row["recorded"], row["replay"]
        fa = "none" if a is None else f"candidate {a['chosen']} (S={_f(a['chosen_score'], '.3f')})"
        fb = "none" if b is None else f"candidate {b['chosen']} (S={_f(b['chosen_score'], '.3f')})"
        moved = row.get("chosen_view_diff")
        if moved is not None and not row["same_choice"]:
            fb += f", {100 * moved['translation_m']:.1f} cm / {moved['rotation_deg']:.0f} deg away"
        lines.append(
            f"NBV {row['step'] + 1}: recorded {fa}, replay {fb}"
            + ("" if row["same_choice"] else "  CHANGED")
            + ("" if row["same_scores"] or not row["same_choice"] else "  (scores changed)")
        )
    lam = report["lambda"]
    lines.append(
        f"lambda: recorded {_f(lam['recorded'])}, replay {_f(lam['replay'])} "
        f"(relative difference {_f(lam['rel_diff'], '.2e')})"
    )
    ious = [v["mask_iou"] for v in report["views"]]
    lines.append("target mask IoU per view: " + (", ".join(_f(x, ".3f") for x in ious) or "none"))
    g = report["grasp"]
    gv = report["grasp_view"]
    if g["recorded"] is not None and g["replay"] is not None:
        lines.append(
            f"grasp (view {gv['recorded']} -> {gv['replay']}): the "
            f"{_ranked(g['recorded']['rank'])} -> {_ranked(g['replay']['rank'])} ranked grasp, "
            f"position diff {1e3 * g['translation_diff_m']:.1f} mm, "
            f"rotation diff {g['rotation_diff_deg']:.1f} deg, width "
            f"{_f(g['recorded']['width_m'], '.3f')} -> {_f(g['replay']['width_m'], '.3f')} m"
        )
    else:
        lines.append(
            f"grasp: recorded {'none' if g['recorded'] is None else 'planned'}, "
            f"replay {'none' if g['replay'] is None else 'planned'}"
        )
    s = report["status"]
    lines.append(
        f"status: recorded {s['recorded']}, replay {s['replay']}"
        + ("" if s["execution_followed_recording"] else " (replay tried unrecorded grasps)")
    )
    counts = report["divergence_counts"]
    lines.append(
        "divergences: "
        + (", ".join(f"{k} x{v}" for k, v in sorted(counts.items())) if counts else "none")
    )
    for note in report.get("notes", []):
        lines.append(f"note: {note}")
    lines.append(
        "verdict: IDENTICAL decisions" if report["identical_decisions"] else "verdict: CHANGED"
    )
    return "\n".join(lines)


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
