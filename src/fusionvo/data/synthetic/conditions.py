"""Per-frame camera conditions and hard sections: exposure, low light + sensor noise, repetitive texture.

Exposure is a camera effect, so it changes smoothly over frames (raised-cosine ramps in and out).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Conditions:
    """Per-frame camera state of one sequence (arrays of length n_frames)."""

    gain: np.ndarray  # exposure multiplier on scene radiance (1 = normal)
    darkness: np.ndarray  # 0..1, scales sensor noise (low-light sections)
    repetitive: np.ndarray  # bool, frame lies in a repetitive-texture stretch
    # Arc-length ranges (metres) of the road whose surroundings are repetitive.
    repetitive_ranges: list[tuple[float, float]] = field(default_factory=list)

    def section_of(self, i: int) -> str:
        """Label of frame i: 'normal', 'overexposed', 'low_light' or 'repetitive'."""
        if self.gain[i] > 1.05:
            return "overexposed"
        if self.darkness[i] > 0.05:
            return "low_light"
        if self.repetitive[i]:
            return "repetitive"
        return "normal"


def ramp_envelope(n_frames: int, start: int, length: int, ramp: int) -> np.ndarray:
    """0 outside [start, start+length), 1 inside, with raised-cosine ramps of ``ramp`` frames at both ends."""
    t = np.arange(n_frames, dtype=np.float64)
    rise = np.clip((t - start) / max(ramp, 1), 0.0, 1.0)
    fall = np.clip((start + length - t) / max(ramp, 1), 0.0, 1.0)
    w = np.minimum(rise, fall)
    return 0.5 - 0.5 * np.cos(np.pi * w)


def plan_conditions(
    rng: np.random.Generator,
    n_frames: int,
    hard: bool,
    overexposure: bool,
    low_light: bool,
    repetitive: bool,
    fraction: float,
) -> tuple[Conditions, list[tuple[str, int, int]]]:
    """Choose non-overlapping hard sections and build the per-frame conditions.

    Returns the conditions and the sections as (kind, first_frame, length) with kind in
    'overexposed' | 'low_light' | 'repetitive'. A sequence that is not ``hard`` is all normal.
    """
    gain = np.ones(n_frames)
    darkness = np.zeros(n_frames)
    rep = np.zeros(n_frames, dtype=bool)
    kinds = [k for k, on in (("overexposed", overexposure), ("low_light", low_light), ("repetitive", repetitive)) if on]
    sections: list[tuple[str, int, int]] = []
    length = int(round(fraction * n_frames))
    if hard and kinds and length >= 4:
        # Lay the sections out in random order in equal slots, each at a random place in its slot,
        # leaving the start of the sequence normal.
        order = rng.permutation(len(kinds))
        slot = n_frames // (len(kinds) + 1)
        for k, idx in enumerate(order):
            lo = slot * (k + 1)
            start = int(lo + rng.integers(0, max(slot - length, 1)))
            start = min(start, n_frames - length)
            sections.append((kinds[idx], start, length))
    for kind, start, n in sections:
        ramp = max(2, n // 4)
        env = ramp_envelope(n_frames, start, n, ramp)
        if kind == "overexposed":
            peak = rng.uniform(3.0, 6.0)
            gain *= np.exp(np.log(peak) * env)
        elif kind == "low_light":
            floor = rng.uniform(0.025, 0.07)
            gain *= np.exp(np.log(floor) * env)
            darkness = np.maximum(darkness, env)
        else:
            rep[start : start + n] = True
    return Conditions(gain=gain, darkness=darkness, repetitive=rep), sections
