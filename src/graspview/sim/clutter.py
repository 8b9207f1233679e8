"""Clutter scenes for the clutter-removal protocol: ``make_clutter_scene(layout, n_objects, seed)``.

The protocol is the one VGN (Breyer et al., CoRL 2020; github.com/ethz-asl/vgn) defined and GIGA
(Jiang et al., RSS 2021, arXiv:2104.01542, Sec. VI-A; github.com/UT-Austin-RPL/GIGA) reused:

- **pile**: a box as large as the workspace stands on the table; the objects are dropped into it
  one at a time from above, each with a uniformly random orientation at a random point of the
  box's middle third, and the simulation waits (up to 1 s) for them to rest after each drop; then
  the box is removed and the pile collapses where it will.
- **packed**: objects stand upright in their canonical pose at a random yaw, at random points of a
  patch in the middle of the workspace; a placement that touches an object already placed is
  refused and another point is drawn. GIGA: "a subset of taller objects is placed at random
  locations on the table at their canonical pose".

Both papers use 5 objects per scene; their numbers are in :mod:`graspview.bench.clear`.

What differs here, and why:

- Objects come from this project's catalogue (:mod:`graspview.sim.objects`), unscaled. The pool
  is the kinds the Robotiq 2F-85 can hold at all (the catalogue lists scripted grasps for them:
  the tissue box, the book and the paper cup have none); the packed pool keeps those that stand
  taller than their narrowest side (GIGA's "taller objects"). A scene has distinct kinds, so
  every object has a name a query can say ("the red soda can").
- Our objects are 1.5-2x the size of VGN's test objects (VGN rescales its meshes to fit a 30 cm
  workspace), so the box and workspace are 36 cm instead of 30 cm and the packed patch of object
  centres is sized from the objects' footprints (``PACKED_DENSITY``: 18-30 cm for five of ours
  where VGN's is 14 cm). These were fixed from the object sizes before any grasping was measured.
- VGN keeps a scene with fewer objects when some roll out of the workspace (pile) or do not fit
  (packed, 12 placement attempts in all); here a scene always has ``n_objects``: such a try is
  rejected and another one is drawn (counted in ``rejected``), so every scene's declutter rate
  has the same denominator.
- VGN and GIGA scale each object by a random 0.7-0.9 (packed; 0.8-1.0 pile) when they place it
  (``ClutterRemovalSim.generate_packed_scene`` in GIGA's ``src/vgn/simulation.py``) for a free
  Panda hand opening 80 mm; ours are unscaled for a 2F-85 opening 85 mm on an arm. That makes our
  packed pool harder in one respect, kept on purpose (the issue names the catalogue's objects):
  four of its nine kinds are within 15 mm of the opening where they must be held (the 70 mm
  cereal box, the 76 mm chips can, the 80 mm jar by its 72 mm lid, the 82 mm mug by its rim or
  handle) and the kettle (17 cm across) only by its 22 mm handle bar. ``bench clear`` reports
  rounds per kind so this shows.
- A VGN/GIGA attempt executes one grasp (their ``clutter_removal.py``: ``grasps[0]``); a round
  here is a GraspView episode, which may move for up to K ranked grasps, and the ``graspable``
  policy may pass to another object when one finds nothing to execute (:mod:`graspview.clear`).
  Per round that is kinder than theirs, so ``bench clear`` also reports the success rate per
  grasp moved for, their unit.

The clutter sits in front of the arm around ``CENTRE_XY``. The *overview pose* is a wrist view of
the whole workspace from ``OVERVIEW_DISTANCE_M`` at ``OVERVIEW_ELEVATION_DEG``, from the robot's
side: far enough that the D455-like depth sensor of the RGB-D baseline (0.42 m minimum depth)
sees the tops of the tallest objects. Its joint configuration is solved once per scene with the
simulator's true collision check (a pose taught to the robot, as a real cell would have one).
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.sim.scene import SceneGenerationError, SceneObject, object_record

if TYPE_CHECKING:
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import CameraConfig, SimWorld

FloatArray = NDArray[np.float64]

LAYOUTS: tuple[str, ...] = ("pile", "packed")
CENTRE_XY: tuple[float, float] = (0.50, 0.0)
WORKSPACE_M = 0.36  # side of the square the objects must rest in (VGN/GIGA: a 30 cm cube)
BOX_HEIGHT_M = 0.20
BOX_WALL_M = 0.02
DROP_CLEARANCE_M = 0.02  # a dropped object starts this far above everything already there
MIN_DROP_HEIGHT_M = 0.20  # VGN/GIGA drop from 0.2 m above the table
DROP_SETTLE_S = 1.0  # VGN/GIGA wait up to 1 s after each drop
REST_S = 6  # settle at most this long (simulated seconds) after the box is removed
REST_SPEED = 0.02  # m/s (and rad/s): a scene slower than this is at rest
# Packed: the objects' footprint rectangles cover this share of the square they stand in (the
# square of object centres grows by the mean object extent). VGN's 14 cm square of centres with
# its 5-8 cm objects covers about 0.4-0.45; 0.35 lets random placement fit large objects such as
# the kettle (23 x 17 cm) without a retry in most scenes.
PACKED_DENSITY = 0.35
PACKED_ATTEMPTS_PER_OBJECT = 40
PACKED_LIFT_M = 0.002  # placed this far above the table (VGN/GIGA: 2 mm)
DEFAULT_MAX_TRIES = 8
OVERVIEW_DISTANCE_M = 0.70
OVERVIEW_ELEVATION_DEG = 60.0
ON_TABLE_BELOW_M = 0.02  # an object whose centre is this far below the table top has fallen off
PARK_X_M = -1.0  # removed objects rest on the floor behind the arm, out of every wrist view
PARK_SPACING_M = 0.35


class ClutterInputError(GraspViewError, ValueError):
    """A clutter request that cannot be met as asked (unknown layout, object count, kinds)."""


class ClutterGenerationError(SceneGenerationError):
    """No clutter scene met every constraint within ``max_tries`` (see SceneGenerationError)."""


def grasp_pool() -> tuple[str, ...]:
    """Catalogue kinds the 2F-85 can hold (the catalogue lists at least one scripted grasp)."""
    from graspview.sim.objects import KINDS, scripted_grasps

    return tuple(k for k in KINDS if scripted_grasps(k))


def packed_pool() -> tuple[str, ...]:
    """Kinds of :func:`grasp_pool` that stand taller than their narrowest side (GIGA's packed
    scenes use "a subset of taller objects" standing in their canonical pose)."""
    from graspview.sim.objects import object_spec

    out = []
    for k in grasp_pool():
        sx, sy, sz = object_spec(k).size_m
        if sz > min(sx, sy):
            out.append(k)
    return tuple(out)


def layout_pool(layout: str) -> tuple[str, ...]:
    check_layout(layout)
    return packed_pool() if layout == "packed" else grasp_pool()


def check_layout(layout: str) -> str:
    if layout not in LAYOUTS:
        raise ClutterInputError(f"unknown clutter layout {layout!r}; known: {', '.join(LAYOUTS)}")
    return layout


@dataclass(frozen=True)
class ClutterScene:
    """A generated clutter scene: the live world and robot (arm at the overview pose) and its
    record. ``objects`` are the objects as placed (settled poses at generation)."""

    world: SimWorld = field(repr=False)
    robot: SimRobot = field(repr=False)
    layout: str
    seed: int
    objects: tuple[SceneObject, ...]
    T_base_overview: FloatArray = field(repr=False)
    q_overview: FloatArray = field(repr=False)
    tries: int = 1
    generation_s: float = float("nan")
    rejected: dict[str, int] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def to_dict(self) -> dict[str, Any]:
        return {
            "layout": self.layout,
            "seed": self.seed,
            "n_objects": len(self.objects),
            "objects": [object_record(o, self.world.object_index) for o in self.objects],
            "T_base_overview": np.asarray(self.T_base_overview).tolist(),
            "q_overview": np.asarray(self.q_overview).tolist(),
            "image_hw": [int(self.world.camera.height), int(self.world.camera.width)],
            "tries": self.tries,
            "generation_s": self.generation_s,
            "rejected_tries": self.rejected,
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)


class _TryFailed(Exception):
    def __init__(self, constraint: str) -> None:
        super().__init__(constraint)
        self.constraint = constraint


# ----------------------------------------------------------------------------------------------
# World state helpers (also used by the clearing procedure)


def _free_adr(world: SimWorld, name: str) -> tuple[int, int]:
    m = world.model
    jnt = int(m.body(name).jntadr[0])
    return int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt])


def set_object_pose(world: SimWorld, name: str, T_base_obj: FloatArray) -> None:
    """Teleport object ``name`` to ``T_base_obj`` at rest (positions only; call mj_forward)."""
    import mujoco

    q, v = _free_adr(world, name)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T_base_obj[:3, :3]).reshape(9))
    world.data.qpos[q : q + 3] = T_base_obj[:3, 3]
    world.data.qpos[q + 3 : q + 7] = quat
    world.data.qvel[v : v + 6] = 0.0


def park_object(world: SimWorld, name: str) -> None:
    """Take object ``name`` off the table: it rests upright on the floor behind the arm, in a slot
    of its own (what "remove the object" means in simulation)."""
    import mujoco

    from graspview.hardware.table import TABLE_X
    from graspview.sim.objects import rest_height

    floor_z = _floor_z(world)
    i = world.object_index[name]
    kind = world.objects[i].kind
    T = np.eye(4)
    T[:3, 3] = (
        min(PARK_X_M, TABLE_X[0] - 0.4),
        (i - 0.5 * (len(world.objects) - 1)) * PARK_SPACING_M,
        floor_z + rest_height(kind) + 0.001,
    )
    set_object_pose(world, name, T)
    mujoco.mj_forward(world.model, world.data)


def _floor_z(world: SimWorld) -> float:
    return float(world.model.geom("floor").pos[2])


def on_table(world: SimWorld, name: str) -> bool:
    """Whether object ``name`` still lies on the table (its centre above the table top, within
    the table's extent); False once it fell off or was parked."""
    from graspview.hardware.table import TABLE_X, TABLE_Y
    from graspview.sim.world import TABLE_TOP_Z

    p = world.object_pose(name)[:3, 3]
    return bool(
        p[2] > TABLE_TOP_Z - ON_TABLE_BELOW_M
        and TABLE_X[0] <= p[0] <= TABLE_X[1]
        and TABLE_Y[0] <= p[1] <= TABLE_Y[1]
    )


def in_workspace(world: SimWorld, name: str, side_m: float = WORKSPACE_M) -> bool:
    p = world.object_pose(name)[:3, 3]
    return bool(
        abs(p[0] - CENTRE_XY[0]) <= side_m / 2
        and abs(p[1] - CENTRE_XY[1]) <= side_m / 2
        and on_table(world, name)
    )


def get_state(world: SimWorld) -> list[float]:
    """The full integration state of the simulation (MuJoCo ``mjSTATE_INTEGRATION``: time,
    positions, velocities, actuation, controls, mocap and warm start) as plain floats."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(world.model, spec))
    mujoco.mj_getState(world.model, world.data, state, spec)
    return [float(x) for x in state]


def set_state(world: SimWorld, state: Sequence[float]) -> None:
    """Restore a :func:`get_state` state (same model) and recompute the derived quantities."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    arr = np.asarray(state, dtype=np.float64)
    size = mujoco.mj_stateSize(world.model, spec)
    if arr.shape != (size,):
        raise ClutterInputError(
            f"a saved simulation state has {arr.size} values; this world needs {size} "
            "(the scene differs from the one it was saved from)"
        )
    mujoco.mj_setState(world.model, world.data, arr, spec)
    mujoco.mj_forward(world.model, world.data)


# ----------------------------------------------------------------------------------------------
# The generator


def _box_extras(spec: Any) -> None:
    """Four walls of the pile box as mocap bodies (teleported away to remove the box)."""
    import mujoco

    from graspview.sim.types import GROUP_STATIC
    from graspview.sim.world import TABLE_TOP_Z

    half = WORKSPACE_M / 2 + BOX_WALL_M / 2
    hz = BOX_HEIGHT_M / 2
    for i, (dx, dy, sx, sy) in enumerate(
        (
            (half, 0.0, BOX_WALL_M / 2, half + BOX_WALL_M / 2),
            (-half, 0.0, BOX_WALL_M / 2, half + BOX_WALL_M / 2),
            (0.0, half, half + BOX_WALL_M / 2, BOX_WALL_M / 2),
            (0.0, -half, half + BOX_WALL_M / 2, BOX_WALL_M / 2),
        )
    ):
        body = spec.worldbody.add_body(
            name=f"pile_box/wall_{i}",
            mocap=True,
            pos=[CENTRE_XY[0] + dx, CENTRE_XY[1] + dy, TABLE_TOP_Z + hz],
        )
        body.add_geom(
            name=f"pile_box/wall_{i}/col",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[sx, sy, hz],
            rgba=[0.55, 0.55, 0.6, 1.0],
            friction=[0.5, 0.005, 0.0001],
            group=GROUP_STATIC,
        )


def _remove_box(world: SimWorld) -> None:
    import mujoco

    m, d = world.model, world.data
    for i in range(4):
        mocap = int(m.body_mocapid[m.body(f"pile_box/wall_{i}").id])
        d.mocap_pos[mocap, 2] = _floor_z(world) - 1.0  # below the floor, out of every view
    mujoco.mj_forward(m, d)


def _restore_box(world: SimWorld) -> None:
    import mujoco

    from graspview.sim.world import TABLE_TOP_Z

    m, d = world.model, world.data
    for i in range(4):
        mocap = int(m.body_mocapid[m.body(f"pile_box/wall_{i}").id])
        d.mocap_pos[mocap, 2] = TABLE_TOP_Z + BOX_HEIGHT_M / 2
    mujoco.mj_forward(m, d)


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    """A uniformly random rotation (Shoemake's method on unit quaternions)."""
    import mujoco

    u1, u2, u3 = rng.random(3)
    quat = np.array(
        [
            math.sqrt(u1) * math.cos(2 * math.pi * u3),
            math.sqrt(1 - u1) * math.sin(2 * math.pi * u2),
            math.sqrt(1 - u1) * math.cos(2 * math.pi * u2),
            math.sqrt(u1) * math.sin(2 * math.pi * u3),
        ]
    )
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, quat)
    return R.reshape(3, 3)


def _top_z(world: SimWorld, names: Sequence[str]) -> float:
    """Highest point of the named objects' bounding spheres (base frame z)."""
    from graspview.sim.world import TABLE_TOP_Z

    top = TABLE_TOP_Z
    for n in names:
        info = world.objects[world.object_index[n]]
        r = 0.5 * float(np.linalg.norm(info.size_m))
        top = max(top, float(world.object_pose(n)[2, 3]) + r)
    return top


def _drop(world: SimWorld, name: str, on: Sequence[str], rng: np.random.Generator) -> None:
    """Drop ``name`` with a random orientation over the middle third of the workspace, above
    everything in ``on``, and wait for the scene to rest (VGN/GIGA: up to 1 s)."""
    from graspview.sim.world import TABLE_TOP_Z

    third = WORKSPACE_M / 3
    info = world.objects[world.object_index[name]]
    radius = 0.5 * float(np.linalg.norm(info.size_m))
    T = np.eye(4)
    T[:3, :3] = _random_rotation(rng)
    xy = np.asarray(CENTRE_XY) + rng.uniform(-third / 2, third / 2, 2)
    z = max(TABLE_TOP_Z + MIN_DROP_HEIGHT_M, _top_z(world, on) + radius + DROP_CLEARANCE_M)
    T[:3, 3] = (xy[0], xy[1], z)
    set_object_pose(world, name, T)
    settle_objects(world, [*on, name], DROP_SETTLE_S)


def object_speed(world: SimWorld, names: Sequence[str]) -> float:
    """Fastest linear speed (m/s) among the named objects. Parked objects are left out: on the
    floor a banana rocks at a few cm/s forever (convex parts on a plane), which is no scene
    motion; angular speed is left out because a sphere-like apple rolls on in MuJoCo (no
    rolling friction) at a few mm/s."""
    if not names:
        return 0.0
    ids = [world.object_body_ids[world.object_index[n]] for n in names]
    return float(np.linalg.norm(world.data.cvel[ids, 3:], axis=1).max())


def settle_objects(
    world: SimWorld, names: Sequence[str], max_time_s: float, tol: float = REST_SPEED
) -> float:
    """Step physics until the named objects move slower than ``tol`` (after at least 0.1 s) or
    ``max_time_s`` of simulated time passed; returns the simulated time spent."""
    t0 = world.data.time
    while True:
        world.step(25)
        elapsed = world.data.time - t0
        if elapsed >= 0.1 and object_speed(world, names) < tol:
            return elapsed
        if elapsed >= max_time_s:
            return elapsed


def _rest(world: SimWorld, names: Sequence[str] = ()) -> list[str]:
    """Settle in 1 s steps until the named objects rest (at most ``REST_S``); those that leave
    the workspace meanwhile are taken away at once (a can rolling off the table would otherwise
    keep the scene from resting). Returns the ``names`` still in the workspace."""
    kept = list(names)
    for _ in range(REST_S):
        settle_objects(world, kept, 1.0)
        kept = _keep_inside(world, kept)
        if object_speed(world, kept) <= REST_SPEED:
            break
    return kept


def _drop_pile(
    world: SimWorld, names: list[str], spares: list[str], rng: np.random.Generator
) -> list[str]:
    """Drop ``names`` into the box, remove it; objects that leave the workspace are taken away
    (as VGN and GIGA do) and replaced by dropping ``spares`` onto the pile, in order, until the
    count is met. Returns the objects that rest in the workspace."""
    _restore_box(world)
    dropped: list[str] = []
    for n in names:
        _drop(world, n, dropped, rng)
        dropped.append(n)
    _remove_box(world)
    kept = _rest(world, dropped)
    queue = list(spares)
    while len(kept) < len(names) and queue:
        n = queue.pop(0)
        _drop(world, n, kept, rng)
        kept = _rest(world, [*kept, n])
    return kept


def _keep_inside(world: SimWorld, names: Sequence[str]) -> list[str]:
    kept = []
    for n in names:
        if in_workspace(world, n):
            kept.append(n)
        else:
            park_object(world, n)
    return kept


def _place_packed(world: SimWorld, names: list[str], rng: np.random.Generator) -> None:
    import mujoco

    from graspview.sim.objects import rest_height
    from graspview.sim.scene import _footprint, _objects_interpenetrate
    from graspview.sim.world import TABLE_TOP_Z

    patch = packed_patch_m([world.objects[world.object_index[n]].kind for n in names])
    placed: list[Any] = []
    for n in names:
        kind = world.objects[world.object_index[n]].kind
        for _ in range(PACKED_ATTEMPTS_PER_OBJECT):
            xy = np.asarray(CENTRE_XY) + rng.uniform(-patch / 2, patch / 2, 2)
            yaw = float(rng.uniform(0.0, 2.0 * math.pi))
            fp = _footprint(kind, (float(xy[0]), float(xy[1])), yaw)
            if any(fp.overlaps(o, 0.0) for o in placed):
                continue  # would touch an object already standing there (VGN: contact check)
            T = np.eye(4)
            c, s = math.cos(yaw), math.sin(yaw)
            T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
            T[:3, 3] = (xy[0], xy[1], TABLE_TOP_Z + rest_height(kind) + PACKED_LIFT_M)
            set_object_pose(world, n, T)
            mujoco.mj_forward(world.model, world.data)
            if _objects_interpenetrate(world):
                park_object(world, n)
                continue
            placed.append(fp)
            break
        else:
            raise _TryFailed("room in the packed patch for every object")
    _rest(world, names)


def packed_patch_m(kinds: Sequence[str]) -> float:
    """Side of the square the packed objects' centres are drawn from (see PACKED_DENSITY)."""
    from graspview.sim.objects import object_spec

    sizes = [object_spec(k).size_m for k in kinds]
    area = sum(s[0] * s[1] for s in sizes)
    mean_extent = float(np.mean([0.5 * (s[0] + s[1]) for s in sizes]))
    return max(0.02, math.sqrt(area / PACKED_DENSITY) - mean_extent)


def _overview_pose() -> FloatArray:
    from graspview.geometry.camera import look_at
    from graspview.sim.world import TABLE_TOP_Z

    centre = np.array([CENTRE_XY[0], CENTRE_XY[1], TABLE_TOP_Z + 0.05])
    el = math.radians(OVERVIEW_ELEVATION_DEG)
    back = -np.array([CENTRE_XY[0], CENTRE_XY[1]]) / max(float(np.linalg.norm(CENTRE_XY)), 1e-9)
    ray = np.array([math.cos(el) * back[0], math.cos(el) * back[1], math.sin(el)])
    return look_at(centre + OVERVIEW_DISTANCE_M * ray, centre, (0.0, 0.0, -1.0))


def make_clutter_scene(
    layout: str,
    n_objects: int,
    seed: int,
    *,
    kinds: Sequence[str] | None = None,
    max_tries: int = DEFAULT_MAX_TRIES,
    camera: CameraConfig | None = None,
    textured: bool = True,
) -> ClutterScene:
    """A settled ``layout`` scene of ``n_objects`` distinct catalogue objects; the arm at the
    overview pose. Same arguments, same scene.

    ``kinds``: the objects' kinds (default: drawn without replacement from the layout's pool; a
    pile then also draws up to ``n_objects`` spare kinds, dropped in place of objects that roll
    out of the workspace; spares left over stay parked off the table). Raises
    :class:`ClutterInputError` for an unknown layout, a count below 1 or above the pool, unknown
    or repeated kinds, and :class:`ClutterGenerationError` (naming the constraint that failed
    most) when ``max_tries`` tries fail.
    """
    t0 = time.perf_counter()
    check_layout(layout)
    _check_counts(n_objects, max_tries)
    rng = np.random.default_rng(seed)
    chosen, spares = _choose_kinds(layout, n_objects, kinds, rng)
    world, robot = _build_clutter_world(layout, chosen, spares, camera, textured, seed)
    T_overview = _overview_pose()
    failures: Counter[str] = Counter()
    try:
        for tries in range(1, max_tries + 1):
            try:
                active, q = _one_try(world, robot, layout, chosen, spares, rng, T_overview)
            except _TryFailed as exc:
                failures[exc.constraint] += 1
                continue
            return ClutterScene(
                world=world,
                robot=robot,
                layout=layout,
                seed=seed,
                objects=_scene_objects(world, active),
                T_base_overview=robot.T_base_cam(),
                q_overview=q,
                tries=tries,
                generation_s=time.perf_counter() - t0,
                rejected=dict(failures),
            )
    except BaseException:
        world.close()
        raise
    world.close()
    constraint, count = failures.most_common(1)[0]
    raise ClutterGenerationError(
        f"could not generate a {layout!r} scene of {n_objects} objects (seed {seed}) in "
        f"{max_tries} tries; failed constraint: {constraint} ({count}x); all failures: "
        f"{dict(failures)}",
        constraint,
        dict(failures),
    )


def _check_counts(n_objects: Any, max_tries: int) -> None:
    """Refuse an object count that is not a whole number >= 1, or fewer than one try."""
    if isinstance(n_objects, bool) or not isinstance(n_objects, (int, np.integer)):
        raise ClutterInputError(f"n_objects must be an integer, got {n_objects!r}")
    if n_objects < 1:
        raise ClutterInputError(f"a clutter scene needs at least 1 object, got {n_objects}")
    if max_tries < 1:
        raise ClutterInputError(f"max_tries must be >= 1, got {max_tries}")


def _choose_kinds(
    layout: str, n_objects: int, kinds: Sequence[str] | None, rng: np.random.Generator
) -> tuple[list[str], list[str]]:
    """The scene's kinds and a pile's spares: ``kinds`` checked, or drawn without replacement
    from the layout's pool (one permutation drawn from ``rng``)."""
    from graspview.sim.query import kind_from_name

    pool = layout_pool(layout)
    spares: list[str] = []
    if kinds is None:
        if n_objects > len(pool):
            raise ClutterInputError(
                f"a {layout} scene holds at most {len(pool)} objects (distinct kinds of its "
                f"pool: {', '.join(pool)}), got {n_objects}"
            )
        drawn = [str(k) for k in rng.permutation(pool)]
        chosen = drawn[:n_objects]
        if layout == "pile":
            spares = drawn[n_objects : 2 * n_objects]
    else:
        try:
            chosen = [kind_from_name(k) for k in kinds]
        except ValueError as exc:
            raise ClutterInputError(str(exc)) from exc
        if len(chosen) != n_objects:
            raise ClutterInputError(f"{len(chosen)} kinds given for {n_objects} objects")
        if len(set(chosen)) != len(chosen):
            raise ClutterInputError(f"the kinds must be distinct, got {chosen}")
    return chosen, spares


def _build_clutter_world(
    layout: str,
    chosen: list[str],
    spares: list[str],
    camera: CameraConfig | None,
    textured: bool,
    seed: int,
) -> tuple[SimWorld, SimRobot]:
    """The world with every object (and a pile's spares and box) and its robot."""
    from functools import partial

    from graspview.sim import objects
    from graspview.sim.robot import SimRobot
    from graspview.sim.types import ObjectPlacement
    from graspview.sim.world import CameraConfig as _CameraConfig
    from graspview.sim.world import build_world

    camera = camera or _CameraConfig()
    # Every body is built at the origin and parked at once; each try puts them on the table.
    placements = [ObjectPlacement(k, k, (0.0, 0.0, 0.0), 0.0) for k in (*chosen, *spares)]
    adder = partial(objects.add_object, textured=textured)
    world = build_world(
        placements,
        camera=camera,
        textured=textured,
        seed=seed,
        object_adder=adder,
        extras=_box_extras if layout == "pile" else None,
    )
    return world, SimRobot(world, seed=seed)


def _scene_objects(world: SimWorld, active: list[str]) -> tuple[SceneObject, ...]:
    """The records of the objects on the table, in the world's object order."""
    order = {info.name: i for i, info in enumerate(world.objects)}
    return tuple(
        SceneObject(
            name=info.name,
            kind=info.kind,
            colour=info.colour,
            role="clutter",
            T_base_obj=world.object_pose(info.name),
            size_m=info.size_m,
        )
        for info in (world.objects[order[n]] for n in sorted(active, key=lambda n: order[n]))
    )


def _one_try(
    world: SimWorld,
    robot: SimRobot,
    layout: str,
    names: list[str],
    spares: list[str],
    rng: np.random.Generator,
    T_overview: FloatArray,
) -> tuple[list[str], FloatArray]:
    """Put the objects on the table as ``layout`` says; return those on it and the overview
    configuration."""
    from graspview.hardware.gen3 import HOME_Q
    from graspview.sim.scene import _objects_interpenetrate

    world.set_arm_q(np.array(HOME_Q))
    for n in (*names, *spares):
        park_object(world, n)
    order = [names[i] for i in rng.permutation(len(names))]
    if layout == "pile":
        active = _drop_pile(world, order, spares, rng)
    else:
        _place_packed(world, order, rng)
        active = order
    if len(active) < len(names) or not all(in_workspace(world, n) for n in active):
        raise _TryFailed("every object resting inside the workspace")
    if object_speed(world, active) > REST_SPEED:
        raise _TryFailed("objects at rest after settling")
    if _objects_interpenetrate(world):
        raise _TryFailed("no interpenetrating objects")
    saved = robot.collision_model
    robot.collision_model = "truth"
    try:
        robot.rng = np.random.default_rng(int(rng.integers(2**31)))
        res = robot.move_camera_to(T_overview)
    finally:
        robot.collision_model = saved
    if not res.ok or res.q is None:
        raise _TryFailed(f"collision-free overview pose ({res.status.value})")
    return active, np.asarray(res.q, dtype=np.float64)
