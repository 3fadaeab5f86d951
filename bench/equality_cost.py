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

PAIRS = (("falcon_no_sway", "falcon_cgmres"), ("falcon_bow_thruster", "falcon_cgmres"),
         ("falcon_terminal_position", "falcon_cgmres"), ("quadrotor_no_yaw_rate", "quadrotor"))


def per_update(name: str, root: Path, **options) -> float:
    problem = load_problem(ROOT / "examples" / f"{name}.py")
    scenario = list(problem.scenarios)[0]
    return instructions(generated_for(problem, scenario, None, root, "cgmres", **options), root)


def main() -> None:
    root = cache_dir()
    print("| example | instructions / update | its vehicle, unconstrained, same budget | rows' "
          "share |")
    print("|---|---|---|---|")
    for example, vehicle in PAIRS:
        ours = per_update(example, root)
        plain = per_update(vehicle, root, **CONSTRAINED_BUDGET)
        print(f"| {example} | {ours:,.0f} | {plain:,.0f} | {100 * (ours / plain - 1):+.1f} % |")


if __name__ == "__main__":
    main()
