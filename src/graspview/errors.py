"""Typed errors shared across stages.

Input checks raise these (or ``ValueError``) with a message saying what is wrong; never ``assert``.
"""

from __future__ import annotations

from types import ModuleType


class GraspViewError(Exception):
    """Base class of every error this package raises on purpose."""


class UsageError(GraspViewError, ValueError):
    """An option has a value the command cannot use (out of range, unknown name, NaN); the message
    names the option, the value and what is allowed."""


class UnknownBackendError(UsageError):
    """A backend name that is not registered for its stage; the message lists the known ones."""


class OutputError(GraspViewError):
    """An output location cannot be used (a file where a folder belongs, not writable, inside an
    input it must not touch, held by another run); nothing was written."""


class NonFiniteError(GraspViewError, ValueError):
    """A NaN or infinite number crossed a stage boundary (scores, points, poses, grasps); the
    message names the boundary and the quantity."""


class DegenerateMotionError(GraspViewError, ValueError):
    """Too little or degenerate robot motion to solve for what was asked: a metric scale (no model
    motion, NaN or non-rigid poses) or a hand-eye mount (no rotation, or all about parallel
    axes); the message says which."""


class StageOutputError(GraspViewError):
    """A backend (a model, a planner, a scorer) returned malformed output: the wrong shape or
    count, or NaN / infinite numbers. Not the user's input: a command that meets it ran and
    failed (exit code 1)."""

    exit_code = 1


class GraspPlanningError(GraspViewError):
    """Base class of the grasping stage's errors."""


class GraspInputError(GraspPlanningError, ValueError):
    """A planner input (point cloud, pose) has the wrong shape or non-finite values."""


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


def check_finite(values: object, what: str) -> None:
    """Raise :class:`NonFiniteError` naming ``what`` unless every number in ``values`` is finite.

    ``values``: a number, an array or a nested sequence of numbers (numpy converts it).
    """
    import numpy as np

    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise NonFiniteError(f"{what} is not numeric ({exc})") from exc
    bad = ~np.isfinite(arr)
    if bad.any():
        raise NonFiniteError(
            f"{what} contains {int(bad.sum())} NaN or infinite value(s) of {arr.size}"
        )


def require(module: str, *, feature: str, extra: str, hint: str = "") -> ModuleType:
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(feature, extra, module.split(".")[0], hint) from exc
