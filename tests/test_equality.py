"""Hard equality constraints: kept by the Riccati sweep of the gauss-newton step (its stage
equations), against IPOPT on the same OCP, C against Python, and the refusals."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from codegen import Problem, Scenario
from codegen.build import generate
from codegen.check.oracle import OracleNLP
from codegen.check.verify import verify
from codegen.derive import OcpFunctions
from codegen.errors import ProblemError
from codegen.problem import load_problem
from codegen.solvers import get as solver_family

from conftest import EXAMPLES, compilers
from test_problem_matrix import _compile


def linear_cart(kind: str, bounded: bool = False, horizon: int = 6,
                target: float = 1.0) -> Problem:
    """A linear cart with two forces, a quadratic cost and one hard equality: "mixed" (the
    forces' difference tied to the speed: rows in the state and the inputs), "state" (the
    speed held at 0.2 times the reference, kept from x_1 on), "first" (that and a mixed row
    on stage 0 only), "terminal" (the speed at x_N, and the mixed row), "dock" (at x_N the
    position on the reference, relative degree two: kept on stage N-2, and the speed zero),
    "hold" (the position at half the reference on every stage, relative degree two: kept from
    x_2 on, each row two stages ahead) or none ("free"). Linear-quadratic with linear rows, so one Newton step of the Riccati sweep
    is the exact optimum."""
    ocp = Problem(f"eq_{kind}", sample_time=0.1, horizon=horizon)
    x, v = ocp.states(["x", "v"])
    lo, hi = (-3.0, 3.0) if bounded else (-np.inf, np.inf)
    a, b = ocp.inputs(["a", "b"], lo, hi)
    (xd,) = ocp.references(["xd"])
    ocp.set_dynamics([v, a + 0.5 * b - 0.2 * v])
    ocp.set_stage_cost(10 * (x - xd) ** 2 + v ** 2 + 0.1 * a ** 2 + 0.3 * b ** 2)
    ocp.set_terminal_cost(20 * (x - xd) ** 2)
    ocp.tracking_error("x", "x", "xd")
    if kind == "mixed":
        ocp.constrain(a - b + 0.3 * v, 0.0, 0.0, name="tie", barrier=1.0)
    elif kind == "state":  # with a reference: the next stage's
        ocp.constrain(v - 0.2 * xd, 0.0, 0.0, name="cruise", barrier=1.0)
    elif kind == "terminal":  # the speed at the end of the horizon, and a mixed row
        ocp.constrain(v, 0.3, 0.3, name="arrive", stage="terminal", barrier=1.0)
        ocp.constrain(a - b + 0.3 * v, 0.0, 0.0, name="tie", barrier=1.0)
    elif kind == "hold":  # the position at half the reference, degree two: from x_2 on
        ocp.constrain(x - 0.5 * xd, 0.0, 0.0, name="hold", barrier=1.0)
    elif kind == "dock":  # stop on the reference: rows on stages N-2 and N-1
        ocp.constrain(x - xd, 0.0, 0.0, name="dock", stage="terminal", barrier=1.0)
        ocp.constrain(v, 0.0, 0.0, name="stop", stage="terminal", barrier=1.0)
    elif kind == "first":  # the state row on every stage and a mixed one on stage 0
        ocp.constrain(v, 0.2, 0.2, name="cruise", barrier=1.0)
        ocp.constrain(a - 2 * b + x, 0.5, 0.5, name="kick", stage="first", barrier=1.0)
    ocp.solver_options["residual_bound"] = 0.0
    ocp.add_scenario(Scenario("step", lambda t: [target], [0.0, 0.0], 3.0))
    return ocp


@pytest.mark.fast
@pytest.mark.parametrize("kind,horizon", [("mixed", 6), ("state", 6), ("first", 6),
                                          ("terminal", 6), ("terminal", 1), ("dock", 6),
                                          ("dock", 2), ("hold", 6), ("hold", 2)])
def test_riccati_step_is_the_equality_constrained_optimum(kind, horizon):
    """The init's Newton steps of an LQ problem land on IPOPT's optimum of the same OCP with
    the equality as a constraint, and the plan keeps the equality on every stage."""
    pr = linear_cart(kind, horizon=horizon)
    ocp = OcpFunctions(pr)
    fam = solver_family("cgmres")
    ctl = fam.controller(pr, fam.options_for(pr), ocp, pr.scenario("step"))
    x0 = np.array([0.0, 0.05])
    ctl.init(0.0, x0)
    P = np.array(ctl.P_prev)
    oracle = OracleNLP(pr, ocp).solve(x0, P, ctl.dtau_prev, pr.default_parameters(),
                                      pr.default_weights(), np.zeros(pr.N * pr.nu))
    assert oracle.success
    assert np.max(np.abs(ctl.U - oracle.U)) < 1e-7
    X = np.array(ocp.predicted_states(ctl.U, x0, P, ctl.dtau_prev, [])).reshape(-1, 2)
    U = ctl.U.reshape(-1, 2)
    if kind == "mixed":
        rows = U[:, 0] - U[:, 1] + 0.3 * X[:-1, 1]
    elif kind == "terminal":
        rows = np.append(U[:, 0] - U[:, 1] + 0.3 * X[:-1, 1], X[-1, 1] - 0.3)
    elif kind == "dock":
        rows = np.array([X[-1, 0] - P[-1], X[-1, 1]])
    elif kind == "hold":
        rows = X[2:, 0] - 0.5 * P[2:]  # from x_2 on
    else:
        rows = X[1:, 1] - 0.2  # from x_1 on
    if kind == "first":
        rows = np.append(rows, U[0, 0] - 2 * U[0, 1] + X[0, 0] - 0.5)
    assert np.max(np.abs(rows)) < 1e-10
    hard, _ = ocp.violation(ctl.U, x0, P, ctl.dtau_prev, [], [])
    assert float(hard) < 1e-10


@pytest.mark.parametrize("name,scenario", [("falcon_no_sway", "circle"),
                                           ("falcon_bow_thruster", "eight"),
                                           ("falcon_terminal_position", "sine")])
def test_falcon_equalities_track_like_the_exact_nmpc(build_root, name, scenario):
    """C against Python in closed loop; the MSE within 1.25x of IPOPT's with the equality as
    a constraint; the equality's closed-loop violation the oracle's (for the sway equality,
    the plant's motion between samples, which the Euler prediction does not see), while the
    solver's own predictions meet it to the last Newton step's residue (the terminal position:
    on the predictions only)."""
    pr = load_problem(EXAMPLES / f"{name}.py")
    report = verify(pr, scenario=scenario, root=build_root, oracle="barrier", duration=15.0)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8
    for out in ("X", "Y"):
        assert report["mse"][out] <= 1.25 * report["oracle_mse"][out]
    viol, oracle_viol = report["max_constraint_violation"], report["oracle_max_constraint_violation"]
    predicted = report["predicted_violation"]  # on the solver's own predictions
    if name == "falcon_bow_thruster":  # on the inputs: exact
        assert viol < 1e-9 and predicted["max"] < 1e-9
    elif name == "falcon_terminal_position":  # at x_N of each plan (no sample is an x_N)
        assert viol == 0.0 and oracle_viol == 0.0
        assert predicted["median"] < 1e-9 and predicted["max"] < 1e-5
    else:
        assert viol == pytest.approx(oracle_viol, rel=0.05)
        assert 1e-4 < viol < 1e-2
        assert predicted["median"] < 1e-9 and predicted["max"] < 1e-4


def test_falcon_lane_of_relative_degree_two_tracks_like_the_exact_nmpc(build_root):
    """examples/falcon_lane.py: the Falcon held on the reference's Y on every stage (a
    position: relative degree two, each row two stages ahead, from x_2 on), a problem nobody
    tuned for, from a start on the lane: C against Python, MSE within 1.25x of IPOPT's with
    the equality as a constraint, the closed loop missing it by what the plant does between
    samples (as the exact NMPC), the predictions meeting it. (From the dissertation's starts,
    off the lane with the lane moving away at 0.5 m/s, the OCP is infeasible for the first
    samples: docs/constraints.md.)"""
    pr = load_problem(EXAMPLES / "falcon_lane.py")
    report = verify(pr, scenario="sine-on-lane", duration=15.0, root=build_root,
                    oracle="barrier")
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8
    assert report["status_counts"]["diverged"] == 0 and report["status_counts"]["recovered"] == 0
    for out in ("X", "Y"):
        assert report["mse"][out] <= 1.25 * report["oracle_mse"][out]
    viol, oracle_viol = report["max_constraint_violation"], report["oracle_max_constraint_violation"]
    assert viol == pytest.approx(oracle_viol, rel=0.05) and viol < 1e-2
    assert report["predicted_violation"]["median"] < 1e-9
    assert report["predicted_violation"]["max"] < 1e-5


@pytest.mark.fast
def test_safeguard_shortens_a_coupled_stage_as_one():
    """A step that crosses an input's limit on a stage whose inputs a hard equality couples is
    shortened as a whole (the bow thruster's Fr = 0.3 Fv survives, and the stage's step keeps
    its direction), where an uncoupled vehicle clips the input alone."""
    fam = solver_family("cgmres")
    for name, coupled in (("falcon_bow_thruster", True), ("falcon_cgmres", False)):
        pr = load_problem(EXAMPLES / f"{name}.py")
        ctl = fam.controller(pr, fam.options_for(pr), OcpFunctions(pr), pr.scenario("circle"))
        assert ctl.coupled_stages == (pr.N if coupled else 0)
        U = np.tile([100.0, 400.0, 120.0], pr.N)
        step = np.tile([50.0, 300.0, 90.0], pr.N)  # Fv would reach 700 N, past its 500
        out, clipped = ctl._safeguard(U, U + step)
        assert clipped
        Uv, dv = out.reshape(-1, 3), (out - U).reshape(-1, 3)
        assert np.all(Uv[:, 1] < 500.0)
        if coupled:
            assert np.max(np.abs(Uv[:, 2] - 0.3 * Uv[:, 1])) < 1e-12
            assert np.allclose(dv / dv[:, [0]], [1.0, 6.0, 1.8])  # the step's direction
        else:
            assert np.all(Uv[:, 0] == 150.0)  # the others move their whole step


def test_clipped_steps_keep_the_bow_thrusters_coupling_c_agrees_with_python(build_root):
    """The bow thruster's circle under gauss-newton-chord, whose steps reach the forces'
    bounds in its first second: C against Python, and the applied forces keep Fr = 0.3 Fv
    on every sample, the clipped ones included."""
    pr = load_problem(EXAMPLES / "falcon_bow_thruster.py")
    report = verify(pr, scenario="circle", preset="gauss-newton-chord", root=build_root,
                    duration=2.0)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8
    assert report["status_counts"]["barrier_clipped"] > 0
    assert report["max_constraint_violation"] < 1e-9


@pytest.mark.fast
def test_fallback_law_keeps_the_hard_input_equalities():
    """The fallback law's output, projected onto stage 0's hard equalities on the inputs: the
    bow thruster's coupling Fr = 0.3 Fv holds at any state while the law stands in (the
    law itself does not know it), and the surge force, in no row, stays the law's."""
    bow = load_problem(EXAMPLES / "falcon_bow_thruster.py")
    plain = load_problem(EXAMPLES / "falcon_cgmres.py")
    projected, law = OcpFunctions(bow).fallback, OcpFunctions(plain).fallback
    rng = np.random.default_rng(3)
    raw = []
    for _ in range(20):
        x, p = rng.uniform(-2.0, 2.0, 6), rng.uniform(-2.0, 2.0, 6)
        pdot = rng.uniform(-1.0, 1.0, 6)
        u = np.array(projected(x, p, pdot, bow.default_parameters())).ravel()
        v = np.array(law(x, p, pdot, plain.default_parameters())).ravel()
        assert abs(u[2] - 0.3 * u[1]) <= 1e-12 * max(1.0, np.max(np.abs(u)))
        assert u[0] == v[0]  # the surge force is not in the row
        raw.append(abs(v[2] - 0.3 * v[1]))
    assert max(raw) > 1.0  # the law alone breaks the coupling


@pytest.mark.parametrize("kind,preset", [("mixed", None), ("terminal", None),
                                         ("terminal", "gauss-newton-chord"),
                                         ("hold", "gauss-newton-chord")])
def test_hard_equality_compiles_warning_free(tmp_path, kind, preset):
    gen = generate(linear_cart(kind, bounded=True), tmp_path / "gen", solver="cgmres",
                   preset=preset)
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], [f"-DEQ_{kind.upper()}_SINGLE_PRECISION"])


@pytest.mark.parametrize("kind,horizon,bounded", [("terminal", 6, True), ("terminal", 1, True),
                                                  ("dock", 6, True), ("dock", 2, False),
                                                  ("hold", 6, False)])
def test_terminal_equality_c_agrees_with_python(build_root, kind, horizon, bounded):
    """Stage N-1's own Riccati function (stage 0's at N = 1), stage N-2's for the terminal
    position of relative degree two, and the path position's rows two stages ahead (stage
    N-1 without them), in the C: replay and closed loop against the Python reference (the
    dock within reach of the bounded forces, 0.2 m in 0.6 s)."""
    report = verify(linear_cart(kind, bounded=bounded, horizon=horizon, target=0.2),
                    root=build_root)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8
    assert report["closed_loop_checked"]


def test_init_sweep_of_its_own_curvature_keeps_the_stages_rows(build_root):
    """init_hessian: the init's Riccati sweep is a second set of stage functions, each stage
    of riccati_stages with its own (the dock's rows two stages ahead): C against Python in
    replay and closed loop, the equality held."""
    pr = linear_cart("dock", bounded=True, horizon=6, target=0.2)
    pr.solver_options.update(hessian="gauss_newton", init_hessian="exact")
    report = verify(pr, root=build_root)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8 and report["closed_loop_checked"]
    gen = generate(pr, build_root / "init-sweep", solver="cgmres", force=True)
    model = (gen.path / f"{pr.name}_model.h").read_text()
    own = OcpFunctions(pr).riccati_stages.values()
    assert own and all(f"{pr.name}_init_riccati_backward_{s}(" in model for s in own)


def _cart_with(expr_of, lower=0.0, upper=0.0, extra=False, horizon=6, **kwargs):
    pr = linear_cart("free", horizon=horizon)
    if extra:  # two rows on every stage already
        pr.constrain(ca.vertcat(pr.u_sym[0] - pr.u_sym[1], pr.u_sym[0] + pr.x_sym[1]), 0.0, 0.0,
                     name="two")
    pr.constrain(expr_of(pr), lower, upper, name="bad", **kwargs)
    return pr


@pytest.mark.parametrize("expr_of,kwargs,message", [
    (lambda pr: pr.x_sym[0] - 1.0, {"horizon": 1}, "relative degree above N = 1"),
    (lambda pr: pr.x_sym[0], {"stage": "terminal", "horizon": 1}, "relative degree above N = 1"),
    (lambda pr: pr.x_sym[0], {"stage": "terminal", "extra": True},
     "3 rows on stage N - 2, more than the 2 inputs"),
    (lambda pr: pr.x_sym[1] + pr.x_sym[0], {"stage": "terminal", "extra": True},
     "3 rows on the last stage, more than the 2 inputs"),
    (lambda pr: ca.vertcat(pr.u_sym[0], pr.u_sym[0] + pr.x_sym[1], pr.u_sym[1]), {},
     "3 rows on every stage, more than the 2 inputs"),
    (lambda pr: ca.vertcat(pr.u_sym[0] + pr.x_sym[1], 2 * pr.u_sym[0]), {},
     "not independent in the inputs"),
])
def test_malformed_hard_equalities_are_refused_by_name(expr_of, kwargs, message):
    with pytest.raises(ProblemError, match=f"'bad'.*{message}"):
        generate(_cart_with(expr_of, **kwargs), "/tmp/never-written", solver="cgmres")


def test_mixed_equality_and_inequality_entries_are_refused():
    pr = _cart_with(lambda pr: ca.vertcat(pr.u_sym[0] - pr.u_sym[1], pr.x_sym[1]),
                    [0.0, -1.0], [0.0, 1.0])
    with pytest.raises(ProblemError, match="'bad'.*equality and inequality entries"):
        generate(pr, "/tmp/never-written", solver="cgmres")


@pytest.mark.parametrize("preset", ["robust", "dissertation"])
def test_steps_without_the_constrained_sweep_refuse_hard_equalities(preset):
    with pytest.raises(ProblemError, match="'tie'.*Riccati sweep.*soft with a weight"):
        generate(linear_cart("mixed"), "/tmp/never-written", solver="cgmres", preset=preset)


@pytest.mark.fast
@pytest.mark.parametrize("kind,horizon", [("mixed", 6), ("first", 6), ("terminal", 6),
                                          ("terminal", 1), ("dock", 6), ("dock", 2),
                                          ("hold", 6)])
def test_chord_vector_step_is_the_full_steps_vector_part(kind, horizon):
    """riccati_backward_vector (the chord steps') with the factors a full backward step
    returns, its right-hand side and the rows' values at the same point gives that step's
    p and k (the rows' multipliers eliminated the same way), on every stage function: the
    shared one and each stage's own (own rows, the first stage's terms)."""
    pr = linear_cart(kind, bounded=True, horizon=horizon)
    ocp = OcpFunctions(pr)
    rng = np.random.default_rng(7)
    vectors = {None: ocp.riccati_backward_vector, **ocp.riccati_backward_vector_own}
    fulls = {None: ocp.riccati_backward("exact", True),
             **ocp.riccati_backward_own("exact", True)}
    assert set(vectors) == set(fulls)
    for stage, full in fulls.items():
        args = {name: rng.uniform(-1.0, 1.0, full.numel_in(name)) for name in full.name_in()}
        args["Sigma"] = rng.uniform(0.5, 1.0, pr.nu)
        args["P_next"] = np.array(ocp.terminal_hessian("gauss_newton")(
            args["x"], args["p"], [], [], 0.1)).ravel()  # a positive semidefinite P
        args["dtau"] = np.array([0.1])
        out = full.call(args)
        assert out["EF"].numel() == ocp.equality_factor_size(stage)
        vec = vectors[stage].call({**{k: v for k, v in args.items()
                                      if k in vectors[stage].name_in()},
                                   "K": out["K"], "LD": out["LD"], "EF": out["EF"]})
        assert np.allclose(np.array(vec["pv"]), np.array(out["pv"]), rtol=1e-10, atol=1e-12)
        assert np.allclose(np.array(vec["k"]), np.array(out["k"]), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind,horizon,bounded", [("mixed", 6, True), ("terminal", 6, True),
                                                  ("dock", 6, True), ("hold", 6, False)])
def test_chord_steps_keep_hard_equalities_c_agrees_with_python(build_root, kind, horizon,
                                                               bounded):
    """gauss-newton-chord with hard equalities: the chord steps' vector sweep with each
    stage's rows (own stages, rows two stages ahead) in the C, replay and closed loop
    against the Python reference."""
    report = verify(linear_cart(kind, bounded=bounded, horizon=horizon, target=0.2),
                    preset="gauss-newton-chord", root=build_root)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8
    assert report["closed_loop_checked"]


def test_chord_steps_hold_the_falcon_lane_like_the_exact_nmpc(build_root):
    """examples/falcon_lane.py under gauss-newton-chord (the Newton steps after the first are
    chord steps on its factors, the rows' values new): C against Python, MSE within 1.25x of
    IPOPT's, the lane on the solver's predictions to the chord steps' residue."""
    pr = load_problem(EXAMPLES / "falcon_lane.py")
    report = verify(pr, scenario="sine-on-lane", preset="gauss-newton-chord",
                    root=build_root, oracle="barrier", duration=15.0)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8
    assert report["status_counts"]["diverged"] == 0
    for out in ("X", "Y"):
        assert report["mse"][out] <= 1.25 * report["oracle_mse"][out]
    assert report["predicted_violation"]["median"] < 1e-6
    assert report["predicted_violation"]["max"] < 1e-4


@pytest.mark.fast
def test_tune_searches_only_steps_that_keep_hard_equalities():
    pr = linear_cart("mixed", bounded=True)
    fam = solver_family("cgmres")
    candidates = fam.tune_candidates(pr)
    assert candidates and all(preset == "gauss-newton" for preset, o in candidates)
    assert any(o.get("reuse_factorization") for _, o in candidates)  # the chord steps too
    for preset, o in candidates:  # each one builds
        fam.options_for(pr, preset, **o)
