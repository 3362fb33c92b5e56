"""The nets' RGB input normalisations: Monodepth2's fixed one, or each sample's own statistics."""

from __future__ import annotations

import torch

# Monodepth2's input normalisation (images arrive in [0, 1]).
IMAGE_MEAN, IMAGE_STD = 0.45, 0.225
# the floor under a sample's std, so a black image is not divided by zero (8-bit noise is ~1e-3)
STD_FLOOR = 1e-3


def normalise_fixed(image: torch.Tensor) -> torch.Tensor:
    """``(B, C, H, W)`` in ``[0, 1]`` → ``(image − 0.45) / 0.225``."""
    return (image - IMAGE_MEAN) / IMAGE_STD


def standardise(*frames: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Each ``(B, 3, H, W)`` frame minus the mean, over the std, of all the given frames of its sample
    (fp32 statistics, dtype kept).

    Frames taken with a gain ``g`` on the light give the same output (up to :data:`STD_FLOOR`); frames
    passed together share the statistics, so a pair keeps its frame-to-frame brightness change.
    """
    std, mean = torch.std_mean(torch.cat(frames, 1).float(), dim=(1, 2, 3), keepdim=True)
    scale = std.clamp_min(STD_FLOOR)
    return tuple(((f - mean) / scale).to(f.dtype) for f in frames)
