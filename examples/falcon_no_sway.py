"""The Falcon of falcon_cgmres.py with a hard equality: no sideways motion, sway speed v = 0 on
the whole prediction. A state equality of relative degree one (the sway thrust Fv moves v
within one step), so the Gauss-Newton step keeps it through its Riccati sweep: each stage's
Fv is solved from the linearized v_{i+1} = 0 (docs/constraints.md). The soft version is
falcon_terminal_equality.py's no_sway.
"""

from falcon_cgmres import make_problem


def make_constrained(name="falcon_no_sway", horizon=10):
    ocp = make_problem(name, horizon)
    ocp.constrain(ocp.x_sym[4], lower=0.0, upper=0.0, name="no_sway", scale=0.1, barrier=1.0)
    # automatic residual bound: a kept equality leaves the gradient its multipliers' size
    ocp.solver_options["residual_bound"] = 0.0
    return ocp


problem = make_constrained()
