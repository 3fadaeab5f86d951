"""nmpc-codegen: generate allocation-free C for fast NMPC from a Python problem description."""

from .dsl import Problem, Scenario
from .errors import BuildError, NmpcError, ProblemError, UsageError

__version__ = "0.1.0"

__all__ = ["Problem", "Scenario", "NmpcError", "ProblemError", "UsageError", "BuildError",
           "__version__"]
