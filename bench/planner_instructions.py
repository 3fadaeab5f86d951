"""Instructions of one plan of the generated planner (callgrind), plan by plan along a
corridor: the receding-horizon run of `nmpc-codegen plan`, in a small C driver linked against
the generated folder as firmware would link it.

    python bench/planner_instructions.py [examples/falcon_planning.py] [--corridor bends]

Prints plans, instructions per plan (min / median / max, excluding libm: the planner calls
sqrt only) and the spread, which fixed iteration counts keep near zero.
"""

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from codegen.build import compile_library  # noqa: E402
from codegen.planning.emit import generate_planner  # noqa: E402
from codegen.planning.planner import PlanningProblem, load_planner, sense  # noqa: E402

DRIVER = r"""
#include <stdio.h>
#include "PREFIX.h"
int main(int argc, char **argv) {
    PREFIX_workspace ws;
    PREFIX_real lower[PREFIXU_NSAMPLES], upper[PREFIXU_NSAMPLES], alpha[PREFIXU_NALPHA];
    int plans, k, j;
    FILE *in = fopen(argv[1], "r");
    (void)argc;
    if (!in || fscanf(in, "%d", &plans) != 1) return 1;
    PREFIX_setup(&ws);
    for (k = 0; k < plans; ++k) {
        for (j = 0; j < PREFIXU_NSAMPLES; ++j) if (fscanf(in, "%lf", &lower[j]) != 1) return 1;
        for (j = 0; j < PREFIXU_NSAMPLES; ++j) if (fscanf(in, "%lf", &upper[j]) != 1) return 1;
        if (PREFIX_plan(&ws, lower, upper, alpha) != 0u) return 2;
    }
    fclose(in);
    return 0;
}
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default=str(ROOT / "examples/falcon_planning.py"))
    ap.add_argument("--corridor", default=None)
    args = ap.parse_args()
    if not shutil.which("valgrind"):
        print("valgrind not found (apt-get install valgrind)")
        return 1
    planner = load_planner(args.problem)
    corridor = planner.corridor(args.corridor)
    pp = PlanningProblem(planner)
    p = planner.name
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folder = generate_planner(pp, tmp / p)
        lib = compile_library(folder, tmp / "build")
        a, b = corridor.span
        count = int((b - a - planner.sensing_range) / pp.h + 1e-9) + 1
        with open(tmp / "corridor.txt", "w") as f:
            f.write(f"{count}\n")
            for k in range(count):
                lo, hi = sense(pp, corridor, a + k * pp.h)
                f.write(" ".join(repr(float(v)) for v in lo) + "\n")
                f.write(" ".join(repr(float(v)) for v in hi) + "\n")
        src = tmp / "driver.c"
        src.write_text(DRIVER.replace("PREFIXU", p.upper()).replace("PREFIX", p))
        exe = tmp / "driver"
        subprocess.run(["cc", "-std=c99", "-O2", "-ffp-contract=off", "-I", str(folder),
                        str(src), str(lib), "-lm", "-o", str(exe)], check=True)
        out = tmp / "cg.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                        f"--toggle-collect={p}_plan", f"--dump-after={p}_plan",
                        str(exe), str(tmp / "corridor.txt")], check=True,
                       capture_output=True)
        totals = []
        for dump in sorted(tmp.glob("cg.out*"), key=lambda q: int(q.name.split(".")[-1])
                           if q.name.split(".")[-1].isdigit() else 0):
            m = re.search(r"^(?:totals|summary):\s+(\d+)", dump.read_text(), re.M)
            if m and int(m.group(1)) > 0:
                totals.append(int(m.group(1)))
    t = np.array(totals[1:] if len(totals) > count else totals)
    first, rest = t[0], t[1:]
    print(f"{planner.name}, corridor {args.corridor or next(iter(planner.corridors))}: "
          f"{len(t)} plans")
    print(f"  Problem 1 (the first plan, no continuity rows): {first:,} instructions")
    print(f"  Problem 2 (every later plan): min {rest.min():,} / median {int(np.median(rest)):,}"
          f" / max {rest.max():,}, spread {(rest.max() - rest.min()) / rest.min():.2%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
