"""Lexicographic MPC (LO-MOMPC, dissertation Algorithm 4) as generated C over two generated
solvers, and its Python reference.

J1 <= J1* + epsilon couples every stage of the horizon, so no stage-wise Newton step takes it
(docs/lo_mompc.md). Where the problem is locally convex its solution is that of objective 2
plus w times objective 1 for the multiplier w of the bound, so the second solve is a search
over w, each trial an update of a
generated solver of that weighted problem (w one of its parameters): every update

1. the first solver (objective 1) updates; J1* = J1 of its plan, epsilon = rel |J1*| + abs;
2. `trials` instances of the weighted solver update: the first from the first solver's plan
   of the last update, at the last chosen w; the others from the chosen plan of the last
   update, w multiplied or divided by `step` until J1 <= J1* + epsilon is bracketed, then
   bisected in log w;
3. the input of the trial of least J2 among those meeting the bound is returned, its plan
   shared by the searching instances for the next update; if none meets it, the first
   solver's (FALLBACK), which does, and w grows by `step`.

So the returned plan meets the bound at every update by construction (J1* being J1 of the
first solver's plan, not the exact optimum: docs/lo_mompc.md measures both), with fixed work (one
update of the first solver, `trials` of the second, `trials + 1` evaluations of the
objectives). The generated folder (codegen.build.generate_lexicographic) holds both solver
folders, the objectives by CasADi and the driver (templates/lexicographic);
`LexicographicReference` is the same algorithm over the two solvers' Python references, and
codegen.check.lexicographic binds the C for the closed-loop checks."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ProblemError, UsageError
from ..problem import Problem
from ..status import (BAD_ARGUMENT, BAD_TIME, DIVERGED, FALLBACK, NO_REFERENCE,
                      NONFINITE_INPUT, NOT_INITIALIZED, OK)

REFUSED = BAD_TIME | NONFINITE_INPUT | NOT_INITIALIZED | BAD_ARGUMENT | NO_REFERENCE


@dataclass(frozen=True)
class LexicographicSettings:
    """The search of the multiplier; the tolerance epsilon = relative |J1*| + absolute (the
    text leaves it open: docs/lo_mompc.md)."""
    trials: int = 5
    step: float = 4.0
    weight_initial: float = 1.0
    weight_min: float = 1e-3
    weight_max: float = 1e7
    relative_tolerance: float = 0.01
    absolute_tolerance: float = 0.1
    # Newton steps of the weighted solver per update: its stage cost is stiff where w is
    # large, and 4 steps leave the surge oscillating there (docs/lo_mompc.md)
    second_iterations: int = 8
    # the first solver's Newton steps per update (0: its problem's own setting)
    first_iterations: int = 0
    weight: str = "lexicographic_weight"

    def validated(self) -> "LexicographicSettings":
        if not (isinstance(self.trials, int) and self.trials >= 2):
            raise UsageError(f"lexicographic trials = {self.trials!r}: an integer >= 2 (one "
                             "from the first solver's plan, at least one search trial)")
        if not (math.isfinite(self.step) and self.step > 1.0):
            raise UsageError(f"lexicographic step = {self.step!r}: a finite factor > 1")
        if not (0.0 < self.weight_min <= self.weight_initial <= self.weight_max
                and math.isfinite(self.weight_max)):
            raise UsageError("lexicographic weights: need 0 < weight_min <= weight_initial <= "
                             f"weight_max < inf, got {self.weight_min}, "
                             f"{self.weight_initial}, {self.weight_max}")
        for name in ("relative_tolerance", "absolute_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise UsageError(f"lexicographic {name} = {v!r}: finite and >= 0")
        if not (isinstance(self.first_iterations, int) and self.first_iterations >= 0):
            raise UsageError(f"lexicographic first_iterations = {self.first_iterations!r}: "
                             "an integer >= 0 (0: the first problem's own setting)")
        if not (isinstance(self.second_iterations, int) and self.second_iterations >= 1):
            raise UsageError(f"lexicographic second_iterations = {self.second_iterations!r}: "
                             "an integer >= 1")
        return self


def objectives_function(primary: Problem, secondary: Problem,
                        name: str = "lexicographic") -> ca.Function:
    """(U, x0) -> (J1, J2): the two objectives of a plan by single shooting, without barrier
    or penalty terms, at the problems' default parameters and weights."""
    from ..derive import OcpFunctions
    n = primary.N * primary.nu
    U, x0 = ca.SX.sym("U", n), ca.SX.sym("x0", primary.nx)
    costs = []
    for pr in (primary, secondary):
        ocp = OcpFunctions(pr, hard_terms=False)
        costs.append(ocp.cost(U, x0, ca.DM.zeros(0, 1), pr.prediction_step,
                              pr.default_parameters(), pr.default_weights()))
    return ca.Function(f"{name}_objectives", [U, x0], costs, ["U", "x0"], ["J1", "J2"])


def check_pair(primary: Problem, weighted: Problem, secondary: Problem, weight: str) -> None:
    """The three problems must describe one vehicle and horizon; the weighted one carries the
    multiplier as a parameter."""
    for other in (weighted, secondary):
        for what in ("state_names", "input_names"):
            if list(getattr(primary, what)) != list(getattr(other, what)):
                raise ProblemError(f"lexicographic MPC: {primary.name} and {other.name} differ "
                                   f"in {what.replace('_', ' ')}")
        if other.N != primary.N or other.prediction_step != primary.prediction_step \
                or other.sample_time != primary.sample_time:
            raise ProblemError(f"lexicographic MPC: {primary.name} and {other.name} differ in "
                               "horizon, prediction step or sample time")
        bounds = [(i.lower, i.upper) for i in other.input_specs]
        if bounds != [(i.lower, i.upper) for i in primary.input_specs]:
            raise ProblemError(f"lexicographic MPC: {primary.name} and {other.name} differ in "
                               "their input bounds")
    if primary.nref or weighted.nref or secondary.nref:
        raise ProblemError("lexicographic MPC: reference signals are not taken (the objectives "
                           "are evaluated without them); put the path in the problems")
    if weight not in [p.name for p in weighted.parameter_specs]:
        raise ProblemError(f"lexicographic MPC: {weighted.name} has no parameter {weight!r} "
                           "(the multiplier of objective 1 in its cost)")


@dataclass
class Lexicographic:
    """A lexicographic MPC declared in a problem file (`lexicographic = Lexicographic(...)`):
    objective 1's problem, the weighted problem (objective 2 plus the parameter `settings.weight`
    times objective 1) and objective 2's (for J2), on one vehicle and horizon."""
    primary: Problem
    weighted: Problem
    secondary: Problem
    name: str
    settings: LexicographicSettings = field(default_factory=LexicographicSettings)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ProblemError(f"Lexicographic name {self.name!r}: a C identifier")
        for role in ("primary", "weighted", "secondary"):
            if not isinstance(getattr(self, role), Problem):
                raise ProblemError(f"Lexicographic {role}: a Problem, got "
                                   f"{type(getattr(self, role)).__name__}")
        self.settings.validated()
        check_pair(self.primary, self.weighted, self.secondary, self.settings.weight)
        if self.name in (self.primary.name, self.weighted.name):
            raise ProblemError(f"Lexicographic name {self.name!r}: a solver's name")


def load_lexicographic_file(path: str | Path) -> Lexicographic:
    """The `lexicographic` declaration of a problem file."""
    from ..problem.loader import load_module
    decl = load_module(path, lambda m: getattr(m, "lexicographic", None))
    if not isinstance(decl, Lexicographic):
        raise ProblemError(f"problem file {path}: define `lexicographic = Lexicographic(...)` "
                           "(objective 1's problem, the weighted one, objective 2's) for the "
                           "lexicographic controller")
    return decl


@dataclass
class LexicographicFolder:
    """A generated lexicographic folder: `path`/<first>/, `path`/<second>/, the driver."""
    path: Path
    name: str
    first: object      # build.Generated of objective 1
    second: object     # build.Generated of objective 2 plus w times objective 1
    objectives: ca.Function
    secondary: Problem   # objective 2's problem (J2)
    settings: LexicographicSettings = field(default_factory=LexicographicSettings)

    def controller(self) -> "LexicographicReference":
        return LexicographicReference(self)


@dataclass
class Decision:
    J1_star: float
    epsilon: float
    J1: float
    J2: float
    J2_first: float
    weight: float
    chosen: int


class LexicographicReference:
    """The driver of the generated C in Python, over the solvers' Python references (the same
    operations in the same order): init(t, x) / update(t, x) -> (u, status)."""

    def __init__(self, folder: LexicographicFolder):
        self.s = folder.settings
        self.first = folder.first.controller()
        self.trial = [folder.second.controller() for _ in range(self.s.trials)]
        self.windex = [p.name for p in folder.second.problem.parameter_specs].index(
            self.s.weight)
        self.objectives = folder.objectives
        self.nu, self.n = folder.first.problem.nu, folder.first.problem.N * \
            folder.first.problem.nu
        self.pd = self.first.pd
        self.weight = self.s.weight_initial
        self.rel, self.abs = self.s.relative_tolerance, self.s.absolute_tolerance
        self.U = np.zeros(self.n)
        self.U_first = np.zeros(self.n)
        self.initialized = False
        self.residual_norm = 0.0
        self.log: list[Decision] = []

    def set_tolerance(self, relative: float, absolute: float) -> int:
        if not (math.isfinite(relative) and math.isfinite(absolute) and relative >= 0.0
                and absolute >= 0.0):
            return BAD_ARGUMENT
        self.rel, self.abs = float(relative), float(absolute)
        return OK

    def _objectives(self, U, x) -> tuple[float, float]:
        J1, J2 = self.objectives(U, x)
        return float(J1), float(J2)

    def _clamp(self, w: float) -> float:
        s = self.s
        return s.weight_min if w < s.weight_min else (s.weight_max if w > s.weight_max else w)

    def _state(self, U, Udot, mu):
        return np.concatenate([U, Udot] + ([mu] if self.pd else []))

    def _sample(self, t, x, first: bool):
        x = np.asarray(x, dtype=float)
        if first:
            u, status = self.first.init(t, x)
        else:
            prev = self.first.get_state()
            u, status = self.first.update(t, x)
        if status & REFUSED:  # the input returned last, not the first solver's
            return (u if first else self.U[:self.nu].copy()), status
        U_first = self.first.get_solution()[0]
        J1_star, J2_first = self._objectives(U_first, x)
        epsilon = self.rel * abs(J1_star) + self.abs
        bound = J1_star + epsilon
        lo = hi = 0.0
        have_lo = have_hi = False
        best = None
        for k, solver in enumerate(self.trial):
            if k == 0 or (not have_lo and not have_hi):
                w = self.weight
            elif not have_hi:
                w = math.exp(lo) * self.s.step
            elif not have_lo:
                w = math.exp(hi) / self.s.step
            else:
                w = math.exp(0.5 * (lo + hi))
            w = self._clamp(w)
            solver.set_parameter(self.windex, w)
            if first:
                ut, st = solver.init(t, x)
            else:
                if k == 0:
                    solver.set_state(prev)
                ut, st = solver.update(t, x)
            J1, J2 = self._objectives(solver.get_solution()[0], x)
            feasible = not st & (DIVERGED | REFUSED) and J1 <= bound and math.isfinite(J2)
            if k >= 1:
                if feasible:
                    hi = hi if have_hi and hi < math.log(w) else math.log(w)
                    have_hi = True
                else:
                    lo = lo if have_lo and lo > math.log(w) else math.log(w)
                    have_lo = True
            if feasible and (best is None or J2 < best[2]):
                best = (k, J1, J2, w, st, np.array(ut, dtype=float))
        if best is not None:
            k, J1, J2, w, status, u = best
            self.weight = self._clamp(w)
            U, Udot = self.trial[k].get_solution()
            mu = self.trial[k].mu.copy() if self.pd else None
            chosen = k
        else:
            self.weight = self._clamp(self.weight * self.s.step)
            U, Udot = U_first.copy(), np.zeros(self.n)
            mu = self.trial[0].mu.copy() if self.pd else None
            status |= FALLBACK
            J1, J2, chosen = J1_star, J2_first, -1
        self.U, self.U_first = U.copy(), U_first.copy()
        state = self._state(U, Udot, mu)
        for k in range(1, self.s.trials):
            if k != chosen:
                self.trial[k].set_state(state)
        self.log.append(Decision(J1_star, epsilon, J1, J2, J2_first, self.weight, chosen))
        return np.array(u, dtype=float), status

    def init(self, t: float, x):
        self.weight = self.s.weight_initial
        self.log.clear()
        u, status = self._sample(t, x, True)
        self.initialized = not status & REFUSED
        return u, status

    def update(self, t: float, x):
        if not self.initialized:
            return self.first.update(t, x)
        return self._sample(t, x, False)

    def get_solution(self) -> np.ndarray:
        return self.U.copy()

    def get_first_solution(self) -> np.ndarray:
        return self.U_first.copy()
