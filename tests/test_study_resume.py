"""A study that survives interruption: a killed multirun, run again, keeps every job that had finished."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import compose_train, run_train_cli, tiny_train_overrides


def _study_args(dataset: Path, sweep: Path) -> list[str]:
    return ["-m", *tiny_train_overrides(dataset, max_steps=1), "fusion=rgb,depth,early", "skip_completed=true",
            "callbacks.image_panels=null", "callbacks.last_checkpoint=null", f"hydra.sweep.dir={sweep}"]


def _status(job: Path) -> str | None:
    try:
        return json.loads((job / "metrics.json").read_text()).get("status")
    except (FileNotFoundError, json.JSONDecodeError):
        return None


@pytest.mark.slow
def test_killed_study_run_again_keeps_the_finished_jobs(tiny_dataset: Path, tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    args = _study_args(tiny_dataset, sweep)
    proc = subprocess.Popen([sys.executable, "-m", "fusionvo.train", *args], cwd=tmp_path, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while _status(sweep / "0") is None and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # job 1 is in flight (or about to start)
    proc.wait()
    assert _status(sweep / "0") == "ok" and _status(sweep / "2") is None, "the study ended before it was killed"
    finished = (sweep / "0" / "metrics.json").read_bytes()
    finished_ckpt = (sweep / "0" / "checkpoints" / "best.ckpt").stat().st_mtime_ns

    result = run_train_cli(args, cwd=tmp_path, timeout=400)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert (sweep / "0" / "metrics.json").read_bytes() == finished  # not trained again
    assert (sweep / "0" / "checkpoints" / "best.ckpt").stat().st_mtime_ns == finished_ckpt
    assert "kept, not trained again" in (result.stdout + result.stderr)
    records = [json.loads((sweep / str(n) / "metrics.json").read_text()) for n in range(3)]
    assert [r["status"] for r in records] == ["ok", "ok", "ok"]
    assert [r["fusion"] for r in records] == ["rgb", "depth", "early"]
    for record in records:  # each job says what produced it
        assert len(record["provenance"]["commit"] or "x" * 40) == 40
        assert record["provenance"]["versions"]["torch"] and record["provenance"]["hardware"]["cpu_count"] >= 1


def test_a_job_is_kept_only_for_the_same_config_and_a_failure_only_unless_retried(tiny_dataset: Path,
                                                                                tmp_path: Path) -> None:
    from fusionvo.run_record import RunRecord, completed_record
    from fusionvo.utils.provenance import config_hash

    base = [*tiny_train_overrides(tiny_dataset), "fusion=rgb", "skip_completed=true"]
    cfg = compose_train(base, run_dir=tmp_path)
    assert completed_record(cfg) is None  # nothing recorded yet
    record = {"status": "ok", "config_hash": config_hash(cfg), "test": {}}
    (tmp_path / "metrics.json").write_text(json.dumps(record))
    assert completed_record(cfg) == RunRecord.from_json(record)
    assert completed_record(compose_train([*base, "skip_completed=false"], run_dir=tmp_path)) is None
    # another config in the same folder (a changed study): trained again
    assert completed_record(compose_train([*base, "model.optimizer.lr=1e-3"], run_dir=tmp_path)) is None
    # where the runs are kept does not change what they compute
    assert config_hash(compose_train([*base, "logger=csv"], run_dir=tmp_path / "elsewhere")) == config_hash(cfg)
    (tmp_path / "metrics.json").write_text(json.dumps({**record, "status": "failed"}))
    assert completed_record(cfg).status == "failed"  # a failure is kept as a failure...
    assert completed_record(compose_train([*base, "skip_failed=false"], run_dir=tmp_path)) is None  # ...or retried
    (tmp_path / "metrics.json").write_text("{\"status\": \"ok\", ")  # cut short
    assert completed_record(cfg) is None


def test_a_job_is_kept_from_another_checkout_and_whatever_its_image_logging(tiny_dataset: Path,
                                                                           tmp_path: Path) -> None:
    """The study's job records travel (experiments/results/, another machine): paths below the checkout
    root are hashed relative to it, and how a run is shown is not part of what it computes."""
    from fusionvo.utils.provenance import config_hash

    def hashed(root: Path, *extra: str) -> str:
        return config_hash(compose_train(
            [*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"paths.root_dir={root}",
             f"data.root={root}/data/synthetic", f"model.depth_init={root}/data/depth_start/x/depth_start.ckpt",
             *extra], run_dir=root / "logs" / "job"))

    here = hashed(tmp_path / "checkout_a")
    assert hashed(tmp_path / "checkout_b") == here
    assert hashed(tmp_path / "checkout_b", "callbacks.image_panels.every_n_steps=7", "model.compile=true") == here
    assert hashed(tmp_path / "checkout_a", "model.depth_frozen_steps=3") != here  # what it learns: kept apart
