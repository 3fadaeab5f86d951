"""The Saab SeaEye Falcon in the local level plane (dissertation chapter 2), shared by the
Falcon examples: Table 2.1, the model (2.32)/(2.34), the reference augmentation (6.3) and the
backstepping tracking law (4.33)-(4.43) with its Lyapunov function V2 (4.39), and the nonlinear
PD positioning law (4.4)-(4.5) with its Lyapunov function (4.6)."""

import casadi as ca

from codegen import tangent_augmentation

TABLE_2_1 = {"Mu": 283.6, "Mv": 593.2, "Mr": 29.0, "Xu": 26.9, "Yv": 35.8, "Nr": 3.5,
             "Du": 241.3, "Dv": 503.8, "Dr": 76.9}
# (2.38): generalized forces tau = B u of the four thrusters
B = [[0.7974, 0.8643, 0.8127, 0.8270],
     [0.6032, 0.5029, -0.5824, -0.5610],
     [0.2945, -0.3302, -0.2847, 0.3505]]


def rotation(psi):
    return ca.vertcat(ca.horzcat(ca.cos(psi), -ca.sin(psi), 0),
                      ca.horzcat(ca.sin(psi), ca.cos(psi), 0),
                      ca.horzcat(0, 0, 1))


def coriolis(p, nu):
    """C(v) of (2.30) with the errata of SPEC 8 (entries M_v v and M_u u; skew-symmetric)."""
    u, v = nu[0], nu[1]
    return ca.vertcat(ca.horzcat(0, 0, -p["Mv"] * v),
                      ca.horzcat(0, 0, p["Mu"] * u),
                      ca.horzcat(p["Mv"] * v, -p["Mu"] * u, 0))


def damping(p, nu):
    """D(v) of (2.29)."""
    return ca.diag(ca.vertcat(p["Xu"] + p["Du"] * ca.fabs(nu[0]),
                              p["Yv"] + p["Dv"] * ca.fabs(nu[1]),
                              p["Nr"] + p["Dr"] * ca.fabs(nu[2])))


def dynamics(p, x, tau, w=(0, 0, 0)):
    """(2.32)/(2.34): x = [X, Y, psi, u, v, r], tau = [Fu, Fv, Fr], w a disturbance force."""
    X, Y, psi, u, v, r = (x[i] for i in range(6))
    Fu, Fv, Fr = (tau[i] for i in range(3))
    Mu, Mv, Mr = p["Mu"], p["Mv"], p["Mr"]
    return [u * ca.cos(psi) - v * ca.sin(psi),
            u * ca.sin(psi) + v * ca.cos(psi),
            r,
            (Mv * v * r - p["Xu"] * u - p["Du"] * u * ca.fabs(u) + Fu + w[0]) / Mu,
            (-Mu * u * r - p["Yv"] * v - p["Dv"] * v * ca.fabs(v) + Fv + w[1]) / Mv,
            ((Mu - Mv) * u * v - p["Nr"] * r - p["Dr"] * r * ca.fabs(r) + Fr + w[2]) / Mr]


def reference(xd, yd):
    """A scenario reference t -> [X_d, Y_d, psi_d, u_d, v_d, r_d] from a path p(t) (6.3)."""
    def ref(t):
        px, py = xd(t), yd(t)
        aug = tangent_augmentation(px, py, t)
        return [px, py, aug["psi"], aug["speed"], 0, aug["yaw_rate"]]
    return ref


def _tracking_errors(x, ref):
    """eta~ = eta - eta_d and s = eta' - eta_r' with eta_r' = eta_d' - eta~ (4.33)."""
    eta, nu = ca.vertcat(x[0], x[1], x[2]), ca.vertcat(x[3], x[4], x[5])
    eta_err = eta - ref[0:3]
    eta_d_dot = rotation(ref[2]) @ ref[3:6]
    return eta_err, rotation(x[2]) @ nu - (eta_d_dot - eta_err)


def lyapunov_v2(p, x, ref, Kp=1.0):
    """V2 of (4.39): 1/2 s^T M*(psi) s + 1/2 eta~^T Kp eta~, M* = R M R^T."""
    ref = ca.vertcat(*ref)
    eta_err, s = _tracking_errors(x, ref)
    R = rotation(x[2])
    M = ca.diag(ca.vertcat(p["Mu"], p["Mv"], p["Mr"]))
    return 0.5 * ca.dot(s, R @ M @ R.T @ s) + 0.5 * Kp * ca.dot(eta_err, eta_err)


def backstepping_law(p, x, ref, ref_rate, Kp=1.0, Kd=1.0):
    """The backstepping tracking law (4.43), with eta_r' = eta_d' - (eta - eta_d) (4.33).

    x: state [X, Y, psi, u, v, r]; ref: reference signals [X_d, Y_d, psi_d, u_d, v_d, r_d]
    (SX symbols); ref_rate: their time derivatives. eta_d' = R(psi_d) v_d (6.2) and eta_d'' by
    the chain rule through ref_rate, so the law needs no derivatives beyond the reference's
    own rate. Returns the generalized force tau (3 entries); g = 0 for the Falcon."""
    ref, ref_rate = ca.vertcat(*ref), ca.vertcat(*ref_rate)
    nu, nu_d = ca.vertcat(x[3], x[4], x[5]), ref[3:6]
    R = rotation(x[2])
    eta_d_dot = rotation(ref[2]) @ nu_d
    eta_d_ddot = ca.jacobian(eta_d_dot, ref) @ ref_rate
    eta_err, s = _tracking_errors(x, ref)
    eta_dot = R @ nu
    eta_r_dot = eta_d_dot - eta_err
    nu_r = R.T @ eta_r_dot
    dRT = ca.jacobian(ca.reshape(R.T, 9, 1), x[2])
    RT_dot = ca.reshape(dRT, 3, 3) * x[5]
    nu_r_dot = RT_dot @ eta_r_dot + R.T @ (eta_d_ddot - (eta_dot - eta_d_dot))
    M = ca.diag(ca.vertcat(p["Mu"], p["Mv"], p["Mr"]))
    tau = (M @ nu_r_dot + coriolis(p, nu) @ nu_r + damping(p, nu) @ nu_r
           - R.T @ (Kp * eta_err) - R.T @ (Kd * s))
    return [tau[i] for i in range(3)]


def pd_law(p, x, ref, Kp=10.0, Kd=10.0):
    """The nonlinear PD positioning law (4.4)-(4.5): tau = g(eta) - R^T(psi) (Kp eta~ +
    Kd eta'), eta' = R(psi) v; g = 0 for the Falcon. Returns tau (3 entries)."""
    ref = ca.vertcat(*ref)
    eta_err = ca.vertcat(x[0], x[1], x[2]) - ref[0:3]
    R = rotation(x[2])
    tau = -R.T @ (Kp * eta_err + Kd * (R @ ca.vertcat(x[3], x[4], x[5])))
    return [tau[i] for i in range(3)]


def lyapunov_pd(p, x, ref, Kp=10.0):
    """V of (4.6): 1/2 v^T M v + 1/2 eta~^T Kp eta~."""
    ref = ca.vertcat(*ref)
    eta_err = ca.vertcat(x[0], x[1], x[2]) - ref[0:3]
    nu = ca.vertcat(x[3], x[4], x[5])
    M = ca.diag(ca.vertcat(p["Mu"], p["Mv"], p["Mr"]))
    return 0.5 * ca.dot(nu, M @ nu) + 0.5 * Kp * ca.dot(eta_err, eta_err)
