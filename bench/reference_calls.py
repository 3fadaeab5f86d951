"""The Python references' closed loops with CasADi functions called through their buffers
(codegen.derive.evaluate.Evaluator, what the product does) and called plainly as fn(*args)
(NumPy arguments converted to DM at every call, as before the Evaluator): wall time of each,
and a check that both give the same trajectory to the bit. The test suite and every study
run these references (simulate, verify's replay, tune, the reports).

    python bench/reference_calls.py    # about one minute
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

from codegen.check.closed_loop import RunSettings, simulate  # noqa: E402
from codegen.check.verify import generated_for  # noqa: E402
from codegen.derive.evaluate import Evaluator  # noqa: E402
from codegen.problem import load_problem  # noqa: E402

CASES = [  # example, N (None: the file's), scenario, preset, controller
    ("falcon_cgmres", 20, "sine", None, None),
    ("falcon_cgmres", 10, "eight", "robust", None),
    ("unicycle_cgmres", None, "eight", "robust", None),
    ("quadrotor", None, None, None, None),
    ("falcon_dmpc", None, "dmpc-robust-1.3", None, "mdmpc"),
]


def closed_loop(problem, scenario, preset, controller, root):
    overrides = {"controller": controller} if controller else {}
    gen = generated_for(problem, scenario, preset, root, **overrides)
    settings = RunSettings.from_scenario(problem, gen.scenario)
    start = time.perf_counter()
    run = simulate(problem, gen.controller(), settings, gen.ocp)
    return time.perf_counter() - start, run, settings.steps(problem.sample_time)


def main() -> None:
    buffered_call = Evaluator.__call__
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, N, scenario, preset, controller in CASES:
            problem = load_problem(ROOT / "examples" / f"{name}.py")
            problem = problem.replace(N=N) if N else problem
            scenario = scenario or list(problem.scenarios)[0]
            fast, a, steps = closed_loop(problem, scenario, preset, controller, Path(tmp))
            Evaluator.__call__ = lambda self, *args: self.fn(*args)  # the plain CasADi call
            try:
                plain, b, _ = closed_loop(problem, scenario, preset, controller, Path(tmp))
            finally:
                Evaluator.__call__ = buffered_call
            same = np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
            rows.append((f"{name} N={problem.N} {scenario} {preset or controller or 'default'}",
                         steps, plain, fast, same))
            print(f"{rows[-1][0]}: {plain:.2f} s -> {fast:.2f} s", file=sys.stderr)
    print("| closed loop (Python reference) | samples | fn(*args) s | Evaluator s | speed-up "
          "| same trajectory |")
    print("|---|---|---|---|---|---|")
    for label, steps, plain, fast, same in rows:
        print(f"| {label} | {steps} | {plain:.2f} | {fast:.2f} | {plain / fast:.1f}x | "
              f"{'yes' if same else 'NO'} |")
    if not all(r[-1] for r in rows):
        sys.exit("the two ways of calling gave different trajectories")


if __name__ == "__main__":
    main()
