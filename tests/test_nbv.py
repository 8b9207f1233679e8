"""Render-and-score NBV selection: feasibility handling, weights, ties and the chosen view."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from graspview.active.nbv import (
    NoFeasibleViewError,
    feasibility_mask,
    render_candidate_views,
    select_next_best_view,
)
from graspview.active.scorers import HeuristicScorer, OracleScorer
from graspview.perception.base import CandidateView, ScoreWeights, ScoringContext, ViewScore
from graspview.robots.base import MotionResult, MotionStatus
from test_scorers import HW, K, candidates, observed_context, true_visible_fraction


class FixedScorer:
    """Scores given in advance, recording how many views it was asked about."""

    name = "fixed"

    def __init__(self, values: Sequence[tuple[float, float, float]]) -> None:
        self.values = list(values)
        self.seen = 0

    def score(self, views: Sequence[CandidateView], context: ScoringContext) -> list[ViewScore]:
        out = [ViewScore(*self.values[self.seen + i]) for i in range(len(views))]
        self.seen += len(views)
        return out


def test_feasibility_from_array_callable_and_motion_result() -> None:
    T = candidates()[:4]
    np.testing.assert_array_equal(feasibility_mask(T, None), [True] * 4)
    np.testing.assert_array_equal(feasibility_mask(T, np.array([1, 0, 1, 0], bool)), [1, 0, 1, 0])
    by_height = feasibility_mask(T, lambda pose: bool(pose[2, 3] > 0.28))
    assert by_height.dtype == bool and by_height.shape == (4,)

    def check(pose: np.ndarray) -> MotionResult:
        return MotionResult(MotionStatus.OK if pose[0, 3] >= 0 else MotionStatus.IK_FAILED)

    np.testing.assert_array_equal(feasibility_mask(T, check), T[:, 0, 3] >= 0)
    with pytest.raises(ValueError, match="bool array"):
        feasibility_mask(T, np.array([1, 0, 1, 0]))
    with pytest.raises(TypeError, match="MotionResult"):
        feasibility_mask(T, lambda pose: "yes")


def test_selection_uses_weights_skips_infeasible_and_breaks_ties_low() -> None:
    context = observed_context()
    T = candidates()[:4]
    values = [(0.9, 0.0, 0.0), (0.2, 1.0, 0.0), (0.9, 0.0, 0.0)]  # for the 3 feasible views
    feasible = np.array([True, False, True, True])
    choice = select_next_best_view(FixedScorer(values), T, context, feasible=feasible)
    assert choice.index == 0  # a tie between candidates 0 and 3 goes to the lower index
    assert choice.views[1] is None and choice.scores[1] is None and np.isnan(choice.combined[1])
    assert choice.combined[2] == pytest.approx(0.2 + 0.5 * 1.0)
    grasp_heavy = ScoreWeights(w_vis=0.1, w_grasp=1.0, w_occl=0.0)
    choice = select_next_best_view(
        FixedScorer(values), T, context, feasible=feasible, weights=grasp_heavy
    )
    assert choice.index == 2
    np.testing.assert_array_equal(choice.T_base_cam, T[2])
    with pytest.raises(NoFeasibleViewError):
        select_next_best_view(FixedScorer(values), T, context, feasible=np.zeros(4, bool))


def test_heuristic_nbv_matches_the_oracle_closely() -> None:
    context = observed_context()
    T = candidates()
    feasible = T[:, 2, 3] > 0.15  # e.g. the arm cannot go low
    heuristic = select_next_best_view(HeuristicScorer(), T, context, feasible=feasible)
    oracle = select_next_best_view(OracleScorer(), T, context, feasible=feasible)
    assert feasible[heuristic.index] and feasible[oracle.index]
    truth_h = true_visible_fraction(heuristic.T_base_cam)
    assert truth_h >= 0.85 * true_visible_fraction(oracle.T_base_cam)
    assert truth_h > true_visible_fraction(T[0]) + 0.2


def test_candidate_renderings_mark_target_pixels() -> None:
    context = observed_context()
    view = render_candidate_views(
        candidates()[:1], context.points_base, context.colors, context.target_index, K, HW
    )[0]
    assert view.rgb.shape == (*HW, 3) and view.depth.shape == HW
    assert view.target_mask.any() and (view.depth[view.target_mask] > 0).all()
    # Target pixels carry the target's colour (red), others the grey of the scene.
    assert (view.rgb[view.target_mask][:, 0] == 200).all()
    with pytest.raises(ValueError, match="target_index"):
        render_candidate_views(candidates()[:1], context.points_base, None, [True], K, HW)


def test_heuristic_nbv_bar_on_simulated_hard_occlusion() -> None:
    """Issue 4 bar (b), small N: on hard-occlusion sim scenes the heuristic's view reveals more
    than a random feasible view and comes close to the oracle's (true visible fractions)."""
    pytest.importorskip("mujoco")
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from graspview.bench.perception_quality import nbv_quality_experiment

    out = nbv_quality_experiment(3, seed=0, targets=("mango", "bottle", "tape"))
    assert out["n_ok"] == 3, out["rows"]
    assert out["mean_heuristic_visible"] > out["mean_random_visible"] + 0.1
    assert out["mean_relative_gap_to_oracle"] < 0.25
