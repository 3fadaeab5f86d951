"""WS-MOMPC path following against the dissertation's section 5.5.1 (`report mompc`, a report
kind of the cgmres family): the generated C/GMRES closed loop for three values of beta
(Figure 5.1), the surge (Figure 5.2) and the inputs of the augmented system (Figure 5.3),
the exact WS-MOMPC (IPOPT on the same OCP with the same sample value, every sample) beside
each, C against the Python reference, the printed input cost against the one that holds
1 m/s, time and size. The problem is examples/falcon_mompc.py's: states X, Y, psi, u, s, s_r,
input v_s, parameters beta and feedforward, the path p(s) = (s, sin s)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..markdown import fmt, preamble, table
from ..problem import Problem
from ..status import DIVERGED, RECOVERED

BETAS = (0.1, 1.0, 10.0)  # the three cases of Figure 5.1 (the text prints no values)
ON_PATH = 0.05            # m: converged once the path error stays below this
TRANSIENT = 10.0          # s: the surge is judged after this
PERTURBED = 4             # perturbed starts of the first scenario (seed 0, as tune's)
# the gauss-newton preset's own settings (the problem file's tuned ones differ)
SHIPPED = {"hessian": "exact", "gn_iterations": 2, "line_search": 1}
NEEDS = {"states": ("X", "Y", "psi", "u", "s", "s_r"), "inputs": ("v_s",),
         "parameters": ("beta", "feedforward")}


def _check(problem: Problem) -> None:
    have = {"states": problem.state_names, "inputs": problem.input_names,
            "parameters": [p.name for p in problem.parameter_specs]}
    for kind, names in NEEDS.items():
        missing = [n for n in names if n not in have[kind]]
        if missing:
            raise UsageError(f"report mompc: the problem has no {kind} {', '.join(missing)} "
                             "(it reports WS-MOMPC path following on p(s) = (s, sin s), as "
                             "examples/falcon_mompc.py declares it)")


def path_error(problem: Problem, run) -> np.ndarray:
    """|(X, Y) - p(s)| at every sample, p(s) = (s, sin s)."""
    names = problem.state_names
    X, Y, s = (run.x[:, names.index(n)] for n in ("X", "Y", "s"))
    return np.hypot(X - s, Y - np.sin(s))


def figures(problem: Problem, run) -> dict:
    """The numbers each figure shows: when the path is reached, how well the surge holds,
    whether the inputs stay inside their ranges."""
    names = problem.state_names
    err = path_error(problem, run)
    above = np.nonzero(err >= ON_PATH)[0]
    reached = 0.0 if above.size == 0 else (float(run.t[above[-1] + 1])
                                           if above[-1] + 1 < run.t.size else float("inf"))
    late = run.t >= min(TRANSIENT, run.t[-1]) - 1e-9  # a short run: its last sample
    u = run.x[late, names.index("u")]
    lo = np.array([i.lower for i in problem.input_specs])
    hi = np.array([i.upper for i in problem.input_specs])
    margin = float(np.min(np.minimum(run.u - lo, hi - run.u)))
    return {"reached": reached, "path_rms": float(np.sqrt(np.mean(err ** 2))),
            "path_late": float(np.max(err[late])), "surge_mean": float(np.mean(u)),
            "surge_dev": float(np.max(np.abs(u - 1.0))), "margin": margin,
            "lag": float(run.x[-1, names.index("s_r")] - run.x[-1, names.index("s")])}


def _runs(gen, root: Path, params: np.ndarray, tick):
    """(C, Python reference, exact) closed loops of one generated folder at these parameters."""
    from ..check.closed_loop import RunSettings, simulate
    from ..check.harness import build_harness
    from ..check.oracle import controller_for
    settings = RunSettings.from_scenario(gen.problem, gen.scenario)
    h = build_harness(gen, root)
    tag = "-".join(f"{v:g}" for v in params[-2:])
    work = root / "mompc-runs" / gen.path.name / tag
    work.mkdir(parents=True, exist_ok=True)
    c = h.closed_loop(settings, work, params=params)
    tick()
    ref = gen.controller()
    for k, v in enumerate(params):
        if not gen.problem.parameter_specs[k].held:
            ref.set_parameter(k, float(v))
    py = simulate(gen.problem, ref, settings, gen.ocp)
    tick()
    exact = controller_for(gen)
    exact.params = np.array(params, dtype=float)
    ipopt = simulate(gen.problem, exact, settings, gen.ocp)
    tick()
    return c, py, ipopt, exact


def mompc_report(problem: Problem, scenarios: list[str], horizons: list[int], root: Path,
                 command: str, progress=None, choice=None, no_timing: bool = False) -> str:
    from ..check.metrics import max_rel_dev
    from ..check.verify import generated_for

    _check(problem)
    names = [p.name for p in problem.parameter_specs]
    base = problem.default_parameters()
    first = scenarios[0]
    cases = [(first, b, 1.0) for b in BETAS] + [(first, 1.0, 0.0)] + \
        [(sc, 1.0, 1.0) for sc in scenarios[1:]]
    total = 3 * len(cases) + 1 + PERTURBED + (0 if no_timing else 1)
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress(done[0], total)

    lines = preamble(
        f"WS-MOMPC path following: {problem.name} (dissertation section 5.5.1)", command,
        f"N = {problem.N}, sample time {problem.sample_time} s, the weights of 5.5.1, the "
        "path p(s) = (s, sin s), u_r = 1 m/s through (5.50), alpha = 1 / (1 + exp(-beta Er)) "
        "evaluated from the measured state at every sample and held over the horizon (a "
        "`sample_value` of the problem). `C`: the generated C/GMRES (shifted Gauss-Newton "
        "step, barriers with gamma = 1e-4) in the harness; `exact`: IPOPT on every horizon "
        "problem with the same barrier and the same alpha (Python closed loop); `C vs "
        "Python`: the largest relative deviation of the closed-loop states and inputs of the "
        "C from its Python reference. `feedforward` 1: the thrust penalized relative to the "
        "force that holds the vehicle on the path at u_r; 0: penalized from zero, as printed.")
    rows, runs = [], {}
    for sc, beta, ff in cases:
        gen = generated_for(problem, sc, None, root)
        params = base.copy()
        params[names.index("beta")], params[names.index("feedforward")] = beta, ff
        c, py, ipopt, exact = _runs(gen, root, params, tick)
        failed = sum(not sol.success for sol in exact.solutions)
        runs[(sc, beta, ff)] = (c, ipopt)
        dev = max(max_rel_dev(c.x, py.x), max_rel_dev(c.u, py.u))
        for label, run in (("C", c), ("exact (IPOPT)", ipopt)):
            f = figures(problem, run)
            lost = int(np.sum((run.status & (DIVERGED | RECOVERED)) != 0)) \
                if label == "C" else failed
            rows.append([sc, f"{beta:g}", f"{ff:g}", label, f"{f['reached']:g}",
                         fmt(f["path_rms"]), fmt(f["path_late"]), f"{f['surge_mean']:.4f}",
                         fmt(f["surge_dev"]), fmt(f["margin"]), f"{f['lag']:.2f}",
                         f"{dev:.1e}" if label == "C" else "", str(lost)])
    # the gauss-newton preset as the family ships it, instead of the problem file's settings
    from ..check.closed_loop import RunSettings
    from ..check.harness import build_harness
    gen = generated_for(problem, first, None, root, **SHIPPED)
    params = base.copy()
    work = root / "mompc-runs" / gen.path.name / "default"
    work.mkdir(parents=True, exist_ok=True)
    c = build_harness(gen, root).closed_loop(RunSettings.from_scenario(problem, gen.scenario),
                                             work, params=params)
    f = figures(problem, c)
    lost = int(np.sum((c.status & (DIVERGED | RECOVERED)) != 0))
    rows.append([first, "1", "1", "C, the gauss-newton preset as shipped",
                 f"{f['reached']:g}", fmt(f["path_rms"]), fmt(f["path_late"]),
                 f"{f['surge_mean']:.4f}", fmt(f["surge_dev"]), fmt(f["margin"]),
                 f"{f['lag']:.2f}", "", str(lost)])
    tick()
    lines += ["## Closed loops (Figures 5.1 to 5.3 in numbers)", ""]
    lines += table(["scenario", "beta", "feedforward", "controller", "on the path from (s)",
                    "RMS path error (m)", f"max path error after {TRANSIENT:g} s (m)",
                    f"mean surge after {TRANSIENT:g} s (m/s)", "max abs(u - 1) after",
                    "least bound distance", "s_r - s at the end", "C vs Python",
                    "C: diverged or recovered samples; exact: IPOPT failures"], rows)
    lines += ["", f"`on the path from`: the time from which |(X, Y) - p(s)| stays below "
              f"{ON_PATH} m. `least bound distance`: the smallest distance of an applied input "
              "to its bound (positive: inside every range). `s_r - s`: how far the path "
              "parameter trails the speed assignment's.", ""]
    lines += _perturbed(problem, first, root, tick)
    lines += ["## What the text leaves open, and what the example chose", "",
              "- The values of beta in Figure 5.1 are not printed: 0.1, 1 and 10 (Figure 5.2 "
              "is for beta = 1). beta is a runtime parameter of the generated solver.",
              "- v_s is bounded from below only (Forward Motion); the example bounds it to "
              "[0, 2] 1/s, twice the largest nominal rate 1 / |p'(s)| = 1 (Figure 5.3: it "
              "touches both sides in the first second only).",
              "- P2 is printed with 8 entries for the 7 components of xi: its first 7 are "
              "used.",
              "- The terminal costs E1, E2 have no input, while xi_p depends on s' = v_s: E1 "
              "takes the nominal rate s' = u_r / |p'(s)| (P1 weighs those entries by 1e-3).",
              "- The input cost |w|_R1: penalized from zero as printed (`feedforward` 0), the "
              "exact WS-MOMPC holds the surge at 0.80 m/s (table above): at 1 m/s the drag is "
              "268 N, whose 1e-3 penalty (72 per second) outweighs Q2's 1e3 on the surge "
              "error. Figure 5.2 shows 1 m/s, so the example penalizes the thrust relative to "
              "the force that holds the vehicle on the path at u_r ((5.46) at steady speed, "
              "`feedforward` 1).",
              "- The solver: the dissertation solved (5.24e) by a trust-region dogleg; here the "
              "generated C/GMRES family's shifted Gauss-Newton step with the stage cost's "
              "Hessian (`hessian=gauss_newton`, set in the problem file). `tune` (judging the "
              "output errors: the path error at the vehicle's own s, the surge error) finds no "
              "setting that tracks its ten cases within 1.25x of the exact WS-MOMPC "
              "(docs/tuned/falcon_mompc.md: 19 of its 26 candidates fail at the perturbed start "
              "p4 above); its "
              "fallback (one Newton step, no halving) recovers twice on sine-offset, so the "
              "example keeps the preset's two steps. With the preset as shipped (the "
              "Hamiltonian's Hessian convexified by the Gershgorin shift) the surge settles "
              "lower and oscillates (row above).", ""]
    img = Path("docs/img")
    lines += _plots(problem, runs, first, img)
    if not no_timing:
        lines += _time_and_size(problem, first, root)
        tick()
    return "\n".join(lines) + "\n"


def plane_axes(zoom, whole, end: float) -> None:
    """The path p(s) = (s, sin s) up to s = end on a zoom of the first metres and the whole
    plane, labelled, equal scales."""
    s = np.linspace(0, end, 400)
    for ax in (zoom, whole):
        ax.plot(s, np.sin(s), color="0.6", lw=3, label="path p(s) = (s, sin s)")
        ax.set_xlabel("X (m)")
        ax.set_ylabel("Y (m)")
        ax.set_aspect("equal")
    zoom.set_xlim(-0.3, 2.2)
    zoom.set_ylim(-0.4, 1.2)
    zoom.set_title("the first 3 s")


def save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _perturbed(problem: Problem, scenario: str, root: Path, tick) -> list[str]:
    """The C against the exact WS-MOMPC from tune's perturbed starts: MSE of each output
    error, and the suboptimality of the C's plans on the exact OCP at every sample."""
    from ..check.verify import verify
    from .vehicles import perturbed_starts
    labels = problem.error_labels
    rows, beyond, medians = [], [], []
    for k, x0 in enumerate(perturbed_starts(problem, scenario, PERTURBED, 0)):
        r = verify(problem, scenario, x0=x0, root=root, oracle="barrier")
        ratios = {lab: r["mse"][lab] / r["oracle_mse"][lab] for lab in labels}
        rows.append([f"p{k + 1}", " ".join(f"{v:.2f}" for v in x0),
                     " / ".join(fmt(r["mse"][lab]) for lab in labels),
                     " / ".join(fmt(r["oracle_mse"][lab]) for lab in labels),
                     " / ".join(f"{ratios[lab]:.2f}" for lab in labels),
                     fmt(r["suboptimality"]["median"]), fmt(r["suboptimality"]["max"]),
                     "yes" if r["passed"] else "no"])
        medians.append(r["suboptimality"]["median"])
        if max(ratios.values()) > 1.25:
            beyond.append(f"p{k + 1} (" + ", ".join(f"{lab} {v:.2f}x" for lab, v in
                                                   ratios.items()) + ")")
        tick()
    out = [f"## From perturbed starts ({scenario}, seed 0: the starts `tune` judges)", "",
           f"MSE of {' / '.join(labels)} over the run; `suboptimality`: (J(U_k) - J*_k) / "
           "|J*_k| of the C's plan at every sample against IPOPT from the same state; `C vs "
           "Python`: verify passed (closed loop and replay within 1e-8).", ""]
    out += table(["start", "x0", "C", "exact", "ratio C / exact", "suboptimality median",
                  "suboptimality max", "C vs Python"], rows) + [""]
    if beyond:
        out += ["Beyond tune's 1.25x: " + "; ".join(beyond) + f". The median "
                f"suboptimality of the C's plans stays at or below {max(medians):.1e} on every "
                "start: the C solves the same OCP as IPOPT at each sample, and the two closed "
                "loops part in the transient of a non-convex problem (the path parameter lets "
                "each trade the path error against the surge).", ""]
    return out


def _plots(problem: Problem, runs: dict, sc: str, img: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    img.mkdir(parents=True, exist_ok=True)
    names = problem.state_names
    ix, iy, iu = (names.index(n) for n in ("X", "Y", "u"))
    fig = plt.figure(figsize=(11, 7))
    zoom, whole = fig.add_subplot(2, 2, 1), fig.add_subplot(2, 1, 2)
    weight = fig.add_subplot(2, 2, 2)
    k_alpha = [k for k, _, _ in problem.held_values][0]
    plane_axes(zoom, whole, max(r[0].x[-1, names.index("s")] for r in runs.values()) + 0.5)
    for beta in BETAS:
        c, ipopt = runs[(sc, beta, 1.0)]
        early = c.t <= 3.0
        for ax, keep in ((zoom, early), (whole, slice(None))):
            line, = ax.plot(c.x[keep, ix], c.x[keep, iy], label=f"C, beta = {beta:g}")
            ax.plot(ipopt.x[keep, ix], ipopt.x[keep, iy], ":", color=line.get_color(),
                    label=f"exact, beta = {beta:g}")
        params = problem.default_parameters()
        params[[p.name for p in problem.parameter_specs].index("beta")] = beta
        alpha = [problem.hold(x, params)[k_alpha] for x in c.x]
        weight.plot(c.t, alpha, color=line.get_color(), label=f"beta = {beta:g}")
    weight.set_xlim(0, 5)
    weight.set_xlabel("t (s)")
    weight.set_ylabel("alpha (5.18)")
    weight.legend(fontsize=7)
    zoom.legend(fontsize=6)
    fig.suptitle("Figure 5.1: path following by WS-MOMPC (C solid, exact dotted)")
    save(fig, img / "mompc_path.png")

    c, ipopt = runs[(sc, 1.0, 1.0)]
    printed_c, printed_exact = runs[(sc, 1.0, 0.0)]
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(c.t, c.x[:, iu], label="C, feedforward 1")
    ax.plot(ipopt.t, ipopt.x[:, iu], ":", label="exact, feedforward 1")
    ax.plot(printed_c.t, printed_c.x[:, iu], label="C, feedforward 0 (input cost as printed)")
    ax.plot(printed_exact.t, printed_exact.x[:, iu], ":", label="exact, feedforward 0")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u (m/s)")
    ax.legend(fontsize=7)
    ax.set_title("Figure 5.2: surge velocity, beta = 1")
    save(fig, img / "mompc_surge.png")

    fig, axes = plt.subplots(problem.nu, 1, figsize=(10, 8), sharex=True)
    for k, (ax, spec) in enumerate(zip(axes, problem.input_specs)):
        ax.plot(c.t, c.u[:, k], label="C")
        ax.plot(ipopt.t, ipopt.u[:, k], ":", label="exact")
        for bound in (spec.lower, spec.upper):
            ax.axhline(bound, color="r", lw=0.8)
        ax.set_ylabel(spec.name)
    axes[0].legend(fontsize=7)
    axes[0].set_title("Figure 5.3: inputs of the augmented system, beta = 1 (bounds in red)")
    axes[-1].set_xlabel("t (s)")
    save(fig, img / "mompc_inputs.png")
    return ["## Figures", "", "![path](img/mompc_path.png)", "", "![surge](img/mompc_surge.png)",
            "", "![inputs](img/mompc_inputs.png)", ""]


def _time_and_size(problem: Problem, scenario: str, root: Path) -> list[str]:
    from ..build import generate
    from ..check.closed_loop import RunSettings
    from ..check.harness import build_harness
    from ..check.verify import generated_for
    from .bench import callgrind_profile, wall_times_us
    from .firmware import arm_available, arm_size

    gen = generated_for(problem, scenario, None, root)
    h = build_harness(gen, root)
    settings = RunSettings.from_scenario(gen.problem, gen.scenario)
    work = root / "mompc-bench" / gen.path.name
    t = wall_times_us(h, settings, work, repeat=5)
    instr = callgrind_profile(h, settings, work).per_update
    lines = ["## Time and size of the C", "",
             "Wall time per update over 5 closed loops (pinned), instructions per update "
             "(callgrind, one closed loop); the dissertation solved (5.24e) by MATLAB's "
             "trust-region dogleg and prints no time.", ""]
    lines += table(["median us", "p99 us", "instructions per update"],
                   [[f"{np.median(t):.1f}", f"{np.percentile(t, 99):.1f}", f"{instr:,.0f}"]])
    lines.append("")
    if arm_available() is not None:
        return lines + [f"Cortex-M sizes: not measured here ({arm_available()}).", ""]
    rows = []
    for single in (False, True):
        out = root / "mompc-size" / f"{problem.name}-{single}"
        generate(problem, out, scenario=scenario, single_precision=single, force=True)
        r = arm_size(out, problem.name, "cortex-m4f", "-Os", single,
                     out.with_name(out.name + "-arm"))
        rows.append([r["precision"], f"{r['text']:,}", f"{r['rodata']:,}",
                     f"{r['workspace_bytes']:,}"])
    return lines + ["Cortex-M4F, -Os, linked without heap or stdio:", ""] + table(
        ["real", ".text", ".rodata", "workspace bytes"], rows) + [""]
