"""Derivative construction: CasADi functions of the discretized OCP, shared by every backend.

Discretization in increment form x_{i+1} = x_i + dtau * Phi(x_i, u_i, p_i, dtau) (explicit
Euler: Phi = f; RK4: the classical weighted slope). The stage Hamiltonian is
H_i = l(x_i, u_i, p_i) + lambda_{i+1}^T Phi(x_i, u_i, p_i, dtau), so that

    lambda_N = g_x(x_N, p_N)^T
    lambda_i = lambda_{i+1} + dtau * H_x^T          (SPEC 5.1 for Euler)
    F_i      = H_u^T                                 (= dJ/du_i / dtau, exactly)

with J = sum_i dtau * l_i + g(x_N). The residual function F0 is one whole-horizon SX function
with common subexpressions merged (sin/cos of a stage are shared between the forward sweep and
the adjoint). Input-bound barriers are not part of F0: each solver treats bounds its own way
(barrier, primal-dual, hard bounds in the oracle). The general constraints are: their cost
terms (derive/constraints.py) are part of the stage costs here, those of "first" constraints
of stage 0 only; hard_terms=False leaves the hard ones out (the oracle's exact mode).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca

from ..problem import Problem, Scenario
from ..problem.validation import scenario_reference_exprs
from . import constraints


@dataclass
class OcpFunctions:
    """CasADi functions of one problem at one horizon length."""

    problem: Problem
    hard_terms: bool = True  # the hard constraints' barriers in the costs
    merit: bool = True  # the hard equalities' L1 merit in the cost J (the solver's line search)

    @property
    def N(self) -> int:
        return self.problem.N

    # ---- costs with the constraints' terms --------------------------------------------------
    @cached_property
    def stage_cost(self) -> ca.SX:
        return self.problem.stage_cost + constraints.stage_term(self.problem, "path",
                                                                self.hard_terms)

    @cached_property
    def first_stage_cost(self) -> ca.SX | None:
        """The cost of stage 0 where first-stage constraints add to it, else None."""
        if not constraints.of_stage(self.problem, "first"):
            return None
        return self.stage_cost + constraints.stage_term(self.problem, "first", self.hard_terms)

    @cached_property
    def terminal_cost(self) -> ca.SX:
        return self.problem.terminal_cost + constraints.stage_term(self.problem, "terminal",
                                                                   self.hard_terms)

    # ---- model ------------------------------------------------------------------------------
    @cached_property
    def _f_nominal(self) -> ca.SX:
        """Continuous dynamics with the disturbances set to zero (the controller's model)."""
        pr = self.problem
        if pr.ndist == 0:
            return pr.dynamics
        return ca.substitute(pr.dynamics, pr.dist_sym, ca.DM.zeros(pr.ndist, 1))

    @cached_property
    def _model(self) -> ca.Function:
        """f(x, u, p, params): the controller's model as a function (what the discretizations
        evaluate)."""
        pr = self.problem
        return ca.Function("f", [pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym],
                           [self._f_nominal])

    @cached_property
    def plant(self) -> ca.Function:
        """xdot = f(x, u, params, disturbance) for the simulated plant."""
        pr = self.problem
        dist = pr.dist_sym if pr.ndist else ca.SX.sym("w", 0)
        return ca.Function(f"{pr.name}_plant", [pr.x_sym, pr.u_sym, pr.param_sym, dist],
                           [ca.densify(pr.dynamics)],
                           ["x", "u", "params", "disturbance"], ["xdot"])

    @cached_property
    def increment(self) -> ca.Function:
        """Phi(x, u, p, dtau, params) of x_next = x + dtau * Phi."""
        pr = self.problem
        x, u, p, th = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym
        dtau = ca.SX.sym("dtau")
        f = self._model
        phi = f(x, u, p, th) if pr.discretization == "euler" else \
            rk4_slope(f, x, u, p, th, dtau)
        return ca.Function("Phi", [x, u, p, dtau, th], [ca.densify(phi)],
                           ["x", "u", "p", "dtau", "params"],
                           ["phi"])

    @cached_property
    def _stage_functions(self):
        pr = self.problem
        x, u, p, th, w = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        dtau = ca.SX.sym("dtau")
        phi = self.increment(x, u, p, dtau, th)
        fwd = ca.Function("fwd", [x, u, p, dtau, th], [x + dtau * phi])
        adj, ell = self._stage_pair(self.stage_cost, "")
        gx = ca.Function("gx", [x, p, th, w], [ca.gradient(self.terminal_cost, x)])
        g = ca.Function("g", [x, p, th, w], [self.terminal_cost])
        return fwd, adj, gx, ell, g

    def _stage_pair(self, ell_expr: ca.SX, suffix: str):
        """(adjoint, cost) functions of a stage whose cost is ell_expr."""
        pr = self.problem
        x, u, p, th, w = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        dtau = ca.SX.sym("dtau")
        lam = ca.SX.sym("lam", pr.nx)
        H = ell_expr + ca.dot(lam, self.increment(x, u, p, dtau, th))
        adj = ca.Function(f"adj{suffix}", [x, u, lam, p, dtau, th, w],
                          [lam + dtau * ca.gradient(H, x), ca.gradient(H, u)])
        return adj, ca.Function(f"l{suffix}", [x, u, p, th, w], [ell_expr])

    @cached_property
    def _first_stage_functions(self):
        """(adjoint, cost) of stage 0: those of every stage unless first-stage constraints
        add to its cost."""
        if self.first_stage_cost is None:
            return self._stage_functions[1], self._stage_functions[3]
        return self._stage_pair(self.first_stage_cost, "0")

    def stage(self, i: int):
        """(adjoint, cost) of stage i."""
        return self._first_stage_functions if i == 0 else \
            (self._stage_functions[1], self._stage_functions[3])

    # ---- whole horizon ----------------------------------------------------------------------
    @cached_property
    def _horizon_symbols(self):
        pr = self.problem
        U = ca.SX.sym("U", pr.nu * self.N)
        x0 = ca.SX.sym("x0", pr.nx)
        P = ca.SX.sym("P", pr.nref * (self.N + 1))
        dtau = ca.SX.sym("dtau")
        return U, x0, P, dtau, pr.param_sym, pr.weight_sym

    def blocks(self, U, P):
        """The stage inputs u_0..u_{N-1} and stage references p_0..p_N of U and P."""
        pr = self.problem
        us = [U[pr.nu * i: pr.nu * (i + 1)] for i in range(self.N)]
        ps = [P[pr.nref * i: pr.nref * (i + 1)] for i in range(self.N + 1)]
        return us, ps

    def forward_states(self, U, x0, P, dtau, th):
        """The predicted states x_0..x_N (symbolic in U, x0, P, dtau, params)."""
        fwd = self._stage_functions[0]
        us, ps = self.blocks(U, P)
        xs = [x0]
        for i in range(self.N):
            xs.append(fwd(xs[i], us[i], ps[i], dtau, th))
        return xs

    @cached_property
    def residual(self) -> ca.Function:
        """F0(U, x0, P, dtau, params, weights): stacked H_u^T of every stage, no barrier."""
        U, x0, P, dtau, th, w = self._horizon_symbols
        _, _, gx, _, _ = self._stage_functions
        us, ps = self.blocks(U, P)
        xs = self.forward_states(U, x0, P, dtau, th)
        lam = gx(xs[self.N], ps[self.N], th, w)
        F = [None] * self.N
        for i in reversed(range(self.N)):
            lam, F[i] = self.stage(i)[0](xs[i], us[i], lam, ps[i], dtau, th, w)
        return ca.Function(f"{self.problem.name}_residual", [U, x0, P, dtau, th, w],
                           [ca.densify(ca.vertcat(*F))],
                           ["U", "x0", "P", "dtau", "params", "weights"],
                           ["F"], {"cse": True})

    @cached_property
    def cost(self) -> ca.Function:
        """J(U, x0, P, dtau, params, weights) = sum dtau * l_i + g(x_N), no barrier."""
        U, x0, P, dtau, th, w = self._horizon_symbols
        _, _, _, _, g = self._stage_functions
        us, ps = self.blocks(U, P)
        xs = self.forward_states(U, x0, P, dtau, th)
        J = g(xs[self.N], ps[self.N], th, w) + self._merit(xs, us, ps, dtau, th)
        for i in range(self.N):
            J += dtau * self.stage(i)[1](xs[i], us[i], ps[i], th, w)
        return ca.Function(f"{self.problem.name}_cost", [U, x0, P, dtau, th, w], [ca.densify(J)],
                           ["U", "x0", "P", "dtau", "params", "weights"], ["J"], {"cse": True})

    def _merit(self, xs, us, ps, dtau, th) -> ca.SX:
        """dtau times the hard equalities' L1 merit (constraints.equality_l1), 0 without."""
        if not self.merit or not constraints.hard_equalities(self.problem):
            return ca.SX(0)
        return dtau * constraints.equality_l1(self.problem, xs, us, ps, th)

    @cached_property
    def has_hard_equalities(self) -> bool:
        """Whether the problem declares hard equalities (then residual_lin also returns their
        L1 merit E, which the line search's slope takes)."""
        return bool(constraints.hard_equalities(self.problem))

    # ---- the same passes stage by stage (the stagewise layout: called in a C loop) ----------
    @cached_property
    def stage_step(self) -> ca.Function:
        """(x, u, p, dtau, params, weights) -> (x_next, l): one stage of the prediction and its
        cost (the terms the whole-horizon functions sum as J = g + sum dtau l_i)."""
        return self._stage_step(False)

    @cached_property
    def stage_lin(self) -> ca.Function:
        """(x, u, p, dtau, params, weights) -> (x_next, l, A_nz, B_nz): stage_step with the
        stage's Jacobians (the stage of residual_lin's forward pass)."""
        return self._stage_lin(False)

    @cached_property
    def stage_adjoint(self) -> ca.Function:
        """(x, u, lam_next, p, dtau, params, weights) -> (lam, F): one stage of the costate
        recursion and its H_u (the stage of the residual's backward pass)."""
        return self._stage_adjoint(False)

    @cached_property
    def first_stage_loops(self) -> list[ca.Function]:
        """stage_step, stage_lin and stage_adjoint of stage 0 where first-stage constraints add
        to its cost (named ..._first), else none."""
        if self.first_stage_cost is None:
            return []
        return [self._stage_step(True), self._stage_lin(True), self._stage_adjoint(True)]

    def _stage_step(self, first: bool) -> ca.Function:
        pr = self.problem
        x, u, p, th, w = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        dtau = ca.SX.sym("dtau")
        fwd = self._stage_functions[0]
        ell = self.stage(0 if first else 1)[1]
        return ca.Function(f"{pr.name}_stage_step{'_first' if first else ''}",
                           [x, u, p, dtau, th, w],
                           [ca.densify(fwd(x, u, p, dtau, th)), ca.densify(ell(x, u, p, th, w))],
                           ["x", "u", "p", "dtau", "params", "weights"], ["x_next", "l"],
                           {"cse": True})

    def _stage_lin(self, first: bool) -> ca.Function:
        pr = self.problem
        x, u, p, th, w = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        dtau = ca.SX.sym("dtau")
        fwd = self._stage_functions[0]
        ell = self.stage(0 if first else 1)[1]
        d, _, A, B = self._linear_stage
        jac = ca.Function("stage_jacobians", [x, u, p, d, th], [nonzeros(A), nonzeros(B)])
        a, b = jac(x, u, p, dtau, th)
        return ca.Function(f"{pr.name}_stage_lin{'_first' if first else ''}",
                           [x, u, p, dtau, th, w],
                           [ca.densify(fwd(x, u, p, dtau, th)), ca.densify(ell(x, u, p, th, w)),
                            ca.densify(a), ca.densify(b)],
                           ["x", "u", "p", "dtau", "params", "weights"],
                           ["x_next", "l", "A", "B"], {"cse": True})

    def _stage_adjoint(self, first: bool) -> ca.Function:
        pr = self.problem
        x, u, p, th, w = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        dtau, lam = ca.SX.sym("dtau"), ca.SX.sym("lam", pr.nx)
        adj = self.stage(0 if first else 1)[0]
        lam_new, F = adj(x, u, lam, p, dtau, th, w)
        return ca.Function(f"{pr.name}_stage_adjoint{'_first' if first else ''}",
                           [x, u, lam, p, dtau, th, w],
                           [ca.densify(lam_new), ca.densify(F)],
                           ["x", "u", "lam_next", "p", "dtau", "params", "weights"],
                           ["lam", "F"], {"cse": True})

    @cached_property
    def equality_merit(self) -> ca.Function | None:
        """(X, U, P, dtau, params) -> (M, E): the hard equalities' L1 merit E of a plan (its
        states x_0..x_N and inputs) and M = dtau E, the term the whole-horizon cost and
        residual_lin add to J (the stagewise layout's share of them; M = 0 without the
        merit); None without hard equalities."""
        if not self.has_hard_equalities:
            return None
        pr = self.problem
        U, _, P, dtau, th, _ = self._horizon_symbols
        X = ca.SX.sym("X", pr.nx * (self.N + 1))
        xs = [X[pr.nx * i: pr.nx * (i + 1)] for i in range(self.N + 1)]
        us, ps = self.blocks(U, P)
        E = constraints.equality_l1(pr, xs, us, ps, th)
        return ca.Function(f"{pr.name}_equality_merit", [X, U, P, dtau, th],
                           [ca.densify(dtau * E if self.merit else ca.SX(0)), ca.densify(E)],
                           ["X", "U", "P", "dtau", "params"], ["M", "E"], {"cse": True})

    @cached_property
    def terminal(self) -> ca.Function:
        """(x_N, p_N, params, weights) -> (g, g_x): the terminal cost and the last costate."""
        pr = self.problem
        x, p, th, w = pr.x_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        _, _, gx, _, g = self._stage_functions
        return ca.Function(f"{pr.name}_terminal", [x, p, th, w],
                           [ca.densify(g(x, p, th, w)), ca.densify(gx(x, p, th, w))],
                           ["x", "p", "params", "weights"], ["g", "gx"], {"cse": True})

    @cached_property
    def violation(self) -> ca.Function | None:
        """(U, x0, P, dtau, params, weights) -> (hard, soft): the largest violation of the hard
        and of the soft general constraints over the predicted horizon (path constraints at
        stages 0..N-1, first at stage 0, terminal at x_N), each in its own units; None when
        the problem has no general constraint."""
        pr = self.problem
        if not pr.general_constraints:
            return None
        U, x0, P, dtau, th, w = self._horizon_symbols
        us, ps = self.blocks(U, P)
        xs = self.forward_states(U, x0, P, dtau, th)
        worst = {True: ca.SX(0), False: ca.SX(0)}
        for c in pr.general_constraints:
            for _, g in constraints.along(pr, c, xs, us, ps, th):
                worst[c.soft is None] = ca.fmax(worst[c.soft is None],
                                                constraints.violation(c, g))
        return ca.Function(f"{pr.name}_violation", [U, x0, P, dtau, th, w],
                           [worst[True], worst[False]],
                           ["U", "x0", "P", "dtau", "params", "weights"], ["hard", "soft"],
                           {"cse": True})

    @cached_property
    def constraint_pull(self) -> ca.Function | None:
        """(U, x0, P, dtau, params, weights) -> F: the residual of the hard constraints alone,
        each pulling at its barrier's slope at the boundary on every stage it holds on; the
        scale of the residual an active hard constraint gives (the automatic residual bound
        takes it). None when the problem has no hard general constraint."""
        pr = self.problem
        hard = [c for c in pr.general_constraints if c.soft is None]
        if not hard:
            return None
        U, x0, P, dtau, th, w = self._horizon_symbols
        us, ps = self.blocks(U, P)
        xs = self.forward_states(U, x0, P, dtau, th)
        J = ca.SX(0)
        for c in hard:
            weight = 1 if c.stage == "terminal" else dtau  # J = g(x_N) + sum dtau l_i
            for _, g in constraints.along(pr, c, xs, us, ps, th):
                J += weight * constraints.boundary_pull(c, g)
        return ca.Function(f"{pr.name}_constraint_pull", [U, x0, P, dtau, th, w],
                           [ca.densify(ca.gradient(J, U) / dtau)],
                           ["U", "x0", "P", "dtau", "params", "weights"], ["F"], {"cse": True})

    @cached_property
    def sample_prediction(self) -> ca.Function:
        """(x, u, p, h, params) -> the model's state after a sample of length h from x with u
        and p held, by one classical RK4 step whatever the OCP's discretization (the split
        update's predicted state: off the latency path, and its error is what the feedback
        must correct)."""
        pr = self.problem
        h = ca.SX.sym("h")
        x, u, p, th = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym
        return ca.Function(f"{pr.name}_sample_prediction", [x, u, p, h, th],
                           [ca.densify(x + h * rk4_slope(self._model, x, u, p, th, h))],
                           ["x", "u", "p", "h", "params"], ["x_next"], {"cse": True})

    @cached_property
    def predicted_states(self) -> ca.Function:
        """X(U, x0, P, dtau, params): the predicted states x_0..x_N, stacked."""
        U, x0, P, dtau, th, _ = self._horizon_symbols
        xs = self.forward_states(U, x0, P, dtau, th)
        return ca.Function(f"{self.problem.name}_predict", [U, x0, P, dtau, th],
                           [ca.densify(ca.vertcat(*xs))], ["U", "x0", "P", "dtau", "params"],
                           ["X"])

    @cached_property
    def fallback(self) -> ca.Function | None:
        """u = law(x, p, pdot, params), or None if the problem declares no fallback law. With
        hard equalities on the inputs of stage 0 (path and first-stage ones that use inputs:
        the rows its plan keeps at the measured state), the law's output projected onto them
        by one Gauss-Newton step, u - Cu' (Cu Cu')^-1 c(x, u): exact for rows linear in the
        inputs, so an input coupling holds while the law stands in for the plan."""
        pr = self.problem
        if pr.fallback is None:
            return None
        u = pr.fallback
        mixed, _ = self.stage_equalities(0)
        if mixed:
            rows = ca.vertcat(*[c.expr - ca.DM(list(c.lower)) for c in mixed])
            c_at = ca.Function("rows", [pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym],
                               [rows, ca.jacobian(rows, pr.u_sym)])
            c, Cu = c_at(pr.x_sym, u, pr.ref_sym, pr.param_sym)
            L, d = ldl_factor(ca.mtimes(Cu, Cu.T))
            u = u - ca.mtimes(Cu.T, ldl_apply(L, d, c))
        return ca.Function(f"{pr.name}_fallback", [pr.x_sym, pr.ref_sym, pr.ref_rate_sym,
                                                  pr.param_sym], [ca.densify(u)],
                           ["x", "p", "pdot", "params"], ["u"], {"cse": True})

    @cached_property
    def hold(self) -> ca.Function | None:
        """held(x, params): the sample values at the measured state x, in the order of
        Problem.held_values (they go to params at those indices); None if there are none."""
        pr = self.problem
        held = pr.held_values
        if not held:
            return None
        return ca.Function(f"{pr.name}_hold", [pr.x_sym, pr.param_sym],
                           [ca.densify(ca.vertcat(*[e for _, _, e in held]))],
                           ["x", "params"], ["held"], {"cse": True})

    @cached_property
    def output_errors(self) -> ca.Function | None:
        """errors(x, p, params): the problem's output errors (Problem.output_errors) at one
        sample, for the reports' MSE; None if it declares none."""
        pr = self.problem
        if not pr.output_errors:
            return None
        return ca.Function(f"{pr.name}_output_errors", [pr.x_sym, pr.ref_sym, pr.param_sym],
                           [ca.densify(ca.vertcat(*[e for _, e in pr.output_errors]))],
                           ["x", "p", "params"], ["e"], {"cse": True})

    # ---- references -------------------------------------------------------------------------
    def reference(self, scenario: Scenario, name: str) -> ca.Function:
        """(p, pdot)(t): the scenario's reference and its exact time derivative."""
        t = ca.SX.sym("t")
        p = scenario_reference_exprs(self.problem, scenario, t)
        return ca.Function(name, [t], [ca.densify(p), ca.densify(ca.jacobian(p, t))], ["t"],
                           ["p", "pdot"], {"cse": True})

    # ---- distributed NMPC -------------------------------------------------------------------
    @cached_property
    def decomposition(self):
        """The distributed view (subsystem instances, assumed step, auxiliary law); the
        problem must declare an input allocation."""
        from .decomposition import Decomposition
        return Decomposition(self.problem)

    # ---- Gauss-Newton step: linearization and the Riccati stage functions -------------------
    @cached_property
    def _linear_stage(self):
        """x_next = x + dtau Phi and its Jacobians A = dx_next/dx, B = dx_next/du, with their
        structural sparsity (only the nonzeros travel between the functions)."""
        pr = self.problem
        x, u, p, th = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym
        dtau = ca.SX.sym("dtau")
        x_next = x + dtau * self.increment(x, u, p, dtau, th)
        A, B = ca.jacobian(x_next, x), ca.jacobian(x_next, u)
        return dtau, x_next, A, B

    def jacobian_matrices(self, dtau: ca.SX, Anz: ca.SX, Bnz: ca.SX) -> tuple[ca.SX, ca.SX]:
        """A and B from their nonzeros Anz, Bnz, except that a nonzero which depends on the
        step dtau alone (the 1 of a kinematic state, the dtau of an integrator chain) is that
        expression of `dtau`: the Riccati functions then skip its products."""
        d, _, A, B = self._linear_stage
        out = []
        for M, nz in ((A, Anz), (B, Bnz)):
            exprs = ca.substitute(M, d, dtau).nonzeros()
            free = [ca.symvar(ca.SX(e)) for e in exprs]
            vals = [e if all(ca.is_equal(v, dtau) for v in f) else nz[i]
                    for i, (e, f) in enumerate(zip(exprs, free))]
            out.append(ca.SX(M.sparsity(), ca.vertcat(*vals) if vals else ca.SX(0, 1)))
        return out[0], out[1]

    @property
    def jacobian_sparsity(self) -> tuple[ca.Sparsity, ca.Sparsity]:
        """The structural sparsity of A and B (their nonzeros are stored column by column)."""
        _, _, A, B = self._linear_stage
        return A.sparsity(), B.sparsity()

    @cached_property
    def residual_lin(self) -> ca.Function:
        """(U, x0, P, dtau, params, weights) -> (F0, J, X, L, A_nz, B_nz[, E]): the residual,
        the cost, the predicted states x_0..x_N, the costates lambda_1..lambda_N and the
        nonzeros of every stage's A and B, in one whole-horizon function (what the Newton step
        of the gauss_newton update linearizes about); with hard equalities also E, their L1
        merit over dtau (J holds dtau E): along a Newton step, which zeroes their
        linearization, the merit's slope is dtau (G . step - E)."""
        pr = self.problem
        U, x0, P, dtau, th, w = self._horizon_symbols
        _, _, gx, _, g = self._stage_functions
        us, ps = self.blocks(U, P)
        xs = self.forward_states(U, x0, P, dtau, th)
        d, _, A, B = self._linear_stage
        E = constraints.equality_l1(pr, xs, us, ps, th) if self.has_hard_equalities else None
        J = g(xs[self.N], ps[self.N], th, w) + (dtau * E if E is not None and self.merit else 0)
        for i in range(self.N):
            J += dtau * self.stage(i)[1](xs[i], us[i], ps[i], th, w)
        jac = ca.Function("stage_jacobians", [pr.x_sym, pr.u_sym, pr.ref_sym, d, pr.param_sym],
                          [nonzeros(A), nonzeros(B)])
        Anz, Bnz = [], []
        for i in range(self.N):
            a, b = jac(xs[i], us[i], ps[i], dtau, th)
            Anz.append(a)
            Bnz.append(b)
        lams = [None] * (self.N + 1)
        lams[self.N] = gx(xs[self.N], ps[self.N], th, w)
        F = [None] * self.N
        for i in reversed(range(self.N)):
            lams[i], F[i] = self.stage(i)[0](xs[i], us[i], lams[i + 1], ps[i], dtau, th, w)
        merit = [ca.densify(E)] if E is not None else []
        return ca.Function(f"{pr.name}_residual_lin", [U, x0, P, dtau, th, w],
                           [ca.densify(ca.vertcat(*F)), ca.densify(J),
                            ca.densify(ca.vertcat(*xs)), ca.densify(ca.vertcat(*lams[1:])),
                            ca.densify(ca.vertcat(*Anz)), ca.densify(ca.vertcat(*Bnz))] + merit,
                           ["U", "x0", "P", "dtau", "params", "weights"],
                           ["F", "J", "X", "L", "A", "B"] + ["E"][:len(merit)], {"cse": True})

    def terminal_hessian(self, hessian: str = "gauss_newton", prefix: str = "") -> ca.Function:
        """(x_N, p_N, params, weights, dtau) -> g_xx / dtau (convexified for the exact
        Hessian), upper triangle packed row by row: the start of the Riccati recursion.
        `prefix` names a second set of the Riccati functions (the init's: "init_")."""
        return self._riccati_functions(hessian, False, prefix)[0]

    def riccati_backward(self, hessian: str = "gauss_newton", factors: bool = False,
                         prefix: str = "") -> ca.Function:
        """One backward step of the Riccati recursion of the LQ model of the optimality
        system, factorization and solve fused (each factor is used once):

            Ruu = R + diag(Sigma) + B' P B,  Rux = S' + B' P A
            K = -Ruu^-1 Rux,  k = -Ruu^-1 (B' p - r)
            p <- A' p + Rux' k,  P <- Q + A' P A + Rux' K

        Q, S, R: for "gauss_newton" the stage cost's Hessian blocks at (x, u); for "exact" the
        Hessian of the stage Hamiltonian H = l + lambda' Phi (lambda the costate of the next
        stage), made positive semidefinite by the Gershgorin shift (each diagonal entry raised
        to the sum of the magnitudes off the diagonal of its row), so that P stays positive
        semidefinite whatever the curvature of the model, except on a stage where the shift
        would freeze an input, which takes the cost's Hessian (`unfrozen`; not with
        `factors`, the chord steps'); for "blend" the cost's Hessian plus
        the largest share of BLEND_SHARES of the model's curvature lambda' Phi'' that leaves
        the stage (with diag(Sigma) on the inputs) at least BLEND_KEEP of its convex
        curvature in every direction (0 where none does); in all, the general constraints'
        terms enter by their Gauss-Newton curvature (constraints.stage_curvature). Ruu is
        factored by an LDL' with pivots floored at 1e-10 of its largest diagonal entry. P
        packed (upper triangle, row by row); A, B by their nonzeros. With `factors`, also
        the factor LD of Ruu (packed by pack_factor) and, with hard equalities, the factor EF
        of the stage's rows (equality_factor_size), for the chord steps of
        riccati_backward_vector."""
        return self._riccati_functions(hessian, factors, prefix)[1]

    @cached_property
    def state_equality_rows(self) -> bool:
        """Whether the Riccati stage functions take the next stage's predicted state and
        reference (x_ahead, ref_ahead): the rows of hard equalities on states alone."""
        return any(constraints.on_states_only(self.problem, c)
                   for c in constraints.hard_equalities(self.problem))

    def stage_equalities(self, i: int | None) -> tuple[list, list]:
        """The hard equality rows of stage i's Riccati function (None: of the stages that
        share riccati_backward): (mixed, ahead), mixed the equalities that use inputs (path;
        first on stage 0), ahead (c, k) the ones on states alone, of relative degree k,
        whose rows the stage keeps at x_{i+k} as functions of x_{i+1}: a path one while
        i <= N - k (it holds on x_k..x_N), a first-stage one on stage 0 (at x_k), a terminal
        one on stage N - k."""
        pr, N = self.problem, self.N
        mixed, ahead = [], []
        for c in constraints.hard_equalities(pr):
            if not constraints.on_states_only(pr, c):
                if c.stage == "path" or (c.stage == "first" and i == 0):
                    mixed.append(c)
                continue
            k = constraints.state_degree(pr, c)
            keep = {"path": i is None or i <= N - k, "first": i == 0,
                    "terminal": i is not None and i == N - k}[c.stage]
            if keep:
                ahead.append((c, k))
        return mixed, ahead

    @cached_property
    def coupled_stages(self) -> int:
        """How many stages from stage 0 on have hard equalities on their inputs (path ones:
        all N; first-stage ones alone: 1; 0 without): the solver's safeguard scales such a
        stage's step as one, so that a linear coupling of its inputs survives a clip."""
        return next((i + 1 for i in reversed(range(self.N)) if self.stage_equalities(i)[0]), 0)

    @cached_property
    def riccati_stages(self) -> dict[int, str]:
        """The stages whose Riccati stage function is their own, with its name suffix ("first"
        for stage 0, "last" for N-1, "last_j" for N-j): stage 0 where first-stage
        constraints add to its cost, and every stage whose rows (stage_equalities) are not
        those of the stages that share riccati_backward."""
        def rows(i):
            mixed, ahead = self.stage_equalities(i)
            return [id(c) for c in mixed], [(id(c), k) for c, k in ahead]

        N, shared = self.N, rows(None)
        own = {i for i in range(N) if rows(i) != shared}
        own |= {0} if constraints.of_stage(self.problem, "first") else set()
        return {i: "first" if i == 0 else "last" if i == N - 1 else f"last_{N - i}"
                for i in sorted(own)}

    def riccati_backward_own(self, hessian: str = "gauss_newton", factors: bool = False,
                             prefix: str = "") -> dict[int, ca.Function]:
        """riccati_backward of each stage of riccati_stages, with its own rows
        (stage_equalities) and, on stage 0, the first-stage constraints' terms; its
        `ref_ahead` takes as many references from ref_{i+1} on as its rows' largest
        relative degree (the C passes the same pointer into the stage references)."""
        return self._riccati_functions(hessian, factors, prefix)[2]

    def _riccati_functions(self, hessian: str, factors: bool = False, prefix: str = ""):
        cache = self.__dict__.setdefault("_riccati_cache", {})
        if (hessian, factors, prefix) not in cache:
            cache[hessian, factors, prefix] = self._make_riccati_functions(hessian, factors,
                                                                           prefix)
        return cache[hessian, factors, prefix]

    def _equality_rows(self, i, x_ahead, p_ahead, dtau, A, B):
        """(Cx, Cu, c) of the hard equalities on stage i (stage_equalities) in the problem's
        x, u, ref, params: a mixed one by its own Jacobians, one on states of degree k at
        x_{i+k} as a function of x_{i+1} = x_ahead (k - 1 model steps on, p_ahead the
        references ref_{i+1}..), by its Jacobian at x_{i+1} times A and B."""
        pr = self.problem
        x, u, th = pr.x_sym, pr.u_sym, pr.param_sym
        mixed, state = self.stage_equalities(i)
        Cx, Cu, vals = [], [], []
        for c in mixed:
            g = c.expr - ca.DM(list(c.lower))
            Cx.append(ca.jacobian(g, x))
            Cu.append(ca.jacobian(g, u))
            vals.append(g)
        if state:  # at the next stage's predicted state and references
            g = ca.vertcat(*[constraints.ahead_rows(pr, c, self.increment, k, x_ahead,
                                                    p_ahead, th, dtau) for c, k in state])
            D = ca.jacobian(g, x_ahead)
            Cx.append(ca.mtimes(D, A))
            Cu.append(ca.mtimes(D, B))
            vals.append(g)
        if not vals:
            return ca.SX(0, pr.nx), ca.SX(0, pr.nu), ca.SX(0, 1)
        return ca.vertcat(*Cx), ca.vertcat(*Cu), ca.vertcat(*vals)

    def equality_row_count(self, i: int | None) -> int:
        """The number of hard equality rows stage i's Riccati function keeps (None: the
        stages that share riccati_backward)."""
        mixed, state = self.stage_equalities(i)
        return sum(c.expr.numel() for c in mixed) + sum(c.expr.numel() for c, _ in state)

    def equality_factor_size(self, i: int | None) -> int:
        """The length of the factor EF of stage i's rows (riccati_backward with factors):
        Ruu^-1 Cu' (nu x m), the LDL' factor of W = Cu Ruu^-1 Cu' and W^-1 (Cx - Cu Ruu^-1
        Rux) (m x nx); 1 (unused) without rows."""
        m, nx, nu = self.equality_row_count(i), self.problem.nx, self.problem.nu
        return nu * m + m * (m + 1) // 2 + m * nx if m else 1

    def _make_riccati_functions(self, hessian: str, factors: bool, prefix: str = ""):
        if hessian not in HESSIANS:
            raise ValueError(f"hessian {hessian!r}")
        pr = self.problem
        nx, nu = pr.nx, pr.nu
        x, u, p, th, w = pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym, pr.weight_sym
        dtau = ca.SX.sym("dtau")
        spA, spB = self.jacobian_sparsity
        Anz, Bnz = ca.SX.sym("A", spA.nnz()), ca.SX.sym("B", spB.nnz())
        A, B = self.jacobian_matrices(dtau, Anz, Bnz)
        lam = ca.SX.sym("lam", nx)
        Pp = ca.SX.sym("P", nx * (nx + 1) // 2)
        pv = ca.SX.sym("p", nx)
        Sigma, r = ca.SX.sym("Sigma", nu), ca.SX.sym("r", nu)
        Pm = unpack_upper(Pp, nx)
        z = ca.vertcat(x, u)

        def convexified(cost, v, model=None, stages=()):
            """exact: the Gershgorin-shifted Hessian of the Lagrangian of the cost and the
            model, the cost's where the shift would freeze an input; gauss_newton: the
            cost's own Hessian; blend: the cost's plus a share of the model's
            (riccati_backward). Plus the Gauss-Newton curvature of the constraint terms on
            `stages` (constraints.stage_curvature: positive semidefinite, and along a curved
            constraint's boundary no stiffer than the cost makes it)."""
            terms = sum((constraints.stage_curvature(pr, st, v, self.hard_terms)
                         for st in stages if constraints.of_stage(pr, st)),
                        ca.SX(v.numel(), v.numel()))
            if hessian == "exact" and (model is None or factors):
                # the chord steps keep the unguarded shift: with the guard they lose 10 more
                # of the zoo's 110 cases (docs/cgmres.md)
                out = gershgorin_psd(ca.hessian(cost + (0 if model is None else model), v)[0])
            elif hessian == "exact":
                # the inputs' other curvature in the step: bounds, constraints, B'PB
                inputs = ca.diag(terms)[nx:] + Sigma + ca.diag(ca.mtimes(ca.mtimes(B.T, Pm), B))
                out = unfrozen(ca.hessian(cost + model, v)[0], ca.hessian(cost, v)[0],
                               ca.hessian(model, v)[0], ca.vertcat(ca.SX(nx, 1), inputs))
            else:
                out = ca.hessian(cost, v)[0]
            out = out + terms
            if hessian != "blend" or model is None:
                return out
            # the largest share of the model's curvature that leaves the stage (with the
            # barrier's curvature on the inputs) at least BLEND_KEEP of its convex curvature
            # in every direction: C + a M >= keep C, C = out + barrier
            curvature = ca.hessian(model, v)[0]
            convex = out + ca.diagcat(ca.SX(nx, nx), ca.diag(Sigma))
            share = ca.SX(0)
            for alpha in reversed(BLEND_SHARES):
                test = is_psd(convex + alpha / (1 - BLEND_KEEP) * curvature)
                share = ca.if_else(test, alpha, share)
            return out + share * curvature

        model = ca.dot(lam, self.increment(x, u, p, dtau, th))

        # a state equality's rows are taken at the next stage's predicted state and reference
        # (x_{i+1} = x_i + dtau Phi of the same linearization), inputs of the stage function
        ahead = bool(self.state_equality_rows)
        x_ahead = ca.SX.sym("x_next", nx)

        def backward(name, stages, i):
            """The stage function whose cost takes the constraint terms of `stages` and whose
            equality rows are stage i's (None: the stages that share it)."""
            hess = convexified(pr.stage_cost, z, model, stages)
            Q, S, R = hess[:nx, :nx], hess[:nx, nx:], hess[nx:, nx:]
            BP = ca.mtimes(B.T, Pm)
            Ruu = R + ca.diag(Sigma) + ca.mtimes(BP, B)
            Rux = S.T + ca.mtimes(BP, A)
            rhs = ca.horzcat(Rux, ca.mtimes(B.T, pv) - r)
            L, d = ldl_factor(Ruu)
            blocks = max([k for _, k in self.stage_equalities(i)[1]], default=1)
            p_ahead = ca.SX.sym("ref_next", blocks * pr.nref)  # ref_{i+1}..ref_{i+blocks}
            Cx, Cu, c = self._equality_rows(i, x_ahead, p_ahead, dtau, A, B)
            if c.numel() == 0:
                sol = ldl_apply(L, d, rhs)
                K, k = -sol[:, :nx], -sol[:, nx]
                p_new = ca.mtimes(A.T, pv) + ca.mtimes(Rux.T, k)
                P_new = Q + ca.mtimes(ca.mtimes(A.T, Pm), A) + ca.mtimes(Rux.T, K)
            else:  # the rows Cx dx + Cu du + c = 0 by their multipliers (range space)
                sol = ldl_apply(L, d, ca.horzcat(rhs, Cu.T))
                M, Mc = sol[:, :nx + 1], sol[:, nx + 1:]
                Lw, dw = ldl_factor(ca.mtimes(Cu, Mc))
                nus = ldl_apply(Lw, dw, ca.horzcat(Cx, c) - ca.mtimes(Cu, M))
                sol = M + ca.mtimes(Mc, nus)
                K, k = -sol[:, :nx], -sol[:, nx]
                p_new = ca.mtimes(A.T, pv) + ca.mtimes(Rux.T, k) + ca.mtimes(Cx.T, nus[:, nx])
                P_new = Q + ca.mtimes(ca.mtimes(A.T, Pm), A) + ca.mtimes(Rux.T, K) \
                    + ca.mtimes(Cx.T, nus[:, :nx])
            outs = [ca.densify(pack_upper(P_new)), ca.densify(p_new),
                    ca.densify(ca.reshape(K.T, nu * nx, 1)), ca.densify(k)]
            names = ["P", "pv", "K", "k"]
            if factors:
                outs.append(ca.densify(pack_factor(L, d)))
                names.append("LD")
                if self.has_hard_equalities:  # what a chord step needs of the rows' solve
                    ef = ca.vertcat(ca.reshape(Mc, -1, 1), pack_factor(Lw, dw),
                                    ca.reshape(nus[:, :nx], -1, 1)) if c.numel() else ca.SX(1, 1)
                    outs.append(ca.densify(ef))
                    names.append("EF")
            extra = [x_ahead, p_ahead] if ahead else []
            return ca.Function(name,
                               [x, u, p, dtau, th, w, lam, Anz, Bnz, Pp, pv, Sigma, r] + extra,
                               outs, ["x", "u", "p", "dtau", "params", "weights", "lam", "A",
                                      "B", "P_next", "p_next", "Sigma", "r"]
                               + ["x_ahead", "ref_ahead"][:len(extra)], names, {"cse": True})

        name = f"{pr.name}_{prefix}"
        G = convexified(pr.terminal_cost, x, None, ("terminal",))
        terminal = ca.Function(f"{name}terminal_hessian",
                               [x, p, th, w, dtau], [ca.densify(pack_upper(G / dtau))],
                               ["x", "p", "params", "weights", "dtau"], ["P"], {"cse": True})
        own = {i: backward(f"{name}riccati_backward_{suffix}",
                           ("path", "first") if i == 0 else ("path",), i)
               for i, suffix in self.riccati_stages.items()}
        return terminal, backward(f"{name}riccati_backward", ("path",), None), own

    @cached_property
    def riccati_backward_vector(self) -> ca.Function:
        """The backward step of a chord Newton step, which keeps the Riccati factorization of
        an earlier step (its A, B, K and the LDL' factor LD of Ruu) and takes a new
        right-hand side r:

            k = -Ruu^-1 (B' p - r),  p <- A' p + K' (B' p - r)

        (K' (B' p - r) = Rux' k, since K = -Ruu^-1 Rux with the same floored factor).

        With hard equalities it also keeps the factor EF of the stage's rows and takes their
        values c at the new plan (x, u, p, params and, for rows on states alone, x_ahead and
        ref_ahead, as riccati_backward): with g = B' p - r, Mc = Ruu^-1 Cu', W = Cu Mc and
        T = W^-1 (Cx - Cu Ruu^-1 Rux) of the kept linearization,

            k = -Ruu^-1 g + Mc W^-1 (Mc' g - c),  p <- A' p + K' g + T' c

        (the same eliminated multipliers nu = W^-1 (c - Mc' g) as the full step; p = Rux' k
        + Cx' nu expanded by K = -Ruu^-1 Rux - Mc T)."""
        return self._chord_vector(f"{self.problem.name}_riccati_backward_vector", None)

    @cached_property
    def riccati_backward_vector_own(self) -> dict[int, ca.Function]:
        """riccati_backward_vector of each stage of riccati_stages where hard equalities give
        the stages rows (stage_equalities); none without (the first stage's constraint terms
        are in its K and LD)."""
        if not self.has_hard_equalities:
            return {}
        return {i: self._chord_vector(f"{self.problem.name}_riccati_backward_vector_{suffix}",
                                      i)
                for i, suffix in self.riccati_stages.items()}

    def _chord_vector(self, name: str, i: int | None) -> ca.Function:
        pr = self.problem
        nx, nu = pr.nx, pr.nu
        dtau = ca.SX.sym("dtau")
        spA, spB = self.jacobian_sparsity
        Anz, Bnz = ca.SX.sym("A", spA.nnz()), ca.SX.sym("B", spB.nnz())
        A, B = self.jacobian_matrices(dtau, Anz, Bnz)
        Kv, LD = ca.SX.sym("K", nu * nx), ca.SX.sym("LD", nu * (nu + 1) // 2)
        pv, r = ca.SX.sym("p", nx), ca.SX.sym("r", nu)
        K = ca.reshape(Kv, nx, nu).T
        L, d = unpack_factor(LD, nu)
        g = ca.mtimes(B.T, pv) - r
        k = -ldl_apply(L, d, g)
        p_new = ca.mtimes(A.T, pv) + ca.mtimes(K.T, g)
        args = [Anz, Bnz, dtau, Kv, LD, pv, r]
        names = ["A", "B", "dtau", "K", "LD", "p_next", "r"]
        if self.has_hard_equalities:
            m = self.equality_row_count(i)
            EF = ca.SX.sym("EF", self.equality_factor_size(i))
            x_ahead = ca.SX.sym("x_next", nx)
            blocks = max([kk for _, kk in self.stage_equalities(i)[1]], default=1)
            p_ahead = ca.SX.sym("ref_next", blocks * pr.nref)
            if m:
                _, _, c = self._equality_rows(i, x_ahead, p_ahead, dtau, A, B)
                Mc = ca.reshape(EF[:nu * m], nu, m)
                Lw, dw = unpack_factor(EF[nu * m:nu * m + m * (m + 1) // 2], m)
                T = ca.reshape(EF[nu * m + m * (m + 1) // 2:], m, nx)
                k = k + ca.mtimes(Mc, ldl_apply(Lw, dw, ca.mtimes(Mc.T, g) - c))
                p_new = p_new + ca.mtimes(T.T, c)
            args += [EF, pr.x_sym, pr.u_sym, pr.ref_sym, pr.param_sym]
            names += ["EF", "x", "u", "p", "params"]
            if self.state_equality_rows:
                args += [x_ahead, p_ahead]
                names += ["x_ahead", "ref_ahead"]
        return ca.Function(name, args, [ca.densify(p_new), ca.densify(k)], names,
                           ["pv", "k"], {"cse": True})

    @cached_property
    def residual_cost(self) -> ca.Function:
        """(U, x0, P, dtau, params, weights) -> (F0, J[, X, E]): the residual and the cost in
        one pass (what a chord Newton step needs of the new plan); with hard equalities also
        the predicted states x_0..x_N (the rows' values) and the rows' L1 merit E over dtau
        (the line search's slope, as residual_lin's)."""
        U, x0, P, dtau, th, w = self._horizon_symbols
        F = self.residual(U, x0, P, dtau, th, w)
        J = self.cost(U, x0, P, dtau, th, w)
        outs, names = [F, J], ["F", "J"]
        if self.has_hard_equalities:
            us, ps = self.blocks(U, P)
            xs = self.forward_states(U, x0, P, dtau, th)
            outs += [ca.densify(ca.vertcat(*xs)),
                     ca.densify(constraints.equality_l1(self.problem, xs, us, ps, th))]
            names += ["X", "E"]
        return ca.Function(f"{self.problem.name}_residual_cost", [U, x0, P, dtau, th, w],
                           outs, ["U", "x0", "P", "dtau", "params", "weights"], names,
                           {"cse": True})

    @cached_property
    def riccati_forward(self) -> ca.Function:
        """du = K dx + k, dx_next = A dx + B du (K stored row by row)."""
        pr = self.problem
        nx, nu = pr.nx, pr.nu
        spA, spB = self.jacobian_sparsity
        Anz, Bnz = ca.SX.sym("A", spA.nnz()), ca.SX.sym("B", spB.nnz())
        A, B = ca.SX(spA, Anz), ca.SX(spB, Bnz)
        dx, Kv, k = ca.SX.sym("dx", nx), ca.SX.sym("K", nu * nx), ca.SX.sym("k", nu)
        K = ca.reshape(Kv, nx, nu).T
        du = ca.mtimes(K, dx) + k
        return ca.Function(f"{pr.name}_riccati_forward", [Anz, Bnz, dx, Kv, k],
                           [ca.densify(du), ca.densify(ca.mtimes(A, dx) + ca.mtimes(B, du))],
                           ["A", "B", "dx", "K", "k"], ["du", "dx_next"], {"cse": True})


def rk4_slope(f: ca.Function, x, u, p, th, h) -> ca.SX:
    """The classical RK4 slope of x' = f(x, u, p, th) over a step h, u and p held."""
    k1 = f(x, u, p, th)
    k2 = f(x + 0.5 * h * k1, u, p, th)
    k3 = f(x + 0.5 * h * k2, u, p, th)
    k4 = f(x + h * k3, u, p, th)
    return (k1 + 2 * k2 + 2 * k3 + k4) / 6


def nonzeros(M: ca.SX) -> ca.SX:
    """The structural nonzeros of M, column by column."""
    nz = M.nonzeros()
    return ca.vertcat(*nz) if nz else ca.SX(0, 1)


# the LQ model's curvature of the gauss_newton step: the stage cost's Hessian; the
# Hamiltonian's, Gershgorin-shifted; the cost's plus the largest share of the model's of
# BLEND_SHARES that leaves the stage BLEND_KEEP of its convex curvature in every direction
# (invariant to the units of the variables: a congruence keeps the inertia)
HESSIANS = ("gauss_newton", "exact", "blend")
BLEND_SHARES = (1.0, 0.25)  # 1, 1/2, 1/4, 1/8 track no more cases; 1 or 1/4 alone, fewer
# the exact Hessian's stage takes the cost's where the Gershgorin shift raises an input's
# curvature in the step (Ruu's diagonal) more than this: 10 tracks the zoo and the reactor
# (docs/cgmres.md); 100 loses a reactor case
FREEZE_RATIO = 10.0
BLEND_KEEP = 0.5  # of the convex curvature, at least, in every direction: a bounded step


def is_psd(M: ca.SX, rtol: float = 1e-9) -> ca.SX:
    """1 where the small symmetric M is positive semidefinite, each LDL' pivot no lower than
    -rtol times its own diagonal entry (a pivot within that of zero ends its column: a
    semidefinite M's column below a zero pivot is zero), else 0. Pivot and diagonal entry
    scale alike in a change of units (D M D), so the decision does not depend on them."""
    ok, live = [ca.SX(1)], {}

    def pivot(j, dj):
        tol = rtol * ca.fabs(M[j, j]) + 1e-300
        ok[0] = ca.logic_and(ok[0], dj >= -tol)
        live[j] = dj > tol
        return ca.if_else(live[j], dj, 0)

    def below(j, s, dj, kept):
        return ca.if_else(live[j], s / ca.if_else(live[j], dj, 1), 0)

    _ldl_sweep(M, pivot, below)
    return ok[0]


def unfrozen(full: ca.SX, convex: ca.SX, model: ca.SX, other: ca.SX) -> ca.SX:
    """The Gershgorin-shifted stage Hessian `full` (the cost's, `convex`, plus the model's
    curvature `model`), or the cost's alone on the whole stage where the shift freezes an
    input: raises the input's curvature in the step (its diagonal entry plus `other`'s: the
    bound's barrier, the constraints' curvature, B'PB) more than FREEZE_RATIO-fold, so that
    the step would move it by a small fraction of what the exact curvature allows (the
    reactor's feed: the model nearly affine in it, a small cost weight, large cross
    curvature: docs/cgmres.md).
    Rows whose `other` entry is structurally zero (the states) are not tested, nor inputs
    without cross curvature (the Falcon's thrusts: its stage is gershgorin_psd's); a frozen
    stage's entries are 0 where the cost has none, else full - model (the cost's to
    rounding). By arithmetic, not selects (the smaller code: 1 x, x + 1 s and x - 0 m are x,
    x + s and x to the bit), so where no input is frozen the result is gershgorin_psd(full)
    to the bit."""
    n = full.size1()
    shift = gershgorin_shift(full)
    # an input without cross curvature (structurally) is never frozen: its shift only lifts
    # a negative curvature to zero
    tested = [i for i in range(n) if not other[i].is_zero()
              and any(not full[i, j].is_zero() for j in range(n) if j != i)]
    if not tested:
        return gershgorin_psd(full)
    # an own curvature <= 0 is frozen by any shift; the count of frozen inputs, not a logical
    # or (C's || on reals is a float-to-bool conversion, which -Wfloat-conversion refuses)
    count = sum((shift[i] > (FREEZE_RATIO - 1) * (full[i, i] + other[i]) for i in tested),
                ca.SX(0))
    frozen = count > 0 if len(tested) > 1 else count
    keep = 1 - frozen
    out = ca.SX(full)
    for i in range(n):
        for j in range(n):
            if convex[i, j].is_zero() and (i == j or not model[i, j].is_zero()):
                entry = (full[i, j] + shift[i] if i == j else full[i, j]) * keep
            else:
                entry = full[i, j] + keep * shift[i] if i == j else full[i, j]
                if not model[i, j].is_zero():
                    entry = entry - frozen * model[i, j]
            out[i, j] = entry
    return out


def gershgorin_shift(M: ca.SX) -> list:
    """Per row, how far gershgorin_psd raises the diagonal entry of M."""
    n = M.size1()
    shift = []
    for i in range(n):
        off = ca.SX(0)
        for j in range(n):
            if j != i:
                off = off + ca.fabs(M[i, j])
        shift.append(ca.fmax(0, off - M[i, i]))
    return shift


def gershgorin_psd(M: ca.SX) -> ca.SX:
    """M with each diagonal entry raised, where needed, to the sum of the magnitudes off the
    diagonal of its row: positive semidefinite by Gershgorin's theorem (M itself where it is
    diagonally dominant, e.g. the constant Hessian of a weighted tracking cost)."""
    return M + ca.diag(ca.vertcat(*gershgorin_shift(M)))


def pack_upper(M: ca.SX) -> ca.SX:
    """The upper triangle of a symmetric matrix, row by row."""
    n = M.size1()
    return ca.vertcat(*[M[i, j] for i in range(n) for j in range(i, n)])


def unpack_upper(v: ca.SX, n: int) -> ca.SX:
    """The symmetric matrix of a packed upper triangle."""
    M = ca.SX(n, n)
    k = 0
    for i in range(n):
        for j in range(i, n):
            M[i, j] = v[k]
            M[j, i] = v[k]
            k += 1
    return M


def ldl_factor(M: ca.SX, floor: float = 1e-10) -> tuple[list, list]:
    """A symbolic LDL' of the small symmetric M (L unit lower, as rows of lists; d the
    pivots), every pivot at least `floor` times the largest diagonal magnitude (so an
    indefinite M still gives a finite step)."""
    n = M.size1()
    scale = ca.fabs(M[0, 0])
    for j in range(1, n):
        scale = ca.fmax(scale, ca.fabs(M[j, j]))
    return _ldl_sweep(M, lambda j, dj: ca.fmax(dj, floor * scale),
                      lambda j, s, dj, kept: s / kept)


def _ldl_sweep(M: ca.SX, pivot, below) -> tuple[list, list]:
    """The LDL' recursion of the small symmetric M, column by column: pivot(j, dj) the pivot
    kept for the Schur complement's diagonal entry dj, below(j, s, dj, kept) the entry of L
    under it for the Schur complement's entry s (ldl_factor floors the pivots, is_psd
    tests them)."""
    n = M.size1()
    L = [[ca.SX(0)] * n for _ in range(n)]
    d = [ca.SX(0)] * n
    for j in range(n):
        dj = M[j, j]
        for k in range(j):
            dj = dj - L[j][k] * L[j][k] * d[k]
        d[j] = pivot(j, dj)
        L[j][j] = ca.SX(1)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * d[k]
            L[i][j] = below(j, s, dj, d[j])
    return L, d


def ldl_apply(L: list, d: list, rhs: ca.SX) -> ca.SX:
    """M^-1 rhs from the factor of ldl_factor."""
    n = len(d)
    cols = []
    for c in range(rhs.size2()):
        y = [None] * n
        for i in range(n):
            s = rhs[i, c]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s
        z = [y[i] / d[i] for i in range(n)]
        xs = [None] * n
        for i in reversed(range(n)):
            s = z[i]
            for k in range(i + 1, n):
                s = s - L[k][i] * xs[k]
            xs[i] = s
        cols.append(ca.vertcat(*xs))
    return ca.horzcat(*cols)


def pack_factor(L: list, d: list) -> ca.SX:
    """The strict lower triangle of L row by row, then the pivots d."""
    n = len(d)
    return ca.vertcat(*[L[i][j] for i in range(n) for j in range(i)], *d)


def unpack_factor(v: ca.SX, n: int) -> tuple[list, list]:
    """(L, d) of a factor packed by pack_factor."""
    L = [[ca.SX(1) if i == j else ca.SX(0) for j in range(n)] for i in range(n)]
    k = 0
    for i in range(n):
        for j in range(i):
            L[i][j] = v[k]
            k += 1
    return L, [v[k + i] for i in range(n)]
