"""Clamped B-splines on uniform knots (dissertation (3.3)): the basis and its derivatives
as constant matrices, so that S, S', S'', S''' at fixed points are linear maps of the
control parameters alpha.

Cox-de Boor recursion; the derivative of a spline of order k is a spline of order k - 1 on
the inner knots whose coefficients are differences of alpha (de Boor, A Practical Guide to
Splines, ch. X)."""

from __future__ import annotations

import numpy as np


def clamped_knots(breaks: np.ndarray, order: int) -> np.ndarray:
    """The knot vector: the breakpoints with the end ones repeated `order` times."""
    breaks = np.asarray(breaks, dtype=float)
    return np.concatenate([np.full(order - 1, breaks[0]), breaks,
                           np.full(order - 1, breaks[-1])])


def design(knots: np.ndarray, order: int, x: np.ndarray) -> np.ndarray:
    """B[j, i] = S_{i,order}(x_j): every basis function at every point (the right end belongs
    to the last interval, so the clamped basis sums to one on the closed interval)."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    t = knots
    n = len(t) - order
    last = np.max(np.nonzero(t < t[-1])[0])  # the last interval of positive length
    B = np.zeros((x.size, len(t) - 1))
    for j, xj in enumerate(x):
        if xj == t[-1]:
            B[j, last] = 1.0
        else:
            B[j, :] = (t[:-1] <= xj) & (xj < t[1:])
    for k in range(2, order + 1):
        nxt = np.zeros((x.size, len(t) - k))
        for i in range(len(t) - k):
            left = t[i + k - 1] - t[i]
            right = t[i + k] - t[i + 1]
            if left > 0:
                nxt[:, i] += (x - t[i]) / left * B[:, i]
            if right > 0:
                nxt[:, i] += (t[i + k] - x) / right * B[:, i + 1]
        B = nxt
    return B[:, :n]


def derivative_map(knots: np.ndarray, order: int) -> np.ndarray:
    """D with alpha' = D alpha: the coefficients of S' (order - 1, knots[1:-1])."""
    n = len(knots) - order
    D = np.zeros((n - 1, n))
    for i in range(n - 1):
        h = knots[i + order] - knots[i + 1]
        if h > 0:
            D[i, i], D[i, i + 1] = -(order - 1) / h, (order - 1) / h
    return D


def derivatives(knots: np.ndarray, order: int, x: np.ndarray, count: int) -> list[np.ndarray]:
    """[B_0, ..., B_count]: S^(d)(x_j) = (B_d @ alpha)[j]."""
    out, M, t, k = [], np.eye(len(knots) - order), knots, order
    for d in range(count + 1):
        out.append(design(t, k, x) @ M if k > 0 else np.zeros((np.size(x), M.shape[1])))
        if d < count:
            M = derivative_map(t, k) @ M
            t, k = t[1:-1], k - 1
    return out
