"""fusionvo.report on fake multirun folders built here (known numbers), and on a real tiny sweep."""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import DATA
from fusionvo.report import (
    BASELINE_LABEL,
    PAPER_ORDER,
    _positional_to_override,
    build_table,
    collect_runs,
    make_report,
    to_markdown,
)

PAPER_TABLE = json.loads((DATA / "paper" / "tables.json").read_text())["fusion_variants_seq09_seq10"]
# The paper's row names for our fusion registry names.
PAPER_ROW = {"rgb": "rgb", "depth": "depth", "early": "early", "late": "late", "middle": "middle",
             "mlf": "multi_layer"}
SEQS = ("09", "10")
METRIC_OF = {"rmse": "ate_rmse", "t_rel": "t_rel", "r_rel": "r_rel"}
BASELINE = {"09": {"ate_rmse": 40.0, "t_rel": 30.0, "r_rel": 9.0},
            "10": {"ate_rmse": 20.0, "t_rel": 25.0, "r_rel": 8.0},
            "average": {"ate_rmse": 30.0, "t_rel": 27.5, "r_rel": 8.5}}


def paper_means(fusion: str) -> dict[str, dict[str, float]]:
    """The paper's numbers for a variant as a metrics.json 'test' block: {"09": {"ate_rmse": ..}, ...}."""
    block: dict[str, dict[str, float]] = {}
    for column, value in zip(PAPER_TABLE["columns"], PAPER_TABLE[PAPER_ROW[fusion]]):
        seq, metric = column.split("_", 1)
        block.setdefault("average" if seq == "avg" else seq, {})[METRIC_OF[metric]] = value
    return block


def spread(fusion: str) -> float:
    """Per-variant seed offset: seed 0 gets mean - d, seed 1 mean + d (so std = d·√2)."""
    return 0.1 * (PAPER_ORDER.index(fusion) + 1)


def circle_trajectory(n: int, radius: float, scale: float = 1.0, arc: float = np.pi / 2) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses driving along a circular arc in the x–z plane."""
    angles = np.linspace(0.0, arc, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = scale * radius * (1 - np.cos(angles))
    poses[:, 2, 3] = scale * radius * np.sin(angles)
    for i, a in enumerate(angles):
        c, s = np.cos(a), np.sin(a)
        poses[i, :3, :3] = [[c, 0, -s], [0, 1, 0], [s, 0, c]]
    return poses


def save_poses(path: Path, poses: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, poses[:, :3, :].reshape(len(poses), 12), fmt="%.9e")


def make_job(root: Path, num: int, fusion: str, seed: int, data_root: Path, *, test=None, status="ok",
             error=None, write_metrics=True, extra_overrides=()) -> Path:
    job = root / str(num)
    (job / ".hydra").mkdir(parents=True)
    config = {"seed": seed, "fusion": {"name": fusion}, "data": {"root": str(data_root)},
              "paths": {"out": "${hydra:runtime.output_dir}"}}  # an interpolation that cannot resolve offline
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    overrides = [f"fusion={fusion}", f"seed={seed}", *extra_overrides]
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if write_metrics:
        metrics = {"fusion": fusion, "seed": seed, "experiment": "fusion_study", "status": status,
                   "error": error, "test": test or {}, "baseline_straight": BASELINE if status == "ok" else {},
                   "best_val": {"average": {}, "epoch": 0, "step": 0}, "train_seconds": 1.0}
        (job / "metrics.json").write_text(json.dumps(metrics))
    if status == "ok" and write_metrics:
        for k, seq in enumerate(SEQS):
            # Each variant drives a slightly different arc than the ground truth, at an arbitrary scale.
            arc = np.pi / 2 * (1 + 0.1 * PAPER_ORDER.index(fusion))
            save_poses(job / "trajectories" / f"{seq}.txt", circle_trajectory(30, 50.0 + 10 * k, 0.3, arc))
    return job


@pytest.fixture()
def study_dir(tmp_path: Path) -> Path:
    """6 variants × 2 seeds (means = the paper's table), one failed job, one killed job."""
    data_root = tmp_path / "data"
    for k, seq in enumerate(SEQS):
        save_poses(data_root / "poses" / f"{seq}.txt", circle_trajectory(30, radius=50.0 + 10 * k))
    sweep = tmp_path / "multirun"
    num = 0
    for fusion in PAPER_ORDER:
        d = spread(fusion)
        for seed, sign in ((0, -1.0), (1, 1.0)):
            test = {seq: {m: v + sign * d for m, v in vals.items()} | {"rpe_trans": 0.1, "rpe_rot": 0.2}
                    for seq, vals in paper_means(fusion).items()}
            make_job(sweep, num, fusion, seed, data_root, test=test)
            num += 1
    make_job(sweep, num, "mlf", 2, data_root, status="failed",
             error="RuntimeError: loss became NaN at step 12\nTraceback (most recent call last):\n  ...")
    make_job(sweep, num + 1, "late", 2, data_root, write_metrics=False)
    (sweep / "multirun.yaml").write_text("hydra: {}\n")  # Hydra writes this; it is not a job
    return sweep


def test_collect_runs_reads_every_job_in_numeric_order(study_dir: Path) -> None:
    runs = collect_runs(study_dir)
    assert [r.job for r in runs] == [str(i) for i in range(14)]
    assert [r.status for r in runs].count("ok") == 12
    failed, missing = runs[12], runs[13]
    assert (failed.status, failed.fusion, failed.seed) == ("failed", "mlf", 2)
    assert failed.error == "RuntimeError: loss became NaN at step 12"
    assert (missing.status, missing.fusion, missing.seed) == ("missing", "late", 2)
    assert "metrics.json not found" in missing.error


def test_table_means_stds_and_order(study_dir: Path) -> None:
    table = build_table(collect_runs(study_dir))
    assert table.sequences == ["09", "10"]
    variants = [row for row in table.rows if row.kind == "variant"]
    assert [row.fusion for row in variants] == list(PAPER_ORDER)
    for row in variants:
        assert row.n == 2 and sorted(row.seeds) == [0, 1]
        expected = paper_means(row.fusion)
        for seq, key in (("09", "09"), ("10", "10"), ("average", "avg")):
            for metric in ("ate_rmse", "t_rel", "r_rel"):
                cell = row.cells[f"{key}_{metric}"]
                assert cell.mean == pytest.approx(expected[seq][metric], abs=1e-12)
                # two values m ± d: sample std (ddof=1) is d·√2
                assert cell.std == pytest.approx(spread(row.fusion) * math.sqrt(2), abs=1e-12)
    baseline = [row for row in table.rows if row.kind == "baseline"]
    assert len(baseline) == 1 and baseline[0].label == BASELINE_LABEL
    assert baseline[0].cells["10_t_rel"].mean == 25.0 and baseline[0].cells["10_t_rel"].std is None
    failed = [row for row in table.rows if row.kind == "failed"]
    assert [row.status for row in failed] == [
        "failed: RuntimeError: loss became NaN at step 12",
        "missing: metrics.json not found (job killed or still running?)",
    ]
    assert failed[0].label == "mlf (seed=2) [job 12]" and failed[1].label == "late (seed=2) [job 13]"


def test_best_cells_match_paper_bold(study_dir: Path) -> None:
    table = build_table(collect_runs(study_dir))
    rows = table.rows
    for j, column in enumerate(PAPER_TABLE["columns"]):
        values = {f: PAPER_TABLE[PAPER_ROW[f]][j] for f in PAPER_ORDER}
        lowest = min(values.values())
        expected = {f for f, v in values.items() if v == lowest}
        seq, metric = column.split("_", 1)
        key = f"{seq}_{METRIC_OF[metric]}"
        assert {rows[i].fusion for i in table.best[key]} == expected, key
    # the paper's own bold cells: depth on 10 RMSE, middle on 09 r_rel, mlf elsewhere
    assert {rows[i].fusion for i in table.best["10_ate_rmse"]} == {"depth"}
    assert {rows[i].fusion for i in table.best["09_r_rel"]} == {"middle"}
    markdown = to_markdown(table)
    depth_line = next(line for line in markdown.splitlines() if line.startswith("| depth |"))
    assert "**6.04 ± 0.28**" in depth_line  # d = 0.2 for depth -> std 0.2828
    mlf_line = next(line for line in markdown.splitlines() if line.startswith("| mlf |"))
    # bold in 7 of the paper's 9 columns, and in both average RPE columns (every job ties there)
    assert mlf_line.count("**") == 2 * (7 + 2)
    assert "**8.61 ± 0.85**" in mlf_line
    assert "| straight (baseline) | — | 40.00 |" in markdown
    assert "| mlf (seed=2) [job 12] | 0 | — |" in markdown


def test_report_files_csv_round_trip_and_plots(study_dir: Path) -> None:
    result = make_report(study_dir, quiet=True)
    table = result["table"]
    with open(study_dir / "report.csv", newline="") as handle:
        records = list(csv.DictReader(handle))
    assert [r["label"] for r in records] == [row.label for row in table.rows]
    for record, row in zip(records, table.rows):
        assert int(record["n"]) == row.n and record["kind"] == row.kind
        for key, cell in row.cells.items():
            assert float(record[key]) == cell.mean
            assert (record[f"{key}_std"] == "") == (cell.std is None)
            if cell.std is not None:
                assert float(record[f"{key}_std"]) == cell.std
    assert records[5]["seeds"] == "0;1" and float(records[5]["avg_t_rel"]) == pytest.approx(4.39)
    assert records[-2]["status"].startswith("failed: RuntimeError") and records[-2]["09_ate_rmse"] == ""
    markdown = (study_dir / "report.md").read_text()
    assert "| rgb | 2 | 11.10 ± 0.14 |" in markdown
    assert "![trajectory_09](plots/trajectory_09.png)" in markdown
    import matplotlib.image

    for seq in SEQS:
        png = study_dir / "plots" / f"trajectory_{seq}.png"
        image = matplotlib.image.imread(png)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
        assert image[..., :3].std() > 0.01  # something was drawn
    assert not [n for n in table.notes if "no ground truth" in n]


def test_swept_keys_become_row_labels(tmp_path: Path) -> None:
    data_root = tmp_path / "data"
    sweep = tmp_path / "lambda_sweep"
    values = {"1e-3": 5.0, "1e-2": 4.0, "0.1": 6.0}
    for num, (lam, t_rel) in enumerate(values.items()):
        test = {"09": {"ate_rmse": 10.0, "t_rel": t_rel, "r_rel": 1.0}}
        make_job(sweep, num, "mlf", 0, data_root, test=test, extra_overrides=[f"loss.lambda_gc={lam}",
                                                                                "trainer.max_epochs=1"])
    table = build_table(collect_runs(sweep))
    labels = [row.label for row in table.rows if row.kind == "variant"]
    # numeric order of the swept value; the constant override (max_epochs) is not part of the label
    assert labels == ["mlf (loss.lambda_gc=1e-3)", "mlf (loss.lambda_gc=1e-2)", "mlf (loss.lambda_gc=0.1)"]
    best = table.best["09_t_rel"]
    assert [table.rows[i].label for i in best] == ["mlf (loss.lambda_gc=1e-2)"]
    # a single seed: plain values, no "±"; the average is the mean over the one sequence
    row = table.rows[0]
    assert row.cells["avg_t_rel"].mean == 5.0 and row.cells["avg_t_rel"].std is None
    assert "±" not in to_markdown(table)


def test_a_swept_checkpoint_path_is_labelled_by_its_file_name(tmp_path: Path) -> None:
    data_root = tmp_path / "data"
    test = {"09": {"ate_rmse": 10.0, "t_rel": 5.0, "r_rel": 1.0}}
    start = "/checkouts/a/data/depth_start/cd4e/depth_start_160fc7a9fcd0.ckpt"
    sweep = tmp_path / "pose_start"
    make_job(sweep, 0, "rgb", 0, data_root, test=test)
    make_job(sweep, 1, "rgb", 0, data_root, test=test, extra_overrides=[f"model.pose_init={start}"])
    labels = [row.label for row in build_table(collect_runs(sweep)).rows if row.kind == "variant"]
    assert labels == ["rgb", "rgb (model.pose_init=depth_start_160fc7a9fcd0.ckpt)"]
    # two starts of one file name in different folders: the file name would not tell them apart
    other = "/checkouts/b/data/depth_start/9f00/depth_start_160fc7a9fcd0.ckpt"
    make_job(sweep, 2, "rgb", 0, data_root, test=test, extra_overrides=[f"model.pose_init={other}"])
    labels = [row.label for row in build_table(collect_runs(sweep)).rows if row.kind == "variant"]
    assert labels == ["rgb", f"rgb (model.pose_init={start})", f"rgb (model.pose_init={other})"]


def test_bad_inputs_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does_not_exist"):
        collect_runs(tmp_path / "does_not_exist")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no job folders"):
        collect_runs(tmp_path / "empty")
    job = make_job(tmp_path / "sweep", 0, "rgb", 0, tmp_path, test={"09": {"t_rel": 1.0}})
    (job / "metrics.json").write_text(json.dumps({"status": "ok", "test": {"09": 3.0}}))
    with pytest.raises(ValueError, match=r"metrics.json: 'test.09' must be a dict"):
        collect_runs(tmp_path / "sweep")
    (job / "metrics.json").write_text('{"status": "ok", "test": {')  # truncated by a kill
    [run] = collect_runs(tmp_path / "sweep")
    assert run.status == "failed" and "not valid JSON" in run.error


def test_cli_accepts_positional_and_key_value(study_dir: Path) -> None:
    assert _positional_to_override(["some/dir", "plots=false"]) == ["dir=some/dir", "plots=false"]
    assert _positional_to_override(["dir=x", "--cfg", "job"]) == ["dir=x", "--cfg", "job"]
    done = subprocess.run([sys.executable, "-m", "fusionvo.report", str(study_dir), "plots=false", "decimals=3"],
                          capture_output=True, text=True, timeout=120, cwd=study_dir.parent)
    assert done.returncode == 0, done.stderr
    assert "8.610" in done.stdout and "straight (baseline)" in done.stdout
    assert "| mlf | 2 | **9.860 ± 0.849** | **3.900 ± 0.849** | 1.410 ± 0.849 |" in (study_dir / "report.md").read_text()
    assert not (study_dir / "plots").exists()
    assert not (study_dir.parent / "outputs").exists()  # Hydra wrote no run folder of its own
    missing = subprocess.run([sys.executable, "-m", "fusionvo.report", str(study_dir / "nope")],
                             capture_output=True, text=True, timeout=120, cwd=study_dir.parent)
    assert missing.returncode == 2
    assert missing.stderr.strip() == f"error: multirun folder {study_dir / 'nope'} does not exist " \
                                     "(expected DIR/<job>/metrics.json)"


@pytest.mark.slow
def test_report_on_a_real_tiny_multirun(tiny_multirun: Path, tmp_path: Path) -> None:
    """The conftest sweep (fusion=rgb,mlf × debug_nan_steps=[],[0]) as fusionvo.train wrote it."""

    sweep = tmp_path / "sweep"
    shutil.copytree(tiny_multirun, sweep, ignore=shutil.ignore_patterns("checkpoints", "csv", "wandb", "tensorboard"))
    jobs = {p.name: json.loads((p / "metrics.json").read_text()) for p in sweep.iterdir() if p.name.isdigit()}
    assert sorted(jobs) == ["0", "1", "2", "3"]
    result = make_report(sweep, quiet=True)
    table = result["table"]
    assert table.sequences == sorted(jobs["0"]["test"].keys() - {"average"})
    by_label = {row.label: row for row in table.rows}
    for num, metrics in sorted(jobs.items()):
        overrides = yaml.safe_load((sweep / num / ".hydra" / "overrides.yaml").read_text())
        swept = next(o for o in overrides if o.startswith("debug_nan_steps="))
        label = f"{metrics['fusion']} ({swept})"
        if metrics["status"] == "ok":
            row = by_label[label]  # one job per (fusion, debug_nan_steps): n = 1, plain values
            assert row.kind == "variant" and row.n == 1 and row.seeds == [metrics["seed"]]
            for seq in table.sequences:
                cell = row.cells[f"{seq}_ate_rmse"]
                assert cell.mean == metrics["test"][seq]["ate_rmse"] and cell.std is None
                t_rel = metrics["test"][seq]["t_rel"]  # null: the sequence is shorter than 100 m
                assert math.isnan(row.cells[f"{seq}_t_rel"].mean) if t_rel is None else \
                    row.cells[f"{seq}_t_rel"].mean == t_rel
        else:
            row = by_label[f"{metrics['fusion']} ({swept}, seed={metrics['seed']}) [job {num}]"]
            assert row.kind == "failed" and row.status == f"failed: {metrics['error'].splitlines()[0]}"
    baseline = next(row for row in table.rows if row.kind == "baseline")
    ok_job = next(m for m in jobs.values() if m["status"] == "ok")
    assert baseline.cells["avg_ate_rmse"].mean == ok_job["baseline_straight"]["average"]["ate_rmse"]
    # ground truth found through the jobs' data.root: one overlay per test sequence, then the
    # per-frame error figure of the last sequence (rgb and mlf)
    assert [p.name for p in result["plots"]] == [*(f"trajectory_{seq}.png" for seq in table.sequences),
                                                 f"rpe_conditions_{table.sequences[-1]}.png"]
    assert not [n for n in table.notes if "no ground truth" in n]
    markdown = (sweep / "report.md").read_text()
    # the jobs' run records: the commit they ran at, RPE per condition (the tiny set: all normal)
    assert f"Commits: {jobs['0']['provenance']['commit'][:10]}" in markdown
    assert "## RPE by camera condition" in markdown and "RPE t (m) normal" in markdown
    conditions = markdown.split("## RPE by camera condition")[1]
    assert f"| {BASELINE_LABEL} | — |" in conditions  # the baseline has no seeds to count
    assert "mlf (debug_nan_steps=[]) − rgb (debug_nan_steps=[]) | 1 |" in markdown  # one seed: n.d.
    assert markdown.count("| failed: ") == sum(m["status"] != "ok" for m in jobs.values())



def test_held_out_drives_are_a_table_of_their_own_where_the_primary_comparison_is_made(study_dir: Path) -> None:
    # the rgb and mlf jobs tested on held-out drives too: mlf better by 2 points of t_rel on every seed
    held = {"rgb": 30.0, "mlf": 28.0}
    for job in sorted(p for p in study_dir.iterdir() if (p / "metrics.json").is_file()):
        metrics = json.loads((job / "metrics.json").read_text())
        if metrics["status"] != "ok" or metrics["fusion"] not in held:
            continue
        t_rel = held[metrics["fusion"]] + metrics["seed"]
        block = {"100": {"t_rel": t_rel, "r_rel": 5.0, "ate_rmse": 20.0, "rpe_trans": 0.2, "rpe_rot": 0.1}}
        block["average"] = dict(block["100"])
        baseline = {"100": {"t_rel": 45.0, "r_rel": 30.0, "ate_rmse": 40.0, "rpe_trans": 0.17, "rpe_rot": 0.5}}
        (job / "heldout.json").write_text(json.dumps({"kind": "heldout", "test": block, "baseline_straight":
                                                      {**baseline, "average": baseline["100"]}}))
    result = make_report(study_dir, plots=False, quiet=True)
    markdown = (study_dir / "report.md").read_text()
    assert "## Held-out test (the primary protocol)" in markdown
    held_part = markdown.split("## Held-out test (the primary protocol)")[1]
    # only the jobs with a heldout.json, on the held-out drive's sequence
    assert "| rgb | 2 |" in held_part and "| mlf | 2 |" in held_part and "| late |" not in held_part.split("##")[0]
    # the primary comparison is made on the held-out drives: mlf − rgb = −2 on each seed (SD 0)
    assert "## Primary comparison and multiplicity (Δ t_rel (%), held-out average)" in held_part
    assert "## Power (Δ t_rel (%), held-out average, target" in held_part
    assert "## Collapsed runs (t_rel, held-out average)" in held_part
    primary = held_part.split("## Primary comparison")[1].splitlines()
    row = next(line for line in primary if line.startswith("| mlf − rgb"))
    assert "-2.00" in row and "primary" in row
    # the old protocol's table is still the report's first
    assert result["table"].sequences == list(SEQS)


def test_two_start_blocks_are_one_row_each_and_pair_within_their_start(tmp_path: Path) -> None:
    """A study with two shared starts: seeds 0, 2 from one, 1, 3 from the other, every pose net started
    from its block's start. The rows stay rgb and mlf (the start is a replicate, not a treatment), and
    mlf − rgb pairs all four seeds, whether a job names its start by an absolute path (trained here) or a
    relative one (a record restored from the repository)."""
    from fusionvo.report.compare import comparisons

    data_root = tmp_path / "data"
    for k, seq in enumerate(SEQS):
        save_poses(data_root / "poses" / f"{seq}.txt", circle_trajectory(30, radius=50.0 + 10 * k))
    sweep, num = tmp_path / "sweep", 0
    for seed in range(4):
        name = f"depth_start/{'ab' if seed % 2 == 0 else 'cd'}/depth_start_{'a' * 12 if seed % 2 == 0 else 'c' * 12}.ckpt"
        for fusion, t_rel in (("rgb", 20.0 + seed), ("mlf", 18.0 + seed)):
            # seeds 2, 3: the rgb job restored from the repository, the mlf job trained here
            start = f"data/{name}" if seed >= 2 and fusion == "rgb" else f"/machine/checkout/data/{name}"
            test = {seq: {"t_rel": t_rel, "r_rel": 1.0, "ate_rmse": 5.0, "rpe_trans": 0.1, "rpe_rot": 0.2}
                    for seq in (*SEQS, "average")}
            job = make_job(sweep, num, fusion, seed, data_root, test=test,
                           extra_overrides=[f"model.depth_init={start}", f"model.pose_init={start}"])
            metrics = json.loads((job / "metrics.json").read_text())
            (job / "metrics.json").write_text(json.dumps({**metrics, "depth_init": start}))
            num += 1
    table = build_table(collect_runs(sweep))
    assert [row.label for row in table.rows if row.kind == "variant"] == ["rgb", "mlf"]
    found = {c.label: c for c in comparisons(table)}
    difference = found["mlf − rgb"].differences["t_rel"]
    assert difference.seeds == (0, 1, 2, 3) and difference.interval.mean == pytest.approx(-2.0)


def test_per_frame_errors_print_one_digit_more_than_the_trajectory_metrics(tmp_path: Path) -> None:
    """RPE t/r are a tenth the size of t_rel: at 2 digits a row 0.166 m and the bar 0.169 m would both be 0.17."""
    data_root = tmp_path / "data"
    for k, seq in enumerate(SEQS):
        save_poses(data_root / "poses" / f"{seq}.txt", circle_trajectory(30, radius=50.0 + 10 * k))
    sweep = tmp_path / "multirun"
    for num, (fusion, seed, rpe_t) in enumerate((("rgb", 0, 0.1654), ("rgb", 1, 0.1662),
                                                 ("mlf", 0, 0.1700), ("mlf", 1, 0.1702))):
        test = {seq: {"ate_rmse": 10.0 + seed, "t_rel": 5.0 + seed, "r_rel": 2.0, "rpe_trans": rpe_t,
                      "rpe_rot": 0.1234} for seq in (*SEQS, "average")}
        make_job(sweep, num, fusion, seed, data_root, test=test)
    make_report(sweep, quiet=True, plots=False)
    markdown = (sweep / "report.md").read_text()
    rgb = next(line for line in markdown.splitlines() if line.startswith("| rgb | 2 |")).replace("**", "")
    assert "| 5.50 ± 0.71 |" in rgb and "| 0.166 ± 0.001 | 0.123 ± 0.000 |" in rgb
    assert "| 0.166 [0.161, 0.171] |" in markdown  # its interval over the seeds
    mlf_rgb = next(line for line in markdown.splitlines() if line.startswith("| mlf − rgb | 2 |"))
    assert "| 0.00 [0.00, 0.00] n.d. |" in mlf_rgb and "| 0.004 [0.000, 0.008] |" in mlf_rgb  # d = 0.0046, 0.0040


def test_each_row_is_held_against_straight_motion_on_every_metric(tmp_path: Path) -> None:
    from fusionvo.report.straight import against_straight

    data_root = tmp_path / "data"
    for k, seq in enumerate(SEQS):
        save_poses(data_root / "poses" / f"{seq}.txt", circle_trajectory(30, radius=50.0 + 10 * k))
    sweep = tmp_path / "multirun"
    bar = {"ate_rmse": 30.0, "t_rel": 27.5, "r_rel": 8.5, "rpe_trans": 0.169, "rpe_rot": 0.485}
    jobs = (("rgb", 0, {"t_rel": 9.0, "rpe_trans": 0.165}), ("rgb", 1, {"t_rel": 40.0, "rpe_trans": 0.171}),
            ("mlf", 0, {"rpe_rot": 0.5}), ("mlf", 1, {"rpe_rot": 0.49}))
    for num, (fusion, seed, values) in enumerate(jobs):
        average = {"ate_rmse": 10.0, "t_rel": 5.0, "r_rel": 2.0, "rpe_trans": 0.12, "rpe_rot": 0.1, **values}
        job = make_job(sweep, num, fusion, seed, data_root, test={seq: average for seq in (*SEQS, "average")})
        metrics = json.loads((job / "metrics.json").read_text())
        metrics["baseline_straight"] = {seq: bar for seq in (*SEQS, "average")}
        (job / "metrics.json").write_text(json.dumps(metrics))
    rgb, mlf = against_straight(build_table(collect_runs(sweep)))
    # rgb: t_rel 9 and 40 against 27.5, mean 24.5; RPE t 0.165 and 0.171 against 0.169, mean 0.168
    assert (rgb.below["t_rel"], rgb.mean_below["t_rel"]) == (1, True)
    assert (rgb.below["rpe_trans"], rgb.mean_below["rpe_trans"]) == (1, True)
    assert rgb.below["ate_rmse"] == 2 and rgb.below_everywhere == 1 and rgb.beats_everywhere
    # mlf: RPE r 0.5 and 0.49 against 0.485: no job and not the mean
    assert (mlf.below["rpe_rot"], mlf.mean_below["rpe_rot"], mlf.below_everywhere) == (0, False, 0)
    assert not mlf.beats_everywhere
    make_report(sweep, quiet=True, plots=False)
    markdown = (sweep / "report.md").read_text()
    assert "| rgb | 2 | yes 2/2 | yes 1/2 | yes 2/2 | yes 1/2 | yes 2/2 | yes 1/2 |" in markdown
    assert "| mlf | 2 | yes 2/2 | yes 2/2 | yes 2/2 | yes 2/2 | **no** 0/2 | **no** 0/2 |" in markdown
    assert "1 of 2 rows are below on every metric." in markdown
