"""Inference fast path on CPU: oneDNN convolutions with pre-packed weights, folded BN and fused post-ops.

In eager mode every ``F.conv2d`` call re-orders its weights into oneDNN's blocked layout; at batch 1 and
192×640 that costs a large share of the deep layers' time. :func:`conv` packs the weights once (per
weight version, dtype and input shape), folds the following eval-mode batch norm(s) into them and fuses
the ReLU / sigmoid / residual-add+ReLU after it into the same oneDNN call.

Several weight-sharing streams with private batch norms (the multi-layer fusion net) run as ONE grouped
convolution over streams stacked on the CHANNEL dimension, ``(B, S·C, H, W)``: group ``k`` holds the
shared weights scaled by stream ``k``'s BN, so the per-stream normalisation costs nothing extra.

It is used only when :func:`active` holds: the module is in eval mode, autograd is off
(``torch.no_grad``/``inference_mode``), and the input is a CPU fp32/bf16 tensor in channels-last layout
(what :func:`fusionvo.models.set_precision` produces). Training and every other case take the plain
PyTorch path, with identical results up to float rounding. Packed weights are rebuilt whenever a
source tensor changes (version counter, storage or dtype); parameters that are inference tensors
(converted inside ``inference_mode``) have no version counter and are re-packed on every call.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

_enabled = True
# private oneDNN entry points (used by inductor too); without them the plain path is taken
_AVAILABLE = hasattr(torch.ops.mkldnn, "_convolution_pointwise") and hasattr(
    torch._C._nn, "mkldnn_reorder_conv2d_weight"
)
_MAX_SHAPES = 4  # packed variants kept per conv (one per input shape)
POSTS = ("none", "relu", "sigmoid")


def set_packed_inference(enabled: bool) -> None:
    """Switch the fast path on or off process-wide (for comparisons and debugging)."""
    global _enabled
    _enabled = bool(enabled)


def active(module: nn.Module, x: torch.Tensor) -> bool:
    """Whether ``module`` may run its packed-inference path on input ``x`` ``(N, C, H, W)``."""
    return (
        _enabled
        and _AVAILABLE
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


# conv → {(input shape, ids of the BNs): _Packed}; kept outside the module so that deepcopy/pickling
# never meet oneDNN tensors, and dropped together with the module.
_CACHE: weakref.WeakKeyDictionary[nn.Conv2d, dict[tuple, _Packed]] = weakref.WeakKeyDictionary()


def clear_cache(module: nn.Module) -> int:
    """Drop the packed weights of every conv in ``module``; returns how many convs had some.

    The cache notices in-place weight updates through the tensors' version counters, but some
    updates do not bump them (``torch.optim.Adam(fused=True)`` writes the parameters in one fused
    kernel). Callers that train and then evaluate (the Lightning system, at every validation and
    test) clear the cache first, so inference never runs on stale weights.
    """
    cleared = 0
    for m in module.modules():
        if isinstance(m, nn.Conv2d) and _CACHE.pop(m, None):
            cleared += 1
    return cleared


def _sources(conv: nn.Conv2d, bns: Sequence[nn.BatchNorm2d]) -> list[torch.Tensor]:
    tensors = [conv.weight] + ([conv.bias] if conv.bias is not None else [])
    for bn in bns:
        tensors += [bn.weight, bn.bias, bn.running_mean, bn.running_var]
    return tensors


def _fold(conv: nn.Conv2d, bn: nn.BatchNorm2d | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Conv weight ``(O, I, k, k)`` and bias ``(O,)`` with ``bn`` folded in (computed in fp32)."""
    weight = conv.weight.float()
    bias = conv.bias.float() if conv.bias is not None else weight.new_zeros(weight.shape[0])
    if bn is not None:
        scale = bn.weight.float() * torch.rsqrt(bn.running_var.float() + bn.eps)
        weight = weight * scale[:, None, None, None]
        bias = bn.bias.float() + (bias - bn.running_mean.float()) * scale
    return weight, bias


def _pack(
    conv: nn.Conv2d, bns: Sequence[nn.BatchNorm2d], input_shape: tuple[int, ...], padding: Sequence[int]
) -> _Packed:
    """Fold and pack; with several BNs, one weight group per BN (the grouped multi-stream conv)."""
    folded = [_fold(conv, bn) for bn in bns] if bns else [_fold(conv, None)]
    weight = torch.cat([w for w, _ in folded]).to(conv.weight.dtype).contiguous()
    bias = torch.cat([b for _, b in folded])
    has_bias = conv.bias is not None or bool(bns)
    packed = torch._C._nn.mkldnn_reorder_conv2d_weight(
        weight.to_mkldnn(),
        list(padding),
        list(conv.stride),
        list(conv.dilation),
        conv.groups * len(folded),
        list(input_shape),
    )
    tensors = _sources(conv, bns)
    return _Packed(
        sources=[t.detach() for t in tensors],
        versions=[None if t.is_inference() else t._version for t in tensors],
        weight=packed,
        bias=bias.to(conv.weight.dtype) if has_bias else None,
    )


def conv(
    conv: nn.Conv2d,
    x: torch.Tensor,
    bn: nn.BatchNorm2d | Sequence[nn.BatchNorm2d] | None = None,
    post: str = "none",
    residual: torch.Tensor | None = None,
) -> torch.Tensor:
    """``post(bn(conv(x)) [+ residual])`` in one oneDNN call; ``x`` channels-last ``(N, C, H, W)``.

    ``bn``: one batch norm, or one per stream (a :class:`~fusionvo.models.resnet.StreamBatchNorm2d`);
    with ``S`` of them ``x`` is ``(N, S·C_in, H, W)`` (streams stacked on channels) and so is the output.
    ``post``: ``"none"``, ``"relu"`` or ``"sigmoid"`` (with ``residual``: ``"none"`` or ``"relu"``).
    Reflection/replicate padding of ``conv`` is applied before the call.
    """
    if post not in POSTS or (residual is not None and post == "sigmoid"):
        raise ValueError(f"unsupported post-op {post!r} (residual={residual is not None})")
    bns = [] if bn is None else [bn] if isinstance(bn, nn.BatchNorm2d) else list(bn)
    padding = conv.padding
    if conv.padding_mode != "zeros":
        x = F.pad(x, conv._reversed_padding_repeated_twice, mode=conv.padding_mode)
        padding = (0, 0)
    cache = _CACHE.setdefault(conv, {})
    key = (tuple(x.shape), tuple(id(b) for b in bns))
    tensors = _sources(conv, bns)
    entry = cache.get(key)
    if entry is None or not entry.fresh(tensors):
        if len(cache) >= _MAX_SHAPES:
            cache.clear()
        entry = cache[key] = _pack(conv, bns, tuple(x.shape), padding)
    groups = conv.groups * max(1, len(bns))
    args = (list(padding), list(conv.stride), list(conv.dilation), groups)
    if residual is not None:
        # oneDNN (torch 2.13) has no bf16 grouped conv + add + ReLU: fuse the add only, ReLU after
        split_relu = post == "relu" and groups > 1 and x.dtype == torch.bfloat16
        unary = None if post == "none" or split_relu else post
        out = torch.ops.mkldnn._convolution_pointwise.binary(
            x, residual, entry.weight, entry.bias, *args, "add", None, unary, [], ""
        )  # fmt: skip
        return out.relu_() if split_relu else out
    return torch.ops.mkldnn._convolution_pointwise(x, entry.weight, entry.bias, *args, post, [], "")


def streams_to_channels(x: torch.Tensor, num_streams: int) -> torch.Tensor:
    """``(S·B, C, H, W)`` (streams on the batch) → channels-last ``(B, S·C, H, W)``."""
    sb, c, h, w = x.shape
    stacked = x.reshape(num_streams, sb // num_streams, c, h, w).permute(1, 0, 2, 3, 4)
    shape = (sb // num_streams, num_streams * c, h, w)
    out = torch.empty(shape, dtype=x.dtype, device=x.device, memory_format=torch.channels_last)
    out.view(sb // num_streams, num_streams, c, h, w).copy_(stacked)
    return out


def channels_to_streams(x: torch.Tensor, num_streams: int) -> torch.Tensor:
    """Inverse of :func:`streams_to_channels`: ``(B, S·C, H, W)`` → channels-last ``(S·B, C, H, W)``."""
    b, sc, h, w = x.shape
    c = sc // num_streams
    shape = (num_streams * b, c, h, w)
    out = torch.empty(shape, dtype=x.dtype, device=x.device, memory_format=torch.channels_last)
    out.view(num_streams, b, c, h, w).copy_(x.view(b, num_streams, c, h, w).transpose(0, 1))
    return out
