"""Seeds needed for a target interval half-width and the paired SD's chi-square upper bound, by hand."""

from __future__ import annotations

import math

import pytest

from fusionvo.report import power, stats
from fusionvo.report.compare import Comparison
from fusionvo.report.power import chi2_quantile, power_rows, sd_upper_bound, seeds_needed
from fusionvo.report.stats import paired_difference
from fusionvo.report.table import Row

CHI2_020_2 = -2 * math.log(0.8)  # df = 2: P(χ² ≤ x) = 1 − e^{−x/2}, so the 20th percentile is −2 ln 0.8 = 0.4463


@pytest.fixture(params=["scipy", "pure"])
def quantiles(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Each case with SciPy's quantiles and with the pure-Python ones."""
    if request.param == "scipy":
        pytest.importorskip("scipy")
    else:
        monkeypatch.setattr(stats, "scipy_stats", None)
    return request.param


def test_seeds_needed_reproduces_the_hand_computed_sample_size(quantiles: str) -> None:
    # σ = 2.9, h = 1.5: t(0.975, 15)·2.9/√16 = 2.1314·2.9/4 = 1.545 > 1.5; t(0.975, 16)·2.9/√17 = 1.491 ≤ 1.5
    assert 2.1314 * 2.9 / math.sqrt(16) > 1.5 >= 2.1199 * 2.9 / math.sqrt(17)
    assert seeds_needed(2.9, 1.5) == 17
    # σ = 1: 3.1824/2 = 1.591 > 1.5 at n = 4; 2.7764/√5 = 1.242 at n = 5
    assert seeds_needed(1.0, 1.5) == 5
    assert seeds_needed(0.0, 1.5) == 2  # no spread: the smallest n with an interval at all
    assert seeds_needed(1.0, 1.5, level=0.99) == 7  # t(0.995, 5)/√6 = 4.0321/√6 = 1.646; 3.7074/√7 = 1.401


def test_seeds_needed_limits_and_bad_inputs() -> None:
    assert seeds_needed(50.0, 0.1, max_n=1000) is None  # needs ~(1.96·500)² ≈ 960,000
    assert seeds_needed(math.inf, 1.5) is None
    with pytest.raises(ValueError, match="half_width > 0"):
        seeds_needed(1.0, 0.0)
    with pytest.raises(ValueError, match="sigma >= 0"):
        seeds_needed(float("nan"), 1.5)


def test_chi2_quantile_and_the_sd_upper_bound(quantiles: str) -> None:
    assert chi2_quantile(0.20, 2) == pytest.approx(CHI2_020_2, rel=1e-10)
    assert chi2_quantile(0.20, 2) == pytest.approx(0.4463, abs=1e-4)
    assert chi2_quantile(0.20, 1) == pytest.approx(0.06418475, rel=1e-6)  # tables: 0.0642
    assert chi2_quantile(0.20, 9) == pytest.approx(5.380053, rel=1e-6)  # tables: 5.380
    # n = 3 values (n − 1 = 2): s_up = s·√(2/0.4463) = 2.117·s
    assert sd_upper_bound(1.0, 3) == pytest.approx(math.sqrt(2 / CHI2_020_2), rel=1e-10)
    assert sd_upper_bound(2.5, 3) == pytest.approx(2.117 * 2.5, rel=1e-3)
    assert sd_upper_bound(1.0, 10, level=0.80) == pytest.approx(math.sqrt(9 / 5.380053), rel=1e-6)
    with pytest.raises(ValueError, match="n >= 2"):
        sd_upper_bound(1.0, 1)
    with pytest.raises(ValueError, match="q in"):
        chi2_quantile(1.0, 2)


def test_the_pure_quantiles_match_scipy(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("scipy")
    cases = [(q, df) for q in (0.01, 0.2, 0.5, 0.975) for df in (1, 2, 3, 7, 30)]
    with_scipy = [chi2_quantile(q, df) for q, df in cases]
    t_scipy = [power._t_critical(df, 0.95) for df in (1, 2, 5, 20)]
    monkeypatch.setattr(stats, "scipy_stats", None)
    assert [chi2_quantile(q, df) for q, df in cases] == pytest.approx(with_scipy, rel=1e-9)
    assert [power._t_critical(df, 0.95) for df in (1, 2, 5, 20)] == pytest.approx(t_scipy, abs=1e-7)


def _row(label: str) -> Row:
    return Row(label=label, kind="variant", fusion=label, params={}, runs=[], status="ok")


def test_power_rows_of_paired_differences() -> None:
    rgb = {0: 10.0, 1: 12.0, 2: 14.0}
    mlf = {0: 8.0, 1: 9.0, 2: 13.0}  # differences −2, −3, −1: mean −2, SD 1
    found = [Comparison(_row("mlf"), _row("rgb"), {"t_rel": paired_difference(mlf, rgb)}),
             Comparison(_row("late"), _row("rgb"), {"t_rel": paired_difference({0: 9.0}, rgb)}),
             Comparison(_row("early"), _row("rgb"), {"ate_rmse": paired_difference(mlf, rgb)})]
    rows = power_rows(found, "t_rel", half_width=1.5)
    assert [r.label for r in rows] == ["mlf − rgb", "late − rgb"]  # early has no t_rel difference
    first = rows[0]
    assert (first.pairs, first.mean, first.sd) == (3, pytest.approx(-2.0), pytest.approx(1.0))
    assert first.sd_upper == pytest.approx(math.sqrt(2 / CHI2_020_2))
    # at 2.117: t(0.975, 9)/√10 = 0.7154 > 1.5/2.117 = 0.7086 ≥ t(0.975, 10)/√11 = 0.6718
    assert (first.seeds_at_sd, first.seeds_at_upper) == (5, 11)
    single = rows[1]  # one pair: no SD, nothing to plan from
    assert (single.pairs, single.sd, single.sd_upper, single.seeds_at_sd) == (1, None, None, None)
