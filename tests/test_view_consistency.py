"""The cross-view vote on one object's masks (:mod:`graspview.perception.view_consistency`):
synthetic posed views of a plane with a square on it, and the real shelf views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspview.geometry.se3 import make_pose
from graspview.perception.view_consistency import (
    ViewConsistencyConfig,
    cross_view_support,
    refine_views,
)

H, W = 120, 160
K = np.array([[100.0, 0.0, 80.0], [0.0, 100.0, 60.0], [0.0, 0.0, 1.0]])
# Three cameras side by side, looking down +z at a plane 1 m away (depth 1 m everywhere).
POSES = np.stack([make_pose(t=[x, 0.0, 0.0]) for x in (0.0, 0.1, -0.1)])
SQUARE = (-0.15, -0.1, 0.15, 0.1)  # x0, y0, x1, y1 on the plane, metres in the base frame


def _square_mask(view: int) -> np.ndarray:
    """The square's pixels in a view (its corners projected through K at z = 1 m)."""
    x0, y0, x1, y1 = SQUARE
    cx = POSES[view][0, 3]
    u0, u1 = K[0, 0] * (x0 - cx) + K[0, 2], K[0, 0] * (x1 - cx) + K[0, 2]
    v0, v1 = K[1, 1] * y0 + K[1, 2], K[1, 1] * y1 + K[1, 2]
    cols, rows = np.meshgrid(np.arange(W), np.arange(H))
    return (cols >= u0) & (cols < u1) & (rows >= v0) & (rows < v1)


def _depths() -> list[np.ndarray]:
    return [np.ones((H, W)) for _ in POSES]


def test_a_blob_only_one_view_holds_is_voted_background() -> None:
    masks = [_square_mask(s) for s in range(3)]
    blob = np.zeros((H, W), bool)
    blob[10:25, 10:30] = True  # on the plane, beside the square: no other view's mask holds it
    masks[0] = masks[0] | blob
    region = np.ones((H, W), bool)
    support = cross_view_support(0, region, _depths(), masks, K, POSES)
    fg, bg = support.constraints()
    assert bg[15, 20] and not fg[15, 20]
    # The square is rows 50-69, columns 65-94 in view 0 and 10 px to the side in the others.
    core = np.zeros((H, W), bool)
    core[54:66, 70:90] = True
    assert fg[core].all() and not bg[core].any()
    # Near the square's boundary the projections lie within band_px of the other masks' edges
    # and do not vote either way.
    edge_col = int(np.nonzero(_square_mask(0)[60])[0].min())
    assert not fg[60, edge_col] and not bg[60, edge_col]


def test_views_that_do_not_see_a_point_do_not_vote() -> None:
    masks = [_square_mask(s) for s in range(3)]
    depths = _depths()
    # View 1 sees a nearer surface (0.5 m) over its whole left half: the plane is hidden there.
    depths[1][:, :80] = 0.5
    support = cross_view_support(0, np.ones((H, W), bool), depths, masks, K, POSES)
    # Pixel (60, 80) of view 0 lands at column 70 of view 1 (hidden) and column 90 of view 2.
    assert support.seen[60, 80] == 1
    # One voter is fewer than min_views (2): not judged.
    fg, bg = support.constraints()
    assert not fg[60, 80] and not bg[60, 80]
    fg1, _ = support.constraints(ViewConsistencyConfig(min_views=1))
    assert fg1[60, 80]


def test_pixels_without_depth_or_outside_the_region_get_no_vote() -> None:
    masks = [_square_mask(s) for s in range(3)]
    depths = _depths()
    depths[0][:, :40] = 0.0
    region = np.zeros((H, W), bool)
    region[:, :120] = True
    support = cross_view_support(0, region, depths, masks, K, POSES)
    assert support.seen[:, :36].sum() == 0  # no depth (filling reaches fill_px = 3 px only)
    assert support.seen[:, 120:].sum() == 0  # outside the region
    none = cross_view_support(0, region, [None, depths[1], depths[2]], masks, K, POSES)
    assert none.seen.sum() == 0


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="drop_share < keep_share"):
        ViewConsistencyConfig(keep_share=0.3, drop_share=0.5)
    with pytest.raises(ValueError, match="occlusion_m"):
        ViewConsistencyConfig(occlusion_m=-1.0)


def test_refine_views_cuts_a_blob_off_with_the_vote() -> None:
    """The second cut obeys the vote: a same-coloured blob the box takes in goes."""
    pytest.importorskip("cv2")
    from graspview.perception.base import Prompts
    from graspview.perception.grabcut import GrabCutSegmenter

    rng = np.random.default_rng(0)
    images, masks, prompts = [], [], []
    for s in range(3):
        img = np.clip(np.array([30, 110, 100]) + rng.normal(0, 8, (H, W, 3)), 0, 255)
        square = _square_mask(s)
        img[square] = (230, 200, 40)
        images.append(img.astype(np.uint8))
        masks.append(square)
        rows, cols = np.nonzero(square)
        box = [cols.min(), rows.min(), cols.max() + 1, 85.0]
        prompts.append(Prompts(boxes=np.array([box])))
    # View 0 also shows a yellow stripe right under the square, inside its (too tall) box: its own
    # cut takes the stripe in, the other views' masks do not hold it.
    images[0][70:85, 72:88] = (230, 200, 40)
    seg = GrabCutSegmenter()
    first = seg.segment(images[0], prompts[0], depth=_depths()[0]).mask
    assert first[80, 80]
    masks[0] = first
    refined = refine_views(seg, images, prompts, _depths(), masks, K, POSES)
    assert not refined[0][80, 80]
    assert refined[0][60, 80]
    assert refined[1] is not None and refined[1][60, 70] and not refined[1][78, 70]


SHELF = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "apc16-shelf-dev"
OUTLINES = Path(__file__).resolve().parents[1] / "data" / "annotations" / "apc16-shelf-dev.json"


@pytest.mark.slow
def test_posed_inputs_on_the_shelf_views() -> None:
    """Box prompts on the 10 real shelf views: the cross-view vote with the sensor's depth and
    with the depth mvs reconstructs from the folder's poses (posed RGB)."""
    if not (SHELF / "poses.json").exists():
        pytest.skip(f"real data not found at {SHELF}")
    pytest.importorskip("skimage")
    from graspview.bench.segment_quality import folder_cases, measure_posed, posed_views

    cases, _ = folder_cases(SHELF, reference=OUTLINES)
    rows = measure_posed(cases, posed_views(SHELF))

    def mean_iou(obj: str, input_name: str) -> float:
        values = [
            r["iou"]
            for r in rows
            if r["object"] == obj and r["input"] == input_name and r["prompt"] == "box"
        ]
        assert len(values) == 10
        return float(np.mean(values))

    stems, box = "creativity_chenille_stems", "kleenex_tissue_box"
    # Measured (see the README): stems 0.62 -> 0.67 (mvs depth, vote), 0.735 (sensor, vote);
    # tissue box 0.93 (mvs), 0.87 (sensor). The 0.8 on the stems is not reached.
    assert mean_iou(stems, "posed-rgb") > mean_iou(stems, "rgb+mvs") + 0.03
    assert mean_iou(stems, "posed-rgb") > 0.64
    assert mean_iou(stems, "posed-rgbd") > 0.71
    assert mean_iou(box, "posed-rgb") > 0.88
    assert mean_iou(box, "posed-rgbd") > 0.84


def test_the_bench_measures_the_posed_inputs_on_synthetic_views() -> None:
    pytest.importorskip("cv2")
    from graspview.bench.segment_quality import Case, PosedViews, measure_posed, summarise

    rng = np.random.default_rng(1)
    images, cases = [], []
    for s in range(3):
        img = np.clip(np.array([30, 110, 100]) + rng.normal(0, 8, (H, W, 3)), 0, 255)
        img[_square_mask(s)] = (230, 200, 40)
        images.append(img.astype(np.uint8))
        depth_s = np.ones((H, W), np.float32)
        cases.append(Case(f"v{s}", "square", images[-1], depth_s, _square_mask(s)))
    depth = tuple(np.ones((H, W), np.float32) for _ in range(3))
    posed = PosedViews(
        ids=("v0", "v1", "v2"),
        images=tuple(images),
        K=K,
        T_base_cam=POSES,
        sensor_depth=depth,
        mvs_depth=depth,
        mvs_wall_s=0.0,
    )
    rows = measure_posed(cases, posed)
    assert {r["input"] for r in rows} == {"rgb+mvs", "posed-rgb", "posed-rgbd"}
    assert len(rows) == 3 * 2 * 3  # views x prompts x inputs
    for s in summarise(rows):
        if s["prompt"] == "box":
            assert s["mean_iou"] > 0.9, s
    # Without sensor depth in the folder there is no posed-rgbd row.
    no_sensor = PosedViews(**{**posed.__dict__, "sensor_depth": (None, None, None)})
    assert "posed-rgbd" not in {r["input"] for r in measure_posed(cases, no_sensor)}


# --- The vote in the grasp path (graspview.capture.scene_cloud, CaptureGraspConfig.view_vote) ---


def _plane_reconstruction():
    """A Reconstruction of the three plane views as ``mvs`` gives one (metric, grid = image)."""
    from graspview.geometry.se3 import inv_pose, transform_points
    from graspview.perception.base import Reconstruction
    from graspview.pointcloud.unproject import point_map

    T_cam_model = np.stack([inv_pose(POSES[s]) @ POSES[0] for s in range(3)])
    points = [
        transform_points(inv_pose(T_cam_model[s]), point_map(np.ones((H, W)), K).reshape(-1, 3))
        for s in range(3)
    ]
    return Reconstruction(
        depth=np.ones((3, H, W), np.float32),
        confidence=np.ones((3, H, W), np.float32),
        points_model=np.stack(points).reshape(3, H, W, 3).astype(np.float32),
        T_cam_model=T_cam_model,
        K=np.tile(K, (3, 1, 1)),
        grid_hw=(H, W),
        input_hw=(H, W),
        is_metric=True,
        source="plane (test)",
    )


def _plane_capture():
    """The three plane views as a capture; view 0 also shows a yellow stripe under the square,
    inside its (too tall) box prompt, that no other view shows."""
    from graspview.capture.io import Capture

    rng = np.random.default_rng(0)
    images = []
    for s in range(3):
        img = np.clip(np.array([30, 110, 100]) + rng.normal(0, 8, (H, W, 3)), 0, 255)
        img[_square_mask(s)] = (230, 200, 40)
        images.append(img.astype(np.uint8))
    images[0][70:85, 72:88] = (230, 200, 40)
    paths = tuple(Path(f"view{s}.png") for s in range(3))
    return Capture(tuple(images), paths, K, Path("K.json"), T_base_cam=POSES)


class _ColourOnly:
    """grabcut without the certain pixels: a segmenter the vote cannot steer."""

    name = "colour only (test)"
    accepts_depth = True

    def __init__(self) -> None:
        from graspview.perception.grabcut import GrabCutSegmenter

        self.inner = GrabCutSegmenter()

    def segment(self, image, prompts, depth=None):
        return self.inner.segment(image, prompts, depth=depth)


@pytest.mark.parametrize("vote", ["off", "others", "all"])
def test_the_grasp_paths_view_masks_obey_the_vote_when_asked(vote: str) -> None:
    pytest.importorskip("cv2")
    from graspview.capture.result import CaptureGraspConfig
    from graspview.capture.scene_cloud import _view_masks
    from graspview.perception.base import Prompts
    from graspview.perception.grabcut import GrabCutSegmenter
    from graspview.timing import StageTimer

    capture, recon = _plane_capture(), _plane_reconstruction()
    rows, cols = np.nonzero(_square_mask(0))
    prompts = Prompts(boxes=np.array([[cols.min(), rows.min(), cols.max() + 1, 85.0]]))
    seg = GrabCutSegmenter()
    first = seg.segment(capture.images[0], prompts).mask
    assert first[80, 80]  # view 0's own cut takes the stripe in
    timer = StageTimer()
    cfg = CaptureGraspConfig(view_vote=vote)
    views = _view_masks(capture, recon, 1.0, first, prompts, seg, cfg, timer, "square")
    assert [r.view for r in views.records] == [1, 2]
    assert all(r.segmented and r.prompts is not None for r in views.records)
    assert views.masks_grid[0] is not None
    if vote == "off":
        assert views.reference_mask is None and views.notes == ()
        assert views.masks_grid[0][80, 80]
        assert "view_vote" not in timer.as_dict()
        assert all(r.mask.source == "grabcut" for r in views.records)
        return
    assert "view_vote" in timer.as_dict()
    for r in views.records:
        assert r.mask.source.endswith("+view vote")
        assert np.array_equal(views.masks_grid[r.view], r.mask.mask)
        assert _iou(r.mask.mask, _square_mask(r.view)) > 0.8
    if vote == "others":  # the reference view keeps its own cut (and votes with it)
        assert views.reference_mask is None and views.masks_grid[0][80, 80]
        return
    # The other two views' masks do not hold the stripe: the second cut drops it, keeps the square.
    assert views.reference_mask is not None
    assert not views.reference_mask[80, 80] and views.reference_mask[60, 80]
    assert not views.masks_grid[0][80, 80] and views.masks_grid[0][60, 80]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def test_the_vote_is_skipped_with_a_note_where_it_cannot_run() -> None:
    pytest.importorskip("cv2")
    from graspview.capture.result import CaptureGraspConfig
    from graspview.capture.scene_cloud import _view_masks
    from graspview.perception.base import Prompts
    from graspview.perception.view_consistency import ViewConsistencyConfig
    from graspview.timing import StageTimer

    capture, recon = _plane_capture(), _plane_reconstruction()
    rows, cols = np.nonzero(_square_mask(0))
    prompts = Prompts(boxes=np.array([[cols.min(), rows.min(), cols.max() + 1, 85.0]]))
    seg = _ColourOnly()
    first = seg.segment(capture.images[0], prompts).mask
    cfg = CaptureGraspConfig(view_vote="all")
    views = _view_masks(capture, recon, 1.0, first, prompts, seg, cfg, StageTimer(), "")
    assert views.reference_mask is None and views.masks_grid[0][80, 80]
    assert views.notes == ("cross-view vote skipped: the segmenter 'colour only (test)' takes no "
                           "certain pixels",)  # fmt: skip
    # Three views with masks are too few voters when each pixel needs three others to judge it.
    from graspview.perception.grabcut import GrabCutSegmenter

    strict = CaptureGraspConfig(
        view_vote="all", view_consistency=ViewConsistencyConfig(min_views=3)
    )
    views = _view_masks(
        capture, recon, 1.0, first, prompts, GrabCutSegmenter(), strict, StageTimer(), ""
    )
    assert views.reference_mask is None
    assert views.notes == ("cross-view vote skipped: only 3 views have a mask (need 4)",)


def test_the_view_vote_setting_is_checked_and_passed_by_the_cli(monkeypatch) -> None:
    from typer.testing import CliRunner

    import graspview.commands.grasp as gc
    from graspview.capture.result import CaptureGraspConfig
    from graspview.cli import app

    assert CaptureGraspConfig().view_vote == "off"
    with pytest.raises(ValueError, match="view_vote must be one of"):
        CaptureGraspConfig(view_vote="yes")
    seen = {}

    def fake(*args, config=None, **kwargs):
        seen["config"] = config
        return 0

    monkeypatch.setattr(gc, "grasp_command", fake)
    out = CliRunner().invoke(app, ["grasp", "--rgb", "a.png", "--view-vote", "others"])
    assert out.exit_code == 0, out.output
    assert seen["config"].view_vote == "others"
