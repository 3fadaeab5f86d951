"""The unicycle of unicycle_cgmres.py on its figure-eight with a circular obstacle of radius
0.2 m centred on the reference path (at the point the path passes at t = 2.62 s): a keep-out
constraint (X - Xo)^2 + (Y - Yo)^2 >= r^2 on every stage, hard (kept by the solver's
barrier), or soft with a weight (make_obstacle(soft=...)). The start lies outside it.
"""

import math

from unicycle_cgmres import make_problem

CENTER = (1.5 * math.sin(math.pi / 4), 0.75)   # on the path: sin(0.3 t) = 1/sqrt(2)
RADIUS = 0.2


def make_obstacle(name="unicycle_obstacle", horizon=15, soft=None):
    ocp = make_problem(name, horizon)
    X, Y = ocp.x_sym[0], ocp.x_sym[1]
    ocp.constrain((X - CENTER[0]) ** 2 + (Y - CENTER[1]) ** 2, lower=RADIUS ** 2,
                  name="obstacle", soft=soft, scale=0.05)
    return ocp


problem = make_obstacle()
