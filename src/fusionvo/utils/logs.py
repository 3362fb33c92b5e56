"""One line per log record: Lightning's loggers go through the handlers Hydra configured; a failure's
traceback goes to the log file, not the console (:func:`log_split`).

``import lightning`` gives its ``lightning`` logger a stream handler of its own; under Hydra, whose root
handlers print every record too, each Lightning line then appears twice (``INFO: Seed set to 0`` and
``[...][lightning.fabric.utilities.seed][INFO] - Seed set to 0``). Lightning also advertises its cloud
products at every Trainer start ("💡 Tip: ..."), which says nothing about the run.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

LIGHTNING_LOGGERS = ("lightning", "lightning.pytorch", "lightning.fabric", "pytorch_lightning", "lightning_fabric")


class _DropAdvertising(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith("💡 Tip:")


def route_lightning_logs() -> None:
    """Drop Lightning's own handlers where the root logger has handlers (Hydra's), and its tips."""
    import lightning.pytorch  # noqa: F401  (installs the handlers this removes)

    has_root_handlers = logging.getLogger().hasHandlers()
    for name in LIGHTNING_LOGGERS:
        logger = logging.getLogger(name)
        if has_root_handlers:
            for handler in list(logger.handlers):
                logger.removeHandler(handler)
            logger.propagate = True
    # a filter acts on records logged to its own logger only: the tips come from rank_zero's
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropAdvertising) for f in rank_zero.filters):
        rank_zero.addFilter(_DropAdvertising())


# ------------------------------------------------------------------ a failure: its traceback in the log file


def _handlers(logger: logging.Logger) -> list[logging.Handler]:
    """The handlers a record of ``logger`` reaches (its own, then its parents' while it propagates)."""
    found: list[logging.Handler] = []
    current: logging.Logger | None = logger
    while current is not None:
        found.extend(current.handlers)
        current = current.parent if current.propagate else None
    return found


def _is_log_file(handler: logging.Handler) -> bool:
    # a file handler to os.devnull (pytest installs one) keeps nothing
    return isinstance(handler, logging.FileHandler) and handler.baseFilename != os.path.abspath(os.devnull)


def log_files(logger: logging.Logger | None = None) -> list[Path]:
    """The files that ``logger``'s records go to (Hydra's job log ``<run_dir>/<task>.log``), if any."""
    return [Path(h.baseFilename) for h in _handlers(logger or logging.getLogger()) if _is_log_file(h)]


def log_split(logger: logging.Logger, level: int, message: str, exc_info: BaseException | None = None,
              *, console: bool = True, console_traceback: bool = False) -> list[Path]:
    """Log ``message`` with ``exc_info``'s traceback to the log files only, and (``console``) the message
    alone to the other handlers (the console); returns the log files written.

    ``console_traceback`` (``debug=true``, ``HYDRA_FULL_ERROR=1``): the console gets the traceback too.
    """
    if not logger.isEnabledFor(level):
        return []
    exc = (type(exc_info), exc_info, exc_info.__traceback__) if exc_info is not None else None
    written = []
    for handler in _handlers(logger):
        if isinstance(handler, logging.FileHandler) and not _is_log_file(handler):
            continue
        to_file = isinstance(handler, logging.FileHandler)
        if not (to_file or console) or level < handler.level:
            continue
        with_traceback = to_file or console_traceback
        record = logger.makeRecord(logger.name, level, "(fusionvo)", 0, message, (), exc if with_traceback else None)
        handler.handle(record)
        if to_file:
            written.append(Path(handler.baseFilename))
    return written


def write_error_log(prog: str, err: BaseException, directory: str | Path | None = None) -> Path:
    """Write ``err``'s traceback to a fresh file (for an entry point without a log file of its own):
    ``<directory or the temp dir>/fusionvo-errors/<prog>-<time>-<random>.log``."""
    import tempfile
    import time
    import traceback

    folder = Path(directory if directory is not None else tempfile.gettempdir()) / "fusionvo-errors"
    folder.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(prefix=f"{prog.replace('.', '_')}-{time.strftime('%Y%m%d-%H%M%S')}-",
                                    suffix=".log", dir=folder)
    os.close(handle)
    path = Path(name)
    text = "".join(traceback.format_exception(type(err), err, err.__traceback__))
    path.write_text(f"{prog} failed at {time.strftime('%Y-%m-%d %H:%M:%S')}\n{text}")
    return path
