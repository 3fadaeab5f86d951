"""Generation-time settings of the distributed NMPC family and its preset."""

from __future__ import annotations

from dataclasses import dataclass

from ...errors import ProblemError, UsageError
from ..base import setting, validate_settings
from .horizon_sqp import SqpSettings

CONTROLLERS = ("nmpc", "dmpc", "mdmpc", "bsc", "lmpc")


@dataclass(frozen=True)
class DmpcOptions:
    controller: str = setting("dmpc", "centralized NMPC, parallel DMPC, sequential mDMPC, "
                              "the auxiliary law alone, or Lyapunov-based MPC (the centralized "
                              "NMPC with the contraction constraint)", kind="choice",
                              choices=CONTROLLERS)
    sqp_iterations: int = setting(2, "SQP iterations per subproblem (or centralized) update",
                                  kind="integer", minimum=1, c="SQP_ITERATIONS")
    init_iterations: int = setting(20, "SQP iterations of the centralized solve at init",
                                   kind="integer", minimum=1, c="INIT_ITERATIONS")
    qp_iterations: int = setting(15, "interior-point iterations per box QP", kind="integer",
                                 minimum=1, c="QP_ITERATIONS")
    backtracks: int = setting(8, "step halvings per SQP iteration, at most", kind="integer",
                              minimum=0, c="BACKTRACKS")
    armijo: float = setting(1e-4, "sufficient decrease J(V + a d) <= J(V) + armijo a g'd",
                            minimum=0, maximum=0.5, open_min=True, open_max=True, c="ARMIJO")
    fraction: float = setting(0.995, "fraction to the boundary of the interior-point steps",
                              minimum=0, maximum=1, open_min=True, open_max=True,
                              c="FRACTION")
    regularization: float = setting(1e-9, "added to the QP Hessian's diagonal, relative to "
                                    "its largest entry", minimum=0, maximum=1, open_max=True,
                                    c="REGULARIZATION")
    margin: float = setting(1e-6, "decisions stay this fraction of the bound width inside",
                            minimum=0, maximum=0.01, open_min=True, open_max=True, c="MARGIN")
    # C: evaluate every backtracking trial (the first acceptable one is taken), so that the
    # instructions of an update do not depend on the data (same results, more work)
    constant_time: bool = setting(True, "evaluate every backtracking trial (constant-time "
                                  "updates)", kind="bool", c="CONSTANT_TIME")

    def validated(self, problem) -> "DmpcOptions":
        if self.controller not in CONTROLLERS:
            raise UsageError(f"controller {self.controller!r}: choose one of "
                             + ", ".join(CONTROLLERS))
        validate_settings(self)
        if self.controller in ("mdmpc", "bsc", "lmpc") and problem.auxiliary is None:
            raise ProblemError(f"controller {self.controller}: needs an auxiliary law "
                               "(problem.set_auxiliary_law(law, lyapunov))")
        first = [c.name for c in problem.general_constraints if c.stage == "first"]
        if first and self.controller == "bsc":
            raise ProblemError(f"constraint {first[0]!r}: first-stage constraints are taken by "
                               "the controllers that solve a horizon problem (nmpc, lmpc, "
                               "dmpc, mdmpc), not by the auxiliary law alone (bsc)")
        return self

    @property
    def sqp(self) -> SqpSettings:
        return SqpSettings(self.qp_iterations, self.backtracks, self.armijo, self.fraction,
                           self.regularization, self.margin)


PRESETS = {"default": DmpcOptions()}
DEFAULT_PRESET = "default"
