"""Frozen inference copies of the nets: :func:`freeze`.

``freeze(net)`` returns a deep copy in eval mode without autograd in which every batch norm is folded
into the convolution before it and every channel-exchange decision (``|γ| < threshold``) is fixed.
The copy keeps the net's class, call and outputs (equal to the plain net's up to float rounding); the
original net is left as it was. It is meant for inference-only code (``fusionvo.odometry``, the
benchmarks): training, validation and the test stage always run the plain modules.

The copy is also what ``torch.compile`` is given (``fusionvo.odometry compile=true``): with
the exchange decisions fixed, the forward has no data-dependent branch, so it compiles to one graph.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import torch
import torch.nn as nn

from fusionvo.models.resnet import BasicBlock, ChannelExchange, ResNetTrunk, StreamBatchNorm2d

ModuleT = TypeVar("ModuleT", bound=nn.Module)


def _folded(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """``bn(conv(x)) = conv'(x)``: the weight ``(O, I, k, k)`` and bias ``(O,)`` of ``conv'``, in fp32."""
    scale = bn.weight.detach().float() * torch.rsqrt(bn.running_var.float() + bn.eps)
    weight = conv.weight.detach().float() * scale[:, None, None, None]
    bias = conv.bias.detach().float() if conv.bias is not None else weight.new_zeros(weight.shape[0])
    return weight, bn.bias.detach().float() + (bias - bn.running_mean.float()) * scale


def _like(value: torch.Tensor, reference: torch.Tensor) -> nn.Parameter:
    """``value`` in ``reference``'s dtype and memory format, as a frozen parameter."""
    channels_last = value.dim() == 4 and reference.is_contiguous(memory_format=torch.channels_last)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    return nn.Parameter(value.to(reference.dtype).contiguous(memory_format=layout), requires_grad=False)


def _fold_into_conv(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A copy of ``conv`` with a bias that computes ``bn(conv(x))``."""
    weight, bias = _folded(conv, bn)
    folded = copy.deepcopy(conv)
    folded.weight = _like(weight, conv.weight)
    folded.bias = _like(bias, conv.weight)
    return folded


class StreamConv2d(nn.Module):
    """A conv shared by ``S`` streams with each stream's batch norm folded in: ``S`` convs.

    Input ``(S·B, C_in, H, W)`` (streams stacked on the batch dimension, as in the trunk); chunk ``k``
    goes through ``streams[k]``. Output ``(S·B, C_out, H', W')``.
    """

    def __init__(self, conv: nn.Conv2d, norms: StreamBatchNorm2d) -> None:
        super().__init__()
        self.streams = nn.ModuleList(_fold_into_conv(conv, bn) for bn in norms)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        chunks = x.chunk(len(self.streams), dim=0)
        return torch.cat([conv(chunk) for conv, chunk in zip(self.streams, chunks)])


class FoldedStreamNorm(nn.Identity):
    """Where a :class:`StreamBatchNorm2d` was: the identity (folded into the conv before it), still
    answering :meth:`scales` (the block passes them to its exchange, which no longer reads them)."""

    def __init__(self, norms: StreamBatchNorm2d) -> None:
        super().__init__()
        self.register_buffer("gamma", norms.scales().detach().float().clone())

    def scales(self) -> torch.Tensor:
        return self.gamma


class FixedExchange(nn.Module):
    """Channel exchange with the decision taken once: ``mask (2, C)``, ``True`` where stream ``k`` takes
    the channel from the other stream. ``forward(x (2·B, C, H, W), scales)`` ignores ``scales``."""

    def __init__(self, exchange: ChannelExchange, scales: torch.Tensor) -> None:
        super().__init__()
        mask = exchange.exchange_mask(scales)
        self.active = bool(mask.any())  # a plain bool: no data-dependent branch in forward
        self.register_buffer("mask", mask[:, None, :, None, None].clone())

    def forward(self, x: torch.Tensor, scales: torch.Tensor | None = None) -> torch.Tensor:
        if not self.active:
            return x
        streams = x.view(2, x.shape[0] // 2, *x.shape[1:])
        return torch.where(self.mask, streams.flip(0), streams).reshape(x.shape)


def _fold(owner: nn.Module, conv_name: str, bn_name: str) -> None:
    conv, bn = getattr(owner, conv_name), getattr(owner, bn_name)
    if isinstance(bn, StreamBatchNorm2d):
        setattr(owner, conv_name, StreamConv2d(conv, bn))
        setattr(owner, bn_name, FoldedStreamNorm(bn))
    else:
        setattr(owner, conv_name, _fold_into_conv(conv, bn))
        setattr(owner, bn_name, nn.Identity())


def freeze(net: ModuleT) -> ModuleT:
    """A frozen inference copy of ``net`` (any module holding :class:`ResNetTrunk`\\ s; see the module
    doc): eval mode, ``requires_grad=False``, batch norms folded into the convs, exchanges fixed."""
    frozen = copy.deepcopy(net).eval().requires_grad_(False)
    with torch.no_grad():
        for module in list(frozen.modules()):
            if isinstance(module, BasicBlock):
                if module.exchange is not None:
                    module.exchange = FixedExchange(module.exchange, module.bn2.scales())
                _fold(module, "conv1", "bn1")
                _fold(module, "conv2", "bn2")
                if module.downsample is not None:
                    _fold(module.downsample, "0", "1")
            elif isinstance(module, ResNetTrunk):
                _fold(module, "conv1", "bn1")
    return frozen.eval().requires_grad_(False)
