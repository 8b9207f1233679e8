"""``vggt`` geometry backend: VGGT (Wang et al., CVPR 2025) over the upstream ``vggt`` package.

VGGT is not on PyPI; install it from its repository (``pip install
git+https://github.com/facebookresearch/vggt``). The import is lazy and a missing package raises
MissingExtraError with that hint.

Preprocessing reproduces VGGT's ``load_and_preprocess_images(..., mode="crop")``: width resized to
518, height scaled with the aspect ratio and rounded to a multiple of 14, bicubic, values in
[0, 1] (the model normalises internally); a height above 518 is centre-cropped to 518. The crop is
recorded in ``Reconstruction.input_to_grid``. Outputs are converted here: the 9-D pose encoding
``[t(3), quaternion xyzw (4), fov_h, fov_w]`` (camera-from-world, OpenCV) to ``T_cam_model`` and
grid intrinsics, depth ``(S, H, W)``, points unprojected from depth in the first view's frame,
``is_metric=False``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import require
from graspview.perception.base import (
    InvalidImageError,
    ModelOutputError,
    Reconstruction,
    ReconstructionHints,
    check_image,
)
from graspview.perception.models._convert import PATCH_SIZE, reconstruction_from_camera_outputs
from graspview.perception.models._torch import (
    import_torch,
    load_pretrained,
    require_model_path,
    resize_rgb,
    select_device,
    to_numpy,
    to_tensor,
)

FEATURE = "geometry backend 'vggt'"
INSTALL_HINT = "VGGT is not on PyPI: pip install git+https://github.com/facebookresearch/vggt"
TARGET_WIDTH = 518


def import_vggt_model_class() -> Any:
    """The upstream ``vggt.models.vggt.VGGT`` class, or MissingExtraError with the install hint."""
    import_torch(FEATURE)
    module = require("vggt.models.vggt", feature=FEATURE, extra="models", hint=INSTALL_HINT)
    return module.VGGT


def crop_mode_geometry(input_hw: tuple[int, int]) -> tuple[tuple[int, int], int]:
    """VGGT crop mode: the resized (h, 518) before cropping, and the top rows cropped away."""
    h, w = input_hw
    resized_h = round(h * (TARGET_WIDTH / w) / PATCH_SIZE) * PATCH_SIZE
    resized_h = max(PATCH_SIZE, resized_h)
    top = (resized_h - TARGET_WIDTH) // 2 if resized_h > TARGET_WIDTH else 0
    return (resized_h, TARGET_WIDTH), top


def crop_mode_affine(input_hw: tuple[int, int]) -> NDArray[np.float64]:
    """3x3 map from input pixels to grid pixels under crop mode (pixel-centre convention)."""
    (rh, rw), top = crop_mode_geometry(input_hw)
    sx, sy = rw / input_hw[1], rh / input_hw[0]
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5 - top], [0, 0, 1.0]])


def preprocess_crop_mode(
    images: Sequence[NDArray[np.uint8]],
) -> tuple[NDArray[np.float32], tuple[int, int]]:
    """(S, H, W, 3) float32 in [0, 1] on the VGGT grid and the input (H, W)."""
    if len(images) == 0:
        raise InvalidImageError("reconstruct needs at least one image")
    checked = [check_image(im, f"images[{i}]") for i, im in enumerate(images)]
    input_hw = (int(checked[0].shape[0]), int(checked[0].shape[1]))
    for i, im in enumerate(checked):
        if im.shape[:2] != input_hw:
            # Upstream pads mixed sizes with white; one wrist camera never needs that, and a silent
            # pad would shift the intrinsics of some views, so refuse instead.
            raise InvalidImageError(
                f"all images must share one size; images[0] is {input_hw}, "
                f"images[{i}] is {im.shape[:2]}"
            )
    (rh, rw), top = crop_mode_geometry(input_hw)
    out = np.stack([resize_rgb(im, (rh, rw), "bicubic") for im in checked])
    if rh > TARGET_WIDTH:
        out = out[:, top : top + TARGET_WIDTH]
    return np.ascontiguousarray(out), input_hw


def quaternion_xyzw_to_matrix(q: NDArray) -> NDArray[np.float64]:
    """(..., 4) quaternions, real part last (VGGT's convention), to rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ModelOutputError("VGGT returned a zero quaternion")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def pose_encoding_to_cameras(
    pose_enc: NDArray, grid_hw: tuple[int, int]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """VGGT ``absT_quaR_FoV`` (S, 9) -> camera-from-world (S, 3, 4) and intrinsics (S, 3, 3)."""
    enc = np.asarray(pose_enc, dtype=np.float64)
    if enc.ndim != 2 or enc.shape[1] != 9:
        raise ModelOutputError(f"VGGT pose encoding must have shape (S, 9), got {enc.shape}")
    if not np.all(np.isfinite(enc)):
        raise ModelOutputError("VGGT returned a non-finite pose encoding")
    H, W = grid_hw
    R = quaternion_xyzw_to_matrix(enc[:, 3:7])
    extrinsics = np.concatenate([R, enc[:, :3, None]], axis=2)
    fov_h, fov_w = enc[:, 7], enc[:, 8]
    if np.any(fov_h <= 0) or np.any(fov_w <= 0) or np.any(fov_h >= np.pi) or np.any(fov_w >= np.pi):
        raise ModelOutputError(f"VGGT returned fields of view outside (0, pi): {enc[:, 7:]}")
    K = np.zeros((enc.shape[0], 3, 3))
    K[:, 0, 0] = (W / 2.0) / np.tan(fov_w / 2.0)
    K[:, 1, 1] = (H / 2.0) / np.tan(fov_h / 2.0)
    K[:, 0, 2] = W / 2.0
    K[:, 1, 2] = H / 2.0
    K[:, 2, 2] = 1.0
    return extrinsics, K


def reconstruction_from_vggt_predictions(
    predictions: dict[str, Any], input_hw: tuple[int, int], input_to_grid: NDArray | None
) -> Reconstruction:
    """Convert a VGGT forward's dict (batch 1) to a Reconstruction in our conventions."""
    for key in ("pose_enc", "depth", "depth_conf"):
        if key not in predictions:
            raise ModelOutputError(f"VGGT output lacks {key!r}")
    depth = to_numpy(predictions["depth"], "depth")
    if depth.ndim == 5:  # (B, S, H, W, 1)
        depth = depth[0, ..., 0]
    elif depth.ndim == 4:  # (B, S, H, W)
        depth = depth[0]
    conf = to_numpy(predictions["depth_conf"], "depth_conf")
    conf = conf[0] if conf.ndim == 4 else conf
    pose_enc = to_numpy(predictions["pose_enc"], "pose_enc")
    pose_enc = pose_enc[0] if pose_enc.ndim == 3 else pose_enc
    if depth.ndim != 3:
        raise ModelOutputError(f"VGGT depth has an unexpected shape {depth.shape}")
    extrinsics, K = pose_encoding_to_cameras(pose_enc, (depth.shape[1], depth.shape[2]))
    return reconstruction_from_camera_outputs(
        depth=depth,
        confidence=conf,
        extrinsics=extrinsics,
        intrinsics=K,
        input_hw=input_hw,
        source="vggt",
        input_to_grid=input_to_grid,
    )


class VGGTReconstructor:
    """Reconstructor over an upstream VGGT model.

    model_path: a local directory or a hub id you choose, loaded with ``VGGT.from_pretrained``;
    model: an already built model (anything callable as ``model(images)`` with images (S, 3, H,
    W) in [0, 1], returning VGGT's prediction dict).
    """

    name = "vggt"

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        model: Any = None,
        device: str | None = "auto",
    ) -> None:
        self._torch = import_torch(FEATURE)
        self.device = select_device(device)
        if model is None:
            model = load_pretrained(
                import_vggt_model_class(), require_model_path(model_path, self.name), self.name
            )
        if hasattr(model, "to"):
            model = model.to(self.device)
        if hasattr(model, "eval"):
            model = model.eval()
        self.model = model

    def reconstruct(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> Reconstruction:
        """Depth, confidence, points and cameras of ``images``; ``hints`` are not used."""
        torch = self._torch
        grid, input_hw = preprocess_crop_mode(images)
        x = torch.stack([to_tensor(im, None, None, self.device) for im in grid])
        with torch.inference_mode():
            if self.device.type == "cuda":
                major = torch.cuda.get_device_capability(self.device)[0]
                dtype = torch.bfloat16 if major >= 8 else torch.float16  # VGGT's own recommendation
                with torch.autocast(device_type="cuda", dtype=dtype):
                    predictions = self.model(x)
            else:
                predictions = self.model(x)
        return reconstruction_from_vggt_predictions(
            predictions, input_hw, crop_mode_affine(input_hw)
        )


def create(model_path: str | Path | None = None, device: str | None = "auto") -> VGGTReconstructor:
    """Registry factory: ``model_path`` is required (a local directory or a hub id you choose)."""
    import_vggt_model_class()  # fail with the install hint before asking for weights
    return VGGTReconstructor(require_model_path(model_path, "vggt"), device=device)
