"""Plots of a receding-horizon planning run: the corridor, every planned segment over its
sensing range, and the executed path (each plan's first knot interval)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import spline
from .planner import Corridor, PlanningProblem


def _save(fig, path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_plans(pp: PlanningProblem, corridor: Corridor, plans, path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s = np.linspace(0.0, pp.planner.sensing_range, 101)
    B = spline.derivatives(pp.knots, pp.planner.order, s, 2)
    fig, (ax, axk) = plt.subplots(2, 1, figsize=(10, 7), sharex=True,
                                  gridspec_kw={"height_ratios": [2, 1]})
    lo, hi = np.asarray(corridor.lower), np.asarray(corridor.upper)
    ax.plot(lo[:, 0], lo[:, 1], "k-", lw=2, label="corridor")
    ax.plot(hi[:, 0], hi[:, 1], "k-", lw=2)
    first = s <= pp.h + 1e-12
    for k, p in enumerate(plans):
        y = B[0] @ p.alpha
        ax.plot(p.x0 + s, y, color="tab:blue", lw=0.6, alpha=0.5,
                label="planned segments (5 m each)" if k == 0 else None)
        ax.plot(p.x0 + s[first], y[first], color="tab:red", lw=2,
                label="executed path (first metre of each plan)" if k == 0 else None)
        kappa = (B[2] @ p.alpha) / (1 + (B[1] @ p.alpha) ** 2) ** 1.5
        axk.plot(p.x0 + s[first], kappa[first], color="tab:red", lw=1.5)
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    axk.set_xlabel("x [m]")
    axk.set_ylabel("curvature [1/m]")
    axk.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_tracking(pp: PlanningProblem, corridor: Corridor, plans, run, path, title: str = "",
                  thrust_matrix=None) -> Path:
    """Figures 3.3 to 3.5 in one: the corridor, the executed path and the vehicle; the
    generalized forces; the thrusts u = B^+ tau (when the thrust matrix B is given)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = 3 if thrust_matrix is not None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(10, 3.2 * rows + 1))
    ax = axes[0]
    lo, hi = np.asarray(corridor.lower), np.asarray(corridor.upper)
    ax.plot(lo[:, 0], lo[:, 1], "k-", lw=2, label="corridor")
    ax.plot(hi[:, 0], hi[:, 1], "k-", lw=2)
    s = np.linspace(0.0, pp.h, 30)
    B = spline.derivatives(pp.knots, pp.planner.order, s, 0)[0]
    for k, p in enumerate(plans):
        ax.plot(p.x0 + s, B @ p.alpha, color="tab:red", lw=2,
                label="planned path" if k == 0 else None)
    ax.plot(run.x[:, 0], run.x[:, 1], color="tab:blue", lw=1.2, ls="--", label="vehicle (C)")
    ax.plot(run.x[0, 0], run.x[0, 1], "ko", ms=4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    names = ["Fu [N]", "Fv [N]", "Fr [N m]"]
    for j in range(run.u.shape[1]):
        axes[1].plot(run.t, run.u[:, j], lw=1.2, label=names[j] if j < 3 else f"u{j}")
    axes[1].set_ylabel("generalized force")
    axes[1].legend(loc="best", fontsize=8)
    axes[1].grid(True, alpha=0.3)
    if thrust_matrix is not None:
        Bm = np.asarray(thrust_matrix, dtype=float)
        thrusts = run.u @ np.linalg.pinv(Bm).T
        for j in range(thrusts.shape[1]):
            axes[2].plot(run.t, thrusts[:, j], lw=1.2, label=f"u{j + 1}")
        axes[2].set_ylabel("thrust [N] (B+ tau)")
        axes[2].legend(loc="best", fontsize=8)
        axes[2].grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)
