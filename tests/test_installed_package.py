"""The installed package (a wheel, not the checkout) carries its templates and generates."""

import os
import subprocess
import sys

import pytest

from conftest import FALCON, ROOT


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                            "-w", str(tmp / "dist"), str(ROOT)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stdout + build.stderr
    wheel = next((tmp / "dist").glob("nmpc_codegen-*.whl"))
    target = tmp / "site"
    inst = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--target",
                           str(target), str(wheel)], capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout + inst.stderr
    return target


def test_wheel_contains_templates_and_harness(installed):
    assert (installed / "codegen" / "templates" / "cgmres" / "solver.c.j2").is_file()
    assert (installed / "codegen" / "harness" / "main.cpp").is_file()


def test_installed_package_generates_and_compiles(installed, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(installed)}
    where = subprocess.run([sys.executable, "-c", "import codegen; print(codegen.__file__)"],
                           capture_output=True, text=True, cwd=tmp_path, env=env, check=True)
    assert where.stdout.strip().startswith(str(installed)), where.stdout
    out = tmp_path / "falcon_cgmres"
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "build", str(FALCON), "-o",
                           str(out), "--build-dir", str(tmp_path / "cache")],
                          capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    assert (out / "falcon_cgmres.h").exists()
    committed = ROOT / "generated" / "falcon_cgmres"
    assert (out / "falcon_cgmres.c").read_bytes() == (committed / "falcon_cgmres.c").read_bytes()
