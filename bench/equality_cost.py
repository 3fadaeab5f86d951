"""What a hard equality costs per update: instructions (callgrind, the first scenario's closed
loop, as `report vehicles`) of each equality example beside its unconstrained vehicle built
with the same Newton budget (the constrained default's four steps), so that the difference is
the rows alone (their Riccati stage function and the merit's evaluations).

    python bench/equality_cost.py        # prints a markdown table (about 2 minutes)
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

from codegen.check.verify import cache_dir, generated_for  # noqa: E402
from codegen.problem import load_problem  # noqa: E402
from codegen.solvers.cgmres.options import CONSTRAINED_BUDGET  # noqa: E402
from codegen.studies.vehicles import instructions  # noqa: E402

# (example, its vehicle, the scenarios of both: None for their first; the lane's first ones
# start off it, where the re-initializations after its infeasible samples would count)
PAIRS = (("falcon_no_sway", "falcon_cgmres", None), ("falcon_bow_thruster", "falcon_cgmres", None),
         ("falcon_terminal_position", "falcon_cgmres", None),
         ("falcon_lane", "falcon_cgmres", ("sine-on-lane", "sine")),
         ("quadrotor_no_yaw_rate", "quadrotor", None))


def per_update(name: str, root: Path, scenario: str | None = None, **options) -> float:
    problem = load_problem(ROOT / "examples" / f"{name}.py")
    scenario = scenario or list(problem.scenarios)[0]
    return instructions(generated_for(problem, scenario, None, root, "cgmres", **options), root)


def main() -> None:
    root = cache_dir()
    print("| example | instructions / update | its vehicle, unconstrained, same budget | rows' "
          "share |")
    print("|---|---|---|---|")
    for example, vehicle, scenarios in PAIRS:
        ours = per_update(example, root, scenarios and scenarios[0])
        plain = per_update(vehicle, root, scenarios and scenarios[1], **CONSTRAINED_BUDGET)
        print(f"| {example} | {ours:,.0f} | {plain:,.0f} | {100 * (ours / plain - 1):+.1f} % |")


if __name__ == "__main__":
    main()
