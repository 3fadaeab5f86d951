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

A soft equality (lower == upper) costs weight * (g - value)^2. A hard equality is no cost
term: the Riccati sweep of the Gauss-Newton step solves each stage's linearized equality
rows for the stage's inputs (ocp.riccati_backward), a state equality through its value at
the next state (so it holds from x_1 on), and the line search weighs its violation in an L1
merit at the boundary slope (`equality_l1`).
"""

from __future__ import annotations

import math
import weakref

import casadi as ca

from ..errors import ProblemError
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
        return c.soft * (g - bound) ** 2 if c.soft is not None else ca.SX(0)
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
        if not (hard or c.soft is not None) or c.is_hard_equality:
            continue
        for k, sign, bound in sides(c):
            second = ca.hessian(_side_penalty(c, sign, bound, gamma), gamma)[0]
            grad = ca.jacobian(c.expr[k], v)
            out += ca.substitute(second, gamma, c.expr[k]) * ca.mtimes(grad.T, grad)
    return out


def boundary_slope(c: Constraint) -> float:
    """A hard constraint's barrier slope at its boundary, 2 barrier / (delta scale): the
    largest pull it holds without a violation; for a hard equality, the weight of its
    violation in the line search's L1 merit (exact while its multipliers stay below it)."""
    return 2 * c.barrier / (RELAX * c.scale)


def boundary_pull(c: Constraint, g: ca.SX) -> ca.SX:
    """A hard constraint's boundary slope times g, one side of every entry: the term whose
    gradient is the largest an active hard constraint adds to the residual."""
    out = ca.SX(0)
    if c.soft is None:
        for k in {k for k, _, _ in sides(c)}:
            out += boundary_slope(c) * g[k]
    return out


def hard_equalities(problem: Problem, stages=("path", "first", "terminal")) -> list:
    return [c for c in problem.general_constraints if c.is_hard_equality and c.stage in stages]


def on_states_only(problem: Problem, c: Constraint) -> bool:
    return not ca.depends_on(c.expr, problem.u_sym)


def ahead_rows(problem: Problem, c: Constraint, step: ca.Function, k: int, x: ca.SX,
               refs: ca.SX, th: ca.SX, dtau: ca.SX, us: list | None = None) -> ca.SX:
    """c - value of a hard equality on states alone at the state k - 1 steps after x (k = 1:
    at x itself), through the model's step x + dtau step(x, u, ref, dtau, params): refs the
    k references of those states stacked (the last one c's), us the k - 1 inputs of the
    steps (zeros when omitted: rows of relative degree k do not depend on them)."""
    nref, y = problem.nref, x
    for j in range(k - 1):
        u = us[j] if us is not None else ca.DM.zeros(problem.nu, 1)
        y = y + dtau * step(y, u, refs[j * nref:(j + 1) * nref], dtau, th)
    g = c.expr - ca.DM(list(c.lower))
    return ca.substitute([g], [problem.x_sym, problem.ref_sym],
                         [y, refs[(k - 1) * nref:k * nref]])[0]


_DEGREES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def state_degree(problem: Problem, c: Constraint) -> int | None:
    """The relative degree through the model's step of a hard equality on states alone: the
    fewest steps after which an input moves it, at most the horizon (None: no input of the
    horizon moves it). Its rows are kept on the stage that many steps before each state it
    holds on (ocp.riccati_stages). Validation requires one degree for all its entries."""
    degrees = entry_degrees(problem, c)
    return None if None in degrees else min(degrees)


def entry_degrees(problem: Problem, c: Constraint) -> list:
    """state_degree of each entry of c, cached per problem, constraint and horizon."""
    cache = _DEGREES.setdefault(problem, {})
    key = (id(c), problem.N)
    if key not in cache:
        from .ocp import OcpFunctions  # ocp builds on this module: imported when called
        step = OcpFunctions(problem).increment
        nx, nu, nref = problem.nx, problem.nu, problem.nref
        x, th, dtau = ca.SX.sym("x", nx), problem.param_sym, ca.SX.sym("dtau")
        out = [None] * c.size
        for k in range(1, min(problem.N, nx) + 1):  # structurally, a degree is at most nx
            us = [ca.SX.sym(f"u{j}", nu) for j in range(k)]
            g = ahead_rows(problem, c, step, k + 1, x, ca.SX.sym("refs", (k + 1) * nref), th,
                           dtau, us)
            for e in range(c.size):
                if out[e] is None and any(ca.depends_on(g[e], u) for u in us):
                    out[e] = k
            if None not in out:
                break
        cache[key] = out
    return cache[key]


def state_stage_rows(problem: Problem, c: Constraint, k: int) -> ca.SX:
    """The rows of a hard equality on states of relative degree k on the stage k steps
    before the state it holds on, in the problem's own x, u (references all ref, dtau 1):
    what validation checks for rank."""
    from .ocp import OcpFunctions
    refs = ca.repmat(problem.ref_sym, k + 1, 1)
    return ahead_rows(problem, c, OcpFunctions(problem).increment, k + 1, problem.x_sym, refs,
                      problem.param_sym, ca.DM(1.0),
                      [problem.u_sym] + [ca.DM.zeros(problem.nu, 1)] * (k - 1))


def equality_delay(problem: Problem, c: Constraint) -> int:
    """The first state a path or first-stage constraint holds on: x_0, but x_k for a hard
    equality on states alone of relative degree k (x_0..x_{k-1} no input of the horizon
    moves). Terminal constraints hold at x_N."""
    if c.is_hard_equality and c.stage != "terminal" and on_states_only(problem, c):
        return state_degree(problem, c) or 0
    return 0


def check_hard_equalities(pr: Problem) -> None:
    """Hard equalities are solved stage by stage by the Riccati sweep: each stage's rows must
    be solvable for its inputs (no more rows than inputs, full structural rank in the
    inputs), so an equality on states alone must reach the inputs within the horizon (its
    rows kept k stages before each state it holds on, k its relative degree through the
    model's step: one for all its entries). Called by the solver families that take hard
    equalities (SolverFamily.validate), on a validated problem."""
    from .ocp import OcpFunctions  # ocp builds on this module: imported when called

    hard = [c for c in pr.general_constraints if c.is_hard_equality]
    if not hard:
        return
    for c in hard:
        where = f"constraint {c.name!r}"
        uses_inputs = [ca.depends_on(c.expr[k], pr.u_sym) for k in range(c.size)]
        if any(uses_inputs) and not all(uses_inputs):
            raise ProblemError(
                f"{where}: hard, with entries on states alone and entries on inputs (kept at "
                "different stages); declare the state entries as a constraint of their own")
        if any(uses_inputs):
            continue
        degrees = entry_degrees(pr, c)
        for k, degree in enumerate(degrees):
            if degree is None:
                raise ProblemError(
                    f"{where}" + (f" entry {k}" if c.size > 1 else "") + ": hard, on states "
                    f"that no input of the horizon moves (relative degree above N = {pr.N} "
                    "through the model); lengthen the horizon, constrain its rate instead, or "
                    "declare it soft with a weight")
        if len(set(degrees)) > 1:
            raise ProblemError(
                f"{where}: hard, with entries of relative degrees {sorted(set(degrees))} (kept "
                "at different stages); declare them as constraints of their own")
    # the rows of each Riccati stage function: the stages that share one, and each that has
    # its own (stage 0, the ends of the horizon)
    ocp = OcpFunctions(pr)
    N = pr.N
    for i in [None] + list(ocp.riccati_stages):
        mixed, state = ocp.stage_equalities(i)
        rows = [c.expr for c in mixed]
        rows += [state_stage_rows(pr, c, k) for c, k in state]
        if not rows:
            continue
        label = "every stage" if i is None else \
            ("the only stage" if N == 1 else "the first stage") if i == 0 else \
            "the last stage" if i == N - 1 else f"stage N - {N - i}"
        E = ca.vertcat(*rows)
        names = ", ".join(repr(c.name) for c in mixed + [c for c, _ in state])
        if E.numel() > pr.nu:
            raise ProblemError(
                f"hard equality constraints {names}: {E.numel()} rows on {label}, more than "
                f"the {pr.nu} inputs that must satisfy them; declare some soft with a weight")
        if ca.sprank(ca.jacobian(E, pr.u_sym).sparsity()) < E.numel():
            raise ProblemError(
                f"hard equality constraints {names}: their rows on {label} are not "
                "independent in the inputs (structural rank below their number); remove the "
                "redundant one or declare it soft with a weight")


def equality_l1(problem: Problem, xs, us, ps, th) -> ca.SX:
    """sum over the stages of each hard equality of boundary_slope * |c - value|: the merit
    the line search adds (times dtau) to the cost, so that a step that gains feasibility at
    some cost passes the test."""
    out = ca.SX(0)
    for c in hard_equalities(problem):
        for _, g in along(problem, c, xs, us, ps, th):
            for k in range(c.size):
                out += boundary_slope(c) * ca.fabs(g[k] - c.lower[k])
    return out


def violation(c: Constraint, g: ca.SX) -> ca.SX:
    """The largest violation of c at g (0 inside), in the constraint's own units."""
    out = ca.SX(0)
    for k, sign, bound in sides(c):
        v = ca.fabs(g[k] - bound) if sign == 0 else ca.fmax(0, sign * (g[k] - bound))
        out = ca.fmax(out, v)
    return out


def stage_indices(c: Constraint, N: int, delay: int = 0):
    """(stage, input stage) of every stage c holds on over a horizon of N: path 0..N-1,
    first 0, terminal N (whose expression uses no input: the last one is passed); with a
    delay k (a hard equality on states of relative degree k: equality_delay) path k..N,
    first k."""
    stages = {"path": range(N - delay + 1) if delay else range(N), "first": [0],
              "terminal": [N]}[c.stage]
    return [(i + delay, min(i + delay, N - 1)) for i in stages]


def along(problem: Problem, c: Constraint, xs, us, ps, th) -> list:
    """[(stage, g)]: the value g of c's expression on every stage it holds on, along the
    predicted states xs (x_0..x_N), the stage inputs us and the stage references ps."""
    g = ca.Function("g", [problem.x_sym, problem.u_sym, problem.ref_sym, problem.param_sym],
                    [c.expr])
    return [(i, g(xs[i], us[j], ps[i], th))
            for i, j in stage_indices(c, len(us), equality_delay(problem, c))]


def of_stage(problem: Problem, stage: str) -> list[Constraint]:
    return [c for c in problem.general_constraints if c.stage == stage]


def stage_term(problem: Problem, stage: str, hard: bool = True) -> ca.SX:
    """The sum of the cost terms of the constraints on `stage` ("path", "first",
    "terminal"); hard=False leaves the hard ones out (the oracle enforces those exactly)."""
    out = ca.SX(0)
    for c in of_stage(problem, stage):
        if (hard or c.soft is not None) and not c.is_hard_equality:
            out += term(c, c.expr)
    return out
