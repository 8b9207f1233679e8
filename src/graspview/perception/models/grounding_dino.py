"""``grounding-dino`` grounding backend: Grounding DINO through transformers.

Preprocessing is done here (no torchvision): DETR-style resize (shorter side ``shortest_edge``,
longer side at most ``longest_edge``; 800 / 1333 as the released processors), ImageNet
normalisation, an all-ones pixel mask. The query is lower-cased and ends with ``"."`` as the model
was trained. A box's score is its best sigmoid logit over the query's own tokens (special tokens
and the final period excluded); boxes come out ``(cx, cy, w, h)`` relative to the image.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import expit

from graspview.perception.base import Prompts, TargetNotFound, check_image
from graspview.perception.models._torch import (
    IMAGENET_MEAN,
    IMAGENET_STD,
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

FEATURE = "grounding backend 'grounding-dino'"


def detr_resize_hw(
    input_hw: tuple[int, int], shortest_edge: int, longest_edge: int
) -> tuple[int, int]:
    """Shorter side to ``shortest_edge`` unless the longer side would pass ``longest_edge``."""
    h, w = input_hw
    short, long = min(h, w), max(h, w)
    target = float(shortest_edge)
    if long / short * target > longest_edge:
        target = longest_edge * short / long
    if h <= w:
        return round(target), round(target * w / h)
    return round(target * h / w), round(target)


def grounding_text(query: str) -> str:
    text = query.strip().lower()
    return text if text.endswith(".") else text + "."


class GroundingDinoGrounder:
    """Grounder over ``GroundingDinoForObjectDetection`` + its BERT tokenizer."""

    name = "grounding-dino"

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        model: Any = None,
        tokenizer: Any = None,
        device: str | None = "auto",
        box_threshold: float = 0.35,
        max_boxes: int = 5,
        shortest_edge: int = 800,
        longest_edge: int = 1333,
    ) -> None:
        transformers = import_transformers(FEATURE)
        import torch

        self._torch = torch
        self.device = select_device(device)
        self.model, self.tokenizer = load_model_and_tokenizer(
            transformers.GroundingDinoForObjectDetection,
            model_path,
            self.name,
            model=model,
            tokenizer=tokenizer,
            device=self.device,
        )
        self.box_threshold = float(box_threshold)
        self.max_boxes = int(max_boxes)
        self.shortest_edge = int(shortest_edge)
        self.longest_edge = int(longest_edge)

    def _query_token_mask(self, input_ids: NDArray[np.int64]) -> NDArray[np.bool_]:
        special = set(self.tokenizer.all_special_ids)
        period = self.tokenizer.convert_tokens_to_ids(".")
        return np.array([(t not in special) and (t != period) for t in input_ids], dtype=bool)

    def ground(self, image: NDArray[np.uint8], query: str) -> Prompts:
        """Boxes for ``query`` above ``box_threshold``, best first; TargetNotFound otherwise."""
        image = check_image(image)
        query = check_query(query)
        H, W = image.shape[:2]
        hw = detr_resize_hw((H, W), self.shortest_edge, self.longest_edge)
        x = to_tensor(resize_rgb(image, hw, "bilinear"), IMAGENET_MEAN, IMAGENET_STD, self.device)[
            None
        ]
        enc = self.tokenizer([grounding_text(query)], return_tensors="pt")
        ids = enc["input_ids"][0].numpy()
        token_mask = self._query_token_mask(ids)
        if not token_mask.any():
            raise TargetNotFound(
                query, "the query has no tokens the grounding-dino vocabulary knows"
            )
        with self._torch.inference_mode():
            out = self.model(
                pixel_values=x,
                pixel_mask=self._torch.ones((1, *hw), dtype=self._torch.long, device=self.device),
                input_ids=enc["input_ids"].to(self.device),
                attention_mask=enc["attention_mask"].to(self.device),
                token_type_ids=enc.get(
                    "token_type_ids", self._torch.zeros_like(enc["input_ids"])
                ).to(self.device),
            )
        logits = to_numpy(out.logits[0, :, : len(ids)], "logits")  # (queries, tokens)
        boxes_rel = to_numpy(out.pred_boxes[0], "pred_boxes")
        scores = expit(logits[:, token_mask]).max(axis=1)
        keep = np.flatnonzero(scores >= self.box_threshold)
        if len(keep) == 0:
            raise TargetNotFound(
                query, f"grounding-dino best score {scores.max():.3f} < {self.box_threshold}"
            )
        order = keep[np.argsort(-scores[keep])][: self.max_boxes]
        boxes = clip_boxes(cxcywh_to_xyxy(boxes_rel[order]) * np.array([W, H, W, H]), (H, W))
        valid = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        if not np.any(valid):
            raise TargetNotFound(
                query, "grounding-dino boxes above the threshold all fall outside the image"
            )
        return Prompts(
            boxes=boxes[valid],
            scores=scores[order][valid].astype(np.float64),
            label=query,
            source=self.name,
        )


def create(
    model_path: str | Path | None = None, device: str | None = "auto", box_threshold: float = 0.35
) -> GroundingDinoGrounder:
    """Registry factory: ``model_path`` is required (a local directory or a hub id you choose)."""
    return GroundingDinoGrounder(
        require_model_path(model_path, "grounding-dino"), device=device, box_threshold=box_threshold
    )
