"""The Falcon on the circle of Case I (0.4 m/s) with its surge speed limited to 0.3 m/s either
way, below the reference's speed, and its sway speed to 0.1 m/s: hard state constraints
that bind all the time (the vehicle cannot keep pace on the circle; the exact NMPC cuts
inside it, where a smaller circle at the limit keeps the phase). The sway limit is what
makes the surge limit bind: with sway free, the exact NMPC meets the surge limit by crabbing
sideways at 0.39 m/s (measured), since the heading is weighted 1e3 times less than position;
with forward surge alone limited, a local optimum reverses at 0.41 m/s.
"""

from falcon_cgmres import make_problem

SURGE_LIMIT = 0.3  # m/s, below the reference's 0.4 m/s
SWAY_LIMIT = 0.1   # m/s
BARRIER = 1.0      # in the cost's units: the Falcon's position weights pull hard


def make_limited(name="falcon_speed_limit", horizon=10, soft=None):
    """soft: None for hard limits, else the penalty weight of both."""
    ocp = make_problem(name, horizon)
    x = ocp.x_sym
    limits = {"soft": soft, "scale": 0.1, "barrier": BARRIER}
    ocp.constrain(x[3], lower=-SURGE_LIMIT, upper=SURGE_LIMIT, name="surge_limit", **limits)
    ocp.constrain(x[4], lower=-SWAY_LIMIT, upper=SWAY_LIMIT, name="sway_limit", **limits)
    # the barriers' slopes at the limits make ||F|| of a transient far larger than the
    # Falcon's bound of 100 (in F's units) without a loss of track: the automatic bound,
    # which takes the hard constraints' pull at their boundaries
    ocp.solver_options["residual_bound"] = 0.0
    return ocp


problem = make_limited()
