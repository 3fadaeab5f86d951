"""The Falcon of falcon_cgmres.py with a hard terminal equality: the predicted position at the
end of the horizon on the reference's, X_N = X_ref,N and Y_N = Y_ref,N. Of relative degree two
through the model (the thrusters move the speeds, the speeds the position), so the
Gauss-Newton step keeps its rows on stage N-2 as functions of x_{N-1} (docs/constraints.md);
falcon_terminal_equality.py holds the same position to within 5 cm as an inequality.
"""

import casadi as ca
from falcon_cgmres import make_problem


def make_constrained(name="falcon_terminal_position", horizon=10):
    ocp = make_problem(name, horizon)
    x, ref = ocp.x_sym, ocp.ref_sym
    ocp.constrain(ca.vertcat(x[0] - ref[0], x[1] - ref[1]), lower=0.0, upper=0.0,
                  name="terminal_position", stage="terminal", scale=0.05, barrier=1.0)
    # automatic residual bound: a kept equality leaves the gradient its multipliers' size
    ocp.solver_options["residual_bound"] = 0.0
    return ocp


problem = make_constrained()
