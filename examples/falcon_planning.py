"""Receding-horizon minimum-curvature path planning and NMPC tracking for the Falcon
(dissertation chapter 3).

The planner (section 3.3) with the parameters of section 3.6.1: 5 m sensing range, 6 uniform
knots, 4 samples inserted between knots, order 4, end multiplicity 4, re-planned every 1 m,
continuity tolerances 1e-2. Corridors bounded by polygonal chains: `bends` is shaped like the
workspace of Figure 3.3 (the figure's coordinates are not printed: this corridor is ours):
straight, a bend up by 3 m, straight, a bend down by 4 m, straight, so that the path curves
both ways; `narrows` is a second corridor nobody tuned the planner on (1.2 m wide, three
bends).

The tracker (section 3.4, Problem 3): the Falcon model (2.32)/(2.34) in the generalized forces
tau = [Fu, Fv, Fr] (thrusts u = B+ tau), the stage cost x_e' Q x_e + tau_e' R tau_e in the
error coordinates of (3.8) and v_e = v - v_f, with tau_e = M^-1 (tau - F_F) from (3.13), the
terminal cost h(x_e) = 1/2 x_e' x_e of (3.20), Q = 0.4 I, R = 0.01 I, delta = 0.1 s, N = 8.
The reference (Remark 5): the timing law x_d = rho t with rho = 0.4 m/s, y_d = S(x_d) on the
executed path (each plan on its first metre), psi_d = atan2(y_d', x_d'), u_d and r_d from the
tangent (u_oc, r_oc), v_d = 0, and the rates of u_d and r_d; supplied at run time (reference_mode="runtime").

    nmpc-codegen plan examples/falcon_planning.py --corridor bends --plot planning.png
    nmpc-codegen verify examples/falcon_planning.py --scenario bends --oracle --json
"""

import casadi as ca
from falcon_model import TABLE_2_1, B, dynamics, rotation

from codegen import Problem, Scenario, tangent_augmentation
from codegen.planning import Corridor, Planner
from codegen.planning.planner import timed_reference

BENDS = Corridor(lower=[(0, -1.5), (8, -1.5), (13, 1.5), (19, 1.5), (24, -2.5), (34, -2.5)],
                 upper=[(0, 1.5), (9, 1.5), (14, 4.5), (18, 4.5), (23, 0.5), (34, 0.5)])
NARROWS = Corridor(lower=[(0, -0.6), (6, -0.6), (9, 1.4), (15, 1.4), (17, 0.2), (21, 0.2),
                          (26, -2.3), (32, -2.3)],
                   upper=[(0, 0.6), (6.5, 0.6), (9.5, 2.6), (14.5, 2.6), (16.5, 1.4),
                          (21.5, 1.4), (26.5, -1.1), (32, -1.1)])



def remark5_reference(xd, yd, t):
    """Remark 5: psi_d = atan2(yd', xd'), u_d = u_oc, v_d = 0, r_d = r_oc, and the rates of
    u_d and r_d that (3.13) needs, all exact in t."""
    aug = tangent_augmentation(xd, yd, t)
    return [xd, yd, aug["psi"], aug["speed"], 0, aug["yaw_rate"],
            ca.jacobian(aug["speed"], t), ca.jacobian(aug["yaw_rate"], t)]


# the timing law x_d = rho t with rho = 0.4 m/s (the text fixes rho without printing it)
planner = Planner(name="falcon_planner", corridors={"bends": BENDS, "narrows": NARROWS},
                  speed=0.4, reference=remark5_reference)
X0_ERROR = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]  # initial error: 0.5 m beside the path, at rest


def error_state(p, x, ref):
    """x_e = [eta_e; v_e]: (3.8) and v_e = v - v_f."""
    X, Y, psi, u, v, r = (x[i] for i in range(6))
    Xd, Yd, psid, ud, vd, rd = (ref[i] for i in range(6))
    eta_e = rotation(psi).T @ ca.vertcat(Xd - X, Yd - Y, psid - psi)
    pe = eta_e[2]
    v_f = ca.vertcat(ud * ca.cos(pe) - vd * ca.sin(pe), ud * ca.sin(pe) + vd * ca.cos(pe), rd)
    return ca.vertcat(eta_e, ca.vertcat(u, v, r) - v_f)


def error_forces(p, x, tau, ref):
    """tau_e = M^-1 (tau - F_F), F_F the terms of (3.13) other than M tau_e (with
    v_e + v_f = v substituted); v_d = 0, so its rate is 0."""
    u, v, r = x[3], x[4], x[5]
    ud, vd = ref[3], ref[4]
    dud, dvd, drd = ref[6], 0.0, ref[7]
    xe = error_state(p, x, ref)
    pe, re = xe[2], xe[5]
    c, s = ca.cos(pe), ca.sin(pe)
    F1 = (-p["Mv"] * v * r + p["Xu"] * u + p["Du"] * u * ca.fabs(u)
          + p["Mu"] * (dud * c + ud * s * re - dvd * s + vd * c * re))
    F2 = (p["Mu"] * u * r + p["Yv"] * v + p["Dv"] * v * ca.fabs(v)
          + p["Mv"] * (dud * s - ud * c * re + dvd * c + vd * s * re))
    F3 = (p["Mv"] - p["Mu"]) * u * v + p["Nr"] * r + p["Dr"] * r * ca.fabs(r) + p["Mr"] * drd
    return ca.vertcat((tau[0] - F1) / p["Mu"], (tau[1] - F2) / p["Mv"], (tau[2] - F3) / p["Mr"])


def make_problem(name="falcon_planning", horizon=8):
    ocp = Problem(name, sample_time=0.1, horizon=horizon, discretization="euler",
                  reference_mode="runtime")
    x = ocp.states(["X", "Y", "psi", "u", "v", "r"], scale=[0.5, 0.5, 1.0, 0.2, 0.2, 0.2])
    tau = ocp.inputs(["Fu", "Fv", "Fr"], lower=-500.0, upper=500.0)
    p = {k: ocp.parameter(k, v) for k, v in TABLE_2_1.items()}
    Q = ocp.weight("Q", [0.4] * 6)
    R = ocp.weight("R", [0.01] * 3)
    # the reference and the rates of u_d and r_d that (3.13) needs, as signals of their own
    ref = ocp.references(["Xd", "Yd", "psid", "ud", "vd", "rd", "ud_rate", "rd_rate"],
                         angles=["psid"])
    ocp.set_dynamics(dynamics(p, x, tau))
    xe = error_state(p, x, ref)
    te = error_forces(p, x, ca.vertcat(*tau), ref)
    ocp.set_stage_cost(ca.dot(Q * xe, xe) + ca.dot(R * te, te))
    ocp.set_terminal_cost(0.5 * ca.dot(xe, xe))
    ocp.tracking_error("X", "X", "Xd")
    ocp.tracking_error("Y", "Y", "Yd")
    ocp.tracking_error("psi", "psi", "psid", judged=False)
    for corridor in planner.corridors:
        reference, duration = timed_reference(planner, corridor)
        ocp.add_scenario(Scenario(
            corridor, reference, x0=X0_ERROR, duration=duration,
            description=f"the planned path through the corridor {corridor!r}, 0.5 m off it "
                        "at the start"))
    # what `nmpc-codegen tune examples/falcon_planning.py -o docs/tuned/falcon_planning.json`
    # chose: the default's Gershgorin-shifted exact Hessian lags on this cost (docs/planning.md)
    ocp.use_settings("../docs/tuned/falcon_planning.json")
    ocp.planner = planner
    ocp.thrust_matrix = B  # the thrusts u = B+ tau, for the plots of Figure 3.5
    return ocp


problem = make_problem()
