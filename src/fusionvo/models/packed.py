"""Inference fast path on CPU: oneDNN convolutions with pre-packed weights, folded BN and fused post-ops.

In eager mode every ``F.conv2d`` call re-orders its weights into oneDNN's blocked layout; at batch 1 and
192×640 that costs about as much as the convolution itself for the deep layers. :func:`conv` packs the
weights once (per weight version, dtype and input shape), optionally folds an eval-mode batch norm
into them and fuses the following ReLU / sigmoid / residual-add+ReLU into the same oneDNN call.

It is used only when :func:`active` holds: the module is in eval mode, autograd is off
(``torch.no_grad``/``inference_mode``), and the input is a CPU fp32/bf16 tensor in channels-last layout
(what :func:`fusionvo.models.set_precision` produces). Training and every other case take the plain
PyTorch path, with identical results up to float rounding. Packed weights are rebuilt whenever a
source tensor changes (version counter, storage or dtype); parameters that are inference tensors
(converted inside ``inference_mode``) have no version counter and are re-packed on every call.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

_enabled = True
_MAX_SHAPES = 4  # packed variants kept per conv (one per input shape)
# conv → {(input shape, id(bn)): _Packed}; outside the module so that deepcopy/pickling never see oneDNN
# tensors, and dropped with the module.
_CACHE: weakref.WeakKeyDictionary[nn.Conv2d, dict[tuple, _Packed]] = weakref.WeakKeyDictionary()


def set_packed_inference(enabled: bool) -> None:
    """Switch the fast path on or off process-wide (for comparisons and debugging)."""
    global _enabled
    _enabled = bool(enabled)


def active(module: nn.Module, x: torch.Tensor) -> bool:
    """Whether ``module`` may run its packed-inference path on input ``x`` ``(N, C, H, W)``."""
    return (
        _enabled
        and not module.training
        and not torch.is_grad_enabled()
        and x.device.type == "cpu"
        and x.dtype in (torch.float32, torch.bfloat16)
        and x.dim() == 4
        and x.is_contiguous(memory_format=torch.channels_last)
        and torch.backends.mkldnn.is_available()
        and torch.backends.mkldnn.enabled
    )


@dataclass
class _Packed:
    sources: list[torch.Tensor]  # detached views: keep the storages alive so data_ptr stays unique
    versions: list[int | None]  # None: an inference tensor, which has no version counter
    weight: torch.Tensor  # oneDNN blocked layout
    bias: torch.Tensor | None

    def fresh(self, tensors: list[torch.Tensor]) -> bool:
        return all(
            v is not None and t.data_ptr() == s.data_ptr() and t.dtype == s.dtype and t._version == v
            for t, s, v in zip(tensors, self.sources, self.versions)
        )


def _sources(conv: nn.Conv2d, bn: nn.BatchNorm2d | None) -> list[torch.Tensor]:
    tensors = [conv.weight] + ([conv.bias] if conv.bias is not None else [])
    if bn is not None:
        tensors += [bn.weight, bn.bias, bn.running_mean, bn.running_var]
    return tensors


def _fold(conv: nn.Conv2d, bn: nn.BatchNorm2d | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Conv weight ``(O, I, k, k)`` and bias ``(O,)`` with ``bn`` folded in (computed in fp32)."""
    weight = conv.weight.float()
    bias = conv.bias.float() if conv.bias is not None else None
    if bn is not None:
        scale = bn.weight.float() * torch.rsqrt(bn.running_var.float() + bn.eps)
        weight = weight * scale[:, None, None, None]
        bias = bn.bias.float() + ((bias if bias is not None else 0.0) - bn.running_mean.float()) * scale
    return weight, bias


def _pack(conv: nn.Conv2d, bn: nn.BatchNorm2d | None, input_shape: tuple[int, ...], padding) -> _Packed:
    dtype = conv.weight.dtype
    weight, bias = _fold(conv, bn)
    packed = torch._C._nn.mkldnn_reorder_conv2d_weight(
        weight.to(dtype).contiguous().to_mkldnn(),
        list(padding),
        list(conv.stride),
        list(conv.dilation),
        conv.groups,
        list(input_shape),
    )
    tensors = _sources(conv, bn)
    return _Packed(
        sources=[t.detach() for t in tensors],
        versions=[None if t.is_inference() else t._version for t in tensors],
        weight=packed,
        bias=None if bias is None else bias.to(dtype),
    )


def conv(
    conv: nn.Conv2d,
    x: torch.Tensor,
    bn: nn.BatchNorm2d | None = None,
    post: str = "none",
    residual: torch.Tensor | None = None,
) -> torch.Tensor:
    """``post(bn(conv(x)) [+ residual])`` in one oneDNN call; ``x`` channels-last ``(N, C, H, W)``.

    ``post``: ``"none"``, ``"relu"`` or ``"sigmoid"`` (with ``residual``: ``"none"`` or ``"relu"``).
    Reflection/replicate padding of ``conv`` is applied before the call.
    """
    padding = conv.padding
    if conv.padding_mode != "zeros":
        x = F.pad(x, conv._reversed_padding_repeated_twice, mode=conv.padding_mode)
        padding = (0, 0)
    cache = _CACHE.setdefault(conv, {})
    key = (tuple(x.shape), id(bn))
    tensors = _sources(conv, bn)
    entry = cache.get(key)
    if entry is None or not entry.fresh(tensors):
        if len(cache) >= _MAX_SHAPES:
            cache.clear()
        entry = cache[key] = _pack(conv, bn, tuple(x.shape), padding)
    args = (list(padding), list(conv.stride), list(conv.dilation), conv.groups)
    if residual is not None:
        return torch.ops.mkldnn._convolution_pointwise.binary(
            x,
            residual,
            entry.weight,
            entry.bias,
            *args,
            "add",
            None,
            None if post == "none" else post,
            [],
            "",
        )
    return torch.ops.mkldnn._convolution_pointwise(x, entry.weight, entry.bias, *args, post, [], "")
