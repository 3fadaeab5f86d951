"""What runs on a campaign worker: one task = one batch of closed loops by the compiled C
harness in one process (harness mode `batch`).

The problem travels as its files (a bundle: the problem file and the Python files beside it),
so a worker on another machine needs the package installed and nothing else. The generated
folder and the compiled harness of a build are made once per worker process (and cached on
its disk across processes, keyed by content) and reused by every later task of that build.
A task names its loops (spec, grid point, index range); the worker draws them."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ..paths import exclusive
from ..status import FLAGS

# Per worker process: bundle digest -> problem; build identity -> harness; spec -> parsed.
_PROBLEMS: dict = {}
_HARNESSES: dict = {}
_SPECS: dict = {}


def bundle(problem_file: str | Path) -> dict:
    """The files a worker needs to load the problem: the file itself and the Python files
    and settings beside it (a problem may import a sibling module)."""
    path = Path(problem_file).resolve()
    files = {p.name: p.read_text() for p in sorted(path.parent.glob("*.py"))}
    files.update({p.name: p.read_text() for p in sorted(path.parent.glob("*.json"))})
    digest = hashlib.sha256("".join(f"{n}\0{t}\0" for n, t in sorted(files.items()))
                            .encode()).hexdigest()[:16]
    return {"file": path.name, "files": files, "digest": digest}


def _problem(problem_bundle: dict, root: Path):
    from ..problem import load_problem
    digest = problem_bundle["digest"]
    if digest not in _PROBLEMS:
        folder = root / "problems" / digest
        with exclusive(folder):
            folder.mkdir(parents=True, exist_ok=True)
            for name, text in problem_bundle["files"].items():
                target = folder / name
                if not target.exists() or target.read_text() != text:
                    target.write_text(text)
        _PROBLEMS[digest] = load_problem(folder / problem_bundle["file"])
    return _PROBLEMS[digest]


def _harness(problem_bundle: dict, build: dict, root: Path):
    from ..check.harness import build_harness
    from ..check.verify import generated_for
    ident = (problem_bundle["digest"], tuple(sorted(build.items(), key=str)))
    if ident not in _HARNESSES:
        problem = _problem(problem_bundle, root).replace(N=build["N"])
        options = json.loads(build.get("options") or "{}")
        if build["controller"]:
            options["controller"] = build["controller"]
        gen = generated_for(problem, build["scenario"], build["preset"], root,
                            build["solver"], single_precision=build["precision"] == "float",
                            **options)
        _HARNESSES[ident] = build_harness(gen, root)
    return _HARNESSES[ident]


def _draw(problem_bundle: dict, task: dict, root: Path) -> list:
    from .spec import draw_loops, parse_spec
    problem = _problem(problem_bundle, root)
    key = (problem_bundle["digest"], task["spec_text"])
    if key not in _SPECS:
        _SPECS[key] = parse_spec(task["spec_text"], problem, task["spec_name"])
    return draw_loops(problem, _SPECS[key], task["point"], task["first"], task["count"],
                      task["duration"])


def metric_columns(problem) -> dict:
    """Harness column -> result column (harness/main.cpp LoopMetrics)."""
    cols = {}
    for j, label in enumerate(problem.error_labels):
        cols[f"mse{j}"] = f"mse.{label}"
        cols[f"mse_tail{j}"] = f"mse_tail.{label}"
    for name in ("finite", "nonfinite_input", "max_input_violation", "min_input_margin",
                 "max_residual", "final_residual"):
        cols[name] = name
    for flag in FLAGS:
        cols[f"bit{flag.bit.bit_length() - 1}"] = f"status.{flag.name}"
    return cols


def _rows(problem, text: str, loops: dict) -> tuple[list[dict], int]:
    """Result rows of the harness output; the update time of the loops (ns) apart, because
    it is not a result (it differs from run to run)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        return [], 0
    head = lines[0].split(",")
    cols = metric_columns(problem)
    rows, ns = [], 0
    for line in lines[1:]:
        values = dict(zip(head, line.split(",")))
        if len(values) != len(head) or values.get("ns") is None:
            continue  # a line cut by a crash
        loop = loops[int(values["id"])]
        row = {"loop": loop["loop"], **loop["axes"]}
        for key, column in cols.items():
            v = float(values[key])
            row[column] = int(v) if column in ("finite", "nonfinite_input") or \
                column.startswith("status.") else v
        row["finite"] = bool(row["finite"])
        row.update(judge(problem, row))
        rows.append(row)
        ns += int(values["ns"])
    return rows, ns


def judge(problem, row: dict) -> dict:
    """The verdict columns of a row: tracked (finite states, no DIVERGED, RECOVERED or
    NOT_INITIALIZED sample), inputs strictly inside their bounds, failed and why."""
    tracked = bool(row["finite"]) and all(row.get(f"status.{k}", 0) == 0 for k in
                                          ("diverged", "recovered", "not_initialized"))
    inside = row["nonfinite_input"] == 0 and row["min_input_margin"] > 0
    finite = row["finite"] and all(np.isfinite(row[f"mse.{lab}"]) for lab in problem.error_labels)
    error = "" if finite else "non-finite plant state or tracking error"
    if row["nonfinite_input"]:  # the C solver must never return one
        error = f"{row['nonfinite_input']} non-finite inputs from the controller"
    return {"tracked": tracked, "inputs_inside": bool(inside), "failed": bool(error),
            "error": error}


def failed_row(loop: dict, error: str) -> dict:
    return {"loop": loop["loop"], **loop["axes"], "tracked": False, "inputs_inside": False,
            "failed": True, "error": error}


def run_task(problem_bundle: dict, task: dict, root: str | None = None,
             trajectories: str | None = None) -> dict:
    """Run one task; never raises for a loop's failure (a crash, a timeout, a non-finite
    state): the loop's row says failed and why. Returns rows, the time split and who ran it."""
    from ..check.verify import cache_dir
    t0 = time.perf_counter()
    root = Path(root) if root else cache_dir()
    h = _harness(problem_bundle, task["build"], root)
    if "loops" not in task:  # drawn here from the spec (spec.Task.payload)
        task = {**task, "loops": [vars(lp) for lp in _draw(problem_bundle, task, root)]}
    t_build = time.perf_counter() - t0
    result = run_loops(h, task, trajectories)
    result["time"]["build"] = t_build
    return result


def run_loops(h, task: dict, trajectories: str | Path | None = None) -> dict:
    """The loops of `task` by the compiled harness `h` (check.harness.Harness), batch mode;
    with `trajectories`, every loop's samples as trajectories/LOOP.csv too (read_trajectory)."""
    from .. import emit
    problem = h.generated.problem
    loops = {lp["loop"]: lp for lp in task["loops"]}
    pending = list(task["loops"])
    rows, harness_s, io_s, update_ns = [], 0.0, 0.0, 0
    with tempfile.TemporaryDirectory(prefix="nmpc-campaign-") as tmp:
        work = Path(tmp)
        while pending:
            t1 = time.perf_counter()
            (work / "batch.txt").write_text("\n".join(_line(lp) for lp in pending) + "\n")
            config = {"mode": "batch", "dt": emit.c_double(problem.sample_time),
                      "steps": int(round(task["duration"] / problem.sample_time)),
                      "substeps": 10, "batch": work / "batch.txt", "output": work / "out.csv"}
            if trajectories:
                Path(trajectories).mkdir(parents=True, exist_ok=True)
                config["trajectories"] = Path(trajectories).resolve()
            h._write_config(config, work / "batch.cfg")
            io_s += time.perf_counter() - t1
            t2 = time.perf_counter()
            error = None
            try:
                proc = subprocess.run(h.command(work / "batch.cfg"), capture_output=True,
                                      text=True, timeout=task["timeout"])
                if proc.returncode != 0:
                    error = f"harness exit {proc.returncode}: " + \
                        (proc.stderr.strip()[-500:] or "no message")
            except subprocess.TimeoutExpired:
                error = f"timeout after {task['timeout']:g} s"
            harness_s += time.perf_counter() - t2
            t3 = time.perf_counter()
            out = work / "out.csv"
            done, ns = _rows(problem, out.read_text() if out.exists() else "", loops)
            io_s += time.perf_counter() - t3
            rows += done
            update_ns += ns
            pending = pending[len(done):]
            if error is None:
                break
            if error.startswith("timeout"):  # the rest of the batch is not run again
                rows += [failed_row(lp, error) for lp in pending]
                break
            rows.append(failed_row(pending[0], error))  # the loop that crashed; go on
            pending = pending[1:]
    return {"key": task.get("key", ""), "rows": rows,
            "worker": f"{os.uname().nodename}:{os.getpid()}",
            "time": {"build": 0.0, "harness": harness_s, "io": io_s, "updates": update_ns * 1e-9}}


def read_trajectory(problem, path: Path):
    """A loop's samples (harness CSV) as a check.closed_loop.Trajectory."""
    from ..check.harness import Harness
    return Harness.parse_closed_loop(problem, Path(path))


def _line(loop: dict) -> str:
    from .spec import Loop
    return Loop(**loop).line()
