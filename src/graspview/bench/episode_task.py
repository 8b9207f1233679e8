"""The runner's unit of work: one episode (or clearing run) to schedule, and its paired seed.

The episode protocols (:mod:`graspview.bench.protocols`), the clear protocol
(:mod:`graspview.bench.clear`) and the runner (:mod:`graspview.bench.runner`) all speak in
:class:`EpisodeTask`; it has a room of its own so that none of them imports another for it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from graspview.demo import DemoConfig

if TYPE_CHECKING:
    from graspview.clear import ClearOptions


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: the unit the runner schedules, keyed for resumption."""

    key: str
    protocol: str
    cell_id: str
    factors: dict[str, Any]
    trial: int
    seed: int
    options: DemoConfig | ClearOptions  # ClearOptions: a clearing run (the clear protocol)
    extra: dict[str, Any] = field(default_factory=dict)  # what varied by trial (target, level)


def derive_seed(base_seed: int, protocol: str, scene: dict[str, Any], trial: int) -> int:
    """A stable 31-bit seed from the base seed, protocol, scene factors and trial (no hash())."""
    text = f"{base_seed}|{protocol}|" + "|".join(f"{k}={scene[k]}" for k in sorted(scene))
    text += f"|trial={trial}"
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "big") & 0x7FFFFFFF
