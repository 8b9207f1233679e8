"""Shared helpers of the real-model adapters: imports, device choice, loading, preprocessing.

Nothing here downloads anything by itself: weights come from the ``model_path`` a user passes (a
local directory written by ``save_pretrained``, or a hub id the user chooses; with
``HF_HUB_OFFLINE=1`` a hub id resolves only from the local cache). torch is imported inside the
functions so that importing this module stays cheap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError, require
from graspview.perception.base import ModelOutputError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class ModelLoadError(GraspViewError, OSError):
    """Weights or a config could not be loaded from the path / id the user gave."""


def import_torch(feature: str, extra: str = "models") -> Any:
    """``import torch`` or raise MissingExtraError naming ``extra``."""
    return require("torch", feature=feature, extra=extra)


def import_transformers(feature: str, extra: str = "models") -> Any:
    import_torch(feature, extra)
    return require("transformers", feature=feature, extra=extra)


def select_device(device: str | None = "auto") -> Any:
    """``"auto"`` picks CUDA, then Apple MPS, then CPU; any other string is passed to torch."""
    torch = import_torch("model device selection")
    if device in (None, "auto"):
        if torch.cuda.is_available():
            return torch.device("cuda")
        mps = getattr(torch.backends, "mps", None)
        if mps is not None and mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    return torch.device(device)


def require_model_path(model_path: str | Path | None, backend: str) -> str:
    """The user-given weights location as a string; refuse to guess one (no default downloads)."""
    if model_path is None or str(model_path).strip() == "":
        raise ValueError(
            f"the {backend} backend needs model_path: a local directory saved with "
            "save_pretrained, "
            "or a hub id you choose explicitly (nothing is downloaded by default)"
        )
    return str(model_path)


def load_pretrained(cls: Any, model_path: str | Path, backend: str, **kwargs: Any) -> Any:
    """``cls.from_pretrained(model_path)`` with a clear ModelLoadError instead of a bare OSError."""
    path = require_model_path(model_path, backend)
    looks_local = path.startswith((".", "/", "~")) or Path(path).expanduser().exists()
    if looks_local and not Path(path).expanduser().exists():
        raise ModelLoadError(f"{backend}: model directory {path!r} does not exist")
    try:
        return cls.from_pretrained(str(Path(path).expanduser()) if looks_local else path, **kwargs)
    except (OSError, ValueError) as exc:
        raise ModelLoadError(
            f"{backend}: could not load {cls.__name__} from {path!r}: {exc}"
        ) from exc


def load_model_and_tokenizer(
    model_cls: Any,
    model_path: str | Path | None,
    backend: str,
    *,
    model: Any = None,
    tokenizer: Any = None,
    device: Any,
) -> tuple[Any, Any]:
    """The given ``model``/``tokenizer``, or each loaded from ``model_path`` where not given.

    The model is moved to ``device`` and put in eval mode. Loading needs a path the user chose.
    """
    import transformers

    if model is None or tokenizer is None:
        path = require_model_path(model_path, backend)
        if model is None:
            model = load_pretrained(model_cls, path, backend)
        if tokenizer is None:
            tokenizer = load_pretrained(transformers.AutoTokenizer, path, backend)
    return model.to(device).eval(), tokenizer


def resize_rgb(image: NDArray[np.uint8], hw: tuple[int, int], resample: str = "bicubic") -> NDArray:
    """Resize an (H, W, 3) uint8 image to ``hw`` with PIL; float32 in [0, 1]."""
    from PIL import Image

    method = {"bicubic": Image.Resampling.BICUBIC, "bilinear": Image.Resampling.BILINEAR}[resample]
    h, w = hw
    if image.shape[:2] == (h, w):
        out = image
    else:
        out = np.asarray(Image.fromarray(image).resize((w, h), method))
    return out.astype(np.float32) / 255.0


def to_tensor(
    image01: NDArray, mean: tuple[float, ...] | None, std: tuple[float, ...] | None, device: Any
) -> Any:
    """(H, W, 3) float image in [0, 1] -> normalised (3, H, W) float32 tensor on ``device``."""
    torch = import_torch("image preprocessing")
    arr = np.asarray(image01, dtype=np.float32)
    if mean is not None and std is not None:
        arr = (arr - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1))).to(device)


def to_numpy(tensor: Any, name: str) -> NDArray:
    """Detach a tensor to float numpy, raising ModelOutputError on NaN/inf."""
    arr = tensor.detach().float().cpu().numpy()
    if not np.all(np.isfinite(arr)):
        raise ModelOutputError(f"model output {name} contains NaN or infinite values")
    return arr


def logits_to_mask(logits: Any, hw: tuple[int, int]) -> NDArray[np.bool_]:
    """Bilinearly upsample (h, w) mask logits to ``hw`` and threshold at 0 (probability 0.5)."""
    torch = import_torch("mask postprocessing")
    up = torch.nn.functional.interpolate(
        logits[None, None].float(), size=hw, mode="bilinear", align_corners=False
    )[0, 0]
    return (up > 0).cpu().numpy()


def check_query(query: object) -> str:
    if not isinstance(query, str) or not query.strip():
        raise ValueError(f"the query must be a non-empty string, got {query!r}")
    return query.strip()


def clip_boxes(boxes: NDArray, hw: tuple[int, int]) -> NDArray[np.float64]:
    """Clip (B, 4) ``[x0, y0, x1, y1]`` pixel boxes to the image."""
    h, w = hw
    out = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
    out[:, [0, 2]] = out[:, [0, 2]].clip(0, w)
    out[:, [1, 3]] = out[:, [1, 3]].clip(0, h)
    return out


def cxcywh_to_xyxy(boxes: NDArray) -> NDArray[np.float64]:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    cx, cy, bw, bh = b.T
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
