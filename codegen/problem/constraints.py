"""Constraint declarations: the one place where a problem says what must hold.

Every constraint is `lower <= g <= upper` entrywise (an equality when lower == upper) on one
set of stages:

    "path"      g(x_i, u_i, params, ref_i) at every stage i = 0..N-1
    "first"     g(x_0, u_0, params, ref_0) at the first stage only (e.g. a Lyapunov
                contraction constraint)
    "terminal"  g(x_N, params, ref_N) at the end of the horizon (no inputs there)

hard (the solver keeps it) or soft with a weight (violations are penalized, so an infeasible
start or a disturbance can never make the solver fail). An input bound is the box case: the
expression is one input, on the path, hard. Solver families say which cases they take.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

STAGES = ("path", "first", "terminal")


@dataclass(frozen=True)
class Constraint:
    name: str
    expr: ca.SX                 # column of the constrained expressions
    lower: tuple[float, ...]    # one per entry; -inf: no lower bound
    upper: tuple[float, ...]    # one per entry; +inf: no upper bound
    stage: str = "path"
    soft: float | None = None   # penalty weight of a soft constraint; None: hard
    input_index: int | None = None  # the box case: the bounds of this input
    scale: float = 1.0          # the unit of the margin of a hard constraint's barrier
    barrier: float = 1e-2       # the weight of a hard constraint's barrier

    @property
    def size(self) -> int:
        return len(self.lower)

    @property
    def is_input_box(self) -> bool:
        return self.input_index is not None

    @property
    def is_equality(self) -> bool:
        return any(lo == hi for lo, hi in zip(self.lower, self.upper))

    @property
    def is_hard_equality(self) -> bool:
        """Every entry an equality, hard: kept by the Riccati sweep's stage equations, not a
        cost term (derive/constraints.py)."""
        return self.soft is None and not self.is_input_box and \
            all(lo == hi for lo, hi in zip(self.lower, self.upper))

    @property
    def kind(self) -> str:
        """What a solver family must support to take this constraint."""
        if self.is_input_box:
            return "input_box"
        return ("equality" if self.is_equality else f"{self.stage}_inequality") + (
            "_soft" if self.soft is not None else "")

    def describe(self) -> str:
        bounds = ", ".join(_interval(lo, hi) for lo, hi in zip(self.lower, self.upper))
        where = "" if self.is_equality and self.size == 1 else "in "
        return (f"{self.name}: {self.stage} {'soft (weight %g)' % self.soft if self.soft else 'hard'}"
                f" constraint {where}{bounds}")


def _interval(lo: float, hi: float) -> str:
    if lo == hi:
        return f"= {lo:g}"
    left = "(-inf" if math.isinf(lo) else f"[{lo:g}"
    right = "inf)" if math.isinf(hi) else f"{hi:g}]"
    return f"{left}, {right}"
