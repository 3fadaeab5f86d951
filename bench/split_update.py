"""The split update against the whole update on every vehicle: the default preset with the
solver option split_update, the generated C driven through prepare (before the measurement)
and feedback (after it), against the same build driven through update, each against the
exact NMPC (IPOPT on the same OCP at every sample) from the scenario's start.

    python bench/split_update.py            # prints a markdown table (about 10 minutes)

Then each vehicle's first scenario with every parameter of the plant 20 % above the model's
(the prediction misses; the gain corrects), and the Falcon's sine under a plant 30 % heavier
with a current of 20 N. Columns: MSE ratio to the oracle per judged
output for the update and for the split, C against Python in the split closed loop
(largest relative state deviation), DIVERGED/RECOVERED samples of the split.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen.check.verify import cache_dir, verify  # noqa: E402
from codegen.problem import load_problem  # noqa: E402
from codegen.status import DIVERGED, RECOVERED  # noqa: E402

EXAMPLES = ["falcon_cgmres", "cartpole", "bicycle_car", "two_link_arm", "quadrotor",
            "unicycle_cgmres"]
MISMATCH = ("falcon_cgmres", "sine", {"Mu": 1.3 * 283.6, "Mv": 1.3 * 593.2},
            {"w_u": 20.0, "w_v": 20.0})


def _ratios(report) -> str:
    return " / ".join(f"{k} {v / report['oracle_mse'][k]:.3g}" if report["oracle_mse"][k] > 0
                      else f"{k} -" for k, v in report["mse"].items())


def main() -> None:
    root = cache_dir()
    problems = {e: load_problem(ROOT / "examples" / f"{e}.py") for e in EXAMPLES}
    cases = [(e, s, None, None) for e, pr in problems.items() for s in pr.scenarios]
    for e, pr in problems.items():
        heavier = {p.name: 1.2 * p.default for p in pr.parameter_specs if not p.held}
        if heavier:
            cases.append((e, next(iter(pr.scenarios)), heavier, None))
    cases.append(MISMATCH)
    print("| problem | scenario | plant | MSE ratio, update | MSE ratio, split | split: C vs "
          "Python | split: DIVERGED/RECOVERED samples |")
    print("|---|---|---|---|---|---|---|")
    for example, scenario, plant, disturbance in cases:
        pr = load_problem(ROOT / "examples" / f"{example}.py")
        runs = [verify(pr, scenario, root=root, split=split, oracle="barrier",
                       plant_overrides=plant, disturbance=disturbance)
                for split in (False, True)]
        split = runs[1]
        bad = int(((split["_runs"]["C"].status & (DIVERGED | RECOVERED)) != 0).sum())
        kind = "model" if not plant else "x1.3, 20 N current" if disturbance else "x1.2"
        print(f"| {pr.name} N={pr.N} | {scenario} | {kind}"
              f" | {_ratios(runs[0])} | {_ratios(split)} | {split['max_rel_state_dev']:.1g} | "
              f"{bad} |", flush=True)


if __name__ == "__main__":
    main()
