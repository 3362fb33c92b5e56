"""What a run shows and keeps besides its metrics: dashboard images and the run directory's files."""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from fusionvo import plots
from fusionvo.trajectory import rebase, save_kitti_poses
from fusionvo.utils.media import colorize_disparity, log_images, to_uint8_image


def _stack_rows(images: Sequence[torch.Tensor]) -> np.ndarray:
    """Samples ``(C, H, W)`` in [0, 1] stacked vertically into one ``(k·H, W, 3)`` uint8 panel."""
    return np.concatenate([to_uint8_image(img) for img in images])


def _disparity_rows(disps: Sequence[torch.Tensor]) -> np.ndarray:
    return np.concatenate([colorize_disparity(d) for d in disps])


class ImagePanels(Callback):
    """Images to every active logger (:func:`fusionvo.utils.media.log_images`), from rank zero.

    * every ``every_n_steps`` optimiser steps: the target frame, its disparity, both warped sources
      and the auto-mask (``train/*``; what ``training_step`` returns under ``"panels"``), and the mlf
      net's exchanged fractions as scalars;
    * each validation: the first batch's frames and disparities (``val/input``, ``val/disparity``)
      and every sequence's trajectory against the ground truth (``val/trajectory/<seq>``).

    Args:
        every_n_steps: training panels every N steps (0: never).
        num_images: samples per panel.
    """

    def __init__(self, every_n_steps: int = 250, num_images: int = 2) -> None:
        if not isinstance(every_n_steps, int) or every_n_steps < 0:
            raise ValueError(f"callbacks.image_panels.every_n_steps must be an integer >= 0, got {every_n_steps!r}")
        if not isinstance(num_images, int) or num_images < 1:
            raise ValueError(f"callbacks.image_panels.num_images must be an integer >= 1, got {num_images!r}")
        self.every_n_steps = every_n_steps
        self.num_images = num_images
        self._due = False
        self._step = 0  # the training step the panels show (counted before its optimiser step)

    def _send(self, trainer: pl.Trainer, images: Mapping[str, np.ndarray], step: int | None = None) -> None:
        if trainer.is_global_zero and trainer.loggers:
            log_images(trainer.loggers, dict(images), step=int(trainer.global_step if step is None else step))

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        self._step = trainer.global_step
        self._due = bool(self.every_n_steps) and self._step % self.every_n_steps == 0

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        panels = outputs.get("panels") if isinstance(outputs, Mapping) else None
        if not self._due or panels is None:
            return
        pl_module.log_exchange_fractions()
        k = min(self.num_images, panels["target"].shape[0])
        self._send(trainer, {
            "train/input": _stack_rows(panels["target"][:k]),
            "train/disparity": _disparity_rows(panels["disparity"][:k]),
            "train/warped_prev": _stack_rows(panels["warped_prev"][:k]),
            "train/warped_next": _stack_rows(panels["warped_next"][:k]),
            "train/automask": _stack_rows(panels["automask"][:k]),
        }, step=self._step)

    def on_validation_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any,
                                batch: Any, batch_idx: int, dataloader_idx: int = 0) -> None:
        if batch_idx != 0 or trainer.sanity_checking or not isinstance(outputs, torch.Tensor):
            return
        k = min(self.num_images, batch["frames"].shape[0])
        self._send(trainer, {"val/input": _stack_rows(batch["frames"][:k, 0]),
                             "val/disparity": _disparity_rows(outputs[:k, 0])})

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        metric = getattr(pl_module, "val_odometry", None)
        if metric is None or not metric.results or trainer.sanity_checking or not trainer.is_global_zero \
                or not trainer.loggers:
            return
        images = {}
        with tempfile.TemporaryDirectory() as tmp:
            for seq, result in metric.results.items():
                gt_poses = metric.gt_poses[seq]
                path = plots.plot_trajectories(
                    rebase(gt_poses), {pl_module.hparams.fusion: result.aligned_in_sequence_frame(gt_poses)},
                    Path(tmp) / f"{seq}.png", title=f"val sequence {seq}, step {trainer.global_step}")
                images[f"val/trajectory/{seq}"] = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        self._send(trainer, images)


class RunOutputs(Callback):
    """The run directory's files: after the test, ``trajectories/<seq>.txt`` (as predicted, un-aligned),
    ``plots/{trajectory,segment_errors,rpe}_<seq>.png`` (:func:`fusionvo.plots.plot_sequence`, hard
    sections shaded); after training and after the test, ``plots/gamma_histograms.png`` (mlf).

    Args:
        dirpath: the run directory.
    """

    def __init__(self, dirpath: str | Path) -> None:
        self.dirpath = Path(dirpath)

    def _gamma_histograms(self, pl_module: pl.LightningModule) -> None:
        gammas = pl_module.pose_net.exchange_gammas()
        if gammas:
            plots.plot_gamma_histograms(gammas, float(pl_module.pose_net.threshold),
                                        self.dirpath / "plots" / "gamma_histograms.png")

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.is_global_zero:  # the nets hold what was validated (the EMA when on)
            self._gamma_histograms(pl_module)

    def on_test_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        metric = getattr(pl_module, "test_odometry", None)
        if metric is None or not metric.results or not trainer.is_global_zero:
            return
        sections = getattr(pl_module, "test_sections", {})
        for seq, trajectory in metric.trajectories.items():
            save_kitti_poses(self.dirpath / "trajectories" / f"{seq}.txt", trajectory)
            plots.plot_sequence(seq, metric.gt_poses[seq], {pl_module.hparams.fusion: metric.results[seq]},
                                self.dirpath / "plots", sections=sections.get(seq, ()))
        self._gamma_histograms(pl_module)
