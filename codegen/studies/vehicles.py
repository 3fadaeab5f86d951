"""Generated controllers against the exact NMPC on many cases: every scenario of a problem,
from its start and from perturbed starts, the C closed loop next to the oracle's closed loop.
`report vehicles` (docs/vehicles.md) and `tune` are built on it.

A case passes when the C run initialized and never reported DIVERGED or RECOVERED, every
applied input stayed strictly inside its bounds, and the MSE of every judged output is at most
`RATIO` times the oracle's (plus `SLACK`, so that outputs the oracle tracks to rounding do not
decide by noise)."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ProblemError
from ..problem import Problem
from ..status import DIVERGED, RECOVERED, SOFT_ACTIVE
from ..markdown import fmt, preamble, table

RATIO = 1.25
SLACK = 1e-9


def perturbed_starts(problem: Problem, scenario: str, count: int = 4, seed: int = 0) -> list:
    """x0 + scale * z, z uniform in [-1, 1]^nx (the states' declared scales), for `count`
    draws of a generator seeded by (seed, problem, scenario): the same starts every time."""
    from ..check.closed_loop import RunSettings
    base = RunSettings.from_scenario(problem, problem.scenario(scenario)).x0
    key = hashlib.sha256(f"{seed}|{problem.name}|{scenario}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(key[:8], "little"))
    scale = np.array(problem.state_scales)
    return [base + scale * rng.uniform(-1.0, 1.0, problem.nx) for _ in range(count)]


@dataclass
class Case:
    problem: Problem
    scenario: str
    start: str              # "x0" or "p1".. (perturbed)
    x0: np.ndarray | None   # None: the scenario's own start
    result: dict = field(default_factory=dict)


def cases(problem: Problem, scenarios=None, perturbations: int = 4, seed: int = 0) -> list:
    out = []
    for sc in scenarios or list(problem.scenarios):
        out.append(Case(problem, sc, "x0", None))
        for k, x0 in enumerate(perturbed_starts(problem, sc, perturbations, seed)):
            out.append(Case(problem, sc, f"p{k + 1}", x0))
    return out


class Oracles:
    """The oracle's closed-loop MSE of each case, computed once: in memory, and on disk under
    `cache` (a folder) when given, keyed by everything the oracle's run depends on (the OCP's
    functions as CasADi serializes them, the plant, the reference, the run settings, the
    oracle's settings), so that `tune` and `report vehicles` share their IPOPT runs."""

    def __init__(self, cache: Path | None = None):
        self.memory = {}
        self.folder = Path(cache) if cache is not None else None

    @staticmethod
    def key(generated, settings) -> str:
        pr, ocp = generated.problem, generated.ocp
        ref = "runtime" if pr.reference_mode == "runtime" else \
            ocp.reference(pr.scenario(settings.scenario), "ref").serialize()
        parts = [ocp.residual.serialize(), ocp.cost.serialize(), ocp.plant.serialize(), ref,
                 sorted(generated.family.oracle_settings(generated.options).items()),
                 settings.as_json(), pr.sample_time, pr.N]
        blob = json.dumps(parts, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:24]

    def mse(self, generated, settings) -> dict:
        return self.run(generated, settings)["mse"]

    def run(self, generated, settings) -> dict:
        """{"mse": per tracked output, "max_constraint_violation": of the hard constraints}
        of the oracle's closed loop."""
        from ..check.closed_loop import simulate
        from ..check.metrics import tracking_mse
        from ..check.oracle import constraint_violation, controller_for
        key = self.key(generated, settings)
        if key in self.memory:
            return self.memory[key]
        path = self.folder / f"{key}.json" if self.folder is not None else None
        if path is not None and path.exists():
            cached = json.loads(path.read_text())
            if "mse" in cached:  # else written before the violations were kept: rerun
                self.memory[key] = cached
                return cached
        pr = generated.problem
        run = simulate(pr, controller_for(generated, "barrier"), settings, generated.ocp)
        value = {"mse": {k: float(v) for k, v in tracking_mse(pr, run).items()},
                 "max_constraint_violation": constraint_violation(pr, run)}
        self.memory[key] = value
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(value))
        return value


def c_runs(case_list: list, generated, root: Path) -> list:
    """The C closed loops of cases of one build, in one harness batch (the campaign
    machinery: codegen.campaign.worker.run_loops), as Trajectories."""
    import tempfile

    from ..campaign.spec import Loop
    from ..campaign.worker import read_trajectory, run_loops
    from ..check.closed_loop import RunSettings
    from ..check.harness import build_harness
    from ..errors import BuildError
    pr = generated.problem
    loops, duration = [], None
    for j, case in enumerate(case_list):
        st = RunSettings.from_scenario(pr, pr.scenario(case.scenario), x0=case.x0)
        if duration not in (None, st.duration):
            raise ValueError("c_runs: cases of one duration")
        duration = st.duration
        loops.append(vars(Loop.of_settings(j, st)))
    with tempfile.TemporaryDirectory(prefix="nmpc-cases-") as tmp:
        result = run_loops(build_harness(generated, root),
                           {"duration": duration, "timeout": 3600.0, "loops": loops}, tmp)
        bad = [r["error"] for r in result["rows"] if r["failed"] and "harness" in r["error"]]
        if bad or len(result["rows"]) != len(loops):
            raise BuildError(f"harness batch failed: {bad[0] if bad else 'loops missing'}")
        return [read_trajectory(pr, Path(tmp) / f"{j}.csv") for j in range(len(loops))]


def c_runs_by_scenario(case_list: list, generated_for_scenario, root: Path) -> dict:
    """id(case) -> its C closed loop, the cases of each scenario in one batch."""
    runs = {}
    for sc in dict.fromkeys(c.scenario for c in case_list):
        mine = [c for c in case_list if c.scenario == sc]
        runs.update(zip(map(id, mine), c_runs(mine, generated_for_scenario(sc), root)))
    return runs


def evaluate(case: Case, generated, root: Path, oracles: Oracles, run=None) -> dict:
    """The C closed loop of one case (`run`, else run now) against the oracle's."""
    from ..check.closed_loop import RunSettings
    from ..check.verify import run_summary
    pr = generated.problem
    settings = RunSettings.from_scenario(pr, pr.scenario(case.scenario), x0=case.x0)
    run = run if run is not None else c_runs([case], generated, root)[0]
    summary = run_summary(pr, run)
    oracle_run = oracles.run(generated, settings)
    oracle = oracle_run["mse"]
    ratios = {lab: (summary["mse"][lab] + SLACK) / (oracle[lab] + SLACK)
              for lab in pr.judged_outputs}
    inside = all(np.all(np.isfinite(run.u[:, j])) and np.all(run.u[:, j] > inp.lower)
                 and np.all(run.u[:, j] < inp.upper) for j, inp in enumerate(pr.input_specs))
    widths = [inp.upper - inp.lower for inp in pr.input_specs]
    distance = min((d / w if math.isfinite(w) else math.inf)
                   for d, w in zip(summary["min_bound_distance"].values(), widths))
    alarms = int(np.sum((run.status & (DIVERGED | RECOVERED)) != 0))
    passed = (summary["initialized"] and alarms == 0 and inside
              and all(r <= RATIO for r in ratios.values()))
    return {"ratios": ratios, "worst_ratio": max(ratios.values()) if ratios else 1.0,
            "oracle_mse": oracle, "mse": summary["mse"], "max_residual": summary["max_residual"],
            "bound_distance": distance, "alarms": alarms, "inside": inside, "passed": passed,
            "max_constraint_violation": summary.get("max_constraint_violation", 0.0),
            "max_soft_violation": summary.get("max_soft_violation", 0.0),
            "violation_free_samples": summary.get("violation_free_samples", len(run.t)),
            "samples": len(run.t),
            "soft_active_samples": int(np.sum((run.status & SOFT_ACTIVE) != 0)),
            "oracle_max_constraint_violation": oracle_run["max_constraint_violation"]}


def instructions(generated, root: Path) -> float | None:
    """callgrind instructions per update on the problem's first scenario (None without
    valgrind)."""
    from ..check.closed_loop import RunSettings
    from ..check.harness import build_harness
    from .bench import callgrind_profile, valgrind_available
    if not valgrind_available():
        return None
    pr = generated.problem
    settings = RunSettings.from_scenario(pr, generated.scenario)
    h = build_harness(generated, root)
    return callgrind_profile(h, settings, root / "callgrind" / generated.path.name).per_update


def run_cases(problem: Problem, generated_for_scenario, root: Path, oracles: Oracles,
              case_list, progress=None, done: list | None = None, total: int | None = None):
    """Evaluate every case with the build of its scenario (generated_for_scenario(sc)); the C
    closed loops of a scenario run as one batch."""
    done = done if done is not None else [0]
    runs = c_runs_by_scenario(case_list, generated_for_scenario, root)
    for case in case_list:
        case.result = evaluate(case, generated_for_scenario(case.scenario), root, oracles,
                               runs[id(case)])
        done[0] += 1
        if progress:
            progress(done[0], total or len(case_list))
    return case_list


def _literal_instructions(gen, problem, scenario, root):
    """Instructions per update of the family's baseline preset (the literal algorithm) on the
    same problem; None without one, or where it does not take the problem (a hard
    equality: only the gauss-newton step keeps it)."""
    from ..check.verify import generated_for
    base = gen.family.baseline_preset
    if not base:
        return None
    try:
        return instructions(generated_for(problem, scenario, base, root, gen.family.name), root)
    except ProblemError:
        return None


def vehicles_table(problem: Problem, scenarios: list[str], horizons: list[int], root: Path,
                   command: str, progress=None, choice=None, also=(), perturbations: int = 4,
                   seed: int = 0) -> str:
    """docs/vehicles.md: this problem at each horizon and the problems of `also` at their own,
    every scenario, from its start and from perturbed starts, against the oracle; instructions
    per update against the literal algorithm (preset `dissertation`) where valgrind is
    installed."""
    from ..check.verify import generated_for
    from ..problem import load_problem
    from .reports import BuildChoice
    choice = choice or BuildChoice()

    def load_also(path):  # --settings decides the builds of every problem of the report
        p = load_problem(path)
        if choice.settings is not None:
            p.use_settings(Path(choice.settings).resolve())
        return p

    problems = [(problem.replace(N=N), scenarios) for N in horizons] + [
        (p, list(p.scenarios)) for p in (load_also(a) for a in also)]
    oracles = Oracles(root / "oracle")
    all_cases = []
    for pr, scs in problems:
        all_cases += cases(pr, scs, perturbations, seed)
    total, done = len(all_cases), [0]
    rows, summary = [], []
    for pr, scs in problems:
        def build(sc, pr=pr):
            return generated_for(pr, sc, choice.preset, root, choice.solver,
                                 **choice.overrides())
        mine = [c for c in all_cases if c.problem is pr]
        run_cases(pr, build, root, oracles, mine, progress, done, total)
        gen = build(scs[0])
        ours = instructions(gen, root)
        literal = _literal_instructions(gen, pr, scs[0], root) if ours is not None else None
        for case in mine:
            r = case.result
            rows.append([f"{pr.name} N={pr.N}", case.scenario, case.start,
                         " / ".join(f"{lab} {fmt(v)}" for lab, v in r["ratios"].items()),
                         "yes" if r["passed"] else "**no**", fmt(r["max_residual"]),
                         fmt(r["bound_distance"]), str(r["alarms"])])
        passed = sum(c.result["passed"] for c in mine)
        summary.append([pr.name, f"{pr.nx} / {pr.nu} / {pr.N}", len(scs), f"{passed}/{len(mine)}",
                        fmt(max(c.result["worst_ratio"] for c in mine)),
                        f"{ours:,.0f}" if ours else "-",
                        f"{ours / literal:.2f}x" if ours and literal else "-"])
    lines = preamble(
        "Vehicles: the generated controller against the exact NMPC", command,
        f"Build: {choice.label()}. Every scenario of every problem from its own start and from "
        f"{perturbations} perturbed starts (x0 + scale z, z uniform in [-1, 1] per state, the "
        f"states' declared scales, seed {seed}). Each case runs the generated C in closed loop "
        "(the harness, plant RK4 with 10 substeps) and the oracle (IPOPT on the same OCP at "
        "every sample, barrier bounds, warm-started) from the same start. *passed*: the run "
        "initialized, never reported DIVERGED or RECOVERED, kept every input strictly inside "
        f"its bounds, and the MSE of every judged output is at most {RATIO} times the oracle's "
        f"(both + {SLACK:g}). Ratios: solver MSE / oracle MSE per judged output. Worst ||F||: the "
        "largest monitored residual. Bound distance: the smallest distance of an applied input "
        "to a bound, relative to the bound width. Instructions: callgrind, per update, the "
        "first scenario, against the literal Algorithm 6 (preset dissertation) at the same N.")
    lines += ["## Summary", ""]
    lines += table(["problem", "nx / nu / N", "scenarios", "cases passed", "worst MSE ratio",
                    "instructions / update", "vs literal"], summary)
    lines += ["", "## Every case", ""]
    lines += table(["problem", "scenario", "start", "MSE ratio to the oracle", "passed",
                    "worst ‖F‖", "bound distance", "DIVERGED/RECOVERED samples"], rows)
    return "\n".join(lines + [""])
