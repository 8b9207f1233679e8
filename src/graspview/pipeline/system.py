"""The configured system: :class:`GraspView` builds (or takes) one backend per stage and runs
episodes on a robot. The episode itself is :mod:`graspview.pipeline.episode`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview import registry
from graspview.episode import EpisodeResult
from graspview.pipeline.config import PipelineConfig
from graspview.pipeline.episode import Episode
from graspview.robots.base import Robot

ProgressFn = Callable[[str], None]


class GraspView:
    """One configured system. ``run`` executes one episode on a robot; it never raises."""

    def __init__(
        self,
        config: PipelineConfig | None = None,
        *,
        grounder: Any = None,
        segmenter: Any = None,
        reconstructor: Any = None,
        scorer: Any = None,
        planner: Any = None,
        truth_visible_fraction: Callable[[NDArray[np.float64]], float] | None = None,
        truth_clouds: Callable[[], tuple[NDArray[np.float64], NDArray[np.float64]]] | None = None,
        progress: ProgressFn | None = None,
    ) -> None:
        self.config = config or PipelineConfig()
        cfg = self.config
        self._labels: dict[str, str] = {}
        self.grounder = self._backend("grounding", cfg.backends.grounding, grounder)
        self.segmenter = self._backend("segmentation", cfg.backends.segmentation, segmenter)
        if cfg.mode == "rgbd":
            self.reconstructor = None
            self.scorer = None
            self._labels["geometry"] = "depth-sensor (d455-like)"
        else:
            self.reconstructor = self._backend("geometry", cfg.backends.geometry, reconstructor)
            self.scorer = self._backend("scorer", cfg.backends.scorer, scorer)
        self.planner = self._backend("planner", cfg.backends.planner, planner)
        if getattr(self.reconstructor, "requires_baseline", False):
            self._labels["initial_view"] = (
                f"stereo pair, {100 * cfg.perception.stereo_baseline_m:g} cm wrist baseline, "
                "and one for each next-best view (deviation: the paper takes single views)"
            )
        self.truth_visible_fraction = truth_visible_fraction
        if cfg.grasp.planner_input == "truth":
            if truth_clouds is None:
                raise ValueError("planner_input 'truth' needs the simulator's truth_clouds hook")
            self._labels["planner_input"] = "truth (sim: the target's true surface, privileged)"
        self.truth_clouds = truth_clouds
        self.progress = progress or (lambda message: None)

    def _backend(self, stage: str, name: str, given: Any) -> Any:
        """The injected backend, or the registry's ``name``; records the label results carry."""
        if given is not None:
            self._labels[stage] = _label(given)
            return given
        self._labels[stage] = registry.spec(stage, name).label
        return registry.build(stage, name, **self.config.backends.options.get(stage, {}))

    def backend_labels(self) -> dict[str, str]:
        """Stage -> backend label (e.g. ``oracle (sim)``), as written in every result."""
        return dict(self._labels)

    def run(
        self, robot: Robot, query: str, *, scene: dict[str, Any] | None = None
    ) -> EpisodeResult:
        """One episode. Returns a result; the matching arrays are in ``self.last_artifacts``."""
        episode = Episode(self, robot, query, scene or {})
        result = episode.run()
        self.last_artifacts = episode.artifacts()
        return result


def _label(backend: Any) -> str:
    name = getattr(backend, "name", None) or type(backend).__name__
    return str(name)
