"""Callbacks that keep a run going: resume point, RNG state, non-finite-loss guard, interrupts.

* :class:`AtomicModelCheckpoint`: Lightning's ``ModelCheckpoint`` (``best.ckpt``) writing each file
  atomically in its own folder: a run killed while writing keeps the previous file.
* :class:`LastCheckpoint`: ``checkpoints/last.ckpt`` every N optimiser steps and when training ends,
  written the same way; the one it replaces is kept as ``last.prev.ckpt``.
* :class:`RNGStateCallback`: torch / CUDA / NumPy / Python RNG states in every checkpoint, restored
  at the first training batch of a resumed run, so it draws the same random numbers as an unbroken one.
* :class:`NonFiniteLossGuard`: counts the steps the system skipped for a non-finite loss (logged as
  ``train/skipped_steps``) and stops the run after ``max_nonfinite_steps`` in a row.
* :func:`stop_on_signal`: Ctrl-C or SIGTERM during a fit stops it at the end of the training batch,
  with a ``last.ckpt`` written there, as :class:`TrainingInterrupted`.
"""

from __future__ import annotations

import logging
import random
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any
from weakref import proxy

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback, Checkpoint, ModelCheckpoint

from fusionvo.checkpoint import CheckpointError, kept_previous, read_checkpoint
from fusionvo.utils.atomic import atomic_path

log = logging.getLogger(__name__)

#: Exit code of a fit stopped by each signal: 128 + the signal number, as a shell reports a killed command.
EXIT_CODES: dict[int, int] = {signal.SIGINT: 130, signal.SIGTERM: 143}


class NonFiniteLossError(RuntimeError):
    """Raised when too many consecutive training steps had a NaN/Inf loss."""


class AtomicModelCheckpoint(ModelCheckpoint):
    """Lightning's ``ModelCheckpoint`` (same arguments) writing each file atomically in its own folder.

    Lightning writes a checkpoint to the system's temporary folder and moves it into place, which is a
    copy when that folder lies on another filesystem: a kill during the copy leaves half a file. Here
    rank zero writes to a temporary file beside the target and renames it (:mod:`fusionvo.utils.atomic`);
    a failed write (a full disk: :class:`~fusionvo.utils.atomic.WriteError`) leaves the previous file
    whole. For the strategies whose checkpoint is one file written by rank zero (single device, DDP).
    """

    keep_previous = False  # rename the file it replaces to <stem>.prev.ckpt (kept_previous)

    @property
    def state_key(self) -> str:
        # the key of Lightning's own class, so that a run checkpointed with it keeps its best score
        return super().state_key.replace(type(self).__qualname__, "ModelCheckpoint", 1)

    def _save_checkpoint(self, trainer: pl.Trainer, filepath: str) -> None:
        if trainer.is_global_zero:
            keep = kept_previous(filepath) if self.keep_previous else None
            with atomic_path(filepath, keep_previous=keep) as tmp:
                trainer.save_checkpoint(tmp, self.save_weights_only)
        else:
            trainer.save_checkpoint(filepath, self.save_weights_only)  # writes nothing off rank zero
        trainer.strategy.barrier("fusionvo_atomic_checkpoint")
        self._last_global_step_saved = trainer.global_step
        self._last_checkpoint_saved = filepath
        if trainer.is_global_zero:
            for logger in trainer.loggers:
                logger.after_save_checkpoint(proxy(self))


class LastCheckpoint(AtomicModelCheckpoint):
    """``<dirpath>/last.ckpt``: the resume point, every ``every_n_train_steps`` steps and at the end.

    A mid-epoch checkpoint carries Lightning's loop state and the train loader's position
    (:class:`fusionvo.data.datamodule.ResumableDataLoader`), so ``ckpt_path=.../last.ckpt`` continues
    with the next batch of the same epoch. Each save writes atomically and keeps the file it replaces
    as ``last.prev.ckpt``, the resume point ``resume_interrupted`` falls back to when ``last.ckpt``
    cannot be read.

    Args:
        dirpath: checkpoint folder (``<run_dir>/checkpoints``).
        every_n_train_steps: save period in optimiser steps (>= 1).
        filename: file stem (default ``last``).
    """

    keep_previous = True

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

    @property
    def last_path(self) -> Path | None:
        """Where the resume point lies (None before Lightning has set the folder up)."""
        return None if self.dirpath is None else Path(self.dirpath) / f"{self.filename}{self.FILE_EXTENSION}"

    def save_now(self, trainer: pl.Trainer) -> None:
        """Write ``last.ckpt`` at this step unless it already holds it."""
        if self._last_global_step_saved != trainer.global_step:
            self._save_topk_checkpoint(trainer, self._monitor_candidates(trainer))

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or trainer.fast_dev_run:
            return
        self.save_now(trainer)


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


# ------------------------------------------------------------------------------------- interrupts


class TrainingInterrupted(SystemExit):
    """A fit stopped by Ctrl-C (SIGINT) or SIGTERM (:func:`stop_on_signal`).

    A ``SystemExit`` whose ``code`` is :attr:`exit_code`, so that no ``except Exception`` takes it for a
    failure: it ends the process (a multirun too) without a failure record, and ``resume_interrupted``
    goes on from its :attr:`checkpoint`. ``str()`` is the one line :attr:`message`.

    Attributes:
        message: the one line: the signal, the step, where ``last.ckpt`` is and how to resume.
        exit_code: 130 (SIGINT) or 143 (SIGTERM).
        signal_name: ``"SIGINT"`` or ``"SIGTERM"``.
        step: the optimiser step at which the fit stopped.
        checkpoint: the ``last.ckpt`` to resume from (None: none was written).
    """

    def __init__(self, message: str, exit_code: int, signal_name: str, step: int,
                 checkpoint: Path | None) -> None:
        super().__init__(exit_code)
        self.message, self.exit_code, self.signal_name = message, exit_code, signal_name
        self.step, self.checkpoint = step, checkpoint

    def __str__(self) -> str:
        return self.message

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.message, self.exit_code, self.signal_name, self.step, self.checkpoint)


class _StopNow(BaseException):
    """Unwinds ``trainer.fit`` once a stop is due (never seen outside :func:`stop_on_signal`)."""


class _SignalStop(Checkpoint):
    """The state of :func:`stop_on_signal`: the signal received, and the stop at the end of a batch.

    A ``Checkpoint`` callback, so that Lightning keeps it after every other one (it orders those last):
    its batch end sees the step's RNG state and weight average taken, as a periodic save does.
    """

    def __init__(self, trainer: pl.Trainer) -> None:
        self.trainer = trainer
        self.signum: int | None = None
        self.fitting = False  # inside the block: the handler may unwind the fit
        self.training = False  # between on_train_start and on_train_end: a batch end will come
        self._sigchld: Any = None

    def handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
            self._quiet_workers()
            # setup, data preparation, sanity check, validation: no batch end comes soon, stop at once
            if self.fitting and not (self.training and self.trainer.training):
                raise _StopNow
        elif signum == signal.SIGINT and self.fitting:  # a second Ctrl-C: at once, last.ckpt is the previous save
            raise _StopNow

    def _quiet_workers(self) -> None:
        # DataLoader workers die of the same signal (a process group's); torch's SIGCHLD handler would
        # raise about them at any point of the step, so it is off until the fit has stopped
        sigchld = getattr(signal, "SIGCHLD", None)
        if sigchld is not None and callable(signal.getsignal(sigchld)):
            self._sigchld = signal.getsignal(sigchld)
            signal.signal(sigchld, signal.SIG_DFL)

    def restore(self) -> None:
        if self._sigchld is not None:
            signal.signal(signal.SIGCHLD, self._sigchld)
            self._sigchld = None

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.training = True
        if trainer.world_size == 1:
            # Lightning's SIGTERM handler (registered at the fit's start) makes its loops raise right after
            # the batch end, before a stop there could be saved; one process needs none of its other work
            signal.signal(signal.SIGTERM, self.handle)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.training = False

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        requested = self.signum is not None
        if trainer.world_size > 1:  # every rank stops at the same step
            requested = trainer.strategy.reduce_boolean_decision(requested, all=False)
        if not requested:
            return
        if self.signum is None:
            self.signum = signal.SIGTERM  # another rank's signal
        for callback in trainer.callbacks:
            if isinstance(callback, LastCheckpoint):
                callback.save_now(trainer)  # after every other callback's batch end: as a periodic save
        raise _StopNow

    def interrupted(self, trainer: pl.Trainer) -> TrainingInterrupted:
        assert self.signum is not None
        name = signal.Signals(self.signum).name
        step = int(trainer.global_step)
        last = next((c.last_path for c in trainer.callbacks if isinstance(c, LastCheckpoint)), None)
        saved = None
        if last is not None:
            try:
                saved = int(read_checkpoint(last, expect="state_dict", resume=True, mmap=True)["global_step"])
            except (CheckpointError, FileNotFoundError):
                saved = None
        if saved is None:
            message = (f"training stopped by {name} at step {step}; no last.ckpt was written "
                       "(callbacks.last_checkpoint=null, or stopped before its first save): a rerun starts afresh")
            return TrainingInterrupted(message, EXIT_CODES[self.signum], name, step, None)
        message = (f"training stopped by {name} at step {step}; last.ckpt (step {saved}) is {last}: resume with "
                   f"python -m fusionvo.train <the same overrides> ckpt_path={last}, or rerun the same command "
                   "with resume_interrupted=true")
        return TrainingInterrupted(message, EXIT_CODES[self.signum], name, step, last)


@contextmanager
def stop_on_signal(trainer: pl.Trainer) -> Iterator[None]:
    """Around ``trainer.fit``: Ctrl-C (SIGINT) or SIGTERM (``timeout``, a cluster's pre-emption) stops the
    fit at the end of the current training batch and raises :class:`TrainingInterrupted`.

    At the stop, :class:`LastCheckpoint` writes ``last.ckpt`` for that step (as a periodic save would,
    so the fit resumes exactly from it); a signal before the first training batch stops at once. A
    second Ctrl-C stops at once too; ``last.ckpt`` is then the previous save (written atomically, so
    whole). Whatever the fit raises after a signal (a SIGTERM during validation: Lightning's
    ``SIGTERMException``; a DataLoader worker killed by the same signal) becomes the same stop.

    Exit codes (:attr:`TrainingInterrupted.exit_code`, 128 + the signal number, as a shell reports a
    command killed by it): 130 for SIGINT, 143 for SIGTERM. ``fusionvo.utils.cli.run_job`` prints the
    message as the one line and exits with it.

    A signal during validation stops at once too (the resume point is the last save). In one process,
    Lightning's own SIGTERM handler is set aside once training starts (its loops would stop right after
    the batch end, before the stop is saved); with several (DDP) it runs beside ours and tells the other
    ranks. Outside the main thread signals cannot be caught and the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stop = _SignalStop(trainer)
    previous = {signum: signal.getsignal(signum) for signum in EXIT_CODES}
    for signum in EXIT_CODES:
        signal.signal(signum, stop.handle)
    trainer.callbacks.append(stop)
    stop.fitting = True
    try:
        yield
    except BaseException:
        stop.fitting = False
        if stop.signum is None:
            raise
        raise stop.interrupted(trainer) from None
    finally:
        stop.fitting = False
        if stop in trainer.callbacks:
            trainer.callbacks.remove(stop)
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)
        stop.restore()
    if stop.signum is not None:  # during the last save or validation: the fit ended, the stop stands
        raise stop.interrupted(trainer)
