"""What a run cost: its recorded training and data-loading time, on how many CPU cores."""

from __future__ import annotations

from typing import Any, NamedTuple


class JobCost(NamedTuple):
    """A job's training + data-loading seconds on ``cores`` CPU cores; ``estimated``: it was resumed part-way,
    and its time before the resume is estimated at the rate after it."""

    seconds: float
    cores: int
    estimated: bool = False


def run_cost(record: dict[str, Any], cores: object, steps: object) -> JobCost | None:
    """The :class:`JobCost` of a metrics.json or depth_start.json of ``steps`` optimiser steps; None where
    it records neither time. A resumed run's ``train_seconds`` count the steps from ``resumed_from_step``."""
    train, data = (record.get(k) if isinstance(record.get(k), int | float) else None
                   for k in ("train_seconds", "data_seconds"))
    if train is None and data is None:
        return None
    resumed = record.get("resumed_from_step")
    estimated = isinstance(resumed, int) and isinstance(steps, int) and 0 < resumed < steps and train is not None
    scale = steps / (steps - resumed) if estimated else 1.0
    return JobCost(float((train or 0.0) * scale + (data or 0.0)), cores if isinstance(cores, int) else 1, estimated)
