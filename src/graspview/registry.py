"""A small registry of swappable backends, keyed by stage and name.

Each stage (``geometry``, ``segmentation``, ``grounding``, ``scorer``, ``planner``...) has backends
registered by name with a *factory* given as a dotted path ``"module:callable"``. Nothing is
imported until a backend is built, so listing backends (for CLI choices and ``graspview
backends``) never pulls in torch or mujoco. ``available()`` checks only that the modules the backend
needs can be found, without importing them.
"""

from __future__ import annotations

import importlib
import importlib.resources
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass, field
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
) -> BackendSpec:
    """Register a backend; re-registering the same (stage, name) replaces it."""
    spec = BackendSpec(stage, name, factory, summary, extra, tuple(requires), label or name, hint)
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
    """Import and call the backend's factory; a missing dependency names the extra to install."""
    from graspview.errors import MissingExtraError

    s = spec(stage, name)
    missing = s.missing()
    if missing:
        raise MissingExtraError(f"{stage} backend '{name}'", s.extra or "all", missing[0], s.hint)
    module_name, _, attr = s.factory.partition(":")
    factory: Callable[..., Any] = getattr(importlib.import_module(module_name), attr)
    return factory(**kwargs)
