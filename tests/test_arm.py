"""ARM: Cortex-M builds without heap or stdio, the harness under qemu-user reproducing the
x86 closed loop, and constant instruction counts per update."""

import subprocess

import numpy as np
import pytest

from codegen.build import generate
from codegen.check.closed_loop import RunSettings, reference_state
from codegen.studies.firmware import TARGETS, arm_available, arm_size, per_update_instructions
from codegen.check.harness import armhf_available, build_arm_harness, build_harness
from codegen.check.metrics import max_rel_dev
from codegen.check.verify import generated_for, run_c
from conftest import INSTALL, require, require_tool


@pytest.mark.slow
def test_cortex_m_builds_without_heap_or_stdio(falcon, tmp_path):
    require(arm_available(), INSTALL["arm-none-eabi-gcc"])
    workspace = {}
    for single in (True, False):
        out = tmp_path / f"gen{single}"
        generate(falcon, out, single_precision=single)
        for target in TARGETS:
            for opt in ("-Os", "-O2"):
                r = arm_size(out, falcon.name, target, opt, single,
                             tmp_path / f"{single}{target}{opt}")
                assert r["forbidden_symbols"] == [], r
                assert r["data"] == 0 and r["bss"] == 0  # no global mutable state
                assert r["text"] > 0
                workspace[single] = r["workspace_bytes"]
    # the workspace is reals and pointers/ints: float shrinks it to about half
    assert 0.45 < workspace[True] / workspace[False] < 0.55


@pytest.mark.parametrize("extra", [{}, {"stagewise": True}])
def test_default_firmware_fits_16_kib(falcon, tmp_path, extra):
    """Issue 19's flash and RAM budget: the default solver, Falcon at N = 10, float,
    Cortex-M4F -Os (which compiles the folder's looped layout), and the stagewise-only
    folder: the objects' code at most 16 KiB, the workspace 8 KiB."""
    require(arm_available(), INSTALL["arm-none-eabi-gcc"])
    assert falcon.N == 10
    out = tmp_path / "gen"
    generate(falcon, out, single_precision=True, **extra)
    r = arm_size(out, falcon.name, "cortex-m4f", "-Os", True, tmp_path / "m4f")
    assert r["text"] <= 16384, r
    assert r["workspace_bytes"] <= 8192, r
    assert r["forbidden_symbols"] == [] and r["data"] == 0 and r["bss"] == 0


@pytest.mark.parametrize("single", [False, True])
def test_qemu_arm_reproduces_the_x86_closed_loop(falcon, build_root, single):
    """float: bit for bit (the same float libm results); double: within 1e-6 relative (glibc's
    x86-64 sin/cos take an FMA path, armhf's do not: last-bit differences, which the forward
    differences divide by fd_step; measured 4e-8 to 5e-7, see docs/firmware.md)."""
    require(armhf_available(), INSTALL["qemu-arm"])
    gen = generated_for(falcon, "circle", "robust", build_root, single_precision=single)
    settings = RunSettings.from_scenario(falcon, gen.scenario)
    arm_h = build_arm_harness(gen, build_root)
    work = build_root / "runs" / "qemu-test" / str(single)
    work.mkdir(parents=True, exist_ok=True)
    arm, x86 = arm_h.closed_loop(settings, work), run_c(gen, settings, build_root)
    if single:
        np.testing.assert_array_equal(arm.x, x86.x)
    else:
        assert max_rel_dev(arm.x, x86.x) < 1e-6
    assert np.array_equal(arm.status, x86.status)


def test_qemu_arm_size_optimized_default_reproduces_the_x86_closed_loop(falcon, build_root):
    """The firmware configuration: the default folder in float built for size (-Os, which
    compiles its looped layout) on 32-bit ARM, against the x86 -O2 build (the straight-line
    layout): the same closed loop to the bit."""
    require(armhf_available(), INSTALL["qemu-arm"])
    gen = generated_for(falcon, "eight", None, build_root, single_precision=True)
    settings = RunSettings.from_scenario(falcon, gen.scenario, duration=6.0)
    arm_h = build_arm_harness(gen, build_root, c_flags="-Os -ffp-contract=off")
    symbols = subprocess.run(["arm-linux-gnueabihf-nm", str(arm_h.executable)],
                             capture_output=True, text=True, check=True).stdout
    assert "falcon_cgmres_stage_lin" in symbols and "falcon_cgmres_residual_lin" not in symbols
    work = build_root / "runs" / "qemu-test" / "size"
    work.mkdir(parents=True, exist_ok=True)
    arm, x86 = arm_h.closed_loop(settings, work), run_c(gen, settings, build_root)
    np.testing.assert_array_equal(arm.x, x86.x)
    np.testing.assert_array_equal(arm.u, x86.u)
    assert np.array_equal(arm.status, x86.status)


@pytest.mark.parametrize("preset,scenario,offset", [
    (None, "circle", None), (None, "eight", [0.3, 0.3, 3.0, 0, 0, 0]),
    ("robust", "eight", [0.3, 0.3, 3.0, 0, 0, 0])])
def test_generated_code_is_constant_time(falcon, build_root, tmp_path, preset, scenario, offset):
    """Instructions of every update of a closed loop: the generated code varies by less than
    1% (libm's sin/cos, whose cost depends on the argument, are reported apart); the default
    solver and the robust C/GMRES."""
    require_tool("valgrind")
    gen = generated_for(falcon, scenario, preset, build_root)
    h = build_harness(gen, build_root)
    x0 = None if offset is None else reference_state(falcon, gen.scenario, 0.0) + offset
    total, libm = per_update_instructions(h, RunSettings.from_scenario(falcon, gen.scenario,
                                                                       x0=x0), tmp_path)
    assert total.size == 400
    own = total - libm
    assert np.all(libm > 0)
    assert (own.max() - own.min()) / np.median(own) < 0.01
