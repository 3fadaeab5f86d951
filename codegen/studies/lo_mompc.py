"""The exact LO-MOMPC (dissertation Algorithm 4): at every sample, IPOPT solves objective 1,
J1* = min J1, then objective 2 under J1 <= J1* + epsilon (5.25)-(5.27); the input of the
second solve is applied. Both problems are single shooting over the same model (the problem
files' `primary` and `secondary`), with hard input bounds and the hard constraints of the
primary problem in both solves. Closed loops run through codegen.check.closed_loop.simulate
like any controller; `log` keeps, per sample, what the ordering check needs.

Not a generated solver: NO_C_REASON says why."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..check.oracle import IPOPT_OPTIONS, hard_constraints
from ..derive import OcpFunctions
from ..errors import UsageError
from ..problem import Problem
from ..status import DIVERGED, OK

# epsilon = 1 % of J1* plus 0.1 (the text leaves epsilon open): with 1 % alone the tolerance
# vanishes with J1* once on the path and leaves objective 2 no room (docs/lo_mompc.md)
RELATIVE_TOLERANCE = 0.01
ABSOLUTE_TOLERANCE = 0.1

NO_C_REASON = (
    "J1 <= J1* + epsilon couples every stage, so the fixed-iteration solvers can take it only "
    "as a terminal constraint on a state accumulating J1 (with its measured value as a sample "
    "value), after a first solver has returned J1*. Prototyped that way with two generated "
    "C/GMRES solvers (their Python references, which match the C bit for bit) and J1* from the "
    "first one's plan: the default preset (four Newton steps with the exact Hessian, the "
    "problem being constrained) reaches the path after about 4 s instead of 0.9 s and trails "
    "s_r by 4.3 at t = 10 s (exact: 0.01); with the Gauss-Newton Hessian both solvers diverge "
    "within 2 s. Objective 1 alone, generated without the accumulating state, reaches the path "
    "after 0.8 s as its exact solution does (and stops there, like it): the state whose "
    "dynamics carry the stage cost is what the fixed-iteration steps do not handle. Not "
    "shipped.")


@dataclass
class Sample:
    J1_star: float    # the optimum of objective 1
    J1: float         # objective 1 of the applied (second-solve) sequence
    J2: float         # objective 2 of it
    J2_first: float   # objective 2 of the first solve's sequence (what the ordering buys)
    epsilon: float
    success: bool


class LexicographicController:
    """Algorithm 4 by IPOPT: init(t, x) / update(t, x) -> (u, status)."""

    def __init__(self, primary: Problem, secondary: Problem,
                 relative_tolerance: float = RELATIVE_TOLERANCE,
                 absolute_tolerance: float = ABSOLUTE_TOLERANCE, apply: str = "second"):
        """apply="first": the first solve's input is applied (objective 1 alone, for
        comparison; the second solve still runs, so the log is the same kind)."""
        if apply not in ("first", "second"):
            raise UsageError(f"apply {apply!r}: first or second")
        self.apply = apply
        for what in ("state_names", "input_names"):
            if getattr(primary, what) != getattr(secondary, what):
                raise UsageError(f"lexicographic MPC: the two problems differ in {what}")
        if primary.N != secondary.N or primary.nref or secondary.nref:
            raise UsageError("lexicographic MPC: one horizon, no reference signals")
        self.problem, self.N, self.nu = primary, primary.N, primary.nu
        self.rel, self.abs = relative_tolerance, absolute_tolerance
        self.dtau = primary.prediction_step
        n = self.N * self.nu
        U, x0 = ca.SX.sym("U", n), ca.SX.sym("x0", primary.nx)
        P = ca.DM.zeros(0, 1)
        costs = []
        for pr in (primary, secondary):
            ocp = OcpFunctions(pr, hard_terms=False)
            costs.append(ocp.cost(U, x0, P, self.dtau, pr.default_parameters(),
                                  pr.default_weights()))
        J1, J2 = costs
        ocp1 = OcpFunctions(primary, hard_terms=False)
        th = primary.default_parameters()
        G, self.lo_g, self.hi_g = hard_constraints(
            primary, ocp1.forward_states(U, x0, P, self.dtau, th), ocp1.blocks(U, P), th)
        self.first = ca.nlpsol("lo_first", "ipopt", {"x": U, "p": x0, "f": J1, "g": G},
                               IPOPT_OPTIONS)
        self.second = ca.nlpsol("lo_second", "ipopt",  # J1's bound: its upper g bound
                                {"x": U, "p": x0, "f": J2, "g": ca.vertcat(G, J1)},
                                IPOPT_OPTIONS)
        self.objectives = ca.Function("J", [U, x0], [J1, J2])
        self.lbx = np.tile([i.lower for i in primary.input_specs], self.N)
        self.ubx = np.tile([i.upper for i in primary.input_specs], self.N)
        self.U1 = self.U2 = np.tile([i.initial for i in primary.input_specs], self.N)
        self.residual_norm = math.nan
        self.log: list[Sample] = []

    def _shift(self, U):
        return np.concatenate([U[self.nu:], U[-self.nu:]])

    def _solve(self, x, warm1, warm2):
        x = np.asarray(x, dtype=float)
        s1 = self.first(x0=warm1, p=x, lbx=self.lbx, ubx=self.ubx, lbg=self.lo_g,
                        ubg=self.hi_g)
        ok1 = self.first.stats()["success"]
        U1 = np.array(s1["x"]).ravel()
        J1_star = float(s1["f"])
        eps = self.rel * abs(J1_star) + self.abs
        # warm start 2 from its shifted plan if that meets the bound, else from U1 (which does)
        start = U1 if float(self.objectives(warm2, x)[0]) > J1_star + eps else warm2
        s2 = self.second(x0=start, p=x, lbx=self.lbx, ubx=self.ubx,
                         lbg=np.append(self.lo_g, -np.inf), ubg=np.append(self.hi_g,
                                                                          J1_star + eps))
        ok2 = self.second.stats()["success"]
        U2 = np.array(s2["x"]).ravel()
        J1, J2 = (float(v) for v in self.objectives(U2, x))
        self.log.append(Sample(J1_star, J1, J2, float(self.objectives(U1, x)[1]), eps,
                               bool(ok1 and ok2)))
        self.U1, self.U2 = U1, U2
        self.residual_norm = J1 - J1_star
        applied = U2 if self.apply == "second" else U1
        return applied[:self.nu].copy(), OK if ok1 and ok2 else DIVERGED

    def init(self, t: float, x):
        self.log.clear()
        return self._solve(x, self.U1, self.U2)

    def update(self, t: float, x):
        return self._solve(x, self._shift(self.U1), self._shift(self.U2))


def ordering(log: list[Sample]) -> dict:
    """The ordering check: at every sample J1 of the applied sequence within epsilon of J1*
    (up to IPOPT's tolerance), and what objective 2 gained over the first solve."""
    excess = np.array([(s.J1 - s.J1_star) - s.epsilon for s in log])
    scale = np.array([max(abs(s.J1_star), 1.0) for s in log])
    held = excess <= 1e-6 * scale
    gain = np.array([(s.J2_first - s.J2) / max(abs(s.J2_first), 1e-300) for s in log])
    return {"samples": len(log), "held": int(np.sum(held)),
            "worst_excess": float(np.max(excess / scale)),
            "failures": int(sum(not s.success for s in log)),
            "J2_gain_median": float(np.median(gain)), "J2_gain_max": float(np.max(gain))}


def lo_report(primary: Problem, secondary: Problem, command: str, img, duration=None,
              progress=None) -> str:
    """docs/lo_mompc.md: the exact LO-MOMPC against objective 1 alone (Figure 5.4 in numbers
    and plots, the ordering check at every sample)."""
    from ..check.closed_loop import RunSettings, simulate
    from ..markdown import fmt, preamble, table
    from .mompc_figures import ON_PATH, TRANSIENT, figures

    settings = RunSettings.from_scenario(primary, primary.scenario(None), duration=duration)
    runs, rows, checks = {}, [], {}
    for apply, label in (("second", "LO-MOMPC (objective 1, then 2)"),
                         ("first", "objective 1 alone")):
        ctl = LexicographicController(primary, secondary, apply=apply)
        run = simulate(primary, ctl, settings,
                       progress=(lambda k, n: progress(k, n)) if progress else None)
        runs[label], checks[label] = run, ordering(ctl.log)
        f = figures(primary, run)
        sdot = run.x[:, primary.state_names.index("sdot")]
        o = checks[label]
        rows.append([label, f"{f['reached']:g}", fmt(f["path_rms"]), fmt(f["path_late"]),
                     f"{f['surge_mean']:.4f}", fmt(f["surge_dev"]), f"{f['lag']:.2f}",
                     fmt(float(sdot.min())),
                     f"{o['held']}/{o['samples']}" if apply == "second" else "J1 = J1*",
                     fmt(o["worst_excess"]) if apply == "second" else "",
                     fmt(o["J2_gain_median"]) if apply == "second" else "",
                     str(o["failures"])])
    lines = preamble(
        f"LO-MOMPC path following: {primary.name} / {secondary.name} (dissertation section "
        "5.5.2)", command,
        "Algorithm 4 solved exactly: at every sample IPOPT minimizes objective 1 (Path "
        "Convergence on the error state of Remark 14), then objective 2 (Speed Assignment, "
        "(5.16b)) under J1 <= J1* + epsilon (5.27), epsilon = "
        f"{RELATIVE_TOLERANCE:g} J1* + {ABSOLUTE_TOLERANCE:g}; single shooting, N = "
        f"{primary.N}, sample time {primary.sample_time} s, hard input bounds and the hard "
        "Forward Motion constraint sdot >= 0 in both solves; the second starts from the first "
        "solution when its shifted plan violates the bound. `objective 1 alone` applies the "
        "first solve's input (what the lexicographic order adds). Python closed loops; there "
        "is no generated C for LO-MOMPC: " + NO_C_REASON)
    lines += ["## Closed loops (Figure 5.4 in numbers) and the ordering check", ""]
    lines += table(["controller", "on the path from (s)", "RMS path error (m)",
                    f"max path error after {TRANSIENT:g} s (m)",
                    f"mean surge after {TRANSIENT:g} s (m/s)", "max abs(u - 1) after",
                    "s_r - s at the end", "least sdot", "J1 <= J1* + epsilon held",
                    "worst (J1 - J1* - epsilon) / max(J1*, 1)",
                    "objective 2 gained over the first solve (median)", "IPOPT failures"],
                   rows)
    lines += ["", f"`on the path from`: from when |(X, Y) - p(s)| stays below {ON_PATH} m. "
              "`held`: samples whose applied sequence meets J1 <= J1* + epsilon to 1e-6 "
              "relative (IPOPT's tolerance). `gained`: (J2(U1) - J2(U2)) / J2(U1), U1 the first "
              "solve's sequence, U2 the second's.", ""]
    lines += _lo_plots(primary, runs, img)
    return "\n".join(lines) + "\n"


def _lo_plots(problem: Problem, runs: dict, img) -> list[str]:
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .mompc_figures import plane_axes, save
    img = Path(img)
    img.mkdir(parents=True, exist_ok=True)
    names = problem.state_names
    ix, iy, iu, i_s, i_sr = (names.index(n) for n in ("X", "Y", "u", "s", "s_r"))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    zoom, whole, surge, path_rate = axes.ravel()
    plane_axes(zoom, whole, max(r.x[-1, i_s] for r in runs.values()) + 0.5)
    for label, run in runs.items():
        early = run.t <= 3.0
        zoom.plot(run.x[early, ix], run.x[early, iy], label=label)
        whole.plot(run.x[:, ix], run.x[:, iy], label=label)
        surge.plot(run.t, run.x[:, iu], label=label)
        path_rate.plot(run.t, run.x[:, i_sr] - run.x[:, i_s], label=label)
    zoom.legend(fontsize=7)
    surge.axhline(1.0, color="0.5", lw=0.8)
    surge.set_xlabel("t (s)")
    surge.set_ylabel("u (m/s) (Figure 5.5)")
    path_rate.set_xlabel("t (s)")
    path_rate.set_ylabel("s_r - s")
    surge.legend(fontsize=7)
    fig.suptitle("Figure 5.4: path following by LO-MOMPC (exact, IPOPT)")
    save(fig, img / "lo_mompc.png")
    return ["## Figures", "", "![LO-MOMPC](img/lo_mompc.png)", ""]
