"""Falcon AUV trajectory tracking by Lyapunov-based MPC (dissertation section 4.3).

The OCP (4.32) is that of section 6.3.4 (falcon_dmpc.make_ocp: the same weights, horizon,
thrusters and auxiliary law), so the distributed family's controllers apply to it too: `lmpc`
is the centralized NMPC over the four thrusters with the contraction constraint (4.32e) on the
first input, built from the backstepping law (4.43) and V2 (4.39); `bsc` is that law alone.
Scenarios of section 4.3.3: Case I (4.63) and Case II (4.64) from x0 = [0.5, 0, 0, 0, 0, 0],
and their robustness tests (Tables 4.1 and 4.2): the plant's hydrodynamic coefficients 30 %
off and an ocean-current force w = [100 N, 100 N, 0] on tau.
"""

import casadi as ca
from falcon_dmpc import MISMATCHED, X0, make_ocp
from falcon_model import TABLE_2_1, reference

from codegen import Scenario

DURATION = 30.0
MISMATCH = 1.3  # the direction of "30 % model parameter error": docs/lmpc.md


def make_problem(name="falcon_lmpc", horizon=5):
    ocp = make_ocp(name, horizon)
    cases = {"case1": (reference(lambda t: 0.5 * t, lambda t: ca.sin(0.5 * t)),
                       "(4.63): x_d = 0.5 t, y_d = sin(0.5 t)"),
             "case2": (reference(lambda t: -ca.sin(0.5 * t), lambda t: ca.sin(0.25 * t)),
                       "(4.64): x_d = -sin(0.5 t), y_d = sin(0.25 t)")}
    for case, (ref, text) in cases.items():
        ocp.add_scenario(Scenario(case, ref, x0=X0, duration=DURATION,
                                  description=text + ", nominal plant"))
        ocp.add_scenario(Scenario(
            f"{case}-robust", ref, x0=X0, duration=DURATION,
            plant_parameters={k: MISMATCH * TABLE_2_1[k] for k in MISMATCHED},
            disturbance={"w_u": 100.0, "w_v": 100.0, "w_r": 0.0},
            description=text + f", plant coefficients x{MISMATCH}, w = [100 N, 100 N, 0] "
                        "(Tables 4.1, 4.2)"))
    return ocp


problem = make_problem()
