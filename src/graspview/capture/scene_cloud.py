"""The clouds of a capture: the scene in the reference camera's frame and which of its points are
the target, from one RGB-D frame (:func:`rgbd_cloud`) or from posed RGB views (:func:`rgb_cloud`:
reconstructed, given a metric scale, the target segmented in every view and the views fused), and
the target's clean-up into the cloud a planner gets (:func:`extract_capture_target`).

A room of its own beside :mod:`graspview.capture.grasp`, which orders these steps with the
prompts, the planner and the final collision check.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.capture.io import Capture, CaptureInputError
from graspview.capture.result import (
    CaptureGraspConfig,
    EmptyTargetError,
    ReconstructionError,
    ViewSegmentation,
)
from graspview.hardware.gripper import SupportPlane, support_band
from graspview.timing import StageTimer


def segment_image(segmenter: Any, image: NDArray[np.uint8], prompts: Any, depth: Any) -> Any:
    if depth is not None and getattr(segmenter, "accepts_depth", False):
        return segmenter.segment(image, prompts, depth=depth)
    return segmenter.segment(image, prompts)


@dataclass(frozen=True)
class SceneCloud:
    """The scene cloud in the reference camera frame (metres) and what came with it.

    ``target``: which points are the target's; ``scale`` / ``scale_source`` / ``residual_m``: metres
    per model unit, where it came from and the camera-motion residual (posed views only);
    ``source_path``: the file the extraction's errors name; ``notes``: what the cloud left out;
    ``views``: the other views' segmentation records (posed views only); ``reference_mask``: the
    reference view's mask as the cross-view vote redrew it (``None``: not voted, the mask given).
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
    reference_mask: NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class ExtractedTarget:
    """The target as the extraction kept it: indices into the scene cloud, the support's up
    direction in the camera frame and its source, notes and the support plane (camera frame).

    ``masked`` / ``above``: the target's masked points and those more than the extraction's band
    (``CaptureGraspConfig.plane_distance``) above the support plane; ``height_m``: how far the kept
    points rise above that plane (their 95th percentile; ``None`` without a support plane);
    ``whole``: the kept cluster (``indices``) and the clusters of the target's other masked points
    above that band (those that pass the outlier tests) that come within
    ``CaptureGraspConfig.footprint_gap_m`` of it: what the object's footprint is measured on,
    since one view's sparse depth splits an oblique face off the cluster the planner gets;
    ``support_source``: ``"fitted"`` (on the scene), ``"implied"`` (no support measured: the plane
    through the target's lowest point, :func:`~graspview.capture.grasp_checks.implied_support`) or
    ``"none"``.
    """

    indices: NDArray[np.int64]
    up_cam: NDArray[np.float64]
    up_source: str
    notes: tuple[str, ...]
    support: SupportPlane | None
    masked: int = 0
    above: int = 0
    height_m: float | None = None
    whole: NDArray[np.int64] | None = None
    support_source: str = "none"


def extract_capture_target(
    points_cam: NDArray[np.float64],
    target: NDArray[np.bool_],
    T_base_cam: NDArray[np.float64] | None,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    source_path: Path,
) -> ExtractedTarget:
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
            refit_support_without_target=cfg.support_refit_without_target,
        )
    support, support_source = None, "none"
    if ex.support is not None:
        plane = ex.support
        if T_base_cam is not None:
            up_cam, up_source = up_hint, "pose"
        else:
            up_cam, up_source = np.asarray(plane.normal, dtype=np.float64), "table plane"
        support = SupportPlane.from_plane(
            plane.normal, plane.offset, support_band(plane.signed_distance)
        )
        support_source = "fitted"
    else:
        if T_base_cam is None:
            raise EmptyTargetError(
                source_path,
                "no support plane (table) was found in the scene cloud, and without --poses the "
                "up direction is unknown: pass --poses with T_base_cam",
            )
        up_cam, up_source = up_hint, "pose"
    _check_kept(ex, cfg, source_path)
    kept = ex.indices
    unit_up = up_cam / np.linalg.norm(up_cam)
    if support is None:
        from graspview.capture.grasp_checks import implied_support

        support, support_source = implied_support(points_cam[kept], unit_up), "implied"
        notes.append(
            "no support plane found: the target's masked points were used as they are, and the "
            "support was taken at their lowest point (the object rests there or lower)"
        )
    height = float(np.percentile(support.elevation(points_cam[kept]), 95))
    whole = _whole_target(
        points_cam, target, ex, excfg, support_source == "fitted", cfg.footprint_gap_m
    )
    return ExtractedTarget(
        kept, unit_up, up_source, tuple(notes), support, ex.masked, ex.above, height, whole,
        support_source,
    )  # fmt: skip


def _check_kept(ex: Any, cfg: CaptureGraspConfig, source_path: Path) -> None:
    """Refuse a target with too few points above the support or after the clean-up."""
    if ex.above < cfg.min_object_points:
        raise EmptyTargetError(
            source_path,
            f"only {ex.above} target points lie above the support plane (need "
            f"{cfg.min_object_points}): the mask covers the table or the object is too flat/small",
        )
    if ex.indices.size < cfg.min_object_points:
        raise EmptyTargetError(
            source_path,
            f"object extraction kept {ex.indices.size} of {ex.above} target points (need "
            f"{cfg.min_object_points})",
        )


def _whole_target(
    points_cam: NDArray[np.float64],
    target: NDArray[np.bool_],
    ex: Any,
    excfg: Any,
    fitted: bool,
    gap: float,
) -> NDArray[np.int64]:
    """The kept cluster and the parts of the target it was split from (see
    :attr:`ExtractedTarget.whole`): the target's masked points above the fitted support's cut that
    pass the outlier tests, clustered as the extraction clusters, and every cluster that comes
    within ``gap`` of the kept one."""
    from dataclasses import replace as dc_replace

    from scipy.spatial import cKDTree

    from graspview.pointcloud.cluster import dbscan_labels
    from graspview.pointcloud.extract import extract_object

    idx = np.flatnonzero(target)
    if fitted:
        idx = idx[ex.support.signed_distance[idx] >= excfg.plane_distance]
    res = extract_object(points_cam[idx], dc_replace(excfg, remove_plane=False, dbscan_eps=None))
    extra = np.setdiff1d(idx[res.indices], ex.indices)
    if extra.size == 0 or ex.indices.size == 0 or excfg.dbscan_eps is None:
        return ex.indices
    labels = dbscan_labels(
        points_cam[extra], eps=excfg.dbscan_eps, min_points=excfg.dbscan_min_points
    )
    distance, _ = cKDTree(points_cam[ex.indices]).query(points_cam[extra])
    near = [lab for lab in np.unique(labels[labels >= 0]) if distance[labels == lab].min() <= gap]
    return np.union1d(ex.indices, extra[np.isin(labels, near)])


def rgbd_cloud(capture: Capture, mask: NDArray[np.bool_], cfg: CaptureGraspConfig) -> SceneCloud:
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
    return SceneCloud(points, capture.images[0][valid], mask[valid], 1.0, "depth", source_path)


def rgb_cloud(
    capture: Capture,
    mask: NDArray[np.bool_],
    reconstructor: Any,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    segmenter: Any = None,
    label: str = "",
    prompts: Any = None,
) -> SceneCloud:
    """Fused cloud of every view in the reference camera frame (metres), target labels, scale,
    notes and the other views' segmentation records.

    The same scale and fusion as the episode (:func:`graspview.alignment.scale_for_reconstruction`,
    :func:`graspview.alignment.view_fusion.fuse_scene`). With ``cfg.segment_views == "all"`` the
    other views are segmented by ``segmenter`` from prompts carried from the reference mask
    (:func:`segment_other_views`) and the fusion votes the label over every view with a mask;
    otherwise only the reference view is segmented and the other views' points join the target
    where the fused surface's vote says so. With ``cfg.view_vote`` the other views (``others``) or
    all of them (``all``: the reference too, from ``prompts``) are then cut again under the other
    views' vote (:func:`vote_on_views`). The workspace mask (drawn on the reference image)
    clips the reference view's points only. Too few fused target points: :class:`EmptyTargetError`.
    """
    from graspview.geometry.se3 import inv_pose, transform_points

    assert capture.T_base_cam is not None
    recon = _reconstruct(capture, reconstructor, timer)
    scale = _metric_scale(capture, recon, timer)
    workspace_grid = recon.mask_to_grid(capture.workspace)
    views = _view_masks(capture, recon, scale.scale, mask, prompts, segmenter, cfg, timer, label)
    masks_grid, records = views.masks_grid, views.records
    fused = _fuse(capture, recon, scale.scale, masks_grid, workspace_grid, cfg, timer)
    notes = list(scale.notes) + list(views.notes)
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
    return SceneCloud(
        points_cam,
        fused.colors,
        fused.target,
        scale.scale,
        scale.source,
        image_path,
        residual_m=scale.residual_m,
        notes=tuple(notes),
        views=tuple(records),
        reference_mask=views.reference_mask,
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


@dataclass(frozen=True, eq=False)
class _ViewMasks:
    """Each view's target mask on the model grid (``None``: not segmented), the other views'
    segmentation records, the reference mask as the vote redrew it (``None``: no vote) and
    notes."""

    masks_grid: list[NDArray[np.bool_] | None]
    records: list[ViewSegmentation]
    reference_mask: NDArray[np.bool_] | None
    notes: tuple[str, ...]


def _view_masks(
    capture: Capture,
    recon: Any,
    scale: float,
    mask: NDArray[np.bool_],
    prompts: Any,
    segmenter: Any,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    label: str,
) -> _ViewMasks:
    """The views' masks: the reference ``mask``; the other views segmented only with
    ``cfg.segment_views == "all"``, then voted on as ``cfg.view_vote`` asks."""
    S = len(capture.images)
    mask_grid = recon.mask_to_grid(mask)
    assert mask_grid is not None
    masks_grid: list[NDArray[np.bool_] | None] = [mask_grid] + [None] * (S - 1)
    records: list[ViewSegmentation] = []
    reference: NDArray[np.bool_] | None = None
    notes: tuple[str, ...] = ()
    if cfg.segment_views == "all" and S > 1 and segmenter is not None:
        with timer("view_segmentation"):
            records = segment_other_views(capture, recon, scale, mask_grid, segmenter, cfg, label)
        if cfg.view_vote != "off":
            with timer("view_vote"):
                vote = vote_on_views(capture, recon, scale, mask, prompts, records, segmenter, cfg)
            reference, records, notes = vote.reference_mask, vote.records, vote.notes
            if reference is not None:
                masks_grid[0] = recon.mask_to_grid(reference)
        for r in records:
            if r.mask is not None:
                masks_grid[r.view] = recon.mask_to_grid(r.mask.mask)
    return _ViewMasks(masks_grid, records, reference, notes)


def vote_on_views(
    capture: Capture,
    recon: Any,
    scale: float,
    mask: NDArray[np.bool_],
    prompts: Any,
    records: list[ViewSegmentation],
    segmenter: Any,
    cfg: CaptureGraspConfig,
) -> _ViewMasks:
    """The other views' masks (``records``) and, with ``cfg.view_vote == "all"``, the reference
    ``mask`` (from ``prompts``) each cut again under the vote of the other views' masks (the
    reference mask votes either way), on the reconstruction's metric depth of the
    confident pixels (:func:`graspview.perception.view_consistency.refine_views`; the second cut
    gets that depth too only with ``cfg.view_vote_depth``). Skipped, with a note, for a
    segmenter that takes no certain pixels and where too few views have a mask to vote. The
    workspace mask clips the redrawn reference mask as it did the first; ``masks_grid`` of the
    answer is left empty (the caller grids the masks)."""
    from graspview.perception.base import Mask
    from graspview.perception.view_consistency import refine_views

    assert capture.T_base_cam is not None
    S = len(capture.images)
    masks: list[NDArray[np.bool_] | None] = [mask] + [None] * (S - 1)
    # The reference view keeps its first cut (it votes) unless it is to be cut again.
    view_prompts: list[Any] = [prompts if cfg.view_vote == "all" else None] + [None] * (S - 1)
    for r in records:
        if r.mask is not None and r.prompts is not None:
            masks[r.view], view_prompts[r.view] = r.mask.mask, r.prompts
    voters = sum(m is not None for m in masks)
    why = ""
    if not getattr(segmenter, "accepts_certain", False):
        why = f"the segmenter {getattr(segmenter, 'name', '')!r} takes no certain pixels"
    elif prompts is None and cfg.view_vote == "all":
        why = "the reference view's prompts were not given"
    elif voters < cfg.view_consistency.min_views + 1:
        why = f"only {voters} views have a mask (need {cfg.view_consistency.min_views + 1})"
    if why:
        return _ViewMasks([], records, None, (f"cross-view vote skipped: {why}",))
    depths = [_view_depth(recon, s, scale, cfg) for s in range(S)]
    refined = refine_views(
        segmenter,
        capture.images,
        view_prompts,
        depths,
        masks,
        capture.K,
        capture.T_base_cam,
        cfg.view_consistency,
        cut_with_depth=cfg.view_vote_depth,
    )
    reference = refined[0] if cfg.view_vote == "all" else None
    if reference is not None and capture.workspace is not None:
        reference = reference & capture.workspace
    voted = []
    for r in records:
        first = r.mask
        new = refined[r.view] if first is not None and r.prompts is not None else None
        if first is not None and new is not None and new is not first.mask:
            r = replace(r, mask=Mask(new, first.score, f"{first.source}+view vote"))
        voted.append(r)
    return _ViewMasks([], voted, reference, ())


def _view_depth(recon: Any, s: int, scale: float, cfg: CaptureGraspConfig) -> NDArray[np.float64]:
    """View ``s``'s reconstructed depth in metres at input resolution, 0 where not confident."""
    from graspview.perception.base import confident_pixels

    grid_depth = recon.depth[s].astype(np.float64) * scale
    grid_depth[~confident_pixels(recon.confidence[s], cfg.min_relative_confidence)] = 0.0
    return np.asarray(recon.sample_to_input(grid_depth, fill=0.0), dtype=np.float64)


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


def segment_other_views(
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
    (see :func:`segment_other_views`)."""
    from graspview.perception.base import (
        EmptyMaskError,
        InvalidPromptError,
        MaskOutputError,
        check_mask,
    )
    from graspview.perception.prompt_transfer import mask_agreement

    tcfg = cfg.prompt_transfer
    s, image = t.view, capture.images[t.view]
    name = str(capture.image_paths[s])
    if t.prompts is None:
        return ViewSegmentation(s, name, "none", None, visible_points=0, note=t.note)
    x0, y0, x1, y1 = (float(v) for v in t.prompts.boxes[0])
    record = ViewSegmentation(
        s,
        name,
        "transferred",
        None,
        box=(x0, y0, x1, y1),
        visible_points=t.n_visible,
        prompts=t.prompts,
    )
    depth = _view_depth(recon, s, scale, cfg) if takes_depth else None
    try:
        mask = segment_image(segmenter, image, t.prompts, depth)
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
