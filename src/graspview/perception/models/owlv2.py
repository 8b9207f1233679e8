"""``owlv2`` grounding backend: open-vocabulary detection with transformers' OWLv2.

Preprocessing is done here (no torchvision): the image is padded to a square at the bottom and
right with grey 0.5 (as ``Owlv2ImageProcessor`` does), resized to the model's input size (960 for
the released checkpoints, read from the config) and CLIP-normalised. Predicted boxes are
``(cx, cy, w, h)`` relative to the padded square, so they scale back by its side.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import expit

from graspview.perception.base import Prompts, TargetNotFound, check_image
from graspview.perception.models._torch import (
    CLIP_MEAN,
    CLIP_STD,
    check_query,
    clip_boxes,
    cxcywh_to_xyxy,
    import_transformers,
    load_model_and_tokenizer,
    require_model_path,
    resize_rgb,
    select_device,
    to_numpy,
    to_tensor,
)

FEATURE = "grounding backend 'owlv2'"


class Owlv2Grounder:
    """Grounder over ``Owlv2ForObjectDetection`` + its CLIP tokenizer.

    score_threshold: minimum sigmoid class score of a kept box; max_boxes: boxes returned, best
    first; max_text_len: token length queries are padded to (16 for the released checkpoints).
    """

    name = "owlv2"

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        model: Any = None,
        tokenizer: Any = None,
        device: str | None = "auto",
        score_threshold: float = 0.1,
        max_boxes: int = 5,
        max_text_len: int = 16,
    ) -> None:
        transformers = import_transformers(FEATURE)
        import torch

        self._torch = torch
        self.device = select_device(device)
        self.model, self.tokenizer = load_model_and_tokenizer(
            transformers.Owlv2ForObjectDetection,
            model_path,
            self.name,
            model=model,
            tokenizer=tokenizer,
            device=self.device,
        )
        self.score_threshold = float(score_threshold)
        self.max_boxes = int(max_boxes)
        self.max_text_len = int(max_text_len)
        self.input_side = int(self.model.config.vision_config.image_size)

    def preprocess(self, image: NDArray[np.uint8]) -> tuple[Any, int]:
        """Normalised (1, 3, S, S) tensor and the side of the padded square in input pixels."""
        H, W = image.shape[:2]
        side = max(H, W)
        # Grey 128/255 is the processor's 0.5 pad to within 0.2%.
        padded = np.full((side, side, 3), 128, dtype=np.uint8)
        padded[:H, :W] = image
        resized = resize_rgb(padded, (self.input_side, self.input_side), "bilinear")
        return to_tensor(resized, CLIP_MEAN, CLIP_STD, self.device)[None], side

    def ground(self, image: NDArray[np.uint8], query: str) -> Prompts:
        """Boxes for ``query`` above ``score_threshold``, best first; TargetNotFound otherwise."""
        image = check_image(image)
        query = check_query(query)
        x, side = self.preprocess(image)
        enc = self.tokenizer(
            [query],
            padding="max_length",
            truncation=True,
            max_length=self.max_text_len,
            return_tensors="pt",
        )
        with self._torch.inference_mode():
            out = self.model(
                input_ids=enc["input_ids"].to(self.device),
                attention_mask=enc["attention_mask"].to(self.device),
                pixel_values=x,
            )
        logits = to_numpy(out.logits[0, :, 0], "logits")
        boxes_rel = to_numpy(out.pred_boxes[0], "pred_boxes")
        scores = expit(logits)
        keep = np.flatnonzero(scores >= self.score_threshold)
        if len(keep) == 0:
            raise TargetNotFound(
                query, f"owlv2 best score {scores.max():.3f} < {self.score_threshold}"
            )
        order = keep[np.argsort(-scores[keep])][: self.max_boxes]
        boxes = clip_boxes(cxcywh_to_xyxy(boxes_rel[order]) * side, image.shape[:2])
        valid = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        if not np.any(valid):
            raise TargetNotFound(
                query, "owlv2 boxes above the threshold all fall outside the image"
            )
        return Prompts(
            boxes=boxes[valid],
            scores=scores[order][valid].astype(np.float64),
            label=query,
            source=self.name,
        )


def create(
    model_path: str | Path | None = None, device: str | None = "auto", score_threshold: float = 0.1
) -> Owlv2Grounder:
    """Registry factory: ``model_path`` is required (a local directory or a hub id you choose)."""
    return Owlv2Grounder(
        require_model_path(model_path, "owlv2"), device=device, score_threshold=score_threshold
    )
