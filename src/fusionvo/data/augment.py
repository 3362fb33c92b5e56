"""Training augmentation as in Monodepth2, split where it is cheapest.

* Parameters are drawn per snippet in the DataLoader worker, from a generator seeded by
  ``(seed, epoch, snippet index)`` only: the same snippet gets the same augmentation whatever the
  number of workers, the batch composition, the DDP rank, or a resume mid-epoch.
* The horizontal flip (a copy) is applied in the worker, to the whole snippet and its intrinsics.
* The colour jitter (the costly part: an HSV round trip) runs batched on the device in
  ``on_after_batch_transfer`` via :func:`apply_color_jitter`, on the network input only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import kornia.enhance as KE
import numpy as np
import torch
import torch.nn.functional as F

IDENTITY_JITTER = (1.0, 1.0, 1.0, 0.0)  # brightness, contrast, saturation factors; hue shift (turns)


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation switches and ranges (defaults: Monodepth2's)."""

    color_jitter: bool = True
    jitter_prob: float = 0.5
    brightness: float = 0.2  # factor drawn from [1 - b, 1 + b]
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1  # shift drawn from [-h, h], in turns (torchvision's unit)
    flip: bool = True
    flip_prob: float = 0.5

    def __post_init__(self) -> None:
        for name in ("jitter_prob", "flip_prob"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"augment.{name}={value}: expected a probability in [0, 1]")
        for name in ("brightness", "contrast", "saturation"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"augment.{name}={value}: expected a range in [0, 1)")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError(f"augment.hue={self.hue}: expected a range in [0, 0.5] (turns)")

    @classmethod
    def from_mapping(cls, values: object) -> AugmentConfig:
        """Build from a dict / DictConfig (Hydra), naming any unknown key."""
        if values is None:
            return cls()
        if isinstance(values, AugmentConfig):
            return values
        values = dict(values)  # type: ignore[call-overload]
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"augment: unknown key(s) {unknown}; valid keys are {sorted(known)}")
        return cls(**values)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SnippetAugmentation:
    """The augmentation drawn for one snippet."""

    flip: bool
    jitter: tuple[float, float, float, float]  # brightness, contrast, saturation, hue; identity if not fired
    order: tuple[int, int, int, int]  # order in which the four jitter ops apply (a permutation of 0..3)


def sample_augmentation(cfg: AugmentConfig, seed: int, epoch: int, index: int) -> SnippetAugmentation:
    """Draw the augmentation of snippet ``index`` in ``epoch``; a pure function of its arguments."""
    rng = np.random.default_rng([seed & 0xFFFFFFFF, epoch, index])
    # always draw everything, so switching one option off does not change the others' draws
    u_flip, u_jitter = rng.random(2)
    b, c, s = 1.0 + rng.uniform(-1.0, 1.0, 3) * np.array([cfg.brightness, cfg.contrast, cfg.saturation])
    h = rng.uniform(-cfg.hue, cfg.hue)
    order = tuple(int(i) for i in rng.permutation(4))
    fired = cfg.color_jitter and u_jitter < cfg.jitter_prob
    jitter = (float(b), float(c), float(s), float(h)) if fired else IDENTITY_JITTER
    return SnippetAugmentation(flip=cfg.flip and u_flip < cfg.flip_prob, jitter=jitter, order=order)  # type: ignore[arg-type]


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """Intrinsics of the horizontally mirrored image: ``cx ↦ W − 1 − cx`` (pixel centres at integers).

    Mirroring maps pixel ``u ↦ W − 1 − u``; with ``u = fx·X/Z + cx`` that is the camera of the
    mirrored scene ``X ↦ −X`` with principal point ``W − 1 − cx`` (fx unchanged).
    """
    out = np.array(K, copy=True)
    out[0, 2] = width - 1 - out[0, 2]
    return out


def _jitter_ops(frames: torch.Tensor, factors: list[float], order: list[int]) -> torch.Tensor:
    """Apply brightness / contrast / saturation / hue to ``(F, 3, H, W)`` in the given order."""
    brightness, contrast, saturation, hue = factors
    for op in order:
        if op == 0:
            frames = KE.adjust_brightness_accumulative(frames, brightness)
        elif op == 1:
            frames = KE.adjust_contrast_with_mean_subtraction(frames, contrast).clamp(0.0, 1.0)
        elif op == 2:
            frames = KE.adjust_saturation_with_gray_subtraction(frames, saturation)
        elif hue != 0.0:
            frames = KE.adjust_hue(frames, hue * 2.0 * math.pi)  # kornia takes radians
    return frames


def apply_color_jitter(frames: torch.Tensor, jitter: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """Colour-jitter each snippet with its own parameters, identically on its frames.

    Contrast uses each frame's own grey mean (torchvision semantics), so "identical" means the same
    parameters, as in Monodepth2.

    Args:
        frames: (B, F, 3, H, W) in [0, 1].
        jitter: (B, 4) brightness, contrast, saturation factors and hue shift in turns; a row equal
            to the identity (1, 1, 1, 0) leaves that snippet unchanged.
        order: (B, 4) long, a permutation of 0..3 per snippet.

    Returns:
        (B, F, 3, H, W), a new tensor.
    """
    out = frames.clone()
    identity = torch.tensor(IDENTITY_JITTER, dtype=jitter.dtype, device=jitter.device)
    fired = (jitter != identity).any(dim=1)
    for b in torch.nonzero(fired).flatten().tolist():  # a handful of snippets a batch
        out[b] = _jitter_ops(frames[b], jitter[b].tolist(), order[b].tolist())
    return out


def build_pyramid(frames: torch.Tensor, num_scales: int = 4) -> list[torch.Tensor]:
    """Image pyramid by repeated 2×2 area averaging (exact for sizes divisible by 2^(num_scales-1)).

    Args:
        frames: (B, F, 3, H, W).

    Returns:
        ``num_scales`` tensors (B, F, 3, H/2^s, W/2^s); scale 0 is ``frames`` itself.
    """
    batch, count, channels, height, width = frames.shape
    pyramid = [frames]
    level = frames.reshape(batch * count, channels, height, width)
    for _ in range(1, num_scales):
        level = F.avg_pool2d(level, kernel_size=2)
        pyramid.append(level.reshape(batch, count, channels, *level.shape[-2:]))
    return pyramid
