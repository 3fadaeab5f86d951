"""Distributed NMPC (dissertation section 6.3): the centralized NMPC over the inputs (6.21),
the parallel DMPC (Algorithm 8), the sequential mDMPC with contraction constraints
(Algorithm 9), and the auxiliary Lyapunov-based law alone (BSC). Python reference.

Per update at t_k with the measured x:
- nmpc: the centralized instance warm-started from the shifted previous solution;
- dmpc / mdmpc: assumed forces tau^ = the previous forces shifted by one stage (the last
  repeated) (6.28), assumed states x^ predicted from x with them; each subsystem j solves its
  instance for its force over the horizon (z = shared states + its own; theta = p, x^, tau^,
  tau_ref). dmpc: all from the same assumed data (parallel), tau_ref = 0. mdmpc: one after the
  other, each seeing the forces already decided this sample (and x^ re-predicted with them),
  tau_ref = tau_d (6.29), and the contraction constraint on its first force
      c_j (tau_j - h_j) + sum_{i<j} c_i (tau_i - h_i) <= 0,   c = (df/dtau)^T dV/dx
  (6.30e-6.32e) at the measured state; when no force inside the bound satisfies it, the force
  is fixed at the bound that comes closest and the update reports CONTRACTION_RELAXED;
- lmpc: the centralized instance with the contraction constraint (4.32e) on its first input,
  dV/dx f(x, u_0) <= dV/dx f(x, h): c'(B u_0 - h) <= 0, one affine row a'u_0 <= b with
  a = B'c, b = c'h at the measured state; when the box leaves no u_0 (or too thin a sliver,
  1e-3 of the row's range over the box) that satisfies it, b is raised to the nearest that
  does and the update reports CONTRACTION_RELAXED;
- bsc: tau = h(x, p, pdot) saturated to |tau_j| <= tau_max (LAW_SATURATED when it was).
The input applied is u = B^+ tau_0; |tau_j| <= tau_max = u_max / ||B^+||_inf keeps |u| <= u_max.
Initialization: the centralized instance solved from zero with more iterations; its forces
B U are the first assumed forces.
"""

from __future__ import annotations

import math

import numpy as np

from ...derive import StageReference
from ...derive.decomposition import Decomposition
from ...derive.evaluate import evaluator
from ...errors import UsageError
from ...problem import Problem
from ...status import (BAD_ARGUMENT, BAD_TIME, CONSTRAINT_RELAXED, CONTRACTION_RELAXED, DIVERGED,
                       LAW_SATURATED, NONFINITE_INPUT, NOT_INITIALIZED, OK)
from ..numerics import box_qp
from .horizon_sqp import HorizonSolver
from .options import DmpcOptions


class DistributedController:
    """Python reference of the distributed solvers (one controller kind per instance)."""

    def __init__(self, problem: Problem, options: DmpcOptions, reference=None,
                 decomposition: Decomposition | None = None):
        self.problem, self.opts = problem, options
        self.dec = dec = decomposition or Decomposition(problem)
        self.kind = options.controller
        self.N, self.nx, self.nu, self.nref = problem.N, problem.nx, problem.nu, problem.nref
        self.nf = dec.nforce
        if problem.reference_mode == "runtime":
            raise UsageError("the distributed solvers support compiled references only")
        self.horizon = StageReference(problem, 0.0, reference)
        self.central = HorizonSolver(dec.central, self.N, options.sqp)
        self.subs = [HorizonSolver(inst, self.N, options.sqp) for inst in dec.subsystems]
        self.B, self.B_pinv = dec.B, dec.B_pinv
        self.tau_max = dec.force_bound
        self.u_lo = np.array([i.lower for i in problem.input_specs])
        self.u_hi = np.array([i.upper for i in problem.input_specs])
        self._assumed = evaluator(dec.assumed_step)
        self._aux = evaluator(dec.auxiliary)
        self._first_rows = evaluator(dec.first_rows)  # first-stage constraints or None
        self._first_input_rows = evaluator(dec.first_input_rows) \
            if self.kind in ("nmpc", "lmpc") else None
        self.first_lo, self.first_hi = (np.array(b, dtype=float) for b in dec.first_bounds)
        self._tau_d = evaluator(dec.force_reference.map(self.N + 1)) \
            if problem.auxiliary is not None else None  # all stages in one call
        self.params = problem.default_parameters()
        self.weights = problem.default_weights()
        self.initialized = False
        self.U = np.zeros((self.N, self.nu))    # centralized solution (nmpc, init)
        self.T = np.zeros((self.N, self.nf))    # forces over the horizon (distributed)
        self.residual_norm = math.nan
        self.relaxed = 0                        # mdmpc, lmpc: contraction constraints relaxed

    # ---- runtime settings ------------------------------------------------------------------
    def set_parameter(self, index: int, value: float) -> int:
        return self._set(self.params, index, value)

    def set_weight(self, index: int, value: float) -> int:
        if value < 0.0:
            return BAD_ARGUMENT  # a negative weight rewards the error
        return self._set(self.weights, index, value)

    @staticmethod
    def _set(array, index, value) -> int:
        if not 0 <= index < array.size:
            return BAD_ARGUMENT
        if not math.isfinite(value):
            return NONFINITE_INPUT
        array[index] = value
        return OK

    def stage_times(self, t: float) -> np.ndarray:
        return self.horizon.stage_times(t, t)

    # ---- the controller --------------------------------------------------------------------
    def _reference(self, t):
        finite, (P, Pdot, _, _), anchor = self.horizon.evaluate(t, 0.0)
        if finite:
            self.horizon.commit(anchor)
        return finite, P.reshape(self.N + 1, self.nref), Pdot.reshape(self.N + 1, self.nref)

    def _box(self, lo, hi):
        return np.tile(lo, (self.N, 1)), np.tile(hi, (self.N, 1))

    def init(self, t: float, x) -> tuple[np.ndarray, int]:
        x = np.array(x, dtype=float)
        self.relaxed = 0  # counted since init, as the C's relaxed_count
        if not (np.all(np.isfinite(x)) and math.isfinite(t)):
            return np.zeros(self.nu), NONFINITE_INPUT
        finite, P, Pdot = self._reference(t)
        if not finite:
            return np.zeros(self.nu), NONFINITE_INPUT
        self.t_prev = t
        self.initialized = True
        if self.kind == "bsc":
            return self._bsc(x, P, Pdot)
        lo, hi = self._box(self.u_lo, self.u_hi)
        first, status = self._first_stage(x, P, Pdot)
        U, J, step = self.central.solve(x, np.zeros((self.N, self.nu)), P, lo, hi,
                                        self.params, self.weights, self.opts.init_iterations,
                                        first)
        if not np.all(np.isfinite(U)):
            self.initialized = False
            return np.zeros(self.nu), DIVERGED
        self.U = U
        self.T = self.U @ self.B.T
        self.residual_norm = step
        if self.kind in ("nmpc", "lmpc"):
            return self._output(self.U[0]), status
        return self._distributed(x, P, Pdot, shift=False)

    def update(self, t: float, x) -> tuple[np.ndarray, int]:
        x = np.array(x, dtype=float)
        if not self.initialized:
            return np.zeros(self.nu), NOT_INITIALIZED
        u_prev = self._output(self.U[0]) if self.kind in ("nmpc", "lmpc") else \
            self._output(self.T[0], forces=True)
        if not (np.all(np.isfinite(x)) and math.isfinite(t)):
            return u_prev, NONFINITE_INPUT
        if not t > self.t_prev:
            return u_prev, BAD_TIME
        finite, P, Pdot = self._reference(t)
        if not finite:
            return u_prev, NONFINITE_INPUT
        self.t_prev = t
        if self.kind == "bsc":
            return self._bsc(x, P, Pdot)
        if self.kind in ("nmpc", "lmpc"):
            lo, hi = self._box(self.u_lo, self.u_hi)
            warm = np.vstack([self.U[1:], self.U[-1:]])
            first, status = self._first_stage(x, P, Pdot)
            U, J, step = self.central.solve(x, warm, P, lo, hi, self.params, self.weights,
                                            self.opts.sqp_iterations, first)
            if not np.all(np.isfinite(U)):
                return u_prev, status | DIVERGED
            self.U, self.residual_norm = U, step
            return self._output(U[0]), status
        return self._distributed(x, P, Pdot, shift=True)

    def _output(self, v, forces: bool = False) -> np.ndarray:
        """The input to apply: u itself, or B^+ tau; clipped strictly inside the bounds, by
        the solves' margin (a no-op unless rounding or a caller's state pushed it out)."""
        u = self.B_pinv @ v if forces else np.array(v, dtype=float)
        margin = self.opts.margin * (self.u_hi - self.u_lo)
        inside = np.minimum(np.maximum(u, self.u_lo + margin), self.u_hi - margin)
        return np.where(np.isfinite(u), inside, 0.0)

    def _first_stage(self, x, P, Pdot):
        """The rows A u_0 <= b of the centralized problem's first stage and the status:
        LMPC's contraction row, then the finite sides of every first-stage constraint row
        (None, OK for nmpc without first-stage constraints). The first-stage rows win where
        they and the contraction row leave no common input (as in mDMPC): its bound is raised
        to leave room above the least a'u_0 of the box and those rows (contraction_room)."""
        margin = self.opts.margin * (self.u_hi - self.u_lo)  # the solve's inset box
        lo, hi = self.u_lo + margin, self.u_hi - margin
        A, b, status = [], [], OK
        if self._first_input_rows is not None:
            g0, G = (np.array(v) for v in self._first_input_rows(x, P[0], self.params))
            for r in range(g0.size):
                rows, relaxed = first_sides(G[r], float(g0.ravel()[r]), self.first_lo[r],
                                            self.first_hi[r], lo, hi)
                A += [a for a, _ in rows]
                b += [bound for _, bound in rows]
                status |= CONSTRAINT_RELAXED if relaxed else OK
        if self.kind == "lmpc":
            h, c = (np.array(v).ravel() for v in self._aux(x, P[0], Pdot[0], self.params))
            self.contraction_data = (h, c)
            a, bound = self.B.T @ c, float(c @ h)
            span = float(np.abs(a) @ (hi - lo))
            # dV/dx f independent of u (on the reference): nothing to bound
            if span > 0.0:
                needed = contraction_room(a, lo, hi, (np.array(A), np.array(b)) if A else None,
                                          self.opts.sqp) + THIN * span
                if bound < needed:
                    bound = needed
                    status |= CONTRACTION_RELAXED
                    self.relaxed += 1
                A.insert(0, a)  # first: the feasible start moves onto it first
                b.insert(0, bound)
        return ((np.array(A), np.array(b)) if A else None), status

    def _bsc(self, x, P, Pdot):
        h, _ = self._aux(x, P[0], Pdot[0], self.params)
        h = np.array(h).ravel()
        if not np.all(np.isfinite(h)):
            return self._output(self.T[0], forces=True), DIVERGED  # the previous input
        limit = self.tau_max * (1.0 - 2.0 * self.opts.margin)  # strictly inside, like the solves
        tau = np.minimum(np.maximum(h, -limit), limit)
        self.T = np.tile(tau, (self.N, 1))
        self.residual_norm = 0.0
        status = LAW_SATURATED if np.any(tau != h) else OK
        return self._output(tau, forces=True), status

    def _assumed_states(self, x, T):
        X = np.zeros((self.N + 1, self.nx))
        X[0] = x
        for k in range(self.N):
            X[k + 1] = np.array(self._assumed(X[k], T[k], self.params)).ravel()
        return X

    def _distributed(self, x, P, Pdot, shift: bool):
        dec, N = self.dec, self.N
        That = np.vstack([self.T[1:], self.T[-1:]]) if shift else self.T.copy()
        sequential = self.kind == "mdmpc"
        if sequential:
            tau_d = np.array(self._tau_d(P.T, Pdot.T, self.params)).T
            h, c = (np.array(a).ravel() for a in self._aux(x, P[0], Pdot[0], self.params))
            self.contraction_data = (h, c)
            decided = 0.0  # sum_{i<j} c_i (tau_i - h_i)
        else:
            tau_d = np.zeros((N + 1, self.nf))
        Xhat = self._assumed_states(x, That)
        status, steps = OK, []
        new = That.copy()
        rows = None
        if self._first_rows is not None:
            g0, G = self._first_rows(x, P[0], self.params)
            rows = (np.array(g0).ravel(), np.array(G))
        order = [inst.force for inst in dec.subsystems]
        for j, (inst, solver) in enumerate(zip(dec.subsystems, self.subs)):
            f = inst.force
            if sequential and j > 0:
                Xhat = self._assumed_states(x, new)
            data = new if sequential else That
            Theta = np.hstack([P, Xhat, np.vstack([data, data[-1:]]), tau_d[:, f:f + 1]])
            lo = np.full((N, 1), -self.tau_max)
            hi = np.full((N, 1), self.tau_max)
            relaxed = False
            if sequential:
                lo[0, 0], hi[0, 0], relaxed = self._contraction(c[f], h[f], decided)
                if relaxed:
                    status |= CONTRACTION_RELAXED
                    self.relaxed += 1
            if rows is not None:
                # mDMPC: the forces decided before, room for the ones after; DMPC: the others'
                # assumed forces
                lo[0, 0], hi[0, 0], lost, dropped = self._first_interval(
                    *rows, f, (new if sequential else That)[0], order, j, sequential,
                    lo[0, 0], hi[0, 0])
                if lost:
                    status |= CONSTRAINT_RELAXED
                if dropped and not relaxed:
                    status |= CONTRACTION_RELAXED
                    self.relaxed += 1
            V, J, step = solver.solve(x[inst.states], That[:, f:f + 1], Theta, lo, hi,
                                      self.params, self.weights, self.opts.sqp_iterations)
            if not np.all(np.isfinite(V)):
                return self._output(self.T[0], forces=True), status | DIVERGED
            new[:, f] = V[:, 0]
            steps.append(step)
            if sequential:
                decided += c[f] * (V[0, 0] - h[f])
        self.T = new
        self.residual_norm = float(np.linalg.norm(steps))
        return self._output(new[0], forces=True), status

    def _first_interval(self, g0, G, f, forces, order, j, sequential, lo0, hi0):
        """Bounds on the first force f of subsystem j (order: the subsystems' forces) from the
        first-stage rows lo <= g0 + G tau <= hi with the other forces at `forces`, intersected
        with [lo0, hi0] (the contraction bounds, or the box). mDMPC (sequential): the forces
        decided before f at their values and room left for the ones after (each may take any
        value inside the bound), so the last subsystem can still meet every row that the
        first could. DMPC (parallel, the others' assumed forces): each subsystem takes the
        share |G_rf| / sum_i |G_ri| of every row's slack at the assumed forces, so the forces
        decided side by side meet the rows together. (lo, hi, lost, dropped): lost when no
        force inside the bound meets the rows (then the bound closest to them); dropped when
        the rows and [lo0, hi0] do not meet (the rows win)."""
        tmax = self.tau_max
        later = order[j + 1:]
        lo, hi, lost = -math.inf, math.inf, False
        for r in range(g0.size):
            a = G[r, f]
            if sequential:
                known = g0[r] + sum(G[r, i] * forces[i] for i in range(self.nf)
                                    if i != f and i not in later)
                room = sum(abs(G[r, i]) * tmax for i in later)
                top = self.first_hi[r] - (known - room)      # a tau <= top
                bottom = self.first_lo[r] - (known + room)   # a tau >= bottom
            else:
                assumed = g0[r] + sum(G[r, i] * forces[i] for i in range(self.nf))
                total = sum(abs(G[r, i]) for i in order)
                share = abs(a) / total if total > 0.0 else 0.0
                top = a * forces[f] + share * (self.first_hi[r] - assumed)
                bottom = a * forces[f] + share * (self.first_lo[r] - assumed)
            if a > 0.0:
                hi, lo = min(hi, top / a), max(lo, bottom / a)
            elif a < 0.0:
                lo, hi = max(lo, top / a), min(hi, bottom / a)
            elif top < 0.0 or bottom > 0.0:
                lost = True  # this force cannot change the row
        if lo > hi:  # rows that contradict each other: their middle
            lo = hi = 0.5 * (lo + hi)
            lost = True
        if hi < -tmax or lo > tmax:
            lost = True
        lo, hi = max(lo, -tmax), min(hi, tmax)
        if lo > hi:  # outside the bound: the end closest to the rows
            return (*self._closest_end(hi < 0.0), True, False)
        dropped = False
        if max(lo, lo0) <= min(hi, hi0):
            lo, hi = max(lo, lo0), min(hi, hi0)
        else:
            dropped = True
        return (*self._widened(lo, hi), lost, dropped)

    @property
    def _thin(self) -> float:
        """First-force bounds narrower than this are widened (an interior point method needs
        room): 1e-3 of the force range."""
        return 1e-3 * (2.0 * self.tau_max)

    def _widened(self, lo, hi):
        """[lo, hi] (feasible), widened to _thin inside the force bound when narrower."""
        thin = self._thin
        if hi - lo >= thin:
            return lo, hi
        mid = min(max(0.5 * (lo + hi), -self.tau_max + thin), self.tau_max - thin)
        return mid - 0.5 * thin, mid + 0.5 * thin

    def _closest_end(self, low: bool):
        """The sliver of the force bound at its lower (low) or upper end."""
        thin = self._thin
        return (-self.tau_max, -self.tau_max + thin) if low else (self.tau_max - thin,
                                                                   self.tau_max)

    def _contraction(self, c, h, decided):
        """Bounds on the first force of a subsystem from c (v - h) + decided <= 0 and the box;
        (lo, hi, relaxed)."""
        lo, hi = -self.tau_max, self.tau_max
        if abs(c) > 0.0:
            limit = h - decided / c
            if c > 0:
                hi = min(hi, limit)
            else:
                lo = max(lo, limit)
        elif decided > 0:
            return lo, hi, True
        if hi >= lo:
            return (*self._widened(lo, hi), False)
        # no force inside the bound satisfies it: the bound that comes closest
        return (*self._closest_end(c > 0), True)

    def get_solution(self):
        return self.U.ravel().copy(), self.T.ravel().copy()

    def get_state(self) -> np.ndarray:
        return np.concatenate([self.U.ravel(), self.T.ravel()])


# A row or bound narrower than this fraction of its range over the box is widened: the
# interior point method needs room (THIN_FRACTION in the C).
THIN = 1e-3


def first_sides(a, g0: float, lower: float, upper: float, lo, hi) -> tuple[list, bool]:
    """The rows (a', b') of a'u <= b' of one first-stage row lower <= g0 + a'u <= upper in
    the box lo < u < hi (its finite sides; none where u does not move it), and whether it
    was relaxed: a side no u of the box meets is moved to leave THIN of the row's range over
    the box, and a pair narrower than that (an equality) is widened to it around its middle,
    kept inside that range (so a binding equality holds to THIN of the range)."""
    span = float(np.abs(a) @ (hi - lo))
    if not span > 0.0:  # no input moves it (at this state): held or not, nothing to do
        return [], not lower <= g0 <= upper
    least = box_least(a, lo, hi)
    most = least + span
    room = THIN * span
    up, dn, relaxed = upper - g0, lower - g0, False
    if up < least + room:
        up, relaxed = least + room, True
    if dn > most - room:
        dn, relaxed = most - room, True
    if up - dn < room:
        mid = min(max(0.5 * (up + dn), least + 0.5 * room), most - 0.5 * room)
        dn, up = mid - 0.5 * room, mid + 0.5 * room
    rows = [(np.array(a, dtype=float), up)] if math.isfinite(upper) else []
    if math.isfinite(lower):
        rows.append((-np.array(a, dtype=float), -dn))
    return rows, relaxed


def box_least(a, lo, hi) -> float:
    """The least a'u over the box lo < u < hi."""
    return float(np.minimum(a * lo, a * hi).sum())


def contraction_room(a, lo, hi, rows, settings) -> float:
    """The least a'u over the box lo < u < hi: in closed form, or, with the first-stage
    rows (A u <= b), over the box and the rows by the box QP itself as a linear program
    (a curvature of LP_CURVATURE |a|_inf / the widest side: measured on the Falcon's
    closed loops, a'u* exceeds IPOPT's LP optimum by at most 1e-5 of the THIN room kept
    above it, and C and Python agree to 1e-10; at 1e-6 they parted by 4e-8 at degenerate
    vertices), the C's operations."""
    if rows is None:
        return box_least(a, lo, hi)
    width = float(np.max(hi - lo))
    H = (LP_CURVATURE * float(np.max(np.abs(a))) / width) * np.eye(a.size)
    return float(a @ box_qp(H, np.asarray(a, dtype=float), lo, hi, settings, rows))


# The curvature of the linear program of contraction_room, relative to |a|_inf / width.
LP_CURVATURE = 1e-3


# A sample's contraction constraint counts as held up to this fraction of |c|' tau_max (the
# decisions' margin and the solve's rounding move it by less)
CONTRACTION_TOLERANCE = 1e-6


def contraction_check(controller: DistributedController, run) -> dict:
    """The contraction constraint of every sample of `run` (t, x, u, status) as applied:
    margin_k = c_k'(B u_k - h_k) <= 0 in the units of dV/dt; held where it is at most
    CONTRACTION_TOLERANCE |c_k|_1 tau_max. Samples the solver reported CONTRACTION_RELAXED are
    counted apart (the premise of the stability theorems failed there)."""
    margins, held = [], 0
    for t, x, u in zip(run.t, run.x, run.u):
        _, P, Pdot = controller._reference(float(t))
        h, c = (np.array(v).ravel() for v in controller._aux(x, P[0], Pdot[0],
                                                              controller.params))
        m = float(c @ (controller.B @ u - h))
        margins.append(m)
        held += m <= CONTRACTION_TOLERANCE * float(np.abs(c).sum()) * controller.tau_max
    margins = np.array(margins)
    return {"samples": int(margins.size), "held": int(held),
            "relaxed": int(np.count_nonzero(run.status & CONTRACTION_RELAXED)),
            "worst_margin": float(np.max(margins)), "tolerance": CONTRACTION_TOLERANCE}
