"""A study that survives interruption and travels: ``python -m fusionvo.study`` killed and run again keeps
every job that had finished; job records go to ``<results>/jobs/`` and come back elsewhere; the study's
meaning is ``conf/study/<name>.yaml``; ``study.commit`` trains from a worktree of one commit."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from conftest import CONF_DIR, REPO, compose_train, tiny_train_overrides


def _status(job: Path) -> str | None:
    try:
        return json.loads((job / "metrics.json").read_text()).get("status")
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _study(*args: str) -> list[str]:
    return [sys.executable, "-m", "fusionvo.study", *args]


@pytest.mark.slow
def test_killed_study_run_again_keeps_the_finished_jobs(tiny_dataset: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    sweep, results = tmp_path / "sweep", tmp_path / "results"
    args = ["study.name=resume", "study.rows=[rgb,depth,early]", "study.seeds=[0]", "study.start.use=false",
            "study.design=joint", "study.test.heldout=null", f"sweep_dir={sweep}",
            f"results_dir={results}", f"root_dir={tmp_path}", "--", *tiny_train_overrides(tiny_dataset, max_steps=1),
            "callbacks.image_panels=null", "callbacks.last_checkpoint=null"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_study(*args), cwd=tmp_path, start_new_session=True, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while _status(sweep / "seed0-0") is None and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the study and its multirun; job 1 is in flight (or about to start)
    proc.wait()
    assert _status(sweep / "seed0-0") == "ok" and _status(sweep / "seed0-2") is None, "the study ended before it was killed"
    finished = (sweep / "seed0-0" / "metrics.json").read_bytes()
    finished_ckpt = (sweep / "seed0-0" / "checkpoints" / "best.ckpt").stat().st_mtime_ns

    result = subprocess.run(_study("resume=true", *args), cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=400)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert (sweep / "seed0-0" / "metrics.json").read_bytes() == finished  # not trained again
    assert (sweep / "seed0-0" / "checkpoints" / "best.ckpt").stat().st_mtime_ns == finished_ckpt
    assert "kept, not trained again" in (result.stdout + result.stderr)
    records = [json.loads((sweep / f"seed0-{n}" / "metrics.json").read_text()) for n in range(3)]
    assert [r["status"] for r in records] == ["ok", "ok", "ok"]
    assert [r["fusion"] for r in records] == ["rgb", "depth", "early"]
    for record in records:  # each job says what produced it
        assert len(record["provenance"]["commit"] or "x" * 40) == 40
        assert record["provenance"]["versions"]["torch"] and record["provenance"]["hardware"]["cpu_count"] >= 1
    # published: the report, the job records (no checkpoints), and what ran
    assert sorted(p.name for p in (results / "jobs").iterdir()) == ["seed0-0", "seed0-1", "seed0-2"]
    assert not (results / "jobs" / "seed0-0" / "checkpoints").exists() and (results / "report.md").is_file()
    study = json.loads((results / "study.json").read_text())
    assert study["sweep_dir"] == "sweep" and study["study"]["rows"] == ["rgb", "depth", "early"]
    assert study["command"].startswith("python -m fusionvo.study resume=true study.name=resume")
    assert study["code_digest"] and study["depth_start"] is None and study["finished_jobs"] == ["seed0-0", "seed0-1", "seed0-2"]

    # one published job trained again gives its cells to the printed digits (here: exactly)
    again = subprocess.run(_study("reproduce=seed0-1", *args), cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=400)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    record = json.loads((results / "reproduction" / "seed0-1.json").read_text())
    assert record["same_printed"] and record["equal"] and record["same_config"] and record["row"] == "depth"
    assert {row["cell"] for row in record["cells"]} >= {"test/t_rel", "test/rpe_trans", "test_depth/abs_rel"}
    assert all(not str(part).startswith(str(tmp_path)) for part in record["command"])
    assert "every cell prints the same at 2 digits" in again.stdout
    from fusionvo.study.__main__ import main

    with pytest.raises(SystemExit) as stop:
        main(["reproduce=seed3-0", *args])
    assert stop.value.code == 2 and "reproduce=seed3-0: no published job record" in capsys.readouterr().err

    # a seed of study.seed_rows trains only its rows, each under the name it has in a whole seed
    more = subprocess.run(_study("resume=true", *args[:2], "study.seeds=[0,1]", "study.seed_rows={1:[early]}",
                                 *args[3:]), cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
    assert more.returncode == 0, more.stdout[-2000:] + more.stderr[-2000:]
    assert (sweep / "seed0-0" / "metrics.json").read_bytes() == finished
    assert sorted(p.name for p in sweep.glob("seed1-*")) == ["seed1-2"] and _status(sweep / "seed1-2") == "ok"
    record = json.loads((sweep / "seed1-2" / "metrics.json").read_text())
    assert (record["fusion"], record["seed"]) == ("early", 1)
    study = json.loads((results / "study.json").read_text())
    assert study["study"]["seed_rows"] == {"1": ["early"]} and study["finished_jobs"][-1] == "seed1-2"


def test_the_reproduction_compares_every_cell_at_the_reports_digits() -> None:
    from fusionvo.study.reproduce import cells, compare_cells, start_digest

    published = {"status": "ok", "test": {"average": {"t_rel": 12.334, "r_rel": 6.0, "ate_rmse": 10.0,
                                                       "rpe_trans": 0.276, "rpe_rot": 0.178}},
                 "test_depth": {"abs_rel": 0.1948}, "exchange": {"mean_exchangeable": 0.817}}
    heldout = {"test": {"average": {"t_rel": 20.0, "r_rel": 7.0, "ate_rmse": 30.0, "rpe_trans": 0.2, "rpe_rot": 0.1}}}
    found = cells(published, heldout)
    assert found["test/t_rel"] == 12.334 and found["heldout/ate_rmse"] == 30.0 and found["exchanged"] == pytest.approx(81.7)
    moved = {**found, "test/t_rel": 12.326, "test/rpe_trans": 0.2763, "test/rpe_rot": 0.1786}
    rows = {row["cell"]: row for row in compare_cells(found, moved)}
    assert rows["test/t_rel"]["same_printed"] and not rows["test/t_rel"]["equal"]  # 12.33 both
    # RPE prints one digit more than the trajectory metrics, as in the report
    assert rows["test/rpe_trans"]["same_printed"] and rows["test/rpe_trans"]["digits"] == 3  # 0.276 both
    assert not rows["test/rpe_rot"]["same_printed"]  # 0.178 against 0.179 (0.18 both at 2 digits)
    assert rows["heldout/rpe_rot"]["equal"] and len(rows) == 12
    assert start_digest("data/depth_start/cd4e8c6e21d63e779807/depth_start_866966fc4a53.ckpt") == "866966fc4a53"
    assert start_digest(None) is None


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
    assert hashed(tmp_path / "checkout_b", "callbacks.image_panels.every_n_steps=7", "callbacks.progress_bar=null") == here
    assert hashed(tmp_path / "checkout_a", "model.depth_frozen_steps=3") != here  # what it learns: kept apart


# ------------------------------------------------------------------------------- the study's config


def test_the_default_study_trains_what_its_yaml_says(tmp_path: Path) -> None:
    """Rows, seeds, the frozen depth steps and the pose start rule of every job come from
    conf/study/default.yaml (the job configs composed, nothing trained)."""
    from fusionvo.study import compose_job, jobs, load_study, multirun_command, seed_commands

    yaml = OmegaConf.load(CONF_DIR / "study" / "default.yaml")
    study, options, choice = load_study()
    assert choice == "default" and not options.resume and study.name == yaml.name == "fusion_study"
    assert (list(study.rows), list(study.seeds), study.design) == (list(yaml.rows), list(yaml.seeds), "controlled")
    start = tmp_path / "start.ckpt"
    listed = jobs(study, start)
    assert [(j.row, j.seed) for j in listed] == [(row, seed) for seed in yaml.seeds for row in yaml.rows]
    assert [j.name for j in listed[:2]] == [f"seed{yaml.seeds[0]}-0", f"seed{yaml.seeds[0]}-1"]
    for job in listed:
        cfg = compose_job(job, root_dir=tmp_path)
        variant = OmegaConf.load(CONF_DIR / "variant" / f"{job.row}.yaml")
        assert cfg.variant_name == variant.variant_name and cfg.seed == job.seed
        assert cfg.experiment_name == yaml.experiment
        # the controlled design: the start's depth net frozen throughout, the trunks from its rgb pose net
        assert cfg.model.depth_init == str(start) and cfg.model.freeze_depth and cfg.model.depth_frozen_steps == 0
        assert yaml.pose_init is None and cfg.model.pose_init == str(start) and cfg.model.pose_init_parts == "trunks"
    command = multirun_command(study, 0, tmp_path / "sweep", start)
    assert f"variant={','.join(yaml.rows)}" in command and "hydra.sweep.subdir=seed0-${hydra.job.num}" in command
    assert {"skip_completed=true", "skip_failed=true", "resume_interrupted=true"} <= set(command)
    # more seeds for some rows: seed 4 trains three, named as in a whole seed, one single-job multirun each
    some, _, _ = load_study(["study.seeds=[0,4]", "study.seed_rows={4:[mlf,rgb,attention]}"])
    assert [j.name for j in jobs(some, start) if j.seed == 4] == ["seed4-0", "seed4-5", "seed4-6"]
    assert [j.row for j in jobs(some, start) if j.seed == 4] == ["rgb", "mlf", "attention"]
    runs = seed_commands(some, 4, tmp_path / "sweep", start)
    assert [[a for a in c if a.startswith(("variant=", "hydra.sweep.subdir="))] for c in runs] == [
        ["hydra.sweep.subdir=seed4-0", "variant=rgb"], ["hydra.sweep.subdir=seed4-5", "variant=mlf"],
        ["hydra.sweep.subdir=seed4-6", "variant=attention"]]
    assert seed_commands(some, 0, tmp_path / "sweep", start) == [multirun_command(some, 0, tmp_path / "sweep", start)]
    assert some.as_config()["seed_rows"] == {4: ["rgb", "mlf", "attention"]} and study.seed_rows == {}
    # the pose start rule and no shared start
    posed, _, _ = load_study(["study.design=joint", "study.pose_init=start"])
    assert compose_job(jobs(posed, start)[0], root_dir=tmp_path).model.pose_init == str(start)
    fresh, _, _ = load_study(["study.design=joint", "study.start.use=false"])
    assert not any(o.startswith(("model.depth_init", "model.depth_frozen_steps")) for o in jobs(fresh, None)[0].overrides)
    # study=quick: the same rows and start, 2 steps on a tiny set of its own, its own results folder
    quick, _, choice = load_study(["study=quick", "study.seeds=[0,1,2]"], ["trainer=gpu"])
    assert choice == "quick" and quick.name == "fusion_study_quick" and quick.rows == study.rows
    assert quick.seeds == (0, 1, 2) and quick.overrides[-1] == "trainer=gpu" and "trainer.max_steps=2" in quick.overrides
    assert any(o.startswith("data.root=") and "study_quick" in o for o in quick.overrides)


def test_what_the_study_sets_itself_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fusionvo.study.__main__ import main
    from fusionvo.study.commands import depth_start_overrides
    from fusionvo.study.spec import load_study

    for args, says in ((["--", "variant=mlf"], "give it as study.rows"), (["--", "seed=1"], "study.seeds"),
                       (["--", "model.depth_init=/a.ckpt"], "study.start"),
                       (["--", "model.depth_frozen_steps=400"], "study.depth_frozen_steps"),
                       (["study.test.data=kitti"], "today's protocol is test_split"),
                       (["study.design=joint", "study.pose_init=start", "study.start.use=false"],
                        "not with study.start.use=false"),
                       (["study.pose_init=start"], "with study.design=controlled expected one of none, trunks"),
                       (["study.rows=[mlf,nope]"], "'nope' is no conf/variant/ option"), (["--quick"], "study=quick"),
                       (["study.start.seeds=[0,0]"], "expected a list of distinct integers"),
                       (["study.start.checkpoint=a.ckpt"], "is one start: not with study.start.seeds=[0, 1]"),
                       (["study.test.heldout=nope"], "study.test.heldout=nope: expected a conf/data option"),
                       (["study.seed_rows={9:[mlf]}"], "study.seed_rows: 9: expected one of study.seeds=[0, 1, 2, 3]"),
                       (["study.seed_rows={1:[mlf,nope]}"], "('nope' is none of them)"),
                       (["study.seed_rows={1:[]}"], "study.seed_rows: 1: []: expected some of study.rows="),
                       (["study.seed_rows=[1]"], "study.seed_rows=[1]: expected seed: [rows]")):
        with pytest.raises(SystemExit) as stop:
            main(["dry_run=true", f"root_dir={tmp_path}", *args])
        assert stop.value.code == 2 and says in capsys.readouterr().err, args
    # the printed commands are those the study runs, the start included (its path is known only later)
    assert main(["dry_run=true", f"root_dir={tmp_path}", "study.design=joint", "study.pose_init=start",
                 "study.start.seeds=[0]"]) == 0
    assert "model.depth_init=<depth start> model.depth_frozen_steps=200 model.pose_init=<depth start>" in \
        capsys.readouterr().out
    assert main(["dry_run=true", f"root_dir={tmp_path}", "study.design=joint", "study.start.use=false"]) == 0
    assert "model.depth_init" not in capsys.readouterr().out
    # a grid over one row shares the study's start: the row and sweep overrides stay off it
    grid = ["fusion.lambda_reg=2e-5,1e-4", "fusion.pose_net.threshold=0.02,0.05", "experiment_name=exchange_grid",
            "data.batch_size=4"]
    study, _, _ = load_study(["study.rows=[mlf]"], grid)
    assert depth_start_overrides(study.overrides) == (["data.batch_size=4"], grid[:3])


def test_each_seed_belongs_to_one_of_the_starts_and_each_start_to_its_own_seed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from fusionvo.study import compose_job, jobs, load_study, runner
    from fusionvo.study.__main__ import main
    from fusionvo.study.checkout import study_code

    study, _, _ = load_study(["study.seeds=[0,1,2,3,4]", "study.start.seeds=[7,8]"])
    assert [study.start_seed(s) for s in study.seeds] == [7, 8, 7, 8, 7]  # start.seeds[seed % 2]
    assert study.seeds_of_start(8) == [1, 3] and study.as_config()["start"]["seeds"] == [7, 8]
    starts = {7: tmp_path / "start7.ckpt", 8: tmp_path / "start8.ckpt"}
    for job in jobs(study, starts)[::10]:  # the first row of every seed
        cfg = compose_job(job, root_dir=tmp_path)
        assert cfg.model.depth_init == cfg.model.pose_init == str(starts[study.start_seed(job.seed)])
    # each start is trained from the study's start overrides with its own seed
    trained = []
    monkeypatch.setattr(runner, "ensure_depth_start", lambda overrides, **_: (
        trained.append(list(overrides)) or tmp_path / f"{overrides[-1]}.ckpt", {"reused": False}))
    for seed in (7, 8):
        ckpt, record = runner.resolve_start(study, tmp_path, study_code(None), seed)
        assert ckpt == tmp_path / f"seed={seed}.ckpt" and record["seed"] == seed
        assert record["job_seeds"] == study.seeds_of_start(seed)
    assert trained == [["seed=7"], ["seed=8"]]
    # the dry run names each seed's start
    assert main(["dry_run=true", f"root_dir={tmp_path}", "study.seeds=[0,1]"]) == 0
    out = capsys.readouterr().out
    assert "seed=0 " in out and "model.depth_init=<depth start of seed 0>" in out
    assert "model.depth_init=<depth start of seed 1>" in out and "fusionvo.heldout" in out


# --------------------------------------------------------------------------------- job records


def _job(folder: Path, status: str = "ok", seed: int = 0) -> Path:
    (folder / ".hydra").mkdir(parents=True)
    (folder / "checkpoints").mkdir()
    (folder / "trajectories").mkdir()
    (folder / "metrics.json").write_text(json.dumps({"status": status, "fusion": "rgb", "seed": seed}))
    (folder / "config.yaml").write_text("seed: 0\n")
    (folder / ".hydra" / "overrides.yaml").write_text("- variant=rgb\n")
    (folder / "checkpoints" / "best.ckpt").write_bytes(b"weights")
    (folder / "trajectories" / "09.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    return folder


def test_job_records_are_copied_whole_and_come_back_elsewhere(tmp_path: Path) -> None:
    from fusionvo.study.records import archive_jobs, finished_jobs, replace_folder, restore_jobs

    sweep, jobs = tmp_path / "sweep", tmp_path / "results" / "jobs"
    _job(sweep / "seed0-0")
    _job(sweep / "seed0-1", status="failed")
    (sweep / "seed0-2").mkdir()  # killed in flight: nothing to keep
    assert archive_jobs(sweep, jobs) == ["seed0-0", "seed0-1"] and archive_jobs(sweep, jobs) == []
    assert not (jobs / "seed0-0" / "checkpoints").exists()
    assert (jobs / "seed0-0" / "trajectories" / "09.txt").is_file() and (jobs / "seed0-0" / ".hydra" / "overrides.yaml").is_file()
    (sweep / "seed0-1" / "metrics.json").write_text(json.dumps({"status": "ok", "seed": 0}))  # retried
    assert archive_jobs(sweep, jobs) == ["seed0-1"] and _status(jobs / "seed0-1") == "ok"
    # a copy cut off half-way leaves the old record whole, and its hidden folder is no job
    def cut_off(tmp: Path) -> None:
        (tmp / "metrics.json").write_text("{")
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        replace_folder(jobs / "seed0-0", cut_off)
    assert _status(jobs / "seed0-0") == "ok" and sorted(p.name for p in jobs.iterdir()) == ["seed0-0", "seed0-1"]
    (jobs / ".seed0-9.x.tmp").mkdir()
    (jobs / ".seed0-9.x.tmp" / "metrics.json").write_text(json.dumps({"status": "ok"}))
    assert [p.name for p in finished_jobs(jobs)] == ["seed0-0", "seed0-1"]
    # another checkout: the records replace a killed job's folder, never a finished job
    elsewhere = tmp_path / "other" / "sweep"
    (elsewhere / "seed0-0").mkdir(parents=True)
    assert restore_jobs(jobs, elsewhere) == ["seed0-0", "seed0-1"] and restore_jobs(jobs, elsewhere) == []
    assert sorted(p.name for p in elsewhere.iterdir()) == ["seed0-0", "seed0-1"]


def test_resume_goes_on_with_the_newest_study_sweep_not_a_reproduction(tmp_path: Path) -> None:
    from fusionvo.study.records import latest_sweep

    sweeps = tmp_path / "fusion_study"
    assert latest_sweep(sweeps) is None
    for name in ("2026-12-23_22-39-14", "2026-12-24_01-02-03", "reproduce", ".tmp"):
        (sweeps / name).mkdir(parents=True)
    (sweeps / "2027-01-01_00-00-00.txt").write_text("a file, no sweep")
    assert latest_sweep(sweeps) == sweeps / "2026-12-24_01-02-03"
    shutil.rmtree(sweeps / "2026-12-23_22-39-14"), shutil.rmtree(sweeps / "2026-12-24_01-02-03")
    assert latest_sweep(sweeps) is None


def test_a_job_record_names_its_paths_relative_to_the_checkout(tmp_path: Path) -> None:
    """What is committed with the repository names no folder of the machine that trained it."""
    from fusionvo.study.records import archive_jobs

    root = tmp_path / "checkout"
    job = _job(root / "logs" / "study" / "s" / "seed0-0")
    start = root / "data" / "depth_start" / "cd4e" / "depth_start_160fc7a9fcd0.ckpt"
    (job / "metrics.json").write_text(json.dumps({"status": "ok", "seed": 0, "depth_init": str(start),
                                                  "checkpoint": str(job / "checkpoints" / "best.ckpt")}))
    (job / "config.yaml").write_text(f"paths:\n  root_dir: {root}\n  output_dir: {job}\n")
    jobs = root / "experiments" / "results" / "s" / "jobs"
    assert archive_jobs(job.parent, jobs, root) == ["seed0-0"]
    record = json.loads((jobs / "seed0-0" / "metrics.json").read_text())
    assert record["depth_init"] == "data/depth_start/cd4e/depth_start_160fc7a9fcd0.ckpt"
    assert record["checkpoint"] == "logs/study/s/seed0-0/checkpoints/best.ckpt"
    assert (jobs / "seed0-0" / "config.yaml").read_text() == "paths:\n  root_dir: .\n  output_dir: logs/study/s/seed0-0\n"
    assert archive_jobs(job.parent, jobs, root) == []  # the portable copy is the same record, not copied again


def test_report_only_publishes_the_report_and_what_the_jobs_hold(tmp_path: Path) -> None:
    from fusionvo.study.runner import publish, run
    from fusionvo.study.spec import Options, load_study
    from fusionvo.utils.provenance import code_digest

    sweep, results = tmp_path / "logs" / "study" / "fusion_study" / "2026-01-01_00-00-00", tmp_path / "results"
    block = {"09": {"ate_rmse": 1.0, "t_rel": 2.0, "r_rel": 3.0, "rpe_trans": 0.1, "rpe_rot": 0.2}}
    for num, (fusion, seed) in enumerate([("rgb", 0), ("mlf", 0), ("rgb", 1)]):
        (sweep / f"seed{seed}-{num}").mkdir(parents=True)
        (sweep / f"seed{seed}-{num}" / "metrics.json").write_text(json.dumps(
            {"fusion": fusion, "variant": fusion, "seed": seed, "status": "ok", "test": {**block, "average": block["09"]},
             "depth_init": "/m/data/depth_start/fp/depth_start_abc.ckpt",
             "provenance": {"commit": "b6c3f24", "code_digest": "c98dba6025285611"}}))
    with pytest.raises(FileNotFoundError, match="report.md not found"):
        publish(sweep, results, {})
    (results / "stale.txt").parent.mkdir(parents=True)
    (results / "stale.txt").write_text("from an older study")
    (results / "reproduction").mkdir()
    (results / "reproduction" / "seed0-0.json").write_text("{}")
    study, _, _ = load_study()
    assert run(study, Options(report_only=True, results_dir=str(results), root_dir=str(tmp_path))) == 0  # latest sweep
    assert (results / "reproduction" / "seed0-0.json").read_text() == "{}"  # a record of the study, not its report
    published = json.loads((results / "study.json").read_text())
    assert published["sweep_dir"] == "logs/study/fusion_study/2026-01-01_00-00-00" and published["seeds"] == [0, 1]
    assert published["finished_jobs"] == ["seed0-0", "seed0-1", "seed1-2"] and published["report_only"]
    assert published["depth_start"] == {"source": "the jobs' model.depth_init",
                                        "checkpoints": ["/m/data/depth_start/fp/depth_start_abc.ckpt"]}
    assert published["code_digest"] == code_digest(REPO) and published["config"] == "conf/study/default.yaml"
    assert published["jobs_trained_by"] == {"commit": ["b6c3f24"], "code_digest": ["c98dba6025285611"]}
    assert (results / "report.md").read_text() == (sweep / "report.md").read_text()
    assert not (results / "stale.txt").exists() and sorted(p.name for p in (results / "jobs").iterdir()) == \
        published["finished_jobs"]


def test_a_resumed_study_reports_a_start_from_its_kept_record_once_the_cache_is_gone(tmp_path: Path) -> None:
    """The start's depth_start.json is kept with the job records; on another checkout (no start cache)
    the report still counts what the start cost."""
    from fusionvo.study.records import STARTS_DIR, keep_start_record
    from fusionvo.study.runner import run
    from fusionvo.study.spec import Options, load_study

    root, results = tmp_path / "checkout", tmp_path / "checkout" / "experiments" / "results" / "fusion_study"
    cache = root / "data" / "depth_start" / "fp01"
    cache.mkdir(parents=True)
    (cache / "depth_start.json").write_text(json.dumps({"train_seconds": 3600.0, "checkpoint": str(cache / "x.ckpt"),
                                                        "config": {"trainer": {"max_steps": 100}}}))
    from fusionvo.report.sources import START_COPIES

    assert START_COPIES == STARTS_DIR  # where the report looks for what the study keeps
    kept = keep_start_record(cache / "depth_start_abc.ckpt", results / STARTS_DIR, root)
    assert kept == results / STARTS_DIR / "fp01.json" and json.loads(kept.read_text())["checkpoint"] == \
        "data/depth_start/fp01/x.ckpt"
    assert keep_start_record(tmp_path / "given.ckpt", results / STARTS_DIR) is None  # no record beside it
    block = {"09": {"ate_rmse": 1.0, "t_rel": 2.0, "r_rel": 3.0, "rpe_trans": 0.1, "rpe_rot": 0.2}}
    for num, fusion in enumerate(["rgb", "mlf"]):
        (results / "jobs" / f"seed0-{num}").mkdir(parents=True)
        (results / "jobs" / f"seed0-{num}" / "metrics.json").write_text(json.dumps(
            {"fusion": fusion, "variant": fusion, "seed": 0, "status": "ok", "test": {**block, "average": block["09"]},
             "train_seconds": 1800.0, "depth_init": "data/depth_start/fp01/depth_start_abc.ckpt"}))
    shutil.rmtree(root / "data")  # a new checkout: the start cache is gone, its record is kept
    sweep = root / "logs" / "study" / "fusion_study" / "2026-01-01_00-00-00"
    study, _, _ = load_study()
    assert run(study, Options(report_only=True, resume=True, sweep_dir=str(sweep), root_dir=str(root))) == 0
    assert (sweep / STARTS_DIR / "fp01.json").is_file()
    cost = next(line for line in (results / "report.md").read_text().splitlines() if line.startswith("Cost:"))
    assert "2 jobs trained for 1.00 h" in cost and "1 depth start for 1.00 h" in cost, cost
    assert "no depth_start.json" not in cost and (results / STARTS_DIR / "fp01.json").is_file()
    assert not [p for p in results.rglob(".*") if p.name != ".hydra"]  # every file renamed into place


# ----------------------------------------------------------------------------------- one commit


def test_a_study_commit_trains_from_a_worktree_of_it(tmp_path: Path) -> None:
    """A worktree of the commit (made once, then reused), whose package and configs the jobs and the
    shared start run."""
    import torch

    from fusionvo.study import compose_job, compose_pretrain_config, depth_start_fingerprint, jobs, load_study
    from fusionvo.study.checkout import study_code
    from fusionvo.study.runner import resolve_start
    from fusionvo.utils.provenance import code_digest

    if shutil.which("git") is None:
        pytest.skip("no git on this machine")
    repo, root = tmp_path / "repo", tmp_path / "root"
    shutil.copytree(CONF_DIR, repo / "conf")
    shutil.copytree(REPO / "src" / "fusionvo", repo / "src" / "fusionvo", ignore=shutil.ignore_patterns("__pycache__"))
    pretrain = repo / "conf" / "experiment" / "depth_pretrain.yaml"  # the commit's start: 3 steps
    assert "max_steps: 3400" in pretrain.read_text()
    pretrain.write_text(pretrain.read_text().replace("max_steps: 3400", "max_steps: 3"))
    git = ["git", "-c", "user.name=study", "-c", "user.email=study@example.org", "-c", "commit.gpgsign=false"]
    for command in (["init", "-q"], ["add", "-A"], ["commit", "-q", "-m", "the study's code"]):
        subprocess.run([*git, *command], cwd=repo, check=True, capture_output=True)
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    code = study_code("HEAD", repo=repo, under=root / "logs" / "study" / "worktrees")
    assert code.worktree and code.commit == sha and code.root == root / "logs" / "study" / "worktrees" / sha
    assert code.conf_dir == code.root / "conf" and code.digest() == code_digest(code.root) != code_digest(REPO)
    assert study_code(sha[:10], repo=repo, under=code.root.parent) == code  # reused
    assert code.env()["PYTHONPATH"].split(os.pathsep)[0] == str(code.root / "src")
    with pytest.raises(ValueError, match="study.commit=nope: no such commit"):
        study_code("nope", repo=repo, under=code.root.parent)
    study, _, _ = load_study([f"study.commit={sha}"])
    assert compose_job(jobs(study, None)[0], code.conf_dir, root).trainer.max_steps == 700
    # the start is composed and found by the worktree's code: its 3-step config names this cache entry
    fingerprint = depth_start_fingerprint(compose_pretrain_config(["trainer.max_steps=3"], root))
    cached = root / "data" / "depth_start" / fingerprint
    cached.mkdir(parents=True)
    torch.save({"state_dict": {"depth_net.w": torch.ones(1)}}, cached / "depth_start.ckpt")
    (cached / "depth_start.json").write_text(json.dumps({"fingerprint": fingerprint}))
    ckpt, record = resolve_start(study, root, code)
    assert ckpt.parent == cached and ckpt.name.startswith("depth_start_") and record["reused"]


def test_each_job_is_handed_on_as_soon_as_it_is_archived_while_its_multirun_goes_on(tmp_path: Path) -> None:
    """The study's held-out test of a job runs when the job ends, not when its seed does: a study stopped
    between two jobs keeps the first one's test."""
    from fusionvo.study.runner import run_archiving

    sweep, jobs = tmp_path / "sweep", tmp_path / "jobs"
    go = tmp_path / "go"  # the second job starts only once the first one has been handed on
    script = ("import json, pathlib, sys, time\n"
              "for name in ('seed0-0', 'seed0-1'):\n"
              "    job = pathlib.Path(sys.argv[1]) / name\n"
              "    job.mkdir(parents=True)\n"
              "    (job / 'metrics.json').write_text(json.dumps({'status': 'ok'}))\n"
              "    deadline = time.monotonic() + 60\n"
              "    while name == 'seed0-0' and not pathlib.Path(sys.argv[2]).exists() and time.monotonic() < deadline:\n"
              "        time.sleep(0.05)\n")
    seen: list[tuple[list[str], bool]] = []

    def on_kept(names: list[str]) -> None:
        seen.append((names, not (sweep / "seed0-1").exists()))  # True: handed on while the multirun goes on
        go.touch()

    assert run_archiving([sys.executable, "-c", script, str(sweep), str(go)], sweep, jobs, tmp_path,
                         on_kept=on_kept, every=0.2) == 0
    assert seen == [(["seed0-0"], True), (["seed0-1"], False)]
    assert sorted(p.name for p in jobs.iterdir()) == ["seed0-0", "seed0-1"]
