"""``vlm`` grounding backend: a VLM returns a box and seed points for the query as validated JSON.

The image is sent resized so that both sides are multiples of 28 with the longer side at most
``send_max_side`` pixels: Qwen2.5-VL (local or served) then sees exactly the pixels whose
coordinates it answers in, and the prompt states that size. Answers in that frame are mapped
back to the input image. ``coordinates="normalized_1000"`` reads answers on the 0..1000 grid
that Qwen2-VL and several other models use instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.perception.base import Prompts, TargetNotFound, check_image
from graspview.perception.vlm.base import VLM, VLMReplyError
from graspview.perception.vlm.prompts import GROUNDING_SCHEMA, SYSTEM_PROMPT, grounding_prompt

_MULTIPLE = 28  # Qwen2.5-VL's patch (14) x spatial merge (2)


def send_size(input_hw: tuple[int, int], max_side: int) -> tuple[int, int]:
    """(h, w) the image is sent at: aspect kept, sides multiples of 28, longer side <= max_side."""
    h, w = input_hw
    scale = min(1.0, max_side / max(h, w))
    return (
        max(_MULTIPLE, int(h * scale // _MULTIPLE) * _MULTIPLE),
        max(_MULTIPLE, int(w * scale // _MULTIPLE) * _MULTIPLE),
    )


class VLMGrounder:
    """Grounder that asks a :class:`~graspview.perception.vlm.base.VLM` for a box and points."""

    name = "vlm"

    def __init__(
        self,
        vlm: VLM,
        *,
        send_max_side: int = 1008,
        coordinates: str = "pixels",
        min_confidence: float = 0.0,
    ) -> None:
        if coordinates not in ("pixels", "normalized_1000"):
            raise ValueError(
                f"coordinates must be 'pixels' or 'normalized_1000', got {coordinates!r}"
            )
        if send_max_side < _MULTIPLE:
            raise ValueError(f"send_max_side must be >= {_MULTIPLE}")
        self.vlm = vlm
        self.send_max_side = int(send_max_side)
        self.coordinates = coordinates
        self.min_confidence = float(min_confidence)

    def ground(self, image: NDArray[np.uint8], query: str) -> Prompts:
        """Box + seed points for ``query``; TargetNotFound when the VLM says it is not there."""
        from PIL import Image

        image = check_image(image)
        if not isinstance(query, str) or not query.strip():
            raise ValueError(f"the query must be a non-empty string, got {query!r}")
        query = query.strip()
        H, W = image.shape[:2]
        sh, sw = send_size((H, W), self.send_max_side)
        sent = (
            image
            if (sh, sw) == (H, W)
            else np.asarray(Image.fromarray(image).resize((sw, sh), Image.Resampling.BICUBIC))
        )
        answer = self.vlm.ask_json(
            grounding_prompt(query, sw, sh), [sent], GROUNDING_SCHEMA, system=SYSTEM_PROMPT
        )
        return self.prompts_from_answer(answer, query, (H, W), (sh, sw))

    def prompts_from_answer(
        self,
        answer: dict[str, Any],
        query: str,
        input_hw: tuple[int, int],
        sent_hw: tuple[int, int],
    ) -> Prompts:
        """Map a validated grounding answer to Prompts in input-image pixels."""
        H, W = input_hw
        if not answer["found"]:
            raise TargetNotFound(query, "the VLM reports the object is not in the image")
        confidence = float(answer["confidence"])
        if confidence < self.min_confidence:
            raise TargetNotFound(
                query, f"VLM confidence {confidence:.2f} < {self.min_confidence:.2f}"
            )
        if self.coordinates == "pixels":
            sx, sy = W / sent_hw[1], H / sent_hw[0]
        else:
            sx, sy = W / 1000.0, H / 1000.0
        x0, y0, x1, y1 = (float(c) for c in answer["box"])
        box = np.array([min(x0, x1) * sx, min(y0, y1) * sy, max(x0, x1) * sx, max(y0, y1) * sy])
        box[[0, 2]] = box[[0, 2]].clip(0, W)
        box[[1, 3]] = box[[1, 3]].clip(0, H)
        if box[2] - box[0] < 1.0 or box[3] - box[1] < 1.0:
            raise VLMReplyError(
                f"the VLM's box {answer['box']} is empty or outside the {W}x{H} image"
            )
        points = np.array([[float(u) * sx, float(v) * sy] for u, v in answer["points"]]).reshape(
            -1, 2
        )
        inside = (points[:, 0] >= 0) & (points[:, 0] < W) & (points[:, 1] >= 0) & (points[:, 1] < H)
        points = points[inside]
        return Prompts(
            boxes=box[None],
            points=points,
            point_labels=np.ones(len(points), dtype=np.int64),
            scores=np.array([confidence]),
            label=query,
            source=self.name,
        )


def create(vlm: VLM | None = None, vlm_backend: str = "openai", **vlm_kwargs: Any) -> VLMGrounder:
    """Registry factory: pass a built ``vlm``, or the name and options of a ``vlm`` backend."""
    from graspview import registry

    if vlm is None:
        vlm = registry.build("vlm", vlm_backend, **vlm_kwargs)
    return VLMGrounder(vlm)
