"""The optimiser's parameter groups: the depth net at the base rate, the pose net and the mlf
net's exchange γ at their own multiples of it (the scheduler then scales every group alike)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from fusionvo.schema import expect_lr_scales


def grouped_optimizer(
    factory: Callable[[Any], torch.optim.Optimizer],
    module: nn.Module,
    pose_net: nn.Module,
    pose_lr_scale: float = 1.0,
    exchange_lr_scale: float | None = None,
) -> torch.optim.Optimizer:
    """``factory`` (a Hydra ``_partial_`` optimiser) over every parameter of ``module``.

    One group when the pose net learns at the base rate and its exchange γ are not singled out (the
    paper); otherwise groups ``[rest of module, pose net without the γ, the γ]`` with learning rates
    ``lr``, ``lr × pose_lr_scale`` and ``lr × exchange_lr_scale``.

    Args:
        module: holds ``pose_net`` and everything else that trains (the LightningModule).
        pose_net: a ``fusionvo.models`` pose net (``exchange_bn_weights()``: the mlf net's γ, else ``[]``).
    """
    expect_lr_scales(pose_lr_scale, exchange_lr_scale)
    gammas = pose_net.exchange_bn_weights() if exchange_lr_scale is not None else []
    if pose_lr_scale == 1.0 and not gammas:
        return factory(module.parameters())
    gamma_ids = {id(p) for p in gammas}
    pose_ids = {id(p) for p in pose_net.parameters()}
    groups = [{"params": [p for p in module.parameters() if id(p) not in pose_ids]},
              {"params": [p for p in pose_net.parameters() if id(p) not in gamma_ids]}]
    if gammas:
        groups.append({"params": gammas})
    optimizer = factory(groups)
    optimizer.param_groups[1]["lr"] *= pose_lr_scale
    if gammas:
        optimizer.param_groups[2]["lr"] *= exchange_lr_scale
    return optimizer
