"""Camera sensor model: expose, add low-light noise, tone-map to 8 bit; per-pixel depth from sub-samples."""

from __future__ import annotations

import numpy as np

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


def depth_from_samples(t: np.ndarray, hit_id: np.ndarray, factor: int, max_ratio: float = 1.05) -> np.ndarray:
    """Per-pixel z-depth from its sub-sample depths (Hf, Wf) -> (H, W) float32, 0 = sky/invalid.

    The harmonic mean of the symmetric sub-samples is the exact depth at the pixel centre on any plane
    (inverse depth is affine in the image there), however steeply the plane recedes. A pixel whose
    samples hit different surfaces (``hit_id`` (Hf, Wf) int64 differs) and differ in depth beyond
    ``max_ratio`` straddles a depth edge and is invalid, as is any pixel that sees sky.
    """
    if factor == 1:
        return np.where(np.isfinite(t), t, 0).astype(F32)
    h, w, k = t.shape[0] // factor, t.shape[1] // factor, factor * factor

    def blocks(a: np.ndarray) -> np.ndarray:
        return a.reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, k)

    samples, ids = blocks(t), blocks(hit_id)
    finite = np.isfinite(samples).all(-1)
    safe = np.where(np.isfinite(samples), samples, F32(1.0))
    inv = np.zeros((h, w), dtype=F32)
    for j in range(k):
        inv += F32(1.0) / safe[..., j]
    depth = F32(k) / inv
    one_surface = (ids == ids[..., :1]).all(-1)
    spread = safe.max(-1) / safe.min(-1)
    return np.where(finite & (one_surface | (spread < max_ratio)), depth, 0).astype(F32)
