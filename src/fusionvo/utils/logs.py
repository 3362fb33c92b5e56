"""One line per log record: Lightning's loggers go through the handlers Hydra configured.

``import lightning`` gives its ``lightning`` logger a stream handler of its own; under Hydra, whose root
handlers print every record too, each Lightning line then appears twice (``INFO: Seed set to 0`` and
``[...][lightning.fabric.utilities.seed][INFO] - Seed set to 0``). Lightning also advertises its cloud
products at every Trainer start ("💡 Tip: ..."), which says nothing about the run.
"""

from __future__ import annotations

import logging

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
