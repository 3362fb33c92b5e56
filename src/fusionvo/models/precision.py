"""Numeric precision of the nets, and a CPU allocator setting that matters for their speed.

``set_precision(net, "bf16")`` converts the WEIGHTS (and so the activations, since every net casts its
input to its first conv's dtype) to bfloat16 in channels-last layout: on CPUs with AMX/AVX512-BF16 the
convolutions and the big pose fc1 then run natively in bf16. Autocast would instead re-cast the 31 M
fc1 weights on every call and gain little.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import TypeVar

import torch
import torch.nn as nn

PRECISIONS = ("fp32", "bf16")
ModuleT = TypeVar("ModuleT", bound=nn.Module)


def set_precision(module: ModuleT, precision: str) -> ModuleT:
    """Convert ``module`` in place to ``"fp32"`` or ``"bf16"`` weights, channels-last; returns it.

    Batch-norm parameters and statistics stay fp32. The nets' outputs stay float32 in both cases.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    dtype = torch.float32 if precision == "fp32" else torch.bfloat16
    # Outside inference mode so the parameters stay normal tensors (a net converted inside
    # inference_mode could not be trained or copied afterwards). Channels-last also speeds up fp32
    # convolutions on CPU (oneDNN's native layout).
    # Batch norms stay fp32: they cost nothing next to the convs, and the channel-exchange decision
    # |γ| < threshold must see γ unrounded (bf16 would move a γ of 0.01998 to 0.020020).
    norms = [m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    with torch.inference_mode(False):
        kept = [{k: v.detach().float().clone() for k, v in m.state_dict().items()} for m in norms]
        module.to(dtype=dtype, memory_format=torch.channels_last)
        for norm, state in zip(norms, kept):
            norm.float().load_state_dict(state)
    return module


def module_precision(module: nn.Module) -> str:
    """``"fp32"`` or ``"bf16"``: the dtype of the module's floating-point parameters (batch norms,
    which :func:`set_precision` keeps in fp32, aside)."""
    norms = {id(p) for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)
             for p in m.parameters(recurse=False)}
    dtypes = {p.dtype for p in module.parameters() if p.is_floating_point() and id(p) not in norms}
    if not dtypes:
        dtypes = {p.dtype for p in module.parameters() if p.is_floating_point()}
    if dtypes == {torch.float32}:
        return "fp32"
    if dtypes == {torch.bfloat16}:
        return "bf16"
    raise ValueError(f"module has mixed or unsupported parameter dtypes: {sorted(map(str, dtypes))}")


def tune_cpu_allocator(max_cached_bytes: int = 1 << 30, heap_only: bool = False) -> bool:
    """Stop glibc from handing every large activation buffer back to the OS (opt-in, process-wide).

    By default glibc serves allocations above a (dynamic) threshold with ``mmap`` and unmaps them on
    free, so every conv output of a 192×640 net is page-faulted in afresh; on a small VM that costs
    20–30 % of inference time. This raises the mmap threshold to its maximum (32 MiB) and keeps up to
    ``max_cached_bytes`` of freed heap. ``heap_only`` also serves the blocks above 32 MiB from the
    heap (glibc's ``M_MMAP_MAX = 0``): what a training step at 192×640 allocates (60 MB loss
    tensors); it then stops page-faulting them in at every step. Returns ``False`` (and changes
    nothing) where glibc is absent.
    """
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_top_pad, m_mmap_threshold, m_mmap_max = -1, -2, -3, -4
    ok = mallopt(m_mmap_threshold, 32 << 20) == 1
    ok &= mallopt(m_trim_threshold, min(int(max_cached_bytes), (1 << 31) - 1)) == 1  # mallopt takes an int
    ok &= mallopt(m_top_pad, 64 << 20) == 1
    if heap_only:
        ok &= mallopt(m_mmap_max, 0) == 1
    return bool(ok)
