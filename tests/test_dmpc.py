"""Distributed NMPC (section 6.3): the fixed-iteration horizon solver, the four controllers in
C against their Python reference, the contraction constraint, the oracle, the C API."""

import json
import subprocess

import casadi as ca
import numpy as np
import pytest

from codegen import build
from codegen.check.closed_loop import RunSettings, simulate
from codegen.derive.decomposition import Decomposition
from codegen.solvers.dmpc.horizon_sqp import InstanceOracle, SqpSettings, box_qp, suboptimality
from codegen.problem import load_problem
from codegen.status import CONTRACTION_RELAXED
from codegen.check.verify import generated_for, verify

from conftest import INSTALL, ROOT, compilers, require, require_tool

DMPC = ROOT / "examples" / "falcon_dmpc.py"


@pytest.fixture(scope="module")
def falcon_dmpc():
    return load_problem(DMPC)


def test_box_qp_solves_to_the_kkt_point():
    rng = np.random.default_rng(3)
    for trial in range(20):
        n = 8
        M = rng.normal(size=(n, n))
        H = M @ M.T + 1e-3 * np.eye(n)
        g = rng.normal(size=n) * 10.0
        lo, hi = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
        d = box_qp(H, g, lo, hi, SqpSettings(qp_iterations=25))
        tol = 1e-12 * (hi - lo)  # to rounding: the SQP clamps into a margin inside
        assert np.all(d >= lo - tol) and np.all(d <= hi + tol)
        x = ca.SX.sym("x", n)
        qp = ca.nlpsol("qp", "ipopt", {"x": x, "f": 0.5 * ca.bilin(ca.DM(H), x, x)
                                       + ca.dot(ca.DM(g), x)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12})
        ref = np.array(qp(x0=0, lbx=lo, ubx=hi)["x"]).ravel()
        np.testing.assert_allclose(d, ref, atol=1e-6 * np.max(hi - lo))


def test_tau_max_and_allocation(falcon_dmpc):
    dec = Decomposition(falcon_dmpc)
    np.testing.assert_allclose(dec.B @ dec.B_pinv, np.eye(3), atol=1e-12)
    # |tau_j| <= tau_max gives |u_i| <= 500 whatever the signs (Proposition 1)
    assert dec.force_bound == pytest.approx(500.0 / np.max(np.sum(np.abs(dec.B_pinv),
                                                                           axis=1)))
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * dec.force_bound
    assert np.max(np.abs(corners @ dec.B_pinv.T)) <= 500.0 + 1e-9


@pytest.mark.parametrize("controller", ["nmpc", "dmpc", "mdmpc", "bsc"])
def test_c_matches_python_and_tracks_inside_bounds(falcon_dmpc, build_root, controller):
    r = verify(falcon_dmpc, "dmpc-robust-1.3", None, 20.0, root=build_root, solver="dmpc",
               options={"controller": controller})
    assert r["passed"], r["failures"]
    assert r["max_rel_step_dev"] <= 1e-8 and r["closed_loop_checked"]
    assert max(r["max_rel_state_dev"], r["max_rel_input_dev"]) <= 1e-8
    c = r["_runs"]["C"]
    assert np.all(np.isfinite(c.u)) and np.max(np.abs(c.u)) <= 500.0
    # tracked: the last 5 s close to the reference in the plane
    tail = c.t >= 15.0
    assert np.max(np.hypot(c.x[tail, 0] - c.ref[tail, 0], c.x[tail, 1] - c.ref[tail, 1])) < 0.3


def test_long_closed_loop_agrees(falcon_dmpc, build_root):
    r = verify(falcon_dmpc, "dmpc-sine", None, None, root=build_root, solver="dmpc",
               options={"controller": "mdmpc"})
    assert r["passed"] and r["closed_loop_checked"], r["failures"]


@pytest.mark.slow
def test_nmpc_beats_the_auxiliary_law_under_mismatch(falcon_dmpc, build_root):
    mse = {}
    for ctl in ("bsc", "nmpc", "dmpc", "mdmpc"):
        gen = generated_for(falcon_dmpc, "dmpc-robust-1.3", None, build_root, "dmpc",
                            controller=ctl)
        run = simulate(gen.problem, gen.controller(),
                       RunSettings.from_scenario(gen.problem, gen.scenario, 20.0), gen.ocp)
        from codegen.check.metrics import tracking_mse
        mse[ctl] = tracking_mse(gen.problem, run)
    for ctl in ("nmpc", "dmpc", "mdmpc"):
        assert mse[ctl]["X"] < 0.5 * mse["bsc"]["X"] and mse[ctl]["Y"] < 0.5 * mse["bsc"]["Y"]


def test_mdmpc_contraction_constraint_holds_unless_reported(falcon_dmpc, build_root):
    gen = generated_for(falcon_dmpc, "dmpc-sine", None, build_root, "dmpc", controller="mdmpc")
    ctl = gen.controller()
    settings = RunSettings.from_scenario(gen.problem, gen.scenario, 10.0)
    dt = gen.problem.sample_time
    x = settings.x0.copy()
    from codegen.check.closed_loop import Plant
    plant = Plant(gen.ocp, settings, dt)
    relaxed = held = 0
    for k in range(settings.steps(dt) + 1):
        u, status = ctl.init(0.0, x) if k == 0 else ctl.update(k * dt, x)
        h, c = ctl.contraction_data
        tau0 = ctl.T[0]
        vdot_gap = float(c @ (tau0 - h))  # dV/dx f(x, B+ tau) - dV/dx f(x, B+ h)
        if status & CONTRACTION_RELAXED:
            relaxed += 1
        else:
            assert vdot_gap <= 1e-9 * (1.0 + np.abs(c) @ np.abs(h)), (k, vdot_gap)
            held += 1
        x = plant.step(x, u)
    assert held > 90 and relaxed == ctl.relaxed


def test_fixed_iteration_solves_are_near_optimal(falcon_dmpc, build_root):
    for controller in ("nmpc", "dmpc"):
        gen = generated_for(falcon_dmpc, "dmpc-robust-0.7", None, build_root, "dmpc",
                            controller=controller)
        ctl = gen.controller()
        solvers = [ctl.central] if controller == "nmpc" else ctl.subs
        for s in [ctl.central] + ctl.subs:
            s.log = []
        simulate(gen.problem, ctl, RunSettings.from_scenario(gen.problem, gen.scenario, 5.0),
                 gen.ocp)
        costs, optima = [], []
        for s in solvers:
            oracle = InstanceOracle(s.inst, gen.problem.N, gen.problem.nparam,
                                    gen.problem.nweight)
            for entry in s.log:
                costs.append(entry[-1])
                optima.append(oracle.optimum(entry))
        sub = suboptimality(np.array(costs), np.array(optima))
        assert len(sub) >= 50
        assert sub.mean() < 0.01 and sub.min() > -1e-6  # the oracle is the optimum


def test_subproblems_run_in_any_order_through_the_public_api(falcon_dmpc, build_root,
                                                              tmp_path):
    """The parallel DMPC's promise: after prepare, each subsystem solve reads only shared
    data, so any order (or separate cores) gives the same input as the update."""
    gen = generated_for(falcon_dmpc, "dmpc-sine", None, build_root, "dmpc", controller="dmpc")
    lib = build.compile_library(gen.path, tmp_path / "lib")
    src = tmp_path / "order.c"
    src.write_text(r'''
#include <stdio.h>
#include <string.h>
#include "falcon_dmpc.h"
static falcon_dmpc_workspace a, b;
int main(void) {
    double x[6] = {0.5, 0.1, 0.05, 0.2, -0.1, 0.02}, ua[4], ub[4];
    int i, sa, sb;
    falcon_dmpc_setup(&a);
    if (falcon_dmpc_init(&a, 0.0, x, ua) != 0) return 2;
    memcpy(&b, &a, sizeof a);
    x[0] += 0.01;
    sa = falcon_dmpc_update(&a, 0.1, x, ua);
    sb = falcon_dmpc_prepare_subproblems(&b, 0.1, x);
    sb |= falcon_dmpc_yaw_solve(&b, x, -FALCON_DMPC_TAU_MAX, FALCON_DMPC_TAU_MAX);
    sb |= falcon_dmpc_sway_solve(&b, x, -FALCON_DMPC_TAU_MAX, FALCON_DMPC_TAU_MAX);
    sb |= falcon_dmpc_surge_solve(&b, x, -FALCON_DMPC_TAU_MAX, FALCON_DMPC_TAU_MAX);
    sb |= falcon_dmpc_finish_subproblems(&b, ub);
    for (i = 0; i < 4; ++i) if (ua[i] != ub[i]) { printf("differ %d\n", i); return 1; }
    printf("%d %d %.17g\n", sa, sb, ua[0]);
    return 0;
}
''')
    exe = tmp_path / "order"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(gen.path),
                    str(src), str(lib), "-lm", "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    assert out.stdout.split()[:2] == ["0", "0"]


@pytest.mark.slow
def test_generation_is_byte_identical_and_warning_free(falcon_dmpc, tmp_path):
    for controller in ("nmpc", "dmpc", "mdmpc", "bsc", "lmpc"):
        a = build.generate(falcon_dmpc, tmp_path / f"a-{controller}", solver="dmpc",
                           controller=controller)
        b = build.generate(falcon_dmpc, tmp_path / f"b-{controller}", solver="dmpc",
                           controller=controller)
        for f in sorted(a.path.iterdir()):
            assert f.read_bytes() == (b.path / f.name).read_bytes(), f.name
        for cc in compilers():
            for source in ("falcon_dmpc.c", "falcon_dmpc_model.c"):
                subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                                "-O2", "-c", str(a.path / source), "-I", str(a.path), "-o",
                                str(tmp_path / "x.o")], check=True)
        assert "malloc" not in (a.path / "falcon_dmpc.c").read_text()
        require_tool("cppcheck")
        proc = subprocess.run(["cppcheck", "--enable=warning,portability,performance,style",
                               "--std=c99", "--error-exitcode=1", "-q", "-I", str(a.path),
                               *map(str, sorted(a.path.glob("*.c")))],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        meta = json.loads((a.path / "metadata.json").read_text())
        assert meta["solver"] == "dmpc"


def test_cli_controller_choice_and_errors(build_root):
    from test_cli import cli
    out = json.loads(cli("simulate", DMPC, "--controller", "bsc", "--scenario", "dmpc-sine",
                         "--duration", "2", "--json", build_root=build_root).stdout)
    assert out["controller"] == "bsc" and out["solver"] == "dmpc" and out["tracked"]
    bad = cli("simulate", ROOT / "examples" / "falcon_cgmres.py", "--controller", "dmpc",
              check=False)
    assert bad.returncode == 2 and "needs an input allocation" in bad.stderr
    bad = cli("simulate", DMPC, "--backend", "ipopt", check=False)
    assert bad.returncode != 0 and "report dmpc" in bad.stderr


@pytest.mark.parametrize("controller", ["nmpc", "dmpc", "mdmpc", "bsc", "lmpc"])
def test_fuzzed_api_under_sanitizers(falcon_dmpc, build_root, tmp_path, controller):
    """The seeded random driver: NaN/Inf/huge states, parameters and weights, times going
    back, arbitrary solver states; the input stays finite and inside the bounds."""
    from codegen.check.harness import build_harness
    from test_firmware import SANITIZE
    gen = generated_for(falcon_dmpc, "dmpc-sine", None, build_root, "dmpc",
                        controller=controller)
    h = build_harness(gen, build_root, c_flags=SANITIZE, ld_flags="-fsanitize=address,undefined")
    counts = h.fuzz(5, 1500, tmp_path)
    assert counts["violations"] == 0 and counts["updates"] > 1000


def test_float_build_tracks_like_double(falcon_dmpc, build_root):
    """nmpc/dmpc: the float closed loop stays within 1e-3 of the double one. mdmpc: its
    contraction bound is a discontinuous decision (which side of the constraint, relaxed or
    not), so float and double runs part ways; both track, with comparable MSE."""
    from codegen.check.verify import float_against_double
    for controller in ("nmpc", "dmpc", "mdmpc"):
        r = float_against_double(falcon_dmpc, "dmpc-robust-1.3", None, 20.0, None, build_root,
                                 "dmpc", {"controller": controller})
        assert r["passed"] and r["float"]["tracked"], r["failures"]
        if controller != "mdmpc":
            assert max(r["max_abs_state_dev"].values()) < 1e-3
        for k in ("X", "Y"):
            assert r["float"]["mse"][k] < 1.5 * r["double"]["mse"][k]


def test_cortex_m_builds_without_heap_or_stdio(falcon_dmpc, tmp_path):
    from codegen.studies.firmware import TARGETS, arm_available, arm_size
    require(arm_available(), INSTALL["arm-none-eabi-gcc"])
    for controller in ("dmpc", "mdmpc"):
        for single in (False, True):
            out = tmp_path / f"{controller}{single}"
            build.generate(falcon_dmpc, out, solver="dmpc", controller=controller,
                           single_precision=single)
            for f in ("falcon_dmpc.c", "falcon_dmpc_model.c"):
                subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror",
                                "-Wdouble-promotion", "-Wfloat-conversion", "-c",
                                str(out / f), "-I", str(out), "-o", str(tmp_path / "x.o")],
                               check=True)
            for target in TARGETS:
                r = arm_size(out, "falcon_dmpc", target, "-Os", single,
                             tmp_path / f"w{controller}{single}{target}")
                assert r["forbidden_symbols"] == [] and r["data"] == 0 and r["bss"] == 0, r


def test_update_instructions_do_not_depend_on_the_data(falcon_dmpc, build_root):
    """constant_time (the default): every backtracking trial is evaluated, so only libm's
    argument-dependent sin/cos cost varies."""
    require_tool("valgrind")
    from codegen.studies.firmware import per_update_instructions
    from codegen.check.harness import build_harness
    for controller in ("nmpc", "mdmpc"):
        gen = generated_for(falcon_dmpc, "dmpc-robust-1.3", None, build_root, "dmpc",
                            controller=controller)
        h = build_harness(gen, build_root)
        settings = RunSettings.from_scenario(gen.problem, gen.scenario, 10.0)
        total, libm = per_update_instructions(h, settings, build_root / "ct-dmpc" / controller)
        own = total - libm
        assert total.size == 100
        assert (own.max() - own.min()) / np.median(own) < 0.01


@pytest.mark.slow
def test_report_dmpc_without_timing(falcon_dmpc, build_root):
    from codegen.studies.dmpc_tables import dmpc_report
    text = dmpc_report(falcon_dmpc, ["dmpc-robust-0.7"], [5], build_root, "test",
                       no_timing=True)
    assert text.count("| dmpc-robust-0.7 |") == 4
    assert "## Suboptimality" in text and "| mdmpc | surge, sway, yaw |" in text
    assert "relaxed" in text


def test_nmpc_chatter_with_the_lighter_plant_is_the_ocp_not_the_solver(falcon_dmpc, build_root):
    """dmpc-robust-0.7: the centralized NMPC's surge force alternates between the thruster
    limits every sample (the dissertation's weights, Q/R ~ 1e9, are near dead-beat, and the
    plant is 30 % lighter than the model). Solving each OCP further changes nothing, so this
    is the closed loop of the exact NMPC, not an artefact of the fixed iteration counts."""
    from codegen.studies.dmpc_tables import _input_variation
    variation = {}
    for extra in ({}, {"sqp_iterations": 8, "qp_iterations": 25}):
        gen = generated_for(falcon_dmpc, "dmpc-robust-0.7", None, build_root, "dmpc",
                            controller="nmpc", **extra)
        run = simulate(gen.problem, gen.controller(),
                       RunSettings.from_scenario(gen.problem, gen.scenario, 10.0), gen.ocp)
        variation[bool(extra)] = _input_variation(run, 3.0)
    assert variation[False] > 500.0
    assert variation[True] == pytest.approx(variation[False], rel=0.05)
