"""Camera sensor model: expose, add low-light noise, tone-map to 8 bit; per-pixel depth from sub-samples."""

from __future__ import annotations

import numpy as np

from .samples import SampleBlocks

F32 = np.float32
READ_NOISE = 0.004  # linear units at full darkness
SHOT_NOISE = 0.03


def expose(radiance: np.ndarray, gain: float, darkness: float, rng: np.random.Generator) -> np.ndarray:
    """Linear radiance (H, W, 3) -> 8-bit sRGB-like image (H, W, 3) uint8.

    ``gain`` scales the exposure (saturating above 1 after scaling); ``darkness`` in [0, 1] adds read and
    shot noise drawn from ``rng`` (low-light sections).
    """
    x = radiance * F32(gain)
    if darkness > 0:
        sigma = np.sqrt(F32(READ_NOISE * darkness) ** 2 + F32((SHOT_NOISE * darkness) ** 2) * np.maximum(x, 0))
        x = x + sigma * rng.standard_normal(x.shape, dtype=F32)
    x = np.clip(x, 0.0, 1.0)
    encoded = x ** F32(1.0 / 2.2)
    return np.round(encoded * F32(255.0)).astype(np.uint8)


def depth_from_samples(t: np.ndarray, blocks: SampleBlocks | None, max_ratio: float = 1.05) -> np.ndarray:
    """Per-pixel z-depth from its sub-sample depths ``t`` (Hf, Wf) -> (H, W) float32, 0 = sky/invalid.

    The harmonic mean of the symmetric sub-samples is the exact depth at the pixel centre on any plane
    (inverse depth is affine in the image there), however steeply the plane recedes. A pixel whose
    samples hit different surfaces and differ in depth beyond ``max_ratio`` straddles a depth edge and
    is invalid, as is any pixel that sees sky. ``blocks``: ``sample_blocks(hits, factor)``, None when
    there is one sample per pixel.
    """
    if blocks is None:
        return np.where(np.isfinite(t), t, 0).astype(F32)
    b = blocks
    depth = F32(b.k) / b.inv_sum
    return np.where(b.finite_all & (b.same | (b.spread < max_ratio)), depth, 0).astype(F32)
