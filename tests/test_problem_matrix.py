"""Any valid problem compiles with -Werror: a generated matrix of small problems (angles or
none, parameters or none, weights or none, a sample value or none, one input or two,
unbounded, one-sided and boxed inputs, compiled and runtime references, euler and rk4), every preset of the C/GMRES family
(the distributed family needs a thrust allocation: tests/test_dmpc.py), gcc and clang, double
and float. Then the closed loop and replay of each problem in C against the Python
reference."""

from __future__ import annotations

import math
import subprocess

import casadi as ca
import pytest

from codegen import Problem, Scenario
from codegen.build import generate
from codegen.check.verify import verify
from codegen.solvers import get as solver_family

from conftest import compilers

INF = math.inf

# name -> (angle reference, parameter, weights, input bounds, reference mode, discretization,
# sample value)
MATRIX = {
    "plain": (False, False, False, [(-1.0, 1.0)], "compiled", "euler", False),
    "angle": (True, False, True, [(-1.0, 1.0), (-2.0, 2.0)], "compiled", "euler", False),
    "param_rk4": (False, True, True, [(-1.0, 1.0)], "compiled", "rk4", True),
    "free": (False, False, True, [(-INF, INF)], "compiled", "euler", False),
    "one_sided": (True, True, False, [(0.0, INF), (-INF, 0.5)], "runtime", "euler", True),
    "mixed_runtime": (False, True, True, [(-1.0, 1.0), (-INF, INF)], "runtime", "rk4", False),
}


def small_problem(name: str) -> Problem:
    angle, param, weights, bounds, mode, disc, held = MATRIX[name]
    ocp = Problem(f"m_{name}", sample_time=0.1, horizon=4, discretization=disc,
                  reference_mode=mode)
    x, th = ocp.states(["x", "th"], scale=[0.5, 0.3])
    us = [ocp.input(f"u{j}", lo, hi) for j, (lo, hi) in enumerate(bounds)]
    k = ocp.parameter("k", 0.5) if param else 0.5
    Q = ocp.weight("Q", [1.0, 0.5]) if weights else [1.0, 0.5]
    xd, thd = ocp.references(["xd", "thd"], angles=["thd"] if angle else ())
    drive = us[0] + (0.3 * us[1] if len(us) > 1 else 0)
    ocp.set_dynamics([drive - k * x, ca.sin(x) - th + (us[1] if len(us) > 1 else 0)])
    e = [x - xd, th - thd]
    # a weight chosen from the measured state at every update, held over the horizon
    a = ocp.sample_value("a", 1 + k * x ** 2) if held else 1.0
    ocp.set_stage_cost(a * Q[0] * e[0] ** 2 + Q[1] * e[1] ** 2
                       + 0.1 * sum(u ** 2 for u in us))
    ocp.set_terminal_cost(2.0 * (e[0] ** 2 + e[1] ** 2))
    ocp.tracking_error("x", "x", "xd")
    ocp.add_scenario(Scenario("s", lambda t: [0.3 * ca.sin(t), 0.1 * t], [0.2, 0.0], 2.0))
    return ocp


def _compile(folder, cc, defines=()):
    sources = sorted(str(p) for p in folder.glob("*.c"))
    for src in sources:
        proc = subprocess.run([cc, "-std=c99", "-O1", "-Wall", "-Wextra", "-Wpedantic",
                               "-Werror", *defines, "-I", str(folder), "-c", src, "-o",
                               str(folder / (src.rsplit("/", 1)[-1] + f".{cc}.o"))],
                              capture_output=True, text=True)
        assert proc.returncode == 0, f"{cc} {src}:\n{proc.stderr[-3000:]}"


def _builds():
    out = []
    for name in MATRIX:
        for preset in solver_family("cgmres").presets:
            out.append((name, "cgmres", preset))
    return out


@pytest.mark.parametrize("name,solver,preset", _builds())
def test_every_small_problem_compiles_warning_free(tmp_path, name, solver, preset):
    pr = small_problem(name)
    gen = generate(pr, tmp_path / "gen", solver=solver, preset=preset)
    P = pr.name.upper()
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], [f"-D{P}_SINGLE_PRECISION"])


@pytest.mark.parametrize("name", list(MATRIX))
def test_every_small_problem_runs_in_c_as_in_python(build_root, name):
    """The default build of each problem, closed loop and replay, C against Python."""
    report = verify(small_problem(name), root=build_root)
    assert report["passed"], report["failures"]
    assert report["initialized"]


@pytest.mark.parametrize("name", ["one_sided", "mixed_runtime"])
def test_chord_preset_runs_in_c_as_in_python(build_root, name):
    """The gauss-newton-chord preset (chord steps on the first step's Riccati factors, the
    barrier logs of products; one log each where a bound is one-sided): closed loop and
    replay, C against Python."""
    report = verify(small_problem(name), preset="gauss-newton-chord", root=build_root)
    assert report["passed"], report["failures"]
    assert report["initialized"]


@pytest.mark.parametrize("preset", ["gauss-newton-chord", "dissertation"])
@pytest.mark.parametrize("name", list(MATRIX))
def test_stagewise_builds_compile_warning_free(tmp_path, name, preset):
    """The stagewise layout (per-stage model functions in C loops) of every small problem."""
    pr = small_problem(name)
    gen = generate(pr, tmp_path / "gen", solver="cgmres", preset=preset, stagewise=True)
    assert "_stage_adjoint" in (gen.path / f"{pr.name}_model.h").read_text()
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], [f"-D{pr.name.upper()}_SINGLE_PRECISION"])


@pytest.mark.parametrize("name,preset", [("angle", "gauss-newton"), ("one_sided", "dissertation"),
                                         ("mixed_runtime", "gauss-newton-chord")])
def test_stagewise_runs_in_c_as_in_python(build_root, name, preset):
    """The stagewise C against the Python reference of the whole-horizon functions: the
    same operations in the same order (0 here; rounding at most), closed loop and replay."""
    pr = small_problem(name)
    pr.solver_options["stagewise"] = True
    report = verify(pr, preset=preset, root=build_root)
    assert report["passed"], report["failures"]
    assert report["max_rel_step_dev"] <= 1e-12 and report["max_rel_state_dev"] <= 1e-12


@pytest.mark.parametrize("name", list(MATRIX))
def test_blend_builds_compile_warning_free(tmp_path, name):
    """The blend curvature (its positive-semidefinite tests are if_else chains in the stage
    functions) of every small problem, gcc and clang, double and float."""
    pr = small_problem(name)
    gen = generate(pr, tmp_path / "gen", solver="cgmres", preset="gauss-newton",
                   hessian="blend", mu_band=1e3, init_hessian="exact")
    assert f"{pr.name}_init_riccati_backward" in (gen.path / f"{pr.name}_model.h").read_text()
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], [f"-D{pr.name.upper()}_SINGLE_PRECISION"])


@pytest.mark.parametrize("name,init", [("one_sided", "same"), ("mixed_runtime", "exact")])
def test_blend_runs_in_c_as_in_python(build_root, name, init):
    """The blend with one-sided and unbounded inputs (the multiplier band skips an unbounded
    one), its init with the blend's or its own curvature (a second Riccati sweep): closed
    loop and replay, C against Python."""
    pr = small_problem(name)
    pr.solver_options.update(hessian="blend", mu_band=1e3, init_hessian=init)
    report = verify(pr, root=build_root)
    assert report["passed"], report["failures"]
    assert report["initialized"]
