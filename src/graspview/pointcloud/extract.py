"""The paper's object-extraction chain: clip -> voxel -> outliers -> table plane -> DBSCAN.

The expensive steps (neighbour queries, RANSAC, DBSCAN) run on voxel centroids, each weighted by
the input points it stands for; the result maps back to the full-density input points, so
"removed" counts are in input points and the kept object keeps its resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.geometry.se3 import check_pose
from graspview.pointcloud.cluster import dbscan_labels, largest_cluster_mask
from graspview.pointcloud.filters import (
    check_points,
    neighbor_distances,
    radius_outlier_mask,
    statistical_outlier_mask,
    voxel_downsample,
    workspace_mask,
)
from graspview.pointcloud.plane import PlaneFit, fit_plane_ransac

__all__ = [
    "ExtractionConfig",
    "ExtractionResult",
    "StepCount",
    "TargetExtraction",
    "extract_object",
    "extract_target",
]


@dataclass(frozen=True)
class ExtractionConfig:
    """Parameters of ``extract_object`` (metres; workspace and ``up`` in the base frame).

    A step is skipped when its switch is off (``voxel_size=None``, ``workspace_radius=None`` and no
    box, ``statistical_k=0``, ``radius_min_neighbors=0``, ``remove_plane=False``,
    ``dbscan_eps=None``).
    """

    workspace_center_base: tuple[float, float, float] = (0.0, 0.0, 0.0)
    workspace_radius: float | None = 1.0
    workspace_lower_base: tuple[float, float, float] | None = None
    workspace_upper_base: tuple[float, float, float] | None = None
    voxel_size: float | None = 0.004
    statistical_k: int = 10
    statistical_std_ratio: float = 3.0
    radius: float = 0.012
    radius_min_neighbors: int = 4
    remove_plane: bool = True
    plane_distance: float = 0.004
    plane_iterations: int = 500
    plane_min_inlier_fraction: float = 0.1
    plane_max_tilt_deg: float = 25.0
    up_base: tuple[float, float, float] = (0.0, 0.0, 1.0)
    dbscan_eps: float | None = 0.012
    dbscan_min_points: int = 6
    seed: int = 0


@dataclass(frozen=True)
class StepCount:
    """Input points a step removed, and the working points (voxel centroids) left after it."""

    name: str
    removed: int
    remaining_working: int


@dataclass(frozen=True)
class ExtractionResult:
    """``indices`` (K,) of the kept input points and ``points`` (K, 3) themselves (input frame).

    ``steps`` lists every step that ran, in order; ``plane`` is the removed table plane in the
    input frame (``None`` when none was removed); its ``inliers``/``signed_distance`` refer to the
    working points (voxel centroids) that entered the plane step.
    """

    points: NDArray[np.float64]
    indices: NDArray[np.int64]
    steps: tuple[StepCount, ...]
    plane: PlaneFit | None
    n_input: int

    def removed(self, name: str) -> int:
        """Input points removed by step ``name`` (0 if the step did not run)."""
        return sum(s.removed for s in self.steps if s.name == name)


def _transform_columns(T: NDArray[np.float64], P: NDArray[np.float64]) -> NDArray[np.float64]:
    """``transform_points`` without BLAS: multithreaded OpenBLAS took 49 ms for a (200k, 3) @ (3, 3)
    product on this shared 2-core machine against 4 ms single-threaded; column arithmetic is
    predictable at a few ms."""
    out = np.empty_like(P)
    with np.errstate(invalid="ignore", over="ignore"):
        for row in range(3):
            out[:, row] = (
                P[:, 0] * T[row, 0] + P[:, 1] * T[row, 1] + P[:, 2] * T[row, 2] + T[row, 3]
            )
    return out


@dataclass(frozen=True, eq=False)
class _Working:
    """The working points (voxel centroids, or the clipped input points): the input points each
    stands for (``weight``) and which it is of each clipped input point (``member``); ``alive`` and
    ``steps`` grow with the chain (updated in place)."""

    points: NDArray[np.float64]
    weight: NDArray[np.int64]
    member: NDArray[np.int64]
    alive: NDArray[np.bool_]
    steps: list[StepCount]

    def apply(self, name: str, keep: NDArray[np.bool_]) -> None:
        """Record a step; ``keep`` covers the alive working points, or all of them."""
        alive, weight = self.alive, self.weight
        ids = np.flatnonzero(alive)
        if keep.shape[0] == alive.shape[0]:
            dropped = ids[~keep[ids]]
        else:
            dropped = ids[~keep]
        alive[dropped] = False
        self.steps.append(StepCount(name, int(weight[dropped].sum()), int(alive.sum())))


def _working_set(
    P: NDArray[np.float64],
    input_idx: NDArray[np.int64],
    cfg: ExtractionConfig,
    steps: list[StepCount],
) -> _Working:
    """Voxel down-sampling: the working set becomes weighted centroids."""
    if cfg.voxel_size is not None and input_idx.size:
        grid = voxel_downsample(P[input_idx], cfg.voxel_size)
        work, weight, member = grid.points, grid.counts, grid.inverse
    else:
        work = P[input_idx]
        weight = np.ones(input_idx.size, np.int64)
        member = np.arange(input_idx.size, dtype=np.int64)
    steps.append(StepCount("voxel", 0, work.shape[0]))
    return _Working(work, weight, member, np.ones(work.shape[0], dtype=bool), steps)


def _remove_outliers(w: _Working, cfg: ExtractionConfig) -> None:
    """The statistical and radius outlier tests, both on the cloud as it was before either."""
    # One k-NN query serves both tests (the radius test is exact from it when
    # radius_min_neighbors <= statistical_k).
    k_query = max(cfg.statistical_k, cfg.radius_min_neighbors)
    if k_query > 0 and w.alive.any():
        work = w.points
        # The grid search radius only affects speed (rows beyond it fall back to cKDTree).
        knn = neighbor_distances(work, k_query, search_radius=cfg.radius)
        if cfg.statistical_k > 0:
            w.apply(
                "statistical",
                statistical_outlier_mask(
                    work,
                    k=cfg.statistical_k,
                    std_ratio=cfg.statistical_std_ratio,
                    knn_distances=knn,
                ),
            )
        if cfg.radius_min_neighbors > 0:
            w.apply(
                "radius",
                radius_outlier_mask(
                    work,
                    radius=cfg.radius,
                    min_neighbors=cfg.radius_min_neighbors,
                    knn_distances=knn,
                ),
            )


def _remove_table(w: _Working, cfg: ExtractionConfig, T: NDArray[np.float64]) -> PlaneFit | None:
    """Table plane: remove its inliers and everything below it; the plane removed, if any."""
    alive = w.alive
    if not (cfg.remove_plane and alive.sum() >= 3):
        return None
    up = T[:3, :3].T @ np.asarray(cfg.up_base, dtype=np.float64)
    fit = fit_plane_ransac(
        w.points[alive],
        distance=cfg.plane_distance,
        iterations=cfg.plane_iterations,
        rng=np.random.default_rng(cfg.seed),
        up=up,
        max_tilt_deg=cfg.plane_max_tilt_deg,
    )
    if fit is None:
        return None
    weight = w.weight[alive]
    inlier_weight = float(weight[fit.inliers].sum()) / max(1.0, float(weight.sum()))
    if inlier_weight >= cfg.plane_min_inlier_fraction:
        w.apply("plane", fit.signed_distance >= cfg.plane_distance)
        return fit
    return None


def extract_object(
    points: ArrayLike,
    config: ExtractionConfig | None = None,
    *,
    T_base_points: ArrayLike | None = None,
) -> ExtractionResult:
    """Extract the largest object cluster from ``points`` (N, 3) metres.

    ``T_base_points`` maps the points' frame to the base frame (identity when omitted) for the
    workspace clip and the table's ``up`` direction; the returned points stay in the input frame.
    An empty result (no cluster) is a valid outcome, not an error.
    """
    cfg = config or ExtractionConfig()
    P = check_points(points)
    n = P.shape[0]
    T = np.eye(4) if T_base_points is None else check_pose(T_base_points, "T_base_points")

    # 1. Workspace clip (also drops non-finite points).
    P_base = P if T_base_points is None else _transform_columns(T, P)
    keep_in = workspace_mask(
        P_base,
        center=cfg.workspace_center_base,
        radius=cfg.workspace_radius,
        lower=cfg.workspace_lower_base,
        upper=cfg.workspace_upper_base,
    )
    input_idx = np.flatnonzero(keep_in)
    steps = [StepCount("workspace", n - input_idx.size, input_idx.size)]
    # 2. Voxel down-sampling; 3-4. outliers; 5. the table plane.
    w = _working_set(P, input_idx, cfg, steps)
    _remove_outliers(w, cfg)
    plane = _remove_table(w, cfg, T)

    # 6. DBSCAN, keep the cluster standing for the most input points.
    if cfg.dbscan_eps is not None and w.alive.any():
        ids = np.flatnonzero(w.alive)
        labels = dbscan_labels(w.points[ids], eps=cfg.dbscan_eps, min_points=cfg.dbscan_min_points)
        w.apply("dbscan", largest_cluster_mask(labels, weights=w.weight[ids]))

    kept = input_idx[w.alive[w.member]]
    return ExtractionResult(
        points=P[kept], indices=kept, steps=tuple(steps), plane=plane, n_input=n
    )


@dataclass(frozen=True)
class TargetExtraction:
    """``indices`` into the scene cloud of the target's kept points; ``support`` the plane fitted
    on the whole scene (``None`` when none passed ``plane_min_inlier_fraction``); ``above``: how
    many masked points lay above it (all of them when there is no support plane)."""

    indices: NDArray[np.int64]
    support: PlaneFit | None
    masked: int
    above: int


def _support_fit(
    P: NDArray[np.float64],
    M: NDArray[np.bool_],
    cfg: ExtractionConfig,
    up: NDArray[np.float64],
    max_tilt_deg: float,
    refit_without_target: bool,
) -> tuple[PlaneFit | None, float]:
    """The support plane fitted on the scene ``P`` (``M``: the target's points) and the share of
    the points it was fitted on that are its inliers; refitted on the other points when the
    target's own points are most of its inliers (and ``refit_without_target``)."""

    def fit(points: NDArray[np.float64]) -> PlaneFit | None:
        return fit_plane_ransac(
            points,
            distance=cfg.plane_distance,
            rng=np.random.default_rng(cfg.seed),
            iterations=cfg.plane_iterations,
            up=up,
            max_tilt_deg=max_tilt_deg,
            # Learned depth bends a table by more than the inlier band, so part of it may sit
            # just "below" the fitted plane; noisy sensors put points under it too.
            max_below_fraction=0.2,
        )

    plane = fit(P)
    if plane is None:
        return None, 0.0
    if not (refit_without_target and np.mean(M[plane.inliers]) > 0.5 and (~M).sum() >= 3):
        return plane, plane.inlier_fraction
    other = fit(P[~M])
    if other is None:
        return None, 0.0
    inliers = np.zeros(P.shape[0], bool)
    inliers[~M] = other.inliers
    distance = P @ np.asarray(other.normal, dtype=np.float64) + float(other.offset)
    return PlaneFit(other.normal, other.offset, inliers, distance), other.inlier_fraction


def extract_target(
    scene_points: ArrayLike,
    masked: ArrayLike,
    config: ExtractionConfig | None = None,
    *,
    up: ArrayLike | None = None,
    max_tilt_deg: float | None = None,
    refit_support_without_target: bool = False,
) -> TargetExtraction:
    """The target's cloud in a fused scene: its masked points above the support, then the chain.

    The support plane is fitted on the whole scene cloud, within ``max_tilt_deg`` (default
    ``config.plane_max_tilt_deg``) of ``up`` (default ``config.up_base``; points in the frame ``up``
    is given in). Fitted on the target's own points it would be the target's top face (a ruler, a
    box lid), and removing it would remove the object. Masked points less than
    ``config.plane_distance`` above it go; the rest run through :func:`extract_object` without its
    own plane step.

    ``refit_support_without_target``: where the target's own (masked) points are most of the
    plane's inliers, the plane is fitted again on the other points (the returned plane's
    ``inliers`` / ``signed_distance`` still cover every point; none passes
    ``plane_min_inlier_fraction`` of those other points: no support). WHY: a target is not its
    own support, and where it is the widest flat surface the camera measures (a flat pack on a
    mirror-like shelf floor that returns almost no depth) the whole-scene plane is the target's
    top, which then cuts the target away. Where the target is a minority of the plane (a table
    under a banana and the table pixels in its mask) the plane is kept as fitted.
    """
    from dataclasses import replace

    cfg = config or ExtractionConfig()
    P = check_points(scene_points)
    M = np.asarray(masked, dtype=bool).reshape(-1)
    if M.shape[0] != P.shape[0]:
        raise ValueError(f"masked has {M.shape[0]} entries for {P.shape[0]} points")
    up_vec = np.asarray(cfg.up_base if up is None else up, dtype=np.float64)
    idx = np.flatnonzero(M)
    tilt = cfg.plane_max_tilt_deg if max_tilt_deg is None else max_tilt_deg
    plane, fraction = _support_fit(P, M, cfg, up_vec, tilt, refit_support_without_target)
    support = None
    if plane is not None and fraction >= cfg.plane_min_inlier_fraction:
        support = plane
        idx = idx[plane.signed_distance[idx] >= cfg.plane_distance]
    above = int(idx.size)
    ex = extract_object(P[idx], replace(cfg, remove_plane=False))
    return TargetExtraction(idx[ex.indices], support, int(M.sum()), above)
