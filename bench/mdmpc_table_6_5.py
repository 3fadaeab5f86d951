"""Where mDMPC's X in Table 6.5 comes from: the Python reference of Algorithm 9 (the same
operations as the generated C) under the readings of the algorithm that the text leaves open,
on the robust scenario (plant x1.3, w = [20, 20, 0] N) and the nominal one, MSE over 20 s.

    python bench/mdmpc_table_6_5.py            # prints a markdown table (about 2 minutes)

Each row changes one thing against the product's mDMPC:
- iteration budget: more SQP / QP iterations per subproblem, more at init;
- relaxation rule: when no force inside the bound meets a contraction constraint, solve that
  subproblem without it instead of fixing its first force at the nearest bound;
- assumed trajectories: sway and yaw predict x^ with the shifted forces only, not re-predicted
  with the forces decided before them this sample;
- force bound: the subsystems' |tau_j| bound above Proposition 1's 318.1 N (the thrusters may
  then exceed 500 N; the applied input is clipped);
- sample window: the MSE from t = 5 s (after the start transient) instead of t = 0.
"""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen import solvers  # noqa: E402
from codegen.check.closed_loop import RunSettings, simulate  # noqa: E402
from codegen.check.metrics import tracking_mse  # noqa: E402
from codegen.derive import OcpFunctions  # noqa: E402
from codegen.problem import load_problem  # noqa: E402
from codegen.solvers.dmpc import reference  # noqa: E402

PRINTED = (0.0058, 0.0020, 0.0161)  # Table 6.5, mDMPC


def _without_reprediction():
    """_distributed with the re-prediction of x^ between subsystems removed."""
    src = inspect.getsource(reference.DistributedController._distributed)
    line = "            if sequential and j > 0:\n                Xhat = self._assumed_states(x, new)\n"
    assert line in src, "reference._distributed changed: update this study"
    src = "\n".join(s[4:] for s in src.replace(line, "").splitlines())
    scope: dict = {}
    exec(src, vars(reference), scope)  # noqa: S102 - a variant of our own code, for a study
    return scope["_distributed"]


def _drop_when_relaxed(original):
    def contraction(self, c, h, decided):
        lo, hi, relaxed = original(self, c, h, decided)
        return (-self.tau_max, self.tau_max, True) if relaxed else (lo, hi, relaxed)
    return contraction


def main() -> None:
    problem = load_problem(ROOT / "examples" / "falcon_dmpc.py")
    family = solvers.get("dmpc")
    ocp = OcpFunctions(problem)
    cls = reference.DistributedController
    variants = [
        ("the product (Algorithm 9 as in docs/dmpc_algorithm.md)", {}, {}, None, 0.0),
        ("iteration budget: 8 SQP x 25 QP iterations, 60 at init",
         {"sqp_iterations": 8, "qp_iterations": 25, "init_iterations": 60}, {}, None, 0.0),
        ("relaxation rule: drop a constraint no force can meet", {},
         {"_contraction": _drop_when_relaxed(cls._contraction)}, None, 0.0),
        ("assumed trajectories: no re-prediction between subsystems", {},
         {"_distributed": _without_reprediction()}, None, 0.0),
        ("force bound 400 N instead of 318.1 N", {}, {}, 400.0, 0.0),
        ("MSE from t = 5 s", {}, {}, None, 5.0),
    ]
    labels = [lab for lab, *_ in problem.tracking][:3]
    print("| variant | scenario | MSE X | MSE Y | MSE psi | relaxed |")
    print("|---|---|---|---|---|---|")
    for name, options, patches, bound, since in variants:
        saved = {k: getattr(cls, k) for k in patches}
        for k, v in patches.items():
            setattr(cls, k, v)
        try:
            for sc in ("dmpc-robust-1.3", "dmpc-sine"):
                scenario = problem.scenario(sc)
                controller = family.controller(problem, family.options_for(
                    problem, controller="mdmpc", **options), ocp, scenario)
                if bound is not None:
                    controller.tau_max = bound
                run = simulate(problem, controller, RunSettings.from_scenario(
                    problem, scenario, 20.0), ocp)
                mse = tracking_mse(problem, run, since=since or None)
                print(f"| {name} | {sc} | " + " | ".join(f"{mse[k]:.5f}" for k in labels)
                      + f" | {controller.relaxed} |", flush=True)
        finally:
            for k, v in saved.items():
                setattr(cls, k, v)
    print(f"\nTable 6.5, mDMPC (X, Y, psi): {PRINTED}")


if __name__ == "__main__":
    main()
