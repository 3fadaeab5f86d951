"""Independent checks of the derivative construction and of the solver's building blocks."""

import math

import casadi as ca
import numpy as np
import pytest

from codegen.derive import OcpFunctions
from codegen.solvers import get as solver_family
from codegen.vec import unwrap

pytestmark = pytest.mark.fast  # the whole module is in the fast tier
cgmres = solver_family("cgmres")

M = {"Mu": 283.6, "Mv": 593.2, "Mr": 29.0, "Xu": 26.9, "Yv": 35.8, "Nr": 3.5, "Du": 241.3,
     "Dv": 503.8, "Dr": 76.9}


def appendix_b(x, lam, tau, xd, q, r):
    """H_x and H_u of Appendix B by hand, with the SPEC 8 errata applied (no barrier)."""
    X, Y, psi, u, v, w = x
    l1, l2, l3, l4, l5, l6 = lam
    Mu, Mv, Mr = M["Mu"], M["Mv"], M["Mr"]
    e = x - xd
    c, s = math.cos(psi), math.sin(psi)
    Hx = np.array([
        2 * q[0] * e[0],
        2 * q[1] * e[1],
        2 * q[2] * e[2] - l1 * u * s - l1 * v * c + l2 * u * c - l2 * v * s,
        2 * q[3] * e[3] + l1 * c + l2 * s - l4 * M["Xu"] / Mu - l5 * Mu / Mv * w
        + l6 * (Mu - Mv) / Mr * v - 2 * l4 * M["Du"] / Mu * abs(u),
        2 * q[4] * e[4] - l1 * s + l2 * c + l4 * Mv / Mu * w - l5 * M["Yv"] / Mv
        + l6 * (Mu - Mv) / Mr * u - 2 * l5 * M["Dv"] / Mv * abs(v),
        2 * q[5] * e[5] + l3 + l4 * Mv / Mu * v - l5 * Mu / Mv * u - l6 * M["Nr"] / Mr
        - 2 * l6 * M["Dr"] / Mr * abs(w),
    ])
    Hu = np.array([2 * r[0] * tau[0] + l4 / Mu, 2 * r[1] * tau[1] + l5 / Mv,
                   2 * r[2] * tau[2] + l6 / Mr])
    return Hx, Hu


def test_stage_derivatives_match_appendix_b_with_errata(falcon):
    ocp = OcpFunctions(falcon)
    _, adj, _, _, _ = ocp._stage_functions
    rng = np.random.default_rng(1)
    q, r = falcon.default_weights()[:6], falcon.default_weights()[6:9]
    for _ in range(50):
        x = rng.normal(size=6)
        lam = rng.normal(size=6) * 100
        tau = rng.uniform(-400, 400, 3)
        xd = rng.normal(size=6)
        dtau = 0.1
        lam_prev, Hu = (np.array(v).ravel() for v in adj(x, tau, lam, xd, dtau,
                                                         falcon.default_parameters(),
                                                         falcon.default_weights()))
        Hx_ref, Hu_ref = appendix_b(x, lam, tau, xd, q, r)
        np.testing.assert_allclose((lam_prev - lam) / dtau, Hx_ref, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(Hu, Hu_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("disc", ["euler", "rk4"])
def test_residual_is_the_scaled_cost_gradient(falcon, disc):
    """F0 (explicit adjoint sweep) equals dJ/dU / dtau (CasADi reverse mode on the cost)."""
    pr = falcon.replace(discretization=disc, N=6)
    ocp = OcpFunctions(pr)
    U = ca.SX.sym("U", pr.nu * pr.N)
    x0, P, dtau = ca.SX.sym("x0", 6), ca.SX.sym("P", 6 * (pr.N + 1)), ca.SX.sym("dtau")
    th, w = ca.SX.sym("th", pr.nparam), ca.SX.sym("w", pr.nweight)
    grad = ca.Function("g", [U, x0, P, dtau, th, w],
                       [ca.gradient(ocp.cost(U, x0, P, dtau, th, w), U) / dtau])
    rng = np.random.default_rng(2)
    for _ in range(10):
        args = [rng.uniform(-300, 300, pr.nu * pr.N), rng.normal(size=6),
                rng.normal(size=6 * (pr.N + 1)), 0.1, pr.default_parameters(),
                pr.default_weights()]
        a, b = np.array(ocp.residual(*args)).ravel(), np.array(grad(*args)).ravel()
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())


def test_full_gmres_solves_the_newton_system(falcon):
    """With k = N nu the forward-difference GMRES gives the solution of the linear system."""
    pr = falcon.replace(N=4)
    ocp = OcpFunctions(pr)
    ctl = cgmres.controller(pr, cgmres.options_for(pr), ocp, pr.scenario("circle"))
    rng = np.random.default_rng(3)
    n = ctl.n
    U = rng.uniform(-200, 200, n)
    x = rng.normal(size=6)
    P = rng.normal(size=6 * (pr.N + 1))
    gamma, d = 0.1, ctl.opts.fd_step
    G0 = ctl.G(U, x, P, 0.1, gamma)
    J = np.column_stack([(ctl.G(U + d * e, x, P, 0.1, gamma) - G0) / d for e in np.eye(n)])
    b = rng.normal(size=n)
    y, res = ctl._gmres(ctl._barrier_operator(U, x, P, 0.1, gamma, G0), b, np.zeros(n), n)
    np.testing.assert_allclose(J @ y, b, rtol=1e-6, atol=1e-6 * np.abs(b).max())
    # Right-preconditioned, on the smooth operator (F0 differenced, barrier curvature exact).
    F0 = ctl.F0(U, x, P, 0.1)
    Sigma = ctl.barrier_curvature(U, gamma)
    M = np.abs(np.diag(J)) + 1.0
    y2, _ = ctl._gmres(ctl._smooth_operator(U, x, P, 0.1, F0, Sigma), b, np.zeros(n), n, M)
    np.testing.assert_allclose(J @ y2, b, rtol=1e-4, atol=1e-4 * np.abs(b).max())


def test_reference_is_continuous_and_consistent(falcon):
    """psi_d is unwrapped (continuous over many turns) and r_d is its time derivative."""
    ocp = OcpFunctions(falcon)
    ref = ocp.reference(falcon.scenario("circle"), "r")
    ts = np.arange(0, 40.0, 0.05)
    psi = []
    prev = None
    for t in ts:
        p = float(ref(t)[0][2])
        prev = p if prev is None else unwrap(p, prev)
        psi.append(prev)
    psi = np.array(psi)
    assert np.max(np.abs(np.diff(psi))) < 0.05  # no 2 pi jumps
    np.testing.assert_allclose(psi, 0.5 * ts + math.pi / 2, atol=1e-12)
    for sc in ("sine", "eight"):
        f = ocp.reference(falcon.scenario(sc), "r")
        for t in (0.3, 7.7, 21.1):
            p, pdot = (np.array(v).ravel() for v in f(t))
            h = 1e-6
            num = (unwrap(float(f(t + h)[0][2]), p[2]) - unwrap(float(f(t - h)[0][2]), p[2]))
            assert abs(num / (2 * h) - p[5]) < 1e-6  # r_d = d psi_d / dt
            assert abs(pdot[2] - p[5]) < 1e-12      # exact derivative of psi_d



@pytest.mark.parametrize("hessian", ["gauss_newton", "exact", "blend"])
def test_chord_backward_step_reproduces_the_factorizing_step(falcon, hessian):
    """riccati_backward_vector with riccati_backward's K and LDL' factor gives the same
    costate and feedforward as the factorizing step for any right-hand side (K'(B'p - r) =
    Rux'k): a chord step solves the same LQ model with a new right-hand side."""
    ocp = OcpFunctions(falcon)
    rng = np.random.default_rng(4)
    nx, nu = falcon.nx, falcon.nu
    spA, spB = ocp.jacobian_sparsity
    x, u, p = rng.normal(size=nx), rng.normal(size=nu), rng.normal(size=falcon.nref)
    lam, A, B = rng.normal(size=nx), rng.normal(size=spA.nnz()), rng.normal(size=spB.nnz())
    G = rng.normal(size=(nx, nx))
    Pp = (G @ G.T)[np.triu_indices(nx)]
    pv, Sigma, r = rng.normal(size=nx), rng.uniform(1, 2, size=nu), rng.normal(size=nu)
    args = (x, u, p, 0.1, falcon.default_parameters(), falcon.default_weights(), lam, A, B,
            Pp, pv, Sigma)
    _, p1, K, k1, LD = (np.array(o).ravel() for o in ocp.riccati_backward(hessian, True)(*args, r))
    p2, k2 = (np.array(o).ravel() for o in ocp.riccati_backward_vector(A, B, 0.1, K, LD, pv, r))
    np.testing.assert_allclose(p2, p1, rtol=1e-10, atol=1e-10 * np.abs(p1).max())
    np.testing.assert_allclose(k2, k1, rtol=1e-10, atol=1e-10 * np.abs(k1).max())
    r2 = rng.normal(size=nu)
    _, p3, _, k3, _ = (np.array(o).ravel() for o in ocp.riccati_backward(hessian, True)(*args, r2))
    p4, k4 = (np.array(o).ravel() for o in ocp.riccati_backward_vector(A, B, 0.1, K, LD, pv, r2))
    np.testing.assert_allclose(p4, p3, rtol=1e-10, atol=1e-10 * np.abs(p3).max())
    np.testing.assert_allclose(k4, k3, rtol=1e-10, atol=1e-10 * np.abs(k3).max())


def test_is_psd_decides_like_the_eigenvalues():
    """The blend's test of a stage Hessian: 1 exactly where the smallest eigenvalue is not
    negative (beyond roundoff), for definite, semidefinite (rank-deficient, a zero pivot
    first) and indefinite matrices, and the same after a change of units (D M D)."""
    from codegen.derive.ocp import is_psd
    n = 6
    S = ca.SX.sym("M", n, n)
    test = ca.Function("psd", [S], [is_psd(S)])
    rng = np.random.default_rng(7)
    seen = {True: 0, False: 0}
    for trial in range(300):
        G = rng.normal(size=(n, rng.integers(1, n + 1)))
        M = G @ G.T
        if trial % 3 == 1:  # indefinite: one eigenvalue made negative
            w, V = np.linalg.eigh(M)
            w[0] = -rng.uniform(1e-3, 1.0) * w[-1]
            M = V @ np.diag(w) @ V.T
        if trial % 3 == 2:  # a zero variable first: its pivot is zero, its column too
            M[0, :] = M[:, 0] = 0
        M = (M + M.T) / 2
        eig = np.linalg.eigvalsh(M)
        definite = bool(eig[0] >= -1e-9 * np.abs(eig).max())
        D = np.diag(10.0 ** rng.uniform(-3, 3, size=n))
        for A in (M, D @ M @ D):
            assert bool(float(test(A))) == definite, (trial, eig)
        seen[definite] += 1
    assert min(seen.values()) >= 50


def _casadi_result(fn, args):
    out = fn(*args)
    out = out if isinstance(out, tuple) else (out,)
    return [np.array(ca.densify(o)) for o in out]


def test_evaluator_returns_casadis_numbers_to_the_bit(falcon):
    """The references call CasADi functions through derive.evaluate.Evaluator (preallocated
    buffers): every function a reference calls gives exactly fn(*args)'s numbers, including
    a sparse Jacobian, a mapped function given a parameter once, and a scalar cost."""
    from codegen.derive.evaluate import Evaluator
    ocp = OcpFunctions(falcon)
    x, u, D = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("D", ca.Sparsity.diag(2))
    sparse = ca.Function("sparse", [x, u, D],  # a sparse result and a sparse argument
                         [ca.jacobian(ca.vertcat(x[0] * u, 0, x[1]), x), ca.mtimes(D, x)])
    functions = [ocp.residual, ocp.cost, ocp.residual_lin, ocp.plant,
                 ocp.terminal_hessian("gauss_newton"), ocp.riccati_backward("gauss_newton"),
                 ocp.riccati_forward, ocp.reference(falcon.scenario("circle"), "r").map(4),
                 sparse]
    rng = np.random.default_rng(3)
    for fn in functions:
        args = [rng.normal(size=fn.size_in(i)) for i in range(fn.n_in())]
        ours = Evaluator(fn)(*args)
        ours = ours if isinstance(ours, tuple) else (ours,)
        for mine, theirs in zip(ours, _casadi_result(fn, args)):
            np.testing.assert_array_equal(np.atleast_2d(mine).reshape(theirs.shape), theirs,
                                          err_msg=fn.name())
    assert Evaluator(ocp.cost)(*[np.zeros(ocp.cost.size_in(i)) for i in
                                 range(ocp.cost.n_in())]).shape == ()  # float() takes it
    mapped = ocp.plant.map(3)
    once = [np.ones(ocp.plant.size_in(i)) for i in range(ocp.plant.n_in())]
    np.testing.assert_array_equal(Evaluator(mapped)(*once), _casadi_result(mapped, once)[0])
    scalar = [np.ones(6), 0.5, np.ones(9), np.zeros(3)]  # a scalar fills u, as in CasADi
    np.testing.assert_array_equal(Evaluator(ocp.plant)(*scalar).ravel(),
                                  _casadi_result(ocp.plant, scalar)[0].ravel())
    with pytest.raises(ValueError, match="argument u of shape"):
        Evaluator(ocp.plant)(np.zeros(6), np.zeros(5), np.zeros(9), np.zeros(3))
    with pytest.raises(TypeError, match="4 arguments expected"):
        Evaluator(ocp.plant)(np.zeros(6))


@pytest.mark.parametrize("name", ["falcon", "unicycle_problem"])
def test_barrier_log_products_equal_the_sum_of_logs(name, request):
    """The default's barrier sum (one log of the product of barrier_chunk distance factors)
    is the sum of one log per factor to rounding, inside the box and at the margin the
    chunk is sized for (where the product is farthest from 1)."""
    from dataclasses import replace

    from codegen.solvers.cgmres.options import PRESETS
    from codegen.solvers.cgmres.reference import CGMRESController
    problem = request.getfixturevalue(name)
    options = PRESETS["gauss-newton"]
    assert options.barrier_log_products
    ocp = OcpFunctions(problem)
    reference = ocp.reference(problem.scenario(None), "ref")
    products = CGMRESController(problem, options, ocp, reference)
    logs = CGMRESController(problem, replace(options, barrier_log_products=False), ocp,
                            reference)
    assert products.barrier_chunk > 1 and logs.barrier_chunk == 1
    lo, hi, margin = products.lo, products.hi, options.margin
    rng = np.random.default_rng(7)
    for case in range(20):
        share = rng.uniform(0.0, 1.0, lo.size) if case % 2 else rng.choice([0.0, 1.0], lo.size)
        U = lo + margin + share * (hi - lo - 2.0 * margin)
        a = products.barrier_cost(U, None, None, 0.1, 1.0, J=0.0)
        b = logs.barrier_cost(U, None, None, 0.1, 1.0, J=0.0)
        assert math.isfinite(a) and a == pytest.approx(b, rel=1e-12, abs=1e-12)


def test_unfrozen_takes_the_cost_curvature_only_where_the_shift_freezes_an_input():
    """The default's stage curvature: the Gershgorin-shifted Hessian, bit for bit, unless the
    shift raises an input's curvature in the step (its bound's included) more than
    FREEZE_RATIO-fold; then the cost's Hessian on the whole stage (the reactor's feed: an
    input the model is affine in, with a small cost weight and large cross curvature). An
    input without cross curvature is not tested: the stage is gershgorin_psd's expression."""
    from codegen.derive.ocp import FREEZE_RATIO, gershgorin_psd, unfrozen
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    v = ca.vertcat(x, u)
    r, c, sigma = ca.SX.sym("r"), ca.SX.sym("c"), ca.SX.sym("sigma")
    cost = x ** 2 + r * u ** 2
    model = c * x * u + 0.5 * x ** 3  # affine in u: its curvature on u only through x
    C, M = ca.hessian(cost, v)[0], ca.hessian(model, v)[0]
    full = ca.hessian(cost + model, v)[0]
    f = ca.Function("f", [x, r, c, sigma],
                    [unfrozen(full, C, M, ca.vertcat(0, sigma)), gershgorin_psd(full), C])
    rng = np.random.default_rng(3)
    seen = {True: 0, False: 0}
    for _ in range(300):
        xv, rv, cv, sv = rng.normal(), 10.0 ** rng.uniform(-6, 1), rng.normal(), \
            10.0 ** rng.uniform(-7, 0)
        out, shifted, cost_hessian = (np.array(o) for o in f(xv, rv, cv, sv))
        frozen = shifted[1, 1] + sv > FREEZE_RATIO * (2 * rv + sv)
        seen[bool(frozen)] += 1
        if frozen:
            np.testing.assert_allclose(out, cost_hessian, rtol=1e-12, atol=1e-12 * abs(xv))
        else:
            assert np.array_equal(out, shifted), (xv, rv, cv, sv)
        assert not np.array_equal(shifted, cost_hessian)
    assert min(seen.values()) >= 50
    # no cross curvature on the input (a thrust through a constant B): not tested at all
    lone = ca.hessian(cost + 0.5 * x ** 3, v)[0]
    assert str(unfrozen(lone, C, ca.hessian(0.5 * x ** 3, v)[0], ca.vertcat(0, sigma))) \
        == str(gershgorin_psd(lone))
