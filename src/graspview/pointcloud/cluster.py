"""DBSCAN on point clouds and selection of the largest cluster.

scipy-based: ``cKDTree.query_pairs`` finds every eps-neighbour pair in C++, and
``scipy.sparse.csgraph.connected_components`` links core points, so no Python loop runs per point.
(scikit-learn's DBSCAN is not a dependency; Open3D's is 1.3-2.6x faster at 200k points but costs a
1.1 GB install, and the extraction chain clusters voxel centroids, far fewer points.)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from graspview.pointcloud.filters import check_points

__all__ = ["dbscan_labels", "largest_cluster_mask"]

IntArray = NDArray[np.int64]


def dbscan_labels(points: ArrayLike, *, eps: float, min_points: int) -> IntArray:
    """DBSCAN cluster labels (N,) int64: 0..C-1, or -1 for noise.

    A point is *core* when at least ``min_points`` points (itself included) lie within ``eps``.
    Core points within ``eps`` of each other share a cluster; a non-core point within ``eps`` of a
    core point joins the cluster of its lowest-index core neighbour (DBSCAN leaves that choice
    open; this makes it deterministic). Clusters are numbered by their lowest point index.
    """
    P = check_points(points)
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    if int(min_points) != min_points or min_points < 1:
        raise ValueError(f"min_points must be a positive integer, got {min_points!r}")
    n = P.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    pairs = cKDTree(P).query_pairs(r=eps, output_type="ndarray")
    i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    neighbours = np.bincount(i, minlength=n) + np.bincount(j, minlength=n) + 1
    core = neighbours >= min_points
    if not np.any(core):
        return labels

    both = core[i] & core[j]
    graph = coo_matrix((np.ones(int(both.sum()), np.int8), (i[both], j[both])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    core_idx = np.flatnonzero(core)
    # Renumber the components that hold core points by their lowest point index.
    comp_core = component[core_idx]
    uniq, first = np.unique(comp_core, return_index=True)
    order = np.argsort(core_idx[first])
    new_id = np.empty(uniq.shape[0], np.int64)
    new_id[order] = np.arange(uniq.shape[0])
    labels[core_idx] = new_id[np.searchsorted(uniq, comp_core)]

    # Border points: attach to the lowest-index core neighbour.
    border_i = core[j] & ~core[i]  # i is a border candidate, j its core neighbour
    border_j = core[i] & ~core[j]
    cand = np.concatenate([i[border_i], j[border_j]])
    nbr = np.concatenate([j[border_i], i[border_j]])
    if cand.size:
        order = np.lexsort((nbr, cand))
        cand, nbr = cand[order], nbr[order]
        first_of = np.ones(cand.shape[0], dtype=bool)
        first_of[1:] = cand[1:] != cand[:-1]
        labels[cand[first_of]] = labels[nbr[first_of]]
    return labels


def largest_cluster_mask(labels: ArrayLike, weights: ArrayLike | None = None) -> NDArray[np.bool_]:
    """Mask of the cluster with the largest total weight (default: point count).

    Noise (-1) never wins; ties go to the lowest label; all False when there is no cluster.
    ``weights`` lets voxel centroids count the input points they stand for.
    """
    L = np.asarray(labels, dtype=np.int64)
    valid = L >= 0
    if not np.any(valid):
        return np.zeros(L.shape[0], dtype=bool)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)[valid]
    totals = np.bincount(L[valid], weights=w)
    return L == int(np.argmax(totals))
