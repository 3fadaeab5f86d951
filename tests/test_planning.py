"""The path planner of dissertation chapter 3: spline basis, the generated C against its
Python reference over receding-horizon runs (two corridors, one the planner was not tuned
on), IPOPT on the same problems, bad input, and malformed declarations."""

from __future__ import annotations

import numpy as np
import pytest

from codegen.errors import ProblemError
from codegen.planning import spline
from codegen.planning.check import CPlanner, verify_planner
from codegen.planning.emit import generate_planner
from codegen.planning.planner import (Corridor, Planner, PlanningProblem, ReferencePlanner,
                                      load_planner, sense)
from codegen.status import BAD_ARGUMENT, NONFINITE_INPUT
from conftest import ROOT, cli, compilers

EXAMPLE = ROOT / "examples" / "falcon_planning.py"


@pytest.mark.fast
def test_clamped_basis_reproduces_cubics_and_their_derivatives():
    t = spline.clamped_knots(np.linspace(0.0, 5.0, 6), 4)
    x = np.linspace(0.0, 5.0, 37)
    B = spline.derivatives(t, 4, x, 3)
    assert np.allclose(B[0].sum(axis=1), 1.0, atol=1e-14)
    a = np.linalg.lstsq(B[0], x ** 3 - 2 * x + 1, rcond=None)[0]
    assert np.allclose(B[1] @ a, 3 * x ** 2 - 2, atol=1e-11)
    assert np.allclose(B[2] @ a, 6 * x, atol=1e-11)
    assert np.allclose(B[3] @ a, 6.0, atol=1e-10)


@pytest.mark.parametrize("corridor,oracle", [("bends", True), ("narrows", False)])
def test_generated_planner_matches_python_and_stays_in_the_corridor(tmp_path, corridor,
                                                                    oracle):
    planner = load_planner(EXAMPLE)
    pp = PlanningProblem(planner)
    r = verify_planner(pp, planner.corridor(corridor), tmp_path, oracle=oracle)
    assert r["plans"] >= 25
    assert r["max_rel_step_dev"] <= 1e-8
    assert r["path_eval_dev"] <= 1e-12
    assert r["same_status"] and r["status_c"] == ["ok"]
    assert r["max_sample_violation"] <= 1e-6
    # between the samples the spline may bulge a little; the corridor is metres wide
    assert r["corridor_violation"] <= 1e-2
    # every plan continues the previous one within the tolerance (value, slope, curvature)
    plans = r["_plans"]
    for before, after in zip(plans, plans[1:]):
        jump = pp.E @ after.alpha - pp.E_prev @ before.alpha
        assert np.max(np.abs(jump)) <= planner.tolerance + 1e-6
    if oracle:
        # the converged solve of each plan's problem lies at most this much below ours
        # (the objective of (3.5) reaches 1e-2 on these bends)
        assert r["optimality_gap"]["absolute_max"] <= 0.05


def test_generated_planner_refuses_bad_corridors_like_the_reference(tmp_path):
    pp = PlanningProblem(Planner(name="probe_planner", gn_iterations=2, qp_iterations=5))
    folder = generate_planner(pp, tmp_path / "gen")
    c = CPlanner(folder, tmp_path / "build")
    ref = ReferencePlanner(pp)
    lo, hi = -np.ones(pp.ns), np.ones(pp.ns)
    a0, s0 = c.plan(lo, hi)
    b0, t0 = ref.plan(lo, hi)
    assert s0 == t0 == 0 and np.max(np.abs(a0 - b0)) <= 1e-12
    swapped = hi.copy()
    swapped[3] = -2.0
    nan = hi.copy()
    nan[0] = np.nan
    for upper, flag in ((swapped, BAD_ARGUMENT), (nan, NONFINITE_INPUT)):
        _, s = c.plan(lo, upper)
        _, t = ref.plan(lo, upper)
        assert s == t == flag
    # nothing planned: the last plan is kept and evaluates as before
    assert np.allclose(c.path(0.5), pp.path(a0, 0.5), atol=1e-14)


def test_generated_planner_compiles_with_werror_on_every_compiler(tmp_path):
    import subprocess
    pp = PlanningProblem(Planner(name="werror_planner", order=5, multiplicity=5, knots=4, samples=2))
    folder = generate_planner(pp, tmp_path / "gen")
    for cc in compilers():
        for src in ("werror_planner.c", "werror_planner_functions.c"):
            subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2",
                            "-c", str(folder / src), "-o", str(tmp_path / f"{cc}.o")],
                           check=True, capture_output=True, text=True)


@pytest.mark.fast
@pytest.mark.parametrize("kwargs,message", [
    ({"multiplicity": 3}, "only clamped splines"),
    ({"order": 2}, "order = 2"),
    ({"knots": 1}, "knots = 1"),
    ({"sensing_range": -5.0}, "sensing_range"),
    ({"tolerance": float("nan")}, "tolerance"),
    ({"name": "1planner"}, "C identifier"),
    ({"fraction": 1.0}, "fraction"),
])
def test_malformed_planner_is_refused_with_its_name(kwargs, message):
    with pytest.raises(ProblemError, match=message):
        Planner(**kwargs)


@pytest.mark.fast
def test_malformed_corridors_are_refused():
    with pytest.raises(ProblemError, match="x of the vertices must increase"):
        Corridor(lower=[(0, 0), (0, 1)], upper=[(0, 2), (5, 2)])
    with pytest.raises(ProblemError, match="non-finite"):
        Corridor(lower=[(0, 0), (5, float("inf"))], upper=[(0, 2), (5, 2)])
    c = Corridor(lower=[(0, -1), (6, -1)], upper=[(0, 1), (6, 1)])
    pp = PlanningProblem(Planner())
    with pytest.raises(ProblemError, match=r"defined on \[0, 6\] only"):
        sense(pp, c, 2.0)
    with pytest.raises(ProblemError, match="no corridor 'river'"):
        Planner(corridors={"c": c}).corridor("river")


def test_plan_command_prints_the_contract_metrics(tmp_path):
    import json
    proc = cli("plan", EXAMPLE, "--corridor", "narrows", "--json", "--plot",
               tmp_path / "p.png", build_root=tmp_path)
    out = json.loads(proc.stdout)
    for key in ("max_rel_step_dev", "corridor_violation", "optimality_gap",
                "seconds_per_plan_c"):
        assert key in out
    assert (tmp_path / "p.png").stat().st_size > 10_000
    bad = cli("plan", ROOT / "examples" / "cartpole.py", build_root=tmp_path, check=False)
    assert bad.returncode != 0 and "define `planner = Planner(...)`" in bad.stderr


def test_verify_tracks_the_planned_path_with_the_planner_in_the_c_loop(tmp_path):
    """The contract of `verify` on a planning scenario, from a start nobody tuned for, in the
    corridor the planner was not tuned on: the harness plans in C on its own cadence and
    tracks; the Python closed loop (plans precomputed by the reference) agrees to 1e-8."""
    import json
    proc = cli("verify", EXAMPLE, "--scenario", "narrows", "--x0", "0,-0.3,0.4,0.2,0,0",
               "--json", build_root=tmp_path)
    out = json.loads(proc.stdout)
    assert out["passed"], out["failures"]
    assert out["max_rel_step_dev"] <= 1e-8 and out["max_rel_state_dev"] <= 1e-8
    assert out["corridor_violation"] <= 1e-2
    assert out["planner"]["max_rel_step_dev"] <= 1e-8
    assert out["planner"]["status_c"] == ["ok"]
    # tracked: the error is a 0.3 m start offset that decays; MSE over the whole run
    assert out["mse"]["Y"] < 5e-3 and out["mse"]["X"] < 1e-3
    assert out["status_counts"]["ok"] == out["steps"] + 1


def test_planned_reference_replaces_the_compiled_one_in_the_harness():
    from codegen.planning.harness import reference_files
    from codegen.problem import load_problem
    problem = load_problem(EXAMPLE)
    files = reference_files(problem, "bends")
    assert "falcon_planner.c" in files and "falcon_planning_planned_reference.c" in files
    assert "falcon_planning_scenario_reference(" in files["falcon_planning_planned_reference.c"]
    # the recipe's CasADi function and the scenario's reference agree where a plan holds
    import casadi as ca
    from codegen.planning.harness import augmentation
    from codegen.planning.planner import reference_plans
    pp, plans = reference_plans(problem.planner, "bends")
    aug = augmentation(problem)
    fn = ca.Function("ref", *[[t := ca.SX.sym("t")],
                              [ca.vertcat(*problem.scenario("bends").reference(t))]])
    for t in (3.0, 21.7, 40.05):
        x = plans[0].x0 + problem.planner.speed * t
        k = int((x - plans[0].x0) // pp.h)
        s = x - plans[k].x0
        c = pp.poly[0] @ plans[k].alpha
        y = [sum(c[i] * np.prod([i - m for m in range(d)]) * s ** (i - d)
                 for i in range(d, 4)) for d in range(5)]
        p, _ = aug(y, x)
        assert np.allclose(np.array(p).ravel(), np.array(fn(t)).ravel(), rtol=1e-12,
                           atol=1e-12)
