"""Receding-horizon minimum-curvature path planning (dissertation section 3.3, Problems 1
and 2): the declaration, the planning problem as constant matrices and CasADi functions, and
the fixed-iteration Python reference the generated C reproduces.

The path is y = S(x) on [x0, x0 + range] (x0 the start of the plan), a clamped B-spline of
order `order` on `knots` uniform knots. In the plan's own coordinate s = x - x0 every matrix
is constant, so a plan is a function of the sensed corridor alone (and of the previous plan):

    min_alpha  F(alpha) = sum_q w_q kappa'(s_q)^2 / sqrt(1 + S'(s_q)^2)        (3.5)
    s.t.       c1(x0 + s_j) <= S(s_j) <= c2(x0 + s_j)           at the samples s_j
               |S^(d)(0) - S_0^(d)(h)| <= eps, d = 0, 1, 2      (Problem 2 only)

kappa = S'' / (1 + S'^2)^(3/2), kappa' its derivative in x. (3.5) is integrated by
Gauss-Legendre with `quadrature` nodes per knot interval: on a straight stretch kappa' is S''',
piecewise constant between knots, and the rule is exact; elsewhere the integrand is smooth
inside each interval (S''' jumps only at knots, where no node lies). h, the knot spacing, is
the re-planning distance: the new plan starts at the previous plan's second knot, as the text
says, and continues it in value, slope and second derivative within eps.

The solve: `gn_iterations` Gauss-Newton steps on the least-squares form F = r'r (the Hessian
2 J'J, regularized), each step a QP with the linear constraints solved by a primal-dual
interior point with Mehrotra's predictor-corrector from an infeasible start and
`qp_iterations` iterations. Every count is fixed: a plan costs the same work whatever the
corridor."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from ..errors import ProblemError
from . import spline

COMPLEMENTARITY_FLOOR = 1e-10  # relative to the initial complementarity
VIOLATION_TOLERANCE = 1e-6  # a plan further outside its constraints sets CORRIDOR_VIOLATED


@dataclass(frozen=True)
class Corridor:
    """The yaw-plane workspace between two polygonal chains, lower y = c1(x) and upper
    y = c2(x), each a list of vertices (x, y) in increasing x."""
    lower: tuple
    upper: tuple

    def __post_init__(self):
        for side, chain in (("lower", self.lower), ("upper", self.upper)):
            pts = np.asarray(chain, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
                raise ProblemError(f"corridor {side} chain: a list of at least two (x, y) "
                                   f"vertices, got shape {pts.shape}")
            if not np.all(np.isfinite(pts)):
                raise ProblemError(f"corridor {side} chain: non-finite vertex")
            if np.any(np.diff(pts[:, 0]) <= 0):
                raise ProblemError(f"corridor {side} chain: x of the vertices must increase")
            object.__setattr__(self, side, tuple((float(a), float(b)) for a, b in pts))

    @property
    def span(self) -> tuple[float, float]:
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return max(lo[0, 0], hi[0, 0]), min(lo[-1, 0], hi[-1, 0])

    def at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(c1(x), c2(x)); x outside both chains' range is an error."""
        x = np.asarray(x, dtype=float)
        a, b = self.span
        if np.any(x < a - 1e-12) or np.any(x > b + 1e-12):
            raise ProblemError(f"corridor: sensed at x in [{x.min():g}, {x.max():g}] but "
                               f"defined on [{a:g}, {b:g}] only")
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return np.interp(x, lo[:, 0], lo[:, 1]), np.interp(x, hi[:, 0], hi[:, 1])


@dataclass(frozen=True)
class Planner:
    """The planner's declaration (defaults: dissertation section 3.5 and its Figure 3.2)."""
    name: str = "planner"
    order: int = 4                  # o: cubic pieces, continuous acceleration
    knots: int = 6                  # n: uniform on the sensing range
    multiplicity: int = 4           # l: end knots repeated (clamped: l = o)
    sensing_range: float = 5.0      # m: the corridor is known on [x0, x0 + range]
    samples: int = 4                # constraint samples inserted between two knots
    tolerance: float = 1e-2         # eps of the continuity with the previous plan
    quadrature: int = 3             # Gauss-Legendre nodes per knot interval of (3.5)
    gn_iterations: int = 10         # Gauss-Newton steps per plan
    qp_iterations: int = 15         # interior point iterations per step
    regularization: float = 1e-3    # proximal term of each step, relative to the Hessian's
    #                                 largest diagonal entry (docs/planning.md: why)
    fraction: float = 0.995         # fraction to the boundary of the interior point steps
    speed: float = 0.4              # m/s: the timing law x_d = x_start + speed t (Remark 5)
    corridors: dict = field(default_factory=dict, compare=False)  # scenario name -> Corridor
    # reference(xd, yd, t) -> the tracker's reference signals (SX expressions) from the
    # timed path (xd(t), yd(t)) = (x_start + speed t, S(xd)): the augmentation of Remark 5
    reference: object = field(default=None, compare=False)

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ProblemError(f"planner name {self.name!r}: must be a C identifier")
        ints = {"order": 3, "knots": 2, "samples": 1, "quadrature": 1, "gn_iterations": 1,
                "qp_iterations": 1}
        for key, least in ints.items():
            value = getattr(self, key)
            if not isinstance(value, int) or value < least:
                raise ProblemError(f"planner {key} = {value!r}: an integer of at least {least}"
                                   + (" (order 3 or more keeps the acceleration continuous)"
                                      if key == "order" else ""))
        if self.multiplicity != self.order:
            raise ProblemError(f"planner multiplicity = {self.multiplicity}: only clamped "
                               f"splines (end multiplicity = order = {self.order}) are "
                               "supported: the path then starts and ends at its first and last "
                               "control parameter")
        for key in ("sensing_range", "tolerance", "regularization", "speed"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ProblemError(f"planner {key} = {value!r}: a finite positive number")
        if not 0 < self.fraction < 1:
            raise ProblemError(f"planner fraction = {self.fraction!r}: in (0, 1)")
        for name, c in self.corridors.items():
            if not isinstance(c, Corridor):
                raise ProblemError(f"planner corridor {name!r}: a Corridor")
        if self.reference is not None and not callable(self.reference):
            raise ProblemError("planner reference: a function (xd, yd, t) -> reference signals")

    @property
    def spacing(self) -> float:
        """The knot spacing h: the distance between two plans."""
        return self.sensing_range / (self.knots - 1)

    def corridor(self, name: str | None = None) -> Corridor:
        if not self.corridors:
            raise ProblemError(f"planner {self.name}: no corridor declared")
        if name is None:
            return next(iter(self.corridors.values()))
        if name not in self.corridors:
            raise ProblemError(f"planner {self.name}: no corridor {name!r} (declared: "
                               f"{', '.join(self.corridors)})")
        return self.corridors[name]


def load_planner(path) -> Planner:
    """The `planner` a description file defines (examples/falcon_planning.py)."""
    from ..problem.loader import load_module
    planner = getattr(load_module(path), "planner", None)
    if not isinstance(planner, Planner):
        raise ProblemError(f"problem file {path}: define `planner = Planner(...)` with its "
                           "corridors to plan with it")
    return planner


class PlanningProblem:
    """Problems 1 and 2 of a Planner as constant matrices and CasADi functions."""

    def __init__(self, planner: Planner):
        self.planner = pl = planner
        self.knots = spline.clamped_knots(np.linspace(0.0, pl.sensing_range, pl.knots),
                                          pl.order)
        self.n = len(self.knots) - pl.order
        self.h = pl.spacing
        # the knots and `samples` points inserted between each two (section 3.6.1)
        self.s_samples = np.linspace(0.0, pl.sensing_range,
                                     (pl.samples + 1) * (pl.knots - 1) + 1)
        self.ns = self.s_samples.size
        nodes, weights = np.polynomial.legendre.leggauss(pl.quadrature)
        starts = np.arange(pl.knots - 1) * self.h
        self.s_quad = (starts[:, None] + 0.5 * self.h * (nodes[None, :] + 1.0)).ravel()
        self.w_quad = np.tile(0.5 * self.h * weights, pl.knots - 1)
        self.B_samples = spline.derivatives(self.knots, pl.order, self.s_samples, 0)[0]
        # continuity: the new plan at s = 0 against the previous one at s = h
        self.E = np.vstack(spline.derivatives(self.knots, pl.order, [0.0], 2))
        self.E_prev = np.vstack(spline.derivatives(self.knots, pl.order, [self.h], 2))
        # the initial guess: a least-squares fit of the corridor's centre, or of the previous
        # plan where it reaches (its samples shifted by h), the centre beyond
        self.fit = np.linalg.pinv(self.B_samples)
        shifted = self.s_samples + self.h
        self.reach = shifted <= pl.sensing_range + 1e-12
        self.B_shift = np.zeros((self.ns, self.n))
        self.B_shift[self.reach] = spline.derivatives(self.knots, pl.order,
                                                      shifted[self.reach], 0)[0]

    @cached_property
    def poly(self) -> np.ndarray:
        """poly[i, k] @ alpha: the coefficient of (s - i h)^k of S on knot interval i."""
        pl = self.planner
        starts = np.arange(pl.knots - 1) * self.h
        B = spline.derivatives(self.knots, pl.order, starts, pl.order - 1)
        return np.stack([np.stack([B[k][i] / math.factorial(k) for k in range(pl.order)])
                         for i in range(pl.knots - 1)])

    def path(self, alpha, s) -> np.ndarray:
        """[S, S', S''](s) of a plan (s clamped to the range), as the C evaluates it."""
        pl = self.planner
        s = min(max(float(s) if math.isfinite(s) else 0.0, 0.0), pl.sensing_range)
        seg = min(int(math.floor(s / self.h)), pl.knots - 2)
        s = s - seg * self.h
        c = [float(self.poly[seg, k] @ alpha) for k in range(pl.order)]
        y = [0.0, 0.0, 0.0]
        for i in range(pl.order - 1, -1, -1):
            y[0] = y[0] * s + c[i]
        for i in range(pl.order - 1, 0, -1):
            y[1] = y[1] * s + i * c[i]
        for i in range(pl.order - 1, 1, -1):
            y[2] = y[2] * s + i * (i - 1) * c[i]
        return np.array(y)

    @property
    def rows(self) -> int:
        """Constraint rows of Problem 2 (Problem 1 uses the first `ns`)."""
        return self.ns + 3

    @cached_property
    def C(self) -> np.ndarray:
        return np.vstack([self.B_samples, self.E])

    @cached_property
    def _expressions(self):
        pl = self.planner
        a = ca.SX.sym("alpha", self.n)
        B1, B2, B3 = spline.derivatives(self.knots, pl.order, self.s_quad, 3)[1:]
        S1, S2, S3 = (ca.mtimes(ca.DM(B), a) for B in (B1, B2, B3))
        g = 1 + S1 ** 2
        dkappa = S3 * g ** -1.5 - 3 * S1 * S2 ** 2 * g ** -2.5
        r = ca.DM(np.sqrt(self.w_quad)) * dkappa * g ** -0.25
        return a, r

    @cached_property
    def residual(self) -> ca.Function:
        """alpha -> (r, J): F = r'r, J = dr/dalpha (dense)."""
        a, r = self._expressions
        return ca.Function(f"{self.planner.name}_residual", [a],
                           [ca.densify(r), ca.densify(ca.jacobian(r, a))],
                           ["alpha"], ["r", "J"], {"cse": True})

    @cached_property
    def objective(self) -> ca.Function:
        a, r = self._expressions
        return ca.Function(f"{self.planner.name}_objective", [a], [ca.dot(r, r)])

    def bounds(self, lower, upper, previous=None) -> tuple[np.ndarray, np.ndarray]:
        """The rows' bounds: the corridor at the samples, then (Problem 2) the continuity."""
        lo, hi = np.asarray(lower, float), np.asarray(upper, float)
        if previous is None:
            return lo, hi
        target = self.E_prev @ previous
        eps = self.planner.tolerance
        return np.concatenate([lo, target - eps]), np.concatenate([hi, target + eps])

    def initial_guess(self, lower, upper, previous=None) -> np.ndarray:
        mid = 0.5 * (np.asarray(lower, float) + np.asarray(upper, float))
        if previous is None:
            return self.fit @ mid
        return self.fit @ (self.B_shift @ previous + np.where(self.reach, 0.0, mid))

    def violation(self, alpha, lower, upper, previous=None) -> float:
        lo, hi = self.bounds(lower, upper, previous)
        v = self.C[:lo.size] @ alpha
        return float(max(0.0, np.max(lo - v), np.max(v - hi)))


def interior_point_qp(H, g, C, lo, hi, iterations: int, fraction: float) -> np.ndarray | None:
    """min 1/2 d'Hd + g'd s.t. lo <= C d <= hi: primal-dual interior point with Mehrotra's
    predictor-corrector, slacks s_l = C d - lo, s_u = hi - C d from an infeasible start,
    `iterations` iterations. None if the normal matrix is not positive definite."""
    m = lo.size
    d = np.zeros(g.size)
    Cd = C @ d
    width = hi - lo
    sl = np.maximum(Cd - lo, 0.1 * width)
    su = np.maximum(hi - Cd, 0.1 * width)
    scale = max(float(np.max(np.abs(g))), 1e-8)
    zl = np.full(m, scale)
    zu = np.full(m, scale)
    # the complementarity never targets below this: iterations after convergence then stay
    # at a point of the central path instead of driving z/s to overflow
    floor = COMPLEMENTARITY_FLOOR * (sl @ zl + su @ zu) / (2 * m)
    for _ in range(iterations):
        Cd = C @ d
        rd = H @ d + g - C.T @ zl + C.T @ zu
        rpl = Cd - sl - lo
        rpu = Cd + su - hi
        mu = (sl @ zl + su @ zu) / (2 * m)
        try:
            L = np.linalg.cholesky(H + C.T @ ((zl / sl + zu / su)[:, None] * C))
        except np.linalg.LinAlgError:
            return None

        def direction(rcl, rcu):
            t = (-rcl - zl * rpl) / sl - (-rcu + zu * rpu) / su
            dd = np.linalg.solve(L.T, np.linalg.solve(L, -rd + C.T @ t))
            Cdd = C @ dd
            dsl = Cdd + rpl
            dsu = -rpu - Cdd
            return dd, dsl, dsu, (-rcl - zl * dsl) / sl, (-rcu - zu * dsu) / su

        dd, dsl, dsu, dzl, dzu = direction(sl * zl, su * zu)
        a = _max_step((sl, su, zl, zu), (dsl, dsu, dzl, dzu), 1.0)
        mu_aff = ((sl + a * dsl) @ (zl + a * dzl) + (su + a * dsu) @ (zu + a * dzu)) / (2 * m)
        target = max((mu_aff / mu) ** 3 * mu, floor)
        dd, dsl, dsu, dzl, dzu = direction(sl * zl + dsl * dzl - target,
                                           su * zu + dsu * dzu - target)
        a = _max_step((sl, su, zl, zu), (dsl, dsu, dzl, dzu), fraction)
        d, sl, su, zl, zu = d + a * dd, sl + a * dsl, su + a * dsu, zl + a * dzl, zu + a * dzu
    return d


def _max_step(values, steps, fraction) -> float:
    a = 1.0
    for v, dv in zip(values, steps):
        neg = dv < 0
        if np.any(neg):
            a = min(a, fraction * float(np.min(-v[neg] / dv[neg])))
    return a


@dataclass
class Plan:
    x0: float
    alpha: np.ndarray
    status: int
    violation: float
    objective: float


class ReferencePlanner:
    """The Python reference of the generated planner: the same steps in the same order."""

    def __init__(self, problem: PlanningProblem):
        self.pp = problem
        self.previous = None

    def reset(self):
        self.previous = None

    def plan(self, lower, upper) -> tuple[np.ndarray, int]:
        from ..status import BAD_ARGUMENT, CORRIDOR_VIOLATED, FALLBACK, NONFINITE_INPUT, OK
        pp, pl = self.pp, self.pp.planner
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        if lower.shape != (pp.ns,) or upper.shape != (pp.ns,):
            return (self.previous if self.previous is not None else np.zeros(pp.n)), \
                BAD_ARGUMENT
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            return (self.previous if self.previous is not None else np.zeros(pp.n)), \
                NONFINITE_INPUT
        if not np.all(lower < upper):
            return (self.previous if self.previous is not None else np.zeros(pp.n)), \
                BAD_ARGUMENT
        lo, hi = pp.bounds(lower, upper, self.previous)
        C = pp.C[:lo.size]
        alpha = pp.initial_guess(lower, upper, self.previous)
        status = OK
        for _ in range(pl.gn_iterations):
            r, J = (np.array(v) for v in pp.residual(alpha))
            r = r.ravel()
            H = 2.0 * J.T @ J
            H = H + pl.regularization * max(1.0, float(np.max(np.diag(H)))) * np.eye(pp.n)
            g = 2.0 * (J.T @ r)
            d = interior_point_qp(H, g, C, lo - C @ alpha, hi - C @ alpha, pl.qp_iterations,
                                  pl.fraction)
            if d is None or not np.all(np.isfinite(d)):
                status |= FALLBACK
                break
            alpha = alpha + d
        if status & FALLBACK:
            alpha = pp.initial_guess(lower, upper, self.previous)
        if pp.violation(alpha, lower, upper, self.previous) > VIOLATION_TOLERANCE:
            status |= CORRIDOR_VIOLATED
        self.previous = alpha
        return alpha, status


def ipopt_plan(problem: PlanningProblem, lower, upper, previous=None,
               start=None) -> tuple[np.ndarray, float, bool]:
    """The converged solve of the same problem (IPOPT, exact Hessian, tol 1e-12)."""
    pp = problem
    a = ca.SX.sym("a", pp.n)
    lo, hi = pp.bounds(lower, upper, previous)
    nlp = {"x": a, "f": pp.objective(a), "g": ca.mtimes(ca.DM(pp.C[:lo.size]), a)}
    solver = ca.nlpsol("plan", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                              "ipopt.tol": 1e-12, "ipopt.sb": "yes",
                                              "ipopt.max_iter": 500})
    x0 = pp.initial_guess(lower, upper, previous) if start is None else start
    sol = solver(x0=x0, lbg=lo, ubg=hi)
    return np.array(sol["x"]).ravel(), float(sol["f"]), bool(solver.stats()["success"])


def sense(problem: PlanningProblem, corridor: Corridor, x0: float):
    """The corridor at the plan's samples (what the vehicle's sensing gives the planner)."""
    return corridor.at(x0 + problem.s_samples)


def plan_starts(problem: PlanningProblem, corridor: Corridor, x_start: float | None = None,
                plans: int | None = None) -> list[float]:
    """Where the plans of a run start: every h from x_start (the corridor's start) while the
    sensing range stays on the corridor (or `plans` of them)."""
    a, b = corridor.span
    x0 = a if x_start is None else x_start
    count = plans if plans is not None else int(math.floor(
        (b - x0 - problem.planner.sensing_range) / problem.h + 1e-9)) + 1
    if count < 1:
        raise ProblemError(f"corridor: shorter than the sensing range "
                           f"({problem.planner.sensing_range:g} m) from x = {x0:g}")
    return [x0 + k * problem.h for k in range(count)]


def receding_horizon(problem: PlanningProblem, corridor: Corridor, planner_step,
                     x_start: float | None = None, plans: int | None = None) -> list[Plan]:
    """Plan every h metres from x_start along the corridor: planner_step(lower, upper) ->
    (alpha, status), Problem 1 first, Problem 2 after (the planner keeps its previous plan)."""
    out, previous = [], None
    for xk in plan_starts(problem, corridor, x_start, plans):
        lower, upper = sense(problem, corridor, xk)
        alpha, status = planner_step(lower, upper)
        out.append(Plan(xk, alpha, status, problem.violation(alpha, lower, upper, previous),
                        float(problem.objective(alpha))))
        previous = alpha
    return out


def path_violation(problem: PlanningProblem, corridor: Corridor, plans: list[Plan],
                   points: int = 50) -> float:
    """The largest distance of the executed path (each plan's first knot interval, the part
    the vehicle follows before the next plan) outside the corridor, on a fine grid."""
    s = np.linspace(0.0, problem.h, points)
    B = spline.derivatives(problem.knots, problem.planner.order, s, 0)[0]
    worst = 0.0
    for p in plans:
        y = B @ p.alpha
        lo, hi = corridor.at(p.x0 + s)
        worst = max(worst, float(np.max(lo - y)), float(np.max(y - hi)))
    return max(worst, 0.0)


_PLANS: dict = {}


def reference_plans(planner: Planner, corridor: str | None = None) -> tuple:
    """The Python reference's receding-horizon plans along a declared corridor (computed
    once per process; the generated C gives the same plans to 1e-11, `nmpc-codegen plan`)."""
    name = corridor or next(iter(planner.corridors))
    key = (planner, name, planner.corridor(name))
    if key not in _PLANS:
        pp = PlanningProblem(planner)
        _PLANS[key] = (pp, receding_horizon(pp, planner.corridor(name),
                                            ReferencePlanner(pp).plan))
    return _PLANS[key]


def executed_path(pp: PlanningProblem, plans: list[Plan], x: ca.SX) -> ca.SX:
    """y = S(x) of the path the vehicle is given: each plan on its first knot interval
    [x0, x0 + h) (the next plan takes over at its start), the last plan beyond."""
    def cubic(p: Plan):
        c = pp.poly[0] @ p.alpha
        s = x - p.x0
        out = ca.SX(0)
        for k in range(len(c) - 1, -1, -1):
            out = out * s + float(c[k])
        return out
    y = cubic(plans[-1])
    for k in range(len(plans) - 2, -1, -1):
        y = ca.if_else(x < plans[k + 1].x0, cubic(plans[k]), y)
    return y


def timed_reference(planner: Planner, corridor: str) -> tuple:
    """(reference(t), duration): the planner's reference recipe on the executed path of the
    corridor with the timing law; the duration ends where the horizon of the last sample
    (1 s of look-ahead at most) still lies on the last plan's first interval."""
    if planner.reference is None:
        raise ProblemError(f"planner {planner.name}: no reference recipe (Planner(reference="
                           "...)) to track its path with")
    pp = PlanningProblem(planner)
    starts = plan_starts(pp, planner.corridor(corridor))

    def ref(t):  # plans only when a reference is built, not when the problem is declared
        _, plans = reference_plans(planner, corridor)
        xd = starts[0] + planner.speed * t
        return list(planner.reference(xd, executed_path(pp, plans, xd), t))
    length = starts[-1] + pp.h - starts[0]
    return ref, round(length / planner.speed - 1.0, 1)

