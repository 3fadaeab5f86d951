"""Lyapunov-based MPC (section 4.3): the box QP's first-stage row, the lmpc controller in C
against its Python reference, the contraction constraint at every sample (and its relaxation
when the box leaves no input satisfying it), Tables 4.1 and 4.2, the CLI contract."""

import json

import casadi as ca
import numpy as np
import pytest

from codegen.check.closed_loop import RunSettings, simulate
from codegen.check.metrics import tracking_mse
from codegen.check.verify import generated_for, verify
from codegen.errors import ProblemError
from codegen.problem import load_problem
from codegen.solvers.dmpc.horizon_sqp import SqpSettings, box_qp
from codegen.studies.lmpc_tables import PRINTED, exact_controller

from conftest import ROOT

LMPC = ROOT / "examples" / "falcon_lmpc.py"


@pytest.fixture(scope="module")
def falcon_lmpc():
    return load_problem(LMPC)


def _random_qp(rng, n: int = 8):
    """A strictly convex QP in a box, and a random row on its first four entries."""
    M = rng.normal(size=(n, n))
    H = M @ M.T + 1e-2 * np.eye(n)
    g = rng.normal(size=n) * 3.0
    lo, hi = -rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
    a = np.zeros(n)
    a[:4] = rng.normal(size=4)
    return H, g, lo, hi, a


def _ipopt_qp(H, g, lo, hi, A, b):
    """IPOPT's solution of the QP with the rows A x <= b."""
    x = ca.SX.sym("x", g.size)
    qp = ca.nlpsol("qp", "ipopt", {"x": x, "f": 0.5 * ca.bilin(ca.DM(H), x, x)
                                   + ca.dot(ca.DM(g), x), "g": ca.mtimes(ca.DM(A), x)},
                   {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12,
                    "ipopt.constr_viol_tol": 1e-12})
    return np.array(qp(x0=0, lbx=lo, ubx=hi, lbg=-np.inf, ubg=b)["x"]).ravel()


def _least(a, lo, hi) -> float:
    """The smallest a'x over the box."""
    return float(np.minimum(a * lo, a * hi).sum())


@pytest.mark.fast
def test_box_qp_with_a_row_solves_to_the_kkt_point():
    """Random strictly convex QPs with a box and one general row, the row active or not and
    the start infeasible for it; against IPOPT, and stable past convergence (more iterations
    do not move a converged point)."""
    rng = np.random.default_rng(11)
    active = 0
    for trial in range(30):
        H, g, lo, hi, a = _random_qp(rng)
        b = _least(a, lo, hi) + rng.uniform(0.05, 0.6) * float(np.abs(a) @ (hi - lo))
        ref = _ipopt_qp(H, g, lo, hi, a[None, :], [b])
        active += abs(a @ ref - b) < 1e-6
        for iterations in (20, 40):
            d = box_qp(H, g, lo, hi, SqpSettings(qp_iterations=iterations), (a, b))
            assert a @ d <= b + 1e-9 * np.abs(a).sum()
            assert np.all(d >= lo - 1e-12) and np.all(d <= hi + 1e-12)
            np.testing.assert_allclose(d, ref, atol=1e-6 * np.max(hi - lo))
    assert active >= 10  # the row binds in a good share of the cases


@pytest.mark.fast
def test_box_qp_with_rows_solves_to_the_kkt_point():
    """The same with three general rows (both sides of one row, and another; the centralized
    QP's first-stage rows beside LMPC's), from starts that violate them; against IPOPT."""
    rng = np.random.default_rng(5)
    active = 0
    for trial in range(30):
        H, g, lo, hi, a1 = _random_qp(rng)
        a2 = np.zeros(g.size)
        a2[:4] = rng.normal(size=4)
        span = float(np.abs(a1) @ (hi - lo))
        b_lo, b_hi = _least(a1, lo, hi) + np.sort(rng.uniform(0.1, 0.9, 2)) * span
        b2 = _least(a2, lo, hi) + 0.5 * float(np.abs(a2) @ (hi - lo))
        A, b = np.array([a1, -a1, a2]), np.array([b_hi, -b_lo, b2])
        ref = _ipopt_qp(H, g, lo, hi, A, b)
        active += np.any(np.abs(A @ ref - b) < 1e-6)
        d = box_qp(H, g, lo, hi, SqpSettings(qp_iterations=30), (A, b))
        assert np.all(A @ d <= b + 1e-9 * np.abs(A).sum(axis=1))
        assert np.all(d >= lo - 1e-12) and np.all(d <= hi + 1e-12)
        np.testing.assert_allclose(d, ref, atol=1e-6 * np.max(hi - lo))
    assert active >= 10  # a row binds in a good share of the cases


def test_lmpc_c_matches_python_holds_the_contraction_and_meets_table_4_1(falcon_lmpc,
                                                                         build_root):
    r = verify(falcon_lmpc, "case1-robust", None, None, root=build_root, solver="dmpc",
               options={"controller": "lmpc"})
    assert r["passed"], r["failures"]
    assert r["max_rel_step_dev"] <= 1e-8 and r["closed_loop_checked"]
    assert max(r["max_rel_state_dev"], r["max_rel_input_dev"]) <= 1e-8
    con = r["contraction"]
    assert con["held"] == con["samples"] == r["_runs"]["C"].t.size and con["relaxed"] == 0
    c = r["_runs"]["C"]
    assert np.all(np.isfinite(c.u)) and np.max(np.abs(c.u)) < 500.0
    for k, printed in zip(("X", "Y", "psi"), PRINTED["case1-robust"]["lmpc"]):
        assert r["mse"][k] <= printed  # Table 4.1's LMPC column: at or below


def test_backstepping_reproduces_tables_4_1_and_4_2(falcon_lmpc, build_root):
    """The law alone has no solver settings: the C closed loop within 25 % of the printed
    figures in both robustness tests (docs/lmpc.md: the reading of the test this fixes)."""
    for sc in ("case1-robust", "case2-robust"):
        r = verify(falcon_lmpc, sc, None, None, root=build_root, solver="dmpc",
                   options={"controller": "bsc"})
        assert r["passed"], r["failures"]
        for k, printed in zip(("X", "Y", "psi"), PRINTED[sc]["bsc"]):
            assert abs(r["mse"][k] - printed) <= 0.25 * printed, (sc, k, r["mse"][k])


def test_lmpc_tracks_from_starts_nobody_picked_and_relaxes_only_when_it_must(falcon_lmpc,
                                                                             build_root):
    """Case II from starts off the path (one far enough that the law saturates: no input
    satisfies the contraction constraint, which the solver must relax and report): C and
    Python agree, the inputs stay inside the bounds, the vehicle converges to the path, and
    every sample not reported relaxed holds the constraint."""
    rng = np.random.default_rng(2026)
    starts = [np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]) + rng.uniform(-1, 1, 6)
              * np.array([1.5, 1.5, 1.5, 0.3, 0.3, 0.2]), np.array([6.0, -5.0, 2.5, 0, 0, 0])]
    relaxed_somewhere = False
    for x0 in starts:
        r = verify(falcon_lmpc, "case2", None, 20.0, x0=x0, root=build_root, solver="dmpc",
                   options={"controller": "lmpc"})
        assert r["passed"], (x0, r["failures"])
        c = r["_runs"]["C"]
        assert np.all(np.isfinite(c.u)) and np.max(np.abs(c.u)) < 500.0
        con = r["contraction"]
        assert con["held"] + con["relaxed"] >= con["samples"], (x0, con)
        relaxed_somewhere |= con["relaxed"] > 0
        tail = c.t >= 15.0
        assert np.max(np.hypot(c.x[tail, 0] - c.ref[tail, 0],
                               c.x[tail, 1] - c.ref[tail, 1])) < 0.1, x0
    assert relaxed_somewhere  # the far start exercises the relaxation in C and Python


def test_fixed_iteration_lmpc_matches_the_exact_lmpc(falcon_lmpc, build_root):
    """The oracle: IPOPT on every horizon problem (same box, same contraction row) in closed
    loop; the fixed-iteration LMPC's MSE within 2 % of it."""
    gen = generated_for(falcon_lmpc, "case2-robust", None, build_root, "dmpc",
                        controller="lmpc")
    settings = RunSettings.from_scenario(gen.problem, gen.scenario, 15.0)
    exact = tracking_mse(gen.problem, simulate(gen.problem, exact_controller(gen), settings,
                                               gen.ocp))
    fixed = tracking_mse(gen.problem, simulate(gen.problem, gen.controller(), settings,
                                               gen.ocp))
    for k in ("X", "Y", "psi"):
        assert fixed[k] <= 1.02 * exact[k], (k, fixed[k], exact[k])


@pytest.mark.fast
def test_lmpc_needs_an_auxiliary_law():
    pr = load_problem(ROOT / "examples" / "falcon_dmpc.py")
    pr._auxiliary = None  # as a problem that never declared one
    from codegen import solvers
    with pytest.raises(ProblemError, match="controller lmpc: needs an auxiliary law"):
        solvers.get("dmpc").options_for(pr, controller="lmpc")


def test_cli_contract(build_root):
    from test_cli import cli
    for controller in ("lmpc", "bsc"):
        out = json.loads(cli("verify", LMPC, "--scenario", "case1-robust", "--controller",
                             controller, "--duration", "5", "--json",
                             build_root=build_root).stdout)
        assert set(out["mse"]) >= {"X", "Y", "psi"} and out["max_rel_step_dev"] <= 1e-8
        assert out["passed"] and ("contraction" in out) == (controller == "lmpc")


@pytest.mark.slow
def test_dynamic_positioning_reaches_and_holds_the_set_point(build_root):
    """Section 4.2: from a start nobody tuned for, LMPC reaches the origin in less than half
    the PD law's time and holds it; under a 20 % model error and a 10 N current it converges
    where the PD law alone keeps an offset (its ultimate bound). The transient chatters (the
    exact LMPC's too) and amplifies rounding, so C and Python are compared step by step (the
    replay), not over the closed loop: verify says so. (The PD law alone from its Python
    reference: its C is the bsc build the tracking tests check.)"""
    from codegen.studies.lmpc_tables import settling_time
    dp = load_problem(ROOT / "examples" / "falcon_lmpc_dp.py")
    for sc in ("dp-far", "dp-robust"):
        r = verify(dp, sc, None, 30.0, root=build_root, solver="dmpc",
                   options={"controller": "lmpc"})
        assert r["passed"] and r["max_rel_step_dev"] <= 1e-8, (sc, r["failures"])
        assert r["closed_loop_checked"] or r["closed_loop_sensitivity"] > 1e-8
        con, lmpc = r["contraction"], r["_runs"]["C"]
        assert con["held"] == con["samples"], con
        assert np.all(np.isfinite(lmpc.u)) and np.max(np.abs(lmpc.u)) < 500.0
        tail = lmpc.t >= lmpc.t[-1] - 10.0
        held = np.hypot(lmpc.x[tail, 0], lmpc.x[tail, 1])
        assert np.max(held) < 0.01 and np.max(np.abs(lmpc.x[tail, 2])) < 0.01, sc
        gen = generated_for(dp, sc, None, build_root, "dmpc", controller="bsc")
        pd = simulate(gen.problem, gen.controller(),
                      RunSettings.from_scenario(gen.problem, gen.scenario, 30.0), gen.ocp)
        assert settling_time(dp, lmpc) < 0.5 * settling_time(dp, pd), sc
        if sc == "dp-robust":  # the PD law alone: uniformly ultimately bounded, with offset
            assert np.hypot(pd.x[-1, 0], pd.x[-1, 1]) > 0.5
