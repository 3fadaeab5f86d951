"""The generated planner against its Python reference and against IPOPT, on a receding-
horizon run along a corridor: the folder's own C built as a shared library (CMake, -O2
-ffp-contract=off as the controllers' checks) and called through ctypes."""

from __future__ import annotations

import ctypes
import json
import statistics
import time
from pathlib import Path

import numpy as np

from ..build import folder_prefix, shared_library, workspace_bytes
from ..paths import exclusive
from ..status import names
from . import planner as planning
from .emit import generate_planner
from .planner import Corridor, PlanningProblem, ReferencePlanner


class CPlanner:
    """The generated planner of `folder`, its shared library built under `root`."""

    def __init__(self, folder: Path, root: Path):
        folder = Path(folder)
        p = folder_prefix(folder)
        lib = shared_library(folder, False, root)
        self.lib = ctypes.CDLL(str(lib))
        self.ws = ctypes.create_string_buffer(workspace_bytes(folder, lib.parent))
        dbl = ctypes.POINTER(ctypes.c_double)
        self._plan = getattr(self.lib, f"{p}_plan")
        self._plan.argtypes = [ctypes.c_void_p, dbl, dbl, dbl]
        self._plan.restype = ctypes.c_uint
        self._setup = getattr(self.lib, f"{p}_setup")
        self._setup.argtypes = [ctypes.c_void_p]
        self._path = getattr(self.lib, f"{p}_path")
        self._path.argtypes = [ctypes.c_void_p, ctypes.c_double, dbl]
        self._violation = getattr(self.lib, f"{p}_violation")
        self._violation.argtypes = [ctypes.c_void_p]
        self._violation.restype = ctypes.c_double
        self.n = json.loads((folder / "metadata.json").read_text())["interface"]["alpha"]
        self.seconds = []
        self.setup()

    @staticmethod
    def _ptr(a: np.ndarray):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def setup(self):
        self._setup(self.ws)

    def plan(self, lower, upper) -> tuple[np.ndarray, int]:
        lo = np.ascontiguousarray(lower, dtype=np.float64)
        hi = np.ascontiguousarray(upper, dtype=np.float64)
        out = np.zeros(self.n)
        t = time.perf_counter()
        status = int(self._plan(self.ws, self._ptr(lo), self._ptr(hi), self._ptr(out)))
        self.seconds.append(time.perf_counter() - t)
        return out, status

    def path(self, s: float) -> np.ndarray:
        y = np.zeros(3)
        self._path(self.ws, float(s), self._ptr(y))
        return y

    def violation(self) -> float:
        return float(self._violation(self.ws))


def verify_planner(pp: PlanningProblem, corridor: Corridor, root: Path,
                   x_start: float | None = None, oracle: bool = True,
                   python_plans: list | None = None) -> dict:
    """The receding-horizon run of the generated C and of the Python reference (or the
    reference's `python_plans` of the same run), plan by plan, and each plan against IPOPT on
    the same problem (started from the same initial guess, and from the plan itself: the
    better is the converged reference)."""
    root = Path(root)
    with exclusive(root / "generated" / pp.planner.name):  # parallel checks share the cache
        folder = generate_planner(pp, root / "generated" / pp.planner.name, force=True)
        c = CPlanner(folder, root)
    c_plans = planning.receding_horizon(pp, corridor, c.plan, x_start)
    py_plans = python_plans if python_plans is not None else planning.receding_horizon(
        pp, corridor, ReferencePlanner(pp).plan, x_start)
    dev = max(float(np.max(np.abs(a.alpha - b.alpha))) / max(1.0, float(np.max(np.abs(b.alpha))))
              for a, b in zip(c_plans, py_plans))
    s_check = np.linspace(0.0, pp.planner.sensing_range, 11)
    path_dev = max(float(np.max(np.abs(c.path(s) - pp.path(c_plans[-1].alpha, s))))
                   for s in s_check)
    out = {
        "planner": pp.planner.name, "plans": len(c_plans),
        "max_rel_step_dev": dev, "path_eval_dev": path_dev,
        "status_c": sorted({n for p in c_plans for n in names(p.status)}),
        "status_python": sorted({n for p in py_plans for n in names(p.status)}),
        "same_status": all(a.status == b.status for a, b in zip(c_plans, py_plans)),
        "max_sample_violation": max(p.violation for p in c_plans),
        "corridor_violation": planning.path_violation(pp, corridor, c_plans),
        "objective_total": float(sum(p.objective for p in c_plans)),
        "seconds_per_plan_c": {"median": statistics.median(c.seconds),
                               "p99": float(np.percentile(c.seconds, 99)),
                               "max": max(c.seconds)},
        "x0": [p.x0 for p in c_plans],
    }
    if oracle:
        gaps, better, previous = [], 0, None
        for p in c_plans:
            lower, upper = planning.sense(pp, corridor, p.x0)
            _, f_same, _ = planning.ipopt_plan(pp, lower, upper, previous)
            _, f_local, _ = planning.ipopt_plan(pp, lower, upper, previous, start=p.alpha)
            gaps.append(p.objective - min(f_local, f_same))
            better += p.objective <= f_same * (1 + 1e-6) + 1e-12
            previous = p.alpha
        out["optimality_gap"] = {"absolute_median": float(np.median(gaps)),
                                 "absolute_max": float(np.max(gaps)),
                                 "objective_max": max(p.objective for p in c_plans)}
        out["plans_at_or_below_ipopt_from_same_start"] = int(better)
    out["_plans"] = c_plans
    return out


def planning_checks(problem, scenario: str, run, root: Path, tolerance: float) -> tuple:
    """For a problem whose scenario is a planner's corridor (problem.planner): the generated
    planner against its Python reference along that corridor, the planned path's distance
    outside the corridor, and the vehicle's (the closed loop `run`); (metrics, failures)."""
    planner = problem.planner
    corridor = planner.corridor(scenario)
    pp, plans = planning.reference_plans(planner, scenario)
    r = verify_planner(pp, corridor, Path(root) / "planning", oracle=False, python_plans=plans)
    X, Y = run.x[:, 0], run.x[:, 1]
    a, b = corridor.span
    inside = (X >= a) & (X <= b)
    lo, hi = corridor.at(X[inside])
    vehicle = float(max(0.0, np.max(lo - Y[inside]), np.max(Y[inside] - hi))) \
        if np.any(inside) else 0.0
    metrics = {"corridor_violation": r["corridor_violation"],
               "vehicle_corridor_violation": vehicle,
               "planner": {k: r[k] for k in ("plans", "max_rel_step_dev", "status_c",
                                             "max_sample_violation", "seconds_per_plan_c")}}
    failures = []
    if not r["max_rel_step_dev"] <= tolerance:
        failures.append(f"planner: C deviates from Python by {r['max_rel_step_dev']:.3g} "
                        f"relative (> {tolerance:g})")
    if not r["same_status"]:
        failures.append("planner: C and Python statuses differ")
    if r["max_sample_violation"] > planning.VIOLATION_TOLERANCE:
        failures.append(f"planner: a plan leaves its constraints by "
                        f"{r['max_sample_violation']:.3g} at a sample")
    return metrics, failures

