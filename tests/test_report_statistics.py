"""The study's uncertainty on hand-made records: t-intervals, paired differences, RPE per condition, the
primary comparison with Holm's adjustment, the bootstrap median and the collapsed runs."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fusionvo.report import (
    build_table,
    collect_runs,
    comparisons,
    condition_table,
    make_report,
    stats,
    t_quantile,
)
from fusionvo.report.compare import by_start, collapse_table, is_collapsed, resolve_comparisons
from fusionvo.report.stats import bootstrap_median, holm, mean_interval, paired_difference, paired_t_p, t_sf

T2 = 4.302652729911275  # t(0.975, df=2)
# test-average t_rel of three seeds per variant: hand-picked so that every case below is exact
T_REL = {"rgb": (10.0, 12.0, 14.0), "mlf": (8.0, 9.0, 13.0), "early": (7.0, 9.0, 11.0),
         "mlf exchange=none": (9.0, 10.0, 14.0), "mlf gt-depth": (7.5, 8.0, 12.5)}
CONDITION_RPE = {"normal": 0.10, "overexposed": 0.40, "low_light": 0.30}  # + 0.01 per seed


@pytest.mark.parametrize(("df", "expected"), [(1, 12.7062047), (2, T2), (3, 3.1824463), (9, 2.2621572),
                                              (29, 2.0452296)])
def test_t_quantile_matches_the_tables(df: int, expected: float) -> None:
    assert t_quantile(df) == pytest.approx(expected, abs=1e-6)


def test_mean_interval_of_three_seeds() -> None:
    interval = mean_interval([10.0, 12.0, 14.0])
    assert (interval.mean, interval.std, interval.n) == (12.0, 2.0, 3)
    half = T2 * 2.0 / math.sqrt(3)
    assert interval.low == pytest.approx(12.0 - half) and interval.high == pytest.approx(12.0 + half)
    single = mean_interval([5.0])
    assert single.std is None and single.low is None and single.contains_zero


def test_paired_difference_pairs_by_seed() -> None:
    rgb = dict(enumerate(T_REL["rgb"]))
    mlf = dict(enumerate(T_REL["mlf"]))  # differences -2, -3, +(-1): mean -2, std 1
    found = paired_difference(mlf, rgb)
    assert found is not None and found.seeds == (0, 1, 2)
    assert found.interval.mean == pytest.approx(-2.0) and found.interval.std == pytest.approx(1.0)
    assert found.interval.high == pytest.approx(-2.0 + T2 / math.sqrt(3))  # 0.484 > 0: not distinguishable
    assert not found.distinguishable
    early = paired_difference(dict(enumerate(T_REL["early"])), rgb)  # -3 for every seed
    assert early.interval.std == 0.0 and early.distinguishable
    # only the seeds both rows ran are paired
    partial = paired_difference({0: 1.0, 1: 2.0, 5: 9.0}, {0: 0.0, 1: 0.5, 2: 7.0})
    assert partial.seeds == (0, 1) and partial.interval.mean == pytest.approx(1.25)
    assert paired_difference({0: 1.0}, {1: 1.0}) is None


def _write_job(root: Path, num: int, variant: str, seed: int) -> None:
    job = root / str(num)
    job.mkdir(parents=True)
    t_rel = T_REL[variant][seed]
    average = {"ate_rmse": 2 * t_rel, "t_rel": t_rel, "r_rel": 1.0, "rpe_trans": 0.2, "rpe_rot": 0.3}
    conditions = {c: {"rpe_trans": v + 0.01 * seed, "rpe_rot": 10 * v, "pairs": 10} for c, v in CONDITION_RPE.items()}
    straight = {c: {"rpe_trans": 0.17, "rpe_rot": 0.5, "pairs": 10} for c in CONDITION_RPE}
    metrics = {"fusion": variant.split()[0], "variant": variant, "seed": seed, "status": "ok", "error": None,
               "test": {"09": average, "average": average},
               "baseline_straight": {"09": average, "average": average},
               "test_conditions": {"09": conditions, "average": conditions},
               "baseline_straight_conditions": {"09": straight, "average": straight},
               "provenance": {"commit": "abcdef0123456789", "dirty": seed == 2,
                              "hardware": {"cpu": "AMD EPYC", "cpu_isa": ["AVX2"], "cpu_count": 2, "precision": "32-true"}},
               "train_seconds": 600.0 + 60 * seed, "data_seconds": 30.0,
               # seed 2 from a start retrained elsewhere (another weights digest)
               "depth_init": f"/m/data/depth_start/fp01/depth_start_{'bbb' if seed == 2 else 'aaa'}.ckpt"}
    (job / "metrics.json").write_text(json.dumps(metrics))


@pytest.fixture()
def three_seed_study(tmp_path: Path) -> Path:
    num = 0
    for variant in T_REL:
        for seed in range(3):
            _write_job(tmp_path / "sweep", num, variant, seed)
            num += 1
    return tmp_path / "sweep"


def test_every_variant_is_compared_with_rgb_mlf_with_its_ablation_an_oracle_with_its_variant(
        three_seed_study: Path) -> None:
    table = build_table(collect_runs(three_seed_study))
    found = {c.label: c for c in comparisons(table)}
    assert set(found) == {"early − rgb", "mlf − rgb", "mlf − mlf exchange=none", "mlf exchange=none − rgb",
                          "mlf gt-depth − rgb", "mlf gt-depth − mlf"}
    ablation = found["mlf − mlf exchange=none"].differences["t_rel"]  # -1, -1, -1
    assert ablation.interval.mean == pytest.approx(-1.0) and ablation.distinguishable
    oracle = found["mlf gt-depth − mlf"].differences["t_rel"]  # -0.5, -1, -0.5
    assert oracle.interval.mean == pytest.approx(-2 / 3) and oracle.interval.std == pytest.approx(math.sqrt(1 / 12))
    assert not oracle.distinguishable  # half-width 4.303 · 0.2887 / √3 = 0.717 > 0.667: holds 0

    assert found["mlf − rgb"].differences["ate_rmse"].interval.mean == pytest.approx(-4.0)
    rgb = next(row for row in table.rows if row.label == "rgb")
    cell = rgb.cells["avg_t_rel"]
    assert (cell.mean, cell.n) == (12.0, 3) and cell.high == pytest.approx(12.0 + T2 * 2 / math.sqrt(3))


def test_seeds_from_different_depth_starts_pool_into_one_row(three_seed_study: Path) -> None:
    """The start is part of a seed's replicate (retrained per machine), not a treatment to split on."""
    for job in three_seed_study.iterdir():
        seed = json.loads((job / "metrics.json").read_text())["seed"]
        (job / ".hydra").mkdir()
        (job / ".hydra" / "overrides.yaml").write_text(
            f"- seed={seed}\n- model.depth_init=/m/depth_start_{'bbb' if seed == 2 else 'aaa'}.ckpt\n")
    rows = [r for r in build_table(collect_runs(three_seed_study)).rows if r.kind == "variant"]
    assert [(r.label, r.n) for r in rows if r.label == "rgb"] == [("rgb", 3)]
    assert all(r.n == 3 for r in rows)


def test_a_seed_whose_runs_started_from_different_depth_starts_is_not_paired(three_seed_study: Path) -> None:
    rgb_seed2 = next(j for j in three_seed_study.iterdir()
                     if (m := json.loads((j / "metrics.json").read_text()))["variant"] == "rgb" and m["seed"] == 2)
    metrics = json.loads((rgb_seed2 / "metrics.json").read_text())
    metrics["depth_init"] = "/m/data/depth_start/fp01/depth_start_ccc.ckpt"  # rgb seed 2 from another start
    (rgb_seed2 / "metrics.json").write_text(json.dumps(metrics))
    found = {c.label: c for c in comparisons(build_table(collect_runs(three_seed_study)))}
    assert found["mlf − rgb"].differences["t_rel"].seeds == (0, 1)
    assert found["mlf − mlf exchange=none"].differences["t_rel"].seeds == (0, 1, 2)


def test_condition_table_averages_seeds_per_condition(three_seed_study: Path) -> None:
    present, rows = condition_table(build_table(collect_runs(three_seed_study)))
    assert present == ["normal", "overexposed", "low_light"]  # repetitive: no pair in these runs
    mlf = next(r for r in rows if r.label == "mlf")
    assert mlf.n == 3
    assert mlf.cells[("rpe_trans", "overexposed")].mean == pytest.approx(0.41)  # 0.40 + 0.01·mean(0, 1, 2)
    assert mlf.cells[("rpe_rot", "low_light")].mean == pytest.approx(3.0)
    assert rows[-1].label == "straight (baseline)" and rows[-1].n is None
    assert rows[-1].cells[("rpe_trans", "normal")].mean == 0.17


def test_report_prints_intervals_differences_conditions_and_commits(three_seed_study: Path) -> None:
    make_report(three_seed_study, plots=False, quiet=True)
    markdown = (three_seed_study / "report.md").read_text()
    half = T2 / math.sqrt(3)
    assert f"| mlf − rgb | 3 | {-4.0:.2f} [{-4 - 2 * half:.2f}, {-4 + 2 * half:.2f}] n.d. |" in markdown
    assert f"| early − rgb | 3 | {-6.0:.2f} [-6.00, -6.00] | {-3.0:.2f} [-3.00, -3.00] |" in markdown
    assert "not distinguishable" in markdown and "t(0.975, n−1)" in markdown
    assert "Commits: abcdef0123 (10 jobs); abcdef0123 (dirty) (5 jobs)." in markdown  # seed 2 dirty
    assert "Machines: AMD EPYC [AVX2], 32-true (15 jobs)." in markdown
    # 5 rows x (630 + 690 + 750 s) = 10,350 s on 2 cores each
    assert ("Cost: 15 jobs trained for 2.88 h, 5.75 CPU-hours (not counted: the held-out tests, 2 depth starts "
            "with no depth_start.json here).") in markdown
    assert ("Depth starts (model.depth_init): .../depth_start/fp01/depth_start_aaa.ckpt (seeds 0, 1); "
            ".../depth_start/fp01/depth_start_bbb.ckpt (seed 2).\n") in markdown
    assert "| mlf | 3 | 0.110 ± 0.010 | 0.410 ± 0.010 | 0.310 ± 0.010 |" in markdown
    import csv

    with open(three_seed_study / "report.csv", newline="") as handle:
        rgb = next(r for r in csv.DictReader(handle) if r["label"] == "rgb")
    assert float(rgb["avg_t_rel_ci_low"]) == pytest.approx(12.0 - 2 * half)


def test_condition_figure_names_the_shaded_sections(tmp_path: Path) -> None:
    from fusionvo.report.figures import plot_condition_errors

    data = tmp_path / "data"
    n = 40
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n) * 1.0
    (data / "poses").mkdir(parents=True)
    np.savetxt(data / "poses" / "10.txt", gt[:, :3].reshape(n, 12))
    labels = ["normal"] * n
    labels[10:15] = ["overexposed"] * 5
    labels[25:30] = ["low_light"] * 5
    sections = [{"kind": "overexposed", "start": 10, "length": 5}, {"kind": "low_light", "start": 25, "length": 5}]
    (data / "sequences" / "10").mkdir(parents=True)
    (data / "sequences" / "10" / "conditions.json").write_text(json.dumps({"sections": sections, "label": labels}))
    sweep = tmp_path / "sweep"
    for num, variant in enumerate(("rgb", "mlf")):
        job = sweep / str(num)
        (job / "trajectories").mkdir(parents=True)
        noisy = gt.copy()
        noisy[:, 0, 3] = 0.05 * (num + 1) * np.sin(np.arange(n))
        np.savetxt(job / "trajectories" / "10.txt", noisy[:, :3].reshape(n, 12))
        (job / "config.yaml").write_text(f"data:\n  root: {data}\nseed: 0\n")
        average = {"ate_rmse": 1.0, "t_rel": 1.0, "r_rel": 1.0, "rpe_trans": 0.1, "rpe_rot": 0.1}
        (job / "metrics.json").write_text(json.dumps({"fusion": variant, "seed": 0, "status": "ok",
                                                       "test": {"10": average, "average": average}}))
    table = build_table(collect_runs(sweep))
    path, caption, warnings = plot_condition_errors(table, tmp_path / "plots")
    assert path == tmp_path / "plots" / "rpe_conditions_10.png" and path.stat().st_size > 10_000
    assert caption.endswith("shaded hard sections (frames): overexposed 10–14, low_light 25–29.")
    assert "rgb, mlf" in caption and not warnings


def test_holm_on_a_worked_example() -> None:
    # sorted 0.005, 0.01, 0.03, 0.04 times m − j + 1 = 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04; running max
    # 0.02, 0.03, 0.06, 0.06; back in the given order:
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.3, 0.8]) == [pytest.approx(0.6), 0.8] and holm([0.6, 0.7]) == [1.0, 1.0]  # capped at 1
    assert holm([0.02]) == [0.02] and holm([]) == []
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        holm([0.1, float("nan")])


def _p_df2(t: float) -> float:
    """Two-sided p of t with 2 degrees of freedom: P(T ≤ t) = ½ + t/(2√(2+t²)), so p = 1 − |t|/√(2+t²)."""
    return 1 - abs(t) / math.sqrt(2 + t * t)


def test_paired_t_p_closed_form_and_edges(monkeypatch: pytest.MonkeyPatch) -> None:
    found = paired_difference(dict(enumerate(T_REL["mlf"])), dict(enumerate(T_REL["rgb"])))  # −2, −3, −1
    assert found.p_value == pytest.approx(_p_df2(-2 * math.sqrt(3)), rel=1e-10)  # 0.0742
    assert (found.p_value < 0.05) == found.distinguishable  # the test and the interval agree
    assert paired_t_p(mean_interval([1.0, 1.0, 1.0])) == 0.0 and paired_t_p(mean_interval([0.0, 0.0])) == 1.0
    assert paired_t_p(mean_interval([1.0])) is None
    monkeypatch.setattr(stats, "scipy_stats", None)  # the pure tail (incomplete beta)
    assert t_sf(2.0, 2) == pytest.approx(0.5 - 1 / math.sqrt(6), rel=1e-12)
    assert t_sf(1.0, 1) == pytest.approx(0.25, rel=1e-12)  # Cauchy: ½ − atan(1)/π
    assert t_sf(2.045229642, 29) == pytest.approx(0.025, rel=1e-8) and t_sf(-1.0, 1) == pytest.approx(0.75)
    assert found.p_value == pytest.approx(_p_df2(-2 * math.sqrt(3)), rel=1e-10)


def test_bootstrap_median_on_a_hand_made_sample() -> None:
    # n = 7: a resample's median is ≤ 1 with probability P(≥ 4 of 7 draws are 1) = 0.010 < 0.025 and ≤ 2 with
    # 0.108 (symmetric above): the 95 % interval is [2, 6]
    found = bootstrap_median([5.0, 1.0, 7.0, 3.0, 2.0, 6.0, 4.0])
    assert (found.median, found.low, found.high, found.n) == (4.0, 2.0, 6.0, 7)
    assert found.low <= found.median <= found.high
    assert bootstrap_median([5.0, 1.0, 7.0, 3.0, 2.0, 6.0, 4.0]) == found  # fixed RNG seed: deterministic
    # n = 4 with a collapsed run (+∞): median (9 + 11)/2; a resample holds ≥ 3 copies of ∞ with p = 0.051 > 0.025
    assert bootstrap_median([7.0, 9.0, 11.0, math.inf]) == stats.Median(10.0, 7.0, math.inf, 4)
    assert bootstrap_median([3.5]) == stats.Median(3.5, 3.5, 3.5, 1)  # degenerate: one value
    with pytest.raises(ValueError, match="without NaN"):
        bootstrap_median([1.0, float("nan")])


def test_primary_comparison_uncorrected_the_others_by_holm(three_seed_study: Path) -> None:
    tested = resolve_comparisons(comparisons(build_table(collect_runs(three_seed_study))))
    assert [(t.comparison.label, t.primary) for t in tested][:2] == [("mlf − rgb", True), ("early − rgb", False)]
    by_label = {t.comparison.label: t for t in tested}
    primary = by_label["mlf − rgb"]
    assert primary.p == pytest.approx(_p_df2(-2 * math.sqrt(3))) and primary.p_holm is None and not primary.resolved
    # the other five: early and the ablation −3 and −1 on every seed (p = 0); the rest t = −√3, −4, and
    # −(8/3)/(s/√3) with s² = 19/12 (differences −2.5, −4, −1.5)
    raw = {"early − rgb": 0.0, "mlf − mlf exchange=none": 0.0, "mlf exchange=none − rgb": _p_df2(math.sqrt(3)),
           "mlf gt-depth − mlf": _p_df2(4.0), "mlf gt-depth − rgb": _p_df2(8 / 3 / math.sqrt(19 / 36))}
    assert {k: by_label[k].p for k in raw} == pytest.approx(raw)
    # sorted 0, 0, 0.057, 0.067, 0.225 times 5, 4, 3, 2, 1, running max
    holm_p = {"early − rgb": 0.0, "mlf − mlf exchange=none": 0.0, "mlf gt-depth − mlf": 3 * _p_df2(4.0),
              "mlf gt-depth − rgb": 3 * _p_df2(4.0), "mlf exchange=none − rgb": _p_df2(math.sqrt(3))}
    assert {k: by_label[k].p_holm for k in holm_p} == pytest.approx(holm_p)
    assert {k for k in raw if by_label[k].resolved} == {"early − rgb", "mlf − mlf exchange=none"}
    # another primary: mlf − rgb joins the family (m = 6) and the ablation is reported uncorrected
    other = resolve_comparisons(comparisons(build_table(collect_runs(three_seed_study))),
                               primary=("mlf", "mlf exchange=none", "t_rel"))
    assert other[0].comparison.label == "mlf − mlf exchange=none" and other[0].primary
    assert sum(t.p_holm is not None for t in other) == 5 + 1 - 1


def test_the_primary_comparison_splits_by_start(three_seed_study: Path) -> None:
    """mlf − rgb is −2, −3 at seeds 0, 1 (start aaa) and −1 at seed 2 (start bbb)."""
    found = {c.label: c for c in comparisons(build_table(collect_runs(three_seed_study)))}
    blocks = by_start(found["mlf − rgb"], "t_rel")
    assert [(key, d.seeds, d.interval.n) for key, d in blocks] == [
        ("depth_start_aaa.ckpt", (0, 1), 2), ("depth_start_bbb.ckpt", (2,), 1)]
    assert blocks[0][1].interval.mean == pytest.approx(-2.5) and blocks[1][1].interval.mean == pytest.approx(-1.0)
    assert blocks[0][1].interval.std == pytest.approx(math.sqrt(0.5))
    assert by_start(found["mlf − rgb"], "no_such_metric") == []
    make_report(three_seed_study, plots=False, quiet=True)
    markdown = (three_seed_study / "report.md").read_text()
    half = 12.706204736174698 * math.sqrt(0.5) / math.sqrt(2)
    assert "### mlf − rgb by start" in markdown
    assert f"| aaa | 0, 1 | 2 | -2.50 [{-2.5 - half:.2f}, {-2.5 + half:.2f}] | 0.71 |" in markdown
    assert "| bbb | 2 | 1 | -1.00 (n=1) | — |" in markdown


def _collapsing_study(root: Path) -> Path:
    """The three-seed study with straight motion at t_rel 13.5 (rgb and the ablation collapse at seed 2), a
    failed early job (seed 3) and a late variant whose only job failed."""
    for job in root.iterdir():
        metrics = json.loads((job / "metrics.json").read_text())
        for block in metrics["baseline_straight"].values():
            block["t_rel"] = 13.5
        (job / "metrics.json").write_text(json.dumps(metrics))
    for num, (variant, seed) in enumerate((("early", 3), ("late", 0)), start=100):
        (root / str(num)).mkdir()
        (root / str(num) / "metrics.json").write_text(json.dumps(
            {"variant": variant, "fusion": variant, "seed": seed, "status": "failed", "error": "NaN loss\nTraceback"}))
    return root


def test_collapsed_runs_stay_in_their_rows(three_seed_study: Path) -> None:
    table = build_table(collect_runs(_collapsing_study(three_seed_study)))
    found = {c.label: c for c in collapse_table(table)}
    assert {k: (c.jobs, c.collapsed) for k, c in found.items()} == {
        "rgb": (3, 1), "early": (4, 1), "mlf": (3, 0), "mlf exchange=none": (3, 1), "mlf gt-depth": (3, 0),
        "late": (1, 1)}
    assert found["early"].rate == 0.25 and found["early"].mean.mean == pytest.approx(9.0)  # mean: its 3 runs
    assert found["early"].median == stats.Median(10.0, 7.0, math.inf, 4)  # the failed job as +∞
    assert found["rgb"].median.median == 12.0 and found["rgb"].mean.mean == 12.0  # 14 ≥ 13.5 stays in
    assert found["late"].mean is None and found["late"].median == stats.Median(math.inf, math.inf, math.inf, 1)
    run = table.rows[0].runs[0]
    assert not is_collapsed(run, 13.5) and is_collapsed(run, run.test["average"]["t_rel"])  # ≥ the bar
    assert not is_collapsed(run, None)
    nan_run = replace(run, test={"average": {"t_rel": float("nan")}})
    assert is_collapsed(nan_run, None) and is_collapsed(replace(run, status="failed", test={}), 13.5)


def test_report_states_the_primary_the_power_the_collapses_and_the_coverage(three_seed_study: Path) -> None:
    make_report(_collapsing_study(three_seed_study), plots=False, quiet=True)
    markdown = (three_seed_study / "report.md").read_text()
    half = T2 / math.sqrt(3)
    assert "## Primary comparison and multiplicity (Δ t_rel (%), test average)" in markdown
    assert (f"| mlf − rgb | primary | 3 | -2.00 [{-2 - half:.2f}, {-2 + half:.2f}] | "
            f"{_p_df2(2 * math.sqrt(3)):.3f} | — | no |") in markdown
    assert f"| mlf gt-depth − mlf | other | 3 | -0.67 [-1.38, 0.05] | 0.057 | {3 * _p_df2(4.0):.3f} | no |" in markdown
    assert "| early − rgb | other | 3 | -3.00 [-3.00, -3.00] | < 0.001 | < 0.001 | yes |" in markdown
    assert "Holm's step-down adjusted p over their m = 5 p-values" in markdown
    assert "## Power (Δ t_rel (%), test average, target 95 % half-width 1.5)" in markdown
    assert "| mlf − rgb | 3 | -2.00 | 1.00 | 2.12 | 5 | 11 |" in markdown
    assert "| early | 4 | 1 | 25 % | 9.00 [4.03, 13.97] | 10.00 [7.00, ∞] |" in markdown
    assert "| late | 1 | 1 | 100 % | — | ∞ (n=1) |" in markdown
    assert "## What the intervals cover" in markdown and "do not cover" in markdown
    assert markdown.index("## Paired differences") < markdown.index("## Primary comparison") \
        < markdown.index("## RPE by camera condition")


def test_the_cost_line_counts_only_the_jobs_that_record_their_time(three_seed_study: Path) -> None:
    from fusionvo.report.sources import cost_line

    job = three_seed_study / "0"  # rgb seed 0: 630 s
    metrics = json.loads((job / "metrics.json").read_text())
    del metrics["train_seconds"], metrics["data_seconds"]
    (job / "metrics.json").write_text(json.dumps(metrics))
    table = build_table(collect_runs(three_seed_study))
    # 10,350 s less the 630 s of job 0, on 2 cores each
    assert cost_line(table) == ("Cost: 14 jobs trained for 2.70 h, 5.40 CPU-hours (not counted: the held-out "
                                "tests, 2 depth starts with no depth_start.json here).\n")
    for run in (run for row in table.rows for run in row.runs):
        run.cost = None
    assert cost_line(table) == "Cost: not recorded (no job records its train_seconds).\n"


def test_the_cost_line_adds_the_starts_and_scales_a_resumed_run_to_all_its_steps(three_seed_study: Path,
                                                                                 tmp_path: Path) -> None:
    from fusionvo.report.sources import START_RECORD, cost_line
    from fusionvo.study.start import RECORD_NAME

    assert START_RECORD == RECORD_NAME
    cache = tmp_path / "cache" / "fp01"  # start aaa's cache; start bbb (seed 2) has none here
    cache.mkdir(parents=True)
    # 1,800 s for steps 1,000-3,000 of 3,000: 2,700 s in all
    (cache / START_RECORD).write_text(json.dumps({"train_seconds": 1800.0, "resumed_from_step": 1000,
                                                  "config": {"trainer": {"max_steps": 3000}}}))
    for job in three_seed_study.iterdir():
        metrics = json.loads((job / "metrics.json").read_text())
        if metrics["seed"] != 2:
            metrics["depth_init"] = str(cache / "depth_start_aaa.ckpt")
        if job.name == "0":  # rgb seed 0: 600 s for steps 350-700, + 30 s of data: 1,230 s
            metrics.update(resumed_from_step=350, train_steps=700)
        (job / "metrics.json").write_text(json.dumps(metrics))
    table = build_table(collect_runs(three_seed_study))
    # jobs 10,350 + 600 s; the start 2,700 s; 2 cores each
    assert cost_line(table) == ("Cost: 15 jobs trained for 3.04 h, 6.08 CPU-hours; 1 depth start for 0.75 h, "
                                "1.50 CPU-hours; in all 3.79 h, 7.58 CPU-hours (not counted: the held-out tests, "
                                "1 depth start with no depth_start.json here). 2 runs resumed part-way count their "
                                "time before the resume at the rate after it.\n")
