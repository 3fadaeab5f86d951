"""General constraints (path, first-stage, terminal; hard and soft; soft equalities): the
terms they add to the OCP, the generated C of every C/GMRES preset compiled with -Werror and
run against the Python reference, the constraints held where they bind, SOFT_ACTIVE and the
reported violation identical in C and Python, the oracle's exact mode, the errors."""

from __future__ import annotations

import math
import subprocess

import casadi as ca
import numpy as np
import pytest

from codegen import Problem, Scenario
from codegen.build import generate
from codegen.check.closed_loop import RunSettings, simulate
from codegen.check.oracle import OracleNLP, sample_violations
from codegen.check.verify import generated_for, verify
from codegen.derive import OcpFunctions
from codegen.derive.constraints import (RELAX, relaxed_log, stage_curvature, stage_indices,
                                        stage_term, term)
from codegen.errors import ProblemError
from codegen.solvers import get as solver_family
from codegen.status import CONSTRAINT_RELAXED, DIVERGED, RECOVERED, SOFT_ACTIVE

from conftest import compilers
from test_problem_matrix import _compile

SPEED_LIMIT = 0.25


def cart(name="c_cart", speed=SPEED_LIMIT, soft_floor=True, first=True, terminal=True,
         equality=False) -> Problem:
    """A cart (position, speed; force input) tracking a sine whose speed peaks at 0.4, with a
    hard speed limit that binds, a first-stage limit on the commanded force's effect, a
    terminal set, and a soft floor on the position that the reference goes below."""
    ocp = Problem(name, sample_time=0.1, horizon=8)
    x, v = ocp.states(["x", "v"], scale=[0.5, 0.2])
    a = ocp.input("a", -2.0, 2.0)
    xd, vd = ocp.references(["xd", "vd"])
    ocp.set_dynamics([v, a - 0.2 * v])
    ocp.set_stage_cost(10 * (x - xd) ** 2 + (v - vd) ** 2 + 0.05 * a ** 2)
    ocp.set_terminal_cost(20 * (x - xd) ** 2 + (v - vd) ** 2)
    ocp.tracking_error("x", "x", "xd")
    ocp.constrain(v, -speed, speed, name="speed_limit", scale=0.1)
    if first:
        ocp.constrain(v + 0.1 * a, upper=0.35, name="first_push", stage="first", scale=0.1)
    if terminal:
        ocp.constrain(x - xd, -0.3, 0.3, name="terminal_set", stage="terminal", scale=0.1)
    if soft_floor:
        ocp.constrain(x, lower=-0.2, name="floor", soft=200.0)
    if equality:
        ocp.constrain(v - vd, 0.0, 0.0, name="match_speed", soft=5.0)
    ocp.add_scenario(Scenario("sine", lambda t: [0.4 * ca.sin(t), 0.4 * ca.cos(t)],
                              [0.0, 0.0], 8.0))
    return ocp


def test_relaxed_barrier_is_twice_differentiable_at_its_switch():
    z = ca.SX.sym("z")
    b = relaxed_log(z)
    f = ca.Function("f", [z], [b, ca.gradient(b, z), ca.hessian(b, z)[0]])
    below = [float(v) for v in f(RELAX * (1 - 1e-9))]
    above = [float(v) for v in f(RELAX * (1 + 1e-9))]
    assert np.allclose(below, above, rtol=1e-6)
    assert above[1] == pytest.approx(-1 / RELAX, rel=1e-6)
    assert all(math.isfinite(float(v)) for v in f(-10.0))  # finite outside the set too


@pytest.mark.fast
def test_constraint_curvature_is_the_penaltys_along_the_constraint_gradient():
    """The Riccati step takes a constraint term phi(g) by phi''(g) grad g grad g': the term's
    own Hessian where g is linear, positive semidefinite where the term's Hessian is not
    (a keep-out circle: phi' < 0 times the circle's curvature)."""
    ocp = Problem("curv", sample_time=0.1, horizon=4)
    X, Y = ocp.states(["X", "Y"])
    vx, vy = ocp.inputs(["vx", "vy"], -1.0, 1.0)
    ocp.set_dynamics([vx, vy])
    ocp.set_stage_cost(X ** 2 + Y ** 2 + vx ** 2 + vy ** 2)
    ocp.constrain(X + 2 * vx, upper=0.5, name="line", scale=0.1)
    ocp.constrain((X - 1) ** 2 + Y ** 2, lower=0.04, name="circle", scale=0.05, barrier=0.1)
    v = ca.vertcat(X, Y, vx, vy)
    curvature = ca.Function("c", [v], [stage_curvature(ocp, "path", v)])
    hessian = ca.Function("h", [v], [ca.hessian(stage_term(ocp, "path"), v)[0]])
    line = next(c for c in ocp.general_constraints if c.name == "line")
    line_only = ca.Function("l", [v], [ca.hessian(term(line, line.expr), v)[0]])
    rng = np.random.default_rng(3)
    indefinite = 0
    for _ in range(20):
        point = np.array([0.7, 0.0, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, 4)
        C, H = np.array(curvature(point)), np.array(hessian(point))
        assert np.min(np.linalg.eigvalsh(C)) >= -1e-9 * np.max(np.abs(C))
        indefinite += np.min(np.linalg.eigvalsh(H)) < 0
        # the circle's part: phi'' grad g grad g', phi = 0.1 beta((g - 0.04) / 0.05)
        g = (point[0] - 1) ** 2 + point[1] ** 2
        z = (g - 0.04) / 0.05
        beta2 = 1 / z ** 2 if z > RELAX else 1 / RELAX ** 2
        grad = np.array([2 * (point[0] - 1), 2 * point[1], 0, 0])
        circle = 0.1 * beta2 / 0.05 ** 2 * np.outer(grad, grad)
        line = np.array(line_only(point))  # linear g: the term's own Hessian
        assert np.allclose(C, circle + line, rtol=1e-9, atol=1e-9 * np.max(np.abs(C)))
    assert indefinite > 0  # where the Gershgorin shift of the whole term was needed


@pytest.mark.parametrize("scenario", ["eight", "eight-from-reference"])
def test_hard_obstacle_is_tracked_like_the_exact_nmpc(build_root, scenario):
    """The keep-out circle on the unicycle's path, hard, through the obstacle's encounter
    (the first 12 s): within 1.25x of the exact NMPC of the same OCP on every output, inside
    the barrier's relaxation as the exact NMPC is, no divergence. With the Gershgorin shift
    of the term's Hessian it was 1.7x (the vehicle slid around late); from the reference
    (a start with a small residual) the automatic residual bound without the constraint's
    pull reported DIVERGED next to the obstacle (||F|| 7.8e3 against a bound of 7.3e3)."""
    from conftest import EXAMPLES
    from codegen.problem import load_problem
    report = verify(load_problem(EXAMPLES / "unicycle_obstacle.py"), scenario, duration=12.0,
                    root=build_root, oracle="barrier")
    assert report["passed"], report["failures"]
    for k, mse in report["mse"].items():
        assert mse <= 1.25 * report["oracle_mse"][k], (k, mse, report["oracle_mse"][k])
    assert report["max_constraint_violation"] <= \
        max(1.25 * report["oracle_max_constraint_violation"], 1e-4)
    c = report["_runs"]["C"]
    assert not np.any(c.status & (DIVERGED | RECOVERED))


@pytest.mark.fast
def test_constraint_pull_is_the_boundary_slope_along_the_constraint_gradients():
    """The automatic residual bound's scale of the hard constraints: F_i = sum over the
    stages k of slope * dg(x_k)/du_i (path: dtau-weighted like the costs, terminal: not),
    slope = 2 barrier / (delta scale); checked by central differences of the predicted
    states. Soft constraints pull nothing."""
    pr = cart(equality=True)
    ocp = OcpFunctions(pr)
    hard = [c for c in pr.general_constraints if c.soft is None]
    assert hard and len(hard) < len(pr.general_constraints)
    N, nu, nx = pr.N, pr.nu, pr.nx
    rng = np.random.default_rng(3)
    U = rng.uniform(-0.5, 0.5, N * nu)
    x0 = np.array([0.1, 0.2])
    P = np.tile([0.0, 0.3], N + 1)
    dtau = 0.05
    th, w = pr.default_parameters(), pr.default_weights()
    pull = np.array(ocp.constraint_pull(U, x0, P, dtau, th, w)).ravel()

    def pulled(U):
        X = np.array(ocp.predicted_states(U, x0, P, dtau, th)).reshape(N + 1, nx)
        J = 0.0
        for c in hard:
            g = ca.Function("g", [pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym], [c.expr])
            slope = 2 * c.barrier / (RELAX * c.scale)
            for i, j in stage_indices(c, N):
                gi = np.array(g(X[i], U[nu * j: nu * (j + 1)], P[2 * i: 2 * i + 2], th)).ravel()
                J += (1 if c.stage == "terminal" else dtau) * slope * float(np.sum(gi))
        return J / dtau

    h = 1e-6
    fd = np.array([(pulled(U + h * e) - pulled(U - h * e)) / (2 * h) for e in np.eye(N * nu)])
    assert np.any(np.abs(pull) > 1.0)
    assert np.allclose(pull, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(pull)))


def test_terms_enter_the_costs_of_their_stages():
    pr = cart(equality=True)
    ocp = OcpFunctions(pr)
    assert ocp.first_stage_cost is not None
    # no constraints: the costs are the problem's own, the same expressions
    plain = OcpFunctions(cart(first=False, terminal=False, soft_floor=False, speed=10.0))
    assert plain.first_stage_cost is None
    # the exact mode of the oracle leaves the hard terms out and keeps the soft ones
    exact = OcpFunctions(pr, hard_terms=False)
    xs = [0.1, 0.3]  # speed above the limit: only the hard term differs
    f = ca.Function("l", [pr.x_sym, pr.u_sym, pr.ref_sym], [ocp.stage_cost])
    g = ca.Function("l", [pr.x_sym, pr.u_sym, pr.ref_sym], [exact.stage_cost])
    h = ca.Function("l", [pr.x_sym, pr.u_sym, pr.ref_sym], [pr.stage_cost])
    assert float(f(xs, 0.0, [0.0, 0.3])) > float(g(xs, 0.0, [0.0, 0.3]))
    # soft equality: its penalty 5 (v - vd)^2 is in both
    assert float(g(xs, 0.0, [0.0, 0.1])) == pytest.approx(
        float(h(xs, 0.0, [0.0, 0.1])) + 5 * 0.2 ** 2)


@pytest.mark.parametrize("preset", list(solver_family("cgmres").presets))
def test_constrained_problem_compiles_warning_free(tmp_path, preset):
    gen = generate(cart(equality=True), tmp_path / "gen", solver="cgmres", preset=preset)
    header = (gen.path / "c_cart.h").read_text()
    assert "c_cart_constraint_violation" in header and "C_CART_SOFT_ACTIVE" in header
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], ["-DC_CART_SINGLE_PRECISION"])


@pytest.mark.parametrize("preset", ["robust", "dissertation"])
def test_continuation_presets_agree_with_python_in_replay(build_root, preset):
    """The C/GMRES continuation presets take the constraints too (C against Python, step by
    step); they lose a binding one in closed loop (docs/constraints.md), so the closed loop is
    compared only where the Python reference tracked."""
    report = verify(cart(), preset=preset, root=build_root)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-8


def test_c_agrees_with_python_and_the_constraints_hold(build_root):
    report = verify(cart(), root=build_root)
    assert report["passed"], report["failures"]
    assert report["closed_loop_checked"]
    c, py = report["_runs"]["C"], report["_runs"]["Python"]
    assert np.array_equal(c.status, py.status)  # SOFT_ACTIVE decided alike
    assert not np.any(c.status & (DIVERGED | RECOVERED))
    # the speed limit binds (the reference's speed is 0.4) and holds to the barrier's
    # relaxation; the soft floor is violated at times (the reference goes to -0.4)
    assert np.max(np.abs(c.x[:, 1])) > SPEED_LIMIT - 0.02
    assert report["max_constraint_violation"] < 1e-3
    assert np.any(c.status & SOFT_ACTIVE) and not np.all(c.status & SOFT_ACTIVE)
    assert report["max_soft_violation"] > 0.0


def test_reported_violation_is_the_pythons(build_root, tmp_path):
    """The C API's worst predicted violation after each update equals the reference's."""
    from codegen import load_controller
    pr = cart(speed=0.15)  # binds hard: the relaxation is entered at times
    gen = generated_for(pr, None, None, build_root, "cgmres")
    ctrl = load_controller(gen.path, build_dir=build_root)
    ref = gen.controller()
    settings = RunSettings.from_scenario(gen.problem, gen.scenario, duration=3.0)
    py = simulate(gen.problem, ref, settings, gen.ocp)
    seen = []
    for k, (t, x) in enumerate(zip(py.t, py.x)):
        if k == 0:
            ctrl.init(t, x)
            ref2 = gen.controller()
            ref2.init(t, x)
            continue
        u, st = ctrl.update(t, x)
        u2, st2 = ref2.update(t, x)
        assert int(st) == st2
        assert ctrl.constraint_violation == pytest.approx(ref2.constraint_violation,
                                                          rel=1e-8, abs=1e-12)
        seen.append(ref2.constraint_violation)
    assert max(seen) >= 0.0


def test_oracle_exact_mode_holds_hard_constraints_exactly():
    pr = cart(speed=0.1)
    ocp = OcpFunctions(pr)
    nlp = OracleNLP(pr, ocp, bounds="hard")
    P = np.tile([0.0, 0.4], pr.N + 1)
    sol = nlp.solve(np.array([0.0, 0.05]), P, 0.1, pr.default_parameters(),
                    pr.default_weights(), np.zeros(pr.N))
    assert sol.success
    X = np.array(ocp.predicted_states(sol.U, [0.0, 0.05], P, 0.1, [])).reshape(-1, 2)
    multiple = OracleNLP(pr, ocp, bounds="hard", formulation="multiple").solve(
        np.array([0.0, 0.05]), P, 0.1, pr.default_parameters(), pr.default_weights(),
        np.zeros(pr.N))
    assert multiple.J == pytest.approx(sol.J, rel=1e-8)  # states as variables: same optimum
    speed = np.abs(X[:-1, 1])  # path constraints: stages 0..N-1 (x_N: terminal ones)
    assert np.max(speed) <= 0.1 + 1e-7   # the limit, exactly
    assert np.max(speed) >= 0.1 - 1e-4   # and it binds
    # the closed-loop measure counts what leaves the set, in the constraint's units
    run = type("Run", (), {"t": np.zeros(2), "x": np.array([[0.0, 0.05], [0.0, 0.13]]),
                           "u": np.zeros((2, 1)), "ref": np.zeros((2, 2))})()
    assert sample_violations(pr, run) == pytest.approx([0.0, 0.03])


@pytest.mark.parametrize("kwargs,message", [
    ({"lower": 1.0, "upper": 0.0}, "lower bound 1.0 above upper bound 0.0"),
    ({"lower": -math.inf, "upper": math.inf}, "no finite bound"),
    ({"upper": 1.0, "scale": 0.0}, "scale and barrier must be positive"),
    ({"upper": 1.0, "soft": -1.0}, "soft weight -1.0 must be positive"),
    ({"upper": 1.0, "stage": "middle"}, "stage 'middle'"),
])
def test_malformed_constraints_are_refused_by_name(kwargs, message):
    pr = cart(first=False, terminal=False, soft_floor=False)
    with pytest.raises(ProblemError, match=f"constraint 'bad'.*{message}"):
        pr.constrain(pr.x_sym[0], name="bad", **kwargs)


def test_terminal_constraint_on_an_input_is_refused():
    pr = cart(first=False, terminal=False, soft_floor=False)
    pr.constrain(pr.u_sym[0], upper=1.0, name="end_push", stage="terminal")
    with pytest.raises(ProblemError, match="end_push.*terminal constraint may use states"):
        generate(pr, "/tmp/never-written", solver="cgmres")


@pytest.mark.parametrize("controller", ["nmpc", "dmpc", "mdmpc"])
def test_distributed_solvers_take_state_constraints(build_root, controller):
    """A sway-speed limit of 0.05 m/s (the unconstrained controllers reach 0.26-0.55 m/s on
    the nominal sine), in the centralized and the distributed horizon problems: C against
    Python; the limit held after the transient. In the transient the fixed two SQP
    iterations overshoot it (up to 0.086 m/s measured), and mDMPC's contraction constraint,
    which decides each first force, overrides it (0.154 m/s: docs/constraints.md)."""
    from falcon_dmpc import make_problem
    limit = 0.05
    pr = make_problem("falcon_dmpc_sway")
    pr.constrain(pr.x_sym[4], -limit, limit, name="sway_limit", scale=0.05,
                 barrier=1.0)  # the Falcon's costs pull hard (docs/constraints.md)
    r = verify(pr, "dmpc-sine", None, 10.0, root=build_root, solver="dmpc",
               options={"controller": controller})
    assert r["passed"], r["failures"]
    assert r["closed_loop_checked"]
    c = r["_runs"]["C"]
    sway = np.abs(c.x[:, 4])
    assert np.max(sway) < (0.2 if controller == "mdmpc" else 2 * limit)
    assert np.max(sway[c.t >= 3.0]) < limit + 2e-3


@pytest.mark.parametrize("controller", ["nmpc", "lmpc", "dmpc", "mdmpc"])
def test_distributed_solvers_take_first_stage_constraints(build_root, controller):
    """A first-stage limit on a thruster pair, |u1 + u2| <= 200 N (the unconstrained
    controllers reach 430-1000 N on the nominal sine): rows of the centralized QP (nmpc,
    lmpc: with LMPC's contraction row), bounds on each subproblem's first force (dmpc,
    mdmpc: reference.py _first_interval). C against Python, the limit held at every sample
    to the room the interior point method keeps (a bound narrower than THIN_FRACTION of the
    force range is widened: 1e-3 tau_max), mDMPC and the centralized ones tracking as
    without it."""
    from falcon_dmpc import make_problem

    from codegen.derive.decomposition import Decomposition
    pr = make_problem("falcon_dmpc_pair")
    pr.constrain(pr.u_sym[0] + pr.u_sym[1], -200.0, 200.0, name="pair", stage="first")
    r = verify(pr, "dmpc-sine", None, 10.0, root=build_root, solver="dmpc",
               options={"controller": controller})
    assert r["passed"], r["failures"]
    assert r["closed_loop_checked"]
    c = r["_runs"]["C"]
    pair = np.abs(c.u[:, 0] + c.u[:, 1])
    tau_max = Decomposition(pr).force_bound
    assert 199.0 < np.max(pair) <= 200.0 + 1e-3 * tau_max  # it binds, and holds
    if controller != "dmpc":
        assert r["mse"]["X"] < 0.02 and r["mse"]["Y"] < 0.01


@pytest.mark.parametrize("controller", ["nmpc", "lmpc"])
def test_centralized_rows_no_input_meets_are_relaxed_and_reported(build_root, controller):
    """A first-stage row that no input inside the bounds meets once the vehicle has moved,
    u1 + u2 >= 4000 (X - 0.5) N (met at the start, X = 0.5; the pair's most is 1000 N, so
    from X = 0.75 m on it cannot be): moved to leave 1e-3 of its range over the box
    (reference.py first_sides), CONSTRAINT_RELAXED on those updates, C against Python."""
    from falcon_dmpc import make_problem
    pr = make_problem("falcon_dmpc_push")
    pr.constrain(pr.u_sym[0] + pr.u_sym[1] - 4000.0 * (pr.x_sym[0] - 0.5), lower=0.0,
                 name="push", stage="first")
    r = verify(pr, "dmpc-sine", None, 4.0, root=build_root, solver="dmpc",
               options={"controller": controller})
    assert r["passed"], r["failures"]
    assert r["closed_loop_checked"]
    c = r["_runs"]["C"]
    relaxed = (c.status.astype(int) & CONSTRAINT_RELAXED) != 0
    out_of_reach = 4000.0 * (c.x[:, 0] - 0.5) > 1000.0
    assert np.any(out_of_reach) and np.all(relaxed[out_of_reach])
    pair = c.u[:, 0] + c.u[:, 1]
    assert np.all(pair[out_of_reach] > 1000.0 - 3.0)  # the most the box allows, to the room


@pytest.mark.parametrize("controller", ["nmpc", "lmpc"])
def test_centralized_solves_with_first_stage_rows_are_near_optimal(controller):
    """The centralized QP's rows: every fixed-iteration solve of a 5 s closed loop against
    IPOPT on the same horizon problem with the same rows (A u_0 <= b as constraints)."""
    from falcon_dmpc import make_problem

    from codegen.solvers.dmpc.horizon_sqp import InstanceOracle, suboptimality
    pr = make_problem("falcon_dmpc_pair")
    pr.constrain(pr.u_sym[0] + pr.u_sym[1], -200.0, 200.0, name="pair", stage="first")
    family = solver_family("dmpc")
    family.validate(pr)
    options = family.options_for(pr, None, controller=controller)
    ocp = OcpFunctions(pr)
    scenario = pr.scenario("dmpc-sine")
    ctl = family.controller(pr, options, ocp, scenario)
    ctl.central.log = []
    simulate(pr, ctl, RunSettings.from_scenario(pr, scenario, 5.0), ocp)
    oracle = InstanceOracle(ctl.central.inst, pr.N, pr.nparam, pr.nweight)
    rows = [entry[7] for entry in ctl.central.log]
    assert all(r is not None and r[1].size >= 2 for r in rows)  # the pair's two sides
    costs = np.array([entry[-1] for entry in ctl.central.log])
    optima = np.array([oracle.optimum(entry) for entry in ctl.central.log])
    sub = suboptimality(costs, optima)
    assert len(sub) >= 50
    assert sub.mean() < 0.01 and sub.min() > -1e-6  # the oracle is the optimum


@pytest.mark.parametrize("controller", ["nmpc", "lmpc", "dmpc", "mdmpc"])
def test_first_stage_rows_compile_warning_free(tmp_path, controller):
    """The distributed C with first-stage rows: gcc and clang -Werror, float too, cppcheck."""
    from falcon_dmpc import make_problem

    from conftest import require_tool
    pr = make_problem("falcon_dmpc_pair")
    pr.constrain(pr.u_sym[0] + pr.u_sym[1], -200.0, 200.0, name="pair", stage="first")
    gen = generate(pr, tmp_path / "gen", solver="dmpc", controller=controller)
    assert "FALCON_DMPC_PAIR_CONSTRAINT_RELAXED" in (gen.path / "falcon_dmpc_pair.h").read_text()
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], ["-DFALCON_DMPC_PAIR_SINGLE_PRECISION",
                                        "-Wdouble-promotion", "-Wfloat-conversion"])
    require_tool("cppcheck")
    proc = subprocess.run(["cppcheck", "--enable=warning,portability,performance,style",
                           "--std=c99", "--error-exitcode=1", "-q", "-I", str(gen.path),
                           *map(str, sorted(gen.path.glob("*.c")))],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_parallel_subproblems_take_the_first_stage_bounds_through_the_public_api(tmp_path):
    """Running DMPC's subproblems on separate cores: prepare, each subsystem's bounds from
    <p>_first_stage_bounds, its solve, in any order, then finish: the input of the update."""
    from falcon_dmpc import make_problem

    from codegen import build
    pr = make_problem("falcon_dmpc_pair")
    pr.constrain(pr.u_sym[0] + pr.u_sym[1], -200.0, 200.0, name="pair", stage="first")
    gen = generate(pr, tmp_path / "gen", solver="dmpc", controller="dmpc")
    lib = build.compile_library(gen.path, tmp_path / "lib")
    src = tmp_path / "parallel.c"
    src.write_text(r"""
#include <stdio.h>
#include <string.h>
#include "falcon_dmpc_pair.h"
static falcon_dmpc_pair_workspace a, b;
int main(void) {
    double x[6] = {0.5, 0.1, 0.05, 0.2, -0.1, 0.02}, ua[4], ub[4], lo, hi;
    int i, j, sa, sb;
    falcon_dmpc_pair_setup(&a);
    if (falcon_dmpc_pair_init(&a, 0.0, x, ua) & ~FALCON_DMPC_PAIR_CONSTRAINT_RELAXED) return 2;
    memcpy(&b, &a, sizeof a);
    x[3] += 0.3;
    sa = falcon_dmpc_pair_update(&a, 0.1, x, ua);
    sb = falcon_dmpc_pair_prepare_subproblems(&b, 0.1, x);
    for (j = 2; j >= 0; --j) {
        sb |= falcon_dmpc_pair_first_stage_bounds(&b, j, &lo, &hi);
        if (j == 0) sb |= falcon_dmpc_pair_surge_solve(&b, x, lo, hi);
        if (j == 1) sb |= falcon_dmpc_pair_sway_solve(&b, x, lo, hi);
        if (j == 2) sb |= falcon_dmpc_pair_yaw_solve(&b, x, lo, hi);
    }
    sb |= falcon_dmpc_pair_finish_subproblems(&b, ub);
    for (i = 0; i < 4; ++i) if (ua[i] != ub[i]) { printf("differ %d\n", i); return 1; }
    printf("%d %d %.17g\n", sa, sb, ua[0] + ua[1]);
    return falcon_dmpc_pair_first_stage_bounds(&b, 3, &lo, &hi) == FALCON_DMPC_PAIR_BAD_ARGUMENT
        ? 0 : 3;
}
""")
    exe = tmp_path / "parallel"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(gen.path),
                    str(src), str(lib), "-lm", "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    status_a, status_b, pair = out.stdout.split()
    assert status_a == status_b
    assert abs(float(pair)) <= 200.0 + 0.5


def test_distributed_solvers_refuse_input_constraints():
    from falcon_dmpc import make_problem
    pr = make_problem("falcon_dmpc_bad")
    pr.constrain(pr.u_sym[0] + pr.u_sym[1], upper=600.0, name="power")
    with pytest.raises(ProblemError, match="constraint 'power'.*(inputs|does not take)"):
        generate(pr, "/tmp/never-written", solver="dmpc")


@pytest.mark.parametrize("mixed,upper,refused", [(False, 0.25, True), (True, 0.5, True),
                                                (True, 0.9, False)])
def test_hard_constraint_infeasible_at_the_start_is_refused(mixed, upper, refused):
    """x0 has v = 1: v <= 0.25 fails whatever the input; v + 0.1 a <= 0.5 with |a| <= 2
    cannot be met either (0.8 at best), v + 0.1 a <= 0.9 can (a = -2)."""
    from codegen.problem.validation import validate
    pr = cart(first=False, terminal=False, soft_floor=False, speed=10.0)
    v, a = pr.x_sym[1], pr.u_sym[0]
    pr.constrain(v + 0.1 * a if mixed else v, upper=upper, name="limit", stage="first")
    pr.add_scenario(Scenario("fast", lambda t: [0.0, 0.0], [0.0, 1.0], 1.0))
    if not refused:
        validate(pr)
        return
    with pytest.raises(ProblemError, match=r"constraint 'limit': hard, and violated at the "
                       r"start of scenario 'fast' by every input"):
        validate(pr)


def test_verify_json_reports_the_violation_beside_the_oracle(build_root):
    """The contract of the checks: verify --oracle --json prints max_constraint_violation
    beside mse and oracle_mse."""
    import json

    from conftest import EXAMPLES, cli
    proc = cli("verify", EXAMPLES / "falcon_speed_limit.py", "--scenario", "circle",
               "--duration", "3", "--oracle", "--json", build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["passed"], report["failures"]
    assert {"mse", "oracle_mse", "max_constraint_violation"} <= set(report)
    assert 0.0 <= report["max_constraint_violation"] < 5e-3  # m/s, the limits hold
    assert report["oracle_max_constraint_violation"] < 5e-3


@pytest.mark.parametrize("example,preset", [
    (None, None), (None, "robust"), (None, "dissertation"),  # the cart: path, first, terminal
    ("falcon_lane", None),               # a hard state equality of degree two (own stages)
    ("falcon_lane", "gauss-newton-chord"),  # and its rows in the chord steps
    ("falcon_terminal_position", None),  # terminal equalities
    ("unicycle_obstacle_soft", None)])   # a soft path constraint
def test_looped_layout_takes_every_constraint_as_the_python_reference(build_root, example,
                                                                     preset):
    """The looped layout (the option stagewise; what -Os builds compile) with general
    constraints: stage 0's own functions for the first-stage terms, the hard equalities'
    merit from the passes' states: the same closed loop as the Python reference of the
    whole-horizon functions, to the bit."""
    from conftest import ROOT
    from codegen.problem import load_problem
    pr = cart("c_cart_loops") if example is None else \
        load_problem(ROOT / "examples" / f"{example}.py")
    pr.solver_options["stagewise"] = True
    report = verify(pr, preset=preset, root=build_root, duration=3.0)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] == 0.0 and report["max_rel_state_dev"] == 0.0
