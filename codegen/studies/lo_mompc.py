"""The exact LO-MOMPC (dissertation Algorithm 4): at every sample, IPOPT solves objective 1,
J1* = min J1, then objective 2 under J1 <= J1* + epsilon (5.25)-(5.27); the input of the
second solve is applied. Both problems are single shooting over the same model (the problem
files' `primary` and `secondary`), with hard input bounds and the hard constraints of the
primary problem in both solves. Closed loops run through codegen.check.closed_loop.simulate
like any controller; `log` keeps, per sample, what the ordering check needs. `lo_report` sets
the generated LO-MOMPC (codegen/solvers/lexicographic.py) beside it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..check.oracle import IPOPT_OPTIONS, hard_constraints
from ..derive import OcpFunctions
from ..errors import BuildError, UsageError
from ..problem import Problem
from ..solvers.lexicographic import objectives_function
from ..status import DIVERGED, FALLBACK, OK

# epsilon = 1 % of J1* plus 0.1 (the text leaves epsilon open): with 1 % alone the tolerance
# vanishes with J1* once on the path and leaves objective 2 no room (docs/lo_mompc.md)
RELATIVE_TOLERANCE = 0.01
ABSOLUTE_TOLERANCE = 0.1

# What the generated LO-MOMPC (codegen/solvers/lexicographic.py) is not, and why (docs/lo_mompc.md)
NOT_TAKEN = (
    "J1 <= J1* + epsilon couples every stage, so no stage-wise Newton step takes it directly. "
    "Tried before the multiplier search: a terminal constraint on a state accumulating J1 "
    "(the default preset with four exact-Hessian Newton steps reached the path after about "
    "4 s and trailed s_r by 4.3 at t = 10 s; with the Gauss-Newton Hessian both solvers "
    "diverged within 2 s); the SQP step of min J2 s.t. J1 <= J1* + epsilon with the bound "
    "linearized (a rank-one correction of the Riccati step): at the first solver's plan J1 is "
    "at its minimum, its gradient vanishes, the linearized bound says nothing and the step "
    "raises J1 far beyond it (the bound is held by the curvature of J1, which only the weight "
    "w in the Hessian expresses); one weighted solve per update with w adapted between "
    "updates: the multiplier of the exact solution jumps by orders of magnitude from sample "
    "to sample, one trial per update does not follow it.")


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


class PlanCheck:
    """A generated lexicographic controller (its C binding or Python reference) whose every
    sample is judged from its plans, by the objectives the exact controller uses: `log` as
    LexicographicController's (J1* from the first solver's plan), so `ordering` applies."""

    def __init__(self, ctl, primary: Problem, secondary: Problem,
                 relative_tolerance: float = RELATIVE_TOLERANCE,
                 absolute_tolerance: float = ABSOLUTE_TOLERANCE, optimum: bool = False):
        """optimum: also solve objective 1 exactly (IPOPT) at every sample: `against_optimum`
        is then the log with J1* that optimum instead of the first solver's plan's J1."""
        self.ctl, self.nu = ctl, primary.nu
        self.exact = LexicographicController(primary, secondary) if optimum else None
        self.against_optimum: list[Sample] = []
        self._warm = None
        self.objectives = objectives_function(primary, secondary)
        self.rel, self.abs = relative_tolerance, absolute_tolerance
        self.residual_norm = 0.0
        self.log: list[Sample] = []
        self.first_input_returned = True

    def _check(self, x, out):
        u, status = out
        U, U1 = self.ctl.get_solution(), self.ctl.get_first_solution()
        J1, J2 = (float(v) for v in self.objectives(U, x))
        J1_star, J2_first = (float(v) for v in self.objectives(U1, x))
        self.log.append(Sample(J1_star, J1, J2, J2_first,
                               self.rel * abs(J1_star) + self.abs, not status & DIVERGED))
        if self.exact is not None:
            e = self.exact
            warm = U1 if self._warm is None else np.concatenate([self._warm[self.nu:],
                                                                 self._warm[-self.nu:]])
            sol = e.first(x0=warm, p=np.asarray(x, dtype=float), lbx=e.lbx, ubx=e.ubx,
                          lbg=e.lo_g, ubg=e.hi_g)
            self._warm = np.array(sol["x"]).ravel()
            J1_opt = min(float(sol["f"]), J1_star)  # IPOPT's, unless the plan's is lower
            self.against_optimum.append(Sample(
                J1_opt, J1, J2, J2_first, self.rel * abs(J1_opt) + self.abs,
                bool(e.first.stats()["success"])))
        self.first_input_returned &= bool(np.array_equal(u, U[:self.nu]))
        return u, status

    def init(self, t, x):
        self.log.clear()
        self.against_optimum.clear()
        self._warm = None
        return self._check(x, self.ctl.init(t, x))

    def update(self, t, x):
        return self._check(x, self.ctl.update(t, x))


def _lo_row(label, primary, run, check, applies, against_optimum=None):
    """against_optimum: the log with J1* objective 1's exact optimum (a generated
    controller's; the exact controller's J1* is that optimum already)."""
    from ..markdown import fmt
    from .mompc_figures import figures
    f = figures(primary, run)
    sdot = run.x[:, primary.state_names.index("sdot")]
    o = ordering(check)
    held = f"{o['held']}/{o['samples']}" if applies else "J1 = J1*"
    if against_optimum is not None:
        held_opt = f"{ordering(against_optimum)['held']}/{o['samples']}"
    else:
        held_opt = held if applies else ""
    return [label, f"{f['reached']:g}", fmt(f["path_rms"]), fmt(f["path_late"]),
            f"{f['surge_mean']:.4f}", fmt(f["surge_dev"]), f"{f['lag']:.2f}",
            fmt(float(sdot.min())), held, held_opt,
            fmt(o["worst_excess"]) if applies else "",
            fmt(o["J2_gain_median"]) if applies else "", str(o["failures"])]


def lo_report(decl, command: str, img, root, duration=None, starts: int = 3,
              progress=None) -> str:
    """docs/lo_mompc.md: the exact LO-MOMPC, the generated one (C, against its Python
    reference) and objective 1 alone (Figure 5.4 in numbers and plots, the ordering check at
    every sample), and the exact and the generated from perturbed starts."""
    from ..check.closed_loop import RunSettings, simulate
    from ..check.metrics import max_rel_dev
    from ..markdown import fmt, preamble, table
    from dataclasses import replace

    from ..build import generate_lexicographic
    from ..check.lexicographic import load_lexicographic
    from .mompc_figures import ON_PATH, TRANSIENT, figures
    from .vehicles import perturbed_starts

    primary, secondary, s = decl.primary, decl.secondary, decl.settings
    folder = folder_for(decl, root)
    tick = (lambda k, n: progress(k, n)) if progress else None
    settings = RunSettings.from_scenario(primary, primary.scenario(None), duration=duration)
    exact_label, c_label = "LO-MOMPC exact (IPOPT, objective 1 then 2)", \
        "LO-MOMPC generated C"
    runs, rows = {}, []
    for apply, label in (("second", exact_label), ("first", "objective 1 alone (exact)")):
        ctl = LexicographicController(primary, secondary, apply=apply)
        runs[label] = simulate(primary, ctl, settings, progress=tick)
        rows.append(_lo_row(label, primary, runs[label], ctl.log, apply == "second"))
    c = PlanCheck(load_lexicographic(folder, root), primary, secondary, optimum=True)
    runs[c_label] = simulate(primary, c, settings, progress=tick)
    rows.insert(1, _lo_row(c_label, primary, runs[c_label], c.log, True, c.against_optimum))
    vs_optimum = ordering(c.against_optimum)
    first_excess = np.array([a.J1_star - b.J1_star for a, b in zip(c.log, c.against_optimum)])
    first_ok = int(sum(a.J1_star <= b.J1_star + b.epsilon
                       for a, b in zip(c.log, c.against_optimum)))
    ablations = {}
    for tag, changes, what in (
            ("gn4", {"second_iterations": 4}, "4 Newton steps per trial"),
            ("gn12", {"second_iterations": 12}, "12 Newton steps per trial"),
            ("first8", {"first_iterations": 8}, "8 Newton steps of the first solver"),
            ("half", {"relative_tolerance": s.relative_tolerance / 2,
                      "absolute_tolerance": s.absolute_tolerance / 2},
             "its bound at epsilon / 2 above the first solver's plan")):
        d = replace(decl, settings=replace(s, **changes))
        f_ab = generate_lexicographic(d, Path(root) / "lexicographic" / f"{decl.name}-{tag}",
                                      force=True)
        cab = PlanCheck(load_lexicographic(f_ab, root), primary, secondary, optimum=True)
        label = f"generated C, {what} (not kept)"
        run = simulate(primary, cab, settings, progress=tick)
        rows.insert(1 + len(ablations) + 1, _lo_row(label, primary, run, cab.log, True,
                                                    cab.against_optimum))
        ablations[label] = (f_ab, run)
        if tag == "half":
            half = (ordering(cab.against_optimum), figures(primary, run))
    reference = simulate(primary, folder.controller(), settings, progress=tick)
    c_dev = max(max_rel_dev(runs[c_label].x, reference.x),
                max_rel_dev(runs[c_label].u, reference.u))
    fallback = int(np.sum((runs[c_label].status & FALLBACK) != 0))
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
        "first solve's input (what the lexicographic order adds). The generated C "
        f"(`{decl.name}`, codegen/solvers/lexicographic.py): the generated solver of "
        f"objective 1 ({primary.name}), then {s.trials} updates of the generated solver of "
        f"objective 2 plus w times objective 1 ({decl.weighted.name}, "
        f"{s.second_iterations} Newton steps each), one from objective 1's plan, the others "
        f"a search of the multiplier w (factor {s.step:g} until J1's bound is bracketed, then "
        "bisection in log w); the input of the trial of least J2 that meets J1 <= J1* + "
        "epsilon (J1* of the first solver's plan) is applied, else the first solver's "
        "(FALLBACK). Fixed work per update, no allocation. " + NOT_TAKEN)
    lines += ["## Closed loops (Figure 5.4 in numbers) and the ordering check", ""]
    head = ["controller", "on the path from (s)", "RMS path error (m)",
            f"max path error after {TRANSIENT:g} s (m)",
            f"mean surge after {TRANSIENT:g} s (m/s)", "max abs(u - 1) after",
            "s_r - s at the end", "least sdot", "J1 <= J1* + epsilon held",
            "held against objective 1's exact optimum",
            "worst (J1 - J1* - epsilon) / max(J1*, 1)",
            "objective 2 gained over the first solve (median)",
            "failures (IPOPT; C: DIVERGED samples)"]
    lines += table(head, rows)
    lines += ["", f"`on the path from`: from when |(X, Y) - p(s)| stays below {ON_PATH} m. "
              "`held`: samples whose applied sequence meets J1 <= J1* + epsilon to 1e-6 "
              "relative (IPOPT's tolerance); for the C, J1 and J1* are evaluated here from "
              "the returned plan and the first solver's plan. `gained`: (J2(U1) - J2(U2)) / "
              "J2(U1), U1 the first solve's sequence, U2 the applied one.", "",
              f"The generated C against its Python reference over the closed loop: largest "
              f"relative deviation of states and inputs {fmt(c_dev)}; the C returned its first "
              f"solver's input (FALLBACK) at {fallback} of {runs[c_label].t.size} samples. "
              "`held against objective 1's exact optimum`: J1* IPOPT's optimum of objective 1 "
              "(Forward Motion hard) at the states of the C's run instead of J1 of the first "
              f"solver's plan: held at {vs_optimum['held']} of {vs_optimum['samples']} samples, "
              f"worst (J1 - J1* - epsilon) / max(J1*, 1) {fmt(vs_optimum['worst_excess'])}. "
              f"The first solver's own plan is within epsilon of that optimum at {first_ok} of "
              f"{len(first_excess)} samples (its excess: median "
              f"{fmt(float(np.median(first_excess)))}, "
              f"largest {fmt(float(np.max(first_excess)))}, epsilon >= "
              f"{ABSOLUTE_TOLERANCE:g}), and the C gives objective 2 the whole epsilon above "
              "that plan: its plans exceed the exact bound by the first solver's excess. More "
              "Newton steps of the first solver do not close it (the row above): the first "
              "solver converges to the optimum of its own problem, whose barriers (the input "
              "bounds' and Forward Motion's, weight FORWARD_MOTION_BARRIER in the example) "
              "cost J1; with Forward Motion's default weight 1e-2 the plans brake s through "
              "sdot = 0 from start p3 (set FORWARD_MOTION_BARRIER in the example to rerun). "
              "A margin for that excess is the trade (`<prefix>_set_tolerance`): with the "
              "bound at epsilon / 2 above the first solver's plan the exact bound holds at "
              f"{half[0]['held']} of {half[0]['samples']} samples and the surge strays up to "
              f"{fmt(half[1]['surge_dev'])} from 1 after the transient.", ""]
    lines += ["## Cost of the generated C", "",
              "A replay of each closed loop's states through `<prefix>_update` (x86-64, gcc -O2 "
              "-ffp-contract=off; instructions by callgrind inside the update, the mean over "
              "the run; .text of the three static libraries, the straight-line horizon "
              "functions of the default build).", ""]
    crows = []
    for label, (f_c, run) in {c_label: (folder, runs[c_label]), **ablations}.items():
        cost = replay_cost(f_c, run.t, run.x, run.u, root)
        if not cost["replay_matches"]:
            raise BuildError(f"{label}: the replay did not return the closed loop's inputs")
        crows.append([label, f"{f_c.settings.trials}", f"{f_c.first.options.gn_iterations}",
                      f"{f_c.settings.second_iterations}",
                      "-" if cost["instructions"] is None else f"{cost['instructions']:,.0f}",
                      f"{cost['workspace_bytes']:,}", f"{cost['text_bytes']:,}"])
    lines += table(["controller", "trials per update", "Newton steps of the first solver",
                    "Newton steps per trial",
                    "instructions per update", "workspace bytes", ".text bytes"], crows)
    lines += [""]
    lines += arm_rows(folder, Path(root) / "lexicographic-arm")
    if starts:
        lines += ["## From perturbed starts (the scenario's x0 plus the states' scales times "
                  "uniform [-1, 1], seed 0; sdot >= 0 kept: Forward Motion is hard)", ""]
        srows = []
        for k, x0 in enumerate(perturbed_starts(primary, settings.scenario, starts, 0)):
            x0 = x0.copy()
            i = primary.state_names.index("sdot")
            x0[i] = abs(x0[i])
            st = RunSettings.from_scenario(primary, primary.scenario(None), duration=duration,
                                           x0=x0)
            ex = LexicographicController(primary, secondary)
            rex = simulate(primary, ex, st, progress=tick)
            cc = PlanCheck(load_lexicographic(folder, root), primary, secondary)
            rc = simulate(primary, cc, st, progress=tick)
            for label, run, log in (("exact", rex, ex.log), ("generated C", rc, cc.log)):
                row = _lo_row(label, primary, run, log, True)
                srows.append([f"p{k + 1}"] + row[:9] + [row[10], row[12]])
        lines += table(["start"] + head[:9] + [head[10], head[12]], srows)
        lines += [""]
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
    fig.suptitle("Figure 5.4: path following by LO-MOMPC (exact, IPOPT; generated C)")
    save(fig, img / "lo_mompc.png")
    return ["## Figures", "", "![LO-MOMPC](img/lo_mompc.png)", ""]


REPLAY_MAIN = """/* a recorded closed loop replayed through {p}_init/_update (instruction counts) */
#include <stdio.h>
#include "{p}.h"
static const double times[{K}] = {{ {times} }};
static const double states[{K}][{P}_NX] = {{ {states} }};
static {p}_workspace ws;
int main(void)
{{
    double u[{P}_NU], checksum = 0.0;
    int k, i;
    {p}_setup(&ws);
    (void){p}_init(&ws, times[0], states[0], u);
    for (k = 1; k < {K}; ++k) {{
        (void){p}_update(&ws, times[k], states[k], u);
        for (i = 0; i < {P}_NU; ++i) checksum += u[i];
    }}
    printf("%.17g %u\\n", checksum, (unsigned)sizeof(ws));
    return 0;
}}
"""


def replay_cost(folder, t, x, u, root: Path) -> dict:
    """The C of the folder (static libraries, -O2 -ffp-contract=off) replaying the states x
    at the times t of a closed loop: instructions per update inside <p>_update (callgrind;
    None without valgrind), sizeof the workspace, the .text bytes of the three libraries, and
    whether the replay returned the loop's inputs u (their sum, to the last digit)."""
    import hashlib
    import shutil
    import subprocess
    from ..build import compile_library, run_tool
    from .bench import callgrind_total
    p, K = folder.name, len(t)
    key = hashlib.sha256(f"{Path(folder.path).resolve()}|{K}".encode()).hexdigest()[:10]
    work = Path(root) / "lexicographic-replay" / f"{p}-{key}"
    libs = [compile_library(Path(folder.path), work / "cmake", c_flags="-O2 -ffp-contract=off"),
            work / "cmake" / folder.first.problem.name / f"lib{folder.first.problem.name}.a",
            work / "cmake" / folder.second.problem.name / f"lib{folder.second.problem.name}.a"]
    src = work / "replay.c"
    src.write_text(REPLAY_MAIN.format(
        p=p, P=p.upper(), K=K, times=", ".join(repr(float(v)) for v in t),
        states=", ".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in x)))
    exe = work / "replay"
    includes = [f"-I{folder.path}", f"-I{folder.path / folder.first.problem.name}",
                f"-I{folder.path / folder.second.problem.name}"]
    run_tool(["cc", "-O2", "-ffp-contract=off", "-std=c99", *includes, str(src),
              *map(str, libs), "-lm", "-o", str(exe)], f"{p}: replay")
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    text = 0
    for lib in libs:
        for line in subprocess.run(["size", str(lib)], capture_output=True, text=True,
                                   check=True).stdout.splitlines()[1:]:
            text += int(line.split()[0])
    result = {"workspace_bytes": int(out[1]), "text_bytes": text, "instructions": None,
              "replay_matches": float(out[0]) == float(sum(float(v) for row in u[1:]
                                                           for v in row))}
    if shutil.which("valgrind"):
        cg = work / "callgrind.out"
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}",
                               f"--toggle-collect={p}_update", str(exe)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"callgrind on {exe} failed: {proc.stderr.strip()[-300:]}")
        result["instructions"] = callgrind_total(cg) / (K - 1)
    return result


def arm_rows(folder, work: Path) -> list[str]:
    """The firmware rows: the folder's three parts built for a Cortex-M4F at -Os (float and
    double), code, workspace, and whether a linked image pulls in the heap or stdio."""
    from ..markdown import table
    from .firmware import arm_available, arm_size
    if arm_available():
        return [f"Cortex-M4F sizes not measured: {arm_available()}", ""]
    parts = tuple((Path(folder.path) / g.problem.name, g.problem.name)
                  for g in (folder.first, folder.second))
    rows = []
    for single in (True, False):
        r = arm_size(Path(folder.path), folder.name, "cortex-m4f", "-Os", single,
                     work / ("f32" if single else "f64"), parts)
        rows.append([r["precision"], f"{r['text']:,}", f"{r['rodata'] + r['data']:,}",
                     f"{r['workspace_bytes']:,}", f"{r['firmware_text']:,}",
                     ", ".join(r["forbidden_symbols"]) or "none"])
    return ["Cortex-M4F, arm-none-eabi-gcc -Os, the driver and both solvers (the sizes of "
            "`report firmware`):", ""] + table(
        ["precision", ".text bytes", ".rodata + .data bytes", "workspace bytes",
         "linked image .text bytes", "heap or stdio symbols"], rows) + [""]


def folder_for(decl, root: Path):
    """The declaration's folder in the build cache."""
    from ..build import generate_lexicographic
    return generate_lexicographic(decl, Path(root) / "lexicographic" / decl.name, force=True)


def run_c(folder, settings, root: Path):
    """The C closed loop (through the binding), every sample judged from its plans:
    (trajectory, the ordering figures)."""
    from ..check.closed_loop import simulate
    from ..check.lexicographic import load_lexicographic
    primary = folder.first.problem
    ctl = PlanCheck(load_lexicographic(folder, root), primary, folder.secondary,
                    folder.settings.relative_tolerance, folder.settings.absolute_tolerance)
    traj = simulate(primary, ctl, settings)
    order = ordering(ctl.log)
    order["returned_the_plans_first_input"] = ctl.first_input_returned
    return traj, order


def verify_lexicographic(decl, scenario: str | None, duration, x0, tolerance: float,
                         root: Path, oracle: bool = False) -> dict:
    """`verify --controller lexicographic`: the C closed loop against its Python reference,
    the ordering at every sample from the plans, the path figures; with `oracle` the exact
    LO-MOMPC of the same scenario beside it."""
    from ..check.closed_loop import RunSettings, simulate
    from ..check.metrics import max_rel_dev
    from ..check.verify import run_summary
    from .mompc_figures import figures
    primary = decl.primary
    folder = folder_for(decl, root)
    settings = RunSettings.from_scenario(primary, primary.scenario(scenario), duration, x0)
    c, order = run_c(folder, settings, root)
    py = simulate(primary, folder.controller(), settings)
    dx, du = max_rel_dev(c.x, py.x), max_rel_dev(c.u, py.u)
    summary = {k: v for k, v in run_summary(primary, c).items()
               if k not in ("max_residual", "final_residual")}  # the driver has no residual
    report = {"problem": decl.name, "controller": "lexicographic",
              "solvers": [primary.name, decl.weighted.name], "scenario": settings.scenario,
              "horizon": primary.N, "steps": int(c.t.size - 1), **summary,
              "max_rel_state_dev": dx, "max_rel_input_dev": du,
              "ordering": order, "fallback_samples": int(np.sum((c.status & FALLBACK) != 0)),
              "path": figures(primary, c), "_runs": {"C": c, "Python": py}}
    failures = []
    if max(dx, du) > tolerance:
        failures.append(f"C and Python differ by {max(dx, du):.3g} > {tolerance:g}")
    if order["held"] != order["samples"]:
        failures.append(f"J1 <= J1* + epsilon held at {order['held']} of {order['samples']} "
                        "samples")
    if not order["returned_the_plans_first_input"]:
        failures.append("an input is not the first of the returned plan")
    if np.any((c.status & DIVERGED) != 0):
        failures.append("DIVERGED samples")
    if oracle:
        ex = LexicographicController(primary, decl.secondary,
                                     decl.settings.relative_tolerance,
                                     decl.settings.absolute_tolerance)
        exact = simulate(primary, ex, settings)
        report["oracle_path"] = figures(primary, exact)
        report["oracle_ordering"] = ordering(ex.log)
        report["_runs"]["exact"] = exact
    report["failures"] = failures
    report["passed"] = not failures
    return report
