"""Every example from a start nobody tuned for: the first scenario of each examples/*.py from
one seeded perturbed start (codegen.studies.vehicles.perturbed_starts, seed 20261221), run by
`nmpc-codegen verify PROBLEM --scenario S --x0=... --oracle --json` (the distributed family's
controllers without --oracle: their oracle is per horizon problem, in `report dmpc` and
`report lmpc`). Prints a markdown table: MSE ratio to the oracle per judged output.

    python bench/untuned_starts.py [--seed 20261221]    # about 3 minutes on two cores
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen.problem import load_problem  # noqa: E402
from codegen.studies.vehicles import perturbed_starts  # noqa: E402

CONTROLLER = {"falcon_dmpc": "mdmpc", "falcon_lmpc": "lmpc", "falcon_lmpc_dp": "lmpc"}
SLACK = 1e-9


def run(path: Path, seed: int) -> dict:
    problem = load_problem(path)
    scenario = list(problem.scenarios)[0]
    x0 = perturbed_starts(problem, scenario, 1, seed)[0]
    cmd = [sys.executable, "-m", "codegen.cli", "verify", str(path), "--scenario", scenario,
           "--x0=" + ",".join(repr(float(v)) for v in x0), "--json"]
    if path.stem in CONTROLLER:
        cmd += ["--controller", CONTROLLER[path.stem]]
    else:
        cmd.append("--oracle")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    out = {"name": path.stem, "scenario": scenario, "judged": list(problem.judged_outputs)}
    try:
        out.update(json.loads(proc.stdout))
    except json.JSONDecodeError:
        out["error"] = (proc.stderr or proc.stdout).strip()[-200:]
    return out


def row(d: dict) -> str:
    if "error" in d:
        return f"| {d['name']} | {d['scenario']} | error: {d['error']} | | | | |"
    judged = [j for j in d["judged"] if j in d["mse"]]
    if d.get("oracle_mse"):
        ratio = {j: (d["mse"][j] + SLACK) / (d["oracle_mse"][j] + SLACK) for j in judged}
        text = " / ".join(f"{j} {v:.3g}" for j, v in ratio.items())
        worst = max(ratio.values()) if ratio else float("nan")
        within = "yes" if worst <= 1.25 else "**no**"
    else:
        text = "no oracle in verify (MSE " + ", ".join(f"{j} {d['mse'][j]:.3g}" for j in judged) + ")"
        worst, within = float("nan"), "-"
    return (f"| {d['name']} | {d['scenario']} | {text} | {worst:.3g} | {within} | "
            f"{d['max_rel_step_dev']:.1e} / {d['max_rel_input_dev']:.1e} | "
            f"{'PASSED' if d['passed'] else 'FAILED'} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=20261221)
    args = parser.parse_args()
    paths = [p for p in sorted((ROOT / "examples").glob("*.py")) if p.stem != "falcon_model"]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda p: run(p, args.seed), paths))
    print("| example | scenario | MSE ratio to the oracle (judged outputs) | worst | within "
          "1.25x | C vs Python: replay / closed loop | verify |")
    print("|---|---|---|---|---|---|---|")
    for d in results:
        print(row(d))


if __name__ == "__main__":
    main()
