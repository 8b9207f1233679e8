"""Quality of the ``mvs`` geometry: against the simulator's true depth (issue 10's figures), and
against the depth of a folder of real posed views (``--data``, see :func:`mvs_quality_folder`).

Simulation protocol:

For each seeded scene (target ``TARGETS[i % 8]``, no occlusion, 0.5 m, camera rendered at the
requested size) the simulated arm captures the initial view, moves the wrist by the pipeline's
default stereo baseline (camera x, else -x, y, -y) and captures the partner view; ``mvs`` then
reconstructs the pair at the images' own resolution. On the reference view's *target* pixels (true
segmentation, valid true depth):

- completeness: the share of target pixels with confident depth (confidence > 0);
- median relative depth error ``|z - z_true| / z_true`` over the confident target pixels, and the
  share of them off by more than 5% (outliers: confident garbage);
- wall time of the two-view reconstruction (median of ``repeats`` calls after one warm-up call,
  which loads the numba cache).

Bars (issue 10): median relative error <= 3%, completeness >= 80%, two views at 320x240 in <= 2 s.
The same scenes are also built untextured (``build_world(textured=False)``) to show the failure:
stereo has nothing to match on plain surfaces.
"""

from __future__ import annotations

import statistics
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

BAR_MEDIAN_REL_ERROR = 0.03
BAR_COMPLETENESS = 0.80
BAR_WALL_S = 2.0
OUTLIER_REL = 0.05


def _stereo_pair(robot: Any, baseline_m: float) -> tuple[Any, Any]:
    from graspview.geometry.se3 import make_pose

    first = robot.capture()
    T0 = first.T_base_cam
    for axis in ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0)):
        T = T0 @ make_pose(np.eye(3), baseline_m * np.asarray(axis))
        if robot.check_camera_pose(T).ok and robot.move_camera_to(T).ok:
            return first, robot.capture()
    raise RuntimeError("no feasible stereo partner pose")


def measure_scene(
    index: int, width: int, height: int, textured: bool, repeats: int = 3
) -> dict[str, Any]:
    """One scene's figures (see the module docstring)."""
    from graspview.perception.base import ReconstructionHints
    from graspview.perception.mvs import MVSConfig, MVSGeometry
    from graspview.pipeline import PipelineConfig
    from graspview.sim.objects import TARGETS
    from graspview.sim.scene import make_scene
    from graspview.sim.world import CameraConfig

    target = TARGETS[index % len(TARGETS)]
    scene = make_scene(
        target, "none", 0.5, index, camera=CameraConfig(width=width, height=height),
        textured=textured,
    )  # fmt: skip
    baseline = PipelineConfig().perception.stereo_baseline_m
    first, second = _stereo_pair(scene.robot, baseline)
    images = [first.rgb, second.rgb]
    hints = ReconstructionHints(
        K=np.stack([first.K, second.K]), T_base_cam=np.stack([first.T_base_cam, second.T_base_cam])
    )
    geometry = MVSGeometry(MVSConfig(grid_width=width), cache_size=0)
    result = geometry.stereo(images, hints)  # warm-up: numba cache load, allocations
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = geometry.stereo(images, hints)
        walls.append(time.perf_counter() - t0)
    recon = result.reconstruction
    truth = first.truth
    target_id = truth.object_names.index(scene.target)
    z_true = np.asarray(truth.depth, dtype=np.float64)
    on_target = (np.asarray(truth.segmentation) == target_id) & (z_true > 0)
    if recon.grid_hw != z_true.shape:
        raise RuntimeError(f"grid {recon.grid_hw} differs from the image {z_true.shape}")
    z = recon.depth[0].astype(np.float64)
    confident = recon.confidence[0] > 0
    used = on_target & confident
    rel = np.abs(z[used] - z_true[used]) / z_true[used]
    n_target = int(on_target.sum())
    return {
        "scene": index,
        "target": target,
        "textured": textured,
        "status": result.status.value,
        "target_pixels": n_target,
        "completeness": float(used.sum() / n_target) if n_target else 0.0,
        "median_rel_error": float(np.median(rel)) if rel.size else None,
        "outlier_fraction": float(np.mean(rel > OUTLIER_REL)) if rel.size else None,
        "wall_s": float(statistics.median(walls)),
        "disparities": result.views[0].disparities,
    }


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def med(key: str) -> float | None:
        values = [r[key] for r in rows if r[key] is not None]
        return float(statistics.median(values)) if values else None

    error, complete, wall = med("median_rel_error"), med("completeness"), med("wall_s")
    return {
        "scenes": len(rows),
        "median_rel_error": error,
        "completeness": complete,
        "outlier_fraction": med("outlier_fraction"),
        "wall_s": wall,
        "statuses": {s: sum(r["status"] == s for r in rows) for s in {r["status"] for r in rows}},
        "bars": {
            "median_rel_error<=3%": error is not None and error <= BAR_MEDIAN_REL_ERROR,
            "completeness>=80%": complete is not None and complete >= BAR_COMPLETENESS,
            "wall<=2s": wall is not None and wall <= BAR_WALL_S,
        },
    }


def mvs_quality(scenes: int, width: int, height: int) -> dict[str, Any]:
    """Figures over ``scenes`` textured scenes and the same scenes untextured (medians)."""
    if scenes < 1:
        raise ValueError(f"scenes must be >= 1, got {scenes}")
    if width < 16 or height < 16:
        raise ValueError(f"image size must be at least 16x16, got {width}x{height}")
    out: dict[str, Any] = {"width": width, "height": height}
    for textured in (True, False):
        rows = [measure_scene(i, width, height, textured) for i in range(scenes)]
        out["textured" if textured else "untextured"] = {**_summary(rows), "rows": rows}
    return out


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def mvs_quality_command(scenes: int, width: int, height: int, json_out: bool) -> int:
    """CLI body of ``graspview bench mvs-quality``: print the figures (table or JSON)."""
    import json
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    result = mvs_quality(scenes, width, height)
    if json_out:
        print(json.dumps(result, indent=1))
        return 0
    print(f"mvs, two views at {width}x{height}, medians over {scenes} scenes (no occlusion)")
    print(f"{'':<11}{'rel. error':>11}{'complete':>10}{'outliers':>10}{'wall s':>8}  bars met")
    for name in ("textured", "untextured"):
        s = result[name]
        bars = ", ".join(k for k, ok in s["bars"].items() if ok) or "none"
        print(
            f"{name:<11}{_fmt(s['median_rel_error'], '>11.2%')}{_fmt(s['completeness'], '>10.1%')}"
            f"{_fmt(s['outlier_fraction'], '>10.1%')}{_fmt(s['wall_s'], '>8.2f')}  {bars}"
        )
    print("per scene (textured): " + "; ".join(
        f"{r['target']} {_fmt(r['median_rel_error'], '.2%')} / {_fmt(r['completeness'], '.0%')}"
        for r in result["textured"]["rows"]
    ))  # fmt: skip
    return 0


# ------------------------------------------------------------------------------------------------
# Real posed views: a folder in the layout of graspview.capture.posed_folder, against its depth.

#: Relative depth error above which a confident pixel counts as an outlier (confident garbage).
FOLDER_OUTLIER_REL = OUTLIER_REL


def depth_errors(recon: Any, view: int, depth_ref_m: Any) -> Any:
    """Signed relative depth errors ``(z - z_ref) / z_ref`` of view ``view`` of a reconstruction
    against a reference depth image of the input size (metres, 0 = none).

    Every valid reference pixel is compared with the confident grid pixel it falls in (nearest
    grid pixel centre): a sparse reference (a sensor's dot pattern) keeps its own sampling.
    """
    H, W = recon.input_hw
    h, w = recon.grid_hw
    ref = np.asarray(depth_ref_m, dtype=np.float64)
    rows, cols = np.nonzero(np.isfinite(ref) & (ref > 0))
    gr = np.clip(np.rint((rows + 0.5) * h / H - 0.5).astype(np.int64), 0, h - 1)
    gc = np.clip(np.rint((cols + 0.5) * w / W - 0.5).astype(np.int64), 0, w - 1)
    confident = recon.confidence[view][gr, gc] > 0
    z = recon.depth[view][gr, gc][confident].astype(np.float64)
    z_ref = ref[rows[confident], cols[confident]]
    return (z - z_ref) / z_ref


#: Largest registration offset (input pixels, each axis) searched between a reference depth and
#: its image; the fewest sparse points the search needs; offsets within ``REGISTRATION_TIE`` of the
#: best score count as tied; above ``REGISTRATION_MAX_DIFF`` at the best offset the points and the
#: reference disagree by more than a sensor's noise (apc16-shelf-dev: views agree to 0.5-0.7 %),
#: in depth scale, not in registration.
REGISTRATION_SEARCH_PX = 8
REGISTRATION_MIN_POINTS = 50
REGISTRATION_TIE = 0.05
REGISTRATION_MAX_DIFF = 0.01


@dataclass(frozen=True)
class RegistrationCheck:
    """A reference depth checked against sparse image depths: ``shift_px`` (du, dv), the offset
    at which they agree best (``None`` when none can be given, ``note`` says why), ``points`` that
    decided it and their median relative difference there."""

    shift_px: tuple[int, int] | None
    points: int
    median_rel_diff: float
    note: str = ""


def shifted_reference(depth_ref_m: Any, shift_px: tuple[int, int]) -> Any:
    """The reference depth moved by ``shift_px = (du, dv)``: the value for image pixel ``(u, v)``
    is the reference's at ``(u + du, v + dv)`` (0 where that falls outside)."""
    ref = np.asarray(depth_ref_m, dtype=np.float64)
    du, dv = (int(x) for x in shift_px)
    H, W = ref.shape
    out = np.zeros_like(ref)
    out[max(0, -dv) : min(H, H - dv), max(0, -du) : min(W, W - du)] = ref[
        max(0, dv) : min(H, H + dv), max(0, du) : min(W, W + du)
    ]
    return out


def _registration_scores(
    obs: Any, ref: Any, search_px: int
) -> dict[tuple[int, int], tuple[float, int]]:
    """Median relative difference of the points against the reference, and how many points had
    reference depth, at every offset searched."""
    H, W = ref.shape
    u0, v0 = np.rint(obs[:, 0]).astype(np.int64), np.rint(obs[:, 1]).astype(np.int64)
    scores: dict[tuple[int, int], tuple[float, int]] = {}
    for dv in range(-search_px, search_px + 1):
        for du in range(-search_px, search_px + 1):
            window = np.stack([
                ref[np.clip(v0 + dv + a, 0, H - 1), np.clip(u0 + du + b, 0, W - 1)]
                for a in (-1, 0, 1) for b in (-1, 0, 1)
            ])  # fmt: skip
            window[window <= 0] = np.nan
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # an all-empty window: NaN
                z_ref = np.nanmedian(window, axis=0)
            ok = np.isfinite(z_ref)
            if ok.sum() >= REGISTRATION_MIN_POINTS:
                score = float(np.median(np.abs(obs[ok, 2] / z_ref[ok] - 1.0)))
                scores[(du, dv)] = (score, int(ok.sum()))
    return scores


def reference_registration(
    observed: Any, depth_ref_m: Any, search_px: int = REGISTRATION_SEARCH_PX
) -> RegistrationCheck | None:
    """The integer offset ``(du, dv)`` (input pixels) at which a reference depth best agrees
    with sparse depths measured from the images (``None`` below ``REGISTRATION_MIN_POINTS``).

    ``observed`` (N, 3): u, v and camera z of the pose refinement's feature points in this view
    (:attr:`~graspview.perception.pose_refinement.PoseRefinement.observed_depths`): their
    pixels are exactly where the image shows them, and the dense stereo being measured plays no
    part. A sensor's depth registered to the colour camera can sit a few pixels off it (a
    registration or timing error); on a surface slanted across the image that reads as a depth
    error of the slant times the offset, of either sign, which no RGB method can remove. The
    offset minimises the median relative difference, each point against the median of the
    reference's valid pixels in the 3x3 window at its shifted position; of the offsets within
    ``REGISTRATION_TIE`` of the best, the smallest is taken (a few hundred points pin an offset
    along a direction only where surfaces slant along it: the rest is no evidence of a shift).
    No offset is given when the best lies on the search's border or the points still differ
    from the reference by more than ``REGISTRATION_MAX_DIFF`` there: then the two differ in
    depth scale (the sparse points share the stereo's scale), which no offset explains.
    """
    ref = np.asarray(depth_ref_m, dtype=np.float64)
    obs = np.asarray(observed, dtype=np.float64).reshape(-1, 3)
    if len(obs) < REGISTRATION_MIN_POINTS:
        return None
    scores = _registration_scores(obs, ref, search_px)
    if not scores:
        return None
    best = min(score for score, _ in scores.values())
    tied = [k for k, (score, _) in scores.items() if score <= (1.0 + REGISTRATION_TIE) * best]
    shift = min(tied, key=lambda k: (k[0] ** 2 + k[1] ** 2, k))
    score, points = scores[shift]
    if best > REGISTRATION_MAX_DIFF:
        note = (f"the image points differ from the reference by {100 * best:.1f} % at every "
                f"offset: a depth scale difference, not a registration")  # fmt: skip
        return RegistrationCheck(None, points, score, note)
    if max(abs(shift[0]), abs(shift[1])) >= search_px:
        return RegistrationCheck(None, points, score, f"best offset beyond {search_px} px")
    return RegistrationCheck(shift, points, score)


def _view_picture(image: Any, depth_ref: Any, recon: Any, view: int) -> Any:
    """RGB | reference depth | mvs depth | signed relative error, one PNG-ready uint8 image."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import colormaps

    H, W = recon.input_hw
    h, w = recon.grid_hw
    rows = np.minimum(((np.arange(H) + 0.5) * h / H).astype(int), h - 1)
    cols = np.minimum(((np.arange(W) + 0.5) * w / W).astype(int), w - 1)
    z = recon.depth[view][rows][:, cols].astype(np.float64)
    z[recon.confidence[view][rows][:, cols] <= 0] = 0.0
    ref = np.zeros((H, W)) if depth_ref is None else np.asarray(depth_ref, dtype=np.float64)
    valid = np.concatenate([z[z > 0], ref[ref > 0]])
    lo, hi = np.percentile(valid, [2, 98]) if valid.size else (0.0, 1.0)
    turbo, coolwarm = colormaps["turbo"], colormaps["coolwarm"]

    def paint(values: Any, mask: Any, cmap: Any, vmin: float, vmax: float) -> Any:
        t = np.clip((values - vmin) / max(vmax - vmin, 1e-9), 0.0, 1.0)
        rgb = (cmap(t)[..., :3] * 255).astype(np.uint8)
        rgb[~mask] = 255
        return rgb

    err = np.zeros((H, W))
    both = (z > 0) & (ref > 0)
    err[both] = (z[both] - ref[both]) / ref[both]
    panels = [
        np.asarray(image, dtype=np.uint8),
        paint(ref, ref > 0, turbo, lo, hi),
        paint(z, z > 0, turbo, lo, hi),
        paint(err, both, coolwarm, -FOLDER_OUTLIER_REL, FOLDER_OUTLIER_REL),
    ]
    gap = np.full((H, 6, 3), 255, np.uint8)
    return np.concatenate([p for panel in panels for p in (panel, gap)][:-1], axis=1)


def mvs_quality_folder(
    root: Any,
    *,
    depth_scale: float = 1000.0,
    out: Any = None,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``mvs`` on every view of a posed folder, against the folder's depth (see the module
    docstring of :mod:`graspview.capture.posed_folder` for the layout).

    Per view: status, neighbours, median / 90th-percentile / signed median relative depth error
    over the confident pixels that have reference depth, the share of them off by more than 5%,
    completeness (share of confident grid pixels) overall and on each object mask, and time (one
    reconstruction of all views, after a warm-up on two, divided by the view count). ``out``: a
    folder for ``report.html``, ``results.json`` and one picture per view.
    """
    from graspview.capture.posed_folder import PosedFolderError, load_posed_folder, require_baseline

    folder = load_posed_folder(root, depth_scale=depth_scale, min_views=2)
    require_baseline(folder)
    if not folder.has_depth:
        raise PosedFolderError(
            folder.root / "depth", "has no depth image: the errors need a reference depth"
        )
    geometry, result, wall = reconstruct_folder(folder, overrides)
    recon = result.reconstruction
    rows: list[dict[str, Any]] = []
    pictures: list[Any] = []
    for s in range(len(folder.views)):
        rows.append(_folder_view_row(folder, s, result, wall))
        if out is not None:
            pictures.append(_view_picture(folder.images[s], folder.depth[s], recon, s))
    payload = {
        "data": str(folder.root),
        "geometry": "mvs",
        "config": repr(geometry.config),
        "grid_hw": list(recon.grid_hw),
        "summary": _folder_summary(folder, rows, result, wall),
        "rows": rows,
    }
    if out is not None:
        payload["report"] = _write_folder_outputs(out, payload, rows, pictures)
    return payload


def reconstruct_folder(folder: Any, overrides: dict[str, Any] | None) -> tuple[Any, Any, float]:
    """``mvs`` on all the folder's views after a warm-up on two: (geometry, result, wall s)."""
    import time

    from graspview.perception.base import ReconstructionHints
    from graspview.perception.mvs import make_mvs_geometry

    S = len(folder.images)
    K = np.tile(folder.K, (S, 1, 1))
    warm = make_mvs_geometry(**(overrides or {}))
    warm.stereo(
        list(folder.images[:2]), ReconstructionHints(K=K[:2], T_base_cam=folder.T_base_cam[:2])
    )
    geometry = make_mvs_geometry(**(overrides or {}))
    t0 = time.perf_counter()
    result = geometry.stereo(
        list(folder.images), ReconstructionHints(K=K, T_base_cam=folder.T_base_cam)
    )
    return geometry, result, time.perf_counter() - t0


def _folder_view_row(folder: Any, s: int, result: Any, wall: float) -> dict[str, Any]:
    """View ``s``'s row: its status, neighbours, depth errors and completeness (per object too)."""
    S = len(folder.images)
    recon = result.reconstruction
    ids = [v.id for v in folder.views]
    view = folder.views[s]
    report = result.views[s]
    row: dict[str, Any] = {
        "view": view.id,
        "status": report.status.value,
        "detail": report.detail,
        "neighbours": [ids[n] for n in report.neighbours],
        "has_parallax": bool(report.neighbours),
        "depth_range_m": [round(float(x), 4) for x in report.depth_range_m],
        "completeness": float((recon.confidence[s] > 0).mean()),
        "objects": {},
        "wall_s": wall / S,
    }
    ref = folder.depth[s]
    if ref is not None:
        err = depth_errors(recon, s, ref)
        a = np.abs(err)
        row.update(
            compared_px=int(err.size),
            median_rel_error=float(np.median(a)) if a.size else None,
            p90_rel_error=float(np.quantile(a, 0.9)) if a.size else None,
            signed_median_rel_error=float(np.median(err)) if a.size else None,
            outlier_fraction=float(np.mean(a > FOLDER_OUTLIER_REL)) if a.size else None,
        )
        row.update(_registration_entry(result.refinement, s, ref, recon))
    for name, masks in folder.masks.items():
        mask = masks[s]
        if mask is None or not mask.any():
            continue
        grid = recon.mask_to_grid(mask)
        entry: dict[str, Any] = {"completeness": float((recon.confidence[s][grid] > 0).mean())}
        if ref is not None:
            err = depth_errors(recon, s, np.where(mask, ref, 0.0))
            entry["median_rel_error"] = float(np.median(np.abs(err))) if err.size else None
        row["objects"][name] = entry
    return row


def _registration_entry(refinement: Any, s: int, ref: Any, recon: Any) -> dict[str, Any]:
    """The reference's registration offset against the sparse image points of view ``s`` and
    the depth errors with the reference moved by it (a diagnostic beside the raw figures)."""
    entry: dict[str, Any] = {"reference_shift_px": None, "median_rel_error_at_shift": None,
                             "signed_median_rel_error_at_shift": None}  # fmt: skip
    observed = None if refinement is None else refinement.observed_depths
    if observed is None or not len(observed):
        return entry
    check = reference_registration(observed[observed[:, 0] == s, 1:], ref)
    if check is None:
        return entry
    entry.update(
        registration_points=check.points,
        registration_median_rel_diff=check.median_rel_diff,
        registration_note=check.note,
    )
    if check.shift_px is None:
        return entry
    err = depth_errors(recon, s, shifted_reference(ref, check.shift_px))
    if err.size:
        entry.update(
            reference_shift_px=list(check.shift_px),
            median_rel_error_at_shift=float(np.median(np.abs(err))),
            signed_median_rel_error_at_shift=float(np.median(err)),
        )
    return entry


def _folder_summary(
    folder: Any, rows: list[dict[str, Any]], result: Any, wall: float
) -> dict[str, Any]:
    """The folder's summary over the views with parallax and reference depth."""
    S = len(folder.images)
    used = [r for r in rows if r["has_parallax"] and r.get("median_rel_error") is not None]
    at_shift = [r["median_rel_error_at_shift"] for r in used
                if r.get("median_rel_error_at_shift") is not None]  # fmt: skip
    return {
        "views": S,
        "views_with_parallax": len(used),
        "worst_median_rel_error": max((r["median_rel_error"] for r in used), default=None),
        "median_of_median_rel_errors": (
            float(np.median([r["median_rel_error"] for r in used])) if used else None
        ),
        "worst_median_rel_error_at_shift": max(at_shift, default=None),
        "min_completeness": {
            name: min(
                (r["objects"][name]["completeness"] for r in used if name in r["objects"]),
                default=None,
            )
            for name in folder.objects
        },
        "wall_s_per_view": wall / S,
        "pose_refinement": None if result.refinement is None else result.refinement.reason,
    }


def _write_folder_outputs(
    out: Any, payload: dict[str, Any], rows: list[dict[str, Any]], pictures: list[Any]
) -> str:
    """Write ``results.json``, one picture per view and ``report.html``; returns the report's
    path."""
    import json
    from pathlib import Path

    from PIL import Image

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(payload, indent=1))
    names = []
    for row, picture in zip(rows, pictures):
        name = f"view-{row['view']}.png"
        Image.fromarray(picture).save(out_dir / name)
        names.append(name)
    (out_dir / "report.html").write_text(_folder_report(payload, names))
    return str(out_dir / "report.html")


def _pct(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f} %"


def _folder_table(payload: dict[str, Any]) -> list[list[str]]:
    objects = sorted({o for r in payload["rows"] for o in r["objects"]})
    rows = []
    for r in payload["rows"]:
        rows.append(
            [
                r["view"],
                r["status"],
                " ".join(r["neighbours"]) or "-",
                _pct(r.get("median_rel_error")),
                _pct(r.get("p90_rel_error"), 1),
                _pct(r.get("signed_median_rel_error")),
                _pct(r.get("outlier_fraction"), 1),
                _shift(r.get("reference_shift_px")),
                _pct(r.get("median_rel_error_at_shift")),
                _pct(r["completeness"], 0),
                *(_pct(r["objects"].get(o, {}).get("completeness"), 0) for o in objects),
                f"{r['wall_s']:.2f}",
            ]
        )
    return rows


def _folder_header(payload: dict[str, Any]) -> list[str]:
    objects = sorted({o for r in payload["rows"] for o in r["objects"]})
    return ["view", "status", "neighbours", "median err", "p90 err", "bias", ">5 %", "ref shift",
            "err at shift", "complete", *(f"complete {o}" for o in objects),
            "s/view"]  # fmt: skip


def _shift(shift: Any) -> str:
    return "-" if shift is None else f"{shift[0]:+d},{shift[1]:+d} px"


def _folder_report(payload: dict[str, Any], pictures: list[str]) -> str:
    from html import escape

    from graspview.report.html import REPORT_CSS

    s = payload["summary"]
    header = "".join(f"<th>{escape(h)}</th>" for h in _folder_header(payload))
    body = "".join(
        "<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>"
        for row in _folder_table(payload)
    )
    figures = "".join(
        f'<figure><img src="{escape(name)}" width="100%" alt="view {escape(r["view"])}">'
        f"<figcaption>{escape(r['view'])}: RGB | reference depth | mvs depth (confident) | "
        f"signed relative error, -5 % (blue) to +5 % (red)</figcaption></figure>"
        for name, r in zip(pictures, payload["rows"])
    )
    completeness = ", ".join(f"{escape(o)} {_pct(v, 0)}" for o, v in s["min_completeness"].items())
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>mvs quality: "
        f"{escape(payload['data'])}</title><style>{REPORT_CSS}</style></head><body>"
        f"<h1>mvs quality on real posed views</h1><p class='note'>{escape(payload['data'])}; "
        f"geometry mvs (posed stereo from RGB), against the folder's depth; grid "
        f"{payload['grid_hw'][1]}x{payload['grid_hw'][0]}</p>"
        f"<h2>Summary</h2><p>{s['views_with_parallax']} of {s['views']} views have a neighbour "
        f"with measurable parallax; worst per-view median relative error "
        f"{_pct(s['worst_median_rel_error'])}, median of them "
        f"{_pct(s['median_of_median_rel_errors'])}; lowest completeness: {completeness}; "
        f"{s['wall_s_per_view']:.2f} s per view.</p><p class='note'>Pose refinement: "
        f"{escape(str(s['pose_refinement']))}</p><h2>Views</h2><table><tr>{header}</tr>{body}"
        f"</table><p class='note'>bias: signed median (mvs minus reference); &gt;5 %: share of "
        f"compared confident pixels off by more than 5 %; ref shift: the offset (du, dv) at "
        f"which the reference depth best agrees with the pose refinement's sparse image points "
        f"(a registration error of the reference; the dense stereo plays no part in it); err at "
        f"shift: the median error against the reference moved by it (a diagnostic: the figures "
        f"are the raw ones); completeness: share of the view's "
        f"(or the object's) grid pixels with confident depth.</p><h2>Pictures</h2>"
        f"<div>{figures}</div><h2>Configuration</h2><p class='note'>"
        f"{escape(payload['config'])}</p></body></html>"
    )


def mvs_quality_folder_command(data: Any, depth_scale: float, out: Any, json_out: bool) -> int:
    """CLI body of ``graspview bench mvs-quality --data DIR``: 0 when it ran, 2 for bad input."""
    import json
    import sys

    from graspview.capture.io import CaptureInputError

    try:
        payload = mvs_quality_folder(data, depth_scale=depth_scale, out=out)
    except CaptureInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if json_out:
        print(json.dumps(payload, indent=1))
        return 0
    header = _folder_header(payload)
    table = [header, *_folder_table(payload)]
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    print(f"mvs on {payload['data']} ({payload['summary']['views']} views), against its depth")
    for row in table:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths)))
    s = payload["summary"]
    print(
        f"worst median error {_pct(s['worst_median_rel_error'])} over "
        f"{s['views_with_parallax']} views with parallax; lowest completeness "
        + ", ".join(f"{o} {_pct(v, 0)}" for o, v in s["min_completeness"].items())
        + f"; {s['wall_s_per_view']:.2f} s per view"
    )
    if s.get("worst_median_rel_error_at_shift") is not None:
        print(
            f"against the reference moved by its registration offset (ref shift): worst median "
            f"error {_pct(s['worst_median_rel_error_at_shift'])}"
        )
    print(f"pose refinement: {s['pose_refinement']}")
    if "report" in payload:
        print(f"wrote {payload['report']}")
    return 0
