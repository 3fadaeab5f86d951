"""The planner's generated folder: CasADi's C of the objective's residual and Jacobian, the
templates of templates/planner (with the common kernels and CMakeLists), metadata.json."""

from __future__ import annotations

from pathlib import Path

from .. import __version__
from ..emit.casadi_c import casadi_sources, casadi_work_sizes
from ..emit.folder import metadata, problem_hash, write_folder
from ..emit.render import environment, render
from ..paths import template_root
from ..status import flags_of
from . import planner as planning
from .planner import PlanningProblem

FLAGS = ("FALLBACK", "CORRIDOR_VIOLATED")


def planner_folder(pp: PlanningProblem) -> dict[str, str]:
    pl = pp.planner
    p = pl.name
    fn = pp.residual
    functions = casadi_sources([fn], p, f"{p}_functions")
    ctx = {
        "p": p, "P": p.upper(), "version": __version__,
        "n": pp.n, "ns": pp.ns, "rows": pp.rows, "nq": pp.s_quad.size,
        "intervals": pl.knots - 1, "order": pl.order, "range": pl.sensing_range,
        "spacing": pp.h, "gn_iterations": pl.gn_iterations, "qp_iterations": pl.qp_iterations,
        "tolerance": pl.tolerance, "regularization": pl.regularization,
        "fraction": pl.fraction, "complementarity_floor": planning.COMPLEMENTARITY_FLOOR,
        "violation_tolerance": planning.VIOLATION_TOLERANCE,
        "C": pp.C.ravel().tolist(), "E_prev": pp.E_prev.ravel().tolist(),
        "fit": pp.fit.ravel().tolist(), "B_shift": pp.B_shift.ravel().tolist(),
        "reach": [int(v) for v in pp.reach], "poly": pp.poly.ravel().tolist(),
        "casadi": casadi_work_sizes([fn], functions), "flags": flags_of(FLAGS),
    }
    settings = {k: getattr(pl, k) for k in ("order", "knots", "multiplicity", "sensing_range",
                                            "samples", "tolerance", "quadrature",
                                            "gn_iterations", "qp_iterations",
                                            "regularization", "fraction")}
    ctx["problem_hash"] = problem_hash({"functions": functions, "settings": settings,
                                        "context": {k: str(v) for k, v in ctx.items()}})
    env = environment(template_root() / "planner")
    files = dict(functions)
    files[f"{p}_config.h"] = render(env, "config.h.j2", ctx)
    files[f"{p}_kernels.h"] = render(env, "kernels.h.j2", ctx)
    files[f"{p}.h"] = render(env, "planner.h.j2", ctx)
    files[f"{p}.c"] = render(env, "planner.c.j2", ctx)
    files["CMakeLists.txt"] = render(env, "CMakeLists.txt.j2",
                                     {**ctx, "single_precision": False,
                                      "sources": [f"{p}.c", f"{p}_functions.c"]})
    interface = {"samples": pp.s_samples.tolist(), "alpha": pp.n, "spacing": pp.h,
                 "range": pl.sensing_range}
    files["metadata.json"] = metadata("planner", p, ctx["problem_hash"], settings, list(files),
                                      interface)
    return files


def generate_planner(pp: PlanningProblem, out: Path, force: bool = False) -> Path:
    write_folder(Path(out), planner_folder(pp), force)
    return Path(out)
