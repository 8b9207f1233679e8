"""Hand-eye calibration from files (``calibrate --from``), the views folder, the quality gate and
its hints, and the bounded solve: on synthetic pictures of a board, the sim rig and the real
eye-in-hand frames in ../shared/data/handeye-real (skipped where absent)."""

from __future__ import annotations

import inspect
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from graspview.calibration.charuco import CharucoBoardSpec
from graspview.calibration.folder import (
    CalibrationInputError,
    load_view_folder,
    write_view_folder,
)
from graspview.calibration.gate import (
    GateLimits,
    board_spec_hints,
    check_calibration,
    square_length_scan,
)
from graspview.calibration.handeye import (
    CalibrationError,
    SolveBudget,
    _reprojection_errors,
    pose_error,
    solve_hand_eye,
)
from graspview.geometry.camera import intrinsics_from_fov
from graspview.geometry.se3 import axis_angle_to_matrix, inv_pose, make_pose

cv2 = pytest.importorskip("cv2")

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
REAL = DATA / "handeye-real"
K_VGA = intrinsics_from_fov(640, 480, 65.0)
BOARD = CharucoBoardSpec()
#: The synthetic rig: a 7x5 board of 40 mm squares on the table, a camera 71 mm from the flange.
T_BASE_BOARD = make_pose(np.diag([1.0, -1.0, -1.0]), [0.36, 0.1, 0.0])
X_TRUE = make_pose(axis_angle_to_matrix([0.3, -0.5, 0.8], math.radians(4.0)), [0.004, -0.065, 0.03])


def _picture(board: CharucoBoardSpec, T_cam_board: np.ndarray, rng: np.random.Generator):
    """A pinhole picture of the printed board (homography warp), grey background, pixel noise."""
    ppm, margin = 1500.0, 0.02
    img = board.image(ppm, margin_m=margin)
    S = np.array([[1 / ppm, 0, 0.5 / ppm - margin], [0, 1 / ppm, 0.5 / ppm - margin], [0, 0, 1]])
    H = K_VGA @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ S
    out = cv2.warpPerspective(
        img, H, (640, 480), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT, borderValue=128
    ).astype(np.float64)
    out += rng.normal(0.0, 2.0, size=out.shape)
    return np.dstack([np.clip(np.rint(out), 0, 255).astype(np.uint8)] * 3)


def _synthetic_folder(root: Path, n: int = 12, seed: int = 0) -> Path:
    """A views folder of ``n`` pictures from planned poses above the board, exact flange poses."""
    from graspview.calibration.capture_loop import plan_views

    rng = np.random.default_rng(seed)
    cams = plan_views(T_BASE_BOARD, BOARD, n, rng, up_ref=np.array([-1.0, 0.0, 0.0]))
    images = [_picture(BOARD, inv_pose(T) @ T_BASE_BOARD, rng) for T in cams]
    write_view_folder(root, BOARD, K_VGA, None, images, [T @ inv_pose(X_TRUE) for T in cams])
    return root


@pytest.fixture(scope="module")
def views_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _synthetic_folder(tmp_path_factory.mktemp("views") / "run")


@pytest.fixture
def work(tmp_path: Path, views_dir: Path) -> Path:
    """A private copy of the synthetic views folder, free to break."""
    return Path(shutil.copytree(views_dir, tmp_path / "views"))


@pytest.fixture
def cell(tmp_path: Path) -> Path:
    example = REPO / "examples" / "cell.example.toml"
    if not example.is_file():
        pytest.skip("examples/cell.example.toml is absent")
    return Path(shutil.copy(example, tmp_path / "cell.toml"))


def _from(folder: Path, out: Path, cell: Path | None = None, **kw) -> tuple[int, list[str], dict]:
    from graspview.commands.calibrate import calibrate_command

    lines: list[str] = []
    rc = calibrate_command(cell, False, 15, out, from_dir=folder, echo=lines.append, **kw)
    record_path = out / "handeye.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    return rc, lines, record


def _edit(path: Path, **changes) -> None:
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


# --- the views folder -----------------------------------------------------------------------------
def test_views_folder_round_trips_bit_for_bit(views_dir: Path) -> None:
    folder = load_view_folder(views_dir)
    assert folder.board == BOARD and folder.dist is None and folder.image_size == (640, 480)
    assert folder.names == tuple(f"images/{i:03d}.png" for i in range(12))
    assert all(p.is_file() for p in folder.images)
    np.testing.assert_array_equal(folder.K, K_VGA)
    raw = json.loads((views_dir / "poses.json").read_text())["T_base_ee"]
    np.testing.assert_array_equal(folder.T_base_ee, np.array(raw))  # no re-orthonormalisation
    # A replacement board (a corrected size) overrides board.json.
    other = CharucoBoardSpec(square_length_m=0.041, marker_length_m=0.031)
    assert load_view_folder(views_dir, board=other).board == other


@pytest.mark.parametrize(
    ("file", "change", "match"),
    [
        ("poses.json", {"T_base_ee": []}, "12 images but 0 T_base_ee"),
        ("poses.json", {"images": None}, "list of image paths"),
        ("board.json", {"square_length_m": 40.0}, "lengths are metres"),
        ("board.json", {"square_size": 0.04}, "unknown keys"),
        ("board.json", {"dictionary": "DICT_9X9_1"}, "no predefined dictionary"),
        ("intrinsics.json", {"dist": [0.1, 0.0, 0.0]}, "4, 5, 8, 12 or 14"),
        ("intrinsics.json", {"K": [[500, 0, 320], [0, 500, 240]]}, "shape"),
        ("intrinsics.json", {"width": 300, "height": 200}, "principal point"),
    ],
)
def test_a_malformed_views_folder_is_a_typed_error_naming_the_file(
    work: Path, file: str, change: dict, match: str
) -> None:
    _edit(work / file, **change)
    with pytest.raises(CalibrationInputError, match=match) as info:
        load_view_folder(work)
    assert info.value.path == work / file and file in str(info.value)


def test_a_non_rigid_or_missing_pose_file_is_refused(work: Path, tmp_path: Path) -> None:
    poses = json.loads((work / "poses.json").read_text())
    poses["T_base_ee"][2][0][0] = 2.0
    (work / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(CalibrationInputError, match=r"T_base_ee of images/002\.png is not a rigid"):
        load_view_folder(work)
    (work / "poses.json").write_text("{not json")
    with pytest.raises(CalibrationInputError, match="not valid JSON"):
        load_view_folder(work)
    (work / "poses.json").unlink()
    with pytest.raises(CalibrationInputError, match=r"poses\.json: file not found"):
        load_view_folder(work)
    # The command: a bad folder is bad input (exit 2), and nothing is written.
    rc, lines, record = _from(work, tmp_path / "out")
    assert rc == 2 and "poses.json" in lines[-1] and record == {}


# --- calibrate --from -----------------------------------------------------------------------------
def test_from_folder_accepts_good_views_and_saves_the_cell(
    work: Path, tmp_path: Path, cell: Path
) -> None:
    from graspview.cell import load_cell

    rc, lines, record = _from(work, tmp_path / "out", cell)
    assert rc == 0, lines
    assert record["status"] == "accepted" and record["gate"]["passed"]
    assert record["source"] == {"mode": "from", "folder": str(work)}
    assert len(record["views"]) == 12 and record["views"][0]["image"] == "images/000.png"
    names = [c["name"] for c in record["gate"]["criteria"]]
    assert names == [
        "images", "views", "solver_agreement", "mount_distance", "board_spread",
        "holdout_reprojection",
    ]  # fmt: skip
    dt, dR = pose_error(np.array(record["T_ee_cam"]), X_TRUE)
    assert dt < 1.0 and dR < 0.2, (dt, dR)
    saved = load_cell(cell)
    np.testing.assert_allclose(saved.T_ee_cam, record["T_ee_cam"], atol=1e-12)
    assert any("saved T_ee_cam" in line for line in lines)
    assert len(list((tmp_path / "out" / "views").glob("*.png"))) == 12


def _break_inverted(folder: Path) -> None:
    poses = json.loads((folder / "poses.json").read_text())
    poses["T_base_ee"] = [inv_pose(np.array(T)).tolist() for T in poses["T_base_ee"]]
    (folder / "poses.json").write_text(json.dumps(poses))


def _break_millimetres(folder: Path) -> None:
    poses = json.loads((folder / "poses.json").read_text())
    T = np.array(poses["T_base_ee"])
    T[:, :3, 3] *= 1000.0
    poses["T_base_ee"] = T.tolist()
    (folder / "poses.json").write_text(json.dumps(poses))


def _break_square_size(folder: Path) -> None:
    _edit(folder / "board.json", square_length_m=0.05, marker_length_m=0.0375)


def _break_too_few_views(folder: Path) -> None:
    poses = json.loads((folder / "poses.json").read_text())
    poses = {k: v[:4] for k, v in poses.items()}
    (folder / "poses.json").write_text(json.dumps(poses))


def _break_corrupt_image(folder: Path) -> None:
    image = folder / "images" / "003.png"
    image.write_bytes(image.read_bytes()[:200])


@pytest.mark.parametrize(
    ("breaker", "criterion", "hint"),
    [
        (_break_inverted, "board_spread", "inverted"),
        (_break_millimetres, "mount_distance", "millimetres"),
        (_break_square_size, "board_spread", r"square length of (39\.[5-9]|40\.[0-4]) mm"),
        (_break_too_few_views, "views", "capture at least 6 views"),
        (_break_corrupt_image, "images", "cannot be read"),
    ],
)
def test_a_bad_calibration_is_rejected_by_name_and_never_reaches_the_cell(
    work: Path, tmp_path: Path, cell: Path, breaker, criterion: str, hint: str
) -> None:
    before = cell.read_bytes()
    breaker(work)
    rc, lines, record = _from(work, tmp_path / "out", cell)
    assert rc == 1, lines
    assert cell.read_bytes() == before  # the cell's T_ee_cam is untouched
    assert record["status"] == "rejected" and record["T_ee_cam"] is None
    failed = record["gate"]["failed"]
    assert criterion in failed, failed
    crit = next(c for c in record["gate"]["criteria"] if c["name"] == criterion)
    assert not crit["passed"] and crit["value"] is not None and crit["detail"]
    assert any(re.search(hint, h) for h in record["gate"]["hints"]), record["gate"]["hints"]
    assert any(line.startswith("quality gate: REJECTED") for line in lines)
    assert any(f"FAIL  {criterion}" in line for line in lines)
    assert "NOT saved" in "\n".join(lines) and "rejected" in lines[-1]


def test_the_corrupted_image_is_named_and_the_rest_still_solved(work: Path, tmp_path: Path) -> None:
    _break_corrupt_image(work)
    rc, _, record = _from(work, tmp_path / "out")
    assert rc == 1 and record["gate"]["failed"] == ["images"]
    detail = record["gate"]["criteria"][0]["detail"]
    assert "11 of 12 images read" in detail and "images/003.png" in detail
    assert len(record["views"]) == 11 and record["best_method"] is not None


def test_a_wrong_dictionary_or_layout_is_named(work: Path, tmp_path: Path) -> None:
    _edit(work / "board.json", dictionary="DICT_4X4_50")
    rc, _, record = _from(work, tmp_path / "out")
    assert rc == 1 and record["gate"]["failed"] == ["views", "solve"]
    assert any("DICT_5X5_* markers" in h for h in record["gate"]["hints"]), record["gate"]
    _edit(work / "board.json", dictionary="DICT_5X5_100", squares_x=5, squares_y=7)
    rc, _, record = _from(work, tmp_path / "out2")
    assert rc == 1 and "views" in record["gate"]["failed"]
    assert any("swapped" in h for h in record["gate"]["hints"]), record["gate"]


def test_command_usage_errors(tmp_path: Path, views_dir: Path) -> None:
    from graspview.commands.calibrate import calibrate_command

    quiet: list[str] = []
    assert calibrate_command(None, True, 6, tmp_path, from_dir=views_dir, echo=quiet.append) == 2
    bad_cell = tmp_path / "missing.toml"
    assert (
        calibrate_command(bad_cell, False, 6, tmp_path, from_dir=views_dir, echo=quiet.append) == 2
    )
    assert not (tmp_path / "handeye.json").exists()
    bad_board = tmp_path / "board.json"
    bad_board.write_text("{}")
    rc = calibrate_command(
        None, False, 6, tmp_path, from_dir=views_dir, board_file=bad_board, echo=quiet.append
    )
    assert rc == 2 and "missing" in quiet[-1]


def test_cli_gate_defaults_are_the_library_defaults() -> None:
    from graspview.cli import calibrate

    params = inspect.signature(calibrate).parameters
    lim, budget = GateLimits(), SolveBudget()

    def default(name: str):
        return params[name].default

    assert default("min_views") == lim.min_views
    assert default("max_mount_distance") == lim.max_mount_distance_m
    assert default("max_spread") == lim.max_board_spread_mm
    assert default("max_holdout_px") == lim.max_holdout_reprojection_px
    assert default("max_disagreement_mm") == lim.max_disagreement_mm
    assert default("max_disagreement_deg") == lim.max_disagreement_deg
    assert default("time_budget") == budget.time_s


# --- the gate and hints as a library --------------------------------------------------------------
def _solved(views_dir: Path, n: int | None = None):
    from graspview.calibration.procedure import detect_frames, read_frames, solve_views

    folder = load_view_folder(views_dir)
    frames, _ = read_frames(folder)
    views, _, _ = detect_frames(frames[:n], BOARD, K_VGA)
    return views, solve_views(views, BOARD, K_VGA)


def test_gate_criteria_follow_their_limits(views_dir: Path) -> None:
    views, result = _solved(views_dir)
    report = check_calibration(result, len(views))
    assert report.passed and report["views"].value == 12
    assert report["mount_distance"].value == pytest.approx(np.linalg.norm(X_TRUE[:3, 3]), abs=1e-3)
    strict = check_calibration(result, len(views), GateLimits(max_mount_distance_m=0.05))
    assert [c.name for c in strict.failed] == ["mount_distance"]
    assert "limit 50 mm" in strict["mount_distance"].detail
    tight = GateLimits(max_holdout_reprojection_px=1e-3, max_board_spread_mm=1e-3, min_views=13)
    assert {c.name for c in check_calibration(result, len(views), tight).failed} == {
        "views", "board_spread", "holdout_reprojection",
    }  # fmt: skip
    none = check_calibration(None, 2)
    assert [c.name for c in none.failed] == ["views", "solve"] and "need 3" in none["solve"].detail
    with pytest.raises(CalibrationError, match="min_views"):
        GateLimits(min_views=2)
    with pytest.raises(CalibrationError, match="max_board_spread_mm"):
        GateLimits(max_board_spread_mm=0.0)


def test_degenerate_motion_is_its_own_criterion(views_dir: Path) -> None:
    from graspview.calibration.procedure import assess
    from graspview.errors import DegenerateMotionError

    views, _ = _solved(views_dir)
    # Every view at the same flange orientation: no rotation between views.
    same = [type(v)(views[0].T_base_ee, v.detection, None, v.rgb, v.image) for v in views]
    outcome = assess(same, BOARD, K_VGA)
    assert not outcome.accepted and outcome.result is None
    assert "motion_diversity" in [c.name for c in outcome.gate.failed]
    with pytest.raises(DegenerateMotionError):
        solve_hand_eye([v.T_base_ee for v in same], [v.detection.T_cam_board for v in same])


def test_square_length_scan_finds_the_printed_size(views_dir: Path) -> None:
    views, _ = _solved(views_dir)
    ee = np.array([v.T_base_ee for v in views])
    cb = np.array([v.detection.T_cam_board for v in views])
    P = BOARD.corner_points_board()
    for wrong in (0.8, 1.25):
        cb_wrong = cb.copy()
        cb_wrong[:, :3, 3] *= wrong  # what PnP returns with the square length off by `wrong`
        s, spread, spread_given = square_length_scan(ee, cb_wrong, P * wrong)
        assert s * wrong == pytest.approx(1.0, abs=0.01) and spread < 0.2 * spread_given


def test_board_spec_hints_name_the_mismatch(views_dir: Path) -> None:
    from graspview.capture.io import load_rgb

    images = [("a", load_rgb(views_dir / "images" / "000.png"))]
    wrong_layout = CharucoBoardSpec(squares_x=6, squares_y=6, dictionary="DICT_5X5_100")
    hints = board_spec_hints(wrong_layout, images, K_VGA)
    assert hints and "squares" in hints[0]
    small = CharucoBoardSpec(squares_x=4, squares_y=4, dictionary="DICT_5X5_100")
    assert "ids up to" in board_spec_hints(small, images, K_VGA)[0]


# --- the bounded solve ----------------------------------------------------------------------------
def test_the_vectorised_reprojection_matches_opencv(views_dir: Path) -> None:
    views, result = _solved(views_dir, n=5)
    best = result.best
    dist = np.array([0.05, -0.02, 0.001, -0.002, 0.01])
    for D in (None, dist):
        ref = []
        for v in views:
            T = inv_pose(best.T_ee_cam) @ inv_pose(v.T_base_ee) @ best.T_base_board
            uv, _ = cv2.projectPoints(
                v.detection.points_board, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K_VGA, D
            )
            ref.append((uv.reshape(-1, 2) - v.detection.corners_px).reshape(-1))
        got = _reprojection_errors(
            np.array([v.T_base_ee for v in views]),
            best.T_ee_cam,
            best.T_base_board,
            [v.detection for v in views],
            K_VGA,
            D,
        )
        np.testing.assert_allclose(got, np.concatenate(ref), atol=1e-9)


def test_the_solve_budget_caps_iterations_and_time(views_dir: Path) -> None:
    views, full = _solved(views_dir)
    assert full.holdout_folds == 12 and full.notes == ()
    args = (
        [v.T_base_ee for v in views],
        [v.detection.T_cam_board for v in views],
    )
    kw = {
        "points_board": BOARD.corner_points_board(),
        "observations": [v.detection for v in views],
        "K": K_VGA,
    }
    capped = solve_hand_eye(*args, budget=SolveBudget(max_iterations=1, holdout_iterations=1), **kw)
    assert any("iteration cap (1)" in n for n in capped.notes), capped.notes
    late = solve_hand_eye(*args, budget=SolveBudget(time_s=1e-9), **kw)
    assert late.holdout_folds == 0 and any("time budget" in n for n in late.notes)
    report = check_calibration(late, len(views))
    assert "holdout_reprojection" in [c.name for c in report.failed]
    assert report["holdout_reprojection"].value is None
    with pytest.raises(CalibrationError, match="time budget"):
        SolveBudget(time_s=0.0)


# --- a live (sim) run saved and solved again ------------------------------------------------------
def test_a_rejected_live_run_keeps_its_frames_and_leaves_the_cell(tmp_path: Path, cell) -> None:
    pytest.importorskip("mujoco")
    from graspview.calibration.sim_capture import make_rig
    from graspview.commands.calibrate import calibrate_command

    world, robot = make_rig()
    before = cell.read_bytes()
    lines: list[str] = []
    try:
        rc = calibrate_command(
            cell, False, 6, tmp_path / "out", robot_factory=lambda _p: robot, save_images=False,
            limits=GateLimits(max_mount_distance_m=0.01), echo=lines.append,
        )  # fmt: skip
    finally:
        world.close()
    assert rc == 1 and cell.read_bytes() == before
    record = json.loads((tmp_path / "out" / "handeye.json").read_text())
    assert record["status"] == "rejected" and record["gate"]["failed"] == ["mount_distance"]
    assert any("--max-mount-distance" in h for h in record["gate"]["hints"])
    # The frames were saved as a views folder: with the default limits it is accepted offline.
    rc, lines, again = _from(tmp_path / "out", tmp_path / "again", cell)
    assert rc == 0, lines
    assert (
        again["estimates"] == record["estimates"] and again["best_method"] == record["best_method"]
    )
    assert cell.read_bytes() != before


# --- real eye-in-hand frames ----------------------------------------------------------------------
def _real_folder(root: Path, invert: bool = False) -> Path:
    """The handeye-real frames as a views folder (absolute image paths: nothing is copied)."""
    frames = REAL / "20231011"
    if not (frames / "000_image.jpg").is_file():
        pytest.skip(f"real eye-in-hand data not found at {REAL}")
    root.mkdir(parents=True)
    board = {"squares_x": 5, "squares_y": 7, "square_length_m": 0.024}
    board |= {"marker_length_m": 0.018, "dictionary": "DICT_4X4_250"}
    (root / "board.json").write_text(json.dumps(board))
    info = (REAL / "20231006_camera_info.yaml").read_text()
    row = next(line for line in info.splitlines() if "data" in line and "612." in line)
    K = np.array(json.loads(row.split(":", 1)[1])).reshape(3, 3)
    (root / "intrinsics.json").write_text(
        json.dumps({"K": K.tolist(), "width": 640, "height": 480})
    )
    T = [np.loadtxt(frames / f"{i:03d}.csv") for i in range(42)]
    if invert:
        T = [inv_pose(t) for t in T]
    names = [str(frames / f"{i:03d}_image.jpg") for i in range(42)]
    (root / "poses.json").write_text(
        json.dumps({"images": names, "T_base_ee": [t.tolist() for t in T]})
    )
    return root


def test_real_eye_in_hand_frames_pass_the_gate(tmp_path: Path) -> None:
    folder = _real_folder(tmp_path / "real")
    rc, lines, record = _from(folder, tmp_path / "out", save_images=False)
    assert rc == 0, lines
    assert len(record["views"]) == 40 and len(record["skipped"]) == 2  # 035 and 037: 4 corners
    gate = {c["name"]: c for c in record["gate"]["criteria"]}
    assert 0.03 < gate["mount_distance"]["value"] < 0.08  # the README: about 54 mm
    assert gate["holdout_reprojection"]["value"] < 3.0
    est = record["estimates"]
    dt, _ = pose_error(np.array(est["park"]["T_ee_cam"]), np.array(est["horaud"]["T_ee_cam"]))
    assert dt < 1.0  # Park and Horaud agree to 0.2 mm on these frames
    # The optical axis along -z of the flange (the README's description of the mount).
    assert np.array(record["T_ee_cam"])[2, 2] < -0.9


@pytest.mark.slow
def test_real_frames_with_inverted_poses_are_refused_with_the_hint(tmp_path: Path) -> None:
    folder = _real_folder(tmp_path / "real", invert=True)
    rc, _, record = _from(folder, tmp_path / "out", save_images=False)
    assert rc == 1 and record["status"] == "rejected"
    assert {"mount_distance", "board_spread"} <= set(record["gate"]["failed"])
    assert any("inverted" in h for h in record["gate"]["hints"])
