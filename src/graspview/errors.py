"""Typed errors shared across stages.

Input checks raise these (or ``ValueError``) with a message saying what is wrong; never ``assert``.
"""

from __future__ import annotations

from types import ModuleType


class GraspViewError(Exception):
    """Base class of every error this package raises on purpose."""


class MissingExtraError(GraspViewError, ImportError):
    """An optional dependency is absent; the message names the extra to install.

    ``pip install 'graspview[extra]'`` is the remedy given; ``hint`` adds what the extra cannot
    provide (packages that are not on PyPI).
    """

    def __init__(
        self, feature: str, extra: str, package: str | None = None, hint: str = ""
    ) -> None:
        what = f" (needs the '{package}' package)" if package else ""
        msg = (
            f"{feature} is not available{what}: install it with `pip install 'graspview[{extra}]'`"
        )
        if hint:
            msg += f". {hint}"
        super().__init__(msg)
        self.feature = feature
        self.extra = extra
        self.package = package


def require(module: str, *, feature: str, extra: str, hint: str = "") -> ModuleType:
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(feature, extra, module.split(".")[0], hint) from exc
