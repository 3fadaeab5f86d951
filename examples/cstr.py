"""A continuously stirred tank reactor (a process, not a vehicle): states and inputs of different
units whose scales differ by 1e3 and more (concentrations of tenths of mol/l against
temperatures of 130 deg C; a feed rate of tens of 1/h against a jacket heat flow of thousands
of kJ/h), exponential (Arrhenius) nonlinearity, time in hours.

The van de Vusse reactor A -> B -> C, 2A -> D of Klatt and Engell, "Gain-scheduling trajectory
control of a continuous stirred tank reactor", Computers & Chemical Engineering 22(4-5), 1998,
with the parameters, bounds, start and set point of do-mpc's CSTR example (Fiedler et al.,
"do-mpc: Towards FAIR nonlinear and robust model predictive control", Control Engineering
Practice 140, 2023): the feed F in [5, 100] 1/h and the jacket's heat flow Q_dot in
[-8500, 0] kJ/h control the concentration of the product B. alpha and beta scale two activation
energies and a rate constant (1 nominal; do-mpc's uncertainty ranges are 0.95-1.05 and
0.9-1.1).

State x = [C_a, C_b, T_R, T_K] (mol/l, mol/l, deg C, deg C), input [F, Q_dot]. The cost tracks
C_b and regularizes the inputs, scaled to their ranges.

Written after the default settings were fixed, as a test of them: the default preset lost
this reactor (the Gershgorin shift froze its feed) until its freeze guard, with which it
tracks all 15 cases (docs/vehicles.md; why: docs/cgmres.md). What `nmpc-codegen tune` chose
tracks them at a fifth of the default's instructions: `nmpc-codegen build examples/cstr.py
--settings docs/tuned/cstr.json`.
"""

import casadi as ca

from codegen import Problem, Scenario

KLATT_ENGELL_1998 = {
    "K0_ab": 1.287e12, "K0_bc": 1.287e12, "K0_ad": 9.043e9,  # 1/h, 1/h, l/(mol h)
    "E_A_ab": 9758.3, "E_A_bc": 9758.3, "E_A_ad": 8560.0,   # K
    "H_R_ab": 4.2, "H_R_bc": -11.0, "H_R_ad": -41.85,       # kJ/mol
    "Rou": 0.9342, "Cp": 3.01, "Cp_k": 2.0,                 # kg/l, kJ/(kg K), kJ/(kg K)
    "A_R": 0.215, "V_R": 10.01, "m_k": 5.0,                 # m^2, l, kg
    "T_in": 130.0, "K_w": 4032.0, "C_A0": 5.1,              # deg C, kJ/(h m^2 K), mol/l
    "alpha": 1.0, "beta": 1.0,
}


def dynamics(p, x, F, Q_dot):
    C_a, C_b, T_R, T_K = x
    T = T_R + 273.15
    K_1 = p["beta"] * p["K0_ab"] * ca.exp(-p["E_A_ab"] / T)
    K_2 = p["K0_bc"] * ca.exp(-p["E_A_bc"] / T)
    K_3 = p["K0_ad"] * ca.exp(-p["alpha"] * p["E_A_ad"] / T)
    heat = K_1 * C_a * p["H_R_ab"] + K_2 * C_b * p["H_R_bc"] + K_3 * C_a ** 2 * p["H_R_ad"]
    exchange = p["K_w"] * p["A_R"] * (T_R - T_K)
    return [F * (p["C_A0"] - C_a) - K_1 * C_a - K_3 * C_a ** 2,
            -F * C_b + K_1 * C_a - K_2 * C_b,
            heat / (-p["Rou"] * p["Cp"]) + F * (p["T_in"] - T_R)
            - exchange / (p["Rou"] * p["Cp"] * p["V_R"]),
            (Q_dot + exchange) / (p["m_k"] * p["Cp_k"])]


def make_problem(name="cstr", horizon=20, feed_unit=1.0):
    """feed_unit: the unit of the declared feed input in 1/h (the same OCP in other units)."""
    ocp = Problem(name, sample_time=0.005, horizon=horizon, discretization="rk4")
    x = ocp.states(["C_a", "C_b", "T_R", "T_K"], scale=[0.1, 0.1, 5.0, 5.0])
    F = feed_unit * ocp.input("F", lower=5.0 / feed_unit, upper=100.0 / feed_unit,
                              initial=20.0 / feed_unit)
    Q_dot = ocp.input("Q_dot", lower=-8500.0, upper=0.0, initial=-2000.0)
    prm = {k: ocp.parameter(k, v) for k, v in KLATT_ENGELL_1998.items()}
    Q = ocp.weight("Q", [100.0])
    R = ocp.weight("R", [1e-2, 1e-2])
    Qf = ocp.weight("Qf", [100.0])
    (Cb_d,) = ocp.references(["Cb_d"], states=["C_b"])
    ocp.set_dynamics(dynamics(prm, x, F, Q_dot))
    C_b = x[1]
    inputs = (R[0] * ((F - 20.0) / 95.0) ** 2 + R[1] * ((Q_dot + 2000.0) / 8500.0) ** 2)
    ocp.set_stage_cost(Q[0] * (C_b - Cb_d) ** 2 + inputs)
    ocp.set_terminal_cost(Qf[0] * (C_b - Cb_d) ** 2)
    ocp.tracking_error("C_b", "C_b", "Cb_d")

    start = [0.8, 0.5, 134.14, 130.0]  # do-mpc's
    ocp.add_scenario(Scenario(
        "setpoint", lambda t: [0.6 + 0 * t], x0=start, duration=0.3,
        description="do-mpc's set point C_b = 0.6 mol/l from its start"))
    ocp.add_scenario(Scenario(
        "cold-start", lambda t: [0.6 + 0 * t], x0=[0.5, 0.2, 110.0, 105.0], duration=0.3,
        description="the set point from a reactor 24 deg C cold: no cooling and the feed at "
                    "a bound until it has warmed up"))
    ocp.add_scenario(Scenario(
        "setpoint-mismatch", lambda t: [0.6 + 0 * t], x0=start, duration=0.3,
        plant_parameters={"alpha": 1.05, "beta": 0.9},
        description="the set point with the plant at the edge of do-mpc's uncertainty"))
    return ocp


problem = make_problem()
