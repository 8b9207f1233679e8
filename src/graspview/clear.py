"""``graspview clear``: clear a cluttered table by successive targeted grasps (clutter removal).

A run is the clutter-removal protocol of VGN (Breyer et al. 2020) and GIGA (Jiang et al. 2021)
with GraspView's targeted, active-view episode inside each *round*:

1. the arm is reset to the overview pose (a taught pose above the workspace,
   :mod:`graspview.sim.clutter`) and captures the overview view;
2. the objects the query names that the robot sees there are ordered largest first (most pixels
   in the overview view, by the segmentation backend in use); objects the previous round tried
   and failed on go last;
3. a GraspView episode (``GraspView(config).run(robot, query)``, NBVs allowed) runs from the
   overview pose with a query naming one object ("the red soda can"). With the ``graspable``
   policy (the default: "whatever is most graspable now", found by trying) an episode that ends
   without moving for a grasp (the planner found nothing, or nothing passed the checks) passes
   the round to the next object, up to ``targets_per_round``; with ``largest`` the round is one
   episode on the largest visible object;
4. whatever the gripper holds off the table afterwards is taken away (parked), the gripper opens,
   the arm goes back to the overview pose and the scene settles; objects that ended off the table
   are taken away too and recorded as knocked off; everything else stays where the round left it
   (pushed objects stay pushed).

The run stops when no object the query names is left on the table (``cleared``), after
``max_consecutive_failures`` failed rounds in a row (VGN/GIGA: 2), at the attempt budget
(``max_rounds``; default ``2 n + 1``, which the two-failures rule reaches first on an ``n``-object
table, so only a smaller budget changes anything), or when no object the query names is visible.

Counting, per run: GSR = successful rounds / rounds (a round that executed no grasp counts as a
failed one; ``gsr_executed`` counts only rounds that moved for a grasp, as VGN and GIGA count
their attempts); DR = objects removed by grasping / objects the query named at the start. A round
succeeds when, by the simulator's truth, the gripper holds an object the query names off the
table, at least ``LIFT_MIN_M`` above where it was. An object knocked off the table is never
counted as removed, and a round that knocked the target off without lifting anything is the
failure ``knocked_off``. A round that crashed (an exception outside the episode, which never
raises) is recorded with status ``error``, counted as a failed round, and the run goes on from
the state the previous round left (the simulation is restored to it).

Every finished round is appended, with the simulation's full state, to a checkpoint (JSON lines):
a run killed mid-way resumes from its last finished round and gives the same rounds as an
uninterrupted one (each episode's randomness is seeded from the run's seed and its place in the
run).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from graspview.demo import DemoConfig
from graspview.errors import GraspViewError

if TYPE_CHECKING:
    from graspview.episode import EpisodeArtifacts, EpisodeResult
    from graspview.pipeline import GraspView
    from graspview.robots.base import Observation
    from graspview.sim.clutter import ClutterScene
    from graspview.sim.robot import SimRobot

# Lifted = held by both fingers, off the table (no contact with it) and this far above where it
# was: an object hanging from its handle tilts, so its centre rises less than the 10 cm lift.
LIFT_MIN_M = 0.02
MOVED_M = 0.02  # an object displaced this far by a round is reported as moved
SETTLE_AFTER_ROUND_S = 2.0
CHECKPOINT_VERSION = 1

# How a round picks its object (ClearOptions.policy). ``graspable``: the visible objects the query
# names, largest first, until one episode finds a grasp to execute ("whatever is most graspable
# now", found by trying); ``largest``: the largest visible one, one episode per round.
GRASPABLE = "graspable"
LARGEST = "largest"
POLICIES: tuple[str, ...] = (GRASPABLE, LARGEST)
TARGETS_PER_ROUND = 3  # graspable: objects tried in one round at most (bounds a round's time)
POLICY_TEXT: dict[str, str] = {
    GRASPABLE: "graspable: the largest first, the next one while an episode finds no grasp to "
    "execute",
    LARGEST: "largest: one episode on the largest",
}

# Stop reasons (ClearResult.stopped).
CLEARED = "cleared"
CONSECUTIVE = "consecutive_failures"
BUDGET = "budget"
NOTHING_MATCHES = "nothing_matches"
NOTHING_VISIBLE = "nothing_visible"
STOPS: tuple[str, ...] = (CLEARED, CONSECUTIVE, BUDGET, NOTHING_MATCHES, NOTHING_VISIBLE)

# Round statuses besides the episode's own (graspview.episode.EpisodeStatus values).
SUCCESS = "success"
WRONG_OBJECT = "wrong_object"  # lifted something the query does not name
NOT_LIFTED = "not_lifted"  # the episode reported success, but nothing is held off the table
KNOCKED_OFF = "knocked_off"  # the target left the table and nothing was lifted
ERROR = "error"  # the round crashed outside the episode


class ClearInputError(GraspViewError, ValueError):
    """A clear request that cannot run as asked (bad option, unsupported backend)."""


class UnknownQueryError(ClearInputError):
    """The query names no object of the catalogue and no category."""


class CheckpointMismatchError(ClearInputError):
    """A checkpoint belongs to another run (other options)."""


# ----------------------------------------------------------------------------------------------
# Queries

# Queries that name every object.
ANY_QUERIES = frozenset(
    {
        "everything",
        "anything",
        "all",
        "all objects",
        "every object",
        "each object",
        "any object",
        "everything on the table",
        "the table",
        "whatever",
        "whatever is most graspable",
        "whatever is most graspable now",
        "most graspable",
    }
)
# Category words -> catalogue kinds (words the catalogue's aliases do not already cover); also
# "target" (the paper's eight) and "distractor" (the rest), from the catalogue (categories()).
CATEGORIES: dict[str, tuple[str, ...]] = {
    "fruit": ("carambola", "banana", "mango", "apple"),
    "food": (
        "carambola", "banana", "mango", "apple", "ketchup", "cereal_box", "cracker_box",
        "chips_can", "soda_can", "jar",
    ),
    "container": (
        "bottle", "ketchup", "jar", "mug", "paper_cup", "soda_can", "chips_can", "kettle",
    ),
}  # fmt: skip


def categories() -> dict[str, tuple[str, ...]]:
    from graspview.sim.objects import DISTRACTORS, TARGETS

    return {**CATEGORIES, "target": TARGETS, "distractor": DISTRACTORS}


_QUANTIFIERS = ("every", "each", "all of the", "all the", "all", "any", "the", "a", "an")


def _singular(word: str) -> str:
    if len(word) > 4 and word.endswith(("xes", "ches", "shes")):
        return word[:-2]
    if len(word) > 3 and word.endswith("s") and not word.endswith("ss"):
        return word[:-1]
    return word


@dataclass(frozen=True)
class ClearQuery:
    """What a clear run removes. ``phrase``: the object words; ``kinds``: the catalogue kinds it
    can name (all kinds for "everything"); ``any``: every object counts."""

    text: str
    phrase: str
    kinds: frozenset[str]
    any: bool = False

    def matches(self, kind: str, colour: str | None = None) -> bool:
        """Whether an object of ``kind`` (instance ``colour``) is one the query names."""
        if self.any:
            return True
        if kind not in self.kinds:
            return False
        from graspview.sim.query import query_score

        return self.phrase in categories() or query_score(self.phrase, kind, colour or None) > 0


def parse_clear_query(text: str) -> ClearQuery:
    """A clear query: "everything" (or "whatever is most graspable now"), a kind or alias with or
    without a colour ("the mango", "every red can", "all boxes"), or a category (fruit, food,
    container, target, distractor). Raises :class:`UnknownQueryError` for anything else."""
    from graspview.sim.objects import KINDS
    from graspview.sim.query import query_score

    if not isinstance(text, str):
        raise UnknownQueryError(f"the query must be text, got {type(text).__name__}")
    norm = re.sub(r"\s+", " ", re.sub(r"[^a-z0-9 ]+", " ", text.lower())).strip()
    if not norm:  # an empty query is a slip, not a request to clear the whole table
        raise UnknownQueryError(
            f"the query {text!r} names no object: it is empty; say 'everything' to clear the table"
        )
    if norm in ANY_QUERIES:
        return ClearQuery(text, "", frozenset(KINDS), any=True)
    phrase = norm
    for q in _QUANTIFIERS:
        if phrase.startswith(q + " "):
            phrase = phrase[len(q) + 1 :]
            break
    for tail in (" object", " objects", " thing", " things", " item", " items"):
        if phrase.endswith(tail) and len(phrase) > len(tail):
            phrase = phrase[: -len(tail)]
    phrase = " ".join(_singular(w) for w in phrase.split())
    known = categories()
    if phrase in known:
        return ClearQuery(text, phrase, frozenset(known[phrase]))
    kinds = frozenset(k for k in KINDS if query_score(phrase, k) > 0)
    if not kinds:
        raise UnknownQueryError(
            f"the query {text!r} names no object: say 'everything', a kind or alias of the "
            f"catalogue ({', '.join(KINDS)}) with an optional colour, or a category "
            f"({', '.join(known)})"
        )
    return ClearQuery(text, phrase, kinds)


def object_query(kind: str, colour: str = "") -> str:
    """The episode's query for one object: its colour and its kind's name ("the red soda can")."""
    words = kind.replace("_", " ")
    return f"the {colour} {words}" if colour else f"the {words}"


# ----------------------------------------------------------------------------------------------
# Options and records


@dataclass(frozen=True)
class ClearOptions:
    """One clear run. ``episode``: the episode settings (mode, NBV budget, backends, noise,
    fusion, robot checks, ...); its ``query``, ``seed`` and ``scene`` do not apply (each round
    names its own target and seed, the scene is a clutter layout seen from the overview pose).
    ``max_rounds``: the attempt budget (None: 2 n + 1). ``policy``, ``targets_per_round``: how a
    round picks its object (module docstring)."""

    layout: str = "packed"
    objects: int = 5
    query: str = "everything"
    seed: int = 0
    max_rounds: int | None = None
    max_consecutive_failures: int = 2
    policy: str = GRASPABLE
    targets_per_round: int = TARGETS_PER_ROUND
    episode: DemoConfig = field(default_factory=DemoConfig)

    def __post_init__(self) -> None:
        from graspview.sim.clutter import check_layout
        from graspview.sim.robot import COLLISION_MODELS

        try:
            check_layout(self.layout)
        except ValueError as exc:
            raise ClearInputError(str(exc)) from exc
        if isinstance(self.objects, bool) or not isinstance(self.objects, int) or self.objects < 1:
            raise ClearInputError(f"a clear run needs at least 1 object, got {self.objects!r}")
        if self.max_rounds is not None and self.max_rounds < 1:
            raise ClearInputError(f"max_rounds must be >= 1 (or None), got {self.max_rounds}")
        if self.policy not in POLICIES:
            raise ClearInputError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if self.targets_per_round < 1:
            raise ClearInputError(f"targets_per_round must be >= 1, got {self.targets_per_round}")
        if self.max_consecutive_failures < 1:
            raise ClearInputError(
                f"max_consecutive_failures must be >= 1, got {self.max_consecutive_failures}"
            )
        from graspview import registry
        from graspview.demo import pipeline_config

        backends = self.episode.pipeline.backends
        try:
            pipeline_config(self.episode, ())  # the geometry noise
            for stage in ("geometry", "grounding", "segmentation", "scorer", "planner"):
                registry.spec(stage, getattr(backends, stage))
        except ValueError as exc:
            raise ClearInputError(f"episode settings: {exc}") from exc
        if self.episode.sim.robot_checks not in COLLISION_MODELS:
            raise ClearInputError(
                f"robot_checks must be one of {COLLISION_MODELS}, "
                f"got {self.episode.sim.robot_checks!r}"
            )

    @property
    def budget(self) -> int:
        return self.max_rounds if self.max_rounds is not None else 2 * self.objects + 1

    def to_json(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self), default=str))


@dataclass(frozen=True)
class Candidate:
    """A visible object the query names: ``pixels`` of it in the overview view."""

    name: str
    kind: str
    colour: str
    pixels: int

    @property
    def query(self) -> str:
        return object_query(self.kind, self.colour)


@dataclass(frozen=True)
class Attempt:
    """What one round did to the table (the round's outcome, judged by the simulator's truth)."""

    status: str
    reason: str
    removed: tuple[str, ...] = ()
    knocked_off: tuple[str, ...] = ()
    moved: tuple[str, ...] = ()
    episode: dict[str, Any] = field(default_factory=dict)  # EpisodeResult.to_dict(), compacted
    overhead_s: float = 0.0  # time spent writing reports, not part of the round
    executed: bool = False  # the robot moved for a grasp


@dataclass(frozen=True)
class RoundRecord:
    """One round of a run, as ``result.json`` lists it."""

    index: int
    target: Candidate | None
    status: str
    reason: str
    removed: tuple[str, ...] = ()
    knocked_off: tuple[str, ...] = ()
    moved: tuple[str, ...] = ()
    round_s: float = math.nan
    episode: dict[str, Any] = field(default_factory=dict)
    executed: bool = False  # the robot moved for a grasp (VGN / GIGA count these attempts)
    # Earlier objects of the round whose episode found no grasp to execute (graspable policy).
    passed: tuple[dict[str, str], ...] = ()

    @property
    def success(self) -> bool:
        return self.status == SUCCESS

    @property
    def episodes(self) -> int:
        return len(self.passed) + 1

    def to_dict(self) -> dict[str, Any]:
        ep = self.episode
        attempts = ep.get("attempts") or []
        return {
            "round": self.index,
            "target": None
            if self.target is None
            else {**asdict(self.target), "query": self.target.query},
            "status": self.status,
            "success": self.success,
            "reason": self.reason,
            "removed": list(self.removed),
            "knocked_off": list(self.knocked_off),
            "moved": list(self.moved),
            "round_s": None if not math.isfinite(self.round_s) else round(self.round_s, 3),
            "executed": self.executed,
            "passed": [dict(p) for p in self.passed],
            "episodes": self.episodes,
            "episode_status": ep.get("status"),
            "nbv_count": ep.get("nbv_count"),
            "views": ep.get("views") or [],
            "grasp_view": ep.get("grasp_view"),
            "grasp": ep.get("chosen_grasp"),
            "grasp_attempts": len(attempts),
            "grasps_moved_for": sum(1 for a in attempts if a.get("status") not in UNMOVED_ATTEMPTS),
            "timings_ms": ep.get("timings_ms") or {},
            # The rest of the episode's record (graspview.episode.EpisodeResult.to_dict, without
            # the per-candidate NBV details: those are in the round's episode report).
            "episode": {k: v for k, v in ep.items() if k not in _SPLIT},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RoundRecord:
        t = d.get("target")
        target = (
            None
            if t is None
            else Candidate(str(t["name"]), str(t["kind"]), str(t["colour"]), int(t["pixels"]))
        )
        episode = dict(d.get("episode") or {})
        episode |= {"views": d.get("views") or [], "chosen_grasp": d.get("grasp")}
        episode["timings_ms"] = d.get("timings_ms") or {}
        return cls(
            index=int(d["round"]),
            target=target,
            status=str(d["status"]),
            reason=str(d["reason"]),
            removed=tuple(d.get("removed") or ()),
            knocked_off=tuple(d.get("knocked_off") or ()),
            moved=tuple(d.get("moved") or ()),
            round_s=float(d["round_s"]) if d.get("round_s") is not None else math.nan,
            episode=episode,
            executed=bool(d.get("executed")),
            passed=tuple(dict(p) for p in d.get("passed") or ()),
        )


_SPLIT = frozenset({"views", "chosen_grasp", "timings_ms"})
# Attempt statuses of grasps refused by their checks (no motion; graspview.grasping.execute).
UNMOVED_ATTEMPTS = frozenset({"ik_failed", "collision", "invalid_grasp"})


@dataclass(frozen=True)
class ClearRules:
    budget: int
    max_consecutive_failures: int = 2
    policy: str = "graspable"
    targets_per_round: int = 3


@dataclass(frozen=True)
class ClearOutcome:
    stopped: str
    reason: str
    rounds: tuple[RoundRecord, ...]


class Table(Protocol):
    """What the round logic needs of a table: the simulator's (:class:`SimTable`) or a fake."""

    def present(self) -> tuple[str, ...]:
        """Objects on the table now."""
        ...

    def describe(self, name: str) -> tuple[str, str]:
        """``(kind, colour)`` of an object."""
        ...

    def candidates(self, names: Sequence[str]) -> list[Candidate]:
        """Of ``names``, those the robot sees from the overview pose, best (largest) first."""
        ...

    def attempt(self, target: Candidate, index: int, k: int = 0) -> Attempt:
        """Round ``index``'s ``k``-th episode, on ``target``: the episode, then removal and
        settling."""
        ...

    def state(self) -> list[float]: ...

    def restore(self, state: Sequence[float]) -> None: ...


RoundCallback = Callable[[RoundRecord, Sequence[float]], None]


def _matching(table: Table, query: ClearQuery, names: Sequence[str]) -> list[str]:
    return [n for n in names if query.matches(*table.describe(n))]


def _order(seen: list[Candidate], last: RoundRecord | None) -> list[Candidate]:
    """Candidates in the order to try: the objects the previous round tried and failed on go
    last (another visible object first), the rest largest first."""
    if last is None or last.success:
        return list(seen)
    failed = {last.target.name} if last.target is not None else set()
    failed |= {str(p["name"]) for p in last.passed}
    return [c for c in seen if c.name not in failed] + [c for c in seen if c.name in failed]


def clear_rounds(
    table: Table,
    query: ClearQuery,
    rules: ClearRules,
    *,
    done: Sequence[RoundRecord] = (),
    on_round: RoundCallback | None = None,
    say: Callable[[str], None] | None = None,
) -> ClearOutcome:
    """The round loop. ``done``: rounds already finished (a resumed run; the table is in the state
    the last of them left). ``on_round(record, state)``: after each finished round, with the
    table's state then (the checkpoint)."""
    say = say or (lambda message: None)
    rounds = list(done)
    consecutive = 0
    for r in rounds:
        consecutive = 0 if r.success else consecutive + 1
    while True:
        matching = _matching(table, query, table.present())
        if not matching:
            if not rounds:
                return ClearOutcome(
                    NOTHING_MATCHES,
                    f"no object on the table is one {query.text!r} names",
                    tuple(rounds),
                )
            what = "the table is empty" if query.any else f"nothing {query.text!r} names is left"
            return ClearOutcome(CLEARED, what, tuple(rounds))
        if consecutive >= rules.max_consecutive_failures:
            return ClearOutcome(
                CONSECUTIVE,
                f"{consecutive} consecutive failed rounds; {len(matching)} object(s) left",
                tuple(rounds),
            )
        if len(rounds) >= rules.budget:
            return ClearOutcome(
                BUDGET,
                f"the attempt budget of {rules.budget} rounds is spent; "
                f"{len(matching)} object(s) left",
                tuple(rounds),
            )
        seen = table.candidates(matching)
        if not seen:
            return ClearOutcome(
                NOTHING_VISIBLE,
                f"{len(matching)} object(s) the query names are on the table but none is visible "
                "from the overview pose",
                tuple(rounds),
            )
        record = _one_round(
            table, _order(seen, rounds[-1] if rounds else None), len(rounds), rules, say
        )
        rounds.append(record)
        consecutive = 0 if record.success else consecutive + 1
        say(
            f"round {record.index + 1}: {record.status} ({record.round_s:.1f} s, "
            f"{record.episodes} episode(s))"
            + (f"; removed {', '.join(record.removed)}" if record.removed else "")
            + (f"; knocked off {', '.join(record.knocked_off)}" if record.knocked_off else "")
        )
        if on_round is not None:
            on_round(record, table.state())


def _one_round(
    table: Table,
    order: list[Candidate],
    index: int,
    rules: ClearRules,
    say: Callable[[str], None],
) -> RoundRecord:
    """One round: with the ``graspable`` policy, the candidates in order until an episode moves
    for a grasp (or changes the table), at most ``rules.targets_per_round`` of them; with
    ``largest``, the first candidate only."""
    limit = 1 if rules.policy == LARGEST else rules.targets_per_round
    before = table.state()
    t0 = time.perf_counter()
    overhead = 0.0
    tried: list[tuple[Candidate, Attempt]] = []
    for k, target in enumerate(order[:limit]):
        say(
            f"round {index + 1}"
            + (f", object {k + 1}" if k else "")
            + f": {target.query} ({target.pixels} px in the overview view)"
        )
        try:
            attempt = table.attempt(target, index, k)
        except Exception as exc:  # recorded; the run goes on from the previous round's state
            table.restore(before)
            tried.append(
                (target, Attempt(ERROR, f"the round crashed: {type(exc).__name__}: {exc}"))
            )
            break
        overhead += attempt.overhead_s
        tried.append((target, attempt))
        if attempt.executed or attempt.removed or attempt.knocked_off:
            break
        if k + 1 < min(limit, len(order)):
            say(f"no grasp executed on the {target.name} ({attempt.status}): next object")
    target, final = tried[-1]
    return RoundRecord(
        index=index,
        target=target,
        status=final.status,
        reason=final.reason,
        removed=final.removed,
        knocked_off=final.knocked_off,
        moved=tuple(dict.fromkeys(n for _, a in tried for n in a.moved)),
        round_s=time.perf_counter() - t0 - overhead,
        episode=final.episode,
        executed=final.executed,
        passed=tuple(
            {"name": c.name, "status": a.status, "reason": a.reason} for c, a in tried[:-1]
        ),
    )


# ----------------------------------------------------------------------------------------------
# Target choice: what the robot perceives from the overview pose


class TargetChooser(Protocol):
    label: str

    def candidates(self, observation: Observation, names: Sequence[str]) -> list[tuple[str, int]]:
        """Of ``names``, ``(name, visible pixels)`` for those visible, most pixels first."""
        ...


class OracleLargestVisible:
    """Instance masks of the overview view from the oracle segmentation (the simulator's
    segmentation buffer, which the ``oracle`` segmentation backend reads too)."""

    label = "largest visible object in the overview view, oracle segmentation (sim truth)"

    def candidates(self, observation: Observation, names: Sequence[str]) -> list[tuple[str, int]]:
        truth = observation.truth
        if truth is None:
            raise ClearInputError("the oracle chooser needs the simulator's truth in the view")
        counts = np.bincount(
            truth.segmentation[truth.segmentation >= 0].ravel(),
            minlength=len(truth.object_names),
        )
        index = {n: i for i, n in enumerate(truth.object_names)}
        seen = [(n, int(counts[index[n]])) for n in names if n in index and counts[index[n]] > 0]
        return sorted(seen, key=lambda item: (-item[1], item[0]))


def make_chooser(segmentation: str) -> TargetChooser:
    """The target chooser for the segmentation backend in use (only ``oracle`` segments every
    object of a view without a prompt here; the others segment one prompted object)."""
    if segmentation == "oracle":
        return OracleLargestVisible()
    raise ClearInputError(
        f"choosing the next target needs every object of the overview view segmented; the "
        f"{segmentation!r} segmentation backend segments one prompted object, so clear supports "
        "only the oracle segmentation for now"
    )


# ----------------------------------------------------------------------------------------------
# The simulated table


EpisodeFn = Callable[["GraspView", "SimRobot", str, dict[str, Any]], "EpisodeResult"]
ArtifactFn = Callable[
    [int, int, "Observation", Candidate, "EpisodeResult | None", "EpisodeArtifacts | None"],
    None,
]


def run_graspview(
    system: GraspView, robot: SimRobot, query: str, scene: dict[str, Any]
) -> EpisodeResult:
    """The default episode function: the pipeline's public API."""
    return system.run(robot, query, scene=scene)


def _touches_table(world: Any, name: str) -> bool:
    """Whether object ``name`` is in contact with the table now (the last step's contacts)."""
    from graspview.hardware.table import TABLE_GEOM

    d, m = world.data, world.model
    table = m.geom(TABLE_GEOM).id
    idx = world.object_index[name]
    for k in range(d.ncon):
        g1, g2 = int(d.contact.geom[k, 0]), int(d.contact.geom[k, 1])
        if (g1 == table and world.geom_object[g2] == idx) or (
            g2 == table and world.geom_object[g1] == idx
        ):
            return True
    return False


def round_seed(seed: int, index: int, k: int = 0) -> int:
    """The seed of round ``index``'s ``k``-th episode: independent of earlier rounds, so a
    resumed run repeats them."""
    words = [int(seed) & 0xFFFFFFFF, int(index), int(k)]
    return int(np.random.SeedSequence(words).generate_state(1)[0]) >> 1


def compact_episode(result: dict[str, Any]) -> dict[str, Any]:
    """An episode record without the per-candidate NBV details (kept in the episode report)."""
    out = dict(result)
    steps = out.pop("nbv_steps", None) or []
    out["nbv_chosen"] = [s.get("chosen") for s in steps]
    return out


class SimTable:
    """The simulated table of a :class:`~graspview.sim.clutter.ClutterScene`."""

    def __init__(
        self,
        scene: ClutterScene,
        options: ClearOptions,
        *,
        episode_fn: EpisodeFn = run_graspview,
        on_artifacts: ArtifactFn | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> None:
        from graspview.sim.sensors import D455DepthModel

        self.scene = scene
        self.options = options
        self.world = scene.world
        self.robot = scene.robot
        self.robot.collision_model = options.episode.sim.robot_checks
        if options.episode.pipeline.mode == "rgbd":
            self.robot.depth_sensor = D455DepthModel()
        self.chooser = make_chooser(options.episode.pipeline.backends.segmentation)
        self.query = parse_clear_query(options.query)
        self.episode_fn = episode_fn
        self.on_artifacts = on_artifacts
        self.progress = progress
        self.backends: dict[str, str] = {}
        self._overview: Observation | None = None

    # --- Table protocol -------------------------------------------------------------------------
    def present(self) -> tuple[str, ...]:
        from graspview.sim.clutter import on_table

        return tuple(n for n in self.scene.names if on_table(self.world, n))

    def describe(self, name: str) -> tuple[str, str]:
        info = self.world.objects[self.world.object_index[name]]
        return info.kind, info.colour

    def overview(self) -> Observation:
        """Reset the arm to the overview pose (open, nothing known) and capture the view."""
        robot = self.robot
        robot.set_scene_cloud(None)
        if robot.gripper_width() < 0.07:
            robot.open_gripper()
        robot.set_joint_positions(self.scene.q_overview)
        self._overview = robot.capture()
        return self._overview

    def candidates(self, names: Sequence[str]) -> list[Candidate]:
        obs = self.overview()
        return [
            Candidate(n, *self.describe(n), pixels=px)
            for n, px in self.chooser.candidates(obs, names)
        ]

    def attempt(self, target: Candidate, index: int, k: int = 0) -> Attempt:
        from graspview.demo import pipeline_config
        from graspview.pipeline import GraspView
        from graspview.sim.clutter import on_table, park_object, settle_objects
        from graspview.sim.scene import visible_fraction
        from graspview.sim.truth import true_clouds

        world, robot, opts = self.world, self.robot, self.options
        seed = round_seed(opts.seed, index, k)
        robot.rng = np.random.default_rng(seed)
        robot._sensor_rng = np.random.default_rng(seed + 1)
        if self._overview is None:
            self.overview()
        overview = self._overview
        assert overview is not None
        before = {n: world.object_pose(n)[:3, 3].copy() for n in self.present()}
        episode = replace(
            opts.episode,
            query=target.query,
            pipeline=replace(opts.episode.pipeline, seed=seed),
        )
        config = pipeline_config(episode, world.objects)
        system = GraspView(
            config,
            truth_visible_fraction=lambda T: visible_fraction(world, T, target.name),
            truth_clouds=lambda: true_clouds(world, target.name),
            progress=self.progress,
        )
        self.backends = system.backend_labels()
        info = {
            "clutter_layout": opts.layout,
            "clutter_seed": opts.seed,
            "round": index,
            "episode_in_round": k,
            "target": target.name,
            "on_table": sorted(before),
        }
        result = self.episode_fn(system, robot, target.query, info)
        artifacts = getattr(system, "last_artifacts", None)
        # Judge by the simulator's truth: what the gripper holds above where it was.
        held = set(robot.held_objects())
        lifted = tuple(
            n
            for n in before
            if n in held
            and world.object_pose(n)[2, 3] - before[n][2] >= LIFT_MIN_M
            and not _touches_table(world, n)
        )
        for n in lifted:
            park_object(world, n)
        robot.open_gripper()
        robot.set_joint_positions(self.scene.q_overview)
        robot.set_scene_cloud(None)
        settle_objects(world, [n for n in before if n not in lifted], SETTLE_AFTER_ROUND_S)
        knocked = tuple(n for n in before if n not in lifted and not on_table(world, n))
        for n in knocked:
            park_object(world, n)
        moved = tuple(
            n
            for n in before
            if n not in lifted
            and n not in knocked
            and float(np.linalg.norm(world.object_pose(n)[:3, 3] - before[n])) >= MOVED_M
        )
        status, reason = self._judge(target, result, lifted, knocked, tuple(sorted(held)))
        t_report = time.perf_counter()
        if self.on_artifacts is not None:
            self.on_artifacts(index, k, overview, target, result, artifacts)
        self._overview = None
        return Attempt(
            status,
            reason,
            lifted,
            knocked,
            moved,
            compact_episode(result.to_dict()),
            overhead_s=time.perf_counter() - t_report,
            executed=any(a.status not in UNMOVED_ATTEMPTS for a in result.attempts),
        )

    def _judge(
        self,
        target: Candidate,
        result: EpisodeResult,
        lifted: tuple[str, ...],
        knocked: tuple[str, ...],
        held: tuple[str, ...] = (),
    ) -> tuple[str, str]:
        wanted = [n for n in lifted if self.query.matches(*self.describe(n))]
        lost = f"; knocked off the table: {', '.join(knocked)}" if knocked else ""
        if wanted:
            what = (
                f"lifted the {target.kind}"
                if target.name in wanted
                else f"lifted the {', '.join(wanted)} (aimed at the {target.name})"
            )
            return SUCCESS, what + lost
        if lifted:
            return WRONG_OBJECT, (
                f"lifted the {', '.join(lifted)}, which the query {self.options.query!r} does "
                f"not name{lost}"
            )
        if target.name in knocked:
            return KNOCKED_OFF, f"the {target.name} was knocked off the table ({result.reason})"
        if result.success:
            what = (
                f"the gripper holds the {', '.join(held)} but it still rests on the table"
                if held
                else "nothing is held"
            )
            return NOT_LIFTED, f"the episode reported success ({result.reason}), but {what}{lost}"
        return result.status.value, result.reason + lost

    def state(self) -> list[float]:
        from graspview.sim.clutter import get_state

        return get_state(self.world)

    def restore(self, state: Sequence[float]) -> None:
        from graspview.sim.clutter import set_state

        set_state(self.world, state)
        self.robot.set_scene_cloud(None)
        self._overview = None


# ----------------------------------------------------------------------------------------------
# A whole run


@dataclass(frozen=True)
class ClearResult:
    """A finished run: ``to_dict()`` is ``result.json`` (and a bench row's ``result``)."""

    options: ClearOptions
    stopped: str
    reason: str
    rounds: tuple[RoundRecord, ...]
    present: tuple[str, ...]  # on the table at the start
    matching: tuple[str, ...]  # of those, the ones the query names
    left: tuple[str, ...]  # on the table at the end
    scene: dict[str, Any] = field(default_factory=dict)
    backends: dict[str, str] = field(default_factory=dict)
    chooser: str = ""
    resumed_rounds: int = 0
    wall_s: float = math.nan

    @property
    def attempts(self) -> int:
        return len(self.rounds)

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.rounds)

    @property
    def removed(self) -> tuple[str, ...]:
        return tuple(n for r in self.rounds for n in r.removed)

    @property
    def knocked_off(self) -> tuple[str, ...]:
        return tuple(n for r in self.rounds for n in r.knocked_off)

    @property
    def removed_matching(self) -> tuple[str, ...]:
        return tuple(n for n in self.removed if n in self.matching)

    @property
    def gsr(self) -> float:
        return self.successes / self.attempts if self.attempts else math.nan

    @property
    def dr(self) -> float:
        return len(self.removed_matching) / len(self.matching) if self.matching else math.nan

    @property
    def executed(self) -> int:
        return sum(r.executed for r in self.rounds)

    @property
    def gsr_executed(self) -> float:
        """Successes / rounds that moved for a grasp (how VGN and GIGA count attempts)."""
        return self.successes / self.executed if self.executed else math.nan

    @property
    def crashed(self) -> int:
        return sum(r.status == ERROR for r in self.rounds)

    def to_dict(self) -> dict[str, Any]:
        from graspview.episode import _jsonable

        times = [r.round_s for r in self.rounds if math.isfinite(r.round_s)]
        return _jsonable(
            {
                # A crashed round is a bug, not a result: it shows in the status (the bench's
                # exit code reads it); ``stopped`` always says why the run ended.
                "status": ERROR if self.crashed else self.stopped,
                "stopped": self.stopped,
                "success": self.stopped == CLEARED,
                "reason": self.reason
                + (f"; {self.crashed} round(s) crashed and were recorded" if self.crashed else ""),
                "query": self.options.query,
                "layout": self.options.layout,
                "n_objects": self.options.objects,
                "seed": self.options.seed,
                "mode": self.options.episode.pipeline.mode,
                "objects_present": list(self.present),
                "objects_matching": list(self.matching),
                "removed": list(self.removed),
                "knocked_off": list(self.knocked_off),
                "left_on_table": list(self.left),
                "attempts": self.attempts,
                "successes": self.successes,
                "gsr": self.gsr,
                "executed": self.executed,
                "gsr_executed": self.gsr_executed,
                "dr": self.dr,
                "episodes": sum(r.episodes for r in self.rounds),
                "policy": self.options.policy,
                "crashed_rounds": self.crashed,
                "budget": self.options.budget,
                "max_consecutive_failures": self.options.max_consecutive_failures,
                "chooser": self.chooser,
                "backends": self.backends,
                "round_s_median": float(np.median(times)) if times else None,
                "round_s_max": max(times) if times else None,
                "wall_s": self.wall_s,
                "resumed_rounds": self.resumed_rounds,
                "scene": self.scene,
                "rounds": [r.to_dict() for r in self.rounds],
                "options": self.options.to_json(),
            }
        )


def options_key(options: ClearOptions) -> str:
    """A short stable digest of a run's options (names its checkpoint)."""
    text = json.dumps(options.to_json(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _state_digest(state: Sequence[float]) -> str:
    return hashlib.sha256(np.asarray(state, dtype=np.float64).tobytes()).hexdigest()[:16]


def read_checkpoint(
    path: Path, options: ClearOptions, initial_state: Sequence[float]
) -> tuple[list[RoundRecord], list[float] | None]:
    """The finished rounds of ``path`` and the state after the last one (``[]``, None when the
    file is absent, torn before its first round, or from another version of the scene).

    Raises :class:`CheckpointMismatchError` when it holds a run of other options."""
    if not path.exists():
        return [], None
    rounds: list[RoundRecord] = []
    state: list[float] | None = None
    header: dict[str, Any] | None = None
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break  # a torn last line (killed mid-write): that round runs again
        if row.get("kind") == "header":
            header = row
            if row.get("options") != options.to_json():
                raise CheckpointMismatchError(
                    f"{path} holds a clear run with other options ({row.get('options')}); "
                    "use another output folder, or start over (graspview clear --fresh)"
                )
            if row.get("initial_state") != _state_digest(initial_state):
                return [], None  # the scene generator changed since: start afresh
        elif row.get("kind") == "round" and header is not None:
            record = RoundRecord.from_dict(row["record"])
            if record.index != len(rounds):
                break
            rounds.append(record)
            state = [float(x) for x in row["state"]]
    return rounds, state


class Checkpoint:
    """Appends a run's header and each finished round (with the simulation's state) to a JSON
    lines file, flushed and fsynced, so a killed run loses at most the round in progress."""

    def __init__(self, path: Path, options: ClearOptions, initial_state: Sequence[float]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.header = {
            "kind": "header",
            "version": CHECKPOINT_VERSION,
            "options": options.to_json(),
            "initial_state": _state_digest(initial_state),
        }
        self._repair()

    def _repair(self) -> None:
        """Keep the lines up to the first torn one (a killed write), so appends follow them."""
        if not self.path.exists():
            return
        good = []
        for line in self.path.read_text().splitlines():
            try:
                json.loads(line)
            except json.JSONDecodeError:
                break
            good.append(line + "\n")
        self.path.write_text("".join(good))

    def start(self) -> None:
        """Begin the file afresh with the header (a new run, or a checkpoint to discard)."""
        self.path.write_text("")
        self._append(self.header)

    def _append(self, row: dict[str, Any]) -> None:
        import os

        with self.path.open("a") as sink:
            sink.write(json.dumps(row) + "\n")
            sink.flush()
            os.fsync(sink.fileno())

    def __call__(self, record: RoundRecord, state: Sequence[float]) -> None:
        self._append({"kind": "round", "record": record.to_dict(), "state": list(state)})


def run_clear(
    options: ClearOptions,
    *,
    checkpoint: Path | None = None,
    episode_fn: EpisodeFn = run_graspview,
    on_artifacts: ArtifactFn | None = None,
    progress: Callable[[str], None] | None = None,
) -> ClearResult:
    """Generate the scene of ``options`` and clear it. ``checkpoint``: a JSON lines file to
    resume from and append to (see :class:`Checkpoint`). Bad input raises a
    :class:`ClearInputError` (an unknown query: :class:`UnknownQueryError`) before anything runs;
    a scene that cannot be generated raises :class:`~graspview.sim.clutter.ClutterGenerationError`.
    """
    from graspview.sim.clutter import make_clutter_scene, on_table

    t0 = time.perf_counter()
    say = progress or (lambda message: None)
    query = parse_clear_query(options.query)
    make_chooser(options.episode.pipeline.backends.segmentation)  # fail before generating
    say(f"generating a {options.layout} scene of {options.objects} objects (seed {options.seed})")
    try:
        scene = make_clutter_scene(options.layout, options.objects, options.seed)
    except ValueError as exc:
        raise ClearInputError(str(exc)) from exc
    try:
        table = SimTable(
            scene, options, episode_fn=episode_fn, on_artifacts=on_artifacts, progress=progress
        )
        initial = table.state()
        present = table.present()
        matching = tuple(_matching(table, query, present))
        done: list[RoundRecord] = []
        writer: Checkpoint | None = None
        if checkpoint is not None:
            done, state = read_checkpoint(Path(checkpoint), options, initial)
            writer = Checkpoint(Path(checkpoint), options, initial)
            if state is not None:
                table.restore(state)
                say(f"resuming after round {len(done)} from {checkpoint}")
            else:
                writer.start()
        outcome = clear_rounds(
            table,
            query,
            ClearRules(
                options.budget,
                options.max_consecutive_failures,
                options.policy,
                options.targets_per_round,
            ),
            done=done,
            on_round=writer,
            say=say,
        )
        if not table.backends:
            table.backends = _backend_labels(options)
        return ClearResult(
            options=options,
            stopped=outcome.stopped,
            reason=outcome.reason,
            rounds=outcome.rounds,
            present=present,
            matching=matching,
            left=tuple(n for n in scene.names if on_table(scene.world, n)),
            scene=scene.to_dict(),
            backends=table.backends,
            chooser=f"{table.chooser.label}; {POLICY_TEXT[options.policy]}",
            resumed_rounds=len(done),
            wall_s=time.perf_counter() - t0,
        )
    finally:
        scene.world.close()


def _backend_labels(options: ClearOptions) -> dict[str, str]:
    """Backend labels without building the backends (a run that ran no episode)."""
    from graspview import registry

    mode, p = options.episode.pipeline.mode, options.episode.pipeline.backends
    stages = {"grounding": p.grounding, "segmentation": p.segmentation, "planner": p.planner}
    if mode != "rgbd":
        stages |= {"geometry": p.geometry, "scorer": p.scorer}
    labels = {}
    for stage, name in stages.items():
        try:
            labels[stage] = registry.spec(stage, name).label
        except Exception:
            labels[stage] = name
    if mode == "rgbd":
        labels["geometry"] = "depth-sensor (d455-like)"
    return labels


# ----------------------------------------------------------------------------------------------
# CLI body


def artifact_writer(out: Path) -> ArtifactFn:
    """Writes each round's episode report and the images the run's page shows."""

    def write(
        index: int,
        k: int,
        overview: Observation,
        target: Candidate,
        result: EpisodeResult | None,
        artifacts: EpisodeArtifacts | None,
    ) -> None:
        from PIL import Image

        from graspview.report import figures, write_report

        # The round's last episode is the one the page shows (earlier ones found no grasp), and
        # nothing of an earlier run in this folder may stay beside it.
        d = out / "rounds" / f"{index + 1:02d}"
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        image = overview.rgb
        if overview.truth is not None and target.name in overview.truth.object_names:
            seg_id = overview.truth.object_names.index(target.name)
            image = figures.overlay_mask(image, overview.truth.segmentation == seg_id)
        Image.fromarray(figures.resize_to_width(image, 480)).save(d / "overview.png")
        if artifacts is not None:
            for i, rgb in enumerate(artifacts.captured_rgb):
                Image.fromarray(figures.resize_to_width(rgb, 240)).save(d / f"view_{i}.png")
            grasp = _grasp_image(artifacts)
            if grasp is not None:
                Image.fromarray(figures.resize_to_width(grasp, 480)).save(d / "grasp.png")
        if result is not None:
            write_report(result, artifacts, d)

    return write


def _grasp_image(artifacts: EpisodeArtifacts) -> Any:
    """The grasp view with the chosen grasp's gripper drawn (None without a planned grasp)."""
    from graspview.hardware.gripper import ROBOTIQ_2F85
    from graspview.report import figures

    pos = artifacts.grasp_view
    T_tcp = artifacts.grasp_T_base_tcp
    if T_tcp is None or pos is None or artifacts.K is None:
        return artifacts.grasp_overlay
    if not (0 <= pos < len(artifacts.captured_rgb) and pos < len(artifacts.T_base_cam)):
        return artifacts.grasp_overlay
    width = (
        artifacts.grasp_width_m if artifacts.grasp_width_m is not None else ROBOTIQ_2F85.max_width
    )
    return figures.draw_gripper(
        artifacts.captured_rgb[pos], artifacts.K, artifacts.T_base_cam[pos], T_tcp, float(width)
    )
