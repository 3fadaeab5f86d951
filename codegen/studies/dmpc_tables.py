"""The distributed solvers against the dissertation's Tables 6.4 and 6.5 (`report dmpc`, a
report kind of the dmpc family): tracking MSE, mDMPC relaxations, suboptimality of the
fixed-iteration solves against IPOPT, time per update, Cortex-M sizes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import __version__
from ..check.verify import verify
from ..problem import Problem
from ..markdown import fmt as _fmt
from ..markdown import machine


# Dissertation Table 6.5 (MSE over the first 20 s with the plant 30 % off and w = [20, 20, 0])
# and Table 6.4 (MATLAB fmincon on an i7-3520M, seconds per update).
TABLE_6_5 = {"bsc": (0.0161, 0.0158, 0.0711), "nmpc": (0.0058, 0.0019, 0.0184),
             "dmpc": (0.0054, 0.0026, 0.0173), "mdmpc": (0.0058, 0.0020, 0.0161)}
TABLE_6_4 = {3: (0.1397, 0.0081, 0.0361), 5: (0.3641, 0.0194, 0.0960),
             10: (1.3172, 0.1512, 0.5082)}
DMPC_CONTROLLERS = ("bsc", "nmpc", "dmpc", "mdmpc")


def _input_variation(run, since: float) -> float:
    """Mean |u_k - u_{k-1}| over the inputs and the samples after `since` (chattering)."""
    du = np.abs(np.diff(run.u, axis=0))[run.t[1:] > since]
    return float(du.mean()) if du.size else 0.0


def dmpc_report(problem: Problem, scenarios: list[str], horizons: list[int], root: Path,
                command: str, progress=None, choice=None, no_timing: bool = False) -> str:
    """Tables 6.5 and 6.4 of the dissertation reproduced with the generated C, the mDMPC
    contraction relaxations, and the suboptimality of the fixed-iteration solves (IPOPT on
    the same horizon problems)."""
    from ..check.closed_loop import RunSettings, simulate
    from ..check.metrics import tracking_mse
    from ..check.verify import generated_for, run_c
    from ..solvers.dmpc.horizon_sqp import InstanceOracle, suboptimality
    from ..status import CONTRACTION_RELAXED

    timing = not no_timing
    labels = [lab for lab, *_ in problem.tracking][:3]  # the columns of Table 6.5
    total = len(scenarios) * 4 + 3 + (len(horizons) * 6 if timing else 0)
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress(done[0], total)

    lines = [f"# Distributed NMPC: {problem.name} (dissertation section 6.3)", "",
             "What the solvers are: [dmpc_algorithm.md](dmpc_algorithm.md).", "",
             f"Produced by `{command}` (nmpc-codegen {__version__}; machine: {machine()}).",
             "", f"Horizon N = {problem.N} unless stated; sample time {problem.sample_time} s; "
             "Euler prediction; cost (6.21a) without a dt factor. Every figure below is from "
             "the generated C (closed loops in the harness); the C agrees with the Python "
             "reference to the `C vs Python` column (largest relative deviation of the inputs "
             "over the run).", ""]
    lines += ["## Tracking: MSE over the first 20 s (Table 6.5)", "",
              "| scenario | controller | MSE X | MSE Y | MSE psi | Table 6.5 (X, Y, psi) | "
              "at most Table 6.5 | max abs u | mean abs du after 3 s | C vs Python |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    relax_notes = []
    for sc in scenarios:
        for ctl in DMPC_CONTROLLERS:
            r = verify(problem, sc, None, 20.0, root=root, solver="dmpc",
                       options={"controller": ctl})
            mse = r["mse"]
            ref = TABLE_6_5[ctl]
            ok = all(mse[k] <= v for k, v in zip(labels, ref))
            c = r["_runs"]["C"]
            lines.append(f"| {sc} | {ctl} | " + " | ".join(_fmt(mse[k]) for k in labels)
                         + f" | {' / '.join(str(v) for v in ref)} | {'yes' if ok else 'no'} | "
                         f"{np.max(np.abs(c.u)):.1f} | {_input_variation(c, 3.0):.1f} | "
                         f"{r['max_rel_input_dev']:.1e} |")
            if ctl == "mdmpc":
                hit = np.nonzero(c.status & CONTRACTION_RELAXED)[0]
                relax_notes.append(
                    f"- {sc}: {hit.size} of {c.t.size} samples" + (
                        f" (t = {', '.join(f'{c.t[k]:.1f}' for k in hit[:8])}"
                        f"{' ...' if hit.size > 8 else ''} s)" if hit.size else ""))
            tick()
    lines += ["", "`mean abs du after 3 s`: the sample-to-sample change of the thruster forces "
              "(N) once the transient is over; mDMPC's contraction constraints bind on "
              "alternate samples in the mismatched scenarios, and its inputs alternate; the "
              "centralized NMPC's surge force alternates between the limits with the lighter "
              "plant (x0.7): see dmpc_algorithm.md.", ""]
    lines += ["", "## mDMPC: contraction constraints that could not be met", "",
              "The contraction constraint of subsystem j bounds its first force; when no force "
              "inside |tau_j| <= tau_max satisfies it (the premise of Theorem 10 fails: the "
              "auxiliary law itself saturates far from the reference), mDMPC sets that force "
              "to the bound closest to satisfying it, flags CONTRACTION_RELAXED and counts it "
              "(`<prefix>_relaxed_count`). Samples with at least one relaxed constraint, "
              "20 s runs:", "", *relax_notes, ""]
    # suboptimality of the fixed-iteration solves: the Python reference (same algorithm as the
    # C) logs every solve; IPOPT solves the same problem to convergence
    sc = scenarios[0]
    lines += [f"## Suboptimality of the fixed-iteration solves ({sc}, 20 s)", "",
              "Every horizon problem solved in the closed loop (the centralized one of NMPC, "
              "the subproblems of DMPC / mDMPC, with their own data: assumed trajectories, "
              "contraction bound) solved again by IPOPT to convergence from the same data; "
              "(J - J*) / |J*|.", "",
              "| controller | problems | solves | mean | median | p95 | max |",
              "|---|---|---|---|---|---|---|"]
    for ctl in ("nmpc", "dmpc", "mdmpc"):
        gen = generated_for(problem, sc, None, root, "dmpc", controller=ctl)
        controller = gen.controller()
        solvers = [controller.central] + controller.subs
        for s in solvers:
            s.log = []
        settings = RunSettings.from_scenario(gen.problem, gen.scenario, 20.0)
        simulate(gen.problem, controller, settings, gen.ocp)
        costs, optima = [], []
        names = []
        for s in solvers:
            if (s is controller.central) != (ctl == "nmpc"):
                continue  # DMPC's centralized solve is its init only; NMPC has no subproblems
            oracle = InstanceOracle(s.inst, gen.problem.N, gen.problem.nparam,
                                    gen.problem.nweight)
            for entry in s.log:
                costs.append(entry[-1])
                optima.append(oracle.optimum(entry))
            names.append(s.inst.name)
        sub = suboptimality(np.array(costs), np.array(optima))
        lines.append(f"| {ctl} | {', '.join(names)} | {sub.size} | {sub.mean():.2e} | "
                     f"{np.median(sub):.2e} | {np.percentile(sub, 95):.2e} | {sub.max():.2e} |")
        tick()
    if timing:
        from ..check.harness import build_harness
        from .bench import callgrind_profile, wall_times_us
        lines += ["", f"## Time per update of the C (Table 6.4), {scenarios[0]}", "",
                  "Wall time per update over 5 closed loops of 20 s (1000 updates, pinned), "
                  "and instructions per update (callgrind, one closed loop; repeatable). "
                  "`dmpc, a core per subsystem`: the instructions on the critical path when "
                  "each subsystem's solve runs on its own core (Algorithm 8's parallel "
                  "step; the update minus the three solves plus the longest one). "
                  "`constant_time off`: the backtracking stops at the first acceptable step "
                  "(cheaper on average, data-dependent; the default evaluates every trial). "
                  "Table 6.4: MATLAB fmincon on an i7-3520M (other hardware, other solver: "
                  "for reference only).", "",
                  "| N | controller | median us | p99 us | instructions | NMPC / this (instr.) |"
                  " Table 6.4 s | MSE X, Y, psi (20 s) | MSE / NMPC's |",
                  "|---|---|---|---|---|---|---|---|---|"]
        subs = [f"{problem.name}_{sub.name}_solve" for sub in problem.subsystems]
        variants = [("nmpc", {}), ("dmpc", {}), ("mdmpc", {}), ("bsc", {}),
                    ("nmpc", {"constant_time": False}), ("dmpc", {"constant_time": False})]
        for N in horizons:
            pr = problem.replace(N=N)
            nmpc_instr, nmpc_mse = {}, None
            for ctl, extra in variants:
                gen = generated_for(pr, scenarios[0], None, root, "dmpc", controller=ctl,
                                    **extra)
                h = build_harness(gen, root)
                settings = RunSettings.from_scenario(pr, gen.scenario, 20.0)
                work = root / "dmpc-bench" / gen.path.name
                t = wall_times_us(h, settings, work, repeat=5)
                mse = tracking_mse(pr, run_c(gen, settings, root))
                profile = callgrind_profile(h, settings, work)
                key = bool(extra)
                if ctl == "nmpc":
                    nmpc_instr[key] = profile.per_update
                    nmpc_mse = nmpc_mse or mse
                name = ctl + (" (constant_time off)" if extra else "")
                paper = dict(zip(("nmpc", "dmpc", "mdmpc"), TABLE_6_4.get(N, ())))
                rows = [(name, f"{np.median(t):.1f}", f"{np.percentile(t, 99):.1f}",
                         profile.per_update)]
                if ctl == "dmpc" and all(s in profile.functions for s in subs):
                    solves = [profile.functions[s] for s in subs]
                    rows.append((name.replace("dmpc", "dmpc, a core per subsystem"), "", "",
                                 profile.per_update - sum(solves) + max(solves)))
                for label, med, p99, instr in rows:
                    lines.append(f"| {N} | {label} | {med} | {p99} | {instr:,.0f} | "
                                 f"{nmpc_instr[key] / instr:.1f} | {paper.get(ctl, '')} | "
                                 + ", ".join(_fmt(mse[k]) for k in labels) + " | "
                                 + ", ".join(f"{mse[k] / nmpc_mse[k]:.2f}" for k in labels)
                                 + " |")
                tick()
    from .firmware import arm_available, arm_size
    if timing and arm_available() is None:
        from ..build import generate
        lines += ["", "## Size on a Cortex-M4F (-Os, linked without heap or stdio)", "",
                  "| N | controller | real | .text | .rodata | workspace bytes |",
                  "|---|---|---|---|---|---|"]
        for N in horizons:
            for ctl in ("dmpc", "mdmpc"):
                for single in (False, True):
                    out = root / "dmpc-size" / f"{problem.name}-{ctl}-N{N}-{single}"
                    generate(problem.replace(N=N), out, solver="dmpc", controller=ctl,
                             scenario=scenarios[0], single_precision=single)
                    r = arm_size(out, problem.name, "cortex-m4f", "-Os", single,
                                 out.with_name(out.name + "-arm"))
                    lines.append(f"| {N} | {ctl} | {r['precision']} | {r['text']:,} | "
                                 f"{r['rodata']:,} | {r['workspace_bytes']:,} |")
    return "\n".join(lines) + "\n"
