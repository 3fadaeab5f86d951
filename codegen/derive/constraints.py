"""General constraints (everything but the input boxes) as terms of the OCP's costs.

Single shooting leaves the inputs as the only decision variables, so a constraint on states
couples every earlier input; each solver would need its own constrained step. Instead every
constraint becomes a smooth term of the stage cost of the stages it holds on (path: every
stage, first: stage 0, terminal: the terminal cost), and every layer that takes the costs
(the residual, the linearizations, the Riccati stage functions, the cost, the oracle in its
barrier mode, the distributed subproblems) takes the constraints with them, unchanged.

For each finite side of each entry, with the margin z = (upper - g) / scale or
(g - lower) / scale (positive inside):

    hard  barrier * beta(z), beta the relaxed logarithmic barrier (Hauser and Saccon 2006;
          Feller and Ebenbauer 2017): -log z for z > delta, and for z <= delta its
          second-order Taylor expansion at delta, 0.5 ((z - 2 delta) / delta)^2 - 0.5 - log delta.
          Twice continuously differentiable and finite everywhere, so a start or a
          disturbance outside the set is pushed back instead of making the solver fail.
          Inside it is the interior-point barrier of the input bounds: at an active
          constraint the margin is barrier / (the cost's pull on z); the slope at the
          boundary, 2 barrier / delta, is the largest pull it can hold without a violation.
    soft  weight * max(0, -z * scale)^2: the quadratic penalty of a slack, the slack
          eliminated in closed form (min_s weight s^2 subject to g - s <= upper); a violation
          v costs weight * v^2 per second of the horizon, in the units of the stage cost.

An equality (lower == upper) is soft only: weight * (g - value)^2.
"""

from __future__ import annotations

import math

import casadi as ca

from ..problem import Problem
from ..problem.constraints import Constraint

# The relaxed barrier's switch point in units of the constraint's scale.
RELAX = 1e-3


def sides(c: Constraint):
    """(entry, sign, bound) of every finite side: the margin is sign * (bound - g)."""
    for k, (lo, hi) in enumerate(zip(c.lower, c.upper)):
        if lo == hi:
            yield k, 0, lo
            continue
        if math.isfinite(hi):
            yield k, 1, hi
        if math.isfinite(lo):
            yield k, -1, lo


def relaxed_log(z: ca.SX, delta: float = RELAX) -> ca.SX:
    quad = 0.5 * ((z - 2 * delta) / delta) ** 2 - 0.5 - math.log(delta)
    return ca.if_else(z > delta, -ca.log(ca.fmax(z, delta)), quad)


def _side_penalty(c: Constraint, sign: int, bound: float, g: ca.SX) -> ca.SX:
    """The term of one side of c as a function of its entry's value g (see `term`)."""
    if sign == 0:
        return c.soft * (g - bound) ** 2
    if c.soft is not None:
        return c.soft * ca.fmax(0, sign * (g - bound)) ** 2
    return c.barrier * relaxed_log(sign * (bound - g) / c.scale)


def term(c: Constraint, g: ca.SX) -> ca.SX:
    """The cost term of constraint c with its expression evaluated to g."""
    out = ca.SX(0)
    for k, sign, bound in sides(c):
        out += _side_penalty(c, sign, bound, g[k])
    return out


def stage_curvature(problem: Problem, stage: str, v: ca.SX, hard: bool = True) -> ca.SX:
    """The Gauss-Newton curvature of the constraint terms on `stage` in the variables v:
    sum over sides of phi''(g_k) grad g_k grad g_k', phi the side's penalty (convex in g_k:
    the relaxed barrier, the quadratic penalties), the curvature of g itself left out.
    Positive semidefinite whatever g, and exact for a constraint linear in v; for a curved
    one (a keep-out circle) it keeps the barrier's curvature across the boundary and none
    along it, where a diagonal shift of the whole term's Hessian would stiffen every
    direction."""
    n = v.numel()
    out = ca.SX(n, n)
    gamma = ca.SX.sym("gamma")
    for c in of_stage(problem, stage):
        if not (hard or c.soft is not None):
            continue
        for k, sign, bound in sides(c):
            second = ca.hessian(_side_penalty(c, sign, bound, gamma), gamma)[0]
            grad = ca.jacobian(c.expr[k], v)
            out += ca.substitute(second, gamma, c.expr[k]) * ca.mtimes(grad.T, grad)
    return out


def boundary_pull(c: Constraint, g: ca.SX) -> ca.SX:
    """A hard constraint's barrier slope at its boundary (2 barrier / (delta scale), the
    largest pull it holds without a violation) times g, one side of every entry: the term
    whose gradient is the largest an active hard constraint adds to the residual."""
    out = ca.SX(0)
    if c.soft is None:
        slope = 2 * c.barrier / (RELAX * c.scale)
        for k in {k for k, _, _ in sides(c)}:
            out += slope * g[k]
    return out


def violation(c: Constraint, g: ca.SX) -> ca.SX:
    """The largest violation of c at g (0 inside), in the constraint's own units."""
    out = ca.SX(0)
    for k, sign, bound in sides(c):
        v = ca.fabs(g[k] - bound) if sign == 0 else ca.fmax(0, sign * (g[k] - bound))
        out = ca.fmax(out, v)
    return out


def stage_indices(c: Constraint, N: int):
    """(stage, input stage) of every stage c holds on over a horizon of N: path 0..N-1,
    first 0, terminal N (whose expression uses no input: the last one is passed)."""
    stages = {"path": range(N), "first": [0], "terminal": [N]}[c.stage]
    return [(i, min(i, N - 1)) for i in stages]


def along(problem: Problem, c: Constraint, xs, us, ps, th) -> list:
    """[(stage, g)]: the value g of c's expression on every stage it holds on, along the
    predicted states xs (x_0..x_N), the stage inputs us and the stage references ps."""
    g = ca.Function("g", [problem.x_sym, problem.u_sym, problem.ref_sym, problem.param_sym],
                    [c.expr])
    return [(i, g(xs[i], us[j], ps[i], th)) for i, j in stage_indices(c, len(us))]


def of_stage(problem: Problem, stage: str) -> list[Constraint]:
    return [c for c in problem.general_constraints if c.stage == stage]


def stage_term(problem: Problem, stage: str, hard: bool = True) -> ca.SX:
    """The sum of the cost terms of the constraints on `stage` ("path", "first",
    "terminal"); hard=False leaves the hard ones out (the oracle enforces those exactly)."""
    out = ca.SX(0)
    for c in of_stage(problem, stage):
        if hard or c.soft is not None:
            out += term(c, c.expr)
    return out
