"""Intervals over seeds: the t-based confidence interval of a mean and of a paired difference.

Pure Python (no SciPy): the Student-t quantile comes from integrating the density (Simpson's rule)
and bisecting its distribution function, exact to ~1e-9 for the few degrees of freedom a study has.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

LEVEL = 0.95


def _t_cdf(x: float, df: int, intervals: int = 4000) -> float:
    """P(T <= x) for Student's t with ``df`` degrees of freedom, x >= 0."""
    log_norm = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)

    def density(t: float) -> float:
        return math.exp(log_norm - (df + 1) / 2 * math.log1p(t * t / df))

    h = x / intervals
    total = density(0.0) + density(x)
    total += sum((4 if i % 2 else 2) * density(i * h) for i in range(1, intervals))
    return 0.5 + total * h / 3


@functools.cache  # ~0.3 s a call (Simpson in a bisection); a report asks for the same few df hundreds of times
def t_quantile(df: int, level: float = LEVEL) -> float:
    """The two-sided critical value ``t_{(1+level)/2, df}`` (12.706 for df=1, 4.303 for df=2 at 95 %)."""
    if df < 1:
        raise ValueError(f"t_quantile: df must be >= 1, got {df}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"t_quantile: level must be in (0, 1), got {level}")
    target = (1 + level) / 2
    low, high = 0.0, 1.0
    while _t_cdf(high, df) < target:
        high *= 2
    for _ in range(60):
        mid = (low + high) / 2
        low, high = (mid, high) if _t_cdf(mid, df) < target else (low, mid)
    return (low + high) / 2


@dataclass(frozen=True)
class Interval:
    """Mean of ``n`` values with their sample std (ddof=1) and t-based interval (None when n < 2)."""

    mean: float
    std: float | None
    n: int
    low: float | None
    high: float | None

    @property
    def contains_zero(self) -> bool:
        """True when the interval holds 0, or is undefined (n < 2): the sign is not resolved."""
        return self.low is None or self.high is None or self.low <= 0.0 <= self.high


def mean_interval(values: Sequence[float], level: float = LEVEL) -> Interval:
    """Mean, std and ``level`` confidence interval ``mean ± t·std/√n`` of ``values``."""
    finite = [float(v) for v in values]
    if not finite:
        raise ValueError("mean_interval: no values")
    n = len(finite)
    mean = math.fsum(finite) / n
    if n < 2 or not all(math.isfinite(v) for v in finite):
        return Interval(mean=mean, std=None, n=n, low=None, high=None)
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in finite) / (n - 1))
    half = t_quantile(n - 1, level) * std / math.sqrt(n)
    return Interval(mean=mean, std=std, n=n, low=mean - half, high=mean + half)


@dataclass(frozen=True)
class PairedDifference:
    """``variant − reference`` over the seeds both ran: its interval and the seeds behind it."""

    interval: Interval
    seeds: tuple[int, ...]

    @property
    def distinguishable(self) -> bool:
        """The interval excludes 0 (with n >= 2)."""
        return not self.interval.contains_zero


def paired_difference(variant: Mapping[int, float], reference: Mapping[int, float],
                      level: float = LEVEL) -> PairedDifference | None:
    """Per-seed differences ``variant[s] − reference[s]`` and their interval; None without a common seed.

    Same seed = same data order and same initialisation of the shared parts, so the pairing removes
    what the seed changes in both (a paired t-interval).
    """
    seeds = tuple(sorted(set(variant) & set(reference)))
    if not seeds:
        return None
    return PairedDifference(mean_interval([variant[s] - reference[s] for s in seeds], level), seeds)
