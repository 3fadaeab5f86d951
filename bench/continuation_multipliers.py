"""Why the C/GMRES continuation presets refuse hard equalities (docs/constraints.md, "What does
not work yet"): Ohtsuka's formulation tried the direct way, on the Falcon with its bow thruster
(examples/falcon_bow_thruster.py: Fr = 0.3 Fv on every stage, an equality on the inputs).

The equality's multiplier nu becomes one more unbounded input of every stage and the stage
cost l + nu (Fr - 0.3 Fv), so the family's residual H_u stacks the stationarity in the forces
and the equality itself (H_nu = Fr - 0.3 Fv): the unknowns and the optimality system of
Ohtsuka's C/GMRES with equality constraints, solved by each continuation preset unchanged
(its init's Newton-GMRES with the line search on the barrier cost, the continuation step, the
correctors). Two problem checks refuse such an input (the model does not use it; the cost is
not convex in it): this study switches both off, which is the experiment. Against it: the
default preset on the problem as declared (the equality kept by its Riccati sweep).

Python reference of each controller over 20 s of the three scenarios; prints a markdown table
(X and Y MSE, the equality's worst violation by the applied inputs, DIVERGED/RECOVERED
samples), then what each preset's init reaches at the circle's start (the residual and the
equality on the plan: the KKT point, or not).

    python bench/continuation_multipliers.py    # about a minute
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

import codegen.problem.validation as validation  # noqa: E402
from codegen.check.closed_loop import RunSettings, simulate  # noqa: E402
from codegen.check.metrics import tracking_mse  # noqa: E402
from codegen.check.verify import generated_for  # noqa: E402
from codegen.problem import load_problem  # noqa: E402
from codegen.status import DIVERGED, RECOVERED  # noqa: E402
from falcon_bow_thruster import LEVER  # noqa: E402
from falcon_cgmres import make_problem  # noqa: E402

SCENARIOS = ("circle", "sine", "eight")
DURATION = 20.0


def with_multiplier():
    """The Falcon with the multiplier as a fourth, unbounded input."""
    ocp = make_problem("falcon_bow_multiplier", 10)
    Fv, Fr = ocp.u_sym[1], ocp.u_sym[2]
    ocp.input("nu")
    ocp.set_stage_cost(ocp.stage_cost + ocp.u_sym[3] * (Fr - LEVER * Fv))
    ocp.set_fallback(ca.vertcat(ocp.fallback, 0))
    ocp.solver_options["residual_bound"] = 0.0
    return ocp


class _UsesEveryInput:
    """casadi for validation._model, where every input counts as one the model uses."""

    def __getattr__(self, name):
        return getattr(ca, name)

    @staticmethod
    def depends_on(expr, sym):
        return True if sym.name() == "nu" else ca.depends_on(expr, sym)


def row(problem, preset, scenario, root) -> str:
    gen = generated_for(problem, scenario, preset, root)
    settings = RunSettings.from_scenario(problem, gen.scenario, duration=DURATION)
    run = simulate(problem, gen.controller(), settings, gen.ocp)
    mse = tracking_mse(problem, run)
    bad = int(np.sum((run.status & (DIVERGED | RECOVERED)) != 0))
    violation = np.max(np.abs(run.u[:, 2] - LEVER * run.u[:, 1]))
    return (f"| {problem.name} | {preset or 'gauss-newton (default)'} | {scenario} | "
            f"{mse['X']:.3g} | {mse['Y']:.3g} | {violation:.3g} | {bad} |")


def main() -> None:
    print("| problem | preset | scenario | X MSE | Y MSE | worst abs(Fr - 0.3 Fv) applied | "
          "DIVERGED/RECOVERED samples |")
    print("|---|---|---|---|---|---|---|")
    declared = load_problem(ROOT / "examples" / "falcon_bow_thruster.py")
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in SCENARIOS:
            print(row(declared, None, scenario, Path(tmp)))
        checks = validation._hessian, validation.ca
        validation._hessian, validation.ca = (lambda pr: None), _UsesEveryInput()
        try:
            augmented = with_multiplier()
            for preset in ("robust", "dissertation"):
                for scenario in SCENARIOS:
                    print(row(augmented, preset, scenario, Path(tmp)))
            print()
            for preset in ("robust", "dissertation"):
                ctl = generated_for(augmented, "circle", preset, Path(tmp)).controller()
                ctl.init(0.0, np.array(RunSettings.from_scenario(
                    augmented, augmented.scenario("circle")).x0, dtype=float))
                U = ctl.U.reshape(-1, augmented.nu)
                print(f"{preset} init at the circle's start: residual {ctl.residual_norm:.3g}, "
                      f"worst abs(Fr - 0.3 Fv) on the plan "
                      f"{np.max(np.abs(U[:, 2] - LEVER * U[:, 1])):.3g}")
        finally:
            validation._hessian, validation.ca = checks


if __name__ == "__main__":
    main()
