"""``transformers`` VLM backend: a local Qwen2.5-VL-class model (Qwen2-VL, Qwen2.5-VL).

Prompt assembly and image preprocessing are done here, not by ``AutoProcessor`` (its fast image
processor needs torchvision, which does not install beside the CPU torch build):

- images: Qwen's ``smart_resize`` (sides rounded to multiples of patch x merge = 28, pixel count
  kept within [min_pixels, max_pixels]), bicubic, CLIP normalisation, then flattened into
  ``(grid_t * grid_h * grid_w, 3 * temporal_patch * patch * patch)`` patches with the still image
  repeated over the temporal patch, plus ``image_grid_thw``;
- text: Qwen's chat format, ``<|im_start|>role\\n...<|im_end|>``, each image as
  ``<|vision_start|>`` + one ``<|image_pad|>`` per merged patch + ``<|vision_end|>`` before the
  text, and an open assistant turn to generate into.

Decoding is greedy; the reply is parsed and schema-checked like the HTTP client's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.perception.base import check_image
from graspview.perception.models._torch import (
    CLIP_MEAN,
    CLIP_STD,
    import_transformers,
    load_model_and_tokenizer,
    require_model_path,
    resize_rgb,
    select_device,
)
from graspview.perception.vlm.base import parse_reply

FEATURE = "vlm backend 'transformers'"


def smart_resize(
    height: int,
    width: int,
    factor: int = 28,
    min_pixels: int = 56 * 56,
    max_pixels: int = 1280 * 28 * 28,
) -> tuple[int, int]:
    """Qwen2-VL's resize rule: sides multiples of ``factor``, area within the pixel bounds."""
    if max(height, width) / min(height, width) > 200:
        raise ValueError(f"aspect ratio of {width}x{height} exceeds Qwen-VL's limit of 200")
    h_bar = max(factor, round(height / factor) * factor)
    w_bar = max(factor, round(width / factor) * factor)
    if h_bar * w_bar > max_pixels:
        beta = math.sqrt(height * width / max_pixels)
        h_bar = max(factor, math.floor(height / beta / factor) * factor)
        w_bar = max(factor, math.floor(width / beta / factor) * factor)
    elif h_bar * w_bar < min_pixels:
        beta = math.sqrt(min_pixels / (height * width))
        h_bar = math.ceil(height * beta / factor) * factor
        w_bar = math.ceil(width * beta / factor) * factor
    return h_bar, w_bar


def image_patches(
    image: NDArray[np.uint8],
    *,
    patch_size: int = 14,
    temporal_patch_size: int = 2,
    merge_size: int = 2,
    min_pixels: int = 56 * 56,
    max_pixels: int = 1280 * 28 * 28,
) -> tuple[NDArray[np.float32], tuple[int, int, int]]:
    """Flattened patches of one image and its (grid_t, grid_h, grid_w)."""
    image = check_image(image)
    h, w = smart_resize(
        image.shape[0], image.shape[1], patch_size * merge_size, min_pixels, max_pixels
    )
    arr = (resize_rgb(image, (h, w), "bicubic") - np.asarray(CLIP_MEAN, np.float32)) / np.asarray(
        CLIP_STD, np.float32
    )
    chw = arr.transpose(2, 0, 1)  # (C, H, W)
    frames = np.repeat(
        chw[None], temporal_patch_size, axis=0
    )  # a still image fills the temporal patch
    grid_t, grid_h, grid_w = 1, h // patch_size, w // patch_size
    C = chw.shape[0]
    x = frames.reshape(
        grid_t, temporal_patch_size, C,
        grid_h // merge_size, merge_size, patch_size,
        grid_w // merge_size, merge_size, patch_size,
    )  # fmt: skip
    # Order patches so that each merge_size x merge_size block is contiguous (the merger's input).
    x = x.transpose(0, 3, 6, 4, 7, 2, 1, 5, 8)
    flat = x.reshape(grid_t * grid_h * grid_w, C * temporal_patch_size * patch_size * patch_size)
    return np.ascontiguousarray(flat, dtype=np.float32), (grid_t, grid_h, grid_w)


class TransformersVLM:
    """A local Qwen2.5-VL-class model answering JSON questions about images.

    model_path: local directory or a hub id you choose (model + tokenizer); or pass ``model`` and
    ``tokenizer`` already loaded. max_new_tokens bounds the reply; min/max_pixels bound each
    image's resized area (Qwen's knobs for speed vs detail).
    """

    name = "transformers"

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        model: Any = None,
        tokenizer: Any = None,
        device: str | None = "auto",
        max_new_tokens: int = 256,
        min_pixels: int = 56 * 56,
        max_pixels: int = 1280 * 28 * 28,
    ) -> None:
        transformers = import_transformers(FEATURE, extra="vlm")
        import torch

        self._torch = torch
        self.device = select_device(device)
        self.model, self.tokenizer = load_model_and_tokenizer(
            transformers.AutoModelForImageTextToText,
            model_path,
            "transformers VLM",
            model=model,
            tokenizer=tokenizer,
            device=self.device,
        )
        vision = self.model.config.vision_config
        self.patch_size = int(vision.patch_size)
        self.temporal_patch_size = int(vision.temporal_patch_size)
        self.merge_size = int(vision.spatial_merge_size)
        self.max_new_tokens = int(max_new_tokens)
        self.min_pixels = int(min_pixels)
        self.max_pixels = int(max_pixels)
        cfg = self.model.config
        self.image_token = self.tokenizer.convert_ids_to_tokens(int(cfg.image_token_id))
        self.vision_start = self.tokenizer.convert_ids_to_tokens(int(cfg.vision_start_token_id))
        self.vision_end = self.tokenizer.convert_ids_to_tokens(int(cfg.vision_end_token_id))

    def prepare(
        self, prompt: str, images: Sequence[NDArray[np.uint8]], system: str | None = None
    ) -> dict[str, Any]:
        """Model inputs: ``input_ids``, ``attention_mask``, ``pixel_values``, ``image_grid_thw``."""
        torch = self._torch
        patches, grids, vision_text = [], [], ""
        for im in images:
            flat, grid = image_patches(
                im,
                patch_size=self.patch_size,
                temporal_patch_size=self.temporal_patch_size,
                merge_size=self.merge_size,
                min_pixels=self.min_pixels,
                max_pixels=self.max_pixels,
            )
            patches.append(flat)
            grids.append(grid)
            n_tokens = grid[0] * grid[1] * grid[2] // (self.merge_size**2)
            vision_text += self.vision_start + self.image_token * n_tokens + self.vision_end
        text = ""
        if system:
            text += f"<|im_start|>system\n{system}<|im_end|>\n"
        text += f"<|im_start|>user\n{vision_text}{prompt}<|im_end|>\n<|im_start|>assistant\n"
        enc = self.tokenizer(text, return_tensors="pt")
        inputs: dict[str, Any] = {
            "input_ids": enc["input_ids"].to(self.device),
            "attention_mask": enc["attention_mask"].to(self.device),
        }
        if patches:
            inputs["pixel_values"] = torch.from_numpy(np.concatenate(patches)).to(self.device)
            inputs["image_grid_thw"] = torch.tensor(grids, dtype=torch.long, device=self.device)
        return inputs

    def generate_text(
        self, prompt: str, images: Sequence[NDArray[np.uint8]], system: str | None = None
    ) -> str:
        """Greedy reply text (new tokens only, special tokens removed)."""
        inputs = self.prepare(prompt, images, system)
        with self._torch.inference_mode():
            out = self.model.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=False)
        new_tokens = out[0, inputs["input_ids"].shape[1] :]
        return str(self.tokenizer.decode(new_tokens, skip_special_tokens=True))

    def ask_json(
        self,
        prompt: str,
        images: Sequence[NDArray[np.uint8]],
        schema: dict[str, Any],
        *,
        system: str | None = None,
    ) -> dict[str, Any]:
        """Ask about ``images``; the reply's JSON object validated against ``schema``."""
        return parse_reply(self.generate_text(prompt, images, system), schema)


def create(
    model_path: str | Path | None = None, device: str | None = "auto", max_new_tokens: int = 256
) -> TransformersVLM:
    """Registry factory: ``model_path`` is required (a local directory or a hub id you choose)."""
    return TransformersVLM(
        require_model_path(model_path, "transformers VLM"),
        device=device,
        max_new_tokens=max_new_tokens,
    )
