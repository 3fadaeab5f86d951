"""Closed-loop quality figures: tracking MSE (angles wrapped), deviations between runs."""

from __future__ import annotations

import numpy as np

from ..problem import Problem
from .closed_loop import Trajectory


def wrap_angle(e: np.ndarray) -> np.ndarray:
    """Map angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - e, 2.0 * np.pi)


def tracking_mse(problem: Problem, traj: Trajectory, until: float | None = None,
                 since: float | None = None) -> dict:
    """MSE over all samples from t = 0 (or from `since`, up to `until` seconds if given), per
    tracking error."""
    keep = np.ones(traj.t.size, dtype=bool)
    if until is not None:
        keep &= traj.t <= until + 1e-9
    if since is not None:
        keep &= traj.t >= since - 1e-9
    out = {}
    for label, ix, ir, angle in problem.tracking:
        e = traj.x[keep, ix] - traj.ref[keep, ir]
        if angle:
            e = wrap_angle(e)
        out[label] = float(np.mean(e * e))
    errors = output_errors(problem, traj)[keep]
    for k, (label, _) in enumerate(problem.output_errors):
        out[label] = float(np.mean(errors[:, k] ** 2))
    return out


def output_errors(problem: Problem, traj: Trajectory) -> np.ndarray:
    """The output errors at every sample (one column each), with the default parameters."""
    from ..derive import OcpFunctions
    f = OcpFunctions(problem).output_errors
    if f is None:
        return np.zeros((traj.t.size, 0))
    params = np.tile(problem.default_parameters()[:, None], traj.t.size)
    return np.array(f.map(traj.t.size)(traj.x.T, traj.ref.T, params)).T.reshape(
        traj.t.size, -1)


def max_rel_dev(a: np.ndarray, b: np.ndarray) -> float:
    """Largest over rows of ||a_k - b_k||_inf / ||b_k||_inf (normwise relative per sample)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    if a.shape != b.shape:
        return float("inf")
    if a.size == 0:
        return 0.0
    scale = np.max(np.abs(b), axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    dev = np.max(np.abs(a - b), axis=1) / scale
    return float(np.max(dev)) if dev.size else 0.0
