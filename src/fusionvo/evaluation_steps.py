"""The validation and test half of :class:`fusionvo.system.FusionVOSystem`: odometry over whole sequences.

Each batch of pairs (t, t+1) runs through :func:`fusionvo.inference.infer_pairs` (the pipeline
``fusionvo.odometry`` runs too) into :class:`fusionvo.metrics.OdometryMetric` and, where the data has
depth, :class:`fusionvo.metrics.DepthMetric`. The metrics keep their last results until the next
run starts, so the callbacks (trajectory plots, run-directory files) read them after the epoch.
"""

from __future__ import annotations

import logging
from typing import Any

import torch

from fusionvo.geometry import disp_to_depth, invert_transform, view_synthesis
from fusionvo.inference import DepthOracle, consecutive_pairs, infer_pairs, true_depth
from fusionvo.losses import photometric_error
from fusionvo.metrics import (
    ODOMETRY_KEYS,
    DepthMetric,
    OdometryMetric,
    condition_breakdown,
    odometry_metric_of,
)
from fusionvo.models import exchange_summary
from fusionvo.schema import expect_depth_source

log = logging.getLogger(__name__)

__all__ = ["ODOMETRY_KEYS", "SELECT_KEYS", "EvaluationSteps", "pair_photometric_error"]

#: What ``model.select_on`` may name: an odometry average, or the validation photometric loss
#: (``val/photometric_avg``, the one choice for data without ground-truth poses).
SELECT_KEYS = (*ODOMETRY_KEYS, "photometric")


def pair_photometric_error(frames: torch.Tensor, disp: torch.Tensor, motions: torch.Tensor, K: torch.Tensor,
                           min_depth: float, max_depth: float, ssim_weight: float = 0.85,
                           automask: bool = True) -> torch.Tensor:
    """Photometric error ``(B,)`` of frame t rebuilt from t+1 for pairs ``frames (B, 2, 3, H, W)``.

    The training loss's full-resolution term with one source: t's depth from ``disp (B, 2, 1, H, W)``,
    ``T_t→t+1 = motions⁻¹`` (``(B, 4, 4)`` ``M_t``), K ``(B, 3, 3)``; with ``automask`` the per-pixel
    minimum with the unwarped source's error (Monodepth2's auto-mask, without the tie-break noise).
    """
    with torch.autocast(device_type=frames.device.type, enabled=False):
        target, source = frames[:, 0].float(), frames[:, 1].float()
        depth = disp_to_depth(disp[:, 0].float(), min_depth, max_depth)[1]
        warped = view_synthesis(source, depth, invert_transform(motions.double()).float(), K.float()).warped
        error = photometric_error(warped, target, ssim_weight)
        if automask:
            error = torch.minimum(error, photometric_error(source, target, ssim_weight))
        return error.flatten(1).mean(dim=1)


class EvaluationSteps:
    """LightningModule hooks of validation and test (a mixin: the module holds ``depth_net``,
    ``pose_net`` and the hparams ``min_depth``, ``max_depth``, ``depth_source``, ``alignment``,
    ``select_on``, ``fusion``, and sets the ``val_*``/``test_*`` attributes to None first).

    Data without ground-truth poses has no odometry metric: validation then computes only the
    photometric loss (``val_photometric``, logged as ``val/photometric_avg``), which ``select_on=photometric``
    selects on (required there), and the test stage computes no odometry metrics.

    After each validation: ``best_val`` (the best ``select_on`` average so far, with its step). After
    the test: ``test_results``, ``test_conditions`` (RPE per condition), ``test_depth_results``,
    ``test_exchange`` (mlf).
    """

    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if datamodule is None:
            return
        if stage == "fit":
            expect_depth_source(self.hparams.depth_source, bool(getattr(datamodule, "train_depth", False)))
        if stage in ("fit", "validate") and datamodule.sequences("val"):
            self.val_odometry = self._odometry_metric(datamodule, "val")
            if self.val_odometry is None or self.hparams.select_on == "photometric":
                from torchmetrics.aggregation import MeanMetric

                self.val_photometric = MeanMetric().to(self.device)
            self.val_depth = DepthMetric(max_depth=80.0).to(self.device)
        if stage == "test":
            self.test_odometry = self._odometry_metric(datamodule, "test")
            if hasattr(datamodule, "frame_conditions"):
                self.test_labels = datamodule.frame_conditions("test")
                self.test_sections = datamodule.condition_sections("test")
            self.test_depth = DepthMetric(max_depth=80.0).to(self.device)

    def _odometry_metric(self, datamodule: Any, split: str) -> OdometryMetric | None:
        """The split's odometry metric; None when a sequence has no ground-truth poses."""
        gt = datamodule.gt_poses(split)
        missing = [s for s in datamodule.sequences(split) if s not in gt]
        if not missing:
            return odometry_metric_of(datamodule, split, self.hparams.alignment).to(self.device)
        if split == "val" and self.hparams.select_on != "photometric":
            raise ValueError(f"val sequences {missing} have no ground-truth poses, so no model.select_on="
                             f"{self.hparams.select_on} to select checkpoints on: set model.select_on=photometric "
                             f"(the validation photometric loss)")
        log.info("%s sequences %s have no ground-truth poses: no %s odometry metrics", split, missing, split)
        return None

    def _eval_step(self, batch: dict[str, Any], odometry: OdometryMetric | None, depth: DepthMetric | None,
                   photometric: Any = None) -> Any:
        # pairs (t, t+1) through fusionvo.inference, the pipeline fusionvo.odometry runs too
        oracle = None
        if self.hparams.depth_source == "ground_truth":
            truth = true_depth(batch, ("depth_gt", "depth_gt_next"))
            oracle = DepthOracle(truth, self.hparams.min_depth, self.hparams.max_depth)
        consecutive = consecutive_pairs(batch["seq_id"], batch["index"])
        disp, motions = infer_pairs(self.depth_net, self.pose_net, batch["frames"], consecutive, oracle)
        if odometry is not None:
            odometry.update(batch["seq_id"], batch["index"], motions)
        if photometric is not None:
            photometric.update(pair_photometric_error(
                batch["frames"], disp, motions, batch["K"], self.hparams.min_depth, self.hparams.max_depth,
                self.loss.ssim_weight, self.loss.automask))
        if depth is not None and batch.get("depth_gt") is not None:
            depth.update(disp_to_depth(disp[:, 0].float(), self.hparams.min_depth, self.hparams.max_depth)[1],
                         batch["depth_gt"])
        return disp

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        return self._eval_step(batch, self.val_odometry, self.val_depth, self.val_photometric)  # disparities: ImagePanels

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, self.test_odometry, self.test_depth)

    def on_validation_epoch_start(self) -> None:
        if self.val_odometry is not None:  # cleared here, not at the end: the callbacks read the results
            self.val_odometry.reset()
        if self.val_photometric is not None:
            self.val_photometric.reset()

    def on_test_epoch_start(self) -> None:
        if self.test_odometry is not None:
            self.test_odometry.reset()

    def on_validation_epoch_end(self) -> None:
        if self.val_odometry is None and self.val_photometric is None:
            return
        if self.trainer.sanity_checking:  # a few batches cannot make whole sequences
            for metric in (self.val_odometry, self.val_depth, self.val_photometric):
                if metric is not None:
                    metric.reset()
            return
        results: dict[str, dict[str, float]] = {"average": {}}
        if self.val_odometry is not None:
            results = self._compute_odometry(self.val_odometry, "val")
            self._log_odometry("val", results)
        if self.val_photometric is not None:
            results["average"]["photometric"] = float(self.val_photometric.compute())
            self.log("val/photometric_avg", results["average"]["photometric"], sync_dist=True)
        self._log_depth("val", self.val_depth)
        self.log_exchange_fractions()
        key = self.hparams.select_on
        if self.best_val is None or results["average"][key] < self.best_val["average"][key]:
            self.best_val = {"average": dict(results["average"]),
                             "sequences": {k: dict(v) for k, v in results.items() if k != "average"},
                             "epoch": int(self.current_epoch), "step": int(self.global_step)}

    def on_test_epoch_end(self) -> None:
        if self.test_odometry is None:
            return
        self.test_results = self._compute_odometry(self.test_odometry, "test")
        self.test_conditions = condition_breakdown(self.test_odometry.results, self.test_labels)
        self._log_odometry("test", self.test_results)
        self.test_depth_results = self._log_depth("test", self.test_depth)
        self.test_exchange = exchange_summary(self.pose_net.exchange_counts())
        if self.test_exchange is not None:
            self.log("test/exchange_mean", float(self.test_exchange["mean_exchangeable"]), sync_dist=True)

    def _compute_odometry(self, metric: OdometryMetric, split: str) -> dict[str, dict[str, float]]:
        try:
            return metric.compute()
        except ValueError as err:
            raise ValueError(f"{split} odometry: {err} (validation/test must see every pair of every sequence: "
                             f"leave trainer.limit_{split}_batches unset)") from err

    def _log_odometry(self, split: str, results: dict[str, dict[str, float]]) -> None:
        # identical on every rank (the metric gathered all ranks' pairs)
        self.log_dict({f"{split}/{key}_avg" if seq == "average" else f"{split}/{key}/{seq}": float(metrics[key])
                       for seq, metrics in results.items() for key in ODOMETRY_KEYS}, sync_dist=True)

    def _log_depth(self, split: str, metric: DepthMetric | None) -> dict[str, float] | None:
        if metric is None or int(metric.count) == 0:
            return None
        results = {k: float(v) for k, v in metric.compute().items()}
        self.log_dict({f"{split}/depth/{k}": v for k, v in results.items()}, sync_dist=True)
        metric.reset()
        return results

    def log_exchange_fractions(self) -> None:
        """``exchange/<layer>`` (exchanged / all channels) and ``exchange/mean_exchangeable`` of an mlf net."""
        summary = exchange_summary(self.pose_net.exchange_counts())
        if summary is not None:
            values = {f"exchange/{name}": layer["exchanged"] / layer["channels"]
                      for name, layer in summary["layers"].items()}
            self.log_dict({**values, "exchange/mean_exchangeable": float(summary["mean_exchangeable"])})

