"""The episode report: one self-contained HTML page (images inline as PNG data URIs, no scripts,
no external assets) that shows what an episode saw, chose and did, in words a newcomer can read.

Sections (each a ``<section id=...>``): ``summary`` (status, reason, query, mode, backends, the
scene as a short table with the raw record folded), ``initial-view`` (with the target mask),
``nbv`` (a legend of the scores with the paper's formula, then per step a plot of where the
candidates sat on the cone, the feasible candidates' renderings and scores, and the infeasible ones
folded into one line per reason), ``views`` (each captured view), ``cloud`` (the fused cloud from a
few angles, target highlighted), ``grasp`` (the chosen grasp drawn on the grasp view),
``attempts``, ``scale`` (lambda and the camera-pose errors, named by what they compare) and
``timings`` (stages that add up to the episode's total; scene generation apart). Whatever the
episode did not produce is stated, not silently left out.

People read grasps numbered from 1 ("the 1st ranked grasp" is the best); the record keeps
``rank`` 0-based (:class:`graspview.episode.AttemptRecord`). Candidates keep the sampler's index
(#0 is the current line of sight), as the progress messages do; NBV steps are numbered from 1, as
the progress messages do.

The layout holds from 800 px to 1600 px wide: images shrink with the window, captions wrap inside
their cards, long names break (``graspview.report.browser`` checks this in a real browser).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from graspview.episode import (
    CandidateRecord,
    EpisodeArtifacts,
    EpisodeResult,
    EpisodeStatus,
    NBVStep,
    ordinal,
    ranked_grasp,
)
from graspview.report import figures
from graspview.timing import OTHER, TOTAL, stage_items

__all__ = [
    "REPORT_CSS",
    "backend_label",
    "figure_html",
    "fmt",
    "render_report",
    "timings_table",
    "write_report",
]

#: Width of the large images (initial view, grasp overlay) on the page.
LARGE_WIDTH = 640

# Shared with the grasp page (graspview.capture.report). Cards sit in a grid whose columns give
# their width, so captions wrap inside them; large figures get their image's width as an inline
# max-width and shrink with the window; table cells break long names anywhere.
REPORT_CSS = """
*,*::before,*::after{box-sizing:border-box}
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em auto;
max-width:1400px;color:#222;padding:0 1em;line-height:1.35}
h1{margin-bottom:.2em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
img{max-width:100%;height:auto;display:block}
.status{display:inline-block;padding:.15em .6em;border-radius:.3em;color:#fff;font-weight:600}
.ok{background:#2a8f3c}.fail{background:#b3362c}
table{border-collapse:collapse;margin:.5em 0;max-width:100%}
td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left;font-size:.92em;
vertical-align:top;overflow-wrap:break-word}
td.wrap{overflow-wrap:anywhere}
th{background:#f3f3f3}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tr.total td{font-weight:600;border-top:2px solid #999}
.cards{display:grid;grid-template-columns:repeat(auto-fill,minmax(150px,1fr));gap:.6em;
margin:.5em 0}
.cards.wide{grid-template-columns:repeat(auto-fill,minmax(240px,var(--card-max,330px)))}
figure{margin:0;padding:.3em;border:2px solid #ddd;border-radius:.3em;background:#fafafa;
min-width:0;max-width:100%}
.cards figure img{width:100%}
figcaption{font-size:.8em;margin-top:.25em;overflow-wrap:anywhere}
figure.chosen{border-color:#2a8f3c;background:#eaf7ec}
.step{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
.step>figure{flex:0 1 auto}.step>.cards{flex:1 1 360px;margin:0}
.legend{background:#f6f8fb;border:1px solid #d8e0ea;border-radius:.3em;padding:.5em .9em;
font-size:.9em;max-width:62em}
.legend dl{display:grid;grid-template-columns:max-content 1fr;gap:.15em .9em}
.legend dt{font-weight:600}.legend dd{margin:0}
.formula{font-size:1.05em;margin:.3em 0 .5em 0}
details{margin:.25em 0}summary{cursor:pointer}
pre{white-space:pre-wrap;overflow-wrap:anywhere;font-size:.8em;background:#f6f6f6;padding:.5em;
max-height:40em;overflow-y:auto}
.absent{color:#8a5a00;background:#fff6e0;padding:.4em .7em;border-left:4px solid #e0a800}
.note{color:#666;font-size:.9em}.tag{font-weight:600}
"""


# --------------------------------------------------------------------------------------------
# Formatting


def fmt(value: Any, digits: int = 3) -> str:
    """Numbers to short text; None / NaN to an en dash."""
    if value is None:
        return "\u2013"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    try:
        f = float(value)
    except (TypeError, ValueError):
        return escape(str(value))
    if not math.isfinite(f):
        return "\u2013"
    return f"{f:.{digits}g}" if abs(f) >= 1e-3 or f == 0 else f"{f:.2e}"


def _table(
    header: list[str] | None,
    rows: list[list[str]],
    num_cols: tuple[int, ...] = (),
    row_classes: Mapping[int, str] | None = None,
    wrap_cols: tuple[int, ...] = (),
) -> str:
    """An HTML table; cells are already-escaped HTML. ``wrap_cols``: free-text columns that may
    break long names anywhere (only they shrink when the table is too wide for the window)."""
    head = (
        ""
        if header is None
        else "<tr>" + "".join(f"<th>{escape(h)}</th>" for h in header) + "</tr>"
    )
    body = []
    for r, row in enumerate(rows):
        cells = "".join(
            f'<td class="num">{c}</td>'
            if i in num_cols
            else (f'<td class="wrap">{c}</td>' if i in wrap_cols else f"<td>{c}</td>")
            for i, c in enumerate(row)
        )
        cls = (row_classes or {}).get(r)
        body.append(f'<tr class="{cls}">{cells}</tr>' if cls else f"<tr>{cells}</tr>")
    return f"<table>{head}{''.join(body)}</table>"


def _absent(text: str) -> str:
    return f'<p class="absent">{escape(text)}</p>'


def _img(uri: str, css_class: str, alt: str) -> str:
    return f'<img class="{css_class}" src="{uri}" alt="{escape(alt)}">'


def figure_html(
    img_html: str, caption_html: str, css_class: str = "", width_px: int | None = None
) -> str:
    """A ``<figure>``; ``width_px`` (the image's width) caps the figure so its caption wraps under
    the image instead of widening it; the image still shrinks with a narrow window."""
    cls = f' class="{css_class}"' if css_class else ""
    # The figure's padding (.3em) and border (2px) on top of the image.
    style = f' style="max-width:min(100%,calc({int(width_px)}px + .6em + 4px))"' if width_px else ""
    return f"<figure{cls}{style}>{img_html}<figcaption>{caption_html}</figcaption></figure>"


_figure = figure_html


def _png(image: Any, max_width: int | None = None) -> tuple[str, int]:
    """An image's data URI and its width in pixels on the page."""
    rgb = (
        figures.to_rgb_uint8(image)
        if max_width is None
        else figures.resize_to_width(image, max_width)
    )
    return figures.png_data_uri(rgb), int(rgb.shape[1])


# Words in a backend's name or label that mark it as a stand-in rather than a real model, with the
# wording the report uses. Checked in order; the first match wins.
_STAND_INS: tuple[tuple[str, str], ...] = (
    ("oracle", "simulator ground truth, not a model"),
    ("emulated", "emulated from the simulator's true data, not a model"),
    ("random", "random baseline, not a model"),
    ("heuristic", "hand-written heuristic, not a learned model"),
    ("antipodal", "analytic CPU planner, not a learned model"),
    ("fixed", "fixed value, not estimated"),
)


def backend_label(stage: str, name: str) -> tuple[str, str]:
    """``(label, note)`` for a backend: its registry label (e.g. ``oracle (sim)``) and, for
    simulator stand-ins and baselines, what it is instead of a model (empty for real backends)."""
    label = name
    try:
        from graspview import registry

        label = registry.spec(stage, name).label or name
    except Exception:  # an unknown stage or name: show the name as recorded
        pass
    lowered = f"{name} {label}".lower()
    for word, note in _STAND_INS:
        if word in lowered:
            return label, note
    return label, ""


# --------------------------------------------------------------------------------------------
# Summary and scene


def _raw_json(value: Any) -> str:
    from graspview.episode import _jsonable

    return json.dumps(_jsonable(value), indent=1)


def _plain(name: Any) -> str:
    return escape(str(name).replace("_", " "))


def _scene_rows(scene: Mapping[str, Any]) -> list[list[str]]:
    """The scene record as a few rows for people; keys it does not know are listed as they are."""
    rows: list[list[str]] = []
    used: set[str] = set()
    objects = scene.get("objects") if isinstance(scene.get("objects"), list) else []
    by_role: dict[str, list[str]] = {}
    target_colour = ""
    for o in objects:
        if not isinstance(o, Mapping):
            continue
        role = str(o.get("role", "other"))
        kind = o.get("kind") or o.get("name") or "?"
        colour = o.get("colour")
        text = _plain(kind) + (f" ({escape(str(colour))})" if colour else "")
        by_role.setdefault(role, []).append(text)
        if role == "target" and colour:
            target_colour = str(colour)
    if "target" in scene or "target_kind" in scene:
        kind = scene.get("target_kind") or scene.get("target")
        name = scene.get("target")
        text = _plain(kind) + (f" ({escape(target_colour)})" if target_colour else "")
        if name is not None and str(name) != str(kind):
            text += f' <span class="note">object <code>{escape(str(name))}</code></span>'
        rows.append(["target", text])
        used |= {"target", "target_kind"}
    if "occlusion" in scene:
        text = f"<b>{escape(str(scene['occlusion']))}</b>"
        rng = scene.get("occlusion_range")
        if isinstance(rng, (list, tuple)) and len(rng) == 2:
            text += f": the target's visible fraction was to lie in [{fmt(rng[0])}, {fmt(rng[1])}]"
        if scene.get("visible_fraction") is not None:
            text += (
                f"; measured {fmt(scene['visible_fraction'], 2)} from the initial view "
                "(simulator ground truth)"
            )
        rows.append(["occlusion", text])
        used |= {"occlusion", "occlusion_range", "visible_fraction"}
    if "distance_m" in scene:
        text = f"{fmt(scene['distance_m'])} m asked"
        if scene.get("measured_distance_m") is not None:
            text += f", {fmt(scene['measured_distance_m'], 3)} m measured"
        rows.append(["camera to target", text + " (initial view)"])
        used |= {"distance_m", "measured_distance_m"}
    order = ("target", "occluder", "distractor")
    for role in sorted(by_role, key=lambda r: (order.index(r) if r in order else 9, r)):
        if role == "target":
            continue
        items = by_role[role]
        label = f"{role}s" if len(items) > 1 and not role.endswith("s") else role
        rows.append([f"{escape(label)} ({len(items)})", ", ".join(items)])
    if objects:
        used.add("objects")
    if "seed" in scene:
        rows.append(["scene seed", escape(str(scene["seed"]))])
        used.add("seed")
    if "generation_s" in scene or "tries" in scene:
        text = ""
        if scene.get("generation_s") is not None:
            text = f"in {fmt(scene['generation_s'])} s"
        tries = scene.get("tries")
        if tries is not None:
            text += f"{', ' if text else ''}{int(tries)} {'try' if int(tries) == 1 else 'tries'}"
        rejected = scene.get("rejected_tries") or {}
        if isinstance(rejected, Mapping) and rejected:
            text += " (rejected: " + ", ".join(
                f"{escape(str(k))} {escape(str(v))}" for k, v in rejected.items()
            ) + ")"  # fmt: skip
        rows.append(["generated", text or "\u2013"])
        used |= {"generation_s", "tries", "rejected_tries"}
    # Camera matrices and joint angles stay in the raw record; anything else short is shown.
    used |= {"T_base_cam", "K", "image_hw", "joint_positions"}
    for key, value in scene.items():
        if key in used or isinstance(value, (dict, list, tuple)):
            continue
        rows.append(
            [_plain(key), fmt(value, 4) if isinstance(value, float) else escape(str(value))]
        )
    return rows


def _scene(scene: Mapping[str, Any]) -> str:
    if not scene:
        return ""
    rows = _scene_rows(scene)
    raw = (
        "<details><summary>the raw scene record (as in result.json)</summary>"
        f"<pre>{escape(_raw_json(scene))}</pre></details>"
    )
    return "<h3>Scene</h3>" + (_table(None, rows, wrap_cols=(1,)) if rows else "") + raw


def _status(result: EpisodeResult) -> str:
    return result.status.value if isinstance(result.status, EpisodeStatus) else str(result.status)


def _seconds(ms: float | None) -> str:
    return "\u2013" if ms is None else f"{float(ms) / 1e3:.1f} s"


def _summary(result: EpisodeResult) -> str:
    ok = result.success
    status = _status(result)
    rows = [
        ["status", f'<span class="status {"ok" if ok else "fail"}">{escape(status)}</span>'],
        ["reason", escape(result.reason or "\u2013")],
        ["query", escape(result.query)],
        ["mode", escape(result.mode)],
        ["NBV steps taken", str(int(result.nbv_count))],
        ["captured views", str(len(result.views))],
        ["target points in the fused cloud", str(int(result.object_points))],
        [
            "episode time",
            _seconds(result.timings_ms.get(TOTAL)) + ' <a href="#timings">(timings)</a>',
        ],
    ]
    if result.seed is not None:
        rows.append(["seed", escape(str(result.seed))])
    parts = [
        '<section id="summary"><h2>Outcome</h2>',
        _table(None, rows, wrap_cols=(1,)),
        '<h3 id="backends">Backends</h3>',
    ]
    if result.backends:
        items = []
        for stage, name in result.backends.items():
            label, note = backend_label(str(stage), str(name))
            extra = f' <span class="note">({escape(note)})</span>' if note else ""
            items.append(
                f'<li><span class="tag">{escape(str(stage))}:</span> {escape(label)}{extra}</li>'
            )
        parts.append(f"<ul>{''.join(items)}</ul>")
    else:
        parts.append(_absent("No backends were recorded."))
    parts.append(_scene(result.scene))
    parts.append("</section>")
    return "".join(parts)


def _initial_view(artifacts: EpisodeArtifacts) -> str:
    parts = ['<section id="initial-view"><h2>Initial view</h2>']
    if not artifacts.captured_rgb:
        parts.append(_absent("No image was captured."))
    else:
        rgb = artifacts.captured_rgb[0]
        mask = artifacts.captured_masks[0] if artifacts.captured_masks else None
        area = 0 if mask is None else int(np.count_nonzero(mask))
        if mask is not None and area > 0:
            shown = figures.overlay_mask(rgb, mask)
            cap = f"target mask overlaid (magenta), {area} px"
        else:
            shown = figures.to_rgb_uint8(rgb)
            cap = "no target mask (the target was not segmented)"
        uri, width = _png(shown, LARGE_WIDTH)
        parts.append(_figure(_img(uri, "initial", "initial view"), escape(cap), "large", width))
    parts.append("</section>")
    return "".join(parts)


# --------------------------------------------------------------------------------------------
# NBV


def _weights(result: EpisodeResult, which: str) -> dict[str, float] | None:
    w = (result.score_weights or {}).get(which)
    if not isinstance(w, Mapping):
        return None
    try:
        return {k: float(w[k]) for k in ("w_vis", "w_grasp", "w_occl")}
    except (KeyError, TypeError, ValueError):
        return None


def _formula(w: Mapping[str, float] | None, name: str = "S") -> str:
    if w is None:
        return (
            f"{name} = w<sub>v</sub>&middot;s<sub>vis</sub> "
            "+ w<sub>g</sub>&middot;s<sub>grasp</sub> &minus; w<sub>o</sub>&middot;s<sub>occl</sub>"
        )
    return (
        f"{name} = {fmt(w['w_vis'])}&middot;vis + {fmt(w['w_grasp'])}&middot;grasp "
        f"&minus; {fmt(w['w_occl'])}&middot;occl"
    )


def _legend(result: EpisodeResult) -> str:
    scorer = result.backends.get("scorer")
    by = f" by the <b>{escape(str(scorer))}</b> scorer" if scorer else ""
    w, w2 = _weights(result, "S"), _weights(result, "S'")
    weights_note = (
        ""
        if w is not None
        else ' <span class="note">(the weights w were not recorded with this episode)</span>'
    )
    return (
        '<div class="legend" id="legend"><p>Each feasible candidate view is rendered off-screen '
        f"from the current coloured cloud and scored{by}; the highest score <b>S</b> is the next "
        "best view (the paper's render-and-score, its equation for S(p)):</p>"
        f'<p class="formula"><b>{_formula(None)}</b>{weights_note}</p>'
        + (f'<p class="formula">here: {_formula(w)}</p>' if w is not None else "")
        + "<dl>"
        "<dt>vis</dt><dd>s<sub>vis</sub> in [0, 1]: how much of the target the view is expected "
        "to reveal (higher is better)</dd>"
        "<dt>grasp</dt><dd>s<sub>grasp</sub> in [0, 1]: how well the view shows the target for "
        "planning a grasp (higher is better)</dd>"
        "<dt>occl</dt><dd>s<sub>occl</sub> in [0, 1]: how much clutter covers the target in the "
        "view (subtracted: lower is better)</dd>"
        "<dt>S&prime;</dt><dd>on the captured views: the same scores recomputed on the final "
        "fused cloud with visibility-first weights"
        + (f" ({_formula(w2, 'S&prime;')})" if w2 is not None else "")
        + "; the highest S&prime; is the grasp view (the paper's S&prime;)</dd>"
        "<dt>true visible</dt><dd>the fraction of the target actually visible from that pose, "
        "measured by the simulator (ground truth; no scorer but the oracle sees it)</dd>"
        "<dt>#i</dt><dd>the candidate's index on the cone: #0 is the current line of sight, "
        "then rings at growing angles; the plot of each step shows where they were</dd>"
        "</dl></div>"
    )


# Plain words for the status word that starts an infeasibility reason (robots.base.MotionStatus).
_INFEASIBLE_WORDS = {
    "ik_failed": "no IK solution within the joint limits",
    "joint_limits": "beyond the joint limits",
    "velocity_limits": "beyond the velocity limits",
    "collision": "the arm would collide",
    "out_of_workspace": "the camera would leave the workspace box",
    "invalid_pose": "not a valid pose",
    "blocked": "the motion was blocked",
    "fault": "robot fault",
}


def _reason_key(reason: str) -> tuple[str, str]:
    """``(key, label)`` grouping an infeasibility reason by its leading status word."""
    head, sep, _ = reason.partition(":")
    word = head.strip()
    if sep and word and " " not in word:
        return word, f"{_INFEASIBLE_WORDS.get(word, word.replace('_', ' '))} ({word})"
    return reason, reason


def _infeasible_summary(cands: list[tuple[int, CandidateRecord | None]]) -> str:
    """Infeasible candidates: one expandable line per reason, with each candidate's full reason."""
    groups: dict[str, tuple[str, list[tuple[int, str]]]] = {}
    for i, rec in cands:
        reason = rec.reason if rec is not None and rec.reason else "infeasible"
        key, label = _reason_key(reason)
        groups.setdefault(key, (label, []))[1].append((i, reason))
    parts = []
    for label, items in sorted(groups.values(), key=lambda g: -len(g[1])):
        ids = ", ".join(f"#{i}" for i, _ in items)
        rows = [[f"#{i}", escape(r)] for i, r in items]
        parts.append(
            f"<details><summary>{len(items)} infeasible: {escape(label)} &mdash; {ids}</summary>"
            + _table(["candidate", "why it is infeasible"], rows, wrap_cols=(1,))
            + "</details>"
        )
    return "".join(parts)


def _candidate_scores(
    step: NBVStep | None, images: tuple[Any, ...], i: int
) -> tuple[CandidateRecord | None, Any, bool, bool, tuple[float, float, float, float]]:
    rec = step.candidates[i] if step is not None and i < len(step.candidates) else None
    im = images[i] if i < len(images) else None
    feasible = rec.feasible if rec is not None else bool(im is not None and im.feasible)
    chosen = (step is not None and step.chosen == i) or bool(im is not None and im.chosen)
    src = rec if rec is not None else im
    values = (
        (src.score, src.s_vis, src.s_grasp, src.s_occl)
        if src is not None
        else (math.nan, math.nan, math.nan, math.nan)
    )
    return rec, im, feasible, chosen, values


def _step_plot(step: NBVStep, title: str) -> str:
    poses = [r.T_base_cam for r in step.candidates]
    try:
        plot = figures.cone_plot(
            np.asarray(poses, dtype=np.float64),
            [r.feasible for r in step.candidates],
            [r.score if r.score is not None else math.nan for r in step.candidates],
            step.chosen,
            title,
        )
    except (ValueError, np.linalg.LinAlgError):
        plot = None
    if plot is None:
        return ""
    uri, width = _png(plot)
    cap = (
        "Where the candidates were on the cone, seen from behind the current camera looking at "
        "the target: the centre is the current line of sight, the distance from it the angle "
        "off it (degrees), up is up (base +z)."
    )
    return _figure(_img(uri, "cone", f"{title}: candidates on the cone"), cap, "plot", width)


def _nbv(result: EpisodeResult, artifacts: EpisodeArtifacts) -> str:
    parts = ['<section id="nbv"><h2>Next-best-view candidates</h2>']
    n_steps = max(len(result.nbv_steps), len(artifacts.candidate_images))
    if n_steps == 0:
        why = (
            "single-view mode"
            if result.mode in ("sv", "rgbd")
            else f"the episode ended {_status(result)}"
        )
        parts.append(_absent(f"No NBV candidates were generated ({why})."))
    else:
        parts.append(_legend(result))
    for s in range(n_steps):
        step = result.nbv_steps[s] if s < len(result.nbv_steps) else None
        images = artifacts.candidate_images[s] if s < len(artifacts.candidate_images) else ()
        step_no = (step.step if step is not None else s) + 1
        n = max(len(step.candidates) if step else 0, len(images))
        rows = [(i, *_candidate_scores(step, images, i)) for i in range(n)]
        feasible_rows = [r for r in rows if r[3]]
        head = f"NBV step {step_no}: {n} candidates, {len(feasible_rows)} feasible"
        chosen_row = next((r for r in rows if r[4]), None)
        if chosen_row is not None:
            head += f"; chose #{chosen_row[0]} (S {fmt(chosen_row[5][0])})"
        parts.append(f"<h3>{escape(head)}</h3>")
        if step is not None and step.chosen is None:
            parts.append(
                _absent(
                    "No candidate was chosen at this step: "
                    + (
                        "none beat the current view by enough, so the NBV loop stopped."
                        if feasible_rows
                        else "none was feasible."
                    )
                )
            )
        if not images and feasible_rows:
            parts.append(_absent("No candidate renderings were kept for this step."))
        cells = []
        # Best first: the reader sees the ranking the argmax made.
        for i, rec, im, _feasible, chosen, (score, s_vis, s_grasp, s_occl) in sorted(
            feasible_rows, key=lambda r: -(r[5][0] if math.isfinite(r[5][0]) else -math.inf)
        ):
            lines = [f"<b>#{i}</b>" + (" <b>\u2605 chosen</b>" if chosen else "")]
            lines.append(f"<b>S {fmt(score)}</b>")
            lines.append(
                f"vis {fmt(s_vis)} &middot; grasp {fmt(s_grasp)} &middot; occl {fmt(s_occl)}"
            )
            if rec is not None and rec.true_visible_fraction is not None:
                lines.append(f"true visible {fmt(rec.true_visible_fraction)}")
            if im is not None:
                thumb = figures.resize_to_width(im.rgb, figures.THUMB_WIDTH)
                img = _img(figures.png_data_uri(thumb), "candidate", f"candidate {i}")
            else:
                img = '<div class="note">no rendering</div>'
            cells.append(_figure(img, "<br>".join(lines), "chosen" if chosen else ""))
        plot = _step_plot(step, f"NBV step {step_no}") if step is not None else ""
        grid = f'<div class="cards">{"".join(cells)}</div>' if cells else ""
        if plot or grid:
            parts.append(f'<div class="step">{plot}{grid}</div>')
        infeasible = [(r[0], r[1]) for r in rows if not r[3]]
        if infeasible:
            parts.append(_infeasible_summary(infeasible))
    parts.append("</section>")
    return "".join(parts)


# --------------------------------------------------------------------------------------------
# Views, cloud, grasp


_ROLES = {"initial": "initial view", "nbv": "next-best view", "stereo": "stereo partner"}


def _views(result: EpisodeResult, artifacts: EpisodeArtifacts) -> str:
    parts = ['<section id="views"><h2>Captured views</h2>']
    grasp_pos = _grasp_view_position(result, artifacts)
    n = max(len(artifacts.captured_rgb), len(result.views))
    if n == 0:
        parts.append(_absent("No views were captured."))
    else:
        parts.append(
            '<p class="note">The views the robot captured, in order, with the target mask '
            "(magenta); the grasp view (highest S&prime;, see the "
            '<a href="#legend">legend</a>) is framed green.</p>'
        )
    cells = []
    for i in range(n):
        rec = result.views[i] if i < len(result.views) else None
        role = _ROLES.get(rec.role, rec.role) if rec else "unknown role"
        lines = [f"<b>view {rec.index if rec else i}</b>: {escape(role)}"]
        if i == grasp_pos:
            lines[0] += " <b>\u2605 grasp view</b>"
        if rec is not None:
            facts = []
            if rec.true_visible_fraction is not None:
                facts.append(f"true visible {fmt(rec.true_visible_fraction)}")
            if rec.mask_area_px is not None:
                facts.append(f"mask {int(rec.mask_area_px)} px")
            if facts:
                lines.append(" &middot; ".join(facts))
            if rec.regrasp_score is not None:
                lines.append(f"S&prime; {fmt(rec.regrasp_score)}")
        if i < len(artifacts.captured_rgb):
            rgb = artifacts.captured_rgb[i]
            mask = artifacts.captured_masks[i] if i < len(artifacts.captured_masks) else None
            shown = figures.overlay_mask(rgb, mask) if mask is not None else rgb
            img = _img(figures.png_data_uri(shown, 2 * figures.THUMB_WIDTH), "view", f"view {i}")
        else:
            img = '<div class="note">image not kept</div>'
        css = "chosen" if i == grasp_pos else ""
        cells.append(_figure(img, "<br>".join(lines), css))
    parts.append(f'<div class="cards wide">{"".join(cells)}</div></section>')
    return "".join(parts)


def _cloud(artifacts: EpisodeArtifacts) -> str:
    parts = ['<section id="cloud"><h2>Fused point cloud</h2>']
    n_scene = 0 if artifacts.fused_points_base is None else len(artifacts.fused_points_base)
    n_target = 0 if artifacts.object_points_base is None else len(artifacts.object_points_base)
    reference = artifacts.T_base_cam[0] if artifacts.T_base_cam else None
    views = figures.cloud_views(
        artifacts.fused_points_base,
        artifacts.fused_colors,
        artifacts.object_points_base,
        reference_T_base_cam=reference,
    )
    if not views:
        parts.append(_absent("No point cloud was reconstructed."))
    else:
        parts.append(
            f'<p class="note">{n_scene} scene points, {n_target} target points (magenta), '
            "in the robot base frame, metres; cameras look at the target centroid.</p>"
        )
        cells = [
            _figure(_img(figures.png_data_uri(rgb), "cloud", label), escape(label))
            for label, rgb in views
        ]
        parts.append(f'<div class="cards wide">{"".join(cells)}</div>')
    parts.append("</section>")
    return "".join(parts)


def _grasp_view_position(result: EpisodeResult, artifacts: EpisodeArtifacts) -> int | None:
    """Position in the captured views of the grasp view (artifacts first, then the record)."""
    if artifacts.grasp_view is not None:
        return int(artifacts.grasp_view)
    if result.grasp_view is None:
        return None
    for pos, rec in enumerate(result.views):
        if rec.index == result.grasp_view:
            return pos
    return int(result.grasp_view)


def _grasp(result: EpisodeResult, artifacts: EpisodeArtifacts) -> str:
    parts = ['<section id="grasp"><h2>Chosen grasp</h2>']
    chosen = result.chosen_grasp
    T_base_tcp = (
        artifacts.grasp_T_base_tcp
        if artifacts.grasp_T_base_tcp is not None
        else (np.asarray(chosen.T_base_tcp, dtype=np.float64) if chosen is not None else None)
    )
    pos = _grasp_view_position(result, artifacts)
    image = None
    caption = ""
    if (
        T_base_tcp is not None
        and pos is not None
        and artifacts.K is not None
        and 0 <= pos < len(artifacts.captured_rgb)
    ):
        if pos < len(artifacts.T_base_cam):
            T_base_cam = np.asarray(artifacts.T_base_cam[pos], dtype=np.float64)
        elif pos < len(result.views):
            T_base_cam = np.asarray(result.views[pos].T_base_cam, dtype=np.float64)
        else:
            T_base_cam = None
        if T_base_cam is not None:
            from graspview.hardware.gripper import ROBOTIQ_2F85

            if artifacts.grasp_width_m is not None:
                width = float(artifacts.grasp_width_m)
            elif chosen is not None:
                width = chosen.width_m
            else:
                width = ROBOTIQ_2F85.max_width
            image = figures.draw_gripper(
                artifacts.captured_rgb[pos], artifacts.K, T_base_cam, T_base_tcp, width
            )
            caption = (
                f"view {pos}: the 2F-85 gripper as a wireframe (green), opened to "
                f"{fmt(1e3 * width)} mm; yellow: the TCP and the approach axis"
            )
    if image is None and artifacts.grasp_overlay is not None:
        image = artifacts.grasp_overlay
        caption = f"grasp drawn by the pipeline on view {pos}"
    if image is None:
        parts.append(
            _absent(
                "No grasp was planned." if T_base_tcp is None else "No grasp-view image was kept."
            )
        )
    else:
        uri, width_px = _png(image, LARGE_WIDTH)
        parts.append(
            _figure(_img(uri, "grasp", "chosen grasp"), escape(caption), "large", width_px)
        )
    if chosen is not None:
        t = np.asarray(chosen.T_base_tcp, dtype=np.float64)[:3, 3]
        parts.append(
            f"<p>{escape(ranked_grasp(chosen.rank)).capitalize()}: score {fmt(chosen.score)}, "
            f"width {fmt(1e3 * chosen.width_m)} mm, "
            f"TCP at ({fmt(t[0])}, {fmt(t[1])}, {fmt(t[2])}) m in the base frame; "
            f"outcome {escape(chosen.status)}"
            f"{': ' + escape(chosen.reason) if chosen.reason else ''}</p>"
        )
    parts.append("</section>")
    return "".join(parts)


def _attempts(result: EpisodeResult) -> str:
    parts = ['<section id="attempts"><h2>Grasp attempts</h2>']
    if not result.attempts:
        parts.append(_absent("No grasp was attempted."))
    else:
        parts.append(
            '<p class="note">Grasps are tried in the planner\'s ranking, best first: the 1st '
            "ranked grasp is its best.</p>"
        )
        rows = [
            [
                escape(ordinal(a.rank + 1)),
                fmt(a.score),
                fmt(1e3 * a.width_m),
                escape(a.status),
                escape(a.reason),
            ]
            for a in result.attempts
        ]
        parts.append(
            _table(
                ["ranked grasp", "score", "width (mm)", "outcome", "detail"],
                rows,
                num_cols=(0, 1, 2),
                wrap_cols=(4,),
            )
        )
    parts.append("</section>")
    return "".join(parts)


# --------------------------------------------------------------------------------------------
# Scale, pose errors, timings

_SCALE_SOURCES = {
    "motion": "fitted to the robot's camera motion between views (the paper's online alignment)",
    "table_plane": "from the known table height (one view: the camera's height over the table)",
    "fixed": "fixed at 1 (no alignment: the paper's w/o-align ablation)",
    "metric": "the geometry is metric already (lambda = 1, checked against the kinematics)",
}

# What each recorded pose error compares (keys as the pipeline writes them).
_POSE_ERRORS = {
    "rot_deg_median": (
        "camera rotation error (deg)",
        "median over the captured views of the angle between each camera's orientation as the "
        "geometry model predicts it and as the robot's kinematics give it",
    ),
    "trans_m_median": (
        "camera position error (m)",
        "median over the captured views of the distance between each camera's centre as the "
        "geometry model predicts it (its motion from the reference view, times lambda) and as "
        "the robot's kinematics give it",
    ),
}


def _scale(result: EpisodeResult) -> str:
    parts = ['<section id="scale"><h2>Metric scale and camera-pose errors</h2>']
    source = result.scale_source or ""
    rows = [
        ["lambda (model units to metres)", fmt(result.scale, 5)],
        [
            "how lambda was found",
            escape(source or "\u2013")
            + (
                f' <span class="note">{escape(_SCALE_SOURCES[source])}</span>'
                if source in _SCALE_SOURCES
                else ""
            ),
        ],
        ["true lambda (simulator)", fmt(result.scale_true, 5)],
        ["relative error of lambda", fmt(result.scale_error)],
    ]
    parts.append(_table(["quantity", "value"], rows, wrap_cols=(1,)))
    if result.pose_errors:
        n_views = len(result.views)
        rows = []
        for key, value in result.pose_errors.items():
            name, what = _POSE_ERRORS.get(str(key), (str(key), ""))
            rows.append(
                [
                    escape(name),
                    fmt(value, 4),
                    escape(what) + f' <span class="note">(<code>{escape(str(key))}</code>'
                    " in result.json)</span>",
                ]
            )
        parts.append(_table(["pose error", "value", "what it compares"], rows, (1,), None, (2,)))
        parts.append(
            f'<p class="note">Over the {n_views} captured views; the reference view (the model\'s '
            "frame) anchors the prediction and counts with error 0.</p>"
        )
    else:
        parts.append(_absent("No pose errors were measured (they need two or more views)."))
    parts.append("</section>")
    return "".join(parts)


_OVERHEADS = ("sim_truth", OTHER)

#: What some stage names mean, for the timings tables (both pages).
STAGE_NOTES = {
    "sim_truth": "the simulator's true visible fraction of each view (no part of the method)",
    OTHER: "time in no named stage (bookkeeping between the stages)",
    "backends": "building the backends (their libraries load on first use)",
}


def timings_table(
    timings_ms: Mapping[str, float],
    total_label: str = "total",
    notes: Mapping[str, str] = STAGE_NOTES,
) -> str:
    """The stages (exclusive ms, ``other`` last) and their total, with each stage's share.

    ``timings_ms`` follows :mod:`graspview.timing`: stages + ``other`` = ``total``.
    """
    stages, total = stage_items({k: v for k, v in timings_ms.items() if k != "scene_generation"})
    # Overheads that are no part of the method go last, beside the untimed remainder.
    stages.sort(key=lambda item: item[0] in _OVERHEADS)
    if total is None:
        total = sum(v for _, v in stages)
        total_label = f"{total_label} (sum of the stages; no total was recorded)"
    rows = []
    for name, ms in stages:
        note = notes.get(name, "")
        label = escape(name) + (f' <span class="note">{escape(note)}</span>' if note else "")
        share = f"{100.0 * ms / total:.1f}" if total > 0 else ""
        rows.append([label, f"{ms:.1f}", share])
    rows.append([escape(total_label), f"{total:.1f}", "100.0" if total > 0 else ""])
    return _table(["stage", "ms", "% of total"], rows, (1, 2), {len(rows) - 1: "total"})


def _timings(result: EpisodeResult) -> str:
    parts = ['<section id="timings"><h2>Timings</h2>']
    if not result.timings_ms:
        parts.append(_absent("No timings were recorded."))
    else:
        total = result.timings_ms.get(TOTAL)
        parts.append(
            '<p class="note">Wall time of each stage of the episode, exclusive of the stages run '
            "inside it: the stages add up to the episode's total"
            + (f" ({_seconds(total)}, as on the terminal and in result.json)" if total else "")
            + ".</p>"
        )
        parts.append(timings_table(result.timings_ms, "episode total"))
    generation = result.scene_generation_s
    after = "Writing result.json and this page comes after the episode and is not in its total."
    if generation is not None:
        parts.append(
            f'<p class="note">Before the episode: scene generation {generation:.2f} s '
            f"(simulator only; not in the episode's total). {after}</p>"
        )
    else:
        parts.append(f'<p class="note">{after}</p>')
    parts.append("</section>")
    return "".join(parts)


# --------------------------------------------------------------------------------------------
# Public API


def render_report(result: EpisodeResult, artifacts: EpisodeArtifacts | None = None) -> str:
    """The report page as one HTML string (see the module docstring for its sections)."""
    art = artifacts if artifacts is not None else EpisodeArtifacts()
    status = _status(result)
    title = f"GraspView episode: {status} - {result.query}"
    body = "".join(
        [
            f'<h1>GraspView episode</h1><p class="note">{escape(result.mode)} mode, query '
            f"&ldquo;{escape(result.query)}&rdquo;</p>",
            _summary(result),
            _initial_view(art),
            _nbv(result, art),
            _views(result, art),
            _cloud(art),
            _grasp(result, art),
            _attempts(result),
            _scale(result),
            _timings(result),
        ]
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{escape(title)}</title><style>{REPORT_CSS}</style></head><body>{body}</body></html>\n"
    )


def write_report(result: EpisodeResult, artifacts: EpisodeArtifacts | None, out_dir: Path) -> Path:
    """Write ``out_dir/report.html`` (creating ``out_dir``) and return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(render_report(result, artifacts), encoding="utf-8")
    return path
