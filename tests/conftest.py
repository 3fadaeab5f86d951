"""Shared fixtures: the Falcon problem, and one build cache for the whole session."""

import os
import shutil
import sys
from functools import lru_cache
from pathlib import Path

import pytest

from codegen.loader import load_problem

ROOT = Path(__file__).resolve().parent.parent
FALCON = ROOT / "examples" / "falcon_cgmres.py"
UNICYCLE = ROOT / "examples" / "unicycle_cgmres.py"
sys.path.insert(0, str(ROOT / "examples"))  # tests build variants from examples/falcon_model.py


@lru_cache(maxsize=None)
def _falcon():
    return load_problem(FALCON)


@pytest.fixture(scope="session")
def falcon():
    """The Falcon C/GMRES problem of examples/falcon_cgmres.py (N = 10)."""
    return _falcon()


@pytest.fixture(scope="session")
def unicycle_problem():
    """The unicycle problem of examples/unicycle_cgmres.py (no parameters, no disturbances)."""
    return load_problem(UNICYCLE)


@pytest.fixture(scope="session")
def build_root(tmp_path_factory):
    """Compiled harnesses are reused across tests (set NMPC_CODEGEN_BUILD_DIR to keep them)."""
    env = os.environ.get("NMPC_CODEGEN_BUILD_DIR")
    return Path(env) if env else tmp_path_factory.mktemp("nmpc-build")


def compilers():
    return [cc for cc in ("gcc", "clang") if shutil.which(cc)]
