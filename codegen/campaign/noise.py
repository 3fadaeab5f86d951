"""The measurement offsets of a campaign loop in Python, the same numbers as the harness's
batch mode (harness/main.cpp SplitMix64 and parse_loop): splitmix64, Box-Muller with one
normal draw per state and sample, then the sensor events. The C closed loop of a campaign row
is checked against the Python closed loop with these offsets."""

from __future__ import annotations

import math

import numpy as np

_MASK = (1 << 64) - 1


class SplitMix64:
    def __init__(self, seed: int):
        self.s = seed & _MASK

    def next(self) -> int:
        self.s = (self.s + 0x9E3779B97F4A7C15) & _MASK
        z = self.s
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        return z ^ (z >> 31)

    def uniform(self) -> float:
        return math.ldexp(float(self.next() >> 11), -53)

    def normal(self) -> float:
        u1 = 1.0 - self.uniform()
        u2 = self.uniform()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(6.283185307179586 * u2)


def offsets(noise, seed: int, events, steps: int) -> np.ndarray | None:
    """Rows k = 0..steps of what the controller sees on top of the true state (None: none)."""
    nx = len(noise)
    if not any(noise) and not events:
        return None
    out = np.zeros((steps + 1, nx))
    if any(noise):
        rng = SplitMix64(seed)
        for k in range(steps + 1):
            for i in range(nx):
                out[k, i] = noise[i] * rng.normal()
    for first, length, kind, value in events:
        rows = slice(max(first, 0), min(first + length, steps + 1))
        out[rows] = np.nan if kind == 0 else out[rows] + value
    return out
