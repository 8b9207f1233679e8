"""Small frozen records shared by the world assembly, the object library and the scene generator.

Geom groups (MuJoCo ``geom.group``), fixed project-wide so renderers and sensor models agree:
  0 static world (table, floor)       1 robot visuals
  2 opaque object visuals              3 collision-only geoms (never rendered)
  4 transparent object visuals (drawn in RGB; a depth *sensor* model disables this group)
Body naming: an object's body is named ``placement.name``; every geom of it is named
``f"{name}/<part>"``.
"""

from __future__ import annotations

from dataclasses import dataclass

GROUP_STATIC = 0
GROUP_ROBOT = 1
GROUP_OBJECT = 2
GROUP_COLLISION = 3
GROUP_TRANSPARENT = 4


@dataclass(frozen=True)
class ObjectPlacement:
    """Where to put one object: catalogue ``kind``, unique body ``name``, base-frame position of
    the body origin (metres) and yaw about base +z (radians)."""

    kind: str
    name: str
    position: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class ObjectInfo:
    """What the world knows about a placed object (filled in by the object library)."""

    kind: str
    name: str
    mass_kg: float
    size_m: tuple[float, float, float]  # axis-aligned extents in the object's own frame
    is_target: bool
    transparent: bool = False
    colour: str = ""  # the instance's colour word (palette of the object library), for queries
