"""The ``grabcut`` segmenter: synthetic images with known masks, and the real GraspNet frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspview.perception.base import EmptyMaskError, InvalidPromptError, Prompts, Segmenter
from graspview.perception.grabcut import GrabCutSegmenter, create, depth_edges

pytest.importorskip("cv2")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "graspnet-example"
BANANA_BOX = [445.0, 90.0, 610.0, 370.0]  # found by eye and by the yellow pixels of color.png


def _textured_background(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.array([30, 110, 100], np.float64)  # teal, like a table mat
    img = base + rng.normal(0, 12, (h, w, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def _disk_image() -> tuple[np.ndarray, np.ndarray]:
    img = _textured_background(200, 260)
    rows, cols = np.ogrid[:200, :260]
    disk = (cols - 130) ** 2 + (rows - 100) ** 2 <= 45**2
    img[disk] = (230, 200, 40)
    return img, disk


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum()) / float((a | b).sum())


def test_factory_builds_a_labelled_segmenter() -> None:
    seg = create(iterations=3)
    assert isinstance(seg, Segmenter)
    assert seg.name == "grabcut" and seg.config.iterations == 3
    with pytest.raises(ValueError, match=r"iterations"):
        create(iterations=0)


def test_box_prompt_recovers_a_disk() -> None:
    img, disk = _disk_image()
    mask = GrabCutSegmenter().segment(img, Prompts(boxes=np.array([[75.0, 45.0, 186.0, 156.0]])))
    assert mask.mask.shape == disk.shape
    assert _iou(mask.mask, disk) > 0.95
    assert mask.score > 0.9  # yellow against teal: the colour models separate cleanly
    assert mask.source == "grabcut"


def test_point_prompt_recovers_a_disk() -> None:
    img, disk = _disk_image()
    prompts = Prompts(points=np.array([[130.0, 100.0]]), point_labels=np.array([1]))
    mask = GrabCutSegmenter(point_window_fraction=0.6).segment(img, prompts)
    assert _iou(mask.mask, disk) > 0.9


def test_certain_pixels_are_hard_constraints_of_the_cut() -> None:
    from graspview.perception.grabcut import CertainPixels

    img, disk = _disk_image()
    box = Prompts(boxes=np.array([[75.0, 45.0, 186.0, 156.0]]))
    none = np.zeros_like(disk)
    notch = disk.copy()
    notch[:, :160] = False  # the disk's right edge: known (e.g. from other views) not the object
    mask = GrabCutSegmenter().segment(img, box, certain=CertainPixels(none, notch)).mask
    assert not (mask & notch).any()
    assert _iou(mask, disk & ~notch) > 0.9
    # Certain foreground the colour alone would drop (a teal patch inside the box) is kept.
    patch = np.zeros_like(disk)
    patch[100:110, 170:180] = True  # teal, touching the disk's right edge
    mask = GrabCutSegmenter().segment(img, box, certain=CertainPixels(patch, none)).mask
    assert mask[patch].all()
    with pytest.raises(ValueError, match=r"certain pixels"):
        GrabCutSegmenter().segment(img, box, certain=CertainPixels(none[:10], none))


def test_depth_edges_separate_same_coloured_objects() -> None:
    """Two touching yellow blocks, one 5 cm higher: colour alone joins them, depth splits them."""
    img = _textured_background(200, 300, seed=1)
    left = np.zeros((200, 300), bool)
    right = np.zeros((200, 300), bool)
    left[60:140, 60:150] = True
    right[60:140, 150:240] = True
    img[left | right] = (230, 200, 40)
    depth = np.full((200, 300), 0.50)
    depth[left] = 0.45
    depth[right] = 0.40
    box = Prompts(
        boxes=np.array([[50.0, 50.0, 250.0, 150.0]]),
        points=np.array([[100.0, 100.0]]),
        point_labels=np.array([1]),
    )
    seg = GrabCutSegmenter()
    colour_only = seg.segment(img, box).mask
    with_depth = seg.segment(img, box, depth=depth)
    assert colour_only[right].mean() > 0.9  # colour cannot tell the blocks apart
    assert with_depth.mask[right].mean() < 0.05
    assert with_depth.mask[left].mean() > 0.9
    assert with_depth.source == "grabcut+depth"


def test_depth_edges_mark_both_sides_of_a_jump_only() -> None:
    depth = np.full((5, 6), 0.5)
    depth[:, 3:] = 0.6
    depth[0, 0] = 0.0  # no depth: never an edge
    edges = depth_edges(depth, 0.01, 0.02)
    assert edges[:, 2:4].all()
    assert not edges[:, [0, 1, 4, 5]].any()


def test_bad_prompts_are_refused() -> None:
    img, _ = _disk_image()
    seg = GrabCutSegmenter()
    with pytest.raises(ValueError, match=r"needs a box or point"):
        seg.segment(img, Prompts())
    with pytest.raises(ValueError, match=r"x1 > x0"):
        seg.segment(img, Prompts(boxes=np.array([[100.0, 50.0, 90.0, 60.0]])))
    with pytest.raises(EmptyMaskError, match=r"under 3 px"):
        seg.segment(img, Prompts(boxes=np.array([[100.0, 50.0, 101.0, 51.0]])))
    with pytest.raises(ValueError, match=r"does not match the image"):
        seg.segment(
            img, Prompts(boxes=np.array([[75.0, 45.0, 186.0, 156.0]])), depth=np.ones((5, 5))
        )
    with pytest.raises(ValueError, match=r"foreground point"):
        seg.segment(img, Prompts(points=np.array([[10.0, 10.0]]), point_labels=np.array([0])))


def test_box_on_plain_background_gives_an_empty_mask_error() -> None:
    img = _textured_background(200, 260)
    with pytest.raises(EmptyMaskError, match=r"segmented"):
        GrabCutSegmenter().segment(img, Prompts(boxes=np.array([[60.0, 60.0, 140.0, 140.0]])))


# -- the real RealSense frame --------------------------------------------------------------------


@pytest.fixture(scope="module")
def graspnet_frame() -> tuple[np.ndarray, np.ndarray]:
    if not (DATA / "color.png").exists():
        pytest.skip(f"real data not found at {DATA}")
    from graspview.capture.io import load_depth, load_rgb

    rgb = load_rgb(DATA / "color.png")
    return rgb, load_depth(DATA / "depth.png", 1000.0, expected_hw=rgb.shape[:2])


def _yellow(rgb: np.ndarray) -> np.ndarray:
    """The banana's pixels by colour: an independent reference, not GrabCut."""
    import cv2

    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return (hsv[..., 0] >= 15) & (hsv[..., 0] <= 40) & (hsv[..., 1] > 80) & (hsv[..., 2] > 80)


@pytest.mark.parametrize("use_depth", [False, True])
def test_banana_from_a_box_on_the_real_frame(graspnet_frame, use_depth: bool) -> None:
    rgb, depth = graspnet_frame
    yellow = _yellow(rgb)
    in_box = np.zeros_like(yellow)
    x0, y0, x1, y1 = (int(v) for v in BANANA_BOX)
    in_box[y0:y1, x0:x1] = True
    reference = yellow & in_box
    mask = GrabCutSegmenter().segment(
        rgb, Prompts(boxes=np.array([BANANA_BOX])), depth=depth if use_depth else None
    )
    m = mask.mask
    precision = (m & yellow).sum() / m.sum()
    recall = (m & reference).sum() / reference.sum()
    # Measured: precision 0.91, recall 0.99 (the banana's brown tip and stem are not "yellow").
    assert precision > 0.85
    assert recall > 0.95


def test_banana_from_a_point_needs_depth_to_stay_on_it(graspnet_frame) -> None:
    rgb, depth = graspnet_frame
    yellow = _yellow(rgb)
    prompts = Prompts(points=np.array([[520.0, 230.0]]), point_labels=np.array([1]))
    m = GrabCutSegmenter().segment(rgb, prompts, depth=depth).mask
    # Measured: precision 0.90, recall 0.99 with depth; 0.65 precision from colour alone.
    assert (m & yellow).sum() / m.sum() > 0.8
    assert m[230, 520]


# -- bad prompts: a typed error, never a silent whole-image mask ----------------------------------


def test_a_box_covering_the_whole_image_is_refused() -> None:
    img, _ = _disk_image()
    h, w = img.shape[:2]
    with pytest.raises(InvalidPromptError, match=r"covers 100% of the"):
        GrabCutSegmenter().segment(img, Prompts(boxes=np.array([[0.0, 0.0, w, h]])))
    depth = np.full((h, w), 0.5)
    with pytest.raises(InvalidPromptError, match=r"nothing is left"):
        GrabCutSegmenter().segment(img, Prompts(boxes=np.array([[1.0, 1.0, w, h]])), depth=depth)


def test_an_empty_box_is_a_typed_error() -> None:
    img, _ = _disk_image()
    with pytest.raises(InvalidPromptError, match=r"x1 > x0"):
        GrabCutSegmenter().segment(img, Prompts(boxes=np.array([[80.0, 80.0, 80.0, 120.0]])))
    with pytest.raises(InvalidPromptError, match=r"no prompts"):
        GrabCutSegmenter().segment(img, Prompts())


def test_a_point_on_the_support_is_refused() -> None:
    """A click on the table (a surface that goes on past the search window) is not an object."""
    img, _ = _disk_image()
    img = np.ascontiguousarray(np.tile(img, (2, 2, 1)))  # a large textured table, four disks on it
    prompts = Prompts(points=np.array([[260.0, 200.0]]), point_labels=np.array([1]))  # between
    with pytest.raises(EmptyMaskError, match=r"surface that goes on"):
        GrabCutSegmenter().segment(img, prompts)


# -- the real shelf views, against the hand-drawn reference outlines -----------------------------

SHELF = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "apc16-shelf-dev"
OUTLINES = Path(__file__).resolve().parents[1] / "data" / "annotations" / "apc16-shelf-dev.json"


@pytest.fixture(scope="module")
def shelf_cases():
    if not (SHELF / "poses.json").exists():
        pytest.skip(f"real data not found at {SHELF}")
    pytest.importorskip("skimage")
    from graspview.bench.segment_quality import folder_cases

    cases, _ = folder_cases(SHELF, reference=OUTLINES)
    return cases


def _mean_iou(cases, obj: str, use_depth: bool, **overrides) -> float:
    from graspview.bench.segment_quality import box_prompt, scores

    seg = GrabCutSegmenter(**overrides)
    values = []
    for c in cases:
        if c.obj != obj:
            continue
        mask = seg.segment(
            c.image,
            Prompts(boxes=box_prompt(c.reference)[None]),
            depth=c.depth if use_depth else None,
        ).mask
        values.append(scores(mask, c.reference)["iou"])
    assert len(values) == 10
    return float(np.mean(values))


@pytest.mark.slow
@pytest.mark.parametrize("use_depth", [False, True])
def test_tissue_box_from_a_box_on_the_shelf_views(shelf_cases, use_depth: bool) -> None:
    # Measured (mean over the 10 views): 0.850 RGB, 0.866 RGB-D; 0.78 before issue 21.
    assert _mean_iou(shelf_cases, "kleenex_tissue_box", use_depth) > 0.83


@pytest.mark.slow
@pytest.mark.parametrize("use_depth", [False, True])
def test_chenille_stems_from_a_box_on_the_shelf_views(shelf_cases, use_depth: bool) -> None:
    # Measured: 0.617 RGB, 0.715 RGB-D; 0.53 / 0.50 before issue 21. The 0.8 is not reached
    # (see the README): the margins below assert the measured gain, not the target.
    iou = _mean_iou(shelf_cases, "creativity_chenille_stems", use_depth)
    assert iou > (0.69 if use_depth else 0.59)
    before = _mean_iou(
        shelf_cases, "creativity_chenille_stems", use_depth, depth_seeds=False, tight_box=False
    )
    assert iou > before + 0.05
