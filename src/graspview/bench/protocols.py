"""The paper's experiments as benchmark protocols: which episodes each one runs.

A protocol is a list of cells; a cell is a point of the experiment's grid (its *factors*, named
``method``, ``object``, ``occlusion``, ``nbv``, ``distance_m``, ``scorer`` as they apply) and the
episode options it runs. Each cell runs ``trials`` seeded episodes.

Seeds are paired: the seed of a trial depends on the protocol, the cell's *scene* factors (object,
occlusion, distance) and the trial index, but not on the method, NBV budget, scorer or alignment
setting. Every method of a table is therefore tried on the same scenes, which removes scene-to-scene
variance from the comparisons the paper makes (MV vs SV vs RGB-D on one scene).

Choices the paper leaves open, and why:

- ``objects`` "w/ occ.": the paper does not say how hard its occluded scenes are. Its Table I
  occluded numbers sit between Table II's medium and hard columns (GraspView SV 33 % vs NBV-0
  medium 65 / hard 20, mean 42.5; MV 75 % vs 2-NBV medium 85 / hard 70, mean 77.5), so the
  occluded half alternates medium (even trials) and hard (odd trials): exactly balanced at an even
  trial count. The row of each episode records the level it ran.
- ``nbv``, ``distance``, ``alignment``, ``scorers`` report one rate over all eight targets (the
  paper's "Avg SR"): trial ``t`` uses target ``TARGETS[t % 8]``, so 20 trials give 2-3 per target.
- ``distance`` runs without occlusion so that only the working distance varies (the paper names
  no occlusion level for Table III); GraspView there is MV with two NBVs.
- ``alignment`` runs MV (two NBVs) on medium occlusion, scale ``fixed`` (lambda = 1, the paper's
  "w/o align") vs ``auto`` (metric alignment from the robot's motion).
- NBV budget 0 is GraspView SV (the paper's row A).
- Geometry (beyond the paper): ``objects`` and ``nbv`` also run every RGB cell with the ``mvs``
  backend (posed multi-view stereo: geometry that really comes from pixels) beside the
  ``emulated`` default. Those cells carry the extra factor ``("geometry", "mvs")``; the emulated
  cells keep their original factors, so their keys (and earlier runs' rows) are unchanged. Seeds
  depend only on scene factors, so an mvs trial runs on the same scene as its emulated twin. With
  ``mvs`` the initial observation is a stereo pair (a 5 cm wrist motion), which the results label.
- ``ladder`` (beyond the paper): the same scenes through rungs of decreasing privilege, to show
  where success goes: the planner given the true surfaces, perfect geometry with the oracle and the
  heuristic scorer, pose errors only, depth errors only, the default, each fusion mode, the robot
  checking against the true scene instead of its cloud, SV, RGB-D and ``mvs``. Every rung of a
  level runs the same scenes (seeds depend on scene factors only), so rungs are compared pair by
  pair. The hard level runs ``trials`` episodes per rung, ``none`` a quarter as many
  (``LADDER_LEVELS``), because hard scenes are where the rungs differ.
- ``clear`` (beyond the paper): the clutter-removal protocol of VGN and GIGA, one row per
  clearing run (:mod:`graspview.bench.clear`; ``graspview bench clear`` runs its full grid).
  Under ``all`` it runs a smoke grid: GraspView MV on 3-object scenes, packed and pile
  alternating by trial.

"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from graspview.bench.episode_task import EpisodeTask, derive_seed
from graspview.demo import DEMO_FLAGS, DemoConfig, demo_config, with_flags

PROTOCOLS: tuple[str, ...] = (
    "objects", "nbv", "distance", "alignment", "scorers", "ladder", "clear",
)  # fmt: skip
# Clutter removal (VGN / GIGA): its unit is a clearing run, not an episode; its grid, runner
# function and tables are in graspview.bench.clear. Under ``all`` it runs a small smoke grid.
CLEAR = "clear"
ALL = "all"

# Display names of the methods, as the paper's tables name them.
METHOD_MODES: dict[str, str] = {
    "RGB-D (SV)": "rgbd",
    "GraspView (SV)": "sv",
    "GraspView (MV)": "mv",
}
OCCLUDED_LEVELS: tuple[str, str] = ("medium", "hard")  # objects' "w/ occ.", alternating by trial
NBV_LEVELS: tuple[str, ...] = ("easy", "medium", "hard")
NBV_BUDGETS: tuple[int, ...] = (0, 1, 2, 3)
DISTANCES_M: tuple[float, ...] = (0.30, 0.50, 0.70)
DISTANCE_METHODS: dict[str, str] = {"RealSense (RGB-D)": "rgbd", "GraspView": "mv"}
ALIGNMENT_SETTINGS: dict[str, str] = {"w/o align": "fixed", "w align": "auto"}
SCORERS: tuple[str, ...] = ("random", "heuristic", "oracle")
# Geometry backends of the objects and nbv protocols; the first is the unlabelled default.
GEOMETRIES: tuple[str, ...] = ("emulated", "mvs")
DEFAULT_TRIALS = 20
# The ladder's rungs, most privileged first: display name -> the options that differ from the
# default episode (GraspView MV, 2 NBVs, emulated geometry, heuristic scorer). DEFAULT_RUNG is the
# product's default, the reference of the paired differences.
DEFAULT_RUNG = "default: kinematic fusion (TSDF)"
LADDER_RUNGS: dict[str, dict[str, Any]] = {
    "privileged planner (true surfaces, SV)": {
        "mode": "sv", "nbv": 0, "geometry_noise": "none", "planner_input": "truth",
    },
    "perfect geometry + oracle scorer": {"geometry_noise": "none", "scorer": "oracle"},
    "perfect geometry + heuristic scorer": {"geometry_noise": "none"},
    "pose errors only": {"geometry_noise": "pose"},
    "depth errors only": {"geometry_noise": "depth"},
    DEFAULT_RUNG: {},
    "kinematic fusion + refinement": {"fusion_refine": True},
    "model fusion (the paper's)": {"fusion": "model"},
    "robot checks the true scene (ablation)": {"robot_checks": "truth"},
    "GraspView SV": {"mode": "sv", "nbv": 0},
    "RGB-D (SV)": {"mode": "rgbd", "nbv": 0},
    "mvs geometry (posed stereo)": {"geometry": "mvs"},
}  # fmt: skip
LADDER_LEVELS: dict[str, float] = {"none": 0.25, "hard": 1.0}  # level -> share of --trials

# Factors that define the scene of a trial (the rest only change what the robot does in it).
SCENE_FACTORS: tuple[str, ...] = ("object", "occlusion", "distance_m")


@dataclass(frozen=True)
class Cell:
    """One point of a protocol's grid.

    ``factors``: the table coordinates, in display order (``(("method", "GraspView (MV)"),
    ("object", "mango"), ...)``). ``options``: the episode options except ``query``,
    ``occlusion`` and ``seed`` when those vary by trial (``object="*"``: cycle the targets;
    ``occlusion="occluded"``: alternate ``OCCLUDED_LEVELS``).
    """

    protocol: str
    factors: tuple[tuple[str, Any], ...]
    options: DemoConfig
    trial_share: float = 1.0  # the cell runs ceil(trials * trial_share) trials
    fixed: frozenset[str] = frozenset()  # option names the cell sets itself (overrides skip them)

    @property
    def factor_dict(self) -> dict[str, Any]:
        return dict(self.factors)

    @property
    def cell_id(self) -> str:
        return ",".join(f"{k}={v}" for k, v in self.factors)


def _geometry_factor(geometry: str) -> tuple[tuple[str, Any], ...]:
    # The default geometry adds no factor, so the cells the paper's tables read keep their ids.
    return () if geometry == GEOMETRIES[0] else (("geometry", geometry),)


def cells(
    protocol: str,
    *,
    scorers: tuple[str, ...] = SCORERS,
    geometries: tuple[str, ...] = GEOMETRIES,
) -> list[Cell]:
    """The cells of ``protocol`` (not ``all``; see :func:`expand`). ``geometries``: the geometry
    backends of the ``objects`` and ``nbv`` RGB cells (RGB-D cells use the depth sensor)."""
    if protocol == "objects":
        return _objects_cells(geometries)
    if protocol == "nbv":
        return _nbv_cells(geometries)
    if protocol == "distance":
        return _distance_cells()
    if protocol == "alignment":
        return _alignment_cells()
    if protocol == "scorers":
        return _scorers_cells(scorers)
    if protocol == "ladder":
        return _ladder_cells()
    if protocol == CLEAR:
        raise ValueError(
            "the clear protocol runs clearing runs, not episode cells: see graspview.bench.clear"
        )
    known = ", ".join((*PROTOCOLS, ALL))
    raise ValueError(f"unknown protocol {protocol!r}; known: {known}")


def _objects_cells(geometries: tuple[str, ...]) -> list[Cell]:
    """Table I: each geometry x occlusion x method x target."""
    from graspview.sim.objects import TARGETS

    protocol = "objects"
    out: list[Cell] = []
    for geometry in geometries:
        tag = _geometry_factor(geometry)
        for occlusion in ("none", "occluded"):
            for method, mode in METHOD_MODES.items():
                if tag and mode == "rgbd":
                    continue  # no geometry backend in the RGB-D baseline
                options = demo_config(mode=mode, nbv=2, distance_m=0.5, geometry=geometry)
                for kind in TARGETS:
                    factors = (("method", method), *tag, ("occlusion", occlusion))
                    out.append(Cell(protocol, (*factors, ("object", kind)), options))
    return out


def _nbv_cells(geometries: tuple[str, ...]) -> list[Cell]:
    """Table II: each geometry x NBV budget x occlusion level, the targets in turn."""
    protocol = "nbv"
    out: list[Cell] = []
    for geometry in geometries:
        tag = _geometry_factor(geometry)
        for budget in NBV_BUDGETS:
            for level in NBV_LEVELS:
                mode = "sv" if budget == 0 else "mv"
                out.append(
                    Cell(
                        protocol,
                        (("nbv", budget), *tag, ("occlusion", level), ("object", "*")),
                        demo_config(mode=mode, nbv=budget, occlusion=level, geometry=geometry),
                    )
                )
    return out


def _distance_cells() -> list[Cell]:
    """Table III: each method x working distance, no occlusion, the targets in turn."""
    out: list[Cell] = []
    for method, mode in DISTANCE_METHODS.items():
        for d in DISTANCES_M:
            out.append(
                Cell(
                    "distance",
                    (("method", method), ("distance_m", d), ("object", "*")),
                    demo_config(mode=mode, nbv=2, occlusion="none", distance_m=d),
                )
            )
    return out


def _alignment_cells() -> list[Cell]:
    """Table IV: lambda fixed at 1 vs recovered, MV on medium occlusion."""
    out: list[Cell] = []
    for setting, scale in ALIGNMENT_SETTINGS.items():
        out.append(
            Cell(
                "alignment",
                (("method", setting), ("occlusion", "medium"), ("object", "*")),
                demo_config(mode="mv", nbv=2, occlusion="medium", scale=scale),
            )
        )
    return out


def _scorers_cells(scorers: tuple[str, ...]) -> list[Cell]:
    """Each view scorer, MV on hard occlusion."""
    out: list[Cell] = []
    for scorer in scorers:
        out.append(
            Cell(
                "scorers",
                (("scorer", scorer), ("occlusion", "hard"), ("object", "*")),
                demo_config(mode="mv", nbv=2, occlusion="hard", scorer=scorer),
            )
        )
    return out


def _ladder_cells() -> list[Cell]:
    """Each occlusion level x rung of the ladder, a level's share of the trials."""
    out: list[Cell] = []
    for level, share in LADDER_LEVELS.items():
        for rung, changes in LADDER_RUNGS.items():
            out.append(
                Cell(
                    "ladder",
                    (("rung", rung), ("occlusion", level), ("object", "*")),
                    demo_config(occlusion=level, **changes),
                    trial_share=share,
                    fixed=frozenset(changes),
                )
            )
    return out


def expand(protocol: str) -> tuple[str, ...]:
    """``all`` -> every protocol; a protocol name -> itself (checked)."""
    if protocol == ALL:
        return PROTOCOLS
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; known: {', '.join((*PROTOCOLS, ALL))}")
    return (protocol,)


def tasks(
    protocol: str,
    trials: int,
    *,
    base_seed: int = 0,
    scorers: tuple[str, ...] = SCORERS,
    geometries: tuple[str, ...] = GEOMETRIES,
    overrides: dict[str, Any] | None = None,
) -> list[EpisodeTask]:
    """Every episode of ``protocol``, ordered trial-major so a partial run covers all cells.

    ``overrides``: episode options (:data:`graspview.demo.DEMO_FLAGS`) set in every cell except
    where the cell fixes that option itself (a ladder rung's fusion mode, say).
    """
    if protocol == CLEAR:
        from graspview.bench.clear import smoke_tasks

        return smoke_tasks(trials, base_seed=base_seed, overrides=overrides)
    known = set(DEMO_FLAGS)
    unknown = set(overrides or {}) - known
    if unknown:
        raise ValueError(f"unknown episode option(s) {sorted(unknown)}; known: {sorted(known)}")
    from graspview.sim.objects import TARGETS

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    grid = cells(protocol, scorers=scorers, geometries=geometries)
    out: list[EpisodeTask] = []
    for trial in range(trials):
        for cell in grid:
            if trial >= math.ceil(trials * cell.trial_share):
                continue
            f = cell.factor_dict

            kind = f["object"] if f.get("object", "*") != "*" else TARGETS[trial % len(TARGETS)]
            occlusion = f.get("occlusion", cell.options.scene.occlusion)
            if occlusion == "occluded":
                occlusion = OCCLUDED_LEVELS[trial % len(OCCLUDED_LEVELS)]
            distance_m = float(f.get("distance_m", cell.options.scene.distance_m))
            scene = {"object": kind, "occlusion": occlusion, "distance_m": distance_m}
            seed = derive_seed(base_seed, protocol, scene, trial)
            options = with_flags(
                cell.options,
                query=f"the {kind}",
                occlusion=occlusion,
                distance_m=distance_m,
                seed=seed,
                # A per-candidate measurement for reports; no table reads it.
                candidate_truth=False,
                **{k: v for k, v in (overrides or {}).items() if k not in cell.fixed},
            )

            out.append(
                EpisodeTask(
                    key=f"{protocol}/{cell.cell_id}/trial={trial}",
                    protocol=protocol,
                    cell_id=cell.cell_id,
                    factors=f,
                    trial=trial,
                    seed=seed,
                    options=options,
                    extra={"target": kind, "occlusion_level": occlusion},
                )
            )
    return out
