"""The object library: catalogue, geometry, MuJoCo assembly, scripted grasps, name lookup."""

from __future__ import annotations

import time

import numpy as np
import pytest

import graspview.sim  # noqa: F401  (sets MUJOCO_GL=egl before mujoco is first imported)

mujoco = pytest.importorskip("mujoco")

from graspview.geometry.se3 import is_rigid  # noqa: E402
from graspview.sim import objects  # noqa: E402
from graspview.sim.types import (  # noqa: E402
    GROUP_COLLISION,
    GROUP_OBJECT,
    GROUP_TRANSPARENT,
    ObjectPlacement,
)

PAPER_TARGETS = ("kettle", "bottle", "carambola", "banana", "mango", "tape", "ruler", "ketchup")


def test_catalogue_has_the_paper_targets_and_eight_distractors() -> None:
    assert set(objects.TARGETS) == set(PAPER_TARGETS)
    assert len(objects.DISTRACTORS) >= 8
    assert not set(objects.TARGETS) & set(objects.DISTRACTORS)
    for kind in objects.KINDS:
        spec = objects.object_spec(kind)
        assert spec.is_target == (kind in objects.TARGETS)
        assert 0.005 < spec.mass_kg < 2.0
        assert all(0.004 < s < 0.35 for s in spec.size_m), (kind, spec.size_m)
        assert spec.friction[0] > 0.3
        assert spec.palette and spec.aliases


def test_unknown_kind_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"known targets: kettle.*mango") as exc:
        objects.object_spec("giraffe")
    assert "cereal_box" in str(exc.value)
    with pytest.raises(ValueError, match="unknown object kind"):
        objects.rest_height("giraffe")
    with pytest.raises(ValueError, match="unknown object kind"):
        objects.scripted_grasps("giraffe")


def test_visual_meshes_are_watertight_and_fast_to_build() -> None:
    t0 = time.perf_counter()
    for kind in objects.KINDS:
        visuals, collisions, _ = objects.BY_KIND[kind].build()
        for part in visuals:
            assert part.mesh.is_watertight, (kind, part.name)
            assert part.mesh.volume > 0, (kind, part.name)
        assert collisions
    per_kind_ms = 1000 * (time.perf_counter() - t0) / len(objects.KINDS)
    assert per_kind_ms < 100, per_kind_ms


def test_object_frame_is_the_bounding_box_centre() -> None:
    for kind in objects.KINDS:
        spec = objects.object_spec(kind)
        lo = np.min([p.mesh.bounds[0] for p in spec.visuals], axis=0)
        hi = np.max([p.mesh.bounds[1] for p in spec.visuals], axis=0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        np.testing.assert_allclose(hi - lo, spec.size_m, atol=1e-9)
        # Collision bottom and visual bottom agree: the object neither floats nor sinks visibly.
        assert abs(spec.rest_height_m - spec.size_m[2] / 2) < 0.004, kind


def _world_with(kinds: list[str], textured: bool = True, seed: int = 0):
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1])
    rng = np.random.default_rng(seed)
    infos = []
    for i, kind in enumerate(kinds):
        pos = ((i % 5) * 0.35 - 0.7, (i // 5) * 0.35 - 0.7, objects.rest_height(kind))
        infos.append(
            objects.add_object(
                spec, ObjectPlacement(kind, f"{kind}_x", pos, 0.4 * i), rng, textured=textured
            )
        )
    return spec, spec.compile(), infos


def test_add_object_names_groups_masses_and_rest_height() -> None:
    _, model, infos = _world_with(list(objects.KINDS))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    start = {i.name: data.body(i.name).xpos.copy() for i in infos}
    mujoco.mj_step(model, data, nstep=250)  # 0.5 s
    for info in infos:
        spec_k = objects.object_spec(info.kind)
        body = model.body(info.name)
        assert body.mass[0] == pytest.approx(spec_k.mass_kg, rel=1e-6)
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body.id]
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in geoms]
        assert all(n.startswith(f"{info.name}/") for n in names)
        groups = {int(model.geom_group[g]) for g in geoms}
        assert GROUP_COLLISION in groups
        for g in geoms:
            colliding = model.geom_contype[g] or model.geom_conaffinity[g]
            assert bool(colliding) == (model.geom_group[g] == GROUP_COLLISION)
        assert (GROUP_TRANSPARENT in groups) == (info.kind == "bottle")
        assert GROUP_OBJECT in groups
        # Placed at its rest height, the object stays put.
        moved = np.linalg.norm(data.body(info.name).xpos - start[info.name])
        assert moved < 0.003, (info.kind, moved)
        assert info.colour in spec_k.colour_words


def test_translucent_bottle_is_see_through_in_rgb() -> None:
    _, model, _ = _world_with(["bottle"])
    shell = model.geom("bottle_x/vis_shell")
    assert shell.group[0] == GROUP_TRANSPARENT
    assert model.mat_rgba[shell.matid[0], 3] == pytest.approx(0.3)


def test_textured_option() -> None:
    _, textured, _ = _world_with(["mango", "cereal_box"], textured=True)
    _, flat, _ = _world_with(["mango", "cereal_box"], textured=False)
    assert textured.ntex >= 2
    assert flat.ntex == 0


def test_add_object_rejects_bad_input() -> None:
    spec = mujoco.MjSpec()
    objects.add_object(spec, ObjectPlacement("mango", "m", (0, 0, 0.1)))
    with pytest.raises(ValueError, match="already"):
        objects.add_object(spec, ObjectPlacement("mango", "m", (0, 0, 0.1)))
    with pytest.raises(ValueError, match="unknown object kind"):
        objects.add_object(spec, ObjectPlacement("dragon", "d", (0, 0, 0.1)))
    with pytest.raises(ValueError, match="invalid placement"):
        objects.add_object(spec, ObjectPlacement("mango", "n", (0, float("nan"), 0.1)))
    with pytest.raises(ValueError, match="name"):
        objects.add_object(spec, ObjectPlacement("mango", "a/b", (0, 0, 0.1)))


@pytest.mark.parametrize("kind", objects.TARGETS)
def test_scripted_grasps_fit_the_2f85(kind: str) -> None:
    grasps = objects.scripted_grasps(kind)
    assert grasps
    spec = objects.object_spec(kind)
    half = np.asarray(spec.size_m) / 2
    for T, width in grasps:
        assert T.shape == (4, 4) and is_rigid(T)
        assert 0.0 < width < objects.GRIPPER_MAX_OPENING_M
        assert T[2, 2] <= 1e-9  # approach horizontal or downwards, never from below
        # The TCP is inside the bounding box (flat objects: within the pads' reach above it).
        assert np.all(np.abs(T[:3, 3]) <= half + objects.FINGERTIP_BELOW_TCP_M)
        # Fingertips stay above the table (object resting: table at z = -rest_height).
        tip_z = T[2, 3] + objects.FINGERTIP_BELOW_TCP_M * T[2, 2]
        assert tip_z + spec.rest_height_m > 0.0
        # The closing axis (TCP +x) is horizontal: the fingers close parallel to the table.
        assert abs(T[2, 0]) < 1e-9


def test_mug_is_hollow_for_physics_as_it_looks() -> None:
    # A ray down the mug's axis meets its base, not a lid at the rim (issue 19: a solid collision
    # cylinder made the rim grasp, the catalogue's own, physically impossible).
    _, model, infos = _world_with(["mug"])
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    axis = data.geom(f"{infos[0].name}/col_base").xpos.copy()  # the cup's axis (the object
    R = data.body(infos[0].name).xmat.reshape(3, 3)  # frame's origin is the bounding box centre)
    bottom = axis[2] - 0.004
    groups = np.zeros(6, dtype=np.uint8)
    groups[GROUP_COLLISION] = 1
    geom = np.zeros(1, dtype=np.int32)

    def hit_height(offset_obj: np.ndarray) -> float:
        start = axis + R @ offset_obj
        start[2] = bottom + 0.3
        d = mujoco.mj_ray(model, data, start, np.array([0.0, 0.0, -1.0]), groups, 1, -1, geom)
        return float(start[2] - d - bottom)

    assert hit_height(np.zeros(3)) < 0.012  # the base (8 mm), not the 95 mm rim
    assert hit_height(np.array([0.020, 0.015, 0.0])) < 0.012
    assert hit_height(np.array([-0.039, 0.0, 0.0])) == pytest.approx(0.095, abs=0.003)  # rim
