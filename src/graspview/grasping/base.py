"""Grasp sets in GraspNet's ``GraspGroup`` convention, the planner protocol and typed errors.

A grasp row is ``[score, width, height, depth, R(9), t(3), object_id]`` (17 floats), exactly as
graspnet-baseline / graspnetAPI store a ``GraspGroup``:

- ``R`` (row-major 3x3) and ``t`` give ``T_frame_grasp``, the grasp frame in the frame the set is
  expressed in (``frame``, e.g. ``"cam"`` or ``"base"``).
- Grasp frame axes: **x = approach** (from the palm towards the fingertips), **y = closing axis**
  (the fingers move along +-y), z = ``x cross y`` (the fingers' thickness, "height").
- ``width``: finger opening needed (metres); ``height``: finger thickness along z; ``depth``: how
  far the fingertips reach beyond ``t`` along x (the fingertips sit at ``t + depth * x``).

Because every planner emits this convention, post-processing never depends on the planner.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.errors import GraspInputError, GraspPlanningError

GRASP_ROW_SIZE = 17

COL_SCORE = 0
COL_WIDTH = 1
COL_HEIGHT = 2
COL_DEPTH = 3
COLS_ROTATION = slice(4, 13)
COLS_TRANSLATION = slice(13, 16)
COL_OBJECT_ID = 16


class GraspExecutionError(GraspPlanningError):
    """Execution was asked to do something impossible (e.g. a non-rigid pose, K < 1)."""


class PlannerOutputError(GraspPlanningError):
    """A grasp planner returned something other than a GraspSet in the frame it was asked for
    (NaN rows cannot happen: a GraspSet refuses them when it is built)."""

    exit_code = 1  # a backend fault, not the user's input (graspview.boundary)


def check_planner_output(planned: object, planner: str, frame: str = "cam") -> GraspSet:
    """The planner's answer, checked at the stage boundary: a :class:`GraspSet` whose grasps are
    in ``frame``; else :class:`PlannerOutputError` naming the planner."""
    if not isinstance(planned, GraspSet):
        raise PlannerOutputError(
            f"the grasp planner {planner!r} returned {type(planned).__name__}, not a GraspSet"
        )
    if len(planned) and planned.frame != frame:
        raise PlannerOutputError(
            f"the grasp planner {planner!r} returned grasps in frame {planned.frame!r}, "
            f"not {frame!r}"
        )
    return planned


def grasp_rotations(approach: ArrayLike, closing: ArrayLike) -> NDArray[np.float64]:
    """Grasp rotations ``[approach, closing, approach x closing]`` as (N, 3, 3) from (N, 3)
    directions, re-orthonormalised (closing made exactly perpendicular to the approach) so every
    pose is rigid."""
    a = np.asarray(approach, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(closing, dtype=np.float64).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    c = c - np.sum(c * a, axis=1, keepdims=True) * a
    c = c / np.linalg.norm(c, axis=1, keepdims=True)
    return np.stack([a, c, np.cross(a, c)], axis=2)


@dataclass(frozen=True, eq=False)
class GraspSet:
    """An immutable set of grasps (rows as documented in the module docstring).

    ``frame`` names the frame of ``R``/``t``; ``reason`` says why the set is empty (or what limited
    it) so callers can report it instead of guessing.
    """

    array: NDArray[np.float64]
    frame: str = "cam"
    reason: str = ""

    def __post_init__(self) -> None:
        arr = np.array(self.array, dtype=np.float64, copy=True).reshape(-1, GRASP_ROW_SIZE)
        if not np.all(np.isfinite(arr)):
            raise GraspInputError("grasp rows contain NaN or infinite values")
        arr.setflags(write=False)
        object.__setattr__(self, "array", arr)

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def empty(cls, reason: str, frame: str = "cam") -> GraspSet:
        """An empty set that says why it is empty."""
        return cls(np.zeros((0, GRASP_ROW_SIZE)), frame=frame, reason=reason)

    @classmethod
    def from_arrays(
        cls,
        scores: ArrayLike,
        widths: ArrayLike,
        rotations: ArrayLike,
        translations: ArrayLike,
        *,
        heights: ArrayLike | float = 0.02,
        depths: ArrayLike | float = 0.02,
        object_ids: ArrayLike | int = -1,
        frame: str = "cam",
        reason: str = "",
    ) -> GraspSet:
        """Build a set from per-grasp arrays; scalars broadcast."""
        s = np.asarray(scores, dtype=np.float64).reshape(-1)
        n = s.shape[0]
        R = np.asarray(rotations, dtype=np.float64).reshape(n, 3, 3)
        t = np.asarray(translations, dtype=np.float64).reshape(n, 3)
        arr = np.empty((n, GRASP_ROW_SIZE))
        arr[:, COL_SCORE] = s
        arr[:, COL_WIDTH] = np.broadcast_to(np.asarray(widths, dtype=np.float64), (n,))
        arr[:, COL_HEIGHT] = np.broadcast_to(np.asarray(heights, dtype=np.float64), (n,))
        arr[:, COL_DEPTH] = np.broadcast_to(np.asarray(depths, dtype=np.float64), (n,))
        arr[:, COLS_ROTATION] = R.reshape(n, 9)
        arr[:, COLS_TRANSLATION] = t
        arr[:, COL_OBJECT_ID] = np.broadcast_to(np.asarray(object_ids, dtype=np.float64), (n,))
        return cls(arr, frame=frame, reason=reason)

    @classmethod
    def concatenate(cls, sets: list[GraspSet]) -> GraspSet:
        if not sets:
            raise GraspInputError("concatenate needs at least one GraspSet")
        frames = {g.frame for g in sets}
        if len(frames) != 1:
            raise GraspInputError(f"cannot concatenate grasp sets in different frames: {frames}")
        return cls(np.concatenate([g.array for g in sets]), frame=sets[0].frame)

    # -- accessors --------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.array.shape[0])

    def __bool__(self) -> bool:
        return len(self) > 0

    def __getitem__(self, index: int | slice | NDArray[np.int64] | NDArray[np.bool_]) -> GraspSet:
        rows = self.array[index]
        return GraspSet(np.atleast_2d(rows), frame=self.frame, reason=self.reason)

    @property
    def scores(self) -> NDArray[np.float64]:
        return self.array[:, COL_SCORE]

    @property
    def widths(self) -> NDArray[np.float64]:
        return self.array[:, COL_WIDTH]

    @property
    def heights(self) -> NDArray[np.float64]:
        return self.array[:, COL_HEIGHT]

    @property
    def depths(self) -> NDArray[np.float64]:
        return self.array[:, COL_DEPTH]

    @property
    def rotations(self) -> NDArray[np.float64]:
        """(N, 3, 3) rotations of the grasp frames; column 0 is the approach direction."""
        return self.array[:, COLS_ROTATION].reshape(-1, 3, 3)

    @property
    def translations(self) -> NDArray[np.float64]:
        return self.array[:, COLS_TRANSLATION]

    @property
    def object_ids(self) -> NDArray[np.int64]:
        return self.array[:, COL_OBJECT_ID].astype(np.int64)

    @property
    def approaches(self) -> NDArray[np.float64]:
        """(N, 3) unit approach directions (grasp x axes) in ``frame``."""
        return self.rotations[:, :, 0]

    @property
    def closing_axes(self) -> NDArray[np.float64]:
        """(N, 3) unit closing axes (grasp y axes) in ``frame``."""
        return self.rotations[:, :, 1]

    @property
    def poses(self) -> NDArray[np.float64]:
        """(N, 4, 4) ``T_frame_grasp``."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotations
        T[:, :3, 3] = self.translations
        return T

    # -- operations -------------------------------------------------------------------------
    def sorted(self) -> GraspSet:
        """Grasps by decreasing score (stable, so equal scores keep their order)."""
        order = np.argsort(-self.scores, kind="stable")
        return GraspSet(self.array[order], frame=self.frame, reason=self.reason)

    def top(self, k: int) -> GraspSet:
        return self.sorted()[: max(int(k), 0)]

    def transformed(self, T_new_old: ArrayLike, frame: str) -> GraspSet:
        """The same grasps expressed in another frame: ``T_new_grasp = T_new_old @ T_old_grasp``."""
        from graspview.geometry.se3 import check_pose

        T = check_pose(T_new_old, "T_new_old")
        arr = self.array.copy()
        R = np.einsum("ij,njk->nik", T[:3, :3], self.rotations)
        arr[:, COLS_ROTATION] = R.reshape(-1, 9)
        arr[:, COLS_TRANSLATION] = self.translations @ T[:3, :3].T + T[:3, 3]
        return GraspSet(arr, frame=frame, reason=self.reason)

    def nms(self, translation_m: float = 0.01, rotation_rad: float = np.deg2rad(30.0)) -> GraspSet:
        """Greedy non-maximum suppression by score.

        A grasp is suppressed when a better one lies within ``translation_m`` and ``rotation_rad``.
        The rotation distance honours the parallel gripper's 180-degree symmetry about the
        approach axis (a grasp and its flip are the same grasp).
        """
        if len(self) == 0:
            return self
        g = self.sorted()
        t = g.translations
        R = g.rotations
        cos_thresh = np.cos(rotation_rad)
        keep: list[int] = []
        alive = np.ones(len(g), dtype=bool)
        for i in range(len(g)):
            if not alive[i]:
                continue
            keep.append(i)
            near = np.linalg.norm(t - t[i], axis=1) < translation_m
            # Relative rotation angle via the trace; the flip about x negates the y and z columns.
            tr = np.einsum("ij,nij->n", R[i], R)
            flip_tr = 2.0 * np.einsum("i,ni->n", R[i][:, 0], R[:, :, 0]) - tr
            cos_angle = (np.maximum(tr, flip_tr) - 1.0) / 2.0
            alive &= ~(near & (cos_angle > cos_thresh))
        return GraspSet(g.array[keep], frame=self.frame, reason=self.reason)


@runtime_checkable
class GraspPlanner(Protocol):
    """Proposes grasps on one object.

    ``object_points_cam`` (N, 3) and ``scene_points_cam`` (M, 3) are metres in the best-view OpenCV
    camera frame (the scene cloud is what the gripper must not hit; it may include the object).
    ``approach_hint_cam`` is a preferred approach direction and ``gravity_cam`` the base -z axis,
    both in the camera frame, when known (planners may ignore them). Returns a :class:`GraspSet`
    in ``frame="cam"``, best first; an empty set carries its reason. Invalid input (wrong shape,
    NaN) raises :class:`GraspInputError`.
    """

    @property
    def name(self) -> str: ...

    def plan(
        self,
        object_points_cam: NDArray[np.float64],
        scene_points_cam: NDArray[np.float64],
        *,
        rng: np.random.Generator | None = None,
        approach_hint_cam: NDArray[np.float64] | None = None,
        gravity_cam: NDArray[np.float64] | None = None,
    ) -> GraspSet: ...
