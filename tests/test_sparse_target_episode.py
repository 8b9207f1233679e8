"""An mv episode whose initial reconstruction holds (almost) none of the target looks again
instead of ending, and never plans on the rough stand-in for the target's place."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from graspview.perception.mvs import MVSConfig, MVSGeometry


class _BlankTarget(MVSGeometry):
    """Posed stereo that finds no depth on the target in the views taken from the first poses it
    is given (the initial pair), in every view (``always``), or in every view of every call but
    the first (``after_first``)."""

    def __init__(self, target_id: int, *, always: bool, after_first: bool = False) -> None:
        super().__init__(MVSConfig(grid_width=320))  # grid = image: truth masks line up
        self.target_id = target_id
        self.always = always
        self.after_first = after_first
        self.blank_poses: np.ndarray | None = None

    def reconstruct(self, images, hints=None):
        recon = super().reconstruct(images, hints)
        poses = np.asarray(hints.T_base_cam)
        first = self.blank_poses is None
        if first:
            self.blank_poses = poses.copy()
        blank = np.zeros(len(poses), bool)
        for i, T in enumerate(poses):
            if self.after_first:
                blank[i] = not first
            else:
                blank[i] = self.always or any(
                    np.allclose(T, B, atol=1e-6) for B in self.blank_poses
                )
        on_target = np.stack([t.segmentation == self.target_id for t in hints.truth])
        keep = ~(on_target & blank[:, None, None])
        return replace(
            recon,
            depth=recon.depth * keep,
            confidence=recon.confidence * keep,
            points_model=recon.points_model * keep[..., None],
        )


def _run(always: bool, budget: int, after_first: bool = False):
    from graspview.pipeline import BackendsConfig, GraspView, NBVConfig, PipelineConfig
    from graspview.sim.scene import make_scene
    from graspview.sim.world import CameraConfig

    scene = make_scene("mango", "none", 0.5, 4, camera=CameraConfig(width=320, height=240))
    names = [o.name for o in scene.world.objects]
    config = PipelineConfig(
        mode="mv",
        nbv=NBVConfig(budget=budget, candidate_truth=False),
        backends=BackendsConfig(
            geometry="mvs", options={"grounding": {"objects": scene.world.objects}}
        ),
    )
    geometry = _BlankTarget(names.index(scene.target), always=always, after_first=after_first)
    return GraspView(config, reconstructor=geometry).run(scene.robot, "the mango")


def test_an_initial_view_without_target_depth_goes_on_to_a_next_best_view(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    result = _run(always=False, budget=1)
    # looked again (with its own stereo partner) instead of ending on the initial pair
    assert [v.role for v in result.views][:4] == ["initial", "stereo", "nbv", "stereo"]
    assert result.nbv_count == 1 and result.nbv_steps[0].chosen is not None
    assert result.status.value != "reconstruction_failed", result.reason
    assert result.object_points >= 30  # the next view's real target points, planned on


def test_a_target_no_view_reconstructs_is_never_planned_on(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    result = _run(always=True, budget=1)
    assert result.status.value == "reconstruction_failed", result.reason
    assert "still so after 1 next-best views" in result.reason
    assert result.nbv_count == 1
    assert result.object_points == 0 and result.attempts == () and result.chosen_grasp is None


def test_single_view_mode_still_ends_on_the_initial_failure(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.pipeline import BackendsConfig, GraspView, NBVConfig, PipelineConfig
    from graspview.sim.scene import make_scene
    from graspview.sim.world import CameraConfig

    scene = make_scene("mango", "none", 0.5, 4, camera=CameraConfig(width=320, height=240))
    names = [o.name for o in scene.world.objects]
    config = PipelineConfig(
        mode="sv",
        nbv=NBVConfig(budget=0),
        backends=BackendsConfig(
            geometry="mvs", options={"grounding": {"objects": scene.world.objects}}
        ),
    )
    geometry = _BlankTarget(names.index(scene.target), always=True)
    result = GraspView(config, reconstructor=geometry).run(scene.robot, "the mango")
    assert result.status.value == "reconstruction_failed"
    assert "next-best" not in result.reason and result.nbv_count == 0


def test_without_a_view_to_take_the_initial_failure_is_the_status(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.robots.base import MotionResult, MotionStatus
    from graspview.sim.robot import SimRobot

    check = SimRobot.check_camera_pose

    def near_the_start_only(self, T):  # the stereo partner, 5 cm away, but no next-best view
        if np.linalg.norm(T[:3, 3] - self.T_base_cam()[:3, 3]) > 0.08:
            return MotionResult(MotionStatus.OUT_OF_WORKSPACE, "refused by the test")
        return check(self, T)

    monkeypatch.setattr(SimRobot, "check_camera_pose", near_the_start_only)
    result = _run(always=True, budget=2)
    assert result.status.value == "reconstruction_failed"
    assert "no view could be taken to look again" in result.reason, result.reason
    assert result.nbv_count == 0 and result.object_points == 0


def test_a_later_view_that_loses_the_target_keeps_the_earlier_cloud(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    result = _run(always=False, budget=1, after_first=True)
    assert result.nbv_count == 1
    # planned on the initial pair's target points, not ended by the next view's empty target
    assert result.status.value != "reconstruction_failed", result.reason
    assert result.object_points >= 30


def test_a_refused_view_is_replaced_by_the_next_while_the_target_has_no_points(
    monkeypatch,
) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from graspview.robots.base import MotionResult, MotionStatus
    from graspview.sim.robot import SimRobot

    move = SimRobot.move_camera_to
    refused: list[np.ndarray] = []

    def refuse_the_first_far_move(self, T):  # the check passed; the move itself fails once
        if not refused and np.linalg.norm(T[:3, 3] - self.T_base_cam()[:3, 3]) > 0.08:
            refused.append(T)
            return MotionResult(MotionStatus.IK_FAILED, "refused by the test")
        return move(self, T)

    monkeypatch.setattr(SimRobot, "move_camera_to", refuse_the_first_far_move)
    result = _run(always=True, budget=1)
    assert len(refused) == 1 and result.nbv_count == 1
    chosen = result.nbv_steps[0].chosen
    assert chosen is not None
    assert not np.allclose(result.nbv_steps[0].candidates[chosen].T_base_cam, refused[0])
    assert "still so after 1 next-best views" in result.reason
