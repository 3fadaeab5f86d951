"""Falcon AUV dynamic positioning by Lyapunov-based MPC (dissertation section 4.2).

The OCP (4.3): the thruster forces decided over N = 5 stages of 0.1 s, the set point
eta_d = 0 (the origin, heading 0, at rest), Q = diag(1e5, 1e5, 1e4, 1e3, 1e3, 1e3) (section
4.2.3 prints seven entries for six states: the repeated 1e3 dropped, see docs/lmpc.md),
R = 1e-3 I, P = diag(1e3, 1e3, 1e2, 10, 10, 10), thrusters 500 N; the contraction
constraint (4.3e) built from the nonlinear PD law (4.4)-(4.5) with Kp = Kd = 10 I and its
Lyapunov function (4.6). `--controller lmpc` solves it; `--controller bsc` runs the PD law
alone (the comparison of Figures 4.1-4.3).
"""

import math

from falcon_dmpc import MISMATCHED, make_ocp
from falcon_model import TABLE_2_1

from codegen import Scenario


def set_point(t):
    return [0.0 * t] * 6


def make_problem(name="falcon_lmpc_dp", horizon=5):
    ocp = make_ocp(name, horizon, Q=(1e5, 1e5, 1e4, 1e3, 1e3, 1e3), R=(1e-3,) * 4,
                   P=(1e3, 1e3, 1e2, 10, 10, 10), auxiliary="pd")
    x0 = [5.0, 5.0, -math.pi / 2, 0.0, 0.0, 0.0]
    ocp.add_scenario(Scenario("dp", set_point, x0=x0, duration=60.0,
                              description="section 4.2.3: from (5, 5, -pi/2) to the origin"))
    ocp.add_scenario(Scenario(
        "dp-robust", set_point, x0=x0, duration=60.0,
        plant_parameters={k: 1.2 * TABLE_2_1[k] for k in MISMATCHED},
        disturbance={"w_u": 10.0, "w_v": 10.0, "w_r": 0.0},
        description="plant coefficients x1.2, w = [10 N, 10 N, 0] (Figures 4.4-4.6)"))
    ocp.add_scenario(Scenario("dp-far", set_point, x0=[-12.0, 8.0, 2.5, 0.3, 0.0, 0.0],
                              duration=80.0,
                              description="a start nobody tuned for: 14 m away, moving, "
                                          "heading 2.5 rad off"))
    return ocp


problem = make_problem()
