"""Recording an episode by wrapping what the pipeline talks to: sim and real episodes record alike.

- :class:`RecordingRobot` wraps any :class:`~graspview.robots.base.Robot`: every capture (RGB,
  K, ``T_base_cam``, timestamp, sensor depth and simulator truth when present), every ``check_*``
  / ``move_*`` call with its pose and answer, every gripper call, and the robot state after each
  call that can change it.
- :meth:`EpisodeRecorder.attach` wraps the backends of a :class:`~graspview.pipeline.GraspView`
  in place (grounding prompts, masks, reconstructions, view scores, grasp sets) and its sim-only
  ``truth_visible_fraction``; :meth:`EpisodeRecorder.detach` restores them.
- :func:`record_episode` does all of it around one ``GraspView.run`` call.

The pipeline is not changed: the wrappers sit at the boundaries it already has.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.pipeline.config import shareable
from graspview.recording.format import (
    RecordingWriter,
    code_fingerprint,
    image_crc32,
    plain_json,
    pose_list,
    to_json_value,
)
from graspview.robots.base import GripperState, MotionResult, Observation, Robot

# Which methods of each stage's backend produce model outputs worth keeping.
RECORDED_METHODS: dict[str, tuple[str, ...]] = {
    "grounding": ("ground",),
    "segmentation": ("segment",),
    "geometry": ("reconstruct", "emulate"),
    "scorer": ("score",),
    "planner": ("plan",),
}
# Flags the pipeline reads off a backend (``getattr``); recorded so a replay's stand-in has them.
PROBED_ATTRIBUTES: tuple[str, ...] = ("requires_baseline",)
# GraspView attribute holding each stage's backend.
STAGE_ATTRIBUTES: dict[str, str] = {
    "grounding": "grounder",
    "segmentation": "segmenter",
    "geometry": "reconstructor",
    "scorer": "scorer",
    "planner": "planner",
}


def robot_state(robot: Robot) -> dict[str, Any]:
    """The state a replay needs to answer pose queries: camera and TCP poses, joints."""
    return {
        "T_base_cam": pose_list(robot.T_base_cam()),
        "T_base_tcp": pose_list(robot.T_base_tcp()),
        "q": np.asarray(robot.joint_positions(), dtype=np.float64).tolist(),
    }


def motion_json(result: MotionResult) -> dict[str, Any]:
    return {
        "status": result.status.value,
        "reason": result.reason,
        "q": None if result.q is None else np.asarray(result.q, dtype=np.float64).tolist(),
    }


class RecordingRobot:
    """A :class:`Robot` that forwards every call to ``robot`` and records it.

    Pose queries (``T_base_cam()``, ``joint_positions()``) are not logged one by one: the state
    after every call that can change it is, which is what a replay needs.
    """

    def __init__(self, robot: Robot, recorder: EpisodeRecorder) -> None:
        self.inner = robot
        self._recorder = recorder
        self.captures = 0

    # --- protocol properties and queries ---------------------------------------------------------
    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def K(self) -> NDArray[np.float64]:
        return self.inner.K

    @property
    def image_hw(self) -> tuple[int, int]:
        return self.inner.image_hw

    @property
    def T_ee_cam(self) -> NDArray[np.float64]:
        return self.inner.T_ee_cam

    def joint_positions(self) -> NDArray[np.float64]:
        return self.inner.joint_positions()

    def T_base_cam(self) -> NDArray[np.float64]:
        return self.inner.T_base_cam()

    def T_base_tcp(self) -> NDArray[np.float64]:
        return self.inner.T_base_tcp()

    def __getattr__(self, name: str) -> Any:
        # Backend- or robot-specific extras (``T_ee_tcp``, ``world`` in sim) pass through.
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    # --- recorded calls ------------------------------------------------------------------------
    def _log(self, method: str, t0: float, **fields: Any) -> None:
        self._recorder.log(
            {"kind": "robot", "method": method, "duration_ms": _ms_since(t0), **fields}
        )

    def check_camera_pose(self, T_base_cam: NDArray[np.float64]) -> MotionResult:
        t0 = time.perf_counter()
        res = self.inner.check_camera_pose(T_base_cam)
        self._log("check_camera_pose", t0, T=pose_list(T_base_cam), **motion_json(res))
        return res

    def check_tcp_pose(self, T_base_tcp: NDArray[np.float64], **options: Any) -> MotionResult:
        # ``options``: robot-specific keywords (the sim's ``ignore_objects``), recorded as given.
        t0 = time.perf_counter()
        res = self.inner.check_tcp_pose(T_base_tcp, **options)
        extra = {"options": options} if options else {}
        self._log("check_tcp_pose", t0, T=pose_list(T_base_tcp), **motion_json(res), **extra)
        return res

    def move_camera_to(self, T_base_cam: NDArray[np.float64]) -> MotionResult:
        t0 = time.perf_counter()
        res = self.inner.move_camera_to(T_base_cam)
        self._log(
            "move_camera_to",
            t0,
            T=pose_list(T_base_cam),
            **motion_json(res),
            after=robot_state(self.inner),
        )
        return res

    def move_tcp_to(self, T_base_tcp: NDArray[np.float64], *, linear: bool = False) -> MotionResult:
        t0 = time.perf_counter()
        res = self.inner.move_tcp_to(T_base_tcp, linear=linear)
        self._log(
            "move_tcp_to",
            t0,
            T=pose_list(T_base_tcp),
            linear=bool(linear),
            **motion_json(res),
            after=robot_state(self.inner),
        )
        return res

    def _gripper(self, method: str) -> GripperState:
        t0 = time.perf_counter()
        state: GripperState = getattr(self.inner, method)()
        self._log(
            method,
            t0,
            width_m=float(state.width_m),
            holding=bool(state.holding),
            after=robot_state(self.inner),
        )
        return state

    def open_gripper(self) -> GripperState:
        return self._gripper("open_gripper")

    def close_gripper(self) -> GripperState:
        return self._gripper("close_gripper")

    def capture(self) -> Observation:
        t0 = time.perf_counter()
        obs = self.inner.capture()
        index = self.captures
        self.captures += 1
        state = robot_state(self.inner)
        self._recorder.write_view(
            index, obs, {"T_base_tcp": state["T_base_tcp"], "joint_positions": state["q"]}
        )
        self._log("capture", t0, view=index, after=state)
        return obs


def _ms_since(t0: float) -> float:
    return round(1e3 * (time.perf_counter() - t0), 3)


class _RecordingBackend:
    """Forwards everything to ``inner``; the model-output methods of its stage are recorded.

    Methods are looked up on ``inner`` on demand, so optional hooks the pipeline probes for with
    ``getattr`` (``emulate``, ``observe``) exist on the wrapper exactly when they exist inside.
    """

    def __init__(self, inner: Any, stage: str, recorder: EpisodeRecorder) -> None:
        self._inner = inner
        self._stage = stage
        self._recorder = recorder

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        attribute = getattr(self._inner, name)
        if name in RECORDED_METHODS.get(self._stage, ()) and callable(attribute):
            return self._recorded(name, attribute)
        return attribute

    def _recorded(self, method: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            entry: dict[str, Any] = {"kind": "model", "stage": self._stage, "method": method}
            entry.update(self._recorder.describe_inputs(self._stage, args, kwargs))
            try:
                out = fn(*args, **kwargs)
            except Exception as exc:
                entry["error"] = {"type": type(exc).__name__, "message": str(exc)}
                entry["duration_ms"] = _ms_since(t0)
                self._recorder.log(entry)
                raise
            entry["duration_ms"] = _ms_since(t0)
            entry.update(self._recorder.describe_output(self._stage, method, out))
            self._recorder.log(entry)
            return out

        return call


@dataclass(frozen=True)
class RecordingSummary:
    """What a finished recording holds, and what it cost."""

    root: Path
    views: int
    calls: int
    size_bytes: int
    overhead_s: float  # wall time the episode spent on recording (copies, JSON, final flush)
    background_s: float  # time the background thread spent encoding and writing PNG/NPZ files


class EpisodeRecorder:
    """Writes one episode's recording to ``root`` (see docs/recording-format.md).

    ``model_outputs=False`` keeps only robot calls, views and scores (no reconstructions, masks or
    grasp sets): enough to replay, smaller on disk.
    """

    def __init__(self, root: Path | str, *, model_outputs: bool = True) -> None:
        self.root = Path(root)
        self.writer = RecordingWriter(self.root)
        self.model_outputs = model_outputs
        self._counters: dict[str, int] = {}
        self._manifest: dict[str, Any] = {}
        self._attached: list[tuple[Any, str, Any]] = []
        self._overhead_s = 0.0
        self._t_start = time.perf_counter()
        self.robot: RecordingRobot | None = None

    # --- wiring --------------------------------------------------------------------------------
    def wrap_robot(self, robot: Robot) -> RecordingRobot:
        self.robot = RecordingRobot(robot, self)
        return self.robot

    def attach(self, system: Any) -> None:
        """Wrap ``system``'s backends and truth hook in place (undo with :meth:`detach`)."""
        for stage, attribute in STAGE_ATTRIBUTES.items():
            backend = getattr(system, attribute, None)
            if backend is None or isinstance(backend, _RecordingBackend):
                continue
            self._attached.append((system, attribute, backend))
            setattr(system, attribute, _RecordingBackend(backend, stage, self))
        truth = getattr(system, "truth_visible_fraction", None)
        if truth is not None:
            self._attached.append((system, "truth_visible_fraction", truth))
            system.truth_visible_fraction = self._recorded_truth(truth)

    def detach(self) -> None:
        for system, attribute, original in reversed(self._attached):
            setattr(system, attribute, original)
        self._attached.clear()

    def _recorded_truth(
        self, fn: Callable[[NDArray[np.float64]], float]
    ) -> Callable[[NDArray[np.float64]], float]:
        def truth_visible_fraction(T_base_cam: NDArray[np.float64]) -> float:
            entry: dict[str, Any] = {
                "kind": "truth",
                "method": "visible_fraction",
                "T": pose_list(T_base_cam),
            }
            try:
                value = float(fn(T_base_cam))
            except Exception as exc:
                entry["error"] = {"type": type(exc).__name__, "message": str(exc)}
                self.log(entry)
                raise
            entry["value"] = value
            self.log(entry)
            return value

        return truth_visible_fraction

    # --- manifest and result -------------------------------------------------------------------
    def start(
        self, system: Any, robot: Robot, query: str, scene: dict[str, Any] | None = None
    ) -> None:
        """Write the manifest (``complete: false`` until :meth:`finish`)."""
        from graspview import __version__

        t0 = time.perf_counter()
        config = system.config
        inner = robot.inner if isinstance(robot, RecordingRobot) else robot
        T_ee_tcp = getattr(inner, "T_ee_tcp", None)
        self._manifest = {
            "graspview_version": __version__,
            "code_fingerprint": code_fingerprint(),
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "query": query,
            "scene": plain_json(scene or {}),
            # A redacted secret reads back as unserialisable: the replay leaves it out and the
            # backend falls back to its environment.
            "config": shareable(to_json_value(config), {"__unserialisable__": "<redacted>"}),
            "backends": {stage: getattr(config.backends, stage) for stage in STAGE_ATTRIBUTES},
            "backend_labels": system.backend_labels(),
            "backend_attributes": {
                stage: {
                    name: to_json_value(getattr(backend, name))
                    for name in PROBED_ATTRIBUTES
                    if hasattr(backend, name)
                }
                for stage, attribute in STAGE_ATTRIBUTES.items()
                if (backend := getattr(system, attribute, None)) is not None
            },
            "robot": {
                "name": inner.name,
                "K": np.asarray(inner.K, dtype=np.float64).tolist(),
                "image_hw": list(inner.image_hw),
                "T_ee_cam": pose_list(inner.T_ee_cam),
                "T_ee_tcp": None if T_ee_tcp is None else pose_list(np.asarray(T_ee_tcp)),
                "initial": robot_state(inner),
            },
            "truth_visible_fraction": getattr(system, "truth_visible_fraction", None) is not None,
            "model_outputs": self.model_outputs,
            "complete": False,
        }
        self.writer.write_manifest(self._manifest)
        self._overhead_s += time.perf_counter() - t0

    def finish(self, result: Any, artifacts: Any = None) -> RecordingSummary:
        """Write ``result.json`` and the final arrays, mark the manifest complete, close."""
        t0 = time.perf_counter()
        self.writer.write_result(result.to_dict())
        final = None
        if artifacts is not None:
            final = self.writer.write_arrays("final", _final_arrays(artifacts))
        self.writer.flush()  # "complete" promises every file is on disk
        self._manifest.update(
            {
                "complete": True,
                "status": result.status.value,
                "final_arrays": final,
                "views": self.robot.captures if self.robot is not None else 0,
                "calls": self.writer.calls_written,
                "episode_wall_s": round(time.perf_counter() - self._t_start, 3),
            }
        )
        self.writer.write_manifest(self._manifest)
        self.writer.close()
        self._overhead_s += time.perf_counter() - t0
        return RecordingSummary(
            root=self.root,
            views=int(self._manifest["views"]),
            calls=int(self._manifest["calls"]),
            size_bytes=self.writer.size_bytes(),
            overhead_s=round(self._overhead_s, 3),
            background_s=round(self.writer.background_s, 3),
        )

    # --- call records --------------------------------------------------------------------------
    def log(self, entry: dict[str, Any]) -> int:
        t0 = time.perf_counter()
        seq = self.writer.add_call(entry)
        self._overhead_s += time.perf_counter() - t0
        return seq

    def write_view(self, index: int, observation: Observation, extra: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        self.writer.write_view(index, observation, extra)
        self._overhead_s += time.perf_counter() - t0

    def _next(self, kind: str) -> int:
        n = self._counters.get(kind, 0)
        self._counters[kind] = n + 1
        return n

    def _arrays(self, kind: str, arrays: dict[str, NDArray[Any]]) -> str | None:
        if not self.model_outputs:
            return None
        t0 = time.perf_counter()
        name = self.writer.write_arrays(f"{kind}_{self._next(kind):03d}", arrays)
        self._overhead_s += time.perf_counter() - t0
        return name

    def describe_inputs(
        self, stage: str, args: tuple[Any, ...], kwargs: dict[str, Any]
    ) -> dict[str, Any]:
        """Small identities of a model call's inputs (checksums, counts, poses), never pixels."""
        if stage in ("grounding", "segmentation") and args:
            out: dict[str, Any] = {"image_crc32": image_crc32(np.asarray(args[0]))}
            if stage == "grounding" and len(args) > 1:
                out["query"] = str(args[1])
            return out
        if stage == "geometry" and args:
            return {"image_crc32s": [image_crc32(np.asarray(im)) for im in args[0]]}
        if stage == "scorer" and args:
            return {"poses": [pose_list(v.T_base_cam) for v in args[0]]}
        if stage == "planner" and len(args) >= 2:
            return {
                "n_object_points": len(args[0]),
                "n_scene_points": len(args[1]),
                "object_points_crc32": image_crc32(np.asarray(args[0], dtype=np.float64)),
            }
        return {}

    def describe_output(self, stage: str, method: str, out: Any) -> dict[str, Any]:
        if stage == "grounding":
            return {"prompts": plain_json(out)}
        if stage == "segmentation":
            mask = np.asarray(out.mask, dtype=bool)
            return {
                "score": float(out.score),
                "source": out.source,
                "area_px": int(mask.sum()),
                "arrays": self._arrays("mask", {"mask": mask}),
            }
        if stage == "geometry":
            recon = out.reconstruction if method == "emulate" else out
            arrays = {
                "depth": recon.depth,
                "confidence": recon.confidence,
                "points_model": recon.points_model,
                "T_cam_model": recon.T_cam_model,
                "K": recon.K,
            }
            if recon.input_to_grid is not None:
                arrays["input_to_grid"] = recon.input_to_grid
            record: dict[str, Any] = {
                "views": int(recon.depth.shape[0]),
                "grid_hw": list(recon.grid_hw),
                "input_hw": list(recon.input_hw),
                "is_metric": bool(recon.is_metric),
                "source": recon.source,
                "T_cam_model": np.asarray(recon.T_cam_model).tolist(),
            }
            if method == "emulate":
                record["scale_m_per_unit"] = float(out.scale_m_per_unit)
                arrays["T_cam_model_true"] = out.T_cam_model_true
            record["arrays"] = self._arrays("recon", arrays)
            return record
        if stage == "scorer":
            return {"scores": [plain_json(s) for s in out]}
        if stage == "planner":
            return {
                "n_grasps": len(out),
                "frame": out.frame,
                "reason": out.reason,
                "arrays": self._arrays("grasps", {"grasp_rows": out.array}),
            }
        return {}


def _final_arrays(artifacts: Any) -> dict[str, NDArray[Any]]:
    arrays: dict[str, NDArray[Any]] = {}
    if artifacts.captured_masks:
        arrays["captured_masks"] = np.stack([np.asarray(m, bool) for m in artifacts.captured_masks])
    if artifacts.T_base_cam:
        arrays["T_base_cam"] = np.stack(artifacts.T_base_cam)
    # The target cloud is small and worth a look; the fused scene cloud (~6 MB for the demo) is
    # left out: a replay with the recorded geometry rebuilds it.
    if artifacts.object_points_base is not None:
        arrays["object_points_base"] = np.asarray(artifacts.object_points_base, dtype=np.float64)
    if artifacts.grasp_T_base_tcp is not None:
        arrays["grasp_T_base_tcp"] = np.asarray(artifacts.grasp_T_base_tcp, dtype=np.float64)
    return arrays


def record_episode(
    system: Any,
    robot: Robot,
    query: str,
    root: Path | str,
    *,
    scene: dict[str, Any] | None = None,
    model_outputs: bool = True,
) -> tuple[Any, RecordingSummary]:
    """Run ``system.run(robot, query)`` while recording it to ``root``; restores ``system``.

    Returns the episode result and the recording's summary; ``system.last_artifacts`` is set as
    after a plain run.
    """
    recorder = EpisodeRecorder(root, model_outputs=model_outputs)
    recorded_robot = recorder.wrap_robot(robot)
    recorder.attach(system)
    try:
        recorder.start(system, robot, query, scene)
        result = system.run(recorded_robot, query, scene=scene)
        summary = recorder.finish(result, getattr(system, "last_artifacts", None))
    finally:
        recorder.detach()
        recorder.writer.close()
    return result, summary
