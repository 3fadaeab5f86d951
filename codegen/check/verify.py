"""C harness against the Python reference: closed loop, and step-by-step replay.

The replay feeds the C solver, at every sample, the Python run's measured state and its
solver state from the previous sample, so each step is compared from identical inputs and
chaotic amplification of rounding can neither hide nor fake a difference."""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .. import build, solvers
from ..paths import exclusive
from ..problem import Problem
from ..status import DIVERGED, NOT_INITIALIZED, STATUS_NAMES
from . import harness
from .closed_loop import RunSettings, SplitUpdate, Trajectory, simulate
from .metrics import max_rel_dev, tracking_mse

DEFAULT_TOLERANCE = 1e-8


def cache_dir() -> Path:
    """Where compiled harnesses and generated folders of verify/simulate are kept."""
    env = os.environ.get("NMPC_CODEGEN_BUILD_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nmpc-codegen"


def status_counts(status: np.ndarray) -> dict:
    counts = {"ok": int(np.sum(status == 0))}
    for bit, name in STATUS_NAMES.items():
        counts[name] = int(np.sum((status & bit) != 0))
    return counts


def run_summary(problem: Problem, traj: Trajectory) -> dict:
    """Figures of one run: tracking MSE, largest input magnitude, status counts, residual.
    `tracked`: the solver initialized and the residual monitor never fired."""
    diverged = bool(np.any((traj.status & DIVERGED) != 0))
    uninitialized = bool(np.any((traj.status & NOT_INITIALIZED) != 0))
    return {
        "tracked": not diverged and not uninitialized,
        "initialized": not uninitialized,
        "mse": tracking_mse(problem, traj),
        "max_abs_input": {name: float(np.max(np.abs(traj.u[:, j])))
                          for j, name in enumerate(problem.input_names)},
        "min_bound_distance": {
            inp.name: float(np.min(np.minimum(traj.u[:, j] - inp.lower, inp.upper - traj.u[:, j])))
            for j, inp in enumerate(problem.input_specs)},
        "max_residual": float(np.max(traj.residual)),
        "final_residual": float(traj.residual[-1]),
        "status_counts": status_counts(traj.status),
        "steps": int(traj.t.size - 1),
        **constraint_summary(problem, traj),
    }


def constraint_summary(problem: Problem, traj: Trajectory) -> dict:
    """max_constraint_violation (hard path and first-stage constraints over the closed loop,
    0 when satisfied), the same of the soft ones, and the samples at which every one holds;
    nothing without them."""
    if not problem.general_constraints:
        return {}
    from .oracle import sample_violations
    v = sample_violations(problem, traj)
    soft = sample_violations(problem, traj, soft=True)
    return {"max_constraint_violation": float(np.max(v)),
            "max_soft_violation": float(np.max(soft)),
            "violation_free_samples": int(np.sum((v == 0.0) & (soft == 0.0)))}


def generated_for(problem: Problem, scenario: str | None, preset: str | None,
                  root: Path, solver: str | None = None, single_precision: bool = False,
                  controller: str | None = None, **overrides) -> build.Generated:
    """Generate (into the cache) the folder that `problem` needs for `scenario`."""
    solver = solvers.family_for(problem, solver, controller).name
    sc = problem.scenario(scenario).name
    if controller is not None:
        overrides = {"controller": controller, **overrides}
    tag = "-".join([problem.name, solver, preset or "default", f"N{problem.N}",
                    problem.reference_mode, sc if problem.reference_mode == "compiled" else "any",
                    "f32" if single_precision else "f64"]
                   + [f"{k}{v}" for k, v in sorted(overrides.items())])
    out = root / "generated" / tag
    with exclusive(out):  # parallel workers of a study share the cache
        return build.generate(problem, out, solver=solver, preset=preset, scenario=sc,
                              single_precision=single_precision, **overrides)


def _work(root: Path, generated: build.Generated, settings: RunSettings) -> Path:
    """The folder of one run's files: one per generated folder and run settings (runs from
    other starts or plants never share files)."""
    digest = hashlib.sha256(json.dumps(settings.as_json(), sort_keys=True,
                                       default=str).encode()).hexdigest()[:10]
    work = root / "runs" / generated.path.name / f"{settings.scenario}-{digest}"
    work.mkdir(parents=True, exist_ok=True)
    return work


@contextmanager
def _harness(generated: build.Generated, settings: RunSettings, root: Path):
    """The compiled harness of `generated` and the work folder of this run, held exclusively
    for the block (parallel workers running the same case wait instead of mixing files)."""
    h = harness.build_harness(generated, root)
    work = _work(root, generated, settings)
    with exclusive(work):
        yield h, work


def run_c(generated: build.Generated, settings: RunSettings, root: Path) -> Trajectory:
    with _harness(generated, settings, root) as (h, work):
        return h.closed_loop(settings, work)


# verify's probe of a closed loop's own sensitivity: the start moved by this (relative, and
# absolute on zero entries), about a hundred roundings of double precision
SENSITIVITY_PROBE = 1e-14


def verify(problem: Problem, scenario: str | None = None, preset: str | None = None,
           duration: float | None = None, x0=None, tolerance: float = DEFAULT_TOLERANCE,
           root: Path | None = None, solver: str | None = None, progress=None,
           plant_overrides: dict | None = None, disturbance: dict | None = None,
           options: dict | None = None, oracle: str | None = None,
           split: bool = False) -> dict:
    """Run both implementations on one scenario; the report (see `passed`). `options`
    overrides solver settings of the preset. oracle="barrier"|"hard" adds the oracle's
    closed loop and the suboptimality of the C run against it. split: both closed loops
    through the split update (prepare, feedback; solver option split_update), compared in
    closed loop; the step-by-step replay, of the update alone, is not run (its deviations are
    None)."""
    root = Path(root or cache_dir())
    if split:
        options = {**(options or {}), "split_update": True}
    generated = generated_for(problem, scenario, preset, root, solver, **(options or {}))
    pr = generated.problem
    settings = RunSettings.from_scenario(pr, generated.scenario, duration, x0,
                                         plant_overrides=plant_overrides,
                                         disturbance=disturbance)
    def controller():
        return SplitUpdate(generated.controller()) if split else generated.controller()

    py = simulate(pr, controller(), settings, generated.ocp, progress=progress,
                  record_solution=not split)
    with _harness(generated, settings, root) as (h, work):
        c = h.closed_loop(settings, work, record_solution=oracle is not None, split=split)
        replayed = None if split else h.replay(settings, py.replay_trace(), work)
    n = generated.family.solution_size(pr, generated.options)
    step_dev = step_rate_dev = None
    if replayed is not None:
        step_dev = max_rel_dev(replayed[:, 3:3 + n], py.solution[:, :n])
        step_rate_dev = max_rel_dev(replayed[:, 3 + n:], py.solution[:, n:])
    state_dev = max_rel_dev(c.x, py.x)
    input_dev = max_rel_dev(c.u, py.u)
    c_summary, py_summary = run_summary(pr, c), run_summary(pr, py)
    closed_loop_checked = py_summary["tracked"]
    sensitivity = None
    if closed_loop_checked and not max(state_dev, input_dev) <= tolerance:
        # is the deviation the loop's own? the Python reference against itself from a start
        # moved by SENSITIVITY_PROBE (relative): a loop that amplifies that beyond the
        # tolerance amplifies rounding too, and only the replay can compare C and Python
        probe = RunSettings(**{**vars(settings), "x0": settings.x0 * (1.0 + SENSITIVITY_PROBE)
                               + SENSITIVITY_PROBE})
        moved = simulate(pr, controller(), probe, generated.ocp)
        sensitivity = max_rel_dev(moved.x, py.x)
        closed_loop_checked = not sensitivity > tolerance
    failures = []
    if step_dev is not None and not step_dev <= tolerance:
        failures.append(f"replay: U deviates by {step_dev:.3g} relative (> {tolerance:g})")
    if closed_loop_checked and not max(state_dev, input_dev) <= tolerance:
        failures.append(f"closed loop: states deviate by {state_dev:.3g}, inputs by "
                        f"{input_dev:.3g} relative (> {tolerance:g})")
    extra, runs = {}, {"C": c, "Python": py}
    extra.update(generated.family.run_checks(pr, generated.options, generated.ocp,
                                             generated.scenario, c))
    if oracle is not None:
        from .oracle import quality
        extra.update(quality(generated, settings, c, oracle, progress))
        runs["IPOPT"] = extra.pop("_oracle_run")
    if pr.planner is not None and settings.scenario in pr.planner.corridors:
        from ..planning.check import planning_checks
        planned, planning_failures = planning_checks(pr, settings.scenario, c, root, tolerance)
        extra.update(planned)
        failures += planning_failures
    return {
        "problem": pr.name, **generated.settings,
        "scenario": settings.scenario, "horizon": pr.N, "duration": settings.duration,
        "x0": [float(v) for v in settings.x0], "reference_mode": pr.reference_mode,
        "max_rel_step_dev": step_dev, "max_rel_step_rate_dev": step_rate_dev,
        "max_rel_state_dev": state_dev, "max_rel_input_dev": input_dev,
        "closed_loop_checked": closed_loop_checked, "closed_loop_sensitivity": sensitivity,
        "tolerance": tolerance,
        **c_summary, "python": py_summary,
        "passed": not failures, "failures": failures,
        "generated": str(generated.path), "c_csv": c.meta.get("csv"), **extra,
        "_runs": runs,
    }


def float_against_double(problem: Problem, scenario=None, preset=None, duration=None, x0=None,
                         root: Path | None = None, solver: str | None = None,
                         options: dict | None = None, plant_overrides: dict | None = None,
                         disturbance: dict | None = None, oracle: str | None = None) -> dict:
    """The float C closed loop next to the double C closed loop of the same scenario; with
    oracle="barrier"|"hard", the oracle's closed loop and the float run's quality against it."""
    root = Path(root or cache_dir())
    runs, summaries, gens = {}, {}, {}
    for label, single in (("double", False), ("float", True)):
        gens[label] = generated_for(problem, scenario, preset, root, solver,
                                    single_precision=single, **(options or {}))
        settings = RunSettings.from_scenario(gens[label].problem, gens[label].scenario,
                                             duration, x0, plant_overrides=plant_overrides,
                                             disturbance=disturbance)
        with _harness(gens[label], settings, root) as (h, work):
            runs[label] = h_run = h.closed_loop(settings, work,
                                                record_solution=oracle is not None and single)
        summaries[label] = run_summary(gens[label].problem, h_run)
    dev = np.max(np.abs(runs["float"].x - runs["double"].x), axis=0)
    failures = []
    if summaries["double"]["tracked"] and not summaries["float"]["tracked"]:
        failures.append("the float build loses track where the double build tracks")
    pr = gens["double"].problem
    extra, all_runs = {}, {"double C": runs["double"], "float C": runs["float"]}
    if oracle is not None:
        from .oracle import quality
        extra = quality(gens["float"], settings, runs["float"], oracle)
        all_runs["IPOPT"] = extra.pop("_oracle_run")
    options = gens["float"].options
    return {"problem": pr.name, "scenario": settings.scenario, "horizon": pr.N,
            **gens["double"].settings,
            "fd_step_float": getattr(options, "fd_step", None),
            "double": summaries["double"], "float": summaries["float"],
            "max_abs_state_dev": {n: float(v) for n, v in zip(pr.state_names, dev)},
            "passed": not failures, "failures": failures, **extra, "_runs": all_runs}
