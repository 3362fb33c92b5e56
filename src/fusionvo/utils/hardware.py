"""What this machine runs fast: whether it has native bf16 kernels.

The configs pin their precision (``conf/trainer/cpu.yaml``: ``32-true``), so one config trains the same
numbers on every machine; bf16 is an opt-in (``trainer.precision=bf16-mixed``). On a CPU without native
bf16 kernels (AVX2 only) oneDNN falls back to a slow path, where the bf16-mixed step runs 11-13x the fp32
one (``experiments/results/throughput_cpu.md``): :func:`warn_if_slow_precision` says so in one line.
"""

from __future__ import annotations

import logging

import torch

log = logging.getLogger(__name__)

NATIVE_PRECISION = "bf16-mixed"
FALLBACK_PRECISION = "32-true"


def native_bf16(accelerator: str) -> bool:
    """Whether ``accelerator`` (``cpu``, ``gpu``/``cuda``, or ``auto``: CUDA when present) has native bf16 kernels.

    CPU: oneDNN's own test (AVX-512 BW/VL/DQ, which AMX machines have too; not AVX2 alone); CUDA:
    ``torch.cuda.is_bf16_supported()``.
    """
    if accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available()):
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    probe = getattr(getattr(torch.ops, "mkldnn", None), "_is_mkldnn_bf16_supported", None)
    return bool(probe()) if probe is not None else False


def warn_if_slow_precision(accelerator: str, precision: str) -> None:
    """One warning line when bf16 is asked for on a device that emulates it (it runs, many times slower);
    one info line when fp32 runs where bf16 kernels would be about twice as fast."""
    native = native_bf16(str(accelerator))
    if str(precision).startswith("bf16") and not native:
        log.warning("trainer.precision=%s on a %s without native bf16 kernels: it runs many times slower than "
                    "32-true here", precision, accelerator)
    elif str(precision) == FALLBACK_PRECISION and native and str(accelerator) in ("cpu", "auto"):
        log.info("trainer.precision=%s: this CPU has native bf16 kernels; trainer.precision=bf16-mixed runs "
                 "about twice as fast (other numbers, another experiment)", precision)
