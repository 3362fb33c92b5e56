"""What every command-line entry point shares: where the configs are, and the error policy.

Bad input (a :data:`USER_ERRORS` exception: a missing file, a wrong value) is ONE ``error: ...`` line on
stderr and exit code 2, no traceback; anything else is a crash (traceback, exit code 1).

A Hydra task that trains (``fusionvo.train``) runs its body under :func:`run_job`, which also records the
failure and, in a multirun, lets the sweep go on.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn, TypeVar


def _conf_dir() -> Path:
    """``conf/`` of the checkout (a source tree or an editable install), else the copy that a built
    package carries as ``fusionvo/conf`` (setup.py)."""
    package = Path(__file__).resolve().parents[1]
    checkout = package.parents[1] / "conf"
    return checkout if (checkout / "train.yaml").is_file() else package / "conf"


#: The entry points' Hydra config path.
CONF_DIR = _conf_dir()
USER_ERROR_EXIT = 2
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError)

T = TypeVar("T")
log = logging.getLogger(__name__)


def fail(message: str) -> NoReturn:
    """Report bad input in one line and exit with :data:`USER_ERROR_EXIT`."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(USER_ERROR_EXIT)


@contextmanager
def one_line_errors(types: tuple[type[BaseException], ...] = USER_ERRORS) -> Iterator[None]:
    """Turn ``types`` raised inside the block into :func:`fail`."""
    try:
        yield
    except types as err:
        fail(str(err))


def root_cause(err: BaseException) -> BaseException:
    """The error a constructor raised, not Hydra's ``InstantiationException`` around it."""
    from hydra.errors import InstantiationException

    while isinstance(err, InstantiationException) and err.__cause__ is not None:
        err = err.__cause__
    return err


def is_multirun() -> bool:
    """Whether this process runs a job of a Hydra multirun (``-m``)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def is_rank_zero() -> bool:
    """Whether this is the first process of a distributed run (or the only one)."""
    return all(int(os.environ.get(var, "0")) == 0 for var in ("RANK", "LOCAL_RANK", "NODE_RANK"))


def run_job(
    job: Callable[[], T],
    *,
    on_failure: Callable[[BaseException], None] | None = None,
    usage_errors: tuple[type[BaseException], ...] = (),
    expected: tuple[type[BaseException], ...] = USER_ERRORS,
    keep_going: bool = False,
    logger: logging.Logger = log,
) -> T | None:
    """Run a Hydra job's body under the error policy of a job that must leave a record.

    On an exception (Hydra's instantiation wrapper removed, :func:`root_cause`): ``on_failure(err)``
    (e.g. write the failure record; its own error is logged, never raised), a log line (with the
    traceback unless it is a usage error), then

    - ``keep_going`` (a multirun): return None, the sweep goes on with its next job;
    - else one ``error: ...`` line on stderr and exit code 2 for ``usage_errors``, 1 for ``expected``
      ones, and the error re-raised (traceback) for anything else.
    """
    try:
        return job()
    except Exception as raised:
        err = root_cause(raised)
        if on_failure is not None:
            try:
                on_failure(err)
            except Exception as record_err:  # noqa: BLE001 - the job's own error is the one to report
                logger.error("could not record the failure: %s", record_err)
        logger.error("job failed: %s: %s", type(err).__name__, err, exc_info=not isinstance(err, usage_errors))
        if keep_going:
            return None
        if isinstance(err, usage_errors):
            fail(str(err))
        print(f"error: {err}", file=sys.stderr)
        if isinstance(err, expected):
            sys.exit(1)
        raise err from None
