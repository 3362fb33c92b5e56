"""Checks of a training configuration before anything is built: each names the key and what is expected.

:func:`check_overrides` runs on the command line before Hydra composes (Hydra's own message for an unknown
option is several lines); :func:`validate_config` on the composed config, before the first net is built:
mandatory keys, the rules of :mod:`fusionvo.schema` (types and ranges), and the rules that span keys.
Both raise :class:`ConfigError`, which the entry points report as one line with exit code 2.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

from fusionvo.schema import (
    RULES,
    ConfigError,
    expect_choice,
    expect_depth_range,
    expect_depth_source,
    expect_loss_scales,
    expect_lr_scales,
)
from fusionvo.utils.cli import CONF_DIR, is_multirun

__all__ = ["ConfigError", "check_overrides", "validate_config", "check_mandatory", "apply_rules"]

# options of a config group that Hydra plugins provide (no file in conf/)
PLUGIN_OPTIONS = {"hydra/launcher": {"basic", "submitit_local", "submitit_slurm"}}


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


def _check_file(key: str, value: Any) -> None:
    if value is not None and not Path(str(value)).is_file():
        raise ConfigError(f"{key}={value!r}: no such checkpoint file")


def _check_resolves(cfg: DictConfig, section: str) -> None:
    """One line naming the key whose ``${...}`` cannot be resolved, instead of a traceback at its first use."""
    try:
        OmegaConf.to_container(cfg[section], resolve=True, throw_on_missing=False)
    except InterpolationResolutionError as err:
        raise ConfigError(f"{err.full_key}: {str(err.msg).splitlines()[0]}") from None


def check_mandatory(cfg: DictConfig, sections: Sequence[str] = ("data", "fusion", "model", "trainer")) -> None:
    """A ``???`` value left unset: one line naming the key (``data.root`` gets a hint of its own)."""
    for section in sections:
        node = cfg.get(section)
        if not isinstance(node, DictConfig):
            continue
        for key in sorted(OmegaConf.missing_keys(node)):  # full dotted keys
            full = key if key.startswith(f"{section}.") else f"{section}.{key}"
            if full == "data.root":
                _check_data_root(cfg.data)
            raise ConfigError(f"{full} is not set: give it on the command line ({full}=...)")


_ABSENT = object()


def apply_rules(cfg: DictConfig, rules: dict[str, Any] = RULES) -> None:
    """Apply each :data:`fusionvo.schema.RULES` entry to its key, where the config has it."""
    for key, rule in rules.items():
        value = OmegaConf.select(cfg, key, default=_ABSENT, throw_on_missing=False)
        if value is not _ABSENT:
            rule(value)


BUILT_IN_POSE_NET = "fusionvo.models.build_pose_net"


def check_pose_net(fusion: DictConfig) -> None:
    """A registered pose net by name, or a :class:`~fusionvo.models.PoseNet` subclass by import path
    (``fusion.pose_net._target_``, e.g. a class of the user's own package: docs/extending.md)."""
    from fusionvo.models import POSE_NETS, PoseNet

    target = (fusion.get("pose_net") or {}).get("_target_")
    if target == BUILT_IN_POSE_NET:
        if fusion.get("name") not in POSE_NETS:
            raise ConfigError(f"fusion.name={fusion.get('name')!r}: expected one of {', '.join(sorted(POSE_NETS))}, "
                              f"or a class of your own as fusion=custom fusion.pose_net._target_=<module.Class>")
        return
    cls = import_pose_class(str(target), key="fusion.pose_net._target_")
    if not (isinstance(cls, type) and issubclass(cls, PoseNet)):
        raise ConfigError(f"fusion.pose_net._target_={target!r}: not a fusionvo.models.PoseNet subclass "
                          f"(the contract: docs/extending.md)")


def import_pose_class(path: str, key: str) -> Any:
    """The object at ``path`` (``package.module.Class``); one line naming ``key`` and the path if it is not there."""
    import importlib

    module_name, _, attribute = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError) as err:
        raise ConfigError(f"{key}={path!r}: cannot import it ({type(err).__name__}: {err}); is its package "
                          f"installed or on PYTHONPATH?") from None


def validate_config(cfg: DictConfig) -> None:
    """Check what would otherwise fail late (or silently) before anything is built.

    Raises:
        ConfigError: one line naming the key, the value and what is expected.
    """
    from fusionvo.evaluation_steps import SELECT_KEYS
    from fusionvo.metrics import ALIGNMENTS, ODOMETRY_KEYS

    for key in ("data", "fusion", "model", "trainer"):
        if key not in cfg or cfg[key] is None:
            raise ConfigError(f"config has no '{key}' section (is conf/train.yaml's defaults list intact?)")
    for key in ("data", "fusion", "model", "trainer"):
        _check_resolves(cfg, key)
    check_mandatory(cfg)
    check_pose_net(cfg.fusion)
    apply_rules(cfg)
    _check_data_root(cfg.data)
    loss = cfg.model.get("loss") or {}
    expect_loss_scales(loss.get("num_scales", 4), cfg.data.get("num_scales"))
    expect_depth_range(cfg.model.get("min_depth"), cfg.model.get("max_depth"))
    expect_lr_scales(cfg.model.get("pose_lr_scale", 1.0), cfg.model.get("exchange_lr_scale"))
    expect_choice("model.alignment", cfg.model.get("alignment", "7dof"), ALIGNMENTS)
    expect_choice("model.select_on", cfg.model.get("select_on", "t_rel"), SELECT_KEYS)
    expect_choice("optimized_metric", cfg.get("optimized_metric"), ODOMETRY_KEYS)
    expect_depth_source(cfg.fusion.get("depth_source", "predicted"), bool(cfg.data.get("train_depth", False)))
    for split in ("val", "test"):
        limit = cfg.trainer.get(f"limit_{split}_batches")
        whole = limit is None or (isinstance(limit, float) and limit == 1.0)
        off = split == "val" and limit in (0, 0.0) and not isinstance(limit, bool)
        if not (whole or off):
            raise ConfigError(f"trainer.limit_{split}_batches={limit!r}: odometry needs every pair of a sequence; "
                              f"leave it unset (or 0 to switch validation off)")
    _check_file("model.depth_init", cfg.model.get("depth_init"))
    _check_file("model.pose_init", cfg.model.get("pose_init"))
    _check_file("ckpt_path", cfg.get("ckpt_path"))
    if not cfg.get("train", True) and cfg.get("ckpt_path") is None:
        raise ConfigError("train=false needs ckpt_path=<checkpoint to test>")
    check_distributed_sweep(cfg)


def _check_data_root(data: DictConfig) -> None:
    if data.get("synthetic") is not None or data.get("source") is not None:  # generated or prepared on first use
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
