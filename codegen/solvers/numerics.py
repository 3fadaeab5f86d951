"""Numerical kernels shared by the Python references of the solver families, in the exact
operation order of the C written once in templates/common (GMRES over a matrix-vector
callback; the box QP of the horizon solves)."""

from __future__ import annotations

import math

import numpy as np

from ..vec import dot, norm


def gmres(apply, b, guess, kmax, M=None):
    """Algorithm 10: solve J y = b by GMRES(kmax) from guess, J applied by `apply`; with a
    diagonal M, right-preconditioned (J M^-1 z = b - J guess, y = guess + M^-1 z)."""
    nv = norm(guess)
    if nv > 0.0:
        r = b - apply(guess, False)
    else:
        r = b.copy()
    beta = norm(r)
    if not beta > 0.0:
        return guess.copy(), 0.0
    V = [r / beta]
    H = np.zeros((kmax + 1, kmax))
    cs, sn = np.zeros(kmax), np.zeros(kmax)
    g = np.zeros(kmax + 1)
    g[0] = beta
    used = 0
    for k in range(kmax):
        w = apply(V[k], True) if M is None else apply(V[k] / M, False)
        for j in range(k + 1):
            h = dot(w, V[j])
            H[j, k] = h
            w = w - h * V[j]
        hn = norm(w)
        H[k + 1, k] = hn
        for j in range(k):
            tmp = cs[j] * H[j, k] + sn[j] * H[j + 1, k]
            H[j + 1, k] = -sn[j] * H[j, k] + cs[j] * H[j + 1, k]
            H[j, k] = tmp
        a, c = H[k, k], H[k + 1, k]
        rr = math.sqrt(a * a + c * c)
        if not rr > 0.0:
            break
        cs[k], sn[k] = a / rr, c / rr
        H[k, k] = rr
        H[k + 1, k] = 0.0
        g[k + 1] = -sn[k] * g[k]
        g[k] = cs[k] * g[k]
        used = k + 1
        if not hn > 0.0:
            break
        V.append(w / hn)
    y = np.zeros(used)
    for i in reversed(range(used)):
        s = g[i]
        for j in range(i + 1, used):
            s = s - H[i, j] * y[j]
        y[i] = s / H[i, i]
    if M is None:
        out = guess.copy()
        for j in range(used):
            out = out + y[j] * V[j]
    else:
        z = np.zeros(b.size)
        for j in range(used):
            z = z + y[j] * V[j]
        out = guess + z / M
    return out, abs(g[used])


ROW_MU_FLOOR = 1e-10


def box_qp(H, g, lo, hi, s, rows=None) -> np.ndarray:
    """min 1/2 d'Hd + g'd s.t. lo < d < hi (lo < hi) and, with rows = (A, b) (r x n, r), the
    rows A d <= b: Mehrotra predictor-corrector with a fixed number of iterations, strictly
    interior iterates in the box; the rows' slacks start positive whatever the start
    (infeasible start: their residuals A d + s_g - b shrink by the step length each
    iteration). A row with a = 0 is inert (its multiplier starts at the box's scale).
    `s`: qp_iterations, regularization, fraction (e.g. an SqpSettings). The C solver does
    the same operations (in its own summation order: results agree to rounding)."""
    n = g.size
    H = H + (s.regularization * max(1.0, float(np.max(np.abs(np.diag(H)))))) * np.eye(n)
    width = hi - lo
    d = np.minimum(np.maximum(np.zeros(n), lo + 0.05 * width), hi - 0.05 * width)
    scale = max(float(np.max(np.abs(H @ d + g))), 1e-12)
    zl = np.full(n, scale)
    zu = np.full(n, scale)
    sl, su = d - lo, hi - d  # kept as variables: recomputing them near a bound cancels
    A = np.zeros((0, n)) if rows is None else np.atleast_2d(np.asarray(rows[0], dtype=float))
    b = np.zeros(0) if rows is None else np.atleast_1d(np.asarray(rows[1], dtype=float))
    nr = b.size
    span = np.abs(A) @ width  # the range of each a'd over the box
    amax = np.max(np.abs(A), axis=1) if nr else np.zeros(0)
    sg = np.maximum(np.maximum(b - A @ d, 0.05 * span), 1e-12)
    zg = np.where(amax > 0.0, scale / np.where(amax > 0.0, amax, 1.0), scale)
    # the primal residuals A d + sg - b, kept as variables like the box's slacks (each
    # shrinks by (1 - step) exactly; recomputed, it is rounding noise against a tiny sg)
    rp = A @ d + sg - b
    nc = 2 * n + nr
    floor = 0.0
    # with rows: a complementarity floor (ROW_MU_FLOOR of the first mu), and once mu is at
    # it the iterate stays: at a degenerate vertex (a tiny box side and a row active) the
    # steps past convergence are rounding-driven and can throw a converged point away
    for _ in range(s.qp_iterations):
        r = H @ d + g - zl + zu + A.T @ zg
        mu = (zl @ sl + zu @ su + zg @ sg) / nc
        if nr and floor == 0.0:
            floor = ROW_MU_FLOOR * mu
        if nr and not mu > floor:
            continue  # converged to the floor: the iterate stays (the C computes, discards)
        try:
            L = np.linalg.cholesky(H + np.diag(zl / sl + zu / su))
        except np.linalg.LinAlgError:
            return np.zeros(n)  # not positive definite (non-finite data): no step
        if nr:  # the rows' curvature A' diag(zg/sg) A by Woodbury: stable as zg/sg grows
            W = np.linalg.solve(L.T, np.linalg.solve(L, A.T))  # without bound
            Lw, dw = _ldl(np.diag(sg / zg) + A @ W)

        def direction(rl, ru, rg):
            rhs = -r + rl / sl - ru / su - A.T @ ((rg + zg * rp) / sg)
            dd = np.linalg.solve(L.T, np.linalg.solve(L, rhs))
            if not nr:
                return dd, (rl - zl * dd) / sl, (ru + zu * dd) / su, sg, sg
            dd = dd - W @ _ldl_solve(Lw, dw, A @ dd)
            dsg = -rp - A @ dd
            return dd, (rl - zl * dd) / sl, (ru + zu * dd) / su, dsg, (rg - zg * dsg) / sg

        rg = -zg * sg
        dd, dzl, dzu, dsg, dzg = direction(-zl * sl, -zu * su, rg)
        al = _max_step(sl, su, zl, zu, dd, dzl, dzu, 1.0)
        al = _row_step(al, sg, zg, dsg, dzg, 1.0) if nr else al
        mu_aff = (sl + al * dd) @ (zl + al * dzl) + (su - al * dd) @ (zu + al * dzu)
        if nr:
            mu_aff += (sg + al * dsg) @ (zg + al * dzg)
        mu_aff = mu_aff / nc
        target = max((mu_aff / mu) ** 3 * mu, floor)
        rg = -zg * sg + target - dsg * dzg if nr else rg
        dd, dzl, dzu, dsg, dzg = direction(-zl * sl + target - dd * dzl,
                                           -zu * su + target + dd * dzu, rg)
        al = _max_step(sl, su, zl, zu, dd, dzl, dzu, s.fraction)
        if nr:
            al = _row_step(al, sg, zg, dsg, dzg, s.fraction)
            sg, zg, rp = sg + al * dsg, zg + al * dzg, (1.0 - al) * rp
        d, zl, zu = d + al * dd, zl + al * dzl, zu + al * dzu
        sl, su = sl + al * dd, su - al * dd
    return d


LDL_PIVOT_FLOOR = 1e-12


def _ldl(M):
    """M = L diag(d) L' (M symmetric positive definite, small): unit lower L and d, in the
    C's order (an r x r Schur complement: for r = 1, d = M). Each pivot floored at
    LDL_PIVOT_FLOOR of its own diagonal entry (rows of any scale): rows nearly parallel at a
    vertex leave M singular to rounding, and a pivot at zero would turn the step into NaN."""
    r = M.shape[0]
    L, d = np.eye(r), np.zeros(r)
    for j in range(r):
        pivot = M[j, j] - float((L[j, :j] ** 2) @ d[:j])
        d[j] = pivot if pivot > LDL_PIVOT_FLOOR * M[j, j] else LDL_PIVOT_FLOOR * M[j, j]
        for i in range(j + 1, r):
            L[i, j] = (M[i, j] - float((L[i, :j] * L[j, :j]) @ d[:j])) / d[j]
    return L, d


def _ldl_solve(L, d, y):
    x = np.array(y, dtype=float)
    r = x.size
    for i in range(r):
        x[i] -= float(L[i, :i] @ x[:i])
    x = x / d
    for i in reversed(range(r)):
        x[i] -= float(L[i + 1:, i] @ x[i + 1:])
    return x


def _row_step(a, sg, zg, dsg, dzg, fraction) -> float:
    """`a` shortened so that the rows' slacks and multipliers stay positive."""
    for v, dv in zip(np.concatenate((sg, zg)), np.concatenate((dsg, dzg))):
        if dv < 0:
            a = min(a, fraction * (-v / dv))
    return a


def _max_step(sl, su, zl, zu, dd, dzl, dzu, fraction) -> float:
    """The largest a <= 1 keeping slacks and multipliers positive, times `fraction`."""
    v = np.concatenate((sl, su, zl, zu))
    dv = np.concatenate((dd, -dd, dzl, dzu))
    neg = dv < 0
    if not np.any(neg):
        return 1.0
    return min(1.0, fraction * float(np.min(-v[neg] / dv[neg])))
