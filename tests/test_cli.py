"""The command-line workflow of SPEC 2: build --run, simulate, verify."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import FALCON, ROOT, UNICYCLE, cli


def test_build_run_prints_metrics_and_writes_plot(tmp_path, build_root):
    out = tmp_path / "falcon_cgmres"
    proc = cli("build", FALCON, "-o", out, "--run", "--duration", "8", build_root=build_root)
    assert (out / "falcon_cgmres.c").exists() and (out / "CMakeLists.txt").exists()
    assert "-Werror" in proc.stdout
    assert "C closed loop, scenario circle, 80 samples: tracked yes" in proc.stdout
    assert "MSE X" in proc.stdout and "sizeof(falcon_cgmres_workspace) = " in proc.stdout
    plot = tmp_path / "falcon_cgmres-circle.png"
    assert plot.exists() and plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("backend", ["python", "c"])
def test_simulate_json_csv_plot(tmp_path, build_root, backend):
    csv, png = tmp_path / "run.csv", tmp_path / "run.png"
    proc = cli("simulate", FALCON, "--scenario", "sine", "--backend", backend, "--horizon", "5",
               "--duration", "6", "--x0", "0.3,0,0,0,0,0", "--csv", csv, "--plot", png,
               "--json", build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["backend"] == backend and report["horizon"] == 5 and report["steps"] == 60
    assert set(report["mse"]) == {"X", "Y", "psi"}
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (61, 1 + 6 + 3 + 6 + 2)
    assert png.exists()


def test_simulate_backends_agree(build_root):
    runs = [json.loads(cli("simulate", FALCON, "--scenario", "eight", "--backend", b,
                           "--duration", "5", "--json", build_root=build_root).stdout)
            for b in ("python", "c")]
    assert runs[0]["mse"] == runs[1]["mse"]


@pytest.mark.fast
def test_verify_json_has_the_report_fields(build_root):
    proc = cli("verify", FALCON, "--scenario", "circle", "--duration", "5", "--json",
               build_root=build_root)
    report = json.loads(proc.stdout)
    for key in ("max_rel_step_dev", "max_rel_state_dev", "max_rel_input_dev", "tracked", "mse",
                "max_abs_input", "steps", "status_counts"):
        assert key in report, key
    assert set(report["mse"]) == {"X", "Y", "psi"}
    assert set(report["max_abs_input"]) == {"Fu", "Fv", "Fr"}
    assert report["passed"] and report["steps"] == 50


@pytest.mark.fast
@pytest.mark.parametrize("tolerance", ["-1", "nan", "0", "inf"])
def test_verify_refuses_a_tolerance_that_means_nothing(tolerance):
    proc = cli("verify", FALCON, "--tolerance", tolerance, check=False)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--tolerance" in proc.stderr


@pytest.mark.fast
def test_unknown_scenario_is_a_clear_error(build_root):
    proc = cli("simulate", FALCON, "--scenario", "square", build_root=build_root, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("nmpc-codegen simulate: error: unknown scenario 'square'; "
                                   "problem 'falcon_cgmres' has: circle, sine, eight")


@pytest.mark.fast
def test_help_lists_options_with_defaults():
    top = cli("--help").stdout
    for command in ("build", "simulate", "verify"):
        assert command in top
    sim = " ".join(cli("simulate", "--help").stdout.split())
    for option in ("--scenario", "--backend", "--horizon", "--duration", "--x0", "--csv",
                   "--plot", "--preset", "--json"):
        assert option in sim
    assert "default: python" in sim
    assert cli("--version").stdout.startswith("nmpc-codegen ")


@pytest.mark.fast
def test_help_states_the_real_defaults():
    """Every default the help shows is the one the command uses; the preset and controller
    help names each family's real default."""
    import argparse

    from codegen import solvers
    from codegen.cli import _SUBPARSERS, parser
    parser()
    for name, sub in _SUBPARSERS.items():
        text = " ".join(sub.format_help().split())
        for action in sub._actions:
            if action.default in (None, False, [], argparse.SUPPRESS) or not action.help:
                continue
            assert f"(default: {action.default})" in text, (name, action.dest)
        if any(a.dest == "preset" for a in sub._actions):
            for fam in solvers.families():
                assert f"{fam.name}: {', '.join(fam.presets)} (default {fam.default_preset})" \
                    in text, (name, fam.name)
    from codegen.build import prepare
    from conftest import _falcon
    family, preset, _, _ = prepare(_falcon())
    assert preset == family.default_preset == "gauss-newton"


@pytest.mark.fast
@pytest.mark.parametrize("args", [
    ("bench", FALCON, "--preset", "robust"),      # bench measures --presets
    ("bench", FALCON, "--horizon", "5"),          # bench measures --horizons
    ("report", "oracle", FALCON, "--horizon", "5"),
    ("build", FALCON, "--backend", "c"),
])
def test_options_a_command_does_not_take_are_refused(args):
    proc = cli(*args, check=False)
    assert proc.returncode == 2 and "unrecognized arguments" in proc.stderr


def test_verify_split_and_float_flags(build_root):
    """verify --split: both closed loops through prepare/feedback (no replay); refused with
    --float and with a preset that has no split; verify --float still runs."""
    proc = cli("verify", UNICYCLE, "--split", "--duration", "2", "--json",
               build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["passed"] and report["max_rel_step_dev"] is None
    assert report["max_rel_state_dev"] <= 1e-8 and report["closed_loop_checked"]
    proc = cli("verify", UNICYCLE, "--split", "--float", build_root=build_root, check=False)
    assert proc.returncode == 2 and "--split: not with --float" in proc.stderr
    proc = cli("verify", UNICYCLE, "--split", "--preset", "robust", build_root=build_root,
               check=False)
    assert proc.returncode == 1 and "split_update: only for step = gauss_newton" in proc.stderr
    proc = cli("verify", UNICYCLE, "--float", "--duration", "2", build_root=build_root)
    assert "PASSED" in proc.stdout
