"""The replay robot: a :class:`~graspview.robots.base.Robot` that answers from a recording.

It is a room of its own because it is the one place that matches the pipeline's robot calls
against the recorded ones and notes every :class:`Divergence`; the recorded backends, the
comparison and the episode replay build on it. :class:`ReplayRobot` implements the protocol from
a :class:`~graspview.recording.format.Recording`:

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

:class:`ReplayTruth` answers the sim-only true visible fraction the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.geometry.se3 import inv_pose
from graspview.recording.format import Recording, RecordingError, plain_json
from graspview.robots.base import GripperState, MotionResult, MotionStatus, Observation

FloatArray = NDArray[np.float64]

POSE_TOL = 1e-7  # recorded poses are exact float64 JSON; this only absorbs nothing-but-rounding
KINEMATICS_LABEL = "replay kinematics (Gen3 in an empty cell: no scene collision)"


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


def as_pose(value: Any) -> FloatArray:
    return np.asarray(value, dtype=np.float64)


def _checked_pose(value: Any, what: str) -> FloatArray:
    T = as_pose(value)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{what} is not a finite 4x4 pose")
    return T


def same_pose(A: FloatArray, B: Any, tol: float = POSE_TOL) -> bool:
    return B is not None and float(np.max(np.abs(A - as_pose(B)))) <= tol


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
            self._q = as_pose(initial["q"]).reshape(-1)
            K = as_pose(robot["K"])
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
        return as_pose(self._robot["K"])

    @property
    def image_hw(self) -> tuple[int, int]:
        h, w = self._robot["image_hw"]
        return int(h), int(w)

    @property
    def T_ee_cam(self) -> FloatArray:
        return as_pose(self._robot["T_ee_cam"])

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
        self._T_cam = as_pose(state["T_base_cam"])
        self._T_tcp = as_pose(state["T_base_tcp"])
        if state.get("q") is not None:
            self._q = as_pose(state["q"])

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
        T = as_pose(T_in)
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
        T = as_pose(T_base_cam)
        entry = self._books["move_camera_to"].match(T)
        if entry is not None:
            self._set_state(entry.get("after"))
            return _motion(entry)
        for i, record in enumerate(self.recording.view_records):
            if same_pose(T, record["T_base_cam"]):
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
        T = as_pose(T_base_tcp)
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
        at_pose = [i for i, r in enumerate(records) if same_pose(self._T_cam, r["T_base_cam"])]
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
        T = as_pose(T_base_cam)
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
