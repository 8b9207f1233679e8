"""Real geometry adapters: Depth Anything 3 on a tiny random network, VGGT's conversions on a fake.

Nothing is downloaded: DA3 is built from a tiny config and round-tripped through a local
checkpoint directory; VGGT's preprocessing and output conversion are checked against a fake model
that returns VGGT-shaped tensors made from known cameras.
"""

from __future__ import annotations

import importlib.util
import json
import time

import numpy as np
import pytest

from graspview.errors import MissingExtraError
from graspview.perception.base import InvalidImageError, ModelOutputError

pytestmark = pytest.mark.models
torch = pytest.importorskip("torch")

from graspview.geometry.camera import look_at  # noqa: E402
from graspview.perception.models import _convert  # noqa: E402
from graspview.perception.models import vggt as vggt_adapter  # noqa: E402

# ----------------------------------------------------------------------------- shared conversion


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_anchor_to_first_view_gives_identity_and_relative_poses():
    rng = np.random.default_rng(0)
    T_cam_world = np.stack([_random_pose(rng) for _ in range(3)])
    T_cam_model = _convert.anchor_to_first_view(T_cam_world)
    np.testing.assert_allclose(T_cam_model[0], np.eye(4), atol=1e-12)
    # Relative motion between views is unchanged by the choice of world.
    for s in (1, 2):
        rel_world = T_cam_world[s] @ np.linalg.inv(T_cam_world[0])
        np.testing.assert_allclose(T_cam_model[s], rel_world, atol=1e-12)


def test_unprojected_points_reproject_to_their_pixels_and_depth():
    rng = np.random.default_rng(1)
    S, H, W = 2, 6, 8
    depth = rng.uniform(0.5, 2.0, size=(S, H, W)).astype(np.float32)
    K = np.tile(np.array([[7.0, 0, 4.0], [0, 6.0, 3.0], [0, 0, 1]]), (S, 1, 1))
    ext = np.stack([_random_pose(rng) for _ in range(S)])[:, :3, :]
    rec = _convert.reconstruction_from_camera_outputs(
        depth, np.ones_like(depth), ext, K, (12, 16), "test"
    )
    for s in range(S):
        p = rec.points_model[s].reshape(-1, 3).astype(np.float64)
        p_cam = p @ rec.T_cam_model[s][:3, :3].T + rec.T_cam_model[s][:3, 3]
        np.testing.assert_allclose(p_cam[:, 2], depth[s].ravel(), rtol=1e-5)
        uv = p_cam[:, :2] / p_cam[:, 2:] * [K[s, 0, 0], K[s, 1, 1]] + [K[s, 0, 2], K[s, 1, 2]]
        v, u = np.mgrid[0:H, 0:W]
        np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-3)
    assert rec.is_metric is False and rec.grid_hw == (H, W) and rec.input_hw == (12, 16)


def test_non_finite_model_output_raises():
    depth = np.ones((1, 4, 4), np.float32)
    depth[0, 1, 1] = np.nan
    with pytest.raises(ModelOutputError, match="non-finite depth"):
        _convert.reconstruction_from_camera_outputs(
            depth, np.ones_like(depth), np.eye(4)[None, :3], np.eye(3)[None], (4, 4), "test"
        )


# ----------------------------------------------------------------------------- Depth Anything 3

TINY_DA3_CONFIG = {
    "__object__": {
        "path": "depth_anything_3.model.da3",
        "name": "DepthAnything3Net",
        "args": "as_params",
    },
    "net": {
        "__object__": {
            "path": "depth_anything_3.model.dinov2.dinov2",
            "name": "DinoV2",
            "args": "as_params",
        },
        "name": "vits",
        "out_layers": [0, 1, 2, 3],
        "alt_start": 2,
        "qknorm_start": 2,
        "rope_start": 2,
        "cat_token": True,
    },
    "head": {
        "__object__": {
            "path": "depth_anything_3.model.dualdpt",
            "name": "DualDPT",
            "args": "as_params",
        },
        "dim_in": 64,
        "output_dim": 2,
        "features": 16,
        "out_channels": [8, 16, 32, 32],
    },
    "cam_enc": {
        "__object__": {
            "path": "depth_anything_3.model.cam_enc",
            "name": "CameraEnc",
            "args": "as_params",
        },
        "dim_out": 32,
        "num_heads": 2,
    },
    "cam_dec": {
        "__object__": {
            "path": "depth_anything_3.model.cam_dec",
            "name": "CameraDec",
            "args": "as_params",
        },
        "dim_in": 64,
    },
}


@pytest.fixture
def tiny_da3(monkeypatch):
    """A DA3 config whose 'vits' backbone is shrunk to 32 channels x 4 blocks (~0.3 M params)."""
    pytest.importorskip("depth_anything_3")
    import depth_anything_3.model.dinov2.dinov2 as dinov2
    from depth_anything_3.model.dinov2.vision_transformer import DinoVisionTransformer

    def tiny_vit(patch_size=14, **kwargs):
        return DinoVisionTransformer(
            patch_size=patch_size, embed_dim=32, depth=4, num_heads=2, mlp_ratio=2, **kwargs
        )

    # DinoV2 only knows the published sizes; the DA3 config schema cannot describe a smaller one.
    monkeypatch.setattr(dinov2, "vit_small", tiny_vit)
    return TINY_DA3_CONFIG


def _scene_images(n: int, hw=(480, 640)) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    base = rng.integers(0, 255, size=(hw[0] // 8, hw[1] // 8, 3), dtype=np.uint8)
    return [np.kron(np.roll(base, i, axis=1), np.ones((8, 8, 1), np.uint8)) for i in range(n)]


def test_da3_grid_size_rule():
    from graspview.perception.models.depth_anything3 import grid_hw_for

    assert grid_hw_for((480, 640), 518) == (392, 518)
    assert grid_hw_for((640, 480), 518) == (518, 392)
    h, w = grid_hw_for((333, 517), 518)
    assert h % 14 == 0 and w % 14 == 0


def test_da3_tiny_save_load_round_trip_and_two_views_at_518(tiny_da3, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from graspview.perception.models import depth_anything3 as da3

    torch.manual_seed(0)
    net = da3.build_net(tiny_da3)
    ckpt = da3.save_pretrained(net, tmp_path / "da3-tiny", net_config=tiny_da3)
    assert json.loads((ckpt / "config.json").read_text())["net_config"]["head"]["features"] == 16
    rec_model = da3.DepthAnything3Reconstructor(ckpt, device="cpu")
    for a, b in zip(net.state_dict().values(), rec_model.net.state_dict().values()):
        assert torch.equal(a, b)

    images = _scene_images(2)
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        rec = rec_model.reconstruct(images)
        times.append(time.perf_counter() - t0)
    print(f"DA3 tiny, 2 views 480x640 -> grid {rec.grid_hw}: {np.round(np.array(times) * 1e3)} ms")
    assert rec.grid_hw == (392, 518) and rec.input_hw == (480, 640)
    assert rec.depth.shape == (2, 392, 518) and rec.points_model.shape == (2, 392, 518, 3)
    np.testing.assert_allclose(rec.T_cam_model[0], np.eye(4), atol=1e-9)
    assert rec.is_metric is False and rec.source == "depth-anything-3"
    # Points of view 1 expressed in camera 1 have view 1's depth as z (frames are consistent).
    p = rec.points_model[1].reshape(-1, 3).astype(np.float64)
    z = p @ rec.T_cam_model[1][2, :3] + rec.T_cam_model[1][2, 3]
    np.testing.assert_allclose(z, rec.depth[1].ravel(), rtol=1e-3, atol=1e-4)
    # The loaded network computes what the saved one does.
    small = _scene_images(2, (96, 128))
    rec_saved = da3.DepthAnything3Reconstructor(net=net, device="cpu", process_res=140).reconstruct(
        small
    )
    rec_model.process_res = 140
    np.testing.assert_allclose(rec_model.reconstruct(small).depth, rec_saved.depth, rtol=1e-5)


def test_da3_official_preset_layout_is_read(tiny_da3, tmp_path, monkeypatch):
    """A checkpoint naming a package preset loads that preset (here: a registered tiny one)."""
    from depth_anything_3.registry import MODEL_REGISTRY
    from omegaconf import OmegaConf

    from graspview.perception.models import depth_anything3 as da3

    yaml_path = tmp_path / "tiny.yaml"
    yaml_path.write_text(OmegaConf.to_yaml(OmegaConf.create(tiny_da3)))
    monkeypatch.setitem(MODEL_REGISTRY, "graspview-tiny", str(yaml_path))
    net = da3.build_net(tiny_da3)
    ckpt = da3.save_pretrained(net, tmp_path / "ckpt", model_name="graspview-tiny")
    loaded = da3.load_net(ckpt)
    assert all(
        torch.equal(a, b) for a, b in zip(net.state_dict().values(), loaded.state_dict().values())
    )


def test_da3_bad_inputs_and_missing_checkpoint(tiny_da3, tmp_path):
    from graspview.perception.models import depth_anything3 as da3
    from graspview.perception.models._torch import ModelLoadError

    with pytest.raises(ValueError, match="needs model_path"):
        da3.create()
    with pytest.raises(ModelLoadError, match=r"is missing|not a checkpoint"):
        da3.DepthAnything3Reconstructor(tmp_path, device="cpu")
    # Weights that do not fit the config are refused, not half-loaded.
    ckpt = da3.save_pretrained(da3.build_net(tiny_da3), tmp_path / "ckpt", net_config=tiny_da3)
    config = json.loads((ckpt / "config.json").read_text())
    config["net_config"]["head"]["features"] = 8
    (ckpt / "config.json").write_text(json.dumps(config))
    with pytest.raises(ModelLoadError, match="do not fit"):
        da3.load_net(ckpt)
    rec_model = da3.DepthAnything3Reconstructor(
        net=da3.build_net(tiny_da3), device="cpu", process_res=140
    )
    with pytest.raises(InvalidImageError):
        rec_model.reconstruct([np.zeros((48, 64, 3), np.float32)])
    with pytest.raises(InvalidImageError, match="share one size"):
        rec_model.reconstruct([np.zeros((48, 64, 3), np.uint8), np.zeros((64, 48, 3), np.uint8)])
    with pytest.raises(InvalidImageError):
        rec_model.reconstruct([])


def test_da3_non_finite_network_output_raises(tiny_da3):
    from graspview.perception.models import depth_anything3 as da3

    net = da3.build_net(tiny_da3)
    with torch.no_grad():
        next(p for n, p in net.named_parameters() if "head" in n).fill_(float("nan"))
    rec_model = da3.DepthAnything3Reconstructor(net=net, device="cpu", process_res=140)
    with pytest.raises(ModelOutputError):
        rec_model.reconstruct(_scene_images(2, (96, 128)))


# ----------------------------------------------------------------------------- VGGT


def test_vggt_crop_mode_sizes_and_affine():
    assert vggt_adapter.crop_mode_geometry((480, 640)) == ((392, 518), 0)
    (rh, rw), top = vggt_adapter.crop_mode_geometry((640, 480))
    assert (rh, rw) == (686, 518) and top == 84
    grid, input_hw = vggt_adapter.preprocess_crop_mode([np.zeros((640, 480, 3), np.uint8)])
    assert grid.shape == (1, 518, 518, 3) and input_hw == (640, 480)
    # The input image's centre pixel lands at the grid centre in both cases.
    for hw in ((480, 640), (640, 480)):
        A = vggt_adapter.crop_mode_affine(hw)
        centre = A @ [(hw[1] - 1) / 2, (hw[0] - 1) / 2, 1]
        grid_h = min(vggt_adapter.crop_mode_geometry(hw)[0][0], 518)
        np.testing.assert_allclose(centre[:2], [(518 - 1) / 2, (grid_h - 1) / 2], atol=1e-9)


class FakeVGGT:
    """Returns VGGT-shaped predictions for known cameras (B=1): pose_enc, depth, depth_conf, ..."""

    def __init__(
        self, T_cam_world: np.ndarray, fov_hw: tuple[float, float], depth_value: float = 1.5
    ):
        from scipy.spatial.transform import Rotation

        quat_xyzw = Rotation.from_matrix(T_cam_world[:, :3, :3]).as_quat()  # scalar last, as VGGT
        enc = np.concatenate(
            [T_cam_world[:, :3, 3], quat_xyzw, np.tile(fov_hw, (len(T_cam_world), 1))], 1
        )
        self.pose_enc = torch.tensor(enc[None], dtype=torch.float32)
        self.depth_value = depth_value
        self.seen_shape: tuple[int, ...] | None = None
        self.seen_range: tuple[float, float] | None = None

    def __call__(self, images):
        S, _, H, W = images.shape
        self.seen_shape = tuple(images.shape)
        self.seen_range = (float(images.min()), float(images.max()))
        depth = torch.full((1, S, H, W, 1), self.depth_value)
        return {
            "pose_enc": self.pose_enc,
            "depth": depth,
            "depth_conf": torch.ones(1, S, H, W),
            "world_points": torch.zeros(1, S, H, W, 3),
            "world_points_conf": torch.ones(1, S, H, W),
            "images": images[None],
        }


def test_vggt_adapter_converts_fake_model_outputs():
    T_base_cam0 = look_at(
        np.array([0.4, 0.0, 0.5]), np.array([0.5, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
    )
    T_base_cam1 = look_at(
        np.array([0.6, 0.2, 0.5]), np.array([0.5, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
    )
    # VGGT's world is its first camera: camera-from-world = inv(T_base_cam0^-1 T_base_cam_s).
    T_cam_world = np.stack(
        [np.linalg.inv(np.linalg.inv(T_base_cam0) @ T) for T in (T_base_cam0, T_base_cam1)]
    )
    fov_h, fov_w = 0.9, 1.1
    fake = FakeVGGT(T_cam_world, (fov_h, fov_w))
    adapter = vggt_adapter.VGGTReconstructor(model=fake, device="cpu")
    rec = adapter.reconstruct(_scene_images(2))
    assert fake.seen_shape == (2, 3, 392, 518)
    assert 0.0 <= fake.seen_range[0] and fake.seen_range[1] <= 1.0  # VGGT normalises internally
    np.testing.assert_allclose(rec.T_cam_model, T_cam_world, atol=1e-5)
    np.testing.assert_allclose(rec.K[0, 0, 0], 259 / np.tan(fov_w / 2), rtol=1e-5)
    np.testing.assert_allclose(rec.K[0, 1, 1], 196 / np.tan(fov_h / 2), rtol=1e-5)
    np.testing.assert_allclose(rec.K[0, :2, 2], [259, 196])
    assert rec.depth.shape == (2, 392, 518) and np.allclose(rec.depth, 1.5)
    # The centre pixel of view 1 at depth 1.5 lies 1.5 m along camera 1's optical axis.
    centre_model = rec.points_model[1, 196, 259].astype(np.float64)
    T_model_cam1 = np.linalg.inv(rec.T_cam_model[1])
    np.testing.assert_allclose(
        centre_model, T_model_cam1[:3, :3] @ [0, 0, 1.5] + T_model_cam1[:3, 3], atol=1e-4
    )
    assert rec.source == "vggt" and rec.is_metric is False and rec.input_to_grid is not None


def test_vggt_bad_outputs_raise():
    T = np.stack([np.eye(4), np.eye(4)])
    fake = FakeVGGT(T, (0.9, 1.1))
    fake.pose_enc[0, 1, 3:7] = 0.0
    with pytest.raises(ModelOutputError, match="zero quaternion"):
        vggt_adapter.VGGTReconstructor(model=fake, device="cpu").reconstruct(_scene_images(2))
    fake = FakeVGGT(T, (0.9, 1.1), depth_value=float("inf"))
    with pytest.raises(ModelOutputError, match="NaN or infinite"):
        vggt_adapter.VGGTReconstructor(model=fake, device="cpu").reconstruct(_scene_images(2))


@pytest.mark.skipif(importlib.util.find_spec("vggt") is not None, reason="vggt is installed here")
def test_vggt_missing_package_names_extra_and_install_hint():
    with pytest.raises(MissingExtraError) as info:
        vggt_adapter.create(model_path="/nonexistent")
    assert info.value.extra == "models" and "git+https://github.com/facebookresearch/vggt" in str(
        info.value
    )


@pytest.mark.skipif(
    importlib.util.find_spec("vggt") is None, reason="vggt (upstream, not on PyPI) is not installed"
)
def test_vggt_pose_decoding_matches_upstream():
    from vggt.utils.pose_enc import pose_encoding_to_extri_intri

    rng = np.random.default_rng(5)
    enc = np.concatenate(
        [rng.normal(size=(3, 3)), rng.normal(size=(3, 4)), rng.uniform(0.5, 1.5, (3, 2))], 1
    )
    ext_ref, K_ref = pose_encoding_to_extri_intri(
        torch.tensor(enc[None], dtype=torch.float32), (392, 518)
    )
    ext, K = vggt_adapter.pose_encoding_to_cameras(enc, (392, 518))
    np.testing.assert_allclose(ext, ext_ref[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(K, K_ref[0].numpy(), rtol=1e-5)
