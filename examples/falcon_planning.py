"""Receding-horizon minimum-curvature path planning for the Falcon (dissertation chapter 3):
the planner of section 3.3 with the parameters of section 3.6.1 (5 m sensing range, 6 uniform
knots, 4 samples inserted between knots, order 4, end multiplicity 4, re-planned every 1 m,
continuity tolerances 1e-2), in corridors bounded by polygonal chains.

`bends` is shaped like the workspace of Figure 3.3 (the figure's coordinates are not printed:
this corridor is ours): straight, a bend up by 3 m, straight, a bend down by 4 m, straight,
so that the path must curve both ways. `narrows` is a second corridor nobody tuned the
planner on: a 1.2 m wide channel with three bends of different lengths.

    nmpc-codegen plan examples/falcon_planning.py --corridor bends --plot docs/img/planning_bends.png
"""

from codegen.planning import Corridor, Planner

BENDS = Corridor(lower=[(0, -1.5), (8, -1.5), (13, 1.5), (19, 1.5), (24, -2.5), (34, -2.5)],
                 upper=[(0, 1.5), (9, 1.5), (14, 4.5), (18, 4.5), (23, 0.5), (34, 0.5)])
NARROWS = Corridor(lower=[(0, -0.6), (6, -0.6), (9, 1.4), (15, 1.4), (17, 0.2), (21, 0.2),
                          (26, -2.3), (32, -2.3)],
                   upper=[(0, 0.6), (6.5, 0.6), (9.5, 2.6), (14.5, 2.6), (16.5, 1.4),
                          (21.5, 1.4), (26.5, -1.1), (32, -1.1)])

planner = Planner(name="falcon_planner", corridors={"bends": BENDS, "narrows": NARROWS})
