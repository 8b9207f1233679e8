"""Typed errors shared across stages. Input checks raise these (or ``ValueError``), never ``assert``."""

from __future__ import annotations


class GraspViewError(Exception):
    """Base class of every error this package raises on purpose."""


class MissingExtraError(GraspViewError, ImportError):
    """An optional dependency is absent; the message names the extra (``pip install graspview[x]``)."""

    def __init__(self, feature: str, extra: str, package: str | None = None, hint: str = "") -> None:
        what = f" (needs the '{package}' package)" if package else ""
        msg = f"{feature} is not available{what}: install it with `pip install 'graspview[{extra}]'`"
        if hint:
            msg += f". {hint}"
        super().__init__(msg)
        self.feature = feature
        self.extra = extra
        self.package = package


def require(module: str, *, feature: str, extra: str, hint: str = ""):  # noqa: ANN201
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(feature, extra, module.split(".")[0], hint) from exc
