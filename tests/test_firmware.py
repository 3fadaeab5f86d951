"""Firmware hygiene of the generated C: sanitizers, memcheck, cppcheck, several solvers in
one binary, C++ compilation, strict float warnings."""

import re
import subprocess

import numpy as np
import pytest

from codegen.build import generate
from codegen.check.closed_loop import RunSettings, simulate
from codegen.check.harness import build_harness
from codegen.problem import load_problem
from codegen.check.verify import generated_for
from conftest import ROOT, compilers, require_tool

SANITIZE = "-O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all"


def need(tool):
    require_tool(tool)


@pytest.fixture(scope="module")
def unicycle():
    return load_problem(ROOT / "examples" / "unicycle_cgmres.py")


@pytest.mark.slow
@pytest.mark.parametrize("case", [  # preset None: the default (gauss-newton)
    ("falcon", "circle", 10, None, False, "compiled"),
    ("falcon", "circle", 10, "robust", False, "compiled"),
    ("falcon", "sine", 20, "dissertation", False, "compiled"),   # loses track: stress
    ("falcon", "eight", 10, None, True, "compiled"),              # float
    ("falcon", "sine", 5, None, False, "runtime"),
    ("unicycle", "eight-fast", 15, None, False, "compiled"),
])
def test_closed_loops_clean_under_asan_and_ubsan(falcon, unicycle, build_root, case):
    which, scenario, N, preset, single, mode = case
    pr = (falcon if which == "falcon" else unicycle).replace(N=N, reference_mode=mode)
    gen = generated_for(pr, scenario, preset, build_root, single_precision=single)
    h = build_harness(gen, build_root, c_flags=SANITIZE + " -ffp-contract=off",
                      ld_flags="-fsanitize=address,undefined")
    settings = RunSettings.from_scenario(pr, gen.scenario)
    work = build_root / "asan" / f"{which}-{scenario}-{N}-{preset}-{single}-{mode}"
    work.mkdir(parents=True, exist_ok=True)
    run = h.closed_loop(settings, work)  # a sanitizer report makes the harness exit non-zero
    assert run.t.size == settings.steps(pr.sample_time) + 1
    assert np.all(np.isfinite(run.u))
    if not single:  # no fast-math: the instrumented build still agrees with Python exactly
        py = simulate(pr, gen.controller(), settings, gen.ocp)
        np.testing.assert_array_equal(run.x, py.x)


@pytest.mark.parametrize("flags,cmake,layout", [
    ("-Os -ffp-contract=off", {}, "stage"),                               # chosen by -Os
    ("-O2 -ffp-contract=off -DFALCON_CGMRES_STAGEWISE=1", {}, "stage"),   # by the macro
    ("-Os -ffp-contract=off -DFALCON_CGMRES_STAGEWISE=0", {}, "horizon"),
    ("-O2 -ffp-contract=off", {"FALCON_CGMRES_LAYOUT": "STAGES"}, "stage")])  # by CMake
def test_default_folder_runs_either_layout_to_the_bit(falcon, build_root, flags, cmake, layout):
    """A default folder holds both layouts of the passes over the horizon: the build picks
    the loops over stage functions when optimizing for size (-Os) unless <P>_STAGEWISE (or
    CMake's <P>_LAYOUT) says otherwise, and each runs the closed loop of the Python
    reference (and so of the -O2 build) to the bit, its workspace the same size."""
    gen = generated_for(falcon, "eight", None, build_root)
    settings = RunSettings.from_scenario(falcon, gen.scenario, duration=4.0)
    h = build_harness(gen, build_root, c_flags=flags, toolchain=cmake)
    symbols = subprocess.run(["nm", str(h.executable)], capture_output=True, text=True,
                             check=True).stdout
    compiled = {"stage": "falcon_cgmres_stage_lin" in symbols,
                "horizon": "falcon_cgmres_residual_lin" in symbols}
    assert compiled == {"stage": layout == "stage", "horizon": layout == "horizon"}, flags
    work = build_root / "layouts" / re.sub(r"\W+", "_", flags + str(cmake))
    work.mkdir(parents=True, exist_ok=True)
    run = h.closed_loop(settings, work)
    py = simulate(falcon, gen.controller(), settings, gen.ocp)
    np.testing.assert_array_equal(run.x, py.x)
    np.testing.assert_array_equal(run.u, py.u)
    assert h.info()["workspace_bytes"] == build_harness(gen, build_root).info()[
        "workspace_bytes"]


def test_memcheck_clean(falcon, build_root):
    need("valgrind")
    gen = generated_for(falcon, "eight", "robust", build_root)
    h = build_harness(gen, build_root)
    work = build_root / "memcheck"
    work.mkdir(parents=True, exist_ok=True)
    settings = RunSettings.from_scenario(falcon, gen.scenario, duration=3.0)
    cfg = work / "run.cfg"
    h._write_config({"mode": "closed_loop", **h._settings(settings, None, None),
                     "output": work / "out.csv"}, cfg)
    proc = subprocess.run(["valgrind", "--error-exitcode=3", "--leak-check=full",
                           "--errors-for-leak-kinds=definite", str(h.executable), str(cfg)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ERROR SUMMARY: 0 errors" in proc.stderr


def _cppcheck(folder):
    proc = subprocess.run(["cppcheck", "--enable=warning,portability,performance,style",
                           "--std=c99", "--error-exitcode=1", "-q", "-I", str(folder),
                           *map(str, sorted(folder.glob("*.c")))],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("preset,extra", [("robust", {}), ("dissertation", {}),
                                          ("gauss-newton-chord", {"stagewise": True})])
def test_cppcheck_clean(falcon, tmp_path, preset, extra):
    need("cppcheck")
    out = tmp_path / "gen"
    generate(falcon, out, preset=preset, **extra)
    _cppcheck(out)


def test_cppcheck_clean_committed_folders():
    need("cppcheck")
    for name in ("falcon_cgmres", "unicycle", "falcon_dmpc"):
        _cppcheck(ROOT / "generated" / name)


def test_two_solvers_link_into_one_binary(tmp_path):
    """Every symbol is prefixed: the Falcon and the unicycle controllers, both headers in one
    translation unit, link and run side by side."""
    gens = ROOT / "generated"
    main = tmp_path / "both.c"
    main.write_text('''
#include <stdio.h>
#include "falcon_cgmres.h"
#include "unicycle.h"
static falcon_cgmres_workspace a;
static unicycle_workspace b;
int main(void) {
    double xa[FALCON_CGMRES_NX] = {0.3, 0, 0, 0, 0, 0}, ua[FALCON_CGMRES_NU];
    double xb[UNICYCLE_NX] = {0.5, -0.5, 0}, ub[UNICYCLE_NU];
    falcon_cgmres_setup(&a);
    unicycle_setup(&b);
    int sa = falcon_cgmres_init(&a, 0.0, xa, ua), sb = unicycle_init(&b, 0.0, xb, ub);
    sa |= falcon_cgmres_update(&a, 0.1, xa, ua);
    sb |= unicycle_update(&b, 0.05, xb, ub);
    printf("%d %d %g %g\\n", sa & FALCON_CGMRES_DIVERGED, sb & UNICYCLE_DIVERGED, ua[0], ub[0]);
    return 0;
}
''')
    sources = [str(p) for g in ("falcon_cgmres", "unicycle") for p in (gens / g).glob("*.c")]
    exe = tmp_path / "both"
    for cc in compilers():
        proc = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                               "-I", str(gens / "falcon_cgmres"), "-I", str(gens / "unicycle"),
                               str(main), *sources, "-lm", "-o", str(exe)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        run = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
        assert run.stdout.split()[:2] == ["0", "0"]


def test_generated_code_compiles_as_cpp(tmp_path):
    need("g++")
    for folder in ("falcon_cgmres", "unicycle"):
        src = ROOT / "generated" / folder
        for c in sorted(src.glob("*.c")):
            proc = subprocess.run(["g++", "-x", "c++", "-std=c++11", "-Wall", "-Wextra",
                                   "-Werror", "-I", str(src), "-c", str(c), "-o",
                                   str(tmp_path / (c.stem + ".o"))],
                                  capture_output=True, text=True)
            assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("cc", compilers())
@pytest.mark.parametrize("example", ["falcon_cgmres", "unicycle_cgmres", "falcon_speed_limit",
                                     "falcon_lane"])
def test_float_build_has_no_double_arithmetic(tmp_path, cc, example):
    """`--float`: float type, float math and float literals everywhere, CasADi's model
    functions included (with the constraints' selects), in both layouts (-O2 and -Os):
    -Wdouble-promotion -Wfloat-conversion find no double."""
    out = tmp_path / "f32"
    problem = load_problem(ROOT / "examples" / f"{example}.py")
    generate(problem, out, single_precision=True)
    config = (out / f"{problem.name}_config.h").read_text()
    assert "#define " + problem.name.upper() + "_SINGLE_PRECISION" in config
    for opt in ("-O2", "-Os"):
        for c in sorted(out.glob("*.c")):
            proc = subprocess.run([cc, "-std=c99", opt, "-Wall", "-Wextra", "-Wpedantic",
                                   "-Wdouble-promotion", "-Wfloat-conversion", "-Werror",
                                   "-I", str(out), "-c", str(c), "-o", str(tmp_path / "x.o")],
                                  capture_output=True, text=True)
            assert proc.returncode == 0, (opt, proc.stderr)


@pytest.mark.parametrize("example,scenario", [
    ("cartpole", "step-back"), ("bicycle_car", "launch"), ("two_link_arm", "reach"),
    ("quadrotor", "catch"), ("cstr", "cold-start")])
def test_float_build_of_a_zoo_vehicle_tracks_like_the_double_build(build_root, example,
                                                                    scenario):
    """The firmware's precision on vehicles of other characters than the Falcon (an unstable
    pendulum, a launch from an input bound, configuration-dependent inertia, 12 states, a
    reactor whose variables differ in scale by 1e3 and more): the float closed loop
    initializes, tracks where the double one does, keeps its inputs finite and inside the
    bounds, and its MSE stays within 1.1 times the double's (measured: 1.03 at worst, the
    reactor's cold start; docs/firmware_tables.md)."""
    from codegen.check.verify import float_against_double
    problem = load_problem(ROOT / "examples" / f"{example}.py")
    report = float_against_double(problem, scenario, root=build_root)
    assert report["passed"], report["failures"]
    double, single = report["double"], report["float"]
    assert double["tracked"] and single["tracked"] and single["initialized"]
    for k, mse in double["mse"].items():
        assert single["mse"][k] <= 1.1 * mse + 1e-9, (k, single["mse"][k], mse)
    assert np.all(np.isfinite(report["_runs"]["float C"].u))
    assert min(single["min_bound_distance"].values()) >= 0.0, single["min_bound_distance"]
