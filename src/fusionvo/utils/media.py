"""Images and figures to whichever Lightning loggers are active.

TensorBoard gets ``add_image``, Weights & Biases ``log_image``, and loggers without media support
(CSV) get PNG files under ``<logger.log_dir>/images/``. One call, every logger.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from lightning.pytorch.loggers import CSVLogger, Logger, TensorBoardLogger, WandbLogger
from matplotlib import colormaps
from matplotlib.figure import Figure

log = logging.getLogger(__name__)


def to_uint8_image(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """``(3, H, W)`` / ``(1, H, W)`` / ``(H, W)`` tensor in [0, 1] → ``(H, W, 3)`` uint8 RGB."""
    array = image.detach().float().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if array.ndim == 3 and array.shape[0] in (1, 3):
        array = np.moveaxis(array, 0, -1)
    if array.ndim == 2:
        array = array[..., None]
    if array.shape[-1] == 1:
        array = np.repeat(array, 3, axis=-1)
    if array.dtype != np.uint8:
        array = (np.clip(array, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(array)


def colorize_disparity(disp: torch.Tensor, cmap: str = "magma") -> np.ndarray:
    """``(1, H, W)`` or ``(H, W)`` disparity → ``(H, W, 3)`` uint8 colour map.

    Normalised by the 95th percentile (Monodepth2's visualisation) so a few near pixels do not wash
    out the rest.
    """
    values = disp.detach().float().cpu().numpy().squeeze()
    vmin = float(values.min())
    vmax = float(np.percentile(values, 95))
    normalised = np.clip((values - vmin) / max(vmax - vmin, 1e-8), 0.0, 1.0)
    rgb = colormaps[cmap](normalised)[..., :3]
    return to_uint8_image(rgb)


def figure_to_image(figure: Figure) -> np.ndarray:
    """Render a matplotlib figure to an ``(H, W, 3)`` uint8 array."""
    figure.canvas.draw()
    rgba = np.asarray(figure.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def _file_stem(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", key).strip("_")


def _png_dir(logger: Logger) -> Path | None:
    log_dir = getattr(logger, "log_dir", None) or getattr(logger, "save_dir", None)
    return Path(log_dir) / "images" if log_dir else None


def log_images(
    loggers: Sequence[Logger],
    images: Mapping[str, np.ndarray],
    step: int,
    fallback_dir: str | Path | None = None,
) -> list[Path]:
    """Send ``{key: (H, W, 3) uint8}`` images to every logger.

    Args:
        loggers: the trainer's loggers (``trainer.loggers``).
        images: tag → RGB image.
        step: global step the images belong to.
        fallback_dir: where PNGs go when no logger is active (None: nowhere).

    Returns:
        The PNG files written (CSV loggers and the fallback).
    """
    written: list[Path] = []
    png_dirs: list[Path] = []
    for logger in loggers:
        if isinstance(logger, TensorBoardLogger):
            for key, image in images.items():
                logger.experiment.add_image(key, image, global_step=step, dataformats="HWC")
        elif isinstance(logger, WandbLogger):
            for key, image in images.items():
                logger.log_image(key=key, images=[image], step=step)
        elif isinstance(logger, CSVLogger) or _png_dir(logger) is not None:
            png_dir = _png_dir(logger)
            if png_dir is not None:
                png_dirs.append(png_dir)
    if not loggers and fallback_dir is not None:
        png_dirs.append(Path(fallback_dir))
    for png_dir in png_dirs:
        png_dir.mkdir(parents=True, exist_ok=True)
        for key, image in images.items():
            path = png_dir / f"{_file_stem(key)}_{step:07d}.png"
            cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            written.append(path)
    return written
