"""The exact-NMPC oracle: the discretized OCP a solver approximates, solved to convergence by
IPOPT (shipped with CasADi) at every sample, and the quality report of a solver against it.

Same prediction discretization and costs as the generated solver (symbolic.OcpFunctions).
Input bounds either as the solver's barrier (bounds="barrier": -gamma [log(u - lo) +
log(hi - u)] in the stage cost, gamma at the solver's final value, so the optimum is the one
the solver tracks) or as hard bounds (bounds="hard": the problem without the barrier). The
general constraints likewise: in barrier mode the hard ones as the solver's relaxed barrier
(derive/constraints.py), in hard mode as IPOPT constraints; hard equalities in both as IPOPT
constraints (the solver keeps them exactly too); soft ones in both as the solver's penalty
(the same OCP)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..derive import OcpFunctions, StageReference
from ..derive.evaluate import Evaluator
from ..errors import UsageError
from ..problem import Problem

BOUNDS = ("barrier", "hard")
IPOPT_OPTIONS = {"ipopt.tol": 1e-10, "ipopt.acceptable_tol": 1e-8, "ipopt.max_iter": 1000,
                 "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                 "ipopt.bound_relax_factor": 0.0, "ipopt.honor_original_bounds": "yes"}
OK, FAILED = 0, 2  # status of a sample: FAILED is the solver-diverged flag of the solvers


@dataclass
class Solution:
    U: np.ndarray
    J: float
    success: bool
    iterations: int
    seconds: float
    return_status: str


class OracleNLP:
    """min_U J(U) (+ barrier) for given (x0, P, dtau, params, weights), by IPOPT.

    formulation "single": the variables are U (single shooting, as the solver);
    "multiple": U and the predicted states with the dynamics as constraints (an independent
    check of the single-shooting solution)."""

    def __init__(self, problem: Problem, ocp: OcpFunctions, bounds: str = "barrier",
                 gamma: float = 1e-3, formulation: str = "single", plugin: str = "ipopt",
                 options: dict | None = None):
        if bounds not in BOUNDS:
            raise UsageError(f"bounds {bounds!r}: choose one of {', '.join(BOUNDS)}")
        if formulation not in ("single", "multiple"):
            raise UsageError(f"formulation {formulation!r}: single or multiple")
        self.problem, self.bounds, self.gamma = problem, bounds, gamma
        N, nu, nx, nref = problem.N, problem.nu, problem.nx, problem.nref
        self.n = N * nu
        U = ca.SX.sym("U", self.n)
        x0, P = ca.SX.sym("x0", nx), ca.SX.sym("P", nref * (N + 1))
        dtau = ca.SX.sym("dtau")
        th, w = ca.SX.sym("params", problem.nparam), ca.SX.sym("weights", problem.nweight)
        lo = np.tile([i.lower for i in problem.input_specs], N)
        hi = np.tile([i.upper for i in problem.input_specs], N)
        barrier = 0
        if bounds == "barrier":
            for j in range(self.n):
                if math.isfinite(lo[j]):
                    barrier -= gamma * ca.log(U[j] - lo[j])
                if math.isfinite(hi[j]):
                    barrier -= gamma * ca.log(hi[j] - U[j])
        params = ca.vertcat(x0, P, dtau, th, w)
        exact = bounds == "hard" and any(c.soft is None for c in problem.general_constraints)
        # hard equalities are IPOPT constraints in both modes (the solver has no barrier of
        # them), and its cost is the plain one (not the line search's L1 merit)
        equalities = any(c.is_hard_equality for c in problem.general_constraints)
        if exact or equalities:
            ocp = OcpFunctions(problem, hard_terms=not exact, merit=False)
        which = None if exact else "equalities"
        if formulation == "single":
            J = ocp.cost(U, x0, P, dtau, th, w) + dtau * barrier
            nlp = {"x": U, "p": params, "f": J}
            self._lbx, self._ubx = lo, hi
            self._lbg = self._ubg = np.zeros(0)
            if exact or equalities:
                G, self._lbg, self._ubg = hard_constraints(
                    problem, ocp.forward_states(U, x0, P, dtau, th), ocp.blocks(U, P), th,
                    which)
                nlp["g"] = G
        else:
            X = ca.SX.sym("X", nx * N)
            phi = ocp.increment
            xs = [x0] + [X[nx * i:nx * (i + 1)] for i in range(N)]
            us = [U[nu * i:nu * (i + 1)] for i in range(N)]
            ps = [P[nref * i:nref * (i + 1)] for i in range(N + 1)]
            g, J = [], 0
            term = ca.Function("g", [problem.x_sym, problem.ref_sym, problem.param_sym,
                                     problem.weight_sym], [ocp.terminal_cost])
            for i in range(N):
                g.append(xs[i + 1] - (xs[i] + dtau * phi(xs[i], us[i], ps[i], dtau, th)))
                J += dtau * ocp.stage(i)[1](xs[i], us[i], ps[i], th, w)
            J += term(xs[N], ps[N], th, w) + dtau * barrier
            self._lbg = self._ubg = np.zeros(nx * N)
            if exact or equalities:
                G, lbg, ubg = hard_constraints(problem, xs, (us, ps), th, which)
                g.append(G)
                self._lbg = np.concatenate([self._lbg, lbg])
                self._ubg = np.concatenate([self._ubg, ubg])
            nlp = {"x": ca.vertcat(U, X), "p": params, "f": J, "g": ca.vertcat(*g)}
            self._lbx = np.concatenate([lo, np.full(nx * N, -np.inf)])
            self._ubx = np.concatenate([hi, np.full(nx * N, np.inf)])
            self._predict = Evaluator(ocp.predicted_states)
        self.formulation = formulation
        self.solver = ca.nlpsol(f"{problem.name}_{plugin}_{formulation}", plugin, nlp,
                                IPOPT_OPTIONS if options is None else options)
        total = ocp.cost(U, x0, P, dtau, th, w) + dtau * barrier
        self._cost = Evaluator(ca.Function("J", [U, params], [total]))
        self._grad = Evaluator(ca.Function("dJ", [U, params], [ca.gradient(total, U) / dtau]))

    def cost(self, U, x0, P, dtau, params, weights) -> float:
        """The oracle's objective at U (with the barrier in barrier mode; inf outside)."""
        U = np.asarray(U, dtype=float)
        if self.bounds == "barrier":
            lo, hi = self._lbx[:self.n], self._ubx[:self.n]
            if not np.all((U > lo) & (U < hi)):
                return math.inf
        return float(self._cost(U, np.concatenate([x0, P, [dtau], params, weights])))

    def kkt_residual(self, U, x0, P, dtau, params, weights) -> float:
        """Optimality of U, independent of IPOPT's own test: with the barrier ||dJ/dU|| / dtau
        (the C/GMRES residual ||G||); with hard bounds the projected gradient
        ||U - clip(U - dJ/dU / dtau, lo, hi)||."""
        U = np.asarray(U, dtype=float)
        g = np.array(self._grad(U, np.concatenate([x0, P, [dtau], params, weights]))).ravel()
        if self.bounds == "barrier":
            return float(np.linalg.norm(g))
        lo, hi = self._lbx[:self.n], self._ubx[:self.n]
        return float(np.linalg.norm(U - np.clip(U - g, lo, hi)))

    def solve(self, x0, P, dtau, params, weights, U_init) -> Solution:
        p = np.concatenate([x0, P, [dtau], params, weights])
        x_init = np.asarray(U_init, dtype=float)
        if self.formulation == "multiple":
            X = np.array(self._predict(x_init, x0, P, dtau, params)).ravel()[self.problem.nx:]
            x_init = np.concatenate([x_init, X])
        start = time.perf_counter()
        sol = self.solver(x0=x_init, p=p, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg,
                          ubg=self._ubg)
        seconds = time.perf_counter() - start
        stats = self.solver.stats()
        U = np.array(sol["x"]).ravel()[:self.n]
        return Solution(U, float(sol["f"]), bool(stats["success"]),
                        int(stats.get("iter_count", -1)), seconds, str(stats["return_status"]))


def hard_constraints(problem: Problem, xs, blocks, th, which: str | None = None):
    """The hard general constraints (which="equalities": the hard equalities only) over a
    horizon of predicted states xs (x_0..x_N) and inputs, as (G, lower, upper) for IPOPT."""
    from ..derive.constraints import along
    us, ps = blocks
    G, lo, hi = [], [], []
    for c in problem.general_constraints:
        if c.soft is not None or (which == "equalities" and not c.is_hard_equality):
            continue
        for _, g in along(problem, c, xs, us, ps, th):
            G.append(g)
            lo += list(c.lower)
            hi += list(c.upper)
    return ca.vertcat(*G), np.array(lo, dtype=float), np.array(hi, dtype=float)


def sample_violations(problem: Problem, run, soft: bool = False) -> np.ndarray:
    """The largest violation of a hard general constraint at each sample of a closed loop:
    path and first-stage constraints at the sample's state and applied input (0 where every
    one holds). Terminal constraints hold on the predictions: the solvers report those.
    soft: the soft constraints instead of the hard ones."""
    from ..derive.constraints import equality_delay, violation
    hard = [c for c in problem.general_constraints
            if (c.soft is not None) == soft and c.stage != "terminal"]
    out = np.zeros(len(run.t))
    # a hard equality on states of relative degree k holds from x_k on (the states before
    # are the start's, not decided)
    params = np.tile(problem.default_parameters()[:, None], len(run.t))
    delays = {c.name: equality_delay(problem, c) for c in hard}
    for first in sorted(set(delays.values())):
        group = [c for c in hard if delays[c.name] == first]
        v = ca.SX(0)
        for c in group:
            v = ca.fmax(v, violation(c, c.expr))
        f = ca.Function("v", [problem.x_sym, problem.u_sym, problem.ref_sym,
                              problem.param_sym], [v]).map(len(run.t))
        values = np.array(f(run.x.T, run.u.T, run.ref.T, params)).ravel()
        out[first:] = np.maximum(out[first:], values[first:])
    return out


def constraint_violation(problem: Problem, run) -> float:
    """The largest of sample_violations (0 when every hard constraint holds)."""
    return float(np.max(sample_violations(problem, run)))


def shift(U: np.ndarray, nu: int) -> np.ndarray:
    """The warm start of the next sample: drop the first input, repeat the last."""
    return np.concatenate([U[nu:], U[-nu:]])


class IpoptController:
    """Closed-loop backend: the oracle solved at every sample, warm-started by the shifted
    previous solution. Same interface as the Python reference solvers."""

    def __init__(self, problem: Problem, ocp: OcpFunctions, reference=None,
                 bounds: str = "barrier", gamma: float = 1e-3, horizon_alpha: float = 0.0,
                 nlp: "OracleNLP | None" = None):
        self.problem, self.nu = problem, problem.nu
        self.nlp = nlp or OracleNLP(problem, ocp, bounds, gamma)
        self.horizon = StageReference(problem, horizon_alpha, reference)
        self.params = problem.default_parameters()
        self.weights = problem.default_weights()
        self.U = np.tile([i.initial for i in problem.input_specs], problem.N).astype(float)
        self.t_start, self.initialized = 0.0, False
        self.residual_norm = math.nan
        self.solutions: list[Solution] = []

    def stage_times(self, t: float) -> np.ndarray:
        return self.horizon.stage_times(t, self.t_start if self.initialized else t)

    def set_reference(self, P, Pdot) -> None:
        self.horizon.set_given(P, Pdot)

    def get_solution(self):
        return self.U.copy(), np.zeros_like(self.U)

    def _solve(self, t: float, x, warm) -> tuple[np.ndarray, int]:
        finite, (P, _, dtau, _), anchor = self.horizon.evaluate(t, self.t_start)
        if not finite:
            raise UsageError(f"the reference is not finite at t = {t}")
        self.horizon.commit(anchor)
        x = np.asarray(x, float)
        params = self.problem.hold(x, self.params)  # the sample values at this state
        sol = self.nlp.solve(x, P, dtau, params, self.weights, warm)
        self.solutions.append(sol)
        self.U = sol.U
        self.residual_norm = self.nlp.kkt_residual(sol.U, x, P, dtau, params, self.weights)
        return self.U[:self.nu].copy(), OK if sol.success else FAILED

    def init(self, t0: float, x0):
        self.t_start, self.initialized = t0, True
        self.horizon.commit(None)
        return self._solve(t0, x0, self.U)

    def update(self, t: float, x):
        return self._solve(t, x, shift(self.U, self.nu))


def stage_references(problem: Problem, reference, horizon_alpha: float, times) -> list:
    """(P, dtau) at the given sample times, unwrapped along them as a solver would."""
    sr = StageReference(problem, horizon_alpha, reference, runtime=False)
    out = []
    for t in times:
        _, (P, _, dtau, _), anchor = sr.evaluate(float(t), float(times[0]))
        sr.commit(anchor)
        out.append((P, dtau))
    return out


def suboptimality(problem: Problem, ocp: OcpFunctions, run, reference, bounds: str,
                  gamma: float, horizon_alpha: float, params=None, weights=None,
                  progress=None) -> dict:
    """Relative cost suboptimality (J(U_k) - J*_k) / |J*_k| of the solver's input sequence U_k
    at every sample, J*_k by IPOPT from the same state and time (warm-started at U_k)."""
    if run.solution is None:
        raise ValueError("the run did not record the solver's input sequences")
    nlp = OracleNLP(problem, ocp, bounds, gamma)
    params = problem.default_parameters() if params is None else params
    weights = problem.default_weights() if weights is None else weights
    n = problem.N * problem.nu
    rel, seconds, failed = [], [], 0
    refs = stage_references(problem, reference, horizon_alpha, run.t)
    for k, (x, (P, dtau)) in enumerate(zip(run.x, refs)):
        U = run.solution[k, :n]
        held = problem.hold(x, params)  # the sample values the solver used at this state
        sol = nlp.solve(x, P, dtau, held, weights, U)
        J = nlp.cost(U, x, P, dtau, held, weights)
        failed += not sol.success
        seconds.append(sol.seconds)
        rel.append((J - sol.J) / max(abs(sol.J), 1e-300))
        if progress:
            progress(k + 1, len(run.t))
    rel = np.array(rel)
    return {"mean": float(np.mean(rel)), "median": float(np.median(rel)),
            "p95": float(np.percentile(rel, 95)), "max": float(np.max(rel)),
            "min": float(np.min(rel)), "ipopt_failures": failed,
            "ipopt_seconds_median": float(np.median(seconds))}


def predicted_violation(problem: Problem, ocp: OcpFunctions, run, reference,
                        horizon_alpha: float) -> dict | None:
    """The largest hard violation over the horizon each recorded input sequence U_k predicts
    from its sample (ocp.violation, what <prefix>_constraint_violation reports): max and
    median over the samples; None without general constraints or recorded sequences. Next
    to the closed-loop violation it separates what the solver leaves on its own predictions
    from what the plant does between samples."""
    if ocp.violation is None or run.solution is None:
        return None
    params, weights = problem.default_parameters(), problem.default_weights()
    n = problem.N * problem.nu
    refs = stage_references(problem, reference, horizon_alpha, run.t)
    worst = [float(ocp.violation(run.solution[k, :n], x, P, dtau, problem.hold(x, params),
                                 weights)[0])
             for k, (x, (P, dtau)) in enumerate(zip(run.x, refs))]
    return {"max": float(np.max(worst)), "median": float(np.median(worst))}


def bound_violation(problem: Problem, run) -> float:
    """Largest amount by which an applied input (or a predicted one) leaves its bounds."""
    lo = np.array([i.lower for i in problem.input_specs])
    hi = np.array([i.upper for i in problem.input_specs])
    worst = float(np.max(np.maximum(0.0, np.maximum(run.u - hi, lo - run.u))))
    if run.solution is not None:
        n = problem.N * problem.nu
        U = run.solution[:, :n].reshape(len(run.t), problem.N, problem.nu)
        worst = max(worst, float(np.max(np.maximum(0.0, np.maximum(U - hi, lo - U)))))
    return worst


def controller_for(generated, bounds: str = "barrier") -> IpoptController:
    """The oracle of a generated solver: its problem, its barrier weight and horizon."""
    pr = generated.problem
    ref = None if pr.reference_mode == "runtime" else \
        generated.ocp.reference(generated.scenario, f"{pr.name}_oracle_reference")
    return IpoptController(pr, generated.ocp, ref, bounds, **generated.family.oracle_settings(generated.options))


def quality(generated, settings, run, bounds: str = "barrier", progress=None) -> dict:
    """The oracle's closed loop on the same scenario, and the suboptimality of `run` (a
    solver's closed loop with its input sequences recorded) against the oracle."""
    from .closed_loop import simulate
    from .metrics import tracking_mse
    pr, ocp = generated.problem, generated.ocp
    oracle = controller_for(generated, bounds)
    steps = len(run.t)
    oracle_run = simulate(pr, oracle, settings, ocp,
                          progress=(lambda k, n: progress(k, n + steps)) if progress else None)
    seconds = np.array([s.seconds for s in oracle.solutions])
    reference = ocp.reference(generated.scenario, f"{pr.name}_subopt_ref")
    ocp_settings = generated.family.oracle_settings(generated.options)
    sub = suboptimality(pr, ocp, run, reference, bounds, **ocp_settings,
                        progress=(lambda k, n: progress(steps + k, 2 * steps)) if progress
                        else None)
    return {
        "oracle_bounds": bounds,
        "oracle_mse": tracking_mse(pr, oracle_run),
        "oracle_failures": int(sum(not s.success for s in oracle.solutions)),
        "oracle_time_per_solve": {"median_s": float(np.median(seconds)),
                                  "p95_s": float(np.percentile(seconds, 95)),
                                  "max_s": float(seconds.max())},
        "suboptimality": sub,
        "max_bound_violation": bound_violation(pr, run),
        "predicted_violation": predicted_violation(pr, ocp, run, reference,
                                                   ocp_settings["horizon_alpha"]),
        "oracle_max_constraint_violation": constraint_violation(pr, oracle_run),
        "_oracle_run": oracle_run,
    }
