"""Falcon AUV tracking by distributed NMPC (dissertation section 6.3).

State x = [X, Y, psi, u, v, r], inputs the four thruster forces u1..u4 (|u_i| <= 500 N)
acting through tau = B u (2.38). Three subsystems (surge, sway, yaw) each decide one
generalized force and own one velocity; X, Y, psi are shared. The auxiliary law is the
backstepping controller (4.43) with Kp = Kd = I and its Lyapunov function V2 (4.39), from
which mDMPC's contraction constraints are derived. Weights of section 6.3.4; the subproblems
weight their force by R_tau = 1e-4 (the thrusters' weight, the dissertation's r_jj).
"""

import casadi as ca
from falcon_model import (B, TABLE_2_1, backstepping_law, dynamics, lyapunov_pd, lyapunov_v2,
                          pd_law, reference)

from codegen import Problem, Scenario

X0 = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
MISMATCHED = ("Mu", "Mv", "Mr", "Xu", "Yv", "Nr", "Du", "Dv", "Dr")


def make_ocp(name, horizon=5, Q=(1e5, 1e5, 1e3, 1e2, 1e2, 1e2), R=(1e-4,) * 4,
             P=(1e3, 1e3, 1e2, 10, 10, 10), auxiliary="backstepping"):
    """The OCP of section 6.3.4 (the same as section 4.3.3's LMPC tracking), no scenarios;
    auxiliary: "backstepping" (4.43) with V2 (4.39), or "pd" (4.4) with (4.6)."""
    ocp = Problem(name, sample_time=0.1, horizon=horizon, discretization="euler")
    x = ocp.states(["X", "Y", "psi", "u", "v", "r"], scale=[0.5, 0.5, 1.0, 0.2, 0.2, 0.2])
    u = ocp.inputs(["u1", "u2", "u3", "u4"], lower=-500.0, upper=500.0)
    p = {name: ocp.parameter(name, value) for name, value in TABLE_2_1.items()}
    w = ocp.disturbances(["w_u", "w_v", "w_r"])
    Q = ocp.weight("Q", list(Q))
    R = ocp.weight("R", list(R))
    P = ocp.weight("P", list(P))
    R_tau = ocp.weight("R_tau", [1e-4] * 3)
    ref = ocp.references(["Xd", "Yd", "psid", "ud", "vd", "rd"], angles=["psid"])

    tau = ca.mtimes(ca.DM(B), ca.vertcat(*u))
    ocp.set_dynamics(dynamics(p, x, tau, w))
    e = ca.vertcat(*x) - ca.vertcat(*ref)
    ocp.set_stage_cost(ca.dot(Q * e, e) + ca.dot(R * ca.vertcat(*u), ca.vertcat(*u)))
    ocp.set_terminal_cost(ca.dot(P * e, e))
    ocp.set_allocation(B, ["Fu", "Fv", "Fr"], force_weight=R_tau)
    ocp.add_subsystem("surge", force="Fu", states=["u"])
    ocp.add_subsystem("sway", force="Fv", states=["v"])
    ocp.add_subsystem("yaw", force="Fr", states=["r"])
    if auxiliary == "backstepping":
        ocp.set_auxiliary_law(backstepping_law(p, x, ref, ocp.reference_rates()),
                              lyapunov=lyapunov_v2(p, x, ref))
    else:
        ocp.set_auxiliary_law(pd_law(p, x, ref), lyapunov=lyapunov_pd(p, x, ref))
    ocp.tracking_error("X", "X", "Xd")
    ocp.tracking_error("Y", "Y", "Yd")
    ocp.tracking_error("psi", "psi", "psid")
    return ocp


def make_problem(name="falcon_dmpc", horizon=5):
    ocp = make_ocp(name, horizon)
    sine = reference(lambda t: 0.5 * t, lambda t: ca.sin(0.5 * t))
    ocp.add_scenario(Scenario("dmpc-sine", sine, x0=X0, duration=40.0,
                              description="(6.36): sinusoid, nominal plant"))
    for scale in (1.3, 0.7):
        ocp.add_scenario(Scenario(
            f"dmpc-robust-{scale}", sine, x0=X0, duration=40.0,
            plant_parameters={k: scale * TABLE_2_1[k] for k in MISMATCHED},
            disturbance={"w_u": 20.0, "w_v": 20.0, "w_r": 0.0},
            description=f"plant coefficients x{scale}, w = [20 N, 20 N, 0] on tau (Table 6.5)"))
    return ocp


problem = make_problem()
