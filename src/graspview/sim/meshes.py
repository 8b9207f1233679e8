"""Procedural, watertight triangle meshes for the object library (trimesh + manifold3d).

Every builder returns a closed, consistently outward-wound ``trimesh.Trimesh`` in metres, in the
object's own frame, built in milliseconds. The core tool is :func:`loft`: a stack of closed
cross-section rings joined by quads and closed by apex fans or flat caps, which is watertight by
construction (no boolean needed). Booleans (manifold3d) are used only where parts really overlap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def loft(
    rings: ArrayLike,
    *,
    start_apex: ArrayLike | None = None,
    end_apex: ArrayLike | None = None,
) -> trimesh.Trimesh:
    """Join ``rings`` (n_rings, K, 3), each a closed loop of K points, into a closed mesh.

    Open ends are closed by a fan to ``start_apex``/``end_apex`` when given, else to the ring's
    centroid (a flat cap for planar rings).
    """
    R = np.asarray(rings, dtype=np.float64)
    if R.ndim != 3 or R.shape[0] < 2 or R.shape[1] < 3 or R.shape[2] != 3:
        raise ValueError(f"loft: rings must have shape (n>=2, K>=3, 3), got {R.shape}")
    n, k, _ = R.shape
    verts = [R.reshape(-1, 3)]
    idx = np.arange(n * k).reshape(n, k)
    a = idx[:-1, :]
    b = idx[:-1, np.r_[1:k, 0]]
    c = idx[1:, np.r_[1:k, 0]]
    d = idx[1:, :]
    faces = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    first = R[0].mean(0) if start_apex is None else np.asarray(start_apex, dtype=np.float64)
    last = R[-1].mean(0) if end_apex is None else np.asarray(end_apex, dtype=np.float64)
    s_id, e_id = n * k, n * k + 1
    verts.append(np.stack([first, last]))
    ring0, ringn = idx[0], idx[-1]
    faces.append(np.stack([np.full(k, s_id), ring0[np.r_[1:k, 0]], ring0], -1))
    faces.append(np.stack([np.full(k, e_id), ringn, ringn[np.r_[1:k, 0]]], -1))
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=True)
    mesh.fix_normals()
    return mesh


def revolve(profile_rz: ArrayLike, sections: int = 32) -> trimesh.Trimesh:
    """Solid of revolution about +z of a profile (r, z) running from the bottom axis to the top.

    The first and last points may have r > 0: they are closed by flat caps at their heights.
    """
    P = np.asarray(profile_rz, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
        raise ValueError("revolve: profile must be (n>=2, 2) points (r, z)")
    theta = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    keep = P[:, 0] > 1e-9
    P_ring = P[keep]
    rings = np.stack(
        [
            np.stack([r * np.cos(theta), r * np.sin(theta), np.full_like(theta, z)], -1)
            for r, z in P_ring
        ]
    )
    start = None if keep[0] else (0.0, 0.0, P[0, 1])
    end = None if keep[-1] else (0.0, 0.0, P[-1, 1])
    return loft(rings, start_apex=start, end_apex=end)


def superellipse(a: float, b: float, k: int = 32, exponent: float = 2.0) -> FloatArray:
    """(k, 2) points of |x/a|^e + |y/b|^e = 1 (e=2 ellipse; larger e squarer), counter-clockwise."""
    t = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    p = 2.0 / exponent
    return np.stack([a * np.sign(c) * np.abs(c) ** p, b * np.sign(s) * np.abs(s) ** p], -1)


def star(n_points: int, r_outer: float, r_inner: float, per_edge: int = 3) -> FloatArray:
    """(2*n_points*per_edge, 2) closed star outline (carambola cross-section), slightly rounded."""
    corners = []
    for i in range(2 * n_points):
        r = r_outer if i % 2 == 0 else r_inner
        t = np.pi * i / n_points
        corners.append((r * np.cos(t), r * np.sin(t)))
    C = np.asarray(corners)
    out = []
    for i in range(len(C)):
        p, q = C[i], C[(i + 1) % len(C)]
        for j in range(per_edge):
            out.append(p + (q - p) * j / per_edge)
    return np.asarray(out)


def extrude_along_x(
    section_yz: ArrayLike, xs: ArrayLike, scales: ArrayLike, *, pointed: bool = False
) -> trimesh.Trimesh:
    """Loft a 2-D section (in y, z) along x, scaled by ``scales`` at each ``xs``; ``pointed`` ends
    close to apex points on the axis one step beyond the first/last ring."""
    S = np.asarray(section_yz, dtype=np.float64)
    X = np.asarray(xs, dtype=np.float64)
    F = np.asarray(scales, dtype=np.float64)
    rings = np.stack(
        [np.column_stack([np.full(len(S), x), f * S[:, 0], f * S[:, 1]]) for x, f in zip(X, F)]
    )
    if not pointed:
        return loft(rings)
    dx = X[1] - X[0]
    return loft(rings, start_apex=(X[0] - 0.5 * dx, 0, 0), end_apex=(X[-1] + 0.5 * dx, 0, 0))


def tube_along_path(path: ArrayLike, radius: float | ArrayLike, k: int = 12) -> trimesh.Trimesh:
    """Closed tube of circular section along a 3-D polyline (n, 3); ``radius`` scalar or per point.

    The section frame is transported along the path (no twist), so bent handles stay smooth.
    """
    P = np.asarray(path, dtype=np.float64)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(P),))
    tangents = np.gradient(P, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(tangents[0], ref)
    u /= np.linalg.norm(u)
    theta = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rings = []
    for i, t in enumerate(tangents):
        u = u - np.dot(u, t) * t  # transport the section frame: project the previous normal
        u /= np.linalg.norm(u)
        v = np.cross(t, u)
        rings.append(P[i] + r[i] * (np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v))
    return loft(np.stack(rings))


def box(extents: Sequence[float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents)


def ring_slab(r_outer: float, r_inner: float, height: float, sections: int = 48) -> trimesh.Trimesh:
    """Flat annulus (tape roll, mug wall) centred at the origin, axis +z: a revolved rectangle."""
    h = height / 2
    theta = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    # Four loops (outer bottom/top, inner top/bottom) joined cyclically form the closed torus-like
    # surface; loft() would cap it, so faces are built directly here.
    loops = [(r_outer, -h), (r_outer, h), (r_inner, h), (r_inner, -h)]
    V = np.concatenate([np.column_stack([r * c, r * s, np.full(sections, z)]) for r, z in loops])
    idx = np.arange(4 * sections).reshape(4, sections)
    nxt = np.r_[1:sections, 0]
    faces = []
    for i in range(4):
        a, d = idx[i], idx[(i + 1) % 4]
        b, cc = a[nxt], d[nxt]
        faces += [np.stack([a, b, cc], -1), np.stack([a, cc, d], -1)]
    mesh = trimesh.Trimesh(V, np.concatenate(faces), process=True)
    mesh.fix_normals()
    return mesh


def union(meshes: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union (manifold3d engine) of overlapping closed meshes into one watertight mesh."""
    if len(meshes) == 1:
        return meshes[0]
    return trimesh.boolean.union(list(meshes), engine="manifold")


def difference(a: trimesh.Trimesh, b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, b], engine="manifold")


def translated(mesh: trimesh.Trimesh, offset: ArrayLike) -> trimesh.Trimesh:
    out = mesh.copy()
    out.apply_translation(np.asarray(offset, dtype=np.float64))
    return out
