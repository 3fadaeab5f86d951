"""The Falcon of falcon_cgmres.py with a terminal constraint and an equality: the predicted
position at the end of the horizon within 0.05 m of the reference's in X and in Y (hard,
terminal), and no sideways motion, sway speed v = 0 (soft: the shooting step has no
multiplier for a hard equality; a sway of 0.1 m/s costs 1e3 * 0.01 = 10, as much as a 3 cm
position error).
"""

import casadi as ca
from falcon_cgmres import make_problem


def make_constrained(name="falcon_terminal_equality", horizon=10):
    ocp = make_problem(name, horizon)
    x, ref = ocp.x_sym, ocp.ref_sym
    ocp.constrain(ca.vertcat(x[0] - ref[0], x[1] - ref[1]), lower=-0.05, upper=0.05,
                  name="terminal_position", stage="terminal", scale=0.05, barrier=1.0)
    ocp.constrain(x[4], lower=0.0, upper=0.0, name="no_sway", soft=1e3)
    ocp.solver_options["residual_bound"] = 1e6
    # six Newton steps per update, not the constrained default's four: with four the plans
    # stop short of the optimum (median suboptimality 5 % on the circle, Y MSE 2.0x the exact
    # NMPC's); five leave the circle's Y at 1.37x, six track all three scenarios within 1.0x
    # (docs/constraints.md)
    ocp.solver_options["gn_iterations"] = 6
    return ocp


problem = make_constrained()
