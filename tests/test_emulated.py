"""The ``emulated`` geometry backend on a synthetic scene: a box on a table seen by two cameras."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import maximum_filter, minimum_filter

from graspview.geometry.camera import intrinsics_from_fov, look_at
from graspview.geometry.se3 import inv_pose, rotation_angle
from graspview.perception.base import InvalidImageError, ReconstructionHints
from graspview.perception.emulated import (
    EmulatedGeometry,
    EmulationNoise,
    TransparentMode,
    _perturb_direction,
    _random_rotation,
    vggt_grid_hw,
    vggt_grid_sampling,
)
from graspview.robots.base import GroundTruth

HW = (480, 640)
K = intrinsics_from_fov(HW[1], HW[0], 60.0)
BOX_HALF = 0.05
BOX_TOP = 0.10


def ray_cast(T_base_cam: np.ndarray) -> GroundTruth:
    """True depth and segmentation of a table (z=0) with a box top (z=0.1, |x|,|y|<5 cm)."""
    v, u = np.mgrid[0 : HW[0], 0 : HW[1]].astype(np.float64)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_base = rays_cam @ T_base_cam[:3, :3].T
    origin = T_base_cam[:3, 3]
    t_box = (BOX_TOP - origin[2]) / rays_base[..., 2]
    hit_box = origin[:2] + t_box[..., None] * rays_base[..., :2]
    on_box = (np.abs(hit_box) < BOX_HALF).all(-1) & (t_box > 0)
    t_table = (0.0 - origin[2]) / rays_base[..., 2]
    t = np.where(on_box, t_box, t_table)  # the depth along z_cam equals t (rays have z_cam = 1)
    seg = np.where(on_box, 0, -1).astype(np.int32)
    return GroundTruth(depth=t.astype(np.float32), segmentation=seg, object_names=("bottle_0",))


def two_views(baseline: float = 0.08) -> tuple[list[np.ndarray], ReconstructionHints]:
    poses = np.stack(
        [
            look_at([0.0, -0.25, 0.55], [0, 0, 0.05], [0, -1, 0]),
            look_at([baseline, -0.22, 0.52], [0, 0, 0.05], [0, -1, 0]),
        ]
    )
    truth = tuple(ray_cast(T) for T in poses)
    images = [np.full((*HW, 3), 128, dtype=np.uint8) for _ in poses]
    return images, ReconstructionHints(K=np.stack([K, K]), T_base_cam=poses, truth=truth)


def closed_form_scale(T_base_cam: np.ndarray, T_cam_model: np.ndarray) -> float:
    """The paper's lambda with both motions in the reference camera (DESIGN.md)."""
    num = den = 0.0
    for k in range(1, len(T_base_cam)):
        t_robot = (inv_pose(T_base_cam[0]) @ T_base_cam[k])[:3, 3]
        t_model = (T_cam_model[0] @ inv_pose(T_cam_model[k]))[:3, 3]
        num += float(t_model @ t_robot)
        den += float(t_model @ t_model)
    return num / den


def test_grid_follows_vggt_crop_mode() -> None:
    assert vggt_grid_hw((480, 640)) == (392, 518)
    assert vggt_grid_hw((720, 1280)) == (294, 518)
    assert vggt_grid_hw((640, 480)) == (518, 518)  # taller than 518: centre crop


def test_noise_free_output_is_the_normalised_truth() -> None:
    images, hints = two_views()
    result = EmulatedGeometry(EmulationNoise.none()).emulate(images, hints)
    rec = result.reconstruction
    assert rec.grid_hw == (392, 518) and rec.input_hw == HW and not rec.is_metric
    assert rec.source == "emulated"
    np.testing.assert_allclose(rec.T_cam_model[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(rec.T_cam_model, result.T_cam_model_true, atol=1e-12)
    # VGGT normalisation: the mean point distance to the first camera is one model unit.
    assert np.linalg.norm(rec.points_model.reshape(-1, 3), axis=1).mean() == pytest.approx(1, 1e-5)
    # Metric points of both views, brought to base with the true scale, lie on the table or box.
    for s in range(2):
        pts_m = rec.points_model[s].reshape(-1, 3).astype(np.float64) * result.scale_m_per_unit
        pts_base = pts_m @ hints.T_base_cam[0][:3, :3].T + hints.T_base_cam[0][:3, 3]
        z = pts_base[:, 2]
        off_surface = np.minimum(np.abs(z), np.abs(z - BOX_TOP))
        # Exact to float32 except at the box outline, where the grid takes the nearest pixel.
        assert np.quantile(off_surface, 0.99) < 1e-5 and off_surface.max() < 0.01
    assert closed_form_scale(hints.T_base_cam, rec.T_cam_model) == pytest.approx(
        result.scale_m_per_unit, rel=1e-9
    )


def test_default_noise_keeps_scale_recoverable_and_is_deterministic() -> None:
    images, hints = two_views()
    errors = []
    for seed in range(6):
        result = EmulatedGeometry(seed=seed).emulate(images, hints)
        lam = closed_form_scale(hints.T_base_cam, result.reconstruction.T_cam_model)
        errors.append(abs(lam / result.scale_m_per_unit - 1))
    assert np.median(errors) < 0.02 and max(errors) < 0.05
    a = EmulatedGeometry(seed=3).reconstruct(images, hints)
    b = EmulatedGeometry(seed=3).reconstruct(images, hints)
    c = EmulatedGeometry(seed=4).reconstruct(images, hints)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.T_cam_model, b.T_cam_model)
    assert not np.array_equal(a.depth, c.depth)


def test_pose_error_size_matches_configuration() -> None:
    # sigma 1 degree per axis-angle component: a Maxwell distribution with mean 1.6 degrees.
    rng = np.random.default_rng(0)
    angles = [
        np.rad2deg(rotation_angle(_random_rotation(rng, np.deg2rad(1.0)))) for _ in range(2000)
    ]
    assert 1.5 < np.mean(angles) < 1.7
    v = np.array([0.1, -0.05, 0.02])
    turned = [_perturb_direction(rng, v, np.deg2rad(2.5)) for _ in range(2000)]
    cosines = [float(t @ v) / float(v @ v) for t in turned]
    np.testing.assert_allclose(np.linalg.norm(turned, axis=1), np.linalg.norm(v))
    # Rayleigh with sigma 2.5 degrees: mean angle 3.1 degrees.
    assert 2.9 < np.rad2deg(np.mean(np.arccos(np.clip(cosines, -1, 1)))) < 3.3
    # In a reconstruction, only the non-reference view is perturbed.
    images, hints = two_views()
    result = EmulatedGeometry(seed=1).emulate(images, hints)
    T = result.reconstruction.T_cam_model
    np.testing.assert_array_equal(T[0], np.eye(4))
    assert 0 < np.rad2deg(rotation_angle(T[1][:3, :3], result.T_cam_model_true[1][:3, :3])) < 6


def test_depth_discontinuities_fly_and_lose_confidence() -> None:
    images, hints = two_views()
    clean = EmulatedGeometry(EmulationNoise.none()).emulate(images, hints)
    noise = EmulationNoise(
        rotation_sigma_deg=0, translation_direction_sigma_deg=0, translation_length_rel=0,
        depth_smooth_rel=0, depth_pixel_rel=0, transparent_mode=TransparentMode.EXACT,
    )  # fmt: skip
    edgy = EmulatedGeometry(noise).emulate(images, hints)
    z_clean, z_edge = clean.reconstruction.depth[0], edgy.reconstruction.depth[0]
    changed = np.abs(z_edge - z_clean) > 1e-6
    assert changed.any()
    # Flying pixels float between the box top and the table: within the local depth range.
    lo = minimum_filter(z_clean, size=5)[changed]
    hi = maximum_filter(z_clean, size=5)[changed]
    inside = z_edge[changed]
    assert np.all((inside >= lo - 1e-6) & (inside <= hi + 1e-6))
    assert np.mean((inside > lo + 1e-3) & (inside < hi - 1e-3)) > 0.5
    conf = edgy.reconstruction.confidence[0]
    assert conf[changed].mean() < conf[~changed].mean()
    assert changed.mean() < 0.05  # only a thin band around the box outline


def test_transparent_object_modes() -> None:
    images, hints = two_views()
    base = dict(rotation_sigma_deg=0, translation_direction_sigma_deg=0, translation_length_rel=0,
                depth_smooth_rel=0, depth_pixel_rel=0, edge_band_px=0)  # fmt: skip
    clean = EmulatedGeometry(EmulationNoise.none()).emulate(images, hints).reconstruction.depth[0]
    surf = (
        EmulatedGeometry(
            EmulationNoise(**base, transparent_mode=TransparentMode.SURFACE),
            transparent_names={"bottle_0"},
        )
        .emulate(images, hints)
        .reconstruction
    )
    through = (
        EmulatedGeometry(
            EmulationNoise(**base, transparent_mode=TransparentMode.SEE_THROUGH),
            transparent_names={"bottle_0"},
        )
        .emulate(images, hints)
        .reconstruction
    )
    bottle = vggt_grid_sampling(HW, K).nearest(hints.truth[0].segmentation) == 0
    rel_err = np.abs(surf.depth[0] / clean - 1)
    assert rel_err[bottle].mean() > 0.015 and rel_err[~bottle].max() < 1e-6
    assert surf.confidence[0][bottle].max() < surf.confidence[0][~bottle].min()
    # Seen through, the box top takes the depth of the table around it (farther away).
    assert (through.depth[0][bottle] > clean[bottle] * 1.05).mean() > 0.9


def test_transparent_error_is_a_surface_not_per_pixel_noise() -> None:
    """The default transparent error varies over a patch (VGGT's DPT head), so neighbouring
    pixels of the transparent object agree; ``transparent_correlation_px=0`` draws it per pixel."""
    images, hints = two_views()
    base = dict(rotation_sigma_deg=0, translation_direction_sigma_deg=0, translation_length_rel=0,
                depth_smooth_rel=0, depth_pixel_rel=0, edge_band_px=0)  # fmt: skip
    clean = EmulatedGeometry(EmulationNoise.none()).emulate(images, hints).reconstruction.depth[0]
    bottle = vggt_grid_sampling(HW, K).nearest(hints.truth[0].segmentation) == 0
    both = bottle[:, 1:] & bottle[:, :-1]

    def relative_error(correlation_px: int) -> np.ndarray:
        noise = EmulationNoise(**base, transparent_correlation_px=correlation_px)
        geometry = EmulatedGeometry(noise, seed=3, transparent_names={"bottle_0"})
        return geometry.emulate(images, hints).reconstruction.depth[0] / clean - 1

    for correlation_px, sigma_lo, step_hi in ((14, 0.012, 0.15), (0, 0.025, 10.0)):
        rel = relative_error(correlation_px)
        step = np.abs(np.diff(rel, axis=1))[both]
        assert rel[bottle].std() > sigma_lo  # the same 3 % size either way
        assert np.median(step) < step_hi * rel[bottle].std()
    white_steps = np.abs(np.diff(relative_error(0), axis=1))[both]
    assert np.median(white_steps) > 0.5 * 0.03  # independent draws: neighbours differ by ~sigma
    with pytest.raises(ValueError, match="transparent_correlation_px"):
        EmulationNoise(transparent_correlation_px=-1)


def test_bad_inputs_raise_clear_errors() -> None:
    images, hints = two_views()
    geometry = EmulatedGeometry()
    with pytest.raises(ValueError, match="only in simulation"):
        geometry.reconstruct(images, None)
    with pytest.raises(InvalidImageError, match="uint8"):
        geometry.reconstruct([im.astype(np.float32) for im in images], hints)
    with pytest.raises(ValueError, match="cover all"):
        geometry.reconstruct(images[:1], hints)
    with pytest.raises(InvalidImageError, match="at least one"):
        geometry.reconstruct([], hints)
    with pytest.raises(ValueError, match=">= 0"):
        EmulationNoise(depth_pixel_rel=-1)


def test_scale_recovery_bar_on_simulated_two_view_sequences() -> None:
    """Issue 4 bar (a), small N: emulated geometry + recover_scale within 3% at default noise."""
    pytest.importorskip("mujoco")
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from graspview.bench.perception_quality import scale_recovery_experiment

    out = scale_recovery_experiment(2, seed=0, targets=("mango", "bottle"))
    assert out["n_ok"] == 2, out["rows"]
    assert out["max_rel_error"] < 0.03
