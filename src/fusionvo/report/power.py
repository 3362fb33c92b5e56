"""How many seeds a comparison needs, and the report sections on what the study resolves.

The power side: the paired SD's upper confidence bound (chi-square) and the seeds needed for a target
interval half-width (Student t). SciPy gives the quantiles where it is installed; otherwise the
chi-square one comes from the incomplete gamma series and the t one from :func:`stats.t_quantile`.
The sections: the primary comparison with the Holm-adjusted others, the power table, the collapsed
runs with the medians, and what the intervals cover (:func:`study_sections`, called by ``write_report``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist

from fusionvo.report import stats
from fusionvo.report.compare import (
    ALPHA,
    DIFFERENCE_METRICS,
    PRIMARY,
    Collapses,
    Comparison,
    Resolution,
    by_start,
    collapse_table,
    resolve_comparisons,
)
from fusionvo.report.render import _markdown_table, format_interval
from fusionvo.report.stats import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, LEVEL, Median
from fusionvo.report.table import ReportTable

HALF_WIDTH = 1.5  # target 95 % half-width, in points of t_rel (%)
BOUND_LEVEL = 0.80  # one-sided level of the SD's upper bound
MAX_SEEDS = 100_000

COVERAGE = (
    "The intervals and tests cover what changes from seed to seed: the pose-net seed, the data order and, "
    "where the study has several shared depth starts (one per seed block), the start. They do not cover "
    "the dataset's realisation, the CPU kind the jobs ran on, or the code: each is one draw, held fixed.\n"
)


def _gamma_lower(a: float, y: float) -> float:
    """Regularized lower incomplete gamma P(a, y) = Σ_{k≥0} e^{−y}·y^{a+k} / Γ(a+k+1), for y up to a few
    hundred (the terms grow while a + k < y, then fall off)."""
    if y <= 0.0:
        return 0.0
    term = total = math.exp(-y + a * math.log(y) - math.lgamma(a + 1))
    k = 0
    while term > 1e-17 * total or k < y:
        k += 1
        term *= y / (a + k)
        total += term
    return min(1.0, total)


def chi2_quantile(q: float, df: int) -> float:
    """The ``q`` quantile of chi-square with ``df`` degrees of freedom: P(χ² ≤ x) = P(df/2, x/2) = q.

    Example: ``chi2_quantile(0.20, 2)`` = −2·ln 0.8 = 0.4463 (df = 2: P(χ² ≤ x) = 1 − e^{−x/2}).
    """
    if df < 1 or not 0.0 < q < 1.0:
        raise ValueError(f"chi2_quantile: needs df >= 1 and q in (0, 1), got df={df}, q={q}")
    if stats.scipy_stats is not None:
        return float(stats.scipy_stats.chi2.ppf(q, df))
    low, high = 0.0, float(df)
    while _gamma_lower(df / 2, high / 2) < q:
        high *= 2
    for _ in range(200):
        mid = (low + high) / 2
        low, high = (mid, high) if _gamma_lower(df / 2, mid / 2) < q else (low, mid)
        if high - low <= 1e-14 * high:
            break
    return (low + high) / 2


def _t_critical(df: int, level: float) -> float:
    """t_{(1+level)/2, df}."""
    if stats.scipy_stats is not None:
        return float(stats.scipy_stats.t.ppf((1 + level) / 2, df))
    return stats.t_quantile(df, level)


def sd_upper_bound(sd: float, n: int, level: float = BOUND_LEVEL) -> float:
    """One-sided ``level`` upper confidence bound of σ from the sample SD of n values (ddof=1).

    s_up = s·√((n−1) / χ²_{1−level, n−1}), the χ² quantile being the (1 − level) one: (n−1)s²/σ² is
    χ²_{n−1}. Example: ``sd_upper_bound(1.0, 3)`` = √(2 / 0.4463) = 2.117.
    """
    if n < 2:
        raise ValueError(f"sd_upper_bound: needs n >= 2 values, got {n}")
    return sd * math.sqrt((n - 1) / chi2_quantile(1 - level, n - 1))


def seeds_needed(sigma: float, half_width: float = HALF_WIDTH, level: float = LEVEL,
                 max_n: int = MAX_SEEDS) -> int | None:
    """The smallest n ≥ 2 with t_{(1+level)/2, n−1}·σ/√n ≤ half_width; None when above ``max_n``.

    Example: σ = 2.9, h = 1.5 gives 17: 2.1314·2.9/√16 = 1.545 > 1.5, 2.1199·2.9/√17 = 1.491.
    Since t > z_{(1+level)/2}, no n below (z·σ/h)² qualifies: the search starts at ⌊(z·σ/h)²⌋.
    """
    if not half_width > 0.0 or not sigma >= 0.0:
        raise ValueError(f"seeds_needed: needs sigma >= 0 and half_width > 0, got {sigma}, {half_width}")
    if math.isinf(sigma):
        return None
    z = NormalDist().inv_cdf((1 + level) / 2)
    n = max(2, math.floor((z * sigma / half_width) ** 2))
    while n <= max_n:
        if _t_critical(n - 1, level) * sigma / math.sqrt(n) <= half_width:
            return n
        n += 1
    return None


@dataclass(frozen=True)
class PowerRow:
    """One comparison's paired differences on a metric: pairs, mean, SD, its upper bound, seeds needed."""

    label: str
    pairs: int
    mean: float
    sd: float | None
    sd_upper: float | None
    seeds_at_sd: int | None
    seeds_at_upper: int | None


def power_rows(found: Sequence[Comparison], metric: str = PRIMARY[2], half_width: float = HALF_WIDTH,
               level: float = LEVEL, bound_level: float = BOUND_LEVEL) -> list[PowerRow]:
    """:class:`PowerRow` of every comparison that has ``metric`` (SD and seeds None for fewer than 2 pairs)."""
    rows = []
    for comparison in (c for c in found if metric in c.differences):
        interval = comparison.differences[metric].interval
        sd = interval.std
        upper = sd_upper_bound(sd, interval.n, bound_level) if sd is not None else None
        rows.append(PowerRow(comparison.label, interval.n, interval.mean, sd, upper,
                             None if sd is None else seeds_needed(sd, half_width, level),
                             None if upper is None else seeds_needed(upper, half_width, level)))
    return rows


def _p_text(p: float | None) -> str:
    return "—" if p is None else ("< 0.001" if p < 0.001 else f"{p:.3f}")


def _number(value: float | None, decimals: int) -> str:
    return "—" if value is None else ("n/a" if math.isnan(value) else f"{value:.{decimals}f}")


def _seeds(n: int | None, known: bool) -> str:
    return "—" if not known else (str(n) if n is not None else f"> {MAX_SEEDS}")


def _median_text(median: Median, decimals: int) -> str:
    def show(x: float) -> str:
        return "∞" if math.isinf(x) else f"{x:.{decimals}f}"

    if median.n == 1:
        return f"{show(median.median)} (n=1)"
    return f"{show(median.median)} [{show(median.low)}, {show(median.high)}]"


def _multiplicity_part(resolved: Sequence[Resolution], primary: tuple[str, str, str], title: str,
                       decimals: int, protocol: str) -> list[str]:
    rows = [[r.comparison.label, "primary" if r.primary else "other", str(r.difference.interval.n),
             format_interval(r.difference.interval, decimals), _p_text(r.p),
             "—" if r.primary else _p_text(r.p_holm), "yes" if r.resolved else "no"] for r in resolved]
    named = f"{primary[0]} − {primary[1]}"
    declared = (f"primary comparison (declared in advance): {named}, not corrected"
                if any(r.primary for r in resolved) else f"primary comparison {named}: not in this study")
    m = sum(r.p_holm is not None for r in resolved)
    header = ["comparison", "role", "pairs", f"{title} [95 %]", "p", "p (Holm)", f"resolved at {ALPHA:g}"]
    return [f"## Primary comparison and multiplicity ({title}, {protocol})\n", _markdown_table(header, rows),
            f"Two-sided paired t-tests; {declared}; the other comparisons by Holm's step-down adjusted p over "
            f"their m = {m} p-values (family-wise error {ALPHA:g}); resolved: the p that applies < {ALPHA:g}.\n"]


def _start_part(primary: Resolution, metric: str, title: str, decimals: int) -> list[str]:
    """The primary comparison's pairs split by their shared start; nothing with a single start."""
    blocks = by_start(primary.comparison, metric)
    if len(blocks) < 2:
        return []
    rows = [[Path(key).stem.removeprefix("depth_start_"), ", ".join(map(str, d.seeds)), str(d.interval.n),
             format_interval(d.interval, decimals), _number(d.interval.std, decimals)] for key, d in blocks]
    header = ["start", "seeds", "pairs", f"{title} [95 %]", "SD"]
    return [f"### {primary.comparison.label} by start\n", _markdown_table(header, rows),
            "The pooled interval above counts the start as part of a seed's replicate; a start that shifts the "
            "difference shows here as a gap between its rows.\n"]


def _power_part(found: Sequence[Comparison], metric: str, title: str, half_width: float,
                decimals: int, protocol: str) -> list[str]:
    rows = [[r.label, str(r.pairs), _number(r.mean, decimals), _number(r.sd, decimals),
             _number(r.sd_upper, decimals), _seeds(r.seeds_at_sd, r.sd is not None),
             _seeds(r.seeds_at_upper, r.sd_upper is not None)] for r in power_rows(found, metric, half_width)]
    header = ["comparison", "pairs", "mean Δ", "SD", f"SD upper {100 * BOUND_LEVEL:g} %",
              "seeds needed at SD", "seeds needed at the bound"]
    return [f"## Power ({title}, {protocol}, target 95 % half-width {half_width:g})\n", _markdown_table(header, rows),
            f"SD: of the paired differences (ddof=1); its one-sided {100 * BOUND_LEVEL:g} % upper bound "
            f"s·√((n−1)/χ²({1 - BOUND_LEVEL:.2f}, n−1)); seeds needed: the smallest n ≥ 2 with "
            f"t({(1 + LEVEL) / 2:g}, n−1)·σ/√n ≤ {half_width:g}, σ = SD or its bound.\n"]


def _collapse_part(collapses: Sequence[Collapses], metric: str, decimals: int, protocol: str) -> list[str]:
    rows = [[c.label, str(c.jobs), str(c.collapsed), f"{100 * c.rate:.0f} %",
             format_interval(c.mean, decimals), _median_text(c.median, decimals)] for c in collapses]
    header = ["variant", "jobs", "collapsed", "failure rate", "mean [95 % t]", "median [95 % bootstrap]"]
    return [f"## Collapsed runs ({metric}, {protocol})\n", _markdown_table(header, rows),
            f"Collapsed (declared in advance): the job failed, or its {metric} is not finite or ≥ the "
            f"straight-motion baseline's on the same sequences; such runs stay in their rows. Median over every "
            f"job (a collapsed one without a finite value as ∞), percentile bootstrap over seeds "
            f"({BOOTSTRAP_RESAMPLES:,} resamples, RNG seed {BOOTSTRAP_SEED}).\n"]


def study_sections(table: ReportTable, found: Sequence[Comparison], decimals: int = 2,
                   primary: tuple[str, str, str] = PRIMARY, half_width: float = HALF_WIDTH,
                   protocol: str = "test average") -> list[str]:
    """The Markdown parts after the paired differences: the primary comparison and the Holm-adjusted others,
    the power table, the collapsed runs with the medians, and what the intervals cover; ``protocol`` names
    the table they are computed on (the headings say it)."""
    metric = primary[2]
    title = dict(DIFFERENCE_METRICS).get(metric, f"Δ {metric}")
    parts: list[str] = []
    resolved = resolve_comparisons(found, primary)
    if resolved:
        parts += _multiplicity_part(resolved, primary, title, decimals, protocol)
        if resolved[0].primary:
            parts += _start_part(resolved[0], metric, title, decimals)
        parts += _power_part([r.comparison for r in resolved], metric, title, half_width, decimals, protocol)
    collapses = collapse_table(table, metric)
    if collapses:
        parts += _collapse_part(collapses, metric, decimals, protocol)
    return [*parts, "## What the intervals cover\n", COVERAGE]
