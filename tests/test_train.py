"""End-to-end training on a tiny generated dataset: every fusion, multiruns, resume after SIGKILL,
DDP on CPU, determinism, dashboards, the non-finite guard and the config errors."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import TINY_SIZE, compose_train, run_train_cli, tiny_train_overrides
from fusionvo.builders import build_system, build_trainer
from fusionvo.geometry import invert_transform, pose_vec_to_mat
from fusionvo.train import train

FUSIONS = ("rgb", "depth", "early", "late", "middle", "mlf", "attention")
LOSS_TERMS = ("train/loss", "train/photometric", "train/geometric", "train/smoothness", "train/regulariser")


def read_csv_metrics(run_dir: Path) -> list[dict[str, str]]:
    text = (run_dir / "csv" / "metrics.csv").read_text()
    if not text.endswith("\n"):  # a run SIGKILLed while the logger rewrote the file: drop the cut row
        text = text[: text.rfind("\n") + 1]
    return list(csv.DictReader(text.splitlines()))


def losses_by_step(run_dir: Path) -> dict[int, float]:
    return {int(r["step"]): float(r["train/loss"]) for r in read_csv_metrics(run_dir) if r.get("train/loss")}


def load_metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


def state_dict_of(ckpt: Path) -> dict[str, torch.Tensor]:
    return torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]


# ------------------------------------------------------------------------------- every fusion


@pytest.mark.parametrize("fusion", FUSIONS)
def test_each_fusion_trains_validates_tests_and_writes_the_run_dir(fusion: str, tiny_dataset: Path,
                                                                   tmp_path: Path) -> None:
    from fusionvo.checkpoint import load_model_checkpoint
    from fusionvo.trajectory import load_kitti_poses

    run_dir = tmp_path / fusion
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), f"fusion={fusion}", "callbacks.last_checkpoint=null"]
    cfg = compose_train(overrides, run_dir=run_dir)
    record = train(cfg)

    metrics = load_metrics(run_dir)
    assert metrics["status"] == "ok" and metrics["error"] is None and metrics["fusion"] == fusion
    assert metrics["best_val"]["step"] == 1 and metrics["best_val"]["epoch"] == 0
    assert math.isfinite(metrics["best_val"]["average"]["ate_rmse"])
    test = metrics["test"]
    assert set(test) == {"04", "average"}
    for key in ("ate_rmse", "rpe_trans", "rpe_rot"):
        assert math.isfinite(test["04"][key]) and test["average"][key] == pytest.approx(test["04"][key])
    assert test["04"]["t_rel"] is None  # 8 frames (~8 m) hold no 100 m sub-sequence: NaN -> null
    assert set(metrics["baseline_straight"]) == {"04", "average"}
    assert metrics["train_seconds"] > 0 and record.fusion == fusion
    assert metrics["train_steps"] == 1 and metrics["cut_short"] is None  # the full step budget

    poses, _ = load_kitti_poses(run_dir / "trajectories" / "04.txt")
    assert poses.shape == (8, 4, 4) and np.isfinite(poses).all()
    assert np.allclose(poses[0], np.eye(4))
    assert (run_dir / "plots" / "trajectory_04.png").stat().st_size > 0
    assert (run_dir / "config.yaml").is_file()

    rows = read_csv_metrics(run_dir)
    logged = {k for r in rows for k, v in r.items() if v}
    assert set(LOSS_TERMS) <= logged
    assert {"val/t_rel_avg", "val/ate_rmse_avg", "val/ate_rmse/03", "test/ate_rmse/04", "lr-Adam"} <= logged
    step0 = next(r for r in rows if r.get("train/loss"))
    assert all(math.isfinite(float(step0[k])) for k in LOSS_TERMS)
    assert (float(step0["train/regulariser"]) != 0.0) == (fusion == "mlf")  # the CE regulariser: mlf only
    # the depth net's health is on the dashboards: a sigmoid disparity's mean, spread and saturated share
    assert 0.0 < float(step0["train/disp_mean"]) < 1.0 and float(step0["train/disp_cv"]) > 0.0
    assert 0.0 <= float(step0["train/disp_saturated"]) <= 1.0 and float(step0["train/translation"]) > 0.0
    assert any(k.startswith("exchange/") for k in logged) == (fusion == "mlf")
    images = {p.name.rsplit("_", 1)[0] for p in (run_dir / "csv" / "images").glob("*.png")}
    assert {"train_input", "train_disparity", "train_warped_prev", "train_automask", "val_input",
            "val_disparity"} <= images

    # best.ckpt rebuilds both nets without Hydra and reproduces the written trajectory's first motion
    best = run_dir / "checkpoints" / "best.ckpt"
    assert metrics["checkpoint"] == str(best)  # the test stage used the validation's choice
    depth_net, pose_net, meta = load_model_checkpoint(best)
    assert meta["pose_net"]["name"] == fusion and meta["image_size"] == list(TINY_SIZE)
    from fusionvo.data import KittiOdometryDataModule

    dm = KittiOdometryDataModule(tiny_dataset, *TINY_SIZE, num_workers=0, cache_images=False)
    dm.setup("test")
    pair = dm.eval_dataset("test")[0]
    frames = torch.as_tensor(pair["frames"])[None]
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        disp = depth_net(frames.flatten(0, 1)).disp[0]
        vec = pose_net(frames[:, 0], frames[:, 1], disp[:1], disp[1:])
    motion = invert_transform(pose_vec_to_mat(vec.float(), pose_net.rotation))[0].double().numpy()
    np.testing.assert_allclose(motion, poses[1], atol=2e-3)


def test_nonfinite_loss_skips_the_step_and_training_goes_on(tiny_dataset: Path, tmp_path: Path) -> None:
    from hydra.utils import instantiate
    from lightning.pytorch.callbacks import Callback

    class Snapshots(Callback):
        def __init__(self) -> None:
            self.weights: list[torch.Tensor] = []

        def _take(self, pl_module) -> None:
            self.weights.append(torch.cat([p.detach().flatten().clone() for p in pl_module.parameters()]))

        def on_train_start(self, trainer, pl_module) -> None:
            self._take(pl_module)

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            self._take(pl_module)

    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=2), "fusion=rgb", "debug_nan_steps=[0]",
                 "trainer.limit_val_batches=0", "test=false", "callbacks.last_checkpoint=null",
                 "callbacks.image_panels=null"]
    cfg = compose_train(overrides, run_dir=tmp_path)
    system = build_system(cfg)
    trainer = build_trainer(cfg)
    snapshots = Snapshots()
    trainer.callbacks.append(snapshots)
    trainer.fit(system, datamodule=instantiate(cfg.data))

    assert trainer.global_step == 2
    initial, after_nan, after_next = snapshots.weights
    assert torch.equal(initial, after_nan)  # the NaN step changed nothing
    assert not torch.equal(after_nan, after_next) and torch.isfinite(after_next).all()  # training went on
    adam_steps = {int(s["step"]) for s in trainer.optimizers[0].state.values()}
    assert adam_steps == {1}  # Adam's moments saw one update, not two
    skipped = [float(r["train/skipped_steps"]) for r in read_csv_metrics(tmp_path) if r.get("train/skipped_steps")]
    assert skipped == [1.0, 1.0]
    losses = [r["train/loss"] for r in read_csv_metrics(tmp_path) if r.get("train/loss")]
    assert len(losses) == 1 and math.isfinite(float(losses[0]))  # only the finite step is logged


def test_pose_lr_scale_gives_the_pose_net_its_own_scheduled_learning_rate(tiny_dataset: Path, tmp_path: Path) -> None:
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf", "model.pose_lr_scale=10",
                 "model.scheduler_interval=step", "model.scheduler.milestones=[1]"]
    system = build_system(compose_train(overrides, run_dir=tmp_path))
    config = system.configure_optimizers()
    optimizer, scheduler = config["optimizer"], config["lr_scheduler"]["scheduler"]
    depth_group, pose_group = optimizer.param_groups
    assert {id(p) for p in pose_group["params"]} == {id(p) for p in system.pose_net.parameters()}
    grouped = [id(p) for g in optimizer.param_groups for p in g["params"]]
    assert sorted(grouped) == sorted(id(p) for p in system.parameters())  # each parameter exactly once
    assert (depth_group["lr"], pose_group["lr"]) == pytest.approx((1e-4, 1e-3))
    optimizer.step()
    scheduler.step()  # the milestone halves both
    assert (depth_group["lr"], pose_group["lr"]) == pytest.approx((5e-5, 5e-4))
    with pytest.raises(ValueError, match="pose_lr_scale"):
        build_system(compose_train([*overrides[:-3], "model.pose_lr_scale=0"], run_dir=tmp_path))


def test_select_on_drives_best_val_and_the_checkpoint_monitor(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = compose_train(["experiment=synthetic_quick"], run_dir=tmp_path)
    assert cfg.model.select_on == "rpe_rot" and cfg.callbacks.model_checkpoint.monitor == "val/rpe_rot_avg"
    assert compose_train([], run_dir=tmp_path).callbacks.model_checkpoint.monitor == "val/t_rel_avg"
    with pytest.raises(ValueError, match="model.select_on='loss': expected one of"):
        build_system(compose_train([*tiny_train_overrides(tiny_dataset), "model.select_on=loss"], run_dir=tmp_path))

    # 4 steps, validation after steps 2 and 4: best_val follows rpe_rot, not t_rel
    run_dir = tmp_path / "run"
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=4), "fusion=rgb", "trainer.val_check_interval=2",
                 "model.select_on=rpe_rot", "callbacks.image_panels=null", "test=false"]
    record = train(compose_train(overrides, run_dir=run_dir))
    rows = [r for r in read_csv_metrics(run_dir) if r.get("val/rpe_rot_avg")]
    # (the logger's step of a validation is the global step before it: 1 and 3)
    by_step = {int(r["step"]) + 1: float(r["val/rpe_rot_avg"]) for r in rows}
    assert sorted(by_step) == [2, 4]
    best_step = min(by_step, key=by_step.get)
    assert record.best_val["step"] == best_step
    assert record.best_val["average"]["rpe_rot"] == pytest.approx(by_step[best_step], rel=1e-6)


def test_channels_last_keeps_the_same_parameters_in_oneDNN_layout(tiny_dataset: Path, tmp_path: Path) -> None:
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf"]
    plain = build_system(compose_train([*overrides, "model.channels_last=false"], run_dir=tmp_path))
    fast = build_system(compose_train(overrides, run_dir=tmp_path))  # the default: on
    convs = [p for n, p in fast.named_parameters() if p.dim() == 4]
    assert convs and all(p.is_contiguous(memory_format=torch.channels_last) for p in convs)
    assert not all(p.is_contiguous() for p in convs)
    assert all(p.is_contiguous() for n, p in plain.named_parameters())
    torch.manual_seed(0)
    frames = torch.rand(2, 2, 3, *TINY_SIZE)
    with torch.no_grad():
        fast.load_state_dict(plain.state_dict())
        assert torch.allclose(fast.eval()(frames), plain.eval()(frames), atol=1e-5)


def test_training_poses_tell_a_temporal_order_net_which_source_is_previous(tiny_dataset: Path, tmp_path: Path) -> None:
    """A converted release net sees time-ordered pairs: the t−1 source must be fed as [t−1, t] and inverted."""
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=early", "+fusion.pose_net.temporal_order=true"]
    system = build_system(compose_train(overrides, run_dir=tmp_path)).eval()
    h, w = TINY_SIZE
    g = torch.Generator().manual_seed(0)
    rgb = [torch.rand(2, 3, h, w, generator=g) for _ in range(3)]
    disp = [torch.rand(2, 1, h, w, generator=g) for _ in range(3)]
    with torch.no_grad():
        prev, nxt = system.predict_poses(rgb[1], [rgb[0], rgb[2]], disp[1], [disp[0], disp[2]], source_is_previous=[True, False])
        raw_prev = system.pose_net(rgb[0], rgb[1], disp[0], disp[1])  # the net's own order [t−1, t]: T_t−1→t
        raw_next = system.pose_net(rgb[1], rgb[2], disp[1], disp[2])
    from fusionvo.geometry import invert_transform, pose_vec_to_mat
    torch.testing.assert_close(prev, invert_transform(pose_vec_to_mat(raw_prev)), atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(nxt, pose_vec_to_mat(raw_next), atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="one flag per source"):
        system.predict_poses(rgb[1], [rgb[0], rgb[2]], disp[1], [disp[0], disp[2]], source_is_previous=[True])


def test_training_lowers_the_loss_on_held_out_frames(tiny_dataset: Path, tmp_path: Path) -> None:
    """A trained model beats the untrained one on snippets of the validation sequence it never saw."""
    from hydra.utils import instantiate
    from torch.utils.data import default_collate

    from fusionvo.data.datamodule import finish_train_batch
    from fusionvo.data.kitti import SnippetDataset

    overrides = [*tiny_train_overrides(tiny_dataset, batch_size=4, max_steps=40), "data.width=128", "fusion=mlf",
                 "fusion.pose_net.antisymmetric=true", "model.pose_lr_scale=3", "model.optimizer.lr=2e-4",
                 "trainer.limit_val_batches=0", "test=false", "callbacks.last_checkpoint=null",
                 "callbacks.model_checkpoint=null", "callbacks.image_panels=null"]
    cfg = compose_train(overrides, run_dir=tmp_path)
    system, datamodule = build_system(cfg), instantiate(cfg.data)
    datamodule.prepare_data()
    datamodule.setup("fit")
    held_out = SnippetDataset(datamodule._load_split("val"))  # no flips, no jitter
    batch = finish_train_batch(default_collate([held_out[i] for i in range(len(held_out))]))

    def held_out_photometric() -> float:
        system.train()  # batch statistics in both measurements
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            frames = batch["frames"]
            disps = system.predict_disparities(frames)
            poses = system.predict_poses(frames[:, 1], [frames[:, 0], frames[:, 2]], disps[0][:, 1],
                                         [disps[0][:, 0], disps[0][:, 2]], source_is_previous=[True, False])
            out = system.loss(target=frames[:, 1], sources=[frames[:, 0], frames[:, 2]],
                              target_disps=[d[:, 1] for d in disps], source_disps=[[d[:, 0] for d in disps],
                              [d[:, 2] for d in disps]], poses=poses, K=batch["K"])
        return float(out.photometric)

    torch.manual_seed(0)
    before = held_out_photometric()
    build_trainer(cfg).fit(system, datamodule=datamodule)
    after = held_out_photometric()
    print(f"held-out photometric error: untrained {before:.4f}, after 40 steps {after:.4f}")
    assert after < 0.9 * before, (before, after)  # measured: 0.113 -> 0.097 (64x128: two thirds of the step)


def test_a_failing_single_run_exits_non_zero_with_one_clear_line(tmp_path: Path) -> None:
    empty_root = tmp_path / "kitti"
    empty_root.mkdir()  # exists (passes validate_config) but holds no sequences/: bad input found mid-run
    run_dir = tmp_path / "run"
    result = run_train_cli(["data=kitti", f"data.root={empty_root}", f"hydra.run.dir={run_dir}"], cwd=tmp_path)
    assert result.returncode == 2, result.stdout[-2000:] + result.stderr[-2000:]
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and str(empty_root) in errors[0] and "sequences" in errors[0], result.stderr
    assert result.stderr.strip().endswith(errors[0]) and "Traceback" not in result.stderr
    metrics = load_metrics(run_dir)
    assert metrics["status"] == "failed" and str(empty_root) in metrics["error"]


# ---------------------------------------------------------------------------------- multirun


def test_multirun_records_every_job_and_a_failure_does_not_stop_the_others(tiny_multirun: Path) -> None:
    jobs = sorted((p for p in tiny_multirun.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))
    assert len(jobs) == 4
    seen = set()
    for job in jobs:
        metrics = load_metrics(job)
        overrides = (job / ".hydra" / "overrides.yaml").read_text()
        failed = "debug_nan_steps=[0]" in overrides
        seen.add((metrics["fusion"], failed))
        if failed:
            assert metrics["status"] == "failed"
            assert "NonFiniteLossError" in metrics["error"] and "consecutive" in metrics["error"]
            assert metrics["test"] is None
        else:
            assert metrics["status"] == "ok" and metrics["error"] is None
            assert math.isfinite(metrics["test"]["average"]["ate_rmse"])
            assert (job / "trajectories" / "04.txt").is_file()
        assert (job / ".hydra" / "config.yaml").is_file()
    assert seen == {("rgb", False), ("rgb", True), ("mlf", False), ("mlf", True)}


# ------------------------------------------------------------------- resume, determinism, DDP


def _resume_overrides(root: Path) -> list[str]:
    # 3 batches per epoch, 6 steps = 2 epochs, last.ckpt every 2 steps (step 2 is mid-epoch 0)
    # with the weight EMA on, so that its state must survive the kill as well
    return [*tiny_train_overrides(root, max_steps=6), "fusion=rgb", "trainer.limit_train_batches=3", "model.ema_decay=0.9",
            "trainer.limit_val_batches=0", "test=false", "callbacks.image_panels=null"]


@pytest.fixture(scope="module")
def resume_runs(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """unbroken: a full run; killed: the same run SIGKILLed after its first last.ckpt; resumed: a copy of
    the killed run's directory, run again with ``resume_interrupted=true`` (what a study does with the job
    in flight when it was cut off): it goes on from that last.ckpt."""
    base = tmp_path_factory.mktemp("resume")
    dirs = {name: base / name for name in ("unbroken", "killed", "resumed")}
    overrides = _resume_overrides(tiny_dataset)
    result = run_train_cli([*overrides, f"hydra.run.dir={dirs['unbroken']}"], cwd=base)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "fusionvo.train", *overrides, f"hydra.run.dir={dirs['killed']}"],
                            cwd=base, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = dirs["killed"] / "checkpoints" / "last.ckpt"

    def killable() -> bool:
        # Lightning logs a step's metrics after the checkpoint callback of that step has run, so
        # last.ckpt (step 2) appears before the loss of step 1 reaches metrics.csv: wait for both.
        if not last.exists() or not (dirs["killed"] / "csv" / "metrics.csv").exists():
            return False
        return len(losses_by_step(dirs["killed"])) >= 2

    deadline = time.monotonic() + 240
    while not killable() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    killed_at = torch.load(last, map_location="cpu", weights_only=False)["global_step"]
    assert 0 < killed_at < 6

    shutil.copytree(dirs["killed"], dirs["resumed"])
    result = run_train_cli([*overrides, "resume_interrupted=true", f"hydra.run.dir={dirs['resumed']}"], cwd=base)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return dirs


def test_a_killed_run_run_again_goes_on_from_its_last_checkpoint_and_keeps_its_curve(
        resume_runs: dict[str, Path]) -> None:
    killed_at = torch.load(resume_runs["killed"] / "checkpoints" / "last.ckpt", map_location="cpu",
                           weights_only=False)["global_step"]
    record = load_metrics(resume_runs["resumed"])
    assert record["status"] == "ok" and record["resumed_from_step"] == killed_at and record["train_steps"] == 6
    assert load_metrics(resume_runs["unbroken"])["resumed_from_step"] is None
    before = resume_runs["resumed"] / "csv" / f"metrics.before_step_{killed_at}.csv"
    with before.open(newline="") as f:
        earlier = {int(r["step"]): float(r["train/loss"]) for r in csv.DictReader(f) if r.get("train/loss")}
    killed = losses_by_step(resume_runs["killed"])
    assert earlier == {step: loss for step, loss in killed.items() if step < killed_at} and earlier
    assert "resume_interrupted: going on from" in (resume_runs["resumed"] / "train.log").read_text()


def test_resume_interrupted_takes_only_a_last_checkpoint_of_the_same_config(tiny_dataset: Path,
                                                                          tmp_path: Path) -> None:
    from fusionvo.run_record import interrupted_checkpoint
    from fusionvo.utils.run_files import write_resolved_config

    base = [*_resume_overrides(tiny_dataset), "resume_interrupted=true"]
    cfg = compose_train(base, run_dir=tmp_path)
    assert interrupted_checkpoint(cfg) is None  # nothing there
    write_resolved_config(tmp_path, cfg)
    (tmp_path / "checkpoints").mkdir()
    torch.save({"state_dict": {}, "optimizer_states": [], "loops": {}, "global_step": 0},
               tmp_path / "checkpoints" / "last.ckpt")  # a readable resume point (an empty file is refused)
    assert interrupted_checkpoint(cfg) == tmp_path / "checkpoints" / "last.ckpt"
    assert interrupted_checkpoint(compose_train([*base, "seed=1"], run_dir=tmp_path)) is None  # another config
    assert interrupted_checkpoint(compose_train([*base, "resume_interrupted=false"], run_dir=tmp_path)) is None
    assert interrupted_checkpoint(compose_train([*base, "train=false"], run_dir=tmp_path)) is None
    given = compose_train([*base, f"ckpt_path={tmp_path / 'other.ckpt'}"], run_dir=tmp_path)
    assert interrupted_checkpoint(given) is None  # an explicit ckpt_path wins


def test_run_killed_mid_epoch_and_resumed_ends_with_the_same_weights(resume_runs: dict[str, Path]) -> None:
    killed = torch.load(resume_runs["killed"] / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert killed["loops"]["fit_loop"]["epoch_loop.batch_progress"]["current"]["completed"] % 3 != 0  # mid-epoch
    unbroken = torch.load(resume_runs["unbroken"] / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    resumed = torch.load(resume_runs["resumed"] / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert unbroken["global_step"] == resumed["global_step"] == 6 and resumed["epoch"] == unbroken["epoch"]
    assert unbroken["state_dict"].keys() == resumed["state_dict"].keys()
    for key, value in unbroken["state_dict"].items():
        assert torch.equal(value, resumed["state_dict"][key]), key
    for a, b in zip(unbroken["optimizer_states"][0]["state"].values(), resumed["optimizer_states"][0]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    assert unbroken["fusionvo_ema"]["num_updates"] == resumed["fusionvo_ema"]["num_updates"] == 6
    for key, value in unbroken["fusionvo_ema"]["average"].items():
        assert torch.equal(value, resumed["fusionvo_ema"]["average"][key]), key


def test_fixed_seed_gives_identical_losses(resume_runs: dict[str, Path]) -> None:
    unbroken = losses_by_step(resume_runs["unbroken"])
    killed = losses_by_step(resume_runs["killed"])  # an independent run of the same config
    resumed = losses_by_step(resume_runs["resumed"])
    assert sorted(unbroken) == list(range(6))
    assert len(killed) >= 2 and len(set(unbroken.values())) == 6
    for step, loss in killed.items():
        assert loss == unbroken[step], step  # bit-identical, not approximately equal
    killed_at = torch.load(resume_runs["killed"] / "checkpoints" / "last.ckpt", map_location="cpu",
                           weights_only=False)["global_step"]
    assert min(resumed) == killed_at and max(resumed) == 5  # the resumed run logged every step after the kill
    for step, loss in resumed.items():
        assert loss == unbroken[step], step


def test_ddp_cpu_gives_the_same_test_metrics_as_one_process(resume_runs: dict[str, Path], tiny_dataset: Path,
                                                           tmp_path: Path) -> None:
    ckpt = resume_runs["unbroken"] / "checkpoints" / "last.ckpt"
    common = [*tiny_train_overrides(tiny_dataset), "fusion=rgb", "train=false", f"ckpt_path={ckpt}",
              "trainer.precision=32-true"]
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    result = run_train_cli([*common, f"hydra.run.dir={single}"], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    result = run_train_cli([*common, "trainer=ddp_cpu", f"hydra.run.dir={ddp}"], cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    one, two = load_metrics(single), load_metrics(ddp)
    assert one["status"] == two["status"] == "ok"
    for seq in ("04", "average"):
        for key in ("ate_rmse", "rpe_trans", "rpe_rot"):
            assert two["test"][seq][key] == pytest.approx(one["test"][seq][key], rel=1e-4, abs=1e-7), (seq, key)
    np.testing.assert_allclose(np.loadtxt(ddp / "trajectories" / "04.txt"),
                               np.loadtxt(single / "trajectories" / "04.txt"), atol=1e-5)


# ---------------------------------------------------------------------------- dashboards, sweeps


def test_every_dashboard_writes_into_the_run_dir(tiny_dataset: Path, tmp_path: Path) -> None:
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), "fusion=rgb", "logger=many", "test=false",
                 "callbacks.last_checkpoint=null", "callbacks.model_checkpoint=null"]
    train(compose_train(overrides, run_dir=tmp_path))
    assert (tmp_path / "csv" / "metrics.csv").is_file()
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1, "wandb offline run folder missing"
    (record,) = runs[0].glob("run-*.wandb")  # what `wandb sync` uploads later
    content = record.read_bytes()
    assert b"rgb-seed0" in content  # run name = fusion-seed
    assert b"experiment_name" in content and b'"name":"rgb"' in content  # the composed config
    assert list((runs[0] / "files" / "media" / "images").rglob("*.png"))  # the logged images


def test_optuna_sweep_through_the_submitit_local_launcher(tiny_dataset: Path, tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    args = ["hparams_search=mlf_optuna", "hydra/launcher=local", "hydra.sweeper.n_trials=2",
            "optimized_metric=ate_rmse", *tiny_train_overrides(tiny_dataset, max_steps=1), "test=false",
            "callbacks.image_panels=null", "callbacks.last_checkpoint=null", "callbacks.model_checkpoint=null",
            f"hydra.sweep.dir={sweep_dir}"]
    result = run_train_cli(args, cwd=tmp_path, timeout=400)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    from omegaconf import OmegaConf

    results = OmegaConf.load(sweep_dir / "optimization_results.yaml")
    assert set(results.best_params) == {"model.loss.lambda_gc", "model.loss.lambda_smooth", "fusion.lambda_reg",
                                        "model.loss.alpha", "fusion.pose_net.threshold"}
    values = []
    for job in ("0", "1"):
        metrics = load_metrics(sweep_dir / job)
        assert metrics["status"] == "ok" and metrics["fusion"] == "mlf"
        values.append(metrics["best_val"]["average"]["ate_rmse"])
    assert results.best_value == pytest.approx(min(values))
    assert list((sweep_dir / ".submitit").iterdir())  # the jobs went through submitit


# ---------------------------------------------------------------------------- config errors


# one real process here; tests/test_fault_injection.py holds the other bad inputs, run in-process
@pytest.mark.parametrize("args,message", [(["fusion=rgbd"], "error: unknown fusion option 'rgbd'")])
def test_config_errors_are_one_line_and_exit_code_2(args: list[str], message: str, tmp_path: Path) -> None:
    result = run_train_cli([*args, f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path, timeout=120)
    assert result.returncode == 2, result.stdout[-2000:] + result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), result.stderr


# ------------------------------------------------------------------------------ small pieces


def test_val_pairs_run_the_depth_net_once_per_frame(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.inference import consecutive_pairs, pair_disparities

    system = build_system(compose_train([*tiny_train_overrides(tiny_dataset), "fusion=rgb"], run_dir=tmp_path)).eval()
    calls = []
    system.depth_net.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    torch.manual_seed(0)
    clip = torch.rand(5, 3, *TINY_SIZE)
    pairs = torch.stack([clip[:-1], clip[1:]], dim=1)  # 4 consecutive pairs, 5 distinct frames
    consecutive = {"frames": pairs, "seq_id": torch.zeros(4, dtype=torch.long), "index": torch.arange(4)}
    shuffled = {**consecutive, "index": torch.tensor([0, 2, 1, 3])}  # e.g. a DDP shard: not consecutive
    with torch.no_grad():
        fast, general = (pair_disparities(system.depth_net, b["frames"], consecutive_pairs(b["seq_id"], b["index"]))
                         for b in (consecutive, shuffled))
    assert calls == [5, 8]
    assert fast.shape == (4, 2, 1, *TINY_SIZE)
    torch.testing.assert_close(fast, general, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(fast[1:, 0], fast[:-1, 1], rtol=0, atol=0)  # frame t+1 of pair t = frame t of t+1


def test_straight_motion_baseline_is_exact_on_straight_ground_truth() -> None:
    from fusionvo.trajectory import chain_relative_poses
    from fusionvo.utils.run_files import straight_motion_baseline, straight_motion_trajectory

    steps = np.broadcast_to(np.eye(4), (199, 4, 4)).copy()
    steps[:, 2, 3] = 0.9
    straight = chain_relative_poses(steps)
    turning = steps.copy()
    angle = np.deg2rad(0.5)  # a gentle left turn of 0.5° per frame
    turning[:, 0, 0] = turning[:, 2, 2] = np.cos(angle)
    turning[:, 0, 2], turning[:, 2, 0] = np.sin(angle), -np.sin(angle)
    curve = chain_relative_poses(turning)
    np.testing.assert_allclose(straight_motion_trajectory(curve)[-1, 2, 3], 0.9 * 199, rtol=1e-9)
    result = straight_motion_baseline({"00": straight, "01": curve})
    assert result["00"]["ate_rmse"] < 1e-9 and result["00"]["t_rel"] < 1e-6
    assert result["01"]["ate_rmse"] > 1.0 and result["01"]["r_rel"] > 10.0  # a straight line misses a 100° arc
    assert result["average"]["ate_rmse"] == pytest.approx((result["00"]["ate_rmse"] + result["01"]["ate_rmse"]) / 2)


def test_a_run_stopped_by_max_time_before_max_steps_says_so() -> None:
    from fusionvo.run_record import cut_short_note

    guard = {"max_steps": 700, "max_time": "00:00:16:00"}
    note = cut_short_note(guard, 371)
    assert note == ("training stopped at step 371 of trainer.max_steps=700 (trainer.max_time=00:00:16:00): "
                    "53 % of the step budget")
    assert cut_short_note(guard, 700) is None  # the whole budget
    assert cut_short_note({"max_steps": -1, "max_time": None}, 5) is None  # an epoch budget: no step target
    assert "max_time" not in cut_short_note({"max_steps": 10, "max_time": None}, 4)  # e.g. an early stop


def test_the_data_preparation_inside_fit_is_recorded_apart_from_the_training_time(
        tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import fusionvo.data.synthetic

    def slow_generation(config, root) -> None:  # what a fresh clone's synthetic set costs, in miniature
        time.sleep(1.5)

    monkeypatch.setattr(fusionvo.data.synthetic, "ensure_synthetic_dataset", slow_generation)
    overrides = [o for o in tiny_train_overrides(tiny_dataset, max_steps=1) if o != "data.synthetic=null"]
    cfg = compose_train([*overrides, "fusion=rgb", "test=false", "callbacks.last_checkpoint=null",
                         "callbacks.image_panels=null"], run_dir=tmp_path)
    assert cfg.data.synthetic is not None  # so prepare_data "generates" (the tiny set is already there)
    started = time.perf_counter()
    train(cfg)
    whole = time.perf_counter() - started
    metrics = load_metrics(tmp_path)
    assert metrics["data_seconds"] >= 1.5  # the generation and the setup's frame caching
    assert 0 < metrics["train_seconds"] < whole - 1.5  # not in the training time
    assert metrics["train_seconds"] + metrics["data_seconds"] <= whole


def test_a_cli_run_prints_each_lightning_line_once_and_no_advertising(tiny_dataset: Path, tmp_path: Path) -> None:
    args = [*tiny_train_overrides(tiny_dataset, max_steps=1), "fusion=rgb", "test=false", "callbacks.last_checkpoint=null",
            "callbacks.image_panels=null", f"hydra.run.dir={tmp_path / 'run'}"]
    result = run_train_cli(args, cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    output = result.stdout + result.stderr
    assert output.count("Seed set to 0") == 1, output[-3000:]
    assert "💡" not in output and "litlogger" not in output
    assert "Seed set to 0" in (tmp_path / "run" / "train.log").read_text()  # Hydra's run log has it too


def test_model_alignment_reaches_the_validation_metric(tiny_dataset: Path, tmp_path: Path) -> None:
    values = {}
    for alignment in ("7dof", "none"):
        overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), "fusion=rgb", "test=false",
                     "callbacks.last_checkpoint=null", "callbacks.image_panels=null",
                     f"model.alignment={alignment}"]
        record = train(compose_train(overrides, run_dir=tmp_path / alignment))
        values[alignment] = record.best_val["average"]["ate_rmse"]
    # the same weights (same seed, one step): only the alignment differs, and 7-DoF can only lower the ATE
    assert values["7dof"] < values["none"]
