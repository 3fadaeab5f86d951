"""Distributed NMPC (dissertation section 6.3): the decomposition of a problem into
subsystems, its validation, and the CasADi functions the distributed solvers need.

Every solve is over a horizon of N stages in the same form (an *instance*):

    z_{k+1} = z_k + dtau * phi(z_k, v_k, theta_k),   J = sum_k l(z_k, v_k, theta_k) + l_N(z_N, theta_N)

- the centralized problem (6.21): z = x, v = u (the inputs, e.g. 4 thrusters), theta_k = p_k;
- subsystem j (6.25)-(6.27), (6.30)-(6.32): v = tau_j (its generalized force), z = the shared
  states (owned by no subsystem) and its own states; the other states and forces come from
  the assumed trajectories x^_k, tau^_k (6.28), theta_k = [p_k, x^_k, tau^_k, tau_ref_k],
  l = l_x(x, p) + r_j (tau_j - tau_ref_k)^2 with tau_ref = 0 (DMPC) or tau_d (6.29, mDMPC).

The cost is the sum of (6.21a) as printed (no dtau factor), the prediction explicit Euler.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from ..errors import ProblemError
from ..problem import Problem
from ..problem.validation import scenario_reference_exprs
from . import constraints


@dataclass
class Instance:
    """One horizon problem of the distributed solvers, and its CasADi functions."""

    name: str               # C name: "central" or the subsystem's name
    n: int                  # predicted states per stage
    m: int                  # decisions per stage
    q: int                  # stage data per stage
    states: list[int]       # indices of z in the full state
    lower: list[float]      # bounds of each decision (per stage)
    upper: list[float]
    stage: ca.Function      # (z, v, theta, params, weights) -> z+, A, B, l, l_z, l_v, l_zz, l_zv, l_vv
    stage_value: ca.Function  # -> z+, l
    terminal: ca.Function   # (z, theta, params, weights) -> l_N, l_N_z, l_N_zz
    terminal_value: ca.Function  # -> l_N
    force: int = -1         # subsystem: index of its force

    @property
    def functions(self) -> list[ca.Function]:
        return [self.stage, self.stage_value, self.terminal, self.terminal_value]


def _dense(e):
    return ca.densify(e)


class Decomposition:
    """The distributed view of a validated problem (`problem.allocation` set)."""

    def __init__(self, problem: Problem):
        self.problem = problem
        pr = problem
        self.B = pr.allocation.B
        self.B_pinv = pseudo_inverse(self.B)
        # tau_max = u_max / ||B^+||_inf (Proposition 1): |tau_j| <= tau_max keeps |u_i| <= u_max
        self.force_bound = pr.input_specs[0].upper / float(np.max(np.sum(np.abs(self.B_pinv),
                                                                          axis=1)))
        self.nforce = pr.nforce
        self.tau = ca.SX.sym("tau", self.nforce)
        self.step = pr.prediction_step
        names = pr.state_names
        self.owned = [[names.index(s) for s in sub.states] for sub in pr.subsystems]
        owned = {i for group in self.owned for i in group}
        self.shared = [i for i in range(pr.nx) if i not in owned]
        self.force_of = [list(pr.allocation.forces).index(sub.force) for sub in pr.subsystems]
        w = pr.weight_specs
        offset = 0
        for spec in w:
            if spec.name == pr.allocation.force_weight:
                break
            offset += len(spec.default)
        self.force_weight_offset = offset

    # ---- model in the generalized forces ---------------------------------------------------
    @cached_property
    def f_nominal(self) -> ca.SX:
        pr = self.problem
        f = pr.dynamics
        return ca.substitute(f, pr.dist_sym, ca.DM.zeros(pr.ndist, 1)) if pr.ndist else f

    def f_tau(self, x, tau) -> ca.SX:
        """f(x, B^+ tau) with the controller's parameters (symbols) and no disturbance."""
        pr = self.problem
        u = ca.mtimes(ca.DM(self.B_pinv), tau)
        return ca.substitute(ca.substitute(self.f_nominal, pr.x_sym, x), pr.u_sym, u)

    @cached_property
    def state_cost(self) -> ca.SX:
        """l_x(x, p): the stage cost with the inputs at zero (it is separable, validated)."""
        pr = self.problem
        return ca.substitute(self.stage_cost, pr.u_sym, ca.DM.zeros(pr.nu, 1))

    @cached_property
    def stage_cost(self) -> ca.SX:
        """The stage cost with the terms of the (state-only) path constraints."""
        return self.problem.stage_cost + constraints.stage_term(self.problem, "path")

    @cached_property
    def terminal_cost(self) -> ca.SX:
        return self.problem.terminal_cost + constraints.stage_term(self.problem, "terminal")

    # ---- instances -------------------------------------------------------------------------
    def _functions(self, name, z, v, theta, z_next, ell, ell_N, z_N, theta_N):
        pr = self.problem
        th, w = pr.param_sym, pr.weight_sym
        p = f"{pr.name}_{name}"
        opts = {"cse": True}
        hess, _ = ca.hessian(ell, ca.vertcat(z, v))
        n = z.numel()
        stage = ca.Function(f"{p}_stage", [z, v, theta, th, w], [
            _dense(z_next), _dense(ca.jacobian(z_next, z)), _dense(ca.jacobian(z_next, v)),
            _dense(ell), _dense(ca.gradient(ell, z)), _dense(ca.gradient(ell, v)),
            _dense(hess[:n, :n]), _dense(hess[:n, n:]), _dense(hess[n:, n:])],
            ["z", "v", "theta", "params", "weights"],
            ["z_next", "A", "B", "l", "l_z", "l_v", "l_zz", "l_zv", "l_vv"], opts)
        stage_value = ca.Function(f"{p}_stage_value", [z, v, theta, th, w],
                                  [_dense(z_next), _dense(ell)],
                                  ["z", "v", "theta", "params", "weights"], ["z_next", "l"], opts)
        hN, _ = ca.hessian(ell_N, z_N)
        terminal = ca.Function(f"{p}_terminal", [z_N, theta_N, th, w],
                               [_dense(ell_N), _dense(ca.gradient(ell_N, z_N)), _dense(hN)],
                               ["z", "theta", "params", "weights"], ["l", "l_z", "l_zz"], opts)
        terminal_value = ca.Function(f"{p}_terminal_value", [z_N, theta_N, th, w],
                                     [_dense(ell_N)], ["z", "theta", "params", "weights"], ["l"],
                                     opts)
        return stage, stage_value, terminal, terminal_value

    @cached_property
    def central(self) -> Instance:
        pr = self.problem
        x, u, P = pr.x_sym, pr.u_sym, pr.ref_sym
        x_next = x + self.step * self.f_nominal
        xN, PN = ca.SX.sym("xN", pr.nx), ca.SX.sym("PN", pr.nref)
        ell_N = ca.substitute(ca.substitute(self.terminal_cost, x, xN), P, PN)
        fns = self._functions("central", x, u, P, x_next, self.stage_cost, ell_N, xN, PN)
        return Instance("central", pr.nx, pr.nu, pr.nref, list(range(pr.nx)),
                        [i.lower for i in pr.input_specs], [i.upper for i in pr.input_specs],
                        *fns)

    @property
    def theta_size(self) -> int:
        """Stage data of a subsystem: p_k, x^_k, tau^_k, tau_ref_k."""
        pr = self.problem
        return pr.nref + pr.nx + self.nforce + 1

    def _split_theta(self, theta):
        pr = self.problem
        a, b = pr.nref, pr.nref + pr.nx
        return theta[:a], theta[a:b], theta[b:b + self.nforce], theta[b + self.nforce]

    @cached_property
    def subsystems(self) -> list[Instance]:
        pr = self.problem
        out = []
        bound = self.force_bound
        for j, sub in enumerate(pr.subsystems):
            idx = sorted(self.shared + self.owned[j])
            force = self.force_of[j]
            z = ca.SX.sym("z", len(idx))
            v = ca.SX.sym("v")
            theta = ca.SX.sym("theta", self.theta_size)
            p, xhat, tauhat, tau_ref = self._split_theta(theta)

            def merged(zz, xh):
                xs = [xh[i] for i in range(pr.nx)]
                for k, i in enumerate(idx):
                    xs[i] = zz[k]
                return ca.vertcat(*xs)

            x_full = merged(z, xhat)
            taus = [tauhat[i] for i in range(self.nforce)]
            taus[force] = v
            f = self.f_tau(x_full, ca.vertcat(*taus))
            z_next = z + self.step * ca.vertcat(*[f[i] for i in idx])
            r = pr.weight_sym[self.force_weight_offset + force]
            ell = ca.substitute(self.state_cost, ca.vertcat(pr.x_sym, pr.ref_sym),
                                ca.vertcat(x_full, p)) + r * (v - tau_ref) ** 2
            zN, thN = ca.SX.sym("zN", len(idx)), ca.SX.sym("thetaN", self.theta_size)
            pN, xhN, _, _ = self._split_theta(thN)
            ell_N = ca.substitute(self.terminal_cost, ca.vertcat(pr.x_sym, pr.ref_sym),
                                  ca.vertcat(merged(zN, xhN), pN))
            fns = self._functions(sub.name, z, v, theta, z_next, ell, ell_N, zN, thN)
            out.append(Instance(sub.name, len(idx), 1, self.theta_size, idx, [-bound], [bound],
                                *fns, force=force))
        return out

    # ---- assumed trajectories, auxiliary law, references ----------------------------------
    @cached_property
    def assumed_step(self) -> ca.Function:
        """x_{k+1} = x_k + dtau f(x_k, B^+ tau^_k): the assumed trajectories (Algorithm 9 step 3)."""
        pr = self.problem
        x = pr.x_sym
        return ca.Function(f"{pr.name}_assumed_step", [x, self.tau, pr.param_sym],
                           [_dense(x + self.step * self.f_tau(x, self.tau))],
                           ["x", "tau", "params"], ["x_next"], {"cse": True})

    @cached_property
    def auxiliary(self) -> ca.Function | None:
        """(x, p, pdot, params) -> (h(x), c) with c = (df/dtau)^T dV/dx: the contraction
        constraint of subsystem j, dV/dx f(x, B^+ tau) <= dV/dx f(x, B^+ h), is
        sum_i c_i (tau_i - h_i) <= 0 with the earlier subsystems' forces fixed, the later ones
        at h (6.30e-6.32e); V's explicit time dependence cancels on both sides."""
        pr = self.problem
        if pr.auxiliary is None:
            return None
        law, V = pr.auxiliary
        x = pr.x_sym
        c = ca.mtimes(ca.jacobian(self.f_tau(x, self.tau), self.tau).T, ca.gradient(V, x))
        c = ca.substitute(c, self.tau, ca.DM.zeros(self.nforce, 1))  # affine: no tau left
        return ca.Function(f"{pr.name}_auxiliary", [x, pr.ref_sym, pr.ref_rate_sym,
                                                    pr.param_sym],
                           [_dense(law), _dense(c)], ["x", "p", "pdot", "params"],
                           ["h", "c"], {"cse": True})

    @cached_property
    def first_constraints(self) -> list:
        return constraints.of_stage(self.problem, "first")

    @cached_property
    def first_bounds(self) -> tuple[list[float], list[float]]:
        """The lower and upper bounds of every row of the first-stage constraints, stacked."""
        lo = [v for c in self.first_constraints for v in c.lower]
        hi = [v for c in self.first_constraints for v in c.upper]
        return lo, hi

    @cached_property
    def first_rows(self) -> ca.Function | None:
        """(x, p, params) -> (g0, G): the first-stage constraints, affine in the inputs, in the
        generalized forces, g(x, B^+ tau, p) = g0 + G tau (validated affine); each subproblem
        turns the rows into bounds on its first force (reference.py _first_interval)."""
        if not self.first_constraints:
            return None
        pr = self.problem
        u = ca.mtimes(ca.DM(self.B_pinv), self.tau)
        g = ca.vertcat(*[c.expr for c in self.first_constraints])
        g = ca.substitute(g, pr.u_sym, u)
        G = ca.jacobian(g, self.tau)
        g0 = ca.substitute(g, self.tau, ca.DM.zeros(self.nforce, 1))
        return ca.Function(f"{pr.name}_first_rows", [pr.x_sym, pr.ref_sym, pr.param_sym],
                           [_dense(g0), _dense(G)], ["x", "p", "params"], ["g0", "G"],
                           {"cse": True})

    @cached_property
    def first_input_rows(self) -> ca.Function | None:
        """(x, p, params) -> (g0, G): the first-stage constraints in the inputs themselves,
        g(x, u, p) = g0 + G u (validated affine): the rows A u_0 <= b of the centralized
        problem (nmpc, lmpc; reference.py _first_stage)."""
        if not self.first_constraints:
            return None
        pr = self.problem
        g = ca.vertcat(*[c.expr for c in self.first_constraints])
        G = ca.jacobian(g, pr.u_sym)
        g0 = ca.substitute(g, pr.u_sym, ca.DM.zeros(pr.nu, 1))
        return ca.Function(f"{pr.name}_first_input_rows", [pr.x_sym, pr.ref_sym, pr.param_sym],
                           [_dense(g0), _dense(G)], ["x", "p", "params"], ["g0", "G"],
                           {"cse": True})

    @cached_property
    def force_reference(self) -> ca.Function:
        """tau_d(p, pdot, params) of (6.29): the forces that make the owned states follow
        the reference, f_owned(x_d, B^+ tau_d) = xdot_d,owned, with x_d the state targets
        (Problem.reference_targets)."""
        pr = self.problem
        owned = [i for group in self.owned for i in group]
        targets = pr.reference_targets()
        xd = state_targets(pr)
        f = self.f_tau(xd, self.tau)
        fo = ca.vertcat(*[f[i] for i in owned])
        G = ca.jacobian(fo, self.tau)
        a = ca.substitute(fo, self.tau, ca.DM.zeros(self.nforce, 1))
        rate = ca.vertcat(*[pr.ref_rate_sym[targets[i]] for i in owned])
        tau_d = ca.solve(G, rate - a)
        return ca.Function(f"{pr.name}_force_reference", [pr.ref_sym, pr.ref_rate_sym,
                                                          pr.param_sym],
                           [_dense(tau_d)], ["p", "pdot", "params"], ["tau_d"], {"cse": True})


# ---- what the distributed solvers need of a problem -----------------------------------------
def state_targets(pr: Problem) -> ca.SX:
    """x_d: each state's target reference symbol (every state has one: checked)."""
    refs = pr.ref_sym
    return ca.vertcat(*[refs[k] for k in pr.reference_targets()])


def pseudo_inverse(B: np.ndarray) -> np.ndarray:
    """B^+ = B^T (B B^T)^-1 (the erratum of (4.11), (4.28), (6.24))."""
    return B.T @ np.linalg.inv(B @ B.T)


def _null_space(B: np.ndarray) -> np.ndarray:
    _, s, vt = np.linalg.svd(B)
    rank = int(np.sum(s > 1e-12 * s[0]))
    return vt[rank:].T


def check_decomposition(pr: Problem) -> None:
    """Raise ProblemError naming what makes a validated problem with an allocation unfit for
    the distributed solvers (the declarations themselves are checked by validation)."""
    if pr.allocation is None:
        raise ProblemError(f"problem {pr.name!r}: the distributed solvers need an "
                           "input allocation and subsystems (set_allocation, add_subsystem)")
    B = pr.allocation.B
    umax = pr.input_specs[0].upper
    for inp in pr.input_specs:
        if not (np.isfinite(inp.upper) and inp.lower == -inp.upper and inp.upper == umax):
            raise ProblemError(
                f"input {inp.name!r}: the allocation needs the same symmetric bound on every "
                f"input (|u_i| <= u_max, Proposition 1), got ({inp.lower}, {inp.upper})")
    # dynamics through B u only: df/du annihilates the null space of B
    null = _null_space(B)
    if null.size:
        jac = ca.Function("input_jacobian", [pr.x_sym, pr.u_sym, pr.param_sym, pr.dist_sym],
                          [ca.jacobian(pr.dynamics, pr.u_sym)])
        rng = np.random.default_rng(0)
        for _ in range(3):
            J = np.array(jac(rng.uniform(-1, 1, pr.nx), rng.uniform(-0.5, 0.5, pr.nu) * umax,
                             pr.default_parameters(), np.zeros(pr.ndist)))
            if np.max(np.abs(J @ null)) > 1e-9 * (1.0 + np.max(np.abs(J))):
                raise ProblemError("dynamics: depend on the inputs other than through the "
                                   "generalized forces B u; write them in terms of B u")
    if pr.discretization != "euler":
        raise ProblemError(f"discretization {pr.discretization!r}: distributed NMPC predicts "
                           "with explicit Euler (6.21b); use discretization='euler'")
    if ca.depends_on(ca.gradient(pr.stage_cost, pr.u_sym), pr.x_sym):
        raise ProblemError("stage cost: mixes states and inputs (its cross derivative in x "
                           "and u is not zero); distributed NMPC splits it into a state part "
                           "and the subproblems' force weights")
    if pr.auxiliary is not None:
        _, V = pr.auxiliary
        dec = Decomposition(pr)
        vdot = ca.dot(ca.gradient(V, pr.x_sym), dec.f_tau(pr.x_sym, dec.tau))
        if ca.depends_on(ca.jacobian(vdot, dec.tau), dec.tau):
            raise ProblemError("Lyapunov function: dV/dx f(x, B^+ tau) is not affine in the "
                               "forces, so the contraction constraint is not affine in the "
                               "subproblem's input; the dynamics must be affine in tau")
        _check_force_reference(pr, dec)


def _check_force_reference(pr: Problem, dec: Decomposition) -> None:
    owned = [i for group in dec.owned for i in group]
    missing = [s for s, k in zip(pr.state_names, pr.reference_targets()) if k is None]
    if missing:
        raise ProblemError(f"auxiliary law: mDMPC weights the forces against tau_d (6.29), "
                           f"which needs a reference for every state; {', '.join(missing)} "
                           "ha" + ("s" if len(missing) == 1 else "ve") + " none (declare "
                           "references(..., states=[...]))")
    if len(owned) != dec.nforce:
        raise ProblemError(f"subsystems: own {len(owned)} states for {dec.nforce} forces; "
                           "tau_d (6.29) needs exactly one owned state per force")
    sc = next(iter(pr.scenarios.values()))
    t = ca.SX.sym("t")
    p = scenario_reference_exprs(pr, sc, t)
    p0 = np.array(ca.Function("r", [t], [p])(0.0)).ravel()
    f = dec.f_tau(state_targets(pr), dec.tau)
    G = ca.Function("G", [pr.ref_sym, pr.param_sym], [ca.jacobian(ca.vertcat(
        *[f[i] for i in owned]), dec.tau)])(p0, pr.default_parameters())
    if np.linalg.cond(np.array(G)) > 1e12:
        raise ProblemError("subsystems: the owned states' dynamics do not determine the "
                           "forces (d f_owned / d tau is singular), so tau_d (6.29) is "
                           "undefined; each subsystem must own the state its force drives")
