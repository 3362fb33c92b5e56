"""benchmarks/gpu_check.py, the prepared GPU check: its plumbing on CPU (--smoke), so that a lent device's
few minutes are not spent on a broken script. No GPU is needed or used."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "gpu_check.py"


def _gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_without_cuda_it_refuses_in_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], capture_output=True, text=True)
    assert done.returncode == 2
    assert "no CUDA device visible" in done.stderr and "--smoke" in done.stderr
    assert "Traceback" not in done.stderr


def test_smoke_run_measures_every_part_and_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "out"
    cmd = [sys.executable, str(SCRIPT), "--smoke", "--out", str(out), "--work", str(tmp_path / "work"),
           "--steps", "1", "--iters", "2",
           "--train-steps", "2", "--val-every", "2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "gpu_check.json").read_text())
    assert report["smoke"] is True

    steps = {(row["precision"], row["compile"]): row for row in report["train_step"]}
    assert set(steps) == {("bf16", "false"), ("fp32", "false")}  # the compiled row is test_compile's
    for row in steps.values():
        assert "error" not in row, row.get("error")
        assert row["batch"] == 2 and (row["height"], row["width"]) == (64, 128)
        assert row["seconds_per_step"] > 0 and row["steps"] == 1

    inference = {row["precision"]: row for row in report["pose_inference"]}
    assert set(inference) == {"fp32", "bf16"}
    # both timings measured (their ratio is the benchmark's to report: on a loaded 2-core machine the
    # toy-size pair once timed below the pose net alone, so no order is asserted here)
    assert all(row["pose_net_ms"] > 0 and row["pair_ms"] > 0 for row in inference.values())

    e2e = report["end_to_end"]
    assert e2e["returncode"] == 0, e2e.get("error")
    assert "experiment=paper_kitti" in e2e["command"] and "data=synthetic" in e2e["command"]
    metrics = e2e["metrics"]
    assert metrics["status"] == "ok" and metrics["test"]["average"]["ate_rmse"] > 0
    assert (tmp_path / "work" / "paper_kitti_run" / ".hydra" / "config.yaml").is_file()
    # what comes back from a device machine: the report, the run's log and metrics, no checkpoints
    assert sorted(p.name for p in out.iterdir()) == [
        "gpu_check.json", "gpu_check.md", "paper_kitti_metrics.json", "paper_kitti_run.log"]
    text = (out / "gpu_check.md").read_text()
    assert "smoke run on CPU" in text and "## End to end" in text and "| bf16 | false | 64x128 | 2 |" in text
    assert f"bf16-mixed / fp32 step: {steps['bf16', 'false']['seconds_per_step'] / steps['fp32', 'false']['seconds_per_step']:.2f}" in text

    # the device run's compiled row (model.compile=true) goes into the same table, with its ratio to eager
    compiled = {**steps["bf16", "false"], "compile": "true", "seconds_per_step": steps["bf16", "false"]["seconds_per_step"] / 2}
    text = _gpu_check().markdown({**report, "train_step": [*report["train_step"], compiled]})
    assert "| bf16 | true | 64x128 | 2 |" in text and "compiled / eager bf16-mixed step: 0.50" in text
