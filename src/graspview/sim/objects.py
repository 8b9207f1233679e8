"""The object library: the paper's eight grasp targets and a set of distractors/occluders.

Each kind has plausible real dimensions, mass, friction and colours, a watertight procedural visual
mesh (``meshes.py``), an optional procedural cube texture (``textures.py``) and *separate* collision
geometry made of primitives or a few convex mesh parts (MuJoCo collides meshes by their convex
hull, so concave shapes such as the kettle, banana and tape roll are split into convex pieces).

Frames and conventions
- The object frame (= the MuJoCo body frame) has its origin at the centre of the object's
  axis-aligned bounding box when resting in its canonical pose, +z up. Placed on a table whose top
  is at height ``h``, the body origin is at ``h + rest_height(kind)``.
- Names follow ``sim/types.py``: body ``placement.name``; geoms ``f"{name}/{part}"`` (visual parts
  ``vis_*``, collision parts ``col_*``); freejoint ``f"{name}/free"``.
- Geom groups: opaque visuals 2, transparent visuals 4 (the translucent bottle: alpha 0.3),
  collision 3. Visual geoms have no contacts and no mass; the collision geoms carry the whole mass.
- Grasps (:func:`scripted_grasps`) are ``T_obj_tcp`` with the TCP convention of ``robots/base.py``:
  TCP origin midway between the fingertip pads, +z the approach direction (out of the palm), +x
  the closing direction (the fingers move along ±x), +y = z × x; this matches ``T_EE_TCP`` of
  ``hardware/gen3.py`` (the Menagerie 2F-85 "pinch" site).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from graspview.sim.types import (
    GROUP_COLLISION,
    GROUP_OBJECT,
    GROUP_TRANSPARENT,
    ObjectInfo,
    ObjectPlacement,
)

if TYPE_CHECKING:
    import mujoco
    import trimesh

FloatArray = NDArray[np.float64]

# Robotiq 2F-85 facts used to make the scripted grasps feasible (Robotiq 2F-85 manual: 85 mm
# stroke). FINGERTIP_BELOW_TCP is how far the fingertip pads reach past the TCP along the approach
# axis (measured on the Menagerie 2F-85 of sim/world.py: pad boxes end 4.4 mm past the pinch
# site); grasps keep the tips TABLE_CLEARANCE above the table.
GRIPPER_MAX_OPENING_M = 0.085
FINGERTIP_BELOW_TCP_M = 0.005
TABLE_CLEARANCE_M = 0.002

TEXTURE_SIZE = 64


@dataclass(frozen=True)
class VisualPart:
    """One rendered part of an object: a watertight mesh in the object's frame."""

    name: str
    mesh: trimesh.Trimesh = field(repr=False, compare=False)
    rgb: tuple[float, float, float]
    texture_style: str = "matte"
    alpha: float = 1.0
    recolour: bool = True  # takes the instance's palette colour (False: fixed, e.g. a white cap)
    # Drawn as a MuJoCo box primitive fitted to the mesh bounds: a cube texture then maps face by
    # face, whereas on a box *mesh* it is projected from the centre and smears diagonally.
    box: bool = False


@dataclass(frozen=True)
class CollisionPart:
    """One collision primitive in the object's frame.

    shape: "box" (size = half extents), "cylinder" (radius, half height; axis +z), "sphere"
    (radius), "ellipsoid" (semi-axes), "capsule" (radius; ``fromto`` gives its segment) or "mesh"
    (convex hull of ``mesh``).
    """

    name: str
    shape: str
    size: tuple[float, ...] = ()
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fromto: tuple[float, float, float, float, float, float] | None = None
    mesh: trimesh.Trimesh | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class ObjectSpec:
    """Frozen catalogue entry. Geometry (``visuals``, ``collisions``, ``grasps``) is in the object
    frame (origin at the bounding-box centre)."""

    kind: str
    is_target: bool
    description: str
    aliases: tuple[str, ...]
    palette: tuple[tuple[str, tuple[float, float, float]], ...]  # (colour word, rgb 0..1)
    mass_kg: float
    friction: tuple[float, float, float]  # MuJoCo (sliding, torsional, rolling)
    size_m: tuple[float, float, float]
    rest_height_m: float
    visuals: tuple[VisualPart, ...] = field(repr=False)
    collisions: tuple[CollisionPart, ...] = field(repr=False)
    grasps: tuple[tuple[FloatArray, float], ...] = field(repr=False, compare=False)
    transparent: bool = False

    @property
    def colour_words(self) -> tuple[str, ...]:
        return tuple(c for c, _ in self.palette)


# --------------------------------------------------------------------------------------------
# Grasp frames


def top_down_grasp(x: float, y: float, z: float, closing_yaw: float) -> FloatArray:
    """TCP at (x, y, z) approaching straight down (-z), closing along (cos yaw, sin yaw, 0)."""
    T = np.eye(4)
    xv = np.array([np.cos(closing_yaw), np.sin(closing_yaw), 0.0])
    zv = np.array([0.0, 0.0, -1.0])
    T[:3, 0] = xv
    T[:3, 1] = np.cross(zv, xv)
    T[:3, 2] = zv
    T[:3, 3] = (x, y, z)
    return T


def side_grasp(x: float, y: float, z: float, approach_yaw: float, roll: int = 0) -> FloatArray:
    """TCP at (x, y, z) approaching horizontally along (cos yaw, sin yaw, 0), closing horizontally;
    ``roll=1`` turns the gripper half a turn about the approach axis (the camera side flips)."""
    T = np.eye(4)
    zv = np.array([np.cos(approach_yaw), np.sin(approach_yaw), 0.0])
    xv = np.array([-np.sin(approach_yaw), np.cos(approach_yaw), 0.0]) * (-1.0 if roll else 1.0)
    T[:3, 0] = xv
    T[:3, 1] = np.cross(zv, xv)
    T[:3, 2] = zv
    T[:3, 3] = (x, y, z)
    return T


def _tcp_height(desired_z: float) -> float:
    """Lowest TCP height (natural frame: table at z=0) that keeps the fingertips off the table."""
    return max(desired_z, FINGERTIP_BELOW_TCP_M + TABLE_CLEARANCE_M)


# --------------------------------------------------------------------------------------------
# Builders: each returns visuals, collisions and grasps in the NATURAL frame (table at z=0, object
# roughly centred in x/y); _finalise() shifts everything to the bounding-box-centred object frame.

Built = tuple[list[VisualPart], list[CollisionPart], list[tuple[FloatArray, float]]]


def _cyl(
    name: str, r: float, z0: float, z1: float, x: float = 0.0, y: float = 0.0
) -> CollisionPart:
    return CollisionPart(name, "cylinder", (r, (z1 - z0) / 2), (x, y, (z0 + z1) / 2))


def _box(
    name: str, ext: tuple[float, float, float], pos: tuple[float, float, float], yaw: float = 0.0
) -> CollisionPart:
    q = (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))
    return CollisionPart(name, "box", tuple(e / 2 for e in ext), pos, q)


def _ring_wall(
    name: str, r: float, thickness: float, z0: float, z1: float, n: int
) -> list[CollisionPart]:
    """A cylindrical wall of outer radius ``r`` as ``n`` boxes around the axis (MuJoCo has no
    hollow primitive): each box spans its chord of the outer circle, so the outside is as round as
    an ``n``-gon allows and no gap opens between neighbours."""
    chord = 2.0 * r * np.sin(np.pi / n)
    centre = r * np.cos(np.pi / n) - thickness / 2
    return [
        _box(
            f"{name}{i}",
            (thickness, chord + thickness, z1 - z0),
            (centre * np.cos(a), centre * np.sin(a), (z0 + z1) / 2),
            yaw=float(a),
        )
        for i, a in enumerate(2.0 * np.pi * np.arange(n) / n)
    ]


def _build_kettle() -> Built:
    from graspview.sim import meshes as M

    # Stovetop kettle with an arched top handle: graspable top-down across the handle bar.
    body = M.revolve(
        [
            (0, 0),
            (0.078, 0),
            (0.085, 0.02),
            (0.085, 0.09),
            (0.075, 0.125),
            (0.05, 0.145),
            (0, 0.145),
        ],
        40,
    )
    knob = M.revolve([(0, 0.14), (0.014, 0.14), (0.016, 0.16), (0.008, 0.168), (0, 0.168)], 16)
    s = np.linspace(0, 1, 8)[:, None]
    spout_path = np.array([0.06, 0.0, 0.05]) * (1 - s) + np.array([0.135, 0.0, 0.125]) * s
    spout = M.tube_along_path(spout_path, np.linspace(0.016, 0.009, 8), 12)
    t = np.linspace(0.0, np.pi, 17)
    handle_path = np.column_stack([0.058 * np.cos(t), np.zeros_like(t), 0.13 + 0.1 * np.sin(t)])
    handle = M.tube_along_path(handle_path, 0.011, 12)
    visuals = [
        VisualPart("vis_body", body, (0.78, 0.78, 0.8), "speckle"),
        VisualPart("vis_knob", knob, (0.08, 0.08, 0.08), "matte", recolour=False),
        VisualPart("vis_spout", spout, (0.78, 0.78, 0.8), "speckle"),
        VisualPart("vis_handle", handle, (0.08, 0.08, 0.08), "matte", recolour=False),
    ]
    cols = [
        _cyl("col_body", 0.084, 0.0, 0.135),
        _cyl("col_top", 0.055, 0.135, 0.145),
        _cyl("col_knob", 0.015, 0.145, 0.166),
        CollisionPart("col_spout", "capsule", (0.012,), fromto=(0.07, 0, 0.06, 0.13, 0, 0.12)),
    ]
    ts = np.linspace(0.0, np.pi, 7)
    pts = np.column_stack([0.058 * np.cos(ts), np.zeros_like(ts), 0.13 + 0.1 * np.sin(ts)])
    for i in range(len(pts) - 1):
        cols.append(
            CollisionPart(f"col_handle{i}", "capsule", (0.011,), fromto=(*pts[i], *pts[i + 1]))
        )
    # TCP 6 mm below the bar's centre: the pads' contact patch then centres on the bar.
    grasps = [(top_down_grasp(0.0, 0.0, 0.222, yaw), 0.022) for yaw in (np.pi / 2, -np.pi / 2)]
    return visuals, cols, grasps


def _build_bottle() -> Built:
    from graspview.sim import meshes as M

    profile = [(0, 0), (0.029, 0), (0.0325, 0.006), (0.0325, 0.14), (0.03, 0.155), (0.02, 0.174),
               (0.0135, 0.184), (0.0135, 0.19), (0, 0.19)]  # fmt: skip
    shell = M.revolve(profile, 40)
    cap = M.revolve([(0, 0.186), (0.0152, 0.186), (0.0152, 0.208), (0, 0.208)], 24)
    visuals = [
        VisualPart("vis_shell", shell, (0.82, 0.9, 0.95), "matte", alpha=0.3),
        VisualPart("vis_cap", cap, (0.1, 0.3, 0.8), "matte", recolour=False),
    ]
    cols = [_cyl("col_body", 0.0325, 0.0, 0.155), _cyl("col_shoulder", 0.021, 0.155, 0.186),
            _cyl("col_cap", 0.0152, 0.186, 0.208)]  # fmt: skip
    # Side grasps around the body; top-down only on the cap (lower, the palm would hit the cap).
    grasps = [
        (side_grasp(0, 0, 0.1, yaw, roll), 0.065)
        for yaw in np.arange(4) * np.pi / 2
        for roll in (0, 1)
    ]
    grasps += [(top_down_grasp(0, 0, 0.199, yaw), 0.0304) for yaw in (0.0, np.pi / 2)]
    return visuals, cols, grasps


def _build_carambola() -> Built:
    from graspview.sim import meshes as M

    sec = M.star(5, 0.032, 0.02, per_edge=3)
    rot = np.deg2rad(18.0)  # two ridges down, one up: the fruit's stable resting pose
    c, s = np.cos(rot), np.sin(rot)
    sec = sec @ np.array([[c, s], [-s, c]])
    xs = np.linspace(-0.055, 0.055, 13)
    scales = 0.35 + 0.65 * np.sqrt(np.clip(1 - (xs / 0.06) ** 2, 0, 1))
    fruit = M.extrude_along_x(sec, xs, scales, pointed=True)
    fruit.apply_translation((0, 0, -fruit.bounds[0, 2]))
    visuals = [VisualPart("vis_fruit", fruit, (0.86, 0.8, 0.18), "speckle")]
    cols = [CollisionPart("col_fruit", "mesh", mesh=fruit)]
    zc = fruit.bounds[1, 2] / 2
    width = float(fruit.extents[1])
    grasps = [
        (top_down_grasp(x, 0, _tcp_height(zc), np.pi / 2 * k), width)
        for x in (0.0, 0.015)
        for k in (1, -1)
    ]
    return visuals, cols, grasps


def _banana_rings(phis: FloatArray, k: int = 10) -> tuple[FloatArray, FloatArray]:
    from graspview.sim import meshes as M

    rc, r_max = 0.13, 0.018
    radius = r_max * (0.3 + 0.7 * np.sqrt(np.clip(1 - (phis / 0.72) ** 2, 0, 1)))
    sec = M.superellipse(1.0, 1.0, k, exponent=2.6)  # rounded pentagon-ish section
    rings = []
    for phi, r in zip(phis, radius):
        centre = np.array([rc * np.sin(phi), rc * np.cos(phi) - rc, r_max])
        u = np.array([np.sin(phi), np.cos(phi), 0.0])
        v = np.array([0.0, 0.0, 1.0])
        rings.append(centre + r * (sec[:, :1] * u + sec[:, 1:] * v))
    return np.stack(rings), radius


def _build_banana() -> Built:
    from graspview.sim import meshes as M

    phis = np.linspace(-0.68, 0.68, 19)
    rings, radius = _banana_rings(phis)
    fruit = M.loft(rings)
    visuals = [VisualPart("vis_fruit", fruit, (0.95, 0.82, 0.2), "speckle")]
    cols = []
    bounds = [0, 5, 9, 13, 18]  # four convex pieces along the arc
    for i in range(4):
        piece = M.loft(rings[bounds[i] : bounds[i + 1] + 1])
        cols.append(CollisionPart(f"col_piece{i}", "mesh", mesh=piece))
    r_mid = float(radius[len(phis) // 2])
    grasps = []
    for phi in (0.0, -0.15, 0.15):
        cx, cy = 0.13 * np.sin(phi), 0.13 * np.cos(phi) - 0.13
        yaw = float(np.arctan2(np.cos(phi), np.sin(phi)))  # close across the local radial direction
        grasps.append((top_down_grasp(cx, cy, _tcp_height(0.018), yaw), 2 * r_mid))
    return visuals, cols, grasps


def _build_mango() -> Built:
    import trimesh

    a, b, c = 0.056, 0.037, 0.034
    fruit = trimesh.creation.icosphere(subdivisions=3)
    v = fruit.vertices.copy()
    # Slight kidney asymmetry: the belly side (+y) bulges towards the stem end.
    v[:, 1] *= 1 + 0.08 * v[:, 0]
    fruit.vertices = v * (a, b, c)
    fruit.apply_translation((0, 0, -fruit.bounds[0, 2]))
    visuals = [VisualPart("vis_fruit", fruit, (0.95, 0.62, 0.15), "speckle")]
    cols = [CollisionPart("col_fruit", "ellipsoid", (a, b, c), (0, 0, c))]
    width = float(fruit.extents[1])
    grasps = [
        (top_down_grasp(x, 0, c, np.pi / 2 * k), width) for x in (0.0, 0.012) for k in (1, -1)
    ]
    return visuals, cols, grasps


def _build_tape() -> Built:
    from graspview.sim import meshes as M

    # Masking-tape roll lying flat: 76 mm core, 95 mm outside, 48 mm wide. Too wide to grasp across
    # (95 mm > 85 mm); graspable by its rim with one finger in the core.
    r_core_in, r_core, r_out, h = 0.0365, 0.038, 0.0475, 0.048
    tape = M.translated(M.ring_slab(r_out, r_core, h, 48), (0, 0, h / 2))
    core = M.translated(M.ring_slab(r_core, r_core_in, h + 0.001, 48), (0, 0, (h + 0.001) / 2))
    visuals = [
        VisualPart("vis_tape", tape, (0.93, 0.87, 0.68), "stripes"),
        VisualPart("vis_core", core, (0.55, 0.4, 0.25), "grain", recolour=False),
    ]
    n = 12
    r_mid, thick = (r_core_in + r_out) / 2, r_out - r_core_in
    chord = 2 * r_out * np.tan(np.pi / n)
    cols = []
    for i in range(n):
        a = 2 * np.pi * i / n
        cols.append(
            _box(f"col_seg{i}", (thick, chord, h), (r_mid * np.cos(a), r_mid * np.sin(a), h / 2), a)
        )
    grasps = []
    for i in range(8):
        a = 2 * np.pi * i / 8
        grasps.append(
            (top_down_grasp(r_mid * np.cos(a), r_mid * np.sin(a), _tcp_height(h - 0.025), a), thick)
        )
    return visuals, cols, grasps


def _build_ruler() -> Built:
    from graspview.sim import meshes as M

    # Thick wooden ruler (300 x 30 x 6 mm): a thin one cannot be pinched off a table by a 2F-85.
    ext = (0.30, 0.03, 0.006)
    visuals = [
        VisualPart(
            "vis_ruler",
            M.translated(M.box(ext), (0, 0, ext[2] / 2)),
            (0.85, 0.7, 0.45),
            "ticks",
            box=True,
        )
    ]
    cols = [_box("col_ruler", ext, (0, 0, ext[2] / 2))]
    grasps = [
        (top_down_grasp(x, 0, _tcp_height(0.003), np.pi / 2 * k), 0.03)
        for x in (0.0, 0.04, -0.04)
        for k in (1, -1)
    ]
    return visuals, cols, grasps


def _build_ketchup() -> Built:
    import trimesh

    from graspview.sim import meshes as M

    sec = M.superellipse(0.035, 0.024, 32, exponent=2.6)
    zs = np.array([0.0, 0.004, 0.02, 0.12, 0.14, 0.152, 0.16])
    sc = np.array([0.9, 0.97, 1.0, 1.0, 0.85, 0.6, 0.45])
    rings = np.stack([np.column_stack([f * sec, np.full(len(sec), z)]) for z, f in zip(zs, sc)])
    body = M.loft(rings)
    cap = M.revolve([(0, 0.158), (0.017, 0.158), (0.017, 0.185), (0.008, 0.192), (0, 0.192)], 24)
    visuals = [
        VisualPart("vis_body", body, (0.78, 0.07, 0.04), "print"),
        VisualPart("vis_cap", cap, (0.95, 0.95, 0.93), "matte", recolour=False),
    ]
    cols = [
        CollisionPart("col_body", "mesh", mesh=trimesh.convex.convex_hull(body)),
        _cyl("col_cap", 0.017, 0.158, 0.19),
    ]
    grasps = [(side_grasp(0, 0, 0.09, yaw, roll), 0.048) for yaw in (0.0, np.pi) for roll in (0, 1)]
    grasps += [(top_down_grasp(0, 0, 0.176, yaw), 0.034) for yaw in (0.0, np.pi / 2)]  # by the cap
    return visuals, cols, grasps


def _box_object(
    ext: tuple[float, float, float], rgb: tuple[float, float, float], style: str
) -> Built:
    from graspview.sim import meshes as M

    mesh = M.translated(M.box(ext), (0, 0, ext[2] / 2))
    grasps = []
    if ext[1] < GRIPPER_MAX_OPENING_M:
        grasps.append((top_down_grasp(0, 0, _tcp_height(ext[2] - 0.02), np.pi / 2), ext[1]))
    return (
        [VisualPart("vis_box", mesh, rgb, style, box=True)],
        [_box("col_box", ext, (0, 0, ext[2] / 2))],
        grasps,
    )


def _can_object(r: float, h: float, rgb: tuple[float, float, float], style: str) -> Built:
    from graspview.sim import meshes as M

    rim = min(0.004, 0.1 * r)
    prof = [(0, 0), (r - rim, 0), (r, rim), (r, h - rim), (r - rim, h), (0, h)]
    mesh = M.revolve(prof, 32)
    grasps = []
    if 2 * r < GRIPPER_MAX_OPENING_M:
        grasps.append((top_down_grasp(0, 0, _tcp_height(h - 0.02), np.pi / 2), 2 * r))
    return [VisualPart("vis_can", mesh, rgb, style)], [_cyl("col_can", r, 0, h)], grasps


def _build_mug() -> Built:
    from graspview.sim import meshes as M

    r, h, wall = 0.041, 0.095, 0.004
    cup = M.revolve([(0, 0), (r, 0), (r, h), (r - wall, h), (r - wall, 0.008), (0, 0.008)], 36)
    t = np.linspace(-np.pi / 2, np.pi / 2, 11)
    handle = M.tube_along_path(
        np.column_stack([r + 0.022 * np.cos(t), np.zeros_like(t), 0.05 + 0.028 * np.sin(t)]),
        0.006,
        10,
    )
    visuals = [
        VisualPart("vis_cup", cup, (0.9, 0.9, 0.88), "speckle"),
        VisualPart("vis_handle", handle, (0.9, 0.9, 0.88), "speckle"),
    ]
    # Hollow like its mesh: a base and a ring of wall boxes. WHY: a solid cylinder made the rim
    # grasp (the catalogue's, and what a planner sees from above: an open cup) physically
    # impossible, the inner finger landing on an invisible lid (issue 19).
    cols = [_cyl("col_base", r, 0, 0.008), *_ring_wall("col_wall", r, wall, 0.008, h, 16)]
    cols.append(_box("col_handle", (0.024, 0.012, 0.06), (r + 0.014, 0, 0.05)))
    return visuals, cols, [(top_down_grasp(r - wall / 2, 0, h - 0.015, 0.0), wall)]


def _build_paper_cup() -> Built:
    import trimesh

    from graspview.sim import meshes as M

    cup = M.revolve(
        [(0, 0), (0.027, 0), (0.04, 0.09), (0.0385, 0.09), (0.0255, 0.004), (0, 0.004)], 32
    )
    hull = trimesh.convex.convex_hull(cup)
    return (
        [VisualPart("vis_cup", cup, (0.95, 0.95, 0.95), "print")],
        [CollisionPart("col_cup", "mesh", mesh=hull)],
        [],
    )


def _build_jar() -> Built:
    from graspview.sim import meshes as M

    glass = M.revolve(
        [(0, 0), (0.038, 0), (0.04, 0.005), (0.04, 0.085), (0.034, 0.095), (0, 0.095)], 32
    )
    lid = M.revolve([(0, 0.093), (0.036, 0.093), (0.036, 0.108), (0, 0.108)], 32)
    visuals = [
        VisualPart("vis_glass", glass, (0.55, 0.1, 0.25), "speckle"),
        VisualPart("vis_lid", lid, (0.85, 0.75, 0.2), "stripes", recolour=False),
    ]
    cols = [_cyl("col_glass", 0.04, 0, 0.093), _cyl("col_lid", 0.036, 0.093, 0.108)]
    return visuals, cols, [(top_down_grasp(0, 0, 0.09, np.pi / 2), 0.072)]


def _build_sponge() -> Built:
    from graspview.sim import meshes as M

    foam = M.translated(M.box((0.11, 0.07, 0.025)), (0, 0, 0.0125))
    scour = M.translated(M.box((0.11, 0.07, 0.01)), (0, 0, 0.03))
    visuals = [
        VisualPart("vis_foam", foam, (0.95, 0.85, 0.2), "speckle", box=True),
        VisualPart("vis_scour", scour, (0.1, 0.5, 0.2), "speckle", recolour=False, box=True),
    ]
    return (
        visuals,
        [_box("col_sponge", (0.11, 0.07, 0.035), (0, 0, 0.0175))],
        [(top_down_grasp(0, 0, _tcp_height(0.02), np.pi / 2), 0.07)],
    )


def _build_apple() -> Built:
    from graspview.sim import meshes as M

    t = np.linspace(-np.pi / 2, np.pi / 2, 13)
    prof = np.column_stack([0.04 * np.cos(t) * (1 + 0.05 * np.sin(t)), 0.037 + 0.037 * np.sin(t)])
    prof[0, 0] = prof[-1, 0] = 0.0
    apple = M.revolve(prof, 28)
    apple.apply_translation((0, 0, -apple.bounds[0, 2]))
    return (
        [VisualPart("vis_fruit", apple, (0.75, 0.1, 0.08), "speckle")],
        [CollisionPart("col_fruit", "sphere", (0.038,), (0, 0, 0.038))],
        [(top_down_grasp(0, 0, 0.037, np.pi / 2), 0.08)],
    )


RED, GREEN, BLUE, YELLOW = (0.75, 0.1, 0.08), (0.2, 0.55, 0.2), (0.15, 0.3, 0.75), (0.95, 0.8, 0.15)
WHITE, ORANGE, BROWN, SILVER = (
    (0.92, 0.92, 0.9),
    (0.95, 0.5, 0.1),
    (0.5, 0.32, 0.18),
    (0.75, 0.76, 0.78),
)
PURPLE, BLACK = (0.45, 0.2, 0.55), (0.1, 0.1, 0.1)


@dataclass(frozen=True)
class CatalogueEntry:
    """One kind of the catalogue as written: its words, physics and geometry builder."""

    kind: str
    is_target: bool
    description: str
    aliases: tuple[str, ...]
    palette: tuple[tuple[str, tuple[float, float, float]], ...]
    mass_kg: float
    friction: tuple[float, float, float]
    build: Callable[[], Built]
    transparent: bool = False


PLASTIC = (0.7, 0.005, 0.0001)
FRUIT = (0.9, 0.01, 0.0002)
CARD = (0.6, 0.005, 0.0001)
METAL = (0.5, 0.005, 0.0001)
WOOD = (0.6, 0.005, 0.0001)

ENTRIES: tuple[CatalogueEntry, ...] = (
    CatalogueEntry(
        "kettle",
        True,
        "a steel stovetop kettle with a black arched handle",
        ("kettle", "teapot", "tea kettle", "steel kettle"),
        (("silver", SILVER),),
        0.6,
        METAL,
        _build_kettle,
    ),
    CatalogueEntry(
        "bottle",
        True,
        "an empty translucent plastic water bottle with a blue cap",
        (
            "bottle",
            "translucent bottle",
            "transparent bottle",
            "clear bottle",
            "plastic bottle",
            "water bottle",
        ),
        (("clear", (0.82, 0.9, 0.95)),),
        0.12,
        PLASTIC,
        _build_bottle,
        True,
    ),
    CatalogueEntry(
        "carambola",
        True,
        "a yellow star fruit",
        ("carambola", "star fruit", "starfruit"),
        (("yellow", (0.86, 0.8, 0.18)),),
        0.09,
        FRUIT,
        _build_carambola,
    ),
    CatalogueEntry(
        "banana",
        True,
        "a yellow banana",
        ("banana",),
        (("yellow", (0.95, 0.82, 0.2)),),
        0.12,
        FRUIT,
        _build_banana,
    ),
    CatalogueEntry(
        "mango",
        True,
        "an orange-yellow mango",
        ("mango",),
        (("orange", (0.95, 0.62, 0.15)),),
        0.25,
        FRUIT,
        _build_mango,
    ),
    CatalogueEntry(
        "tape",
        True,
        "a roll of masking tape",
        ("tape", "tape roll", "roll of tape", "masking tape", "adhesive tape"),
        (("beige", (0.93, 0.87, 0.68)),),
        0.15,
        PLASTIC,
        _build_tape,
    ),
    CatalogueEntry(
        "ruler",
        True,
        "a wooden ruler",
        ("ruler", "wooden ruler", "measuring stick"),
        (("wooden", (0.85, 0.7, 0.45)),),
        0.03,
        WOOD,
        _build_ruler,
    ),
    CatalogueEntry(
        "ketchup",
        True,
        "a red ketchup squeeze bottle with a white cap",
        ("ketchup", "ketchup bottle", "tomato sauce", "sauce bottle"),
        (("red", (0.78, 0.07, 0.04)),),
        0.4,
        PLASTIC,
        _build_ketchup,
    ),
    # Distractors / occluders (YCB-like sizes where a YCB counterpart exists).
    CatalogueEntry(
        "cereal_box",
        False,
        "a cereal box",
        ("cereal box", "cereal", "box"),
        (("yellow", YELLOW), ("blue", BLUE), ("red", RED), ("green", GREEN)),
        0.35,
        CARD,
        lambda: _box_object((0.19, 0.07, 0.27), YELLOW, "print"),
    ),
    CatalogueEntry(
        "cracker_box",
        False,
        "a cracker box",
        ("cracker box", "crackers", "box"),
        (("red", RED), ("orange", ORANGE), ("blue", BLUE)),
        0.41,
        CARD,
        lambda: _box_object((0.16, 0.06, 0.21), RED, "print"),
    ),
    CatalogueEntry(
        "tissue_box",
        False,
        "a tissue box",
        ("tissue box", "tissues", "box"),
        (("blue", BLUE), ("white", WHITE), ("green", GREEN)),
        0.15,
        CARD,
        lambda: _box_object((0.23, 0.12, 0.09), BLUE, "print"),
    ),
    CatalogueEntry(
        "book",
        False,
        "a book lying flat",
        ("book",),
        (("red", RED), ("blue", BLUE), ("green", GREEN), ("black", BLACK)),
        0.45,
        CARD,
        lambda: _box_object((0.23, 0.16, 0.035), BLUE, "print"),
    ),
    CatalogueEntry(
        "soda_can",
        False,
        "a soda can",
        ("soda can", "can", "drink can", "soda"),
        (("red", RED), ("silver", SILVER), ("blue", BLUE), ("green", GREEN)),
        0.37,
        METAL,
        lambda: _can_object(0.033, 0.122, RED, "stripes"),
    ),
    CatalogueEntry(
        "chips_can",
        False,
        "a tall chips can",
        ("chips can", "chips", "can", "crisps"),
        (("red", RED), ("green", GREEN), ("yellow", YELLOW)),
        0.2,
        CARD,
        lambda: _can_object(0.038, 0.25, GREEN, "stripes"),
    ),
    CatalogueEntry(
        "mug",
        False,
        "a mug",
        ("mug", "cup", "coffee mug"),
        (("white", WHITE), ("blue", BLUE), ("red", RED)),
        0.35,
        PLASTIC,
        _build_mug,
    ),
    CatalogueEntry(
        "paper_cup",
        False,
        "a paper cup",
        ("paper cup", "cup"),
        (("white", WHITE), ("brown", BROWN)),
        0.02,
        CARD,
        _build_paper_cup,
    ),
    CatalogueEntry(
        "jar",
        False,
        "a jam jar",
        ("jar", "jam jar", "glass jar"),
        (("purple", PURPLE), ("red", RED), ("orange", ORANGE)),
        0.45,
        METAL,
        _build_jar,
    ),
    CatalogueEntry(
        "sponge",
        False,
        "a kitchen sponge",
        ("sponge",),
        (("yellow", YELLOW), ("blue", BLUE)),
        0.02,
        FRUIT,
        _build_sponge,
    ),
    CatalogueEntry(
        "apple",
        False,
        "an apple",
        ("apple",),
        (("red", RED), ("green", GREEN)),
        0.18,
        FRUIT,
        _build_apple,
    ),
    CatalogueEntry(
        "wood_block",
        False,
        "a wooden block",
        ("wooden block", "block", "wood block"),
        (("wooden", (0.8, 0.62, 0.4)), ("red", RED), ("blue", BLUE)),
        0.12,
        WOOD,
        lambda: _box_object((0.1, 0.05, 0.05), (0.8, 0.62, 0.4), "grain"),
    ),
)

BY_KIND: dict[str, CatalogueEntry] = {e.kind: e for e in ENTRIES}
TARGETS: tuple[str, ...] = tuple(e.kind for e in ENTRIES if e.is_target)
DISTRACTORS: tuple[str, ...] = tuple(e.kind for e in ENTRIES if not e.is_target)
KINDS: tuple[str, ...] = TARGETS + DISTRACTORS


def unknown_kind(kind: str) -> ValueError:
    """The error for a kind the catalogue does not know; it lists the known ones."""
    return ValueError(
        f"unknown object kind {kind!r}; known targets: {', '.join(TARGETS)}; "
        f"known distractors: {', '.join(DISTRACTORS)}"
    )


def _shift_part(part: CollisionPart, d: FloatArray) -> CollisionPart:
    if part.shape == "mesh":
        assert part.mesh is not None  # internal invariant of the builders, not an input check
        m = part.mesh.copy()
        m.apply_translation(d)
        return replace(part, mesh=m)
    if part.fromto is not None:
        ft = np.asarray(part.fromto) + np.concatenate([d, d])
        return replace(part, fromto=tuple(float(v) for v in ft))
    return replace(part, pos=tuple(float(v) for v in np.asarray(part.pos) + d))


def _collision_min_z(part: CollisionPart) -> float:
    if part.shape == "mesh":
        assert part.mesh is not None
        return float(part.mesh.bounds[0, 2])
    if part.fromto is not None:
        return min(part.fromto[2], part.fromto[5]) - part.size[0]
    down = {"box": 2, "cylinder": 1, "sphere": 0, "ellipsoid": 2}[part.shape]
    if part.quat[1] or part.quat[2]:
        raise ValueError(f"collision part {part.name}: only yaw rotations are supported")
    return part.pos[2] - part.size[down]


@cache
def object_spec(kind: str) -> ObjectSpec:
    """The frozen catalogue entry of ``kind`` (geometry built once and cached)."""
    entry = BY_KIND.get(kind)
    if entry is None:
        raise unknown_kind(kind)
    visuals, cols, grasps = entry.build()
    import trimesh

    lo, hi = trimesh.util.concatenate([v.mesh for v in visuals]).bounds
    centre = (lo + hi) / 2
    d = -centre
    shifted_visuals = []
    for v in visuals:
        m = v.mesh.copy()
        m.apply_translation(d)
        shifted_visuals.append(replace(v, mesh=m))
    shifted_cols = tuple(_shift_part(c, d) for c in cols)
    shifted_grasps = []
    for T, w in grasps:
        T2 = T.copy()
        T2[:3, 3] += d
        shifted_grasps.append((T2, float(w)))
    rest = -min(_collision_min_z(c) for c in shifted_cols)
    return ObjectSpec(
        kind=entry.kind,
        is_target=entry.is_target,
        description=entry.description,
        aliases=entry.aliases,
        palette=entry.palette,
        mass_kg=entry.mass_kg,
        friction=entry.friction,
        size_m=tuple(float(x) for x in hi - lo),  # type: ignore[arg-type]
        rest_height_m=float(rest),
        visuals=tuple(shifted_visuals),
        collisions=shifted_cols,
        grasps=tuple(shifted_grasps),
        transparent=entry.transparent,
    )


def rest_height(kind: str) -> float:
    """Height of the body origin above the table top when ``kind`` rests in its canonical pose."""
    return object_spec(kind).rest_height_m


def scripted_grasps(kind: str) -> list[tuple[FloatArray, float]]:
    """Canonical grasps ``(T_obj_tcp, width_m)`` in the object frame (see the module docstring for
    the TCP convention); ``width_m`` is the object's width between the pads at the grasp."""
    return [(T.copy(), w) for T, w in object_spec(kind).grasps]


# --------------------------------------------------------------------------------------------
# Adding an object to a MuJoCo spec


def _collision_volume(part: CollisionPart) -> float:
    s = part.size
    if part.shape == "box":
        return 8 * s[0] * s[1] * s[2]
    if part.shape == "cylinder":
        return np.pi * s[0] ** 2 * 2 * s[1]
    if part.shape == "sphere":
        return 4 / 3 * np.pi * s[0] ** 3
    if part.shape == "ellipsoid":
        return 4 / 3 * np.pi * s[0] * s[1] * s[2]
    if part.shape == "capsule":
        assert part.fromto is not None
        length = float(np.linalg.norm(np.subtract(part.fromto[3:], part.fromto[:3])))
        return np.pi * s[0] ** 2 * length + 4 / 3 * np.pi * s[0] ** 3
    assert part.mesh is not None
    return float(part.mesh.convex_hull.volume)


def _add_mesh_asset(spec: mujoco.MjSpec, name: str, mesh: trimesh.Trimesh) -> None:
    if spec.mesh(name) is not None:
        return
    asset = spec.add_mesh(name=name)
    asset.uservert = mesh.vertices.astype(np.float32).ravel().tolist()
    asset.userface = mesh.faces.astype(np.int32).ravel().tolist()


def pick_colour(
    kind: str, rng: np.random.Generator | None
) -> tuple[str, tuple[float, float, float]]:
    """The palette entry an instance gets: the first without ``rng``, a random one with it."""
    palette = object_spec(kind).palette
    if rng is None or len(palette) == 1:
        return palette[0]
    return palette[int(rng.integers(len(palette)))]


def add_object(
    spec: mujoco.MjSpec,
    placement: ObjectPlacement,
    rng: np.random.Generator | None = None,
    *,
    textured: bool = True,
) -> ObjectInfo:
    """Add a free-floating ``placement.kind`` body named ``placement.name`` to ``spec``'s worldbody.

    ``placement.position`` is the body origin (bounding-box centre); to rest it on a table whose top
    is at height h, use z = h + :func:`rest_height`. ``rng`` draws the instance's palette colour and
    texture (None: the nominal colour and a texture fixed by the name). ``textured=False`` gives
    flat colours only.
    """
    os, pos = _checked_placement(spec, placement)
    colour_word, colour = pick_colour(placement.kind, rng)
    # Without an rng the texture is still reproducible: seeded by a stable hash of the name
    # (Python's str hash is salted per process).
    tex_rng = rng if rng is not None else np.random.default_rng(zlib.crc32(placement.name.encode()))
    name = placement.name

    body = spec.worldbody.add_body(name=name, pos=pos.tolist())
    body.quat = [np.cos(placement.yaw / 2), 0.0, 0.0, np.sin(placement.yaw / 2)]
    body.add_freejoint(name=f"{name}/free")
    for part in os.visuals:
        rgb = colour if part.recolour else part.rgb
        _add_visual(spec, body, os, part, name, rgb, tex_rng, textured)
    _add_collisions(spec, body, os, name)
    return ObjectInfo(
        kind=os.kind,
        name=name,
        mass_kg=os.mass_kg,
        size_m=os.size_m,
        is_target=os.is_target,
        transparent=os.transparent,
        colour=colour_word,
    )


def _checked_placement(
    spec: mujoco.MjSpec, placement: ObjectPlacement
) -> tuple[ObjectSpec, FloatArray]:
    """The catalogue entry of the placement's kind and its position, once the placement is valid
    (a known kind, a new name without '/', a finite pose)."""
    os = object_spec(placement.kind)  # raises ValueError for unknown kinds
    if not placement.name or "/" in placement.name:
        raise ValueError(f"object name must be non-empty and contain no '/': {placement.name!r}")
    if spec.body(placement.name) is not None:
        raise ValueError(f"an object named {placement.name!r} is already in the spec")
    pos = np.asarray(placement.position, dtype=np.float64)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)) or not np.isfinite(placement.yaw):
        raise ValueError(
            f"invalid placement of {placement.name!r}: {placement.position}, yaw {placement.yaw}"
        )
    return os, pos


def _add_visual(
    spec: mujoco.MjSpec,
    body: mujoco.MjsBody,
    os: ObjectSpec,
    part: VisualPart,
    name: str,
    rgb: tuple[float, float, float],
    tex_rng: np.random.Generator,
    textured: bool,
) -> None:
    """One visual part: its material (a cube texture drawn from ``tex_rng`` when textured and
    opaque, else a flat colour) and a contact-free, massless geom."""
    import mujoco

    mat = spec.add_material(name=f"{name}/{part.name}")
    if textured and part.alpha >= 1.0:
        from graspview.sim.textures import cube_texture

        img = cube_texture(part.texture_style, rgb, tex_rng, TEXTURE_SIZE)
        tex = spec.add_texture(
            name=f"{name}/{part.name}",
            type=mujoco.mjtTexture.mjTEXTURE_CUBE,
            width=img.shape[1],
            height=img.shape[0],
            nchannel=3,
        )
        tex.data = img.tobytes()
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        mat.rgba = [1.0, 1.0, 1.0, 1.0]
    else:
        mat.rgba = [*rgb, part.alpha]
    mat.specular = 0.5 if os.transparent else 0.2
    geom = body.add_geom(
        name=f"{name}/{part.name}",
        material=mat.name,
        group=GROUP_TRANSPARENT if part.alpha < 1.0 else GROUP_OBJECT,
        contype=0,
        conaffinity=0,
        density=0.0,
        mass=0.0,
    )
    if part.box:
        lo, hi = part.mesh.bounds
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = ((hi - lo) / 2).tolist()
        geom.pos = ((hi + lo) / 2).tolist()
    else:
        mesh_name = f"{os.kind}/{part.name}"
        _add_mesh_asset(spec, mesh_name, part.mesh)
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = mesh_name


def _add_collisions(spec: mujoco.MjSpec, body: mujoco.MjsBody, os: ObjectSpec, name: str) -> None:
    """The collision geoms, which carry the whole mass (shared out by volume)."""
    import mujoco

    volumes = np.array([_collision_volume(c) for c in os.collisions])
    masses = os.mass_kg * volumes / volumes.sum()
    shapes = {
        "box": mujoco.mjtGeom.mjGEOM_BOX,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
        "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
        "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
        "mesh": mujoco.mjtGeom.mjGEOM_MESH,
    }
    for part, m in zip(os.collisions, masses):
        g = body.add_geom(
            name=f"{name}/{part.name}",
            type=shapes[part.shape],
            group=GROUP_COLLISION,
            mass=float(m),
            friction=list(os.friction),
            condim=4,
            rgba=[0.5, 0.5, 0.5, 0.3],
        )
        if part.shape == "mesh":
            assert part.mesh is not None
            mesh_name = f"{os.kind}/{part.name}"
            _add_mesh_asset(spec, mesh_name, part.mesh)
            g.meshname = mesh_name
        elif part.fromto is not None:
            g.size = [part.size[0], 0.0, 0.0]
            g.fromto = list(part.fromto)
        else:
            g.size = list(part.size) + [0.0] * (3 - len(part.size))
            g.pos = list(part.pos)
            g.quat = list(part.quat)
