"""``report.html`` of ``graspview grasp``: one self-contained page (images inline as PNG data URIs,
no scripts, no external assets).

Sections: ``summary`` (inputs, backends, outcome), ``image`` (the reference image with the target
mask and the top grasps drawn), ``cloud`` (the scene cloud from a few angles, target in magenta,
best grasp drawn in it), ``grasps`` (the top grasps as numbers) and ``timings``. The drawing helpers
are :mod:`graspview.report.figures` (the episode report's).
"""

from __future__ import annotations

from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.episode import ordinal
from graspview.report import figures
from graspview.report.html import REPORT_CSS, figure_html, fmt, timings_table

if TYPE_CHECKING:
    from graspview.capture.result import CaptureGraspResult

__all__ = ["render_report", "write_report"]

#: Colours of the drawn grasps, best first (the rest reuse the last), and their names.
GRASP_COLOURS: tuple[tuple[int, int, int], ...] = (
    (40, 255, 60),
    (0, 200, 255),
    (255, 170, 0),
    (255, 255, 255),
    (180, 180, 180),
)
GRASP_COLOUR_NAMES: tuple[str, ...] = ("green", "cyan", "orange", "white", "grey")
LARGE_WIDTH = 800
#: Width of each cloud rendering (three side by side on a wide window).
CLOUD_HW = (300, 400)


def _rows(rows: list[tuple[str, str]]) -> str:
    body = "".join(f'<tr><th>{escape(k)}</th><td class="wrap">{v}</td></tr>' for k, v in rows)
    return f"<table>{body}</table>"


def _figure(image: NDArray[np.uint8], caption: str, width: int | None = None) -> str:
    """A large figure: the image at most ``width`` wide, its caption wrapping under it."""
    shown = figures.resize_to_width(image, width) if width is not None else image
    uri = figures.png_data_uri(shown)
    img = f'<img src="{uri}" alt="{escape(caption)}">'
    return figure_html(img, escape(caption), "large", int(shown.shape[1]))


def grasp_colour_names(k: int) -> list[str]:
    """The names of the colours the top ``k`` grasps are drawn in, best first."""
    return [GRASP_COLOUR_NAMES[min(i, len(GRASP_COLOUR_NAMES) - 1)] for i in range(k)]


def _tcp_poses_cam(result: CaptureGraspResult, k: int) -> tuple[NDArray[np.float64], Any]:
    from graspview.grasping.postprocess import grasp_to_tcp

    top = result.grasps_cam[: max(0, k)]
    if len(top) == 0:
        return np.zeros((0, 4, 4)), top
    return grasp_to_tcp(top.poses, top.depths), top


def annotated_image(result: CaptureGraspResult, k: int = 5) -> NDArray[np.uint8]:
    """The reference image with the target mask, the prompt box / point and the top ``k`` grasps
    (2F-85 wireframes, best last so it is drawn on top)."""
    from PIL import Image, ImageDraw

    img = figures.overlay_mask(result.image, result.mask.mask)
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    lw = max(1, round(img.shape[1] / 400))
    for b in np.asarray(result.prompts.boxes).reshape(-1, 4):
        draw.rectangle([float(b[0]), float(b[1]), float(b[2]), float(b[3])], outline=(255, 255, 0),
                       width=lw)  # fmt: skip
    for u, v in np.asarray(result.prompts.points).reshape(-1, 2):
        r = 4 * lw
        draw.ellipse([u - r, v - r, u + r, v + r], outline=(255, 255, 0), width=lw)
    img = np.asarray(pil)
    T_cam_tcp, top = _tcp_poses_cam(result, k)
    for i in reversed(range(len(top))):
        img = figures.draw_gripper(
            img,
            result.K,
            np.eye(4),
            T_cam_tcp[i],
            float(top.widths[i]),
            color=GRASP_COLOURS[min(i, len(GRASP_COLOURS) - 1)],
        )
    return img


def _T_up_cam(result: CaptureGraspResult) -> NDArray[np.float64]:
    """A frame with +z = the support's up (base, or the table normal) for the cloud renderings."""
    if result.T_base_cam is not None:
        return np.asarray(result.T_base_cam, dtype=np.float64)
    z = np.asarray(result.up_cam, dtype=np.float64)
    x = np.cross([0.0, 1.0, 0.0], z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])  # rows: up-frame axes in the camera frame
    return T


def cloud_images(result: CaptureGraspResult) -> list[tuple[str, NDArray[np.uint8]]]:
    """The scene cloud from three angles (target magenta), the best grasp drawn in each."""
    from graspview.geometry import transform_points

    T_up_cam = _T_up_cam(result)
    scene = transform_points(T_up_cam, result.scene_points_cam)
    target = transform_points(T_up_cam, result.object_points_cam)
    hw = CLOUD_HW
    views = figures.cloud_views(
        scene,
        result.scene_colors,
        target,
        hw=hw,
        reference_T_base_cam=T_up_cam,
        max_points=300_000,
    )
    if not views or len(result.grasps_cam) == 0:
        return views
    # Re-derive each rendering camera to draw the best grasp into it (cloud_views' own geometry).
    from graspview.geometry import intrinsics_from_fov, look_at

    T_cam_tcp, top = _tcp_poses_cam(result, 1)
    T_up_tcp = T_up_cam @ T_cam_tcp[0]
    centre = np.median(target, axis=0)
    spread = float(np.percentile(np.linalg.norm(target - centre, axis=1), 95))
    half_height = max(3.0 * spread, 0.25)
    fovy = 50.0
    distance = half_height / np.tan(np.deg2rad(fovy) / 2.0)
    K = intrinsics_from_fov(hw[1], hw[0], fovy)
    side = T_up_cam[:3, 3] - centre
    az_ref = float(np.arctan2(side[1], side[0])) if np.hypot(side[0], side[1]) > 1e-6 else 0.0
    el = np.deg2rad(60.0)
    out = []
    for (label, rgb), az_deg in zip(views, (-70.0, 70.0, 180.0)):
        az = az_ref + np.deg2rad(az_deg)
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T_up_view = look_at(centre + distance * direction, centre, [0.0, 0.0, -1.0])
        drawn = figures.draw_gripper(rgb, K, T_up_view, T_up_tcp, float(top.widths[0]))
        out.append((label, drawn))
    return out


def render_report(result: CaptureGraspResult) -> str:
    """The HTML page of one ``graspview grasp`` run."""
    ok = result.ok
    status = (
        f'<span class="status ok">{len(result.grasps_cam)} grasps</span>'
        if ok
        else '<span class="status fail">no grasp</span>'
    )
    parts = [
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>graspview grasp: {escape(result.image_path.name)}</title>",
        f"<style>{REPORT_CSS}</style></head><body>",
        f"<h1>graspview grasp {status}</h1>",
        _summary_section(result),
        _image_section(result),
        _cloud_section(result),
        _grasps_section(result),
        _timings_section(result),
    ]
    return "".join(parts)


def _summary_section(result: CaptureGraspResult) -> str:
    """The ``summary`` section: inputs, backends, the mask, points, scale, outcome and notes."""
    from graspview.report.html import backend_label

    rows: list[tuple[str, str]] = [(k, escape(v)) for k, v in result.inputs.items()]
    rows.append(("mode", "RGB-D single view" if result.mode == "rgbd" else "posed RGB views"))
    stage_of = {"grounding": "grounding", "segmentation": "segmentation", "planner": "planner",
                "geometry": "geometry"}  # fmt: skip
    for stage, name in result.backends.items():
        label, note = backend_label(stage_of.get(stage, stage), name)
        if not note and name.startswith("grabcut"):
            note = "classical colour graph cut (OpenCV), not a learned model"
        rows.append((stage, escape(name if label == name else label) +
                     (f' <span class="note">({escape(note)})</span>' if note else "")))  # fmt: skip
    rows.append(("target mask", f"{result.mask.area} px, score {fmt(result.mask.score)} "
                 f"({escape(result.mask.source)})"))  # fmt: skip
    rows.append(("object / scene points",
                 f"{len(result.object_points_cam)} / {len(result.scene_points_cam)}"))  # fmt: skip
    rows.append(("up direction", f"{escape(result.up_source)}: "
                 + ", ".join(fmt(v) for v in result.up_cam) + " (camera frame)"))  # fmt: skip
    scale = f"{fmt(result.scale, 5)} m/unit ({escape(result.scale_source)})"
    if result.scale_residual_m is not None:
        scale += f", camera-motion residual {fmt(result.scale_residual_m * 100)} cm RMS"
    rows.append(("metric scale", scale))
    unverified = f", {result.n_unverified} by the single-view checks" if result.n_unverified else ""
    removed = f"{result.n_colliding} removed by the full-density collision check{unverified}"
    rows.append(("grasps", f"{result.n_planned} planned, {removed}, {len(result.grasps_cam)} kept"))
    if not result.ok:
        rows.append(("reason", escape(result.reason)))
    parts = ['<section id="summary"><h2>Summary</h2>' + _rows(rows)]
    for note in result.notes:
        parts.append(f'<p class="absent">{escape(note)}</p>')
    parts.append("</section>")
    return "".join(parts)


def _image_section(result: CaptureGraspResult) -> str:
    """The ``image`` section: the reference image with the target mask and the top grasps."""
    parts = ['<section id="image"><h2>Target and top grasps</h2>']
    k = min(5, len(result.grasps_cam))
    colours = grasp_colour_names(k)
    if k == 0:  # no grasp: the caption says so (and there is no colour to name)
        drawn = "no grasp"
    elif k == 1:
        drawn = "the best grasp (2F-85 wireframe, green)"
    else:
        drawn = (
            f"the top {k} grasps (2F-85 wireframes; the best in {colours[0]}, then "
            + ", ".join(colours[1:])
            + ")"
        )
    caption = (
        f"{result.image_path.name}: target mask (magenta), prompt (yellow), {drawn}"
        if k
        else f"{result.image_path.name}: target mask (magenta), prompt (yellow); no grasp"
    )
    parts.append(_figure(annotated_image(result, k), caption, LARGE_WIDTH))
    parts.append("</section>")
    return "".join(parts)


def _cloud_section(result: CaptureGraspResult) -> str:
    """The ``cloud`` section: the scene cloud from a few angles, the best grasp drawn in it."""
    parts = ['<section id="cloud"><h2>Point cloud</h2>']
    views = cloud_images(result)
    if views:
        frame = "robot base" if result.T_base_cam is not None else "table-aligned"
        parts.append(
            f'<p class="note">Scene cloud in the {frame} frame, target in magenta, best grasp in '
            "green; cameras look at the target.</p>"
        )
        cells = [
            figure_html(f'<img src="{figures.png_data_uri(rgb)}" alt="{escape(label)}">',
                        escape(label))
            for label, rgb in views
        ]  # fmt: skip
        # Cards as wide as the renderings (at most), shrinking on a narrow window.
        style = f' style="--card-max:{CLOUD_HW[1] + 10}px"'
        parts.append(f'<div class="cards wide"{style}>{"".join(cells)}</div>')
    else:
        parts.append('<p class="absent">No point cloud.</p>')
    parts.append("</section>")
    return "".join(parts)


def _grasps_section(result: CaptureGraspResult) -> str:
    """The ``grasps`` section: the top grasps as numbers (camera frame, and base where known)."""
    parts = ['<section id="grasps"><h2>Top grasps (camera frame)</h2>']
    if result.ok:
        parts.append(
            '<p class="note">Best first: grasp 1 is the best-scored (row i of grasps_cam.npy is '
            "grasp i + 1). t: the grasp centre; approach: the gripper's approach direction "
            "(unit vector, camera frame).</p>"
        )
        head = "<tr><th>grasp</th><th>score</th><th>width (mm)</th><th>t (m)</th><th>approach</th>"
        head += "<th>t base (m)</th></tr>" if result.grasps_base is not None else "</tr>"
        body = []
        for i in range(min(10, len(result.grasps_cam))):
            g = result.grasps_cam[i]
            t = g.translations[0]
            a = g.approaches[0]
            cells = [
                escape(ordinal(i + 1)),
                fmt(g.scores[0]),
                fmt(g.widths[0] * 1000),
                ", ".join(f"{x:.3f}" for x in t),
                ", ".join(f"{x:.2f}" for x in a),
            ]
            if result.grasps_base is not None:
                tb = result.grasps_base.translations[i]
                cells.append(", ".join(f"{x:.3f}" for x in tb))
            body.append("<tr>" + "".join(f'<td class="num">{c}</td>' for c in cells) + "</tr>")
        parts.append(f"<table>{head}{''.join(body)}</table>")
    else:
        parts.append(f'<p class="absent">No grasp: {escape(result.reason)}</p>')
    parts.append("</section>")
    return "".join(parts)


def _timings_section(result: CaptureGraspResult) -> str:
    """The ``timings`` section (and the page's end): each stage's wall time of this run."""
    parts = ['<section id="timings"><h2>Timings</h2>']
    total = result.timings_ms.get("total")
    parts.append(
        '<p class="note">Wall time of each stage of this run, exclusive of the stages run inside '
        "it: the stages add up to the total"
        + (f" ({fmt(total, 4)} ms, as on the terminal and in grasps.json)" if total else "")
        + ". Loading the inputs comes before, writing the outputs (this page included) after; "
        "neither is in the total.</p>"
    )
    parts.append(timings_table(result.timings_ms))
    parts.append("</section></body></html>")
    return "".join(parts)


def write_report(result: CaptureGraspResult, path: Path) -> Path:
    """Write :func:`render_report` to ``path`` (parent created); returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_report(result), encoding="utf-8")
    return path
