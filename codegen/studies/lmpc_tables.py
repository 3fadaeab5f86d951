"""Lyapunov-based MPC against the dissertation's Tables 4.1 and 4.2 (`report lmpc`, a report
kind of the dmpc family): tracking MSE of the backstepping law and of LMPC from the generated
C, the exact LMPC (IPOPT on the same horizon problem with the same contraction constraint,
every sample) in closed loop, the contraction constraint at every sample, the suboptimality
of the fixed-iteration solves, the robustness test's open choices, time and size."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import __version__
from ..markdown import fmt as _fmt
from ..markdown import machine
from ..problem import Problem

# Dissertation Tables 4.1 (Case I) and 4.2 (Case II): MSE of x, y, psi with 30 % model error
# and w = [100, 100, 0] N; backstepping and LMPC (SQP, MATLAB).
PRINTED = {"case1-robust": {"bsc": (0.0418, 0.0297, 0.3207), "lmpc": (0.0052, 0.0015, 0.0184)},
           "case2-robust": {"bsc": (0.1483, 0.0977, 1.0081), "lmpc": (0.0059, 0.0005, 0.2480)}}
BSC_BAND = 0.25  # the backstepping law within 25 % of the printed figures (issue 17)
SETTLED = 0.1    # m: a run has settled once its position error stays below this


def settling_time(problem: Problem, run) -> float:
    """The first sample time after which the position error (the first two tracking errors)
    stays below SETTLED; inf if it ends above."""
    (_, ix, rx, _), (_, iy, ry, _) = problem.tracking[:2]
    err = np.hypot(run.x[:, ix] - run.ref[:, rx], run.x[:, iy] - run.ref[:, ry])
    above = np.nonzero(err >= SETTLED)[0]
    if not above.size:
        return 0.0
    return float(run.t[above[-1] + 1]) if above[-1] + 1 < run.t.size else float("inf")


class ExactHorizon:
    """IPOPT in place of a HorizonSolver: the same horizon problem, box and first-stage row,
    solved to convergence (the oracle of the fixed-iteration solves, in closed loop)."""

    def __init__(self, solver, problem: Problem):
        from ..solvers.dmpc.horizon_sqp import InstanceOracle
        self.inst, self.N, self.margin, self.log = solver.inst, solver.N, solver.s.margin, None
        self.oracle = InstanceOracle(solver.inst, solver.N, problem.nparam, problem.nweight)

    def solve(self, z0, V, Theta, lo, hi, params, weights, iterations, first=None):
        width = hi - lo  # the box the fixed-iteration solves keep their decisions in
        lo, hi = lo + self.margin * width, hi - self.margin * width
        Vs, J = self.oracle.solve(z0, np.minimum(np.maximum(V, lo), hi), Theta, lo, hi,
                                  params, weights, first)
        return np.minimum(np.maximum(Vs, lo), hi), J, 0.0


def exact_controller(generated):
    """The Python LMPC of a generated lmpc build with every horizon problem solved by IPOPT."""
    controller = generated.controller()
    controller.central = ExactHorizon(controller.central, generated.problem)
    return controller


def lmpc_report(problem: Problem, scenarios: list[str], horizons: list[int], root: Path,
                command: str, progress=None, choice=None, no_timing: bool = False) -> str:
    from ..check.closed_loop import RunSettings, simulate
    from ..check.metrics import tracking_mse
    from ..check.verify import generated_for, verify
    from ..solvers.dmpc.horizon_sqp import InstanceOracle, suboptimality
    from ..solvers.dmpc.reference import contraction_check

    timing = not no_timing
    labels = [lab for lab, *_ in problem.tracking][:3]
    controllers = ("bsc", "lmpc", "nmpc")
    total = len(scenarios) * (len(controllers) + 1) + 2 + (3 if timing else 0)
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress(done[0], total)

    lines = [f"# Lyapunov-based MPC: {problem.name} (dissertation chapter 4)", "",
             f"Produced by `{command}` (nmpc-codegen {__version__}; machine: {machine()}).", "",
             f"N = {problem.N}, sample time {problem.sample_time} s, Euler prediction, the "
             "weights of the problem file; runs of the scenario's duration from its x0. "
             "`bsc`: the auxiliary law alone (backstepping (4.43) for tracking, the nonlinear "
             "PD law (4.4) for positioning), saturated to the force bound; `lmpc`: (4.32) / "
             "(4.3), the centralized NMPC with the contraction constraint on u_0; "
             "`nmpc`: the same without it (what the constraint costs); `exact lmpc`: every "
             "horizon problem of lmpc solved by IPOPT to convergence (Python closed loop). "
             "Every other row is the generated C in the harness; `C vs Python`: largest "
             "relative deviation of the solver state in the step-by-step replay.", ""]
    lines += ["## Closed loops: MSE over the run" + (" (Tables 4.1, 4.2)" if any(
        sc in PRINTED for sc in scenarios) else ""), "",
              "| scenario | controller | MSE X | MSE Y | MSE psi | printed (X, Y, psi) | "
              "against printed | settled (s) | contraction held | relaxed | max abs u | "
              "C vs Python |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    suboptimal_from, sensitive = None, False
    for sc in scenarios:
        printed = PRINTED.get(sc, {})
        for ctl in controllers:
            r = verify(problem, sc, None, None, root=root, solver="dmpc",
                       options={"controller": ctl})
            mse, c = r["mse"], r["_runs"]["C"]
            ref = printed.get(ctl)
            verdict = ""
            if ref and ctl == "bsc":
                ok = all(abs(mse[k] - v) <= BSC_BAND * v for k, v in zip(labels, ref))
                verdict = "within 25 %" if ok else "outside 25 %"
            elif ref and ctl == "lmpc":
                verdict = "at or below" if all(mse[k] <= v for k, v in zip(labels, ref)) \
                    else "above"
            con = r.get("contraction")
            held = f"{con['held']}/{con['samples']}" if con else ""
            relaxed = str(con["relaxed"]) if con else ""
            lines.append(f"| {sc} | {ctl} | " + " | ".join(_fmt(mse[k]) for k in labels)
                         + f" | {' / '.join(str(v) for v in ref) if ref else ''} | {verdict} | "
                         f"{settling_time(problem, c):g} | {held} | {relaxed} | "
                         f"{np.max(np.abs(c.u)):.1f} | {r['max_rel_step_dev']:.1e}"
                         + ("" if r["closed_loop_checked"] else " (a)") + " |")
            sensitive = sensitive or not r["closed_loop_checked"]
            tick()
        gen = generated_for(problem, sc, None, root, "dmpc", controller="lmpc")
        settings = RunSettings.from_scenario(gen.problem, gen.scenario)
        exact = exact_controller(gen)
        run = simulate(gen.problem, exact, settings, gen.ocp)
        mse = tracking_mse(gen.problem, run)
        con = contraction_check(gen.controller(), run)
        ref = printed.get("lmpc")
        verdict = ("at or below" if all(mse[k] <= v for k, v in zip(labels, ref)) else "above") \
            if ref else ""
        lines.append(f"| {sc} | exact lmpc (IPOPT) | " + " | ".join(_fmt(mse[k]) for k in labels)
                     + f" | {' / '.join(str(v) for v in ref) if ref else ''} | {verdict} | "
                     f"{settling_time(gen.problem, run):g} | {con['held']}/{con['samples']} | "
                     f"{con['relaxed']} | {np.max(np.abs(run.u)):.1f} | |")
        suboptimal_from = suboptimal_from or sc
        tick()
    if sensitive:
        lines += ["", "(a) The closed loop amplifies rounding by itself: the Python reference "
                  "started 1e-14 (relative) away from its own x0 parts from itself by more than "
                  "the 1e-8 tolerance (`closed_loop_sensitivity` of `verify`; the transient "
                  "chatters, the exact LMPC's too), so C and Python are compared step by step "
                  "from the same states (the replay, this column), not over the closed loop."]
    lines += ["", f"`settled`: from when on the position error stays below {SETTLED} m (inf: "
              "not by the end of the run). `contraction held`: samples where the applied input satisfies (4.32e), "
              "c'(B u - h) <= 1e-6 |c|_1 tau_max with c = (df/dtau)' dV/dx at the measured "
              "state; `relaxed`: samples where the box left no input satisfying it and the "
              "solver raised the bound to the nearest it could meet (CONTRACTION_RELAXED).", ""]

    # suboptimality: the Python reference (the same operations as the C) logs every solve
    sc = suboptimal_from
    gen = generated_for(problem, sc, None, root, "dmpc", controller="lmpc")
    controller = gen.controller()
    controller.central.log = []
    settings = RunSettings.from_scenario(gen.problem, gen.scenario)
    simulate(gen.problem, controller, settings, gen.ocp)
    oracle = InstanceOracle(controller.central.inst, gen.problem.N, gen.problem.nparam,
                            gen.problem.nweight)
    costs = np.array([e[-1] for e in controller.central.log])
    optima = np.array([oracle.optimum(e) for e in controller.central.log])
    sub = suboptimality(costs, optima)
    lines += [f"## Suboptimality of the fixed-iteration LMPC solves ({sc})", "",
              "Every horizon problem of the closed loop (same data, same box, same "
              "contraction row) solved again by IPOPT; (J - J*) / |J*|.", "",
              "| solves | mean | median | p95 | max |", "|---|---|---|---|---|",
              f"| {sub.size} | {sub.mean():.2e} | {np.median(sub):.2e} | "
              f"{np.percentile(sub, 95):.2e} | {sub.max():.2e} |", ""]
    tick()
    lines += _robustness_choices(problem, scenarios, labels)
    tick()
    if timing:
        lines += _time_and_size(problem, scenarios[0], root, tick)
    return "\n".join(lines) + "\n"


def _robustness_choices(problem: Problem, scenarios: list[str], labels) -> list[str]:
    """The backstepping law (Python reference) under the readings of the robustness test the
    text leaves open: the direction of the 30 % error and the length of the run."""
    from ..check.closed_loop import RunSettings, simulate
    from ..check.metrics import tracking_mse
    from ..derive import OcpFunctions
    from ..solvers import get

    robust = [sc for sc in scenarios if sc in PRINTED]
    if not robust:
        return []
    family = get("dmpc")
    options = family.options_for(problem, controller="bsc")
    ocp = OcpFunctions(problem)
    mismatched = problem.scenario(robust[0]).plant_parameters
    nominal = dict(zip([p.name for p in problem.parameter_specs], problem.default_parameters()))
    lines = ["## What the text leaves open in the robustness test", "",
             "Section 4.3.3 gives neither the direction of the 30 % model error nor the "
             "length of the runs of Tables 4.1 and 4.2. The backstepping law has no solver "
             "settings, so its MSE under each reading (Python reference, same plant, same "
             "disturbance) tells which one the tables used; the scenarios take the reading "
             "marked `used`. Bold: within 25 % of the printed figure.", "",
             "| scenario | plant coefficients | run | MSE X | MSE Y | MSE psi | all within "
             "25 % |", "|---|---|---|---|---|---|---|"]
    durations = (20.0, 30.0, 40.0)
    for sc in robust:
        scenario = problem.scenario(sc)
        printed = PRINTED[sc]["bsc"]
        for scale in (1.3, 0.7):
            plant = {k: scale * nominal[k] for k in mismatched}
            settings = RunSettings.from_scenario(problem, scenario, max(durations),
                                                 plant_overrides=plant)
            run = simulate(problem, family.controller(problem, options, ocp, scenario),
                           settings, ocp)
            used_scale = all(abs(v - scale * nominal[k]) <= 1e-12 * abs(v)
                             for k, v in mismatched.items())
            for duration in durations:
                mse = tracking_mse(problem, run, until=duration)
                inside = [abs(mse[k] - v) <= BSC_BAND * v for k, v in zip(labels, printed)]
                cells = [f"**{_fmt(mse[k])}**" if ok else _fmt(mse[k])
                         for k, ok in zip(labels, inside)]
                used = used_scale and abs(duration - scenario.duration) < 1e-9
                lines.append(f"| {sc} | x{scale} | {duration:g} s{' (used)' if used else ''} | "
                             + " | ".join(cells) + f" | {'yes' if all(inside) else 'no'} |")
    lines += ["", "The ocean current is taken as a constant force on tau in the body frame, "
              "as the distributed solvers' robustness test of section 6.3.4 does.", ""]
    return lines


def _time_and_size(problem: Problem, scenario: str, root: Path, tick) -> list[str]:
    from ..check.closed_loop import RunSettings
    from ..check.harness import build_harness
    from ..check.verify import generated_for
    from .bench import callgrind_profile, wall_times_us
    from .firmware import arm_available, arm_size

    lines = ["## Time per update of the C", "",
             "Wall time per update over 5 closed loops (pinned), instructions per update "
             "(callgrind, one closed loop; repeatable); dissertation: MATLAB SQP, no figure "
             "printed for LMPC.", "",
             "| controller | median us | p99 us | instructions | instructions / nmpc's |",
             "|---|---|---|---|---|"]
    rows = {}
    for ctl in ("nmpc", "lmpc", "bsc"):
        gen = generated_for(problem, scenario, None, root, "dmpc", controller=ctl)
        h = build_harness(gen, root)
        settings = RunSettings.from_scenario(gen.problem, gen.scenario)
        work = root / "lmpc-bench" / gen.path.name
        t = wall_times_us(h, settings, work, repeat=5)
        rows[ctl] = (np.median(t), np.percentile(t, 99),
                     callgrind_profile(h, settings, work).per_update)
        tick()
    for ctl, (med, p99, instr) in rows.items():
        lines.append(f"| {ctl} | {med:.1f} | {p99:.1f} | {instr:,.0f} | "
                     f"{instr / rows['nmpc'][2]:.2f} |")
    lines.append("")
    if arm_available() is None:
        from ..build import generate
        lines += ["## Size on a Cortex-M4F (-Os, linked without heap or stdio)", "",
                  "| controller | real | .text | .rodata | workspace bytes |",
                  "|---|---|---|---|---|"]
        for ctl in ("lmpc", "bsc"):
            for single in (False, True):
                out = root / "lmpc-size" / f"{problem.name}-{ctl}-{single}"
                generate(problem, out, solver="dmpc", controller=ctl, scenario=scenario,
                         single_precision=single)
                r = arm_size(out, problem.name, "cortex-m4f", "-Os", single,
                             out.with_name(out.name + "-arm"))
                lines.append(f"| {ctl} | {r['precision']} | {r['text']:,} | "
                             f"{r['rodata']:,} | {r['workspace_bytes']:,} |")
        lines.append("")
    else:
        lines += [f"Cortex-M sizes: not measured here ({arm_available()}).", ""]
    return lines
