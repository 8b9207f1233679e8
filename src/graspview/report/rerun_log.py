"""An episode as a rerun recording (``episode.rrd``), for the ``viz`` extra (``rerun-sdk``).

Entity layout (base frame = ``world``, z up; cameras in OpenCV axes, RDF):

- ``world/views/{i}``: the captured view's ``T_base_cam`` (Transform3D), ``.../image`` its Pinhole
  with the RGB and the target mask (SegmentationImage); timeline ``view`` = i.
- ``world/nbv/step_{s}/cand_{j}``: every NBV candidate pose, with its rendering when kept;
  timeline ``nbv_step`` = s.
- ``world/cloud/scene`` and ``world/cloud/target``: the fused cloud and the target's points.
- ``world/grasp``: the chosen grasp's gripper wireframe (2F-85-like) in the base frame.
- ``result``: the episode record as JSON text.

Written against the documented rerun Python API (``RecordingStream``, ``Transform3D``,
``Pinhole``, ``Image``, ``SegmentationImage``, ``Points3D``, ``LineStrips3D``, ``TextDocument``).
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from graspview.episode import EpisodeArtifacts, EpisodeResult
from graspview.errors import require

__all__ = ["write_rerun"]


def _set_sequence(rec: Any, timeline: str, value: int) -> None:
    # rerun >= 0.23 has set_time(name, sequence=...); older releases have set_time_sequence.
    if hasattr(rec, "set_time"):
        rec.set_time(timeline, sequence=int(value))
    else:
        rec.set_time_sequence(timeline, int(value))


def _log_camera(
    rr: Any, rec: Any, entity: str, T_base_cam: Any, K: Any, hw: tuple[int, int] | None
) -> None:
    T = np.asarray(T_base_cam, dtype=np.float64)
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    if K is not None and hw is not None:
        rec.log(
            f"{entity}/image",
            rr.Pinhole(
                image_from_camera=np.asarray(K, dtype=np.float64),
                width=int(hw[1]),
                height=int(hw[0]),
                camera_xyz=rr.ViewCoordinates.RDF,
            ),
        )


def write_rerun(result: EpisodeResult, artifacts: EpisodeArtifacts | None, path: Path) -> Path:
    """Write the episode to the rerun recording ``path`` (parents created) and return the path.

    Raises :class:`graspview.errors.MissingExtraError` (naming the ``viz`` extra) without
    ``rerun-sdk``.
    """
    rr = require("rerun", feature="rerun recording", extra="viz")
    art = artifacts if artifacts is not None else EpisodeArtifacts()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = _new_recording(rr)
    rec.save(str(out))

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("result", rr.TextDocument(json.dumps(result.to_dict(), indent=2)), static=True)
    _log_views(rr, rec, result, art)
    _log_nbv_steps(rr, rec, result, art)
    _log_clouds(rr, rec, art)
    _log_grasp(rr, rec, result, art)
    rec.flush()
    return out


def _new_recording(rr: Any) -> Any:
    """A recording stream with a fresh recording id."""
    # A fresh recording id per file: without one, every recording of a process shares a default id
    # and a viewer merges them.
    recording_id = str(uuid.uuid4())
    try:
        return rr.RecordingStream(application_id="graspview", recording_id=recording_id)
    except TypeError:  # rerun < 0.20: RecordingStream wraps a native handle; use the factory
        return rr.new_recording("graspview", recording_id=recording_id)


def _log_views(rr: Any, rec: Any, result: EpisodeResult, art: EpisodeArtifacts) -> None:
    """Each captured view: its camera, its image and its target mask (timeline ``view``)."""
    K = art.K
    for i in range(max(len(art.captured_rgb), len(result.views))):
        _set_sequence(rec, "view", i)
        if i < len(art.T_base_cam):
            T_base_cam = np.asarray(art.T_base_cam[i], dtype=np.float64)
        elif i < len(result.views):
            T_base_cam = np.asarray(result.views[i].T_base_cam, dtype=np.float64)
        else:
            continue
        rgb = art.captured_rgb[i] if i < len(art.captured_rgb) else None
        hw = None if rgb is None else (int(rgb.shape[0]), int(rgb.shape[1]))
        entity = f"world/views/{i}"
        _log_camera(rr, rec, entity, T_base_cam, K, hw)
        if rgb is not None:
            rec.log(f"{entity}/image/rgb", rr.Image(np.ascontiguousarray(rgb[:, :, :3])))
        if i < len(art.captured_masks):
            mask = np.asarray(art.captured_masks[i]).astype(np.uint8)
            rec.log(f"{entity}/image/target_mask", rr.SegmentationImage(mask))


def _log_nbv_steps(rr: Any, rec: Any, result: EpisodeResult, art: EpisodeArtifacts) -> None:
    """Every NBV candidate: its camera, its rendering when kept, and a labelled centre point
    (timeline ``nbv_step``)."""
    K = art.K
    for s, step in enumerate(result.nbv_steps):
        _set_sequence(rec, "nbv_step", s)
        images = art.candidate_images[s] if s < len(art.candidate_images) else ()
        for j, cand in enumerate(step.candidates):
            entity = f"world/nbv/step_{s}/cand_{j}"
            im = images[j] if j < len(images) else None
            hw = None if im is None else (int(im.rgb.shape[0]), int(im.rgb.shape[1]))
            _log_camera(rr, rec, entity, cand.T_base_cam, K, hw)
            if im is not None:
                rec.log(
                    f"{entity}/image/rendering", rr.Image(np.ascontiguousarray(im.rgb[:, :, :3]))
                )
            label = f"S={cand.score:.3f}" if cand.feasible else f"infeasible: {cand.reason}"
            if step.chosen == j:
                label += " (chosen)"
            colour = (
                (40, 200, 60)
                if step.chosen == j
                else ((80, 140, 255) if cand.feasible else (150, 150, 150))
            )
            position = np.asarray(cand.T_base_cam, dtype=np.float64)[:3, 3]
            rec.log(
                f"{entity}/centre",
                rr.Points3D([position], colors=[colour], radii=0.008, labels=[label]),
            )


def _log_clouds(rr: Any, rec: Any, art: EpisodeArtifacts) -> None:
    """The fused scene cloud and the target's points."""
    if art.fused_points_base is not None and len(art.fused_points_base):
        colors = None if art.fused_colors is None else np.asarray(art.fused_colors, dtype=np.uint8)
        rec.log(
            "world/cloud/scene",
            rr.Points3D(
                np.asarray(art.fused_points_base, dtype=np.float32), colors=colors, radii=0.002
            ),
            static=True,
        )
    if art.object_points_base is not None and len(art.object_points_base):
        rec.log(
            "world/cloud/target",
            rr.Points3D(
                np.asarray(art.object_points_base, dtype=np.float32),
                colors=[(255, 40, 200)],
                radii=0.003,
            ),
            static=True,
        )


def _log_grasp(rr: Any, rec: Any, result: EpisodeResult, art: EpisodeArtifacts) -> None:
    """The chosen grasp's gripper wireframe, when there is one."""
    from graspview.report.figures import gripper_wireframe_tcp

    T_base_tcp = art.grasp_T_base_tcp
    if T_base_tcp is None and result.chosen_grasp is not None:
        T_base_tcp = np.asarray(result.chosen_grasp.T_base_tcp, dtype=np.float64)
    if T_base_tcp is not None:
        from graspview.geometry import transform_points

        if art.grasp_width_m is not None:
            width = float(art.grasp_width_m)
        elif result.chosen_grasp is not None:
            width = result.chosen_grasp.width_m
        else:
            width = 0.085  # fully open 2F-85
        strips = [transform_points(T_base_tcp, pl) for pl in gripper_wireframe_tcp(width)]
        rec.log("world/grasp", rr.LineStrips3D(strips, colors=[(40, 255, 60)]), static=True)
