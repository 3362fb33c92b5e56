"""The self-supervised loss shared by every fusion variant (MLF-VO, Sec. III-C).

``L = L_p + λ1·L_gc + λ2·L_s + λ3·L_r`` with

* ``L_p``: Monodepth2 photometric error (0.85·SSIM + 0.15·L1), per-pixel minimum over the sources,
  with auto-masking (the un-warped sources compete in the same minimum);
* ``L_gc``: SC-SfMLearner geometric consistency ``|D_computed − D_projected| / (D_computed + D_projected)``,
  per-pixel minimum over the sources (the paper's ``min_s L_gc``), on valid, auto-mask-passing pixels;
* ``L_s``: edge-aware smoothness of the mean-normalised disparity, divided by ``2^scale``;
* ``L_r``: the polarisation regulariser on the exchangeable BN scales (mlf only).

``L_p``, ``L_gc`` and ``L_s`` are averaged over the scales; at every scale the disparity is upsampled to
full resolution before warping the full-resolution images (Monodepth2 v1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from fusionvo.geometry import DEPTH_RANGE, disp_to_depth, view_synthesis

# SSIM stabilisers for images in [0, 1] (Wang et al. 2004, K1 = 0.01, K2 = 0.03).
_SSIM_C1 = 0.01**2
_SSIM_C2 = 0.03**2
# Ties between identity and reprojection errors are broken by noise of this scale (Monodepth2).
_TIE_NOISE = 1e-5


@dataclass
class LossOutput:
    """Every term of :class:`SelfSupervisedLoss`, for optimisation and logging.

    Attributes:
        total: scalar, the loss to minimise.
        photometric, geometric, smoothness: scalars averaged over the scales (smoothness already
            divided by ``2^scale``; none of them multiplied by its λ).
        regulariser: scalar ``L_r`` (0 when there are no exchangeable BN scales).
        warped: per source ``(B, 3, H, W)``, the scale-0 reconstructions of the target (detached).
        automask: ``(B, 1, H, W)`` float, 1 where a warped source beats every un-warped one at scale 0
            (detached; all ones when auto-masking is off).
    """

    total: torch.Tensor
    photometric: torch.Tensor
    geometric: torch.Tensor
    smoothness: torch.Tensor
    regulariser: torch.Tensor
    warped: list[torch.Tensor]
    automask: torch.Tensor


def _box_sum3x3(x: torch.Tensor) -> torch.Tensor:
    # in place into two fresh buffers: at 192x640 every extra full-size temporary costs page faults
    rows = x[..., :-2] + x[..., 1:-1]
    rows += x[..., 2:]
    out = rows[..., :-2, :] + rows[..., 1:-1, :]
    return out.add_(rows[..., 2:, :])


class _BoxMean3x3(torch.autograd.Function):
    """3×3 window mean with its adjoint as the backward: the same window sum over the zero-padded
    gradient. Autograd's own backward of the shifted views would zero-fill a full-size tensor per
    view, the largest cost of the loss at 192×640."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        return _box_sum3x3(x).div_(9)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        return _box_sum3x3(F.pad(grad, (2, 2, 2, 2))).div_(9)


def box_mean3x3(x: torch.Tensor) -> torch.Tensor:
    """Mean over every 3×3 window (no padding): ``(B, C, H, W)`` → ``(B, C, H−2, W−2)``.

    Separable sums of shifted views, forward and backward: on CPU about half the time of
    ``F.avg_pool2d``'s kernels at the loss's sizes.
    """
    return _BoxMean3x3.apply(x)


@dataclass
class SSIMReference:
    """The local statistics of the fixed image of an SSIM, computed once and reused.

    The target of the photometric error is the same image at every scale and for the identity error,
    so its window mean and variance are computed once per loss, not once per warped source and scale
    (0.76× the loss's forward + backward at 64×192, 0.84× at 192×640).

    Attributes:
        image: ``(B, C, H, W)`` the image itself.
        mean: ``(B, C, H, W)`` 3×3 window mean ``μ_y`` (reflection padding).
        mean_sq_c1: ``μ_y² + C1``.
        var_c2: ``σ_y² + C2``.
    """

    image: torch.Tensor
    mean: torch.Tensor
    mean_sq_c1: torch.Tensor
    var_c2: torch.Tensor

    @classmethod
    def of(cls, y: torch.Tensor) -> SSIMReference:
        """Statistics of ``y (B, C, H, W)`` in [0, 1] (differentiable if ``y`` is)."""
        padded = F.pad(torch.cat([y, y * y], dim=1), (1, 1, 1, 1), mode="reflect")
        mean, mean_of_sq = box_mean3x3(padded).chunk(2, dim=1)
        mean_sq = mean * mean
        return cls(image=y, mean=mean, mean_sq_c1=mean_sq + _SSIM_C1, var_c2=mean_of_sq - mean_sq + _SSIM_C2)


def ssim(x: torch.Tensor, y: torch.Tensor | SSIMReference) -> torch.Tensor:
    """Per-pixel SSIM over 3×3 windows with reflection padding (Monodepth2's variant).

    kornia's SSIM uses a Gaussian window, which gives different values, hence this one.

    Args:
        x: ``(B, C, H, W)`` image in [0, 1], differentiable.
        y: ``(B, C, H, W)`` image in [0, 1], or its :class:`SSIMReference` (to reuse its statistics).

    Returns:
        ``(B, C, H, W)`` SSIM index (1 = identical).
    """
    ref = y if isinstance(y, SSIMReference) else SSIMReference.of(y)
    if tuple(ref.image.shape) != tuple(x.shape):
        raise ValueError(f"ssim: x has shape {tuple(x.shape)} but the reference image has {tuple(ref.image.shape)}")
    # One pad + 3x3 mean for the three statistics that involve x.
    stats = torch.cat([x, x * x, x * ref.image], dim=1)
    mu_x, xx, xy = box_mean3x3(F.pad(stats, (1, 1, 1, 1), mode="reflect")).chunk(3, dim=1)
    mu_x_sq = mu_x * mu_x
    num = (2 * mu_x * ref.mean + _SSIM_C1) * (2 * (xy - mu_x * ref.mean) + _SSIM_C2)
    den = (mu_x_sq + ref.mean_sq_c1) * (xx - mu_x_sq + ref.var_c2)
    return num / den


def photometric_error(
    pred: torch.Tensor, target: torch.Tensor | SSIMReference, ssim_weight: float = 0.85
) -> torch.Tensor:
    """Monodepth2 photometric error ``w·(1 − SSIM)/2 + (1 − w)·|pred − target|``, averaged over channels.

    Args:
        pred: ``(B, C, H, W)`` image in [0, 1].
        target: ``(B, C, H, W)`` image in [0, 1], or its :class:`SSIMReference` (reused across calls).
        ssim_weight: ``w``.

    Returns:
        ``(B, 1, H, W)`` per-pixel error.
    """
    image = target.image if isinstance(target, SSIMReference) else target
    l1 = (pred - image).abs().mean(dim=1, keepdim=True)
    if ssim_weight == 0:
        return l1
    dssim = ((1 - ssim(pred, target)) / 2).clamp(0, 1).mean(dim=1, keepdim=True)
    return ssim_weight * dssim + (1 - ssim_weight) * l1


def smoothness_loss(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised disparity.

    ``mean|∂x d*|·exp(−|∂x I|) + mean|∂y d*|·exp(−|∂y I|)`` with ``d* = d / mean(d)`` per image, so the
    term cannot be lowered by shrinking the disparity.

    Args:
        disp: ``(B, 1, h, w)`` disparity.
        image: ``(B, 3, h, w)`` image at the same resolution.

    Returns:
        scalar.
    """
    disp = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    grad_disp_x = (disp[..., :, :-1] - disp[..., :, 1:]).abs()
    grad_disp_y = (disp[..., :-1, :] - disp[..., 1:, :]).abs()
    grad_img_x = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    grad_img_y = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return (grad_disp_x * torch.exp(-grad_img_x)).mean() + (grad_disp_y * torch.exp(-grad_img_y)).mean()


def geometric_consistency(computed: torch.Tensor, projected: torch.Tensor) -> torch.Tensor:
    """SC-SfMLearner depth inconsistency ``|Dc − Dp| / (Dc + Dp)`` in [0, 1] for positive depths.

    Args:
        computed: ``(B, 1, H, W)`` target depth expressed in the source camera (``WarpResult.projected_depth``).
        projected: ``(B, 1, H, W)`` source depth sampled at the warp grid.

    Returns:
        ``(B, 1, H, W)``. Non-positive ``computed`` (points behind the camera) is clamped so the result
        and its gradient stay finite; mask those pixels.
    """
    computed = computed.clamp(min=1e-3)
    return (computed - projected).abs() / (computed + projected)


def channel_exchange_regulariser(scales: Sequence[torch.Tensor], alpha: float) -> torch.Tensor:
    """Polarisation regulariser on the exchangeable BN scales (MLF-VO eq. 1).

    ``L_r = Σ_l Σ_i ( |γ_{l,i}| − α·|γ_{l,i} − mean_l(γ)| )`` with one 1-D tensor per BN layer and stream.

    Args:
        scales: 1-D tensors ``(C_l,)`` of scaling factors γ.
        alpha: weight of the polarisation term.

    Returns:
        scalar (a zero tensor for an empty list).
    """
    if len(scales) == 0:
        return torch.zeros(())
    total = scales[0].new_zeros(())
    for index, gamma in enumerate(scales):
        if gamma.dim() != 1 or gamma.numel() == 0:
            raise ValueError(
                f"bn_scales[{index}] must be a non-empty 1-D tensor, got shape {tuple(gamma.shape)}"
            )
        total = total + gamma.abs().sum() - alpha * (gamma - gamma.mean()).abs().sum()
    return total


def _full_precision(x: torch.Tensor) -> torch.Tensor:
    """Upcast half/bf16 (e.g. from an autocast forward): disparity → depth needs more than 3 digits."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def _upsample(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    x = _full_precision(x)
    if tuple(x.shape[-2:]) == size:
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class SelfSupervisedLoss(nn.Module):
    """``L = L_p + λ1·L_gc + λ2·L_s + λ3·L_r`` (see the module docstring).

    Args:
        ssim_weight: SSIM share of the photometric error.
        lambda_gc, lambda_smooth, lambda_reg: λ1, λ2, λ3.
        alpha: polarisation weight α of the CE regulariser.
        num_scales: how many disparity scales enter the loss, finest first (1: the full resolution only);
            each view must bring at least that many, and coarser ones beyond it are ignored.
        automask: Monodepth2 auto-masking of pixels where an un-warped source matches better.
        min_depth, max_depth: disparity → depth range.
    """

    def __init__(
        self,
        ssim_weight: float = 0.85,
        lambda_gc: float = 1e-2,
        lambda_smooth: float = 1e-3,
        lambda_reg: float = 2e-5,
        alpha: float = 0.1,
        num_scales: int = 4,
        automask: bool = True,
        min_depth: float = DEPTH_RANGE[0],
        max_depth: float = DEPTH_RANGE[1],
    ) -> None:
        super().__init__()
        if not 0.0 <= ssim_weight <= 1.0:
            raise ValueError(f"ssim_weight must be in [0, 1], got {ssim_weight}")
        if num_scales < 1:
            raise ValueError(f"num_scales must be >= 1, got {num_scales}")
        if not 0.0 < min_depth < max_depth:
            raise ValueError(
                f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}"
            )
        self.ssim_weight = ssim_weight
        self.lambda_gc = lambda_gc
        self.lambda_smooth = lambda_smooth
        self.lambda_reg = lambda_reg
        self.alpha = alpha
        self.num_scales = num_scales
        self.automask = automask
        self.min_depth = min_depth
        self.max_depth = max_depth

    def _check_inputs(
        self,
        target: torch.Tensor,
        sources: Sequence[torch.Tensor],
        target_disps: Sequence[torch.Tensor],
        source_disps: Sequence[Sequence[torch.Tensor]],
        poses: Sequence[torch.Tensor],
        K: torch.Tensor,
        target_pyramid: Sequence[torch.Tensor] | None,
    ) -> None:
        if target.dim() != 4 or target.shape[1] != 3:
            raise ValueError(f"target must be an RGB image (B, 3, H, W), got shape {tuple(target.shape)}")
        b, _, h, w = target.shape
        if len(sources) == 0:
            raise ValueError("sources must hold at least one (B, 3, H, W) image, got an empty list")
        for i, src in enumerate(sources):
            if tuple(src.shape) != (b, 3, h, w):
                raise ValueError(
                    f"sources[{i}] must have shape {(b, 3, h, w)} like target, got {tuple(src.shape)}"
                )
        if len(poses) != len(sources):
            raise ValueError(f"expected one pose per source ({len(sources)}), got {len(poses)} poses")
        for i, pose in enumerate(poses):
            if tuple(pose.shape) != (b, 4, 4):
                raise ValueError(
                    f"poses[{i}] must be T_target→source of shape {(b, 4, 4)}, got {tuple(pose.shape)}"
                )
        if tuple(K.shape) != (b, 3, 3):
            raise ValueError(f"K must have shape {(b, 3, 3)}, got {tuple(K.shape)}")
        if len(source_disps) != len(sources):
            raise ValueError(
                f"expected source_disps for each of the {len(sources)} sources, got {len(source_disps)}"
            )
        named = [("target_disps", target_disps)] + [
            (f"source_disps[{i}]", d) for i, d in enumerate(source_disps)
        ]
        for name, disps in named:
            if len(disps) < self.num_scales:
                raise ValueError(f"{name} must hold at least {self.num_scales} scales, got {len(disps)}")
            for s, disp in enumerate(disps[: self.num_scales]):
                if disp.dim() != 4 or disp.shape[:2] != (b, 1):
                    raise ValueError(f"{name}[{s}] must have shape ({b}, 1, h, w), got {tuple(disp.shape)}")
        if target_pyramid is not None:
            if len(target_pyramid) < self.num_scales:
                raise ValueError(
                    f"target_pyramid must hold {self.num_scales} scales, got {len(target_pyramid)}"
                )
            for s in range(self.num_scales):
                expected = (b, 3, *target_disps[s].shape[2:])
                if tuple(target_pyramid[s].shape) != expected:
                    raise ValueError(
                        f"target_pyramid[{s}] must have shape {expected} (the scale-{s} disparity's size), "
                        f"got {tuple(target_pyramid[s].shape)}"
                    )

    def forward(
        self,
        target: torch.Tensor,
        sources: Sequence[torch.Tensor],
        target_disps: Sequence[torch.Tensor],
        source_disps: Sequence[Sequence[torch.Tensor]],
        poses: Sequence[torch.Tensor],
        K: torch.Tensor,
        target_pyramid: Sequence[torch.Tensor] | None = None,
        bn_scales: Sequence[torch.Tensor] = (),
    ) -> LossOutput:
        """Compute every term.

        Args:
            target: ``(B, 3, H, W)`` un-augmented target image.
            sources: ``S`` un-augmented source images ``(B, 3, H, W)`` (t−1, t+1).
            target_disps: per scale ``(B, 1, H/2^s, W/2^s)`` sigmoid disparity of the target.
            source_disps: ``[source][scale]`` sigmoid disparities of the sources.
            poses: per source ``(B, 4, 4)`` ``T_target→source``.
            K: ``(B, 3, 3)`` full-resolution intrinsics.
            target_pyramid: per scale ``(B, 3, h_s, w_s)`` target image for smoothness; None resizes here.
            bn_scales: exchangeable BN scales for ``L_r`` (empty: ``L_r = 0``).

        Returns:
            :class:`LossOutput`.
        """
        self._check_inputs(target, sources, target_disps, source_disps, poses, K, target_pyramid)
        target = _full_precision(target)
        sources = [_full_precision(src) for src in sources]
        num_src = len(sources)
        b, _, h, w = target.shape
        full = (h, w)

        # Sources stacked on the batch dim: one warp per scale for all of them. Index = source * B + b.
        src_stack = torch.cat(list(sources), dim=0)
        target_rep = target.repeat(num_src, 1, 1, 1)
        T_stack = torch.cat(list(poses), dim=0)
        K_rep = K.repeat(num_src, 1, 1)
        K_inv = torch.linalg.inv(K.float() if K.dtype in (torch.float16, torch.bfloat16) else K)
        K_inv_rep = K_inv.repeat(num_src, 1, 1)

        target_ref = SSIMReference.of(target_rep) if self.ssim_weight > 0 else target_rep
        identity_err = None
        if self.automask:
            identity_err = photometric_error(src_stack, target_ref, self.ssim_weight)
            identity_err = identity_err + torch.randn_like(identity_err) * _TIE_NOISE
            identity_err = identity_err.view(num_src, b, 1, h, w)

        photometric, geometric, smoothness = [], [], []
        warped0: list[torch.Tensor] = []
        automask0 = target.new_ones(b, 1, h, w)
        for s in range(self.num_scales):
            depth = disp_to_depth(_upsample(target_disps[s], full), self.min_depth, self.max_depth)[1]
            src_depth = torch.cat(
                [disp_to_depth(_upsample(d[s], full), self.min_depth, self.max_depth)[1] for d in source_disps],
                dim=0,
            )
            # One warp for the photometric and the geometric term: the source image and its depth are
            # sampled together (4 channels, one grid_sample and one backward through the grid).
            warp = view_synthesis(
                torch.cat([src_stack, src_depth], dim=1), depth.repeat(num_src, 1, 1, 1), T_stack, K_rep, K_inv_rep
            )
            warped_rgb, warped_depth = warp.warped.split([3, 1], dim=1)

            # Photometric: per-pixel minimum over [identity errors..., reprojection errors...].
            reproj_err = photometric_error(warped_rgb, target_ref, self.ssim_weight).view(num_src, b, 1, h, w)
            candidates = reproj_err if identity_err is None else torch.cat([identity_err, reproj_err], dim=0)
            min_err, argmin = candidates.min(dim=0)
            photometric.append(min_err.mean())
            keep = argmin >= (0 if identity_err is None else num_src)  # (B, 1, H, W): reprojection won

            # Geometric consistency: per-pixel min over the sources that see the pixel, on kept pixels.
            gc = geometric_consistency(warp.projected_depth, warped_depth)
            valid = warp.valid.view(num_src, b, 1, h, w)
            gc = torch.where(valid, gc.view(num_src, b, 1, h, w), torch.ones_like(min_err)).min(dim=0).values
            mask = (valid.any(dim=0) & keep).to(gc.dtype)
            geometric.append((gc * mask).sum() / mask.sum().clamp(min=1.0))

            disp_s = _full_precision(target_disps[s])
            image_s = (
                _full_precision(target_pyramid[s])
                if target_pyramid is not None
                else _upsample(target, disp_s.shape[-2:])
            )
            smoothness.append(smoothness_loss(disp_s, image_s) / 2**s)

            if s == 0:
                warped0 = [x.detach() for x in warped_rgb.chunk(num_src, dim=0)]
                automask0 = keep.to(target.dtype).detach()

        reg = (
            channel_exchange_regulariser(bn_scales, self.alpha).to(target.device)
            if len(bn_scales)
            else target.new_zeros(())
        )
        photo_mean = torch.stack(photometric).mean()
        geo_mean = torch.stack(geometric).mean()
        smooth_mean = torch.stack(smoothness).mean()
        total = (
            photo_mean + self.lambda_gc * geo_mean + self.lambda_smooth * smooth_mean + self.lambda_reg * reg
        )
        return LossOutput(
            total=total,
            photometric=photo_mean,
            geometric=geo_mean,
            smoothness=smooth_mean,
            regulariser=reg,
            warped=warped0,
            automask=automask0,
        )
