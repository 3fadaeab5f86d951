"""Modified C/GMRES (dissertation section 6.2, Algorithms 6 and 10): options and the
Python reference implementation, which performs the same floating-point operations in the
same order as templates/cgmres/solver.c.j2.

Per update at t_{k+1} (measured x_{k+1}, previous x_k, t_k, U_k; h = t_{k+1} - t_k):
    xdot = (x_{k+1} - x_k) / h
    G0 = G(U_k, x_k, t_k)                  cached from the end of the previous update
    G1 = G(U_k, x_k + d xdot, t_k + d)     (reference moved along its exact rate)
    b  = -zeta G0 - (G1 - G0) / d
    Udot = FDGMRES(k_max), initial guess the previous Udot
    U_{k+1} = safeguard(U_k, U_k + h Udot)
    G(U_{k+1}, x_{k+1}, t_{k+1}) is evaluated for the residual monitor and cached.
G = F0 + gamma * barrier gradient, F0 the residual of symbolic.OcpFunctions.

Safeguard (keeps every input strictly inside its bounds): each component of U may move
towards a bound by at most the fraction `fraction_to_boundary` of its distance to it, and
never closer than `2 * fd_step` (so finite-difference points stay inside too); a component
that would go further is clipped and the update reports CLIPPED.
"""

from __future__ import annotations

import math

import numpy as np

from ...derive import OcpFunctions, StageReference
from ...derive.evaluate import evaluator
from ...errors import UsageError
from ...problem import Problem
from ...status import (BAD_ARGUMENT, BAD_TIME, CLIPPED, DIVERGED, FALLBACK, NO_REFERENCE,
                       NONFINITE_INPUT, NOT_INITIALIZED, OK, RECOVERED, SOFT_ACTIVE)
from ...vec import dot, norm
from ..numerics import gmres
from .options import CGMRESOptions, barrier_chunk


# residual_bound = 0: DIVERGED above max(AUTO_RESIDUAL_FLOOR, AUTO_RESIDUAL_FACTOR times the
# residual of the initial input guess at the start, plus that of the hard constraints pulling
# at their boundary slopes), in the scale of the problem's gradients.
AUTO_RESIDUAL_FACTOR = 100.0
AUTO_RESIDUAL_FLOOR = 1e3

# Bound kinds of an input (generated C: the same codes).
NONE, LOWER, UPPER, BOTH = 0, 1, 2, 3


# The statuses after which the first-stage gain does not describe the prepared input: the
# sample was not taken, or the plan was replaced (fallback, re-initialization).
NO_GAIN = (NONFINITE_INPUT | DIVERGED | BAD_TIME | NOT_INITIALIZED | NO_REFERENCE | BAD_ARGUMENT
           | RECOVERED | FALLBACK)


class CGMRESController:
    """Python reference of the generated C solver (same algorithm, same operation order)."""

    def __init__(self, problem: Problem, options: CGMRESOptions, ocp: OcpFunctions | None = None,
                 reference=None):
        self.problem = problem
        self.opts = options
        self.ocp = ocp or OcpFunctions(problem)
        self.N, self.nx, self.nu, self.nref = problem.N, problem.nx, problem.nu, problem.nref
        self.n = self.N * self.nu
        self._F0 = evaluator(self.ocp.residual)
        self._cost = evaluator(self.ocp.cost)
        if options.step == "gauss_newton":
            reuse = options.reuse_factorization
            self._residual_lin = evaluator(self.ocp.residual_lin)
            self._residual_cost = evaluator(self.ocp.residual_cost) if reuse else None
            # the update's Riccati stage functions (key False), and the init's (True): its
            # own set where options.init_hessian gives it another curvature
            update = self._sweep_functions(options.hessian, reuse, "")
            self._sweeps = {False: update, True: update}
            if options.init_curvature != options.hessian:
                self._sweeps[True] = self._sweep_functions(options.init_curvature, False,
                                                           "init_")
            self._forward = evaluator(self.ocp.riccati_forward)
            self._ahead = self.ocp.state_equality_rows  # stage functions take x_i+1, ref_i+1
            # the chord steps' vector sweep: (shared function, its ahead blocks) and each
            # stage's own where hard equalities give the stages their own rows
            self._vectors = ((evaluator(self.ocp.riccati_backward_vector),
                              _ahead_blocks(self.ocp.riccati_backward_vector, self.nref)),
                             {i: (evaluator(f), _ahead_blocks(f, self.nref))
                              for i, f in self.ocp.riccati_backward_vector_own.items()}) \
                if reuse else None
        self._fallback = evaluator(self.ocp.fallback)
        self._sample_prediction = evaluator(self.ocp.sample_prediction) \
            if options.split_update else None
        self._prepared = False
        self._violation = evaluator(self.ocp.violation)
        self._pull = evaluator(self.ocp.constraint_pull) if not options.residual_bound > 0.0 \
            else None
        self.constraint_violation = 0.0  # worst hard violation over the last prediction
        self.reinit_pending = False
        self.runtime_reference = problem.reference_mode == "runtime"
        if not self.runtime_reference and reference is None:
            raise UsageError("a compiled-reference controller needs its scenario reference")
        self.horizon = StageReference(problem, options.horizon_alpha, reference)
        lo = np.array([i.lower for i in problem.input_specs], dtype=float)
        hi = np.array([i.upper for i in problem.input_specs], dtype=float)
        self.lo, self.hi = np.tile(lo, self.N), np.tile(hi, self.N)
        kinds = [bound_kind(i) for i in problem.input_specs]
        self.kind = np.tile(kinds, self.N)
        self.barrier_chunk = barrier_chunk(problem, options.margin) \
            if options.barrier_log_products else 1
        self.margin = options.margin
        self.coupled_stages = self.ocp.coupled_stages
        self.pd = options.formulation == "primal_dual"
        self.precond = options.preconditioner == "diagonal"
        self.U0 = np.tile([i.initial for i in problem.input_specs], self.N).astype(float)
        self.params = problem.default_parameters()
        self.weights = problem.default_weights()
        self.initialized = False
        self.U, self.Udot = self.U0.copy(), np.zeros(self.n)
        self.mu = np.zeros(self.n)
        self.D = np.zeros(self.n)
        self.D_floor = 0.0
        self.t_start = 0.0
        self._F0_prev = None
        self.residual_norm = math.nan
        self.residual_limit = options.residual_bound
        self.linear_residual = math.nan

    # ---- runtime settings ---------------------------------------------------------------------
    def set_parameter(self, index: int, value: float) -> int:
        if 0 <= index < self.params.size and self.problem.parameter_specs[index].held:
            return BAD_ARGUMENT  # a sample value: computed from the measured state
        return self._set(self.params, index, value)

    def _hold(self, x) -> bool:
        """The sample values at the measured state, held over this update's horizon; False
        (nothing changed) if one is not finite there."""
        if not self.problem.held_values:
            return True
        params = self.problem.hold(x, self.params)
        if not np.all(np.isfinite(params)):
            return False
        self.params = params
        self._F0_prev = None  # the cached residual has the previous sample's values
        return True

    def set_weight(self, index: int, value: float) -> int:
        if value < 0.0:
            return BAD_ARGUMENT  # a negative weight rewards the error
        return self._set(self.weights, index, value)

    def _set(self, array, index, value) -> int:
        if not 0 <= index < array.size:
            return BAD_ARGUMENT
        if not math.isfinite(value):
            return NONFINITE_INPUT
        array[index] = value
        self._F0_prev = None  # the cached residual is stale
        return OK

    def set_reference(self, P: np.ndarray, Pdot: np.ndarray) -> None:
        """Runtime-reference mode: stage values p_0..p_N and rates at stage_times(t)."""
        self.horizon.set_given(P, Pdot)

    def stage_times(self, t: float) -> np.ndarray:
        return self.horizon.stage_times(t, self.t_start if self.initialized else t)

    # ---- residuals ----------------------------------------------------------------------------
    def F0(self, U, x, P, dtau) -> np.ndarray:
        return np.array(self._F0(U, x, P, dtau, self.params, self.weights)).ravel()

    def barrier_gradient(self, U, gamma) -> np.ndarray:
        return gamma * (1.0 / (self.hi - U) - 1.0 / (U - self.lo))

    def G(self, U, x, P, dtau, gamma) -> np.ndarray:
        """The primal residual F0 + gamma * barrier gradient (Algorithm 6's F)."""
        return self.F0(U, x, P, dtau) + self.barrier_gradient(U, gamma)

    def bound_terms(self, U):
        """w(U) (product of the distances to the finite bounds), w'(U), w''(U)."""
        k, lo, hi = self.kind, self.lo, self.hi
        with np.errstate(invalid="ignore"):
            w = np.select([k == BOTH, k == LOWER, k == UPPER],
                          [(U - lo) * (hi - U), U - lo, hi - U], 1.0)
            dw = np.select([k == BOTH, k == LOWER, k == UPPER],
                           [(hi - U) - (U - lo), np.ones(self.n), -np.ones(self.n)], 0.0)
        ddw = np.where(k == BOTH, -2.0, 0.0)
        return w, dw, ddw

    def pd_residuals(self, U, mu, F0):
        """G1 = F0 - mu w' and G2 = mu w - gamma (0 for unbounded inputs)."""
        w, dw, _ = self.bound_terms(U)
        return F0 - mu * dw, np.where(self.kind == NONE, 0.0, mu * w - self.gamma)

    def residual_of(self, U, mu, F0) -> float:
        """The monitored residual norm at (U, mu) given F0 there."""
        if self.pd:
            G1, G2 = self.pd_residuals(U, mu, F0)
            return math.sqrt(dot(G1, G1) + dot(G2, G2))
        return norm(F0 + self.barrier_gradient(U, self.gamma))

    def curvature(self, U, mu) -> np.ndarray:
        """Sigma: the exact diagonal the bound treatment adds to F0_U."""
        if self.pd:
            w, dw, ddw = self.bound_terms(U)
            return np.where(self.kind == NONE, 0.0, mu * (dw * dw / w - ddw))
        return self.barrier_curvature(U, self.gamma)

    def preconditioner(self, Sigma) -> np.ndarray:
        M = self.D + Sigma
        return np.where(M < self.D_floor, self.D_floor, M)

    def _operator(self, U, x, P, dtau, gamma, base, Sigma):
        """v -> J v: the Jacobian of G (barrier) or of F0 plus diag(Sigma) (primal-dual), by a
        forward difference of length fd_step (unit Krylov vectors of the unpreconditioned
        barrier form are used as they are, as in Algorithm 10)."""
        if self.pd:
            return self._smooth_operator(U, x, P, dtau, base, Sigma)
        return self._barrier_operator(U, x, P, dtau, gamma, base)

    def _safeguard(self, U, cand) -> tuple[np.ndarray, bool]:
        """cand with each input kept within the fraction to the boundary of U's distance to
        its bounds (and the margin); on the stages whose inputs hard equalities couple
        (ocp.coupled_stages), first the stage's whole step shortened to where its first
        input reaches that limit."""
        tau = self.opts.fraction_to_boundary
        lower = self.lo + self.margin
        alt = U - tau * (U - self.lo)
        lower = np.where(alt > lower, alt, lower)
        upper = self.hi - self.margin
        alt = U + tau * (self.hi - U)
        upper = np.where(alt < upper, alt, upper)
        scaled = False
        if self.coupled_stages:
            cand = np.array(cand, dtype=float)
            for k in range(self.coupled_stages):
                t = 1.0
                for i in range(k * self.nu, (k + 1) * self.nu):
                    if cand[i] < lower[i]:
                        s = (lower[i] - U[i]) / (cand[i] - U[i])
                        t = s if s < t else t
                    elif cand[i] > upper[i]:
                        s = (upper[i] - U[i]) / (cand[i] - U[i])
                        t = s if s < t else t
                if t < 1.0:
                    for i in range(k * self.nu, (k + 1) * self.nu):
                        cand[i] = U[i] + t * (cand[i] - U[i])
                    scaled = True
        out = np.where(cand < lower, lower, np.where(cand > upper, upper, cand))
        return out, scaled or bool(np.any(out != cand))

    def _mu_step(self, mu, cand, U) -> np.ndarray:
        """cand, at least mu_floor * mu, and with mu_band within [1/mu_band, mu_band] times
        the multiplier gamma / w(U) of the barrier at the new U (a step that jumps across an
        input's range moves w far from where its linearization of mu held)."""
        floor = self.opts.mu_floor * mu
        out = np.where(cand < floor, floor, cand)
        band = self.opts.mu_band
        if band > 0.0:
            w, _, _ = self.bound_terms(U)  # > 0: U is inside its bounds (1 where unbounded)
            target = self.gamma / w
            lo = np.where(self.kind == NONE, out, target / band)
            hi = np.where(self.kind == NONE, out, target * band)
            out = np.where(out < lo, lo, out)
            out = np.where(out > hi, hi, out)
        return out

    def _gmres(self, apply, b, guess, kmax, M=None):
        return gmres(apply, b, guess, kmax, M)

    # ---- Algorithm 6 --------------------------------------------------------------------------
    def init(self, t0: float, x0) -> tuple[np.ndarray, int]:
        """Newton-GMRES with the gamma continuation at (x0, t0); returns (u0, status)."""
        x0 = np.array(x0, dtype=float)
        self.initialized = False
        self._prepared = False
        self.U = self.U0.copy()
        u, status = self._start(t0, t0, x0)
        if not self.initialized:
            return self.U0[:self.nu].copy(), status | NOT_INITIALIZED
        return u, status

    def _start(self, t: float, t_start: float, x0) -> tuple[np.ndarray | None, int]:
        """The checks of every start, then the initialization at t (t_start: the origin of
        the horizon schedule); a start that fails changes nothing (the recovery of a diverged
        solver retries at the next sample)."""
        if not np.all(np.isfinite(x0)) or not math.isfinite(t) or not self._settings_finite():
            return None, NONFINITE_INPUT
        if self.runtime_reference and self.horizon.given is None:
            return None, NO_REFERENCE
        self.horizon.commit(None)
        finite, ref, anchor = self.horizon.evaluate(t, t_start)
        if not finite:
            return None, NONFINITE_INPUT
        if not self._hold(x0):
            return None, NONFINITE_INPUT
        self.horizon.commit(anchor)
        self.t_start = t_start
        t0 = t
        U = self.U0.copy()
        P, Pdot, dtau, dtau_rate = ref
        o = self.opts
        kdim = o.init_krylov_dim or self.n
        gamma = o.gamma_init
        status = OK
        self.residual_limit = o.residual_bound
        if not o.residual_bound > 0.0:  # automatic: in the scale of this problem's gradients
            scale = norm(self.F0(U, x0, P, dtau))
            if self._pull is not None:
                scale += norm(np.array(self._pull(U, x0, P, dtau, self.params,
                                                  self.weights)).ravel())
            scale = AUTO_RESIDUAL_FACTOR * scale
            self.residual_limit = scale if scale > AUTO_RESIDUAL_FLOOR else AUTO_RESIDUAL_FLOOR
        for level in range(o.gamma_levels):
            if level > 0:
                gamma = gamma * o.gamma_factor
            F0 = self.F0(U, x0, P, dtau)
            G = F0 + self.barrier_gradient(U, gamma)
            J = self.barrier_cost(U, x0, P, dtau, gamma)
            for _ in range(o.init_newton_iters):
                Sigma = self.barrier_curvature(U, gamma)
                if o.step == "gauss_newton":  # the update's Newton step, on the barrier cost
                    _, _, X, L, Anz, Bnz, *merit = (np.array(v).ravel() for v in
                                                    self._residual_lin(U, x0, P, dtau,
                                                                       self.params, self.weights))
                    step = self.riccati(U, X, L, Anz, Bnz, P, dtau, Sigma, -G, init=True)
                else:
                    merit = []  # no hard equalities off the gauss_newton step (validated)
                    apply = self._smooth_operator(U, x0, P, dtau, F0, Sigma)
                    step = np.zeros(self.n)
                    for _ in range(o.init_gmres_restarts):
                        step, _ = self._gmres(apply, -G, step, kdim)
                slope = dot(G, step) - (float(merit[0][0]) if merit else 0.0)
                if not slope < 0.0:  # not a descent direction: scaled gradient step
                    Dg = self._diagonal(U, x0, P, dtau, F0) + Sigma
                    floor = 1e-8 * float(np.max(np.abs(Dg)))
                    Dg = np.where(Dg < floor, floor, Dg)
                    step = -G / Dg
                    slope = dot(G, step)
                accepted = self._line_search(U, step, x0, P, dtau, gamma, J, slope)
                if accepted is None:
                    break  # no decrease of the barrier cost: next gamma level
                U, J = accepted
                F0 = self.F0(U, x0, P, dtau)
                G = F0 + self.barrier_gradient(U, gamma)
        if not np.all(np.isfinite(U)):
            status |= DIVERGED
        self.gamma = gamma
        self.U = U
        self.Udot = np.zeros(self.n)
        self.x_prev, self.t_prev = x0, t0
        self.P_prev, self.Pdot_prev, self.dtau_prev, self.dtau_rate_prev = P, Pdot, dtau, dtau_rate
        F0 = self.F0(U, x0, P, dtau)
        if self.pd:
            w, _, _ = self.bound_terms(U)
            self.mu = np.where(self.kind == NONE, 0.0, gamma / w)
        if self.precond:
            self._freeze_diagonal(U, x0, P, dtau, F0)
        self._F0_prev = F0
        self.residual_norm = self.residual_of(U, self.mu, F0)
        self.initialized = True
        self.reinit_pending = False
        return self._recover(status | self._monitor(), x0, P, Pdot)

    def _barrier_operator(self, U, x, P, dtau, gamma, base):
        """The literal operator: forward differences of G (Algorithm 10)."""
        d = self.opts.fd_step

        def apply(v, unit):
            if unit:
                return (self.G(U + d * v, x, P, dtau, gamma) - base) / d
            nv = norm(v)
            if not nv > 0.0:
                return np.zeros(self.n)
            return (self.G(U + d * (v / nv), x, P, dtau, gamma) - base) / d * nv
        return apply

    def _freeze_diagonal(self, U, x, P, dtau, F0) -> None:
        """The frozen part of the preconditioner: diag F0_U at the initial point."""
        self.D = self._diagonal(U, x, P, dtau, F0)
        self.D_floor = 1e-8 * float(np.max(np.abs(self.D)))

    def _line_search(self, U, step, x, P, dtau, gamma, J0, slope):
        """Step of init along `step` (a descent direction of the barrier cost J_b): the
        largest a <= 1 keeping every input within fraction_to_boundary of its distance to the
        bounds (then the safeguard, for rounding near a bound), halved (at most
        init_line_search times) until the Armijo condition
        J_b(U + a step) <= J_b(U) + 1e-4 a dtau slope holds (dJ_b/dU = dtau G). None if no
        trial satisfies it."""
        tau = self.opts.fraction_to_boundary
        a = 1.0
        for j in range(self.n):
            if step[j] > 0.0:
                lim = tau * (self.hi[j] - U[j]) / step[j]
            elif step[j] < 0.0:
                lim = tau * (self.lo[j] - U[j]) / step[j]
            else:
                continue
            if lim < a:
                a = lim
        for _ in range(self.opts.init_line_search + 1):
            trial, _ = self._safeguard(U, U + a * step)  # rounding must not reach a bound
            J1 = self.barrier_cost(trial, x, P, dtau, gamma)
            if J1 <= J0 + 1e-4 * a * dtau * slope:
                return trial, J1
            a = 0.5 * a
        return None

    def barrier_cost(self, U, x, P, dtau, gamma, J=None) -> float:
        """J_b = J(U) - dtau gamma sum log(distances to the finite bounds) (inf outside); J:
        the cost at U if known. A box's two distances enter as one factor, and barrier_chunk
        consecutive factors as one log of their product (as the C)."""
        if J is None:
            J = float(self._cost(U, x, P, dtau, self.params, self.weights))
        s, prod, inside = 0.0, 1.0, True
        for i in range(self.n):
            k = int(self.kind[i])
            a, b = U[i] - self.lo[i], self.hi[i] - U[i]
            if k == BOTH:
                inside = inside and a > 0.0 and b > 0.0
                prod = prod * (a * b)
            elif k == LOWER:
                inside = inside and a > 0.0
                prod = prod * a
            elif k == UPPER:
                inside = inside and b > 0.0
                prod = prod * b
            if (i + 1) % self.barrier_chunk == 0 or i == self.n - 1:
                s = s + (math.log(prod) if prod > 0.0 else -math.inf if prod == 0.0 else math.nan)
                prod = 1.0
        return J - dtau * gamma * (s if inside else -math.inf)

    def barrier_curvature(self, U, gamma) -> np.ndarray:
        a, b = self.hi - U, U - self.lo
        return gamma * (1.0 / (a * a) + 1.0 / (b * b))

    def _smooth_operator(self, U, x, P, dtau, base, Sigma):
        """v -> (forward difference of F0 along v) + Sigma v: the Jacobian of G without
        differencing the barrier (accurate near the bounds, where the barrier's curvature
        changes within the difference step)."""
        d = self.opts.fd_step

        def apply(v, unit):
            nv = norm(v)
            if not nv > 0.0:
                return np.zeros(self.n)
            return (self.F0(U + d * (v / nv), x, P, dtau) - base) / d * nv + Sigma * v
        return apply

    def _diagonal(self, U, x, P, dtau, F0) -> np.ndarray:
        """The diagonal of F0_U at U by forward differences (N nu evaluations)."""
        d = self.opts.fd_step
        D = np.zeros(self.n)
        trial = U.copy()
        for j in range(self.n):
            trial[j] = U[j] + d
            D[j] = (self.F0(trial, x, P, dtau)[j] - F0[j]) / d
            trial[j] = U[j]
        return D

    def _settings_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.params)) and np.all(np.isfinite(self.weights)))

    def _monitor(self) -> int:
        return OK if self.residual_norm <= self.residual_limit else DIVERGED

    def _newton_direction(self, U, mu, x, P, dtau, base, s1, s2, guess, kmax):
        """Direction (dU, dmu) of the linearized optimality system with right-hand sides
        (s1, s2); s2 and dmu only in the primal-dual form (mu eliminated: condensed system
        (F0_U + diag Sigma) dU = s1 + w' s2 / w, then dmu = (s2 - mu w' dU) / w)."""
        Sigma = self.curvature(U, mu) if (self.pd or self.precond) else None
        M = self.preconditioner(Sigma) if self.precond else None
        apply = self._operator(U, x, P, dtau, self.gamma, base, Sigma)
        if not self.pd:
            dU, lin = self._gmres(apply, s1, guess, kmax, M)
            return dU, None, lin
        w, dw, _ = self.bound_terms(U)
        rhs = s1 + dw * s2 / w
        dU, lin = self._gmres(apply, rhs, guess, kmax, M)
        dmu = np.where(self.kind == NONE, 0.0, (s2 - mu * dw * dU) / w)
        return dU, dmu, lin

    def continuation_step(self, h: float, xdot: np.ndarray) -> int:
        """The predictor (Algorithm 10 and the Euler step on U) from (U, x_prev, t_prev)."""
        o = self.opts
        d = o.fd_step
        if self._F0_prev is None:
            self._F0_prev = self.F0(self.U, self.x_prev, self.P_prev, self.dtau_prev)
        U, mu = self.U, self.mu
        x1 = self.x_prev + d * xdot
        P1 = self.P_prev + d * self.Pdot_prev
        dtau1 = self.dtau_prev + d * self.dtau_rate_prev
        guess = self.Udot if o.warm_start else np.zeros(self.n)
        if self.pd:
            F0s = self.F0(U, x1, P1, dtau1)
            G1, G2 = self.pd_residuals(U, mu, self._F0_prev)
            s1 = -o.zeta * G1 - (F0s - self._F0_prev) / d
            s2 = -o.zeta * G2
            Udot, mudot, self.linear_residual = self._newton_direction(
                U, mu, x1, P1, dtau1, F0s, s1, s2, guess, o.k_max)
        else:
            G0 = self._F0_prev + self.barrier_gradient(U, self.gamma)
            Gs = self.G(U, x1, P1, dtau1, self.gamma)
            b = -o.zeta * G0 - (Gs - G0) / d
            Udot, mudot, self.linear_residual = self._newton_direction(
                U, mu, x1, P1, dtau1, Gs, b, None, guess, o.k_max)
        new, clipped = self._safeguard(U, U + h * Udot)
        if not (np.all(np.isfinite(new)) and np.all(np.isfinite(Udot))):
            return DIVERGED
        if self.pd:
            mu_new = self._mu_step(mu, mu + h * mudot, new)
            if not np.all(np.isfinite(mu_new)):
                return DIVERGED
            self.mu = mu_new
        self.U, self.Udot = new, Udot
        return CLIPPED if clipped else OK

    # ---- shifted Gauss-Newton (docs/cgmres.md) ------------------------------------------------
    def shift_plan(self, h: float, dtau_old: float, dtau_new: float) -> None:
        """Move U (and mu) forward by the elapsed time h: stage i of the new plan starts
        h + i dtau_new after the old plan's start, i.e. at old stage s = (h + i dtau_new) /
        dtau_old; values are blended linearly between the stages around s (the last stage
        repeated), and s within 1e-9 of an integer is taken as that integer (h = dtau: the
        plain shift by one stage)."""
        N, nu = self.N, self.nu
        U, mu = self.U.reshape(N, nu), self.mu.reshape(N, nu)
        newU, newmu = np.empty_like(U), np.empty_like(mu)
        for i in range(N):
            s = (h + float(i) * dtau_new) / dtau_old
            s = s if s < float(N) else float(N)  # a long gap: the last stage
            j = math.floor(s)
            f = s - float(j)
            if f < 1e-9:
                f = 0.0
            elif f > 1.0 - 1e-9:
                j, f = j + 1, 0.0
            a, b = min(j, N - 1), min(j + 1, N - 1)
            newU[i] = U[a] + f * (U[b] - U[a])
            newmu[i] = mu[a] + f * (mu[b] - mu[a])
        self.U, self.mu = newU.ravel(), newmu.ravel()

    def _sweep_functions(self, hessian: str, reuse: bool, prefix: str) -> tuple:
        """(terminal Hessian, shared stage function, {stage: (own function, its ahead
        blocks)}, the shared one's ahead blocks) of one curvature."""
        ocp = self.ocp
        backward = ocp.riccati_backward(hessian, reuse, prefix)
        own = {i: (evaluator(f), _ahead_blocks(f, self.nref))
               for i, f in ocp.riccati_backward_own(hessian, reuse, prefix).items()}
        return (evaluator(ocp.terminal_hessian(hessian, prefix)), evaluator(backward), own,
                _ahead_blocks(backward, self.nref))

    def riccati(self, U, X, L, Anz, Bnz, P, dtau, Sigma, r, init: bool = False) -> np.ndarray:
        """dU of the LQ model of the condensed optimality system (the stage curvature of
        options.hessian through the linearized prediction, plus diag(Sigma)) with right-hand
        side r at the plan U: backward sweep (Riccati, factor and solve fused), forward sweep
        (ocp.riccati_backward/forward). L: the costates of stages 1..N. `init`: with the
        init's curvature (options.init_hessian)."""
        N, nx, nu, nr = self.N, self.nx, self.nu, self.nref
        na, nb = Anz.size // N, Bnz.size // N
        terminal, shared, own, blocks = self._sweeps[init]
        Pp = np.array(terminal(X[N * nx:], P[N * nr:], self.params, self.weights,
                               dtau)).ravel()
        pv = np.zeros(nx)
        K, k, LD, EF = [None] * N, [None] * N, [None] * N, [None] * N
        for i in reversed(range(N)):
            backward, refs = own.get(i, (shared, blocks))
            ahead = (X[(i + 1) * nx:(i + 2) * nx], P[(i + 1) * nr:(i + 1 + refs) * nr]) \
                if self._ahead else ()
            out = backward(X[i * nx:(i + 1) * nx], U[i * nu:(i + 1) * nu],
                           P[i * nr:(i + 1) * nr], dtau, self.params, self.weights,
                           L[i * nx:(i + 1) * nx], Anz[i * na:(i + 1) * na],
                           Bnz[i * nb:(i + 1) * nb], Pp, pv, Sigma[i * nu:(i + 1) * nu],
                           r[i * nu:(i + 1) * nu], *ahead)
            outs = [np.array(o).ravel() for o in out]
            Pp, pv, K[i], k[i] = outs[:4]
            LD[i] = outs[4] if len(outs) > 4 else None  # the factor, for chord steps
            EF[i] = outs[5] if len(outs) > 5 else None  # and that of its equality rows
        self._factor = (Anz, Bnz, K, LD, EF)
        return self._forward_sweep(Anz, Bnz, K, k)

    def riccati_chord(self, dtau, r, X=None, U=None, P=None) -> np.ndarray:
        """dU of a chord step: the vector part of the backward sweep with the A, B, K and
        LDL' factors of the last `riccati` and the new right-hand side r; with hard
        equalities also their rows' factors and their values at the new plan (its states X,
        inputs U, references P)."""
        N, nx, nu, nr = self.N, self.nx, self.nu, self.nref
        Anz, Bnz, K, LD, EF = self._factor
        na, nb = Anz.size // N, Bnz.size // N
        shared, own = self._vectors
        pv = np.zeros(nx)
        k = [None] * N
        for i in reversed(range(N)):
            vector, refs = own.get(i, shared)
            rows = (EF[i], X[i * nx:(i + 1) * nx], U[i * nu:(i + 1) * nu],
                    P[i * nr:(i + 1) * nr], self.params) if EF[i] is not None else ()
            ahead = (X[(i + 1) * nx:(i + 2) * nx], P[(i + 1) * nr:(i + 1 + refs) * nr]) \
                if rows and self._ahead else ()
            pv, k[i] = (np.array(o).ravel() for o in vector(
                Anz[i * na:(i + 1) * na], Bnz[i * nb:(i + 1) * nb], dtau, K[i], LD[i], pv,
                r[i * nu:(i + 1) * nu], *rows, *ahead))
        return self._forward_sweep(Anz, Bnz, K, k)

    def _forward_sweep(self, Anz, Bnz, K, k) -> np.ndarray:
        """du = K dx + k, dx_next = A dx + B du from dx_0 = 0, stacked."""
        N, nx, nu = self.N, self.nx, self.nu
        na, nb = Anz.size // N, Bnz.size // N
        dU = np.zeros(self.n)
        dx = np.zeros(nx)
        for i in range(N):
            du, dx = self._forward(Anz[i * na:(i + 1) * na], Bnz[i * nb:(i + 1) * nb], dx,
                                   K[i], k[i])
            dU[i * nu:(i + 1) * nu] = np.array(du).ravel()
            dx = np.array(dx).ravel()
        return dU

    def step_length(self, U, dU, F0, J, x, P, dtau, E=0.0) -> float:
        """The first of 1, 1/2, ..., 1/2^(L-1) whose safeguarded step satisfies Armijo's test
        on the barrier cost J_b (slope dtau (G . dU - E), G = F0 + the barrier gradient, E
        the hard equalities' merit over dtau from residual_lin), else 1/2^L (L = line_search;
        the C evaluates every trial: constant time)."""
        L = self.opts.line_search
        alpha = 1.0
        if L == 0:
            return alpha
        J0 = self.barrier_cost(U, x, P, dtau, self.gamma, J)
        G = F0 + self.barrier_gradient(U, self.gamma)
        slope = dtau * (dot(G, dU) - E)
        slope = slope if slope < 0.0 else 0.0
        for _ in range(L):
            trial, _ = self._safeguard(U, U + alpha * dU)
            if self.barrier_cost(trial, x, P, dtau, self.gamma) <= \
                    J0 + self.opts.armijo * alpha * slope:
                return alpha
            alpha = 0.5 * alpha
        return alpha

    def gauss_newton_update(self, h: float, x, P, dtau) -> int:
        """The previous plan shifted by h, then gn_iterations Newton steps on the condensed
        primal-dual (or barrier) optimality system at (x, P), each solved exactly by a
        Riccati sweep, shortened by the line search, with the safeguard and the multiplier
        floor of the other steps."""
        self.shift_plan(h, self.dtau_prev, dtau)
        status = OK
        for it in range(self.opts.gn_iterations):
            chord = it > 0 and self.opts.reuse_factorization
            if chord:  # the first step's linearization stays
                F0, J, *rows = (np.array(o).ravel() for o in self._residual_cost(
                    self.U, x, P, dtau, self.params, self.weights))
                X = rows[0] if rows else None  # with hard equalities: their rows' values
                E = float(rows[1][0]) if rows else 0.0
            else:
                F0, J, X, L, Anz, Bnz, *merit = (np.array(o).ravel() for o in
                                                 self._residual_lin(self.U, x, P, dtau,
                                                                    self.params, self.weights))
                E = float(merit[0][0]) if merit else 0.0
            U, mu = self.U, self.mu
            self.residual_norm = self.residual_of(U, mu, F0)  # the last linearization point
            if self.pd:
                G1, G2 = self.pd_residuals(U, mu, F0)
                w, dw, _ = self.bound_terms(U)
                Sigma = self.curvature(U, mu)
                r = -G1 - dw * G2 / w
            else:
                Sigma = self.barrier_curvature(U, self.gamma)
                r = -(F0 + self.barrier_gradient(U, self.gamma))
            dU = self.riccati_chord(dtau, r, X, U, P) if chord else \
                self.riccati(U, X, L, Anz, Bnz, P, dtau, Sigma, r)
            if not np.all(np.isfinite(dU)):
                return status | DIVERGED
            alpha = self.step_length(U, dU, F0, float(J[0]), x, P, dtau, E)
            new, clipped = self._safeguard(U, U + alpha * dU)
            if not np.all(np.isfinite(new)):
                return status | DIVERGED
            if self.pd:
                dmu = np.where(self.kind == NONE, 0.0, (-G2 - mu * dw * dU) / w)
                mu_new = self._mu_step(mu, mu + alpha * dmu, new)
                if not np.all(np.isfinite(mu_new)):
                    return status | DIVERGED
                self.mu = mu_new
            self.U, self.Udot = new, alpha * dU
            status |= CLIPPED if clipped else OK
        return status

    def corrector_step(self, x, P, dtau) -> int:
        """A Newton step on the optimality system at the current (x, t), GMRES from zero."""
        o = self.opts
        U, mu = self.U, self.mu
        F0c = self.F0(U, x, P, dtau)
        if self.pd:
            G1, G2 = self.pd_residuals(U, mu, F0c)
            dU, dmu, _ = self._newton_direction(U, mu, x, P, dtau, F0c, -G1, -G2,
                                                np.zeros(self.n), o.corrector_k)
        else:
            G = F0c + self.barrier_gradient(U, self.gamma)
            dU, dmu, _ = self._newton_direction(U, mu, x, P, dtau, G, -G, None,
                                                np.zeros(self.n), o.corrector_k)
        new, clipped = self._safeguard(U, U + dU)
        if not np.all(np.isfinite(new)):
            return DIVERGED
        if self.pd:
            mu_new = self._mu_step(mu, mu + dmu, new)
            if not np.all(np.isfinite(mu_new)):
                return DIVERGED
            self.mu = mu_new
        self.U = new
        return CLIPPED if clipped else OK

    def update(self, t: float, x) -> tuple[np.ndarray, int]:
        x = np.array(x, dtype=float)
        if not self.initialized:
            return self.U0[:self.nu].copy(), NOT_INITIALIZED
        u_prev = self.U[:self.nu].copy()
        if not (np.all(np.isfinite(x)) and math.isfinite(t)) or not self._settings_finite():
            return u_prev, NONFINITE_INPUT
        h = t - self.t_prev
        if not h > 0.0:
            return u_prev, BAD_TIME
        if self.runtime_reference and self.horizon.given is None:
            return u_prev, NO_REFERENCE
        if self.reinit_pending:  # the previous sample diverged: start afresh from (t, x)
            u, status = self._start(t, t, x)
            if u is None:
                return u_prev, status  # not restarted: retried at the next sample
            return u, status | RECOVERED
        finite, ref, anchor = self.horizon.evaluate(t, self.t_start)
        if not finite:
            return u_prev, NONFINITE_INPUT
        if not self._hold(x):
            return u_prev, NONFINITE_INPUT
        P, Pdot, dtau, dtau_rate = ref
        if self.opts.step == "gauss_newton":
            self.horizon.commit(anchor)
            status = self.gauss_newton_update(h, x, P, dtau)
        else:
            xdot = (x - self.x_prev) / h
            status = self.continuation_step(h, xdot)
            self.horizon.commit(anchor)
            if not status & DIVERGED:
                for _ in range(self.opts.corrector_steps if self.opts.corrector_k else 0):
                    status |= self.corrector_step(x, P, dtau)
        self.x_prev, self.t_prev = x, t
        self.P_prev, self.Pdot_prev, self.dtau_prev, self.dtau_rate_prev = P, Pdot, dtau, dtau_rate
        if self.opts.step == "gauss_newton":
            self._F0_prev = None  # the monitor took the residual of the last linearization
        else:
            self._F0_prev = self.F0(self.U, x, P, dtau)
            self.residual_norm = self.residual_of(self.U, self.mu, self._F0_prev)
        if self._violation is not None and not status & DIVERGED:
            status |= self._measure_constraints(x, P, dtau)
        return self._recover(status | self._monitor(), x, P, Pdot)

    # ---- the split update (the C's <prefix>_prepare / <prefix>_feedback) --------------------
    def prepare(self, t_next: float, x, u) -> int:
        """The update of t_next at the state predicted from (x, u), the state measured and the
        input applied at the previous sample (the model over the sample by one RK4 step)."""
        if self._sample_prediction is None:
            raise UsageError("prepare: build with the solver option split_update")
        x, u = np.array(x, dtype=float), np.array(u, dtype=float)
        self._prepared, self._gain_valid = self.initialized, False
        self._u_prep = self.U[:self.nu].copy() if self.initialized else self.U0[:self.nu].copy()
        status = OK
        if not self.initialized:
            status = NOT_INITIALIZED
        elif not (np.all(np.isfinite(x)) and self._settings_finite() and math.isfinite(t_next)
                  and np.all(np.isfinite(u))):
            status = NONFINITE_INPUT
        elif not t_next - self.t_prev > 0.0:
            status = BAD_TIME
        else:
            h = t_next - self.t_prev
            self._x_hat = np.array(self._sample_prediction(
                x, u, self.P_prev[:self.nref], h, self.params)).ravel()
            if np.all(np.isfinite(self._x_hat)):
                self._u_prep, status = self.update(t_next, self._x_hat)
            else:
                status = NONFINITE_INPUT
        self._prep_status = status
        self._gain_valid = not status & NO_GAIN
        return status

    def feedback(self, x) -> tuple[np.ndarray, int]:
        """The prepared input corrected by the first-stage gain of the last Riccati sweep,
        u_prep + K_0 (x - x_hat), kept strictly inside the bounds."""
        x = np.array(x, dtype=float)
        if not self.initialized:
            return self.U0[:self.nu].copy(), NOT_INITIALIZED
        if not self._prepared:
            return self.U[:self.nu].copy(), BAD_ARGUMENT
        u, status = self._u_prep.copy(), self._prep_status
        if not np.all(np.isfinite(x)):
            return u, status | NONFINITE_INPUT
        if not self._gain_valid:
            return u, status
        K0 = self._factor[2][0]
        nx = self.nx
        for j in range(self.nu):
            lo, hi = self.lo[j] + self.margin, self.hi[j] - self.margin
            v = 0.0
            for i in range(nx):
                v += K0[j * nx + i] * (x[i] - self._x_hat[i])
            v = self._u_prep[j] + v
            if not math.isfinite(v):
                v = self._u_prep[j]
            if v < lo or v > hi:
                v = lo if v < lo else hi
                status |= CLIPPED
            u[j] = v
        return u, status

    def _measure_constraints(self, x, P, dtau) -> int:
        hard, soft = self._violation(self.U, x, P, dtau, self.params, self.weights)
        self.constraint_violation = float(hard)
        return SOFT_ACTIVE if float(soft) > 0.0 else OK

    def _recover(self, status: int, x, P, Pdot) -> tuple[np.ndarray, int]:
        """The input to return: the solution's first input; after a divergence (recovery
        "reinit"), the fallback law's, clipped strictly inside the bounds, and a
        re-initialization at the next update."""
        u = self.U[:self.nu].copy()
        if not (status & DIVERGED and self.opts.recovery == "reinit"):
            return u, status
        self.reinit_pending = True
        if self._fallback is None:
            return u, status
        law = np.array(self._fallback(x, P[:self.nref], Pdot[:self.nref], self.params)).ravel()
        lo, hi = self.lo[:self.nu] + self.margin, self.hi[:self.nu] - self.margin
        clipped = np.where(law < lo, lo, np.where(law > hi, hi, law))
        if not np.all(np.isfinite(clipped)):
            return u, status
        return clipped, status | FALLBACK

    def get_solution(self) -> tuple[np.ndarray, np.ndarray]:
        return self.U.copy(), self.Udot.copy()

    @property
    def state_size(self) -> int:
        return (3 if self.pd else 2) * self.n

    def get_state(self) -> np.ndarray:
        """Everything an update starts from besides x, t: U, Udot (and mu)."""
        parts = [self.U, self.Udot] + ([self.mu] if self.pd else [])
        return np.concatenate(parts)

    def set_state(self, state) -> int:
        state = np.asarray(state, dtype=float)
        n = self.n
        status = self.set_solution(state[:n], state[n:2 * n])
        if status == OK and self.pd:
            mu = state[2 * n:3 * n]
            if not np.all(np.isfinite(mu)) or np.any(mu < 0):
                return BAD_ARGUMENT
            self.mu = mu.copy()
        return status

    def set_solution(self, U, Udot) -> int:
        """Overwrite the warm-start state (the replay check uses this); the cached residual
        is recomputed at the next update. The multipliers are kept."""
        U, Udot = np.array(U, dtype=float), np.array(Udot, dtype=float)
        if U.shape != (self.n,) or Udot.shape != (self.n,):
            return BAD_ARGUMENT
        if not (np.all(np.isfinite(U)) and np.all(np.isfinite(Udot))):
            return NONFINITE_INPUT
        if not np.all((U > self.lo) & (U < self.hi)):
            return BAD_ARGUMENT
        self.U, self.Udot = U.copy(), Udot.copy()
        self._F0_prev = None
        return OK


def bound_kind(inp) -> int:
    lo, hi = math.isfinite(inp.lower), math.isfinite(inp.upper)
    return BOTH if lo and hi else LOWER if lo else UPPER if hi else NONE


def _ahead_blocks(f, nref: int) -> int:
    """How many stage references (from ref_{i+1} on) a Riccati stage function's ref_ahead
    takes: its rows' largest relative degree (1 without such an input)."""
    if not nref or "ref_ahead" not in f.name_in():
        return 1
    return f.numel_in("ref_ahead") // nref
