"""Every option of every config group composes, and its cheap parts instantiate."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from conftest import CONF_DIR, TINY_SIZE, compose_train, tiny_train_overrides
from fusionvo.config_checks import ConfigError, check_overrides, validate_config

GROUPS = ("fusion", "model", "trainer", "logger", "callbacks", "paths", "experiment", "hparams_search", "data")
FUSIONS = ("rgb", "depth", "early", "late", "middle", "mlf", "attention")


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def test_every_group_has_its_options() -> None:
    assert set(FUSIONS) <= set(options("fusion"))
    assert {"default", "cpu", "gpu", "ddp", "ddp_cpu"} <= set(options("trainer"))
    assert {"csv", "tensorboard", "wandb", "many"} <= set(options("logger"))
    assert {"paper_kitti", "fusion_study", "synthetic_quick"} <= set(options("experiment"))
    assert "mlf_optuna" in options("hparams_search")
    assert {"slurm", "local"} <= set(options("hydra/launcher"))


@pytest.mark.parametrize("group", GROUPS)
def test_every_option_composes_and_resolves(group: str, tmp_path: Path) -> None:
    for option in options(group):
        overrides = [f"{group}={option}"]
        if group != "data" and group != "experiment":
            overrides += ["data=kitti", f"data.root={tmp_path}"]
        if option == "paper_kitti":
            overrides += [f"data.root={tmp_path}"]
        cfg = compose_train(overrides, run_dir=tmp_path)
        container = OmegaConf.to_container(cfg, resolve=True)  # every interpolation resolves
        assert container["paths"]["output_dir"] == str(tmp_path)
        assert cfg.fusion.pose_net.height == cfg.data.height


@pytest.mark.parametrize("fusion", FUSIONS)
def test_fusion_configs_build_their_pose_net(fusion: str, tmp_path: Path) -> None:
    cfg = compose_train([f"fusion={fusion}", "data=kitti", f"data.root={tmp_path}",
                         f"data.height={TINY_SIZE[0]}", f"data.width={TINY_SIZE[1]}"], run_dir=tmp_path)
    net = instantiate(cfg.fusion.pose_net)
    assert type(net).name == fusion
    assert net.rotation == "axisangle" and net.output_scale == pytest.approx(0.01)
    h, w = TINY_SIZE
    with torch.no_grad():
        out = net.eval()(torch.rand(1, 3, h, w), torch.rand(1, 3, h, w), torch.rand(1, 1, h, w), torch.rand(1, 1, h, w))
    assert out.shape == (1, 6)
    # λ3 only where there are exchangeable BN scales
    assert (cfg.model.loss.lambda_reg > 0) == (fusion == "mlf") == bool(net.exchangeable_bn_scales())


def test_model_config_builds_depth_net_loss_and_optimiser(tmp_path: Path) -> None:
    cfg = compose_train(["data=kitti", f"data.root={tmp_path}"], run_dir=tmp_path)
    loss = instantiate(cfg.model.loss)
    assert (loss.lambda_gc, loss.lambda_smooth, loss.lambda_reg, loss.alpha) == (1e-2, 1e-3, 2e-5, 0.1)
    params = [torch.nn.Parameter(torch.zeros(2))]
    optimizer = instantiate(cfg.model.optimizer)(params)
    scheduler = instantiate(cfg.model.scheduler)(optimizer)
    assert isinstance(optimizer, torch.optim.Adam) and optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)
    for _ in range(20):
        optimizer.step()
        scheduler.step()
    assert optimizer.param_groups[0]["lr"] == pytest.approx(5e-5)  # dropped after epoch 20


@pytest.mark.parametrize("trainer", ["default", "cpu", "gpu", "ddp", "ddp_cpu"])
def test_trainer_configs_instantiate_on_cpu(trainer: str, tmp_path: Path) -> None:
    overrides = [f"trainer={trainer}", "data=kitti", f"data.root={tmp_path}", "trainer.accelerator=cpu",
                 "trainer.enable_progress_bar=false"]
    if trainer == "ddp":
        overrides.append("trainer.strategy.process_group_backend=gloo")
    cfg = compose_train(overrides, run_dir=tmp_path)
    built = instantiate(cfg.trainer, logger=False, callbacks=[])
    assert built.max_epochs == cfg.trainer.max_epochs
    assert built.num_devices == cfg.trainer.devices
    if trainer.startswith("ddp"):
        assert type(built.strategy).__name__ == "DDPStrategy"
        assert built.strategy._process_group_backend == "gloo"


@pytest.mark.parametrize("logger", ["csv", "tensorboard", "wandb", "many"])
def test_logger_configs_instantiate_into_the_run_dir(logger: str, tmp_path: Path) -> None:
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger, WandbLogger

    cfg = compose_train([f"logger={logger}", "data=kitti", f"data.root={tmp_path}", "fusion=rgb", "seed=3",
                         "experiment_name=study_x"], run_dir=tmp_path)
    built = {key: instantiate(node) for key, node in cfg.logger.items()}
    expected = {"csv": CSVLogger, "tensorboard": TensorBoardLogger, "wandb": WandbLogger}
    assert set(built) == ({"csv", "tensorboard", "wandb"} if logger == "many" else {logger})
    for key, obj in built.items():
        assert isinstance(obj, expected[key])
        assert Path(obj.save_dir) == tmp_path
    if "wandb" in built:
        wandb_cfg = cfg.logger.wandb
        assert wandb_cfg.offline is True
        assert (wandb_cfg.project, wandb_cfg.group, wandb_cfg.name) == ("fusionvo", "study_x", "rgb-seed3")


def test_callbacks_config_instantiates(tmp_path: Path) -> None:
    from lightning.pytorch.callbacks import ModelCheckpoint

    from fusionvo.callbacks import LastCheckpoint, NonFiniteLossGuard, RNGStateCallback

    cfg = compose_train(["data=kitti", f"data.root={tmp_path}"], run_dir=tmp_path)
    built = {key: instantiate(node) for key, node in cfg.callbacks.items()}
    best = built["model_checkpoint"]
    assert isinstance(best, ModelCheckpoint) and best.monitor == "val/t_rel_avg" and best.mode == "min"
    assert Path(best.dirpath) == tmp_path / "checkpoints" and best.filename == "best"
    last = built["last_checkpoint"]
    assert isinstance(last, LastCheckpoint) and last.filename == "last" and last._every_n_train_steps == 100
    assert isinstance(built["nonfinite_guard"], NonFiniteLossGuard)
    assert built["nonfinite_guard"].max_nonfinite_steps == 10
    assert isinstance(built["rng_state"], RNGStateCallback)


def test_datamodule_configs_instantiate_without_setup(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.data import KittiOdometryDataModule

    kitti = instantiate(compose_train(["data=kitti", f"data.root={tiny_dataset}"], run_dir=tmp_path).data)
    assert isinstance(kitti, KittiOdometryDataModule) and kitti.size == (192, 640) and kitti.batch_size == 12
    synthetic = instantiate(compose_train(["data=synthetic", f"paths.data_dir={tmp_path}"], run_dir=tmp_path).data)
    assert synthetic.synthetic is not None and str(synthetic.root).startswith(str(tmp_path))


def test_paper_kitti_holds_the_papers_numbers(tmp_path: Path) -> None:
    cfg = compose_train(["experiment=paper_kitti", f"data.root={tmp_path}"], run_dir=tmp_path)
    assert (cfg.data.height, cfg.data.width, cfg.data.batch_size) == (192, 640, 12)
    assert cfg.data.train_sequences == [f"{i:02d}" for i in range(9)]
    assert list(cfg.data.test_sequences) == ["09", "10"]
    assert list(cfg.data.val_sequences) == ["09", "10"]  # val = test, as the authors did
    assert cfg.trainer.max_epochs == 40
    assert cfg.model.optimizer.lr == 1e-4
    assert list(cfg.model.scheduler.milestones) == [20] and cfg.model.scheduler.gamma == 0.5
    assert cfg.model.scheduler_interval == "epoch"
    loss = cfg.model.loss
    assert (loss.lambda_gc, loss.lambda_smooth, loss.lambda_reg, loss.alpha) == (1e-2, 1e-3, 2e-5, 0.1)
    assert cfg.fusion.name == "mlf" and cfg.fusion.pose_net.threshold == 0.02
    assert cfg.model.detach_pose_disp is False
    assert cfg.fusion.pose_net.normalize_rgb is True  # the paper's fixed (x - 0.45) / 0.225
    assert cfg.model.exchange_lr_scale is None  # the paper's one learning rate for the CE γ too
    assert (cfg.model.min_depth, cfg.model.loss.min_depth, cfg.model.max_depth) == (0.1, 0.1, 100.0)  # Monodepth2's
    assert cfg.experiment_name == "paper_kitti"


def test_fusion_study_is_a_multirun_over_the_seven_fusions_the_ablation_and_the_oracles(tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=["experiment=fusion_study"], return_hydra_config=True)
    assert cfg.hydra.mode.name == "MULTIRUN"
    rows = cfg.hydra.sweeper.params.variant.split(",")
    assert rows == [*FUSIONS, "mlf_exchange_none", "mlf_gt_depth", "early_gt_depth"]
    assert set(rows) <= set(options("variant"))
    assert cfg.experiment_name == "fusion_study"
    assert cfg.data.height == 64 and cfg.model.scheduler_interval == "step"  # the synthetic_quick base
    # the CPU recipe's depth floor reaches the loss, and the depth start that every variant loads has it too
    assert cfg.model.min_depth == cfg.model.loss.min_depth == 0.01
    # every variant's depth net learns from the photometric loss alone (the paper's end-to-end: paper_kitti)
    assert cfg.model.detach_pose_disp is True
    # every RGB pose input is light-invariant (each pair by its own statistics), whichever variant
    for row in rows:
        assert compose_train(["experiment=fusion_study", f"variant={row}"], run_dir=tmp_path).fusion.pose_net.normalize_rgb == "per_pair"
    # the same step budget for every variant: make train's time guard does not cut the slower nets
    assert cfg.trainer.max_steps == 700 and cfg.trainer.max_time is None


def test_optuna_search_space_targets_real_keys(tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=["hparams_search=mlf_optuna", "data=kitti", f"data.root={tmp_path}"],
                      return_hydra_config=True)
    sweeper = cfg.hydra.sweeper
    assert sweeper._target_.endswith("OptunaSweeper") and sweeper.direction == "minimize"
    assert set(sweeper.params) == {"model.loss.lambda_gc", "model.loss.lambda_smooth", "fusion.lambda_reg",
                                   "model.loss.alpha", "fusion.pose_net.threshold"}
    for key in sweeper.params:
        assert OmegaConf.select(cfg, key) is not None, key
    assert cfg.optimized_metric == "t_rel"


@pytest.mark.parametrize("launcher,target", [("slurm", "SlurmLauncher"), ("local", "LocalLauncher")])
def test_submitit_launcher_configs(launcher: str, target: str) -> None:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[f"hydra/launcher={launcher}", "data=kitti", "data.root=/tmp"],
                      return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(target)
    assert cfg.hydra.launcher.timeout_min > 0
    if launcher == "slurm":
        assert {"partition", "gpus_per_node", "tasks_per_node", "nodes"} <= set(cfg.hydra.launcher)


def test_validate_config_accepts_the_tiny_run(tiny_dataset: Path, tmp_path: Path) -> None:
    validate_config(compose_train(tiny_train_overrides(tiny_dataset), run_dir=tmp_path))


@pytest.mark.parametrize(
    "overrides,message",
    [
        (["data.height=100"], "data.height=100: expected a multiple of 32, at least 64"),
        (["data.width=330"], "data.width=330: expected a multiple of 32, at least 64"),
        # a multiple of 32, but the depth decoder's padding needs 2 pixels at 1/32
        (["data.height=32"], "data.height=32: expected a multiple of 32, at least 64"),
        (["data=kitti", "data.root=/nonexistent/kitti"], "data.root='/nonexistent/kitti': not a directory"),
        (["data=kitti"], "data.root is not set"),
        (["trainer.limit_val_batches=2"], "trainer.limit_val_batches=2"),
        (["ckpt_path=/nonexistent.ckpt"], "ckpt_path='/nonexistent.ckpt': no such checkpoint file"),
        (["train=false"], "train=false needs ckpt_path"),
        (["model.scheduler_interval=batch"], "model.scheduler_interval='batch'"),
        # the depth net predicts 4 scales: the loss can read 1-4 of them, and the pyramid must hold as many
        (["model.loss.num_scales=5"], "model.loss.num_scales=5: expected an integer in 1..4"),
        (["model.loss.num_scales=0"], "model.loss.num_scales=0: expected an integer in 1..4"),
        (["data.num_scales=2"], "data.num_scales=2: the loss reads 4 scales (model.loss.num_scales)"),
        # an interpolation that does not resolve names its key
        (["experiment=synthetic_quick", "model.optimizer.lr=${model.no_such_key}"],
         "model.optimizer.lr: Interpolation key 'model.no_such_key' not found"),
        # types and ranges of fusionvo.schema.RULES, before anything is built
        (["trainer.max_steps=abc"], "trainer.max_steps='abc': expected an integer >= -1"),
        (["trainer.max_steps=2.5"], "trainer.max_steps=2.5: expected an integer >= -1"),
        (["model.optimizer.lr=-1"], "model.optimizer.lr=-1: expected a number > 0"),
        (["model.optimizer.lr=0"], "model.optimizer.lr=0: expected a number > 0"),
        (["fusion.pose_net.threshold=1.5"], "fusion.pose_net.threshold=1.5: expected a number in (0, 1)"),
        (["fusion.pose_net.threshold=0"], "fusion.pose_net.threshold=0: expected a number in (0, 1)"),
        (["model.alignment=8dof"], "model.alignment='8dof': expected one of none, scale, 6dof, 7dof"),
        (["model.select_on=loss"], "model.select_on='loss': expected one of t_rel, r_rel, ate_rmse"),
        (["optimized_metric=loss"], "optimized_metric='loss': expected one of t_rel"),
        (["model.min_depth=200"], "model.min_depth=200 >= model.max_depth=100.0: expected min < max"),
        (["model.ema_decay=1.0"], "model.ema_decay=1.0: expected a number in (0, 1) or null"),
        (["model.pose_lr_scale=0"], "model.pose_lr_scale=0: expected a number > 0"),
        (["data.batch_size=0"], "data.batch_size=0: expected an integer >= 1"),
        (["data.frame_stride=zero"], "data.frame_stride='zero': expected an integer >= 1"),
        (["trainer.precision=8-bit"], "trainer.precision='8-bit': expected one of 32-true"),
        (["seed=one"], "seed='one': expected an integer"),
        (["fusion.depth_source=lidar"], "fusion.depth_source='lidar': expected one of predicted, ground_truth"),
        (["fusion.depth_source=ground_truth"], "set data.train_depth=true too"),
    ],
)
def test_validate_config_errors_name_key_and_value(overrides: list[str], message: str, tiny_dataset: Path,
                                                   tmp_path: Path) -> None:
    base = tiny_train_overrides(tiny_dataset)
    if "data=kitti" in overrides:
        base = [o for o in base if not o.startswith(("data.synthetic", "data.root"))]
    cfg = compose_train([*base, *overrides], run_dir=tmp_path)
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_check_overrides_rejects_unknown_group_options() -> None:
    check_overrides(["fusion=rgb,mlf", "trainer=cpu", "hydra/launcher=submitit_local", "experiment=null", "-m"])
    with pytest.raises(ConfigError, match=r"unknown fusion option 'rgbd'.*choose one of attention, custom, depth, early, late"):
        check_overrides(["fusion=rgb,rgbd"])
    with pytest.raises(ConfigError, match=r"unknown trainer option 'tpu'"):
        check_overrides(["trainer=tpu"])


def test_the_checked_option_groups_are_the_conf_folders(tmp_path: Path) -> None:
    from fusionvo.config_checks import option_groups

    groups = option_groups()
    assert {*GROUPS, "variant", "hydra/launcher"} <= set(groups)
    assert all(groups[group] == set(options(group)) for group in GROUPS)
    assert set(options("hydra/launcher")) | {"basic", "submitit_local", "submitit_slurm"} == groups["hydra/launcher"]
    (tmp_path / "fusion").mkdir()  # a new group or option needs no code change
    (tmp_path / "fusion" / "rgbd.yaml").write_text("name: rgbd\n")
    (tmp_path / "empty").mkdir()
    assert option_groups(tmp_path) == {"fusion": {"rgbd"}}


def test_ddp_in_a_local_multirun_is_refused(tiny_dataset: Path, tmp_path: Path) -> None:
    base = [*tiny_train_overrides(tiny_dataset), "trainer=ddp_cpu", "hydra.mode=MULTIRUN"]
    with pytest.raises(ConfigError, match=r"trainer.devices=2 .* hydra/launcher=basic: Lightning would relaunch"):
        validate_config(compose_train(base, run_dir=tmp_path))
    validate_config(compose_train([*base, "hydra/launcher=slurm"], run_dir=tmp_path))  # SLURM starts the ranks
    validate_config(compose_train([*base[:-1]], run_dir=tmp_path))  # a single DDP run is fine


def test_the_model_config_is_the_system_signature_with_the_same_defaults() -> None:
    import inspect

    from omegaconf import OmegaConf

    from fusionvo.system import FusionVOSystem

    model = OmegaConf.load(CONF_DIR / "model" / "default.yaml")
    assert model._target_ == "fusionvo.system.FusionVOSystem"
    parameters = inspect.signature(FusionVOSystem.__init__).parameters
    keys = {k for k in model if not k.startswith("_")}
    # every key is an argument; the one other: the checkpoint meta (built from the nets; an argument for
    # converted releases). The run dir is the callbacks' (callbacks.run_outputs), not the module's.
    assert keys <= set(parameters), keys - set(parameters)
    assert set(parameters) - keys == {"self", "checkpoint_meta"}
    for key in keys:
        default = parameters[key].default
        value = model[key] if not OmegaConf.is_interpolation(model, key) else None
        if default is not inspect.Parameter.empty and isinstance(value, (bool, int, float, str)):
            assert value == default, f"model.{key}: yaml {value!r}, signature {default!r}"


def test_the_checkpoint_meta_comes_from_the_nets_own_arguments(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.builders import build_system
    from fusionvo.checkpoint import load_model_checkpoint, save_model_checkpoint
    cfg = compose_train([*tiny_train_overrides(tiny_dataset), "fusion=mlf", "fusion.pose_net.threshold=0.05"],
                        run_dir=tmp_path)
    system = build_system(cfg)
    meta = system.checkpoint_meta
    # what the net was built with, its defaults included (not only the keys the yaml happens to list)
    assert meta["pose_net"] == {"name": "mlf", **{k: v for k, v in system.pose_net.init_kwargs.items() if k != "pretrained"}}
    assert meta["pose_net"]["threshold"] == 0.05 and meta["pose_net"]["output_scale"] == 0.01
    assert meta["image_size"] == list(TINY_SIZE) and meta["depth_source"] == "predicted"
    path = tmp_path / "nets.pt"
    save_model_checkpoint(path, system.depth_net, system.pose_net, meta)
    _, pose, _ = load_model_checkpoint(path)
    assert pose.init_kwargs == system.pose_net.init_kwargs
    # positional and keyword construction record the same arguments
    from fusionvo.models import DepthNet

    assert DepthNet(None).init_kwargs == DepthNet(pretrained=None).init_kwargs == {"pretrained": None, "normalize_input": "fixed"}
