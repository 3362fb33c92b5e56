"""Checks of a training configuration before anything is built: each names the key and what is expected.

:func:`check_overrides` runs on the command line before Hydra composes (Hydra's own message for an unknown
option is several lines); :func:`validate_config` on the composed config, before the first net is built.
Both raise :class:`ConfigError`, which ``fusionvo.train`` reports as one line with exit code 2.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

from fusionvo.utils.cli import CONF_DIR, is_multirun

# options of a config group that Hydra plugins provide (no file in conf/)
PLUGIN_OPTIONS = {"hydra/launcher": {"basic", "submitit_local", "submitit_slurm"}}
METRICS = ("t_rel", "r_rel", "ate_rmse", "rpe_trans", "rpe_rot")


class ConfigError(ValueError):
    """A configuration value fusionvo.train cannot run with (reported as one line, exit code 2)."""


def option_groups(conf_dir: Path = CONF_DIR) -> dict[str, set[str]]:
    """``{group: options}`` of the conf folder: every folder holding ``*.yaml`` files (``hydra/launcher``
    included, with its plugin options)."""
    groups: dict[str, set[str]] = {}
    for folder in sorted(p for p in conf_dir.rglob("*") if p.is_dir()):
        group = folder.relative_to(conf_dir).as_posix()
        options = {p.stem for p in folder.glob("*.yaml")}
        if options:
            groups[group] = options | PLUGIN_OPTIONS.get(group, set())
    return groups


def check_overrides(overrides: Sequence[str]) -> None:
    """Reject unknown options of our config groups (``fusion=foo``) with a one-line message.

    Sweep values (``fusion=rgb,mlf``) are checked one by one; sweep functions are left to Hydra.

    Raises:
        ConfigError: naming the group, the bad value and the valid options.
    """
    groups = option_groups()
    for item in overrides:
        if item.startswith("-") or "=" not in item:
            continue
        key, value = item.split("=", 1)
        key = key.lstrip("+~")
        if key not in groups or any(c in value for c in "()[]{}$*"):
            continue
        for choice in (v.strip() for v in value.split(",")):
            if choice not in ("", "null") and choice not in groups[key]:
                raise ConfigError(f"unknown {key} option {choice!r} in override {item!r}: choose one of "
                                  f"{', '.join(sorted(groups[key]))} (conf/{key}/)")


def _is_image_side(value: Any) -> bool:
    # a multiple of 32 (five halvings in the ResNet trunk) and at least 64: the depth decoder reflect-pads
    # its 1/32 features, which needs 2 pixels there
    return isinstance(value, int) and not isinstance(value, bool) and value >= 64 and value % 32 == 0


def _check_file(key: str, value: Any) -> None:
    if value is not None and not Path(str(value)).is_file():
        raise ConfigError(f"{key}={value!r}: no such checkpoint file")


def _check_resolves(cfg: DictConfig, section: str) -> None:
    """One line naming the key whose ``${...}`` cannot be resolved (e.g. an override of ``step_budget.selected``
    that lacks one of the keys the config reads), instead of a traceback at the first use."""
    try:
        OmegaConf.to_container(cfg[section], resolve=True)
    except InterpolationResolutionError as err:
        raise ConfigError(f"{err.full_key}: {str(err.msg).splitlines()[0]}") from None


def validate_config(cfg: DictConfig) -> None:
    """Check what would otherwise fail late (or silently) before anything is built.

    Raises:
        ConfigError: one line naming the key, the value and what is expected.
    """
    from fusionvo.models import POSE_NETS

    for key in ("data", "fusion", "model", "trainer"):
        if key not in cfg or cfg[key] is None:
            raise ConfigError(f"config has no '{key}' section (is conf/train.yaml's defaults list intact?)")
        _check_resolves(cfg, key)
    if cfg.fusion.get("name") not in POSE_NETS:
        raise ConfigError(f"fusion.name={cfg.fusion.get('name')!r}: expected one of {', '.join(sorted(POSE_NETS))}")
    for key in ("height", "width"):
        if not _is_image_side(cfg.data.get(key)):
            raise ConfigError(f"data.{key}={cfg.data.get(key)!r}: expected a multiple of 32, at least 64 "
                              f"(the networks need it)")
    _check_data_root(cfg.data)
    _check_loss_scales(cfg)
    interval = cfg.model.get("scheduler_interval", "epoch")
    if interval not in ("epoch", "step"):
        raise ConfigError(f"model.scheduler_interval={interval!r}: expected 'epoch' or 'step'")
    for split in ("val", "test"):
        limit = cfg.trainer.get(f"limit_{split}_batches")
        whole = limit is None or (isinstance(limit, float) and limit == 1.0)
        off = split == "val" and limit in (0, 0.0) and not isinstance(limit, bool)
        if not (whole or off):
            raise ConfigError(f"trainer.limit_{split}_batches={limit!r}: odometry needs every pair of a sequence; "
                              f"leave it unset (or 0 to switch validation off)")
    depth_source = cfg.fusion.get("depth_source", "predicted")
    if depth_source not in ("predicted", "ground_truth"):
        raise ConfigError(f"fusion.depth_source={depth_source!r}: expected 'predicted' or 'ground_truth'")
    if depth_source == "ground_truth" and not cfg.data.get("train_depth", False):
        raise ConfigError("fusion.depth_source=ground_truth feeds the pose net the true depth: set "
                          "data.train_depth=true too (the data needs depth/ maps)")
    _check_file("model.depth_init", cfg.model.get("depth_init"))
    _check_file("model.pose_init", cfg.model.get("pose_init"))
    _check_file("ckpt_path", cfg.get("ckpt_path"))
    if not cfg.get("train", True) and cfg.get("ckpt_path") is None:
        raise ConfigError("train=false needs ckpt_path=<checkpoint to test>")
    if not isinstance(cfg.get("seed"), int):
        raise ConfigError(f"seed={cfg.get('seed')!r}: expected an integer")
    check_distributed_sweep(cfg)
    if cfg.get("optimized_metric") not in METRICS:
        raise ConfigError(f"optimized_metric={cfg.get('optimized_metric')!r}: expected one of {', '.join(METRICS)}")


def _check_loss_scales(cfg: DictConfig) -> None:
    from fusionvo.models.depth import NUM_SCALES

    loss = cfg.model.get("loss") or {}
    scales = loss.get("num_scales", NUM_SCALES)
    if isinstance(scales, bool) or not isinstance(scales, int) or not 1 <= scales <= NUM_SCALES:
        raise ConfigError(f"model.loss.num_scales={scales!r}: expected an integer in 1..{NUM_SCALES} "
                          f"(the depth net predicts {NUM_SCALES} scales)")
    pyramid = cfg.data.get("num_scales", NUM_SCALES)
    if isinstance(pyramid, int) and pyramid < scales:
        raise ConfigError(f"data.num_scales={pyramid!r}: the loss reads {scales} scales "
                          f"(model.loss.num_scales), so the image pyramid needs at least {scales}")


def _check_data_root(data: DictConfig) -> None:
    if data.get("synthetic") is not None:
        return
    hint = "point it at a KITTI odometry root holding sequences/ and poses/ (e.g. data.root=/data/kitti_odometry)"
    if OmegaConf.is_missing(data, "root"):
        raise ConfigError(f"data.root is not set: {hint}")
    root = data.get("root")
    if root is None or not Path(str(root)).expanduser().is_dir():
        raise ConfigError(f"data.root={root!r}: not a directory; {hint}")


def num_processes(trainer_cfg: DictConfig) -> int:
    """Processes a ``trainer`` config starts: devices per node × nodes."""
    devices = trainer_cfg.get("devices", 1)
    per_node = len(devices) if OmegaConf.is_list(devices) else (int(devices) if str(devices).isdigit() else 1)
    return per_node * int(trainer_cfg.get("num_nodes", 1) or 1)


def check_distributed_sweep(cfg: DictConfig) -> None:
    """DDP inside a local multirun would relaunch the whole sweep once per rank (Lightning re-executes
    the command line); on SLURM the ranks are SLURM tasks instead, which works."""
    from hydra.core.hydra_config import HydraConfig

    if not is_multirun() or num_processes(cfg.trainer) <= 1:
        return
    launcher = HydraConfig.get().runtime.choices.get("hydra/launcher")
    if launcher not in ("slurm", "submitit_slurm"):
        raise ConfigError(
            f"trainer.devices={cfg.trainer.get('devices')} (num_nodes={cfg.trainer.get('num_nodes', 1)}) in a multirun "
            f"with hydra/launcher={launcher}: Lightning would relaunch the whole sweep per rank; run multi-device "
            f"jobs one at a time or sweep with hydra/launcher=slurm (tasks_per_node = devices)"
        )
