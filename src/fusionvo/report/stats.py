"""Intervals over seeds: the t-based confidence interval of a mean and of a paired difference, the
paired t-test's p-value, Holm's adjustment of a family of p-values and a bootstrap interval of a median.

The interval's Student-t quantile is pure Python: integrating the density (Simpson's rule) and
bisecting its distribution function, exact to ~1e-9 for the few degrees of freedom a study has.
The p-value's tail probability comes from SciPy where it is installed (the sweep/dev extras) and
otherwise from the regularized incomplete beta function (its continued fraction).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

try:  # SciPy's distribution functions where installed; the pure-Python ones below otherwise
    from scipy import stats as scipy_stats
except ImportError:  # pragma: no cover - the core install has no SciPy
    scipy_stats = None

LEVEL = 0.95
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0  # fixed: the same study gives the same report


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


def _beta_fraction(a: float, b: float, x: float) -> float:
    """The continued fraction of I_x(a, b), terms d_2m = m(b−m)x / ((a+2m−1)(a+2m)) and
    d_2m+1 = −(a+m)(a+b+m)x / ((a+2m)(a+2m+1)), evaluated by the modified Lentz method."""
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    value = d
    for m in range(1, 500):
        for term in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                     -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + term * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + term / c
            c = c if abs(c) > tiny else tiny
            value *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return value


def _incomplete_beta(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta I_x(a, b); the fraction converges for x < (a+1)/(a+b+2), else 1 − I_{1−x}(b, a)."""
    if x <= 0.0 or x >= 1.0:
        return 0.0 if x <= 0.0 else 1.0
    if x > (a + 1) / (a + b + 2):
        return 1.0 - _incomplete_beta(b, a, 1.0 - x)
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    return math.exp(log_front) * _beta_fraction(a, b, x) / a


def t_sf(t: float, df: int) -> float:
    """P(T > t) for Student's t with ``df`` degrees of freedom: ½·I_{df/(df+t²)}(df/2, ½) for t ≥ 0.

    Example: ``t_sf(2.0, 2)`` = ½ − 2/(2·√6) = 0.0918 (df = 2: P(T ≤ t) = ½ + t/(2·√(2+t²))).
    """
    if scipy_stats is not None:
        return float(scipy_stats.t.sf(t, df))
    if t < 0:
        return 1.0 - t_sf(-t, df)
    return 0.0 if math.isinf(t) else 0.5 * _incomplete_beta(df / 2, 0.5, df / (df + t * t))


def paired_t_p(interval: Interval) -> float | None:
    """Two-sided p of the t-test of mean 0: t = mean / (s/√n), p = 2·P(T_{n−1} > |t|); None for n < 2.

    Example: differences −2, −3, −1 give t = −2√3, p = 1 − |t|/√(2+t²) = 0.0742 (df = 2).
    With s = 0 the sign is certain: p = 0, or 1 when every difference is 0.
    """
    if interval.std is None or interval.n < 2 or not math.isfinite(interval.mean):
        return None
    if interval.std == 0.0:
        return 1.0 if interval.mean == 0.0 else 0.0
    t = interval.mean / (interval.std / math.sqrt(interval.n))
    return min(1.0, 2.0 * t_sf(abs(t), interval.n - 1))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment, in the order given.

    With p_(1) ≤ … ≤ p_(m) sorted, the adjusted p_(i) = max_{j ≤ i} min(1, (m − j + 1)·p_(j)); a hypothesis
    is rejected at family-wise error α when its adjusted p is below α.
    Example: ``holm([0.01, 0.04, 0.03, 0.005])`` = [0.03, 0.06, 0.06, 0.02]
    (sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04; running max 0.02, 0.03, 0.06, 0.06).
    """
    if any(not 0.0 <= p <= 1.0 for p in p_values):  # also NaN
        raise ValueError(f"holm: p-values must lie in [0, 1], got {list(p_values)}")
    m = len(p_values)
    adjusted = [0.0] * m
    running = 0.0
    for j, i in enumerate(sorted(range(m), key=lambda k: p_values[k])):  # j = rank − 1
        running = max(running, min(1.0, (m - j) * p_values[i]))
        adjusted[i] = running
    return adjusted


@dataclass(frozen=True)
class Median:
    """Median of ``n`` values and its percentile-bootstrap interval (``low == high == median`` for n = 1)."""

    median: float
    low: float
    high: float
    n: int


def bootstrap_median(values: Sequence[float], level: float = LEVEL, resamples: int = BOOTSTRAP_RESAMPLES,
                     seed: int = BOOTSTRAP_SEED) -> Median:
    """The median and its percentile bootstrap interval over ``values`` (+∞ allowed: a worst-possible value).

    Draws ``resamples`` samples of n with replacement (NumPy's generator, seeded: deterministic), takes
    each one's median and returns the empirical (1−level)/2 and (1+level)/2 quantiles (order statistics
    ⌈q·B⌉ of the B sorted medians). Example: ``bootstrap_median([1, 2, 3, 4, 5, 6, 7])`` =
    Median(4, 2, 6, 7): a resample's median is ≤ 1 with probability 0.010 < 0.025, ≤ 2 with 0.108.
    """
    x = np.asarray(values, dtype=float)
    if x.size == 0 or np.isnan(x).any():
        raise ValueError(f"bootstrap_median: needs values without NaN, got {list(values)}")
    median = float(np.median(x))
    if x.size == 1:
        return Median(median, median, median, 1)
    rng = np.random.default_rng(seed)
    medians = np.sort(np.median(x[rng.integers(0, x.size, size=(resamples, x.size))], axis=1))

    def order_statistic(q: float) -> float:
        return float(medians[max(math.ceil(q * resamples - 1e-9), 1) - 1])

    return Median(median, order_statistic((1 - level) / 2), order_statistic((1 + level) / 2), int(x.size))


@dataclass(frozen=True)
class PairedDifference:
    """``variant − reference`` over the seeds both ran: its interval and the seeds behind it."""

    interval: Interval
    seeds: tuple[int, ...]

    @property
    def distinguishable(self) -> bool:
        """The interval excludes 0 (with n >= 2)."""
        return not self.interval.contains_zero

    @property
    def p_value(self) -> float | None:
        """The paired t-test's two-sided p (:func:`paired_t_p`); below 1 − level exactly when distinguishable."""
        return paired_t_p(self.interval)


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
