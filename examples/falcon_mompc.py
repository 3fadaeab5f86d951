"""Falcon AUV path following by WS-MOMPC (dissertation chapter 5, Algorithm 3, section 5.5.1).

The path p(s) = (s, sin s). The augmented state xi = [X, Y, psi, u, v, r, s, s_r]: the vehicle
(2.32)/(2.34) with Table 2.1, the path parameter s with its own input v_s (5.12), and the
speed-assignment parameter s_r, which runs at s_r' = u_r / |p'(s_r)| (5.50) so that a vehicle
on the path at s_r moves at the surge u_r = 1 m/s. The inputs w = [Fu, Fv, Fr, v_s]; v_s >= 0
is the Forward Motion requirement. Two objectives (5.15)-(5.16): J1 (Path Convergence) tracks
xi_p = (p_x(s, s'), s) of the zero-path-error manifold (5.10)-(5.11) with s' = v_s, J2 (Speed
Assignment) tracks xi_t = (p_x(s_r, s_r'), s_r). The weighted sum (5.17) takes
alpha = 1 / (1 + exp(-beta Er)) (5.18), Er = |eta - eta_p(s)|_K^2 with K = I, evaluated from
the measured state at every sample and held over the horizon (Algorithm 3, step 3): a
`sample_value`. Input bounds by barriers with gamma = 1e-4, as the dissertation's PMP form.

Choices the text leaves open (docs/mompc.md):
- v_s in [0, 2] 1/s (the text bounds v_s from below only; 2 is twice the largest nominal rate);
- the terminal costs have no input, so E1's velocity entries take the nominal rate
  s' = u_r / |p'(s)| (P1 weighs them by 1e-3);
- P2 is printed with 8 entries for the 7 of xi; its first 7 are used;
- the thrust is penalized relative to the force that holds the vehicle on the manifold at
  u_r ((5.46) at steady speed; parameter feedforward = 1): with the thrust penalized from zero
  as printed (feedforward = 0) the exact solution of the OCP holds the surge near 0.8 m/s, not
  at 1 m/s as Figure 5.2 shows (at 1 m/s the drag is 268 N, whose 1e-3 thrust penalty
  outweighs Q2's 1e3 on the surge error).
beta and feedforward are parameters: set_parameter changes them at run time. The judged
outputs are output errors (the path error at the vehicle's own s, the surge error), which
`tune` judges (docs/tuned/falcon_mompc.md); the settings below say what was chosen and why.
"""

import casadi as ca
from falcon_model import TABLE_2_1, dynamics

from codegen import Problem, Scenario

X0 = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
Q1 = [1e5, 1e5, 1e2, 0.1, 0.1, 0.1, 0.1]
Q2 = [1.0, 1.0, 1.0, 1e3, 0.1, 0.1, 0.1]
P1 = [100.0, 100.0, 10.0, 1e-3, 1e-3, 1e-3, 1e-3]
P2 = [0.1, 0.1, 0.1, 100.0, 1e-3, 1e-3, 1e-3]
R = [1e-3, 1e-3, 1e-3, 1e-3]


def sine_path(s):
    """p(s) = (s, sin s): position, heading (5.11a), |p'(s)| and the curvature term of (5.11d)
    (p_r = kappa * s')."""
    speed = ca.sqrt(1 + ca.cos(s) ** 2)
    return ca.vertcat(s, ca.sin(s)), ca.atan2(ca.cos(s), 1), speed, -ca.sin(s) / speed ** 2


def make_problem(name="falcon_mompc", horizon=10):
    ocp = Problem(name, sample_time=0.1, horizon=horizon, discretization="euler")
    x = ocp.states(["X", "Y", "psi", "u", "v", "r", "s", "s_r"],
                   scale=[0.5, 0.5, 1.0, 0.2, 0.2, 0.2, 1.0, 1.0])
    tau = ocp.inputs(["Fu", "Fv", "Fr"], lower=-500.0, upper=500.0)
    v_s = ocp.input("v_s", lower=0.0, upper=2.0)
    p = {n: ocp.parameter(n, value) for n, value in TABLE_2_1.items()}
    u_r = ocp.parameter("u_r", 1.0)
    beta = ocp.parameter("beta", 1.0)
    feedforward = ocp.parameter("feedforward", 1.0)
    X, Y, psi, u, v, r, s, s_r = x
    pos, heading, speed, kappa = sine_path(s)
    pos_r, heading_r, speed_r, kappa_r = sine_path(s_r)
    ocp.set_dynamics(dynamics(p, x[:6], tau) + [v_s, u_r / speed_r])

    xi = ca.vertcat(X, Y, psi, u, v, r, s)
    xi_p = ca.vertcat(pos, heading, speed * v_s, 0, kappa * v_s, s)     # s' = v_s
    xi_p_end = ca.vertcat(pos, heading, u_r, 0, kappa * u_r / speed, s)  # s' nominal
    xi_t = ca.vertcat(pos_r, heading_r, u_r, 0, kappa_r * u_r / speed_r, s_r)
    p_u, p_r = u_r, kappa * u_r / speed  # (5.46) on the manifold at the steady surge u_r
    steady = ca.vertcat(p["Xu"] * p_u + p["Du"] * p_u * ca.fabs(p_u), p["Mu"] * p_u * p_r,
                        p["Nr"] * p_r + p["Dr"] * p_r * ca.fabs(p_r))
    w = ca.vertcat(ca.vertcat(*tau) - feedforward * steady, v_s)

    def quad(weights, e):
        return ca.dot(ca.DM(weights) * e, e)

    eta_error = ca.vertcat(X, Y, psi) - ca.vertcat(pos, heading)
    alpha = ocp.sample_value("alpha", 1 / (1 + ca.exp(-beta * ca.dot(eta_error, eta_error))))
    L1 = quad(Q1, xi - xi_p) + quad(R, w)
    L2 = quad(Q2, xi - xi_t) + quad(R, w)
    ocp.set_stage_cost(alpha * L1 + (1 - alpha) * L2)
    ocp.set_terminal_cost(alpha * quad(P1, xi - xi_p_end) + (1 - alpha) * quad(P2, xi - xi_t))
    # judged outputs: the path error at the vehicle's own path parameter and the surge error
    ocp.output_error("path X", X - pos[0])
    ocp.output_error("path Y", Y - pos[1])
    ocp.output_error("surge", u - u_r)
    ocp.solver_options.update(gamma_levels=7)  # gamma = 1e-4 after init (5.5.1)
    # tune finds no setting that tracks all ten of its cases within 1.25x of the exact
    # WS-MOMPC (docs/tuned/falcon_mompc.md); its fallback pick (one Newton step) recovers
    # twice on sine-offset. The stage cost's Hessian with the preset's two steps: no
    # recovery in any run of docs/mompc.md, 1.98x on one perturbed start.
    ocp.use_settings({"solver": "cgmres", "preset": "gauss-newton",
                      "options": {"hessian": "gauss_newton"}})

    ocp.add_scenario(Scenario("sine", lambda t: [], x0=X0 + [0.0, 0.0], duration=30.0,
                              description="p(s) = (s, sin s) from x0 = [0.5, 0, ...], s(0) = 0"))
    ocp.add_scenario(Scenario("sine-offset", lambda t: [], x0=[-1.0, 1.5, 1.0, 0.3, 0.0, 0.0,
                                                               0.0, 0.0],
                              duration=30.0,
                              description="a start 1.8 m off the path, surging at 0.3 m/s"))
    return ocp


problem = make_problem()
