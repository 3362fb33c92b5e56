"""The objects of a training run, built from a composed ``conf/train.yaml``.

:func:`build_system` (the LightningModule, whose nets record the arguments that rebuild them without Hydra),
:func:`build_trainer` (the Trainer with the configured callbacks and loggers), and the pieces of a run that
need them: the checkpoint the test stage uses, the config handed to the loggers, the CPU allocator setting.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from fusionvo.utils.cli import root_cause
from fusionvo.utils.hardware import FALLBACK_PRECISION, warn_if_slow_precision

log = logging.getLogger(__name__)


def build_system(cfg: DictConfig):
    """The :class:`~fusionvo.system.FusionVOSystem` of a composed config: ``cfg.model`` instantiated by Hydra
    (nets, loss, optimiser and scheduler nested; the checkpoint meta comes from the nets themselves)."""
    from hydra.utils import instantiate

    # _convert_="all": plain lists and dicts, never OmegaConf containers, reach the module (its
    # hyper-parameters are saved in every checkpoint, which torch.load(weights_only=True) must read)
    try:
        return instantiate(cfg.model, _convert_="all")
    except Exception as err:  # Hydra wraps the constructor's error: raise that one (one line for the user)
        raise root_cause(err) from None


def instantiate_all(section: DictConfig | None, what: str) -> list[Any]:
    """Every ``_target_`` node of a config section (``callbacks``, ``logger``); null entries are off."""
    from hydra.utils import instantiate

    objects = []
    for key, node in (section or {}).items():
        if isinstance(node, DictConfig) and "_target_" in node:
            log.debug("instantiating %s %s <%s>", what, key, node._target_)
            objects.append(instantiate(node))
    return objects


#: Library lines that say nothing about the run (a deprecation inside Lightning; the module's own EMA
#: callback announced as overriding itself at every stage).
NOISE = (r".*isinstance\(treespec, LeafSpec\)", r"The following callbacks returned in `LightningModule.configure_callbacks`",
         r"Found \d+ module\(s\) in eval mode at the start of training")  # the controlled design's frozen depth net


class _DropNoise(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith(NOISE[1])


def quiet_library_noise() -> None:
    """Silence the :data:`NOISE` lines (idempotent); Lightning's other messages stay."""
    warnings.filterwarnings("ignore", message=NOISE[0])
    warnings.filterwarnings("ignore", message=NOISE[2])
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropNoise) for f in rank_zero.filters):
        rank_zero.addFilter(_DropNoise())


def build_trainer(cfg: DictConfig):
    """The Lightning Trainer with the configured callbacks and loggers."""
    from hydra.utils import instantiate
    from lightning.pytorch.callbacks import ProgressBar

    quiet_library_noise()

    callbacks = instantiate_all(cfg.get("callbacks"), "callback")
    if not cfg.trainer.get("enable_progress_bar", True):
        # trainer.enable_progress_bar=false means "no bar": drop the configured one rather than
        # letting Lightning reject the combination.
        callbacks = [c for c in callbacks if not isinstance(c, ProgressBar)]
    loggers = instantiate_all(cfg.get("logger"), "logger")
    warn_if_slow_precision(cfg.trainer.get("accelerator", "auto"), cfg.trainer.get("precision", FALLBACK_PRECISION))
    return instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)


def log_config(trainer: Any, cfg: DictConfig) -> None:
    """Hand the resolved config to every logger as its hyper-parameters."""
    config = OmegaConf.to_container(cfg, resolve=True)
    for logger in trainer.loggers:
        logger.log_hyperparams(config)


def tested_checkpoint(trainer: Any) -> str | None:
    """The checkpoint to test after fit: the validation's best, else ``last.ckpt``, else None (none written)."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    from fusionvo.callbacks import LastCheckpoint

    checkpoints = [c for c in trainer.callbacks if isinstance(c, ModelCheckpoint)]
    best = [c for c in checkpoints if not isinstance(c, LastCheckpoint)]
    last = [c for c in checkpoints if isinstance(c, LastCheckpoint)]
    for callback in (*best, *last):
        if callback.best_model_path and Path(callback.best_model_path).is_file():
            return callback.best_model_path
    return None


def configure_cpu_allocator(cfg: DictConfig) -> None:
    """``tune_cpu_allocator: true``: glibc keeps freed memory (~2 GB) and serves big blocks from the heap."""
    if cfg.get("tune_cpu_allocator", False):
        from fusionvo.models import tune_cpu_allocator

        if not tune_cpu_allocator(max_cached_bytes=(1 << 31) - 1, heap_only=True):
            log.info("tune_cpu_allocator: no glibc here, the allocator is left as it is")
