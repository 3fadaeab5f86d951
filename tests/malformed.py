"""The catalogue of malformed problem descriptions and command lines: each must fail before
any work with one line naming the offending item (tests/test_dsl_errors.py checks every case,
in the fast tier).

    python tests/malformed.py > docs/errors.md      (the catalogue with the message each gives)
"""

import math
import re
import sys
import tempfile
from pathlib import Path

import casadi as ca

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))

from codegen import Problem, ProblemError, Scenario, UsageError  # noqa: E402
from codegen.build import generate, prepare  # noqa: E402
from codegen.problem import load_problem  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FALCON = ROOT / "examples" / "falcon_cgmres.py"


def tiny(**change):
    """A valid double integrator tracking a sine; `change` breaks one thing."""
    c = dict(N=5, dt=0.1, lower=-2.0, upper=2.0, cost_u=True, dyn_len=2, use_u=True,
             x0=[0.0, 0.0], ref_len=2, weight=[1.0, 1.0], initial=None, ref=None,
             extra_dyn=lambda p, v: 0)
    c.update(change)
    ocp = Problem("tiny", sample_time=c["dt"], horizon=c["N"])
    p, v = ocp.states(["p", "v"])
    a = ocp.input("a", lower=c["lower"], upper=c["upper"], initial=c["initial"])
    k = ocp.parameter("k", 0.1)
    Q = ocp.weight("Q", c["weight"])
    pd, vd = ocp.references(["pd", "vd"])
    acc = a - k * v if c["use_u"] else -k * v
    ocp.set_dynamics([v + c["extra_dyn"](p, v), acc, p][:c["dyn_len"]])
    cost = Q[0] * (p - pd) ** 2 + Q[1] * (v - vd) ** 2
    ocp.set_stage_cost(cost + (0.01 * a ** 2 if c["cost_u"] else 0))
    ocp.set_terminal_cost(Q[0] * (p - pd) ** 2)
    ref = c["ref"] or (lambda t: [ca.sin(t), ca.cos(t), 0][:c["ref_len"]])
    ocp.add_scenario(Scenario("wave", ref, x0=c["x0"], duration=1.0))
    return ocp


def distributed(**change):
    """The Falcon with thrusters, allocation and subsystems (examples/falcon_dmpc.py, short);
    `change` breaks one thing."""
    from falcon_model import B, TABLE_2_1, backstepping_law, dynamics, lyapunov_v2, reference
    c = dict(B=B, forces=["Fu", "Fv", "Fr"], R_tau=[1e-4] * 3, extra=None, bounds=500.0,
             subsystems=[("surge", "Fu", ["u"]), ("sway", "Fv", ["v"]), ("yaw", "Fr", ["r"])],
             aux=True, discretization="euler", lower=-500.0)
    c.update(change)
    ocp = Problem("fd", sample_time=0.1, horizon=3, discretization=c["discretization"])
    x = ocp.states(["X", "Y", "psi", "u", "v", "r"])
    u = ocp.inputs(["u1", "u2", "u3", "u4"], lower=c["lower"], upper=c["bounds"])
    p = {name: ocp.parameter(name, value) for name, value in TABLE_2_1.items()}
    w = ocp.disturbances(["w_u", "w_v", "w_r"])
    Q = ocp.weight("Q", [1e5, 1e5, 1e3, 1e2, 1e2, 1e2])
    R_tau = ocp.weight("R_tau", c["R_tau"])
    ref = ocp.references(["Xd", "Yd", "psid", "ud", "vd", "rd"], angles=["psid"])
    tau = ca.mtimes(ca.DM(B), ca.vertcat(*u))
    f = dynamics(p, x, tau, w)
    if c["extra"] is not None:
        f = ca.vertcat(*f) + ca.vertcat(0, 0, 0, c["extra"](u), 0, 0)
    ocp.set_dynamics(f)
    e = ca.vertcat(*x) - ca.vertcat(*ref)
    ocp.set_stage_cost(ca.dot(Q * e, e) + 1e-4 * ca.sumsqr(ca.vertcat(*u)))
    ocp.set_terminal_cost(ca.dot(Q * e, e))
    ocp.set_allocation(c["B"], c["forces"], force_weight=R_tau)
    for name, force, states in c["subsystems"]:
        ocp.add_subsystem(name, force=force, states=states)
    if c["aux"]:
        ocp.set_auxiliary_law(backstepping_law(p, x, ref, ocp.reference_rates()),
                              lyapunov=lyapunov_v2(p, x, ref))
    ocp.add_scenario(Scenario("sine", reference(lambda t: 0.5 * t, lambda t: ca.sin(0.5 * t)),
                              x0=[0.5, 0, 0, 0, 0, 0], duration=1.0))
    return ocp


def _first_constrained(g):
    """distributed() with the first-stage constraint g(x, u) <= 200 named 'first'."""
    ocp = distributed()
    ocp.constrain(g(ocp.x_sym, ocp.u_sym), upper=200.0, name="first", stage="first")
    return ocp


def validate(make):
    return lambda: make().validate()


def _with(fn):
    """tiny(), then fn(problem) (which breaks it), then validation."""
    def run():
        ocp = tiny()
        fn(ocp)
        ocp.validate()
    return run


def _second_scenario(ocp):
    ocp.add_scenario(Scenario("wave", lambda t: [t, 0], [0, 0], 1.0))


def _plant_param(ocp):
    ocp._scenarios["wave"] = Scenario("wave", lambda t: [t, 0], [0, 0], 1.0,
                                      plant_parameters={"mass": 2.0})


def _unwritable():
    tmp = Path(tempfile.mkdtemp())
    (tmp / "file").write_text("")
    generate(tiny(), tmp / "file" / "out")


def _problem_file(text):
    def run():
        tmp = Path(tempfile.mkdtemp())
        (tmp / "bad.py").write_text(text)
        load_problem(tmp / "bad.py")
    return run


def _cli(*args):
    """The command line run in-process: a failure must be one line on stderr and a non-zero
    exit; it comes back as the UsageError the catalogue checks."""
    import contextlib
    import io

    from codegen.cli import main
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse refusing an argument
            code = exc.code
    lines = err.getvalue().strip().splitlines()
    if code == 0:
        return
    if len(lines) != 1:
        raise AssertionError(f"exit {code} without a one-line message: {lines}")
    raise UsageError(lines[0])


def _tmp(*files):
    """A fresh folder with some files of the user's in it."""
    tmp = Path(tempfile.mkdtemp())
    for name in files:
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_text("user file\n")
    return tmp


def _settings_file(text):
    folder = Path(tempfile.mkdtemp())
    (folder / "settings.json").write_text(text)
    return folder / "settings.json"


def one_state(x0=None, name="one") -> Problem:
    """dx/dt = u - x, |u| < 1, cost x^2 + u^2, one scenario "s" with no reference, from x0
    (default [0])."""
    ocp = Problem(name, 0.1, 3)
    x = ocp.state("x")
    u = ocp.input("u", -1.0, 1.0)
    ocp.set_dynamics([u - x])
    ocp.set_stage_cost(x ** 2 + u ** 2)
    ocp.add_scenario(Scenario("s", lambda t: [], [0.0] if x0 is None else x0, 1.0))
    return ocp


def _one_state(x0):
    one_state(x0).validate()


def _constrained(expr=lambda o: o.x_sym[1], N=5, **kw):
    def run():
        ocp = tiny(N=N)
        ocp.constrain(expr(ocp), **kw)
        prepare(ocp)
    return run


def _equality_preset():
    ocp = tiny()
    ocp.constrain(ocp.u_sym[0] + ocp.x_sym[1], 0.0, 0.0, name="tie")
    prepare(ocp, preset="robust")


def _scales():
    ocp = tiny()
    ocp.input("b", -500.0, 500.0)
    ocp.set_dynamics([ocp.x_sym[1], ocp.u_sym[0] + 1e-3 * ocp.u_sym[1]])
    ocp.set_stage_cost(ocp.stage_cost + 1e-6 * ocp.u_sym[1] ** 2)
    ocp._constraints = [c for c in ocp._constraints if c.input_index != 0]
    ocp.constrain(ocp.u_sym[0], -0.01, 0.01, name="a bounds")
    prepare(ocp, single_precision=True)


def _references_reversed():
    ocp = Problem("rev", 0.1, 3)
    p, v = ocp.states(["p", "v"])
    a = ocp.input("a", -1, 1)
    vd = ocp.references(["vd"])[0]
    ocp.set_dynamics([v, a])
    ocp.set_stage_cost((v - vd) ** 2 + a ** 2)
    ocp.add_scenario(Scenario("s", lambda t: [1.0], "reference", 1.0))
    ocp.validate()


def _no_scenario():
    ocp = Problem("noscenario", sample_time=0.1, horizon=3)
    x = ocp.state("x")
    u = ocp.input("u", -1, 1)
    ocp.set_dynamics([u - x])
    ocp.set_stage_cost(x ** 2 + u ** 2)
    ocp.validate()


def _fallback(law):
    def run():
        ocp = tiny()
        law(ocp)
        ocp.validate()
    return run


# id, what is wrong, the call that must fail, words the message must contain
def _held_in_dynamics(ocp):
    w = ocp.sample_value("w", ocp.x_sym[0] ** 2)
    ocp.set_dynamics([ocp.x_sym[1] + w, ocp.u_sym[0]])


def _held_plant(ocp):
    ocp.sample_value("w", ocp.x_sym[0] ** 2)
    ocp._scenarios["wave"] = Scenario("wave", lambda t: [t, 0], [0, 0], 1.0,
                                      plant_parameters={"w": 2.0})


def _held_distributed():
    ocp = distributed()
    ocp.sample_value("w", ocp.x_sym[0] ** 2)
    prepare(ocp)


CASES = [
    ("dynamics-length", "three dynamics entries for two states", validate(lambda: tiny(dyn_len=3)),
     ["dynamics", "3 entries", "expected 2", "p, v"]),
    ("bounds-inverted", "lower bound above upper bound", lambda: tiny(lower=3.0, upper=2.0),
     ["input 'a'", "lower bound 3.0", "upper bound 2.0"]),
    ("bound-nan", "a NaN bound", lambda: tiny(lower=math.nan), ["input 'a' lower bound", "NaN"]),
    ("initial-outside", "an input's initial value outside its bounds",
     lambda: tiny(initial=5.0), ["input 'a'", "initial value 5.0", "strictly inside"]),
    ("horizon-zero", "N = 0", validate(lambda: tiny(N=0)), ["horizon N = 0", ">= 1"]),
    ("horizon-fraction", "N = 2.5", validate(lambda: tiny(N=2.5)), ["horizon N = 2.5"]),
    ("sample-time-zero", "sample time 0", validate(lambda: tiny(dt=0.0)),
     ["sample_time", "positive"]),
    ("step-negative", "negative prediction step", validate(lambda: tiny().replace(step=-0.1)),
     ["prediction step", "positive"]),
    ("discretization", "an unknown discretization",
     validate(lambda: tiny().replace(discretization="trapezoid")),
     ["discretization 'trapezoid'", "euler, rk4"]),
    ("reference-mode", "an unknown reference mode",
     validate(lambda: tiny().replace(reference_mode="online")),
     ["reference_mode 'online'", "compiled, runtime"]),
    ("hessian-singular", "a cost that does not depend on an input (H_uu singular)",
     validate(lambda: tiny(cost_u=False)), ["stage cost", "input 'a'", "Hessian"]),
    ("input-unused", "dynamics that do not depend on an input",
     validate(lambda: tiny(use_u=False)), ["input 'a'", "dynamics do not depend on it"]),
    ("weight-nan", "a NaN weight", lambda: tiny(weight=[1.0, math.nan]),
     ["weight 'Q' entry 1", "NaN"]),
    ("weight-inf", "an infinite weight", lambda: tiny(weight=[math.inf, 1.0]),
     ["weight 'Q' entry 0", "finite"]),
    ("weight-empty", "a weight without values", lambda: tiny(weight=[]),
     ["weight 'Q'", "at least one value"]),
    ("name-duplicate", "an input named like a state",
     lambda: _dup(),
     ["input name 'x'", "already declared"]),
    ("name-case", "parameters differing only in case", lambda: _case(),
     ["'Mass'", "only in case"]),
    ("name-invalid", "a state name that is not a C identifier",
     lambda: Problem("bad", 0.1, 3).state("2x"), ["state name '2x'", "C identifier"]),
    ("problem-name", "a problem name that cannot prefix C symbols",
     lambda: Problem("Falcon-1", 0.1, 3), ["problem name 'Falcon-1'", "lower-case C identifier"]),
    ("symbol-undeclared", "the cost uses a symbol that was not declared",
     _with(lambda o: o.set_stage_cost(o.stage_cost + ca.SX.sym("stray") ** 2)),
     ["stage cost", "'stray'", "undeclared"]),
    ("terminal-input", "the terminal cost uses an input",
     _with(lambda o: o.set_terminal_cost(o.u_sym[0] ** 2)), ["terminal cost", "'a'", "not inputs"]),
    ("dynamics-reference", "the dynamics use a reference signal",
     _with(lambda o: o.set_dynamics([o.x_sym[1] + o.ref_sym[0], o.u_sym[0]])),
     ["dynamics", "'pd'", "states, inputs, parameters and disturbances"]),
    ("dynamics-type", "dynamics that are not CasADi expressions",
     _with(lambda o: o.set_dynamics("v, a")), ["dynamics", "CasADi SX"]),
    ("x0-length", "x0 with three entries for two states",
     validate(lambda: tiny(x0=[0.0, 0.0, 0.0])), ["scenario 'wave'", "x0 has 3 entries", "expected 2"]),
    ("reference-length", "a reference with three signals for two",
     validate(lambda: tiny(ref_len=3)), ["scenario 'wave'", "3 values", "expected 2", "pd, vd"]),
    ("reference-nan", "a reference that is NaN at t = 0",
     validate(lambda: tiny(ref=lambda t: [ca.sqrt(t - 1), 0])),
     ["scenario 'wave'", "not finite at t = 0", "pd"]),
    ("reference-state", "a reference that depends on a state, not on time only",
     lambda: _ref_state(), ["scenario 'wave'", "time only"]),
    ("reference-fails", "a reference function that raises",
     validate(lambda: tiny(ref=lambda t: [t.nonexistent, 0])),
     ["scenario 'wave'", "reference function failed"]),
    ("nan-initial-point", "dynamics that are NaN at the initial point (sqrt of a negative)",
     validate(lambda: tiny(extra_dyn=lambda p, v: ca.sqrt(p - 1))),
     ["scenario 'wave'", "dynamics (entry 'p')", "not finite at the initial point"]),
    ("cost-inf-initial", "a stage cost that is infinite at the initial point (log 0)",
     lambda: _log_cost(), ["scenario 'wave'", "stage cost", "not finite at the initial point"]),
    ("plant-parameter", "a scenario's plant parameter that is not declared", _with(_plant_param),
     ["plant parameter 'mass'", "not a declared parameter"]),
    ("tracking-state", "a tracking error on an unknown state",
     lambda: tiny().tracking_error("h", "height", "pd"), ["'height' is not a declared state"]),
    ("scenario-twice", "two scenarios with the same name", lambda: _second_scenario(tiny()),
     ["scenario 'wave': declared twice"]),
    ("scenario-none", "no scenario", _no_scenario, ["no scenario declared"]),
    ("scenario-unknown", "an unknown scenario asked for", lambda: tiny().scenario("circle"),
     ["unknown scenario 'circle'", "wave"]),
    ("fallback-length", "a fallback law with the wrong number of entries",
     _fallback(lambda o: o.set_fallback([o.x_sym[0], o.x_sym[1]])),
     ["fallback law", "2 entries", "expected 1"]),
    ("fallback-input", "a fallback law that uses an input",
     _fallback(lambda o: o.set_fallback([o.u_sym[0]])), ["fallback law", "'a'"]),
    ("preset-unknown", "an unknown solver preset", lambda: prepare(tiny(), preset="fast"),
     ["unknown preset 'fast'", "dissertation"]),
    ("option-unknown", "a misspelt solver option", lambda: prepare(tiny(), kmax=3),
     ["unknown cgmres solver option 'kmax'", "k_max"]),
    ("option-kmax", "more GMRES iterations than unknowns", lambda: prepare(tiny(), k_max=9),
     ["k_max = 9", "N * nu = 5"]),
    ("option-fd-step", "a finite-difference step too large for the bounds",
     lambda: prepare(tiny(), fd_step=0.1), ["fd_step = 0.1", "input 'a'"]),
    ("option-mu-band", "a multiplier band narrower than one",
     lambda: prepare(tiny(), mu_band=0.5), ["mu_band = 0.5", "at least 1"]),
    ("option-formulation", "an unknown bound formulation",
     lambda: prepare(tiny(), formulation="penalty"), ["formulation = 'penalty'"]),
    ("option-reuse-continuation", "a factorization reused by a step that has none",
     lambda: prepare(tiny(), step="continuation", reuse_factorization=True),
     ["reuse_factorization", "gauss_newton"]),
    ("option-recovery", "an unknown recovery", lambda: prepare(tiny(), recovery="reboot"),
     ["recovery = 'reboot'"]),
    ("output-unwritable", "an output folder that cannot be written", _unwritable,
     ["output folder", "not writable"]),
    ("file-missing", "a problem file that does not exist",
     lambda: load_problem("/nonexistent/problem.py"), ["problem file", "not found"]),
    ("file-error", "a problem file with an error in it",
     _problem_file("from codegen import Problem\nproblem = Problem('x', 0.1, 3)\n"
                   "oops = undefined_name + 1\n"), ["bad.py:3", "NameError"]),
    ("file-no-problem", "a problem file that defines no problem", _problem_file("x = 1\n"),
     ["define `problem = Problem"]),
    ("dmpc-allocation-shape", "an allocation matrix of the wrong shape",
     validate(lambda: distributed(B=[[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])),
     ["allocation: B is 2x4, expected 3x4"]),
    ("dmpc-force-weight", "a subproblem force weight with the wrong number of entries",
     validate(lambda: distributed(R_tau=[1e-4, 1e-4])), ["force_weight 'R_tau'", "expected 3"]),
    ("dmpc-unknown-force", "a subsystem deciding a force the allocation does not have",
     validate(lambda: distributed(subsystems=[("surge", "Fu", ["u"]), ("sway", "Fv", ["v"]),
                                              ("yaw", "Fz", ["r"])])),
     ["subsystem 'yaw'", "force 'Fz'"]),
    ("dmpc-state-twice", "two subsystems owning the same velocity",
     validate(lambda: distributed(subsystems=[("surge", "Fu", ["u"]), ("sway", "Fv", ["u"]),
                                              ("yaw", "Fr", ["r"])])),
     ["subsystem 'sway'", "state 'u' is already owned by subsystem 'surge'"]),
    ("dmpc-force-undecided", "a force that no subsystem decides",
     validate(lambda: distributed(subsystems=[("surge", "Fu", ["u"]), ("sway", "Fv", ["v"])])),
     ["force 'Fr'", "no subsystem decides it"]),
    ("dmpc-reserved-name", "a subsystem named like the centralized problem",
     validate(lambda: distributed(subsystems=[("central", "Fu", ["u"])])),
     ["subsystem name 'central'", "reserved"]),
    ("dmpc-not-through-B", "dynamics that use one thruster other than through tau = B u",
     lambda: prepare(distributed(extra=lambda u: 1e-3 * u[0]), solver="dmpc"),
     ["depend on the inputs other than through", "B u"]),
    ("dmpc-unequal-bounds", "thrusters with bounds that are not symmetric",
     lambda: prepare(distributed(lower=-400.0), solver="dmpc"),
     ["input 'u1'", "same symmetric bound"]),
    ("dmpc-rk4", "distributed NMPC with an RK4 prediction",
     lambda: prepare(distributed(discretization="rk4"), solver="dmpc"),
     ["discretization 'rk4'", "euler"]),
    ("dmpc-controller", "an unknown distributed controller",
     lambda: prepare(distributed(), solver="dmpc", controller="admm"),
     ["--controller admm", "nmpc, dmpc, mdmpc, bsc"]),
    ("dmpc-first-states-only", "a first-stage constraint of the distributed solvers on the "
     "states only", lambda: prepare(_first_constrained(lambda x, u: x[3]), solver="dmpc",
                                    controller="mdmpc"),
     ["constraint 'first'", "states only", "measurement"]),
    ("dmpc-first-nonlinear", "a first-stage constraint not affine in the inputs (distributed)",
     lambda: prepare(_first_constrained(lambda x, u: u[0] * u[1]), solver="dmpc",
                     controller="mdmpc"),
     ["constraint 'first'", "not affine in the inputs"]),
    ("dmpc-first-law", "a first-stage constraint with the auxiliary law alone (no horizon "
     "problem to take it)", lambda: prepare(_first_constrained(lambda x, u: u[0] + u[1]),
                                            solver="dmpc", controller="bsc"),
     ["constraint 'first'", "nmpc, lmpc, dmpc, mdmpc", "not by the auxiliary law"]),
    ("dmpc-no-auxiliary", "mDMPC without an auxiliary law for its contraction constraints",
     lambda: prepare(distributed(aux=False), solver="dmpc", controller="mdmpc"),
     ["controller mdmpc", "set_auxiliary_law"]),
    ("name-newline", "a problem name read with its newline",
     lambda: Problem("falcon\n", 0.1, 3), ["problem name 'falcon\\n'", "C identifier"]),
    ("parameter-newline", "a parameter name read with its newline",
     lambda: Problem("p", 0.1, 3).parameter("k\n", 1.0), ["parameter name 'k\\n'"]),
    ("name-reserved-suffix", "a problem name whose files would collide with another's",
     lambda: Problem("lk_model", 0.1, 3), ["'lk_model'", "'_model'", "'lk'"]),
    ("state-named-t", "a state named like a column of the closed-loop output",
     lambda: Problem("p", 0.1, 3).state("t"), ["state name 't'", "reserved"]),
    ("sample-time-string", "a sample time given as a string",
     validate(lambda: tiny(dt="0.1")), ["sample_time", "got a string '0.1'"]),
    ("horizon-string", "a horizon given as a string", validate(lambda: tiny(N="10")),
     ["horizon N = '10'", "integer"]),
    ("x0-one-number", "one number as x0 for two states", validate(lambda: tiny(x0=0.0)),
     ["scenario 'wave'", "x0 is one number, expected 2"]),
    ("x0-type", "an x0 that is neither numbers nor 'reference'", lambda: _one_state({"x": 1}),
     ["scenario 's'", "x0"]),
    ("x0-reference-missing", "x0 'reference' with a state no reference targets",
     _references_reversed, ["x0 'reference'", "'p'"]),
    ("user-code-raises", "the problem file's own make_problem() raises",
     _problem_file("from codegen import Problem\ndef make_problem():\n    return 1 / 0\n"),
     ["bad.py:3", "ZeroDivisionError", "division by zero"]),
    ("weight-short", "a cost using more entries of a weight than it has",
     _problem_file("from codegen import Problem\nocp = Problem('w', 0.1, 3)\n"
                   "Q = ocp.weight('Q', [1.0, 2.0])\nbad = Q[5]\n"),
     ["bad.py:4", "RuntimeError"]),
    ("weight-long", "a weight with more entries than the cost uses",
     validate(lambda: tiny(weight=[1.0, 1.0, 1.0])),
     ["weight 'Q'", "entry 2 of 3", "longer than its use"]),
    ("weight-negative", "a negative cost weight", validate(lambda: tiny(weight=[1.0, -1.0])),
     ["weight 'Q' entry 1 = -1.0", "non-negative"]),
    ("bound-huge", "a bound of 1e200 meaning 'none'", validate(lambda: tiny(upper=1e200)),
     ["constraint 'a bounds'", "beyond"]),
    ("float-overflow", "a parameter default that does not fit a float, with --float",
     lambda: prepare(_with_param(1e300), single_precision=True),
     ["parameter 'k' default = 1e+300", "does not fit a float"]),
    ("float-underflow", "a weight that underflows to zero in float, with --float",
     lambda: prepare(tiny(weight=[1.0, 1e-50]), single_precision=True),
     ["weight 'Q' entry 1", "underflows to 0 in float"]),
    ("float-fd-scales", "inputs too different in scale for one float difference step",
     _scales, ["--float", "input 'a'", "input 'b'", "rescale"]),
    ("option-kmax-short-horizon", "an explicit k_max above N nu at N = 1",
     lambda: prepare(tiny(N=1), k_max=4), ["k_max = 4", "N * nu = 1"]),
    ("constraint-inverted", "a constraint whose lower bound is above its upper bound",
     _constrained(lower=2.0, upper=1.0, name="speed"),
     ["constraint 'speed'", "lower bound 2.0 above upper bound 1.0"]),
    ("constraint-unbounded", "a constraint without a finite bound",
     _constrained(name="speed"), ["constraint 'speed'", "no finite bound"]),
    ("constraint-nan", "a NaN constraint bound",
     _constrained(upper=math.nan, name="speed"), ["constraint 'speed' upper bound", "NaN"]),
    ("constraint-no-decision", "a constraint on parameters only",
     _constrained(expr=lambda o: o.param_sym[0], upper=1.0, name="p only"),
     ["constraint 'p only'", "depends on no state or input"]),
    ("constraint-terminal-input", "a terminal constraint on an input",
     _constrained(expr=lambda o: o.u_sym[0], upper=1.0, stage="terminal", name="end"),
     ["constraint 'end'", "not inputs"]),
    ("constraint-stage", "an unknown constraint stage",
     _constrained(upper=1.0, stage="last", name="end"), ["constraint 'end'", "'last'"]),
    ("constraint-hard-equality-degree", "a hard equality on a position the input moves only "
     "in two steps, over a horizon of one", _constrained(expr=lambda o: o.x_sym[0], lower=0.0,
                                                         upper=0.0, name="hold", N=1),
     ["constraint 'hold'", "relative degree above N = 1", "soft with a weight"]),
    ("constraint-hard-equality-terminal", "a hard terminal equality on a position, which the "
     "input moves in two steps, over a horizon of one",
     _constrained(expr=lambda o: o.x_sym[0], lower=0.0, upper=0.0, stage="terminal",
                  name="stop", N=1), ["constraint 'stop'", "relative degree above N = 1",
                                      "lengthen the horizon", "soft with a weight"]),
    ("constraint-hard-equality-rows", "more hard equality rows than inputs",
     _constrained(expr=lambda o: ca.vertcat(o.x_sym[1], o.x_sym[1] + o.x_sym[0]), lower=0.0,
                  upper=0.0, name="two"), ["constraints 'two'", "2 rows", "1 inputs"]),
    ("constraint-hard-equality-split", "a hard equality with entries on states and on inputs",
     _constrained(expr=lambda o: ca.vertcat(o.x_sym[1], o.u_sym[0]), lower=0.0, upper=0.0,
                  name="split"), ["constraint 'split'", "states alone", "of their own"]),
    ("constraint-hard-equality-mixed", "a hard constraint with equality and inequality entries",
     _constrained(expr=lambda o: ca.vertcat(o.u_sym[0], o.x_sym[1]), lower=[0.0, -1.0],
                  upper=[0.0, 1.0], name="both"),
     ["constraint 'both'", "equality and inequality entries"]),
    ("constraint-hard-equality-preset", "a hard equality with a continuation preset",
     lambda: _equality_preset(), ["constraint 'tie'", "Riccati sweep", "soft with a weight"]),
    ("constraint-infeasible-start", "a hard constraint every input violates at the start",
     _constrained(expr=lambda o: o.x_sym[0], lower=0.5, name="ahead"),
     ["constraint 'ahead'", "violated at the start", "every input"]),
    ("constraint-barrier", "a non-positive barrier weight",
     _constrained(upper=1.0, barrier=0.0, name="speed"),
     ["constraint 'speed'", "barrier must be positive"]),
    ("cli-duration", "a duration whose sample count is absurd",
     lambda: _cli("simulate", FALCON, "--duration", "1e12"), ["duration 1e+12", "limit"]),
    ("cli-plot-format", "a plot file of an unknown format",
     lambda: _cli("simulate", FALCON, "--plot", "out/plot.xyz"), ["--plot", ".xyz", ".png"]),
    ("cli-plot-folder", "a plot path that is a folder",
     lambda: _cli("simulate", FALCON, "--plot", _tmp()), ["--plot", "is a folder"]),
    ("cli-output-empty", "an empty output folder", lambda: _cli("build", FALCON, "-o", ""),
     ["-o/--output", "empty"]),
    ("cli-output-foreign", "an output folder holding the user's own files",
     lambda: _cli("build", FALCON, "-o", _tmp("CMakeLists.txt")),
     ["not empty and not generated by nmpc-codegen", "--force"]),
    ("cli-plot-without-run", "build --plot without --run",
     lambda: _cli("build", FALCON, "--plot", "x.png"), ["--plot", "--run"]),
    ("cli-bounds-without-oracle", "verify --bounds without --oracle",
     lambda: _cli("verify", FALCON, "--bounds", "hard"), ["--bounds", "--oracle"]),
    ("cli-float-python", "--float for the Python backend",
     lambda: _cli("simulate", FALCON, "--float"), ["--float", "C backend"]),
    ("cli-report-option", "an option the report kind does not use",
     lambda: _cli("report", "oracle", FALCON, "--noise", "0.1"),
     ["--noise", "not used by report oracle", "robustness"]),
    ("cli-report-float", "--float for a report that does not measure float builds",
     lambda: _cli("report", "verification", FALCON, "--float"),
     ["--float", "not used by report verification"]),
    ("cli-tolerance", "a tolerance that means nothing",
     lambda: _cli("verify", FALCON, "--tolerance", "nan"), ["--tolerance", "positive"]),
    ("cli-controller", "a controller of a family that cannot solve the problem",
     lambda: _cli("simulate", FALCON, "--controller", "mdmpc"),
     ["--controller mdmpc", "needs an input allocation"]),
    ("cli-bench-preset", "a preset the solver does not have",
     lambda: _cli("bench", FALCON, "--presets", "fast"), ["--presets", "'fast'", "robust"]),
    ("cli-x0", "a non-finite start", lambda: _cli("simulate", FALCON, "--x0", "nan,0,0,0,0,0"),
     ["--x0", "finite"]),
    ("settings-missing", "a settings file that does not exist",
     lambda: _cli("build", FALCON, "--settings", "no/such.json"),
     ["settings file no/such.json", "not found"]),
    ("settings-not-json", "a settings file that is not JSON",
     lambda: _cli("build", FALCON, "--settings", _settings_file("solver: cgmres")),
     ["settings file", "not JSON"]),
    ("settings-keys", "a settings file without the preset",
     lambda: _cli("build", FALCON, "--settings", _settings_file('{"solver": "cgmres", '
                                                               '"options": {}}')),
     ["settings file", "missing preset"]),
    ("settings-preset", "a settings file naming a preset the solver lacks",
     lambda: _cli("build", FALCON, "--settings", _settings_file(
         '{"solver": "cgmres", "preset": "fastest", "options": {}}')),
     ["unknown preset 'fastest'", "gauss-newton"]),
    ("settings-option", "a settings file with an option the solver lacks",
     lambda: _cli("build", FALCON, "--settings", _settings_file(
         '{"solver": "cgmres", "preset": "gauss-newton", "options": {"speed": 2}}')),
     ["settings file", "unknown cgmres solver option 'speed'"]),
    ("use-settings-type", "Problem.use_settings given a number", lambda: tiny().use_settings(3),
     ["use_settings", "got int"]),
    ("tune-output", "tune -o to a file that is not JSON",
     lambda: _cli("tune", FALCON, "-o", "chosen.txt"), ["-o/--output", ".json"]),
    ("output-error-constant", "an output error of no state",
     _with(lambda o: o.output_error("drift", 2 * o.param_sym[0])),
     ["output error 'drift'", "depends on no state"]),
    ("output-error-input", "an output error of an input",
     _with(lambda o: o.output_error("effort", o.u_sym[0] + o.x_sym[0])),
     ["output error 'effort'", "'a'", "states, references and parameters"]),
    ("output-error-twice", "an output error named like a tracking error",
     _with(lambda o: (o.tracking_error("p", "p", "pd"), o.output_error("p", o.x_sym[0]))),
     ["output error 'p'", "declared twice"]),
    ("sample-value-dynamics", "a sample value in the dynamics", _with(_held_in_dynamics),
     ["dynamics", "sample value 'w'", "costs only"]),
    ("sample-value-constant", "a sample value of no state",
     _with(lambda o: o.sample_value("w", 2 * o.param_sym[0])),
     ["sample value 'w'", "depends on no state", "parameter instead"]),
    ("sample-value-input", "a sample value of an input",
     _with(lambda o: o.sample_value("w", o.u_sym[0] * o.x_sym[0])),
     ["sample value 'w'", "'a'", "states and parameters"]),
    ("sample-value-plant", "a scenario giving the plant a sample value", _with(_held_plant),
     ["plant parameter 'w'", "sample value"]),
    ("sample-value-family", "a sample value for a family that does not evaluate them",
     _held_distributed, ["sample value 'w'", "dmpc", "does not evaluate"]),

]


def _with_param(value):
    ocp = tiny()
    ocp._params = [(type(ocp._params[0][0])("k", value), ocp._params[0][1])]
    return ocp


def _dup():
    ocp = Problem("dup", 0.1, 3)
    ocp.state("x")
    ocp.input("x", -1, 1)


def _case():
    ocp = Problem("case", 0.1, 3)
    ocp.parameter("mass", 1.0)
    ocp.parameter("Mass", 2.0)


def _ref_state():
    ocp = tiny()
    p = ocp.x_sym[0]
    ocp._scenarios["wave"] = Scenario("wave", lambda t: [p * t, 0], [0, 0], 1.0)
    ocp.validate()


def _log_cost():
    ocp = tiny()
    ocp.set_stage_cost(ocp.stage_cost - ca.log(ocp.x_sym[0] ** 2))
    ocp.validate()


def message(case) -> str:
    try:
        case[2]()
    except (ProblemError, UsageError) as exc:
        return str(exc)
    return ""


def markdown() -> str:
    """docs/errors.md: every case with its message (temporary folders shown as <tmp>)."""
    tmp = re.escape(tempfile.gettempdir()) + r"/tmp\w+"
    lines = ["# Malformed problem descriptions and what the generator says", "",
             "Produced by `python tests/malformed.py > docs/errors.md`; every case is a test in "
             "tests/test_dsl_errors.py. Each error is raised at generation time, before any "
             "file is written, and the command line prints it as one line (no traceback).", "",
             "| case | what is wrong | message |", "|---|---|---|"]
    for case in CASES:
        text = re.sub(tmp, "<tmp>", message(case)).replace("|", "\\|")
        lines.append(f"| `{case[0]}` | {case[1]} | {text} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
