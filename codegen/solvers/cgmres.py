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

# Status flags (bit mask), identical in the generated C.
OK = 0
NONFINITE_INPUT = 1
DIVERGED = 2
CLIPPED = 4
BAD_TIME = 8
NOT_INITIALIZED = 16
NO_REFERENCE = 32
BAD_ARGUMENT = 64
STATUS_NAMES = {NONFINITE_INPUT: "nonfinite_input", DIVERGED: "diverged",
                CLIPPED: "barrier_clipped", BAD_TIME: "bad_time",
                NOT_INITIALIZED: "not_initialized", NO_REFERENCE: "no_reference",
                BAD_ARGUMENT: "bad_argument"}


@dataclass(frozen=True)
class CGMRESOptions:
    """Generation-time settings of the C/GMRES solver (SPEC 5.1)."""

    zeta: float = 10.0                  # continuation gain, A_s = -zeta I
    k_max: int = 4                      # GMRES iterations per update (fixed)
    fd_step: float = 1e-5               # forward-difference step delta
    gamma_init: float = 1e2             # barrier weight of the first initialization solve
    gamma_factor: float = 0.1           # gamma_{l+1} = gamma_factor * gamma_l
    gamma_levels: int = 6               # l_max: solves at init; gamma stays at the last value
    init_newton_iters: int = 10         # Newton iterations per gamma level at init
    init_krylov_dim: int = 0            # GMRES dimension of each Newton step (0: N * nu)
    init_gmres_restarts: int = 1        # GMRES cycles per Newton step
    init_line_search: int = 8           # step halvings per Newton step at most
    horizon_alpha: float = 0.0          # T(t) = T_f (1 - exp(-alpha t)); 0: T = T_f always
    fraction_to_boundary: float = 0.995
    residual_bound: float = 1e3         # ||G|| above this reports DIVERGED (tracking lost)
    warm_start: bool = True             # GMRES starts from the previous Udot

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
        if not 0 < self.gamma_factor <= 1:
            raise ProblemError(f"solver option gamma_factor = {self.gamma_factor}: must be in "
                               "(0, 1]")
        if not 0 < self.fraction_to_boundary < 1:
            raise ProblemError("solver option fraction_to_boundary = "
                               f"{self.fraction_to_boundary}: must be in (0, 1)")
        n = problem.N * problem.nu
        if self.k_max > n or self.init_krylov_dim > n:
            raise ProblemError(f"solver option k_max = {self.k_max} / init_krylov_dim = "
                               f"{self.init_krylov_dim}: at most N * nu = {n} (the number of "
                               "unknowns)")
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

    def oracle_settings(self) -> dict:
        """What defines the OCP this solver approximates, beyond the problem (for the oracle)."""
        return {"gamma": self.gamma_final, "horizon_alpha": self.horizon_alpha}


PRESETS = {
    # Algorithm 6 with the settings of section 6.2.4.
    "dissertation": CGMRESOptions(),
}
DEFAULT_PRESET = "dissertation"


def options_for(problem: Problem, preset: str | None = None, **overrides) -> CGMRESOptions:
    name = preset or DEFAULT_PRESET
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r} for the cgmres solver; choose one of "
                         + ", ".join(PRESETS))
    opts = PRESETS[name]
    known = {f.name for f in fields(CGMRESOptions)}
    merged = {**problem.solver_options, **overrides}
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
        self.runtime_reference = problem.reference_mode == "runtime"
        if not self.runtime_reference and reference is None:
            raise UsageError("a compiled-reference controller needs its scenario reference")
        self.horizon = StageReference(problem, options.horizon_alpha, reference)
        lo = np.array([i.lower for i in problem.input_specs], dtype=float)
        hi = np.array([i.upper for i in problem.input_specs], dtype=float)
        self.lo, self.hi = np.tile(lo, self.N), np.tile(hi, self.N)
        self.margin = 2.0 * options.fd_step
        self.U0 = np.tile([i.initial for i in problem.input_specs], self.N).astype(float)
        self.params = problem.default_parameters()
        self.weights = problem.default_weights()
        self.initialized = False
        self.U, self.Udot = self.U0.copy(), np.zeros(self.n)
        self.t_start = 0.0
        self._G_prev = None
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
        self._G_prev = None  # the cached residual is stale
        return OK

    def set_reference(self, P: np.ndarray, Pdot: np.ndarray) -> None:
        """Runtime-reference mode: stage values p_0..p_N and rates at stage_times(t)."""
        self.horizon.set_given(P, Pdot)

    def stage_times(self, t: float) -> np.ndarray:
        return self.horizon.stage_times(t, self.t_start if self.initialized else t)

    # ---- residual -------------------------------------------------------------------------------
    def G(self, U, x, P, dtau, gamma) -> np.ndarray:
        F0 = np.array(self._F0(U, x, P, dtau, self.params, self.weights)).ravel()
        return F0 + gamma * (1.0 / (self.hi - U) - 1.0 / (U - self.lo))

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

    def _gmres(self, U, x, P, dtau, gamma, G_base, b, guess, kmax):
        """Algorithm 10: solve (dG/dU) y = b by forward-difference GMRES(kmax) from guess."""
        d = self.opts.fd_step
        nv = norm(guess)
        if nv > 0.0:
            w = guess / nv
            Ad = (self.G(U + d * w, x, P, dtau, gamma) - G_base) / d * nv
            r = b - Ad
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
            w = (self.G(U + d * V[k], x, P, dtau, gamma) - G_base) / d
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
        out = guess.copy()
        for j in range(used):
            out = out + y[j] * V[j]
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
            G0 = self.G(U, x0, P, dtau, gamma)
            r0 = norm(G0)
            for _ in range(o.init_newton_iters):
                step = np.zeros(self.n)
                for _ in range(o.init_gmres_restarts):
                    step, _ = self._gmres(U, x0, P, dtau, gamma, G0, -G0, step, kdim)
                accepted = self._line_search(U, step, x0, P, dtau, gamma, r0)
                if accepted is None:
                    break  # no decrease along this Newton direction: next gamma level
                U, G0, r0 = accepted
        if not np.all(np.isfinite(U)):
            status |= DIVERGED
        self.gamma = gamma
        self.U = U
        self.Udot = np.zeros(self.n)
        self.x_prev, self.t_prev = x0, t0
        self.P_prev, self.Pdot_prev, self.dtau_prev, self.dtau_rate_prev = P, Pdot, dtau, dtau_rate
        self._G_prev = self.G(U, x0, P, dtau, gamma)
        self.residual_norm = norm(self._G_prev)
        self.initialized = True
        return U[:self.nu].copy(), status | self._monitor()

    def _line_search(self, U, step, x, P, dtau, gamma, r0):
        """Newton step of init: the largest a <= 1 keeping every input within the fraction
        of its distance to the bounds, halved (at most init_line_search times) until
        ||G|| decreases by the Armijo factor (1 - 1e-4 a). None if no trial decreases it."""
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
            trial = U + a * step
            G1 = self.G(trial, x, P, dtau, gamma)
            r1 = norm(G1)
            if r1 <= (1.0 - 1e-4 * a) * r0:
                return trial, G1, r1
            a = 0.5 * a
        return None

    def _settings_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.params)) and np.all(np.isfinite(self.weights)))

    def _monitor(self) -> int:
        return OK if self.residual_norm <= self.opts.residual_bound else DIVERGED

    def continuation_step(self, h: float, xdot: np.ndarray) -> int:
        """Algorithm 10 plus the Euler step on U from the stored (U, x_prev, t_prev)."""
        o = self.opts
        d = o.fd_step
        if self._G_prev is None:
            self._G_prev = self.G(self.U, self.x_prev, self.P_prev, self.dtau_prev, self.gamma)
        G0 = self._G_prev
        x1 = self.x_prev + d * xdot
        P1 = self.P_prev + d * self.Pdot_prev
        dtau1 = self.dtau_prev + d * self.dtau_rate_prev
        G1 = self.G(self.U, x1, P1, dtau1, self.gamma)
        b = -o.zeta * G0 - (G1 - G0) / d
        guess = self.Udot if o.warm_start else np.zeros(self.n)
        Udot, self.linear_residual = self._gmres(self.U, x1, P1, dtau1, self.gamma, G1, b,
                                                 guess, o.k_max)
        new, clipped = self._safeguard(self.U, self.U + h * Udot)
        if not (np.all(np.isfinite(new)) and np.all(np.isfinite(Udot))):
            return DIVERGED
        self.U, self.Udot = new, Udot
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
        finite, ref, anchor = self.horizon.evaluate(t, self.t_start)
        if not finite:
            return u_prev, NONFINITE_INPUT
        xdot = (x - self.x_prev) / h
        status = self.continuation_step(h, xdot)
        self.horizon.commit(anchor)
        P, Pdot, dtau, dtau_rate = ref
        self.x_prev, self.t_prev = x, t
        self.P_prev, self.Pdot_prev, self.dtau_prev, self.dtau_rate_prev = P, Pdot, dtau, dtau_rate
        self._G_prev = self.G(self.U, x, P, dtau, self.gamma)
        self.residual_norm = norm(self._G_prev)
        return self.U[:self.nu].copy(), status | self._monitor()

    def get_solution(self) -> tuple[np.ndarray, np.ndarray]:
        return self.U.copy(), self.Udot.copy()

    def set_solution(self, U, Udot) -> int:
        """Overwrite the warm-start state (the replay check uses this); the cached residual
        is recomputed at the next update."""
        U, Udot = np.array(U, dtype=float), np.array(Udot, dtype=float)
        if U.shape != (self.n,) or Udot.shape != (self.n,):
            return BAD_ARGUMENT
        if not (np.all(np.isfinite(U)) and np.all(np.isfinite(Udot))):
            return NONFINITE_INPUT
        if not np.all((U > self.lo) & (U < self.hi)):
            return BAD_ARGUMENT
        self.U, self.Udot = U.copy(), Udot.copy()
        self._G_prev = None
        return OK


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
        "kdim": max(options.k_max, options.init_krylov_dim or n),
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
    }


def generated_files(problem: Problem, options: CGMRESOptions, ocp: OcpFunctions, scenario,
                    preset: str, single_precision: bool = False) -> dict[str, str]:
    """Every file of the generated solver folder, by name."""
    p = problem.name
    functions = [ocp.residual]
    if problem.reference_mode == "compiled":
        functions.append(ocp.reference(scenario, f"{p}_reference"))
    model = emit.casadi_sources(functions, p, f"{p}_model")
    ctx = _context(problem, options, preset)
    ctx["casadi"] = emit.casadi_work_sizes(functions)
    ctx["single_precision"] = single_precision
    settings = {"preset": preset, "options": options.to_dict(), "N": problem.N,
                "step": problem.prediction_step, "discretization": problem.discretization,
                "reference_mode": problem.reference_mode,
                "scenario": scenario.name if problem.reference_mode == "compiled" else None,
                "single_precision": single_precision}
    ctx["problem_hash"] = emit.problem_hash({
        "model": model, "settings": settings, "context": {k: str(v) for k, v in ctx.items()}})
    env = emit.environment(TEMPLATES)
    sources = [f"{p}.c", f"{p}_model.c"]
    files = dict(model)
    files[f"{p}_config.h"] = emit.render(env, "config.h.j2", ctx)
    files[f"{p}.h"] = emit.render(env, "solver.h.j2", ctx)
    files[f"{p}.c"] = emit.render(env, "solver.c.j2", ctx)
    files["CMakeLists.txt"] = emit.render(env, "CMakeLists.txt.j2", {**ctx, "sources": sources})
    files["metadata.json"] = emit.metadata("cgmres", p, ctx["problem_hash"], settings, list(files))
    return files


def harness_files(problem: Problem, options: CGMRESOptions, ocp: OcpFunctions,
                  scenario) -> dict[str, str]:
    """The harness support folder: plant and scenario reference in C, and the adapter."""
    p = problem.name
    functions = [ocp.plant, ocp.reference(scenario, f"{p}_scenario_reference")]
    files = emit.casadi_sources(functions, f"{p}_harness", f"{p}_harness_model")
    files[f"{p}_harness_config.h"] = (f"#ifndef {p.upper()}_HARNESS_CONFIG_H\n"
                                      f"#define {p.upper()}_HARNESS_CONFIG_H\n"
                                      f"typedef double {p}_harness_real;\n#endif\n")
    ctx = _context(problem, options, "")
    ctx["support_sizes"] = emit.casadi_work_sizes(functions)
    files["harness_adapter.hpp"] = emit.render(emit.environment(TEMPLATES),
                                               "harness_adapter.hpp.j2", ctx)
    return files
