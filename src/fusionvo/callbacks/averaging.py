"""The EMA of the weights as a callback: what is validated, selected (``best.ckpt``) and tested."""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.trainer.states import TrainerFn

from fusionvo.callbacks.training import is_skipped_step
from fusionvo.checkpoint import EMA_KEY
from fusionvo.ema import WeightEMA


class WeightAveraging(Callback):
    """An exponential moving average (:class:`fusionvo.ema.WeightEMA`) of the system's two nets.

    * updated after every optimiser step whose loss was finite; in ``on_train_batch_end``, which runs
      before :class:`~fusionvo.callbacks.LastCheckpoint`'s (Lightning runs checkpoint callbacks last);
    * swapped into the nets for each validation, so ``best.ckpt`` (weights only, saved then) holds the
      average; swapped back at the next training batch, i.e. after every checkpoint callback of the
      validation has run;
    * in the nets for good when training ends: the test of a run without checkpoints sees the average;
    * full checkpoints (``last.ckpt``) keep the live weights in ``state_dict`` and the average under
      :data:`~fusionvo.checkpoint.EMA_KEY`, whichever the nets hold, so a resumed run continues it exactly
      (and a test from ``last.ckpt`` loads the average: :meth:`FusionVOSystem.on_load_checkpoint`).

    :class:`~fusionvo.system.FusionVOSystem` attaches it (``configure_callbacks``) when ``model.ema_decay``
    is set.

    Args:
        decay: the EMA's final decay, in (0, 1).
    """

    def __init__(self, decay: float) -> None:
        self.decay = float(decay)
        self.ema: WeightEMA | None = None  # built at the first optimiser step, on the final device
        self._to_load: dict[str, Any] | None = None  # from a resumed checkpoint
        self._seen_step: int | None = None

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        if self.ema is not None and self.ema.swapped:
            self.ema.swap()  # the live weights back after a validation

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        if trainer.global_step == self._seen_step:  # no optimiser step in this batch (accumulation)
            return
        self._seen_step = trainer.global_step
        if self.ema is None:
            self.ema = WeightEMA([("depth_net", pl_module.depth_net), ("pose_net", pl_module.pose_net)], self.decay)
            if self._to_load is not None:
                self.ema.load_state_dict(self._to_load)
                self._to_load = None
        if not is_skipped_step(pl_module, outputs):
            self.ema.update()

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.ema is not None and not self.ema.swapped and trainer.state.fn == TrainerFn.FITTING:
            self.ema.swap()

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.ema is not None and not self.ema.swapped:
            self.ema.swap()

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                           checkpoint: dict[str, Any]) -> None:
        # Lightning calls this for full checkpoints only; a weights-only one keeps what the nets hold
        if self.ema is None:
            return
        ema = self.ema.state_dict()
        if ema.pop("swapped"):
            state = checkpoint["state_dict"]
            live, ema["average"] = ema["average"], {k: state[k] for k in ema["average"]}
            checkpoint["state_dict"] = {**state, **live}
        checkpoint[EMA_KEY] = ema

    def on_load_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                           checkpoint: dict[str, Any]) -> None:
        self._to_load = checkpoint.get(EMA_KEY)  # a resumed fit: the average continues
