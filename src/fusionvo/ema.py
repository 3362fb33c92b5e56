"""Exponential moving average (EMA) of the nets' weights, the weights that are validated and tested.

Short self-supervised runs swing from one checkpoint to the next (the pose net's validation t_rel on
the CPU default moved 10 → 26 → 14 % over 180 steps); the average of the last few dozen steps is both
better and steadier. :class:`fusionvo.callbacks.WeightAveraging` swaps the average into the nets for
each validation (so ``best.ckpt``, saved during validation, holds it) and swaps the live weights back
afterwards; full checkpoints carry the average so a resumed run continues it exactly.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torch import nn


class WeightEMA:
    """EMA of the floating-point parameters and buffers (BN statistics) of some named modules.

    After update ``n`` (1-based) the average is ``a ← a + (1 − d_n)·(w − a)`` with the warm-up decay
    ``d_n = min(decay, (1 + n) / (10 + n))``, so that the first average follows the weights quickly.

    Args:
        modules: ``(prefix, module)`` pairs; tensor names are ``prefix.name`` (the LightningModule's
            state-dict keys when the prefixes are its attribute names).
        decay: the final decay, in (0, 1).
    """

    def __init__(self, modules: Iterable[tuple[str, nn.Module]], decay: float) -> None:
        if not 0.0 < float(decay) < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay!r}")
        self.decay = float(decay)
        named: dict[str, torch.Tensor] = {}
        for prefix, module in modules:
            for name, tensor in (*module.named_parameters(), *module.named_buffers()):
                if tensor.is_floating_point():
                    named[f"{prefix}.{name}"] = tensor
        self.names = list(named)
        self._live = [t.detach() for t in named.values()]
        self.average = [t.detach().clone() for t in self._live]
        self.num_updates = 0
        self.swapped = False  # True while the nets hold the average (and `average` the live weights)

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.num_updates) / (10.0 + self.num_updates))

    @torch.no_grad()
    def update(self) -> None:
        """Fold the nets' current weights into the average (after an optimiser step)."""
        if self.swapped:
            raise RuntimeError("WeightEMA.update while the average is swapped into the nets")
        self.num_updates += 1
        torch._foreach_lerp_(self.average, self._live, 1.0 - self.current_decay())

    @torch.no_grad()
    def swap(self) -> None:
        """Exchange the nets' weights and the average (call twice to undo)."""
        for live, average in zip(self._live, self.average):
            held = live.clone()
            live.copy_(average)  # in place: the optimiser keeps holding the same Parameter objects
            average.copy_(held)
        self.swapped = not self.swapped

    def state_dict(self) -> dict[str, Any]:
        return {
            "decay": self.decay,
            "num_updates": self.num_updates,
            "swapped": self.swapped,
            "average": dict(zip(self.names, (t.clone() for t in self.average))),
        }

    @torch.no_grad()
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` saved with the nets in their live state (``swapped`` False)."""
        saved = state["average"]
        missing = [n for n in self.names if n not in saved]
        if missing or len(saved) != len(self.names):
            raise ValueError(
                f"EMA state does not match the nets: missing {missing[:3]}, "
                f"unexpected {[n for n in saved if n not in set(self.names)][:3]}"
            )
        if state.get("swapped"):
            raise ValueError("EMA state was saved with the average swapped in: unswap it first")
        for name, average in zip(self.names, self.average):
            average.copy_(saved[name])
        self.num_updates = int(state["num_updates"])
