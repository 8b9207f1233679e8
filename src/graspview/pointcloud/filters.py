"""Point filters: workspace clip, voxel down-sampling, statistical and radius outlier removal.

Library choices (measured on this 2-core machine, DESIGN.md): neighbour queries use scipy's
``cKDTree`` (C++, ``workers=-1``); Open3D's equivalents are only 1.3-2.6x faster at 200k points,
equal at 20k, and cost a 1.1 GB install, so the chain voxel-down-samples first and stays on scipy.
Voxel grouping is a numpy sort of int64 voxel keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

__all__ = [
    "VoxelGrid",
    "check_points",
    "neighbor_distances",
    "radius_outlier_mask",
    "statistical_outlier_mask",
    "voxel_downsample",
    "workspace_mask",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Below this many points neighbour queries run on one thread (see ``neighbor_distances``).
_THREADED_MIN_POINTS = 30_000


def check_points(points: ArrayLike, name: str = "points") -> FloatArray:
    """Return ``points`` as a float64 (N, 3) array or raise ``ValueError``."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {P.shape}")
    return P


def workspace_mask(
    points: ArrayLike,
    *,
    center: ArrayLike = (0.0, 0.0, 0.0),
    radius: float | None = 1.0,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
) -> BoolArray:
    """Points that are finite, within ``radius`` of ``center`` and inside the optional box.

    The paper clips to "within 1.0 m of the base": with points in the base frame, the defaults do
    exactly that. ``lower``/``upper`` (3,) bound an axis-aligned box in the same frame.
    """
    P = check_points(points)
    keep = np.all(np.isfinite(P), axis=1)
    if radius is not None:
        if not radius > 0:
            raise ValueError(f"radius must be positive, got {radius}")
        c = np.asarray(center, dtype=np.float64).reshape(3)
        with np.errstate(invalid="ignore"):
            keep &= np.sum((P - c) ** 2, axis=1) <= radius * radius
    with np.errstate(invalid="ignore"):
        if lower is not None:
            keep &= np.all(P >= np.asarray(lower, dtype=np.float64).reshape(3), axis=1)
        if upper is not None:
            keep &= np.all(P <= np.asarray(upper, dtype=np.float64).reshape(3), axis=1)
    return keep


@dataclass(frozen=True)
class VoxelGrid:
    """Result of ``voxel_downsample``.

    ``points`` (V, 3) voxel centroids, ``counts`` (V,) input points per voxel and ``inverse`` (N,)
    the voxel of every input point, so ``points[inverse]`` maps back to the input.
    """

    points: FloatArray
    counts: NDArray[np.int64]
    inverse: NDArray[np.int64]


def voxel_downsample(points: ArrayLike, voxel_size: float) -> VoxelGrid:
    """Average the points of each ``voxel_size`` cube (grid anchored at the points' minimum)."""
    P = check_points(points)
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    if P.shape[0] == 0:
        return VoxelGrid(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64))
    if not np.all(np.isfinite(P)):
        raise ValueError("points contain NaN or infinite values; clip them first")
    cells = np.floor((P - P.min(axis=0)) / voxel_size).astype(np.int64)
    dims = cells.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        raise ValueError(
            "voxel grid too large for int64 keys; clip the points or use larger voxels"
        )
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1).astype(np.int64)
    sums = np.zeros((counts.shape[0], 3))
    for axis in range(3):
        sums[:, axis] = np.bincount(inverse, weights=P[:, axis], minlength=counts.shape[0])
    return VoxelGrid(sums / counts[:, None], counts.astype(np.int64), inverse)


_GRID_KNN: Any = None


def _grid_knn_kernel() -> Any:
    """Compile (or load from cache) the grid k-NN kernel on first use, never at import."""
    global _GRID_KNN
    if _GRID_KNN is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def grid_knn(P, k, h, out_d2):
            # Points are bucketed into cubes of side h; every point within h of a query lies in
            # the 27 cubes around it, so the k nearest found there are exact whenever the k-th one
            # is within h. Rows where it is not are redone by the caller with cKDTree.
            n = P.shape[0]
            lo = np.empty(3)
            for a in range(3):
                lo[a] = P[:, a].min()
            cells = np.empty((n, 3), dtype=np.int64)
            dims = np.zeros(3, dtype=np.int64)
            for i in range(n):
                for a in range(3):
                    c = np.int64(np.floor((P[i, a] - lo[a]) / h))
                    cells[i, a] = c
                    if c + 1 > dims[a]:
                        dims[a] = c + 1
            # Counting sort into a dense cell table: the caller keeps dims small (<= 2^24 cells).
            n_cells = dims[0] * dims[1] * dims[2]
            keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
            starts = np.zeros(n_cells + 1, dtype=np.int64)
            for i in range(n):
                starts[keys[i] + 1] += 1
            for cell in range(n_cells):
                starts[cell + 1] += starts[cell]
            fill = starts[:-1].copy()
            order = np.empty(n, dtype=np.int64)
            for i in range(n):
                order[fill[keys[i]]] = i
                fill[keys[i]] += 1
            for q in range(n):  # queries in cell order keep the neighbours' cells cache-hot
                i = order[q]
                best = out_d2[i]
                for dx in range(-1, 2):
                    cx = cells[i, 0] + dx
                    if cx < 0 or cx >= dims[0]:
                        continue
                    for dy in range(-1, 2):
                        cy = cells[i, 1] + dy
                        if cy < 0 or cy >= dims[1]:
                            continue
                        for dz in range(-1, 2):
                            cz = cells[i, 2] + dz
                            if cz < 0 or cz >= dims[2]:
                                continue
                            key = (cx * dims[1] + cy) * dims[2] + cz
                            for s in range(starts[key], starts[key + 1]):
                                j = order[s]
                                if j == i:
                                    continue
                                d0 = P[j, 0] - P[i, 0]
                                d1 = P[j, 1] - P[i, 1]
                                d2 = P[j, 2] - P[i, 2]
                                dd = d0 * d0 + d1 * d1 + d2 * d2
                                if dd < best[k - 1]:
                                    m = k - 1
                                    while m > 0 and best[m - 1] > dd:
                                        best[m] = best[m - 1]
                                        m -= 1
                                    best[m] = dd

        _GRID_KNN = grid_knn
    return _GRID_KNN


def neighbor_distances(
    points: ArrayLike, k: int, *, search_radius: float | None = None
) -> FloatArray:
    """Distances (N, k) from every point to its ``k`` nearest other points, ascending.

    Rows of clouds with at most ``k`` points are padded with ``inf``. One query feeds both outlier
    tests in the extraction chain. With ``search_radius`` a numba grid search with cubes of that
    side answers every point whose k-th neighbour lies within it (exact), and scipy's cKDTree the
    rest; without it cKDTree answers all. Why: on 15k voxel centroids cKDTree took ~50 ms for
    k = 10, the grid kernel a fraction of that (``graspview perf`` times the whole chain).
    """
    P = check_points(points)
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    k = int(k)
    n = P.shape[0]
    out = np.full((n, k), np.inf)
    if n <= 1:
        return out
    kk = min(k, n - 1)
    todo = np.arange(n)
    if search_radius is not None:
        if not (np.isfinite(search_radius) and search_radius > 0):
            raise ValueError(f"search_radius must be positive, got {search_radius}")
        if not np.all(np.isfinite(P)):
            raise ValueError("points contain NaN or infinite values")
        span = np.floor((P.max(axis=0) - P.min(axis=0)) / search_radius) + 1.0
        if float(np.prod(span)) <= 2.0**24:  # dense cell table of at most 16M entries
            d2 = np.full((n, kk), np.inf)
            _grid_knn_kernel()(np.ascontiguousarray(P), kk, float(search_radius), d2)
            out[:, :kk] = np.sqrt(d2)
            todo = np.flatnonzero(~(out[:, kk - 1] <= search_radius))
    if todo.size:
        # Threads pay off only on larger clouds (measured: 15k points 31 vs 32 ms, 50k 64 vs
        # 93 ms with 2 workers vs 1); on small ones they just double the CPU of a shared machine.
        workers = -1 if todo.size >= _THREADED_MIN_POINTS else 1
        dist, _ = cKDTree(P).query(P[todo], k=kk + 1, workers=workers)
        out[todo, :kk] = np.asarray(dist).reshape(todo.size, kk + 1)[:, 1:]  # column 0: itself
    return out


def statistical_outlier_mask(
    points: ArrayLike,
    *,
    k: int = 16,
    std_ratio: float = 3.0,
    knn_distances: ArrayLike | None = None,
) -> BoolArray:
    """Keep points whose mean distance to their ``k`` nearest neighbours is at most
    ``mean + std_ratio * std`` of that statistic over the cloud (Open3D's definition).

    ``knn_distances`` (N, >= k) from ``neighbor_distances`` avoids a second neighbour query.
    """
    P = check_points(points)
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    if P.shape[0] <= k:
        return np.ones(P.shape[0], dtype=bool)
    D = neighbor_distances(P, k) if knn_distances is None else np.asarray(knn_distances)
    if D.shape[0] != P.shape[0] or D.shape[1] < k:
        raise ValueError(f"knn_distances must have shape ({P.shape[0]}, >= {k}), got {D.shape}")
    mean_dist = D[:, :k].mean(axis=1)
    threshold = mean_dist.mean() + std_ratio * mean_dist.std()
    return mean_dist <= threshold


def radius_outlier_mask(
    points: ArrayLike,
    *,
    radius: float,
    min_neighbors: int,
    knn_distances: ArrayLike | None = None,
) -> BoolArray:
    """Keep points with at least ``min_neighbors`` other points within ``radius``.

    With ``knn_distances`` (N, >= min_neighbors) the test is exact without a radius query: a point
    has that many neighbours within ``radius`` iff its ``min_neighbors``-th nearest one is.
    """
    P = check_points(points)
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}")
    if int(min_neighbors) != min_neighbors or min_neighbors < 0:
        raise ValueError(f"min_neighbors must be a non-negative integer, got {min_neighbors!r}")
    m = int(min_neighbors)
    if P.shape[0] == 0 or m == 0:
        return np.ones(P.shape[0], dtype=bool)
    if knn_distances is not None:
        D = np.asarray(knn_distances)
        if D.shape[0] != P.shape[0] or D.shape[1] < m:
            raise ValueError(f"knn_distances must have shape ({P.shape[0]}, >= {m}), got {D.shape}")
        return np.asarray(D[:, m - 1] <= radius)
    counts = cKDTree(P).query_ball_point(P, r=radius, return_length=True, workers=-1)
    return np.asarray(counts) - 1 >= m
