"""``graspview grasp`` with the sensor's depth, one real shelf view at a time (apc16-shelf-dev):
the tissue box (about 130 x 170 mm, wider than the 2F-85's 85 mm opening) and the flat pack of
chenille stems on a mirror-like metal floor get a reason, not a grasp. Before the single-view
checks these views got 14-27 mm grasps on the box and 32-57 mm grasps on the pack (README, grasp
path table). Prompt: the box of the hand-drawn outline, as the segment-quality bench gives it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from graspview.capture.grasp import grasp_from_capture
from graspview.capture.io import load_capture

pytest.importorskip("cv2")

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "apc16-shelf-dev"
OUTLINES = ROOT / "data" / "annotations" / "apc16-shelf-dev.json"
BOX, STEMS = "kleenex_tissue_box", "creativity_chenille_stems"


def _capture(view: str, tmp_path: Path):
    if not (DATA / "poses.json").is_file():
        pytest.skip(f"real shelf views not found at {DATA}")
    poses = json.loads((DATA / "poses.json").read_text())
    i = poses["images"].index(f"{view}.color.png")
    pose_file = tmp_path / "pose.json"
    pose_file.write_text(
        json.dumps({"T_base_cam": [poses["T_base_cam"][i]], "images": [poses["images"][i]]})
    )
    capture = load_capture(
        [DATA / "rgb" / f"{view}.color.png"],
        intrinsics=DATA / "K.json",
        depth=DATA / "depth" / f"{view}.depth.png",
        poses=pose_file,
    )
    return capture


def _run(view: str, obj: str, tmp_path: Path):
    from graspview.bench.segment_quality import load_polygons, reference_prompt

    capture = _capture(view, tmp_path)
    outline = load_polygons(OUTLINES, capture.hw)[view][obj]
    box = reference_prompt(outline, "box").boxes[0]
    return grasp_from_capture(capture, prompt_box=box)


@pytest.mark.parametrize(
    ("view", "expected"),
    [
        # Seen head-on: only its front face has depth, a 19 mm "plate" of sensor noise; every
        # planned grasp closed on its back.
        ("frame-000001", "one_sided: 2 would close their far pad on the back of the face"),
        # Front and side face seen: the sparse depth split the side face (15 mm away) off the
        # planner's cluster; the footprint with it is wider than the opening both ways.
        ("frame-000009", "too_wide: the object's footprint is"),
        # Seen from above the front face: its top is not in the mask, the front face is again a
        # 19 mm plate and all 9 planned grasps closed on its back.
        ("frame-000011", "one_sided: 9 would close their far pad on the back of the face"),
    ],
)
def test_the_tissue_box_gets_a_reason_not_a_grasp(view: str, expected: str, tmp_path) -> None:
    result = _run(view, BOX, tmp_path)
    assert not result.ok and len(result.grasps_cam) == 0
    assert expected in result.reason
    assert "85 mm opening" in result.reason


@pytest.mark.parametrize(
    ("view", "expected"),
    [
        # No support measured (the floor returns no depth): the support is implied at the pack's
        # lowest point; every candidate hits the scene.
        ("frame-000000", "all_colliding"),
        # The one planned grasp approached from under the floor (it was 57 mm wide before the
        # support was implied); it also closed on a side hidden behind the red book.
        (
            "frame-000001",
            "all 1 planned grasps collide with the full-density scene cloud or reach "
            "under the support",
        ),
        # The scene's plane was mostly the pack's own points: fitted again without them, none is
        # left; the pack's masked points span more than the opening both ways.
        ("frame-000011", "too_wide: the object's footprint is"),
    ],
)
def test_the_chenille_stems_get_a_reason_not_a_grasp(view: str, expected: str, tmp_path) -> None:
    result = _run(view, STEMS, tmp_path)
    assert not result.ok and len(result.grasps_cam) == 0
    assert expected in result.reason, result.reason
    assert result.support_cam is not None
    assert any("support was taken at their lowest point" in n for n in result.notes)


def test_the_stems_tail_hidden_behind_the_book_gets_no_grasp(tmp_path) -> None:
    # View 000000 from the outline polygon's own (sub-pixel) box, as the earlier runs prompted it:
    # the depth-valid part of the pack tapers to a tail between the red book in front of it and
    # pixels of the pack that have no depth. The 32 mm grasp planned there closed on sides the
    # view never saw end.
    import numpy as np

    polygons = json.loads(OUTLINES.read_text())["views"]["frame-000000"][STEMS]
    corners = np.concatenate([np.asarray(p, dtype=np.float64) for p in polygons])
    box = [*corners.min(axis=0), *corners.max(axis=0)]
    capture = _capture("frame-000000", tmp_path)
    result = grasp_from_capture(capture, prompt_box=box)
    assert not result.ok and len(result.grasps_cam) == 0
    assert "unseen_side: 2 close on a side of the object this view did not see end" in result.reason
    assert "1 behind a nearer surface" in result.reason
    assert "1 on the target's mask where the view has no depth" in result.reason
