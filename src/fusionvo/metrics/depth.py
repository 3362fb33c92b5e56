"""Monocular depth metrics (Eigen et al.'s seven numbers) with Monodepth2's evaluation protocol.

Per image: ground truth is valid in ``(min_depth, max_depth]``; with median scaling the prediction
is multiplied by ``median(gt) / median(pred)`` over the valid pixels (monocular depth has no
metric scale), then clamped to ``[min_depth, max_depth]``. The metrics of a set of images are the
means of the per-image metrics.
"""

from __future__ import annotations

import numpy as np
import torch
import torchmetrics

__all__ = ["DEPTH_METRIC_KEYS", "DepthMetric", "depth_errors_per_image", "depth_metrics", "disparity_health"]

#: abs rel, sq rel, RMSE (m), RMSE log, and the fractions with max(p/g, g/p) < 1.25, 1.25^2, 1.25^3.
DEPTH_METRIC_KEYS: tuple[str, ...] = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _as_image_batch(x: torch.Tensor | np.ndarray, what: str) -> torch.Tensor:
    """``(H, W)``, ``(B, H, W)`` or ``(B, 1, H, W)`` depth maps -> float64 ``(B, H, W)``."""
    t = torch.as_tensor(x).detach().to(torch.float64)
    if t.ndim == 4 and t.shape[1] == 1:
        t = t[:, 0]
    elif t.ndim == 2:
        t = t[None]
    if t.ndim != 3:
        raise ValueError(
            f"{what}: expected a depth map (H, W), (B, H, W) or (B, 1, H, W), got {tuple(x.shape)}"
        )
    return t


def disparity_health(disp: torch.Tensor, saturation: float = 0.02) -> dict[str, torch.Tensor]:
    """How much a depth net's sigmoid disparity still says, without ground truth (a training diagnostic).

    A self-supervised depth net can collapse to a flat disparity pinned at the sigmoid's ends: then the
    photometric gradient reaches it ``σ(1 − σ)`` times weaker (0.0099 at σ = 0.99, against 0.25 at 0.5)
    and the depth stays flat (seen in fp32 runs: σ 0.99 with 1 % spatial variation).

    Args:
        disp: ``(B, 1, H, W)`` sigmoid disparity in ``[0, 1]``.
        saturation: how close to 0 or 1 a pixel counts as saturated.

    Returns:
        scalars: ``disp_mean`` (mean σ), ``disp_cv`` (per-image spatial std / mean, averaged over the
        batch: ~0 is a flat depth) and ``disp_saturated`` (share of pixels with σ within ``saturation``
        of 0 or 1).
    """
    d = disp.detach().float().flatten(1)
    per_image_cv = d.std(dim=1, unbiased=False) / d.mean(dim=1).clamp(min=1e-12)
    saturated = ((d < saturation) | (d > 1.0 - saturation)).float().mean()
    return {"disp_mean": d.mean(), "disp_cv": per_image_cv.mean(), "disp_saturated": saturated}


def valid_depth(gt: torch.Tensor, min_depth: float = 1e-3, max_depth: float = 80.0) -> torch.Tensor:
    """Bool mask of the ground-truth pixels the depth metrics use: depth in ``(min_depth, max_depth]``."""
    return (gt > min_depth) & (gt <= max_depth)


def median_scale(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """``median(gt) / median(pred)`` of one image's valid pixels (1-D each): the factor median scaling
    puts on the prediction. ``quantile(0.5)`` averages the two middle values, like np.median
    (torch.median does not)."""
    median_pred = torch.quantile(pred, 0.5)
    if not median_pred > 0:
        raise ValueError(f"median predicted depth is {float(median_pred)}, expected > 0")
    return torch.quantile(gt, 0.5) / median_pred


def depth_errors_per_image(
    pred: torch.Tensor | np.ndarray,
    gt: torch.Tensor | np.ndarray,
    median_scaling: bool = True,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The seven depth metrics of each image.

    Args:
        pred: ``(B, 1, H, W)`` / ``(B, H, W)`` / ``(H, W)`` predicted depth (m, or up to scale).
        gt: same shape, ground-truth depth in metres; pixels outside ``(min_depth, max_depth]``
            (e.g. 0 for no LiDAR return) are ignored.
        median_scaling: scale each prediction by ``median(gt) / median(pred)`` over valid pixels.
        min_depth: lower bound of valid ground truth and of the clamped prediction.
        max_depth: upper bound of both.

    Returns:
        ``errors`` ``(B, 7)`` float64 in the order of :data:`DEPTH_METRIC_KEYS` (rows of images
        without valid pixels are NaN) and ``valid`` ``(B,)`` bool, images with a valid pixel.
    """
    p_all = _as_image_batch(pred, "pred")
    g_all = _as_image_batch(gt, "gt").to(p_all.device)
    if p_all.shape != g_all.shape:
        raise ValueError(f"pred {tuple(p_all.shape)} and gt {tuple(g_all.shape)} depth maps differ in shape")
    errors = torch.full(
        (len(p_all), len(DEPTH_METRIC_KEYS)), float("nan"), dtype=torch.float64, device=p_all.device
    )
    valid_images = torch.zeros(len(p_all), dtype=torch.bool, device=p_all.device)
    for b in range(len(p_all)):  # per image: masks have different sizes
        mask = valid_depth(g_all[b], min_depth, max_depth)
        if not mask.any():
            continue
        p, g = p_all[b][mask], g_all[b][mask]
        if median_scaling:
            try:
                p = p * median_scale(p, g)
            except ValueError as error:
                raise ValueError(f"image {b}: {error}") from None
        p = p.clamp(min_depth, max_depth)
        ratio = torch.maximum(g / p, p / g)
        sq = (g - p) ** 2
        errors[b] = torch.stack(
            [
                torch.mean(torch.abs(g - p) / g),
                torch.mean(sq / g),
                torch.sqrt(torch.mean(sq)),
                torch.sqrt(torch.mean((torch.log(g) - torch.log(p)) ** 2)),
                torch.mean((ratio < 1.25).double()),
                torch.mean((ratio < 1.25**2).double()),
                torch.mean((ratio < 1.25**3).double()),
            ]
        )
        valid_images[b] = True
    return errors, valid_images


def depth_metrics(
    pred: torch.Tensor | np.ndarray,
    gt: torch.Tensor | np.ndarray,
    median_scaling: bool = True,
    max_depth: float = 80.0,
    min_depth: float = 1e-3,
) -> dict[str, float]:
    """Mean over images of the seven depth metrics (see :func:`depth_errors_per_image`).

    Returns:
        ``{abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3}``.

    Raises:
        ValueError: no image has a valid ground-truth pixel.
    """
    errors, valid = depth_errors_per_image(pred, gt, median_scaling, min_depth, max_depth)
    if not valid.any():
        raise ValueError(f"no ground-truth depth in ({min_depth}, {max_depth}] m in any image")
    means = errors[valid].mean(dim=0)
    return {key: float(v) for key, v in zip(DEPTH_METRIC_KEYS, means)}


class DepthMetric(torchmetrics.Metric):
    """Running mean of per-image depth metrics (sums + image count; DDP-safe by summing).

    Args:
        median_scaling, min_depth, max_depth: as in :func:`depth_errors_per_image`.
    """

    full_state_update = False
    is_differentiable = False

    def __init__(
        self, median_scaling: bool = True, min_depth: float = 1e-3, max_depth: float = 80.0, **kwargs
    ) -> None:
        super().__init__(**kwargs)
        self.median_scaling, self.min_depth, self.max_depth = median_scaling, min_depth, max_depth
        self.add_state(
            "sums", default=torch.zeros(len(DEPTH_METRIC_KEYS), dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state("count", default=torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: torch.Tensor, gt: torch.Tensor) -> None:
        """Add a batch: ``pred``, ``gt`` ``(B, 1, H, W)`` depth in metres (gt 0 = invalid)."""
        errors, valid = depth_errors_per_image(pred, gt, self.median_scaling, self.min_depth, self.max_depth)
        self.sums += errors[valid].sum(dim=0).to(self.sums.device)
        self.count += int(valid.sum())

    def compute(self) -> dict[str, torch.Tensor]:
        """``{abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3}`` over all images seen."""
        if int(self.count) == 0:
            raise ValueError("DepthMetric.compute: no image with valid ground-truth depth was added")
        means = self.sums / self.count
        return {key: means[i] for i, key in enumerate(DEPTH_METRIC_KEYS)}
