"""The LightningModule: depth net + pose net (one per fusion) trained with the self-supervised loss.

Training (per snippet t−1, t, t+1): one depth-net call over the 3 augmented frames, one pose-net call
for both sources (stacked on the batch), poses ``T_t→t−1`` and ``T_t→t+1``, then
:class:`fusionvo.losses.SelfSupervisedLoss` against the un-augmented frames. Validation and test run
odometry over whole sequences: for each pair (t, t+1) the pose net gives ``T_t→t+1`` and
``M_t = T^-1`` goes into :class:`fusionvo.metrics.OdometryMetric`.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import lightning.pytorch as pl
import numpy as np
import torch
from torch import nn

from fusionvo import plots
from fusionvo.checkpoint import EMA_KEY, build_checkpoint_meta, load_depth_init
from fusionvo.ema import WeightEMA
from fusionvo.geometry import depth_to_disp, disp_to_depth, pose_vec_to_mat
from fusionvo.inference import consecutive_pairs, infer_pairs
from fusionvo.inference import pair_disparities as _pair_disparities
from fusionvo.losses import LossOutput, SelfSupervisedLoss
from fusionvo.metrics import DepthMetric, OdometryMetric, condition_breakdown
from fusionvo.models import exchange_summary
from fusionvo.trajectory import invert_affine, save_kitti_poses
from fusionvo.utils.media import colorize_disparity, log_images, to_uint8_image

log = logging.getLogger(__name__)

OptimizerFactory = Callable[[Iterable[nn.Parameter]], torch.optim.Optimizer]
SchedulerFactory = Callable[[torch.optim.Optimizer], Any]

ODOMETRY_KEYS = ("t_rel", "r_rel", "ate_rmse", "rpe_trans", "rpe_rot")
DEPTH_SOURCES = ("predicted", "ground_truth")
COMPILE_TARGETS = ("depth_net", "pose_net", "loss")


class FusionVOSystem(pl.LightningModule):
    """Self-supervised depth and ego-motion learning for one fusion variant.

    Args:
        depth_net: ``fusionvo.models.DepthNet``-like: ``forward(img (B,3,H,W)) -> DepthOutput``.
        pose_net: a ``fusionvo.models`` pose net: ``forward(rgb_t, rgb_s, disp_t, disp_s) -> (B, 6)``.
        loss: the self-supervised loss.
        optimizer: ``params -> Optimizer`` (a Hydra ``_partial_``).
        scheduler: ``Optimizer -> LRScheduler`` or None.
        scheduler_interval: ``epoch`` or ``step`` (what the scheduler's milestones count).
        detach_pose_disp: feed the pose net detached disparities (the paper does not).
        pose_lr_scale: the pose net's learning rate is the optimiser's times this (its own param group;
            the scheduler scales both groups alike). 1 = one learning rate, as the paper.
        exchange_lr_scale: the γ of the pose net's channel-exchange batch norms learn at the optimiser's
            rate times this (a third param group); None: as the rest of the pose net. Adam moves a
            weight by about its learning rate per step, so in a few hundred steps at 3e-4 no γ can
            fall from 1 to the 0.02 threshold; this lets the regulariser act within a short budget.
        depth_source: what the pose net's depth stream gets: ``predicted`` (the depth net's
            disparity) or ``ground_truth`` (the data's true depth as the same normalised disparity,
            :func:`fusionvo.geometry.depth_to_disp`; needs ``data.train_depth=true``), the oracle bound.
        depth_init: a checkpoint whose depth-net weights start the depth net (a shared pretrained
            start; :func:`fusionvo.checkpoint.load_depth_init`); None: a fresh depth net.
        depth_frozen_steps: the depth net gets no gradient for this many first optimiser steps (its
            disparities are detached; Adam skips it). From a pretrained depth start, the untrained pose
            net's first poses otherwise undo the start: validation abs_rel went 0.158 -> 0.57 in 139 steps.
        ema_decay: validate, select and test an exponential moving average of the nets' weights with
            this decay (:class:`fusionvo.ema.WeightEMA`); None: the weights as trained.
        select_on: the validation average (one of ``ODOMETRY_KEYS``, lower is better) that ``best_val``
            follows; ``callbacks.model_checkpoint.monitor`` follows the same key in the configs.
        compile: ``torch.compile`` the training step's calls of these (``depth_net``, ``pose_net``,
            ``loss``; True: all three, False: none). Validation and test run the plain modules, so
            only the training shapes compile; the weights are the same objects, checkpoints unchanged.
        channels_last: keep the nets' conv weights (hence their activations) in channels-last layout,
            oneDNN's and the tensor cores' native one: the same numbers, a faster step.
        fusion: the pose net's registry name (``mlf`` also logs channel-exchange fractions).
        checkpoint_meta: ``fusionvo.checkpoint`` meta stored as ``checkpoint["fusionvo"]`` so the
            nets can be rebuilt without Hydra (``fusionvo.checkpoint.load_model_checkpoint``); None:
            built from the nets' own constructor arguments (``init_kwargs``).
        run_dir: where the test stage writes ``trajectories/`` and ``plots/`` (None: nowhere).
        min_depth, max_depth: disparity → depth range.
        alignment: trajectory alignment of the odometry metrics (``7dof`` monocular protocol).
        log_images_every_n_steps: training images every N steps (0: never).
        num_log_images: samples per logged image panel.
        force_nan_steps: global steps whose loss is replaced by NaN (tests of the non-finite guard).
    """

    def __init__(
        self,
        depth_net: nn.Module,
        pose_net: nn.Module,
        loss: SelfSupervisedLoss,
        optimizer: OptimizerFactory,
        scheduler: SchedulerFactory | None = None,
        scheduler_interval: str = "epoch",
        detach_pose_disp: bool = False,
        pose_lr_scale: float = 1.0,
        exchange_lr_scale: float | None = None,
        depth_source: str = "predicted",
        depth_init: str | Path | None = None,
        depth_frozen_steps: int = 0,
        compile: bool | Sequence[str] = False,
        channels_last: bool = True,
        ema_decay: float | None = None,
        select_on: str = "t_rel",
        fusion: str = "mlf",
        checkpoint_meta: dict[str, Any] | None = None,
        run_dir: str | Path | None = None,
        min_depth: float = 0.1,
        max_depth: float = 100.0,
        alignment: str = "7dof",
        log_images_every_n_steps: int = 250,
        num_log_images: int = 2,
        force_nan_steps: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if scheduler_interval not in ("epoch", "step"):
            raise ValueError(f"model.scheduler_interval must be 'epoch' or 'step', got {scheduler_interval!r}")
        if ema_decay is not None and not 0.0 < ema_decay < 1.0:
            raise ValueError(f"model.ema_decay must be in (0, 1) or null, got {ema_decay!r}")
        if select_on not in ODOMETRY_KEYS:
            raise ValueError(f"model.select_on must be one of {ODOMETRY_KEYS}, got {select_on!r}")
        if not pose_lr_scale > 0:
            raise ValueError(f"model.pose_lr_scale must be > 0, got {pose_lr_scale!r}")
        if exchange_lr_scale is not None and not exchange_lr_scale > 0:
            raise ValueError(f"model.exchange_lr_scale must be > 0 or null, got {exchange_lr_scale!r}")
        if depth_source not in DEPTH_SOURCES:
            raise ValueError(f"fusion.depth_source must be one of {DEPTH_SOURCES}, got {depth_source!r}")
        if not isinstance(depth_frozen_steps, int) or depth_frozen_steps < 0:
            raise ValueError(f"model.depth_frozen_steps must be an integer >= 0, got {depth_frozen_steps!r}")
        compile_targets = _compile_targets(compile)
        if depth_init is not None:
            load_depth_init(depth_net, depth_init)
        self.save_hyperparameters(ignore=["depth_net", "pose_net", "loss", "optimizer", "scheduler", "run_dir"])
        if channels_last:  # in place: the Parameter objects stay, so optimisers and checkpoints are unaffected
            depth_net.to(memory_format=torch.channels_last)
            pose_net.to(memory_format=torch.channels_last)
        self.depth_net = depth_net
        self.pose_net = pose_net
        self.loss = loss
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.checkpoint_meta = checkpoint_meta if checkpoint_meta is not None else _nets_meta(
            depth_net, pose_net, min_depth=min_depth, max_depth=max_depth, depth_source=depth_source)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.force_nan_steps = {int(s) for s in force_nan_steps}
        self.val_odometry: OdometryMetric | None = None
        self.test_odometry: OdometryMetric | None = None
        self.val_depth: DepthMetric | None = None
        self.test_depth: DepthMetric | None = None
        self.best_val: dict[str, Any] | None = None
        self.last_step_skipped: bool | None = None  # read by fusionvo.callbacks.NonFiniteLossGuard
        self.test_results: dict[str, dict[str, float]] | None = None
        self.test_depth_results: dict[str, float] | None = None
        # {seq: {condition: {rpe_trans, rpe_rot, pairs}}, "average": ...} (fusionvo.metrics.conditions)
        self.test_conditions: dict[str, dict[str, dict[str, float]]] | None = None
        self._test_labels: dict[str, np.ndarray] = {}  # per-frame condition labels of the test sequences
        self._test_sections: dict[str, list[tuple[str, int, int]]] = {}  # their hard sections (plots)
        self.test_exchange: dict[str, Any] | None = None  # channel exchange of the tested weights
        self.ema: WeightEMA | None = None  # built at the first optimiser step (on the final device)
        self._ema_to_load: dict[str, Any] | None = None  # from a resumed checkpoint
        # torch.compile wrappers of the training calls (not submodules: no second copy in state_dict)
        self._compiled: dict[str, Callable[..., Any]] = {
            name: torch.compile(getattr(self, name), dynamic=False) for name in compile_targets
        }
        self._first_step_start: float | None = None
        self.compile_seconds: float | None = None  # the first training step's wall time, compiling included

    # ------------------------------------------------------------------ nets

    @property
    def rotation(self) -> str:
        return getattr(self.pose_net, "rotation", "axisangle")

    def predict_disparities(self, frames: torch.Tensor) -> list[torch.Tensor]:
        """Disparities of every frame of a clip in ONE depth-net call.

        Args:
            frames: ``(B, F, 3, H, W)``.

        Returns:
            per scale ``(B, F, 1, H/2^s, W/2^s)``.
        """
        b, f = frames.shape[:2]
        output = self._train_call("depth_net")(frames.flatten(0, 1))
        return [disp.unflatten(0, (b, f)) for disp in output.disp]

    def predict_poses(
        self,
        rgb_target: torch.Tensor,
        rgb_sources: Sequence[torch.Tensor],
        disp_target: torch.Tensor,
        disp_sources: Sequence[torch.Tensor],
        source_is_previous: Sequence[bool] | None = None,
    ) -> list[torch.Tensor]:
        """``T_target→source`` for every source in ONE pose-net call (sources stacked on the batch).

        Args:
            rgb_target: ``(B, 3, H, W)``; rgb_sources: S × ``(B, 3, H, W)``.
            disp_target: ``(B, 1, H, W)``; disp_sources: S × ``(B, 1, H, W)``.
            source_is_previous: per source, whether it precedes the target in time (what a
                ``temporal_order`` net, e.g. a converted release, needs to order its pair); None: none does.

        Returns:
            S × ``(B, 4, 4)`` float32 transforms.
        """
        num_sources = len(rgb_sources)
        previous = [False] * num_sources if source_is_previous is None else list(source_is_previous)
        if len(previous) != num_sources:
            raise ValueError(f"source_is_previous needs one flag per source ({num_sources}), got {len(previous)}")
        batch = rgb_target.shape[0]
        flags = torch.tensor(previous, device=rgb_target.device).repeat_interleave(batch)
        vec = self._train_call("pose_net")(
            rgb_target.repeat(num_sources, 1, 1, 1),
            torch.cat(list(rgb_sources)),
            disp_target.repeat(num_sources, 1, 1, 1),
            torch.cat(list(disp_sources)),
            source_is_previous=flags,
        )
        transforms = pose_vec_to_mat(vec.float(), self.rotation)
        return list(transforms.chunk(num_sources))

    def snippet_poses(self, batch: dict[str, Any], disp: torch.Tensor) -> list[torch.Tensor]:
        """``[T_t→t−1, T_t→t+1]`` of a training snippet (one pose-net call).

        Args:
            batch: a training batch (``frames_aug`` ``(B, 3, 3, H, W)``; ``depth_gt`` with ground-truth depth).
            disp: the depth net's scale-0 disparities ``(B, 3, 1, H, W)``; replaced by the true
                disparity when ``depth_source`` is ``ground_truth``.
        """
        frames = batch["frames_aug"]
        if self.hparams.depth_source == "ground_truth":
            disp = self.ground_truth_disparity(batch, "depth_gt")
        elif self.hparams.detach_pose_disp:
            disp = disp.detach()
        return self.predict_poses(
            frames[:, 1], [frames[:, 0], frames[:, 2]], disp[:, 1], [disp[:, 0], disp[:, 2]],
            source_is_previous=[True, False],
        )

    def ground_truth_disparity(self, batch: dict[str, Any], *keys: str) -> torch.Tensor:
        """The batch's true depth as the depth net's sigmoid disparity, ``(B, F, 1, H, W)``.

        ``keys``: one key of a ``(B, F, 1, H, W)`` entry (training snippets) or one ``(B, 1, H, W)``
        key per frame (evaluation pairs: ``depth_gt``, ``depth_gt_next``).
        """
        missing = [key for key in keys if batch.get(key) is None]
        if missing:
            raise ValueError(
                f"fusion.depth_source=ground_truth: the batch has no {missing[0]!r} (the data needs depth/ "
                f"maps, data.load_depth=true and data.train_depth=true)"
            )
        depth = batch[keys[0]] if len(keys) == 1 else torch.stack([batch[k] for k in keys], dim=1)
        return depth_to_disp(depth.float(), self.hparams.min_depth, self.hparams.max_depth)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """Relative motion ``M_t = T_t→t+1^-1`` ``(B, 4, 4)`` of pairs ``frames (B, 2, 3, H, W)``."""
        return infer_pairs(self.depth_net, self.pose_net, frames, consecutive=False).motions

    # -------------------------------------------------------------- training

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor | dict[str, Any] | None:
        frames, frames_aug = batch["frames"], batch["frames_aug"]  # (B, 3, 3, H, W): t−1, t, t+1
        b = frames.shape[0]
        disps = self.predict_disparities(frames_aug)
        if self.global_step < self.hparams.depth_frozen_steps:
            disps = [d.detach() for d in disps]
        poses = self.snippet_poses(batch, disps[0])
        pyramid = batch.get("pyramid")
        out: LossOutput = self._train_call("loss")(
            target=frames[:, 1],
            sources=[frames[:, 0], frames[:, 2]],
            target_disps=[d[:, 1] for d in disps],
            source_disps=[[d[:, 0] for d in disps], [d[:, 2] for d in disps]],
            poses=poses,
            K=batch["K"],
            target_pyramid=[level[:, 1] for level in pyramid] if pyramid is not None else None,
            bn_scales=self.pose_net.exchangeable_bn_scales(),
        )
        total = out.total
        if self.global_step in self.force_nan_steps:
            total = total * float("nan")
        self.last_step_skipped = not self._all_ranks_finite(total)
        if self.last_step_skipped:
            return self._skip_step()
        terms = {
            "train/loss": total,
            "train/photometric": out.photometric,
            "train/geometric": out.geometric,
            "train/smoothness": out.smoothness,
            "train/regulariser": out.regulariser,
        }
        self.log_dict({k: v.detach() for k, v in terms.items()}, on_step=True, on_epoch=False, batch_size=b)
        self.log("loss", total.detach(), prog_bar=True, logger=False, batch_size=b)
        every = self.hparams.log_images_every_n_steps if self._trainer is not None else 0
        if every and self.global_step % every == 0:
            self._log_training_images(frames_aug, disps[0], out)
            self._log_exchange_fractions()
        return total

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        super().optimizer_step(*args, **kwargs)
        # here, not in on_train_batch_end: the callbacks' on_train_batch_end (last.ckpt) run first
        if self.hparams.ema_decay is None:
            return
        if self.ema is None:
            self.ema = WeightEMA(self._nets(), self.hparams.ema_decay)
            if self._ema_to_load is not None:
                self.ema.load_state_dict(self._ema_to_load)
                self._ema_to_load = None
        if not self.last_step_skipped:
            self.ema.update()

    def on_fit_end(self) -> None:
        # the nets in memory end as the average, what was validated and what the test of a run without
        # checkpoints then sees (with checkpoints the test loads best.ckpt, which holds the average)
        if self.ema is not None and not self.ema.swapped:
            self.ema.swap()
            self.ema = None
        if self.run_dir is not None and self.trainer.is_global_zero:
            self._write_gamma_histograms()  # the test stage redraws them for the weights it tests

    def _train_call(self, name: str) -> Callable[..., Any]:
        """The module ``name`` as the training step calls it: compiled if asked, plain in eval mode."""
        return self._compiled.get(name, getattr(self, name)) if self.training else getattr(self, name)

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if self._compiled and self._first_step_start is None:
            self._first_step_start = time.perf_counter()

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        if self._compiled and self._first_step_start is not None and self.compile_seconds is None:
            self.compile_seconds = time.perf_counter() - self._first_step_start
            log.info("torch.compile of %s: the first training step took %.1f s (compiling included)",
                     ", ".join(self._compiled), self.compile_seconds)

    def _nets(self) -> list[tuple[str, nn.Module]]:
        return [("depth_net", self.depth_net), ("pose_net", self.pose_net)]

    def _fitting(self) -> bool:
        from lightning.pytorch.trainer.states import TrainerFn

        return self._trainer is not None and self.trainer.state.fn == TrainerFn.FITTING

    def _all_ranks_finite(self, total: torch.Tensor) -> bool:
        finite = torch.isfinite(total.detach()).float()
        if self.trainer.world_size > 1:  # every rank must take the same branch (DDP all-reduces grads)
            finite = self.all_gather(finite).min()
        return bool(finite.item() > 0.5)

    def _skip_step(self) -> dict[str, Any] | None:
        """Skip this optimisation step: no backward, no update.

        Single process: None (Lightning then skips backward; the optimiser finds no gradients and
        leaves every weight and moment untouched). DDP does not allow None, so every rank returns a
        zero loss with zero gradients (Adam's moments then decay by one step).
        """
        if self.trainer.world_size == 1:
            return None
        zero = sum(p.sum() * 0.0 for p in self.parameters() if p.requires_grad)
        return {"loss": zero, "skipped": True}

    def configure_optimizers(self) -> Any:
        exchange_gammas = self.pose_net.exchange_bn_weights() if self.hparams.exchange_lr_scale is not None else []
        if self.hparams.pose_lr_scale == 1.0 and not exchange_gammas:
            optimizer = self.optimizer_factory(self.parameters())
        else:  # the factory's lr for the depth net; the pose net (and its CE γ) get their own, scaled
            gamma_ids = {id(p) for p in exchange_gammas}
            pose = [p for p in self.pose_net.parameters() if id(p) not in gamma_ids]
            pose_ids = {id(p) for p in self.pose_net.parameters()}
            other = [p for p in self.parameters() if id(p) not in pose_ids]
            groups = [{"params": other}, {"params": pose}] + ([{"params": exchange_gammas}] if exchange_gammas else [])
            optimizer = self.optimizer_factory(groups)
            optimizer.param_groups[1]["lr"] *= self.hparams.pose_lr_scale
            if exchange_gammas:
                optimizer.param_groups[2]["lr"] *= self.hparams.exchange_lr_scale
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": self.hparams.scheduler_interval, "frequency": 1},
        }

    # ------------------------------------------------------- val/test setup

    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if datamodule is None:
            return
        if stage == "fit" and self.hparams.depth_source == "ground_truth" and not getattr(datamodule, "train_depth", False):
            raise ValueError(
                "fusion.depth_source=ground_truth needs the true depth in training batches: set data.train_depth=true "
                "(and use data with depth/ maps)"
            )
        if stage in ("fit", "validate") and datamodule.sequences("val"):
            self.val_odometry = self._odometry_metric(datamodule, "val")
            self.val_depth = DepthMetric(max_depth=80.0).to(self.device)
        if stage == "test":
            self.test_odometry = self._odometry_metric(datamodule, "test")
            if hasattr(datamodule, "frame_conditions"):
                self._test_labels = datamodule.frame_conditions("test")
                self._test_sections = datamodule.condition_sections("test")
            self.test_depth = DepthMetric(max_depth=80.0).to(self.device)

    def on_validation_start(self) -> None:
        if self.ema is not None and not self.ema.swapped and self._fitting():
            self.ema.swap()  # validate (and let ModelCheckpoint save) the average

    def on_validation_end(self) -> None:
        # runs after the callbacks' on_validation_end, i.e. after ModelCheckpoint saved best.ckpt
        if self.ema is not None and self.ema.swapped and self._fitting():
            self.ema.swap()

    def _odometry_metric(self, datamodule: Any, split: str) -> OdometryMetric:
        sequences = list(datamodule.sequences(split))
        gt = datamodule.gt_poses(split)
        missing = [s for s in sequences if s not in gt]
        if missing:
            raise ValueError(
                f"{split} sequences {missing} have no ground-truth poses (<root>/poses/NN.txt): "
                f"odometry metrics need them"
            )
        metric = OdometryMetric(gt, alignment=self.hparams.alignment, sequences=sequences)
        return metric.to(self.device)

    def pair_disparities(self, batch: dict[str, Any]) -> torch.Tensor:
        """Scale-0 disparities ``(B, 2, 1, H, W)`` of val/test pairs ``frames (B, 2, 3, H, W)``.

        A batch of consecutive pairs (t, t+1), (t+1, t+2), ... of one sequence holds B+1 distinct
        frames: the depth net then runs on those only (what the sequential loaders give; DDP's
        interleaved shards take the general path).
        """
        consecutive = consecutive_pairs(batch["seq_id"], batch["index"])
        return _pair_disparities(self.depth_net, batch["frames"], consecutive)

    def _eval_step(self, batch: dict[str, Any], odometry: OdometryMetric | None, depth: DepthMetric | None) -> Any:
        # pairs (t, t+1) through fusionvo.inference, the pipeline fusionvo.odometry runs too
        pose_disp = None
        if self.hparams.depth_source == "ground_truth":
            pose_disp = self.ground_truth_disparity(batch, "depth_gt", "depth_gt_next")
        consecutive = consecutive_pairs(batch["seq_id"], batch["index"])
        disp, motions = infer_pairs(self.depth_net, self.pose_net, batch["frames"], consecutive, pose_disp)
        if odometry is not None:
            odometry.update(batch["seq_id"], batch["index"], motions)
        if depth is not None and batch.get("depth_gt") is not None:
            pred = disp_to_depth(disp[:, 0].float(), self.hparams.min_depth, self.hparams.max_depth)[1]
            depth.update(pred, batch["depth_gt"])
        return disp

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        disp = self._eval_step(batch, self.val_odometry, self.val_depth)
        if batch_idx == 0 and not self.trainer.sanity_checking:
            k = min(self.hparams.num_log_images, batch["frames"].shape[0])
            self._send_images(
                {
                    "val/input": _stack_rows([batch["frames"][i, 0] for i in range(k)]),
                    "val/disparity": np.concatenate([colorize_disparity(disp[i, 0]) for i in range(k)]),
                }
            )

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, self.test_odometry, self.test_depth)

    def on_validation_epoch_end(self) -> None:
        if self.val_odometry is None:
            return
        if self.trainer.sanity_checking:  # a few batches cannot make whole sequences
            self.val_odometry.reset()
            self.val_depth.reset()
            return
        results = self._compute_odometry(self.val_odometry, "val")
        self._log_odometry("val", results)
        self._log_depth("val", self.val_depth)
        self._log_exchange_fractions()
        self._log_trajectory_plots("val", self.val_odometry)
        average = results["average"]
        key = self.hparams.select_on
        if self.best_val is None or average[key] < self.best_val["average"][key]:
            self.best_val = {
                "average": dict(average),
                "sequences": {k: dict(v) for k, v in results.items() if k != "average"},
                "epoch": int(self.current_epoch),
                "step": int(self.global_step),
            }
        self.val_odometry.reset()

    def on_test_epoch_end(self) -> None:
        if self.test_odometry is None:
            return
        results = self._compute_odometry(self.test_odometry, "test")
        self.test_results = results
        self.test_conditions = condition_breakdown(self.test_odometry.results, self._test_labels)
        self._log_odometry("test", results)
        self.test_depth_results = self._log_depth("test", self.test_depth)
        self.test_exchange = exchange_summary(self.pose_net.exchange_counts())
        if self.test_exchange is not None:
            self.log("test/exchange_mean", float(self.test_exchange["mean_exchangeable"]), sync_dist=True)
        if self.run_dir is not None and self.trainer.is_global_zero:
            self._write_test_outputs(self.test_odometry)
        self.test_odometry.reset()

    def _compute_odometry(self, metric: OdometryMetric, split: str) -> dict[str, dict[str, float]]:
        try:
            return metric.compute()
        except ValueError as err:
            raise ValueError(
                f"{split} odometry: {err} (validation/test must see every pair of every sequence: "
                f"leave trainer.limit_{split}_batches unset)"
            ) from err

    def _log_odometry(self, split: str, results: dict[str, dict[str, float]]) -> None:
        values: dict[str, float] = {}
        for seq, metrics in results.items():
            for key in ODOMETRY_KEYS:
                name = f"{split}/{key}_avg" if seq == "average" else f"{split}/{key}/{seq}"
                values[name] = float(metrics[key])
        # identical on every rank (the metric gathered all ranks' pairs)
        self.log_dict(values, sync_dist=True)

    def _log_depth(self, split: str, metric: DepthMetric | None) -> dict[str, float] | None:
        if metric is None or int(metric.count) == 0:
            return None
        results = {k: float(v) for k, v in metric.compute().items()}
        self.log_dict({f"{split}/depth/{k}": v for k, v in results.items()}, sync_dist=True)
        metric.reset()
        return results

    # -------------------------------------------------------------- media

    def _send_images(self, images: dict[str, np.ndarray]) -> None:
        if self._trainer is None or not self.trainer.is_global_zero or not self.trainer.loggers:
            return
        log_images(self.trainer.loggers, images, step=int(self.global_step))

    def _log_training_images(self, frames_aug: torch.Tensor, disp: torch.Tensor, out: LossOutput) -> None:
        if self._trainer is None or not self.trainer.is_global_zero:
            return
        k = min(self.hparams.num_log_images, frames_aug.shape[0])
        self._send_images(
            {
                "train/input": _stack_rows([frames_aug[i, 1] for i in range(k)]),
                "train/disparity": np.concatenate([colorize_disparity(disp[i, 1]) for i in range(k)]),
                "train/warped_prev": _stack_rows([out.warped[0][i] for i in range(k)]),
                "train/warped_next": _stack_rows([out.warped[1][i] for i in range(k)]),
                "train/automask": _stack_rows([out.automask[i] for i in range(k)]),
            }
        )

    def _log_exchange_fractions(self) -> None:
        summary = exchange_summary(self.pose_net.exchange_counts())
        if summary is None:
            return
        values = {f"exchange/{name}": layer["exchanged"] / layer["channels"] for name, layer in summary["layers"].items()}
        values["exchange/mean_exchangeable"] = summary["mean_exchangeable"]
        self.log_dict({k: float(v) for k, v in values.items()})

    def _log_trajectory_plots(self, split: str, metric: OdometryMetric) -> None:
        if self._trainer is None or not self.trainer.is_global_zero or not self.trainer.loggers:
            return
        with tempfile.TemporaryDirectory() as tmp:
            images = {}
            for seq, result in metric.results.items():
                path = plots.plot_trajectories(
                    _rebased(metric.gt_poses[seq]), {self.hparams.fusion: result.aligned},
                    Path(tmp) / f"{seq}.png", title=f"{split} sequence {seq}, step {self.global_step}",
                )
                images[f"{split}/trajectory/{seq}"] = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        self._send_images(images)

    def _write_test_outputs(self, metric: OdometryMetric) -> None:
        """``trajectories/NN.txt`` (un-aligned, as predicted) and ``plots/*.png`` into the run dir."""
        assert self.run_dir is not None
        traj_dir, plot_dir = self.run_dir / "trajectories", self.run_dir / "plots"
        name = self.hparams.fusion
        for seq, trajectory in metric.trajectories.items():
            save_kitti_poses(traj_dir / f"{seq}.txt", trajectory)
            result = metric.results[seq]
            gt = _rebased(metric.gt_poses[seq])
            plots.plot_trajectories(gt, {name: result.aligned}, plot_dir / f"trajectory_{seq}.png",
                                    title=f"Sequence {seq}")
            if result.per_length:
                plots.plot_segment_errors({name: result.per_length}, plot_dir / f"segment_errors_{seq}.png",
                                          title=f"Sequence {seq}")
            plots.plot_rpe_along_sequence({name: (result.rpe_frame_ids, result.rpe_trans_per_frame)},
                                          plot_dir / f"rpe_{seq}.png", title=f"Sequence {seq}",
                                          sections=self._test_sections.get(seq, ()))
        self._write_gamma_histograms()

    def _write_gamma_histograms(self) -> None:
        gammas = self.pose_net.exchange_gammas()
        if gammas and self.run_dir is not None:
            plots.plot_gamma_histograms(gammas, float(self.pose_net.threshold),
                                        self.run_dir / "plots" / "gamma_histograms.png")

    # ---------------------------------------------------------- checkpoints

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self.checkpoint_meta is not None:
            checkpoint["fusionvo"] = self.checkpoint_meta
        checkpoint["fusionvo_best_val"] = self.best_val
        # A weights-only checkpoint keeps just the weights the nets hold: the average during validation
        # (best.ckpt). A full one (the resume point) keeps the live weights in state_dict and the
        # average apart, whichever the nets hold now.
        if self.ema is not None and "optimizer_states" in checkpoint:
            ema = self.ema.state_dict()
            if ema.pop("swapped"):
                state = checkpoint["state_dict"]
                live, ema["average"] = ema["average"], {k: state[k] for k in ema["average"]}
                checkpoint["state_dict"] = {**state, **live}
            checkpoint[EMA_KEY] = ema

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.best_val = checkpoint.get("fusionvo_best_val")
        ema = checkpoint.get(EMA_KEY)
        if ema is None:
            return
        if self._fitting():  # resume: the live weights into the nets; the average continues (if on)
            self._ema_to_load = ema if self.hparams.ema_decay is not None else None
        else:  # test / validate / predict: the nets get the weights that were evaluated
            checkpoint["state_dict"] = {**checkpoint["state_dict"], **ema["average"]}


def _rebased(poses: np.ndarray) -> np.ndarray:
    """Camera-to-world poses ``(N, 4, 4)`` expressed relative to the first one (as the metrics align)."""
    return invert_affine(poses[0]) @ poses


def _stack_rows(images: Sequence[torch.Tensor]) -> np.ndarray:
    """Samples ``(C, H, W)`` in [0, 1] stacked vertically into one ``(k·H, W, 3)`` uint8 panel."""
    return np.concatenate([to_uint8_image(img) for img in images])


def _compile_targets(compile: bool | Sequence[str]) -> tuple[str, ...]:
    """``model.compile`` as the names of what to compile (see :class:`FusionVOSystem`)."""
    if isinstance(compile, bool):
        return COMPILE_TARGETS if compile else ()
    names = tuple(str(name) for name in compile)
    unknown = [name for name in names if name not in COMPILE_TARGETS]
    if unknown:
        raise ValueError(f"model.compile: {unknown[0]!r} is not one of {COMPILE_TARGETS} (or true/false)")
    return names


def _nets_meta(depth_net: nn.Module, pose_net: nn.Module, **extra: Any) -> dict[str, Any] | None:
    """The checkpoint meta of two ``fusionvo.models`` nets, from the arguments they were built with
    (None for nets that do not record them, e.g. a test's stand-ins)."""
    pose_kwargs = getattr(pose_net, "init_kwargs", None)
    depth_kwargs = getattr(depth_net, "init_kwargs", None)
    if pose_kwargs is None or depth_kwargs is None:
        return None
    return build_checkpoint_meta(pose_name=type(pose_net).name, pose_kwargs=pose_kwargs, depth_kwargs=depth_kwargs,
                                 **extra)
