"""Per-pixel summaries of the ``factor x factor`` sub-sample hits, computed once per frame.

The shader (which pixels to shade once) and the depth (which pixels are valid) ask the same questions
of a pixel's sub-samples: one surface? all finite? depth spread? The sub-samples are read as ``k``
strided planes of the sample grid (plane ``j = i * factor + jj`` holds sub-sample (i, jj) of every
pixel), so the answers are element-wise operations on (H, W) arrays, not reductions over a short axis
of a transposed copy. Sums run over the planes in order j = 0 .. k-1 from zero, as the per-pixel sums
they replace did, so every float32 result is bit for bit the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import reduce

import numpy as np

from .render import HitBuffer

F32 = np.float32


def planes(a: np.ndarray, factor: int) -> list[np.ndarray]:
    """The ``factor**2`` sub-sample planes (H, W) of a sample grid (H*factor, W*factor) (views)."""
    return [a[i::factor, j::factor] for i in range(factor) for j in range(factor)]


def plane_sum(parts: list[np.ndarray]) -> np.ndarray:
    """0 + p_0 + p_1 + ... in this order (float32): the same bits as the per-pixel accumulation."""
    total = np.zeros(parts[0].shape, dtype=F32)
    for p in parts:
        total += p
    return total


@dataclass
class SampleBlocks:
    """What the shader and the depth need to know about each pixel's sub-samples; arrays (H, W)."""

    factor: int
    same: np.ndarray  # bool: every sub-sample hit the same surface (type, primitive, face)
    finite_first: np.ndarray  # bool: sub-sample 0 hit something (not sky)
    finite_all: np.ndarray  # bool: every sub-sample hit something
    spread: np.ndarray  # float32 max / min sub-sample depth (sky counted as depth 1)
    inv_sum: np.ndarray  # float32 sum of 1 / depth over the sub-samples (sky counted as depth 1)

    @property
    def k(self) -> int:
        return self.factor * self.factor

    def gather_index(self, pixels: np.ndarray, subsamples: list[int] | None = None) -> np.ndarray:
        """Flat sample-grid indices (n, len(subsamples)) of sub-samples (default all k) of flat pixels (n,)."""
        f, w = self.factor, self.same.shape[1]
        row, col = np.divmod(pixels, w)
        sub_row, sub_col = np.divmod(np.arange(self.k) if subsamples is None else np.asarray(subsamples), f)
        return (row[:, None] * f + sub_row) * (w * f) + col[:, None] * f + sub_col


def sample_blocks(hits: HitBuffer, factor: int) -> SampleBlocks:
    """Summaries of the sub-sample hits (H*factor, W*factor) per pixel (H, W); ``factor`` >= 2."""
    t = planes(hits.t, factor)
    same = np.ones(t[0].shape, dtype=bool)
    for a in (hits.surface, hits.index, hits.face):
        p = planes(a, factor)
        for q in p[1:]:
            same &= p[0] == q
    finite = [np.isfinite(p) for p in t]
    safe = [np.where(ok, p, F32(1.0)) for ok, p in zip(finite, t)]
    # Exact whatever the order (no NaNs; depths are > 0), unlike a sum.
    spread = reduce(np.maximum, safe) / reduce(np.minimum, safe)
    return SampleBlocks(
        factor=factor, same=same, finite_first=finite[0], finite_all=reduce(np.logical_and, finite),
        spread=spread, inv_sum=plane_sum([F32(1.0) / p for p in safe]),
    )
