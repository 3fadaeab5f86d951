"""Measurements of the generated C: instructions per update (callgrind, repeatable on a noisy
machine), wall time per update (median, p99, paired with a baseline from the same run), the
floor set by the residual evaluations, scaling in N, and the peers.

Wall times vary from run to run on shared machines; every wall figure is therefore also given
as a ratio to a baseline measured in the same run: the wall time of one residual evaluation
F(U, x, t) of the same build."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..check.closed_loop import RunSettings
from ..check.harness import Harness
from ..errors import BuildError
from ..markdown import table


def valgrind_available() -> bool:
    return shutil.which("valgrind") is not None


def _pinned():
    """preexec_fn pinning the child to the last allowed core (when the OS supports it)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))

    def pin():
        os.sched_setaffinity(0, {cores[-1]})
    return pin


@dataclass
class Profile:
    """callgrind inclusive instructions per update, by function (the update itself first).
    (callgrind's call counts include calls outside the collected function, so calls per
    update are taken from the generated code's fixed iteration counts instead.)"""

    per_update: float
    functions: dict[str, float] = field(default_factory=dict)   # inclusive, per update


def callgrind_total(out: Path) -> int:
    """The instructions callgrind collected (its output file's totals line)."""
    m = re.search(r"^(?:totals|summary):\s+(\d+)", Path(out).read_text(), re.M)
    if not m:
        raise BuildError("callgrind: no totals in its output")
    return int(m.group(1))


def callgrind_profile(harness: Harness, settings: RunSettings, work: Path,
                      function: str = "update", split: bool = False) -> Profile:
    """valgrind --tool=callgrind --toggle-collect=<prefix>_<function> over one closed loop
    (split: through the split update, whose calls are <prefix>_prepare and _feedback)."""
    if not valgrind_available():
        raise BuildError("valgrind not found (apt install valgrind): needed for instruction "
                         "counts")
    prefix = harness.generated.problem.name
    work.mkdir(parents=True, exist_ok=True)
    out = work / "callgrind.out"
    cfg = work / "callgrind.cfg"
    harness._write_config({"mode": "timing", **harness._settings(settings, None, None),
                           "repeat": 1, "split": int(split),
                           "output": work / "callgrind_times.txt"}, cfg)
    proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                           f"--toggle-collect={prefix}_{function}", *harness.command(cfg)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"callgrind run failed: {proc.stderr.strip()[-500:]}")
    updates = settings.steps(harness.generated.problem.sample_time)
    profile = Profile(callgrind_total(out) / updates)
    annotate = shutil.which("callgrind_annotate")
    if annotate:
        listing = subprocess.run([annotate, "--inclusive=yes", "--threshold=100", str(out)],
                                 capture_output=True, text=True).stdout
        for line in listing.splitlines():
            # a C symbol followed by its object ([...]) or the end: C++ harness frames
            # ("void (anonymous namespace)::run_loop<...>") are not the update's functions
            hit = re.match(r"^\s*([\d,]+)\s+\([^)]*\)\s+(?:\S*:)?([A-Za-z_][\w.]*)(?:\s+\[|\s*$)",
                           line)
            if hit:
                name = hit.group(2).split(".")[0]
                cost = int(hit.group(1).replace(",", "")) / updates
                profile.functions[name] = max(profile.functions.get(name, 0.0), cost)
    return profile


def instructions_per_update(harness: Harness, settings: RunSettings, work: Path) -> float:
    return callgrind_profile(harness, settings, work).per_update


def _pinned_run(harness: Harness, settings: RunSettings, work: Path, mode: str,
                what: str, **keys) -> np.ndarray:
    """One harness run in `mode` pinned to one core; the numbers it wrote, one per line."""
    work.mkdir(parents=True, exist_ok=True)
    out = work / f"{mode}.txt"
    cfg = work / f"{mode}.cfg"
    harness._write_config({"mode": mode, **harness._settings(settings, None, None), **keys,
                           "output": out}, cfg)
    proc = subprocess.run(harness.command(cfg), capture_output=True, text=True,
                          preexec_fn=_pinned())
    if proc.returncode != 0:
        raise BuildError(f"{what} failed: {proc.stderr.strip()}")
    return np.loadtxt(out, ndmin=1)


def wall_times_us(harness: Harness, settings: RunSettings, work: Path, repeat: int,
                  split: bool = False) -> np.ndarray:
    """Wall time of every update (us) over `repeat` closed loops, pinned to one core; split:
    of every feedback of the split update (the latency from measurement to input)."""
    return _pinned_run(harness, settings, work, "timing", "timing run", repeat=repeat,
                       split=int(split)) / 1e3


def residual_time_us(harness: Harness, settings: RunSettings, work: Path,
                     calls: int = 20000) -> float:
    """Median wall time (us) of one residual evaluation F(U, x, t) of this build, over the
    points of a closed loop: the baseline of the wall figures measured in the same run."""
    ns = _pinned_run(harness, settings, work, "residual_timing", "residual timing",
                     calls=calls)
    return float(np.median(ns)) / 1e3


def fit_exponent(n: list[float], y: list[float]) -> float:
    """The exponent p of y ~ c n^p (least squares in log-log)."""
    if len(n) < 2:
        return math.nan
    return float(np.polyfit(np.log(n), np.log(y), 1)[0])


def configurations(family, presets: list[str] | None = None,
                   controllers: list[str] | None = None) -> list[tuple[str, str, str | None, dict]]:
    """(label, solver, preset, option overrides) of each build to measure: every controller
    the family offers (or those given), else every preset (or those given), default first."""
    if family.controllers:
        chosen = controllers or list(family.controllers)
        return [(f"{family.name}/{c}", family.name, p, {"controller": c})
                for p in (presets or [None]) for c in chosen]
    chosen = presets or [family.default_preset] + [p for p in family.presets
                                                    if p != family.default_preset]
    out = [(f"{family.name}/{p}", family.name, p, {}) for p in chosen]
    if family.split_option and family.default_preset in chosen:  # its split update's feedback
        out.append((f"{family.name}/{family.default_preset} split: feedback", family.name,
                    family.default_preset, {family.split_option: True}))
    return out


def run(problem, configs: list[tuple[str, str, str | None, dict]], horizons: list[int],
        scenario: str | None, root: Path, min_updates: int = 1000,
        duration: float | None = None, profile_horizon: int | None = None,
        progress=None, single_precision: bool = False) -> dict:
    """Wall time, instructions, floor and workspace of every (configuration, N)."""
    from ..check.harness import build_harness
    from ..check.verify import generated_for
    results, profile = [], None
    total, done = len(configs) * len(horizons), 0
    profile_horizon = profile_horizon or (10 if 10 in horizons else horizons[len(horizons) // 2])
    for label, solver, preset, overrides in configs:
        for N in horizons:
            gen = generated_for(problem.replace(N=N), scenario, preset, root, solver,
                                single_precision=single_precision, **overrides)
            pr = gen.problem
            harness = build_harness(gen, root)
            settings = RunSettings.from_scenario(pr, gen.scenario, duration)
            steps = settings.steps(pr.sample_time)
            work = root / "bench" / f"{gen.path.name}-N{N}"
            split = bool(gen.family.split_option and overrides.get(gen.family.split_option))
            us = wall_times_us(harness, settings, work, max(1, math.ceil(min_updates / steps)),
                               split)
            base = residual_time_us(harness, settings, work)
            # the floor: the model function that dominates an update, times its evaluations
            floor = gen.family.floor_function(pr, gen.options)
            floor_fn, evals = floor if floor else (None, gen.family.evaluations_per_update(
                gen.options))
            if split:  # the feedback evaluates no model function
                floor_fn, evals = None, 0
            row = {"solver": label, "preset": gen.preset, "N": N, "split": split,
                   "scenario": gen.scenario.name, "updates": int(us.size),
                   "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                   "min_us": float(us.min()), "max_us": float(us.max()), "residual_us": base,
                   "median_over_residual": float(np.median(us)) / base,
                   "residual_evals_per_update": evals,
                   "workspace_bytes": harness.info()["workspace_bytes"],
                   "instructions_per_update": None}
            if valgrind_available():
                prof = callgrind_profile(harness, settings, work / "callgrind",
                                         "feedback" if split else "update", split)
                row["instructions_per_update"] = prof.per_update
                if split:  # what the preparation before each feedback costs
                    row["prepare_instructions"] = callgrind_profile(
                        harness, settings, work / "callgrind_prepare", "prepare",
                        True).per_update
                if floor_fn is not None:
                    per_f = prof.functions.get(floor_fn, math.nan) / evals
                    floor = per_f * evals
                    row.update({"instructions_per_residual": per_f,
                                "floor_instructions": floor,
                                "overhead_above_floor": prof.per_update / floor - 1.0})
                if N == profile_horizon and label == configs[0][0]:
                    profile = {"solver": row["solver"], "N": N, "per_update": prof.per_update,
                               "functions": dict(sorted(prof.functions.items(),
                                                        key=lambda kv: -kv[1]))}
            results.append(row)
            done += 1
            if progress:
                progress(done, total)
    scaling = {}
    for label, *_ in configs:
        rows = [r for r in results if r["solver"] == label]
        if len(rows) >= 2:
            ns = [r["N"] for r in rows]
            scaling[label] = {"time_exponent": fit_exponent(ns, [r["median_us"] for r in rows])}
            if all(r["instructions_per_update"] for r in rows):
                scaling[label]["instructions_exponent"] = fit_exponent(
                    ns, [r["instructions_per_update"] for r in rows])
    return {"results": results, "scaling": scaling, "profile": profile}


DISSERTATION = [  # Tables 6.1 and 6.4, MATLAB on an i7-3520M: average seconds per update
    ("mC/GMRES, circle (Table 6.1)", {5: 3.8e-3, 10: 5.8e-3, 20: 9.8e-3}),
    ("mC/GMRES, sine (Table 6.2)", {5: 3.3e-3, 10: 5.5e-3, 20: 9.7e-3}),
    ("mC/GMRES, eight (Table 6.3)", {5: 4.0e-3, 10: 6.4e-3, 20: 1.0e-2}),
    ("Trust-region dogleg, circle (Table 6.1)", {5: 2.74e-2, 10: 5.64e-2, 20: 2.168e-1}),
    ("SQP fmincon, circle (Table 6.1)", {5: 1.741e-1, 10: 5.881e-1, 20: 2.0969}),
    ("centralized NMPC, sine (Table 6.4)", {3: 1.397e-1, 5: 3.641e-1, 10: 1.3172}),
]


def markdown(report: dict, command: str, machine: str, version: str) -> str:
    def f(v, fmt="{:,.0f}"):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)

    lines = ["# Benchmarks", "", f"Produced by `{command}` (nmpc-codegen {version}).", "",
             f"Machine: {machine}. The harness and the generated C are compiled with gcc -O2 "
             "-ffp-contract=off (the same flags as the C vs Python checks); the timing runs are "
             "pinned to one core. Wall times vary from run to run on shared machines: compare "
             "them through the ratios to the baseline measured in the same run (the wall time of "
             "one residual evaluation of the same build). Instructions (valgrind "
             "--tool=callgrind, collected inside `<prefix>_update` over a whole closed loop) "
             "are repeatable.", "", "## Per update", ""]
    lines += table(
        ["solver", "N", "updates", "median us", "p99 us", "residual us", "median / residual",
         "residual evals", "instructions / update", "instructions / residual", "floor",
         "overhead above floor", "workspace bytes"],
        [[f"`{r['solver']}`", r["N"], r["updates"], f(r["median_us"], "{:.2f}"),
          f(r["p99_us"], "{:.2f}"), f(r["residual_us"], "{:.3f}"),
          f(r["median_over_residual"], "{:.1f}"), f(r["residual_evals_per_update"], "{}"),
          f(r["instructions_per_update"]), f(r.get("instructions_per_residual")),
          f(r.get("floor_instructions")), f(r.get("overhead_above_floor"), "{:.0%}"),
          f(r["workspace_bytes"])] for r in report["results"]])
    lines += ["", "Floor: instructions of one evaluation of the model function an update is "
              "made of (inclusive) times its evaluations per update. Overhead: the rest of the "
              "update (linear algebra, bound terms, reference, safeguard) relative to the floor. "
              "A family whose updates have no single dominant function shows '-'.", ""]
    split = [r for r in report["results"] if r.get("prepare_instructions")]
    if split:
        lines += ["A `split: feedback` row times and counts the feedback of the split update "
                  "alone (`<prefix>_feedback`: the prepared input corrected by the first-stage "
                  "gain, the latency from measurement to input); its preparation "
                  "(`<prefix>_prepare`, before the measurement: the state prediction and the "
                  "whole update) costs " + ", ".join(
                      f"{r['prepare_instructions']:,.0f} instructions at N = {r['N']}"
                      for r in split) + ".", ""]
    if report["scaling"]:
        lines += ["## Scaling in N", ""]
        lines += table(["solver", "exponent of time", "exponent of instructions"],
                       [[f"`{label}`", f"{sc['time_exponent']:.2f}",
                         f(sc.get("instructions_exponent"), "{:.2f}")]
                        for label, sc in report["scaling"].items()])
        lines += ["", "Fitted in log-log over the horizons above: fixed iteration counts give "
                  "cost linear in N (exponent 1) when the work is stage-wise.", ""]
    prof = report.get("profile")
    if prof:
        shown = [(n, c) for n, c in prof["functions"].items()
                 if n not in ("PROGRAM", "main", "below", "__libc_start_main")
                 and not n.startswith("0x")]
        lines += [f"## Where the instructions of one update go (`{prof['solver']}`, N = "
                  f"{prof['N']})", ""]
        lines += table(["function", "instructions per update (inclusive)", "share"],
                       [[f"`{name}`", f"{cost:,.0f}", f"{cost / prof['per_update']:.0%}"]
                        for name, cost in shown[:14]]) + [""]
    if report.get("peers"):
        labels = list(report["peers"][0]["mse"])
        lines += ["## Peers on the same OCP (same problem, scenario, horizon)", ""]
        lines += table(["solver", "what", "median ms / solve", "p99 ms", "max ms", "failures"]
                       + [f"MSE {k}" for k in labels],
                       [[p["peer"], p["what"], f"{p['median_ms']:.4g}", f"{p['p99_ms']:.4g}",
                         f"{p['max_ms']:.4g}", p["failures"],
                         *[f"{v:.3g}" for v in p["mse"].values()]] for p in report["peers"]])
        lines.append("")
    if report.get("acados"):
        lines += acados_markdown(report["acados"], report["acados_baseline"])
    lines += ["## The dissertation's figures (MATLAB, Intel i7-3520M: other hardware, for "
              "reference only)", ""]
    lines += table(["method", "N = 3", "N = 5", "N = 10", "N = 20"],
                   [[name, *[f"{t[n] * 1e3:.1f} ms" if n in t else "-" for n in (3, 5, 10, 20)]]
                    for name, t in DISSERTATION])
    return "\n".join(lines + [""])


def acados_markdown(rows: list[dict], ours: dict) -> list[str]:
    """The acados table of `bench --peers` and the ratios of our default to its fastest."""
    from .acados_peer import ACADOS_PACKAGE, INIT_ITERATIONS
    labels = list(ours["mse"])
    lines = [f"## acados SQP-RTI on the same OCP (N = {ours['N']}, same run)", "",
             f"acados from `{ACADOS_PACKAGE}` in an environment of its own (it bundles its "
             "casadi). The same discretized OCP: the problem's Euler step as acados' discrete "
             "dynamics, the same stage and terminal costs (rebuilt in acados' casadi from tapes "
             "of ours; the linear least-squares form from their constant Hessian), hard input "
             "bounds, the measured state by the bounds of stage 0. A C driver runs the closed "
             "loop as our harness does (the same RK4 plant); every update shifts the iterate by "
             "one stage, runs the preparation phase (rti_phase 1), sets the measured state and "
             "runs the feedback phase (rti_phase 2). Times are acados' own timers (time_tot of "
             f"each phase; wall: clock_gettime around the feedback call). First sample: "
             f"{INIT_ITERATIONS} SQP-RTI iterations.", ""]
    lines += table(["configuration", "updates", "feedback median us", "feedback p99 us",
                    "preparation median us", "preparation p99 us", "total median us",
                    "feedback wall median us", "failures", "inputs in bounds"]
                   + [f"MSE {k}" for k in labels],
                   [[r["peer"], r["updates"], f"{r['feedback_median_us']:.1f}",
                     f"{r['feedback_p99_us']:.1f}", f"{r['preparation_median_us']:.1f}",
                     f"{r['preparation_p99_us']:.1f}", f"{r['total_median_us']:.1f}",
                     f"{r['feedback_wall_median_us']:.2f}", r["failures"],
                     "yes" if r["inputs_inside_bounds"] else "no",
                     *[f"{r['mse'][k]:.3g}" for k in labels]] for r in rows])
    fast = min(rows, key=lambda r: r["feedback_median_us"])
    ratio = fast["feedback_median_us"] / ours["median_us"]
    mse = {k: ours["mse"][k] / fast["mse"][k] if fast["mse"][k] > 0 else math.nan
           for k in labels}
    lines += ["", f"Ours ({ours['solver']}, timed right before and after the acados runs, "
              f"{ours['updates']} updates): the whole update {ours['median_us']:.2f} us "
              f"median, {ours['p99_us']:.2f} us p99. acados' fastest feedback phase "
              f"({fast['peer']}): {fast['feedback_median_us']:.1f} us median, so our update "
              f"is **{ratio:.1f}x** faster than its feedback phase alone "
              f"({fast['total_median_us'] / ours['median_us']:.1f}x than its preparation plus "
              "feedback). MSE ours / acados': "
              + ", ".join(f"{k} {v:.3f}" for k, v in mse.items()) + ".", ""]
    split = ours.get("split")
    if split:
        ratio = fast["feedback_median_us"] / split["feedback_median_us"]
        mse = {k: split["mse"][k] / fast["mse"][k] if fast["mse"][k] > 0 else math.nan
               for k in labels}
        lines += [f"Ours split (the same build with `split_update`, prepare before the "
                  "measurement and feedback after it, as acados' two phases; same window): "
                  f"the feedback {split['feedback_median_us']:.3f} us median, "
                  f"{split['feedback_p99_us']:.3f} us p99, **{ratio:.0f}x** less latency than "
                  "acados' fastest feedback phase; its preparation is the whole update above. "
                  "MSE ours split / acados': "
                  + ", ".join(f"{k} {v:.3f}" for k, v in mse.items()) + ".", ""]
    return lines
