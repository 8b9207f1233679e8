"""Hand-eye calibration: ChArUco board, hand-eye solvers and residuals, the sim rig, the command."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspview.calibration.charuco import CharucoBoardSpec, detect_charuco
from graspview.calibration.handeye import (
    BoardNotDetectedError,
    CalibrationError,
    InvalidPoseError,
    TooFewViewsError,
    evaluate_mount,
    pose_error,
    solve_hand_eye,
)
from graspview.errors import DegenerateMotionError
from graspview.geometry.camera import intrinsics_from_fov, look_at
from graspview.geometry.se3 import axis_angle_to_matrix, inv_pose, make_pose, rot_z

pytest.importorskip("cv2")

REPO = Path(__file__).resolve().parents[1]
K_VGA = intrinsics_from_fov(640, 480, 65.0)
CLOSED_FORM = ("tsai", "park", "horaud", "andreff", "daniilidis")


def _rand_rot(rng: np.random.Generator, max_deg: float = 180.0) -> np.ndarray:
    axis = rng.normal(size=3)
    return axis_angle_to_matrix(axis / np.linalg.norm(axis), math.radians(rng.uniform(0, max_deg)))


def _synthetic_views(
    rng: np.random.Generator, n: int, X: np.ndarray, T_base_board: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Exact flange poses above the board (wrist tilted up to 40 deg about random axes) and the
    board poses a camera mounted at ``X`` sees from them."""
    ee, cb = [], []
    down = make_pose(np.diag([1.0, -1.0, -1.0]))  # flange z pointing at the table
    for _ in range(n):
        R = _rand_rot(rng, 40.0) @ down[:3, :3] @ rot_z(rng.uniform(-np.pi, np.pi))
        T = make_pose(R, [0.5 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.45])
        ee.append(T)
        cb.append(inv_pose(X) @ inv_pose(T) @ T_base_board)
    return ee, cb


# --- board ----------------------------------------------------------------------------------------
def test_board_spec_validates_its_fields() -> None:
    with pytest.raises(CalibrationError, match="marker_length_m"):
        CharucoBoardSpec(square_length_m=0.03, marker_length_m=0.03)
    with pytest.raises(CalibrationError, match="2 x 2"):
        CharucoBoardSpec(squares_x=1)
    with pytest.raises(CalibrationError, match="dictionary"):
        CharucoBoardSpec(dictionary="5X5")
    with pytest.raises(CalibrationError, match="no predefined dictionary"):
        CharucoBoardSpec(dictionary="DICT_9X9_7").cv_board()
    with pytest.raises(CalibrationError, match="holds 50 markers"):
        CharucoBoardSpec(squares_x=11, squares_y=11, dictionary="DICT_4X4_50").cv_board()


def test_board_image_has_the_physical_size_and_margin() -> None:
    board = CharucoBoardSpec()
    img = board.image(1000.0, margin_m=0.01)
    assert img.shape == (200 + 20, 280 + 20) and img.dtype == np.uint8
    assert np.all(img[:10] == 255) and np.all(img[:, -10:] == 255)  # white quiet zone
    assert img[10:20, 10:20].max() == 0  # the top-left square is black
    corners = board.corner_points_board()
    assert corners.shape == ((7 - 1) * (5 - 1), 3)
    np.testing.assert_allclose(corners[0], [0.04, 0.04, 0.0])
    with pytest.raises(CalibrationError, match="too coarse"):
        board.image(100.0)


def _warped_board(
    board: CharucoBoardSpec, T_cam_board: np.ndarray, ppm: float, margin: float
) -> np.ndarray:
    """A pinhole picture of the board image (homography warp), grey background."""
    import cv2

    img = board.image(ppm, margin_m=margin)
    S = np.array([[1 / ppm, 0, 0.5 / ppm - margin], [0, 1 / ppm, 0.5 / ppm - margin], [0, 0, 1]])
    H = K_VGA @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ S
    out = cv2.warpPerspective(
        img, H, (640, 480), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT, borderValue=128
    )
    return np.dstack([out] * 3)


def test_detection_recovers_the_board_pose_of_a_synthetic_picture() -> None:
    board = CharucoBoardSpec()
    T_base_board = make_pose(np.diag([1.0, -1.0, -1.0]), [0.36, 0.1, 0.0])
    T_base_cam = look_at([0.45, -0.05, 0.40], [0.5, 0.0, 0.0], [-1.0, 0.0, 0.0])
    T_true = inv_pose(T_base_cam) @ T_base_board
    rgb = _warped_board(board, T_true, ppm=1500.0, margin=0.02)
    det = detect_charuco(rgb, board, K_VGA)
    assert det.n_corners == 24 and det.n_markers == 17
    dt, dR = pose_error(det.T_cam_board, T_true)
    assert dt < 1.0 and dR < 0.2, (dt, dR)
    assert det.reprojection_rms_px < 0.5
    # A wrong intrinsic scale moves the board along the optical axis: the test can fail.
    K_wrong = K_VGA.copy()
    K_wrong[0, 0] *= 1.1
    K_wrong[1, 1] *= 1.1
    dt_wrong, _ = pose_error(detect_charuco(rgb, board, K_wrong).T_cam_board, T_true)
    assert dt_wrong > 20.0


def test_detection_errors_are_typed() -> None:
    board = CharucoBoardSpec()
    with pytest.raises(BoardNotDetectedError, match="found 0"):
        detect_charuco(np.full((480, 640, 3), 128, np.uint8), board, K_VGA)
    with pytest.raises(CalibrationError, match="uint8"):
        detect_charuco(np.zeros((480, 640, 3), np.float32), board, K_VGA)
    with pytest.raises(CalibrationError, match="min_corners"):
        detect_charuco(np.zeros((480, 640), np.uint8), board, K_VGA, min_corners=3)


# --- hand-eye solver ------------------------------------------------------------------------------
@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_every_method_recovers_an_exact_mount(seed: int) -> None:
    rng = np.random.default_rng(seed)
    X = make_pose(_rand_rot(rng, 30.0), rng.uniform(-0.08, 0.08, size=3))
    B = make_pose(_rand_rot(rng), [0.5, 0.0, 0.0])
    ee, cb = _synthetic_views(rng, 8, X, B)
    result = solve_hand_eye(ee, cb, methods=CLOSED_FORM)
    assert result.methods == CLOSED_FORM and result.n_views == 8
    for est in result.estimates:
        dt, dR = pose_error(est.T_ee_cam, X)
        assert dt < 1e-3 and dR < 1e-4, (est.method, dt, dR)
        assert est.residuals.board_point_rms_mm < 1e-3
        np.testing.assert_allclose(est.T_base_board, B, atol=1e-6)


def test_residuals_separate_a_good_mount_from_a_wrong_one_and_pick_the_best() -> None:
    rng = np.random.default_rng(3)
    X = make_pose(_rand_rot(rng, 10.0), [0.0, -0.07, 0.03])
    B = make_pose(np.diag([1.0, -1.0, -1.0]), [0.4, -0.1, 0.0])
    ee, cb = _synthetic_views(rng, 12, X, B)
    # Board poses carry PnP-like noise: 0.5 mm and 0.05 deg.
    noisy = [T @ make_pose(_rand_rot(rng, 0.05), rng.normal(0, 0.0005, 3)) for T in cb]
    result = solve_hand_eye(ee, noisy, methods=("tsai", "park"))
    assert result.failures == {"reprojection": "needs pixel observations and K"} or (
        "reprojection" not in result.methods
    )
    best = result.best
    holdout = [e.residuals.holdout_board_point_rms_mm for e in result.estimates]
    assert all(h is not None and h > 0 for h in holdout)
    assert best.residuals.holdout_board_point_rms_mm == min(holdout)  # type: ignore[type-var]
    # Three views: nothing to hold out; the in-sample spread picks.
    three = solve_hand_eye(ee[:3], noisy[:3], methods=("tsai", "park"))
    assert all(e.residuals.holdout_board_point_rms_mm is None for e in three.estimates)
    assert three.best.residuals.board_point_rms_mm == min(
        e.residuals.board_point_rms_mm for e in three.estimates
    )
    for est in result.estimates:
        dt, dR = pose_error(est.T_ee_cam, X)
        assert dt < 2.0 and dR < 0.5
        assert 0.1 < est.residuals.translation_rms_mm < 5.0
    X_wrong = X @ make_pose(rot_z(math.radians(1.0)), [0.005, 0.0, 0.0])
    P = CharucoBoardSpec().corner_points_board()
    _, good = evaluate_mount(np.array(ee), np.array(noisy), best.T_ee_cam, points_board=P)
    _, bad = evaluate_mount(np.array(ee), np.array(noisy), X_wrong, points_board=P)
    assert bad.board_point_rms_mm > 3 * good.board_point_rms_mm
    assert bad.rotation_rms_deg > good.rotation_rms_deg
    assert "tsai" in result.table() and "<- best" in result.table()


def test_bad_input_raises_typed_errors() -> None:
    rng = np.random.default_rng(0)
    X = make_pose(np.eye(3), [0.0, -0.07, 0.03])
    B = make_pose(np.diag([1.0, -1.0, -1.0]), [0.5, 0.0, 0.0])
    ee, cb = _synthetic_views(rng, 6, X, B)
    with pytest.raises(TooFewViewsError, match="at least 3"):
        solve_hand_eye(ee[:2], cb[:2])
    bad = [T.copy() for T in ee]
    bad[3][0, 3] = np.nan
    with pytest.raises(InvalidPoseError, match=r"T_base_ee\[3\].*NaN"):
        solve_hand_eye(bad, cb)
    with pytest.raises(InvalidPoseError, match="one of each"):
        solve_hand_eye(ee, cb[:-1])
    with pytest.raises(InvalidPoseError, match="rigid"):
        solve_hand_eye(ee, [2.0 * T for T in cb])
    with pytest.raises(CalibrationError, match="unknown hand-eye methods"):
        solve_hand_eye(ee, cb, methods=("tsai", "magic"))
    # All motions about parallel axes (the wrist turning about the base z axis, arm moving).
    down = np.diag([1.0, -1.0, -1.0])
    par = [make_pose(rot_z(a) @ down, [0.5 + 0.05 * a, 0.1 * a, 0.4]) for a in (0, 0.4, 0.9, 1.5)]
    par_cb = [inv_pose(X) @ inv_pose(T) @ B for T in par]
    with pytest.raises(DegenerateMotionError, match="parallel axes"):
        solve_hand_eye(par, par_cb)
    # Pure translations: no rotation information at all.
    trans = [make_pose(down, [0.5 + 0.05 * i, 0.02 * i * i, 0.4]) for i in range(5)]
    with pytest.raises(DegenerateMotionError, match="barely rotates"):
        solve_hand_eye(trans, [inv_pose(X) @ inv_pose(T) @ B for T in trans])


# --- simulation -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sim_rig():
    pytest.importorskip("mujoco")
    from graspview.calibration.sim_capture import BoardPlacement, make_rig

    world, robot = make_rig(placement=BoardPlacement())
    yield world, robot
    world.close()


def test_sim_board_texture_matches_its_true_pose(sim_rig) -> None:
    from graspview.calibration.sim_capture import BoardPlacement, board_pose

    world, _ = sim_rig
    board = CharucoBoardSpec()
    T_base_board = board_pose(board, BoardPlacement())
    for eye, target in (([0.45, 0.0, 0.45], [0.5, 0.0, 0.0]), ([0.3, 0.2, 0.35], [0.52, 0.02, 0])):
        T_base_cam = look_at(eye, target, [1.0, 0.0, 0.0])
        rgb = world.render_rgb(T_base_cam)
        assert rgb.shape == (480, 640, 3)
        det = detect_charuco(rgb, board, world.camera.K)
        dt, dR = pose_error(det.T_cam_board, inv_pose(T_base_cam) @ T_base_board)
        assert dt < 0.5 and dR < 0.1, (dt, dR)


def _check_run(run, tol_mm: float = 2.0, tol_deg: float = 0.5) -> None:
    # The mount really was perturbed away from the nominal one the solver could not see.
    off_mm, off_deg = pose_error(run.T_ee_cam_nominal, run.T_ee_cam_true)
    assert off_mm > 5.0 and off_deg > 2.0
    for method in ("tsai", "park", run.result.best_method):
        dt, dR = run.errors[method]
        assert dt < tol_mm and dR < tol_deg, (method, dt, dR)


def test_sim_calibration_recovers_the_true_mount() -> None:
    pytest.importorskip("mujoco")
    from graspview.calibration.sim_capture import run_sim_calibration

    run = run_sim_calibration(views=8, seed=0)
    assert len(run.views) == 8
    _check_run(run)
    assert run.result.best.residuals.reprojection_rms_px < 1.0
    # Views are real detections from rendered pixels at the camera's resolution.
    assert all(v.rgb.shape == (480, 640, 3) and v.detection.n_corners >= 6 for v in run.views)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_sim_calibration_over_seeds_and_encoder_noise(seed: int) -> None:
    pytest.importorskip("mujoco")
    from graspview.calibration.sim_capture import run_sim_calibration

    _check_run(run_sim_calibration(views=15, seed=seed))
    # Joint-angle noise: the reprojection refinement then fits the noise (3.5 mm median error
    # measured at 0.05 deg); hold-out selection must still return a mount within the bar.
    _check_run(run_sim_calibration(views=15, seed=seed, joint_noise_deg=0.05))


def test_calibrate_command_sim_writes_a_record(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    from graspview.commands.calibrate import calibrate_command

    lines: list[str] = []
    rc = calibrate_command(None, True, 6, tmp_path / "cal", seed=1, echo=lines.append)
    assert rc == 0, lines
    record = json.loads((tmp_path / "cal" / "handeye.json").read_text())
    assert record["schema"] == "graspview.handeye/1" and len(record["views"]) == 6
    assert {"tsai", "park"} <= set(record["estimates"])
    best = record["sim"]["errors_vs_truth"][record["best_method"]]
    assert best["translation_mm"] < 2.0 and best["rotation_deg"] < 0.5
    assert len(list((tmp_path / "cal" / "views").glob("*.png"))) == 6
    assert any("tsai" in line for line in lines)
    assert record["status"] == "accepted" and record["gate"]["passed"]
    # The run saved its frames as a views folder: solved again from files, the same result.
    again: list[str] = []
    rc = calibrate_command(
        None, False, 6, tmp_path / "again", from_dir=tmp_path / "cal", echo=again.append
    )
    assert rc == 0, again
    resolved = json.loads((tmp_path / "again" / "handeye.json").read_text())
    assert resolved["estimates"] == record["estimates"]
    assert resolved["T_ee_cam"] == record["T_ee_cam"] and resolved["views"] == record["views"]


def test_calibrate_command_usage_errors(tmp_path: Path) -> None:
    from graspview.commands.calibrate import calibrate_command

    quiet: list[str] = []
    assert calibrate_command(None, False, 6, tmp_path, echo=quiet.append) == 2
    assert calibrate_command(tmp_path / "c.toml", True, 6, tmp_path, echo=quiet.append) == 2
    assert calibrate_command(None, True, 2, tmp_path, echo=quiet.append) == 2


class _RecordingRobot:
    """The sim arm with the real robot's extra calls recorded (scene cloud, close)."""

    def __init__(self, robot) -> None:
        self._robot = robot
        self.calls: list[str] = []
        self.cloud: np.ndarray | None = None

    def __getattr__(self, name: str):
        return getattr(self._robot, name)

    def set_scene_cloud(self, points_base: np.ndarray) -> None:
        self.calls.append("set_scene_cloud")
        self.cloud = np.asarray(points_base)

    def move_camera_to(self, T_base_cam: np.ndarray):
        self.calls.append("move_camera_to")
        return self._robot.move_camera_to(T_base_cam)

    def close(self) -> None:
        self.calls.append("close")


def test_calibrate_command_cell_path_drives_a_robot_and_saves_the_mount(tmp_path: Path) -> None:
    """The real-robot path with the sim arm standing in for the Kinova (injected factory)."""
    pytest.importorskip("mujoco")
    cell_mod = pytest.importorskip("graspview.cell")
    example = REPO / "examples" / "cell.example.toml"
    if not example.is_file():
        pytest.skip("examples/cell.example.toml is absent")
    from graspview.calibration.sim_capture import make_rig, perturbed_mount
    from graspview.commands.calibrate import calibrate_command
    from graspview.sim.world import CameraConfig

    cell = tmp_path / "cell.toml"
    shutil.copy(example, cell)
    true_mount = perturbed_mount(CameraConfig().T_ee_cam_array, np.random.default_rng(7))
    world, sim_robot = make_rig(T_ee_cam_true=true_mount)
    robot = _RecordingRobot(sim_robot)
    lines: list[str] = []
    try:
        rc = calibrate_command(
            cell, False, 8, tmp_path / "out", seed=2, robot_factory=lambda _p: robot,
            save_images=False, echo=lines.append,
        )  # fmt: skip
    finally:
        world.close()
    assert rc == 0, lines
    # The safety envelope got the board as the scene before the first motion, and was closed.
    assert robot.calls[0] == "set_scene_cloud" and robot.calls[-1] == "close"
    assert "move_camera_to" in robot.calls
    assert robot.cloud is not None and np.allclose(robot.cloud[:, 2], 0.001, atol=2e-3)
    saved = cell_mod.load_cell(cell)
    dt, dR = pose_error(np.asarray(saved.T_ee_cam), true_mount)
    assert dt < 2.0 and dR < 0.5, (dt, dR)
    text = cell.read_text()
    record = json.loads((tmp_path / "out" / "handeye.json").read_text())
    assert f'method = "{record["best_method"]}"' in text
    assert "board_point_rms_mm" in text


def test_calibrate_command_reports_a_board_out_of_view(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    from graspview.calibration.sim_capture import BoardPlacement, make_rig
    from graspview.commands.calibrate import calibrate_command

    world, robot = make_rig(placement=BoardPlacement(center_xy=(0.5, 0.6)))  # far off to the side
    lines: list[str] = []
    try:
        rc = calibrate_command(
            tmp_path / "cell.toml", False, 6, tmp_path, robot_factory=lambda _p: robot,
            echo=lines.append,
        )  # fmt: skip
    finally:
        world.close()
    assert rc == 1 and "not in view" in lines[-1]


def test_a_robot_fault_stops_the_calibration(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    from graspview.calibration.sim_capture import make_rig
    from graspview.commands.calibrate import calibrate_command
    from graspview.robots.base import MotionResult, MotionStatus

    class FaultingRobot(_RecordingRobot):
        def move_camera_to(self, T_base_cam: np.ndarray):
            self.calls.append("move_camera_to")
            return MotionResult(MotionStatus.FAULT, "e-stop pressed")

    world, sim_robot = make_rig()
    robot = FaultingRobot(sim_robot)
    lines: list[str] = []
    try:
        rc = calibrate_command(
            tmp_path / "cell.toml", False, 6, tmp_path, robot_factory=lambda _p: robot,
            echo=lines.append,
        )  # fmt: skip
    finally:
        world.close()
    assert rc == 1 and "e-stop pressed" in lines[-1]
    assert robot.calls.count("move_camera_to") == 1 and robot.calls[-1] == "close"
