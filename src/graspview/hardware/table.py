"""The table the Gen3 stands on: its footprint, its thickness and its MjSpec geoms (+ the floor).

A room of its own because two models need the same table: the simulator's workcell
(:mod:`graspview.sim.world`, which textures it and sets its top at ``TABLE_TOP_Z``) and the real
driver's collision model (:mod:`graspview.robots.kinematics`, with the top at the cell's
``workspace.table_z``). Metres, in the robot base frame; the table spans ``TABLE_X`` x ``TABLE_Y``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import mujoco

TABLE_X = (-0.30, 1.10)
TABLE_Y = (-0.70, 0.70)
TABLE_THICKNESS = 0.04
TABLE_GEOM = "table"
UNTEXTURED_TABLE_RGBA = (0.6, 0.48, 0.34, 1)


def add_table(
    spec: mujoco.MjSpec,
    *,
    top_z: float,
    group: int = 0,
    rgba: Sequence[float] = UNTEXTURED_TABLE_RGBA,
    material: str = "",
) -> None:
    """Add the table box (its top at ``top_z``) and the floor plane below it to the world body."""
    import mujoco

    hx = 0.5 * (TABLE_X[1] - TABLE_X[0])
    hy = 0.5 * (TABLE_Y[1] - TABLE_Y[0])
    spec.worldbody.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, 0.5 * TABLE_THICKNESS],
        pos=[0.5 * (TABLE_X[0] + TABLE_X[1]), 0.5 * (TABLE_Y[0] + TABLE_Y[1]),
             top_z - 0.5 * TABLE_THICKNESS],
        rgba=list(rgba),
        material=material,
        friction=[0.8, 0.005, 0.0001],
        group=group,
    )  # fmt: skip
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.1],
        pos=[0, 0, -0.75],
        rgba=[0.35, 0.36, 0.38, 1],
        group=group,
    )
