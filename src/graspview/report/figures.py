"""Image helpers for the episode report: thumbnails as inline PNG, mask overlays, greyed candidates,
a projected gripper wireframe, renderings of the fused cloud from a few angles and a plot of where
an NBV step's candidates sat on their cone (matplotlib, Agg canvas: no GUI backend, no pyplot).

Everything works on (H,W,3) uint8 RGB arrays and returns new arrays (inputs are never modified).
Frames follow docs/conventions.md: ``T_base_cam`` is an OpenCV camera in the base frame.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "THUMB_WIDTH",
    "cloud_views",
    "cone_offsets_deg",
    "cone_plot",
    "draw_gripper",
    "greyed",
    "gripper_wireframe_tcp",
    "overlay_mask",
    "png_data_uri",
    "resize_to_width",
    "to_rgb_uint8",
]

#: Width in pixels of candidate and captured-view thumbnails.
THUMB_WIDTH = 160
#: Highlight colour of the target (mask overlay, target points in cloud renderings).
TARGET_RGB = (255, 40, 200)


def to_rgb_uint8(image: ArrayLike, name: str = "image") -> NDArray[np.uint8]:
    """(H,W,3) uint8 RGB from uint8 / [0,1] float RGB, RGBA or greyscale input."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"{name} must be (H,W), (H,W,3) or (H,W,4), got shape {img.shape}")
    img = img[:, :, :3]
    if img.dtype == np.uint8:
        return img
    if np.issubdtype(img.dtype, np.floating):
        return np.rint(np.clip(np.nan_to_num(img), 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.clip(img, 0, 255).astype(np.uint8)


def resize_to_width(image: ArrayLike, max_width: int) -> NDArray[np.uint8]:
    """``image`` downscaled (bilinear, aspect kept) to ``max_width`` pixels wide if it is wider."""
    from PIL import Image

    rgb = to_rgb_uint8(image)
    if rgb.shape[1] <= max_width:
        return rgb
    pil = Image.fromarray(rgb)
    height = max(1, round(pil.height * max_width / pil.width))
    return np.asarray(pil.resize((max_width, height), Image.Resampling.BILINEAR, reducing_gap=2.0))


#: Images with more pixels than this are palette-quantised in :func:`png_data_uri`.
PALETTE_ABOVE_PX = 120_000


def png_data_uri(image: ArrayLike, max_width: int | None = None) -> str:
    """A ``data:image/png;base64,...`` URI of ``image``, downscaled to ``max_width`` if wider.

    Why the two encodings (measured on 640x480 render-like images on this machine): an RGB PNG
    of a full-size image is ~550 kB and ~90-200 ms, a fast-octree 256-colour palette with
    Floyd-Steinberg dithering ~140 kB and ~60 ms, visually close (without dithering, gradients
    band badly). Thumbnails stay RGB: at 160x120 they are ~17 kB and a few ms, and banding shows
    most at that size.
    """
    from PIL import Image

    rgb = to_rgb_uint8(image) if max_width is None else resize_to_width(image, max_width)
    pil = Image.fromarray(rgb)
    if rgb.shape[0] * rgb.shape[1] > PALETTE_ABOVE_PX:
        palette = pil.quantize(colors=256, method=Image.Quantize.FASTOCTREE)
        pil = pil.quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG)
    buf = io.BytesIO()
    pil.save(buf, format="PNG", compress_level=1)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _resize_mask(mask: NDArray[np.bool_], hw: tuple[int, int]) -> NDArray[np.bool_]:
    if mask.shape == hw:
        return mask
    # Nearest neighbour: a mask from a model grid of another size still lines up with the image.
    rows = np.minimum((np.arange(hw[0]) + 0.5) * mask.shape[0] / hw[0], mask.shape[0] - 1).astype(
        int
    )
    cols = np.minimum((np.arange(hw[1]) + 0.5) * mask.shape[1] / hw[1], mask.shape[1] - 1).astype(
        int
    )
    return mask[rows][:, cols]


def overlay_mask(
    image: ArrayLike,
    mask: ArrayLike,
    color: tuple[int, int, int] = TARGET_RGB,
    alpha: float = 0.45,
) -> NDArray[np.uint8]:
    """``image`` with ``mask`` (resized by nearest neighbour if needed) tinted and outlined."""
    rgb = to_rgb_uint8(image).copy()
    m = np.asarray(mask).astype(bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be (H,W), got shape {m.shape}")
    m = _resize_mask(m, rgb.shape[:2])
    c = np.asarray(color, dtype=np.float64)
    rgb[m] = np.rint((1.0 - alpha) * rgb[m] + alpha * c).astype(np.uint8)
    # Outline: mask pixels with a 4-neighbour outside the mask.
    inner = m.copy()
    inner[1:, :] &= m[:-1, :]
    inner[:-1, :] &= m[1:, :]
    inner[:, 1:] &= m[:, :-1]
    inner[:, :-1] &= m[:, 1:]
    rgb[m & ~inner] = np.asarray(color, dtype=np.uint8)
    return rgb


def greyed(image: ArrayLike, strength: float = 0.7) -> NDArray[np.uint8]:
    """A washed-out greyscale version of ``image`` (infeasible candidates)."""
    rgb = to_rgb_uint8(image).astype(np.float64)
    grey = rgb @ np.array([0.299, 0.587, 0.114])
    washed = (1.0 - strength) * grey + strength * 200.0
    return np.repeat(np.rint(washed)[:, :, None], 3, axis=2).astype(np.uint8)


def gripper_wireframe_tcp(width_m: float, geometry: Any = None) -> list[NDArray[np.float64]]:
    """Polylines (each (M,3), metres, TCP frame) of a 2F-85-like gripper opened to ``width_m``.

    TCP convention (grasping/postprocess.py, hardware/gen3.py ``T_EE_TCP``): origin between pads,
    +z the approach (out of the palm), fingers closing along +-x. ``geometry`` is a
    :class:`graspview.hardware.gripper.GripperGeometry` (default: the Robotiq 2F-85).
    """
    if geometry is None:
        from graspview.hardware.gripper import ROBOTIQ_2F85

        geometry = ROBOTIQ_2F85
    w = float(width_m)
    if not np.isfinite(w) or w < 0:
        raise ValueError(f"width_m must be finite and >= 0, got {width_m}")
    half = 0.5 * min(w, float(geometry.max_width))
    tip = float(geometry.tip_beyond_pinch)
    fbase = float(geometry.finger_base_z)
    pbase = float(geometry.palm_base_z)
    t = float(geometry.finger_thickness)
    b = float(geometry.finger_half_breadth)
    pw = float(geometry.palm_half_closing)
    pa = float(geometry.palm_half_across)

    def box(
        lo: tuple[float, float, float], hi: tuple[float, float, float]
    ) -> list[NDArray[np.float64]]:
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        bottom = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z0]])
        top = bottom.copy()
        top[:, 2] = z1
        sides = [np.array([bottom[i], top[i]]) for i in range(4)]
        return [bottom, top, *sides]

    lines: list[NDArray[np.float64]] = []
    lines += box((half, -b, fbase), (half + t, b, tip))  # finger on +x
    lines += box((-half - t, -b, fbase), (-half, b, tip))  # finger on -x
    # The palm's finger end (a short box across both fingers) and a stem back towards the wrist;
    # the full palm collision box would hide the fingers in most views.
    palm_top = fbase - 0.04
    lines += box((-pw, -pa, palm_top), (pw, pa, fbase))
    lines.append(np.array([[0.0, 0.0, palm_top], [0.0, 0.0, pbase]]))
    return lines


def draw_gripper(
    image: ArrayLike,
    K: ArrayLike,
    T_base_cam: ArrayLike,
    T_base_tcp: ArrayLike,
    width_m: float,
    *,
    color: tuple[int, int, int] = (40, 255, 60),
    geometry: Any = None,
) -> NDArray[np.uint8]:
    """``image`` with the gripper at ``T_base_tcp`` projected through ``K`` and ``T_base_cam``.

    ``K`` must be the intrinsics of ``image`` at its own size. Segments with an end behind the
    camera are skipped. The approach axis (+z) is drawn as a thin line, the TCP as a dot.
    """
    from PIL import Image, ImageDraw

    from graspview.geometry import check_intrinsics, check_pose, inv_pose, project, transform_points

    rgb = to_rgb_uint8(image)
    K_img = check_intrinsics(K)
    T_cam_tcp = inv_pose(check_pose(T_base_cam, "T_base_cam")) @ check_pose(
        T_base_tcp, "T_base_tcp"
    )
    pil = Image.fromarray(rgb.copy())
    draw = ImageDraw.Draw(pil)
    line_w = max(1, round(rgb.shape[1] / 320))

    def polyline(points_tcp: NDArray[np.float64], fill: tuple[int, int, int], w: int) -> None:
        uv, z = project(transform_points(T_cam_tcp, points_tcp), K_img)
        for i in range(len(uv) - 1):
            if z[i] > 1e-3 and z[i + 1] > 1e-3:
                draw.line([tuple(uv[i]), tuple(uv[i + 1])], fill=fill, width=w)

    for pl in gripper_wireframe_tcp(width_m, geometry):
        polyline(pl, color, line_w)
    polyline(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.06]]), (255, 255, 0), line_w)
    uv, z = project(transform_points(T_cam_tcp, np.zeros((1, 3))), K_img)
    if z[0] > 1e-3:
        r = 2 * line_w + 1
        u, v = uv[0]
        draw.ellipse([u - r, v - r, u + r, v + r], outline=(255, 255, 0), width=line_w)
    return np.asarray(pil)


def cloud_views(
    points_base: ArrayLike | None,
    colors: ArrayLike | None,
    target_points_base: ArrayLike | None = None,
    *,
    hw: tuple[int, int] = (240, 320),
    azimuths_deg: tuple[float, ...] = (-70.0, 70.0, 180.0),
    reference_T_base_cam: ArrayLike | None = None,
    elevation_deg: float = 60.0,
    fovy_deg: float = 50.0,
    max_points: int = 1_000_000,
    rng_seed: int = 0,
) -> list[tuple[str, NDArray[np.uint8]]]:
    """Renderings of the fused cloud, the target highlighted, from a ring of look-at cameras.

    The cameras sit on a ring around the target centroid (the scene centroid when there is no
    target) at ``elevation_deg`` above the base xy plane, image up = base +z, far enough that the
    target and its surroundings fit. Azimuths are about base +z from base +x, or, given
    ``reference_T_base_cam`` (e.g. the initial view), from that camera's side of the target: the
    side the cloud was seen from. Returns ``[(label, rgb), ...]``; empty without points.
    """
    scene, scene_rgb = _finite_scene(points_base, colors, max_points, rng_seed)
    target = (
        None
        if target_points_base is None
        else np.asarray(target_points_base, dtype=np.float64).reshape(-1, 3)
    )
    if target is not None:
        target = target[np.all(np.isfinite(target), axis=1)]
    have_scene = scene is not None and len(scene) > 0
    have_target = target is not None and len(target) > 0
    if not have_scene and not have_target:
        return []

    focus_pts = target if target is not None and have_target else scene
    if focus_pts is None:
        return []
    centre = np.median(focus_pts, axis=0)
    spread = float(np.percentile(np.linalg.norm(focus_pts - centre, axis=1), 95))
    # Frame the target with some context around it (3x its size, at least 0.25 m half-height);
    # a scene without a target is framed whole.
    half_height = max(3.0 * spread if have_target else spread, 0.25)
    distance = half_height / np.tan(np.deg2rad(fovy_deg) / 2.0)

    parts_p: list[NDArray[np.float64]] = []
    parts_c: list[NDArray[np.uint8]] = []
    if target is not None and have_target:
        # Target first: the z-buffer breaks depth ties by the smallest index, so it wins them.
        parts_p.append(target)
        parts_c.append(np.tile(np.asarray(TARGET_RGB, np.uint8), (len(target), 1)))
    if scene is not None and scene_rgb is not None and have_scene:
        parts_p.append(scene)
        parts_c.append(scene_rgb)
    ring = _Ring(hw, azimuths_deg, elevation_deg, fovy_deg, centre, distance)
    return _ring_views(np.concatenate(parts_p), np.concatenate(parts_c), ring, reference_T_base_cam)


def _finite_scene(
    points_base: ArrayLike | None, colors: ArrayLike | None, max_points: int, rng_seed: int
) -> tuple[NDArray[np.float64] | None, NDArray[np.uint8] | None]:
    """The cloud's finite points and their colours (grey without colours), a seeded subsample of
    ``max_points`` of them when there are more; ``(None, None)`` without a cloud."""
    if points_base is None:
        return None, None
    scene = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
    keep = np.all(np.isfinite(scene), axis=1)
    scene_rgb = (
        np.full((len(scene), 3), 180, np.uint8)
        if colors is None
        else to_rgb_uint8(np.asarray(colors).reshape(-1, 1, 3), "colors").reshape(-1, 3)
    )
    if len(scene_rgb) != len(scene):
        raise ValueError(f"colors has {len(scene_rgb)} rows but the cloud has {len(scene)} points")
    scene, scene_rgb = scene[keep], scene_rgb[keep]
    if len(scene) > max_points:
        # A seeded subsample keeps the report fast on dense clouds; renderings look the same.
        idx = np.random.default_rng(rng_seed).choice(len(scene), max_points, replace=False)
        scene, scene_rgb = scene[idx], scene_rgb[idx]
    return scene, scene_rgb


@dataclass(frozen=True)
class _Ring:
    """The look-at cameras of :func:`cloud_views`: image size, azimuths, elevation, field of
    view, and the centre they look at from ``distance`` metres."""

    hw: tuple[int, int]
    azimuths_deg: tuple[float, ...]
    elevation_deg: float
    fovy_deg: float
    centre: NDArray[np.float64]
    distance: float


def _ring_views(
    P: NDArray[np.float64],
    C: NDArray[np.uint8],
    ring: _Ring,
    reference_T_base_cam: ArrayLike | None,
) -> list[tuple[str, NDArray[np.uint8]]]:
    """Render the coloured cloud from each camera of the ring, labelled by its azimuth."""
    from graspview.active.render import render_view
    from graspview.geometry import intrinsics_from_fov, look_at

    hw, centre, distance = ring.hw, ring.centre, ring.distance
    H, W = hw
    K = intrinsics_from_fov(W, H, ring.fovy_deg)
    el = np.deg2rad(ring.elevation_deg)
    az_ref = 0.0
    if reference_T_base_cam is not None:
        side = np.asarray(reference_T_base_cam, dtype=np.float64)[:3, 3] - centre
        if np.hypot(side[0], side[1]) > 1e-6:
            az_ref = float(np.arctan2(side[1], side[0]))
    out: list[tuple[str, NDArray[np.uint8]]] = []
    for az_deg in ring.azimuths_deg:
        az = az_ref + np.deg2rad(az_deg)
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T_base_cam = look_at(centre + distance * direction, centre, [0.0, 0.0, -1.0])
        res = render_view(
            P, C, T_base_cam, K, hw, radius=1, near=0.02, far=10.0, background=(24, 24, 28)
        )
        where = (
            "from the initial view's side" if reference_T_base_cam is not None else "from base +x"
        )
        out.append(
            (f"azimuth {az_deg:+.0f} deg {where}, elevation {ring.elevation_deg:.0f} deg", res.rgb)
        )
    return out


def cone_offsets_deg(
    T_base_cam: ArrayLike, axis_index: int = 0
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Where NBV candidates sit on their cone, seen from behind the current camera.

    ``T_base_cam`` (N,4,4): the candidates' OpenCV poses, all looking at one target centre (the
    conical sampler's look-at), ``axis_index`` the axial candidate (the current view; 0 for
    :func:`graspview.active.candidates.conical_candidates`). Returns ``(offsets, centre)``:
    (N,2) degrees off the current line of sight, x towards the current camera's right and y up
    (base +z projected), and the centre (3,) in the base frame, found as the point nearest every
    optical axis. ``None`` for fewer than two candidates or parallel axes (no centre).
    """
    T = np.asarray(T_base_cam, dtype=np.float64).reshape(-1, 4, 4)
    if len(T) < 2 or not np.all(np.isfinite(T)):
        return None
    p = T[:, :3, 3]
    f = T[:, :3, 2] / np.linalg.norm(T[:, :3, 2], axis=1, keepdims=True)
    # Least squares: sum_i (I - f_i f_i^T) (c - p_i) = 0.
    proj = np.eye(3)[None] - f[:, :, None] * f[:, None, :]
    A = proj.sum(axis=0)
    if np.linalg.cond(A) > 1e8:
        return None
    centre = np.linalg.solve(A, np.einsum("nij,nj->i", proj, p))
    axis = p[axis_index] - centre
    if np.linalg.norm(axis) < 1e-9:
        return None
    axis /= np.linalg.norm(axis)
    up = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
    if np.linalg.norm(up) < 1e-6:  # looking straight down: the camera's own up (-y)
        up = -T[axis_index, :3, 1] + np.dot(T[axis_index, :3, 1], axis) * axis
    up /= np.linalg.norm(up)
    right = np.cross(-axis, up)  # OpenCV: x = y x z with y = -up, z = the viewing direction
    d = p - centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    alpha = np.degrees(np.arccos(np.clip(d @ axis, -1.0, 1.0)))
    across = np.stack([d @ right, d @ up], axis=1)
    norm = np.linalg.norm(across, axis=1, keepdims=True)
    direction = np.divide(across, norm, out=np.zeros_like(across), where=norm > 1e-12)
    return alpha[:, None] * direction, centre


def cone_plot(
    T_base_cam: ArrayLike,
    feasible: ArrayLike,
    scores: ArrayLike,
    chosen: int | None,
    title: str = "",
    *,
    axis_index: int = 0,
    size_px: tuple[int, int] = (440, 430),
) -> NDArray[np.uint8] | None:
    """A small plot (RGB) of one NBV step's candidates on their cone (:func:`cone_offsets_deg`):
    feasible candidates coloured by their score S, infeasible ones as grey crosses, the chosen
    one starred, each labelled with its index; ``None`` when the cone cannot be recovered."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    found = cone_offsets_deg(T_base_cam, axis_index)
    if found is None:
        return None
    xy, _ = found
    ok = np.asarray(feasible, dtype=bool).reshape(-1)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(ok) != len(xy) or len(s) != len(xy):
        raise ValueError(f"{len(xy)} poses but {len(ok)} feasibility flags and {len(s)} scores")
    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    radius = float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) if len(xy) else 1.0
    radius = max(radius, 1.0)
    for ring in np.unique(np.round(np.hypot(xy[:, 0], xy[:, 1]), 1)):
        if ring > 0:
            ax.add_patch(_circle(ring))
    ax.axhline(0.0, color="#ddd", lw=0.8, zorder=0)
    ax.axvline(0.0, color="#ddd", lw=0.8, zorder=0)
    bad = ~ok | ~np.isfinite(s)
    if bad.any():
        ax.scatter(xy[bad, 0], xy[bad, 1], marker="x", c="#999999", s=28, lw=1.2,
                   label="infeasible", zorder=2)  # fmt: skip
    good = ~bad
    if good.any():
        sc = ax.scatter(xy[good, 0], xy[good, 1], c=s[good], cmap="viridis", s=60,
                        edgecolors="#333", linewidths=0.5, label="feasible (colour: S)",
                        zorder=3)  # fmt: skip
        cbar = fig.colorbar(sc, ax=ax, shrink=0.8, pad=0.02)
        cbar.set_label("S (higher is better)", fontsize=8)
        cbar.ax.tick_params(labelsize=7)
    if chosen is not None and 0 <= chosen < len(xy):
        ax.scatter([xy[chosen, 0]], [xy[chosen, 1]], marker="*", s=260, facecolors="none",
                   edgecolors="#d62728", linewidths=1.6, label="chosen", zorder=4)  # fmt: skip
    ax.scatter([0.0], [0.0], marker="+", s=120, c="k", lw=1.5, label="current view", zorder=5)
    for i, (x, y) in enumerate(xy):
        ax.annotate(str(i), (x, y), xytext=(4, 3), textcoords="offset points", fontsize=6.5,
                    color="#444", zorder=6)  # fmt: skip
    lim = 1.18 * radius
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("deg off the line of sight: left \u2190 \u2192 right", fontsize=8)
    ax.set_ylabel("down \u2190 \u2192 up", fontsize=8)
    ax.tick_params(labelsize=7)
    # Below the axes: inside, it would hide candidates.
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=4, fontsize=7,
              frameon=False, handletextpad=0.2, columnspacing=0.8)  # fmt: skip
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout(pad=0.4)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
    return np.ascontiguousarray(rgba[:, :, :3])


def _circle(radius: float) -> Any:
    from matplotlib.patches import Circle

    return Circle((0.0, 0.0), radius, fill=False, color="#ccc", lw=0.8, ls="--", zorder=0)
