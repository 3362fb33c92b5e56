"""What every command-line entry point shares: where the configs are, and the error policy.

Bad input (a :data:`USER_ERRORS` exception: a missing file, a wrong value) is ONE ``error: ...`` line on
stderr and exit code 2, no traceback; anything else is a crash (traceback, exit code 1).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

#: ``conf/`` of the checkout (the entry points' Hydra config path).
CONF_DIR = Path(__file__).resolve().parents[3] / "conf"
USER_ERROR_EXIT = 2
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError)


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
