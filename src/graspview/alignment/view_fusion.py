"""From a multi-view reconstruction and the robot's camera poses to one fused, labelled scene cloud.

Two ways to place the views, chosen by ``fusion``:

- ``kinematic`` (default): each view's own metric depth (``scale`` x the model's depth) is placed
  with the robot's ``T_base_cam`` (kinematics + hand-eye, ~0.1 mm repeatable), then optionally
  refined against the anchor (best) view by a capped ICP (:mod:`graspview.alignment.refine`), then
  fused into one surface (:mod:`graspview.pointcloud.fusion`). A view whose model-predicted pose
  disagrees with its kinematic pose beyond a threshold signals a calibration or model fault: it is
  flagged and left out, never fused silently.
- ``model`` (the paper's, kept as the ablation): the model's point maps, in the model's own frame
  (its predicted poses), scaled and stacked; masks fused with "best view wins near boundaries".

Both return a :class:`SceneFusion`, whose per-view records say what happened to each view.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspview.alignment.pose_metrics import pose_errors
from graspview.alignment.refine import ReferenceCloud, RefineConfig, RefineResult, refine_view
from graspview.geometry.motion_scale import predict_base_cam
from graspview.geometry.se3 import inv_pose, transform_points
from graspview.perception.base import Reconstruction, confident_pixels
from graspview.pointcloud.fusion import DepthView, FusionConfig, fuse_depth_views
from graspview.pointcloud.masks import fuse_view_masks
from graspview.pointcloud.unproject import point_map

__all__ = [
    "FUSION_MODES",
    "PoseCheck",
    "SceneFusion",
    "ViewFusionRecord",
    "depth_views",
    "fuse_scene",
]

FloatArray = NDArray[np.float64]
FUSION_MODES: tuple[str, ...] = ("kinematic", "model")

#: Drops a view's points: ``(view index, (H, W, 3) camera-frame point map) -> (H, W) bool``
#: (True = drop), e.g. the wrist camera's view of its own gripper.
PointFilter = Callable[[int, FloatArray], NDArray[np.bool_]]


@dataclass(frozen=True)
class PoseCheck:
    """When a view's model pose and kinematic pose disagree so much that one of them is wrong.

    VGGT-sized pose errors are 1-4 degrees and a few percent of the baseline (perception/emulated.py
    cites them); a hand-eye or model fault is much larger.
    """

    max_rotation_deg: float = 10.0
    max_translation_m: float = 0.05

    def __post_init__(self) -> None:
        if not (self.max_rotation_deg > 0 and self.max_translation_m > 0):
            raise ValueError("PoseCheck thresholds must be positive")


@dataclass(frozen=True)
class ViewFusionRecord:
    """What became of one view: ``view`` indexes the order given (0 = anchor)."""

    view: int
    points: int  # valid, confident depth pixels
    pose_rotation_deg: float | None = None  # model vs kinematic pose (None for the anchor)
    pose_translation_m: float | None = None
    flagged: bool = False
    used: bool = True
    refine: dict[str, object] | None = None
    note: str = ""


@dataclass(frozen=True, eq=False)
class SceneFusion:
    """The fused scene (base frame, metres): points, colours, target labels, and how."""

    points_base: FloatArray
    colors: NDArray[np.uint8]
    target: NDArray[np.bool_]
    mode: str
    refined: bool
    views: tuple[ViewFusionRecord, ...] = field(default=())
    dropped_points: int = 0

    @property
    def flagged_views(self) -> tuple[int, ...]:
        return tuple(r.view for r in self.views if r.flagged)

    def summary(self) -> dict[str, object]:
        """The record results carry (JSON-ready)."""
        return {
            "mode": self.mode,
            "refine": self.refined,
            "points": len(self.points_base),
            "dropped_points": int(self.dropped_points),
            "flagged_views": list(self.flagged_views),
            "views": [
                {
                    "view": r.view,
                    "points": r.points,
                    "pose_rotation_deg": None
                    if r.pose_rotation_deg is None
                    else round(r.pose_rotation_deg, 3),
                    "pose_translation_mm": None
                    if r.pose_translation_m is None
                    else round(1e3 * r.pose_translation_m, 2),
                    "flagged": r.flagged,
                    "used": r.used,
                    "refine": r.refine,
                    "note": r.note,
                }
                for r in self.views
            ],
        }


def _confident(
    recon: Reconstruction,
    s: int,
    min_relative_confidence: float,
    target: NDArray[np.bool_] | None,
    target_min_relative_confidence: float | None,
) -> NDArray[np.bool_]:
    """Pixels of view ``s`` confident enough to use (the target's own may have a lower bar)."""
    conf = recon.confidence[s]
    keep = confident_pixels(conf, min_relative_confidence)
    if target is not None and target_min_relative_confidence is not None:
        keep |= target & confident_pixels(conf, target_min_relative_confidence)
    return keep


def _view_depth(
    recon: Reconstruction, s: int, scale: float, confident: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Metric depth of view ``s`` with 0 where unusable, and its weight (relative confidence)."""
    depth = recon.depth[s].astype(np.float64) * scale
    conf = recon.confidence[s].astype(np.float64)
    keep = np.isfinite(depth) & (depth > 0) & confident
    p90 = float(np.quantile(conf, 0.9))
    weight = np.clip(conf / p90, 0.0, 1.0) if p90 > 0 else np.ones_like(conf)
    return np.where(keep, depth, 0.0), np.where(keep, weight, 0.0)


def depth_views(
    recon: Reconstruction,
    scale: float,
    T_base_cams: ArrayLike,
    images: Sequence[NDArray[np.uint8]],
    masks_grid: Sequence[NDArray[np.bool_] | None],
    *,
    min_relative_confidence: float,
    target_min_relative_confidence: float | None = None,
    drop: PointFilter | None = None,
) -> list[DepthView]:
    """Each view's metric depth placed with the given (kinematic) camera poses.

    Pixels below ``min_relative_confidence`` of the view's 90th-percentile confidence are left
    out; target pixels (``masks_grid``) only below ``target_min_relative_confidence`` when given.
    """
    T = np.asarray(T_base_cams, dtype=np.float64)
    if T.shape != (recon.num_views, 4, 4):
        raise ValueError(f"T_base_cams has shape {T.shape}; {recon.num_views} views")
    out = []
    for s in range(recon.num_views):
        confident = _confident(
            recon, s, min_relative_confidence, masks_grid[s], target_min_relative_confidence
        )
        depth, weight = _view_depth(recon, s, scale, confident)
        if drop is not None:
            gone = np.asarray(drop(s, point_map(depth, recon.K[s])), dtype=bool)
            depth = np.where(gone, 0.0, depth)
            weight = np.where(gone, 0.0, weight)
        out.append(
            DepthView(
                depth_m=depth,
                weight=weight,
                target=masks_grid[s],
                rgb=recon.sample_to_grid(images[s]),
                K=recon.K[s],
                T_base_cam=T[s],
            )
        )
    return out


def _near(points: FloatArray, center: FloatArray | None, radius: float) -> FloatArray:
    if center is None:
        return points
    return points[np.sum((points - center) ** 2, axis=1) <= radius * radius]


def _refined(
    view: DepthView,
    reference: ReferenceCloud,
    roi_center: FloatArray | None,
    roi_radius: float,
    config: RefineConfig,
) -> tuple[DepthView, RefineResult]:
    # Align where grasping needs it: around the target, not the far table.
    pts = _near(view.points_base(), roi_center, roi_radius)
    result = refine_view(pts, reference, view.T_base_cam, config)
    if not result.applied:
        return view, result
    factor = result.depth_factor(view.K, np.asarray(view.depth_m).shape)
    return (
        replace(
            view,
            depth_m=np.asarray(view.depth_m) * factor,
            T_base_cam=result.corrected_pose(view.T_base_cam),
        ),
        result,
    )


def fuse_scene(
    recon: Reconstruction,
    scale: float,
    T_base_cams: ArrayLike,
    images: Sequence[NDArray[np.uint8]],
    masks_grid: Sequence[NDArray[np.bool_] | None],
    *,
    mode: str = "kinematic",
    refine: bool = False,
    min_relative_confidence: float = 0.3,
    target_min_relative_confidence: float | None = None,
    drop: PointFilter | None = None,
    roi_center_base: ArrayLike | None = None,
    fusion_config: FusionConfig | None = None,
    refine_config: RefineConfig | None = None,
    pose_check: PoseCheck | None = None,
) -> SceneFusion:
    """The fused scene of a reconstruction whose view 0 is the anchor (best view).

    ``T_base_cams``: the robot's camera poses of the views, same order. ``masks_grid``: each view's
    target mask on the model grid (``None``: not segmented). ``drop``: points to leave out per view.
    ``roi_center_base``: where the target is thought to be (the previous step's estimate); the
    refinement and the TSDF concentrate there. ``target_min_relative_confidence``: a lower
    confidence bar for target pixels (a sliver of a target behind an occluder is all edge). See the
    module docstring for ``mode``.
    """
    if mode not in FUSION_MODES:
        raise ValueError(f"fusion mode must be one of {FUSION_MODES}, got {mode!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale}")
    T = np.asarray(T_base_cams, dtype=np.float64)
    if mode == "model":
        return _model_fusion(
            recon, scale, T[0], images, masks_grid, min_relative_confidence,
            target_min_relative_confidence, drop,
        )  # fmt: skip
    views = depth_views(
        recon, scale, T, images, masks_grid, min_relative_confidence=min_relative_confidence,
        target_min_relative_confidence=target_min_relative_confidence, drop=drop,
    )  # fmt: skip
    if len(views) == 1:
        return _single_view(views[0], mode)
    roi = None if roi_center_base is None else np.asarray(roi_center_base, dtype=np.float64)
    return _kinematic_fusion(
        recon, scale, T, views, refine=refine, roi=roi, fcfg=fusion_config or FusionConfig(),
        rcfg=refine_config or RefineConfig(), check=pose_check or PoseCheck(),
    )  # fmt: skip


def _single_view(v: DepthView, mode: str) -> SceneFusion:
    """One view: nothing to average; its points as they are (what single-view grasping sees)."""
    count = int(v.valid.sum())
    target = np.asarray(v.target)[v.valid] if v.target is not None else np.zeros(count, bool)
    return SceneFusion(
        v.points_base(), np.asarray(v.rgb)[v.valid], target, mode, False,
        (ViewFusionRecord(0, count),),
    )  # fmt: skip


def _kinematic_fusion(
    recon: Reconstruction,
    scale: float,
    T: FloatArray,
    views: list[DepthView],
    *,
    refine: bool,
    roi: FloatArray | None,
    fcfg: FusionConfig,
    rcfg: RefineConfig,
    check: PoseCheck,
) -> SceneFusion:
    """Views placed with the robot's poses, checked against the model's, refined, then fused."""
    counts = [int(v.valid.sum()) for v in views]
    predicted = predict_base_cam(T[0], recon.T_cam_model, scale)
    errs = pose_errors(T, predicted)
    roi_radius = float(max(fcfg.roi_half_extent_m))
    reference = None
    if refine:
        reference = ReferenceCloud.build(
            _near(views[0].points_base(), roi, roi_radius + rcfg.max_translation_m), rcfg
        )
    records = [ViewFusionRecord(0, counts[0])]
    used = [views[0]]
    for s in range(1, len(views)):
        rot, trans = float(errs.rot_deg[s]), float(errs.trans_m[s])
        if rot > check.max_rotation_deg or trans > check.max_translation_m:
            records.append(_flagged(s, counts[s], rot, trans, check))
            continue
        view, info = views[s], None
        if reference is not None:
            view, result = _refined(view, reference, roi, roi_radius, rcfg)
            info = result.to_dict()
        note = (
            "" if info is None or info["applied"] else f"kinematic placement kept: {info['reason']}"
        )
        records.append(ViewFusionRecord(s, counts[s], rot, trans, refine=info, note=note))
        used.append(view)
    fused = fuse_depth_views(used, fcfg, roi_center_base=roi)
    return SceneFusion(
        fused.points_base, fused.colors, fused.target, "kinematic", refine, tuple(records),
        dropped_points=fused.dropped_points,
    )  # fmt: skip


def _flagged(s: int, count: int, rot: float, trans: float, check: PoseCheck) -> ViewFusionRecord:
    """The record of view ``s``, left out because its model and kinematic poses disagree."""
    return ViewFusionRecord(
        s, count, rot, trans, flagged=True, used=False,
        note=f"model and kinematic poses disagree by {rot:.1f} deg / "
        f"{trans * 1e3:.0f} mm (limits {check.max_rotation_deg:g} deg / "
        f"{check.max_translation_m * 1e3:.0f} mm): calibration or model fault; "
        "view left out",
    )  # fmt: skip


def _model_fusion(
    recon: Reconstruction,
    scale: float,
    T_base_ref: FloatArray,
    images: Sequence[NDArray[np.uint8]],
    masks_grid: Sequence[NDArray[np.bool_] | None],
    min_relative_confidence: float,
    target_min_relative_confidence: float | None,
    drop: PointFilter | None,
) -> SceneFusion:
    """The paper's fusion: the model's point maps in its own frame, scaled and stacked."""
    points_all, colors_all, target_all, records = [], [], [], []
    ref_mask = masks_grid[0]
    T_ref_model = recon.T_cam_model[0]
    for s in range(recon.num_views):
        pts = recon.points_model[s].reshape(-1, 3).astype(np.float64) * scale
        valid = np.isfinite(pts).all(axis=1) & (recon.depth[s].reshape(-1) > 0)
        valid &= _confident(
            recon, s, min_relative_confidence, masks_grid[s], target_min_relative_confidence
        ).reshape(-1)
        if drop is not None:
            # In view s's own camera frame, as the model placed it.
            T_cam_ref = recon.T_cam_model[s] @ inv_pose(T_ref_model)
            T_cam_ref[:3, 3] *= scale
            pm = transform_points(T_cam_ref, pts).reshape(*recon.grid_hw, 3)
            valid &= ~np.asarray(drop(s, pm), dtype=bool).reshape(-1)
        rgb = recon.sample_to_grid(images[s])
        mask = masks_grid[s]
        is_target = np.zeros(len(pts), bool) if mask is None else mask.reshape(-1).copy()
        if s > 0 and ref_mask is not None and mask is not None:
            # Best view wins near its mask boundary: another view's point that projects into the
            # best view within that band takes the best view's label.
            _, keep_other = fuse_view_masks(
                ref_mask, mask, recon.points_model[s].astype(np.float64), recon.K[0]
            )
            is_target = keep_other.reshape(-1)
        points_all.append(pts[valid])
        colors_all.append(rgb.reshape(-1, 3)[valid])
        target_all.append(is_target[valid])
        records.append(ViewFusionRecord(s, int(valid.sum())))
    points_ref = np.concatenate(points_all)
    return SceneFusion(
        transform_points(T_base_ref, points_ref),
        np.concatenate(colors_all).astype(np.uint8),
        np.concatenate(target_all),
        "model",
        False,
        tuple(records),
    )
