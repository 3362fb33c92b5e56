"""The end of a job's experiment loggers: nothing of one job may leak into the next job of a multirun.

:func:`finish_loggers` after a finished run; :func:`close_wandb` also after a failed one (the wandb run
is then ended with a non-zero exit code).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any


def finish_loggers(loggers: Iterable[Any]) -> None:
    """Finalise every logger (open files flushed and closed) and end the wandb run."""
    from lightning.pytorch.loggers import WandbLogger

    for logger in loggers:
        logger.finalize("success")
        if isinstance(logger, WandbLogger):
            close_wandb(exit_code=0)


def close_wandb(exit_code: int = 1) -> None:
    """End the open wandb run and wait until its record is on disk (nothing when wandb was never imported).

    ``wandb.finish`` returns once the wandb service has acknowledged the run's exit, but the service
    process may still hold the offline ``run-*.wandb`` record unwritten (seen: only its 7-byte header
    when the job returned). ``wandb.teardown`` shuts the service down and waits for it, so the record is
    complete when a job ends; the next job of a multirun starts a service of its own.
    """
    wandb = sys.modules.get("wandb")
    if wandb is None:
        return
    if getattr(wandb, "run", None) is not None:
        wandb.finish(exit_code=exit_code)
    wandb.teardown()
