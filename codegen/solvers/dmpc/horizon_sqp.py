"""Fixed-iteration solver of one horizon problem (a decomposition.Instance): single shooting,
Gauss-Newton SQP (the cost's exact Hessian through the linearized prediction), a box QP per
iteration solved by a primal-dual interior point method with Mehrotra's predictor-corrector
and a fixed number of iterations, and an Armijo backtracking on the exact cost.

    min_V  sum_k l(z_k, v_k, theta_k) + l_N(z_N, theta_N)
    s.t.   z_{k+1} = phi(z_k, v_k, theta_k),  lo_k <= v_k <= hi_k

Every iteration count is fixed (sqp iterations, QP iterations, backtracks), so the cost of a
solve does not depend on the data. The decisions stay strictly inside the bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...derive.evaluate import Evaluator
from ..numerics import box_qp


@dataclass(frozen=True)
class SqpSettings:
    qp_iterations: int = 15      # interior point iterations per QP
    backtracks: int = 8          # step halvings at most per SQP iteration
    armijo: float = 1e-4         # sufficient decrease: J(V + a d) <= J(V) + armijo a g'd
    fraction: float = 0.995      # fraction to the boundary of the interior point steps
    regularization: float = 1e-9  # added to the QP Hessian's diagonal, relative to its largest
    margin: float = 1e-6         # decisions stay this fraction of the bound width inside


class HorizonSolver:
    """Solves one Instance over a horizon of N stages; params/weights are arrays owned by the
    controller (runtime settable)."""

    def __init__(self, instance, N: int, settings: SqpSettings):
        self.inst, self.N, self.s = instance, N, settings
        self.n, self.m = instance.n, instance.m
        self._stage = Evaluator(instance.stage.map(N))
        self._stage_value = Evaluator(instance.stage_value)
        self._terminal = Evaluator(instance.terminal)
        self._terminal_value = Evaluator(instance.terminal_value)
        self.log = None  # a list: every solve appends its data and result (for the oracle)

    # ---- prediction and cost ---------------------------------------------------------------
    def cost(self, z0, V, Theta, params, weights) -> float:
        """Exact cost of V (N x m) from z0; Theta: (N + 1) x q stage data."""
        Z, J = self._rollout(z0, V, Theta, params, weights)
        return J + float(self._terminal_value(Z[-1], Theta[-1], params, weights))

    def _rollout(self, z0, V, Theta, params, weights) -> tuple[np.ndarray, float]:
        """The predicted states and the sum of the stage costs."""
        Z = np.zeros((self.N + 1, self.n))
        Z[0] = z0
        J = 0.0
        for k in range(self.N):
            nxt, ell = self._stage_value(Z[k], V[k], Theta[k], params, weights)
            Z[k + 1] = np.array(nxt).ravel()
            J += float(ell)
        return Z, J

    # ---- one SQP iteration -----------------------------------------------------------------
    def _quadratic_model(self, z0, V, Theta, params, weights):
        """H, g of the condensed Gauss-Newton model in dV (vector of N*m), and the cost."""
        N, n, m = self.N, self.n, self.m
        Z, _ = self._rollout(z0, V, Theta, params, weights)
        out = self._stage(Z[:-1].T, V.T, Theta[:-1].T, params, weights)
        _, A, Bm, ell, lz, lv, lzz, lzv, lvv = (np.array(o) for o in out)
        A = A.reshape(n, N, n).transpose(1, 0, 2)
        Bm = Bm.reshape(n, N, m).transpose(1, 0, 2)
        lzz = lzz.reshape(n, N, n).transpose(1, 0, 2)
        lzv = lzv.reshape(n, N, m).transpose(1, 0, 2)
        lvv = lvv.reshape(m, N, m).transpose(1, 0, 2)
        lz, lv = lz.T, lv.T
        lN, lNz, lNzz = (np.array(o) for o in self._terminal(Z[-1], Theta[-1], params, weights))
        nv = N * m
        H = np.zeros((nv, nv))
        g = np.zeros(nv)
        S = np.zeros((n, nv))  # d z_k / d V
        for k in range(N):
            cols = slice(k * m, (k + 1) * m)
            SQ = S.T @ lzz[k]
            H += SQ @ S
            cross = S.T @ lzv[k]
            H[:, cols] += cross
            H[cols, :] += cross.T
            H[cols, cols] += lvv[k]
            g += S.T @ lz[k]
            g[cols] += lv[k]
            S = A[k] @ S
            S[:, cols] += Bm[k]
        H += S.T @ lNzz @ S
        g += S.T @ lNz.ravel()
        J = float(np.sum(ell)) + float(lN.item())
        return H, g, J

    def solve(self, z0, V, Theta, lo, hi, params, weights, iterations: int, first=None):
        """`iterations` SQP iterations from V (N x m, strictly inside lo/hi, also N x m);
        first = (A, b): also the rows A v_0 <= b on the first stage (r x m and r; affine:
        their linearization is exact). Returns (V, cost, step norm of the last iteration)."""
        s = self.s
        V = np.array(V, dtype=float)
        width = hi - lo
        lo_in, hi_in = lo + s.margin * width, hi - s.margin * width
        V = np.minimum(np.maximum(V, lo_in), hi_in)
        if first is not None:
            first = (np.atleast_2d(first[0]), np.atleast_1d(first[1]))
            V[0] = _onto_rows(V[0], first, lo_in[0], hi_in[0])
        step_norm = 0.0
        for _ in range(iterations):  # iterations >= 1 (validated): J is set
            H, g, J = self._quadratic_model(z0, V, Theta, params, weights)
            rows = None
            if first is not None:
                A = np.zeros((first[1].size, V.size))
                A[:, :self.m] = first[0]
                rows = (A, first[1] - first[0] @ V[0])
            d = box_qp(H, g, (lo_in - V).ravel(), (hi_in - V).ravel(), s, rows)
            slope = float(g @ d)
            d = d.reshape(V.shape)
            alpha, accepted = 1.0, False
            for _ in range(s.backtracks + 1):
                trial = V + alpha * d
                Jt = self.cost(z0, trial, Theta, params, weights)
                # relaxed by 1e-12 |J|: near convergence a step changes the cost at the
                # rounding level, and C and Python must not decide differently there
                if math.isfinite(Jt) and Jt <= J + s.armijo * alpha * min(slope, 0.0) \
                        + 1e-12 * abs(J):
                    accepted = True
                    break
                alpha *= 0.5
            step_norm = float(np.linalg.norm(alpha * d)) if accepted else 0.0
            if accepted:
                V, J = np.minimum(np.maximum(trial, lo_in), hi_in), Jt
        if self.log is not None:
            self.log.append((np.array(z0, dtype=float), Theta.copy(), lo.copy(), hi.copy(),
                             params.copy(), weights.copy(), V.copy(), first, J))
        return V, J, step_norm


def _onto_rows(v, first, lo, hi):
    """v moved, row by row, toward the box corner that minimizes the row's a'v until
    a'v <= b (a feasible start for the SQP: every step of a feasible QP then keeps the rows,
    the box being convex); a row v satisfies, or whose corner does not, leaves v. Exact for
    one row and for the two sides of one; what a later row's move undoes, the QP's
    infeasible start takes."""
    for a, b in zip(*first):
        corner = np.where(a > 0.0, lo, hi)
        av, ac = float(a @ v), float(a @ corner)
        if av > b and ac < av:
            t = min((av - b) / (av - ac), 1.0)
            v = v + t * (corner - v)
    return v


class InstanceOracle:
    """IPOPT on the same horizon problem (same prediction, cost and bounds), solved to
    convergence: the reference for the suboptimality of the fixed-iteration solves."""

    def __init__(self, instance, N: int, nparam: int, nweight: int):
        import casadi as ca
        n, m, q = instance.n, instance.m, instance.q
        V = ca.SX.sym("V", N * m)
        z0 = ca.SX.sym("z0", n)
        Theta = ca.SX.sym("Theta", (N + 1) * q)
        th, w = ca.SX.sym("params", nparam), ca.SX.sym("weights", nweight)
        z, J = z0, 0
        for k in range(N):
            z, ell = instance.stage_value(z, V[k * m:(k + 1) * m], Theta[k * q:(k + 1) * q],
                                          th, w)
            J += ell
        J += instance.terminal_value(z, Theta[N * q:], th, w)
        self.N, self.m = N, m
        p = ca.vertcat(z0, Theta, th, w)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12,
                "ipopt.acceptable_tol": 1e-10, "ipopt.max_iter": 500}
        self.solver = ca.nlpsol("oracle", "ipopt", {"x": V, "f": J, "p": p}, opts)
        self._nlp = (V, J, p, opts)
        self._row_solvers = {}  # by row count: the first-stage rows A v_0 <= b, A in the data

    def _row_solver(self, rows: int):
        import casadi as ca
        if rows not in self._row_solvers:
            V, J, p, opts = self._nlp
            A = ca.SX.sym("A", rows, self.m)
            self._row_solvers[rows] = ca.nlpsol(f"oracle_rows{rows}", "ipopt", {
                "x": V, "f": J, "g": ca.mtimes(A, V[:self.m]),
                "p": ca.vertcat(p, ca.vec(A))}, opts)
        return self._row_solvers[rows]

    def solve(self, z0, V, Theta, lo, hi, params, weights, first=None):
        """The converged (V*, J*) from the start V, within lo/hi (and the rows, if any)."""
        p = np.concatenate([z0, Theta.ravel(), params, weights])
        if first is None:
            sol = self.solver(x0=V.ravel(), p=p, lbx=lo.ravel(), ubx=hi.ravel())
        else:
            A, b = np.atleast_2d(first[0]), np.atleast_1d(first[1])
            sol = self._row_solver(b.size)(x0=V.ravel(),
                                           p=np.concatenate([p, A.ravel(order="F")]),
                                           lbx=lo.ravel(), ubx=hi.ravel(), lbg=-np.inf, ubg=b)
        return np.array(sol["x"]).reshape(np.shape(V)), float(sol["f"])

    def optimum(self, entry) -> float:
        z0, Theta, lo, hi, params, weights, V, first, _ = entry
        return self.solve(z0, V, Theta, lo, hi, params, weights, first)[1]


def suboptimality(costs: np.ndarray, optima: np.ndarray) -> np.ndarray:
    """(J - J*) / |J*| per solve (0 where both vanish)."""
    scale = np.maximum(np.abs(optima), 1e-12)
    return (costs - optima) / scale
