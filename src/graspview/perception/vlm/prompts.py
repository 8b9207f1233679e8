"""Prompts and answer schemas of the VLM stages.

The paper prompts a VLM "for visibility and grasp suitability" with an occlusion penalty (its Eq.
for ``S(p) = w_v s_vis + w_g s_grasp - w_o s_occl``), re-scores traversed views with an emphasis
on complete visibility (``S'``), and grounds the query to "bounding boxes, point seeds, or coarse
regions". It does not print its prompt text, so the wording below is ours, written to those
definitions; every answer is a JSON object with a schema, each score a number in [0, 1].
"""

from __future__ import annotations

from typing import Any

SYSTEM_PROMPT = (
    "You are the perception module of a robot arm that grasps objects on a table. "
    "Answer with one JSON object and nothing else."
)

_UNIT = {"type": "number", "minimum": 0.0, "maximum": 1.0}

VIEW_SCORE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "visibility": _UNIT,
        "grasp_suitability": _UNIT,
        "occlusion": _UNIT,
        "reason": {"type": "string"},
    },
    "required": ["visibility", "grasp_suitability", "occlusion", "reason"],
    "additionalProperties": False,
}

VIEW_SCORE_PROMPT = """\
The image is an off-screen rendering of a coloured 3-D point cloud, seen from a candidate camera \
pose the robot could move its wrist camera to. Black pixels are empty space (nothing \
reconstructed there yet). The target object is: "{query}".

Score this viewpoint for finding and grasping the target:
- "visibility": how much of the target's surface this view shows, from 0 (not visible) to 1 \
(the whole object in view).
- "grasp_suitability": how well this view exposes graspable geometry of the target (its sides \
and edges, free space around it for gripper fingers), from 0 (useless) to 1 (ideal).
- "occlusion": how much of the target other objects hide in this view, from 0 (nothing in front \
of it) to 1 (completely hidden).
- "reason": one short sentence.

Reply as JSON: {{"visibility": v, "grasp_suitability": g, "occlusion": o, "reason": "..."}}"""

# S' of the best-view grasping module: the traversed views are re-scored, emphasising that the
# target is seen completely (the grasp network runs on the cloud in that view's frame).
BEST_VIEW_PROMPT = """\
The image is a rendering of the fused 3-D point cloud of a table scene from a viewpoint the \
robot has already visited. Black pixels are empty space. The target object is: "{query}".

The robot will plan its grasp in this view's camera frame, so the best view shows the WHOLE \
target, unobstructed, with its outline complete.
- "visibility": how completely the target is visible, from 0 (not at all) to 1 (entirely, with \
its full outline).
- "grasp_suitability": how well the visible geometry supports choosing a grasp, 0 to 1.
- "occlusion": how much of the target is hidden behind other objects, 0 (none) to 1 (all).
- "reason": one short sentence.

Reply as JSON: {{"visibility": v, "grasp_suitability": g, "occlusion": o, "reason": "..."}}"""

GROUNDING_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "found": {"type": "boolean"},
        "box": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
        "points": {
            "type": "array",
            "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
            "maxItems": 8,
        },
        "confidence": _UNIT,
    },
    "required": ["found", "box", "points", "confidence"],
    "additionalProperties": False,
}

GROUNDING_PROMPT = """\
Find the object described as "{query}" in this image. The image is {width} pixels wide and \
{height} pixels high; coordinates are in pixels, x to the right from the left edge, y down from \
the top edge.

Reply as JSON with:
- "found": true if the described object is in the image, false otherwise.
- "box": its tight bounding box [x0, y0, x1, y1] (use [0, 0, 0, 0] when not found).
- "points": one to three [x, y] points that lie on the object itself, not on its background \
(an empty list when not found).
- "confidence": from 0 to 1, how sure you are that this is the described object.

Example: {{"found": true, "box": [120, 80, 210, 260], "points": [[165, 170]], "confidence": 0.9}}"""


def view_score_prompt(query: str, *, best_view: bool = False) -> str:
    """The scoring prompt for ``query``; ``best_view`` selects the S' (complete-visibility) one."""
    return (BEST_VIEW_PROMPT if best_view else VIEW_SCORE_PROMPT).format(query=query)


def grounding_prompt(query: str, width: int, height: int) -> str:
    return GROUNDING_PROMPT.format(query=query, width=width, height=height)
