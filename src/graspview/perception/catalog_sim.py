"""Simulation stand-ins of the perception stage, registered by name (see graspview.registry).

They read simulator truth, so their results are labelled: ``emulated`` geometry imitates a
VGGT-like model from the true depth; the ``oracle`` grounder/segmenter read the segmentation buffer.
"""

from __future__ import annotations

from graspview.registry import register

register(
    "geometry",
    "emulated",
    "graspview.perception.emulated:make_emulated_geometry",
    "VGGT-like up-to-scale geometry emulated from the simulator's true depth (sim default)",
    requires=("scipy", "cv2"),
    label="emulated (sim)",
)
register(
    "segmentation",
    "oracle",
    "graspview.perception.oracle:make_oracle_segmenter",
    "the simulator's segmentation buffer (upper bound)",
    requires=("scipy",),
    label="oracle (sim)",
)
register(
    "grounding",
    "oracle",
    "graspview.perception.oracle:make_oracle_grounder",
    "resolves the query to a simulated object by its name, aliases or colour (upper bound)",
    requires=("scipy",),
    label="oracle (sim)",
)
