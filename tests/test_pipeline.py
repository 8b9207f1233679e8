"""End-to-end episodes on seeded simulated scenes, asserting outcomes (issue 6)."""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from graspview.commands.demo import demo_command
from graspview.demo import demo_config, run_episode, target_kind_for_query
from graspview.episode import EpisodeStatus
from graspview.pipeline import BackendsConfig, GraspView, NBVConfig, PipelineConfig
from graspview.robots.base import MotionResult, MotionStatus

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


class _ImageCounter(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images = 0
        self.external = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("src", "href") and value and value.startswith(("http:", "https:", "//")):
                self.external.append(value)
        if tag == "img":
            self.images += 1


def _sim_config(scene, **kw) -> PipelineConfig:
    objects = scene.world.objects
    return PipelineConfig(
        backends=BackendsConfig(
            options={
                "geometry": {"seed": 0, "objects": objects},
                "grounding": {"objects": objects},
            }
        ),
        **kw,
    )


def test_query_resolves_to_a_target_or_fails_clearly() -> None:
    assert target_kind_for_query("grasp the red ketchup bottle") == "ketchup"
    with pytest.raises(ValueError, match="names none of the eight targets"):
        target_kind_for_query("the purple elephant")


def test_config_rejects_bad_modes() -> None:
    with pytest.raises(ValueError, match="mode"):
        PipelineConfig(mode="stereo")
    with pytest.raises(ValueError, match="nbv_budget"):
        PipelineConfig(mode="mv", nbv=NBVConfig(budget=0))


def test_mv_demo_writes_labelled_result_and_report(tmp_path: Path, capsys) -> None:
    code = demo_command(demo_config(seed=0), tmp_path)
    assert code == 0
    terminal = " ".join(capsys.readouterr().err.split())
    result = json.loads((tmp_path / "result.json").read_text())
    for key in (
        "status",
        "success",
        "reason",
        "backends",
        "nbv_count",
        "views",
        "lambda",
        "timings_ms",
    ):
        assert key in result
    assert result["backends"]["geometry"] == "emulated (sim)"
    assert result["backends"]["segmentation"] == "oracle (sim)"
    assert result["nbv_count"] >= 1
    assert result["lambda_source"] == "motion"
    assert result["lambda_rel_error"] < 0.05
    assert all(v["true_visible_fraction"] is not None for v in result["views"])
    html = (tmp_path / "report.html").read_text()
    parser = _ImageCounter()
    parser.feed(html)
    assert not parser.external
    steps = result["nbv_steps"]
    n_feasible = sum(c["feasible"] for step in steps for c in step["candidates"])
    # initial view, every feasible candidate, a cone plot per step, every captured view, the
    # fused cloud, the grasp (infeasible candidates are listed, not drawn: nothing was rendered)
    assert parser.images >= 1 + n_feasible + len(steps) + len(result["views"])
    assert result["status"] in html
    # One timing model: the stages add up to the total the page shows; scene generation apart.
    timings = result["timings_ms"]
    assert sum(v for k, v in timings.items() if k != "total") == pytest.approx(timings["total"])
    assert "scene_generation" not in timings and result["scene"]["generation_s"] > 0
    assert {"sim_truth", "other", "plan", "reconstruction"} <= set(timings)
    assert f"{timings['total']:.1f}" in html and f"{timings['total'] / 1e3:.1f} s" in html
    assert f"episode {timings['total'] / 1e3:.1f} s (the total in result.json" in terminal
    from graspview.report.browser import check_layout, find_chromium

    if find_chromium() is not None:  # the real page in a real browser (tests/test_report_browser)
        layout = check_layout(tmp_path / "report.html", 800)
        assert layout.ok, "\n".join(layout.problems())


def test_absent_object_ends_target_not_found() -> None:
    from graspview.sim.scene import make_scene

    scene = make_scene("mango", "none", 0.5, 1)
    result = GraspView(_sim_config(scene)).run(scene.robot, "the power drill")
    assert result.status is EpisodeStatus.TARGET_NOT_FOUND
    assert "power drill" in result.reason
    assert result.attempts == ()


class _NoIKRobot:
    """A simulated robot whose IK always fails: every motion and check is refused."""

    def __init__(self, robot) -> None:
        self._robot = robot
        self.motions = 0

    def __getattr__(self, name):
        return getattr(self._robot, name)

    def check_camera_pose(self, T):
        return MotionResult(MotionStatus.IK_FAILED, "test robot: IK always fails")

    check_tcp_pose = check_camera_pose

    def move_camera_to(self, T):
        self.motions += 1
        return MotionResult(MotionStatus.IK_FAILED, "test robot: IK always fails")

    def move_tcp_to(self, T, *, linear=False):
        self.motions += 1
        return MotionResult(MotionStatus.IK_FAILED, "test robot: IK always fails")


def test_robot_without_ik_ends_no_feasible_view() -> None:
    from graspview.sim.scene import make_scene

    scene = make_scene("banana", "medium", 0.5, 2)
    robot = _NoIKRobot(scene.robot)
    q0 = scene.robot.joint_positions().copy()
    result = GraspView(_sim_config(scene)).run(robot, "the banana")
    assert result.status is EpisodeStatus.NO_FEASIBLE_VIEW, result.reason
    assert "ik_failed" in result.reason
    assert np.allclose(scene.robot.joint_positions(), q0)


def test_rgbd_baseline_at_30cm_fails_for_lack_of_depth() -> None:
    result, _ = run_episode(demo_config(mode="rgbd", occlusion="none", distance_m=0.30, seed=0))
    assert result.status is EpisodeStatus.NO_VALID_DEPTH, result.reason
    assert result.backends["geometry"].startswith("depth-sensor")
    assert result.attempts == ()


@pytest.mark.slow
def test_mv_beats_sv_under_hard_occlusion() -> None:
    seeds = range(10)
    wins = {"mv": 0, "sv": 0}
    for mode in wins:
        for seed in seeds:
            result, _ = run_episode(demo_config(mode=mode, occlusion="hard", seed=seed))
            assert result.status is not EpisodeStatus.ERROR, result.reason
            wins[mode] += result.success
    assert wins["mv"] - wins["sv"] >= 2, wins
