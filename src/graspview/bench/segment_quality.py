"""Quality of the CPU promptable segmenters: IoU / precision / recall against reference masks,
from a box prompt and from a point prompt, on real views (``--data``) and in simulation.

Prompts are made from the reference mask, as a user or a detector would give them: the box is the
mask's tight bounding box; the point is the mask pixel farthest from its boundary (the middle of
the object, always on it). A view whose reference mask is empty is skipped, and said so.

Segmenters compared (every CPU segmenter that needs no weights): ``grabcut`` as it is now, and
``grabcut`` with the cues of issue 21 turned off (``depth_seeds=False, tight_box=False``: the
segmenter before it), each from RGB and, where the data has depth, from RGB-D.

Real data: a posed folder (:mod:`graspview.capture.posed_folder`) with reference masks from one of
three places: the folder's ``masks/`` (a probability map is read as the object where it reaches
half its range), a polygons file (``--reference FILE``, format in ``data/annotations/README.md``),
or label images (``labels/<id>*.png`` with ``--label NAME=VALUE``). Each reference is also compared
with itself grown and shrunk by 2 px (``ref_iou_2px``): the floor below which IoU differences are
annotation noise.

Posed inputs (real folders with poses, ``--posed``): the views of one object are also segmented
together. ``rgb+mvs``: each view is cut with the depth that the ``mvs`` backend reconstructs from
the folder's images and poses alone (no sensor; the confident pixels, as the pipeline passes them);
``posed-rgb``: those cuts, then each view cut again under the vote of the other views' masks
(:mod:`graspview.perception.view_consistency`); ``posed-rgbd``: the same vote with the sensor's
depth. Every view's prompt is made from its own reference mask, as for the single views. The
``mvs`` reconstruction's time is reported once, beside the table, not in the per-view time.

Simulation protocol: seeded scenes (target ``TARGETS[i % 8]``, no occlusion, 0.5 m, seed ``i``)
captured by the simulated wrist camera at 640x480; the reference is the simulator's segmentation
of the target (an oracle mask, exact); RGB-D uses the true depth.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: (label, GrabCutConfig overrides) of the segmenters compared; "plain" is GrabCut without the
#: depth seeds and the tight-box prior (the segmenter before they were added).
VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("grabcut", {}),
    ("grabcut (plain)", {"depth_seeds": False, "tight_box": False}),
)


@dataclass(frozen=True)
class Case:
    """One view and object to segment: the image, its depth (or None) and the reference mask."""

    view: str
    obj: str
    image: NDArray[np.uint8]
    depth: NDArray[np.float32] | None
    reference: NDArray[np.bool_]


def box_prompt(mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The mask's tight box ``[x0, y0, x1, y1]`` (x1, y1 exclusive)."""
    rows, cols = np.nonzero(mask)
    return np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], dtype=np.float64)


def point_prompt(mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The mask pixel farthest from its boundary, ``[u, v]``."""
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return np.array([float(u), float(v)])


def reference_prompt(reference: NDArray[np.bool_], kind: str) -> Any:
    """The prompt a bench gives for ``reference``: its tight box (``"box"``) or its innermost
    pixel as a foreground point (``"point"``)."""
    from graspview.perception.base import Prompts

    if kind == "box":
        return Prompts(boxes=box_prompt(reference)[None])
    return Prompts(points=point_prompt(reference)[None], point_labels=np.ones(1, np.int64))


def scores(mask: NDArray[np.bool_], reference: NDArray[np.bool_]) -> dict[str, float]:
    inter = float(np.logical_and(mask, reference).sum())
    union = float(np.logical_or(mask, reference).sum())
    return {
        "iou": inter / union if union else 0.0,
        "precision": inter / float(mask.sum()) if mask.any() else 0.0,
        "recall": inter / float(reference.sum()) if reference.any() else 0.0,
    }


def reference_noise(reference: NDArray[np.bool_], px: int = 2) -> float:
    """IoU of the reference grown by ``px`` with the reference shrunk by ``px``: how much a
    boundary error of that size costs on this object's shape."""
    from scipy import ndimage

    grown = ndimage.binary_dilation(reference, iterations=px)
    shrunk = ndimage.binary_erosion(reference, iterations=px)
    return scores(shrunk, grown)["iou"]


def measure(cases: Sequence[Case], variants: Sequence[tuple[str, dict[str, Any]]] = VARIANTS):
    """Rows of figures: one per case, segmenter, input (rgb / rgbd) and prompt (box / point)."""
    from graspview.errors import GraspViewError
    from graspview.perception.grabcut import GrabCutSegmenter

    rows: list[dict[str, Any]] = []
    for label, overrides in variants:
        seg = GrabCutSegmenter(**overrides)
        for case in cases:
            inputs = [("rgb", None)] + ([("rgbd", case.depth)] if case.depth is not None else [])
            prompts = {kind: reference_prompt(case.reference, kind) for kind in ("box", "point")}
            for input_name, depth in inputs:
                for prompt_name, prompt in prompts.items():
                    row: dict[str, Any] = {
                        "view": case.view,
                        "object": case.obj,
                        "segmenter": label,
                        "input": input_name,
                        "prompt": prompt_name,
                        "ref_iou_2px": reference_noise(case.reference),
                    }
                    t0 = time.perf_counter()
                    try:
                        mask = seg.segment(case.image, prompt, depth=depth).mask
                        row.update(scores(mask, case.reference), status="ok")
                    except GraspViewError as exc:
                        row.update(iou=0.0, precision=0.0, recall=0.0, status=f"refused: {exc}")
                    row["wall_s"] = time.perf_counter() - t0
                    rows.append(row)
    return rows


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and worst IoU (and mean precision / recall, median time) per segmenter, input,
    prompt and object."""
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["segmenter"], r["input"], r["prompt"], r["object"]), []).append(r)
    out = []
    for (seg, inp, prompt, obj), rs in groups.items():
        out.append(
            {
                "segmenter": seg,
                "input": inp,
                "prompt": prompt,
                "object": obj,
                "views": len(rs),
                "mean_iou": float(np.mean([r["iou"] for r in rs])),
                "min_iou": float(np.min([r["iou"] for r in rs])),
                "mean_precision": float(np.mean([r["precision"] for r in rs])),
                "mean_recall": float(np.mean([r["recall"] for r in rs])),
                "refused": sum(r["status"] != "ok" for r in rs),
                "median_wall_s": float(statistics.median(r["wall_s"] for r in rs)),
                "mean_ref_iou_2px": float(np.mean([r["ref_iou_2px"] for r in rs])),
            }
        )
    return out


# ------------------------------------------------------------------------------------------------
# References on real data


def load_polygons(path: Path | str, hw: tuple[int, int]) -> dict[str, dict[str, NDArray[np.bool_]]]:
    """Masks by view id, then object, from a ``graspview reference polygons 1`` file."""
    import json

    import cv2

    from graspview.capture.io import CaptureInputError

    path = Path(path)
    try:
        data = json.loads(path.read_text())
        views = data["views"]
        out: dict[str, dict[str, NDArray[np.bool_]]] = {}
        for view, objects in views.items():
            for obj, polygons in objects.items():
                mask = np.zeros(hw, np.uint8)
                cv2.fillPoly(mask, [np.asarray(p, dtype=np.int32) for p in polygons], 1)
                out.setdefault(str(view), {})[str(obj)] = mask.astype(bool)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise CaptureInputError(path, f"is not a reference polygons file ({exc})") from exc
    return out


def load_label_masks(
    root: Path, view_ids: Sequence[str], labels: dict[str, int], hw: tuple[int, int]
) -> dict[str, dict[str, NDArray[np.bool_]]]:
    """Masks from label images ``labels/<id>*.png`` (pixel value = object, by ``labels``)."""
    from graspview.capture.io import CaptureInputError, load_mask

    out: dict[str, dict[str, NDArray[np.bool_]]] = {}
    folder = root / "labels"
    if not folder.is_dir():
        raise CaptureInputError(folder, "missing: --label needs a labels/ folder of label images")
    for view in view_ids:
        files = sorted(folder.glob(f"{view}.*"))
        if not files:
            continue
        import cv2

        image = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape[:2] != hw:
            # load_mask names the file and the problem.
            load_mask(files[0], hw, what="label image")
            continue
        out[view] = {name: np.asarray(image == value) for name, value in labels.items()}
    return out


def folder_cases(
    root: Path | str,
    *,
    reference: Path | str | None = None,
    labels: dict[str, int] | None = None,
    depth_scale: float = 1000.0,
) -> tuple[list[Case], list[str]]:
    """The cases of a posed folder and the notes on what was skipped."""
    from graspview.capture.posed_folder import PosedFolderError, load_posed_folder

    folder = load_posed_folder(root, depth_scale=depth_scale)
    ids = [v.id for v in folder.views]
    if reference is not None:
        refs = load_polygons(reference, folder.hw)
        source = str(reference)
    elif labels:
        refs = load_label_masks(folder.root, ids, labels, folder.hw)
        source = f"{folder.root / 'labels'} ({', '.join(f'{k}={v}' for k, v in labels.items())})"
    else:
        refs = {
            view: {o: m[s] for o, m in folder.masks.items() if m[s] is not None}
            for s, view in enumerate(ids)
        }
        source = f"{folder.root / 'masks'}"
    cases, notes = [], [f"reference masks: {source}"]
    for s, view in enumerate(ids):
        for obj, mask in sorted(refs.get(view, {}).items()):
            if mask is None:
                continue
            if not mask.any():
                notes.append(f"{view} {obj}: reference mask empty, view skipped")
                continue
            cases.append(Case(view, obj, folder.images[s], folder.depth[s], np.asarray(mask)))
    if not cases:
        raise PosedFolderError(folder.root, f"has no non-empty reference mask ({source})")
    return cases, notes


@dataclass(frozen=True, eq=False)
class PosedViews:
    """A posed folder's geometry for the posed inputs: view ids in order, images, intrinsics and
    poses, the sensor depth per view (None where absent) and the ``mvs`` depth per view (metres at
    input resolution, 0 where not confident), with the reconstruction's wall time."""

    ids: tuple[str, ...]
    images: tuple[NDArray[np.uint8], ...]
    K: NDArray[np.float64]
    T_base_cam: NDArray[np.float64]
    sensor_depth: tuple[NDArray[np.float32] | None, ...]
    mvs_depth: tuple[NDArray[np.float32], ...]
    mvs_wall_s: float


def posed_views(root: Path | str, depth_scale: float = 1000.0) -> PosedViews:
    """Load a posed folder and reconstruct it with ``mvs`` (the ``mvs-quality`` bench's run)."""
    from graspview.bench.mvs_quality import reconstruct_folder
    from graspview.capture.posed_folder import load_posed_folder, require_baseline
    from graspview.capture.result import CaptureGraspConfig
    from graspview.perception.base import confident_pixels

    folder = load_posed_folder(root, depth_scale=depth_scale, min_views=2)
    require_baseline(folder)
    _, result, wall = reconstruct_folder(folder, None)
    recon = result.reconstruction
    min_conf = CaptureGraspConfig().min_relative_confidence
    mvs_depth = []
    for s in range(len(folder.views)):
        grid = recon.depth[s].astype(np.float32)
        grid[~confident_pixels(recon.confidence[s], min_conf)] = 0.0
        mvs_depth.append(np.asarray(recon.sample_to_input(grid, fill=0.0), dtype=np.float32))
    return PosedViews(
        ids=tuple(v.id for v in folder.views),
        images=folder.images,
        K=folder.K,
        T_base_cam=folder.T_base_cam,
        sensor_depth=folder.depth,
        mvs_depth=tuple(mvs_depth),
        mvs_wall_s=wall,
    )


def _posed_first_cuts(
    seg: Any, posed: PosedViews, refs: dict[str, Any], prompts: list[Any], depths: Sequence[Any]
) -> tuple[list[Any], list[str], list[float]]:
    """Each view's own cut (None and the reason where refused) and its time."""
    from graspview.errors import GraspViewError

    masks: list[Any] = []
    status: list[str] = []
    walls: list[float] = []
    for s, view in enumerate(posed.ids):
        t0 = time.perf_counter()
        mask, note = None, "no reference mask"
        if view in refs:
            try:
                mask, note = seg.segment(posed.images[s], prompts[s], depth=depths[s]).mask, "ok"
            except GraspViewError as exc:
                note = f"refused: {exc}"
        masks.append(mask)
        status.append(note)
        walls.append(time.perf_counter() - t0)
    return masks, status, walls


def measure_posed(cases: Sequence[Case], posed: PosedViews) -> list[dict[str, Any]]:
    """Rows of the posed inputs (see the module docstring) for ``grabcut``, box and point."""
    from graspview.perception.grabcut import GrabCutSegmenter
    from graspview.perception.view_consistency import refine_views

    seg = GrabCutSegmenter()
    inputs: list[tuple[str, Sequence[Any], bool]] = [
        ("rgb+mvs", posed.mvs_depth, False),
        ("posed-rgb", posed.mvs_depth, True),
    ]
    if all(d is not None for d in posed.sensor_depth):
        inputs.append(("posed-rgbd", posed.sensor_depth, True))
    rows: list[dict[str, Any]] = []
    for obj in sorted({c.obj for c in cases}):
        refs = {c.view: c.reference for c in cases if c.obj == obj}
        for prompt_name in ("box", "point"):
            prompts: list[Any] = [
                None if view not in refs else reference_prompt(refs[view], prompt_name)
                for view in posed.ids
            ]
            first_cuts: dict[int, tuple[list[Any], list[str], list[float]]] = {}
            for input_name, depths, vote in inputs:
                if id(depths) not in first_cuts:  # rgb+mvs and posed-rgb share the first cuts
                    first_cuts[id(depths)] = _posed_first_cuts(seg, posed, refs, prompts, depths)
                masks, status, walls = first_cuts[id(depths)]
                if vote:
                    t0 = time.perf_counter()
                    masks = refine_views(
                        seg, posed.images, prompts, depths, masks, posed.K, posed.T_base_cam
                    )
                    share = (time.perf_counter() - t0) / len(posed.ids)
                    walls = [w + share for w in walls]
                for s, view in enumerate(posed.ids):
                    if view not in refs:
                        continue
                    row: dict[str, Any] = {
                        "view": view,
                        "object": obj,
                        "segmenter": "grabcut",
                        "input": input_name,
                        "prompt": prompt_name,
                        "ref_iou_2px": reference_noise(refs[view]),
                        "status": status[s],
                        "wall_s": walls[s],
                    }
                    if masks[s] is None:
                        row.update(iou=0.0, precision=0.0, recall=0.0)
                    else:
                        row.update(scores(masks[s], refs[view]))
                    rows.append(row)
    return rows


def sim_cases(scenes: int) -> list[Case]:
    """The simulation protocol's cases (see the module docstring)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from graspview.sim.objects import TARGETS
    from graspview.sim.scene import make_scene
    from graspview.sim.world import CameraConfig

    cases = []
    for i in range(scenes):
        target = TARGETS[i % len(TARGETS)]
        scene = make_scene(target, "none", 0.5, i, camera=CameraConfig(width=640, height=480))
        obs = scene.robot.capture()
        truth = obs.truth
        target_id = truth.object_names.index(scene.target)
        mask = np.asarray(truth.segmentation) == target_id
        if not mask.any():
            continue
        depth = np.asarray(truth.depth, dtype=np.float32)
        cases.append(Case(f"scene-{i}", target, obs.rgb, depth, mask))
    return cases


# ------------------------------------------------------------------------------------------------
# CLI body


def _table(summary: Sequence[dict[str, Any]]) -> list[str]:
    header = (
        f"{'segmenter':<22}{'input':<11}{'prompt':<7}{'object':<28}{'views':>6}{'IoU mean':>10}"
        f"{'min':>6}{'prec':>6}{'recall':>7}{'refused':>8}{'s/view':>8}{'ref±2px':>9}"
    )
    lines = [header]
    for s in sorted(summary, key=lambda r: (r["object"], r["prompt"], r["input"], r["segmenter"])):
        lines.append(
            f"{s['segmenter']:<22}{s['input']:<11}{s['prompt']:<7}{s['object'][:27]:<28}"
            f"{s['views']:>6}{s['mean_iou']:>10.3f}{s['min_iou']:>6.2f}{s['mean_precision']:>6.2f}"
            f"{s['mean_recall']:>7.2f}{s['refused']:>8}{s['median_wall_s']:>8.2f}"
            f"{s['mean_ref_iou_2px']:>9.2f}"
        )
    return lines


def _posed_rows(
    data: Path, depth_scale: float, cases: Sequence[Case], notes: list[str]
) -> list[dict[str, Any]]:
    """The posed inputs' rows, with a note on the reconstruction (or on why they were skipped)."""
    from graspview.errors import GraspViewError

    try:
        views = posed_views(data, depth_scale)
    except GraspViewError as exc:  # a folder without two posed views, a failed reconstruction
        notes.append(f"posed inputs skipped: {exc}")
        return []
    notes.append(
        f"posed inputs: mvs reconstruction of the {len(views.ids)} views took "
        f"{views.mvs_wall_s:.1f} s ({views.mvs_wall_s / len(views.ids):.1f} s per view), "
        "not counted in s/view"
    )
    return measure_posed(cases, views)


def segment_quality_command(
    data: Path | None,
    *,
    reference: Path | None = None,
    labels: Sequence[str] = (),
    scenes: int = 8,
    depth_scale: float = 1000.0,
    json_out: bool = False,
    out: Path | None = None,
    posed: bool = True,
) -> int:
    """``graspview bench segment-quality``: 0 when it ran, 2 for bad input. ``posed``: with
    ``data``, also the posed inputs (an ``mvs`` reconstruction of the folder first)."""
    import json
    import os
    import sys

    from graspview.capture.io import CaptureInputError

    try:
        label_map = {}
        for item in labels:
            name, sep, value = item.partition("=")
            if not sep or not name or not value.strip().isdigit():
                raise ValueError(f"--label needs NAME=VALUE (an integer pixel value), got {item!r}")
            label_map[name] = int(value)
        if data is not None:
            cases, notes = folder_cases(
                data, reference=reference, labels=label_map, depth_scale=depth_scale
            )
            where = str(data)
        else:
            if scenes < 1:
                raise ValueError(f"--scenes must be >= 1, got {scenes}")
            cases, notes = sim_cases(scenes), ["reference masks: the simulator's (oracle)"]
            where = f"simulation, {scenes} seeded scenes (target i % 8, no occlusion, 0.5 m)"
    except (CaptureInputError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows = measure(cases)
    if data is not None and posed:
        rows += _posed_rows(data, depth_scale, cases, notes)
    summary = summarise(rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    payload = {
        "data": where,
        "notes": notes,
        "load_average_1min": load,
        "summary": summary,
        "rows": rows,
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps(payload, indent=1))
    if json_out:
        print(json.dumps(payload, indent=1))
        return 0
    print(f"segmenters on {where}: {len(cases)} view/object cases")
    for note in notes:
        print(f"  {note}")
    print("\n".join(_table(summary)))
    print(
        f"load average {load:.1f} while timing (s/view: median wall time per segment call); "
        "ref±2px: IoU of the reference grown vs shrunk by 2 px (annotation-noise floor)"
    )
    return 0
