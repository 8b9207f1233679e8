"""Active perception: conical next-best-view candidates and the z-buffer point renderer.

Importing this package compiles nothing: the numba renderer compiles (or loads its on-disk cache)
on its first call.
"""

from graspview.active.candidates import candidate_angles, conical_candidates
from graspview.active.render import RenderResult, render_points, render_points_numpy, render_view

__all__ = [
    "RenderResult",
    "candidate_angles",
    "conical_candidates",
    "render_points",
    "render_points_numpy",
    "render_view",
]
