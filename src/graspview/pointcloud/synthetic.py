"""Seeded synthetic tabletop clouds for tests and ``graspview perf`` (no simulator needed).

A table top (z = 0 in the base frame, in front of the robot) with boxes and cylinders on it,
surfaces sampled with Gaussian noise, uniform outliers in the workspace and a far background wall
beyond the 1 m workspace. Object 1 is always the largest, so "keep the largest cluster" has a
known answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "LABEL_BACKGROUND",
    "LABEL_OUTLIER",
    "LABEL_TABLE",
    "SyntheticScene",
    "box_on_table_depth",
    "tabletop_scene",
]

LABEL_TABLE = 0
LABEL_OUTLIER = -1
LABEL_BACKGROUND = -2


@dataclass(frozen=True)
class SyntheticScene:
    """``points_base`` (N, 3) metres, ``colors`` (N, 3) uint8, ``labels`` (N,) int64: 0 table,
    1..n objects, -1 outliers, -2 background beyond the workspace. ``centers_base`` (n, 3) are the
    objects' footprint centres on the table."""

    points_base: NDArray[np.float64]
    colors: NDArray[np.uint8]
    labels: NDArray[np.int64]
    centers_base: NDArray[np.float64]


def _box_surface(
    rng: np.random.Generator, size: NDArray[np.float64], n: int
) -> NDArray[np.float64]:
    """Top and four sides of an axis-aligned box standing on z = 0, centred at the origin."""
    sx, sy, sz = size
    areas = np.array([sx * sy, sx * sz, sx * sz, sy * sz, sy * sz])
    face = rng.choice(5, size=n, p=areas / areas.sum())
    a, b = rng.random(n), rng.random(n)
    pts = np.empty((n, 3))
    # Face 0: top; 1/2: +-y sides; 3/4: +-x sides.
    pts[:, 0] = np.select([face < 3, face == 3], [(a - 0.5) * sx, sx / 2], -sx / 2)
    pts[:, 1] = np.select(
        [face == 0, face == 1, face == 2], [(b - 0.5) * sy, sy / 2, -sy / 2], (a - 0.5) * sy
    )
    pts[:, 2] = np.where(face == 0, sz, b * sz)
    return pts


def _cylinder_surface(
    rng: np.random.Generator, radius: float, height: float, n: int
) -> NDArray[np.float64]:
    """Top disc and side of a cylinder standing on z = 0, centred at the origin."""
    top = rng.random(n) < (np.pi * radius**2) / (np.pi * radius**2 + 2 * np.pi * radius * height)
    theta = rng.uniform(0.0, 2 * np.pi, n)
    rho = np.where(top, radius * np.sqrt(rng.random(n)), radius)
    z = np.where(top, height, rng.random(n) * height)
    return np.column_stack([rho * np.cos(theta), rho * np.sin(theta), z])


@dataclass(frozen=True)
class _Table:
    """The table top: centre ``(cx, cy)`` and half-sizes ``(hx, hy)`` (base frame, metres)."""

    cx: float
    cy: float
    hx: float
    hy: float


@dataclass(frozen=True)
class _Objects:
    """The objects: shape (kind, dimensions), footprint centre and footprint radius of each."""

    shapes: list[tuple[str, NDArray[np.float64]]]
    centers: list[NDArray[np.float64]]
    radii: list[float]


def _place_objects(rng: np.random.Generator, n_objects: int, table: _Table) -> _Objects:
    """Object footprints: rejection-sample centres at least 5 cm apart (edge to edge)."""
    cx, cy, hx, hy = table.cx, table.cy, table.hx, table.hy
    shapes: list[tuple[str, NDArray[np.float64]]] = []
    centers: list[NDArray[np.float64]] = []
    radii: list[float] = []
    for k in range(n_objects):
        scale = 1.6 if k == 0 else 1.0  # object 1 is the largest
        if rng.random() < 0.5:
            size = rng.uniform([0.04, 0.04, 0.05], [0.07, 0.07, 0.10]) * scale
            shapes.append(("box", size))
            footprint = float(np.hypot(size[0], size[1]) / 2)
        else:
            dims = rng.uniform([0.02, 0.06], [0.035, 0.12]) * scale
            shapes.append(("cylinder", dims))
            footprint = float(dims[0])
        for _ in range(1000):
            c = np.array(
                [cx + rng.uniform(-hx + 0.1, hx - 0.1), cy + rng.uniform(-hy + 0.1, hy - 0.1)]
            )
            if all(np.linalg.norm(c - o) > footprint + r + 0.05 for o, r in zip(centers, radii)):
                break
        else:
            raise ValueError("could not place the objects without overlap; use fewer objects")
        centers.append(c)
        radii.append(footprint)
    return _Objects(shapes, centers, radii)


def _surface_area(shape: tuple[str, NDArray[np.float64]]) -> float:
    """The sampled surface of a shape: a box's top and sides, a cylinder's top and side."""
    kind, d = shape
    if kind == "box":
        return float(d[0] * d[1] + 2 * d[2] * (d[0] + d[1]))
    return float(np.pi * d[0] ** 2 + 2 * np.pi * d[0] * d[1])


def _table_points(
    rng: np.random.Generator, n_table: int, table: _Table, objects: _Objects
) -> NDArray[np.float64]:
    """``n_table`` samples of the table top, none under an object."""
    cx, cy, hx, hy = table.cx, table.cy, table.hx, table.hy
    centers, radii = objects.centers, objects.radii
    points = np.column_stack(
        [cx + rng.uniform(-hx, hx, n_table), cy + rng.uniform(-hy, hy, n_table), np.zeros(n_table)]
    )
    # Drop table samples under the objects (they would be hidden) by moving them elsewhere.
    for c, r in zip(centers, radii):
        under = np.hypot(points[:, 0] - c[0], points[:, 1] - c[1]) < r
        while np.any(under):
            m = int(under.sum())
            points[under, 0] = cx + rng.uniform(-hx, hx, m)
            points[under, 1] = cy + rng.uniform(-hy, hy, m)
            under = np.zeros(n_table, dtype=bool)
            for c2, r2 in zip(centers, radii):
                under |= np.hypot(points[:, 0] - c2[0], points[:, 1] - c2[1]) < r2
    return points


@dataclass(frozen=True)
class _Parts:
    """The scene's parts in drawing order: points, labels and colours of each."""

    points: list[NDArray[np.float64]]
    labels: list[NDArray[np.int64]]
    colors: list[NDArray[np.int64]]


def _draw_parts(
    rng: np.random.Generator,
    table: _Table,
    objects: _Objects,
    n_obj: NDArray[np.int64],
    n_out: int,
    n_bg: int,
    n_table: int,
) -> _Parts:
    """The table, each object (``n_obj`` points each), the outliers and the background wall."""
    cx, cy, hx, hy = table.cx, table.cy, table.hx, table.hy
    parts, labels, colors = [], [], []
    parts.append(_table_points(rng, n_table, table, objects))
    labels.append(np.full(n_table, LABEL_TABLE))
    colors.append(np.tile([150, 120, 90], (n_table, 1)))
    for k, ((kind, d), c, m) in enumerate(zip(objects.shapes, objects.centers, n_obj)):
        pts = _box_surface(rng, d, m) if kind == "box" else _cylinder_surface(rng, d[0], d[1], m)
        pts[:, :2] += c
        parts.append(pts)
        labels.append(np.full(m, k + 1))
        colors.append(np.tile(rng.integers(0, 256, 3), (m, 1)))
    lo = np.array([cx - hx, cy - hy, 0.0])
    hi = np.array([cx + hx, cy + hy, 0.3])
    parts.append(rng.uniform(lo, hi, (n_out, 3)))
    labels.append(np.full(n_out, LABEL_OUTLIER))
    colors.append(rng.integers(0, 256, (n_out, 3)))
    wall = np.column_stack(
        [np.full(n_bg, 1.6), rng.uniform(-0.8, 0.8, n_bg), rng.uniform(-0.2, 1.0, n_bg)]
    )
    parts.append(wall)
    labels.append(np.full(n_bg, LABEL_BACKGROUND))
    colors.append(np.tile([200, 200, 200], (n_bg, 1)))
    return _Parts(parts, labels, colors)


def tabletop_scene(
    rng: np.random.Generator,
    n_points: int = 200_000,
    *,
    n_objects: int = 4,
    object_fraction: float = 0.35,
    outlier_fraction: float = 0.01,
    background_fraction: float = 0.03,
    noise_m: float = 0.001,
    table_center_base: tuple[float, float] = (0.5, 0.0),
    table_size_m: tuple[float, float] = (0.6, 0.6),
) -> SyntheticScene:
    """Generate a clutter scene of about ``n_points`` points (exactly ``n_points``)."""
    if n_points < 100 or n_objects < 1:
        raise ValueError("need n_points >= 100 and n_objects >= 1")
    fractions = object_fraction + outlier_fraction + background_fraction
    if not 0.0 <= fractions < 1.0:
        raise ValueError("object, outlier and background fractions must sum to less than 1")
    cx, cy = table_center_base
    table = _Table(cx, cy, table_size_m[0] / 2, table_size_m[1] / 2)
    objects = _place_objects(rng, n_objects, table)

    areas = np.array([_surface_area(s) for s in objects.shapes])
    n_obj_total = round(object_fraction * n_points)
    n_obj = np.floor(n_obj_total * areas / areas.sum()).astype(int)
    n_out = round(outlier_fraction * n_points)
    n_bg = round(background_fraction * n_points)
    n_table = n_points - int(n_obj.sum()) - n_out - n_bg
    parts = _draw_parts(rng, table, objects, n_obj, n_out, n_bg, n_table)

    points = np.concatenate(parts.points)
    surface = np.concatenate(parts.labels) >= 0
    points[surface] += rng.normal(0.0, noise_m, (int(surface.sum()), 3))
    order = rng.permutation(points.shape[0])
    return SyntheticScene(
        points_base=points[order],
        colors=np.concatenate(parts.colors).astype(np.uint8)[order],
        labels=np.concatenate(parts.labels).astype(np.int64)[order],
        centers_base=np.array(objects.centers),
    )


def box_on_table_depth(
    T_base_cam: ArrayLike,
    K: ArrayLike,
    hw: tuple[int, int],
    *,
    box_half: float = 0.03,
    box_top: float = 0.05,
    center_xy: tuple[float, float] = (0.0, 0.0),
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Exact z-depth (H, W) and box mask of an analytic scene seen by a pinhole camera: the table
    plane z = 0 and the top face of a square box (``box_half`` half-size, ``box_top`` high)
    centred at ``center_xy`` (base frame, metres; the box's sides are not modelled)."""
    T = np.asarray(T_base_cam, dtype=np.float64)
    A = np.asarray(K, dtype=np.float64)
    v, u = np.mgrid[0 : hw[0], 0 : hw[1]].astype(np.float64)
    rays = np.stack([(u - A[0, 2]) / A[0, 0], (v - A[1, 2]) / A[1, 1], np.ones_like(u)], -1)
    d = rays @ T[:3, :3].T
    c = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_box = (box_top - c[2]) / d[..., 2]
        hit = c[:2] + t_box[..., None] * d[..., :2]
        on_box = np.all(np.abs(hit - np.asarray(center_xy)) <= box_half, axis=-1) & (t_box > 0)
        t = np.where(on_box, t_box, (0.0 - c[2]) / d[..., 2])  # z-depth == t (ray z = 1)
    t = np.where(np.isfinite(t) & (t > 0), t, 0.0)
    return t.astype(np.float32), on_box
