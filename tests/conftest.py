"""Test-wide settings: headless MuJoCo rendering and an offline Hugging Face hub; a headless
Chromium for the report layout tests."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# Set before any test imports mujoco: EGL (Mesa llvmpipe) renders headless on a CPU.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# Nothing may download weights: adapters are tested on tiny local models only.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


@pytest.fixture(scope="session")
def chromium() -> str:
    """A headless Chromium for the report layout tests; skipped where none is installed, unless
    GRASPVIEW_REQUIRE_BROWSER=1 (CI installs one and must not skip silently)."""
    from graspview.report.browser import find_chromium

    exe = find_chromium()
    if exe is None:
        message = "no Chromium installed (Debian: apt-get install chromium)"
        if os.environ.get("GRASPVIEW_REQUIRE_BROWSER") == "1":
            pytest.fail(f"GRASPVIEW_REQUIRE_BROWSER=1 but {message}")
        pytest.skip(message)
    return exe


@pytest.fixture(scope="session")
def small_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A minimal valid recording (two views, model-output arrays, a result) written by the
    recording writer itself, without running an episode."""
    from graspview.pipeline import NBVConfig, PipelineConfig
    from graspview.recording.format import RecordingWriter, to_json_value
    from graspview.robots.base import Observation

    root = tmp_path_factory.mktemp("small") / "recording"
    writer = RecordingWriter(root, background=False)
    K = [[50.0, 0.0, 8.0], [0.0, 50.0, 6.0], [0.0, 0.0, 1.0]]
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.4]
    state = {"T_base_cam": T.tolist(), "T_base_tcp": T.tolist(), "q": [0.0] * 7}
    writer.write_manifest(
        {
            "query": "the mango",
            "config": to_json_value(PipelineConfig(mode="sv", nbv=NBVConfig(budget=0))),
            "robot": {"name": "fuzz", "K": K, "image_hw": [12, 16], "T_ee_cam": np.eye(4).tolist(),
                      "T_ee_tcp": None, "initial": state},
            "backend_labels": {},
            "complete": True,
            "final_arrays": "arrays/final.npz",
        }
    )  # fmt: skip
    rng = np.random.default_rng(0)
    for i in range(2):
        writer.add_call({"kind": "robot", "method": "capture", "view": i, "T": T.tolist()})
        rgb = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
        obs = Observation(rgb, np.array(K), T, float(i), depth=np.ones((12, 16), np.float32))
        writer.write_view(i, obs, {"T_base_tcp": T.tolist(), "joint_positions": [0.0] * 7})
    relative = writer.write_arrays("mask_000", {"mask": np.ones((12, 16), bool)})
    writer.add_call({"kind": "model", "stage": "segmentation", "method": "segment",
                     "arrays": relative})  # fmt: skip
    writer.write_arrays("final", {"captured_masks": np.ones((2, 12, 16), bool)})
    writer.write_result({"status": "no_grasp", "reason": "fuzz"})
    writer.close()
    return root


@pytest.fixture(scope="session")
def small_views_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from graspview.calibration.charuco import CharucoBoardSpec
    from graspview.calibration.folder import write_view_folder

    root = tmp_path_factory.mktemp("small") / "views"
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (12, 16, 3), dtype=np.uint8) for _ in range(3)]
    K = np.array([[50.0, 0.0, 8.0], [0.0, 50.0, 6.0], [0.0, 0.0, 1.0]])
    write_view_folder(root, CharucoBoardSpec(), K, None, images, [np.eye(4)] * 3)
    return root


@pytest.fixture(scope="session")
def posed_views(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Three posed sim views of a mango among a box and a can, 20 deg apart, with their poses,
    true depths and segmentations, K, the box a user would draw around the mango, and a fourth
    view (``away``) whose frame holds no mango."""
    pytest.importorskip("mujoco")
    import json

    from PIL import Image

    from graspview.geometry import look_at
    from graspview.sim.types import ObjectPlacement
    from graspview.sim.world import build_world

    world = build_world(
        [
            ObjectPlacement("mango", "target", (0.55, 0.0, 0.03)),
            ObjectPlacement("cracker_box", "box", (0.58, 0.16, 0.1), 0.3),
            ObjectPlacement("soda_can", "can", (0.62, -0.14, 0.07)),
        ],
        seed=0,
    )
    try:
        world.settle(max_time_s=1.0)
        centre = world.object_pose("target")[:3, 3].copy()
        poses = [
            look_at(
                centre + np.array([0.28 * np.cos(a), 0.28 * np.sin(a), 0.36]), centre, [0, 0, -1]
            )
            for a in (-0.35, 0.0, 0.35)
        ]
        rgbs = [world.render_rgb(T) for T in poses]
        depths = [world.render_depth(T) for T in poses]
        segs = [world.render_segmentation(T) for T in poses]
        seg = segs[0]
        # A fourth view, from beside view 2, looking past the can: the mango is out of its frame.
        away_pose = look_at(
            centre + np.array([0.28 * np.cos(0.35), 0.28 * np.sin(0.35), 0.36]),
            centre + np.array([0.2, -0.7, 0.0]),
            [0, 0, -1],
        )
        away = dict(
            rgb=world.render_rgb(away_pose),
            depth=world.render_depth(away_pose),
            seg=world.render_segmentation(away_pose),
            pose=away_pose,
        )
        K = world.camera.K.copy()
    finally:
        world.close()
    rows, cols = np.nonzero(seg == 0)  # object 0 = the mango: the box a user would draw
    box = [cols.min() - 8.0, rows.min() - 8.0, cols.max() + 9.0, rows.max() + 9.0]
    d = tmp_path_factory.mktemp("posed")
    paths = []
    for i, rgb in enumerate(rgbs):
        Image.fromarray(rgb).save(d / f"view{i}.png")
        paths.append(d / f"view{i}.png")
    (d / "K.json").write_text(json.dumps({"K": K.tolist()}))
    (d / "poses.json").write_text(
        json.dumps({"T_base_cam": {p.name: T.tolist() for p, T in zip(paths, poses)}})
    )
    Image.fromarray(away["rgb"]).save(d / "away.png")
    away["path"] = d / "away.png"
    # segs: the simulator's segmentation of each view (object 0 = the mango); away: the extra view.
    return dict(
        dir=d, paths=paths, poses=poses, depths=depths, K=K, box=box, centre=centre, segs=segs,
        away=away,
    )  # fmt: skip
