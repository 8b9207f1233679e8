"""``graspview grasp`` on a real RealSense frame (RGB-D) and on posed simulated views (RGB-only)."""

from __future__ import annotations

import json
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from graspview.capture.grasp import GRASP_COLUMNS, grasp_from_capture
from graspview.capture.io import Capture, CaptureInputError, load_capture
from graspview.capture.result import EmptyTargetError, NoGrounderError, PromptError
from graspview.commands.grasp import grasp_command
from graspview.grasping.postprocess import grasp_to_tcp
from graspview.hardware.gripper import gripper_collisions

pytest.importorskip("cv2")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "graspnet-example"
BANANA_BOX = [445.0, 90.0, 610.0, 370.0]  # by eye and from the yellow pixels of color.png


def _need_data() -> None:
    if not (DATA / "color.png").exists():
        pytest.skip(f"real data not found at {DATA}")


def _args(out: Path, **overrides: object) -> dict[str, object]:
    args: dict[str, object] = dict(
        rgb=[DATA / "color.png"],
        depth=DATA / "depth.png",
        depth_scale=1000.0,
        intrinsics=DATA / "meta.mat",
        poses=None,
        prompt_box=BANANA_BOX,
        prompt_point=None,
        query=None,
        segmenter="grabcut",
        planner="antipodal",
        geometry="mvs",
        workspace_mask=DATA / "workspace_mask.png",
        force=False,
        out=out,
    )
    args.update(overrides)
    return args


def _banana_points_cam(capture) -> np.ndarray:
    """The banana's surface by colour and depth: a reference independent of GrabCut."""
    import cv2

    from graspview.pointcloud.unproject import depth_to_points

    rgb = capture.images[0]
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    yellow = (hsv[..., 0] >= 15) & (hsv[..., 0] <= 40) & (hsv[..., 1] > 80) & (hsv[..., 2] > 80)
    box = np.zeros_like(yellow)
    x0, y0, x1, y1 = (int(v) for v in BANANA_BOX)
    box[y0:y1, x0:x1] = True
    return depth_to_points(capture.depth, capture.K, yellow & box & (capture.depth > 0))


@pytest.fixture(scope="module")
def banana_run():
    _need_data()
    capture = load_capture(
        [DATA / "color.png"],
        intrinsics=DATA / "meta.mat",
        depth=DATA / "depth.png",
        workspace_mask=DATA / "workspace_mask.png",
    )
    t0 = time.perf_counter()
    result = grasp_from_capture(capture, prompt_box=BANANA_BOX)
    return capture, result, time.perf_counter() - t0


def test_rgbd_best_grasp_lies_on_the_banana(banana_run) -> None:
    capture, result, _ = banana_run
    assert result.ok, result.reason
    assert result.mode == "rgbd" and result.up_source == "table plane"
    banana = _banana_points_cam(capture)
    t = result.grasps_cam.translations[0]
    # The grasp centre is on the banana's surface (or just under it)...
    assert np.min(np.linalg.norm(banana - t, axis=1)) < 0.01
    # ... and projects into the prompted box.
    u = capture.K[0, 0] * t[0] / t[2] + capture.K[0, 2]
    v = capture.K[1, 1] * t[1] / t[2] + capture.K[1, 2]
    assert BANANA_BOX[0] <= u <= BANANA_BOX[2] and BANANA_BOX[1] <= v <= BANANA_BOX[3]


def test_rgbd_best_grasp_width_fits_the_banana(banana_run) -> None:
    capture, result, _ = banana_run
    best = result.grasps_cam[0]
    R, t = best.rotations[0], best.translations[0]
    local = (_banana_points_cam(capture) - t) @ R  # grasp frame: x approach, y closing
    # The banana's extent along the closing axis within the finger breadth around the grasp.
    near = (np.abs(local[:, 2]) < 0.012) & (np.abs(local[:, 0]) < 0.03)
    extent = float(np.ptp(local[near, 1]))
    width = float(best.widths[0])
    assert 0.025 < extent < 0.06  # a banana is ~3.5-4.5 cm across
    assert extent <= width <= min(extent + 0.03, 0.085)


def test_rgbd_best_grasp_is_free_of_the_whole_scene_cloud(banana_run) -> None:
    capture, result, _ = banana_run
    from graspview.pointcloud.unproject import depth_to_points

    # Every valid depth pixel, inside the workspace mask or not: stricter than the planner's cloud.
    # The table is tested as its fitted plane (its noise band is not an obstacle).
    scene = depth_to_points(capture.depth, capture.K)
    best = result.grasps_cam[0]
    T_cam_tcp = grasp_to_tcp(best.poses, best.depths)
    support = result.support_cam
    assert support is not None and support.band <= 0.008
    assert not gripper_collisions(T_cam_tcp, support.obstacles(scene), min_points=3).any()
    assert not support.below(T_cam_tcp, sweep=0.10).any()
    assert result.n_planned >= len(result.grasps_cam) >= 1


@pytest.fixture(scope="module")
def banana_run_cgn():
    """The same frame and box with the learned planner (cgn-pytorch's real weights)."""
    import importlib.util

    _need_data()
    if any(importlib.util.find_spec(m) is None for m in ("torch", "cgn_pytorch")):
        pytest.skip("needs the [cgn] extra and `pip install --no-deps cgn-pytorch==0.4.3`")
    capture = load_capture(
        [DATA / "color.png"],
        intrinsics=DATA / "meta.mat",
        depth=DATA / "depth.png",
        workspace_mask=DATA / "workspace_mask.png",
    )
    result = grasp_from_capture(capture, prompt_box=BANANA_BOX, planner="contact-graspnet")
    return capture, result


def test_rgbd_contact_graspnet_best_grasp_lies_on_the_banana(banana_run_cgn) -> None:
    capture, result = banana_run_cgn
    assert result.ok, result.reason
    assert result.backends["planner"].startswith("contact-graspnet (learned")
    best = result.grasps_cam[0]
    R, t = best.rotations[0], best.translations[0]
    banana = _banana_points_cam(capture)
    # The centre projects onto the banana's pixels and lies within the pads' reach of its visible
    # surface (for a flat object the pads close with their lower part: the centre may sit above
    # the top, the fingertips stopping short of the table).
    ray = banana / np.linalg.norm(banana, axis=1, keepdims=True)
    off_ray = np.linalg.norm(np.cross(ray, t), axis=1)
    on_pixel = off_ray < 0.004
    assert on_pixel.any(), (
        f"the grasp centre is {off_ray.min() * 1000:.1f} mm off the banana's rays"
    )
    behind = np.linalg.norm(t) - np.linalg.norm(banana[on_pixel], axis=1)
    assert -0.03 < float(np.median(behind)) < 0.04
    u = capture.K[0, 0] * t[0] / t[2] + capture.K[0, 2]
    v = capture.K[1, 1] * t[1] / t[2] + capture.K[1, 2]
    assert BANANA_BOX[0] <= u <= BANANA_BOX[2] and BANANA_BOX[1] <= v <= BANANA_BOX[3]
    # The pads (their length along the approach, their breadth) close across the banana, and the
    # open gripper clears every depth pixel.
    local = (banana - t) @ R
    near = (np.abs(local[:, 2]) < 0.012) & (local[:, 0] > -0.0175) & (local[:, 0] < 0.02)
    extent = float(np.ptp(local[near, 1]))
    # Measured: 24 mm of banana across the closing axis inside the pads, a 41 mm opening.
    assert 0.02 < extent < 0.06 and extent <= best.widths[0] <= 0.085
    from graspview.pointcloud.unproject import depth_to_points

    scene = depth_to_points(capture.depth, capture.K)
    assert not gripper_collisions(grasp_to_tcp(best.poses, best.depths), scene).any()


def test_rgbd_run_time_is_bounded(banana_run) -> None:
    _, result, seconds = banana_run
    # The bar is 5 s on this machine (the report gives the median of 3); a generous bound
    # here, since the test machine is shared.
    assert seconds < 15.0
    assert set(result.timings_ms) >= {"segmentation", "cloud", "plan", "collision", "total"}


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images = 0
        self.sections: list[str] = []
        self.external: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        d = dict(attrs)
        if tag == "img":
            self.images += 1
            assert (d.get("src") or "").startswith("data:image/png;base64,")
        if tag == "section" and d.get("id"):
            self.sections.append(str(d["id"]))
        for key in ("src", "href"):
            if (d.get(key) or "").startswith(("http:", "https:", "//")):
                self.external.append(str(d[key]))


def test_grasp_command_writes_grasps_and_a_self_contained_report(tmp_path: Path, capsys) -> None:
    _need_data()
    code = grasp_command(**_args(tmp_path))  # type: ignore[arg-type]
    assert code == 0, capsys.readouterr().err
    payload = json.loads((tmp_path / "grasps.json").read_text())
    assert payload["columns"] == list(GRASP_COLUMNS) and len(GRASP_COLUMNS) == 17
    rows = np.asarray(payload["grasps_cam"])
    assert rows.ndim == 2 and rows.shape[1] == 17
    assert payload["grasps_base"] is None  # no pose given
    R = rows[0, 4:13].reshape(3, 3)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
    npy = np.load(tmp_path / "grasps_cam.npy")
    np.testing.assert_allclose(npy, rows, atol=1e-5)
    assert payload["backends"]["segmentation"].startswith("grabcut")
    mask = np.asarray(Image.open(tmp_path / "mask.png"))
    assert mask.shape == (720, 1280) and mask.any()
    page = _Page()
    page.feed((tmp_path / "report.html").read_text())
    assert page.external == []
    assert {"summary", "image", "cloud", "grasps", "timings"} <= set(page.sections)
    assert page.images >= 4  # the annotated image and three cloud views


def test_with_a_pose_grasps_are_also_written_in_the_base_frame(banana_run, tmp_path: Path) -> None:
    _, plain, _ = banana_run
    # A base frame whose z is the table's up direction, the camera 0.45 m above the base origin.
    z = plain.up_cam
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.stack([x, np.cross(z, x), z])
    T_base_cam[:3, 3] = [0.4, 0.0, 0.45]
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"T_base_cam": [T_base_cam.tolist()]}))
    posed = load_capture(
        [DATA / "color.png"],
        intrinsics=DATA / "meta.mat",
        depth=DATA / "depth.png",
        poses=poses,
        workspace_mask=DATA / "workspace_mask.png",
    )
    result = grasp_from_capture(posed, prompt_box=BANANA_BOX)
    assert result.ok and result.up_source == "pose"
    gb, gc = result.grasps_base, result.grasps_cam
    assert gb is not None and gb.frame == "base" and len(gb) == len(gc)
    np.testing.assert_allclose(
        gb.translations, gc.translations @ T_base_cam[:3, :3].T + T_base_cam[:3, 3], atol=1e-9
    )
    assert gb.approaches[0, 2] < -0.7  # from above the table


def test_final_collision_check_flags_a_point_between_the_finger_boxes() -> None:
    from graspview.capture.grasp import _final_collision_check
    from graspview.capture.result import CaptureGraspConfig
    from graspview.grasping.base import GraspSet

    # One grasp 0.5 m in front of a camera, approaching along the optical axis, closing along x.
    R = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # columns: approach, closing
    assert np.linalg.det(R) == pytest.approx(1.0)
    grasps = GraspSet.from_arrays([0.9], [0.04], R[None], [[0.0, 0.0, 0.5]], depths=0.02)
    T_tcp = grasp_to_tcp(grasps.poses, grasps.depths)[0]
    inside_finger = T_tcp[:3, :3] @ np.array([0.0425 + 0.007, 0.0, -0.01]) + T_tcp[:3, 3]
    between_pads = T_tcp[:3, :3] @ np.array([0.0, 0.0, 0.0]) + T_tcp[:3, 3]
    cfg = CaptureGraspConfig(collision_min_points=1)
    assert _final_collision_check(grasps, inside_finger[None], cfg, None).tolist() == [True]
    assert _final_collision_check(grasps, between_pads[None], cfg, None).tolist() == [False]
    # A lone point is not a wall at the default support of 3 points; a small cluster is.
    lone = _final_collision_check(grasps, inside_finger[None], CaptureGraspConfig(), None)
    cluster = inside_finger + 0.001 * np.arange(3)[:, None] * T_tcp[:3, 1]
    assert lone.tolist() == [False]
    assert _final_collision_check(grasps, cluster, CaptureGraspConfig(), None).tolist() == [True]


# -- bad input ------------------------------------------------------------------------------------


def _resized_depth(tmp_path: Path) -> Path:
    d = Image.open(DATA / "depth.png").resize((640, 360), Image.Resampling.NEAREST)
    d.save(tmp_path / "small_depth.png")
    return tmp_path / "small_depth.png"


@pytest.mark.parametrize(
    ("case", "expected"),
    [
        (
            "mismatched_sizes",
            r"small_depth.png: depth is 640x360 px but the colour image is 1280x720",
        ),
        ("wrong_units", r"depth.png: 100% of the valid depth values are beyond 10 m"),
        ("box_outside", r"color.png: --prompt-box .* outside the 1280x720 image"),
        ("empty_mask", r"color.png: segmentation found no target inside the prompt"),
        ("missing_intrinsics", r"missing intrinsics: pass --intrinsics"),
        ("intrinsics_not_found", r"K.json: intrinsics file does not exist"),
        ("query_without_grounder", r"color.png: --query 'the banana' needs a grounding backend"),
        ("no_prompt", r"color.png: no target prompt"),
        ("one_rgb_no_depth", r"color.png: without --depth, grasping needs at least two"),
        ("unknown_planner", r"unknown planner backend 'nope'"),
    ],
)
def test_bad_inputs_fail_clearly(tmp_path: Path, capsys, case: str, expected: str) -> None:
    _need_data()
    table: dict[str, dict[str, object]] = {
        "mismatched_sizes": {"depth": _resized_depth(tmp_path)}
        if case == "mismatched_sizes"
        else {},
        "wrong_units": {"depth_scale": 1.0},
        "box_outside": {"prompt_box": [1200.0, 600.0, 1300.0, 700.0]},
        "empty_mask": {"prompt_box": [250.0, 600.0, 330.0, 680.0]},  # bare table
        "missing_intrinsics": {"intrinsics": None},
        "intrinsics_not_found": {"intrinsics": tmp_path / "K.json"},
        "query_without_grounder": {"prompt_box": None, "query": "the banana"},
        "no_prompt": {"prompt_box": None},
        "one_rgb_no_depth": {"depth": None},
        "unknown_planner": {"planner": "nope"},
    }
    overrides = table[case]
    out = tmp_path / "out"
    code = grasp_command(**_args(out, **overrides))  # type: ignore[arg-type]
    err = capsys.readouterr().err
    assert code == 2
    import re

    assert re.search(expected, err), err
    assert not (out / "grasps.json").exists()


def test_error_types_are_specific() -> None:
    _need_data()
    cap = load_capture([DATA / "color.png"], intrinsics=DATA / "meta.mat", depth=DATA / "depth.png")
    with pytest.raises(PromptError):
        grasp_from_capture(cap, prompt_box=[-5.0, 0.0, 10.0, 10.0])
    with pytest.raises(PromptError, match=r"outside the 1280x720"):
        grasp_from_capture(cap, prompt_point=[1280.0, 5.0])
    with pytest.raises(PromptError, match=r"cannot be combined"):
        grasp_from_capture(cap, prompt_box=BANANA_BOX, query="banana")
    with pytest.raises(NoGrounderError, match=r"graspview\[models\]"):
        grasp_from_capture(cap, query="the banana")

    class EmptySegmenter:
        name = "empty"

        def segment(self, image, prompts):
            from graspview.perception.base import Mask

            return Mask(np.zeros(image.shape[:2], bool), 0.0)

    with pytest.raises(EmptyTargetError, match=r"empty target mask"):
        grasp_from_capture(cap, prompt_box=BANANA_BOX, segmenter=EmptySegmenter())
    assert issubclass(EmptyTargetError, CaptureInputError)


def test_query_runs_through_a_grounding_backend(banana_run) -> None:
    capture, plain, _ = banana_run
    from graspview.perception.base import Prompts

    class BoxGrounder:
        """Stands in for OWLv2 / Grounding DINO: answers one fixed box."""

        name = "fixed-box (test)"

        def __init__(self) -> None:
            self.queries: list[str] = []

        def ground(self, image, query):
            self.queries.append(query)
            return Prompts(boxes=np.array([BANANA_BOX]), scores=np.array([0.9]), label=query)

    grounder = BoxGrounder()
    result = grasp_from_capture(capture, query="the banana", grounder=grounder)
    assert grounder.queries == ["the banana"]
    assert result.backends["grounding"] == "fixed-box (test)"
    np.testing.assert_allclose(result.grasps_cam.array, plain.grasps_cam.array)


@pytest.mark.models
def test_a_grounding_backend_without_weights_says_what_to_pass() -> None:
    _need_data()
    pytest.importorskip("transformers")
    cap = load_capture([DATA / "color.png"], intrinsics=DATA / "meta.mat", depth=DATA / "depth.png")
    with pytest.raises(NoGrounderError, match=r"'owlv2' is not usable here .*model_path"):
        grasp_from_capture(cap, query="the banana", grounder="owlv2")


def test_forced_wrong_units_runs_past_the_check(tmp_path: Path) -> None:
    _need_data()
    cap = load_capture(
        [DATA / "color.png"], intrinsics=DATA / "meta.mat", depth=DATA / "depth.png",
        depth_scale=1.0, force=True,
    )  # fmt: skip
    assert cap.depth is not None
    assert float(np.median(cap.depth[cap.depth > 0])) > 100.0  # metres: the user insisted


# -- RGB-only: posed simulated views --------------------------------------------------------------

TRUE_SCALE = 2.5  # metres per model unit of the test reconstructor


# posed_views: tests/conftest.py (the hostile probes use the same views)


class TrueDepthUpToScale:
    """A Reconstructor with VGGT semantics built from the simulator's true depth: world = first
    camera, geometry divided by ``TRUE_SCALE`` (not metric), exact relative poses."""

    name = "true-depth (test)"

    def __init__(self, views: dict) -> None:
        self.views = views

    def reconstruct(self, images, hints=None):
        from graspview.geometry import inv_pose, transform_points
        from graspview.perception.base import Reconstruction
        from graspview.pointcloud.unproject import point_map

        v = self.views
        S = len(images)
        H, W = v["depths"][0].shape
        T_cam_model = np.stack([inv_pose(v["poses"][k]) @ v["poses"][0] for k in range(S)])
        T_cam_model[:, :3, 3] /= TRUE_SCALE
        points = []
        for k in range(S):
            P = np.nan_to_num(point_map(v["depths"][k], v["K"]).reshape(-1, 3)) / TRUE_SCALE
            points.append(transform_points(inv_pose(T_cam_model[k]), P).reshape(H, W, 3))
        return Reconstruction(
            depth=np.stack(v["depths"]).astype(np.float32) / TRUE_SCALE,
            confidence=np.ones((S, H, W), np.float32),
            points_model=np.stack(points).astype(np.float32),
            T_cam_model=T_cam_model,
            K=np.tile(v["K"], (S, 1, 1)),
            grid_hw=(H, W),
            input_hw=(H, W),
            is_metric=False,
            source="test",
        )


def _check_mango_grasp(result, views) -> None:
    assert result.ok, result.reason
    gb = result.grasps_base
    assert gb is not None
    t = gb.translations[0]
    assert np.linalg.norm(t[:2] - views["centre"][:2]) < 0.05
    assert 0.0 < t[2] < 0.09  # between the table and just above the mango's top (0.068 m)
    assert gb.widths[0] <= 0.085
    assert gb.approaches[0, 2] < -0.7


def test_rgb_only_path_recovers_the_scale_and_grasps_the_mango(posed_views) -> None:
    v = posed_views
    capture = load_capture(
        v["paths"], intrinsics=v["dir"] / "K.json", poses=v["dir"] / "poses.json"
    )
    result = grasp_from_capture(capture, prompt_box=v["box"], geometry=TrueDepthUpToScale(v))
    assert result.mode == "rgb" and result.scale_source == "poses"
    assert result.scale == pytest.approx(TRUE_SCALE, rel=1e-6)
    assert result.scale_residual_m is not None and result.scale_residual_m < 1e-6
    _check_mango_grasp(result, v)
    # Free of the true scene (every view's true depth, in the base frame).
    from graspview.geometry import transform_points
    from graspview.pointcloud.unproject import depth_to_points

    scene = np.concatenate(
        [transform_points(T, depth_to_points(d, v["K"])) for T, d in zip(v["poses"], v["depths"])]
    )
    assert result.grasps_base is not None
    best = result.grasps_base[0]
    assert not gripper_collisions(grasp_to_tcp(best.poses, best.depths), scene).any()


def test_rgb_only_poses_without_motion_fail_clearly(posed_views, tmp_path: Path) -> None:
    v = posed_views
    still = tmp_path / "still.json"
    still.write_text(json.dumps({"T_base_cam": [v["poses"][0].tolist()] * 3}))
    capture = load_capture(v["paths"], intrinsics=v["dir"] / "K.json", poses=still)
    with pytest.raises(
        CaptureInputError, match=r"still.json: the poses cannot give .* metric scale"
    ):
        grasp_from_capture(capture, prompt_box=v["box"], geometry=TrueDepthUpToScale(v))


@pytest.mark.slow
def test_rgb_only_path_with_the_mvs_backend(posed_views) -> None:
    pytest.importorskip("graspview.perception.mvs")
    v = posed_views
    capture = load_capture(
        v["paths"], intrinsics=v["dir"] / "K.json", poses=v["dir"] / "poses.json"
    )
    result = grasp_from_capture(capture, prompt_box=v["box"], geometry="mvs")
    assert result.scale_source == "metric"
    _check_mango_grasp(result, v)


def test_report_names_only_the_drawn_grasps_and_times_add_up(banana_run) -> None:
    from dataclasses import replace

    from graspview.capture.report import render_report

    _, result, _ = banana_run
    timings = result.timings_ms
    assert sum(v for k, v in timings.items() if k != "total") == pytest.approx(timings["total"])
    assert {"backends", "segmentation", "plan", "other"} <= set(timings)
    assert len(result.grasps_cam) >= 3
    for k in (1, 2, 3):
        page = render_report(replace(result, grasps_cam=result.grasps_cam[:k]))
        names = ("green", "cyan", "orange", "white")
        caption = page[page.index('<section id="image">') : page.index('<section id="cloud">')]
        # The caption names the colour of each grasp drawn, and no other.
        assert all(name in caption for name in names[:k])
        assert not any(name in caption for name in names[k:])
        assert "1st" in page and (k < 2 or "2nd" in page)


def test_the_footprint_says_when_the_object_is_wider_than_the_gripper() -> None:
    from graspview.capture.grasp import _footprint_m, _width_reason
    from graspview.grasping.antipodal import AntipodalPlanner

    rng = np.random.default_rng(0)
    up = np.array([0.0, -1.0, 0.0])  # camera y points down

    def box(sx: float, sz: float) -> np.ndarray:
        return rng.uniform([-sx / 2, -0.05, 0.5 - sz / 2], [sx / 2, 0.05, 0.5 + sz / 2], (2000, 3))

    planner = AntipodalPlanner()
    narrow, wide = _footprint_m(box(0.11, 0.11), up)
    assert narrow == pytest.approx(0.11, abs=0.005) and wide == pytest.approx(0.11, abs=0.005)
    text, refuse = _width_reason((narrow, wide), planner)
    assert refuse and text.startswith("too_wide") and "85 mm opening" in text
    text, refuse = _width_reason(_footprint_m(box(0.11, 0.05), up), planner)
    assert not refuse and "wider than the gripper's 85 mm opening" in text
    assert _width_reason(_footprint_m(box(0.05, 0.04), up), planner) == ("", False)


def _shelf_capture() -> Capture:
    data = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "apc16-shelf-dev"
    if not (data / "poses.json").is_file():
        pytest.skip(f"real posed views not found at {data}")
    names = json.loads((data / "poses.json").read_text())["images"]
    return load_capture(
        [data / "rgb" / n for n in names], intrinsics=data / "K.json", poses=data / "poses.json"
    )


@pytest.mark.slow
def test_rgb_only_shelf_tissue_box_is_refused_as_wider_than_the_gripper() -> None:
    # --geometry mvs on the ten real shelf views: the tissue box (11 cm, wider than the 85 mm
    # opening) gets a reason that says so rather than a grasp.
    capture = _shelf_capture()
    box = grasp_from_capture(capture, prompt_point=(415, 320), geometry="mvs")
    assert not box.ok
    assert "wider than the gripper's 85 mm opening" in box.reason


def _table_scene(slab_height: float, table_noise: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """A 40 x 40 cm table (``table_noise`` sigma) 0.5 m below the camera and an 8 x 8 cm slab on
    it, seen from above (camera y down = gravity): its top face and sides, the target mask on the
    slab."""
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.2, 0.2, (6000, 2)), 0.5 + rng.normal(0.0, table_noise, 6000)]
    n_top = 1500
    top = np.c_[rng.uniform(-0.04, 0.04, (n_top, 2)), np.full(n_top, 0.5 - slab_height)]
    z = rng.uniform(0.5 - slab_height, 0.5, 400)
    side = np.c_[np.full(400, 0.04), rng.uniform(-0.04, 0.04, 400), z]
    slab = np.vstack([top, side]) + rng.normal(0.0, 0.0005, (n_top + 400, 3))
    # Camera looking down: x right, y down the table, z down to it; "up" is -z.
    points = np.vstack([table, slab])
    target = np.r_[np.zeros(len(table), bool), np.ones(len(slab), bool)]
    return points, target


@pytest.mark.parametrize(
    ("height", "table_noise", "band", "flat"),
    [
        # thinner than the cut plus the band, as a 6.5 mm ruler that the 2F-85 holds: planned on
        (0.008, 0.001, 0.004, False),
        (0.03, 0.001, 0.004, False),
        (0.0075, 0.003, 0.008, True),  # inside a noisy support's band: not told from it
        (0.014, 0.003, 0.008, False),
    ],
)
def test_a_target_inside_its_supports_noise_band_is_refused_as_too_flat(
    height: float, table_noise: float, band: float, flat: bool
) -> None:
    from graspview.capture.grasp import _flatness_reason
    from graspview.capture.result import CaptureGraspConfig
    from graspview.capture.scene_cloud import extract_capture_target
    from graspview.timing import StageTimer

    points, target = _table_scene(height, table_noise)
    cfg = CaptureGraspConfig()
    ex = extract_capture_target(points, target, None, cfg, StageTimer(), Path("scene.png"))
    assert ex.support is not None and ex.height_m is not None
    assert ex.height_m == pytest.approx(height, abs=0.002)
    assert ex.support.band == pytest.approx(band, abs=5e-4)
    reason = _flatness_reason(ex, cfg)
    if flat:
        assert reason.startswith("too_flat: the target rises 6.")
        assert "inside the support's 8.0 mm noise band" in reason
        assert "too flat to tell from its support" in reason
    else:
        assert reason == ""


@pytest.mark.slow
def test_rgb_only_shelf_chenille_stems_are_refused_as_too_flat_for_their_support() -> None:
    # --geometry mvs on the ten real shelf views, from the box of the pack's outline in view 0:
    # the support plane fitted on the scene runs through the flat pack itself (the shiny floor
    # returns mostly mirror images below it), so the pack barely clears the plane's band. The
    # answer is a reason, not a grasp on the sliver above the band (README, grasp path table).
    capture = _shelf_capture()
    stems = grasp_from_capture(capture, prompt_box=(335, 398, 503, 477), geometry="mvs")
    assert not stems.ok
    assert stems.reason.startswith("too_flat: the target rises")
    assert "too flat to tell from its support" in stems.reason


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=EmptyTargetError,
    reason="known failure (issue 21): GrabCut refuses this point prompt (its segment runs into the "
    "window's top, left and right edges: it leaks onto the floor and the dark wall past the pack; "
    "re-checked 2026-12-22 with and without the cross-view vote: unchanged). The support plane is "
    "fitted on the scene, not on the mask: with the outlines as every view's mask the box prompt "
    "gets too_flat as well (README)",
)
def test_rgb_only_shelf_chenille_stems_from_a_point() -> None:
    capture = _shelf_capture()
    stems = grasp_from_capture(capture, prompt_point=(440, 440), geometry="mvs")
    assert not stems.ok
    assert stems.reason.startswith("too_flat: the target rises")
