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

A second table reads Table 6.5 under the sample sets its MSE may be taken over (the text gives
neither the window nor whether the start counts): every controller of the table on the robust
scenario, the MSE over 20 s or the scenario's 40 s, with or without the sample at t = 0 (the
start's error, X 0.5 m and psi pi/4 rad off the reference, which no controller acts on).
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
TABLE_6_5 = {"bsc": (0.0161, 0.0158, 0.0711), "nmpc": (0.0058, 0.0019, 0.0184),
             "dmpc": (0.0054, 0.0026, 0.0173), "mdmpc": PRINTED}  # X, Y, psi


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
    sample_windows(problem, family, ocp, labels)


def sample_windows(problem, family, ocp, labels) -> None:
    """Each controller's closed loop once (40 s), its MSE over four sample sets, against the
    printed figures: ours / printed per entry."""
    import math
    scenario = problem.scenario("dmpc-robust-1.3")
    runs = {}
    for name in TABLE_6_5:
        controller = family.controller(problem, family.options_for(problem, controller=name),
                                       ocp, scenario)
        runs[name] = simulate(problem, controller, RunSettings.from_scenario(
            problem, scenario, 40.0), ocp)
    dt = problem.sample_time
    windows = [("t = 0 to 20 s (the product's)", 20.0, None),
               ("t = 0.1 to 20 s (the start not counted)", 20.0, dt),
               ("t = 0 to 40 s", 40.0, None), ("t = 0.1 to 40 s", 40.0, dt)]
    print("\n| samples | " + " | ".join(f"{c} X / Y / psi, ours / printed" for c in TABLE_6_5)
          + " | mean abs log ratio: all / bsc | mdmpc MSE X / Y / psi |")
    print("|---|" + "---|" * (len(TABLE_6_5) + 2))
    for wname, until, since in windows:
        cells, logs = [], {}
        for name, printed in TABLE_6_5.items():
            mse = tracking_mse(problem, runs[name], until=until, since=since)
            ratios = [mse[k] / v for k, v in zip(labels, printed)]
            logs[name] = [abs(math.log(r)) for r in ratios]
            cells.append(" / ".join(f"{r:.2f}" for r in ratios))
        every = sum(logs.values(), [])
        print(f"| {wname} | " + " | ".join(cells) + f" | {sum(every) / len(every):.3f} / "
              f"{sum(logs['bsc']) / 3:.3f} | " + " / ".join(f"{mse[k]:.4f}" for k in labels)
              + " |", flush=True)


if __name__ == "__main__":
    main()
