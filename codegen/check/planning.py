"""Tracking a planned path (dissertation chapter 3, Problem 3): the generated controller in
the C harness with the generated planner in the loop (codegen.planning.harness), and what
the chapter's figures show: the tracking error after the transient, the vehicle against the
corridor, the time per step."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..planning.planner import executed_path, reference_plans
from .closed_loop import RunSettings
from .metrics import tracking_mse
from .verify import _harness, generated_for

TRANSIENT = 10.0  # s: the initial error is gone by then in the chapter's figure 3.3


def track(problem, scenario: str, root: Path, preset: str | None = None) -> tuple[dict, object]:
    """The C closed loop of a planning scenario: (metrics, trajectory)."""
    import casadi as ca
    generated = generated_for(problem, scenario, preset, Path(root))
    settings = RunSettings.from_scenario(problem, problem.scenario(scenario))
    with _harness(generated, settings, Path(root)) as (h, work):
        run = h.closed_loop(settings, work)
        ns = h.timing(settings, work, repeat=1)
    pp, plans = reference_plans(problem.planner, scenario)
    x = ca.SX.sym("x")
    y = executed_path(pp, plans, x)
    path = ca.Function("path", [x], [y, ca.jacobian(y, x)])
    X, Y = run.x[:, 0], run.x[:, 1]
    S, dS = (np.array(v).ravel() for v in path(ca.DM(X).T))
    distance = np.abs(Y - S) / np.sqrt(1.0 + dS ** 2)
    late = run.t >= TRANSIENT
    corridor = problem.planner.corridor(scenario)
    a, b = corridor.span
    inside = (X >= a) & (X <= b)
    lo, hi = corridor.at(X[inside])
    metrics = {
        "preset": generated.settings.get("preset", "default"),
        "mse": {k: float(v) for k, v in tracking_mse(problem, run).items()},
        "transient_s": TRANSIENT,
        "max_path_error_after_transient": float(np.max(distance[late])) if np.any(late)
        else float("nan"),
        "vehicle_corridor_violation": float(max(0.0, np.max(lo - Y[inside]),
                                                np.max(Y[inside] - hi))),
        "seconds_per_update_c": {"median": float(np.median(ns)) * 1e-9,
                                 "p99": float(np.percentile(ns, 99)) * 1e-9},
        "status_ok_samples": int(np.sum(run.status == 0)), "samples": len(run.t),
    }
    return metrics, run
