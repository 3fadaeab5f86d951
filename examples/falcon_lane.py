"""The Falcon of falcon_cgmres.py held on a lane: its Y on the reference's at every predicted
state, a hard equality on a position (relative degree two through the model: the thrusters
move the speeds, the speeds the position), so the Gauss-Newton step keeps each row two
stages ahead and the lane holds from x_2 on (docs/constraints.md). The dissertation's
scenarios start off the lane while it moves away at 0.5 m/s (infeasible for the first
samples); the *-on-lane ones start on the reference.
"""

import casadi as ca
from falcon_cgmres import make_problem
from falcon_model import reference

from codegen import Scenario


def make_constrained(name="falcon_lane", horizon=10):
    ocp = make_problem(name, horizon)
    x, ref = ocp.x_sym, ocp.ref_sym
    ocp.constrain(x[1] - ref[1], lower=0.0, upper=0.0, name="lane", scale=0.05, barrier=1.0)
    # automatic residual bound: a kept equality leaves the gradient its multipliers' size
    ocp.solver_options["residual_bound"] = 0.0
    ocp.add_scenario(Scenario(
        "sine-on-lane", reference(lambda t: 0.5 * t, lambda t: ca.sin(0.5 * t)),
        x0="reference", duration=40.0, description="the sinusoid from a start on it"))
    ocp.add_scenario(Scenario(
        "eight-on-lane", reference(lambda t: ca.sin(0.5 * t), lambda t: ca.sin(0.25 * t)),
        x0="reference", duration=40.0, description="the figure eight from a start on it"))
    return ocp


problem = make_constrained()
