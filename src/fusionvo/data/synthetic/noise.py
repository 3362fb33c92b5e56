"""Procedural texture primitives on world coordinates, band-limited by the pixel footprint.

Every function is a pure function of its coordinates (plus an integer seed), so a surface point has the
same colour in every frame; ``footprint`` (world size of one pixel at the point, metres) fades out detail
finer than about two pixels, which is what keeps distant texture from shimmering between frames.
All arrays are float32 of one common shape ``(...)``; seeds are ints or integer arrays of that shape.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32
_PRIME_X = np.uint32(0x27D4EB2D)
_PRIME_Y = np.uint32(0x165667B1)
_SEED_MULT = 0x9E3779B1


def seed_hash(seed: int | np.ndarray) -> np.ndarray:
    """Spread an integer seed (scalar or array) over 32 bits."""
    return ((np.asarray(seed, dtype=np.int64) * _SEED_MULT + 0x7F4A7C15) & 0xFFFFFFFF).astype(np.uint32)


def _finish(h: np.ndarray) -> np.ndarray:
    """Avalanche a uint32 array and map it to float32 in [0, 1)."""
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return np.multiply(h >> np.uint32(8), F32(1.0 / (1 << 24)), dtype=F32)  # exact: < 2^24 before scaling


def hash2(ix: np.ndarray, iy: np.ndarray, seed: int | np.ndarray) -> np.ndarray:
    """Integer lattice hash -> uniform float32 in [0, 1); ``ix``, ``iy`` int32 arrays of one shape."""
    return _finish((ix.astype(np.uint32) * _PRIME_X) ^ (iy.astype(np.uint32) * _PRIME_Y) ^ seed_hash(seed))


def cell_random(x: np.ndarray, y: np.ndarray, seed: int | np.ndarray) -> np.ndarray:
    """Piecewise-constant random value per unit cell of (x, y), in [0, 1)."""
    return hash2(np.floor(x).astype(np.int32), np.floor(y).astype(np.int32), seed)


def value_noise(x: np.ndarray, y: np.ndarray, seed: int | np.ndarray) -> np.ndarray:
    """Smooth 2-D value noise with unit lattice spacing, values in [0, 1)."""
    return _value_noise(x, y, seed_hash(seed))


def _value_noise(x: np.ndarray, y: np.ndarray, sh: np.ndarray) -> np.ndarray:
    """``value_noise`` for an already hashed seed ``sh`` (uint32, scalar or of x's shape)."""
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    # Corner hashes share their products: (x0 + 1) * P = x0 * P + P (mod 2^32). The int32 -> uint32
    # conversion keeps the bits, so a view does it.
    hx = x0.astype(np.int32).view(np.uint32) * _PRIME_X
    hx1 = hx + _PRIME_X
    hy_raw = y0.astype(np.int32).view(np.uint32) * _PRIME_Y
    hy = hy_raw ^ sh
    hy1 = (hy_raw + _PRIME_Y) ^ sh
    a = _finish(hx ^ hy)
    b = _finish(hx1 ^ hy)
    c = _finish(hx ^ hy1)
    d = _finish(hx1 ^ hy1)
    ux = fx * fx * (F32(3.0) - F32(2.0) * fx)
    uy = fy * fy * (F32(3.0) - F32(2.0) * fy)
    top = a + (b - a) * ux
    bottom = c + (d - c) * ux
    return top + (bottom - top) * uy


def detail_weight(footprint: np.ndarray, wavelength: float) -> np.ndarray:
    """How much of a feature of ``wavelength`` metres survives a pixel of ``footprint`` metres.

    1 while the feature spans >= 4 pixels, 0 below 2 pixels, linear in 1/pixels in between.
    """
    return np.clip(F32(2.0) - footprint * F32(4.0 / wavelength), 0.0, 1.0).astype(F32, copy=False)


def fbm(
    x: np.ndarray,
    y: np.ndarray,
    footprint: np.ndarray,
    seed: int | np.ndarray,
    base_wavelength: float,
    octaves: int,
    gain: float = 0.5,
) -> np.ndarray:
    """Fractal value noise (octaves halve the wavelength), band-limited; zero-mean, roughly in [-1, 1].

    Fine octaves are evaluated only where they survive the footprint (usually the near field).

    Args:
        x, y: surface coordinates in metres.
        footprint: pixel size in metres at each point.
        base_wavelength: wavelength of the coarsest octave, metres.
    """
    norm = sum(gain**k for k in range(octaves))
    shape = np.shape(x)
    total = np.zeros(shape, dtype=np.asarray(x).dtype).reshape(-1)
    x, y, fp = np.ravel(x), np.ravel(y), np.ravel(footprint)
    sh = seed_hash(seed)
    sh = sh.reshape(-1) if sh.ndim else sh
    # An octave survives where the footprint is below half its wavelength, so the survivors of each
    # octave are a subset of the last one's: each octave works on those alone (``live`` indexes them
    # into ``total``; ``acc`` is their running sum, added to in the same order as for every point).
    live, acc = None, total
    amplitude, wavelength = 1.0, base_wavelength
    for octave in range(octaves):
        weight = detail_weight(fp, wavelength)
        alive = weight > 0
        if not alive.all():
            if live is None:
                live = np.arange(total.size)  # acc is total itself so far
            else:
                total[live] = acc  # final for the points dropped now
            keep = np.flatnonzero(alive)
            if keep.size == 0:
                return (total * F32(1.0 / norm)).reshape(shape)  # finer octaves are thinner still
            live, acc, x, y, fp, weight = live[keep], acc[keep], x[keep], y[keep], fp[keep], weight[keep]
            sh = sh[keep] if sh.ndim else sh
        # seed_hash(seed + 101 octave) = seed_hash(seed) + 101 octave * multiplier (mod 2^32)
        step = (101 * octave * _SEED_MULT) & 0xFFFFFFFF
        octave_sh = sh + np.uint32(step) if sh.ndim else np.uint32((int(sh) + step) & 0xFFFFFFFF)
        scale = F32(1.0 / wavelength)
        acc += F32(2.0 * amplitude) * (_value_noise(x * scale, y * scale, octave_sh) - F32(0.5)) * weight
        amplitude *= gain
        wavelength *= 0.5
    if live is not None:
        total[live] = acc
    return (total * F32(1.0 / norm)).reshape(shape)


def box_coverage(u: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float, footprint: np.ndarray) -> np.ndarray:
    """Fraction of a pixel of width ``footprint`` centred at ``u`` that lies inside [lo, hi] (anti-aliased step)."""
    inv = F32(1.0) / np.maximum(footprint, F32(1e-4))
    left = np.clip((u - lo) * inv + F32(0.5), 0.0, 1.0)
    right = np.clip((hi - u) * inv + F32(0.5), 0.0, 1.0)
    return np.clip(left + right - F32(1.0), 0.0, 1.0).astype(F32, copy=False)


def periodic_band(
    u: np.ndarray, period: float, width: float, footprint: np.ndarray, offset: float = 0.0
) -> np.ndarray:
    """Anti-aliased periodic bands of ``width`` every ``period`` along ``u``: coverage in [0, 1].

    When a pixel covers more than half a period the pattern fades to its mean coverage.
    """
    phase = np.mod(u - F32(offset), F32(period))
    inside = box_coverage(phase, 0.0, width, footprint) + box_coverage(phase, period, period + width, footprint)
    fade = detail_weight(footprint, period)
    return (inside * fade + F32(width / period) * (1 - fade)).astype(F32, copy=False)
