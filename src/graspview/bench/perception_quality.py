"""The two perception quality bars of issue 4, as experiments over simulated scenes.

(a) :func:`scale_recovery_experiment`: the ``emulated`` geometry on a real two-view sim sequence
    (initial wrist view + one feasible conical candidate, executed by the simulated arm) and
    ``recover_scale`` against the robot's kinematics; the bar is a relative error within 3% of the
    true scale (the emulator's VGGT normalisation distance) at default noise.
(b) :func:`nbv_quality_experiment`: the ``heuristic`` scorer over seeded hard-occlusion scenes.
    At each scene the true visible fraction of the target is measured (segmentation with
    everything else hidden, robot hidden too) at every feasible candidate; the bars are: the
    heuristic's view reveals more than a random feasible candidate in >= 75% of scenes, and on
    average it is within 15% of the oracle's (best feasible) view.

Both return plain dicts (JSON-ready) with per-scene rows and the summary figures.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import inv_pose

PAPER_TARGETS = ("kettle", "bottle", "carambola", "banana", "mango", "tape", "ruler", "ketchup")
FloatArray = NDArray[np.float64]


def _open_scene(target: str, occlusion: str, distance_m: float, seed: int) -> Any:
    from graspview.sim.scene import make_scene

    return make_scene(target, occlusion, distance_m, seed)


def visible_fraction_at(scene: Any, T_base_cam: FloatArray, q: FloatArray | None) -> float:
    """True visible fraction of the scene's target from a camera pose, with the arm moved to the
    joint configuration ``q`` that reaches it (so the arm's own occlusion is the candidate's),
    then put back. Uses the scene's definition (everything, the robot included, may occlude)."""
    from graspview.sim.scene import visible_fraction

    world = scene.world
    if q is None:
        return float(visible_fraction(world, T_base_cam, scene.target))
    q_now = world.arm_q()
    try:
        world.set_arm_q(q)
        return float(visible_fraction(world, T_base_cam, scene.target))
    finally:
        world.set_arm_q(q_now)


def _emulated_cloud(
    observation: Any, target_index: int, transparent: Sequence[str], seed: int
) -> tuple[FloatArray, NDArray[np.uint8], NDArray[np.bool_]]:
    """Single-view emulated cloud in base (metres, with the emulator's true scale), colours, mask.

    The scale is the truth here on purpose: (b) judges view selection, not scale recovery.
    """
    from graspview.perception.base import ReconstructionHints
    from graspview.perception.emulated import EmulatedGeometry, vggt_grid_sampling

    geometry = EmulatedGeometry(seed=seed, transparent_names=transparent)
    hints = ReconstructionHints(
        K=observation.K[None], T_base_cam=observation.T_base_cam[None], truth=(observation.truth,)
    )
    result = geometry.emulate([observation.rgb], hints)
    rec = result.reconstruction
    sampling = vggt_grid_sampling(observation.hw, observation.K)
    pts_cam0 = rec.points_model[0].reshape(-1, 3).astype(np.float64) * result.scale_m_per_unit
    T = observation.T_base_cam
    points = pts_cam0 @ T[:3, :3].T + T[:3, 3]
    colors = sampling.nearest(observation.rgb).reshape(-1, 3)
    is_target = (sampling.nearest(observation.truth.segmentation) == target_index).ravel()
    # Workspace clip as in the paper (within 1.0 m of the base origin).
    keep = np.linalg.norm(points, axis=1) < 1.0
    return points[keep], colors[keep], is_target[keep]


def _scene_or_row(kind: str, occlusion: str, distance_m: float, seed: int) -> tuple[Any, dict]:
    from graspview.sim.scene import SceneGenerationError

    try:
        return _open_scene(kind, occlusion, distance_m, seed), {}
    except SceneGenerationError as exc:
        return None, {"seed": seed, "target": kind, "status": f"scene failed: {exc}"}


def _close(scene: Any) -> None:
    close = getattr(scene.world, "close", None)
    if callable(close):
        close()


def _transparent_names(scene: Any) -> list[str]:
    return [o.name for o in scene.world.objects if getattr(o, "transparent", False)]


def scale_recovery_experiment(
    n_scenes: int = 10,
    *,
    seed: int = 0,
    targets: Sequence[str] = PAPER_TARGETS,
    occlusion: str = "none",
    distance_m: float = 0.5,
    alpha_deg: float = 20.0,
) -> dict[str, Any]:
    """Bar (a): relative error of ``recover_scale`` on emulated two-view geometry.

    Per scene: capture the initial view, move the arm to the first feasible candidate of a cone
    ring at ``alpha_deg``, capture again, emulate VGGT on the pair (default noise) and recover the
    scale from the two kinematic camera poses. The truth is the emulator's normalisation distance.
    """
    from graspview.active.candidates import conical_candidates
    from graspview.geometry.motion_scale import recover_scale
    from graspview.perception.base import ReconstructionHints
    from graspview.perception.emulated import EmulatedGeometry

    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for i in range(n_scenes):
        kind = targets[i % len(targets)]
        scene, failed = _scene_or_row(kind, occlusion, distance_m, seed + i)
        if scene is None:
            rows.append(failed)
            continue
        try:
            robot = scene.robot
            obs0 = robot.capture()
            center = scene.world.object_pose(scene.target)[:3, 3]
            ring = conical_candidates(obs0.T_base_cam, center, np.deg2rad(alpha_deg), 1, 8)[1:]
            if not any(robot.move_camera_to(pose).ok for pose in ring):
                rows.append({"seed": seed + i, "target": kind, "status": "no reachable 2nd view"})
                continue
            obs1 = robot.capture()
            geometry = EmulatedGeometry(seed=seed + i, transparent_names=_transparent_names(scene))
            T_base_cam = np.stack([obs0.T_base_cam, obs1.T_base_cam])
            hints = ReconstructionHints(
                K=np.stack([obs0.K, obs1.K]), T_base_cam=T_base_cam, truth=(obs0.truth, obs1.truth)
            )
            result = geometry.emulate([obs0.rgb, obs1.rgb], hints)
            lam = float(recover_scale(T_base_cam, result.reconstruction.T_cam_model))
            true = result.scale_m_per_unit
            baseline = float(np.linalg.norm((inv_pose(obs0.T_base_cam) @ obs1.T_base_cam)[:3, 3]))
            rows.append({
                "seed": seed + i, "target": kind, "status": "ok", "lambda": lam,
                "true_scale": true, "rel_error": abs(lam / true - 1.0), "baseline_m": baseline,
            })  # fmt: skip
        finally:
            _close(scene)
    errors = np.array([r["rel_error"] for r in rows if r["status"] == "ok"])
    summary: dict[str, Any] = {
        "experiment": "scale_recovery",
        "n_scenes": n_scenes,
        "n_ok": int(errors.size),
        "wall_s": time.perf_counter() - t0,
    }
    if errors.size:
        summary.update(
            median_rel_error=float(np.median(errors)),
            mean_rel_error=float(errors.mean()),
            max_rel_error=float(errors.max()),
            share_within_3pct=float((errors <= 0.03).mean()),
        )
    summary["rows"] = rows
    return summary


def nbv_quality_experiment(
    n_scenes: int = 40,
    *,
    seed: int = 0,
    targets: Sequence[str] = PAPER_TARGETS,
    occlusion: str = "hard",
    distance_m: float = 0.5,
    alpha_max_deg: float = 40.0,
    n_alpha: int = 2,
    n_beta: int = 8,
) -> dict[str, Any]:
    """Bar (b): the heuristic's view vs a random feasible one and the oracle's (best feasible) one,
    all judged by the TRUE visible fraction at the pose (arm moved there, see
    :func:`visible_fraction_at`). The cloud is the emulated single-view reconstruction at the true
    scale, the target points those under the true target mask (what an oracle segmenter gives).
    """
    from graspview.active.scorers import HeuristicScorer

    rng = np.random.default_rng(seed)
    scorer = HeuristicScorer()
    cone = _Cone(alpha_max_deg, n_alpha, n_beta)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for i in range(n_scenes):
        kind = targets[i % len(targets)]
        scene, failed = _scene_or_row(kind, occlusion, distance_m, seed + i)
        if scene is None:
            rows.append(failed)
            continue
        try:
            rows.append(_nbv_scene_row(scene, kind, seed + i, rng, scorer, cone))
        finally:
            _close(scene)
    done = [r for r in rows if r["status"] == "ok"]
    summary: dict[str, Any] = {
        "experiment": "nbv_quality",
        "n_scenes": n_scenes,
        "n_ok": len(done),
        "wall_s": time.perf_counter() - t0,
    }
    if done:
        summary.update(_nbv_means(done))
    summary["rows"] = rows
    return summary


@dataclass(frozen=True)
class _Cone:
    """The NBV candidates' cone: its half-angle and the sampler's rings and rays."""

    alpha_max_deg: float
    n_alpha: int
    n_beta: int


def _nbv_scene_row(
    scene: Any, kind: str, scene_seed: int, rng: np.random.Generator, scorer: Any, cone: _Cone
) -> dict[str, Any]:
    """One scene's row: the heuristic's, a random feasible and the oracle's candidate, each with
    the true visible fraction at its pose (one draw of ``rng`` when a candidate is feasible)."""
    from graspview.active.candidates import conical_candidates
    from graspview.active.nbv import select_next_best_view
    from graspview.perception.base import ScoringContext

    world, robot = scene.world, scene.robot
    obs = robot.capture()
    index = world.object_index[scene.target]
    points, colors, is_target = _emulated_cloud(obs, index, _transparent_names(scene), scene_seed)
    if not is_target.any():
        return {"seed": scene_seed, "target": kind, "status": "target not in view"}
    center = points[is_target].mean(axis=0)
    candidates = conical_candidates(
        obs.T_base_cam, center, np.deg2rad(cone.alpha_max_deg), cone.n_alpha, cone.n_beta
    )
    checks = [robot.check_camera_pose(pose) for pose in candidates]
    feasible = np.array([c.ok for c in checks])
    ok = np.flatnonzero(feasible)
    if ok.size == 0:
        return {"seed": scene_seed, "target": kind, "status": "no feasible candidate"}
    truth = np.full(len(candidates), np.nan)
    for k in ok:
        truth[k] = visible_fraction_at(scene, candidates[k], checks[k].q)
    context = ScoringContext(
        query=kind, K=obs.K, hw=obs.hw, points_base=points, colors=colors,
        target_index=is_target, center_base=center,
        observed_T_base_cam=obs.T_base_cam[None],
    )  # fmt: skip
    choice = select_next_best_view(scorer, candidates, context, feasible=feasible)
    random_pick = int(rng.choice(ok))
    chosen = float(truth[choice.index])
    return {
        "seed": scene_seed, "target": kind, "status": "ok",
        "initial_visible": float(scene.visible_fraction), "n_feasible": int(ok.size),
        "heuristic_index": choice.index, "heuristic_visible": chosen,
        "random_index": random_pick, "random_visible": float(truth[random_pick]),
        "oracle_index": int(np.nanargmax(truth)), "oracle_visible": float(np.nanmax(truth)),
        "share_of_feasible_beaten": float(np.mean(truth[ok] < chosen)),
        "share_of_feasible_tied": float(np.mean(truth[ok] == chosen)),
    }  # fmt: skip


def _nbv_means(done: list[dict[str, Any]]) -> dict[str, float]:
    """The bar's means over the scenes that ran: visibility of each choice, wins, the gap."""
    h = np.array([r["heuristic_visible"] for r in done])
    rnd = np.array([r["random_visible"] for r in done])
    o = np.array([r["oracle_visible"] for r in done])
    gap = (o - h) / np.maximum(o, 1e-9)
    return dict(
        mean_initial_visible=float(np.mean([r["initial_visible"] for r in done])),
        mean_heuristic_visible=float(h.mean()),
        mean_random_visible=float(rnd.mean()),
        mean_oracle_visible=float(o.mean()),
        win_rate_vs_random=float(np.mean(h > rnd)),
        tie_rate_vs_random=float(np.mean(h == rnd)),
        mean_share_of_feasible_beaten=float(np.mean([r["share_of_feasible_beaten"] for r in done])),
        mean_relative_gap_to_oracle=float(gap.mean()),
        mean_ratio_to_oracle=float(np.mean(h / np.maximum(o, 1e-9))),
    )


def perception_quality_command(
    n_nbv_scenes: int = 40, n_scale_scenes: int = 16, seed: int = 0, out: Path | None = None
) -> int:
    """CLI body: run both experiments, print the summaries, optionally write them as JSON."""
    import json

    results = {
        "scale_recovery": scale_recovery_experiment(n_scale_scenes, seed=seed),
        "nbv_quality": nbv_quality_experiment(n_nbv_scenes, seed=seed),
    }
    for name, result in results.items():
        figures = {k: v for k, v in result.items() if k != "rows"}
        print(name, json.dumps(figures, indent=1))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1))
    return 0
