"""`build` and `verify` of a lexicographic controller (`--controller lexicographic`): the
problem file's `Lexicographic` declaration generated (codegen/solvers/lexicographic.py), its
C closed loop against its Python reference, the ordering J1 <= J1* + epsilon checked at every
sample from the plans, and with `oracle` the exact LO-MOMPC (IPOPT) of the same scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..solvers.lexicographic import (Lexicographic, LexicographicFolder,
                                     generate_lexicographic, load_lexicographic)
from ..status import DIVERGED, FALLBACK
from .closed_loop import RunSettings, simulate
from .metrics import max_rel_dev
from .verify import run_summary


def folder_for(decl: Lexicographic, root: Path) -> LexicographicFolder:
    return generate_lexicographic(decl, Path(root) / "lexicographic" / decl.name, force=True)


def run_c(folder: LexicographicFolder, settings: RunSettings, root: Path):
    """The C closed loop (through the binding), wrapped to judge every sample from its plans:
    (trajectory, the ordering figures)."""
    from ..studies.lo_mompc import PlanCheck, ordering
    decl_primary, secondary = folder.first.problem, folder.secondary
    ctl = PlanCheck(load_lexicographic(folder, root), decl_primary, secondary,
                    folder.settings.relative_tolerance, folder.settings.absolute_tolerance)
    traj = simulate(decl_primary, ctl, settings)
    order = ordering(ctl.log)
    order["returned_the_plans_first_input"] = ctl.first_input_returned
    return traj, order


def verify(decl: Lexicographic, scenario: str | None, duration, x0, tolerance: float,
           root: Path, oracle: bool = False) -> dict:
    from ..studies.lo_mompc import LexicographicController, ordering
    from ..studies.mompc_figures import figures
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
        report["oracle_mse"] = run_summary(primary, exact)["mse"]
        report["_runs"]["exact"] = exact
    report["failures"] = failures
    report["passed"] = not failures
    return report
