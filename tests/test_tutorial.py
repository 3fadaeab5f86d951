"""docs/tutorial.md cannot rot: every shell command in it runs, every file in it is written,
in order, in a copy of the checkout, and the firmware program it builds runs. Its install
line is the README's test install, which installed the environment running this test: that
environment is linked in as the copy's .venv instead of installed a second time."""

import pytest
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from conftest import ROOT

FENCE = re.compile(r"^```(\w+)(?: file=(\S+))?\n(.*?)^```", re.M | re.S)
README_INSTALL = 'python3 -m venv .venv && .venv/bin/pip install ".[test]"'
RUNNING_VENV = Path(sys.prefix)


def steps():
    text = (ROOT / "docs" / "tutorial.md").read_text()
    for lang, path, body in FENCE.findall(text):
        if path:
            yield ("file", path, body)
        elif lang == "sh":
            for line in body.strip().splitlines():
                yield ("run", line, None)


@pytest.mark.fast
def test_tutorial_has_commands_and_files():
    kinds = [k for k, _, _ in steps()]
    assert kinds.count("run") >= 6 and kinds.count("file") == 2


@pytest.mark.fast
def test_the_tutorials_install_is_the_readmes_test_install():
    """test_tutorial_runs reuses the environment of the README's test command for the
    tutorial's install line only when the two are the same command."""
    assert ("run", README_INSTALL, None) in list(steps())
    readme = (ROOT / "README.md").read_text()
    assert f"{README_INSTALL} && .venv/bin/python -m pytest" in readme


@pytest.mark.slow
def test_tutorial_runs(tmp_path, build_root):
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    work = tmp_path / "checkout"
    for name in files:
        src = ROOT / name
        if src.is_file():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, work / name)
    env = {**os.environ, "NMPC_CODEGEN_BUILD_DIR": str(build_root)}
    outputs = []
    for kind, what, body in steps():
        if kind == "file":
            (work / what).parent.mkdir(parents=True, exist_ok=True)
            (work / what).write_text(body)
            continue
        if what == README_INSTALL and (RUNNING_VENV / "bin" / "nmpc-codegen").exists():
            # The README's own install, which is how this test suite was installed: its
            # environment stands in for a second one (a minute of reinstalling on two cores).
            (work / ".venv").symlink_to(RUNNING_VENV, target_is_directory=True)
            continue
        proc = subprocess.run(["bash", "-c", what], cwd=work, env=env, capture_output=True,
                              text=True)
        assert proc.returncode == 0, f"tutorial command failed: {what}\n{proc.stdout}\n{proc.stderr}"
        outputs.append((what, proc.stdout))
    assert (work / "out" / "unicycle-eight.png").exists()
    assert (work / "out" / "unicycle-verify.png").exists()
    verify = next(out for cmd, out in outputs if " verify " in cmd)
    assert "PASSED" in verify and "oracle" in verify
    robot = next(out for cmd, out in outputs if cmd.startswith("./firmware/build/robot"))
    error = float(re.search(r"position error ([\d.]+) m", robot).group(1))
    assert error < 0.05
    assert (work / "firmware" / "unicycle_runtime" / "unicycle.h").exists()
    assert "unicycle_set_reference" in (work / "firmware" / "unicycle_runtime" /
                                        "unicycle.h").read_text()
