"""Falcon AUV trajectory tracking by modified C/GMRES (dissertation section 6.2.4).

State x = [X, Y, psi, u, v, r] (pose in the inertial frame, body velocities), input
tau = [Fu, Fv, Fr] (generalized thrust), model (2.32)/(2.34) with Table 2.1, reference
p(t) augmented by (6.3) with exact derivatives.
"""

import casadi as ca

from codegen import Problem, Scenario
from codegen.references import tangent_augmentation

TABLE_2_1 = {"Mu": 283.6, "Mv": 593.2, "Mr": 29.0, "Xu": 26.9, "Yv": 35.8, "Nr": 3.5,
             "Du": 241.3, "Dv": 503.8, "Dr": 76.9}
X0 = [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]


def falcon_reference(xd, yd):
    """Return a scenario reference t -> [X_d, Y_d, psi_d, u_d, v_d, r_d] from a path p(t)."""
    def reference(t):
        px, py = xd(t), yd(t)
        aug = tangent_augmentation(px, py, t)
        return [px, py, aug["psi"], aug["speed"], 0, aug["yaw_rate"]]
    return reference


def make_problem(name="falcon_cgmres", horizon=10):
    ocp = Problem(name, sample_time=0.1, horizon=horizon, discretization="euler")
    X, Y, psi, u, v, r = ocp.states(["X", "Y", "psi", "u", "v", "r"])
    Fu, Fv, Fr = ocp.inputs(["Fu", "Fv", "Fr"], lower=-500.0, upper=500.0)
    p = {name: ocp.parameter(name, value) for name, value in TABLE_2_1.items()}
    wu, wv, wr = ocp.disturbances(["w_u", "w_v", "w_r"])
    Q = ocp.weight("Q", [1e4, 1e4, 10, 10, 1, 10])
    R = ocp.weight("R", [1e-4, 1e-4, 1e-2])
    Qf = ocp.weight("Qf", [10, 10, 1, 1, 1, 1])
    ref = ocp.references(["Xd", "Yd", "psid", "ud", "vd", "rd"], angles=["psid"])

    Mu, Mv, Mr = p["Mu"], p["Mv"], p["Mr"]
    ocp.set_dynamics([
        u * ca.cos(psi) - v * ca.sin(psi),
        u * ca.sin(psi) + v * ca.cos(psi),
        r,
        (Mv * v * r - p["Xu"] * u - p["Du"] * u * ca.fabs(u) + Fu + wu) / Mu,
        (-Mu * u * r - p["Yv"] * v - p["Dv"] * v * ca.fabs(v) + Fv + wv) / Mv,
        ((Mu - Mv) * u * v - p["Nr"] * r - p["Dr"] * r * ca.fabs(r) + Fr + wr) / Mr,
    ])
    x = ca.vertcat(X, Y, psi, u, v, r)
    e = x - ca.vertcat(*ref)
    tau = ca.vertcat(Fu, Fv, Fr)
    ocp.set_stage_cost(ca.dot(Q * e, e) + ca.dot(R * tau, tau))
    ocp.set_terminal_cost(ca.dot(Qf * e, e))
    ocp.tracking_error("X", "X", "Xd")
    ocp.tracking_error("Y", "Y", "Yd")
    ocp.tracking_error("psi", "psi", "psid")
    # Residual monitor: tracked runs peak near ||G|| = 75 in the saturated start from x0 (the
    # dissertation preset); runs that lose the reference exceed 100 for seconds.
    ocp.solver_options["residual_bound"] = 100.0

    ocp.add_scenario(Scenario(
        "circle", falcon_reference(lambda t: 0.8 * ca.cos(0.5 * t),
                                   lambda t: 0.8 * ca.sin(0.5 * t)),
        x0=X0, duration=40.0, description="Case I (6.16): circle of radius 0.8 m"))
    ocp.add_scenario(Scenario(
        "sine", falcon_reference(lambda t: 0.5 * t, lambda t: ca.sin(0.5 * t)),
        x0=X0, duration=40.0, description="Case II (6.17): sinusoid"))
    ocp.add_scenario(Scenario(
        "eight", falcon_reference(lambda t: ca.sin(0.5 * t), lambda t: ca.sin(0.25 * t)),
        x0=X0, duration=40.0, description="Case III (6.18): figure eight"))
    return ocp


problem = make_problem()
