"""The benchmark's statistics: Wilson intervals of success rates, Newcombe's interval of a
paired difference, and NaN-free JSON.

The episode protocols' report (:mod:`graspview.bench.report`) and the clear protocol
(:mod:`graspview.bench.clear`) both use them; a room of their own lets the two read the same
statistics without importing each other.
"""

from __future__ import annotations

import math
from typing import Any

Z95 = 1.959963984540054  # two-sided 95 % standard-normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (``(0, 1)`` when ``n == 0``)."""
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # In exact arithmetic s = 0 gives lo = 0 and s = n gives hi = 1; rounding must not move them
    # (nor put the estimate outside its interval).
    lo = 0.0 if successes == 0 else min(p, max(0.0, centre - half))
    hi = 1.0 if successes == n else max(p, min(1.0, centre + half))
    return (lo, hi)


def paired_difference_interval(
    both: int, only_first: int, only_second: int, neither: int, z: float = Z95
) -> tuple[float, float, float]:
    """Difference of two paired success proportions ``p1 - p2`` and its 95 % interval.

    Counts of pairs: both succeeded, only the first, only the second, neither. Newcombe's method 10
    (Newcombe 1998, "Improved confidence intervals for the difference between binomial proportions
    based on paired data", Stat. Med. 17: Wilson intervals of each margin combined with the
    observed correlation), recommended by Fagerland, Lydersen and Laake (2014).
    """
    counts = (both, only_first, only_second, neither)
    if min(counts) < 0:
        raise ValueError(f"pair counts must be >= 0, got {counts}")
    n = sum(counts)
    if n == 0:
        return (math.nan, -1.0, 1.0)
    a, b, c, d = counts
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson_interval(a + b, n, z)
    l2, u2 = wilson_interval(a + c, n, z)
    den = (a + b) * (c + d) * (a + c) * (b + d)
    phi = (a * d - b * c) / math.sqrt(den) if den > 0 else 0.0
    diff = p1 - p2
    lower = diff - math.sqrt(
        max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2)
    )
    upper = diff + math.sqrt(
        max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2)
    )
    return (diff, max(-1.0, lower), min(1.0, upper))


def finite_json(value: Any) -> Any:
    """NaN -> None so the JSON is standard."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_json(v) for v in value]
    return value
