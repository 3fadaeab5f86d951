"""The Falcon of falcon_cgmres.py as if its sway and yaw forces came from one lateral tunnel
thruster 0.3 m ahead of the centre of gravity: Fr = 0.3 Fv at every stage, a hard equality
on the inputs (an actuator coupling; the vehicle becomes underactuated in sway and yaw).
The Gauss-Newton step keeps it through its Riccati sweep: each stage's inputs are solved
with the linearized coupling as a stage equation (docs/constraints.md).
"""

from falcon_cgmres import make_problem

LEVER = 0.3  # m, the thruster's distance ahead of the centre of gravity


def make_constrained(name="falcon_bow_thruster", horizon=10):
    ocp = make_problem(name, horizon)
    Fv, Fr = ocp.u_sym[1], ocp.u_sym[2]
    ocp.constrain(Fr - LEVER * Fv, lower=0.0, upper=0.0, name="bow_thruster", scale=10.0,
                  barrier=1.0)
    ocp.solver_options["residual_bound"] = 0.0  # automatic (the multipliers' size)
    return ocp


problem = make_constrained()
