"""Command-line interface: nmpc-codegen build | simulate | verify | bench | report."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .errors import NmpcError, UsageError


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show defaults that say something (not None / False)."""

    def _get_help_string(self, action):
        if action.default in (None, False, [], argparse.SUPPRESS):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _x0(text: str):
    if text == "reference":
        return "reference"
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers or 'reference', got {text!r}") from None


def _assignment(text: str):
    name, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _problem_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM.py", help="problem description file")
    p.add_argument("--preset", default=None,
                   help="solver settings preset (default: the solver's default, 'dissertation')")
    p.add_argument("--horizon", type=_positive_int, default=None, metavar="N",
                   help="prediction horizon N (default: the problem's)")
    p.add_argument("--reference-mode", choices=["compiled", "runtime"], default=None,
                   help="reference compiled into the C, or supplied at run time "
                        "(default: the problem's)")
    p.add_argument("--float", action="store_true",
                   help="single precision: float type, float math and literals throughout "
                        "(the default of the generated config macro)")
    p.add_argument("--build-dir", default=None, metavar="DIR",
                   help="cache of compiled harnesses (default: $NMPC_CODEGEN_BUILD_DIR or "
                        "~/.cache/nmpc-codegen)")
    p.add_argument("--controller", choices=["nmpc", "dmpc", "mdmpc", "bsc"], default=None,
                   help="distributed solvers (problems with an input allocation): centralized "
                        "NMPC, parallel DMPC, sequential mDMPC, or the auxiliary law alone "
                        "(default: dmpc for such problems; C/GMRES otherwise)")


def _run_args(p: argparse.ArgumentParser, scenario_help: str) -> None:
    p.add_argument("--scenario", default=None, help=scenario_help)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="closed-loop duration in seconds (default: the scenario's)")
    p.add_argument("--x0", type=_x0, default=None, metavar="V,V,...",
                   help="initial state, or 'reference' for x_d(0) (default: the scenario's)")
    p.add_argument("--plant-param", type=_assignment, action="append", default=[],
                   metavar="NAME=V", help="plant parameter differing from the model (repeatable)")
    p.add_argument("--disturbance", type=_assignment, action="append", default=[],
                   metavar="NAME=V", help="constant plant disturbance (repeatable)")


def parser() -> argparse.ArgumentParser:
    top = _Parser(prog="nmpc-codegen", description=__doc__.splitlines()[0],
                  formatter_class=_Formatter)
    top.add_argument("--version", action="version", version=f"nmpc-codegen {__version__}")
    sub = top.add_subparsers(dest="command", required=True, parser_class=_Parser)
    fmt = _Formatter

    b = sub.add_parser("build", help="generate the C solver folder and compile it",
                       formatter_class=fmt)
    _problem_args(b)
    b.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="output folder (default: ./<problem name>)")
    b.add_argument("--run", action="store_true",
                   help="also run the scenario in closed loop with the C solver, print the "
                        "metrics and write a PNG plot")
    b.add_argument("--plot", default=None, metavar="FILE.png",
                   help="plot path for --run (default: <DIR>-<scenario>.png)")
    _run_args(b, "scenario: the compiled reference, and the run of --run (default: the first)")

    s = sub.add_parser("simulate", help="closed loop with the Python reference or the C solver",
                       formatter_class=fmt)
    _problem_args(s)
    _run_args(s, "scenario to run (default: the problem's first)")
    s.add_argument("--backend", choices=["python", "c", "ipopt"], default="python",
                   help="which controls the plant: the Python reference, the generated C, or "
                        "the exact-NMPC oracle (IPOPT on the same OCP at every sample)")
    s.add_argument("--bounds", choices=["barrier", "hard"], default="barrier",
                   help="input bounds in the ipopt backend: the solver's barrier, or hard")
    s.add_argument("--csv", default=None, metavar="FILE", help="write the run as CSV")
    s.add_argument("--plot", default=None, metavar="FILE.png", help="write a PNG plot")
    s.add_argument("--json", action="store_true", help="print one JSON object")

    v = sub.add_parser("verify", help="C harness against the Python reference (closed loop "
                       "and step-by-step replay)", formatter_class=fmt)
    _problem_args(v)
    _run_args(v, "scenario to verify (default: the problem's first)")
    v.add_argument("--tolerance", type=float, default=1e-8,
                   help="largest relative deviation accepted")
    v.add_argument("--oracle", action="store_true",
                   help="also run the exact-NMPC oracle (IPOPT on the same OCP) and report its "
                        "MSE and the suboptimality of the C run against it")
    v.add_argument("--bounds", choices=["barrier", "hard"], default="barrier",
                   help="input bounds of the oracle: the solver's barrier, or hard")
    v.add_argument("--plot", default=None, metavar="FILE.png",
                   help="write a PNG overlaying the C, Python (and oracle) runs")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    bn = sub.add_parser("bench", help="time, instructions, floor and scaling of the generated "
                        "solvers, and the peers on the same OCP", formatter_class=fmt)
    _problem_args(bn)
    bn.add_argument("--scenario", default=None, help="scenario of the closed loops (default: "
                    "the problem's first)")
    bn.add_argument("--horizons", default="5,10,20,40,80", metavar="N,N", help="horizons")
    bn.add_argument("--presets", default="robust,dissertation", metavar="A,B",
                    help="C/GMRES presets to measure")
    bn.add_argument("--controllers", default="nmpc,dmpc,mdmpc,bsc", metavar="A,B",
                    help="distributed controllers to measure (problems with an allocation)")
    bn.add_argument("--duration", type=float, default=None, metavar="S",
                    help="closed-loop duration (default: the scenario's)")
    bn.add_argument("--min-updates", type=_positive_int, default=1000, metavar="K",
                    help="timed updates per solver and horizon at least (closed loops repeated)")
    bn.add_argument("--peers", action="store_true",
                    help="also run CasADi+IPOPT, CasADi sqpmethod and the Optimization Engine "
                         "(PANOC; needs opengen and cargo) at N = --peer-horizon")
    bn.add_argument("--peer-horizon", type=_positive_int, default=10, metavar="N")
    bn.add_argument("--json", action="store_true", help="print one JSON object")
    bn.add_argument("-o", "--output", default=None, metavar="FILE.md",
                    help="write the Markdown report here")

    r = sub.add_parser("report", help="tables over sets of cases, as Markdown (docs/)",
                       formatter_class=fmt)
    r.add_argument("kind", choices=["verification", "oracle", "variants", "firmware",
                                    "robustness", "dmpc"],
                   help="verification: C vs Python and tracking, scenarios x horizons, from the "
                        "scenario's x0 and from the reference; oracle: the C solver against "
                        "IPOPT on the same OCP (MSE, suboptimality); variants: the C/GMRES "
                        "variants against the oracle (MSE ratio, residual, instructions); "
                        "firmware: ARM sizes, float against double, constant time, qemu (the "
                        "problem plus, with --also, more problems for the float table); "
                        "robustness: plant mismatch, noise and sensor faults against the "
                        "nominal run; dmpc: the distributed solvers' Tables 6.4/6.5 (MSE, "
                        "time per update, mDMPC relaxations, suboptimality against IPOPT)")
    r.add_argument("--also", action="append", default=[], metavar="PROBLEM.py",
                   help="firmware: more problems for the float against double table")
    r.add_argument("--variants", default=None, metavar="A,B",
                   help="variants to compare (default: all of codegen.solvers.cgmres.VARIANTS)")
    r.add_argument("--offsets", default=None, metavar="V,..;V,..",
                   help="variants: also start from x_d(0) + each offset (';'-separated)")
    r.add_argument("--scales", default="0.7,1.3", metavar="S,S",
                   help="robustness: factors applied to every plant parameter")
    r.add_argument("--disturbance", type=_assignment, action="append", default=[],
                   metavar="NAME=V", help="robustness: constant plant disturbance with the "
                                          "scaled plant (repeatable)")
    r.add_argument("--noise", default=None, metavar="STD[,STD..]",
                   help="robustness: measurement noise std (one value, or one per state)")
    r.add_argument("--bounds", choices=["barrier", "hard"], default="barrier",
                   help="input bounds of the oracle")
    r.add_argument("--no-timing", action="store_true",
                   help="dmpc: leave out the time-per-update table")
    _problem_args(r)
    r.add_argument("--scenarios", default=None, metavar="A,B",
                   help="scenarios (default: all of the problem's)")
    r.add_argument("--horizons", default="5,10,20", metavar="N,N", help="horizons")
    r.add_argument("-o", "--output", default=None, metavar="FILE.md",
                   help="write the table here (default: print it)")
    return top


def _load(args):
    from .loader import load_problem
    problem = load_problem(args.problem)
    changes = {}
    if args.horizon is not None:
        changes["N"] = args.horizon
    if args.reference_mode is not None:
        changes["reference_mode"] = args.reference_mode
    return problem.replace(**changes) if changes else problem


def _solver(args, problem) -> tuple[str, dict]:
    """(solver, option overrides): the problem's default solver, and --controller for the
    distributed ones."""
    from .solvers import default_for
    solver = default_for(problem)
    if args.controller is None:
        return solver, {}
    if solver != "dmpc":
        raise UsageError(f"--controller {args.controller}: problem {problem.name!r} declares no "
                         "input allocation and subsystems (see docs/dmpc_algorithm.md)")
    return solver, {"controller": args.controller}


def _root(args) -> Path:
    from .verify import cache_dir
    return Path(args.build_dir) if args.build_dir else cache_dir()


def _settings(problem, args):
    from .closed_loop import RunSettings
    return RunSettings.from_scenario(problem, problem.scenario(args.scenario), args.duration,
                                     args.x0, plant_overrides=dict(args.plant_param),
                                     disturbance=dict(args.disturbance))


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
    mse = ", ".join(f"{k} {v:.4g}" for k, v in summary["mse"].items())
    umax = ", ".join(f"{k} {v:.1f}" for k, v in summary["max_abs_input"].items())
    print(f"{label}: tracked {'yes' if summary['tracked'] else 'NO (residual left its bound)'}; "
          f"MSE {mse}; max |u| {umax}; max ||F|| {summary['max_residual']:.3g}")


def _jsonable(report: dict) -> dict:
    return {k: v for k, v in report.items() if not k.startswith("_")}


def cmd_build(args) -> int:
    from . import build
    from .verify import run_c, run_summary
    problem = _load(args)
    out = Path(args.output or problem.name)
    note(f"deriving and generating {problem.name} (N = {problem.N}) into {out}/")
    solver, overrides = _solver(args, problem)
    generated = build.generate(problem, out, solver=solver, preset=args.preset,
                               scenario=args.scenario, single_precision=args.float, **overrides)
    root = _root(args)
    key = hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:10]
    lib_dir = root / "library" / f"{problem.name}-{key}"
    note("compiling the generated folder alone with CMake")
    lib = build.compile_library(out, lib_dir)
    size = build.workspace_bytes(out, lib, problem.name, lib_dir)
    print(f"generated {out}/ ({generated.solver_name}, preset {generated.preset}, N = "
          f"{problem.N}); compiled {lib.name} with -Wall -Wextra -Wpedantic -Werror; "
          f"sizeof({problem.name}_workspace) = {size} bytes")
    if args.run:
        from .plot import plot_runs
        settings = _settings(generated.problem, args)
        note(f"building the C harness and running scenario {settings.scenario}")
        traj = run_c(generated, settings, root)
        summary = run_summary(generated.problem, traj)
        _print_metrics(summary, f"C closed loop, scenario {settings.scenario}, "
                                f"{summary['steps']} samples")
        if solver == "cgmres":
            print(f"{generated.options.k_max + 3} residual evaluations per update")
        plot = Path(args.plot or f"{str(out).rstrip('/')}-{settings.scenario}.png")
        plot_runs(generated.problem, {"C": traj}, plot,
                  f"{problem.name}: {settings.scenario}, N = {problem.N}")
        print(f"plot: {plot}")
    return 0


def cmd_simulate(args) -> int:
    from .closed_loop import simulate
    from .verify import generated_for, run_c, run_summary
    problem = _load(args)
    root = _root(args)
    if args.float and args.backend != "c":
        raise UsageError("--float applies to the C backend (the Python reference is double)")
    solver, overrides = _solver(args, problem)
    if solver == "dmpc" and args.backend == "ipopt":
        raise UsageError("--backend ipopt: the oracle of the distributed solvers is IPOPT per "
                         "horizon problem, reported by `nmpc-codegen report dmpc`")
    generated = generated_for(problem, args.scenario, args.preset, root, solver,
                              single_precision=args.float, **overrides)
    settings = _settings(generated.problem, args)
    if args.backend == "c":
        note("building the C harness and running the closed loop")
        traj = run_c(generated, settings, root)
    elif args.backend == "ipopt":
        from .oracle import controller_for
        traj = simulate(generated.problem, controller_for(generated, args.bounds), settings,
                        generated.ocp, progress=Progress(f"IPOPT closed loop {settings.scenario}"))
    else:
        traj = simulate(generated.problem, generated.controller(), settings, generated.ocp,
                        progress=Progress(f"simulate {settings.scenario}"))
    summary = run_summary(generated.problem, traj)
    if args.csv:
        _write_csv(generated.problem, traj, args.csv)
    if args.plot:
        from .plot import plot_runs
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
    from .verify import verify
    problem = _load(args)
    if args.float:
        return _verify_float(problem, args)
    note("generating, compiling the solver and the harness (cached), running both closed loops")
    solver, overrides = _solver(args, problem)
    if solver == "dmpc" and args.oracle:
        raise UsageError("--oracle: the oracle of the distributed solvers is IPOPT per horizon "
                         "problem, reported by `nmpc-codegen report dmpc`")
    report = verify(problem, args.scenario, args.preset, args.duration, args.x0,
                    args.tolerance, _root(args), solver=solver, options=overrides,
                    progress=Progress("closed loops" + (" and oracle" if args.oracle else "")),
                    plant_overrides=dict(args.plant_param), disturbance=dict(args.disturbance),
                    oracle=args.bounds if args.oracle else None)
    if args.plot:
        from .plot import plot_runs
        plot_runs(problem, report["_runs"], args.plot,
                  f"{problem.name}: {report['scenario']}, N = {report['horizon']}: "
                  + " vs ".join(report["_runs"]))
    if args.json:
        print(json.dumps(_jsonable(report), indent=2))
    else:
        print(f"verify {report['problem']} scenario {report['scenario']} N = {report['horizon']} "
              f"({report['preset']} preset), {report['steps']} samples")
        print(f"  replay: max relative deviation of U {report['max_rel_step_dev']:.3g}")
        checked = "" if report["closed_loop_checked"] else \
            " (not checked: the run lost track, rounding differences may grow)"
        print(f"  closed loop: states {report['max_rel_state_dev']:.3g}, inputs "
              f"{report['max_rel_input_dev']:.3g}{checked}")
        _print_metrics(report, "  C run")
        if args.oracle:
            om = ", ".join(f"{k} {v:.4g}" for k, v in report["oracle_mse"].items())
            sub = report["suboptimality"]
            print(f"  oracle ({report['oracle_bounds']} bounds): MSE {om}; IPOPT "
                  f"{1e3 * report['oracle_time_per_solve']['median_s']:.2f} ms per solve "
                  f"(median)")
            print(f"  suboptimality of the C run: mean {sub['mean']:.3g}, median "
                  f"{sub['median']:.3g}, p95 {sub['p95']:.3g}, max {sub['max']:.3g}; "
                  f"largest bound violation {report['max_bound_violation']:.3g}")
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


def cmd_bench(args) -> int:
    from . import __version__, bench
    from .reports import machine
    from .solvers import cgmres, default_for, dmpc
    problem = _load(args)
    horizons = _ints(args.horizons, "--horizons")
    presets = args.presets.split(",")
    for preset in presets:
        if preset not in cgmres.PRESETS:
            raise UsageError(f"unknown preset {preset!r}; choose from " + ", ".join(cgmres.PRESETS))
    controllers = args.controllers.split(",")
    for c in controllers:
        if c not in dmpc.CONTROLLERS:
            raise UsageError(f"unknown controller {c!r}; choose from " + ", ".join(dmpc.CONTROLLERS))
    distributed = default_for(problem) == "dmpc"
    if distributed and args.peers:
        raise UsageError("--peers: the peers solve the C/GMRES OCP; for the distributed solvers "
                         "the oracle is `nmpc-codegen report dmpc`")
    problem.scenario(args.scenario)
    root = _root(args)
    report = bench.run(problem, bench.configurations(problem, presets, controllers), horizons,
                       args.scenario, root, args.min_updates, args.duration,
                       progress=Progress("bench"))
    if args.peers:
        from . import peers
        from .closed_loop import RunSettings
        from .verify import generated_for
        gen = generated_for(problem.replace(N=args.peer_horizon), args.scenario, presets[0],
                            root, "cgmres")
        settings = RunSettings.from_scenario(gen.problem, gen.scenario, args.duration)
        ours = [r for r in report["results"] if r["N"] == args.peer_horizon]
        report["peers"] = []
        for r in ours:
            from .verify import run_c
            g = generated_for(gen.problem, args.scenario, r["preset"], root, "cgmres")
            mse = tracking_mse_of(g, run_c(g, settings, root))
            report["peers"].append({"peer": f"nmpc-codegen {r['solver']} (C)",
                                    "what": f"fixed {r['residual_evals_per_update']} residual "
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
    command = "nmpc-codegen " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("nmpc-codegen") \
        else f"nmpc-codegen bench {args.problem}"
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(bench.markdown(report, command, machine(), __version__))
        print(f"wrote {args.output}", file=sys.stderr)
    if args.json:
        print(json.dumps({"command": command, "machine": machine(), **report}, indent=2))
    elif not args.output:
        print(bench.markdown(report, command, machine(), __version__))
    return 0


def tracking_mse_of(generated, run) -> dict:
    from .metrics import tracking_mse
    return tracking_mse(generated.problem, run)


def cmd_report(args) -> int:
    from .reports import oracle_table, variants_table, verification_table
    problem = _load(args)
    scenarios = args.scenarios.split(",") if args.scenarios else list(problem.scenarios)
    for sc in scenarios:
        problem.scenario(sc)
    horizons = _ints(args.horizons, "--horizons")
    command = "nmpc-codegen " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("nmpc-codegen") \
        else f"nmpc-codegen report {args.kind} {args.problem}"
    progress = Progress(f"report {args.kind}")
    if args.kind == "firmware":
        from .loader import load_problem
        from .reports import firmware_report
        problems = {problem.name: (problem, [(sc, N) for sc in scenarios for N in horizons])}
        for path in args.also:
            other = load_problem(path)
            problems[other.name] = (other, [(sc, other.N) for sc in other.scenarios])
        text = firmware_report(problems, _root(args), command, tuple(horizons), progress)
    elif args.kind == "variants":
        from .solvers.cgmres import VARIANTS
        names = args.variants.split(",") if args.variants else list(VARIANTS)
        for name in names:
            if name not in VARIANTS:
                raise UsageError(f"unknown variant {name!r}; known: " + ", ".join(VARIANTS))
        try:
            offsets = [[float(v) for v in part.split(",")]
                       for part in args.offsets.split(";")] if args.offsets else []
        except ValueError:
            raise UsageError(f"--offsets {args.offsets!r}: numbers separated by ',' and ';'") \
                from None
        for o in offsets:
            if len(o) != problem.nx:
                raise UsageError(f"--offsets: each offset needs {problem.nx} values, got {o}")
        text = variants_table(problem, names, scenarios, horizons, _root(args), command,
                              offsets, progress)
    elif args.kind == "robustness":
        from .reports import robustness_table
        scales = _floats(args.scales, "--scales")
        noise = _floats(args.noise, "--noise") if args.noise else []
        if len(noise) not in (0, 1, problem.nx):
            raise UsageError(f"--noise: one value or {problem.nx} (one per state), "
                             f"got {len(noise)}")
        disturbance = dict(args.disturbance)
        for key in disturbance:
            if key not in problem.disturbance_names:
                raise UsageError(f"--disturbance {key!r}: not declared by the problem "
                                 f"({', '.join(problem.disturbance_names) or 'none'})")
        text = robustness_table(problem, scenarios, horizons, args.preset, _root(args), command,
                                scales, disturbance, noise, progress)
    elif args.kind == "dmpc":
        from .reports import dmpc_report
        if problem.allocation is None:
            raise UsageError(f"report dmpc: problem {problem.name!r} declares no input "
                             "allocation and subsystems")
        text = dmpc_report(problem, scenarios, horizons, _root(args), command,
                           not args.no_timing, progress)
    elif args.kind == "oracle":
        text = oracle_table(problem, scenarios, horizons, args.preset, _root(args), command,
                            args.bounds, progress)
    else:
        text = verification_table(problem, scenarios, horizons, args.preset, _root(args),
                                  command, progress)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        print(text)
    return 0


def _verify_float(problem, args) -> int:
    """Float C against double C on the same scenario (the Python reference is double, so the
    1e-8 check does not apply): the float build must track wherever the double one tracks."""
    from .verify import float_against_double
    solver, overrides = _solver(args, problem)
    report = float_against_double(problem, args.scenario, args.preset, args.duration, args.x0,
                                  _root(args), solver, overrides)
    if args.json:
        print(json.dumps(_jsonable(report), indent=2))
    else:
        fd = f", fd_step {report['fd_step_float']:g} in float" \
            if report["fd_step_float"] is not None else ""
        print(f"verify --float {report['problem']} scenario {report['scenario']} N = "
              f"{report['horizon']} ({report['preset']} preset{fd})")
        _print_metrics(report["double"], "  double C")
        _print_metrics(report["float"], "  float C ")
        print(f"  largest state deviation float - double: {report['max_abs_state_dev']}")
        print("  PASSED" if report["passed"] else "  FAILED: " + "; ".join(report["failures"]))
    return 0 if report["passed"] else 1


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return {"build": cmd_build, "simulate": cmd_simulate, "verify": cmd_verify,
                "bench": cmd_bench, "report": cmd_report}[args.command](args)
    except NmpcError as exc:
        print(f"nmpc-codegen {args.command}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, UsageError) else 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
