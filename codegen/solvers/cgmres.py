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
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from .. import __version__, emit
from ..dsl import Problem
from ..errors import ProblemError, UsageError
from ..horizon import StageReference
from ..symbolic import OcpFunctions
from ..vec import dot, norm
from ..status import (BAD_ARGUMENT, BAD_TIME, CLIPPED, DIVERGED, FALLBACK,  # noqa: F401
                      NO_REFERENCE, NONFINITE_INPUT, NOT_INITIALIZED, OK, RECOVERED,
                      STATUS_NAMES)


@dataclass(frozen=True)
class CGMRESOptions:
    """Generation-time settings of the C/GMRES solver (SPEC 5.1)."""

    zeta: float = 10.0                  # continuation gain, A_s = -zeta I
    k_max: int = 4                      # GMRES iterations per update (fixed)
    fd_step: float = 1e-5               # forward-difference step delta
    gamma_init: float = 1e2             # barrier weight of the first initialization solve
    gamma_factor: float = 0.1           # gamma_{l+1} = gamma_factor * gamma_l
    gamma_levels: int = 6               # l_max: solves at init; gamma stays at the last value
    init_newton_iters: int = 20         # Newton iterations per gamma level at init (at most)
    init_krylov_dim: int = 0            # GMRES dimension of each Newton step (0: N * nu)
    init_gmres_restarts: int = 1        # GMRES cycles per Newton step
    init_line_search: int = 8           # step halvings per Newton step at most (Armijo on J_b)
    horizon_alpha: float = 0.0          # T(t) = T_f (1 - exp(-alpha t)); 0: T = T_f always
    fraction_to_boundary: float = 0.995
    residual_bound: float = 1e3         # ||G|| above this reports DIVERGED (tracking lost)
    warm_start: bool = True             # predictor GMRES starts from the previous Udot
    formulation: str = "barrier"        # bounds: "barrier" (primal) or "primal_dual" (condensed)
    preconditioner: str = "none"        # "none" or "diagonal" (frozen diag F0_U + current Sigma)
    corrector_k: int = 0                # GMRES iterations of the Newton corrector (0: none)
    corrector_steps: int = 1            # Newton corrector steps per update
    mu_floor: float = 0.005             # primal-dual: mu never drops below mu_floor * mu_old
    recovery: str = "none"              # "reinit": after DIVERGED, re-initialize next update

    def validated(self, problem: Problem) -> "CGMRESOptions":
        def positive(name, integer=False, allow_zero=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, np.integer)) and not isinstance(v, bool) if integer else \
                isinstance(v, (int, float)) and math.isfinite(v)
            if not ok or (v < 0 if allow_zero else v <= 0):
                kind = "integer" if integer else "number"
                raise ProblemError(f"solver option {name} = {v!r}: must be a "
                                   f"{'non-negative' if allow_zero else 'positive'} {kind}")
        for name in ("zeta", "fd_step", "gamma_init", "residual_bound"):
            positive(name)
        for name in ("k_max", "gamma_levels", "init_gmres_restarts"):
            positive(name, integer=True)
        for name in ("init_newton_iters", "init_krylov_dim", "init_line_search"):
            positive(name, integer=True, allow_zero=True)
        positive("horizon_alpha", allow_zero=True)
        positive("corrector_k", integer=True, allow_zero=True)
        positive("corrector_steps", integer=True)
        if self.formulation not in ("barrier", "primal_dual"):
            raise ProblemError(f"solver option formulation = {self.formulation!r}: choose "
                               "'barrier' or 'primal_dual'")
        if self.preconditioner not in ("none", "diagonal"):
            raise ProblemError(f"solver option preconditioner = {self.preconditioner!r}: "
                               "choose 'none' or 'diagonal'")
        if self.recovery not in ("none", "reinit"):
            raise ProblemError(f"solver option recovery = {self.recovery!r}: choose 'none' or "
                               "'reinit'")
        if not 0 < self.mu_floor < 1:
            raise ProblemError(f"solver option mu_floor = {self.mu_floor}: must be in (0, 1)")
        if not 0 < self.gamma_factor <= 1:
            raise ProblemError(f"solver option gamma_factor = {self.gamma_factor}: must be in "
                               "(0, 1]")
        if not 0 < self.fraction_to_boundary < 1:
            raise ProblemError("solver option fraction_to_boundary = "
                               f"{self.fraction_to_boundary}: must be in (0, 1)")
        n = problem.N * problem.nu
        for name in ("k_max", "init_krylov_dim", "corrector_k"):
            if getattr(self, name) > n:
                raise ProblemError(f"solver option {name} = {getattr(self, name)}: at most "
                                   f"N * nu = {n} (the number of unknowns)")
        for inp in problem.input_specs:
            width = inp.upper - inp.lower
            if math.isfinite(width) and self.fd_step > 1e-3 * width:
                raise ProblemError(f"solver option fd_step = {self.fd_step}: too large for the "
                                   f"bounds of input {inp.name!r} (width {width}); use at most "
                                   f"{1e-3 * width:g}")
        return self

    @property
    def krylov_dim_init(self) -> int:
        return self.init_krylov_dim

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def gamma_final(self) -> float:
        gamma = self.gamma_init
        for _ in range(self.gamma_levels - 1):
            gamma = gamma * self.gamma_factor
        return gamma

    @property
    def evals_per_update(self) -> int:
        """Residual evaluations per update: the shifted point, the warm-start product, the
        predictor's Krylov products, the correctors, and the monitor at the new point."""
        corr = self.corrector_steps * (1 + self.corrector_k) if self.corrector_k else 0
        return 1 + (1 if self.warm_start else 0) + self.k_max + corr + 1

    def oracle_settings(self) -> dict:
        """What defines the OCP this solver approximates, beyond the problem (for the oracle)."""
        return {"gamma": self.gamma_final, "horizon_alpha": self.horizon_alpha}


PRESETS = {
    # Algorithm 6 with the settings of section 6.2.4.
    "dissertation": CGMRESOptions(),
    # Condensed primal-dual bounds, frozen diagonal preconditioner, predictor GMRES(3) from
    # zero and one Newton corrector GMRES(5) per sample (docs/robust_cgmres.md).
    "robust": CGMRESOptions(formulation="primal_dual", preconditioner="diagonal", k_max=3,
                            warm_start=False, corrector_k=5, corrector_steps=1,
                            recovery="reinit"),
}
DEFAULT_PRESET = "robust"

# Variants compared by `nmpc-codegen report variants` (docs/robust_cgmres.md): name ->
# (preset, option overrides, what it is).
VARIANTS = {
    "literal": ("dissertation", {}, "Algorithm 6 as published (primal barrier, GMRES(4) "
                                    "warm-started, no corrector)"),
    "robust": ("robust", {}, "the default: primal-dual condensed, diagonal preconditioner, "
                             "predictor GMRES(3) from zero, corrector GMRES(5)"),
    "note": ("robust", {"k_max": 4}, "the research note's configuration: robust with "
                                     "predictor GMRES(4)"),
    "robust-c4": ("robust", {"corrector_k": 4}, "robust with corrector GMRES(4)"),
    "robust-2c3": ("robust", {"k_max": 4, "corrector_k": 3, "corrector_steps": 2},
                   "predictor GMRES(4), two corrector steps of GMRES(3)"),
    "robust-warm": ("robust", {"warm_start": True},
                    "robust with the predictor warm-started by the previous Udot"),
    "no-preconditioner": ("robust", {"preconditioner": "none"},
                          "robust without the preconditioner"),
    "no-corrector": ("robust", {"corrector_k": 0, "k_max": 9},
                     "robust without the corrector, predictor GMRES(9)"),
    "primal-robust": ("robust", {"formulation": "barrier"},
                      "primal barrier with the preconditioner and the corrector"),
}


FLOAT_EPS = 1.1920929e-07


def float_fd_step(problem: Problem) -> float:
    """Forward-difference step for single precision: 0.2 sqrt(eps_float) times the input
    scale (the largest finite bound); the double default 1e-5 vanishes in float against
    inputs of hundreds. Measured on the 9 Falcon cases (docs/firmware.md): steps of 0.02 to
    0.05 N track all 9 within 1.05x / 1.11x of the double build's MSE; 0.01 and below lose a
    case to rounding noise, 0.17 (sqrt(eps) times the scale) to truncation error."""
    scale = max([max(abs(b) for b in (i.lower, i.upper) if math.isfinite(b))
                 for i in problem.input_specs if i.bounded] or [1.0])
    return float(f"{0.2 * math.sqrt(FLOAT_EPS) * max(scale, 1.0):.2g}")


def options_for(problem: Problem, preset: str | None = None, single_precision: bool = False,
                **overrides) -> CGMRESOptions:
    name = preset or DEFAULT_PRESET
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r} for the cgmres solver; choose one of "
                         + ", ".join(PRESETS))
    opts = PRESETS[name]
    known = {f.name for f in fields(CGMRESOptions)}
    merged = {**problem.solver_options, **overrides}
    if single_precision and "fd_step" not in merged:
        merged["fd_step"] = float_fd_step(problem)
    for key in merged:
        if key not in known:
            raise ProblemError(f"unknown cgmres solver option {key!r}; known: "
                               + ", ".join(sorted(known)))
    return replace(opts, **merged).validated(problem)


class Status:
    """Readable view of a status bit mask."""

    @staticmethod
    def names(code: int) -> list[str]:
        return [name for bit, name in STATUS_NAMES.items() if code & bit] or ["ok"]


# Bound kinds of an input (generated C: the same codes).
NONE, LOWER, UPPER, BOTH = 0, 1, 2, 3


class CGMRESController:
    """Python reference of the generated C solver (same algorithm, same operation order)."""

    def __init__(self, problem: Problem, options: CGMRESOptions, ocp: OcpFunctions | None = None,
                 reference=None):
        self.problem = problem
        self.opts = options
        self.ocp = ocp or OcpFunctions(problem)
        self.N, self.nx, self.nu, self.nref = problem.N, problem.nx, problem.nu, problem.nref
        self.n = self.N * self.nu
        self._F0 = self.ocp.residual
        self._cost = self.ocp.cost
        self._fallback = self.ocp.fallback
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
        self.margin = 2.0 * options.fd_step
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
        self.linear_residual = math.nan

    # ---- runtime settings ---------------------------------------------------------------------
    def set_parameter(self, index: int, value: float) -> int:
        return self._set(self.params, index, value)

    def set_weight(self, index: int, value: float) -> int:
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
        tau = self.opts.fraction_to_boundary
        lower = self.lo + self.margin
        alt = U - tau * (U - self.lo)
        lower = np.where(alt > lower, alt, lower)
        upper = self.hi - self.margin
        alt = U + tau * (self.hi - U)
        upper = np.where(alt < upper, alt, upper)
        out = np.where(cand < lower, lower, np.where(cand > upper, upper, cand))
        return out, bool(np.any(out != cand))

    def _mu_step(self, mu, cand) -> np.ndarray:
        floor = self.opts.mu_floor * mu
        return np.where(cand < floor, floor, cand)

    def _gmres(self, apply, b, guess, kmax, M=None):
        """Algorithm 10: solve J y = b by GMRES(kmax) from guess, J applied by `apply`; with a
        diagonal M, right-preconditioned (J M^-1 z = b - J guess, y = guess + M^-1 z)."""
        nv = norm(guess)
        if nv > 0.0:
            r = b - apply(guess, False)
        else:
            r = b.copy()
        beta = norm(r)
        if not beta > 0.0:
            return guess.copy(), 0.0
        V = [r / beta]
        H = np.zeros((kmax + 1, kmax))
        cs, sn = np.zeros(kmax), np.zeros(kmax)
        g = np.zeros(kmax + 1)
        g[0] = beta
        used = 0
        for k in range(kmax):
            w = apply(V[k], True) if M is None else apply(V[k] / M, False)
            for j in range(k + 1):
                h = dot(w, V[j])
                H[j, k] = h
                w = w - h * V[j]
            hn = norm(w)
            H[k + 1, k] = hn
            for j in range(k):
                tmp = cs[j] * H[j, k] + sn[j] * H[j + 1, k]
                H[j + 1, k] = -sn[j] * H[j, k] + cs[j] * H[j + 1, k]
                H[j, k] = tmp
            a, c = H[k, k], H[k + 1, k]
            rr = math.sqrt(a * a + c * c)
            if not rr > 0.0:
                break
            cs[k], sn[k] = a / rr, c / rr
            H[k, k] = rr
            H[k + 1, k] = 0.0
            g[k + 1] = -sn[k] * g[k]
            g[k] = cs[k] * g[k]
            used = k + 1
            if not hn > 0.0:
                break
            V.append(w / hn)
        y = np.zeros(used)
        for i in reversed(range(used)):
            s = g[i]
            for j in range(i + 1, used):
                s = s - H[i, j] * y[j]
            y[i] = s / H[i, i]
        if M is None:
            out = guess.copy()
            for j in range(used):
                out = out + y[j] * V[j]
        else:
            z = np.zeros(self.n)
            for j in range(used):
                z = z + y[j] * V[j]
            out = guess + z / M
        return out, abs(g[used])

    # ---- Algorithm 6 --------------------------------------------------------------------------
    def init(self, t0: float, x0) -> tuple[np.ndarray, int]:
        """Newton-GMRES with the gamma continuation at (x0, t0); returns (u0, status)."""
        x0 = np.array(x0, dtype=float)
        self.t_start = t0
        self.initialized = False
        U = self.U0.copy()
        u_safe = U[:self.nu].copy()
        if not np.all(np.isfinite(x0)) or not math.isfinite(t0) or not self._settings_finite():
            return u_safe, NONFINITE_INPUT | NOT_INITIALIZED
        if self.runtime_reference and self.horizon.given is None:
            return u_safe, NO_REFERENCE | NOT_INITIALIZED
        self.horizon.commit(None)
        finite, ref, anchor = self.horizon.evaluate(t0, t0)
        if not finite:
            return u_safe, NONFINITE_INPUT | NOT_INITIALIZED
        self.horizon.commit(anchor)
        P, Pdot, dtau, dtau_rate = ref
        o = self.opts
        kdim = o.init_krylov_dim or self.n
        gamma = o.gamma_init
        status = OK
        for level in range(o.gamma_levels):
            if level > 0:
                gamma = gamma * o.gamma_factor
            F0 = self.F0(U, x0, P, dtau)
            G = F0 + self.barrier_gradient(U, gamma)
            J = self.barrier_cost(U, x0, P, dtau, gamma)
            for _ in range(o.init_newton_iters):
                Sigma = self.barrier_curvature(U, gamma)
                apply = self._smooth_operator(U, x0, P, dtau, F0, Sigma)
                step = np.zeros(self.n)
                for _ in range(o.init_gmres_restarts):
                    step, _ = self._gmres(apply, -G, step, kdim)
                slope = dot(G, step)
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

    def barrier_cost(self, U, x, P, dtau, gamma) -> float:
        """J_b = J(U) - dtau gamma sum log(distances to the finite bounds) (inf outside)."""
        J = float(self._cost(U, x, P, dtau, self.params, self.weights))
        s = 0.0
        for i in range(self.n):
            k = int(self.kind[i])
            if k & LOWER:
                d = U[i] - self.lo[i]
                s = s + (math.log(d) if d > 0.0 else -math.inf)
            if k & UPPER:
                d = self.hi[i] - U[i]
                s = s + (math.log(d) if d > 0.0 else -math.inf)
        return J - dtau * gamma * s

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
        return OK if self.residual_norm <= self.opts.residual_bound else DIVERGED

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
            mu_new = self._mu_step(mu, mu + h * mudot)
            if not np.all(np.isfinite(mu_new)):
                return DIVERGED
            self.mu = mu_new
        self.U, self.Udot = new, Udot
        return CLIPPED if clipped else OK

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
            mu_new = self._mu_step(mu, mu + dmu)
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
            u, status = self.init(t, x)
            return u, status | RECOVERED
        finite, ref, anchor = self.horizon.evaluate(t, self.t_start)
        if not finite:
            return u_prev, NONFINITE_INPUT
        P, Pdot, dtau, dtau_rate = ref
        xdot = (x - self.x_prev) / h
        status = self.continuation_step(h, xdot)
        self.horizon.commit(anchor)
        if not status & DIVERGED:
            for _ in range(self.opts.corrector_steps if self.opts.corrector_k else 0):
                status |= self.corrector_step(x, P, dtau)
        self.x_prev, self.t_prev = x, t
        self.P_prev, self.Pdot_prev, self.dtau_prev, self.dtau_rate_prev = P, Pdot, dtau, dtau_rate
        self._F0_prev = self.F0(self.U, x, P, dtau)
        self.residual_norm = self.residual_of(self.U, self.mu, self._F0_prev)
        return self._recover(status | self._monitor(), x, P, Pdot)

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


def floor_function(problem: Problem, options: CGMRESOptions) -> tuple[str, int]:
    """The model function an update is made of, and its evaluations per update (bench)."""
    return f"{problem.name}_residual", options.evals_per_update


def solution_size(problem: Problem, options: CGMRESOptions) -> int:
    """Entries of the solver state compared step by step (U; the rest is Udot, mu)."""
    return problem.N * problem.nu


def bound_kind(inp) -> int:
    lo, hi = math.isfinite(inp.lower), math.isfinite(inp.upper)
    return BOTH if lo and hi else LOWER if lo else UPPER if hi else NONE


# ---- code generation ----------------------------------------------------------------------
TEMPLATES = "cgmres"


def controller(problem: Problem, options: CGMRESOptions, ocp: OcpFunctions, scenario):
    """The Python reference controller for a scenario (its reference compiled in, or supplied)."""
    ref = None if problem.reference_mode == "runtime" else \
        ocp.reference(scenario, f"{problem.name}_reference")
    return CGMRESController(problem, options, ocp, ref)


def _context(problem: Problem, options: CGMRESOptions, preset: str) -> dict:
    n = problem.N * problem.nu
    offsets, off = [], 0
    for w in problem.weight_specs:
        offsets.append({"name": w.name, "offset": off, "size": len(w.default),
                        "default": list(w.default)})
        off += len(w.default)
    gamma_final = options.gamma_final
    return {
        "p": problem.name, "P": problem.name.upper(), "version": __version__,
        "nx": problem.nx, "nu": problem.nu, "N": problem.N, "nref": problem.nref,
        "nparam": problem.nparam, "nweight": problem.nweight, "ndist": problem.ndist, "n": n,
        "kdim": max(options.k_max, options.corrector_k, options.init_krylov_dim or n),
        "init_kdim": options.init_krylov_dim or n,
        "opts": options, "preset": preset, "gamma_final": gamma_final,
        "margin": 2.0 * options.fd_step, "T_f": problem.N * problem.prediction_step,
        "step": problem.prediction_step, "discretization": problem.discretization,
        "runtime_reference": problem.reference_mode == "runtime",
        "state_names": problem.state_names, "input_names": problem.input_names,
        "ref_names": [r.name for r in problem.reference_specs],
        "inputs": problem.input_specs, "params": problem.parameter_specs, "weights": offsets,
        "weight_defaults": list(problem.default_weights()),
        "references": problem.reference_specs,
        "angles": [k for k, r in enumerate(problem.reference_specs) if r.angle],
        "fallback": problem.fallback is not None and options.recovery == "reinit",
        "pd": options.formulation == "primal_dual",
        "precond": options.preconditioner == "diagonal",
        "bound_kinds": [bound_kind(i) for i in problem.input_specs],
        "evals_per_update": options.evals_per_update,
        "state_size": (3 if options.formulation == "primal_dual" else 2) * n,
    }


def generated_files(problem: Problem, options: CGMRESOptions, ocp: OcpFunctions, scenario,
                    preset: str, single_precision: bool = False) -> dict[str, str]:
    """Every file of the generated solver folder, by name."""
    p = problem.name
    functions = [ocp.residual, ocp.cost]
    if problem.reference_mode == "compiled":
        functions.append(ocp.reference(scenario, f"{p}_reference"))
    if ocp.fallback is not None and options.recovery == "reinit":
        functions.append(ocp.fallback)
    model = emit.casadi_sources(functions, p, f"{p}_model")
    ctx = _context(problem, options, preset)
    ctx["casadi"] = emit.casadi_work_sizes(functions)
    ctx["single_precision"] = single_precision
    settings = {"preset": preset, "options": options.to_dict(), "N": problem.N,
                "step": problem.prediction_step, "discretization": problem.discretization,
                "reference_mode": problem.reference_mode,
                "scenario": scenario.name if problem.reference_mode == "compiled" else None,
                "single_precision": single_precision}
    return emit.solver_folder(TEMPLATES, model, ctx, settings)


def harness_files(problem: Problem, options: CGMRESOptions, ocp: OcpFunctions,
                  scenario) -> dict[str, str]:
    """The harness support folder: plant and scenario reference in C, and the adapter."""
    return emit.harness_support(TEMPLATES, ocp.plant,
                                ocp.reference(scenario, f"{problem.name}_scenario_reference"),
                                _context(problem, options, ""))
