"""Harness support of a planning scenario: the generated planner's sources and the C that
computes the tracker's reference from it at run time (templates/planner/planned_reference),
in place of the scenario reference CasADi compiles for a fixed path. The harness then runs
planner and tracker together as a vehicle would: the planner on its slower cadence (one plan
per knot spacing of the timing law), the tracker every sample."""

from __future__ import annotations

import math

import casadi as ca

from .. import __version__
from ..emit.casadi_c import casadi_sources, casadi_work_sizes
from ..emit.render import environment, render
from ..paths import template_root
from .emit import planner_folder
from .planner import reference_plans

DERIVATIVES = 5  # S .. S'''': the recipe's rates need one derivative more than it uses


def augmentation(problem) -> ca.Function:
    """(y = [S, S', .., S''''] at x, x) -> (p, pdot): the planner's reference recipe on the
    timed path near x, xd(tau) = x + speed tau, yd(tau) = the Taylor polynomial of S, at tau = 0
    (exact: S is a polynomial of degree below 5 there)."""
    pl = problem.planner
    tau = ca.SX.sym("tau")
    y = ca.SX.sym("y", DERIVATIVES)
    x = ca.SX.sym("x")
    xd = x + pl.speed * tau
    yd = sum(y[k] * (pl.speed * tau) ** k / math.factorial(k) for k in range(DERIVATIVES))
    ref = ca.vertcat(*pl.reference(xd, yd, tau))
    rate = ca.jacobian(ref, tau)
    p, pdot = (ca.substitute(e, tau, ca.SX(0)) for e in (ref, rate))
    return ca.Function(f"{problem.name}_planref_augment", [y, x],
                       [ca.densify(p), ca.densify(pdot)], {"cse": True})


def reference_files(problem, scenario: str) -> dict[str, str]:
    """The support files that replace the scenario reference of `scenario` (a corridor of
    problem.planner)."""
    pl = problem.planner
    pp, plans = reference_plans(pl, scenario)
    corridor = pl.corridor(scenario)
    files = {k: v for k, v in planner_folder(pp).items()
             if k not in ("CMakeLists.txt", "metadata.json")}
    aug = augmentation(problem)
    files.update(casadi_sources([aug], f"{problem.name}_planref", f"{problem.name}_planref"))
    files[f"{problem.name}_planref_config.h"] = (
        f"#ifndef {problem.name.upper()}_PLANREF_CONFIG_H\n"
        f"#define {problem.name.upper()}_PLANREF_CONFIG_H\n#include <math.h>\n"
        f"typedef double {problem.name}_planref_real;\n"
        f"#define {problem.name.upper()}_PLANREF_M(f) f\n#endif\n")
    ctx = {"p": problem.name, "P": problem.name.upper(), "pl": pl.name, "PL": pl.name.upper(),
           "version": __version__, "scenario": scenario, "nplans": len(plans),
           "x_start": plans[0].x0, "speed": pl.speed, "spacing": pp.h, "nder": DERIVATIVES,
           "samples": pp.s_samples.tolist(), "lower": list(corridor.lower),
           "upper": list(corridor.upper), "poly0": pp.poly[0].ravel().tolist(),
           "sizes": casadi_work_sizes([aug])}
    env = environment(template_root() / "planner")
    files[f"{problem.name}_planned_reference.h"] = render(env, "planned_reference.h.j2", ctx)
    files[f"{problem.name}_planned_reference.c"] = render(env, "planned_reference.c.j2", ctx)
    return files
