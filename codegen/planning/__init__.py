"""The path planner of dissertation chapter 3: receding-horizon minimum-curvature splines in
a sensed corridor, its Python reference, its generated C and their checks."""

from .planner import Corridor, Planner, PlanningProblem, ReferencePlanner  # noqa: F401
