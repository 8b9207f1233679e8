"""``sam2`` segmentation backend: SAM 2 through transformers' ``Sam2Model`` (box and point prompts).

Preprocessing is done here rather than with ``Sam2Processor`` (whose fast image processor needs
torchvision): the image is resized to the model's square input (1024 for the released
checkpoints, read from the config), ImageNet-normalised, and prompt coordinates are scaled the
same way. The low-resolution mask logits are resized back to the input image and thresholded at
0; the mask's score is SAM's predicted IoU.

Prompts: the highest-scoring box (SAM takes one box per object) together with every point and
its label. A single point without a box is ambiguous, so SAM's three masks are requested and the
one with the best predicted IoU is kept.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.perception.base import EmptyMaskError, Mask, Prompts, check_image
from graspview.perception.models._torch import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    import_transformers,
    load_pretrained,
    logits_to_mask,
    require_model_path,
    resize_rgb,
    select_device,
    to_numpy,
    to_tensor,
)

FEATURE = "segmentation backend 'sam2'"


class Sam2Segmenter:
    """Promptable segmenter over a transformers ``Sam2Model``.

    model_path: local directory or a hub id you choose; model: an already loaded ``Sam2Model``.
    max_area_fraction: a mask covering more of the image than this is rejected as unusable.
    """

    name = "sam2"

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        model: Any = None,
        device: str | None = "auto",
        max_area_fraction: float = 0.98,
    ) -> None:
        transformers = import_transformers(FEATURE)
        import torch

        self._torch = torch
        self.device = select_device(device)
        if model is None:
            model = load_pretrained(
                transformers.Sam2Model, require_model_path(model_path, self.name), self.name
            )
        self.model = model.to(self.device).eval()
        if not 0.0 < max_area_fraction <= 1.0:
            raise ValueError(f"max_area_fraction must be in (0, 1], got {max_area_fraction}")
        self.max_area_fraction = max_area_fraction
        size = self.model.config.vision_config.backbone_config.image_size
        self.input_hw = (
            (int(size[0]), int(size[1]))
            if isinstance(size, (list, tuple))
            else (int(size), int(size))
        )

    def _prompt_tensors(self, prompts: Prompts, image_hw: tuple[int, int]) -> dict[str, Any]:
        torch = self._torch
        H, W = image_hw
        scale = np.array([self.input_hw[1] / W, self.input_hw[0] / H])
        kwargs: dict[str, Any] = {}
        boxes = np.asarray(prompts.boxes, dtype=np.float64).reshape(-1, 4)
        if len(boxes):
            scores = np.asarray(prompts.scores, dtype=np.float64).reshape(-1)
            best = int(np.argmax(scores)) if len(scores) == len(boxes) else 0
            box = boxes[best]
            if not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
                raise ValueError(
                    f"box prompt must be a finite [x0, y0, x1, y1] with x1 > x0, y1 > y0: {box}"
                )
            box = box * np.tile(scale, 2)
            kwargs["input_boxes"] = torch.tensor(
                box[None, None], dtype=torch.float32, device=self.device
            )
        points = np.asarray(prompts.points, dtype=np.float64).reshape(-1, 2)
        if len(points):
            labels = np.asarray(prompts.point_labels).reshape(-1)
            if len(labels) != len(points):
                raise ValueError(f"{len(points)} prompt points but {len(labels)} point labels")
            if not np.all(np.isin(labels, (0, 1))):
                raise ValueError(
                    f"point labels must be 0 (background) or 1 (foreground), got {labels}"
                )
            if not np.all(np.isfinite(points)):
                raise ValueError("prompt points must be finite")
            kwargs["input_points"] = torch.tensor(
                (points * scale)[None, None], dtype=torch.float32, device=self.device
            )
            kwargs["input_labels"] = torch.tensor(
                labels[None, None], dtype=torch.long, device=self.device
            )
        return kwargs

    def segment(self, image: NDArray[np.uint8], prompts: Prompts) -> Mask:
        """The target mask at image resolution; EmptyMaskError if SAM returns nothing usable."""
        image = check_image(image)
        if prompts.empty:
            raise ValueError("sam2 needs at least one box or point prompt")
        H, W = image.shape[:2]
        prompt_kwargs = self._prompt_tensors(prompts, (H, W))
        x = to_tensor(
            resize_rgb(image, self.input_hw, "bilinear"), IMAGENET_MEAN, IMAGENET_STD, self.device
        )
        multimask = (
            "input_boxes" not in prompt_kwargs and prompt_kwargs["input_points"].shape[2] == 1
        )
        with self._torch.inference_mode():
            out = self.model(pixel_values=x[None], multimask_output=multimask, **prompt_kwargs)
        logits = out.pred_masks[0, 0]  # (num_masks, h, w)
        iou = to_numpy(out.iou_scores[0, 0], "iou_scores")
        to_numpy(logits, "pred_masks")  # finiteness check
        best = int(np.argmax(iou))
        mask = logits_to_mask(logits[best], (H, W))
        area = int(mask.sum())
        if area == 0:
            raise EmptyMaskError(
                f"sam2 returned an empty mask for prompts from {prompts.source or 'user'}"
            )
        if area > self.max_area_fraction * H * W:
            raise EmptyMaskError(
                f"sam2 returned a mask covering {area / (H * W):.0%} of the image (unusable, "
                f"above max_area_fraction={self.max_area_fraction})"
            )
        return Mask(mask=mask, score=float(np.clip(iou[best], 0.0, 1.0)), source=self.name)


def create(model_path: str | Path | None = None, device: str | None = "auto") -> Sam2Segmenter:
    """Registry factory: ``model_path`` is required (a local directory or a hub id you choose)."""
    return Sam2Segmenter(require_model_path(model_path, "sam2"), device=device)
