"""Command-line interface: nmpc-codegen build | simulate | verify | bench | report.

Argument parsing and dispatch only: every command asks the solver registry and the family
(presets, controllers, reports, whether an oracle applies); no command tests a family's name.
Every option a command accepts is honoured by it, or refused with a message when it does not
apply to the case at hand."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import textwrap
from pathlib import Path

import numpy as np

from . import __version__
from .errors import NmpcError, UsageError

PLOT_FORMATS = ("png", "pdf", "svg")


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show defaults that say something (not None / False)."""

    def _get_help_string(self, action):
        if action.default in (None, False, [], argparse.SUPPRESS):
            return action.help
        return super()._get_help_string(action)

    def _split_lines(self, text, width):  # names like gauss-newton-chord stay whole
        return textwrap.wrap(self._whitespace_matcher.sub(" ", text).strip(), width,
                             break_on_hyphens=False)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        # no abbreviations: --preset must not silently mean --presets, --horizon --horizons
        super().__init__(*args, allow_abbrev=False, **kwargs)

    def error(self, message):  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _x0(text: str):
    if text == "reference":
        return "reference"
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers or 'reference', got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"values must be finite, got {text!r}")
    return values


def _assignment(text: str):
    name, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{text!r}: the value must be finite")
    return name.strip(), number


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return value


def _families() -> list:
    from . import solvers
    return solvers.families()


def _presets_help() -> str:
    from . import solvers
    return "; ".join(f"{f.name}: {', '.join(f.presets)} (default {f.default_preset})"
                     for f in solvers.families())


def _solver_args(p: argparse.ArgumentParser, controllers: bool = True) -> None:
    from . import solvers
    p.add_argument("--solver", choices=[f.name for f in solvers.families()], default=None,
                   help="solver family (default: the one that fits the problem: "
                        + "; ".join(f"{f.name}: {f.summary}" for f in solvers.families()) + ")")
    p.add_argument("--preset", default=None,
                   help="solver settings preset (default: the solver's default; "
                        + _presets_help() + ")")
    if controllers:
        p.add_argument("--controller", choices=solvers.all_controllers() + [LEXICOGRAPHIC],
                       default=None,
                       help="controller of a family that offers several (" + "; ".join(
                           f"{f.name}: {', '.join(f.controllers)}, default {f.controllers[0]}"
                           for f in solvers.families() if f.controllers) + "); "
                           f"{LEXICOGRAPHIC} (build, verify): the problem file's `lexicographic "
                           "= Lexicographic(...)`, LO-MOMPC by two generated solvers")
    p.add_argument("--settings", default=None, metavar="FILE.json",
                   help="solver settings file (written by `nmpc-codegen tune -o`); --solver "
                        "and --preset given here take precedence (default: the problem "
                        "file's, if it names one, else the solver's defaults)")
    p.add_argument("--float", action="store_true",
                   help="single precision: float type, float math and literals throughout")


def _problem_args(p: argparse.ArgumentParser, horizon: bool = True) -> None:
    p.add_argument("problem", metavar="PROBLEM.py", help="problem description file")
    if horizon:
        p.add_argument("--horizon", type=_positive_int, default=None, metavar="N",
                       help="prediction horizon N (default: the problem's)")
    p.add_argument("--reference-mode", choices=["compiled", "runtime"], default=None,
                   help="reference compiled into the C, or supplied at run time "
                        "(default: the problem's)")
    p.add_argument("--build-dir", default=None, metavar="DIR",
                   help="cache of compiled harnesses (default: $NMPC_CODEGEN_BUILD_DIR or "
                        "~/.cache/nmpc-codegen)")


def _run_args(p: argparse.ArgumentParser, scenario_help: str) -> None:
    p.add_argument("--scenario", default=None, help=scenario_help)
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="closed-loop duration in seconds (default: the scenario's)")
    p.add_argument("--x0", type=_x0, default=None, metavar="V,V,...",
                   help="initial state, or 'reference' for x_d(0) (default: the scenario's)")
    p.add_argument("--plant-param", type=_assignment, action="append", default=[],
                   metavar="NAME=V", help="plant parameter differing from the model (repeatable)")
    p.add_argument("--disturbance", type=_assignment, action="append", default=[],
                   metavar="NAME=V", help="constant plant disturbance (repeatable)")


# The options of `report` that only some kinds use (each kind declares its own).
REPORT_OPTIONS = ("solver", "preset", "controller", "float", "also", "variants", "offsets",
                  "scales", "disturbance", "noise", "bounds", "no_timing", "perturbations",
                  "seed")
_SUBPARSERS: dict[str, argparse.ArgumentParser] = {}


def _report_kinds() -> dict:
    """kind -> (function, description, options it uses): the generic reports and those the
    families declare."""
    import importlib

    from . import solvers
    from .studies.reports import REPORTS
    kinds = dict(REPORTS)
    for fam in solvers.families():
        for name, (path, description, options) in fam.reports.items():
            module, function = path.split(":")
            kinds[name] = (lambda m=module, f=function: getattr(importlib.import_module(m), f),
                           f"({fam.name}) {description}", (*options, "solver", "preset",
                                                          "controller"))
    return kinds


def parser() -> argparse.ArgumentParser:
    top = _Parser(prog="nmpc-codegen", description=__doc__.splitlines()[0],
                  formatter_class=_Formatter)
    top.add_argument("--version", action="version", version=f"nmpc-codegen {__version__}")
    sub = top.add_subparsers(dest="command", required=True, parser_class=_Parser)
    fmt = _Formatter

    b = sub.add_parser("build", help="generate the C solver folder and compile it",
                       formatter_class=fmt)
    _problem_args(b)
    _solver_args(b)
    b.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="output folder (default: ./<problem name>)")
    b.add_argument("--force", action="store_true",
                   help="write into a folder that holds files nmpc-codegen did not generate")
    b.add_argument("--run", action="store_true",
                   help="also run the scenario in closed loop with the C solver, print the "
                        "metrics and write a plot")
    b.add_argument("--plot", default=None, metavar="FILE.png",
                   help="plot path for --run (default: <DIR>-<scenario>.png)")
    _run_args(b, "scenario: the compiled reference, and the run of --run (default: the first)")

    s = sub.add_parser("simulate", help="closed loop with the Python reference or the C solver",
                       formatter_class=fmt)
    _problem_args(s)
    _solver_args(s)
    _run_args(s, "scenario to run (default: the problem's first)")
    s.add_argument("--backend", choices=["python", "c", "ipopt"], default="python",
                   help="which controls the plant: the Python reference, the generated C, or "
                        "the exact-NMPC oracle (IPOPT on the same OCP at every sample)")
    s.add_argument("--bounds", choices=["barrier", "hard"], default="barrier",
                   help="input bounds in the ipopt backend: the solver's barrier, or hard")
    s.add_argument("--csv", default=None, metavar="FILE", help="write the run as CSV")
    s.add_argument("--plot", default=None, metavar="FILE.png", help="write a plot")
    s.add_argument("--json", action="store_true", help="print one JSON object")

    v = sub.add_parser("verify", help="C harness against the Python reference (closed loop "
                       "and step-by-step replay); with --float, the float C against the double C",
                       formatter_class=fmt)
    _problem_args(v)
    _solver_args(v)
    _run_args(v, "scenario to verify (default: the problem's first)")
    v.add_argument("--tolerance", type=_positive_float, default=1e-8,
                   help="largest relative deviation accepted")
    v.add_argument("--oracle", action="store_true",
                   help="also run the exact-NMPC oracle (IPOPT on the same OCP) and report its "
                        "MSE and the suboptimality of the C run against it")
    v.add_argument("--bounds", choices=["barrier", "hard"], default="barrier",
                   help="input bounds of the oracle: the solver's barrier, or hard")
    v.add_argument("--split", action="store_true",
                   help="both closed loops through the split update (prepare before the "
                        "measurement, feedback after it: the build gets the solver option "
                        "split_update); no step-by-step replay")
    v.add_argument("--plot", default=None, metavar="FILE.png",
                   help="write a plot overlaying the C, Python (and oracle) runs")
    v.add_argument("--json", action="store_true", help="print one JSON object")

    bn = sub.add_parser("bench", help="time, instructions, floor and scaling of the generated "
                        "solvers, and the peers on the same OCP", formatter_class=fmt)
    _problem_args(bn, horizon=False)
    bn.add_argument("--solver", default=None, help="solver family (default: the one that "
                    "fits the problem)")
    bn.add_argument("--float", action="store_true", help="measure the float builds")
    bn.add_argument("--scenario", default=None, help="scenario of the closed loops (default: "
                    "the problem's first)")
    bn.add_argument("--horizons", default="5,10,20,40,80", metavar="N,N", help="horizons")
    bn.add_argument("--presets", default=None, metavar="A,B",
                    help="presets to measure (default: every preset of the solver, its "
                         "default first; " + _presets_help() + ")")
    bn.add_argument("--controllers", default=None, metavar="A,B",
                    help="controllers to measure, for a solver that offers several (default: "
                         "all of them)")
    bn.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                    help="closed-loop duration (default: the scenario's)")
    bn.add_argument("--min-updates", type=_positive_int, default=1000, metavar="K",
                    help="timed updates per solver and horizon at least (closed loops repeated)")
    bn.add_argument("--peers", action="store_true",
                    help="also run CasADi+IPOPT, CasADi sqpmethod and the Optimization Engine "
                         "(PANOC; needs opengen and cargo) and acados SQP-RTI in its own cached "
                         "environment, at N = --peer-horizon")
    bn.add_argument("--peer-horizon", type=_positive_int, default=10, metavar="N")
    bn.add_argument("--json", action="store_true", help="print one JSON object")
    bn.add_argument("-o", "--output", default=None, metavar="FILE.md",
                    help="write the Markdown report here")

    r = sub.add_parser("report", help="tables over sets of cases, as Markdown (docs/)",
                       formatter_class=fmt)
    kinds = _report_kinds()
    r.add_argument("kind", choices=list(kinds),
                   help="; ".join(f"{k}: {d}" for k, (_, d, _) in kinds.items()))
    _problem_args(r, horizon=False)
    _solver_args(r)
    r.add_argument("--also", action="append", default=[], metavar="PROBLEM.py",
                   help="firmware: more problems for the float against double table")
    r.add_argument("--variants", default=None, metavar="A,B",
                   help="variants: the variants to compare (default: all of the solver's)")
    r.add_argument("--offsets", default=None, metavar="V,..;V,..",
                   help="variants, firmware: also start from x_d(0) + each offset "
                        "(';'-separated)")
    r.add_argument("--scales", default="0.7,1.3", metavar="S,S",
                   help="robustness: factors applied to every plant parameter")
    r.add_argument("--disturbance", type=_assignment, action="append", default=[],
                   metavar="NAME=V", help="robustness: constant plant disturbance with the "
                                          "scaled plant (repeatable)")
    r.add_argument("--noise", default=None, metavar="STD[,STD..]",
                   help="robustness: measurement noise std (one value, or one per state)")
    r.add_argument("--bounds", choices=["barrier", "hard"], default="barrier",
                   help="oracle: input bounds of the oracle")
    r.add_argument("--no-timing", action="store_true",
                   help="dmpc: leave out the time-per-update table")
    r.add_argument("--perturbations", type=_positive_int, default=4, metavar="K",
                   help="vehicles: perturbed starts per scenario")
    r.add_argument("--seed", type=int, default=0, help="vehicles: seed of the perturbed starts")
    r.add_argument("--scenarios", default=None, metavar="A,B",
                   help="scenarios (default: all of the problem's)")
    r.add_argument("--horizons", default="5,10,20", metavar="N,N", help="horizons")
    r.add_argument("-o", "--output", default=None, metavar="FILE.md",
                   help="write the table here (default: print it)")
    t = sub.add_parser("tune", help="search the solver settings against the oracle: the "
                       "cheapest that track every scenario from its start and perturbed starts",
                       formatter_class=fmt)
    _problem_args(t)
    t.add_argument("--solver", choices=[f.name for f in _families()], default=None,
                   help="solver family (default: the one that fits the problem)")
    t.add_argument("--scenarios", default=None, metavar="A,B",
                   help="scenarios (default: all of the problem's)")
    t.add_argument("--perturbations", type=_positive_int, default=4, metavar="K",
                   help="perturbed starts per scenario (x0 + the states' scales times uniform "
                        "draws in [-1, 1])")
    t.add_argument("--seed", type=int, default=0, help="seed of the perturbed starts")
    t.add_argument("-o", "--output", default=None, metavar="FILE.json",
                   help="write the chosen settings here (for build --settings FILE)")
    t.add_argument("--table", default=None, metavar="FILE.md",
                   help="also write the table it decided from")
    c = sub.add_parser("campaign", help="many C closed loops declared by SPEC.toml (plant, "
                       "disturbances, noise, faults, starts, grid) on Dask; results as Parquet",
                       formatter_class=fmt)
    c.add_argument("problem", metavar="PROBLEM.py", help="problem description file")
    c.add_argument("spec", metavar="SPEC.toml", help="the campaign (docs/campaigns.md)")
    c.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="results folder (results.parquet, summary.md, img/, tasks/); a "
                        "campaign started there before resumes")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (tcp://host:8786); default: a "
                        "LocalCluster on this machine")
    c.add_argument("--workers", type=_positive_int, default=None, metavar="K",
                   help="worker processes of the LocalCluster (default: one per core)")
    c.add_argument("--replay", type=int, default=None, metavar="LOOP",
                   help="run loop LOOP alone here: its row, trajectory CSV and plot")
    c.add_argument("--retry-failed", action="store_true",
                   help="run the tasks that recorded a failed loop again")
    c.add_argument("--build-dir", default=None, metavar="DIR",
                   help="the workers' cache of generated folders and harnesses (default: "
                        "$NMPC_CODEGEN_BUILD_DIR or ~/.cache/nmpc-codegen on each worker)")
    pl = sub.add_parser("plan", help="the path planner (dissertation ch. 3) along a corridor: "
                        "generated C against its Python reference and IPOPT",
                        formatter_class=fmt)
    pl.add_argument("problem", metavar="PROBLEM.py",
                    help="description file defining `planner = Planner(...)`")
    pl.add_argument("--corridor", default=None, help="corridor (default: the first declared)")
    pl.add_argument("-o", "--output", default=None, metavar="DIR",
                    help="write the generated planner folder here")
    pl.add_argument("--build-dir", default=None, metavar="DIR",
                    help="build cache (default: $NMPC_CODEGEN_BUILD_DIR or ~/.cache/nmpc-codegen)")
    pl.add_argument("--plot", default=None, metavar="FILE.png",
                    help="corridor, planned segments and the executed path")
    pl.add_argument("--json", action="store_true", help="print the metrics as JSON")
    pl.add_argument("--track", action="store_true",
                    help="also track the planned path: the problem file's `problem` (a "
                         "scenario named as the corridor) in the C harness, planner in the loop")
    pl.add_argument("--track-plot", default=None, metavar="FILE.png",
                    help="with --track: corridor, path and vehicle, forces, thrusts")
    _SUBPARSERS.update({"build": b, "simulate": s, "verify": v, "bench": bn, "report": r,
                        "tune": t, "campaign": c, "plan": pl})
    return top


# ---- checks of what the user asked, before any work -------------------------------------------
def _output_file(path: str | None, option: str, formats: tuple[str, ...] | None = None):
    """A file the command will write: refused now (not after the work) if it cannot be."""
    if path is None:
        return None
    if not str(path).strip():
        raise UsageError(f"{option}: empty path")
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file name")
    if formats is not None and p.suffix.lstrip(".").lower() not in formats:
        raise UsageError(f"{option} {path}: unknown format {p.suffix or '(none)'}; use "
                         + ", ".join(f".{f}" for f in formats))
    for parent in [p.parent, *p.parent.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{option} {path}: {parent} is not a folder")
            break
    return p


def _load(args):
    from .problem import load_problem
    problem = load_problem(args.problem)
    changes = {}
    if getattr(args, "horizon", None) is not None:
        changes["N"] = args.horizon
    if args.reference_mode is not None:
        changes["reference_mode"] = args.reference_mode
    problem = problem.replace(**changes) if changes else problem
    if getattr(args, "settings", None) is not None:
        from .solvers.settings import load_settings
        load_settings(args.settings)  # refused now if it is not a settings file
        problem = problem.replace()
        problem.use_settings(args.settings)
    return problem


def _family(args, problem):
    from . import solvers
    return solvers.family_for(problem, getattr(args, "solver", None),
                              getattr(args, "controller", None))


def _root(args) -> Path:
    from .check.verify import cache_dir
    return Path(args.build_dir) if args.build_dir else cache_dir()


def _settings(problem, args):
    from .check.closed_loop import RunSettings
    return RunSettings.from_scenario(problem, problem.scenario(args.scenario), args.duration,
                                     args.x0, plant_overrides=dict(args.plant_param),
                                     disturbance=dict(args.disturbance))


def _oracle_allowed(family, what: str) -> None:
    if family.closed_loop_oracle is not None:
        raise UsageError(f"{what}: {family.closed_loop_oracle}")


def note(text: str) -> None:
    """A line about a long step on stderr when it is a terminal; silent otherwise."""
    if sys.stderr.isatty():
        print(f"... {text}", file=sys.stderr, flush=True)


class Progress:
    """A progress line on stderr when it is a terminal; silent otherwise."""

    def __init__(self, label: str):
        self.label = label
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.tty:
            return
        pct = 100 * done // max(total, 1)
        if pct != self.last:
            self.last = pct
            sys.stderr.write(f"\r{self.label}: {pct:3d}%")
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()


def _print_metrics(summary: dict, label: str) -> None:
    mse = ", ".join(f"{k} {v:.4g}" for k, v in summary["mse"].items()) or "none declared"
    umax = ", ".join(f"{k} {v:.4g}" for k, v in summary["max_abs_input"].items())
    if not summary.get("initialized", True):
        state = "NO (the solver never initialized)"
    else:
        state = "yes" if summary["tracked"] else "NO (residual left its bound)"
    print(f"{label}: tracked {state}; MSE {mse}; max |u| {umax}; max ||F|| "
          f"{summary['max_residual']:.3g}")


def _jsonable(report: dict) -> dict:
    return {k: v for k, v in report.items() if not k.startswith("_")}


# ---- commands --------------------------------------------------------------------------------
LEXICOGRAPHIC = "lexicographic"


def _lexicographic(args, command: str, allowed: tuple[str, ...]):
    """The declaration for --controller lexicographic; options it does not take refused."""
    from .solvers.lexicographic import load_lexicographic_file
    for option in ("solver", "preset", "settings", "horizon", "reference_mode", "plant_param",
                   "disturbance", "float", "split", "oracle", "bounds", "plot"):
        value = getattr(args, option, None)
        if option in allowed or value in (None, False, [], "barrier"):
            continue
        raise UsageError(f"{command} --controller {LEXICOGRAPHIC}: --"
                         f"{option.replace('_', '-')} is not taken (the two solvers are built "
                         "as the problem file's Lexicographic declaration says)")
    return load_lexicographic_file(args.problem)


def _build_lexicographic(args) -> int:
    from .build import generate_lexicographic, shared_library
    from .check.verify import run_summary
    from .studies.lo_mompc import replay_cost, run_c
    decl = _lexicographic(args, "build", ("plot",))
    if args.plot is not None and not args.run:
        raise UsageError("--plot: applies to the run of --run")
    _output_file(args.plot, "--plot", PLOT_FORMATS)
    out = Path(args.output or decl.name)
    note(f"generating {decl.name} (LO-MOMPC: {decl.primary.name}, {decl.weighted.name}) "
         f"into {out}/")
    folder = generate_lexicographic(decl, out, force=args.force)
    root = _root(args)
    settings = _settings(decl.primary, args) if args.run else None
    note("compiling the folder alone with CMake (-Werror)")
    shared_library(folder.path, False, root)
    print(f"generated {out}/ (lexicographic: {decl.primary.name} then "
          f"{decl.settings.trials} trials of {decl.weighted.name}); compiled with -Wall "
          "-Wextra -Wpedantic -Werror")
    if args.run:
        from .check.plot import plot_runs
        from .studies.mompc_figures import figures
        traj, order = run_c(folder, settings, root)
        summary = run_summary(decl.primary, traj)
        path = figures(decl.primary, traj)
        print(f"C closed loop, scenario {settings.scenario}, {summary['steps']} samples: on the "
              f"path from {path['reached']:g} s, RMS path error {path['path_rms']:.4g} m, mean "
              f"surge after the transient {path['surge_mean']:.4f} m/s, least bound distance "
              f"{path['margin']:.3g}; status "
              + ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items() if v))
        print(f"J1 <= J1* + epsilon held at {order['held']} of {order['samples']} samples; "
              f"objective 2 gained over objective 1's plan (median) "
              f"{order['J2_gain_median']:.3g}")
        cost = replay_cost(folder, traj.t, traj.x, traj.u, root)
        instr = "-" if cost["instructions"] is None else f"{cost['instructions']:,.0f}"
        print(f"sizeof({decl.name}_workspace) = {cost['workspace_bytes']} bytes; "
              f"instructions per update {instr} (callgrind)")
        plot = Path(args.plot or f"{str(out).rstrip('/')}-{settings.scenario}.png")
        plot_runs(decl.primary, {"C": traj}, plot, f"{decl.name}: {settings.scenario}")
        print(f"plot: {plot}")
    return 0


def _verify_lexicographic(args) -> int:
    from .studies.lo_mompc import verify_lexicographic
    decl = _lexicographic(args, "verify", ("oracle", "plot"))
    note("generating, compiling both solvers and the driver (cached), running the closed loops")
    report = verify_lexicographic(decl, args.scenario, args.duration, args.x0, args.tolerance,
                                  _root(args), oracle=args.oracle)
    if args.plot:
        from .check.plot import plot_runs
        plot_runs(decl.primary, report["_runs"], args.plot,
                  f"{decl.name}: {report['scenario']}: " + " vs ".join(report["_runs"]))
    if args.json:
        print(json.dumps(_jsonable(report), indent=2))
    else:
        o = report["ordering"]
        print(f"verify {decl.name} (lexicographic) scenario {report['scenario']}, "
              f"{report['steps']} samples")
        print(f"  closed loop C against Python: states {report['max_rel_state_dev']:.3g}, "
              f"inputs {report['max_rel_input_dev']:.3g}")
        print(f"  J1 <= J1* + epsilon held at {o['held']} of {o['samples']} samples; "
              f"FALLBACK at {report['fallback_samples']}")
        path = report["path"]
        print(f"  on the path from {path['reached']:g} s; mean surge after the transient "
              f"{path['surge_mean']:.4f}")
        if args.oracle:
            ep = report["oracle_path"]
            print(f"  exact LO-MOMPC: on the path from {ep['reached']:g} s; mean surge "
                  f"{ep['surge_mean']:.4f}")
        print("  PASSED" if report["passed"] else "  FAILED: " + "; ".join(report["failures"]))
    return 0 if report["passed"] else 1


def cmd_build(args) -> int:
    from . import build
    from .check.verify import run_c, run_summary
    if getattr(args, "controller", None) == LEXICOGRAPHIC:
        return _build_lexicographic(args)
    if args.output is not None and not str(args.output).strip():
        raise UsageError("-o/--output: empty path")
    if args.plot is not None and not args.run:
        raise UsageError("--plot: applies to the run of --run")
    for option in ("duration", "x0"):
        if getattr(args, option) is not None and not args.run:
            raise UsageError(f"--{option.replace('_', '-')}: applies to the run of --run")
    if (args.plant_param or args.disturbance) and not args.run:
        raise UsageError("--plant-param/--disturbance: apply to the run of --run")
    _output_file(args.plot, "--plot", PLOT_FORMATS)
    problem = _load(args)
    out = Path(args.output or problem.name)
    note(f"deriving and generating {problem.name} (N = {problem.N}) into {out}/")
    generated = build.generate(problem, out, solver=args.solver, preset=args.preset,
                               scenario=args.scenario, single_precision=args.float,
                               force=args.force, controller=args.controller)
    if args.run:
        settings = _settings(generated.problem, args)  # refused now, not after compiling
    root = _root(args)
    key = hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:10]
    lib_dir = root / "library" / f"{problem.name}-{key}"
    note("compiling the generated folder alone with CMake")
    lib = build.compile_library(out, lib_dir)
    size = build.workspace_bytes(out, lib_dir)
    print(f"generated {out}/ ({generated.solver_name}, preset {generated.preset}, N = "
          f"{problem.N}; {generated.family.describe(generated.options)}); compiled {lib.name} "
          f"with -Wall -Wextra -Wpedantic -Werror; sizeof({problem.name}_workspace) = {size} "
          "bytes")
    if args.run:
        from .check.plot import plot_runs
        note(f"building the C harness and running scenario {settings.scenario}")
        traj = run_c(generated, settings, root)
        summary = run_summary(generated.problem, traj)
        _print_metrics(summary, f"C closed loop, scenario {settings.scenario}, "
                                f"{summary['steps']} samples")
        plot = Path(args.plot or f"{str(out).rstrip('/')}-{settings.scenario}.png")
        plot_runs(generated.problem, {"C": traj}, plot,
                  f"{problem.name}: {settings.scenario}, N = {problem.N}")
        print(f"plot: {plot}")
    return 0


def cmd_simulate(args) -> int:
    from .check.closed_loop import simulate
    from .check.verify import generated_for, run_c, run_summary
    _output_file(args.plot, "--plot", PLOT_FORMATS)
    _output_file(args.csv, "--csv")
    if args.float and args.backend != "c":
        raise UsageError("--float applies to the C backend (the Python reference is double)")
    if args.bounds != "barrier" and args.backend != "ipopt":
        raise UsageError("--bounds applies to the ipopt backend")
    problem = _load(args)
    root = _root(args)
    family = _family(args, problem)
    if args.backend == "ipopt":
        _oracle_allowed(family, "--backend ipopt")
    generated = generated_for(problem, args.scenario, args.preset, root, family.name,
                              single_precision=args.float, controller=args.controller)
    settings = _settings(generated.problem, args)
    if args.backend == "c":
        note("building the C harness and running the closed loop")
        traj = run_c(generated, settings, root)
    elif args.backend == "ipopt":
        from .check.oracle import controller_for
        traj = simulate(generated.problem, controller_for(generated, args.bounds), settings,
                        generated.ocp, progress=Progress(f"IPOPT closed loop {settings.scenario}"))
    else:
        traj = simulate(generated.problem, generated.controller(), settings, generated.ocp,
                        progress=Progress(f"simulate {settings.scenario}"))
    summary = run_summary(generated.problem, traj)
    if args.csv:
        _write_csv(generated.problem, traj, args.csv)
    if args.plot:
        from .check.plot import plot_runs
        plot_runs(generated.problem, {args.backend: traj}, args.plot,
                  f"{problem.name}: {settings.scenario}, N = {problem.N}, {args.backend}")
    if args.json:
        print(json.dumps({"backend": args.backend, "scenario": settings.scenario,
                          "horizon": problem.N, **generated.settings, **summary},
                         indent=2))
    else:
        _print_metrics(summary, f"{args.backend} closed loop, scenario {settings.scenario}, "
                                f"N = {problem.N}")
        for path in filter(None, [args.csv, args.plot]):
            print(f"wrote {path}")
    return 0


def _write_csv(problem, traj, path) -> None:
    cols = (["t"] + problem.state_names + problem.input_names
            + [f"ref_{r.name}" for r in problem.reference_specs] + ["status", "residual"])
    data = np.hstack([traj.t[:, None], traj.x, traj.u, traj.ref, traj.status[:, None],
                      traj.residual[:, None]])
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt="%.17g")


def cmd_verify(args) -> int:
    from .check.verify import verify
    _output_file(args.plot, "--plot", PLOT_FORMATS)
    if args.controller == LEXICOGRAPHIC:
        return _verify_lexicographic(args)
    if args.bounds != "barrier" and not args.oracle:
        raise UsageError("--bounds applies to the oracle (--oracle)")
    problem = _load(args)
    family = _family(args, problem)
    if args.oracle:
        _oracle_allowed(family, "--oracle")
    if args.split and not family.split_option:
        raise UsageError(f"--split: the {family.name} solver has no split update")
    if args.split and args.float:
        raise UsageError("--split: not with --float (the float build is judged against the "
                         "double build's update)")
    if args.float:
        if args.tolerance != 1e-8:
            raise UsageError("--tolerance: the float build is judged against the double build "
                             "(it must track where double tracks), not to a tolerance")
        return _verify_float(problem, family, args)
    note("generating, compiling the solver and the harness (cached), running both closed loops")
    report = verify(problem, args.scenario, args.preset, args.duration, args.x0,
                    args.tolerance, _root(args), solver=family.name,
                    options={"controller": args.controller} if args.controller else None,
                    progress=Progress("closed loops" + (" and oracle" if args.oracle else "")),
                    plant_overrides=dict(args.plant_param), disturbance=dict(args.disturbance),
                    oracle=args.bounds if args.oracle else None, split=args.split)
    if args.plot:
        from .check.plot import plot_runs
        plot_runs(problem, report["_runs"], args.plot,
                  f"{problem.name}: {report['scenario']}, N = {report['horizon']}: "
                  + " vs ".join(report["_runs"]))
    if args.json:
        print(json.dumps(_jsonable(report), indent=2))
    else:
        print(f"verify {report['problem']} scenario {report['scenario']} N = {report['horizon']} "
              f"({report['solver']}, {report['preset']} preset), {report['steps']} samples")
        print("  replay: not run (split update)" if report["max_rel_step_dev"] is None else
              f"  replay: max relative deviation of U {report['max_rel_step_dev']:.3g}")
        checked = "" if report["closed_loop_checked"] else \
            " (not checked: the run lost track, rounding differences may grow)" \
            if report["closed_loop_sensitivity"] is None else \
            (" (not checked: the loop itself amplifies a start moved by 1e-14 to "
             f"{report['closed_loop_sensitivity']:.3g}; the replay compares C and Python)")
        print(f"  closed loop: states {report['max_rel_state_dev']:.3g}, inputs "
              f"{report['max_rel_input_dev']:.3g}{checked}")
        _print_metrics(report, "  C run")
        if args.oracle:
            _print_oracle(report)
        print("  PASSED" if report["passed"] else "  FAILED: " + "; ".join(report["failures"]))
    return 0 if report["passed"] else 1


def _print_oracle(report: dict) -> None:
    om = ", ".join(f"{k} {v:.4g}" for k, v in report["oracle_mse"].items())
    sub = report["suboptimality"]
    print(f"  oracle ({report['oracle_bounds']} bounds): MSE {om}; IPOPT "
          f"{1e3 * report['oracle_time_per_solve']['median_s']:.2f} ms per solve (median)")
    print(f"  suboptimality of the C run: mean {sub['mean']:.3g}, median "
          f"{sub['median']:.3g}, p95 {sub['p95']:.3g}, max {sub['max']:.3g}; "
          f"largest bound violation {report['max_bound_violation']:.3g}")


def _verify_float(problem, family, args) -> int:
    """Float C against double C on the same scenario (the Python reference is double, so the
    1e-8 check does not apply): the float build must track wherever the double one tracks;
    with --oracle, the float run's MSE against the oracle's too."""
    from .check.verify import float_against_double
    report = float_against_double(problem, args.scenario, args.preset, args.duration, args.x0,
                                  _root(args), family.name,
                                  {"controller": args.controller} if args.controller else None,
                                  plant_overrides=dict(args.plant_param),
                                  disturbance=dict(args.disturbance),
                                  oracle=args.bounds if args.oracle else None)
    if args.plot:
        from .check.plot import plot_runs
        plot_runs(problem, report["_runs"], args.plot,
                  f"{problem.name}: {report['scenario']}, N = {report['horizon']}: "
                  + " vs ".join(report["_runs"]))
    if args.json:
        print(json.dumps(_jsonable(report), indent=2))
    else:
        fd = f", fd_step {report['fd_step_float']:g} in float" \
            if report["fd_step_float"] is not None else ""
        print(f"verify --float {report['problem']} scenario {report['scenario']} N = "
              f"{report['horizon']} ({report['solver']}, {report['preset']} preset{fd})")
        _print_metrics(report["double"], "  double C")
        _print_metrics(report["float"], "  float C ")
        print(f"  largest state deviation float - double: {report['max_abs_state_dev']}")
        if args.oracle:
            _print_oracle(report)
        print("  PASSED" if report["passed"] else "  FAILED: " + "; ".join(report["failures"]))
    return 0 if report["passed"] else 1


def _floats(text: str, option: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected numbers like 0.7,1.3") from None
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise UsageError(f"{option} {text!r}: values must be finite and non-negative")
    return values


def _ints(text: str, option: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected integers like 5,10,20") from None
    if any(v < 1 for v in values):
        raise UsageError(f"{option} {text!r}: horizons must be at least 1")
    return values


def _command_line(kind: str, args) -> str:
    if Path(sys.argv[0]).name in ("nmpc-codegen", "cli.py"):  # the script, or python -m
        return "nmpc-codegen " + " ".join(sys.argv[1:])
    return f"nmpc-codegen {kind} {args.problem}"


def cmd_bench(args) -> int:
    from .check.verify import generated_for, run_c
    from .studies import bench
    from .markdown import machine
    _output_file(args.output, "-o/--output")
    problem = _load(args)
    family = _family(args, problem)
    horizons = _ints(args.horizons, "--horizons")
    presets = args.presets.split(",") if args.presets else None
    for preset in presets or []:
        if preset not in family.presets:
            raise UsageError(f"--presets: unknown preset {preset!r} of the {family.name} "
                             "solver; choose from " + ", ".join(family.presets))
    controllers = args.controllers.split(",") if args.controllers else None
    if controllers and not family.controllers:
        raise UsageError(f"--controllers: the {family.name} solver offers no controller choice")
    for c in controllers or []:
        if c not in family.controllers:
            raise UsageError(f"--controllers: unknown controller {c!r}; choose from "
                             + ", ".join(family.controllers))
    if args.peers:
        _oracle_allowed(family, "--peers")
    problem.scenario(args.scenario)
    root = _root(args)
    configs = bench.configurations(family, presets, controllers)
    report = bench.run(problem, configs, horizons, args.scenario, root, args.min_updates,
                       args.duration, progress=Progress("bench"),
                       single_precision=args.float)
    if args.peers:
        from .check.closed_loop import RunSettings
        from .check.metrics import tracking_mse
        from .studies import peers
        gen = generated_for(problem.replace(N=args.peer_horizon), args.scenario,
                            configs[0][2], root, family.name)
        settings = RunSettings.from_scenario(gen.problem, gen.scenario, args.duration)
        report["peers"] = []
        for r in (r for r in report["results"]  # the split's feedback: in acados' table
                  if r["N"] == args.peer_horizon and not r["split"]):
            g = generated_for(gen.problem, args.scenario, r["preset"], root, family.name,
                              single_precision=args.float)
            mse = tracking_mse(g.problem, run_c(g, settings, root))
            report["peers"].append({"peer": f"nmpc-codegen {r['solver']} (C)",
                                    "what": f"fixed {r['residual_evals_per_update']} model "
                                            "evaluations per update",
                                    "median_ms": r["median_us"] / 1e3,
                                    "p99_ms": r["p99_us"] / 1e3,
                                    "max_ms": r["max_us"] / 1e3, "failures": 0, "mse": mse})
        report["peers"].append(peers.ipopt(gen, settings))
        report["peers"].append(peers.sqpmethod(gen, settings))
        if peers.open_available() is None:
            report["peers"].append(peers.optimization_engine(gen, settings, root / "open"))
        else:
            print(f"skipping the Optimization Engine: {peers.open_available()}", file=sys.stderr)
        from .studies import acados_peer  # ours: the first preset measured
        split = None
        if family.split_option and configs[0][2] in (None, family.default_preset):
            from .check.harness import build_harness
            g = generated_for(gen.problem, args.scenario, configs[0][2], root, family.name,
                              **{family.split_option: True})
            work = root / "acados" / f"ours-split-{g.path.name}"
            work.mkdir(parents=True, exist_ok=True)
            split = (g, tracking_mse(g.problem, build_harness(g, root).closed_loop(
                settings, work, split=True)))
        report["acados"], report["acados_baseline"] = acados_peer.compare(
            gen, settings, root, report["peers"][0], args.min_updates, Progress("acados"),
            split)
    command = _command_line("bench", args)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(bench.markdown(report, command, machine(), __version__))
        print(f"wrote {args.output}", file=sys.stderr)
    if args.json:
        print(json.dumps({"command": command, "machine": machine(), **report}, indent=2))
    elif not args.output:
        print(bench.markdown(report, command, machine(), __version__))
    return 0


def _report_options(args, kind: str, used, problem) -> dict:
    """The values of the options the report kind uses (parsed); any other option given is
    refused, naming the kinds that use it."""
    kinds = _report_kinds()
    defaults = _SUBPARSERS["report"]
    for dest in REPORT_OPTIONS:
        if getattr(args, dest) != defaults.get_default(dest) and dest not in used:
            users = sorted(k for k, (_, _, opts) in kinds.items() if dest in opts)
            raise UsageError(f"--{dest.replace('_', '-')}: not used by report {kind}"
                             + (f" (used by: {', '.join(users)})" if users else ""))
    values = {}
    for dest in used:
        if dest in ("solver", "preset", "controller", "float"):
            continue
        value = getattr(args, dest)
        if dest == "offsets":
            value = _offsets(value, problem) if value else []
        elif dest == "scales":
            value = _floats(value, "--scales")
        elif dest == "noise":
            value = _floats(value, "--noise") if value else []
            if len(value) not in (0, 1, problem.nx):
                raise UsageError(f"--noise: one value or {problem.nx} (one per state), "
                                 f"got {len(value)}")
        elif dest == "disturbance":
            value = dict(value)
            for key in value:
                if key not in problem.disturbance_names:
                    raise UsageError(f"--disturbance {key!r}: not declared by the problem "
                                     f"({', '.join(problem.disturbance_names) or 'none'})")
        elif dest == "variants":
            value = value.split(",") if value else None
        values[dest] = value
    return values


def cmd_report(args) -> int:
    from . import solvers
    from .studies.reports import BuildChoice
    _output_file(args.output, "-o/--output")
    problem = _load(args)
    kinds = _report_kinds()
    function, _, used = kinds[args.kind]
    owner = next((f for f in solvers.families() if args.kind in f.reports), None)
    if owner is not None and args.solver not in (None, owner.name):
        raise UsageError(f"report {args.kind}: a report of the {owner.name} solver")
    family = solvers.family_for(problem, owner.name if owner else args.solver,
                                args.controller)
    options = _report_options(args, args.kind, used, problem)
    if args.kind == "oracle":
        _oracle_allowed(family, "report oracle")
    scenarios = args.scenarios.split(",") if args.scenarios else list(problem.scenarios)
    for sc in scenarios:
        problem.scenario(sc)
    horizons = _ints(args.horizons, "--horizons")
    choice = BuildChoice(family.name, args.preset, args.controller, args.float,
                         settings=args.settings)
    text = function()(problem, scenarios, horizons, _root(args), _command_line("report", args),
                      Progress(f"report {args.kind}"), choice, **options)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        print(text)
    return 0


def _offsets(text: str, problem) -> list[list[float]]:
    try:
        offsets = [[float(v) for v in part.split(",")] for part in text.split(";")]
    except ValueError:
        raise UsageError(f"--offsets {text!r}: numbers separated by ',' and ';'") from None
    for o in offsets:
        if len(o) != problem.nx:
            raise UsageError(f"--offsets: each offset needs {problem.nx} values, got {o}")
        if not all(math.isfinite(v) for v in o):
            raise UsageError(f"--offsets: values must be finite, got {o}")
    return offsets


def cmd_tune(args) -> int:
    from .studies.tune import tune, tune_table, write_settings
    out = _output_file(args.output, "-o/--output", ("json",))
    table_file = _output_file(args.table, "--table", ("md",))
    problem = _load(args)
    scenarios = args.scenarios.split(",") if args.scenarios else None
    for sc in scenarios or ():
        problem.scenario(sc)
    record = tune(problem, _root(args), args.solver, scenarios, args.perturbations, args.seed,
                  progress=Progress("tune"), log=note)
    record["command"] = _command_line("tune", args)
    text = tune_table(record)
    print(text)
    if out is not None:
        write_settings(record, out)
        print(f"settings: {out} (build {args.problem} --settings {out})")
    if table_file is not None:
        table_file.parent.mkdir(parents=True, exist_ok=True)
        table_file.write_text(f"# tune {problem.name}\n\n`{record['command']}`\n\n{text}")
    return 0 if record["all_cases_tracked"] else 1


def cmd_campaign(args) -> int:
    from .campaign import replay, run_campaign
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o/--output {out}: is a file; give a folder")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers: sets the size of the LocalCluster; with --scheduler the "
                         "cluster has its own workers")
    if args.replay is not None:
        from .check.plot import plot_runs
        result = replay(args.problem, args.spec, out, args.replay, args.build_dir)
        for key, value in result["row"].items():
            print(f"{key}: {value}")
        if result["identical"] is not None:
            print("identical to the campaign's row: " + ("yes" if result["identical"] else
                                                         "NO"))
        png = plot_runs(result["problem"], {f"loop {args.replay}": result["trajectory"]},
                        out / "replay" / f"{args.replay}.png",
                        title=f"campaign loop {args.replay}")
        print(f"trajectory: {result['csv']}; plot: {png}")
        return 0 if result["identical"] in (None, True) else 1
    record = run_campaign(args.problem, args.spec, out, args.scheduler, args.workers,
                          args.build_dir, args.retry_failed, log=note)
    rate = f", {record['loops_per_s']:.1f} loops/s" if record["loops_per_s"] else ""
    print(f"{record['loops']} closed loops ({record['tasks_run']} of {record['tasks']} tasks "
          f"run now, {record['elapsed_s']:.1f} s{rate}): tracked {record['tracked']}, inputs "
          f"inside {record['inputs_inside']}, failed {record['failed']}")
    for err in record["task_errors"]:
        print(f"task {err['key']}: {err['error']}")
    print(f"results: {out / 'results.parquet'}; summary: {record['summary']}")
    return 0


def cmd_plan(args) -> int:
    import json
    from .check.verify import cache_dir
    from .planning.check import verify_planner
    from .planning.emit import generate_planner
    from .planning.planner import PlanningProblem, load_planner
    _output_file(args.plot, "--plot", PLOT_FORMATS)
    _output_file(args.track_plot, "--track-plot", PLOT_FORMATS)
    if args.track_plot and not args.track:
        raise UsageError("--track-plot: needs --track")
    planner = load_planner(args.problem)
    corridor = planner.corridor(args.corridor)
    pp = PlanningProblem(planner)
    if args.output:
        generate_planner(pp, Path(args.output))
    root = Path(args.build_dir) if args.build_dir else cache_dir()
    name = args.corridor or next(iter(planner.corridors))
    result = verify_planner(pp, corridor, root / "planning")
    plans = result.pop("_plans")
    if args.plot:
        from .planning.plot import plot_plans
        plot_plans(pp, corridor, plans, args.plot, title=f"{planner.name}: {name}")
    if args.track:
        from .check.planning import track
        from .problem import load_problem
        problem = load_problem(args.problem)
        tracked, run = track(problem, name, root)
        result["tracking"] = tracked
        if args.track_plot:
            from .planning.plot import plot_tracking
            plot_tracking(pp, corridor, plans, run, args.track_plot,
                          f"{problem.name}: {name}, N = {problem.N}, generated C",
                          getattr(problem, "thrust_matrix", None))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        t = result["seconds_per_plan_c"]
        print(f"{result['plans']} plans: C against Python {result['max_rel_step_dev']:.1e} "
              f"(largest relative deviation of a plan), corridor violation "
              f"{result['corridor_violation']:.1e} m, status {', '.join(result['status_c'])}, "
              f"C {t['median'] * 1e3:.2f} ms per plan (median)")
        if "optimality_gap" in result:
            g = result["optimality_gap"]
            print(f"against IPOPT: objective above the converged plan by {g['absolute_max']:.1e} "
                  f"at most (median {g['absolute_median']:.1e})")
    if "tracking" in result and not args.json:
        t = result["tracking"]
        print(f"tracking (generated NMPC, {t['preset']} preset, planner in the loop): MSE "
              + ", ".join(f"{k} {v:.3g}" for k, v in t["mse"].items())
              + f"; largest distance to the path after {t['transient_s']:g} s "
              f"{t['max_path_error_after_transient']:.3g} m; the vehicle outside the corridor "
              f"by {t['vehicle_corridor_violation']:.3g} m at most; C "
              f"{t['seconds_per_update_c']['median'] * 1e6:.0f} us per update (median)")
    if args.plot and not args.json:
        print(f"plot: {args.plot}")
    return 0 if result["max_rel_step_dev"] <= 1e-8 else 1


COMMANDS = {"plan": cmd_plan, "build": cmd_build, "simulate": cmd_simulate, "verify": cmd_verify,
            "bench": cmd_bench, "report": cmd_report, "tune": cmd_tune,
            "campaign": cmd_campaign}


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except NmpcError as exc:
        print(f"nmpc-codegen {args.command}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, UsageError) else 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
