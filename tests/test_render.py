"""render_points: exact agreement with a brute-force nearest-point reference, and its edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.active import RenderResult, render_points, render_points_numpy, render_view
from graspview.geometry import intrinsics_from_fov, inv_pose, look_at, transform_points

HW = (24, 32)
K_SMALL = intrinsics_from_fov(HW[1], HW[0], 60.0)


def brute_force(points, colors, K, hw, radius=0, near=0.01, far=10.0, background=(0, 0, 0)):
    """Pixel by pixel: among the points whose rounded projection lies within ``radius`` (Chebyshev)
    of the pixel, keep the smallest float32 depth, then the smallest index."""
    H, W = hw
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    pix = []
    for i, (x, y, z) in enumerate(np.asarray(points, dtype=np.float64)):
        if not (near <= z <= far):
            continue
        inv_z = 1.0 / z
        u = (fx * x + s * y) * inv_z + cx
        v = (fy * y) * inv_z + cy
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        pix.append((math.floor(v + 0.5), math.floor(u + 0.5), np.float32(z), i))
    rgb = np.empty((H, W, 3), np.uint8)
    rgb[:] = background
    depth = np.zeros((H, W), np.float32)
    index = np.full((H, W), -1, np.int64)
    for row in range(H):
        for col in range(W):
            best = None
            for r, c, z32, i in pix:
                if abs(r - row) <= radius and abs(c - col) <= radius:
                    if best is None or (z32, i) < best:
                        best = (z32, i)
            if best is not None:
                depth[row, col] = best[0]
                index[row, col] = best[1]
                rgb[row, col] = colors[best[1]]
    return RenderResult(rgb=rgb, depth=depth, index=index)


def random_cloud(rng, n):
    # Few distinct depths so that many pixels hold several points, some at equal depth.
    xy = rng.uniform(-0.6, 0.6, (n, 2))
    z = rng.choice([0.5, 0.75, 1.0, 1.25], n) + rng.integers(0, 2, n) * rng.uniform(0, 0.2, n)
    points = np.column_stack([xy * z[:, None], z])
    colors = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return points, colors


def assert_same(a: RenderResult, b: RenderResult) -> None:
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rgb, b.rgb)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(0, 300), radius=st.integers(0, 2))
def test_matches_brute_force_exactly(seed, n, radius):
    rng = np.random.default_rng(seed)
    points, colors = random_cloud(rng, n)
    ref = brute_force(points, colors, K_SMALL, HW, radius=radius)
    assert_same(render_points(points, colors, K_SMALL, HW, radius=radius), ref)
    assert_same(render_points_numpy(points, colors, K_SMALL, HW, radius=radius), ref)


def test_large_cloud_matches_numpy_reference():
    rng = np.random.default_rng(1)
    points, colors = random_cloud(rng, 50_000)
    K = intrinsics_from_fov(640, 480, 60.0)
    for radius in (0, 1):
        a = render_points(points.astype(np.float32), colors, K, (480, 640), radius=radius)
        b = render_points_numpy(points.astype(np.float32), colors, K, (480, 640), radius=radius)
        assert_same(a, b)
        assert a.rgb.dtype == np.uint8 and a.depth.dtype == np.float32 and a.index.dtype == np.int64


def test_result_shapes_and_empty_cloud_background():
    out = render_points(
        np.zeros((0, 3)), np.zeros((0, 3), np.uint8), K_SMALL, HW, background=(9, 8, 7)
    )
    assert out.rgb.shape == (*HW, 3) and out.depth.shape == HW and out.index.shape == HW
    assert np.all(out.index == -1) and np.all(out.depth == 0) and out.coverage == 0.0
    assert np.all(out.rgb == np.array([9, 8, 7], np.uint8))


def test_pixel_centre_rounding_and_ties():
    K = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 1.0]])
    # u = 10 x / z: 1.49 -> column 1, 1.5 -> column 2 (round half up), row 0.
    points = np.array([[0.149, 0.0, 1.0], [0.15, 0.0, 1.0], [0.15, 0.0, 1.0], [0.15, 0.0, 0.9]])
    colors = np.array([[1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4]], np.uint8)
    out = render_points(points, colors, K, (3, 4))
    assert out.index[0, 1] == 0
    # Point 3 (u = 1.667 -> column 2) is nearer than 1 and 2 in column 2.
    assert out.index[0, 2] == 3
    out = render_points(points[:3], colors[:3], K, (3, 4))
    assert out.index[0, 2] == 1  # equal depth: the smaller index wins
    assert out.rgb[0, 2].tolist() == [2, 2, 2] and out.depth[0, 2] == np.float32(1.0)


def test_near_far_clipping_and_non_finite_points_are_skipped():
    K = np.array([[10.0, 0.0, 1.0], [0.0, 10.0, 1.0], [0.0, 0.0, 1.0]])
    points = np.array(
        [[0, 0, 0.2], [0, 0, 0.5], [0, 0, 3.0], [np.nan, 0, 1.0], [0, 0, np.inf], [0, 0, -1.0]]
    )
    out = render_points(points, None, K, (3, 3), near=0.3, far=2.0)
    assert out.index[1, 1] == 1 and np.count_nonzero(out.index >= 0) == 1
    assert out.rgb[1, 1].tolist() == [255, 255, 255]  # colors=None renders white
    out = render_points(points, None, K, (3, 3), near=0.6, far=2.0)
    assert np.all(out.index == -1)


def test_float_colors_and_background():
    K = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 1.0]])
    out = render_points([[0, 0, 1.0]], [[1.0, 0.5, 0.0]], K, (2, 2), background=(0.0, 0.0, 1.0))
    assert out.rgb[0, 0].tolist() == [255, 128, 0]
    assert out.rgb[1, 1].tolist() == [0, 0, 255]


def test_render_view_equals_render_points_of_transformed_cloud():
    rng = np.random.default_rng(3)
    points_base = rng.uniform(-0.2, 0.2, (5000, 3))
    T_base_cam = look_at([0.6, 0.2, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    K = intrinsics_from_fov(64, 48, 60.0)
    a = render_view(points_base, None, T_base_cam, K, (48, 64))
    b = render_points(transform_points(inv_pose(T_base_cam), points_base), None, K, (48, 64))
    # Rounding of the transform may move a rare point across a pixel boundary.
    assert np.mean(a.index == b.index) > 0.99
    assert a.coverage > 0.1


@pytest.mark.parametrize(
    "kwargs",
    [
        {"radius": -1},
        {"radius": 1.5},
        {"near": 0.0},
        {"near": 2.0, "far": 1.0},
        {"background": (300, 0, 0)},
    ],
)
def test_bad_options_raise(kwargs):
    with pytest.raises(ValueError):
        render_points(np.zeros((1, 3)), None, K_SMALL, HW, **kwargs)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="shape"):
        render_points(np.zeros((4, 2)), None, K_SMALL, HW)
    with pytest.raises(ValueError, match="colors"):
        render_points(np.zeros((4, 3)), np.zeros((3, 3), np.uint8), K_SMALL, HW)
    with pytest.raises(ValueError, match="colors"):
        render_points(np.zeros((1, 3)), [[2.0, 0.0, 0.0]], K_SMALL, HW)
    with pytest.raises(ValueError):
        render_points(np.zeros((1, 3)), None, np.eye(4), HW)
    with pytest.raises(ValueError):
        render_points(np.zeros((1, 3)), None, K_SMALL, (0, 10))
