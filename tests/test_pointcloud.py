"""Point-cloud module: unprojection, masks, filters, plane, DBSCAN and the extraction chain."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from graspview.geometry import (
    intrinsics_from_fov,
    inv_pose,
    look_at,
    project,
    scale_intrinsics,
    transform_points,
)
from graspview.pointcloud import (
    ExtractionConfig,
    boundary_band,
    dbscan_labels,
    depth_mask,
    depth_to_points,
    extract_object,
    fit_plane_ransac,
    fuse_masks,
    fuse_view_masks,
    largest_cluster_mask,
    point_map,
    radius_outlier_mask,
    resize_mask_nearest,
    statistical_outlier_mask,
    voxel_downsample,
    workspace_mask,
)
from graspview.pointcloud.filters import neighbor_distances
from graspview.pointcloud.synthetic import (
    LABEL_BACKGROUND,
    LABEL_OUTLIER,
    LABEL_TABLE,
    tabletop_scene,
)

# ----------------------------------------------------------------------------- unprojection


def test_depth_to_points_projects_back_to_pixel_centres():
    rng = np.random.default_rng(0)
    K = intrinsics_from_fov(40, 30, 55.0)
    K[0, 1] = 0.3  # a little skew exercises the full pinhole model
    depth = rng.uniform(0.3, 2.0, (30, 40))
    depth[rng.random((30, 40)) < 0.2] = 0.0
    depth[0, 0] = np.nan
    mask = rng.random((30, 40)) < 0.7
    points = depth_to_points(depth, K, mask)
    valid = depth_mask(depth, mask)
    assert points.shape == (int(valid.sum()), 3)
    rows, cols = np.nonzero(valid)
    uv, z = project(points, K)
    np.testing.assert_allclose(uv, np.column_stack([cols, rows]), atol=1e-9)
    np.testing.assert_allclose(z, depth[valid])
    pmap = point_map(depth, K)
    np.testing.assert_allclose(pmap[valid], points, atol=1e-12)
    assert np.all(np.isnan(pmap[~depth_mask(depth)]))


def test_depth_input_errors():
    K = intrinsics_from_fov(4, 3, 60.0)
    with pytest.raises(ValueError, match="2-D"):
        depth_to_points(np.zeros((3, 4, 1)), K)
    with pytest.raises(ValueError, match="mask shape"):
        depth_to_points(np.ones((3, 4)), K, np.ones((4, 3), bool))


# ----------------------------------------------------------------------------- masks


def test_resize_mask_nearest_matches_scaled_intrinsics():
    rng = np.random.default_rng(1)
    mask = rng.random((48, 64)) < 0.5
    np.testing.assert_array_equal(resize_mask_nearest(mask, (48, 64)), mask)
    up = resize_mask_nearest(mask, (96, 128))
    np.testing.assert_array_equal(up, np.repeat(np.repeat(mask, 2, 0), 2, 1))
    # Every destination pixel samples the source pixel its centre falls in, the same mapping as
    # scale_intrinsics: a 3-D point's pixel in the resized grid comes from its source pixel.
    dst_hw = (37, 50)
    small = resize_mask_nearest(mask, dst_hw)
    K = intrinsics_from_fov(64, 48, 60.0)
    K_small = scale_intrinsics(K, (48, 64), dst_hw)
    rows, cols = np.mgrid[0 : dst_hw[0], 0 : dst_hw[1]]
    ray = (
        np.column_stack([cols.ravel(), rows.ravel(), np.ones(cols.size)]) @ np.linalg.inv(K_small).T
    )
    uv_src, _ = project(ray, K)
    src = np.floor(uv_src + 0.5).astype(int)
    np.testing.assert_array_equal(small.ravel(), mask[src[:, 1], src[:, 0]])


def test_boundary_band_and_fuse_masks():
    bv = np.zeros((20, 20), bool)
    bv[5:15, 5:15] = True
    band = boundary_band(bv, 2)
    assert band[5, 10] and band[3, 10] and band[6, 10] and not band[2, 10] and not band[10, 10]
    assert not boundary_band(bv, 0).any()
    other = np.zeros_like(bv)
    other[4:16, 12:19] = True  # extends BV to the right and bleeds over its top/bottom edges
    fused = fuse_masks(bv, other, boundary_px=2)
    np.testing.assert_array_equal(fused[band], bv[band])  # BV decides near its boundary
    np.testing.assert_array_equal(fused[~band], (bv | other)[~band])  # OR elsewhere
    assert fused[10, 18] and not fused[4, 13]


def test_fuse_view_masks_uses_bv_labels_near_bv_boundary():
    rng = np.random.default_rng(2)
    H, W = 30, 40
    K = intrinsics_from_fov(W, H, 60.0)
    depth = rng.uniform(0.5, 1.0, (H, W))
    # Other view = same camera, so every other-view pixel projects onto the same BV pixel.
    points_other_bv = point_map(depth, K)
    bv = np.zeros((H, W), bool)
    bv[8:22, 10:30] = True
    other = np.zeros((H, W), bool)
    other[6:24, 20:36] = True
    keep_bv, keep_other = fuse_view_masks(bv, other, points_other_bv, K, boundary_px=2)
    np.testing.assert_array_equal(keep_bv, bv)
    np.testing.assert_array_equal(keep_other, np.where(boundary_band(bv, 2), bv, other))
    # Together they cover exactly the same-grid fusion of the two masks.
    np.testing.assert_array_equal(keep_bv | keep_other, fuse_masks(bv, other, boundary_px=2))
    # Points behind the BV camera or outside its image keep their own label.
    behind = points_other_bv.copy()
    behind[..., 2] *= -1
    _, keep = fuse_view_masks(bv, other, behind, K)
    np.testing.assert_array_equal(keep, other)


# ----------------------------------------------------------------------------- filters


def test_workspace_mask():
    P = np.array([[0.5, 0, 0], [1.2, 0, 0], [np.nan, 0, 0], [0.2, 0.2, -0.5]])
    np.testing.assert_array_equal(workspace_mask(P), [True, False, False, True])
    np.testing.assert_array_equal(
        workspace_mask(P, radius=None, lower=(-1, -1, -0.1)), [True, True, False, False]
    )


def test_voxel_downsample_centroids_and_inverse():
    rng = np.random.default_rng(3)
    P = rng.uniform(0, 0.1, (5000, 3))
    grid = voxel_downsample(P, 0.02)
    assert grid.counts.sum() == 5000 and grid.points.shape[0] == grid.counts.shape[0] <= 125
    for v in (0, 7, grid.points.shape[0] - 1):
        np.testing.assert_allclose(grid.points[v], P[grid.inverse == v].mean(axis=0))
    cells = np.floor((P - P.min(axis=0)) / 0.02).astype(int)
    # Same voxel <=> same inverse index.
    same = np.all(cells[:, None] == cells[None, :200], axis=2)[:200]
    np.testing.assert_array_equal(same, grid.inverse[:200, None] == grid.inverse[None, :200])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 6), radius=st.floats(0.02, 0.2))
def test_radius_outlier_from_knn_equals_radius_query(seed, m, radius):
    P = np.random.default_rng(seed).uniform(0, 1, (300, 3))
    knn = neighbor_distances(P, 8)
    direct = radius_outlier_mask(P, radius=radius, min_neighbors=m)
    np.testing.assert_array_equal(
        radius_outlier_mask(P, radius=radius, min_neighbors=m, knn_distances=knn), direct
    )
    counts = np.array([len(c) - 1 for c in cKDTree(P).query_ball_point(P, radius)])
    np.testing.assert_array_equal(direct, counts >= m)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, 400),
    k=st.integers(1, 12),
    h=st.floats(0.01, 0.5),
    duplicates=st.booleans(),
)
def test_grid_neighbor_distances_equal_kdtree(seed, n, k, h, duplicates):
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 1, (n, 3))
    if duplicates:
        P = np.round(P * 4) / 4  # a 5^3 lattice: coincident points and exact distance ties
    np.testing.assert_allclose(
        neighbor_distances(P, k, search_radius=h), neighbor_distances(P, k), rtol=1e-12, atol=0
    )


def test_statistical_outliers_are_removed():
    rng = np.random.default_rng(4)
    surface = np.column_stack([rng.uniform(0, 0.2, (4000, 2)), rng.normal(0, 0.001, 4000)])
    outliers = rng.uniform(-0.5, 0.5, (40, 3)) + np.array([0.0, 0.0, 0.7])
    keep = statistical_outlier_mask(np.vstack([surface, outliers]), k=10, std_ratio=3.0)
    assert not keep[4000:].any()
    assert keep[:4000].mean() > 0.99


# ----------------------------------------------------------------------------- plane


def test_ransac_recovers_tilted_plane():
    rng = np.random.default_rng(5)
    n_true = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    a = np.cross(n_true, [1, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n_true, a)
    st_ = rng.uniform(-0.3, 0.3, (6000, 2))
    plane = (
        st_[:, :1] * a + st_[:, 1:] * b + 0.2 * n_true + rng.normal(0, 0.001, (6000, 1)) * n_true
    )
    clutter = rng.uniform(-0.3, 0.3, (2000, 3)) + 0.5 * n_true
    fit = fit_plane_ransac(np.vstack([plane, clutter]), distance=0.004, rng=rng)
    assert fit is not None
    assert np.degrees(np.arccos(abs(fit.normal @ n_true))) < 0.5
    assert fit.normal @ n_true > 0  # oriented towards the clutter above
    assert abs(fit.offset + 0.2) < 0.002
    assert fit.inliers[:6000].mean() > 0.99 and fit.inliers[6000:].mean() < 0.05


def test_ransac_with_up_hint_prefers_the_supporting_plane_over_a_box_top():
    rng = np.random.default_rng(6)
    table = np.column_stack([rng.uniform(-0.3, 0.3, (3000, 2)), rng.normal(0, 0.001, 3000)])
    top = np.column_stack([rng.uniform(-0.1, 0.1, (5000, 2)), 0.1 + rng.normal(0, 0.001, 5000)])
    P = np.vstack([table, top])
    no_hint = fit_plane_ransac(P, distance=0.004, rng=np.random.default_rng(0))
    assert no_hint is not None and abs(abs(no_hint.offset) - 0.1) < 0.01  # the box top wins
    fit = fit_plane_ransac(P, distance=0.004, rng=np.random.default_rng(0), up=(0, 0, 1))
    assert fit is not None and abs(fit.offset) < 0.002 and fit.normal[2] > 0.999


# ----------------------------------------------------------------------------- DBSCAN


def dbscan_reference(P, eps, min_points):
    """Textbook DBSCAN with the module's deterministic rules, in plain Python."""
    n = len(P)
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    nbrs = [np.flatnonzero(d[i] <= eps) for i in range(n)]
    core = np.array([len(x) >= min_points for x in nbrs])
    labels = np.full(n, -1)
    next_label = 0
    for i in range(n):  # clusters numbered by their lowest (core) point index
        if not core[i] or labels[i] >= 0:
            continue
        stack, labels[i] = [i], next_label
        while stack:
            j = stack.pop()
            for q in nbrs[j]:
                if core[q] and labels[q] < 0:
                    labels[q] = next_label
                    stack.append(q)
        next_label += 1
    for i in range(n):
        if not core[i]:
            cores = [q for q in nbrs[i] if core[q] and q != i]
            if cores:
                labels[i] = labels[min(cores)]
    return labels


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 120), min_points=st.integers(1, 6))
def test_dbscan_matches_reference(seed, n, min_points):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(0, 1, (3, 3))
    P = centers[rng.integers(0, 3, n)] + rng.normal(0, 0.05, (n, 3))
    # eps away from any pairwise distance so that <= vs < cannot matter
    eps = 0.08
    np.testing.assert_array_equal(
        dbscan_labels(P, eps=eps, min_points=min_points), dbscan_reference(P, eps, min_points)
    )


def test_largest_cluster_mask_weights_and_noise():
    labels = np.array([0, 0, 1, 1, 1, -1, -1, -1, -1])
    np.testing.assert_array_equal(largest_cluster_mask(labels), labels == 1)
    w = np.array([5, 5, 1, 1, 1, 9, 9, 9, 9])
    np.testing.assert_array_equal(largest_cluster_mask(labels, w), labels == 0)
    assert not largest_cluster_mask(np.full(4, -1)).any()


# ----------------------------------------------------------------------------- extraction chain


def check_extraction(scene, result):
    lab = scene.labels[result.indices]
    target = scene.labels == 1
    kept_target = np.count_nonzero(lab == 1) / np.count_nonzero(target)
    assert kept_target >= 0.95, f"kept only {kept_target:.3f} of the object"
    assert np.count_nonzero(lab == LABEL_TABLE) <= 0.002 * np.count_nonzero(
        scene.labels == LABEL_TABLE
    )
    assert not np.any(lab == LABEL_BACKGROUND)
    assert not np.any(lab >= 2), "points of another object were kept"
    # Outliers farther than 2 cm from the object are all dropped; the few kept ones touch its
    # surface (within DBSCAN's eps), where no geometric filter can tell them from the object.
    outliers = np.flatnonzero(scene.labels == LABEL_OUTLIER)
    d, _ = cKDTree(scene.points_base[target]).query(scene.points_base[outliers])
    far = outliers[d > 0.02]
    assert not np.isin(far, result.indices).any()
    assert sum(s.removed for s in result.steps) + result.indices.size == result.n_input


@pytest.mark.parametrize("n_points", [20_000, 200_000])
def test_extract_object_on_synthetic_clutter(n_points):
    scene = tabletop_scene(np.random.default_rng(7), n_points)
    result = extract_object(scene.points_base)
    check_extraction(scene, result)
    assert [s.name for s in result.steps] == [
        "workspace",
        "voxel",
        "statistical",
        "radius",
        "plane",
        "dbscan",
    ]
    assert result.removed("workspace") == np.count_nonzero(scene.labels == LABEL_BACKGROUND)
    assert result.plane is not None and result.plane.normal[2] > 0.99
    outliers = scene.labels == LABEL_OUTLIER
    assert np.count_nonzero(outliers[result.indices]) <= 0.02 * np.count_nonzero(outliers)


def test_extract_object_in_camera_frame_with_mask_bleed():
    scene = tabletop_scene(np.random.default_rng(8), 40_000)
    # A mask-like selection: the target, the table and outliers around it, and a far background.
    c = scene.centers_base[0]
    near = np.hypot(*(scene.points_base[:, :2] - c).T) < 0.15
    sel = near | (scene.labels == LABEL_BACKGROUND)
    T_base_cam = look_at([0.1, 0.0, 0.45], [0.5, 0.0, 0.0], [0.0, 0.0, -1.0])
    points_cam = transform_points(inv_pose(T_base_cam), scene.points_base[sel])
    result = extract_object(points_cam, T_base_points=T_base_cam)
    sub = type(scene)(
        points_base=scene.points_base[sel],
        colors=scene.colors[sel],
        labels=scene.labels[sel],
        centers_base=scene.centers_base,
    )
    check_extraction(sub, result)
    np.testing.assert_allclose(result.points, points_cam[result.indices])


def test_extract_object_edge_cases():
    empty = extract_object(np.zeros((0, 3)))
    assert empty.indices.size == 0 and empty.n_input == 0
    P = np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [5.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    off = ExtractionConfig(
        voxel_size=None,
        statistical_k=0,
        radius_min_neighbors=0,
        remove_plane=False,
        dbscan_eps=None,
    )
    result = extract_object(P, off)
    np.testing.assert_array_equal(result.indices, [0, 1])
    assert result.removed("workspace") == 2
    with pytest.raises(ValueError, match="shape"):
        extract_object(np.zeros((3, 2)))
