"""What this machine runs fast: the training precision chosen for it.

``${precision_auto:cpu}`` (``conf/trainer/cpu.yaml``) resolves to ``bf16-mixed`` where the device has native
bf16 kernels and to ``32-true`` elsewhere. On a CPU without them (AVX2 only) oneDNN falls back to a slow
path: there the bf16-mixed step ran 11-13x the fp32 one (``experiments/results/throughput_cpu.md``).
The resolved value is what the run directory's ``config.yaml`` and the config hashes record.

``${precision_bits:${trainer.precision}}`` names the row of a step budget sized to that precision's step
(``step_budget`` in ``conf/experiment/synthetic_quick.yaml``): ``16-bit`` or ``32-bit``.
"""

from __future__ import annotations

import logging

import torch
from omegaconf import OmegaConf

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


def precision_auto(accelerator: str = "cpu") -> str:
    """The Lightning ``precision`` for ``accelerator``: :data:`NATIVE_PRECISION` where bf16 is native,
    else :data:`FALLBACK_PRECISION`."""
    return NATIVE_PRECISION if native_bf16(str(accelerator)) else FALLBACK_PRECISION


def precision_bits(precision: str) -> str:
    """``"16-bit"`` for Lightning's 16-bit precisions (``bf16-mixed``, ``16-mixed``, ``bf16-true``, ...), else
    ``"32-bit"`` (``32-true``, ``64-true``): the row of a step budget that fits the step's cost."""
    return "16-bit" if str(precision).startswith(("bf16", "16")) else "32-bit"


def warn_if_slow_precision(accelerator: str, precision: str) -> None:
    """One warning line when bf16 is asked for on a device that emulates it (it runs, many times slower);
    one info line when the fp32 fallback was picked for that reason."""
    native = native_bf16(str(accelerator))
    if str(precision) == FALLBACK_PRECISION and not native and str(accelerator) in ("cpu", "auto"):
        log.info("trainer.precision=%s: this CPU has no native bf16 kernels (bf16-mixed would run many times "
                 "slower here)", precision)
    if str(precision).startswith("bf16") and not native:
        log.warning("trainer.precision=%s on a %s without native bf16 kernels: it runs many times slower than "
                    "32-true here (trainer.precision='${precision_auto:%s}' picks the fast one)",
                    precision, accelerator, accelerator)


def register_resolvers() -> None:
    """``${precision_auto:accelerator}`` and ``${precision_bits:precision}`` (see their functions); idempotent."""
    if not OmegaConf.has_resolver("precision_auto"):
        OmegaConf.register_new_resolver("precision_auto", precision_auto)
    if not OmegaConf.has_resolver("precision_bits"):
        OmegaConf.register_new_resolver("precision_bits", precision_bits)


register_resolvers()
