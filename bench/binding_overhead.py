"""The Python binding's cost per update call against the harness's (the same C, the same
states): the table of docs/python.md.

    python bench/binding_overhead.py [--repeat 3] [-o FILE.md]

Both are pinned to one core and run the default build's closed loop of each problem: the
harness times every update in C++; the binding is given the harness's own closed-loop states
(so the C does exactly the same work) and each `ctrl.update(t, x)` is timed from Python with
perf_counter_ns, argument checks and conversions included.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from codegen import load_controller  # noqa: E402
from codegen.check.closed_loop import RunSettings  # noqa: E402
from codegen.check.harness import build_harness  # noqa: E402
from codegen.check.verify import cache_dir, generated_for, run_c  # noqa: E402
from codegen.problem import load_problem  # noqa: E402
from codegen.studies.bench import wall_times_us  # noqa: E402
from codegen.markdown import preamble, table  # noqa: E402

CASES = [("falcon_cgmres", "circle"), ("unicycle_cgmres", "eight")]


def binding_times_us(ctrl, traj, repeat: int) -> np.ndarray:
    out = []
    for _ in range(repeat):
        ctrl.init(traj.t[0], traj.x[0])
        for t, x in zip(traj.t[1:], traj.x[1:]):
            start = time.perf_counter_ns()
            ctrl.update(t, x)
            out.append(time.perf_counter_ns() - start)
    return np.array(out) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("-o", "--output", default=None)
    args = ap.parse_args()
    root = cache_dir()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    rows = []
    for example, scenario in CASES:
        problem = load_problem(ROOT / "examples" / f"{example}.py")
        gen = generated_for(problem, scenario, None, root)
        settings = RunSettings.from_scenario(problem, problem.scenario(scenario))
        harness = wall_times_us(build_harness(gen, root), settings,
                                root / "bench" / f"binding-{example}", args.repeat)
        traj = run_c(gen, settings, root)
        ctrl = load_controller(gen.path, build_dir=root)
        mine = binding_times_us(ctrl, traj, args.repeat)
        hm, bm = np.median(harness), np.median(mine)
        rows.append([problem.name, str(problem.N), str(mine.size),
                     f"{hm:.2f}", f"{np.percentile(harness, 99):.2f}",
                     f"{bm:.2f}", f"{np.percentile(mine, 99):.2f}", f"{bm - hm:.2f}"])
        print(rows[-1], flush=True)
    lines = preamble("The Python binding's cost per update", "python bench/binding_overhead.py"
                     + (f" -o {args.output}" if args.output else ""),
                     "Each row: the default build's closed loop of the problem's scenario, "
                     f"{args.repeat} times; harness: the update timed in C++; binding: "
                     "`ctrl.update(t, x)` timed from Python on the same states.")
    lines += table(["problem", "N", "updates", "harness median us", "harness p99 us",
                    "binding median us", "binding p99 us", "overhead (median) us"], rows)
    text = "\n".join(lines + [""])
    if args.output:
        Path(args.output).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
