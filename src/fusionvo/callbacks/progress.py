"""The whole run's plan and its ETA: how many optimiser steps, how long they take, when the run ends.

:class:`RunPlan` logs the planned steps when training starts and, after a few steps, the measured time a
step and the estimated total; a CPU run planned for more than an hour also says how long and points to
``experiment=synthetic_quick``. Then it logs the step, the time a step and the time left every
``every_s`` seconds, so a run whose output goes to a file (no live bar there) shows its progress too. :class:`RunProgressBar` is Lightning's rich bar with the run's step and
ETA beside the epoch's.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import RichProgressBar

log = logging.getLogger(__name__)

#: Steps left out of the step-time estimate (the first ones warm up allocators and kernels).
WARMUP_STEPS = 2
#: A CPU plan longer than this many seconds gets a warning that names the quick recipe.
LONG_CPU_RUN_S = 3600.0


def format_duration(seconds: float) -> str:
    """``3725`` -> ``'1 h 02 min'``, ``95`` -> ``'1 min 35 s'``, ``7`` -> ``'7 s'``.

    >>> format_duration(3725.0), format_duration(95.0), format_duration(7.2)
    ('1 h 02 min', '1 min 35 s', '7 s')
    """
    seconds = max(0, int(round(seconds)))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours} h {minutes:02d} min"
    return f"{minutes} min {secs:02d} s" if minutes else f"{secs} s"


class Stopwatch:
    """Durations of repeated intervals: :meth:`start`, then :meth:`stop` appends the seconds since."""

    def __init__(self) -> None:
        self.seconds: list[float] = []
        self._start: float | None = None

    def start(self) -> None:
        self._start = time.perf_counter()

    def stop(self) -> None:
        if self._start is not None:
            self.seconds.append(time.perf_counter() - self._start)
            self._start = None


class StepClock:
    """Wall time of optimiser steps and validations; the remaining time of a run of ``total`` steps."""

    def __init__(self, warmup: int = WARMUP_STEPS) -> None:
        self.warmup = warmup
        self.steps, self.validations = Stopwatch(), Stopwatch()

    @property
    def step_seconds(self) -> list[float]:
        return self.steps.seconds

    @property
    def val_seconds(self) -> list[float]:
        return self.validations.seconds

    def seconds_per_step(self) -> float | None:
        """The median step time after the warm-up (None before a measured step)."""
        measured = sorted(self.step_seconds[self.warmup:])
        return measured[len(measured) // 2] if measured else None

    def remaining(self, done: int, total: int, val_every: int | None) -> float | None:
        """Seconds left for ``total - done`` steps and the validations among them."""
        per_step = self.seconds_per_step()
        if per_step is None or total <= 0:
            return None
        left = max(0, total - done)
        seconds = per_step * left
        if val_every and self.val_seconds:
            seconds += (sum(self.val_seconds) / len(self.val_seconds)) * (total // val_every - done // val_every)
        return seconds


def planned_steps(trainer: pl.Trainer) -> int | None:
    """The optimiser steps the trainer will run (``max_steps``, or the epochs' batches), None if unbounded."""
    try:
        total = trainer.estimated_stepping_batches
    except Exception:  # noqa: BLE001 - no dataloader length (an iterable dataset)
        return None
    return int(total) if total not in (None, float("inf")) and total > 0 else None


def _val_every(trainer: pl.Trainer) -> int | None:
    interval = trainer.val_check_interval
    return int(interval) if isinstance(interval, int) and interval > 0 and trainer.check_val_every_n_epoch is None else None


class RunPlan(pl.Callback):
    """Logs the plan up front, the estimated total once ``estimate_after`` steps are measured, and then
    the progress every ``every_s`` seconds of training (None: never)."""

    def __init__(self, estimate_after: int = WARMUP_STEPS + 3, every_s: float | None = 300.0) -> None:
        self.estimate_after = estimate_after
        self.every_s = every_s
        self.clock = StepClock()
        self.total: int | None = None
        self._estimated = False
        self._last_report = 0.0

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.total = planned_steps(trainer)
        if not trainer.is_global_zero:
            return
        every = _val_every(trainer)
        where = f" (from step {trainer.global_step})" if trainer.global_step else ""
        log.info("plan: %s optimiser steps%s, %s, precision %s", self.total or "unbounded", where,
                 f"validation every {every} steps" if every else "validation every epoch", trainer.precision)

    def on_train_batch_start(self, trainer: pl.Trainer, *args: Any) -> None:
        self.clock.steps.start()

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, *args: Any) -> None:
        self.clock.steps.stop()
        measured = len(self.clock.step_seconds)
        if measured < self.estimate_after or not trainer.is_global_zero or not self.total:
            return
        if self._estimated:
            self._report_progress(trainer)
            return
        self._estimated = True
        self._last_report = time.monotonic()
        per_step = self.clock.seconds_per_step() or 0.0
        left = self.clock.remaining(trainer.global_step, self.total, _val_every(trainer)) or 0.0
        ends = (dt.datetime.now() + dt.timedelta(seconds=left)).strftime("%H:%M")
        log.info("estimate: %.2f s a step, %s for the %d steps left (ends about %s)",
                 per_step, format_duration(left), self.total - trainer.global_step, ends)
        if trainer.accelerator.__class__.__name__ == "CPUAccelerator" and left > LONG_CPU_RUN_S:
            log.warning("this CPU run takes about %s; experiment=synthetic_quick trains the CPU recipe "
                        "(330 steps at 64x192) in minutes", format_duration(left))

    def _report_progress(self, trainer: pl.Trainer) -> None:
        now = time.monotonic()
        if self.every_s is None or now - self._last_report < self.every_s or trainer.global_step >= self.total:
            return
        self._last_report = now
        left = self.clock.remaining(trainer.global_step, self.total, _val_every(trainer)) or 0.0
        ends = (dt.datetime.now() + dt.timedelta(seconds=left)).strftime("%H:%M")
        log.info("progress: step %d/%d (%d %%), %.2f s a step, %s left (ends about %s)", trainer.global_step,
                 self.total, 100 * trainer.global_step // self.total, self.clock.seconds_per_step() or 0.0,
                 format_duration(left), ends)

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.state.fn == "fit":
            self.clock.validations.start()

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.clock.validations.stop()


class RunProgressBar(RichProgressBar):
    """Lightning's rich bar, with the run's ``step/total`` and the whole run's ETA beside the epoch's."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.clock = StepClock()
        self.total: int | None = None

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        super().on_train_start(trainer, pl_module)
        self.total = planned_steps(trainer)

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        super().on_train_batch_start(trainer, pl_module, batch, batch_idx)
        self.clock.steps.start()

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        self.clock.steps.stop()
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        super().on_validation_start(trainer, pl_module)
        if trainer.state.fn == "fit":
            self.clock.validations.start()

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.clock.validations.stop()
        super().on_validation_end(trainer, pl_module)

    def get_metrics(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> dict[str, Any]:
        metrics = super().get_metrics(trainer, pl_module)
        if self.total and trainer.state.fn == "fit":
            metrics["run"] = f"{trainer.global_step}/{self.total}"
            left = self.clock.remaining(trainer.global_step, self.total, _val_every(trainer))
            if left is not None:
                metrics["run ETA"] = format_duration(left)
        return metrics
