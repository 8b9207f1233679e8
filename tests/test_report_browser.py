"""Both report pages opened in a real headless Chromium (graspview.report.browser): at 800 and
1600 px wide no sideways scroll, every image decodes, no text runs out of its box; and the checker
itself reports each of those faults. Skipped where no Chromium is installed (see conftest.py)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from graspview.episode import AttemptRecord, CandidateRecord
from graspview.report import write_report
from graspview.report.browser import check_layout, screenshot

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "graspnet-example"
WIDTHS = (800, 1600)
# The kind of names that ran out of their cards: MuJoCo geom paths joined without spaces.
LONG = "gen3/spherical_wrist_2_link/collision_mesh_" + "x" * 40 + "/table_top_geom"


def _hard_episode():
    """The synthetic episode of test_report with long unbroken names wherever text can go."""
    from test_report import make_episode

    result, artifacts = make_episode(n_steps=2, n_candidates=25, n_points=20_000)
    steps = []
    for step in result.nbv_steps:
        cands = tuple(
            c
            if c.feasible
            else replace(c, reason=f"collision: collision at the IK solution: {LONG}")
            for c in step.candidates
        )
        steps.append(replace(step, candidates=cands))
    attempt = AttemptRecord(2, 0.5, 0.07, result.attempts[0].T_base_tcp, "collision", LONG * 2)
    result = replace(
        result,
        nbv_steps=tuple(steps),
        reason=f"no grasp succeeded ({LONG})",
        attempts=(*result.attempts, attempt),
        backends={**result.backends, "geometry": "a-backend-with-a-very-long-name-" + "y" * 50},
        scene={**result.scene, "cell": "lab-cell-" + "z" * 80},
    )
    assert isinstance(result.nbv_steps[0].candidates[1], CandidateRecord)
    return result, artifacts


def _assert_fits(page: Path) -> None:
    for width in WIDTHS:
        report = check_layout(page, width)
        assert report.width_px == width
        assert report.images > 0
        assert report.ok, f"{page.name} at {width} px:\n" + "\n".join(report.problems())


def test_episode_page_fits_800_to_1600_px(chromium: str, tmp_path: Path) -> None:
    result, artifacts = _hard_episode()
    _assert_fits(write_report(result, artifacts, tmp_path))


def test_grasp_page_fits_800_to_1600_px(chromium: str, tmp_path: Path) -> None:
    if not (DATA / "color.png").exists():
        pytest.skip(f"real test data not found at {DATA}")
    from graspview.capture.grasp import grasp_from_capture
    from graspview.capture.io import load_capture
    from graspview.capture.report import write_report as write_grasp_report

    capture = load_capture(
        [DATA / "color.png"], intrinsics=DATA / "meta.mat", depth=DATA / "depth.png"
    )
    result = grasp_from_capture(capture, prompt_box=[445, 90, 610, 370])
    assert result.ok, result.reason
    _assert_fits(write_grasp_report(result, tmp_path / "report.html"))


def test_the_checker_reports_each_fault(chromium: str, tmp_path: Path) -> None:
    page = tmp_path / "bad.html"
    page.write_text(
        "<!DOCTYPE html><html><body>"
        '<div style="width:1200px">too wide for 800 px</div>'
        '<img src="data:image/png;base64,AAAA" alt="broken">'
        '<div style="width:100px">' + "unbreakable" * 10 + "</div>"
        "<details><summary>closed</summary>"
        '<p style="width:50px;white-space:nowrap">hidden until opened, and too long</p>'
        "</details></body></html>",
        encoding="utf-8",
    )
    report = check_layout(page, 800)
    assert not report.ok
    assert report.horizontal_scroll_px >= 400
    assert [b["alt"] for b in report.broken_images] == ["broken"]
    texts = [str(o["text"]) for o in report.overflowing]
    assert any(t.startswith("unbreakable") for t in texts)
    assert any(t.startswith("hidden until opened") for t in texts)  # <details> are opened
    assert len(report.problems()) == len(report.overflowing) + 2
    shot = screenshot(page, tmp_path / "bad.png", 800, 600)
    from PIL import Image

    assert Image.open(shot).size == (800, 600)
