"""Load a problem description file (a Python file defining `problem` or `make_problem()`)."""

from __future__ import annotations

import importlib.util
import sys
import traceback
from pathlib import Path

from ..errors import NmpcError, ProblemError, UsageError
from .declarations import Problem


def _user_error(path: Path, exc: BaseException) -> ProblemError:
    """The user's own frame and message in one line: `file:line: Type: first line`."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if Path(f.filename).resolve() == path.resolve()]
    where = f"{path}:{frames[-1].lineno}" if frames else str(path)
    text = str(exc).strip()
    first = text.splitlines()[0] if text else ""
    if len(first) > 300:
        first = first[:300] + "..."
    return ProblemError(f"{where}: {type(exc).__name__}" + (f": {first}" if first else ""))


def load_module(path: str | Path, pick=None):
    """Execute a description file as a module (its folder importable while it runs) and
    return pick(module) (the module itself without `pick`), computed while the folder is still
    importable; an error in the user's code names the file and line, not our internals."""
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"problem file {path}: not found")
    name = f"nmpc_problem_{abs(hash(str(path.resolve())))}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise UsageError(f"problem file {path}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent.resolve()))
    try:
        try:
            spec.loader.exec_module(module)
            return pick(module) if pick is not None else module
        except NmpcError:
            raise
        except Exception as exc:  # the user's code: say where, not our internals
            raise _user_error(path, exc) from None
    finally:
        sys.path.pop(0)


def _problem_of(module):
    problem = getattr(module, "problem", None)
    if problem is None and callable(getattr(module, "make_problem", None)):
        problem = module.make_problem()
    return problem


def load_problem(path: str | Path) -> Problem:
    path = Path(path)
    problem = load_module(path, _problem_of)
    if not isinstance(problem, Problem):
        raise ProblemError(f"problem file {path}: define `problem = Problem(...)` (or a "
                           "function make_problem() returning one)")
    if isinstance(problem.solver_settings, Path) and not problem.solver_settings.is_absolute():
        problem.solver_settings = path.parent / problem.solver_settings
    return problem
