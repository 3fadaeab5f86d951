"""Vector kernels in the exact operation order of the generated C.

Elementwise NumPy operations are exact per element, so they match C loops bit for bit;
reductions are not (NumPy sums pairwise), so the sums here accumulate sequentially in
index order like the C loops `s = 0; for (i...) s += a[i] * b[i];`. np.add.accumulate is
sequential by definition (each partial sum depends on the previous one).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 6.283185307179586
PI = 3.141592653589793


def dot(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0:
        return 0.0
    return float(np.add.accumulate(a * b)[-1])


def norm(a: np.ndarray) -> float:
    return math.sqrt(dot(a, a))


def unwrap(raw: float, previous: float) -> float:
    """The angle equal to raw modulo 2 pi that is nearest to previous."""
    d = raw - previous
    d = d - TWO_PI * math.floor((d + PI) / TWO_PI)
    return previous + d


def unwrap_stages(P: np.ndarray, nref: int, angles: list[int], anchor: np.ndarray) -> None:
    """Unwrap angle components of stacked stage references in place: stage 0 against the
    anchor (the previous stage-0 values), stage i against stage i-1; update the anchor."""
    if not angles:
        return
    stages = P.size // nref
    for j in angles:
        prev = float(anchor[j])
        for i in range(stages):
            k = i * nref + j
            P[k] = unwrap(float(P[k]), prev)
            prev = float(P[k])
        anchor[j] = P[j]
