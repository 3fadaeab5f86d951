"""The campaign's outputs: DIR/results.parquet (one row per closed loop, in loop order),
DIR/summary.md (counts, quantiles per grid point, the worst loops and the failures, each
with the command that replays it alone), DIR/summary.json and the plots in DIR/img/."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..markdown import fmt, table


def _load_parts(p, out: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    parts = [pq.read_table(out / "tasks" / f"{t.key}.parquet") for t in p.tasks]
    joined = pa.concat_tables(parts, promote_options="default")
    return joined.sort_by("loop")


def _varied(rows, columns) -> list[str]:
    """The drawn axes that take more than one value."""
    cols = [c for c in columns if c.split(".")[0] in ("plant", "disturbance", "start", "noise")
            and "." in c or c in ("dropout", "spike")]
    return [c for c in cols if len({r.get(c) for r in rows}) > 1]


def _quantiles(values) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return "-"
    return " / ".join(fmt(q) for q in np.quantile(v, [0.5, 0.95, 1.0]))


def write_results(p, out: Path, elapsed: float, ran: int, task_errors: list,
                  command_of) -> dict:
    import pyarrow.parquet as pq
    results = _load_parts(p, out)
    pq.write_table(results, out / "results.parquet")
    rows = results.to_pylist()
    problem_name = p.problem_file.stem
    mse_cols = [c for c in results.column_names if c.startswith("mse.")]
    grid_cols = [a.column for a in p.spec.grid]
    times = [json.loads((out / "tasks" / f"{t.key}.json").read_text()).get("time", {})
             for t in p.tasks]
    split = {k: float(sum(t.get(k, 0.0) for t in times)) for k in
             ("build", "harness", "io", "updates")}
    failed = [r for r in rows if r["failed"]]
    record = {
        "problem": str(p.problem_file), "spec": str(p.spec.path), "loops": len(rows),
        "tasks": len(p.tasks), "tasks_run": ran, "elapsed_s": elapsed,
        "loops_per_s": (sum(t.count for t in p.tasks) / elapsed) if ran == len(p.tasks)
        and elapsed > 0 else None,
        "tracked": sum(bool(r["tracked"]) for r in rows),
        "inputs_inside": sum(bool(r["inputs_inside"]) for r in rows),
        "failed": len(failed), "task_errors": task_errors, "time_split_s": split,
    }
    (out / "summary.json").write_text(json.dumps(record, indent=1) + "\n")

    lines = [f"# Campaign: {problem_name}, {p.spec.path.name}", "",
             f"Produced by `{command_of(None)}`. Any row replays alone: "
             f"`{command_of('LOOP')}`.", "",
             f"{len(rows)} closed loops in {len(p.tasks)} tasks (the generated C by the "
             "harness, batch mode). Tracked: finite states and no DIVERGED, RECOVERED or "
             "NOT_INITIALIZED sample; inputs inside: strictly inside their bounds at every "
             "sample; failed: a crash, a timeout or a non-finite state.", "",
             *table(["tracked", "inputs inside", "failed"],
                    [[f"{record['tracked']}/{len(rows)}", f"{record['inputs_inside']}/{len(rows)}",
                      f"{len(failed)}/{len(rows)}"]]), ""]
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(r.get(c) for c in grid_cols), []).append(r)
    judged = set(p.problem.judged_outputs) if p.problem is not None else None

    def label(c):
        return c + (" (not judged)" if judged is not None and c[4:] not in judged else "")

    head = grid_cols + ["loops", "tracked", "inputs inside", "failed"] + \
        [f"{label(c)} median / p95 / max" for c in mse_cols]
    body = []
    for values, group in groups.items():
        body.append([*map(str, values), str(len(group)), str(sum(r["tracked"] for r in group)),
                     str(sum(r["inputs_inside"] for r in group)),
                     str(sum(r["failed"] for r in group)),
                     *[_quantiles(r.get(c) for r in group) for c in mse_cols]])
    lines += ["Per grid point:", "", *table(head, body), ""]
    if mse_cols:
        key = mse_cols[0]
        ranked = sorted((r for r in rows if not r["failed"]), key=lambda r: -(r.get(key) or 0))
        axis_cols = _varied(rows, results.column_names)
        lines += [f"Worst loops by {key}:", "", *table(
            ["loop", *map(label, mse_cols), "tracked", *axis_cols, "replay"],
            [[str(r["loop"]), *[fmt(r[c]) for c in mse_cols], str(r["tracked"]),
              *[fmt(r[c]) if isinstance(r[c], float) else str(r[c]) for c in axis_cols],
              f"`{command_of(r['loop'])}`"] for r in ranked[:5]]), ""]
    if failed:
        lines += ["Failed loops:", "", *table(
            ["loop", "error", "replay"],
            [[str(r["loop"]), r["error"].replace("|", "/").replace("\n", " "),
              f"`{command_of(r['loop'])}`"] for r in failed[:20]]), ""]
        if len(failed) > 20:
            lines += [f"... and {len(failed) - 20} more (results.parquet, column failed).", ""]
    plots = _plots(rows, mse_cols, results.column_names, out / "img")
    lines += [f"![{Path(x).stem}](img/{Path(x).name})" for x in plots] + [""]
    (out / "summary.md").write_text("\n".join(lines))
    record["summary"] = str(out / "summary.md")
    return record


def _plots(rows, mse_cols, columns, folder: Path) -> list[Path]:
    """Histograms of every tracking MSE (log scale) and the first MSE against every drawn
    numeric axis (where the worst loops are)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = [r for r in rows if not r["failed"]]
    if not mse_cols or not ok:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    fig, axes = plt.subplots(1, len(mse_cols), figsize=(4 * len(mse_cols), 3.2), squeeze=False)
    for ax, col in zip(axes[0], mse_cols):
        v = np.array([r[col] for r in ok], dtype=float)
        v = v[v > 0]
        if v.size:
            ax.hist(np.log10(v), bins=40, color="C0")
        ax.set_xlabel(f"log10 {col}")
        ax.set_ylabel("loops")
    fig.tight_layout()
    written.append(folder / "mse_histograms.png")
    fig.savefig(written[-1], dpi=90)
    plt.close(fig)
    axis_cols = _varied(ok, columns)
    if axis_cols:  # log10 values on linear axes, spacing by hand: tight_layout over many
        n = len(axis_cols)  # log-scaled panels costs seconds
        cols = min(n, 4)
        rows_ = (n + cols - 1) // cols
        fig, axes = plt.subplots(rows_, cols, figsize=(4 * cols, 2.6 * rows_), squeeze=False)
        y = np.log10(np.maximum(np.array([r[mse_cols[0]] for r in ok], dtype=float), 1e-300))
        for ax, col in zip(axes.ravel(), axis_cols):
            ax.scatter([r[col] for r in ok], y, s=2, rasterized=True)
            ax.set_xlabel(col)
            ax.set_ylabel(f"log10 {mse_cols[0]}")
        for ax in axes.ravel()[n:]:
            ax.set_visible(False)
        fig.subplots_adjust(left=0.06, right=0.98, top=0.98, bottom=0.06, hspace=0.55,
                            wspace=0.3)
        written.append(folder / "mse_against_axes.png")
        fig.savefig(written[-1], dpi=60)
        plt.close(fig)
    return written
