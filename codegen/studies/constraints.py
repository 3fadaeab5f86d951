"""docs/constraints.md: problems with general constraints, the generated C closed loop against
the oracle's (IPOPT on the same OCP) from each scenario's start: MSE ratio, worst violation
of the hard constraints (the C's and the oracle's), violation-free samples, samples with a
soft constraint active, instructions per update."""

from __future__ import annotations

from ..markdown import fmt, preamble, table
from .vehicles import Oracles, cases, evaluate, instructions


def constraints_table(problem, scenarios, horizons, root, command, progress=None, choice=None,
                      also=()) -> str:
    from ..check.verify import generated_for
    from ..problem import load_problem
    from .reports import BuildChoice
    choice = choice or BuildChoice()
    problems = [(problem.replace(N=N), scenarios) for N in horizons] + [
        (p, list(p.scenarios)) for p in (load_problem(a) for a in also)]
    oracles = Oracles(root / "oracle")
    total = sum(len(scs) for _, scs in problems)
    rows, done = [], 0
    for pr, scs in problems:
        def build(sc, pr=pr):
            return generated_for(pr, sc, choice.preset, root, choice.solver, **choice.overrides())
        per_update = instructions(build(scs[0]), root)
        kinds = "; ".join(c.describe() for c in pr.general_constraints)
        for case in cases(pr, scs, perturbations=0):
            r = evaluate(case, build(case.scenario), root, oracles)
            done += 1
            if progress:
                progress(done, total)
            rows.append([f"{pr.name} N={pr.N}", kinds, case.scenario,
                         " / ".join(f"{lab} {fmt(v)}" for lab, v in r["ratios"].items()),
                         fmt(r["max_constraint_violation"]),
                         fmt(r["oracle_max_constraint_violation"]),
                         fmt(r["max_soft_violation"]),
                         f"{r['violation_free_samples']}/{r['samples']}",
                         str(r["soft_active_samples"]), str(r["alarms"]),
                         f"{per_update:,.0f}" if per_update else "-"])
    lines = preamble(
        "Constraints: the generated controller against the exact NMPC", command,
        f"Build: {choice.label()}. Each scenario from its own start: the generated C in closed "
        "loop (the harness) and the oracle (IPOPT on the same OCP at every sample: the input "
        "bounds and the hard constraints as the solver's barriers, soft ones as its penalty). "
        "Violation: the largest violation of a hard (soft) path or first-stage constraint at "
        "a sample's state and applied input, in the constraint's units (0: all held). Soft "
        "active: samples whose status has SOFT_ACTIVE (a soft constraint violated on the "
        "prediction). Instructions: callgrind, per update, the first scenario.")
    lines += table(["problem", "constraints", "scenario", "MSE ratio to the oracle",
                    "worst hard violation (C)", "worst hard violation (oracle)",
                    "worst soft violation (C)", "violation-free samples",
                    "soft active", "DIVERGED/RECOVERED", "instructions / update"], rows)
    return "\n".join(lines + [""])
