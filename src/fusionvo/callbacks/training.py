"""Callbacks that keep a run going: resume point, RNG state, non-finite-loss guard.

* :class:`LastCheckpoint`: ``checkpoints/last.ckpt`` every N optimiser steps and when training ends,
  written atomically (a run killed while writing keeps the previous file).
* :class:`RNGStateCallback`: torch / CUDA / NumPy / Python RNG states in every checkpoint, restored
  at the first training batch of a resumed run, so it draws the same random numbers as an unbroken one.
* :class:`NonFiniteLossGuard`: counts the steps the system skipped for a non-finite loss (logged as
  ``train/skipped_steps``) and stops the run after ``max_nonfinite_steps`` in a row.
"""

from __future__ import annotations

import logging
import os
import random
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

log = logging.getLogger(__name__)


class NonFiniteLossError(RuntimeError):
    """Raised when too many consecutive training steps had a NaN/Inf loss."""


class LastCheckpoint(ModelCheckpoint):
    """``<dirpath>/last.ckpt``: the resume point, every ``every_n_train_steps`` steps and at the end.

    A mid-epoch checkpoint carries Lightning's loop state and the train loader's position
    (:class:`fusionvo.utils.resumable.ResumableDataLoader`), so ``ckpt_path=.../last.ckpt`` continues
    with the next batch of the same epoch.

    Args:
        dirpath: checkpoint folder (``<run_dir>/checkpoints``).
        every_n_train_steps: save period in optimiser steps (>= 1).
        filename: file stem (default ``last``).
    """

    def __init__(self, dirpath: str, every_n_train_steps: int = 100, filename: str = "last") -> None:
        if int(every_n_train_steps) < 1:
            raise ValueError(
                f"callbacks.last_checkpoint.every_n_train_steps must be >= 1, got {every_n_train_steps}"
            )
        super().__init__(
            dirpath=dirpath,
            filename=filename,
            monitor=None,
            save_top_k=1,
            save_last=False,
            every_n_train_steps=int(every_n_train_steps),
            enable_version_counter=False,
        )

    @property
    def state_key(self) -> str:
        return f"LastCheckpoint{{'dirpath': {self.dirpath!r}, 'filename': {self.filename!r}}}"

    def _save_checkpoint(self, trainer: pl.Trainer, filepath: str) -> None:
        # write next to the target and rename: os.replace is atomic, torch.save is not
        tmp_path = f"{filepath}.tmp"
        super()._save_checkpoint(trainer, tmp_path)
        trainer.strategy.barrier("fusionvo_last_checkpoint")
        if trainer.is_global_zero:
            os.replace(tmp_path, filepath)
        self._last_checkpoint_saved = filepath
        trainer.strategy.barrier("fusionvo_last_checkpoint_replaced")

    def _should_remove_checkpoint(self, trainer: pl.Trainer, previous: str, current: str) -> bool:
        # the previous save was the same file (or its temporary name): nothing to delete
        return os.path.abspath(previous) not in {os.path.abspath(current), os.path.abspath(f"{current}.tmp")}

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or trainer.fast_dev_run:
            return
        if self._last_global_step_saved != trainer.global_step:
            self._save_topk_checkpoint(trainer, self._monitor_candidates(trainer))


def _rng_states() -> dict[str, Any]:
    """Every RNG state as tensors and plain numbers (loadable with ``torch.load(weights_only=True)``)."""
    _, keys, pos, has_gauss, cached_gaussian = np.random.get_state()
    states: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
        "numpy_pos": int(pos),
        "numpy_has_gauss": int(has_gauss),
        "numpy_cached_gaussian": float(cached_gaussian),
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def _set_rng_states(states: dict[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    keys = states["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(
        ("MT19937", keys, states["numpy_pos"], states["numpy_has_gauss"], states["numpy_cached_gaussian"])
    )
    version, internal, gauss_next = states["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


class RNGStateCallback(Callback):
    """Keep the training steps' random streams exact across checkpoints and resumes.

    Lightning restores weights, optimiser, scheduler and loop counters itself; the random streams
    (the loss's tie-breaking noise, anything drawn in the main process) are this callback's. The
    state at the end of each training batch is what a checkpoint stores, and it is put back at the
    start of the next training batch, so whatever draws random numbers in between (validation, a
    new DataLoader iterator: both happen at other moments in a resumed run) cannot shift the
    training stream. A resumed run therefore draws exactly what the unbroken run drew.
    """

    def __init__(self) -> None:
        self._after_last_batch: dict[str, Any] | None = None
        self._to_restore: dict[str, Any] | None = None

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        state = self._to_restore if self._to_restore is not None else self._after_last_batch
        if state is not None:
            _set_rng_states(state)
        self._to_restore = None

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        self._after_last_batch = _rng_states()

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self._after_last_batch if self._after_last_batch is not None else _rng_states()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if "rng" not in state_dict:
            raise ValueError(f"RNGStateCallback state has no 'rng' entry (keys: {sorted(state_dict)})")
        self._to_restore = state_dict["rng"]


def is_skipped_step(pl_module: pl.LightningModule, outputs: Any) -> bool:
    """Whether the last training step was skipped for a non-finite loss.

    The system says so in ``last_step_skipped``; any other module is judged by its output (Lightning
    hands ``{}`` to the hooks when ``training_step`` returned None).
    """
    flag = getattr(pl_module, "last_step_skipped", None)
    if flag is not None:
        return bool(flag)
    if outputs is None:
        return True
    return isinstance(outputs, dict) and (bool(outputs.get("skipped", False)) or "loss" not in outputs)


class NonFiniteLossGuard(Callback):
    """Stop the run after ``max_nonfinite_steps`` consecutive steps with a non-finite loss.

    The system itself skips such a step (``training_step`` returns None, so Lightning runs neither
    backward nor an optimiser update); this callback counts them, logs ``train/skipped_steps`` and
    raises :class:`NonFiniteLossError` when a streak reaches the limit.

    Args:
        max_nonfinite_steps: consecutive skipped steps that end the run (>= 1).
    """

    def __init__(self, max_nonfinite_steps: int = 10) -> None:
        if int(max_nonfinite_steps) < 1:
            raise ValueError(
                f"callbacks.nonfinite_guard.max_nonfinite_steps must be >= 1, got {max_nonfinite_steps}"
            )
        self.max_nonfinite_steps = int(max_nonfinite_steps)
        self.skipped_steps = 0
        self.streak = 0

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if is_skipped_step(pl_module, outputs):
            self.skipped_steps += 1
            self.streak += 1
            log.warning(
                "non-finite training loss at epoch %d batch %d: step skipped (%d in a row, %d in total)",
                trainer.current_epoch, batch_idx, self.streak, self.skipped_steps,
            )
        else:
            self.streak = 0
        pl_module.log("train/skipped_steps", float(self.skipped_steps), on_step=True, on_epoch=False)
        if self.streak >= self.max_nonfinite_steps:
            raise NonFiniteLossError(
                f"training stopped: {self.streak} consecutive training steps had a non-finite (NaN/Inf) loss "
                f"(epoch {trainer.current_epoch}, last batch {batch_idx}, {self.skipped_steps} skipped in total); "
                f"lower model.optimizer.lr, check the input data, or raise "
                f"callbacks.nonfinite_guard.max_nonfinite_steps"
            )

    def state_dict(self) -> dict[str, Any]:
        return {"skipped_steps": self.skipped_steps, "streak": self.streak}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.skipped_steps = int(state_dict.get("skipped_steps", 0))
        self.streak = int(state_dict.get("streak", 0))
