"""Which object a text query names: the object library's words, and names in a scene.

Two ways to match. The library (:mod:`graspview.sim.objects`) knows each kind's aliases and colour
words: :func:`query_score` rates how well a query names an object of a kind, and
:func:`kind_from_query`, :func:`best_object_for_query` and :func:`make_library_resolver` pick the
best-named kind, placed object or named object from it. By name alone, only the words of the
object names count (:func:`resolve_query_by_name`: ``"red_mug_1"`` answers "the red mug").
Several equally good matches are an error (``TargetNotFound`` saying "ambiguous"), never a guess.

A room of its own: the scene builders, the oracle backends, the demo, clear runs and the benchmarks
all ask this question; none of them needs the library's geometry or its MuJoCo assembly.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

from graspview.perception.base import TargetNotFound
from graspview.sim.objects import BY_KIND, ENTRIES, KINDS, unknown_kind
from graspview.sim.types import ObjectInfo

# --------------------------------------------------------------------------------------------
# The library's kinds, aliases and colour words


def _normalise(text: str) -> str:
    t = re.sub(r"[^a-z0-9 ]+", " ", text.lower().replace("_", " ").replace("-", " "))
    return re.sub(r"\s+", " ", t).strip()


def kind_from_name(name: str) -> str:
    """Exact kind or alias (case/underscore insensitive) -> kind. Raises ValueError when unknown."""
    key = _normalise(name)
    for e in ENTRIES:
        if key == _normalise(e.kind):
            return e.kind
    for e in ENTRIES:  # targets first: "bottle" means the paper's translucent bottle
        if key in (_normalise(a) for a in e.aliases):
            return e.kind
    raise unknown_kind(name)


def query_score(query: str, kind: str, colour: str | None = None) -> float:
    """How well ``query`` names an object of ``kind`` (with instance ``colour``): 0 = not at all.

    The longest alias found as whole words scores its word count; a colour word of the query that
    matches adds 0.5 and one that contradicts the object's colour subtracts 1.
    """
    spec_entry = BY_KIND.get(kind)
    if spec_entry is None:
        raise unknown_kind(kind)
    q = f" {_normalise(query)} "
    best = 0.0
    for alias in (spec_entry.kind, *spec_entry.aliases):
        a = _normalise(alias)
        if f" {a} " in q:
            best = max(best, float(len(a.split())))
    if best == 0.0:
        return 0.0
    words = set(q.split())
    said = words & ALL_COLOUR_WORDS
    own = {colour} if colour else {c for c, _ in spec_entry.palette}
    own |= {syn for c in own for syn in COLOUR_SYNONYMS.get(c, ())}
    if said & own:
        best += 0.5
    elif said:
        best -= 1.0
    return max(best, 0.0)


# Words a query may use for a palette colour (a query's colour word contradicting the object's
# colour lowers the score, so these must not count as contradictions).
COLOUR_SYNONYMS: dict[str, tuple[str, ...]] = {
    "clear": ("transparent", "translucent", "see through"),
    "silver": ("steel", "metal", "metallic", "grey", "gray"),
    "beige": ("cream",),
    "wooden": ("wood", "brown"),
    "orange": ("yellow",),  # mangoes are called either
}
ALL_COLOUR_WORDS: frozenset[str] = frozenset(
    {c for e in ENTRIES for c, _ in e.palette} | {w for ws in COLOUR_SYNONYMS.values() for w in ws}
)


def kind_from_query(query: str, candidates: tuple[str, ...] | None = None) -> str:
    """Best-matching kind for a free-text query, e.g. "the red ketchup bottle" -> "ketchup".

    ``candidates`` restricts the choice (e.g. the kinds present in a scene). Raises ValueError when
    nothing matches.
    """
    kinds = KINDS if candidates is None else candidates
    for k in kinds:
        if k not in BY_KIND:
            raise unknown_kind(k)
    scored = [(query_score(query, k), -i, k) for i, k in enumerate(kinds)]
    best = max(scored)
    if best[0] <= 0.0:
        raise ValueError(f"query {query!r} names none of: {', '.join(kinds)}")
    return best[2]


def best_object_for_query(query: str, objects_: Sequence[ObjectInfo]) -> ObjectInfo:
    """The placed object (e.g. one of ``SimWorld.objects``) that ``query`` names best, using each
    instance's kind and colour; ties go to the earlier object. Raises ValueError when none fits."""
    if not objects_:
        raise ValueError("no objects to match the query against")
    scored = [(query_score(query, o.kind, o.colour or None), -i) for i, o in enumerate(objects_)]
    best, neg_i = max(scored)
    if best <= 0.0:
        kinds = ", ".join(sorted({o.kind for o in objects_}))
        raise ValueError(f"query {query!r} names none of the objects present ({kinds})")
    return objects_[-neg_i]


# --------------------------------------------------------------------------------------------
# Objects by name in a scene (the oracle grounder's resolvers)

# Words that say what to do, not which object: ignored when matching a query to names.
_FILLER = frozenset(
    "a an the this that please pick up grasp grab get take lift me object item thing to of on in "
    "at from and with which is it its one".split()
)

Resolver = Callable[[str, Sequence[str]], int]


def _words(text: str) -> list[str]:
    words = [w for w in re.split(r"[^a-z0-9]+", text.lower()) if w and not w.isdigit()]
    # Crude singular form so "bottles" matches "bottle"; good enough for object names.
    return [w[:-1] if len(w) > 3 and w.endswith("s") and not w.endswith("ss") else w for w in words]


def resolve_query_by_name(query: str, object_names: Sequence[str]) -> int:
    """Index of the object whose name shares the most words with ``query``.

    Raises TargetNotFound when no name shares a word, or when several share equally many (the
    query is ambiguous: nothing is silently chosen).
    """
    wanted = [w for w in _words(query) if w not in _FILLER]
    if not wanted:
        raise TargetNotFound(query, "the query names no object")
    if query.strip().lower() in (n.lower() for n in object_names):
        return [n.lower() for n in object_names].index(query.strip().lower())
    scores = [float(sum(w in set(_words(name)) for w in wanted)) for name in object_names]
    return _pick(query, object_names, scores)


def _pick(query: str, object_names: Sequence[str], scores: Sequence[float]) -> int:
    best = max(scores, default=0.0)
    if best <= 0:
        raise TargetNotFound(query, f"no object matches; objects: {', '.join(object_names)}")
    winners = [i for i, s in enumerate(scores) if s == best]
    if len(winners) > 1:
        names = ", ".join(object_names[i] for i in winners)
        raise TargetNotFound(query, f"ambiguous, it matches {names}")
    return winners[0]


def make_library_resolver(objects: Sequence[object] = ()) -> Resolver:
    """A resolver backed by the object library's ``query_score`` (kinds, aliases, colours).

    ``objects``: records with ``name``, ``kind`` and optionally ``colour`` (``SceneObject`` or
    ``ObjectInfo``); an object without a record gets its kind from its name (``"mug_2"`` -> mug)
    and the kind's palette for colours. Names that are no library kind fall back to name words.
    """
    records = {str(o.name): (str(o.kind), getattr(o, "colour", None)) for o in objects}  # type: ignore[attr-defined]

    def resolve(query: str, object_names: Sequence[str]) -> int:
        if not [w for w in _words(query) if w not in _FILLER]:
            raise TargetNotFound(query, "the query names no object")
        scores = []
        for name in object_names:
            kind, colour = records.get(name, (re.sub(r"_\d+$", "", name), None))
            try:
                scores.append(float(query_score(query, kind, colour)))
            except ValueError:  # not a library kind: match the words of its name
                wanted = [w for w in _words(query) if w not in _FILLER]
                scores.append(float(sum(w in set(_words(name)) for w in wanted)))
        return _pick(query, object_names, scores)

    return resolve
