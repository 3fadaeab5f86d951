"""Closed loops per second of a campaign: the serial Python loop of the reports (one harness
process per closed loop, CSV out and parsed, as `report robustness` did) against
`nmpc-codegen campaign` on a LocalCluster of 1 and 2 workers, and where the time goes.

    python bench/campaign_throughput.py [SPEC.toml] [--serial 100] [--workers 1,2] [-o DIR]

The campaigns run from scratch (fresh result folders; the compiled harness comes from the
build cache). The serial loop runs the spec's first --serial loops and is extrapolated.
Prints a Markdown table; DIR keeps the campaigns' results (the last is the worked example).
"""

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from codegen.campaign import plan, run_campaign  # noqa: E402
from codegen.campaign.noise import offsets  # noqa: E402
from codegen.check.closed_loop import RunSettings  # noqa: E402
from codegen.check.verify import cache_dir, generated_for, run_c, run_summary  # noqa: E402


def serial(p, count: int, root: Path) -> float:
    """Seconds per loop of the one-process-per-loop Python loop over the first `count` (the
    controller generated and its harness compiled before the clock starts)."""
    from codegen.problem import load_problem
    loops = []
    for t in p.tasks:
        loops += [(t, lp) for lp in t.loops[:count - len(loops)]]
        if len(loops) >= count:
            break
    task = loops[0][0]
    problem = load_problem(p.problem_file).replace(N=task.build["N"])
    gen = generated_for(problem, task.build["scenario"], task.build["preset"], root)
    run_c(gen, RunSettings.from_scenario(problem, gen.scenario), root)
    t0 = time.perf_counter()
    for task, lp in loops:
        steps = int(round(task.duration / problem.sample_time))
        settings = RunSettings(task.build["scenario"], task.duration, np.array(lp.x0),
                               np.array(lp.plant), np.array(lp.disturbance))
        settings.measurement_offsets = offsets(lp.noise, lp.seed, lp.events, steps)
        run_summary(gen.problem, run_c(gen, settings, root))
    return (time.perf_counter() - t0) / len(loops)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?",
                    default=str(ROOT / "examples" / "campaigns" / "falcon_robustness.toml"))
    ap.add_argument("--problem", default=str(ROOT / "examples" / "falcon_cgmres.py"))
    ap.add_argument("--serial", type=int, default=100, help="loops of the serial baseline")
    ap.add_argument("--workers", default="1,2", help="LocalCluster sizes ('' for none)")
    ap.add_argument("-o", "--output", default="campaign-bench")
    args = ap.parse_args()
    root = cache_dir()
    p = plan(args.problem, args.spec)
    total = sum(t.count for t in p.tasks)
    per_loop = serial(p, args.serial, root)
    rows = [["serial Python loop (one harness process per loop)", "1",
             f"{1 / per_loop:.1f}", f"{per_loop * total:.0f} (extrapolated from "
             f"{args.serial} loops)", "-", "-", "-", "-"]]
    t0 = time.perf_counter()
    plan(args.problem, args.spec)
    print(f"expansion of the spec: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    for w in [int(w) for w in args.workers.split(",") if w.strip()]:
        out = Path(args.output) / f"workers-{w}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        rec = run_campaign(args.problem, args.spec, out, workers=w)
        wall = time.perf_counter() - t0
        s = rec["time_split_s"]
        busy = s["build"] + s["harness"] + s["io"]
        tasks = rec["elapsed_s"]
        rows.append([f"campaign, LocalCluster of {w}", str(w),
                     f"{total / tasks:.1f} ({total / wall:.1f})",
                     f"{tasks:.0f} ({wall:.0f})", f"{s['updates']:.0f}",
                     f"{s['harness'] - s['updates']:.0f}", f"{s['io'] + s['build']:.1f}",
                     f"{max(w * tasks - busy, 0):.0f}"])
        print(json.dumps({"workers": w, "wall_s": wall, **rec["time_split_s"],
                          "tracked": rec["tracked"], "failed": rec["failed"]}), file=sys.stderr)
    print("loops / s and wall: while the tasks run (in parentheses: the whole command, with "
          "the expansion of the spec, the cluster's start, the Parquet join and the plots)")
    head = ["run", "workers", "loops / s", f"wall s for {total} loops",
            "solver updates s", "rest of the harness s (plant, I/O, start)",
            "task I/O + build s", "scheduling and idle worker s"]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
