"""Every posed view segmented: prompts carried from the reference view through the geometry
(:mod:`graspview.perception.prompt_transfer`), masks fused (``graspview grasp``, RGB path)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from graspview.capture.grasp import grasp_from_capture, write_outputs
from graspview.capture.io import load_capture
from graspview.capture.result import CaptureGraspConfig
from graspview.perception.base import EmptyMaskError, Prompts, Reconstruction
from graspview.perception.prompt_transfer import (
    PromptTransferConfig,
    mask_agreement,
    transfer_prompts,
)

pytest.importorskip("cv2")

from test_grasp_command import TrueDepthUpToScale, _check_mango_grasp

MANGO = 0  # the mango's id in the simulator's segmentation


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def _capture(v: dict):
    return load_capture(v["paths"], intrinsics=v["dir"] / "K.json", poses=v["dir"] / "poses.json")


class CountingSegmenter:
    """grabcut, counting its calls; ``fail_after``: raise EmptyMaskError from that call on."""

    name = "grabcut (counted)"
    accepts_depth = True

    def __init__(self, fail_after: int | None = None) -> None:
        from graspview.perception.grabcut import GrabCutSegmenter

        self.inner = GrabCutSegmenter()
        self.calls: list[Prompts] = []
        self.depths: list[object] = []
        self.fail_after = fail_after

    def segment(self, image, prompts, depth=None):
        self.calls.append(prompts)
        self.depths.append(depth)
        if self.fail_after is not None and len(self.calls) > self.fail_after:
            raise EmptyMaskError("refused for the test")
        return self.inner.segment(image, prompts, depth=depth)


@pytest.fixture(scope="module")
def all_views_run(posed_views):
    v = posed_views
    seg = CountingSegmenter()
    result = grasp_from_capture(
        _capture(v), prompt_box=v["box"], geometry=TrueDepthUpToScale(v), segmenter=seg
    )
    return result, seg


def test_every_view_gets_a_mask_close_to_the_truth(all_views_run, posed_views) -> None:
    from graspview.bench.segment_quality import box_prompt
    from graspview.perception.grabcut import GrabCutSegmenter

    v = posed_views
    result, seg = all_views_run
    assert [r.view for r in result.views] == [0, 1, 2]
    assert all(r.segmented for r in result.views), [r.note for r in result.views]
    assert len(seg.calls) == 3
    # RGB only, as the reference view (segment_views_depth is off by default).
    assert all(d is None for d in seg.depths)
    grabcut = GrabCutSegmenter()
    for r in result.views[1:]:
        truth = v["segs"][r.view] == MANGO
        assert r.prompt == "transferred" and r.agreement is not None and r.agreement > 0.8
        # The transferred box holds the whole true mango (truth drawn by the simulator).
        x0, y0, x1, y1 = r.box
        rows, cols = np.nonzero(truth)
        assert x0 <= cols.min() and y0 <= rows.min() and cols.max() < x1 and rows.max() < y1
        # Close to grabcut from a box drawn around the true mango in that view (8 px margin, as
        # the user's box in view 0). Measured: 0.959 / 0.955 against 1.0 / 0.955 drawn, and 0.98
        # in the reference view.
        b = box_prompt(truth) + np.array([-8.0, -8.0, 8.0, 8.0])
        drawn = _iou(grabcut.segment(_image(v, r.view), Prompts(boxes=b[None])).mask, truth)
        iou = _iou(r.mask.mask, truth)
        assert iou >= 0.9, (r.view, iou)
        assert iou >= drawn - 0.08, (r.view, iou, drawn)


def _image(v: dict, view: int) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(v["paths"][view]).convert("RGB"))


def test_the_reconstructions_depth_is_passed_on_when_asked(posed_views) -> None:
    v = posed_views
    seg = CountingSegmenter()
    cfg = CaptureGraspConfig(segment_views_depth=True)
    result = grasp_from_capture(
        _capture(v), prompt_box=v["box"], geometry=TrueDepthUpToScale(v), segmenter=seg, config=cfg
    )
    assert all(r.segmented for r in result.views)
    assert seg.depths[0] is None  # the reference view is cut before the reconstruction
    for s in (1, 2):
        depth, true = seg.depths[s], v["depths"][s]
        assert depth.shape == true.shape
        both = (depth > 0) & np.isfinite(true) & (true > 0)
        assert both.mean() > 0.9
        # Metric (the scale applied) and on the right pixels.
        assert np.abs(depth[both] - true[both]).max() < 1e-4


def test_all_views_grasp_end_to_end_and_record_the_views(
    all_views_run, posed_views, tmp_path: Path
) -> None:
    result, _ = all_views_run
    _check_mango_grasp(result, posed_views)
    assert "view_segmentation" in result.timings_ms
    paths = write_outputs(result, tmp_path / "out")
    record = json.loads(paths["grasps.json"].read_text())["views"]
    assert [r["view"] for r in record] == [0, 1, 2]
    assert all(r["segmented"] for r in record)
    assert [r["mask_area_px"] for r in record] == [r.mask.area for r in result.views]
    assert [r["prompt"] for r in record] == ["user", "transferred", "transferred"]


def test_the_view_vote_runs_in_the_grasp_path_end_to_end(posed_views, tmp_path: Path) -> None:
    # --view-vote all on the three sim views: every mask is cut again under the other two's vote
    # (the reference's too, which becomes the result's mask), and the mango is still grasped.
    from graspview.perception.grabcut import GrabCutSegmenter

    v = posed_views
    cfg = CaptureGraspConfig(view_vote="all")
    result = grasp_from_capture(
        _capture(v),
        prompt_box=v["box"],
        geometry=TrueDepthUpToScale(v),
        segmenter=GrabCutSegmenter(),
        config=cfg,
    )
    _check_mango_grasp(result, posed_views)
    assert "view_vote" in result.timings_ms
    assert not any("vote skipped" in n for n in result.notes), result.notes
    assert result.mask.source.endswith("+view vote")
    assert result.views[0].mask is result.mask
    for r in result.views:
        assert r.view == 0 or r.mask.source.endswith("+view vote")
        assert _iou(r.mask.mask, v["segs"][r.view] == MANGO) >= 0.9, r.view
    record = json.loads(write_outputs(result, tmp_path / "out")["grasps.json"].read_text())
    assert [r["mask_area_px"] for r in record["views"]] == [r.mask.area for r in result.views]


def test_all_views_is_deterministic(all_views_run, posed_views) -> None:
    # GrabCut's colour models start from OpenCV's process-wide RNG: a second run in the same
    # process must still cut the same masks and plan the same grasps.
    v = posed_views
    first, _ = all_views_run
    again = grasp_from_capture(
        _capture(v), prompt_box=v["box"], geometry=TrueDepthUpToScale(v), segmenter="grabcut"
    )
    for a, b in zip(first.views, again.views, strict=True):
        assert np.array_equal(a.mask.mask, b.mask.mask)
    assert np.array_equal(first.grasps_cam.array, again.grasps_cam.array)


def test_reference_mode_reproduces_the_single_mask_fusion(posed_views) -> None:
    from graspview.alignment.view_fusion import fuse_scene
    from graspview.geometry.se3 import inv_pose, transform_points

    v = posed_views
    seg = CountingSegmenter()
    capture = _capture(v)
    cfg = CaptureGraspConfig(segment_views="reference")
    geometry = TrueDepthUpToScale(v)
    result = grasp_from_capture(
        capture, prompt_box=v["box"], geometry=geometry, segmenter=seg, config=cfg
    )
    assert len(seg.calls) == 1 and [r.view for r in result.views] == [0]
    _check_mango_grasp(result, v)
    # The fused cloud and its labels are what the fusion gives the reference mask alone.
    recon = geometry.reconstruct(list(capture.images))
    fused = fuse_scene(
        recon,
        result.scale,
        capture.T_base_cam,
        list(capture.images),
        [recon.mask_to_grid(result.mask.mask), None, None],
    )
    points_cam = transform_points(inv_pose(capture.T_base_cam[0]), fused.points_base)
    assert np.array_equal(points_cam, result.scene_points_cam)
    target = {tuple(p) for p in points_cam[fused.target]}
    assert len(result.object_points_cam) > 0
    # Every extracted object point is one of those fused target points.
    assert all(tuple(p) in target for p in result.object_points_cam)
    with pytest.raises(ValueError, match="segment_views"):
        CaptureGraspConfig(segment_views="some")


def test_a_view_without_the_target_gets_no_mask_and_a_note(posed_views, tmp_path: Path) -> None:
    v = posed_views
    away = v["away"]
    assert not (away["seg"] == MANGO).any()  # the mango is out of that view's frame
    poses = json.loads((v["dir"] / "poses.json").read_text())["T_base_cam"]
    poses[away["path"].name] = away["pose"].tolist()
    (tmp_path / "poses.json").write_text(json.dumps({"T_base_cam": poses}))
    capture = load_capture(
        [*v["paths"], away["path"]], intrinsics=v["dir"] / "K.json", poses=tmp_path / "poses.json"
    )
    four = dict(v, poses=[*v["poses"], away["pose"]], depths=[*v["depths"], away["depth"]])
    result = grasp_from_capture(capture, prompt_box=v["box"], geometry=TrueDepthUpToScale(four))
    assert [r.segmented for r in result.views] == [True, True, True, False]
    last = result.views[3]
    assert last.mask is None and last.prompt == "none" and "target not visible" in last.note
    assert any(n.startswith("view 3 ") and "not visible" in n for n in result.notes)
    _check_mango_grasp(result, v)  # the other views still give the grasp


def test_a_view_whose_segmentation_fails_is_a_note_not_a_failure(posed_views) -> None:
    v = posed_views
    seg = CountingSegmenter(fail_after=1)  # the reference view is cut; every other view refused
    result = grasp_from_capture(
        _capture(v), prompt_box=v["box"], geometry=TrueDepthUpToScale(v), segmenter=seg
    )
    assert len(seg.calls) == 3
    assert [r.segmented for r in result.views] == [True, False, False]
    assert all("segmentation failed: refused for the test" in r.note for r in result.views[1:])
    _check_mango_grasp(result, v)


# -- the transfer on its own: a flat patch seen by two cameras ------------------------------------


def _two_view_recon(
    depth1: np.ndarray, *, patch_z: float = 0.5
) -> tuple[Reconstruction, np.ndarray]:
    """View 0 looks at a fronto-parallel plane at ``patch_z``; view 1 is 5 cm to its right,
    seeing ``depth1``. Metric, 64 x 80 grid, input images 128 x 160 (grid = half size)."""
    H, W = 64, 80
    K = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 31.5], [0.0, 0.0, 1.0]])
    T1 = np.eye(4)
    T1[0, 3] = 0.05
    depth = np.stack([np.full((H, W), patch_z), depth1]).astype(np.float32)
    T_cam_model = np.stack([np.eye(4), np.linalg.inv(T1)])
    recon = Reconstruction(
        depth=depth,
        confidence=np.ones((2, H, W), np.float32),
        points_model=np.zeros((2, H, W, 3), np.float32),
        T_cam_model=T_cam_model,
        K=np.stack([K, K]),
        grid_hw=(H, W),
        input_hw=(2 * H, 2 * W),
        is_metric=True,
    )
    return recon, np.stack([np.eye(4), T1])


def test_transferred_box_is_the_patch_seen_from_the_other_camera() -> None:
    recon, T = _two_view_recon(np.full((64, 80), 0.5))
    mask = np.zeros((64, 80), bool)
    mask[20:40, 30:50] = True
    cfg = PromptTransferConfig(margin_fraction=0.0, margin_px=0.0, with_point=False)
    (t,) = transfer_prompts(recon, 1.0, T, mask, min_relative_confidence=0.3, config=cfg)
    assert t.view == 1 and t.prompts is not None and t.n_occluded == 0
    # The camera moved 5 cm right: the patch moves fx * 0.05 / 0.5 = 6 grid px left, and the
    # input image is twice the grid (input u = 2 * grid u + 0.5).
    x0, y0, x1, y1 = t.prompts.boxes[0]
    assert x0 == pytest.approx(2 * (30 - 6) + 0.5 - 1.0)  # half a grid pixel of margin
    assert x1 == pytest.approx(2 * (49 - 6) + 0.5 + 1.0 + 1.0)
    assert y0 == pytest.approx(2 * 20 + 0.5 - 1.0) and y1 == pytest.approx(2 * 39 + 0.5 + 2.0)
    inside = np.zeros((128, 160), bool)
    inside[40:80, 48:88] = True
    assert mask_agreement(inside, t.uv) == 1.0
    assert mask_agreement(~inside, t.uv) == 0.0


def test_a_target_hidden_behind_a_nearer_surface_gets_no_prompt() -> None:
    wall = np.full((64, 80), 0.3)  # view 1 sees a surface 20 cm in front of the patch
    recon, T = _two_view_recon(wall)
    mask = np.zeros((64, 80), bool)
    mask[20:40, 30:50] = True
    (t,) = transfer_prompts(recon, 1.0, T, mask, min_relative_confidence=0.3)
    assert t.prompts is None and t.n_in_frame == 400 and t.n_occluded == 400
    assert "hidden behind nearer surfaces" in t.note
    # Within the depth tolerance (3 % + 1 cm) it stays visible; no depth there cannot tell.
    for depth1 in (np.full((64, 80), 0.49), np.zeros((64, 80))):
        recon, T = _two_view_recon(depth1)
        (t,) = transfer_prompts(recon, 1.0, T, mask, min_relative_confidence=0.3)
        assert t.prompts is not None and t.n_occluded == 0


def test_sample_to_input_inverts_sample_to_grid() -> None:
    recon, _ = _two_view_recon(np.full((64, 80), 0.5))
    grid = np.arange(64 * 80, dtype=np.float64).reshape(64, 80)
    up = recon.sample_to_input(grid)
    assert up.shape == (128, 160)
    assert np.array_equal(recon.sample_to_grid(up), grid)
    # A crop: the input's first 20 columns lie left of the grid.
    crop = np.array([[0.5, 0.0, -10.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])
    out = replace(recon, input_to_grid=crop).sample_to_input(grid, fill=-1.0)
    assert (out[:, :20] == -1.0).all() and np.array_equal(out[:, 20:22], up[:, :2])


def test_grasp_cli_documents_and_passes_segment_views(monkeypatch) -> None:
    from typer.testing import CliRunner

    import graspview.commands.grasp as gc
    from graspview.cli import app

    page = CliRunner().invoke(app, ["grasp", "--help"], env={"COLUMNS": "200"}).output
    assert "--segment-views" in page and "reference" in page
    seen = {}

    def fake(*args, config=None, **kwargs):
        seen["config"] = config
        return 0

    monkeypatch.setattr(gc, "grasp_command", fake)
    out = CliRunner().invoke(app, ["grasp", "--rgb", "a.png", "--segment-views", "reference"])
    assert out.exit_code == 0, out.output
    assert seen["config"].segment_views == "reference"


def _shelf_tissue_box() -> tuple[Any, list[np.ndarray], list[float]]:
    """The ten real shelf views (RGB and poses), each view's hand-drawn tissue-box outline, and the
    box of its outline in view 0 (the prompt); skips where ``../shared`` is absent."""
    from graspview.bench.segment_quality import box_prompt, load_polygons

    root = Path(__file__).resolve().parents[1]
    data = root.parent / "shared" / "data" / "apc16-shelf-dev"
    if not (data / "poses.json").is_file():
        pytest.skip(f"real posed views not found at {data}")
    names = json.loads((data / "poses.json").read_text())["images"]
    capture = load_capture(
        [data / "rgb" / n for n in names], intrinsics=data / "K.json", poses=data / "poses.json"
    )
    outlines = load_polygons(root / "data" / "annotations" / "apc16-shelf-dev.json", capture.hw)
    per_view = [outlines[n.split(".")[0]]["kleenex_tissue_box"] for n in names]
    return capture, per_view, box_prompt(per_view[0]).tolist()


@pytest.mark.slow
def test_transferred_masks_on_real_shelf_views() -> None:
    # The tissue box of the ten real shelf views (mvs geometry), prompted by the box of its
    # hand-drawn outline in view 0; every other view is cut from the transferred prompt. Measured
    # (IoU against the outlines): 0.93 in view 0; the nine others 0.73-0.94, mean 0.86.
    from graspview.bench.segment_quality import scores

    capture, outline, box = _shelf_tissue_box()
    result = grasp_from_capture(capture, prompt_box=box, geometry="mvs")
    assert all(r.segmented for r in result.views), [r.note for r in result.views]
    ious = [scores(r.mask.mask, outline[r.view])["iou"] for r in result.views]
    assert ious[0] > 0.88
    assert np.mean(ious[1:]) > 0.8 and min(ious[1:]) > 0.65, ious


class _ReconstructedOnce:
    """A geometry backend that reconstructs on its first call and answers every later call with
    that reconstruction (the same images in each run of a test)."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.recon = inner, inner.name, None

    def reconstruct(self, images, hints=None):
        if self.recon is None:
            self.recon = self.inner.reconstruct(images, hints)
        return self.recon


@pytest.mark.slow
def test_the_view_vote_on_real_shelf_views() -> None:
    # The tissue box of the ten real shelf views (mvs geometry), from the box of its outline in
    # view 0, without and with the cross-view vote on the nine transferred views. Measured
    # 2026-12-22 on the merged code (the hand-eye pose prior; README): mean IoU of the nine
    # 0.868 -> 0.872 (view 1 0.858 -> 0.907, view 6 0.826 -> 0.809; with the pose refinement
    # before it 0.860 -> 0.871, view 1 0.727 -> 0.909); view 0 keeps its own cut (0.927); the box
    # is refused either way.
    from graspview.bench.segment_quality import scores
    from graspview.capture.grasp import _backend

    capture, outline, box = _shelf_tissue_box()
    geometry = _ReconstructedOnce(_backend("geometry", "mvs", {})[0])
    voted = CaptureGraspConfig(view_vote="others")
    off = grasp_from_capture(capture, prompt_box=box, geometry=geometry)
    vote = grasp_from_capture(capture, prompt_box=box, geometry=geometry, config=voted)
    for result in (off, vote):  # "too_wide: ... wider in every direction than the gripper's ..."
        assert not result.ok and result.reason.startswith("too_wide"), result.reason
        assert "than the gripper's 85 mm opening" in result.reason
        assert all(r.segmented for r in result.views), [r.note for r in result.views]
    assert "view_vote" in vote.timings_ms and "view_vote" not in off.timings_ms
    assert np.array_equal(vote.mask.mask, off.mask.mask)
    assert all(r.mask.source.endswith("+view vote") for r in vote.views[1:])

    def ious(result) -> list[float]:
        return [scores(r.mask.mask, outline[r.view])["iou"] for r in result.views]

    before, after = ious(off), ious(vote)
    assert np.mean(after[1:]) > 0.85 and min(after[1:]) > 0.75, after
    assert np.mean(after[1:]) > np.mean(before[1:]), (before, after)
    assert after[1] > before[1] + 0.03, (before, after)  # the view the vote mends most
