"""Solver registry: each solver is one module here plus one template folder.

A solver module provides PRESETS, DEFAULT_PRESET, options_for(problem, preset, **overrides),
controller(problem, options, ocp, scenario) (the Python reference), generated_files(...) and
harness_files(...) (the C sources and the harness binding)."""

from ..errors import UsageError
from . import cgmres, dmpc

SOLVERS = {"cgmres": cgmres, "dmpc": dmpc}


def get(name: str):
    if name not in SOLVERS:
        raise UsageError(f"unknown solver {name!r}; available: " + ", ".join(SOLVERS))
    return SOLVERS[name]
