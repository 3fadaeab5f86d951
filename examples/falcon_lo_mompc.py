"""Falcon AUV path following by LO-MOMPC (dissertation chapter 5, Algorithm 4, section 5.5.2,
Remark 14): the two objectives of the lexicographic solve as two problems on one model.

The augmented state xi = [X, Y, psi, u, v, r, s, sdot, s_r]: the vehicle (2.32)/(2.34) with
Table 2.1, the path dynamics as the double integrator (5.49) z = [s, sdot] with input a_s = s''
(Remark 14 needs s'' for the manifold's accelerations), and the speed-assignment parameter s_r
(s_r' = u_r / |p'(s_r)|, (5.50)). The path p(s) = (s, sin s).

- `primary` (objective 1, Path Convergence, (5.47)): the error state of Remark 14, the
  kinematic error in the vessel-parallel frame (5.40) and the velocity error (5.41) against
  the zero-path-error manifold at (s, sdot), and the error controls tau~ (5.42)-(5.44), which
  are the time derivative of the velocity error along the model (computed here by the chain
  rule rather than transcribed).
- `secondary` (objective 2, Speed Assignment, (5.16b)/(5.16d)): xi against xi_t at s_r.

Forward Motion sdot >= 0 is a hard state constraint of both (its barrier weight
FORWARD_MOTION_BARRIER for the generated solvers). `weighted` (objective 3) is objective 2 plus
the parameter lexicographic_weight times objective 1, normalized by 1 + that weight: the second
solver of the generated LO-MOMPC (`lexicographic`, codegen/solvers/lexicographic.py).
Parameters of 5.5.2 (Q1 has an entry for the zero last component of xi~, which weighs
nothing; P1 has 6).
Choices the text leaves open (docs/lo_mompc.md): R1's 4th entry weighs a_s (w~ = (tau~, 0)
would leave a_s without curvature in J1: any path acceleration optimal); a_s in [-2, 2] 1/s^2; Fr limited to 500 Nm
like Fu and Fv; the terminal constraint xi~_N = 0 is left out (from x0 no input sequence
reaches the manifold within the 1 s horizon: the 0.35 m to the path and the turn take longer
at 500 N), P1 weighs the terminal error instead; the tolerance epsilon of (5.27) is 1 % of
J1* plus 0.1 (codegen/studies/lo_mompc.py).
"""

import casadi as ca
from falcon_model import TABLE_2_1, dynamics

from codegen import Problem, Scenario
from codegen.solvers.lexicographic import Lexicographic

X0 = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
Q1 = [1e5, 1e5, 1e3, 1e3, 1e-3, 1e-3]          # (5.5.2) without the zero 7th entry
Q2 = [1e4, 1e4, 1e2, 1e3, 1e-3, 1e-3, 1e3]
P1 = [100.0, 100.0, 100.0, 1e-3, 1e-3, 1e-3]
P2 = [100.0, 100.0, 10.0, 100.0, 1e-3, 1e-3, 1e2]
R = [1e-3, 1e-3, 1e-3, 1e-3]
# the relaxed barrier's weight of Forward Motion (in J1's units): with the default 1e-2 its
# pull is below objective 1's from a start near sdot = 0 with s ahead of the vehicle, and the
# generated solvers brake s through the bound (docs/lo_mompc.md: perturbed start p3)
FORWARD_MOTION_BARRIER = 10.0


def sine_path(s):
    speed = ca.sqrt(1 + ca.cos(s) ** 2)
    return ca.vertcat(s, ca.sin(s)), ca.atan2(ca.cos(s), 1), speed, -ca.sin(s) / speed ** 2


def make_problem(objective: int, name: str | None = None, horizon: int = 10):
    """objective 1, 2, or 3: objective 2 plus lexicographic_weight times objective 1 (the
    second solve of the generated LO-MOMPC, its weight the multiplier of J1 <= J1* + eps)."""
    if objective not in (1, 2, 3):
        raise ValueError(f"objective {objective!r}: 1 (Path Convergence), 2 (Speed "
                         "Assignment) or 3 (2 plus a weight times 1)")
    ocp = Problem(name or f"falcon_lo_mompc{objective}", sample_time=0.1, horizon=horizon)
    x = ocp.states(["X", "Y", "psi", "u", "v", "r", "s", "sdot", "s_r"],
                   scale=[0.5, 0.5, 1.0, 0.2, 0.2, 0.2, 1.0, 0.5, 1.0])
    tau = ocp.inputs(["Fu", "Fv", "Fr"], lower=-500.0, upper=500.0)
    a_s = ocp.input("a_s", lower=-2.0, upper=2.0)
    p = {n: ocp.parameter(n, value) for n, value in TABLE_2_1.items()}
    u_r = ocp.parameter("u_r", 1.0)
    X, Y, psi, u, v, r, s, sdot, s_r = x
    pos, heading, speed, kappa = sine_path(s)
    pos_r, heading_r, speed_r, kappa_r = sine_path(s_r)
    f = ca.vertcat(*dynamics(p, x[:6], tau), sdot, a_s, u_r / speed_r)
    ocp.set_dynamics(f)
    w = ca.vertcat(*tau, a_s)

    def quad(weights, e):
        return ca.dot(ca.DM(weights) * e, e)

    def objective_1():
        p_u, p_r = speed * sdot, kappa * sdot                      # (5.11b), (5.11d)
        dx, dy = X - pos[0], Y - pos[1]
        e_psi = heading - psi                                      # (5.40)
        kinematic = ca.vertcat(-ca.cos(psi) * dx - ca.sin(psi) * dy,
                               ca.sin(psi) * dx - ca.cos(psi) * dy, e_psi)
        velocity = ca.vertcat(u - p_u * ca.cos(e_psi), v - p_u * ca.sin(e_psi), r - p_r)
        error = ca.vertcat(kinematic, velocity)                    # (5.41), p_v = 0
        error_control = ca.jtimes(velocity, ocp.x_sym, f)         # tau~ of (5.42)-(5.44)
        return quad(Q1, error) + quad(R, ca.vertcat(error_control, a_s)), quad(P1, error)

    def objective_2():
        xi = ca.vertcat(X, Y, psi, u, v, r, s)
        xi_t = ca.vertcat(pos_r, heading_r, u_r, 0, kappa_r * u_r / speed_r, s_r)
        return quad(Q2, xi - xi_t) + quad(R, w), quad(P2, xi - xi_t)

    if objective == 3:
        c1 = ocp.parameter("lexicographic_weight", 1.0)
        (l1, V1), (l2, V2) = objective_1(), objective_2()
        stage, terminal = (l2 + c1 * l1) / (1 + c1), (V2 + c1 * V1) / (1 + c1)
    else:
        stage, terminal = (objective_1 if objective == 1 else objective_2)()
    ocp.set_stage_cost(stage)
    ocp.set_terminal_cost(terminal)
    ocp.constrain(sdot, lower=0.0, name="forward_motion", barrier=FORWARD_MOTION_BARRIER)
    ocp.add_scenario(Scenario("sine", lambda t: [], x0=X0, duration=30.0,
                              description="p(s) = (s, sin s) from x0 = [0.5, 0, ...], s(0) = 0"))
    return ocp


primary = make_problem(1)
secondary = make_problem(2)
weighted = make_problem(3, "falcon_lo_mompc_weighted")
problem = primary
# the generated LO-MOMPC (codegen/solvers/lexicographic.py): build with --controller lexicographic
lexicographic = Lexicographic(primary, weighted, secondary, name="falcon_lo_mompc")
