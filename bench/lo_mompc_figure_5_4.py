"""The exact LO-MOMPC of dissertation section 5.5.2 (examples/falcon_lo_mompc.py), the
generated one (C) and objective 1 alone: Figure 5.4 in numbers and plots, the ordering check
at every sample, perturbed starts.

    python bench/lo_mompc_figure_5_4.py -o docs/lo_mompc.md     # about 10 minutes
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen.problem.loader import load_module  # noqa: E402
from codegen.check.verify import cache_dir  # noqa: E402
from codegen.studies.lo_mompc import lo_report  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, help="write the Markdown here")
    ap.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
    ap.add_argument("--starts", type=int, default=3, help="perturbed starts (default 3)")
    args = ap.parse_args()
    module = load_module(ROOT / "examples" / "falcon_lo_mompc.py")
    command = "python bench/lo_mompc_figure_5_4.py" + (f" -o {args.output}" if args.output
                                                        else "")
    text = lo_report(module.lexicographic, command,
                     (args.output.parent if args.output else Path("docs")) / "img",
                     cache_dir(), args.duration, args.starts)
    if args.output:
        args.output.write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
