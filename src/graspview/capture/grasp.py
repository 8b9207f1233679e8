"""Grasps on a user's own capture (one RGB-D frame, or posed RGB views): the library procedure
behind ``graspview grasp``, callable without the command line.

Two paths, as in the paper:

- **RGB-D** (``--depth``): the paper's RGB-D single-view baseline on real data. Depth -> camera
  frame cloud (inside the workspace mask), the user's prompt -> target mask, the object extraction
  chain (support plane fitted on the whole scene cloud, points above it, voxel, statistical and
  radius outliers, DBSCAN largest cluster), a grasp planner from the registry (``antipodal`` by
  default; ``graspnet`` where installed) and a final collision check of every grasp against the
  full-density scene cloud, then the checks of what one depth view can vouch for
  (:mod:`graspview.capture.grasp_checks`: no far pad on the back of the one face it sees, no pad
  on a side it did not see end).
- **RGB-only** (several ``--rgb`` with ``--poses``): a reconstruction backend from the registry
  (``--geometry``, VGGT semantics: the first image is the model frame), metric scale from the poses
  (:func:`graspview.geometry.motion_scale.fit_scale`, the paper's online metric alignment) unless
  the backend is metric, the target segmented in the reference (first) view from the prompt and
  in every other view from that mask carried there through the poses and the reconstruction's depth
  (:mod:`graspview.perception.prompt_transfer`; ``segment_views="reference"``: the reference view
  only), optionally each view cut again under the other views' masks
  (``view_vote``, :mod:`graspview.perception.view_consistency`; off by default), the masks voted
  over in the fusion, then the same extraction, planning and collision check.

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
    ViewSegmentation,
)
from graspview.capture.scene_cloud import (
    ExtractedTarget,
    SceneCloud,
    extract_capture_target,
    rgb_cloud,
    rgbd_cloud,
    segment_image,
)
from graspview.hardware.gripper import SupportPlane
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


# ------------------------------------------------------------------------------------------------
# Geometry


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


def _flatness_reason(target: ExtractedTarget, cfg: CaptureGraspConfig) -> str:
    """Why the target is too flat to plan on (empty when it is not): the top of its kept points
    (their 95th percentile height above the support plane) does not clear the support's own
    measured noise band (:func:`~graspview.hardware.gripper.support_band`: 2.5 robust sigmas of
    the scene's heights within 2 cm of the plane, 4-8 mm; 0 for a support implied at the target's
    lowest point, of which nothing was measured).

    WHY: the support's own points scatter up to that band above the plane, so a target whose top
    stays inside it cannot be told from its support: the planner would close on a sliver of noise
    while the rest of the object is not even an obstacle. (The real shelf's chenille stems got such
    slivers from a plane fitted through the pack on a mirror floor, band 8 mm; the plane is now
    fitted again without the target's points where they are most of it,
    ``CaptureGraspConfig.support_refit_without_target``.) The extraction's cut
    (``cfg.plane_distance``) is not added to the band: every kept point already clears it, and
    adding it refused a 6.5 mm ruler on a clean table (band 4 mm) that the 2F-85 holds.
    """
    if target.height_m is None or target.support is None:
        return ""
    cut, noise = cfg.plane_distance, target.support.band
    if target.height_m >= noise:
        return ""
    share = 1.0 - target.above / max(1, target.masked)
    plane = (
        "support plane fitted on the scene"
        if target.support_source == "fitted"
        else "lowest of its points (no support was measured)"
    )
    dropped = target.masked - target.above
    return (
        f"too_flat: the target rises {1000 * target.height_m:.1f} mm above the {plane} (95 % of "
        f"its kept points), inside the support's {1000 * noise:.1f} mm noise band, and "
        f"{dropped} of its {target.masked} points "
        f"({share:.0%}) lie within {1000 * cut:.0f} mm of the plane or below it: the object is "
        "too flat to tell from its support in this geometry"
    )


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
            cloud = rgbd_cloud(capture, mask.mask, cfg)
    else:
        mask_in = mask.mask if capture.workspace is None else mask.mask & capture.workspace
        cloud = rgb_cloud(
            capture, mask_in, built.reconstructor, cfg, timer, built.segmenter, prompts.label,
            prompts,
        )  # fmt: skip
        if cloud.reference_mask is not None:  # the reference view redrawn by the view vote
            mask = replace(mask, mask=cloud.reference_mask, source=f"{mask.source}+view vote")
    T_base_cam0 = None if capture.T_base_cam is None else capture.T_base_cam[0]
    target = extract_capture_target(
        cloud.points_cam, cloud.target, T_base_cam0, cfg, timer, cloud.source_path
    )
    object_points = cloud.points_cam[target.indices]
    # 4. Grasps.
    grasps = _plan_grasps(
        object_points, cloud.points_cam, target, built.planner, backends["planner"], cfg, timer,
        view=(capture.depth, capture.K, mask.mask) if mode == "rgbd" else None,
    )  # fmt: skip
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
            mask = segment_image(segmenter, capture.images[0], prompts, capture.depth)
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
    unverified: int = 0  # not colliding, but removed by the single-view checks


def _plan_grasps(
    object_points: NDArray[np.float64],
    scene: NDArray[np.float64],
    target: ExtractedTarget,
    planner: Any,
    label: str,
    cfg: CaptureGraspConfig,
    timer: StageTimer,
    *,
    view: tuple[Any, NDArray[np.float64], NDArray[np.bool_]] | None = None,
) -> _Grasps:
    """Grasps on the object's points (none when it is too flat to tell from its support or its
    footprint, measured on all of its points that pass the outlier tests, is wider than the
    gripper opens), then the final collision check against the full-density scene cloud and, on
    one depth view (``view``: its depth image, intrinsics and target mask), the checks that a
    grasp neither pinches the one face that view sees nor closes on a side of the object it did
    not see end (:mod:`graspview.capture.grasp_checks`)."""
    from graspview.grasping.base import GraspSet, check_planner_output

    gravity_cam = -target.up_cam
    flat_note = _flatness_reason(target, cfg)
    whole = object_points if target.whole is None else scene[target.whole]
    # A flat target's reason says why; the sliver's footprint says nothing, so it is not measured.
    width_note, refuse = (
        ("", False) if flat_note else _width_reason(_footprint_m(whole, target.up_cam), planner)
    )
    with timer("plan"):
        if flat_note:
            planned = GraspSet.empty(flat_note)
        elif refuse:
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
        unverified = _Unverified.none(len(planned))
        if view is not None and len(planned):
            unverified = _unverified(planned, object_points, planner, view)
    kept = ~(colliding | unverified.one_sided | unverified.unseen)
    grasps_cam = planned[kept] if len(planned) else planned
    if len(planned) and not np.any(kept):
        grasps_cam = GraspSet.empty(_all_removed_reason(len(planned), colliding, unverified))
    reason = ""
    if len(grasps_cam) == 0:
        reason = grasps_cam.reason or planned.reason or "the planner found no grasp"
        if width_note and not refuse:
            reason = f"{width_note}: {reason}"
    else:
        grasps_cam = grasps_cam.sorted()
    n_unverified = int((~colliding & (unverified.one_sided | unverified.unseen)).sum())
    return _Grasps(planned, colliding, grasps_cam, reason, n_unverified)


@dataclass(frozen=True)
class _Unverified:
    """Planned grasps one depth view cannot vouch for: their far pad on the back of the seen face
    (``one_sided``), or a contact side the view did not see end (``unseen``, of which ``hidden``
    lay behind a nearer surface, ``outside`` outside the image and ``on_target`` on the target's
    mask without depth)."""

    one_sided: NDArray[np.bool_]
    unseen: NDArray[np.bool_]
    hidden: int = 0
    outside: int = 0
    on_target: int = 0

    @classmethod
    def none(cls, n: int) -> _Unverified:
        return cls(np.zeros(n, bool), np.zeros(n, bool))


def _unverified(
    planned: Any,
    object_points: NDArray[np.float64],
    planner: Any,
    view: tuple[Any, NDArray[np.float64], NDArray[np.bool_]],
) -> _Unverified:
    """Both single-view checks of :mod:`graspview.capture.grasp_checks` on the planner's gripper."""
    from graspview.capture.grasp_checks import one_sided_grasps, unseen_sides
    from graspview.hardware.gripper import ROBOTIQ_2F85

    geometry = getattr(planner, "geometry", None) or ROBOTIQ_2F85
    one_sided = one_sided_grasps(planned, object_points, geometry).mask
    sides = unseen_sides(planned, object_points, view[0], view[1], geometry, target_mask=view[2])
    return _Unverified(
        one_sided, sides.mask & ~one_sided, sides.occluded, sides.outside, sides.on_target
    )


def _all_removed_reason(
    n_planned: int, colliding: NDArray[np.bool_], unverified: _Unverified
) -> str:
    """Why none of ``n_planned`` grasps is left after the final checks: the collision check's
    count first, then the single-view checks' (each grasp counted once, by the first check that
    removed it)."""
    n_hit = int(colliding.sum())
    one = unverified.one_sided & ~colliding
    n_one, n_unseen = int(one.sum()), int((unverified.unseen & ~colliding & ~one).sum())
    if n_one == 0 and n_unseen == 0:
        return (
            f"all {n_planned} planned grasps collide with the full-density scene cloud or reach "
            "under the support"
        )
    parts = [f"of the {n_planned} planned grasps, {n_hit} collide with the full-density scene "
             "cloud or reach under the support"]  # fmt: skip
    if n_one:
        parts.append(
            f"one_sided: {n_one} would close their far pad on the back of the face this depth "
            "view sees (the far contact's measured surface faces the near pad), so the object's "
            "depth there is unmeasured and the far pad may be inside it"
        )
    if n_unseen:
        parts.append(
            f"unseen_side: {n_unseen} close on a side of the object this view did not see end "
            f"(of all the grasps this check flagged, {unverified.hidden} behind a nearer surface, "
            f"{unverified.outside} outside the image, {unverified.on_target} on the target's mask "
            "where the view has no depth): the object may go on under the pad"
        )
    return "; ".join(parts)


def _result(
    capture: Capture,
    mode: str,
    prompts: Any,
    mask: Any,
    backends: dict[str, str],
    cloud: SceneCloud,
    target: ExtractedTarget,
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
        n_unverified=grasps.unverified,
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
        "n_removed_by_view_checks": result.n_unverified,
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
