"""The ``mvs`` geometry: posed stereo on analytic scenes with known depth, bad inputs,
its metric frames (lambda = 1 exactly) and a shrunken sim check."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.errors import GraspViewError
from graspview.geometry.motion_scale import fit_scale
from graspview.geometry.se3 import axis_angle_to_matrix, inv_pose, make_pose, rot_y
from graspview.perception.base import InvalidImageError, ReconstructionHints
from graspview.perception.mvs import (
    MVSConfig,
    MVSGeometry,
    MVSInputError,
    MVSStatus,
    StereoFailedError,
    pair_geometry,
    plane_homography,
)

H, W = 120, 160
K = np.array([[130.0, 0.0, (W - 1) / 2], [0.0, 130.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
# The plane n . p = c in the base frame (= camera 0's frame here): tilted, 0.45-0.6 m away.
PLANE_N = np.array([0.25, -0.15, 1.0]) / np.linalg.norm([0.25, -0.15, 1.0])
PLANE_C = 0.5 * PLANE_N[2]


def _texture(xy: np.ndarray, seed: int) -> np.ndarray:
    """A band-limited random texture (sum of sinusoids) on the plane, grey levels 20-235."""
    rng = np.random.default_rng(seed)
    value = np.zeros(xy.shape[:-1])
    for _ in range(24):
        freq = rng.uniform(20.0, 160.0) * np.array([np.cos(a := rng.uniform(0, np.pi)), np.sin(a)])
        value += np.sin(xy @ freq + rng.uniform(0, 2 * np.pi))
    return 127.5 + 107.5 * value / np.abs(value).max()


def render_plane(
    T_base_cam: np.ndarray, *, seed: int = 0, flat_half_m: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """RGB image and true depth of the textured plane seen from ``T_base_cam`` (2x2 supersampled).

    ``flat_half_m``: the square |x|, |y| < flat_half_m of the plane is uniform grey (textureless).
    """
    sub = (np.arange(2) + 0.5) / 2 - 0.5
    total = np.zeros((H, W))
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    for dv in sub:
        for du in sub:
            v, u = np.mgrid[0:H, 0:W].astype(np.float64)
            rays_cam = np.stack(
                [(u + du - K[0, 2]) / K[0, 0], (v + dv - K[1, 2]) / K[1, 1], np.ones_like(u)], -1
            )
            rays = rays_cam @ R.T
            s = (PLANE_C - PLANE_N @ t) / (rays @ PLANE_N)
            points = t + s[..., None] * rays
            value = _texture(points[..., :2], seed)
            if flat_half_m > 0:
                flat = (np.abs(points[..., 0]) < flat_half_m) & (
                    np.abs(points[..., 1]) < flat_half_m
                )
                value = np.where(flat, 128.0, value)
            total += value
    image = np.clip(total / 4, 0, 255).round().astype(np.uint8)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ R.T
    depth = (PLANE_C - PLANE_N @ t) / (rays @ PLANE_N)  # z in the camera: rays have z_cam = 1
    return np.repeat(image[..., None], 3, axis=2), depth


def _pair(T1: np.ndarray, **kwargs) -> tuple[list[np.ndarray], ReconstructionHints, np.ndarray]:
    T0 = np.eye(4)
    (im0, z0), (im1, _) = render_plane(T0, **kwargs), render_plane(T1, **kwargs)
    hints = ReconstructionHints(K=np.stack([K, K]), T_base_cam=np.stack([T0, T1]))
    return [im0, im1], hints, z0


def _config(**kw) -> MVSConfig:
    return MVSConfig(grid_width=W, depth_range_m=(0.2, 1.2), **kw)


SIDE = make_pose(np.eye(3), [0.04, 0.0, 0.0])


@pytest.fixture(scope="module")
def plane_result():
    images, hints, z_true = _pair(SIDE)
    result = MVSGeometry(_config(), cache_size=0).stereo(images, hints)
    return result, z_true, hints


def test_textured_plane_depth(plane_result) -> None:
    result, z_true, _ = plane_result
    recon = result.reconstruction
    assert result.status is MVSStatus.OK and recon.is_metric and recon.source == "mvs"
    assert recon.grid_hw == (H, W) and recon.input_hw == (H, W)
    np.testing.assert_allclose(recon.K[0], K)
    confident = recon.confidence[0] > 0
    interior = np.zeros((H, W), bool)
    interior[8:-8, 20:-8] = True  # view 1, 4 cm to the right, does not see view 0's left edge
    assert confident[interior].mean() > 0.85
    rel = np.abs(recon.depth[0][confident] - z_true[confident]) / z_true[confident]
    assert np.median(rel) < 0.01
    assert np.mean(rel > 0.03) < 0.02  # no confident garbage
    assert np.all(recon.depth[~(recon.confidence > 0)] == 0)
    assert np.all((recon.confidence >= 0) & (recon.confidence <= 1))


def test_frames_are_metric_and_exact(plane_result) -> None:
    result, _, hints = plane_result
    recon = result.reconstruction
    np.testing.assert_array_equal(recon.T_cam_model[0], np.eye(4))
    np.testing.assert_allclose(recon.T_cam_model[1], inv_pose(SIDE), atol=1e-15)
    fit = fit_scale(hints.T_base_cam, recon.T_cam_model)
    assert fit.scale == pytest.approx(1.0, abs=1e-12)
    # Points of both views, in the model frame (= camera 0 = base here), lie on the plane.
    for s in range(2):
        pts = recon.points_model[s][recon.confidence[s] > 0].astype(np.float64)
        distance = pts @ PLANE_N - PLANE_C
        assert np.median(np.abs(distance)) < 0.005  # 1 % of the 0.5 m range
        # and view s's points, taken back to its own camera, have z = its depth map
        T = recon.T_cam_model[s]
        z = (pts @ T[:3, :3].T + T[:3, 3])[:, 2]
        np.testing.assert_allclose(z, recon.depth[s][recon.confidence[s] > 0], rtol=1e-5)


def test_reconstruct_matches_stereo_and_cache_is_exact() -> None:
    images, hints, _ = _pair(SIDE, seed=3)
    geometry = MVSGeometry(_config())
    first = geometry.reconstruct(images, hints)
    assert len(geometry._cache) == 2
    second = geometry.reconstruct(images, hints)
    np.testing.assert_array_equal(first.depth, second.depth)
    np.testing.assert_array_equal(first.confidence, second.confidence)
    fresh = MVSGeometry(_config(), cache_size=0).reconstruct(images, hints)
    np.testing.assert_array_equal(first.depth, fresh.depth)


def test_the_cache_keeps_each_pair_as_matched_whatever_masks_follow(monkeypatch) -> None:
    # Content that rides with the camera is zeroed in each call's estimates; without the mismatch
    # check the pair depth once went into that mask uncopied, and the cache then held it zeroed.
    import graspview.perception.mvs as mvs

    images, hints, _ = _pair(SIDE, seed=3)
    geometry = MVSGeometry(_config(verify_zncc=0.0))
    geometry.stereo(images, hints)
    # keyed, not ordered: views are matched in threads, so the LRU order differs between calls
    kept = {key: z.copy() for key, z in geometry._cache.items()}
    assert kept and all(np.any(z > 0) for z in kept.values())
    everything_rides = lambda grey_r, *rest: np.ones(grey_r.shape, np.int32)  # noqa: E731
    monkeypatch.setattr(mvs, "_static", everything_rides)
    riding = geometry.stereo(images, hints)
    assert np.all(riding.reconstruction.depth == 0)  # this call's estimates were all zeroed
    assert set(geometry._cache) == set(kept)
    for key, before in kept.items():
        np.testing.assert_array_equal(geometry._cache[key], before)  # and the cache was not


def test_identical_poses_have_no_baseline() -> None:
    images, hints, _ = _pair(np.eye(4))
    geometry = MVSGeometry(_config())
    result = geometry.stereo(images, hints)
    assert [v.status for v in result.views] == [MVSStatus.NO_BASELINE] * 2
    assert np.all(result.reconstruction.confidence == 0)
    assert np.all(result.reconstruction.depth == 0)
    with pytest.raises(StereoFailedError, match="no_baseline") as info:
        geometry.reconstruct(images, hints)
    assert info.value.status == "no_baseline"
    # 0.2 mm moves nothing by a pixel over the range either
    images, hints, _ = _pair(make_pose(np.eye(3), [2e-4, 0, 0]))
    assert geometry.stereo(images, hints).status is MVSStatus.NO_BASELINE


def test_views_without_overlap() -> None:
    away = make_pose(rot_y(np.pi), [0.05, 0.0, 0.0])  # looks backwards
    images, hints, _ = _pair(SIDE)
    hints = ReconstructionHints(K=hints.K, T_base_cam=np.stack([np.eye(4), away]))
    result = MVSGeometry(_config()).stereo(images, hints)
    assert result.views[0].status is MVSStatus.NO_OVERLAP
    assert np.all(result.reconstruction.confidence == 0)
    with pytest.raises(StereoFailedError, match="no_overlap"):
        MVSGeometry(_config()).reconstruct(images, hints)


def test_textureless_images_and_a_textureless_target() -> None:
    _, hints, _ = _pair(SIDE)
    grey = [np.full((H, W, 3), 128, np.uint8)] * 2
    result = MVSGeometry(_config()).stereo(grey, hints)
    assert result.status is MVSStatus.LOW_TEXTURE
    assert np.all(result.reconstruction.confidence == 0)
    v, u = np.mgrid[0:H, 0:W]

    def inside(z_true: np.ndarray, half: float) -> np.ndarray:
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], -1)
        xy = rays * z_true[..., None]
        return (np.abs(xy[..., 0]) < half) & (np.abs(xy[..., 1]) < half)

    # A uniform 8 x 8 cm patch on a tilted textured plane: aggregation carries the plane's depth
    # across it from its textured border, and what it fills is right to a few percent (the fill
    # is piecewise flat on a tilted plane).
    images, hints, z_true = _pair(SIDE, flat_half_m=0.04)
    recon = MVSGeometry(_config()).reconstruct(images, hints)
    inner = inside(z_true, 0.03)
    assert inner.sum() > 200
    filled = inner & (recon.confidence[0] > 0)
    assert filled.sum() > 0.3 * inner.sum()
    rel = np.abs(recon.depth[0][filled] - z_true[filled]) / z_true[filled]
    assert np.median(rel) < 0.03 and np.mean(rel > 0.05) < 0.05
    # A flat square wider than twice max_fill_px: its middle is too far from any texture for
    # aggregation to be constrained, and stays empty rather than guessed.
    config = _config()
    images, hints, z_true = _pair(SIDE, flat_half_m=0.2)
    result = MVSGeometry(config).stereo(images, hints)
    middle = inside(z_true, 0.2)
    from scipy.ndimage import distance_transform_edt

    far = distance_transform_edt(middle) > config.max_fill_px + config.window
    assert far.sum() > 20
    assert not np.any(result.reconstruction.confidence[0][far] > 0)


def test_bad_inputs() -> None:
    images, hints, _ = _pair(SIDE)
    geometry = MVSGeometry(_config())
    with pytest.raises(StereoFailedError, match="single_view"):
        geometry.reconstruct(images[:1], ReconstructionHints(K=K[None], T_base_cam=np.eye(4)[None]))
    with pytest.raises(MVSInputError, match="needs the camera of every image"):
        geometry.reconstruct(images, None)
    with pytest.raises(MVSInputError, match="cover all 2 images"):
        geometry.reconstruct(images, ReconstructionHints(K=K[None], T_base_cam=hints.T_base_cam))
    with pytest.raises(InvalidImageError):
        geometry.reconstruct([images[0], images[1][:, :-1]], hints)
    with pytest.raises(InvalidImageError):
        geometry.reconstruct([images[0].astype(np.float32), images[1]], hints)  # type: ignore[list-item]
    with pytest.raises(ValueError, match="depth_range_m"):
        geometry.reconstruct(
            images,
            ReconstructionHints(K=hints.K, T_base_cam=hints.T_base_cam, depth_range_m=(1, 0.5)),
        )
    bad = hints.T_base_cam.copy()
    bad[1, :3, :3] *= 2.0
    with pytest.raises(MVSInputError, match=r"hints.T_base_cam.* not a rigid transform"):
        geometry.reconstruct(images, ReconstructionHints(K=hints.K, T_base_cam=bad))
    # intrinsics of an image twice the size (principal point at the corner), and of half the size
    for factor in (2.0, 0.5):
        other = hints.K.copy()
        other[1, :2] *= factor
        with pytest.raises(MVSInputError, match=r"hints.K\[1\] .* another image size"):
            geometry.reconstruct(images, ReconstructionHints(K=other, T_base_cam=hints.T_base_cam))
    singular = hints.K.copy()
    singular[0, 0, 0] = 0.0
    with pytest.raises(MVSInputError, match=r"hints.K\[0\] must have positive focal"):
        geometry.reconstruct(images, ReconstructionHints(K=singular, T_base_cam=hints.T_base_cam))
    # every input error is the project's typed error (and still a ValueError for older callers)
    assert issubclass(MVSInputError, GraspViewError) and issubclass(MVSInputError, ValueError)
    with pytest.raises(ValueError, match="window"):
        MVSConfig(window=4)
    with pytest.raises(ValueError, match="depth_range_m"):
        MVSConfig(depth_range_m=(0.0, 1.0))


@settings(max_examples=40, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 0.1),
    angle=st.floats(0.0, 0.5),
    t=st.tuples(*[st.floats(-0.2, 0.2)] * 3),
    depth=st.floats(0.2, 2.0),
    u=st.floats(0, W - 1),
    v=st.floats(0, H - 1),
)
def test_plane_homography_maps_plane_points(axis, angle, t, depth, u, v) -> None:
    T_nb_ref = make_pose(axis_angle_to_matrix(np.asarray(axis), angle), t)
    X = depth * np.linalg.inv(K) @ np.array([u, v, 1.0])  # on the plane z_ref = depth
    Xn = T_nb_ref[:3, :3] @ X + T_nb_ref[:3, 3]
    if Xn[2] < 1e-3:
        return
    expected = (K @ Xn)[:2] / Xn[2]
    q = plane_homography(K, K, T_nb_ref, 1.0 / depth) @ np.array([u, v, 1.0])
    np.testing.assert_allclose(q[:2] / q[2], expected, rtol=1e-9, atol=1e-7)


def test_pair_geometry_parallax_in_pixels() -> None:
    # 4 cm sideways, 0.2-1.2 m: the disparity f b (1/near - 1/far) = 130 * 0.04 * (5 - 1/1.2)
    parallax, overlap = pair_geometry(K, K, inv_pose(SIDE), (H, W), (0.2, 1.2))
    assert parallax == pytest.approx(130 * 0.04 * (5 - 1 / 1.2), rel=1e-9)
    assert 0.5 < overlap <= 1.0
    assert pair_geometry(K, K, np.eye(4), (H, W), (0.2, 1.2))[0] == pytest.approx(0.0, abs=1e-9)


def test_consistency_kernel_exact() -> None:
    from graspview.perception import _mvs_kernels as kernels

    _, z0 = render_plane(np.eye(4))
    _, z1 = render_plane(SIDE)
    T_1_0 = inv_pose(SIDE)
    ok = kernels.consistency(z0.astype(np.float32), z1.astype(np.float32), K, K, T_1_0, 0.5, 0.005)
    assert ok[:, 20:].mean() > 0.99  # true depths agree (where view 1 sees view 0)
    wrong = kernels.consistency(
        (1.05 * z0).astype(np.float32), z1.astype(np.float32), K, K, T_1_0, 2.0, 0.02
    )
    assert not wrong.any()


def test_fill_support_kernel() -> None:
    from graspview.perception import _mvs_kernels as kernels

    _, z = render_plane(np.eye(4))
    z = z.astype(np.float32)
    textured = np.zeros((H, W), bool)
    textured[:, :40] = textured[:, 120:] = True
    middle = (slice(None), slice(40, 120))
    # The plane between two textured bands: interpolation in inverse depth is exact on a plane.
    assert kernels.fill_supported(z, textured, 80, 0.005)[middle].all()
    # The same depths, 10 % too far: no line through them supports them.
    wrong = z.copy()
    wrong[middle] *= 1.1
    assert not kernels.fill_supported(wrong, textured, 80, 0.03)[middle].any()
    # Texture on one side only (nothing beyond the flat region has depth): a one-sided fill.
    one_sided = z.copy()
    one_sided[:, 120:] = 0.0
    assert not kernels.fill_supported(one_sided, textured, 80, 0.03)[middle].any()
    # The far band beyond the search range: unsupported as well.
    assert not kernels.fill_supported(z, textured, 30, 0.03)[:, 72:88].any()
    # Textured pixels and pixels without depth are never reported as supported fills.
    assert not kernels.fill_supported(z, textured, 80, 0.03)[textured].any()


def test_an_object_s_depth_does_not_spread_into_the_empty_background() -> None:
    """A textured square in front of nothing (a uniform black background without depth, as beyond
    a table's edge): the pair's aggregation carries the square's depth into the black around it
    in both views alike, and only the two-sided fill support drops it."""
    images, hints, z_true = _pair(SIDE)
    v, u = np.mgrid[0:H, 0:W]
    black = []
    for image, T in zip(images, hints.T_base_cam):
        R, t = T[:3, :3], T[:3, 3]
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
        rays = rays @ R.T
        s = (PLANE_C - PLANE_N @ t) / (rays @ PLANE_N)
        xy = (t + s[..., None] * rays)[..., :2]
        outside = (np.abs(xy[..., 0]) > 0.06) | (np.abs(xy[..., 1]) > 0.06)
        black.append(outside)
        image[outside] = 0
    from scipy.ndimage import distance_transform_edt

    beyond = distance_transform_edt(black[0]) > 4  # 4 px clear of the square's edge
    on_square = distance_transform_edt(~black[0]) > 4
    for support, phantom_allowed in ((0, None), (80, 0.0)):
        result = MVSGeometry(_config(fill_support_px=support), cache_size=0).stereo(images, hints)
        confident = result.reconstruction.confidence[0] > 0
        phantom = float(confident[beyond].mean())
        if phantom_allowed is None:
            assert phantom > 0.01  # without the test the black beside the square gets depth
        else:
            assert phantom <= phantom_allowed
            assert confident[on_square].mean() > 0.8  # the square itself keeps its depth
            z = result.reconstruction.depth[0]
            rel = np.abs(z[confident] - z_true[confident]) / z_true[confident]
            assert np.median(rel) < 0.01


def test_registered_backend() -> None:
    from graspview import registry

    spec = registry.spec("geometry", "mvs")
    assert spec.available()
    geometry = registry.build("geometry", "mvs", grid_width=200)
    assert isinstance(geometry, MVSGeometry) and geometry.config.grid_width == 200
    assert geometry.requires_baseline


# ---------------------------------------------------------------------------------------- sim


def test_sim_stereo_pair_quality(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.bench.mvs_quality import measure_scene

    row = measure_scene(4, 320, 240, textured=True, repeats=1)  # the mango, no occlusion
    assert row["target"] == "mango" and row["status"] == "ok"
    assert row["median_rel_error"] < 0.03
    assert row["completeness"] > 0.7
    assert row["outlier_fraction"] < 0.1


def test_pipeline_with_mvs_labels_the_stereo_start_and_checks_lambda(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.demo import demo_config, run_episode

    result, _ = run_episode(
        demo_config(query="the mango", mode="sv", occlusion="none", geometry="mvs", seed=4)
    )
    assert [v.role for v in result.views][:2] == ["initial", "stereo"]
    assert result.backends["geometry"].startswith("mvs")
    assert "deviation" in result.backends["initial_view"]
    # the pair was reconstructed and its metric frames checked against kinematics: lambda = 1
    assert result.scale == pytest.approx(1.0, abs=1e-9) and result.scale_source == "metric"
    assert result.object_points >= 30
    assert result.status.value not in ("error", "invalid_input", "scale_failed"), result.reason


def test_pipeline_reports_failed_stereo(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.pipeline import (
        BackendsConfig,
        GraspView,
        NBVConfig,
        PerceptionConfig,
        PipelineConfig,
    )
    from graspview.sim.scene import make_scene

    scene = make_scene("mango", "none", 0.5, 4)
    config = PipelineConfig(
        mode="sv",
        nbv=NBVConfig(budget=0),
        backends=BackendsConfig(
            geometry="mvs", options={"grounding": {"objects": scene.world.objects}}
        ),
        # under a pixel of parallax: no baseline
        perception=PerceptionConfig(stereo_baseline_m=0.0005),
    )
    result = GraspView(config).run(scene.robot, "the mango")
    assert result.status.value == "reconstruction_failed"
    assert "no_baseline" in result.reason


def test_pipeline_reports_a_target_without_stereo_depth(monkeypatch) -> None:
    # A textureless target: posed stereo leaves its pixels empty (zero confidence and depth);
    # the episode must say so, not "target not found" and not plan on the table's points.
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from dataclasses import replace

    from graspview.pipeline import (
        BackendsConfig,
        GraspView,
        NBVConfig,
        PipelineConfig,
    )
    from graspview.sim.scene import make_scene

    class BlankTarget(MVSGeometry):
        def reconstruct(self, images, hints=None):
            recon = super().reconstruct(images, hints)
            on_target = np.stack(
                [t.segmentation == t.object_names.index(scene.target) for t in hints.truth]
            )
            keep = ~on_target
            return replace(
                recon,
                depth=recon.depth * keep,
                confidence=recon.confidence * keep,
                points_model=recon.points_model * keep[..., None],
            )

    from graspview.sim.world import CameraConfig

    scene = make_scene("mango", "none", 0.5, 4, camera=CameraConfig(width=320, height=240))
    config = PipelineConfig(
        mode="sv",
        nbv=NBVConfig(budget=0),
        backends=BackendsConfig(
            geometry="mvs", options={"grounding": {"objects": scene.world.objects}}
        ),
    )
    geometry = BlankTarget(MVSConfig(grid_width=320))  # grid = image, so truth masks line up
    result = GraspView(config, reconstructor=geometry).run(scene.robot, "the mango")
    assert result.status.value == "reconstruction_failed", result.reason
    assert "confident depth" in result.reason


# ------------------------------------------------------------------------------- pairs, exposure


@pytest.mark.parametrize(
    "offset",
    [(-0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, -0.04, 0.0), (0.03, 0.03, 0.0), (0.04, 0.0, 0.01)],
    ids=["left", "down", "up", "diagonal", "right-and-back"],
)
def test_any_baseline_direction_rectifies(offset) -> None:
    # The rectification puts the neighbour on +x whatever the baseline: every direction gives
    # the same depth.
    images, hints, z_true = _pair(make_pose(np.eye(3), offset))
    result = MVSGeometry(_config(), cache_size=0).stereo(images, hints)
    recon = result.reconstruction
    confident = recon.confidence[0] > 0
    assert confident.mean() > 0.5
    rel = np.abs(recon.depth[0][confident] - z_true[confident]) / z_true[confident]
    assert np.median(rel) < 0.01 and np.mean(rel > 0.05) < 0.03


def test_a_baseline_along_the_line_of_sight_is_refused() -> None:
    images, hints, _ = _pair(make_pose(np.eye(3), [0.0, 0.0, 0.06]))
    result = MVSGeometry(_config()).stereo(images, hints)
    assert result.views[0].status is MVSStatus.NO_OVERLAP
    assert "rectif" in result.views[0].detail
    assert np.all(result.reconstruction.confidence[0] == 0)


def test_exposure_differences_between_views() -> None:
    # The neighbour taken with 0.6x the gain and a 40-level offset (auto exposure): the local
    # normalisation (ZNCC-like) keeps the depth.
    images, hints, z_true = _pair(SIDE)
    darker = np.clip(0.6 * images[1].astype(np.float64) + 40.0, 0, 255).astype(np.uint8)
    result = MVSGeometry(_config(), cache_size=0).stereo([images[0], darker], hints)
    recon = result.reconstruction
    confident = recon.confidence[0] > 0
    assert confident.mean() > 0.5
    rel = np.abs(recon.depth[0][confident] - z_true[confident]) / z_true[confident]
    assert np.median(rel) < 0.01


def test_local_normalise_removes_gain_and_offset() -> None:
    from graspview.perception._mvs_pairs import local_normalise

    image = render_plane(np.eye(4))[0][..., 0].astype(np.float32)
    a = local_normalise(image, 3.0, 0.0)
    b = local_normalise(0.5 * image + 60.0, 3.0, 0.0)
    np.testing.assert_allclose(a[5:-5, 5:-5], b[5:-5, 5:-5], atol=0.5)


def test_exact_poses_are_kept_by_refinement() -> None:
    images, hints, _ = _pair(SIDE)
    result = MVSGeometry(_config(), cache_size=0).stereo(images, hints)
    assert result.refinement is not None and not result.refinement.applied
    assert "explain the matches" in result.refinement.reason
    np.testing.assert_array_equal(result.reconstruction.T_cam_model[1], inv_pose(SIDE))


def test_views_matched_in_threads_give_the_same_geometry(plane_result) -> None:
    result, _, hints = plane_result
    images, hints, _ = _pair(SIDE)
    one = MVSGeometry(_config(match_threads=1), cache_size=0).stereo(images, hints)
    np.testing.assert_array_equal(one.reconstruction.depth, result.reconstruction.depth)
    np.testing.assert_array_equal(one.reconstruction.confidence, result.reconstruction.confidence)
    with pytest.raises(ValueError, match="match_threads"):
        MVSConfig(match_threads=0)
