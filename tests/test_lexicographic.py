"""LO-MOMPC as generated C (codegen/solvers/lexicographic.py, examples/falcon_lo_mompc.py):
the C driver over two generated solvers against its Python reference, J1 <= J1* + epsilon of
the returned plan at every sample (recomputed here from the plans), the path reached and the
surge assigned as the exact LO-MOMPC does, the fallback to objective 1's input, the refusals."""

import math
from dataclasses import astuple

import numpy as np
import pytest

from codegen.build import cmake_build
from codegen.check.closed_loop import RunSettings, simulate
from codegen.check.metrics import max_rel_dev
from codegen.errors import ProblemError
from codegen.problem.loader import load_module
from codegen.build import generate_lexicographic
from codegen.check.lexicographic import load_lexicographic
from codegen.solvers.lexicographic import Lexicographic, LexicographicSettings
from codegen.status import BAD_ARGUMENT, DIVERGED, FALLBACK
from codegen.studies.lo_mompc import PlanCheck, ordering
from codegen.studies.mompc_figures import figures

from conftest import ROOT, compilers

EXAMPLE = ROOT / "examples" / "falcon_lo_mompc.py"


@pytest.fixture(scope="module")
def module():
    return load_module(EXAMPLE)


@pytest.fixture(scope="module")
def folder(module, build_root):
    return generate_lexicographic(module.lexicographic, build_root / "lexicographic" /
                                  "falcon_lo_mompc", force=True)


@pytest.mark.slow
def test_generated_lo_mompc_matches_its_reference_holds_the_ordering_and_assigns_the_speed(
        module, folder, build_root):
    pr = module.primary
    settings = RunSettings.from_scenario(pr, pr.scenario("sine"), duration=6.0)
    c = PlanCheck(load_lexicographic(folder, build_root), module.primary, module.secondary)
    run_c = simulate(pr, c, settings)
    ref = folder.controller()
    run_py = simulate(pr, ref, settings)
    assert max_rel_dev(run_c.x, run_py.x) <= 1e-8 and max_rel_dev(run_c.u, run_py.u) <= 1e-8
    # the driver's decisions, sample by sample: J1*, epsilon, J1, J2, the weight, the trial
    assert [s.chosen for s in c.ctl.log] == [s.chosen for s in ref.log]
    np.testing.assert_allclose([astuple(s)[:6] for s in c.ctl.log],
                               [astuple(s)[:6] for s in ref.log], rtol=1e-9, atol=1e-12)
    order = ordering(c.log)  # J1 and J1* from the plans, by the exact controller's objectives
    assert order["held"] == order["samples"] == run_c.t.size
    assert order["worst_excess"] <= 1e-12 and c.first_input_returned
    assert not np.any(run_c.status & DIVERGED)
    f = figures(pr, run_c)
    assert f["reached"] <= 1.5 and f["path_late"] <= 0.05 and f["margin"] > 0
    late = run_c.t >= 4.0
    assert abs(np.mean(run_c.x[late, pr.state_names.index("u")]) - 1.0) <= 0.05
    assert np.min(run_c.x[:, pr.state_names.index("sdot")]) >= -1e-8  # Forward Motion
    # objective 2 gained over objective 1's plan at most samples (what the order adds)
    log = c.ctl.log
    gained = [s.J2 < s.J2_first for s in log]
    assert sum(gained) >= 0.8 * len(log)


def test_with_no_tolerance_objective_1s_input_is_returned(module, folder, build_root):
    """epsilon = 0: a trial meets J1 <= J1* only where it does not raise J1 above objective
    1's own plan; at every other sample the fallback returns objective 1's input and plan."""
    pr = module.primary
    ctl = load_lexicographic(folder, build_root)
    assert ctl.set_tolerance(0.0, 0.0) == 0
    c = PlanCheck(ctl, module.primary, module.secondary, 0.0, 0.0)
    x = np.array(pr.scenario("sine").x0, dtype=float)
    fallback = 0
    for k in range(6):
        u, status = c.update(0.1 * k, x) if k else c.init(0.0, x)
        if status & FALLBACK:
            fallback += 1
            assert np.array_equal(ctl.get_solution(), ctl.get_first_solution())
            assert ctl.log[-1].chosen == -1 and ctl.log[-1].J1 == ctl.log[-1].J1_star
    assert fallback >= 1 and c.first_input_returned
    assert ordering(c.log)["held"] == 6
    for bad in ((-1.0, 0.0), (0.0, math.nan), (math.inf, 0.1)):
        assert ctl.set_tolerance(*bad) == BAD_ARGUMENT


@pytest.mark.slow
def test_the_folder_builds_alone_with_every_compiler_under_werror(folder, build_root):
    P = folder.name.upper()
    for cc in compilers():
        cmake_build(folder.path, build_root / "lexicographic" / f"cmake-{cc}",
                    {"CMAKE_C_COMPILER": cc, f"{P}_WERROR": "ON"}, f"{folder.name} with {cc}")


def test_a_malformed_declaration_is_refused_naming_what_differs(module):
    with pytest.raises(ProblemError, match="no parameter 'lexicographic_weight'"):
        Lexicographic(module.primary, module.secondary, module.secondary, name="lo")
    other = module.make_problem(2, "short", horizon=5)
    with pytest.raises(ProblemError, match="differ in horizon"):
        Lexicographic(module.primary, module.weighted, other, name="lo")
    with pytest.raises(ProblemError, match="a solver's name"):
        Lexicographic(module.primary, module.weighted, module.secondary,
                      name=module.primary.name)
    with pytest.raises(Exception, match="trials"):
        Lexicographic(module.primary, module.weighted, module.secondary, name="lo",
                      settings=LexicographicSettings(trials=1))


def test_verify_and_build_take_the_declaration_from_the_problem_file(build_root, tmp_path):
    import json

    from conftest import cli
    proc = cli("verify", EXAMPLE, "--controller", "lexicographic", "--duration", "2",
               "--json", build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["passed"] and report["controller"] == "lexicographic"
    assert report["ordering"]["held"] == report["ordering"]["samples"] == 21
    assert max(report["max_rel_state_dev"], report["max_rel_input_dev"]) <= 1e-8
    bad = cli("build", EXAMPLE, "--controller", "lexicographic", "--preset", "robust",
              "-o", tmp_path / "lo", build_root=build_root, check=False)
    assert bad.returncode != 0 and "--preset is not taken" in bad.stderr
    bad = cli("verify", ROOT / "examples" / "falcon_cgmres.py", "--controller",
              "lexicographic", build_root=build_root, check=False)
    assert bad.returncode != 0 and "define `lexicographic = Lexicographic(...)`" in bad.stderr


@pytest.mark.parametrize("kind", ["C", "Python"])
def test_a_refused_update_returns_the_input_returned_last(module, folder, build_root, kind):
    """NaN in x, a time not after the last, an update before init: the first solver's
    refusal comes back with the input returned last (before init: the initial one), in the C
    as in its reference, and the next valid update proceeds as if none happened."""
    from codegen.status import BAD_TIME, NONFINITE_INPUT, NOT_INITIALIZED

    def make():
        return load_lexicographic(folder, build_root) if kind == "C" else folder.controller()
    x = np.array(module.primary.scenario("sine").x0, dtype=float)
    twin, ctl = make(), make()
    u, status = ctl.update(0.0, x)
    assert status & NOT_INITIALIZED and np.all(np.isfinite(u))
    for c in (twin, ctl):
        c.init(0.0, x)
    u1, _ = ctl.update(0.1, x)
    bad = x.copy()
    bad[0] = math.nan
    u, status = ctl.update(0.2, bad)
    assert status & NONFINITE_INPUT and np.array_equal(u, u1)
    u, status = ctl.update(0.1, x)
    assert status & BAD_TIME and np.array_equal(u, u1)
    twin.update(0.1, x)
    assert np.array_equal(ctl.update(0.2, x)[0], twin.update(0.2, x)[0])


@pytest.mark.slow
def test_the_pair_builds_for_a_cortex_m_without_heap_stdio_or_globals(folder, tmp_path):
    """The driver and both solvers for a Cortex-M4F at -Os, float and double: no heap or
    stdio in a linked image, no mutable global state; the workspace halves in float."""
    from codegen.studies.firmware import arm_available, arm_size

    from conftest import INSTALL, require
    require(arm_available(), INSTALL["arm-none-eabi-gcc"])
    parts = tuple((folder.path / g.problem.name, g.problem.name)
                  for g in (folder.first, folder.second))
    workspace = {}
    for single in (True, False):
        r = arm_size(folder.path, folder.name, "cortex-m4f", "-Os", single,
                     tmp_path / f"m4f{single}", parts)
        assert r["forbidden_symbols"] == [] and r["data"] == 0 and r["bss"] == 0, r
        assert r["text"] > 0
        workspace[single] = r["workspace_bytes"]
    assert 0.45 < workspace[True] / workspace[False] < 0.55
