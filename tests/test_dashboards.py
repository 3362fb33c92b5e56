"""A multirun's jobs on the dashboards: TensorBoard's HParams view and wandb groups (fusionvo.utils.dashboards)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import run_train_cli, tiny_train_overrides
from fusionvo.utils.dashboards import final_metrics, job_hparams, parse_task_overrides, study_group

ODOMETRY_KEYS = ("ate_rmse", "t_rel", "r_rel", "rpe_trans", "rpe_rot")
JOBS = {"0": "rgb", "1": "depth"}  # job number -> its swept fusion
STUDY_DIR = "dash_study"


@pytest.fixture(scope="module")
def dashboard_sweep(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 2-job multirun ``fusion=rgb,depth`` with every dashboard on (one training step, test on)."""
    base = tmp_path_factory.mktemp("dashboards")
    sweep_dir = base / STUDY_DIR
    args = ["-m", *tiny_train_overrides(tiny_dataset, max_steps=1), "fusion=rgb,depth", "logger=many",
            "callbacks.image_panels=null", "callbacks.last_checkpoint=null", f"hydra.sweep.dir={sweep_dir}"]
    result = run_train_cli(args, cwd=base, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for job, fusion in JOBS.items():
        metrics = json.loads((sweep_dir / job / "metrics.json").read_text())
        assert metrics["status"] == "ok" and metrics["fusion"] == fusion, metrics.get("error")
    return sweep_dir


def test_each_sweep_job_is_an_hparams_session_with_its_swept_keys_and_test_metrics(dashboard_sweep: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import metadata

    for job, fusion in JOBS.items():
        metrics = json.loads((dashboard_sweep / job / "metrics.json").read_text())
        events = EventAccumulator(str(dashboard_sweep / job / "tensorboard"))
        events.Reload()
        content = events.PluginTagToContent(metadata.PLUGIN_NAME)
        session = metadata.parse_session_start_info_plugin_data(content[metadata.SESSION_START_INFO_TAG])
        assert session.hparams["fusion"].string_value == fusion  # the swept key, the job's value
        assert session.hparams["fusion.name"].string_value == fusion
        assert session.hparams["seed"].number_value == 0
        assert "data.root" not in session.hparams and not any(k.startswith("hydra") for k in session.hparams)

        experiment = metadata.parse_experiment_plugin_data(content[metadata.EXPERIMENT_TAG])
        metric_tags = {info.name.tag for info in experiment.metric_infos}
        expected = {f"test/{key}_avg": metrics["test"]["average"][key] for key in ODOMETRY_KEYS}
        if metrics.get("test_depth"):
            expected["test/depth/abs_rel"] = metrics["test_depth"]["abs_rel"]
        assert set(expected) <= metric_tags
        for tag, value in expected.items():
            logged = events.Scalars(tag)[-1].value
            if value is None:  # metrics.json writes NaN as null
                assert logged != logged
            else:
                assert logged == pytest.approx(value, rel=1e-5, abs=1e-6), tag


def wandb_records(path: Path) -> list:
    """The protobuf records of an offline ``run-*.wandb`` file (a LevelDB-style log: a 7-byte file header,
    32 KiB blocks of chunks with a 7-byte header each: crc32, little-endian length, type FULL=1..LAST=4)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    block, header = 32768, 7
    pos, records, pending = header, [], b""
    while pos + header <= len(data):
        if block - pos % block < header:  # a block's zero-padded tail
            pos += block - pos % block
            continue
        length, kind = int.from_bytes(data[pos + 4:pos + 6], "little"), data[pos + 6]
        pending += data[pos + header:pos + header + length]
        pos += header + length
        if kind in (1, 4):  # FULL or LAST: a record is complete
            record = pb.Record()
            record.ParseFromString(pending)
            records.append(record)
            pending = b""
    return records


def test_sweep_jobs_share_one_wandb_group_naming_the_study_and_carry_their_swept_keys(dashboard_sweep: Path) -> None:
    for job, fusion in JOBS.items():
        metrics = json.loads((dashboard_sweep / job / "metrics.json").read_text())
        (run,) = (dashboard_sweep / job / "wandb").glob("offline-run-*")
        (path,) = run.glob("run-*.wandb")  # what `wandb sync` uploads
        records = wandb_records(path)
        (run_record,) = [r.run for r in records if r.WhichOneof("record_type") == "run"]
        assert run_record.run_group == f"default-{STUDY_DIR}"  # experiment_name - sweep dir name
        config = {i.key: json.loads(i.value_json) for r in records if r.WhichOneof("record_type") == "config"
                  for i in r.config.update}
        assert config["swept"]["fusion"] == fusion and config["swept"]["seed"] == 0
        assert "data.root" not in config["swept"]
        summary = {i.key: i.value_json for r in records if r.WhichOneof("record_type") == "summary"
                   for i in r.summary.update}
        assert json.loads(summary["test/ate_rmse_avg"]) == metrics["test"]["average"]["ate_rmse"]


def test_swept_keys_are_the_task_overrides_without_paths() -> None:
    overrides = ["fusion=rgb", "seed=2", "model.optimizer.lr=1e-4", "data.root=/data/kitti", "hydra/launcher=local",
                 "paths.root_dir=/tmp", "debug_nan_steps=[0]", "~tags", "+foo.bar=true"]
    assert parse_task_overrides(overrides) == {"fusion": "rgb", "seed": 2, "model.optimizer.lr": 1e-4,
                                               "debug_nan_steps": "[0]", "foo.bar": True}


def test_a_single_run_still_names_its_fusion_variant_and_seed() -> None:
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"fusion": {"name": "mlf"}, "variant_name": "mlf exchange=none", "seed": 3,
                            "experiment_name": "default"})
    assert job_hparams(cfg, overrides=[]) == {"fusion.name": "mlf", "variant_name": "mlf exchange=none", "seed": 3,
                                              "experiment_name": "default"}


def test_study_group_is_the_experiment_alone_outside_a_multirun() -> None:
    assert study_group("fusion_study", "MULTIRUN", "/logs/train/multiruns/2024-05-01_12-00-00") == \
        "fusion_study-2024-05-01_12-00-00"
    assert study_group("fusion_study", "RUN", "/logs/train/multiruns/2024-05-01_12-00-00") == "fusion_study"
    assert study_group("fusion_study", None, None) == "fusion_study"


def test_final_metrics_use_the_logged_tags() -> None:
    payload = {"test": {"09": {"t_rel": 2.0}, "average": {"t_rel": 1.0, "ate_rmse": 0.5}},
               "test_depth": {"abs_rel": 0.2}, "exchange": {"mean_exchangeable": 0.1, "layers": {}}}
    assert final_metrics(payload) == {"test/t_rel_avg": 1.0, "test/ate_rmse_avg": 0.5, "test/depth/abs_rel": 0.2,
                                      "test/exchange_mean": 0.1}
    assert final_metrics({"test": None, "exchange": None}) == {}
