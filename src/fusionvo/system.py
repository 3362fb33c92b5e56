"""The LightningModule: depth net + pose net (one per fusion) trained with the self-supervised loss.

Training (per snippet t−1, t, t+1): one depth-net call over the 3 augmented frames, one pose-net call
for both sources (stacked on the batch), poses ``T_t→t−1`` and ``T_t→t+1``, then
:class:`fusionvo.losses.SelfSupervisedLoss` against the un-augmented frames. Validation and test run
odometry over whole sequences through :mod:`fusionvo.inference` (``M_t = T_t→t+1^-1`` per pair) into
:class:`fusionvo.metrics.OdometryMetric`. What a run shows or writes besides metrics lives in
callbacks (:mod:`fusionvo.callbacks`); the EMA of the weights too (attached here when asked).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from torch import nn

from fusionvo.checkpoint import EMA_KEY, load_depth_init, nets_meta
from fusionvo.controlled import attach_disparity_cache, freeze_depth_net, load_pose_start
from fusionvo.evaluation_steps import SELECT_KEYS, EvaluationSteps
from fusionvo.geometry import DEPTH_RANGE, pose_vec_to_mat
from fusionvo.inference import infer_pairs, oracle_disparity, true_depth
from fusionvo.losses import LossOutput, SelfSupervisedLoss
from fusionvo.metrics import ALIGNMENTS, DepthMetric, OdometryMetric, disparity_health
from fusionvo.optim import grouped_optimizer
from fusionvo.schema import (
    expect_choice,
    expect_depth_range,
    expect_depth_source,
    expect_int,
    expect_lr_scales,
    expect_number,
)

log = logging.getLogger(__name__)

OptimizerFactory = Callable[[Iterable[nn.Parameter] | list[dict[str, Any]]], torch.optim.Optimizer]
SchedulerFactory = Callable[[torch.optim.Optimizer], Any]

COMPILE_TARGETS = ("depth_net", "pose_net", "loss")


class FusionVOSystem(EvaluationSteps, pl.LightningModule):
    """Self-supervised depth and ego-motion learning for one fusion variant.

    Args:
        depth_net: ``forward(img (B,3,H,W)) -> DepthOutput`` (``fusionvo.models.DepthNet``).
        pose_net: a ``fusionvo.models`` pose net: ``forward(rgb_t, rgb_s, disp_t, disp_s) -> (B, 6)``.
        loss: the self-supervised loss.
        optimizer, scheduler: ``params -> Optimizer`` and ``Optimizer -> LRScheduler`` (Hydra ``_partial_``).
        scheduler_interval: ``epoch`` or ``step`` (what the scheduler's milestones count).
        detach_pose_disp: feed the pose net detached disparities (the paper does not).
        pose_lr_scale, exchange_lr_scale: the pose net's, and the mlf exchange γ's, learning rates as
            multiples of the optimiser's (:func:`fusionvo.optim.grouped_optimizer`). Adam moves a weight
            ~lr per step, so a short run needs the second for any γ to reach the exchange threshold.
        depth_source: ``predicted`` (the depth net's disparity) or ``ground_truth`` (the data's true
            depth at the depth net's scale, :func:`fusionvo.inference.oracle_disparity`; needs
            ``data.train_depth=true``): what the depth stream gets.
        depth_init: a checkpoint whose depth-net weights start the depth net (the study's shared start).
        pose_init: a checkpoint whose RGB pose net starts the pose net's ``pose_init_parts``: ``all`` (trunks and
            regressors of its shape) or ``trunks`` (:func:`fusionvo.controlled.load_pose_start`).
        freeze_depth: the depth net stays as it starts (eval-mode BN, no gradient); training steps take its
            disparities of the un-jittered frames from a cache (≤ ``disparity_cache_mib`` MiB) or run it on them.
        depth_frozen_steps: no gradient into the depth net for this many first steps: from a depth start
            the untrained pose net's first poses otherwise undo it (val abs_rel 0.158 -> 0.57 in 139 steps).
        ema_decay: validate, select and test an EMA of the weights with this decay
            (:class:`fusionvo.callbacks.WeightAveraging`); None: the weights as trained.
        select_on: the validation average (one of ``SELECT_KEYS``: an odometry key or ``photometric``, lower is
            better) behind ``best_val``.
        compile: ``torch.compile`` the training step's calls of these (``depth_net``, ``pose_net``,
            ``loss``; True: all). Validation and test run the plain modules; checkpoints are unchanged.
        channels_last: conv weights (hence activations) channels-last: the same numbers, a faster step.
        fusion: the pose net's registry name. checkpoint_meta: ``checkpoint["fusionvo"]``
            (:mod:`fusionvo.checkpoint`); None: from the nets' own ``init_kwargs``.
        min_depth, max_depth: disparity → depth range. alignment: of the odometry metrics (``7dof``).
        force_nan_steps: global steps whose loss is replaced by NaN (tests of the non-finite guard).
    """

    def __init__(
        self, depth_net: nn.Module, pose_net: nn.Module, loss: SelfSupervisedLoss, optimizer: OptimizerFactory,
        scheduler: SchedulerFactory | None = None, scheduler_interval: str = "epoch", detach_pose_disp: bool = False,
        pose_lr_scale: float = 1.0, exchange_lr_scale: float | None = None, depth_source: str = "predicted",
        depth_init: str | Path | None = None, pose_init: str | Path | None = None, depth_frozen_steps: int = 0,
        pose_init_parts: str = "all", freeze_depth: bool = False, disparity_cache_mib: float = 1024.0, compile: bool | Sequence[str] = False,
        channels_last: bool = True, ema_decay: float | None = None, select_on: str = "t_rel", fusion: str = "mlf",
        checkpoint_meta: dict[str, Any] | None = None, min_depth: float = DEPTH_RANGE[0], max_depth: float = DEPTH_RANGE[1],
        alignment: str = "7dof", force_nan_steps: Sequence[int] = (),
    ) -> None:
        super().__init__()
        expect_choice("model.scheduler_interval", scheduler_interval, ("epoch", "step"))
        expect_choice("model.select_on", select_on, SELECT_KEYS)
        expect_choice("model.alignment", alignment, ALIGNMENTS)
        expect_depth_source(depth_source)
        expect_number("model.ema_decay", ema_decay, low=0, high=1, low_open=True, high_open=True, optional=True)
        expect_int("model.depth_frozen_steps", depth_frozen_steps, minimum=0)
        expect_lr_scales(pose_lr_scale, exchange_lr_scale)
        expect_number("model.disparity_cache_mib", disparity_cache_mib, low=0)
        expect_depth_range(min_depth, max_depth)
        compile_targets = _compile_targets(compile)
        if depth_init is not None:
            load_depth_init(depth_net, depth_init, (min_depth, max_depth))
        load_pose_start(pose_net, pose_init, pose_init_parts, (min_depth, max_depth))  # None: a fresh pose net
        if freeze_depth:
            freeze_depth_net(depth_net)
        self.save_hyperparameters(ignore=["depth_net", "pose_net", "loss", "optimizer", "scheduler"])
        if channels_last:  # in place: the Parameter objects stay, so optimisers and checkpoints are unaffected
            depth_net.to(memory_format=torch.channels_last)
            pose_net.to(memory_format=torch.channels_last)
        self.depth_net, self.pose_net, self.loss = depth_net, pose_net, loss
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.checkpoint_meta = checkpoint_meta if checkpoint_meta is not None else nets_meta(
            depth_net, pose_net, fusion=fusion, min_depth=min_depth, max_depth=max_depth, depth_source=depth_source)
        self.force_nan_steps = {int(s) for s in force_nan_steps}
        self.val_odometry: OdometryMetric | None = None
        self.test_odometry: OdometryMetric | None = None
        self.val_depth: DepthMetric | None = None
        self.val_photometric: Any = None  # torchmetrics MeanMetric of the val pairs' photometric error
        self.test_depth: DepthMetric | None = None
        self.best_val: dict[str, Any] | None = None
        self.last_step_skipped: bool | None = None  # read by NonFiniteLossGuard and WeightAveraging
        self.test_results: dict[str, dict[str, float]] | None = None
        self.test_depth_results: dict[str, float] | None = None
        # {seq: {condition: {rpe_trans, rpe_rot, pairs}}, "average": ...} (fusionvo.metrics.conditions)
        self.test_conditions: dict[str, dict[str, dict[str, float]]] | None = None
        self.test_labels: dict[str, Any] = {}  # per-frame condition labels of the test sequences
        self.test_sections: dict[str, list[tuple[str, int, int]]] = {}  # their hard sections (plots)
        self.test_exchange: dict[str, Any] | None = None  # channel exchange of the tested weights
        # torch.compile wrappers of the training calls (not submodules: no second copy in state_dict)
        self._compiled = {name: torch.compile(getattr(self, name), dynamic=False) for name in compile_targets}
        self._first_step_start: float | None = None
        self.compile_seconds: float | None = None  # the first training step's wall time, compiling included

    @property
    def rotation(self) -> str:
        return getattr(self.pose_net, "rotation", "axisangle")

    def configure_callbacks(self) -> list[pl.Callback]:
        from fusionvo.callbacks import WeightAveraging

        return [WeightAveraging(self.hparams.ema_decay)] if self.hparams.ema_decay is not None else []

    def _train_call(self, name: str) -> Callable[..., Any]:
        """The module ``name`` as the training step calls it: compiled if asked, plain in eval mode."""
        return self._compiled.get(name, getattr(self, name)) if self.training else getattr(self, name)

    def predict_poses(self, rgb_target: torch.Tensor, rgb_sources: Sequence[torch.Tensor], disp_target: torch.Tensor,
                      disp_sources: Sequence[torch.Tensor], source_is_previous: Sequence[bool] | None = None,
                      ) -> list[torch.Tensor]:
        """``T_target→source`` ``(B, 4, 4)`` float32 for each of S sources in ONE pose-net call.

        Args:
            rgb_target ``(B, 3, H, W)``, rgb_sources S × ``(B, 3, H, W)``, disp_target ``(B, 1, H, W)``,
            disp_sources S × ``(B, 1, H, W)``; source_is_previous: per source, whether it precedes the
            target (what a ``temporal_order`` net, e.g. a converted release, needs); None: none does.
        """
        num_sources = len(rgb_sources)
        previous = [False] * num_sources if source_is_previous is None else list(source_is_previous)
        if len(previous) != num_sources:
            raise ValueError(f"source_is_previous needs one flag per source ({num_sources}), got {len(previous)}")
        flags = torch.tensor(previous, device=rgb_target.device).repeat_interleave(rgb_target.shape[0])
        vec = self._train_call("pose_net")(
            rgb_target.repeat(num_sources, 1, 1, 1), torch.cat(list(rgb_sources)),
            disp_target.repeat(num_sources, 1, 1, 1), torch.cat(list(disp_sources)), source_is_previous=flags)
        return list(pose_vec_to_mat(vec.float(), self.rotation).chunk(num_sources))

    def predict_disparities(self, frames: torch.Tensor) -> list[torch.Tensor]:
        """Per scale ``(B, F, 1, H/2^s, W/2^s)`` disparities of clips ``frames (B, F, 3, H, W)``: ONE depth-net call."""
        output = self._train_call("depth_net")(frames.flatten(0, 1))
        return [disp.unflatten(0, frames.shape[:2]) for disp in output.disp]

    def snippet_poses(self, batch: dict[str, Any], disp: torch.Tensor) -> list[torch.Tensor]:
        """``[T_t→t−1, T_t→t+1]`` of a training snippet (``frames_aug`` ``(B, 3, 3, H, W)``) in one pose-net
        call, from its scale-0 disparities ``disp (B, 3, 1, H, W)`` or, with ``depth_source=ground_truth``, the truth."""
        if self.hparams.depth_source == "ground_truth":
            disp = oracle_disparity(true_depth(batch, ("depth_gt",)), disp, self.hparams.min_depth, self.hparams.max_depth)
        elif self.hparams.detach_pose_disp:
            disp = disp.detach()
        frames = batch["frames_aug"]
        return self.predict_poses(frames[:, 1], [frames[:, 0], frames[:, 2]], disp[:, 1], [disp[:, 0], disp[:, 2]],
                                  source_is_previous=[True, False])

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """Relative motion ``M_t = T_t→t+1^-1`` ``(B, 4, 4)`` of pairs ``frames (B, 2, 3, H, W)``."""
        return infer_pairs(self.depth_net, self.pose_net, frames, consecutive=False).motions

    # -------------------------------------------------------------- training

    def train(self, mode: bool = True) -> FusionVOSystem:
        super().train(mode)
        self.depth_net.train(mode and not self.hparams.get("freeze_depth"))  # frozen: BN on the start's statistics
        return self

    def on_train_start(self) -> None:
        if self.hparams.freeze_depth:
            attach_disparity_cache(self.trainer.datamodule, self.depth_net, self.loss.num_scales,
                                   self.hparams.disparity_cache_mib, self.hparams.depth_init)

    def training_disparities(self, batch: dict[str, Any]) -> list[torch.Tensor]:
        """Per scale ``(B, 3, 1, H/2^s, W/2^s)``: the frozen net's (cached, else of ``frames``) or of ``frames_aug``."""
        if "disparities" in batch or self.hparams.freeze_depth:
            with torch.no_grad():
                return batch.get("disparities") or self.predict_disparities(batch["frames"])
        disps = self.predict_disparities(batch["frames_aug"])
        return [d.detach() for d in disps] if self.global_step < self.hparams.depth_frozen_steps else disps

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, Any] | None:
        frames, frames_aug = batch["frames"], batch["frames_aug"]  # (B, 3, 3, H, W): t−1, t, t+1
        b = frames.shape[0]
        disps = self.training_disparities(batch)
        poses = self.snippet_poses(batch, disps[0])
        pyramid = batch.get("pyramid")
        out: LossOutput = self._train_call("loss")(
            target=frames[:, 1], sources=[frames[:, 0], frames[:, 2]], target_disps=[d[:, 1] for d in disps],
            source_disps=[[d[:, 0] for d in disps], [d[:, 2] for d in disps]], poses=poses, K=batch["K"],
            target_pyramid=[level[:, 1] for level in pyramid] if pyramid is not None else None,
            bn_scales=self.pose_net.exchangeable_bn_scales(),
        )
        extra = self.pose_net.extra_losses() if hasattr(self.pose_net, "extra_losses") else {}
        total = out.total + sum(extra.values()) if extra else out.total
        total = total * float("nan") if self.global_step in self.force_nan_steps else total
        self.last_step_skipped = not self._all_ranks_finite(total)
        if self.last_step_skipped:
            return self._skip_step()
        terms = {"loss": total, "photometric": out.photometric, "geometric": out.geometric,
                 "smoothness": out.smoothness, "regulariser": out.regulariser,
                 **{f"extra/{name}": value for name, value in extra.items()}}
        # the depth net's health without ground truth: a flat, saturated disparity and a vanishing
        # translation are how the short runs fail (experiments/results/make_train_cpu.md)
        terms.update(disparity_health(disps[0][:, 1]))
        terms["translation"] = torch.stack([pose[:, :3, 3].norm(dim=1) for pose in poses]).mean()
        self.log_dict({f"train/{k}": v.detach() for k, v in terms.items()}, on_step=True, on_epoch=False, batch_size=b)
        self.log("loss", total.detach(), prog_bar=True, logger=False, batch_size=b)
        # views for fusionvo.callbacks.ImagePanels (detached by Lightning's batch output)
        panels = {"target": frames_aug[:, 1], "disparity": disps[0][:, 1], "warped_prev": out.warped[0],
                  "warped_next": out.warped[1], "automask": out.automask}
        return {"loss": total, "panels": {k: v.detach() for k, v in panels.items()}}

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if self._compiled and self._first_step_start is None:
            self._first_step_start = time.perf_counter()

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        if self._compiled and self._first_step_start is not None and self.compile_seconds is None:
            self.compile_seconds = time.perf_counter() - self._first_step_start
            log.info("torch.compile of %s: the first training step took %.1f s (compiling included)",
                     ", ".join(self._compiled), self.compile_seconds)

    def _all_ranks_finite(self, total: torch.Tensor) -> bool:
        finite = torch.isfinite(total.detach()).float()
        if self.trainer.world_size > 1:  # every rank must take the same branch (DDP all-reduces grads)
            finite = self.all_gather(finite).min()
        return bool(finite.item() > 0.5)

    def _skip_step(self) -> dict[str, Any] | None:
        """No backward, no update: None in a single process (Lightning skips backward and the optimiser
        finds no gradients); DDP does not allow None, so every rank returns a zero loss with zero grads."""
        if self.trainer.world_size == 1:
            return None
        return {"loss": sum(p.sum() * 0.0 for p in self.parameters() if p.requires_grad), "skipped": True}

    def configure_optimizers(self) -> Any:
        optimizer = grouped_optimizer(self.optimizer_factory, self, self.pose_net, self.hparams.pose_lr_scale,
                                      self.hparams.exchange_lr_scale)
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer)
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": scheduler, "interval": self.hparams.scheduler_interval, "frequency": 1}}

    # ---------------------------------------------------------- checkpoints

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self.checkpoint_meta is not None:
            checkpoint["fusionvo"] = self.checkpoint_meta
        checkpoint["fusionvo_best_val"] = self.best_val

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        from lightning.pytorch.trainer.states import TrainerFn

        self.best_val = checkpoint.get("fusionvo_best_val")
        fitting = self._trainer is not None and self.trainer.state.fn == TrainerFn.FITTING
        if EMA_KEY in checkpoint and not fitting:  # test / validate / predict: the weights that were evaluated
            checkpoint["state_dict"] = {**checkpoint["state_dict"], **checkpoint[EMA_KEY]["average"]}


def _compile_targets(compile: bool | Sequence[str]) -> tuple[str, ...]:
    """``model.compile`` as the names of what to compile (see :class:`FusionVOSystem`)."""
    if isinstance(compile, bool):
        return COMPILE_TARGETS if compile else ()
    names = tuple(str(name) for name in compile)
    unknown = [name for name in names if name not in COMPILE_TARGETS]
    if unknown:
        raise ValueError(f"model.compile: {unknown[0]!r} is not one of {COMPILE_TARGETS} (or true/false)")
    return names
