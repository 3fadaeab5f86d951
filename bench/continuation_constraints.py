"""Why the C/GMRES continuation presets lose a binding speed limit (docs/constraints.md, "What
does not work yet"): the cart of tests/test_constraints.py (hard speed limit 0.25 m/s under a
reference of 0.4 m/s), Python reference of each preset over the 8 s sine, with one reading
changed at a time:

- the Jacobian products by exact forward-mode directional derivatives (CasADi's jtimes of
  the residual, plus the bound terms' exact curvature) instead of forward differences;
- the Krylov budget up to full GMRES (k_max = N nu = 8);
- the continuation step shortened: of h Udot times 1, 1/2, 1/4, 1/8, the one with the
  smallest residual at the state predicted for the next sample.

Prints a markdown table (worst speed above the limit, DIVERGED/RECOVERED samples, x MSE,
largest ||F||, and ||F|| after the first update).

    python bench/continuation_constraints.py    # about ten seconds
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from codegen.check.closed_loop import RunSettings, simulate  # noqa: E402
from codegen.check.metrics import tracking_mse  # noqa: E402
from codegen.check.verify import generated_for  # noqa: E402
from codegen.derive.evaluate import Evaluator  # noqa: E402
from codegen.solvers.cgmres.reference import CGMRESController  # noqa: E402
from codegen.status import DIVERGED, RECOVERED  # noqa: E402
from codegen.vec import norm  # noqa: E402
from test_constraints import SPEED_LIMIT, cart  # noqa: E402


def _jvp(ctl):
    if not hasattr(ctl, "_bench_jvp"):
        U, x0, P, dtau, th, w = ctl.ocp._horizon_symbols
        v = ca.SX.sym("v", U.numel())
        F = ctl.ocp.residual(U, x0, P, dtau, th, w)
        ctl._bench_jvp = Evaluator(ca.Function("jvp", [U, x0, P, dtau, th, w, v],
                                               [ca.jtimes(F, U, v)]))
    return ctl._bench_jvp


def exact_smooth(self, U, x, P, dtau, base, Sigma):
    f = _jvp(self)
    return lambda v, unit: f(U, x, P, dtau, self.params, self.weights, v).ravel() + Sigma * v


def exact_barrier(self, U, x, P, dtau, gamma, base):
    f = _jvp(self)
    return lambda v, unit: (f(U, x, P, dtau, self.params, self.weights, v).ravel()
                            + self.barrier_curvature(U, gamma) * v)


def shortened_step(self, h, xdot):
    U0, mu0 = self.U.copy(), self.mu.copy()
    x, P, dtau = self.x_prev, self.P_prev, self.dtau_prev
    status = PLAIN["continuation_step"](self, h, xdot)
    if status & DIVERGED:
        return status
    xh, Ph = x + h * xdot, P + h * self.Pdot_prev
    dh = dtau + h * self.dtau_rate_prev
    best = None
    for a in (1.0, 0.5, 0.25, 0.125):
        cand, _ = self._safeguard(U0, U0 + a * h * self.Udot)
        r = norm(self.F0(cand, xh, Ph, dh) + self.barrier_gradient(cand, self.gamma))
        if best is None or r < best[0]:
            best = (r, a, cand)
    self.U = best[2]
    if self.pd:
        self.mu = self._mu_step(mu0, mu0 + best[1] * (self.mu - mu0))
    return status


PLAIN = {name: getattr(CGMRESController, name) for name in
         ("_smooth_operator", "_barrier_operator", "continuation_step")}
VARIANTS = [
    ("as built", {}, {}),
    ("exact Jacobian products", {"_smooth_operator": exact_smooth,
                                 "_barrier_operator": exact_barrier}, {}),
    ("k_max 5", {}, {"k_max": 5}),
    ("k_max 8 (full GMRES)", {}, {"k_max": 8}),
    ("continuation step shortened", {"continuation_step": shortened_step}, {}),
]


def main() -> None:
    problem = cart()
    print("| preset | variant | worst speed above the limit | DIVERGED/RECOVERED samples | "
          "x MSE | largest ||F|| | ||F|| after the first update |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for preset in ("robust", "dissertation"):
            for label, methods, overrides in VARIANTS:
                gen = generated_for(problem, "sine", preset, Path(tmp), **overrides)
                settings = RunSettings.from_scenario(problem, gen.scenario)
                for name, method in methods.items():
                    setattr(CGMRESController, name, method)
                try:
                    run = simulate(problem, gen.controller(), settings, gen.ocp)
                finally:
                    for name, method in PLAIN.items():
                        setattr(CGMRESController, name, method)
                bad = int(np.sum((run.status & (DIVERGED | RECOVERED)) != 0))
                print(f"| {preset} | {label} | "
                      f"{np.max(np.abs(run.x[:, 1])) - SPEED_LIMIT:.4f} | {bad} | "
                      f"{tracking_mse(problem, run)['x']:.5f} | {np.max(run.residual[1:]):.4g} "
                      f"| {run.residual[1]:.4g} |")


if __name__ == "__main__":
    main()
