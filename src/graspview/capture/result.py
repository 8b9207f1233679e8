"""What ``graspview grasp`` hands on: the capture procedure's tuning, its result and its input
errors.

A room of its own because both sides of the run read these types: the procedure
(:mod:`graspview.capture.grasp`) builds them, the report (:mod:`graspview.capture.report`) and the
command (:mod:`graspview.commands.grasp`) read them; with the types here neither has to import the
other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.capture.io import CaptureInputError
from graspview.hardware.gripper import SupportPlane
from graspview.perception.prompt_transfer import PromptTransferConfig
from graspview.perception.view_consistency import ViewConsistencyConfig

__all__ = [
    "SEGMENT_VIEWS",
    "VIEW_VOTES",
    "CaptureGraspConfig",
    "CaptureGraspResult",
    "EmptyTargetError",
    "NoGrounderError",
    "PromptError",
    "ReconstructionError",
    "ViewSegmentation",
]

#: Which views of a posed capture are segmented (``CaptureGraspConfig.segment_views``).
SEGMENT_VIEWS: tuple[str, ...] = ("all", "reference")
#: Which views the cross-view vote cuts again (``CaptureGraspConfig.view_vote``).
VIEW_VOTES: tuple[str, ...] = ("off", "others", "all")


class PromptError(CaptureInputError):
    """The prompt does not fit the image (a box outside it, no prompt, conflicting prompts)."""


class EmptyTargetError(CaptureInputError):
    """The prompt selected nothing usable: an empty mask, or no depth / points on the target."""


class NoGrounderError(CaptureInputError):
    """A text query was given but no grounding backend is available."""


class ReconstructionError(CaptureInputError):
    """The geometry backend could not reconstruct the views (no baseline, overlap, texture)."""


@dataclass(frozen=True)
class CaptureGraspConfig:
    """Tuning of :func:`~graspview.capture.grasp.grasp_from_capture` (metres).

    ``plane_*``: the support-plane fit on the scene cloud (``plane_distance`` also the cut above it
    that the target's points must clear); ``min_object_points``: fewest target points to plan on;
    ``fusion`` / ``fusion_refine``: how posed RGB views become one cloud (as
    :class:`graspview.pipeline.PipelineConfig`: ``kinematic`` places each view with its given pose,
    ``model`` with the model's own); ``min_relative_confidence``: as the pipeline's;
    ``collision_sweep_m``: approach length re-checked against the full scene cloud;
    ``segment_views``: ``all`` segments every posed view, from the reference view's target carried
    there through the geometry (``prompt_transfer``), and the fusion votes the target label over
    all their masks; ``reference`` segments the reference view only (the other views' points join
    the target where the fused surface says so); ``segment_views_depth``: give those views'
    segmentation the reconstruction's metric depth (where the segmenter takes depth);
    ``view_vote``: with ``segment_views == "all"``, cut the views again under the vote of the
    other views' masks on the reconstruction's depth
    (:func:`graspview.perception.view_consistency.refine_views`, tuned by ``view_consistency``;
    only for a segmenter that takes certain pixels, ``grabcut``): ``others`` the views segmented
    from transferred prompts, ``all`` the reference view too, ``off`` none; ``view_vote_depth``:
    the second cuts get the reconstruction's depth too (the vote uses it either way).
    """

    plane_distance: float = 0.006
    plane_iterations: int = 400
    plane_max_tilt_deg: float = 75.0  # without a pose: the table's tilt from the optical axis
    plane_min_inlier_fraction: float = 0.1
    # Where the target's own points are most of the support plane fitted on the scene, it is fitted
    # again without them: the target is not its own support (the real shelf's flat chenille stems
    # were, on a floor that returns almost no depth; pointcloud.extract.extract_target).
    support_refit_without_target: bool = True
    # The footprint (the too_wide refusal) is measured on the kept cluster and the target's parts
    # split off it by less than a 2F-85 finger (14 mm) with the planner's 4 mm clearance on both
    # sides: a finger cannot go between them, so a grasp closes across both (the real shelf's
    # tissue box: its side face, 15 mm from the front face's cluster on the sparse depth).
    footprint_gap_m: float = 0.022
    min_object_points: int = 30
    fusion: str = "kinematic"
    fusion_refine: bool = False
    min_relative_confidence: float = 0.3
    collision_sweep_m: float = 0.10
    collision_margin_m: float = 0.0
    collision_min_points: int = 3  # a lone stray point (a flying pixel) is not an obstacle
    top_k_report: int = 5
    seed: int = 0
    segment_views: str = "all"
    # Off by default: with `mvs` depth (2-5 % error, gaps) grabcut's depth-edge cut carved the
    # tissue box of the real shelf views (mean IoU of the 9 transferred views 0.82 with it, 0.86
    # without); with the simulator's true depth it helps. Posed stereo is the CPU default.
    segment_views_depth: bool = False
    prompt_transfer: PromptTransferConfig = field(default_factory=PromptTransferConfig)
    view_vote: str = "off"
    view_vote_depth: bool = False
    view_consistency: ViewConsistencyConfig = field(default_factory=ViewConsistencyConfig)

    def __post_init__(self) -> None:
        if self.segment_views not in SEGMENT_VIEWS:
            raise ValueError(
                f"segment_views must be one of {SEGMENT_VIEWS}, got {self.segment_views!r}"
            )
        if self.view_vote not in VIEW_VOTES:
            raise ValueError(f"view_vote must be one of {VIEW_VOTES}, got {self.view_vote!r}")


@dataclass(frozen=True, eq=False)
class ViewSegmentation:
    """How one view of the capture was segmented: ``view`` indexes the images (0 = reference).

    ``prompt``: where its prompt came from (``user``, a grounder's name, ``transferred``) or
    ``none``; ``mask``: its mask at image resolution (``None``: not segmented, ``note`` says why);
    ``agreement``: the share of the reference target's projections inside the mask (transferred
    views only); ``prompts``: the prompts it was cut from (not written to grasps.json).
    """

    view: int
    image: str
    prompt: str
    mask: Any | None  # graspview.perception.base.Mask
    box: tuple[float, float, float, float] | None = None
    visible_points: int | None = None
    agreement: float | None = None
    note: str = ""
    prompts: Any | None = None  # graspview.perception.base.Prompts

    @property
    def segmented(self) -> bool:
        return self.mask is not None

    def to_dict(self) -> dict[str, Any]:
        """The record in grasps.json."""
        return {
            "view": self.view,
            "image": self.image,
            "segmented": self.segmented,
            "mask_area_px": None if self.mask is None else self.mask.area,
            "prompt": self.prompt,
            "box": None if self.box is None else [round(float(v), 1) for v in self.box],
            "visible_points": self.visible_points,
            "agreement": None if self.agreement is None else round(self.agreement, 3),
            "note": self.note,
        }


@dataclass(frozen=True, eq=False)
class CaptureGraspResult:
    """What :func:`~graspview.capture.grasp.grasp_from_capture` found. Point clouds are metres in
    the reference camera frame.

    ``grasps_cam``: collision-free grasps, best first (GraspNet rows, frame ``cam``);
    ``grasps_base``: the same in the base frame (``None`` without poses); ``reason``: why there are
    none (empty when there are grasps); ``up_cam``: the support's up direction in the camera frame
    and ``up_source`` where it came from (``pose`` or ``table plane``); ``scale``: metres per model
    unit (1 for depth or a metric model) and ``scale_source``; ``n_planned`` / ``n_colliding``:
    grasps the planner returned / the final collision check removed (``n_unverified``: those the
    single depth view cannot vouch for, :mod:`graspview.capture.grasp_checks`, that the collision
    check left); ``timings_ms`` per stage;
    ``views``: how each view was segmented (the reference view first; posed views only).
    """

    mode: str  # "rgbd" or "rgb"
    image: NDArray[np.uint8]
    image_path: Path
    K: NDArray[np.float64]
    T_base_cam: NDArray[np.float64] | None
    prompts: Any  # graspview.perception.base.Prompts
    mask: Any  # graspview.perception.base.Mask
    scene_points_cam: NDArray[np.float64]
    scene_colors: NDArray[np.uint8]
    object_points_cam: NDArray[np.float64]
    up_cam: NDArray[np.float64]
    up_source: str
    grasps_cam: Any  # graspview.grasping.base.GraspSet
    grasps_base: Any | None
    reason: str
    n_planned: int
    n_colliding: int
    scale: float
    scale_source: str
    backends: dict[str, str]
    timings_ms: dict[str, float]
    notes: tuple[str, ...] = ()
    scale_residual_m: float | None = None
    # The table, camera frame (None: none was found; implied at the target's lowest point when a
    # pose gives "up" and no table was measured: then its band is 0).
    support_cam: SupportPlane | None = None
    inputs: dict[str, str] = field(default_factory=dict)
    views: tuple[ViewSegmentation, ...] = ()  # per view: segmented or not, and why
    n_unverified: int = 0  # removed by the single-view checks (capture.grasp_checks), not hits

    @property
    def ok(self) -> bool:
        return len(self.grasps_cam) > 0
