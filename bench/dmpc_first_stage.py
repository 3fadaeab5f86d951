"""A first-stage constraint in the distributed solvers: the Falcon's nominal sine (20 s) with
the thrust of the thruster pair u1 + u2 limited on the first stage, |u1 + u2| <= L, for the
centralized NMPC and LMPC (rows of their QP), DMPC (parallel: each subsystem takes its share
of the row's slack at the assumed forces) and mDMPC (sequential: room left for the
subsystems after it). The Python reference of the solvers (the generated C agrees with it to
1e-8: tests/test_constraints.py).

    python bench/dmpc_first_stage.py [nmpc,lmpc,dmpc,mdmpc]   # a markdown table (3 minutes)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

from falcon_dmpc import make_problem  # noqa: E402

from codegen import solvers  # noqa: E402
from codegen.check.closed_loop import RunSettings, simulate  # noqa: E402
from codegen.check.metrics import tracking_mse  # noqa: E402
from codegen.derive import OcpFunctions  # noqa: E402
from codegen.status import CONSTRAINT_RELAXED, CONTRACTION_RELAXED  # noqa: E402

LIMITS = (None, 300.0, 200.0)
CONTROLLERS = tuple(sys.argv[1].split(",")) if len(sys.argv) > 1 else ("nmpc", "lmpc", "dmpc", "mdmpc")


def main() -> None:
    family = solvers.get("dmpc")
    print("| controller | limit on u1 + u2 (N) | MSE X | MSE Y | MSE psi | u1 + u2 min / max (N) "
          "| samples CONSTRAINT_RELAXED | samples CONTRACTION_RELAXED |")
    print("|---|---|---|---|---|---|---|---|")
    for controller in CONTROLLERS:
        for limit in LIMITS:
            problem = make_problem("falcon_dmpc_pair")
            if limit is not None:
                problem.constrain(problem.u_sym[0] + problem.u_sym[1], -limit, limit,
                                  name="pair", stage="first")
            family.validate(problem)
            options = family.options_for(problem, None, controller=controller)
            ocp = OcpFunctions(problem)
            scenario = problem.scenario("dmpc-sine")
            settings = RunSettings.from_scenario(problem, scenario, 20.0)
            run = simulate(problem, family.controller(problem, options, ocp, scenario),
                           settings, ocp)
            mse = tracking_mse(problem, run)
            pair = run.u[:, 0] + run.u[:, 1]
            status = run.status.astype(int)
            print(f"| {controller} | {'none' if limit is None else f'{limit:g}'} | "
                  f"{mse['X']:.5f} | {mse['Y']:.5f} | {mse['psi']:.5f} | "
                  f"{pair.min():.1f} / {pair.max():.1f} | "
                  f"{int(np.count_nonzero(status & CONSTRAINT_RELAXED))} | "
                  f"{int(np.count_nonzero(status & CONTRACTION_RELAXED))} |", flush=True)


if __name__ == "__main__":
    main()
