"""Malformed problem descriptions fail at generation time with a message naming the item."""

import math
import subprocess
import sys

import casadi as ca
import pytest

from codegen import Problem, ProblemError, Scenario, UsageError
from codegen.build import generate, prepare
from codegen.loader import load_problem


def tiny(**change):
    """A valid double integrator tracking a sine; `change` breaks one thing."""
    c = dict(N=5, dt=0.1, lower=-2.0, upper=2.0, cost_u=True, dyn_len=2, use_u=True,
             x0=[0.0, 0.0], ref_len=2, weight=[1.0, 1.0])
    c.update(change)
    ocp = Problem("tiny", sample_time=c["dt"], horizon=c["N"])
    p, v = ocp.states(["p", "v"])
    (a,) = ocp.inputs(["a"], lower=c["lower"], upper=c["upper"])
    k = ocp.parameter("k", 0.1)
    Q = ocp.weight("Q", c["weight"])
    pd, vd = ocp.references(["pd", "vd"])
    acc = a - k * v if c["use_u"] else -k * v
    ocp.set_dynamics([v, acc, p][:c["dyn_len"]])
    cost = Q[0] * (p - pd) ** 2 + Q[1] * (v - vd) ** 2
    ocp.set_stage_cost(cost + (0.01 * a ** 2 if c["cost_u"] else 0))
    ocp.set_terminal_cost(Q[0] * (p - pd) ** 2)
    ocp.add_scenario(Scenario("wave", lambda t: [ca.sin(t), ca.cos(t), 0][:c["ref_len"]],
                              x0=c["x0"], duration=1.0))
    return ocp


def expect(problem_or_fn, *words):
    with pytest.raises((ProblemError, UsageError)) as info:
        problem = problem_or_fn() if callable(problem_or_fn) else problem_or_fn
        problem.validate()
    text = str(info.value)
    for w in words:
        assert w in text, f"{w!r} not in error {text!r}"
    return text


def test_valid_problem_passes():
    tiny().validate()


def test_dynamics_dimension_mismatch():
    expect(tiny(dyn_len=3), "dynamics", "3 entries", "expected 2")


def test_lower_above_upper():
    expect(lambda: tiny(lower=3.0, upper=2.0), "input 'a'", "lower bound 3.0", "upper bound 2.0")


def test_nan_bound():
    expect(lambda: tiny(lower=math.nan), "input 'a' lower bound", "NaN")


def test_horizon_below_one():
    expect(tiny(N=0), "horizon N = 0", ">= 1")


def test_horizon_not_integer():
    expect(tiny(N=2.5), "horizon N = 2.5")


def test_non_positive_sample_time():
    expect(tiny(dt=0.0), "sample_time", "positive")


def test_non_positive_prediction_step():
    expect(tiny().replace(step=-0.1), "prediction step", "positive")


def test_cost_without_input_is_singular():
    expect(tiny(cost_u=False), "stage cost", "input 'a'", "Hessian")


def test_dynamics_without_input():
    expect(tiny(use_u=False), "input 'a'", "dynamics do not depend on it")


def test_nan_weight():
    expect(lambda: tiny(weight=[1.0, math.nan]), "weight 'Q' entry 1", "finite")


def test_infinite_weight():
    expect(lambda: tiny(weight=[math.inf, 1.0]), "weight 'Q' entry 0", "finite")


def test_duplicate_name():
    ocp = Problem("dup", sample_time=0.1, horizon=3)
    ocp.state("x")
    with pytest.raises(ProblemError, match="input name 'x': already declared"):
        ocp.input("x", -1, 1)


def test_names_differing_in_case_only():
    ocp = Problem("case", sample_time=0.1, horizon=3)
    ocp.parameter("mass", 1.0)
    with pytest.raises(ProblemError, match="'Mass'.*only in case"):
        ocp.parameter("Mass", 2.0)


def test_invalid_identifier():
    ocp = Problem("bad", sample_time=0.1, horizon=3)
    with pytest.raises(ProblemError, match="state name '2x'"):
        ocp.state("2x")


def test_invalid_problem_name():
    with pytest.raises(ProblemError, match="problem name 'Falcon-1'"):
        Problem("Falcon-1", sample_time=0.1, horizon=3)


def test_undeclared_symbol_in_cost():
    ocp = tiny()
    stray = ca.SX.sym("stray")
    ocp.set_stage_cost(ocp.stage_cost + stray ** 2)
    expect(ocp, "stage cost", "'stray'")


def test_input_in_terminal_cost():
    ocp = tiny()
    ocp.set_terminal_cost(ocp.u_sym[0] ** 2)
    expect(ocp, "terminal cost", "'a'", "not inputs")


def test_scenario_x0_wrong_length():
    expect(tiny(x0=[0.0, 0.0, 0.0]), "scenario 'wave'", "x0 has 3 entries", "expected 2")


def test_scenario_reference_wrong_length():
    expect(tiny(ref_len=3), "scenario 'wave'", "3 values", "expected 2", "pd, vd")


def test_scenario_unknown_plant_parameter():
    ocp = tiny()
    ocp._scenarios["wave"] = Scenario("wave", lambda t: [t, 0], [0, 0], 1.0,
                                      plant_parameters={"mass": 2.0})
    expect(ocp, "plant parameter 'mass'", "not a declared parameter")


def test_unknown_tracking_state():
    with pytest.raises(ProblemError, match="'height' is not a declared state"):
        tiny().tracking_error("h", "height", "pd")


def test_scenario_declared_twice():
    ocp = tiny()
    with pytest.raises(ProblemError, match="scenario 'wave': declared twice"):
        ocp.add_scenario(Scenario("wave", lambda t: [t, 0], [0, 0], 1.0))


def test_unknown_scenario():
    with pytest.raises(UsageError, match="unknown scenario 'circle'.*wave"):
        tiny().scenario("circle")


def test_unknown_preset():
    with pytest.raises(UsageError, match="unknown preset 'fast'.*dissertation"):
        prepare(tiny(), preset="fast")


def test_unknown_solver_option():
    with pytest.raises(ProblemError, match="unknown cgmres solver option 'kmax'"):
        prepare(tiny(), kmax=3)


def test_k_max_above_unknowns():
    with pytest.raises(ProblemError, match="k_max = 9.*N \\* nu = 5"):
        prepare(tiny(), k_max=9)


def test_fd_step_too_large_for_bounds():
    with pytest.raises(ProblemError, match="fd_step = 0.1.*input 'a'"):
        prepare(tiny(), fd_step=0.1)


def test_unwritable_output_folder(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(UsageError, match="output folder .*not writable"):
        generate(tiny(), blocked / "out")


def test_missing_problem_file(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        load_problem(tmp_path / "nope.py")


def test_problem_file_with_error_names_the_line(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from codegen import Problem\nproblem = Problem('x', 0.1, 3)\n"
                   "oops = undefined_name + 1\n")
    with pytest.raises(ProblemError, match=r"bad.py:3: NameError"):
        load_problem(bad)


def test_problem_file_without_problem(tmp_path):
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(ProblemError, match="define `problem = Problem"):
        load_problem(empty)


def test_cli_error_is_one_line_without_traceback(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import casadi as ca\nfrom codegen import Problem, Scenario\n"
                   "problem = Problem('bad', 0.1, 0)\n")
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "build", str(bad), "-o",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "horizon N = 0" in lines[0], proc.stderr


def test_cli_unknown_option_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "simulate", "x.py",
                           "--horizn", "3"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "--horizn" in proc.stderr
