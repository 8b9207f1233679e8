"""Grasps on a user's own capture (one RGB-D frame, or posed RGB views): the library procedure
behind ``graspview grasp``, callable without the command line.

Two paths, as in the paper:

- **RGB-D** (``--depth``): the paper's RGB-D single-view baseline on real data. Depth -> camera
  frame cloud (inside the workspace mask), the user's prompt -> target mask, the object extraction
  chain (support plane fitted on the whole scene cloud, points above it, voxel, statistical and
  radius outliers, DBSCAN largest cluster), a grasp planner from the registry (``antipodal`` by
  default; ``graspnet`` where installed) and a final collision check of every grasp against the
  full-density scene cloud.
- **RGB-only** (several ``--rgb`` with ``--poses``): a reconstruction backend from the registry
  (``--geometry``, VGGT semantics: the first image is the model frame), metric scale from the poses
  (:func:`graspview.geometry.motion_scale.fit_scale`, the paper's online metric alignment) unless
  the backend is metric, the target segmented in the reference (first) view from the prompt and
  in every other view from that mask carried there through the poses and the reconstruction's depth
  (:mod:`graspview.perception.prompt_transfer`; ``segment_views="reference"``: the reference view
  only), the masks voted over in the fusion, then the same extraction, planning and collision
  check.

Grasps are planned in the reference camera's OpenCV frame (``images[0]``) and written as GraspNet
``GraspGroup`` rows (see :mod:`graspview.grasping.base`), and in the robot base frame when a pose is
known. Without a pose, "up" (for the support plane and the planner's gravity) is the normal of the
dominant plane facing the camera: the table.

:func:`grasp_from_capture` is the library call (returns a frozen
:class:`~graspview.capture.result.CaptureGraspResult`); :func:`write_outputs` writes a result's
``grasps.json``, ``grasps_cam.npy``, ``mask.png`` and ``report.html``. The command around them
(argument checks, messages, exit code) is :func:`graspview.commands.grasp.grasp_command`, one
layer up: nothing here prints or imports it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.capture.io import Capture, CaptureInputError
from graspview.capture.result import (
    CaptureGraspConfig,
    CaptureGraspResult,
    EmptyTargetError,
    NoGrounderError,
    PromptError,
    ReconstructionError,
    ViewSegmentation,
)
from graspview.hardware.gripper import SupportPlane, support_band
from graspview.timing import StageTimer

__all__ = [
    "GRASP_COLUMNS",
    "GRASP_OUTPUTS",
    "grasp_from_capture",
    "grasps_json",
    "make_prompts",
    "write_outputs",
]

#: Column order of a GraspNet GraspGroup row, as written in grasps.json.
GRASP_COLUMNS: tuple[str, ...] = (
    "score",
    "width",
    "height",
    "depth",
    "R00", "R01", "R02", "R10", "R11", "R12", "R20", "R21", "R22",
    "tx", "ty", "tz",
    "object_id",
)  # fmt: skip

#: Everything :func:`write_outputs` writes into ``--out`` (one run's set).
GRASP_OUTPUTS: tuple[str, ...] = ("grasps.json", "grasps_cam.npy", "mask.png", "report.html")

# ------------------------------------------------------------------------------------------------
# Prompts and backends


def make_prompts(
    image_path: Path,
    hw: tuple[int, int],
    prompt_box: Sequence[float] | None = None,
    prompt_point: Sequence[float] | None = None,
) -> Any:
    """User prompts for the reference image, checked against its size (``hw`` = (H, W)).

    A box must lie inside the image (``0 <= x0 < x1 <= W``, ``0 <= y0 < y1 <= H``) and a point
    inside it too; otherwise :class:`PromptError` names the image and its size.
    """
    from graspview.perception.base import Prompts

    H, W = hw
    boxes = np.zeros((0, 4))
    points = np.zeros((0, 2))
    if prompt_box is not None:
        b = np.asarray(prompt_box, dtype=np.float64).reshape(-1)
        if b.size != 4 or not np.all(np.isfinite(b)):
            raise PromptError(image_path, f"--prompt-box needs four numbers x0 y0 x1 y1, got {b}")
        x0, y0, x1, y1 = b
        if not (x1 > x0 and y1 > y0):
            raise PromptError(
                image_path, f"--prompt-box {b.tolist()} is empty: it needs x1 > x0 and y1 > y0"
            )
        if x0 < 0 or y0 < 0 or x1 > W or y1 > H:
            raise PromptError(
                image_path,
                f"--prompt-box {b.tolist()} lies (partly) outside the {W}x{H} image "
                f"(x in [0, {W}], y in [0, {H}])",
            )
        boxes = b[None]
    if prompt_point is not None:
        p = np.asarray(prompt_point, dtype=np.float64).reshape(-1)
        if p.size != 2 or not np.all(np.isfinite(p)):
            raise PromptError(image_path, f"--prompt-point needs two numbers u v, got {p}")
        if not (0 <= p[0] <= W - 1 and 0 <= p[1] <= H - 1):
            raise PromptError(
                image_path, f"--prompt-point {p.tolist()} lies outside the {W}x{H} image"
            )
        points = p[None]
    return Prompts(
        boxes=boxes,
        points=points,
        point_labels=np.ones(len(points), dtype=np.int64),
        scores=np.ones(len(boxes)),
        source="user",
    )


def _build(stage: str, name: str, options: dict[str, Any]) -> tuple[Any, str]:
    """Build a registry backend; returns ``(backend, label)``."""
    from graspview import registry

    spec = registry.spec(stage, name)
    return registry.build(stage, name, **options), spec.label


def _backend(stage: str, chosen: str | Any, opts: dict[str, dict[str, Any]]) -> tuple[Any, str]:
    """A registry backend by name (with ``opts[stage]``), or an already-built one as it is."""
    if isinstance(chosen, str):
        return _build(stage, chosen, opts.get(stage, {}))
    return chosen, str(getattr(chosen, "name", type(chosen).__name__))


def _ground(
    image: NDArray[np.uint8],
    image_path: Path,
    query: str,
    grounder: str | Any | None,
    options: dict[str, Any],
) -> tuple[Any, str]:
    """Prompts for a text query from a grounding backend (a registry name or a built one), or
    :class:`NoGrounderError` saying what to install or pass instead."""
    from graspview import registry
    from graspview.errors import MissingExtraError
    from graspview.perception.base import TargetNotFound

    if grounder is None:
        real = [n for n in registry.names("grounding") if n != "oracle"]
        raise NoGrounderError(
            image_path,
            f"--query {query!r} needs a grounding backend and none was chosen; the "
            f"grounding backends ({', '.join(real)}) need model weights: install "
            "`pip install 'graspview[models]'` (or '[vlm]') and pass the backend and its "
            "local weights (--grounder NAME --grounder-model PATH), or give a --prompt-box "
            "x0 y0 x1 y1 or --prompt-point u v instead (they need no model)",
        )
    try:
        backend, label = _backend("grounding", grounder, {"grounding": options})
    except (MissingExtraError, TypeError, ValueError, OSError) as exc:
        raise NoGrounderError(
            image_path,
            f"--query {query!r}: the grounding backend {grounder!r} is not usable here "
            f"({exc}); give a --prompt-box or --prompt-point instead",
        ) from exc
    try:
        return backend.ground(image, query), label
    except TargetNotFound as exc:
        raise EmptyTargetError(image_path, str(exc)) from exc


def _segment(segmenter: Any, image: NDArray[np.uint8], prompts: Any, depth: Any) -> Any:
    if depth is not None and getattr(segmenter, "accepts_depth", False):
        return segmenter.segment(image, prompts, depth=depth)
    return segmenter.segment(image, prompts)


# ------------------------------------------------------------------------------------------------
# Geometry


@dataclass(frozen=True)
class _SceneCloud:
    """The scene cloud in the reference camera frame (metres) and what came with it.

    ``target``: which points are the target's; ``scale`` / ``scale_source`` / ``residual_m``: metres
    per model unit, where it came from and the camera-motion residual (posed views only);
    ``source_path``: the file the extraction's errors name; ``notes``: what the cloud left out;
    ``views``: the other views' segmentation records (posed views only).
    """

    points_cam: NDArray[np.float64]
    colors: NDArray[np.uint8]
    target: NDArray[np.bool_]
    scale: float
    scale_source: str
    source_path: Path
    residual_m: float | None = None
    notes: tuple[str, ...] = ()
    views: tuple[ViewSegmentation, ...] = ()


@dataclass(frozen=True)
class _Extracted:
    """The target as the extraction kept it: indices into the scene cloud, the support's up
    direction in the camera frame and its source, notes and the support plane (camera frame)."""

    indices: NDArray[np.int64]
    up_cam: NDArray[np.float64]
    up_source: str
    notes: tuple[str, ...]
    support: SupportPlane | None


def _extract(
    points_cam: NDArray[np.float64],
    target: NDArray[np.bool_],
    T_base_cam: NDArray[np.float64] | None,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    source_path: Path,
) -> _Extracted:
    """The target's points, the up direction and the support plane in the camera frame (see
    :func:`graspview.pointcloud.extract_target`)."""
    from graspview.pointcloud.extract import ExtractionConfig, extract_target

    notes: list[str] = []
    if T_base_cam is not None:
        up_hint = T_base_cam[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    else:
        up_hint = np.array([0.0, 0.0, -1.0])  # towards the camera
    excfg = ExtractionConfig(
        workspace_radius=None,
        plane_distance=cfg.plane_distance,
        plane_iterations=cfg.plane_iterations,
        plane_min_inlier_fraction=cfg.plane_min_inlier_fraction,
        seed=cfg.seed,
    )
    with timer("extraction"):
        ex = extract_target(
            points_cam,
            target,
            excfg,
            up=up_hint,
            # With a pose the table is level: within 25 deg of base up.
            max_tilt_deg=25.0 if T_base_cam is not None else cfg.plane_max_tilt_deg,
        )
    support = None
    if ex.support is not None:
        plane = ex.support
        if T_base_cam is not None:
            up_cam, up_source = up_hint, "pose"
        else:
            up_cam, up_source = np.asarray(plane.normal, dtype=np.float64), "table plane"
        support = SupportPlane.from_plane(
            plane.normal, plane.offset, support_band(plane.signed_distance)
        )
    else:
        if T_base_cam is None:
            raise EmptyTargetError(
                source_path,
                "no support plane (table) was found in the scene cloud, and without --poses the "
                "up direction is unknown: pass --poses with T_base_cam",
            )
        notes.append("no support plane found: the target's masked points were used as they are")
        up_cam, up_source = up_hint, "pose"
    if ex.above < cfg.min_object_points:
        raise EmptyTargetError(
            source_path,
            f"only {ex.above} target points lie above the support plane (need "
            f"{cfg.min_object_points}): the mask covers the table or the object is too flat/small",
        )
    kept = ex.indices
    if kept.size < cfg.min_object_points:
        raise EmptyTargetError(
            source_path,
            f"object extraction kept {kept.size} of {ex.above} target points (need "
            f"{cfg.min_object_points})",
        )
    return _Extracted(kept, up_cam / np.linalg.norm(up_cam), up_source, tuple(notes), support)


def _rgbd_cloud(capture: Capture, mask: NDArray[np.bool_], cfg: CaptureGraspConfig) -> _SceneCloud:
    """The depth image's cloud (valid depth inside the workspace mask) and its target labels."""
    from graspview.pointcloud.unproject import depth_to_points

    depth = capture.depth
    assert depth is not None
    valid = np.isfinite(depth) & (depth > 0)
    if capture.workspace is not None:
        valid &= capture.workspace
    on_target = mask & valid
    if on_target.sum() < cfg.min_object_points:
        frac = float(on_target.sum()) / max(1, int(mask.sum()))
        where = "" if capture.workspace is None else " inside the workspace mask"
        raise EmptyTargetError(
            capture.depth_path,
            f"only {int(on_target.sum())} px ({frac:.0%}) of the {int(mask.sum())} px target mask "
            f"have valid depth{where} (need {cfg.min_object_points}): too close, transparent, "
            "out of range or outside the workspace",
        )
    points = depth_to_points(depth, capture.K, valid)
    source_path = capture.depth_path or capture.image_paths[0]
    return _SceneCloud(points, capture.images[0][valid], mask[valid], 1.0, "depth", source_path)


def _rgb_cloud(
    capture: Capture,
    mask: NDArray[np.bool_],
    reconstructor: Any,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    segmenter: Any = None,
    label: str = "",
) -> _SceneCloud:
    """Fused cloud of every view in the reference camera frame (metres), target labels, scale,
    notes and the other views' segmentation records.

    The same scale and fusion as the episode (:func:`graspview.alignment.scale_for_reconstruction`,
    :func:`graspview.alignment.view_fusion.fuse_scene`). With ``cfg.segment_views == "all"`` the
    other views are segmented by ``segmenter`` from prompts carried from the reference mask
    (:func:`_segment_other_views`) and the fusion votes the label over every view with a mask;
    otherwise only the reference view is segmented and the other views' points join the target
    where the fused surface's vote says so. The workspace mask (drawn on the reference image)
    clips the reference view's points only. Too few fused target points: :class:`EmptyTargetError`.
    """
    from graspview.geometry.se3 import inv_pose, transform_points

    assert capture.T_base_cam is not None
    recon = _reconstruct(capture, reconstructor, timer)
    scale = _metric_scale(capture, recon, timer)
    mask_grid = recon.mask_to_grid(mask)
    assert mask_grid is not None
    workspace_grid = recon.mask_to_grid(capture.workspace)
    masks_grid, records = _view_masks(
        capture, recon, scale.scale, mask_grid, segmenter, cfg, timer, label
    )
    fused = _fuse(capture, recon, scale.scale, masks_grid, workspace_grid, cfg, timer)
    notes = list(scale.notes)
    notes += [
        f"view {r.view} ({capture.image_paths[r.view]}) left out: {r.note}"
        for r in fused.views
        if r.flagged
    ]
    points_cam = transform_points(inv_pose(capture.T_base_cam[0]), fused.points_base)
    notes += [
        f"view {r.view} ({r.image}) not segmented: {r.note}" for r in records if not r.segmented
    ]
    image_path = capture.image_paths[0]
    if int(fused.target.sum()) < cfg.min_object_points:
        raise EmptyTargetError(
            image_path,
            f"only {int(fused.target.sum())} reconstructed points fall inside the target mask",
        )
    return _SceneCloud(
        points_cam,
        fused.colors,
        fused.target,
        scale.scale,
        scale.source,
        image_path,
        residual_m=scale.residual_m,
        notes=tuple(notes),
        views=tuple(records),
    )


def _reconstruct(capture: Capture, reconstructor: Any, timer: StageTimer) -> Any:
    """The geometry backend's reconstruction of every view (the poses as hints); a backend that
    cannot reconstruct them is a :class:`ReconstructionError` naming the reference image."""
    from graspview.perception.base import (
        ModelOutputError,
        ReconstructionFailedError,
        ReconstructionHints,
    )

    assert capture.T_base_cam is not None
    S = len(capture.images)
    hints = ReconstructionHints(K=np.tile(capture.K, (S, 1, 1)), T_base_cam=capture.T_base_cam)
    with timer("reconstruction"):
        try:
            recon = reconstructor.reconstruct(list(capture.images), hints).validate()
        except (ReconstructionFailedError, ModelOutputError) as exc:
            raise ReconstructionError(
                capture.image_paths[0],
                f"the geometry backend {getattr(reconstructor, 'name', '')!r} could not "
                f"reconstruct the {S} views: {exc}",
            ) from exc
    return recon


@dataclass(frozen=True)
class _Scale:
    """Metres per model unit, where it came from (``poses`` or the model's own), the reconstructed
    camera motion's RMS residual against the poses (``None``: not fitted) and notes."""

    scale: float
    source: str
    residual_m: float | None
    notes: tuple[str, ...]


def _metric_scale(capture: Capture, recon: Any, timer: StageTimer) -> _Scale:
    """The reconstruction's metric scale from the poses (unless the model is metric), and a note
    when the reconstructed camera motion disagrees with them."""
    from graspview.alignment import ScaleError, scale_for_reconstruction
    from graspview.geometry.motion_scale import fit_scale

    assert capture.T_base_cam is not None
    notes: list[str] = []
    residual = None
    with timer("scale"):
        try:
            scale, source = scale_for_reconstruction(
                capture.T_base_cam, recon.T_cam_model, is_metric=recon.is_metric, source="motion"
            )
        except ScaleError as exc:
            raise CaptureInputError(
                capture.poses_path,
                f"the poses cannot give the reconstruction a metric scale: {exc} (the views "
                "must be taken from different positions, and a metric backend's frames must "
                "agree with the poses)",
            ) from exc
        if source == "motion":
            source = "poses"
            residual = float(fit_scale(capture.T_base_cam, recon.T_cam_model).residual_rms_m)
            if residual > 0.02:
                notes.append(
                    f"the reconstructed camera motion disagrees with the poses by "
                    f"{residual * 100:.1f} cm RMS after scaling: check the poses' order and frame"
                )
    return _Scale(scale, source, residual, tuple(notes))


def _view_masks(
    capture: Capture,
    recon: Any,
    scale: float,
    mask_grid: NDArray[np.bool_],
    segmenter: Any,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    label: str,
) -> tuple[list[NDArray[np.bool_] | None], list[ViewSegmentation]]:
    """Each view's target mask on the model grid (``None``: not segmented) and the other views'
    segmentation records; the other views are segmented only with ``cfg.segment_views == "all"``."""
    S = len(capture.images)
    masks_grid: list[NDArray[np.bool_] | None] = [mask_grid] + [None] * (S - 1)
    records: list[ViewSegmentation] = []
    if cfg.segment_views == "all" and S > 1 and segmenter is not None:
        with timer("view_segmentation"):
            records = _segment_other_views(capture, recon, scale, mask_grid, segmenter, cfg, label)
        for r in records:
            if r.mask is not None:
                masks_grid[r.view] = recon.mask_to_grid(r.mask.mask)
    return masks_grid, records


def _fuse(
    capture: Capture,
    recon: Any,
    scale: float,
    masks_grid: list[NDArray[np.bool_] | None],
    workspace_grid: NDArray[np.bool_] | None,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
) -> Any:
    """The views fused into one cloud in the base frame, the target voted over ``masks_grid``;
    the workspace mask (on the model grid) drops the reference view's points outside it."""
    from graspview.alignment.view_fusion import fuse_scene
    from graspview.pointcloud.fusion import FusionError

    assert capture.T_base_cam is not None
    S = len(capture.images)

    def outside_workspace(s: int, points: NDArray[np.float64]) -> NDArray[np.bool_]:
        if s > 0 or workspace_grid is None:
            return np.zeros(points.shape[:-1], bool)
        return ~workspace_grid

    with timer("fusion"):
        try:
            fused = fuse_scene(
                recon,
                scale,
                capture.T_base_cam,
                list(capture.images),
                masks_grid,
                mode=cfg.fusion,
                refine=cfg.fusion_refine,
                min_relative_confidence=cfg.min_relative_confidence,
                drop=outside_workspace,
            )
        except FusionError as exc:
            raise ReconstructionError(
                capture.image_paths[0], f"the {S} views could not be fused: {exc}"
            ) from exc
    return fused


def _segment_other_views(
    capture: Capture,
    recon: Any,
    scale: float,
    mask_grid: NDArray[np.bool_],
    segmenter: Any,
    cfg: CaptureGraspConfig,
    label: str,
) -> list[ViewSegmentation]:
    """Segment views ``1..S-1`` from the reference target carried there by the geometry
    (:mod:`graspview.perception.prompt_transfer`), with the reconstruction's metric depth where
    ``cfg.segment_views_depth`` asks for it and the segmenter takes depth. A view the target is
    not visible in, whose segmentation fails with a typed error, or whose mask holds too few of
    the target's projections, gets no mask and a note: one view that cannot be segmented never
    fails the capture. A malformed mask (:class:`MaskOutputError`) is such a failure too here:
    the reference view's mask, checked before, is what the capture stands on."""
    from graspview.perception.prompt_transfer import transfer_prompts

    assert capture.T_base_cam is not None
    transferred = transfer_prompts(
        recon,
        scale,
        capture.T_base_cam,
        mask_grid,
        min_relative_confidence=cfg.min_relative_confidence,
        config=cfg.prompt_transfer,
        label=label,
    )
    takes_depth = cfg.segment_views_depth and bool(getattr(segmenter, "accepts_depth", False))
    return [
        _segment_transferred(t, capture, recon, scale, segmenter, cfg, takes_depth)
        for t in transferred
    ]


def _segment_transferred(
    t: Any,
    capture: Capture,
    recon: Any,
    scale: float,
    segmenter: Any,
    cfg: CaptureGraspConfig,
    takes_depth: bool,
) -> ViewSegmentation:
    """One other view segmented from its transferred prompt ``t``, or the note why it got no mask
    (see :func:`_segment_other_views`)."""
    from graspview.perception.base import (
        EmptyMaskError,
        InvalidPromptError,
        MaskOutputError,
        check_mask,
        confident_pixels,
    )
    from graspview.perception.prompt_transfer import mask_agreement

    tcfg = cfg.prompt_transfer
    s, image = t.view, capture.images[t.view]
    name = str(capture.image_paths[s])
    if t.prompts is None:
        return ViewSegmentation(s, name, "none", None, visible_points=0, note=t.note)
    x0, y0, x1, y1 = (float(v) for v in t.prompts.boxes[0])
    record = ViewSegmentation(
        s, name, "transferred", None, box=(x0, y0, x1, y1), visible_points=t.n_visible
    )
    depth = None
    if takes_depth:
        grid_depth = recon.depth[s].astype(np.float64) * scale
        grid_depth[~confident_pixels(recon.confidence[s], cfg.min_relative_confidence)] = 0.0
        depth = recon.sample_to_input(grid_depth, fill=0.0)
    try:
        mask = _segment(segmenter, image, t.prompts, depth)
        check_mask(mask, image.shape[:2], getattr(segmenter, "name", ""))
    except (EmptyMaskError, InvalidPromptError, MaskOutputError) as exc:
        return replace(record, note=f"segmentation failed: {exc}")
    agreement = mask_agreement(mask.mask, t.uv)
    if mask.area == 0 or agreement < tcfg.min_agreement:
        note = (
            f"mask left out: it holds {agreement:.0%} of the target's projections (need "
            f"{tcfg.min_agreement:.0%}); it is of something else"
        )
        return replace(record, agreement=agreement, note=note)
    return replace(record, mask=mask, agreement=agreement)


def _footprint_m(
    object_points: NDArray[np.float64], up_cam: NDArray[np.float64]
) -> tuple[float, float]:
    """Narrow and wide side (metres) of the smallest rectangle around the object's points seen
    along ``up`` (its footprint on the support, as far as the views show it)."""
    import cv2

    if len(object_points) < 3:
        return 0.0, 0.0
    up = up_cam / np.linalg.norm(up_cam)
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    flat = np.stack([object_points @ a, object_points @ np.cross(up, a)], axis=1)
    (_, _), (w, h), _ = cv2.minAreaRect(flat.astype(np.float32))
    narrow, wide = sorted((float(w), float(h)))
    return narrow, wide


def _width_reason(footprint: tuple[float, float], planner: Any) -> tuple[str, bool]:
    """What the object's footprint says about the gripper's opening: ``(text, refuse)``.

    An object standing on a support is closed on across its footprint, and the seen points are a
    lower bound of it: wider than the opening in every direction means no grasp exists (refuse
    before planning); wider in one direction says why a planner that then finds nothing had only
    the other, partly unseen, direction to close across.
    """
    from graspview.hardware.gripper import ROBOTIQ_2F85

    geometry = getattr(planner, "geometry", None)
    opening = float(getattr(geometry, "max_width", ROBOTIQ_2F85.max_width))
    narrow, wide = footprint
    size = f"{1000 * narrow:.0f} x {1000 * wide:.0f} mm"
    if narrow > opening:
        return (
            f"too_wide: the object's footprint is {size} (from the points seen of it), wider in "
            f"every direction than the gripper's {1000 * opening:.0f} mm opening",
            True,
        )
    if wide > opening:
        return (
            f"the object is {1000 * wide:.0f} mm across, wider than the gripper's "
            f"{1000 * opening:.0f} mm opening; the views show {1000 * narrow:.0f} mm of it the "
            "other way (its far side may be unseen)",
            False,
        )
    return "", False


def _final_collision_check(
    grasps: Any,
    scene_points_cam: NDArray[np.float64],
    cfg: CaptureGraspConfig,
    support: SupportPlane | None,
) -> NDArray[np.bool_]:
    """Which grasps put the open gripper (or its straight approach) around scene points (or under
    the support plane), checked at full cloud density (planners check a downsampled cloud)."""
    from graspview.grasping.postprocess import grasp_to_tcp
    from graspview.hardware.gripper import gripper_collisions

    if len(grasps) == 0:
        return np.zeros(0, bool)
    centre = grasps.translations.mean(axis=0)
    spread = float(np.max(np.linalg.norm(grasps.translations - centre, axis=1)))
    # Only points within reach of some gripper box can collide: crop for speed.
    reach = spread + 0.45 + cfg.collision_sweep_m
    near = np.sum((scene_points_cam - centre) ** 2, axis=1) <= reach**2
    obstacles = scene_points_cam[near]
    T_cam_tcp = grasp_to_tcp(grasps.poses, grasps.depths)
    if support is not None:
        obstacles = support.obstacles(obstacles)
    colliding = gripper_collisions(
        T_cam_tcp,
        obstacles,
        sweep=cfg.collision_sweep_m,
        margin=cfg.collision_margin_m,
        min_points=cfg.collision_min_points,
    )
    if support is not None:
        colliding |= support.below(T_cam_tcp, sweep=cfg.collision_sweep_m)
    return colliding


# ------------------------------------------------------------------------------------------------
# The library call


def grasp_from_capture(
    capture: Capture,
    *,
    prompt_box: Sequence[float] | None = None,
    prompt_point: Sequence[float] | None = None,
    query: str | None = None,
    segmenter: str | Any = "grabcut",
    planner: str | Any = "antipodal",
    geometry: str | Any = "mvs",
    grounder: str | Any | None = None,
    backend_options: dict[str, dict[str, Any]] | None = None,
    config: CaptureGraspConfig | None = None,
) -> CaptureGraspResult:
    """Plan grasps on the prompted object of a loaded capture (see the module docstring).

    ``segmenter``/``planner``/``geometry``/``grounder`` are registry names or already-built
    backends; ``backend_options[stage]`` are passed to the registry factories. Raises
    :class:`CaptureInputError` subclasses for bad input (naming the file); an empty grasp set is
    a result with a ``reason``, not an error.
    """
    cfg = config or CaptureGraspConfig()
    opts = backend_options or {}
    timer = StageTimer()  # stages + other = total, as an episode's (graspview.timing)
    mode = "rgbd" if capture.depth is not None else "rgb"
    _check_request(capture, mode, prompt_box, prompt_point, query)
    # 0. Every backend first: a bad name or a missing extra fails before any work.
    built = _build_backends(mode, segmenter, planner, geometry, opts, timer)
    backends = dict(built.labels)
    # Posed views: do the poses belong to the images (order, inversion)? Backend-independent.
    pose_notes = _check_pose_assignment(capture, timer) if mode == "rgb" else []
    # 1. Prompts.
    prompts, backends["grounding"] = _prompts(
        capture, query, prompt_box, prompt_point, grounder, opts.get("grounding", {}), timer
    )
    # 2. Target mask.
    mask = _target_mask(capture, built.segmenter, prompts, backends["segmentation"], timer)
    # 3. Clouds in the reference camera frame.
    if mode == "rgbd":
        backends["geometry"] = "depth image"
        with timer("cloud"):
            cloud = _rgbd_cloud(capture, mask.mask, cfg)
    else:
        mask_in = mask.mask if capture.workspace is None else mask.mask & capture.workspace
        cloud = _rgb_cloud(
            capture, mask_in, built.reconstructor, cfg, timer, built.segmenter, prompts.label
        )
    T_base_cam0 = None if capture.T_base_cam is None else capture.T_base_cam[0]
    target = _extract(cloud.points_cam, cloud.target, T_base_cam0, cfg, timer, cloud.source_path)
    object_points = cloud.points_cam[target.indices]
    # 4. Grasps.
    grasps = _plan_grasps(
        object_points, cloud.points_cam, target, built.planner, backends["planner"], cfg, timer
    )
    grasps_base = None
    if T_base_cam0 is not None:
        grasps_base = grasps.grasps_cam.transformed(T_base_cam0, frame="base")
    timer.stop()
    notes = (*capture.notes, *pose_notes, *cloud.notes, *target.notes)
    return _result(
        capture, mode, prompts, mask, backends, cloud, target, object_points, grasps, grasps_base,
        notes, timer,
    )  # fmt: skip


def _check_request(
    capture: Capture,
    mode: str,
    prompt_box: Sequence[float] | None,
    prompt_point: Sequence[float] | None,
    query: str | None,
) -> None:
    """Refuse what cannot run before anything is built: posed RGB without two posed views, no
    prompt, or a text query beside a box or point prompt."""
    image_path = capture.image_paths[0]
    if mode == "rgb":
        if len(capture.images) < 2 or capture.T_base_cam is None:
            raise CaptureInputError(
                image_path,
                "without --depth, grasping needs at least two colour images of the scene from "
                "different positions with their camera poses (--rgb a.png --rgb b.png --poses "
                f"poses.json); got {len(capture.images)} image(s) and "
                f"{'poses' if capture.T_base_cam is not None else 'no poses'}",
            )
    n_prompts = sum(x is not None for x in (prompt_box, prompt_point)) + (query is not None)
    if n_prompts == 0:
        raise PromptError(
            image_path,
            "no target prompt: pass --prompt-box x0 y0 x1 y1, --prompt-point u v or --query TEXT",
        )
    if query is not None and n_prompts > 1:
        raise PromptError(image_path, "--query cannot be combined with a box or point prompt")


@dataclass(frozen=True)
class _Backends:
    """The run's backends (``reconstructor``: posed views only) and their labels by stage, in the
    order grasps.json lists them."""

    segmenter: Any
    reconstructor: Any | None
    planner: Any
    labels: dict[str, str]


def _build_backends(
    mode: str,
    segmenter: str | Any,
    planner: str | Any,
    geometry: str | Any,
    opts: dict[str, dict[str, Any]],
    timer: StageTimer,
) -> _Backends:
    """Build (or take as they are) the segmenter, the geometry backend and the planner."""
    labels: dict[str, str] = {}
    with timer("backends"):  # building them imports their libraries: the first call's cost
        seg_backend, labels["segmentation"] = _backend("segmentation", segmenter, opts)
        recon_backend = None
        if mode == "rgb":
            recon_backend, labels["geometry"] = _backend("geometry", geometry, opts)
        planner_opts = _planner_options(planner, mode, opts)
        plan_backend, labels["planner"] = _backend("planner", planner, {"planner": planner_opts})
    return _Backends(seg_backend, recon_backend, plan_backend, labels)


def _planner_options(
    planner: str | Any, mode: str, opts: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """The planner's options; on posed views, a default config without free-space carving for the
    planners that carve."""
    planner_opts = dict(opts.get("planner", {}))
    if (
        planner in ("antipodal", "contact-graspnet")
        and mode == "rgb"
        and "config" not in planner_opts
    ):
        from graspview.grasping.antipodal import AntipodalConfig

        # Free-space carving assumes one view from the camera origin; this cloud is fused.
        no_carving = AntipodalConfig(carve_seen_free_space=False)
        if planner == "antipodal":
            planner_opts["config"] = no_carving
        else:
            from graspview.grasping.contact_graspnet import ContactGraspNetConfig

            planner_opts["config"] = ContactGraspNetConfig(shared=no_carving)
    return planner_opts


def _prompts(
    capture: Capture,
    query: str | None,
    prompt_box: Sequence[float] | None,
    prompt_point: Sequence[float] | None,
    grounder: str | Any | None,
    grounding_options: dict[str, Any],
    timer: StageTimer,
) -> tuple[Any, str]:
    """The target's prompts in the reference image and their label: a grounder's for a text
    query, the user's box or point otherwise."""
    image_path = capture.image_paths[0]
    with timer("prompt"):
        if query is not None:
            if not query.strip():
                raise PromptError(image_path, "--query is empty")
            return _ground(capture.images[0], image_path, query, grounder, grounding_options)
        return make_prompts(image_path, capture.hw, prompt_box, prompt_point), "user prompt"


def _target_mask(
    capture: Capture, segmenter: Any, prompts: Any, label: str, timer: StageTimer
) -> Any:
    """The reference view's target mask from the prompts: well formed, not empty, and inside the
    workspace mask where there is one."""
    from graspview.perception.base import EmptyMaskError, check_mask

    image_path = capture.image_paths[0]
    with timer("segmentation"):
        try:
            mask = _segment(segmenter, capture.images[0], prompts, capture.depth)
        except EmptyMaskError as exc:
            raise EmptyTargetError(
                image_path, f"segmentation found no target inside the prompt: {exc}"
            ) from exc
    check_mask(mask, capture.hw, label)
    if mask.area == 0:
        raise EmptyTargetError(image_path, "the segmenter returned an empty target mask")
    if capture.workspace is not None and not (mask.mask & capture.workspace).any():
        raise EmptyTargetError(
            capture.workspace_path, "the target mask lies entirely outside the workspace mask"
        )
    return mask


@dataclass(frozen=True)
class _Grasps:
    """The planner's grasps, which of them the final collision check flagged, the kept ones (best
    first) and why there are none (empty when there are)."""

    planned: Any  # graspview.grasping.base.GraspSet
    colliding: NDArray[np.bool_]
    grasps_cam: Any
    reason: str


def _plan_grasps(
    object_points: NDArray[np.float64],
    scene: NDArray[np.float64],
    target: _Extracted,
    planner: Any,
    label: str,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
) -> _Grasps:
    """Grasps on the object's points (none when its footprint is wider than the gripper opens),
    then the final collision check against the full-density scene cloud."""
    from graspview.grasping.base import GraspSet, check_planner_output

    gravity_cam = -target.up_cam
    width_note, refuse = _width_reason(_footprint_m(object_points, target.up_cam), planner)
    with timer("plan"):
        if refuse:
            planned = GraspSet.empty(width_note)
        else:
            planned = planner.plan(
                object_points,
                scene,
                rng=np.random.default_rng(cfg.seed),
                approach_hint_cam=gravity_cam,
                gravity_cam=gravity_cam,
            )
    check_planner_output(planned, label)
    with timer("collision"):
        colliding = _final_collision_check(planned, scene, cfg, target.support)
    grasps_cam = planned[~colliding] if len(planned) else planned
    if len(planned) and not np.any(~colliding):
        grasps_cam = GraspSet.empty(
            f"all {len(planned)} planned grasps collide with the full-density scene cloud or "
            "reach under the support"
        )
    reason = ""
    if len(grasps_cam) == 0:
        reason = grasps_cam.reason or planned.reason or "the planner found no grasp"
        if width_note and not refuse:
            reason = f"{width_note}: {reason}"
    else:
        grasps_cam = grasps_cam.sorted()
    return _Grasps(planned, colliding, grasps_cam, reason)


def _result(
    capture: Capture,
    mode: str,
    prompts: Any,
    mask: Any,
    backends: dict[str, str],
    cloud: _SceneCloud,
    target: _Extracted,
    object_points: NDArray[np.float64],
    grasps: _Grasps,
    grasps_base: Any | None,
    notes: tuple[str, ...],
    timer: StageTimer,
) -> CaptureGraspResult:
    """The run's result from its steps' outputs (the timer stopped)."""
    image_path = capture.image_paths[0]
    reference = ViewSegmentation(0, str(image_path), prompts.source or "user", mask)
    return CaptureGraspResult(
        mode=mode,
        image=capture.images[0],
        image_path=image_path,
        K=capture.K,
        T_base_cam=None if capture.T_base_cam is None else capture.T_base_cam[0],
        prompts=prompts,
        mask=mask,
        scene_points_cam=cloud.points_cam,
        scene_colors=cloud.colors,
        object_points_cam=object_points,
        up_cam=target.up_cam,
        up_source=target.up_source,
        grasps_cam=grasps.grasps_cam,
        grasps_base=grasps_base,
        reason=grasps.reason,
        n_planned=len(grasps.planned),
        n_colliding=int(grasps.colliding.sum()),
        scale=cloud.scale,
        scale_source=cloud.scale_source,
        backends=backends,
        timings_ms=timer.as_dict(),
        notes=notes,
        scale_residual_m=cloud.residual_m,
        inputs=_input_record(capture),
        support_cam=target.support,
        views=(reference, *cloud.views),
    )


def _check_pose_assignment(capture: Capture, timer: StageTimer) -> list[str]:
    """Refuse poses that fit the images clearly worse in another order or inverted (a posed
    backend would reconstruct confident garbage from them); returns notes."""
    from graspview.capture.pose_check import check_capture_poses

    with timer("pose_check"):
        return check_capture_poses(capture)


def _input_record(capture: Capture) -> dict[str, str]:
    rec = {"rgb": ", ".join(str(p) for p in capture.image_paths)}
    rec["intrinsics"] = str(capture.intrinsics_path)
    if capture.depth_path is not None:
        rec["depth"] = f"{capture.depth_path} (scale {capture.depth_scale:g} per metre)"
    if capture.poses_path is not None:
        rec["poses"] = str(capture.poses_path)
    if capture.workspace_path is not None:
        rec["workspace_mask"] = str(capture.workspace_path)
    return rec


# ------------------------------------------------------------------------------------------------
# Outputs


def grasps_json(result: CaptureGraspResult) -> dict[str, Any]:
    """The ``grasps.json`` payload (column order documented inside it)."""
    payload: dict[str, Any] = {
        "format": "GraspNet GraspGroup rows (graspnetAPI), one list of 17 numbers per grasp, best "
        "first",
        "columns": list(GRASP_COLUMNS),
        "convention": (
            "R (row-major 3x3) and t (metres) give the grasp frame in the named frame: "
            "x = approach (palm to fingertips), y = closing axis, z = x cross y; "
            "width = opening needed (m), height = finger thickness (m), "
            "depth = how far the fingertips reach beyond t along x (m); object_id -1 = unknown. "
            "cam = the OpenCV optical frame of the first --rgb image (x right, y down, z forward)."
        ),
        "mode": result.mode,
        "image": str(result.image_path),
        "K": np.asarray(result.K).tolist(),
        "grasps_cam": np.round(result.grasps_cam.array, 6).tolist(),
        "T_base_cam": None if result.T_base_cam is None else result.T_base_cam.tolist(),
        "grasps_base": None
        if result.grasps_base is None
        else np.round(result.grasps_base.array, 6).tolist(),
        "reason": result.reason,
        "n_planned": result.n_planned,
        "n_removed_by_collision_check": result.n_colliding,
        "up_cam": np.round(result.up_cam, 6).tolist(),
        "up_source": result.up_source,
        "scale_m_per_unit": result.scale,
        "scale_source": result.scale_source,
        "scale_residual_m": result.scale_residual_m,
        "mask": {"area_px": result.mask.area, "score": result.mask.score,
                 "source": result.mask.source},
        "prompt": {
            "boxes": np.asarray(result.prompts.boxes).tolist(),
            "points": np.asarray(result.prompts.points).tolist(),
            "source": result.prompts.source,
            "label": result.prompts.label,
        },
        "views": [r.to_dict() for r in result.views],
        "object_points": len(result.object_points_cam),
        "scene_points": len(result.scene_points_cam),
        "backends": result.backends,
        "timings_ms": result.timings_ms,
        "notes": list(result.notes),
        "inputs": result.inputs,
    }  # fmt: skip
    return payload


def write_outputs(result: CaptureGraspResult, out: Path) -> dict[str, Path]:
    """Write grasps.json, grasps_cam.npy (loadable by ``GraspGroup().from_npy``), mask.png and
    report.html into ``out``; returns their paths."""
    from PIL import Image

    from graspview.capture.report import write_report
    from graspview.outputs import StagedOutput

    # All four files or none: written into a staging folder, then renamed into place.
    out = Path(out)
    staged = StagedOutput(out, GRASP_OUTPUTS)
    with staged as stage:
        t0 = time.perf_counter()
        np.save(stage / "grasps_cam.npy", result.grasps_cam.array.astype(np.float32))
        Image.fromarray((result.mask.mask * 255).astype(np.uint8)).save(stage / "mask.png")
        write_report(result, stage / "report.html")
        payload = grasps_json(result)
        # After the run and outside its total (timings_ms), like the report says.
        payload["write_outputs_ms"] = round(1e3 * (time.perf_counter() - t0), 2)
        (stage / "grasps.json").write_text(_dump_json(payload))
        staged.commit()
    return {name: out / name for name in GRASP_OUTPUTS}


def _dump_json(payload: dict[str, Any]) -> str:
    """JSON with one line per top-level key and one line per matrix / grasp row (readable diffs;
    ``json.dumps(indent=...)`` would put every number on its own line)."""
    items = []
    for key, value in payload.items():
        if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
            rows = ",\n    ".join(json.dumps(r) for r in value)
            text = f"[\n    {rows}\n  ]"
        else:
            text = json.dumps(value)
        items.append(f"  {json.dumps(key)}: {text}")
    return "{\n" + ",\n".join(items) + "\n}\n"
