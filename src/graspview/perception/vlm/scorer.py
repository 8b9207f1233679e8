"""``vlm`` view scorer: the paper's render-and-score with a VLM.

Each candidate's off-screen rendering is shown to the VLM with the scoring prompt; the answer's
``visibility``, ``grasp_suitability`` and ``occlusion`` (schema-checked numbers in [0, 1]) become
``ViewScore(s_vis, s_grasp, s_occl)``; the caller combines them with its ScoreWeights. A view whose
answer is malformed raises (VLMReplyError / VLMSchemaError): nothing is silently scored 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from graspview.perception.base import CandidateView, ScoringContext, ViewScore, check_image
from graspview.perception.vlm.base import VLM
from graspview.perception.vlm.prompts import SYSTEM_PROMPT, VIEW_SCORE_SCHEMA, view_score_prompt


def view_score_from_answer(answer: dict[str, Any]) -> ViewScore:
    """A validated scoring answer as a ViewScore (values already range-checked by the schema)."""
    return ViewScore(
        s_vis=float(answer["visibility"]),
        s_grasp=float(answer["grasp_suitability"]),
        s_occl=float(answer["occlusion"]),
        note=str(answer.get("reason", ""))[:300],
    )


class VLMViewScorer:
    """ViewScorer asking a VLM about each rendering. ``best_view`` selects the S' prompt."""

    name = "vlm"

    def __init__(self, vlm: VLM, *, best_view: bool = False) -> None:
        self.vlm = vlm
        self.best_view = bool(best_view)

    def score(self, views: Sequence[CandidateView], context: ScoringContext) -> list[ViewScore]:
        """One score per view, in order."""
        if not context.query or not context.query.strip():
            raise ValueError("the scoring context needs the language query")
        prompt = view_score_prompt(context.query.strip(), best_view=self.best_view)
        scores = []
        for i, view in enumerate(views):
            rgb = check_image(view.rgb, f"views[{i}].rgb")
            answer = self.vlm.ask_json(prompt, [rgb], VIEW_SCORE_SCHEMA, system=SYSTEM_PROMPT)
            scores.append(view_score_from_answer(answer))
        return scores


def create(
    vlm: VLM | None = None, vlm_backend: str = "openai", best_view: bool = False, **vlm_kwargs: Any
) -> VLMViewScorer:
    """Registry factory: pass a built ``vlm``, or the name and options of a ``vlm`` backend."""
    from graspview import registry

    if vlm is None:
        vlm = registry.build("vlm", vlm_backend, **vlm_kwargs)
    return VLMViewScorer(vlm, best_view=best_view)
