"""Occlusion-controlled tabletop scenes: ``make_scene(target, occlusion, distance_m, seed)``.

A scene is the target, a few distractors and 0-2 occluders on the table, settled by physics, with
the arm at an initial wrist view whose camera centre is ``distance_m`` from the target's centre and
looks straight at it. The occlusion level is *measured*, not assumed:

    visible_fraction = target pixels in the full render / target pixels rendered alone

(the robot's own gripper counts as an occluder). Levels: none >= 0.95, easy 0.80-0.95, medium
0.35-0.65, hard 0.05-0.25 (the target is never fully hidden).

How the level is hit: the view is sampled first (azimuth around the base-to-target direction,
elevation per level, reachable by IK); occluders are stood between the target and the camera, just
in front of the target and turned to face the camera; their common sideways offset from the line of
sight is then bisected on rendered segmentation until the visible fraction is at the level's
middle, physics settles the scene, the view is re-aimed at the settled target and the fraction is
measured again. Distractors stay out of the sight corridor so they do not change the level. Each
failed try is counted by the constraint it broke; after ``max_tries`` a
:class:`SceneGenerationError` names the most frequent one.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError, UsageError
from graspview.geometry.camera import look_at

if TYPE_CHECKING:
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import CameraConfig, SimWorld

FloatArray = NDArray[np.float64]

LEVELS: dict[str, tuple[float, float]] = {
    "none": (0.95, 1.0),
    "easy": (0.80, 0.95),
    "medium": (0.35, 0.65),
    "hard": (0.05, 0.25),
}
OCCLUSION_LEVELS: tuple[str, ...] = tuple(LEVELS)
# Camera elevation above the target's horizontal plane (degrees) per level: low views let a
# table-top occluder hide more of a tall target (a box of height H standing s in front hides the
# target up to about H - s tan(elevation)).
ELEVATION_DEG: dict[str, tuple[float, float]] = {
    "none": (35.0, 65.0),
    "easy": (30.0, 60.0),
    "medium": (22.0, 45.0),
    "hard": (15.0, 35.0),
}
MIN_DISTANCE_M = 0.25  # closer, the open fingers (12 cm ahead of the camera) reach the target
MAX_DISTANCE_M = 0.80  # farther, wrist views of the target leave the Gen3's reach
AZIMUTH_SPREAD_RAD = math.radians(75.0)  # views from around the base-to-target direction
TARGET_REGION_X = (0.42, 0.62)
TARGET_REGION_Y = (-0.18, 0.18)
CLUTTER_REGION_X = (0.28, 0.85)
CLUTTER_REGION_Y = (-0.42, 0.42)
FOOTPRINT_MARGIN_M = 0.012
CORRIDOR_MARGIN_M = 0.03
DEFAULT_N_DISTRACTORS = 4
VIEW_SAMPLES_PER_TRY = 12
BISECTION_STEPS = 9
OCCLUDER_KINDS: dict[str, tuple[str, ...]] = {
    "easy": ("soda_can", "mug", "jar", "paper_cup", "cracker_box", "chips_can"),
    "medium": ("cereal_box", "cracker_box", "chips_can", "jar", "tissue_box"),
    "hard": ("cereal_box", "cracker_box", "chips_can"),
}


class SceneGenerationError(GraspViewError, RuntimeError):
    """No scene met every constraint within ``max_tries``; ``constraint`` names the one that failed
    most often and ``failures`` counts all of them."""

    def __init__(self, message: str, constraint: str, failures: dict[str, int]) -> None:
        super().__init__(message)
        self.constraint = constraint
        self.failures = failures


class _TryFailed(Exception):
    def __init__(self, constraint: str) -> None:
        super().__init__(constraint)
        self.constraint = constraint


@dataclass(frozen=True)
class SceneObject:
    """One object of a scene: catalogue kind, colour word, role and settled pose ``T_base_obj``."""

    name: str
    kind: str
    colour: str
    role: str  # "target", "occluder" or "distractor"
    T_base_obj: FloatArray = field(repr=False)
    size_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Scene:
    """A generated scene: the live world and robot (arm at the initial view) plus its record."""

    world: SimWorld = field(repr=False)
    robot: SimRobot = field(repr=False)
    target: str  # the target's object (body) name
    target_kind: str
    occlusion: str
    distance_m: float  # requested camera-to-target distance
    seed: int
    objects: tuple[SceneObject, ...]
    visible_fraction: float
    T_base_cam: FloatArray = field(repr=False)
    K: FloatArray = field(repr=False)
    measured_distance_m: float = float("nan")
    tries: int = 1
    generation_s: float = float("nan")
    rejected: dict[str, int] = field(default_factory=dict)  # failed tries by constraint

    def to_dict(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "target_kind": self.target_kind,
            "occlusion": self.occlusion,
            "occlusion_range": list(LEVELS[self.occlusion]),
            "distance_m": self.distance_m,
            "measured_distance_m": self.measured_distance_m,
            "seed": self.seed,
            "visible_fraction": self.visible_fraction,
            "T_base_cam": np.asarray(self.T_base_cam).tolist(),
            "K": np.asarray(self.K).tolist(),
            "image_hw": [int(self.world.camera.height), int(self.world.camera.width)],
            "joint_positions": self.robot.joint_positions().tolist(),
            "objects": [
                object_record(o, self.world.object_index, role=o.role) for o in self.objects
            ],
            "tries": self.tries,
            "generation_s": self.generation_s,
            "rejected_tries": self.rejected,
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)


# ----------------------------------------------------------------------------------------------
# Measurement


def visible_fraction(world: SimWorld, T_base_cam: NDArray[np.float64], target: str) -> float:
    """Visible target pixels / target pixels rendered with everything else hidden (0 when the
    target is outside the image). Everything includes the robot and the other objects."""
    idx = world.object_index.get(target)
    if idx is None:
        raise KeyError(f"unknown object {target!r}; objects: {sorted(world.object_index)}")
    alone = int(np.count_nonzero(world.render_segmentation(T_base_cam, only=[target]) == idx))
    if alone == 0:
        return 0.0
    seen = int(np.count_nonzero(world.render_segmentation(T_base_cam) == idx))
    return seen / alone


# ----------------------------------------------------------------------------------------------
# Footprints (oriented rectangles on the table) for collision-free placement


@dataclass(frozen=True)
class _Footprint:
    centre: tuple[float, float]
    half: tuple[float, float]
    yaw: float

    def axes(self) -> FloatArray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s], [-s, c]])

    def support(self, direction: FloatArray) -> float:
        """Half-width of the rectangle along unit ``direction``."""
        ax = self.axes()
        return float(self.half[0] * abs(ax[0] @ direction) + self.half[1] * abs(ax[1] @ direction))

    def overlaps(self, other: _Footprint, margin: float) -> bool:
        d = np.subtract(other.centre, self.centre)
        for axis in (*self.axes(), *other.axes()):
            if abs(d @ axis) > self.support(axis) + other.support(axis) + margin:
                return False  # separating axis found
        return True


def _footprint(kind: str, xy: tuple[float, float], yaw: float) -> _Footprint:
    from graspview.sim.objects import object_spec

    s = object_spec(kind).size_m
    return _Footprint((float(xy[0]), float(xy[1])), (s[0] / 2, s[1] / 2), float(yaw))


def _segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


# ----------------------------------------------------------------------------------------------
# The generator


_PROBE_CACHE: dict[Any, Any] = {}


def object_record(obj: Any, object_index: dict[str, int], **extra: Any) -> dict[str, Any]:
    """The JSON record of a placed object (a scene's ``to_dict``): name, kind, colour, ``extra``
    fields, segmentation id, size and pose ``T_base_obj``."""
    return {
        "name": obj.name,
        "kind": obj.kind,
        "colour": obj.colour,
        **extra,
        "segmentation_id": object_index[obj.name],
        "size_m": list(obj.size_m),
        "T_base_obj": np.asarray(obj.T_base_obj).tolist(),
    }


def _probe_robot(camera: CameraConfig) -> SimRobot:
    """An arm in an empty workcell, for cheap reachability checks of candidate views."""
    from graspview.sim.robot import SimRobot
    from graspview.sim.world import build_world

    key = camera
    if key not in _PROBE_CACHE:
        _PROBE_CACHE[key] = SimRobot(
            build_world([], camera=camera, textured=False), with_truth=False
        )
    return _PROBE_CACHE[key]


def _check_request(target: str, occlusion: str, distance_m: float) -> str:
    from graspview.sim.objects import TARGETS
    from graspview.sim.query import kind_from_name

    try:
        kind = kind_from_name(target)  # ValueError listing the known kinds
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    if kind not in TARGETS:
        raise UsageError(
            f"{target!r} is a distractor, not a grasp target; targets: {', '.join(TARGETS)}"
        )
    if occlusion not in LEVELS:
        raise UsageError(
            f"unknown occlusion level {occlusion!r}; known: {', '.join(OCCLUSION_LEVELS)}"
        )
    if (
        isinstance(distance_m, bool)
        or not isinstance(distance_m, (int, float))
        or not math.isfinite(distance_m)
    ):
        raise UsageError(f"distance_m must be a finite number, got {distance_m!r}")
    if not MIN_DISTANCE_M <= distance_m <= MAX_DISTANCE_M:
        raise UsageError(
            f"unreachable camera distance {distance_m} m: initial wrist views are supported from "
            f"{MIN_DISTANCE_M} to {MAX_DISTANCE_M} m from the target"
        )
    return kind


def check_scene_request(target: str, occlusion: str, distance_m: float) -> str:
    """The target kind of a scene request, or :class:`~graspview.errors.UsageError` (a
    ``ValueError``) naming the target, occlusion level or distance that cannot be generated."""
    return _check_request(target, occlusion, distance_m)


def _sample_view(
    rng: np.random.Generator,
    centre: FloatArray,
    distance_m: float,
    occlusion: str,
    probe: SimRobot,
) -> FloatArray:
    """A reachable look-at camera pose (image upright) at ``distance_m`` from ``centre``."""
    home_dir = math.atan2(-centre[1], -centre[0])  # from the target back towards the base
    el_lo, el_hi = ELEVATION_DEG[occlusion]
    for _ in range(VIEW_SAMPLES_PER_TRY):
        az = home_dir + float(rng.uniform(-AZIMUTH_SPREAD_RAD, AZIMUTH_SPREAD_RAD))
        el = math.radians(float(rng.uniform(el_lo, el_hi)))
        ray = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        T = look_at(centre + distance_m * ray, centre, (0.0, 0.0, -1.0))  # image down = table
        # The probe's IK restarts are random: reseed from the scene rng so results never depend
        # on which scenes were generated before (the probe is shared).
        probe.rng = np.random.default_rng(int(rng.integers(2**31)))
        if probe.check_camera_pose(T).ok:
            return T
    raise _TryFailed("reachable initial view (IK / workspace) at this distance")


def _choose_occluders(rng: np.random.Generator, occlusion: str, target_kind: str) -> list[str]:
    """Occluder kinds for ``occlusion``: enough of them (at most 3) to hide the target's share."""
    from graspview.sim.objects import object_spec

    if occlusion == "none":
        return []
    tgt = object_spec(target_kind).size_m
    target_width = 0.5 * (tgt[0] + tgt[1])  # seen from an unknown side: the mean extent
    pool = OCCLUDER_KINDS[occlusion]
    if occlusion in ("medium", "hard"):
        # Occluders about as tall as the target: a low one cannot hide enough of it.
        need = 0.9 if occlusion == "hard" else 0.6
        pool = tuple(k for k in pool if object_spec(k).size_m[2] >= need * tgt[2]) or (
            "cereal_box",
        )
    kinds: list[str] = []

    def too_small() -> bool:
        sizes = [object_spec(k).size_m for k in kinds]
        if not sizes:
            return True
        if occlusion == "easy":  # the group's face must be able to hide ~25% of the target's
            face = sum(s[0] * min(s[2], tgt[2]) for s in sizes)
            return face < 0.25 * target_width * tgt[2]
        return sum(s[0] for s in sizes) < target_width + 0.02  # a wall as wide as the target

    while too_small() and len(kinds) < 3:
        kinds.append(pool[int(rng.integers(len(pool)))])
    return kinds


@dataclass(frozen=True)
class _Layout:
    target_fp: _Footprint
    T_cam: FloatArray
    occluder_fps: tuple[_Footprint, ...]
    side: FloatArray  # unit vector along which the occluder group is shifted
    distractor_fps: tuple[_Footprint, ...]


def _sample_layout(
    rng: np.random.Generator,
    kind: str,
    occ_kinds: list[str],
    d_kinds: list[str],
    occlusion: str,
    distance_m: float,
    probe: SimRobot,
) -> _Layout:
    """Target pose, a reachable view, occluders in front of the target (no sideways offset yet)
    and collision-free distractors outside the sight corridor."""
    from graspview.sim.objects import object_spec, rest_height

    txy = np.array([rng.uniform(*TARGET_REGION_X), rng.uniform(*TARGET_REGION_Y)])
    target_fp = _footprint(kind, (txy[0], txy[1]), float(rng.uniform(-math.pi, math.pi)))
    centre = np.array([txy[0], txy[1], rest_height(kind)])
    T_cam = _sample_view(rng, centre, distance_m, occlusion, probe)
    cam_xy = T_cam[:2, 3]
    toward = (cam_xy - txy) / max(float(np.linalg.norm(cam_xy - txy)), 1e-9)
    side = np.array([-toward[1], toward[0]])
    if rng.random() < 0.5:
        side = -side  # which side of the target the gap opens on
    widths = [object_spec(k).size_m[0] for k in occ_kinds]
    gap = 0.004
    total = sum(widths) + gap * (len(widths) - 1)
    offsets = np.cumsum([0.0] + [w + gap for w in widths[:-1]]) + np.array(widths) / 2 - total / 2
    yaw = math.atan2(side[1], side[0])  # occluder's long axis sideways, its face to the camera
    occ_fps = []
    for k, off in zip(occ_kinds, offsets):
        # As close to the target as placement allows: a near occluder hides the most and leaves
        # room for the open fingers ahead of a close camera.
        s = (
            target_fp.support(toward)
            + object_spec(k).size_m[1] / 2
            + float(rng.uniform(0.008, 0.02))
        )
        c = txy + s * toward + off * side
        occ_fps.append(_footprint(k, (c[0], c[1]), yaw))
    # Keep distractors out of the line of sight and the arm's way: target -> camera -> base.
    r_t = math.hypot(*target_fp.half)
    corridor = [(txy, cam_xy, r_t + CORRIDOR_MARGIN_M), (cam_xy, np.zeros(2), 0.12)]
    taken = [target_fp, *occ_fps]
    d_fps: list[_Footprint] = []
    for k in d_kinds:
        r = math.hypot(*object_spec(k).size_m[:2]) / 2
        for _attempt in range(40):
            xy = (float(rng.uniform(*CLUTTER_REGION_X)), float(rng.uniform(*CLUTTER_REGION_Y)))
            fp = _footprint(k, xy, float(rng.uniform(-math.pi, math.pi)))
            p = np.asarray(xy)
            if any(fp.overlaps(o, FOOTPRINT_MARGIN_M) for o in taken + d_fps):
                continue
            if any(_segment_distance(p, a, b) < w + r for a, b, w in corridor):
                continue
            d_fps.append(fp)
            break
        else:
            raise _TryFailed("room on the table for the distractors")
    return _Layout(target_fp, T_cam, tuple(occ_fps), side, tuple(d_fps))


def make_scene(
    target: str,
    occlusion: str,
    distance_m: float,
    seed: int,
    *,
    n_distractors: int = DEFAULT_N_DISTRACTORS,
    max_tries: int = 16,
    camera: CameraConfig | None = None,
    textured: bool = True,
) -> Scene:
    """Generate a settled scene with the arm at an initial view ``distance_m`` from ``target``
    whose measured visible fraction is in ``LEVELS[occlusion]``. Same arguments, same scene.

    A *try* is one layout (target pose, view, occluder and distractor positions); tries re-use the
    compiled world of the same object set (``LAYOUTS_PER_WORLD`` of them) to stay fast. Raises
    ``ValueError`` for an unknown target or level or an unsupported distance, and
    :class:`SceneGenerationError` (naming the failed constraint) when ``max_tries`` fail.
    """
    from graspview.sim.world import CameraConfig as _CameraConfig

    t0 = time.perf_counter()
    kind = _check_request(target, occlusion, distance_m)
    if n_distractors < 0:
        raise ValueError(f"n_distractors must be >= 0, got {n_distractors}")
    if max_tries < 1:
        raise ValueError(f"max_tries must be >= 1, got {max_tries}")
    camera = camera or _CameraConfig()
    rng = np.random.default_rng(seed)
    failures: Counter[str] = Counter()
    tries = 0
    while tries < max_tries:
        scene, tries = _scenes_with_one_world(
            rng, kind, occlusion, float(distance_m), seed, n_distractors, camera, textured,
            failures, tries, max_tries,
        )  # fmt: skip
        if scene is not None:
            from dataclasses import replace

            elapsed = time.perf_counter() - t0
            return replace(scene, tries=tries, generation_s=elapsed, rejected=dict(failures))
    constraint, count = failures.most_common(1)[0]
    raise SceneGenerationError(
        f"could not generate a {occlusion!r} scene for {kind!r} at {distance_m} m (seed {seed}) in "
        f"{max_tries} tries; failed constraint: {constraint} ({count}x); all failures: "
        f"{dict(failures)}",
        constraint,
        dict(failures),
    )


LAYOUTS_PER_WORLD = 4


def _scenes_with_one_world(
    rng: np.random.Generator,
    kind: str,
    occlusion: str,
    distance_m: float,
    seed: int,
    n_distractors: int,
    camera: CameraConfig,
    textured: bool,
    failures: Counter[str],
    tries: int,
    max_tries: int,
) -> tuple[Scene | None, int]:
    """Choose an object set, build its world once and try up to ``LAYOUTS_PER_WORLD`` layouts."""
    from functools import partial

    from graspview.sim import objects
    from graspview.sim.robot import SimRobot
    from graspview.sim.types import ObjectPlacement
    from graspview.sim.world import build_world

    occ_kinds = _choose_occluders(rng, occlusion, kind)
    pool = [k for k in (*objects.DISTRACTORS, *objects.TARGETS) if k not in {kind, *occ_kinds}]
    d_kinds = [pool[int(rng.integers(len(pool)))] for _ in range(n_distractors)]
    probe = _probe_robot(camera)
    layout = None
    while layout is None and tries < max_tries:
        tries += 1
        try:
            layout = _sample_layout(rng, kind, occ_kinds, d_kinds, occlusion, distance_m, probe)
        except _TryFailed as exc:
            failures[exc.constraint] += 1
    if layout is None:
        return None, tries

    names, roles, kinds = [kind], ["target"], [kind]
    count: Counter[str] = Counter([kind])
    for role, ks in (("occluder", occ_kinds), ("distractor", d_kinds)):
        for k in ks:
            names.append(f"{k}_{count[k]}")
            count[k] += 1
            roles.append(role)
            kinds.append(k)
    fps = [layout.target_fp, *layout.occluder_fps, *layout.distractor_fps]
    placements = [
        ObjectPlacement(k, n, (fp.centre[0], fp.centre[1], objects.rest_height(k)), fp.yaw)
        for k, n, fp in zip(kinds, names, fps)
    ]
    adder = partial(objects.add_object, textured=textured)
    world = build_world(placements, camera=camera, textured=textured, seed=seed, object_adder=adder)
    robot = SimRobot(world, seed=seed)
    for n_layout in range(LAYOUTS_PER_WORLD):
        if n_layout > 0:
            if tries >= max_tries:
                break
            tries += 1
            try:
                layout = _sample_layout(rng, kind, occ_kinds, d_kinds, occlusion, distance_m, probe)
            except _TryFailed as exc:
                failures[exc.constraint] += 1
                continue
        try:
            scene = _realise(world, robot, layout, names, roles, kinds, occlusion, distance_m, seed)
            return scene, tries
        except _TryFailed as exc:
            failures[exc.constraint] += 1
    world.close()
    return None, tries


def _set_poses(world: SimWorld, names: list[str], kinds: list[str], fps: list[_Footprint]) -> None:
    """Teleport objects to their footprints, resting, at zero velocity (arm back home)."""
    import mujoco

    from graspview.hardware.gen3 import HOME_Q
    from graspview.sim.objects import rest_height
    from graspview.sim.world import TABLE_TOP_Z

    m, d = world.model, world.data
    for n, k, fp in zip(names, kinds, fps):
        jnt = m.body(n).jntadr[0]
        q, v = int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt])
        d.qpos[q : q + 3] = (fp.centre[0], fp.centre[1], TABLE_TOP_Z + rest_height(k))
        d.qpos[q + 3 : q + 7] = (math.cos(fp.yaw / 2), 0.0, 0.0, math.sin(fp.yaw / 2))
        d.qvel[v : v + 6] = 0.0
    world.set_arm_q(np.array(HOME_Q))
    mujoco.mj_forward(m, d)


def _realise(
    world: SimWorld,
    robot: SimRobot,
    layout: _Layout,
    names: list[str],
    roles: list[str],
    kinds: list[str],
    occlusion: str,
    distance_m: float,
    seed: int,
) -> Scene:
    """Put one layout into the world, reach the view, tune the occluders, settle and measure."""
    lo, hi = LEVELS[occlusion]
    target = names[0]
    occ_names = [n for n, r in zip(names, roles) if r == "occluder"]
    fps = [layout.target_fp, *layout.occluder_fps, *layout.distractor_fps]
    _set_poses(world, names, kinds, fps)
    T_cam = layout.T_cam
    # Reach the view with the occluders parked under the table: they are shifted sideways next,
    # and the arm is checked against their final poses then.
    _park(world, occ_names)
    res = robot.move_camera_to(T_cam)
    if not res.ok:
        raise _TryFailed(f"collision-free initial view ({res.status.value})")
    if occ_names:
        _unpark(world, occ_names)
        goal = 0.5 * (lo + hi)
        _tune_occluders(
            world, T_cam, target, occ_names, list(layout.occluder_fps), layout.side, goal, lo, hi
        )
        if _objects_interpenetrate(world):
            raise _TryFailed("shifted occluders clear of other objects")
        if robot.collisions_at(robot.joint_positions()):
            T_cam = _rolled_view(robot, T_cam)
    world.settle(max_time_s=1.0, tol=2e-3)
    # Re-aim at the settled target (it may have moved by a millimetre), keeping the roll.
    c = world.object_pose(target)[:3, 3]
    back = T_cam[:3, 3] - c
    T_aim = look_at(c + distance_m * back / np.linalg.norm(back), c, T_cam[:3, 1])
    res = robot.move_camera_to(T_aim)
    if not res.ok:
        raise _TryFailed(f"collision-free initial view after settling ({res.status.value})")
    T_cam = robot.T_base_cam()
    vf = visible_fraction(world, T_cam, target)
    if not lo <= vf <= hi:
        raise _TryFailed(f"visible fraction in [{lo}, {hi}] after settling")
    scene_objects = tuple(
        SceneObject(
            name=n,
            kind=info.kind,
            colour=info.colour,
            role=r,
            T_base_obj=world.object_pose(n),
            size_m=info.size_m,
        )
        for n, r, info in zip(names, roles, world.objects)
    )
    return Scene(
        world=world,
        robot=robot,
        target=target,
        target_kind=kinds[0],
        occlusion=occlusion,
        distance_m=distance_m,
        seed=seed,
        objects=scene_objects,
        visible_fraction=float(vf),
        T_base_cam=T_cam,
        K=world.camera.K,
        measured_distance_m=float(np.linalg.norm(T_cam[:3, 3] - world.object_pose(target)[:3, 3])),
    )


def _rolled_view(robot: SimRobot, T_cam: FloatArray) -> FloatArray:
    """The same view rolled about the optical axis so the fingers (below the optical axis in an
    upright image) clear a near occluder; raises when no roll is collision-free."""
    from graspview.geometry.se3 import make_pose, rot_z

    for roll in (math.pi / 2, -math.pi / 2, math.pi):
        T = T_cam @ make_pose(rot_z(roll))
        if robot.move_camera_to(T).ok:
            return T
    raise _TryFailed("collision-free initial view (arm vs. shifted occluders)")


PARK_DEPTH_M = 0.5


def _park(world: SimWorld, names: list[str]) -> None:
    _shift_z(world, names, -PARK_DEPTH_M)


def _unpark(world: SimWorld, names: list[str]) -> None:
    _shift_z(world, names, PARK_DEPTH_M)


def _shift_z(world: SimWorld, names: list[str], dz: float) -> None:
    import mujoco

    m, d = world.model, world.data
    for n in names:
        d.qpos[int(m.jnt_qposadr[m.body(n).jntadr[0]]) + 2] += dz
    mujoco.mj_kinematics(m, d)


def _tune_occluders(
    world: SimWorld,
    T_cam: FloatArray,
    target: str,
    occ_names: list[str],
    occ_fps: list[_Footprint],
    side: FloatArray,
    goal: float,
    lo: float,
    hi: float,
) -> None:
    """Bisect the occluders' common sideways offset until the visible fraction is near ``goal``
    (visible fraction grows as the group slides off the line of sight)."""
    import mujoco

    m, d = world.model, world.data
    idx = world.object_index[target]
    alone = int(np.count_nonzero(world.render_segmentation(T_cam, only=[target]) == idx))
    if alone == 0:
        raise _TryFailed("target inside the initial view")
    adrs = [int(m.jnt_qposadr[m.body(n).jntadr[0]]) for n in occ_names]
    base_xy = [np.asarray(fp.centre) for fp in occ_fps]

    def fraction_at(offset: float) -> float:
        for adr, xy in zip(adrs, base_xy):
            d.qpos[adr : adr + 2] = xy + offset * side
        mujoco.mj_kinematics(m, d)
        return int(np.count_nonzero(world.render_segmentation(T_cam) == idx)) / alone

    f = fraction_at(0.0)
    if f > hi:
        raise _TryFailed("occluders large enough for the level (target still too visible)")
    close_enough = 0.2 * (hi - lo)  # stop inside the middle of the band: settling may shift it
    a, b = 0.0, 0.5 * sum(2 * fp.half[0] for fp in occ_fps) + 0.2
    best, best_err = 0.0, abs(f - goal)
    for _ in range(BISECTION_STEPS):
        if best_err <= close_enough:
            break
        mid = 0.5 * (a + b)
        f = fraction_at(mid)
        if abs(f - goal) < best_err:
            best, best_err = mid, abs(f - goal)
        a, b = (mid, b) if f < goal else (a, mid)
    f = fraction_at(best)
    mujoco.mj_forward(m, d)
    if not lo <= f <= hi:
        raise _TryFailed(f"occluder offset reaching [{lo}, {hi}] visible")


def _objects_interpenetrate(world: SimWorld) -> bool:
    import mujoco

    m, d = world.model, world.data
    mujoco.mj_collision(m, d)
    for k in range(d.ncon):
        g1, g2 = d.contact.geom[k]
        o1, o2 = world.geom_object[g1], world.geom_object[g2]
        if o1 >= 0 and o2 >= 0 and o1 != o2 and d.contact.dist[k] < -1e-3:
            return True
    return False


# ----------------------------------------------------------------------------------------------
# CLI body


def colour_segmentation(seg: NDArray[np.int32]) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 colour coding of an object-index image: -1 black, object i a fixed hue."""
    out = np.zeros((*seg.shape, 3), dtype=np.uint8)
    ids = np.unique(seg[seg >= 0])
    for i in ids:
        h = (i * 0.618033988749895) % 1.0  # golden-ratio hues: neighbours get distinct colours
        rgb = np.array([abs(h * 6 - 3) - 1, 2 - abs(h * 6 - 2), 2 - abs(h * 6 - 4)]).clip(0, 1)
        out[seg == i] = (55 + 200 * rgb).astype(np.uint8)
    return out
