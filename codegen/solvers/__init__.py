"""Solver registry: each solver is one module here plus one template folder.

A solver module provides PRESETS, DEFAULT_PRESET, options_for(problem, preset, **overrides),
controller(problem, options, ocp, scenario) (the Python reference), generated_files(...) and
harness_files(...) (the C sources and the harness binding)."""

from ..errors import UsageError
from . import cgmres, dmpc

SOLVERS = {"cgmres": cgmres, "dmpc": dmpc}


def default_for(problem) -> str:
    """The solver of a problem when none is named: the distributed solvers for a problem
    that declares an input allocation, C/GMRES otherwise."""
    return "dmpc" if problem.allocation is not None else "cgmres"


def get(name: str):
    if name not in SOLVERS:
        raise UsageError(f"unknown solver {name!r}; available: " + ", ".join(SOLVERS))
    return SOLVERS[name]
