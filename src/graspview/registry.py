"""A small registry of swappable backends, keyed by stage and name.

Each stage (``geometry``, ``segmentation``, ``grounding``, ``scorer``, ``planner``...) has backends
registered by name with a *factory* given as a dotted path ``"module:callable"``. Nothing is
imported until a backend is built, so listing backends (for CLI choices and ``graspview
backends``) never pulls in torch or mujoco. ``available()`` checks only that the modules the backend
needs can be found, without importing them.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.resources
import importlib.util
import inspect
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10, where the tomli dependency stands in
    import tomli as tomllib


@dataclass(frozen=True)
class BackendSpec:
    """What the registry knows about one backend without importing it."""

    stage: str
    name: str
    factory: str  # "package.module:callable"
    summary: str
    extra: str | None = None  # the optional extra that provides its dependencies, if any
    requires: tuple[str, ...] = field(default_factory=tuple)  # top-level modules it imports
    label: str = ""  # how results are labelled; defaults to the name, e.g. "oracle (sim)"
    hint: str = ""  # what the extra cannot install by itself (a --no-deps package, a repo)
    # Where the options a factory passes on through **kwargs are declared: "module:attr" (a
    # dataclass: its fields; a class or function: its parameters), or "vlm" (the options of the
    # ``vlm`` backend its ``vlm_backend`` option names). Empty: the factory's own parameters.
    options_from: str = ""

    def missing(self) -> list[str]:
        """Modules this backend needs that cannot be found in the current environment."""
        return [m for m in self.requires if importlib.util.find_spec(m) is None]

    def available(self) -> bool:
        return not self.missing()


_REGISTRY: dict[str, dict[str, BackendSpec]] = {}


def register(
    stage: str,
    name: str,
    factory: str,
    summary: str,
    *,
    extra: str | None = None,
    requires: tuple[str, ...] = (),
    label: str = "",
    hint: str = "",
    options_from: str = "",
) -> BackendSpec:
    """Register a backend; re-registering the same (stage, name) replaces it."""
    spec = BackendSpec(
        stage, name, factory, summary, extra, tuple(requires), label or name, hint, options_from
    )
    _REGISTRY.setdefault(stage, {})[name] = spec
    return spec


_BUILTIN_LOADED = False


def _ensure_builtin() -> None:
    """Register the built-in catalogue (``backends.toml`` beside this module) once."""
    # The catalogue is data the registry reads, not modules it imports: the registry sits on the
    # bottom floor and must not depend on the stages it catalogues (tests/test_layers.py).
    global _BUILTIN_LOADED
    if _BUILTIN_LOADED:
        return
    _BUILTIN_LOADED = True
    text = importlib.resources.files("graspview").joinpath("backends.toml").read_text("utf-8")
    for entry in tomllib.loads(text)["backend"]:
        register(
            entry["stage"],
            entry["name"],
            entry["factory"],
            entry["summary"],
            extra=entry.get("extra"),
            requires=tuple(entry.get("requires", ())),
            label=entry.get("label", ""),
            hint=entry.get("hint", ""),
            options_from=entry.get("options_from", ""),
        )


def stages() -> list[str]:
    _ensure_builtin()
    return sorted(_REGISTRY)


def names(stage: str) -> list[str]:
    _ensure_builtin()
    return list(_REGISTRY.get(stage, {}))


def spec(stage: str, name: str) -> BackendSpec:
    """The registered backend ``name`` of ``stage``; :class:`UnknownBackendError` lists the known
    ones."""
    from graspview.errors import UnknownBackendError

    _ensure_builtin()
    try:
        return _REGISTRY[stage][name]
    except (KeyError, TypeError):
        known = ", ".join(_REGISTRY.get(stage, {})) or "none"
        raise UnknownBackendError(f"unknown {stage} backend {name!r}; known: {known}") from None


def check_available(stage: str, name: str) -> BackendSpec:
    """:func:`spec`, and :class:`~graspview.errors.MissingExtraError` (naming the extra) when its
    dependencies are not installed: a command checks its backends before doing any work."""
    from graspview.errors import MissingExtraError

    s = spec(stage, name)
    missing = s.missing()
    if missing:
        raise MissingExtraError(f"{stage} backend '{name}'", s.extra or "all", missing[0], s.hint)
    return s


def all_specs() -> list[BackendSpec]:
    _ensure_builtin()
    return [s for stage in sorted(_REGISTRY) for s in _REGISTRY[stage].values()]


def build(stage: str, name: str, **kwargs: Any) -> Any:
    """Import and call the backend's factory with its options checked (:func:`check_options`);
    a missing dependency names the extra to install."""
    check_available(stage, name)
    check_options(stage, name, kwargs)
    return _resolve(spec(stage, name).factory)(**kwargs)


def _resolve(path: str) -> Callable[..., Any]:
    module_name, _, attr = path.partition(":")
    found: Callable[..., Any] = getattr(importlib.import_module(module_name), attr)
    return found


def accepted_options(
    stage: str, name: str, given: Mapping[str, Any] | None = None
) -> dict[str, Any] | None:
    """The options the backend takes, name -> annotation; ``None`` when it takes any keyword (a
    factory with ``**kwargs`` that declares no ``options_from``). Imports the backend's module,
    not its heavy dependencies (factories import those when called)."""
    s = check_available(stage, name)
    own, open_ended = _parameters(_resolve(s.factory))
    accepted = {k: a for k, (a, _) in own.items()}
    if s.options_from == "vlm":
        chosen = (given or {}).get("vlm_backend", own.get("vlm_backend", (None, "openai"))[1])
        passed_on = accepted_options("vlm", str(chosen))
        return None if passed_on is None else {**accepted, **passed_on}
    if s.options_from:
        target = _resolve(s.options_from)
        if dataclasses.is_dataclass(target):
            hints = typing.get_type_hints(target)
            return accepted | {f.name: hints[f.name] for f in dataclasses.fields(target)}
        more, more_open = _parameters(target)
        return None if more_open else accepted | {k: a for k, (a, _) in more.items()}
    return None if open_ended else accepted


@functools.cache  # every build reads them; resolving string annotations is the costly part
def _parameters(fn: Callable[..., Any]) -> tuple[dict[str, tuple[Any, Any]], bool]:
    """Keyword parameters of a function or a class's constructor, name -> (annotation, default),
    and whether it also takes any keyword (``**kwargs``, or no signature to read)."""
    target = fn.__init__ if isinstance(fn, type) else fn  # type: ignore[misc]
    try:
        hints = typing.get_type_hints(target)
    except (NameError, TypeError):  # an annotation that names a type only a checker imports
        hints = {}
    try:
        parameters = list(inspect.signature(target).parameters.values())
    except (TypeError, ValueError):
        return {}, True
    out = {}
    for p in parameters:
        if p.name != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            out[p.name] = (hints.get(p.name, Any), p.default)
    return out, any(p.kind is p.VAR_KEYWORD for p in parameters)


def check_options(stage: str, name: str, options: Mapping[str, Any]) -> None:
    """Refuse an option the backend does not take, or a plain value of the wrong type (a number
    for a path, text for a count), with a :class:`~graspview.errors.UsageError` naming the backend,
    the option and what it takes. Objects the simulator hands its stand-ins are not checked, nor
    the options of a backend that takes any keyword."""
    from graspview.errors import UsageError

    accepted = accepted_options(stage, name, options)
    if accepted is None:
        return
    for key, value in options.items():
        if key not in accepted:
            raise UsageError(
                f"the {stage} backend {name!r} takes no option {key!r}; it takes: "
                f"{', '.join(sorted(accepted)) or 'none'}"
            )
        if not _plain_value_fits(accepted[key], value):
            raise UsageError(
                f"the {stage} backend {name!r}: option {key!r} cannot be {value!r} "
                f"(expected {_describe(accepted[key])})"
            )


_PLAIN = (bool, int, float, str)


def _plain_value_fits(annotation: Any, value: Any) -> bool:
    """Whether a plain value (a number, text, a flag) fits a plain annotation; anything else is
    left to the backend, which checks its own inputs."""
    if not isinstance(value, _PLAIN) and value is not None:
        return True
    options = typing.get_args(annotation) if _is_union(annotation) else (annotation,)
    plain = [o for o in options if o in _PLAIN or o is type(None) or o is Path]
    if len(plain) < len(options):
        return True  # an annotation beyond plain types: the backend's to check
    if value is None:
        return type(None) in plain
    if isinstance(value, bool):
        return bool in plain
    if isinstance(value, int) and (int in plain or float in plain):
        return True
    if isinstance(value, float):
        return float in plain
    return isinstance(value, str) and (str in plain or Path in plain)


def _is_union(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (typing.Union, types.UnionType)


def _describe(annotation: Any) -> str:
    options = typing.get_args(annotation) if _is_union(annotation) else (annotation,)
    return " or ".join(getattr(o, "__name__", str(o)) for o in options)
