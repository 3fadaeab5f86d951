"""`nmpc-codegen campaign`: the tasks of a spec on Dask, results to Parquet.

Results of finished tasks are kept one file per task (DIR/tasks/KEY.parquet, KEY the task's
content hash), so an interrupted campaign restarts with the tasks that have no file; at the
end they are joined in loop order into DIR/results.parquet, which is therefore the same,
bit for bit, whatever the number of workers or the order they finished in. The time split
of every task goes to DIR/tasks/KEY.json (it differs between runs, so it is not a result)."""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import UsageError
from ..paths import harness_root, template_root
from .spec import Spec, Task, expand, load_spec
from .worker import bundle, run_task


def code_identity() -> str:
    """The version and the harness and template sources: a change to them changes results."""
    digest = hashlib.sha256(__version__.encode())
    for folder in (harness_root(), template_root()):
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.suffix in (".cpp", ".hpp", ".txt", ".j2"):
                digest.update(p.name.encode() + p.read_bytes())
    return digest.hexdigest()[:16]


@dataclass
class Plan:
    problem_file: Path
    spec: Spec
    bundle: dict
    tasks: list[Task]
    problem: object = None


def plan(problem_file: str | Path, spec_file: str | Path) -> Plan:
    from ..problem import load_problem
    problem = load_problem(problem_file)
    spec = load_spec(spec_file, problem)
    b = bundle(problem_file)
    return Plan(Path(problem_file), spec, b, expand(problem, spec, b["digest"] + code_identity()),
                problem)


def replay_command(p: Plan, out: Path, loop: int | str | None) -> str:
    """The command that replays `loop` alone (None: that runs the campaign)."""
    return (f"nmpc-codegen campaign {p.problem_file} {p.spec.path} -o {out}"
            + (f" --replay {loop}" if loop is not None else ""))


class _Progress:
    """Tasks done, loops per second and the ETA on stderr when it is a terminal."""

    def __init__(self, total_loops: int, done_loops: int):
        self.tty = sys.stderr.isatty()
        self.total, self.done, self.start_done = total_loops, done_loops, done_loops
        self.t0 = time.perf_counter()
        self.tasks = 0

    def __call__(self, loops: int, tasks_total: int) -> None:
        self.done += loops
        self.tasks += 1
        if not self.tty:
            return
        rate = (self.done - self.start_done) / max(time.perf_counter() - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        sys.stderr.write(f"\rcampaign: {self.tasks}/{tasks_total} tasks, "
                         f"{self.done}/{self.total} loops, {rate:.1f} loops/s, "
                         f"ETA {eta:.0f} s   ")
        if self.done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _client(scheduler: str | None, workers: int | None):
    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


def _write_part(out: Path, result: dict, columns: list[str] | None) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    names = list(dict.fromkeys(k for r in result["rows"] for k in r))  # failed rows lack some
    if columns is not None:
        names = [k for k in names if k in columns]
    rows = [{k: r.get(k) for k in names} for r in result["rows"]]
    key = result["key"]
    tmp = out / "tasks" / f"{key}.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(rows), tmp)
    (out / "tasks" / f"{key}.json").write_text(json.dumps(
        {k: result[k] for k in ("key", "worker", "time")}, indent=1) + "\n")
    tmp.rename(out / "tasks" / f"{key}.parquet")  # the task counts as done only now


def _columns(p: Plan) -> list[str] | None:
    """The columns kept: ids, axes, verdicts and the declared metrics (None: all)."""
    if p.spec.metrics is None:
        return None
    keep = ["loop", "tracked", "inputs_inside", "failed", "error"]
    keep += list(p.tasks[0].loop(p.tasks[0].first).axes) if p.tasks else []
    return keep + list(p.spec.metrics)


def run_campaign(problem_file, spec_file, out, scheduler: str | None = None,
                 workers: int | None = None, root: str | None = None,
                 retry_failed: bool = False, log=None) -> dict:
    """Run (or resume) a campaign; returns the summary record (also DIR/summary.json)."""
    import pyarrow.parquet as pq
    out = Path(out)
    p = plan(problem_file, spec_file)
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    columns = _columns(p)
    todo = []
    for t in p.tasks:
        part = out / "tasks" / f"{t.key}.parquet"
        if part.exists() and retry_failed and any(pq.read_table(part).column("failed")
                                                  .to_pylist()):
            part.unlink()
        if not part.exists():
            todo.append(t)
    say = log or (lambda text: None)
    total = sum(t.count for t in p.tasks)
    say(f"{len(p.tasks)} tasks ({total} closed loops), {len(p.tasks) - len(todo)} already "
        "done")
    t0 = time.perf_counter()
    task_errors = []
    if todo:
        from distributed import as_completed
        client, cluster = _client(scheduler, workers)
        try:
            shared = client.scatter(p.bundle, broadcast=True)
            futures = {client.submit(run_task, shared, t.payload(), root, key=f"loops-{t.key}",
                                     pure=False): t for t in todo}
            progress = _Progress(total, total - sum(t.count for t in todo))
            for future in as_completed(futures):
                task = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # the worker died, or the task could not build
                    reason = f"task failed: {type(exc).__name__}: {str(exc)[:300]}"
                    task_errors.append({"key": task.key, "error": reason})
                    from .worker import failed_row
                    result = {"key": task.key, "worker": "", "time": {},
                              "rows": [failed_row(vars(lp), reason) for lp in task.loops]}
                _write_part(out, result, columns)
                progress(task.count, len(p.tasks))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    elapsed = time.perf_counter() - t0
    from .summary import write_results
    return write_results(p, out, elapsed=elapsed, ran=len(todo), task_errors=task_errors,
                         command_of=lambda loop: replay_command(p, out, loop))


def find_loop(p: Plan, loop: int):
    for t in p.tasks:
        if t.first <= loop < t.first + t.count:
            return t, t.loop(loop)
    total = sum(t.count for t in p.tasks)
    raise UsageError(f"--replay {loop}: the campaign has loops 0 to {total - 1}")


def replay(problem_file, spec_file, out, loop: int, root: str | None = None) -> dict:
    """Run one loop of the campaign alone (here, not on Dask); its row, its trajectory
    (DIR/replay/LOOP.csv; `trajectory`) and whether the row is identical to the campaign's."""
    import pyarrow.parquet as pq
    out = Path(out)
    p = plan(problem_file, spec_file)
    task, lp = find_loop(p, loop)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "replay" / f"{loop}.csv"
    payload = {**task.payload(), "loops": [vars(lp)]}
    result = run_task(p.bundle, payload, root, trajectories=out / "replay")
    row = result["rows"][0]
    columns = _columns(p)
    if columns is not None:
        row = {k: v for k, v in row.items() if k in columns}
    stored = None
    results = out / "results.parquet"
    if results.exists():
        table = pq.read_table(results)
        match = [r for r in table.to_pylist() if r["loop"] == loop]
        stored = match[0] if match else None
    identical = None
    if stored is not None:
        identical = all(_same(stored.get(k), v) for k, v in row.items())
    from .worker import read_trajectory
    return {"row": row, "csv": csv, "identical": identical,
            "trajectory": read_trajectory(p.problem.replace(N=task.build["N"]), csv),
            "problem": p.problem.replace(N=task.build["N"])}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return a == b
