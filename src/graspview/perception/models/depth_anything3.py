"""``depth-anything-3`` geometry backend: Depth Anything 3 multi-view depth + cameras.

Uses the ``depth_anything_3`` package's network (``DepthAnything3Net``) directly; its high-level
``DepthAnything3`` API class is not used because it imports export dependencies (moviepy, gsplat,
...) that a ``--no-deps`` install lacks. Preprocessing is done here (PIL + numpy): longest side
resized to ``process_res`` with both sides rounded to multiples of the 14-pixel patch, ImageNet
normalisation. The network is run with reference-view strategy ``"first"`` so the first input image
stays the world (VGGT semantics); the outputs are up to scale (``is_metric=False``).

Checkpoint layout (what the official hub checkpoints and :func:`save_pretrained` use): a directory
with ``config.json`` holding ``{"model_name": "<preset>"}`` (a preset of the package's
``configs/``) or ``{"net_config": {...}}`` (a full network config in the package's YAML schema),
and ``model.safetensors`` whose keys carry the ``model.`` prefix of the API wrapper.
"""

from __future__ import annotations

import json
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
from graspview.perception.models._convert import (
    PATCH_SIZE,
    reconstruction_from_camera_outputs,
    resize_affine,
)
from graspview.perception.models._torch import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ModelLoadError,
    import_torch,
    require_model_path,
    resize_rgb,
    select_device,
    to_numpy,
    to_tensor,
)

FEATURE = "geometry backend 'depth-anything-3'"
_WEIGHTS = "model.safetensors"
_PREFIX = "model."  # the API wrapper stores the network as ``self.model``


def _Wrapper(net: Any) -> Any:
    """A module holding ``net`` as ``.model``: the key layout of the official API wrapper."""
    torch = import_torch(FEATURE)
    wrapper = torch.nn.Module()
    wrapper.model = net
    return wrapper


def _import_da3() -> Any:
    import_torch(FEATURE)
    return require(
        "depth_anything_3.cfg",
        feature=FEATURE,
        extra="models",
        hint="pip install --no-deps depth-anything-3 einops addict omegaconf",
    )


def grid_hw_for(input_hw: tuple[int, int], process_res: int = 518) -> tuple[int, int]:
    """Model grid for an image: longest side ~``process_res``, both sides multiples of 14."""
    h, w = input_hw
    scale = process_res / max(h, w)
    return (
        max(PATCH_SIZE, round(h * scale / PATCH_SIZE) * PATCH_SIZE),
        max(PATCH_SIZE, round(w * scale / PATCH_SIZE) * PATCH_SIZE),
    )


def build_net(net_config: dict[str, Any] | str | Path) -> Any:
    """A randomly initialised ``DepthAnything3Net`` (or variant) from a config dict or YAML path."""
    cfg = _import_da3()
    from omegaconf import OmegaConf

    if isinstance(net_config, (str, Path)):
        conf = cfg.load_config(str(net_config))
    else:
        conf = OmegaConf.create(net_config)
    return cfg.create_object(conf)


def _net_config_from_checkpoint(config: dict[str, Any], where: str) -> Any:
    if "net_config" in config:
        return config["net_config"]
    if "model_name" in config:
        _import_da3()
        from depth_anything_3.registry import MODEL_REGISTRY

        name = config["model_name"]
        if name not in MODEL_REGISTRY:
            raise ModelLoadError(
                f"{where}: unknown Depth Anything 3 preset {name!r}; "
                f"known: {', '.join(MODEL_REGISTRY)}"
            )
        return MODEL_REGISTRY[name]
    raise ModelLoadError(f"{where}: config.json has neither 'model_name' nor 'net_config'")


def load_net(model_path: str | Path) -> Any:
    """Load a network from a checkpoint directory, or a hub id the user names explicitly."""
    import_torch(FEATURE)
    path_str = require_model_path(model_path, "depth-anything-3")
    path = Path(path_str).expanduser()
    if not path.is_dir():
        if path_str.startswith((".", "/", "~")) or path.exists():
            raise ModelLoadError(f"depth-anything-3: {path_str!r} is not a checkpoint directory")
        hub = require("huggingface_hub", feature=FEATURE, extra="models")
        try:
            path = Path(hub.snapshot_download(repo_id=path_str))
        except Exception as exc:  # the hub raises many unrelated types; report them all the same
            raise ModelLoadError(f"depth-anything-3: could not fetch {path_str!r}: {exc}") from exc
    config_file, weights_file = path / "config.json", path / _WEIGHTS
    for f in (config_file, weights_file):
        if not f.is_file():
            raise ModelLoadError(f"depth-anything-3: {f} is missing")
    config = json.loads(config_file.read_text())
    net = build_net(_net_config_from_checkpoint(config, str(path)))
    from safetensors import safe_open
    from safetensors.torch import load_model

    with safe_open(str(weights_file), framework="pt") as f:
        prefixed = any(k.startswith(_PREFIX) for k in f.keys())
    # safetensors' load_model restores tensors the head shares between modules.
    target = _Wrapper(net) if prefixed else net
    try:
        load_model(target, str(weights_file), strict=True)
    except RuntimeError as exc:
        raise ModelLoadError(
            f"depth-anything-3: weights in {path} do not fit the config: {exc}"
        ) from exc
    return net.eval()


def save_pretrained(
    net: Any, directory: str | Path, *, model_name: str | None = None, net_config: Any = None
) -> Path:
    """Write ``net`` in the checkpoint layout :func:`load_net` reads (official-compatible keys)."""
    if (model_name is None) == (net_config is None):
        raise ValueError("give exactly one of model_name (a package preset) or net_config")
    from safetensors.torch import save_model

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    if net_config is not None:
        from omegaconf import OmegaConf

        if isinstance(net_config, (str, Path)):
            net_config = OmegaConf.to_container(_import_da3().load_config(str(net_config)))
        elif not isinstance(net_config, dict):
            net_config = OmegaConf.to_container(net_config)
        config: dict[str, Any] = {"net_config": net_config}
    else:
        config = {"model_name": model_name}
    (out / "config.json").write_text(json.dumps(config, indent=2))
    save_model(_Wrapper(net), str(out / _WEIGHTS))
    return out


class DepthAnything3Reconstructor:
    """Reconstructor over a Depth Anything 3 network.

    model_path: checkpoint directory (or a hub id you choose); net: an already built network
    instead (e.g. from :func:`build_net`). process_res: longest side of the model grid.
    """

    name = "depth-anything-3"

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        net: Any = None,
        process_res: int = 518,
        device: str | None = "auto",
    ) -> None:
        torch = import_torch(FEATURE)
        if process_res < PATCH_SIZE:
            raise ValueError(f"process_res must be >= {PATCH_SIZE}, got {process_res}")
        self.device = select_device(device)
        self.net = net if net is not None else load_net(require_model_path(model_path, self.name))
        self.net = self.net.to(self.device).eval()
        self.process_res = int(process_res)
        self._torch = torch

    def preprocess(self, images: Sequence[NDArray[np.uint8]]) -> tuple[Any, tuple[int, int]]:
        """(1, S, 3, h, w) normalised tensor and the input (H, W)."""
        if len(images) == 0:
            raise InvalidImageError("reconstruct needs at least one image")
        checked = [check_image(im, f"images[{i}]") for i, im in enumerate(images)]
        input_hw = checked[0].shape[:2]
        for i, im in enumerate(checked):
            if im.shape[:2] != input_hw:
                raise InvalidImageError(
                    f"all images must share one size; images[0] is {input_hw}, "
                    f"images[{i}] is {im.shape[:2]}"
                )
        grid = grid_hw_for(input_hw, self.process_res)
        batch = [
            to_tensor(resize_rgb(im, grid), IMAGENET_MEAN, IMAGENET_STD, self.device)
            for im in checked
        ]
        return self._torch.stack(batch)[None], (int(input_hw[0]), int(input_hw[1]))

    def reconstruct(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> Reconstruction:
        """Depth, confidence, points and cameras of ``images``; ``hints`` are not used."""
        torch = self._torch
        x, input_hw = self.preprocess(images)
        with torch.inference_mode():
            if self.device.type == "cuda":
                dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
                with torch.autocast(device_type="cuda", dtype=dtype):
                    out = self.net(x, None, None, [], False, False, "first")
            else:
                out = self.net(x, None, None, [], False, False, "first")
        for key in ("depth", "depth_conf", "extrinsics", "intrinsics"):
            if key not in out:
                raise ModelOutputError(
                    f"Depth Anything 3 output lacks {key!r}: this variant does not predict "
                    "multi-view "
                    "cameras (use a multi-view preset such as da3-large)"
                )
        grid_hw = (int(x.shape[-2]), int(x.shape[-1]))
        return reconstruction_from_camera_outputs(
            depth=to_numpy(out["depth"][0], "depth"),
            confidence=to_numpy(out["depth_conf"][0], "depth_conf"),
            extrinsics=to_numpy(out["extrinsics"][0], "extrinsics"),
            intrinsics=to_numpy(out["intrinsics"][0], "intrinsics"),
            input_hw=input_hw,
            source=self.name,
            input_to_grid=resize_affine(input_hw, grid_hw),
        )


def create(
    model_path: str | Path | None = None, process_res: int = 518, device: str | None = "auto"
) -> DepthAnything3Reconstructor:
    """Registry factory: ``model_path`` is required (a local checkpoint or a hub id you choose)."""
    return DepthAnything3Reconstructor(
        require_model_path(model_path, "depth-anything-3"), process_res=process_res, device=device
    )
