"""The held-out drives: generated apart from the training set, and a checkpoint evaluated on them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from conftest import CONF_DIR, compose_train
from fusionvo.checkpoint import build_checkpoint_meta, save_model_checkpoint
from fusionvo.data.synthetic import SyntheticConfig, dataset_fingerprint, split_names
from fusionvo.data.synthetic.config import config_content
from fusionvo.heldout import (
    HELDOUT_FILE,
    TRAJECTORY_DIR,
    evaluate_heldout,
    heldout_generator,
    main,
    prepare_heldout,
    read_heldout_json,
)
from fusionvo.metrics.conditions import CONDITIONS
from fusionvo.models import DepthNet, build_pose_net

# dataset_fingerprint of the default and paper generator settings (make train's data): held-out
# drives must not change them
DEFAULT_FINGERPRINT = "e34c37fd7dad60d3c98b"
PAPER_FINGERPRINT = "412b3491f13586451bb9"
TINY = (64, 192)
# tiny held-out drives: long enough for three hard sections each
TINY_HELDOUT = dict(height=TINY[0], width=TINY[1], sequence_frames=(24, 20), supersample=1, hard_fraction=0.25,
                    workers=1)


def generator(name: str) -> SyntheticConfig:
    from omegaconf import OmegaConf

    return SyntheticConfig(**OmegaConf.to_container(OmegaConf.load(CONF_DIR / f"data/synthetic_generator/{name}.yaml")))


@pytest.fixture(scope="module")
def heldout_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return prepare_heldout(heldout_generator(**TINY_HELDOUT), tmp_path_factory.mktemp("data") / "heldout")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    depth_net, pose_net = DepthNet().eval(), build_pose_net("rgb", height=TINY[0], width=TINY[1]).eval()
    meta = build_checkpoint_meta("rgb", {}, image_size=list(TINY))
    run_dir = tmp_path_factory.mktemp("run")
    return save_model_checkpoint(run_dir / "checkpoints" / "best.ckpt", depth_net, pose_net, meta)


def test_the_default_sets_fingerprints_are_unchanged() -> None:
    assert dataset_fingerprint(SyntheticConfig()) == DEFAULT_FINGERPRINT
    assert dataset_fingerprint(generator("default")) == DEFAULT_FINGERPRINT
    assert dataset_fingerprint(generator("paper")) == PAPER_FINGERPRINT
    assert not {"sequence_frames", "first_sequence"} & set(config_content(SyntheticConfig()))


def test_heldout_drives_are_apart_from_the_training_set(tmp_path: Path) -> None:
    heldout, default = generator("heldout"), generator("default")
    assert heldout == heldout_generator()
    assert dataset_fingerprint(heldout) != dataset_fingerprint(default)
    assert heldout.seed != default.seed and (heldout.num_train, heldout.num_val) == (0, 0)
    names = split_names(heldout)
    assert names == {"train": [], "val": [], "test": ["100", "101"]}
    # a generated set holds at most 100 sequences: 00-99
    assert all(int(name) >= 100 for name in names["test"])
    assert heldout.sequence_frames == (1815, 950) and heldout.hard_test
    cfg = compose_train(["data=heldout"], run_dir=tmp_path)
    train = compose_train([], run_dir=tmp_path)
    assert Path(cfg.data.root).name == "synthetic_heldout_96x320" and cfg.data.root != train.data.root
    assert SyntheticConfig(**cfg.data.synthetic) == heldout


def test_heldout_set_has_its_root_ground_truth_and_conditions(heldout_root: Path) -> None:
    cfg = heldout_generator(**TINY_HELDOUT)
    assert (heldout_root / "fingerprint.txt").read_text().strip() == dataset_fingerprint(cfg)
    assert json.loads((heldout_root / "splits.json").read_text())["test"] == ["100", "101"]
    assert sorted(p.name for p in (heldout_root / "sequences").iterdir()) == ["100", "101"]
    for name, frames in (("100", 24), ("101", 20)):
        folder = heldout_root / "sequences" / name
        assert len(list((folder / "image_2").glob("*.png"))) == frames == len(list((folder / "depth").glob("*.png")))
        assert len((heldout_root / "poses" / f"{name}.txt").read_text().splitlines()) == frames
        conditions = json.loads((folder / "conditions.json").read_text())
        assert {s["kind"] for s in conditions["sections"]} == set(CONDITIONS[1:])
        assert len(conditions["label"]) == frames
    stamp = (heldout_root / "fingerprint.txt").stat().st_mtime_ns
    prepare_heldout(cfg, heldout_root)  # matching fingerprint: kept, not generated again
    assert (heldout_root / "fingerprint.txt").stat().st_mtime_ns == stamp


def test_evaluate_heldout_writes_metrics_and_the_baseline(heldout_root: Path, checkpoint: Path) -> None:
    run_dir = checkpoint.parent.parent
    (run_dir / "metrics.json").write_text('{"status": "ok"}\n')  # the run's own record stays as it is
    data_cfg = {"root": str(heldout_root), "synthetic": {**config_content(heldout_generator(**TINY_HELDOUT)), "workers": 1}}
    record = evaluate_heldout(checkpoint, data_cfg, batch_size=4)
    assert record == read_heldout_json(run_dir) == json.loads((run_dir / HELDOUT_FILE).read_text())
    assert (run_dir / "metrics.json").read_text() == '{"status": "ok"}\n'
    assert (run_dir / TRAJECTORY_DIR / "100.txt").is_file() and (run_dir / TRAJECTORY_DIR / "101.txt").is_file()
    assert record["kind"] == "heldout" and record["fusion"] == "rgb"
    assert record["fingerprint"] == dataset_fingerprint(heldout_generator(**TINY_HELDOUT))
    assert set(record["drives"]) == {"100", "101"} and record["drives"]["101"]["frames"] == 20
    for block in ("test", "baseline_straight"):
        assert set(record[block]) == {"100", "101", "average"}
        for values in record[block].values():
            assert all(math.isfinite(values[key]) for key in ("ate_rmse", "rpe_trans", "rpe_rot"))
    for block in ("test_conditions", "baseline_straight_conditions"):
        assert set(record[block]) == {"100", "101", "average"}
        assert set(record[block]["average"]) == set(CONDITIONS)
        assert sum(c["pairs"] for c in record[block]["100"].values()) == 23


def test_a_training_set_or_a_missing_checkpoint_is_refused(checkpoint: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="test drives only"):
        evaluate_heldout(checkpoint, {"root": str(tmp_path), "synthetic": SyntheticConfig()})
    with pytest.raises(ValueError, match="first_sequence=0"):
        evaluate_heldout(checkpoint, SyntheticConfig(num_train=0, num_val=0))
    with pytest.raises(SystemExit) as exited:
        main([f"ckpt={tmp_path / 'nope.ckpt'}"])
    assert exited.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: ckpt={tmp_path / 'nope.ckpt'}: checkpoint file not found"


def test_the_study_tests_each_finished_job_on_the_heldout_drives_and_keeps_the_record(
        heldout_root: Path, checkpoint: Path, tmp_path: Path) -> None:
    import os
    import shutil
    import sys

    from fusionvo.study.records import archive_jobs
    from fusionvo.study.runner import test_heldout

    sweep, jobs = tmp_path / "sweep", tmp_path / "jobs"
    for name, status in (("seed0-0", "ok"), ("seed0-1", "failed"), ("seed1-0", "ok")):
        (sweep / name / "checkpoints").mkdir(parents=True)
        (sweep / name / "metrics.json").write_text(json.dumps({"status": status}))
        shutil.copy2(checkpoint, sweep / name / "checkpoints" / "best.ckpt")
    tiny = [f"data.root={heldout_root}", "data.synthetic.sequence_frames=[24,20]", "data.synthetic.supersample=1",
            "data.synthetic.hard_fraction=0.25", "data.synthetic.workers=1", "batch_size=4"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    # seed 0's jobs only; the failed one has no test; a finished job is not tested again
    assert test_heldout(sweep, "seed0-", "heldout", tmp_path, env, sys.executable, tiny) == ["seed0-0"]
    assert test_heldout(sweep, "seed0-", "heldout", tmp_path, env, sys.executable, tiny) == []
    record = read_heldout_json(sweep / "seed0-0")
    assert record["fingerprint"] == dataset_fingerprint(heldout_generator(**TINY_HELDOUT))
    assert set(record["test"]) == {"100", "101", "average"} and not (sweep / "seed1-0" / HELDOUT_FILE).exists()
    # the job record carries the held-out test (its plots; no trajectories, no checkpoints)
    assert set(archive_jobs(sweep, jobs)) == {"seed0-0", "seed0-1", "seed1-0"}
    assert json.loads((jobs / "seed0-0" / HELDOUT_FILE).read_text()) == record
    assert sorted(p.name for p in (jobs / "seed0-0" / TRAJECTORY_DIR).iterdir()) == ["100_topdown.png",
                                                                                       "101_topdown.png"]
    assert not (jobs / "seed0-0" / "checkpoints").exists()
    # a held-out test added later reaches the record that was archived without it
    (sweep / "seed1-0" / HELDOUT_FILE).write_text((sweep / "seed0-0" / HELDOUT_FILE).read_text())
    assert archive_jobs(sweep, jobs) == ["seed1-0"] and (jobs / "seed1-0" / HELDOUT_FILE).is_file()


def test_a_job_the_study_code_cannot_test_is_tested_in_this_checkouts_code(
        heldout_root: Path, checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import os
    import shutil
    import sys

    from fusionvo.study.runner import test_heldout

    # a study code whose fusionvo.heldout refuses every checkpoint (as an older commit refuses the oracle rows)
    old = tmp_path / "old_code" / "fusionvo"
    old.mkdir(parents=True)
    (old / "__init__.py").write_text("")
    (old / "heldout.py").write_text("raise SystemExit(2)\n")
    env = {**os.environ, "PYTHONPATH": str(old.parent)}
    sweep = tmp_path / "sweep"
    (sweep / "seed0-0" / "checkpoints").mkdir(parents=True)
    (sweep / "seed0-0" / "metrics.json").write_text(json.dumps({"status": "ok"}))
    shutil.copy2(checkpoint, sweep / "seed0-0" / "checkpoints" / "best.ckpt")
    tiny = [f"data.root={heldout_root}", "data.synthetic.sequence_frames=[24,20]", "data.synthetic.supersample=1",
            "data.synthetic.hard_fraction=0.25", "data.synthetic.workers=1", "batch_size=4"]
    assert test_heldout(sweep, "seed0-", "heldout", tmp_path, env, sys.executable, tiny) == []
    assert not (sweep / "seed0-0" / HELDOUT_FILE).exists()
    assert test_heldout(sweep, "seed0-", "heldout", tmp_path, env, sys.executable, tiny, retry_here=True) == ["seed0-0"]
    assert set(read_heldout_json(sweep / "seed0-0")["test"]) == {"100", "101", "average"}
    assert "seed0-0: the study's code exited with 2; again in this checkout's code" in capsys.readouterr().out
