"""`nmpc-codegen tune`: the cheapest solver settings that track every case of a problem (its
scenarios from their starts and from seeded perturbed starts) within `vehicles.RATIO` of the
oracle.

The candidates (the family's `tune_candidates`) are ranked by their cost per update: callgrind
instructions where valgrind is installed, else the operation count of the generated model
functions times their calls per update (the family's `calls_per_update`). They are tried from
the cheapest up; the first that passes every case is chosen (a candidate stops at its first
failing case). A candidate's C closed loops run as one harness batch per scenario, the
campaign machinery (codegen.campaign.worker.run_loops). Everything is deterministic: the
same problem, seed and candidates give the same table and the same choice."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ..problem import Problem
from ..solvers.settings import SolverSettings
from . import vehicles
from ..markdown import fmt, table


@dataclass
class Candidate:
    preset: str
    options: dict
    cost: float = float("nan")
    passed: int = 0
    tried: int = 0
    worst: float = 0.0
    failed: str = ""
    evaluated: bool = False

    @property
    def label(self) -> str:
        extra = ", ".join(f"{k}={v}" for k, v in sorted(self.options.items()))
        return self.preset + (f" ({extra})" if extra else "")


def estimated_operations(generated) -> float | None:
    """Operations per update from the CasADi functions' instruction counts and the family's
    calls per update (None if the family does not say)."""
    calls = generated.family.calls_per_update(generated.problem, generated.options)
    if not calls:
        return None
    functions = {f.name(): f for f in generated.family.model_functions(
        generated.problem, generated.options, generated.ocp, generated.scenario)}
    return float(sum(count * functions[name].n_instructions() for name, count in calls.items()
                     if name in functions))


def cost_measure() -> str:
    from .bench import valgrind_available
    return "instructions per update (callgrind)" if valgrind_available() else \
        "operations per update (estimate from the generated functions; install valgrind " \
        "for instruction counts)"


def tune(problem: Problem, root: Path, solver: str | None = None, scenarios=None,
         perturbations: int = 4, seed: int = 0, progress=None, log=None,
         candidates: list[tuple[str, dict]] | None = None) -> dict:
    """The search; returns the record `tune -o` writes (settings, table, provenance).
    candidates: (preset, overrides) pairs instead of the family's."""
    from .. import solvers
    from ..check.verify import generated_for
    from .bench import valgrind_available
    problem = problem.replace()
    problem.solver_settings = None  # the candidates alone decide each build
    family = solvers.family_for(problem, solver)
    scenarios = list(scenarios or problem.scenarios)
    cases = vehicles.cases(problem, scenarios, perturbations, seed)
    candidates = [Candidate(preset, dict(opts))
                  for preset, opts in (candidates or family.tune_candidates(problem))]
    use_callgrind = valgrind_available()
    say = log or (lambda text: None)

    def build(c: Candidate, scenario: str):
        return generated_for(problem, scenario, c.preset, root, family.name, **c.options)

    for k, c in enumerate(candidates):
        gen = build(c, scenarios[0])
        c.cost = vehicles.instructions(gen, root) if use_callgrind else \
            estimated_operations(gen) or float(k)
        say(f"cost [{k + 1}/{len(candidates)}] {c.label}: {c.cost:,.0f}")
    ranked = sorted(candidates, key=lambda c: (c.cost, candidates.index(c)))
    oracles = vehicles.Oracles(root / "oracle")
    chosen = None
    total = len(ranked) * len(cases)
    for k, c in enumerate(ranked):
        c.evaluated = True
        runs = vehicles.c_runs_by_scenario(cases, lambda sc, c=c: build(c, sc), root)
        for case in list(cases):
            result = vehicles.evaluate(case, build(c, case.scenario), root, oracles,
                                       runs[id(case)])
            c.tried += 1
            c.passed += bool(result["passed"])
            c.worst = max(c.worst, result["worst_ratio"])
            if progress:
                progress(k * len(cases) + c.tried, total)
            if not result["passed"]:
                c.failed = f"{case.scenario} from {case.start}"
                cases.remove(case)  # the next candidates try the hardest known case first
                cases.insert(0, case)
                break
        say(f"tried {c.label}: {c.passed}/{len(cases)} cases" +
            (f", failed {c.failed} (worst MSE ratio {fmt(c.worst)})" if c.failed else
             f", worst MSE ratio {fmt(c.worst)}"))
        if not c.failed:
            chosen = c
            break
    if progress:
        progress(total, total)
    best = chosen or max((c for c in ranked if c.evaluated),
                         key=lambda c: (c.passed, -c.worst, -c.cost))
    settings = SolverSettings(family.name, best.preset, best.options)
    return settings.record(
        problem=problem.name, N=problem.N, scenarios=scenarios, perturbations=perturbations,
        seed=seed, cases=len(cases), all_cases_tracked=chosen is not None,
        cost_measure=cost_measure(), cost_per_update=best.cost,
        candidates=[{"preset": c.preset, "options": c.options, "cost": c.cost,
                     "evaluated": c.evaluated, "passed": c.passed, "tried": c.tried,
                     "worst_ratio": c.worst, "failed": c.failed} for c in ranked])


def tune_table(record: dict) -> str:
    """The table `tune` decided from, as Markdown."""
    rows = []
    for c in record["candidates"]:
        label = Candidate(c["preset"], c["options"]).label
        chosen = c["preset"] == record["preset"] and c["options"] == record["options"]
        if not c["evaluated"]:
            verdict = "not tried (a cheaper candidate passed)"
        elif c["failed"]:
            verdict = f"failed {c['failed']}"
        else:
            verdict = "tracks every case"
        rows.append([("**" + label + "**") if chosen else label, f"{c['cost']:,.0f}",
                     f"{c['passed']}/{c['tried']}" if c["evaluated"] else "-",
                     fmt(c["worst_ratio"]) if c["evaluated"] else "-", verdict])
    head = (f"Tuning {record['problem']} (N = {record['N']}): {record['cases']} cases (scenarios "
            f"{', '.join(record['scenarios'])}, each from its start and "
            f"{record['perturbations']} perturbed starts, seed {record['seed']}); pass: MSE of "
            f"every judged output within {vehicles.RATIO}x of the oracle's, no DIVERGED or "
            "RECOVERED sample, inputs inside their bounds. Cost: " + record["cost_measure"] + ".")
    verdict = (f"Chosen: {Candidate(record['preset'], record['options']).label}, the cheapest "
               "that tracks every case." if record["all_cases_tracked"] else
               "No candidate tracks every case; chosen: the one that passes the most "
               f"({Candidate(record['preset'], record['options']).label}).")
    return "\n".join([head, "", *table(["candidate", "cost / update", "cases passed",
                                         "worst MSE ratio", "verdict"], rows), "", verdict, ""])


def write_settings(record: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, sort_keys=False) + "\n")
