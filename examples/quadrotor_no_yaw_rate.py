"""The quadrotor of quadrotor.py with a hard equality: no yaw rotation, body rate r = 0 on the
whole prediction (a camera that must not spin). A state equality of relative degree one
through the yaw torque, nonlinear through the gyroscopic term (Jxx - Jyy) p q / Jzz, kept by
the Gauss-Newton step's Riccati sweep (docs/constraints.md). Settings untouched: the default
preset on a vehicle it was not tuned for.
"""

from quadrotor import make_problem


def make_constrained(name="quadrotor_no_yaw_rate", horizon=20):
    ocp = make_problem(name, horizon)
    ocp.constrain(ocp.x_sym[11], lower=0.0, upper=0.0, name="no_yaw_rate")
    ocp.solver_options["residual_bound"] = 0.0  # automatic (the multipliers' size)
    return ocp


problem = make_constrained()
