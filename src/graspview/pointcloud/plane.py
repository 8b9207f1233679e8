"""Dominant-plane (table) detection by RANSAC, refined by least squares on the inliers.

Plain numpy: hypotheses are scored in one vectorised batch on a random subset of points, which is
fast enough (tens of ms at 50k points) that a compiled kernel is not worth its complexity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.pointcloud.filters import check_points

__all__ = ["PlaneFit", "fit_plane_ransac"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PlaneFit:
    """Plane ``normal . p + offset = 0`` with a unit ``normal``.

    The normal is oriented along the ``up`` hint when one was given, else towards the side holding
    most of the non-inlier points (for a table under objects: up, towards the objects).
    ``inliers`` (N,) marks points within the RANSAC distance; ``signed_distance`` (N,) is
    ``normal . p + offset``.
    """

    normal: FloatArray
    offset: float
    inliers: NDArray[np.bool_]
    signed_distance: FloatArray

    @property
    def inlier_fraction(self) -> float:
        return float(np.count_nonzero(self.inliers)) / max(1, self.inliers.shape[0])


def _plane_distance(P: FloatArray, normal: FloatArray, offset: float) -> FloatArray:
    return P[:, 0] * normal[0] + P[:, 1] * normal[1] + P[:, 2] * normal[2] + offset


def fit_plane_ransac(
    points: ArrayLike,
    *,
    distance: float,
    rng: np.random.Generator,
    iterations: int = 200,
    max_scoring_points: int = 1024,
    up: ArrayLike | None = None,
    max_tilt_deg: float = 25.0,
    max_below_fraction: float = 0.05,
) -> PlaneFit | None:
    """Fit the plane with the most points within ``distance`` (metres); ``None`` if none fits.

    ``iterations`` random 3-point hypotheses are scored on at most ``max_scoring_points`` random
    points; the best is refined by an SVD fit to its inliers over the whole cloud.

    With ``up`` (a direction in the points' frame, e.g. base +z), the plane is a *supporting*
    plane such as a table: its normal is within ``max_tilt_deg`` of ``up`` and oriented along it,
    and at most ``max_below_fraction`` of the points may lie more than ``distance`` below it. That
    rejects the top face of a box, which has the rest of the scene beneath it. Without ``up`` the
    normal points to the side holding most non-inlier points.
    """
    P = check_points(points)
    if not distance > 0:
        raise ValueError(f"distance must be positive, got {distance}")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations must be a positive integer, got {iterations!r}")
    if P.shape[0] < 3:
        return None
    triples = _random_planes(P, rng, int(iterations))
    if triples is None:
        return None
    normals, anchor = triples
    up_vec = None
    if up is not None:
        up_vec = np.asarray(up, dtype=np.float64).reshape(3)
        up_vec = up_vec / np.linalg.norm(up_vec)
        normals, anchor = _along_up(normals, anchor, up_vec, max_tilt_deg)
        if normals.shape[0] == 0:
            return None
    offsets = -np.einsum("ij,ij->i", normals, anchor)
    best = _best_plane(P, normals, offsets, rng, distance, max_scoring_points, up_vec,
                       max_below_fraction)  # fmt: skip
    if best is None:
        return None
    normal, offset = _least_squares(P, normals[best], float(offsets[best]), distance)
    return _oriented_fit(P, normal, offset, distance, up_vec)


def _random_planes(
    P: FloatArray, rng: np.random.Generator, iterations: int
) -> tuple[FloatArray, FloatArray] | None:
    """Unit normals and a point of the planes through ``iterations`` random point triples (the
    degenerate triples left out); ``None`` when all are degenerate."""
    n = P.shape[0]
    samples = rng.integers(0, n, size=(iterations, 3))
    a, b, c = P[samples[:, 0]], P[samples[:, 1]], P[samples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not np.any(good):
        return None
    return normals[good] / norms[good, None], a[good]


def _along_up(
    normals: FloatArray, anchor: FloatArray, up_vec: FloatArray, max_tilt_deg: float
) -> tuple[FloatArray, FloatArray]:
    """The hypotheses within ``max_tilt_deg`` of ``up_vec``, their normals oriented along it."""
    flip = normals @ up_vec < 0
    normals[flip] *= -1.0
    tilt_ok = normals @ up_vec >= np.cos(np.radians(max_tilt_deg))
    return normals[tilt_ok], anchor[tilt_ok]


def _best_plane(
    P: FloatArray,
    normals: FloatArray,
    offsets: FloatArray,
    rng: np.random.Generator,
    distance: float,
    max_scoring_points: int,
    up_vec: FloatArray | None,
    max_below_fraction: float,
) -> int | None:
    """The hypothesis with the most inliers among random scoring points; ``None`` when every
    supporting plane has too much of the scene below it."""
    n = P.shape[0]
    score_idx = rng.choice(n, size=min(n, max_scoring_points), replace=False)
    S = P[score_idx]
    # Column arithmetic instead of a BLAS product: multithreaded OpenBLAS is erratic for these
    # thin shapes on a shared 2-core machine (see extract._transform_columns).
    signed_s = (
        S[:, 0:1] * normals[:, 0] + S[:, 1:2] * normals[:, 1] + S[:, 2:3] * normals[:, 2] + offsets
    )
    counts = np.count_nonzero(np.abs(signed_s) < distance, axis=0)
    if up_vec is not None:
        below = np.count_nonzero(signed_s < -distance, axis=0)
        counts = np.where(below <= max_below_fraction * len(score_idx), counts, -1)
        if counts.max() < 3:
            return None
    return int(np.argmax(counts))


def _least_squares(
    P: FloatArray, normal: FloatArray, offset: float, distance: float
) -> tuple[FloatArray, float]:
    """The plane refitted (SVD) to its inliers, twice."""
    # Two least-squares refinements: the RANSAC plane from 3 noisy points is tilted.
    for _ in range(2):
        inliers = np.abs(_plane_distance(P, normal, offset)) < distance
        if np.count_nonzero(inliers) < 3:
            break
        Q = P[inliers]
        centroid = Q.mean(axis=0)
        _, _, vt = np.linalg.svd(Q - centroid, full_matrices=False)
        normal = vt[2]
        offset = -float(normal @ centroid)
    return normal, offset


def _oriented_fit(
    P: FloatArray, normal: FloatArray, offset: float, distance: float, up_vec: FloatArray | None
) -> PlaneFit:
    """The fit, its normal along ``up_vec`` or else towards most of the non-inlier points."""
    if up_vec is not None and normal @ up_vec < 0:
        normal, offset = -normal, -offset
    signed = _plane_distance(P, normal, offset)
    inliers = np.abs(signed) < distance
    outside = signed[~inliers]
    if (
        up_vec is None
        and outside.size
        and np.count_nonzero(outside > 0) < np.count_nonzero(outside < 0)
    ):
        normal, offset, signed = -normal, -offset, -signed
    return PlaneFit(normal=normal, offset=offset, inliers=inliers, signed_distance=signed)
