"""numba kernels of the ``mvs`` backend: the forward-backward geometric check between two views
and the two-sided support of a flat region's fill.

Per-pixel loops with early exits (a pixel behind a camera, outside the other image) that numpy
would express as several full passes with large temporaries. Compiled with ``cache=True`` and
``parallel=True`` over image rows.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, parallel=True, nogil=True)
def consistency(
    depth_ref: NDArray[np.float32],
    depth_nb: NDArray[np.float32],
    K_ref: NDArray[np.float64],
    K_nb: NDArray[np.float64],
    T_nb_ref: NDArray[np.float64],
    tol_px: float,
    tol_rel: float,
) -> NDArray[np.bool_]:
    """Forward-backward check of a reference depth map against a neighbour's.

    A reference pixel's point goes into the neighbour, picks the neighbour's depth there (bilinear
    on smooth surfaces, else the nearest pixel's), and that point comes back into the reference:
    the pixel passes when it lands within ``tol_px`` pixels of where it started and its depth
    within ``tol_rel`` (relative).
    """
    H, W = depth_ref.shape
    Hn, Wn = depth_nb.shape
    out = np.zeros((H, W), dtype=np.bool_)
    R = T_nb_ref[:3, :3]
    t = T_nb_ref[:3, 3]
    # inverse transform: neighbour -> reference
    Ri = R.T.copy()
    ti = np.empty(3)
    for a in range(3):
        ti[a] = -(Ri[a, 0] * t[0] + Ri[a, 1] * t[1] + Ri[a, 2] * t[2])
    fx, fy, cx, cy, sk = K_ref[0, 0], K_ref[1, 1], K_ref[0, 2], K_ref[1, 2], K_ref[0, 1]
    gx, gy, dx, dy, gk = K_nb[0, 0], K_nb[1, 1], K_nb[0, 2], K_nb[1, 2], K_nb[0, 1]
    for i in numba.prange(H):
        for j in range(W):
            z = depth_ref[i, j]
            if z <= 0.0:
                continue
            y = (i - cy) / fy * z
            x = (j - cx - sk * (i - cy) / fy) / fx * z
            xn = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
            yn = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
            zn = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
            if zn <= 1e-6:
                continue
            un = gx * xn / zn + gk * yn / zn + dx
            vn = gy * yn / zn + dy
            if un < 0 or vn < 0 or un > Wn - 1 or vn > Hn - 1:
                continue
            # Bilinear neighbour depth where its four pixels agree (a smooth surface), so the
            # check tests the surfaces, not the rounding; the nearest pixel's across an edge.
            u0 = min(int(un), Wn - 2)
            v0 = min(int(vn), Hn - 2)
            fu = un - u0
            fv = vn - v0
            a00 = depth_nb[v0, u0]
            a01 = depth_nb[v0, u0 + 1]
            a10 = depth_nb[v0 + 1, u0]
            a11 = depth_nb[v0 + 1, u0 + 1]
            lo = min(min(a00, a01), min(a10, a11))
            hi = max(max(a00, a01), max(a10, a11))
            iu = un
            iv = vn
            if lo > 0.0 and hi <= lo * (1.0 + tol_rel):
                z2 = (a00 * (1 - fu) + a01 * fu) * (1 - fv) + (a10 * (1 - fu) + a11 * fu) * fv
            else:
                iu = float(int(np.floor(un + 0.5)))
                iv = float(int(np.floor(vn + 0.5)))
                z2 = depth_nb[int(iv), int(iu)]
            if z2 <= 0.0:
                continue
            y2 = (iv - dy) / gy * z2
            x2 = (iu - dx - gk * (iv - dy) / gy) / gx * z2
            xr = Ri[0, 0] * x2 + Ri[0, 1] * y2 + Ri[0, 2] * z2 + ti[0]
            yr = Ri[1, 0] * x2 + Ri[1, 1] * y2 + Ri[1, 2] * z2 + ti[1]
            zr = Ri[2, 0] * x2 + Ri[2, 1] * y2 + Ri[2, 2] * z2 + ti[2]
            if zr <= 1e-6:
                continue
            ur = fx * xr / zr + sk * yr / zr + cx
            vr = fy * yr / zr + cy
            err = np.sqrt((ur - j) ** 2 + (vr - i) ** 2)
            if err <= tol_px and abs(zr - z) <= tol_rel * z:
                out[i, j] = True
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def fill_supported(
    depth: NDArray[np.float32],
    textured: NDArray[np.bool_],
    max_range: int,
    tol_rel: float,
) -> NDArray[np.bool_]:
    """For every pixel with depth but no texture, whether some line through it (its row, its
    column or a diagonal) meets textured pixels with depth on both sides within ``max_range``
    pixels whose depths, interpolated to it (linear in inverse depth, exact on a plane), agree
    with its own within ``tol_rel``. False for textured pixels and pixels without depth.

    Hand-written: the nearest textured pixel along a line, on each side, is a walk with an early
    exit that has no vectorised OpenCV or scipy equivalent."""
    H, W = depth.shape
    out = np.zeros((H, W), dtype=np.bool_)
    for y in numba.prange(H):
        for x in range(W):
            z = depth[y, x]
            if z <= 0 or textured[y, x]:
                continue
            for k in range(4):
                dy = 0 if k == 0 else 1
                dx = 1 if k == 0 or k == 2 else (0 if k == 1 else -1)
                inv_end = np.zeros(2)
                steps = np.zeros(2)
                found = 0
                for side in range(2):
                    sy = dy if side == 0 else -dy
                    sx = dx if side == 0 else -dx
                    for t in range(1, max_range + 1):
                        yy = y + sy * t
                        xx = x + sx * t
                        if yy < 0 or yy >= H or xx < 0 or xx >= W:
                            break
                        if textured[yy, xx] and depth[yy, xx] > 0:
                            inv_end[side] = 1.0 / depth[yy, xx]
                            steps[side] = t
                            found += 1
                            break
                if found < 2:
                    continue
                inv = (inv_end[0] * steps[1] + inv_end[1] * steps[0]) / (steps[0] + steps[1])
                if abs(1.0 / inv - z) <= tol_rel * z:
                    out[y, x] = True
                    break
    return out
