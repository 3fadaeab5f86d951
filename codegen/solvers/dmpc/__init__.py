"""Distributed NMPC (dissertation section 6.3): the centralized NMPC over the inputs, the
parallel DMPC (Algorithm 8), the sequential mDMPC with contraction constraints (Algorithm 9)
and the auxiliary law alone (BSC); every horizon problem by a fixed-iteration Gauss-Newton
SQP with an interior-point box QP."""

from __future__ import annotations

import math

import casadi as ca

from ...derive.decomposition import check_decomposition
from ...errors import ProblemError, UsageError
from ...problem import Problem
from ..base import SolverFamily, c_constants, merge_options
from . import options as _options
from .options import CONTROLLERS, DmpcOptions
from .reference import DistributedController, contraction_check

__all__ = ["FAMILY", "CONTROLLERS", "DmpcOptions", "DistributedController"]


class DmpcFamily(SolverFamily):
    name = "dmpc"
    summary = "distributed NMPC (needs an input allocation and subsystems)"
    presets = _options.PRESETS
    default_preset = _options.DEFAULT_PRESET
    controllers = CONTROLLERS
    status_flags = ("CONTRACTION_RELAXED", "LAW_SATURATED", "CONSTRAINT_RELAXED")
    runtime_reference = False
    closed_loop_oracle = ("the oracle of the distributed solvers is IPOPT per horizon "
                          "problem, reported by `nmpc-codegen report dmpc`")
    reports = {"dmpc": ("codegen.studies.dmpc_tables:dmpc_report",
                        "the distributed solvers' Tables 6.4/6.5 (MSE, time per update, mDMPC "
                        "relaxations, suboptimality against IPOPT)", ("no_timing",)),
               "lmpc": ("codegen.studies.lmpc_tables:lmpc_report",
                        "Lyapunov-based MPC against Tables 4.1/4.2 (backstepping, LMPC, the "
                        "exact LMPC by IPOPT, contraction at every sample, suboptimality)",
                        ("no_timing",))}

    def priority(self, problem: Problem) -> int:
        return 2 if problem.allocation is not None else 0

    # state constraints on every stage and at the end, as terms of the horizon problems'
    # costs (derive/constraints.py); first-stage constraints affine in the inputs, hard, as
    # bounds on each subproblem's first force (reference.py _first_interval)
    constraint_kinds = frozenset({"input_box", "equality_soft", "path_inequality",
                                  "path_inequality_soft", "terminal_inequality",
                                  "terminal_inequality_soft", "first_inequality"})

    def validate(self, problem: Problem) -> None:
        super().validate(problem)
        for c in problem.general_constraints:
            uses_inputs = ca.depends_on(c.expr, problem.u_sym)
            if c.stage != "first" and uses_inputs:
                raise ProblemError(f"constraint {c.name!r}: depends on the inputs; the "
                                   "distributed solvers take constraints on the inputs on the "
                                   "first stage only (stage='first'), elsewhere on the states")
            if c.stage == "first" and not uses_inputs:
                raise ProblemError(f"constraint {c.name!r}: a first-stage constraint on the "
                                   "states only; x_0 is the measurement, which no decision "
                                   "changes (constrain the inputs, or use stage='path')")
            if c.stage == "first" and ca.depends_on(ca.jacobian(c.expr, problem.u_sym),
                                                     problem.u_sym):
                raise ProblemError(f"constraint {c.name!r}: not affine in the inputs; the "
                                   "distributed solvers turn a first-stage constraint into "
                                   "bounds on each subproblem's first force, which needs "
                                   "g = g0(x) + G(x) u")
        check_decomposition(problem)

    def options_for(self, problem, preset=None, single_precision=False, **overrides):
        opts, _ = merge_options(self, problem, preset, overrides)
        return opts.validated(problem)

    def controller_of(self, options) -> str:
        return options.controller

    def describe(self, options) -> str:
        return (f"controller {options.controller}, {options.sqp_iterations} SQP iterations "
                f"of {options.qp_iterations} QP iterations per horizon problem")

    def solution_size(self, problem, options) -> int:
        return problem.N * (problem.nu + problem.nforce)  # all of it: U, then T

    def run_checks(self, problem, options, ocp, scenario, run) -> dict:
        """LMPC and mDMPC: the contraction constraint at every sample of the run, as applied:
        dV/dx f(x_k, u_k) - dV/dx f(x_k, h(x_k)) = c'(B u_k - h) (f is affine in tau)."""
        if options.controller not in ("lmpc", "mdmpc"):
            return {}
        return {"contraction": contraction_check(self.controller(problem, options, ocp,
                                                                 scenario), run)}

    def controller(self, problem, options, ocp, scenario):
        ref = ocp.reference(scenario, f"{problem.name}_reference")
        return DistributedController(problem, options, ref, ocp.decomposition)

    def model_functions(self, problem, options, ocp, scenario) -> list:
        if problem.reference_mode != "compiled":
            raise UsageError("the distributed solvers support compiled references only")
        dec = ocp.decomposition
        functions = [f for inst in [dec.central] + dec.subsystems for f in inst.functions]
        functions += [dec.assumed_step, ocp.reference(scenario, f"{problem.name}_reference")]
        if problem.auxiliary is not None:
            functions += [dec.auxiliary, dec.force_reference]
        if dec.first_rows is not None:  # in the forces (subproblems) or the inputs (centralized)
            functions.append(dec.first_rows if options.controller in ("dmpc", "mdmpc")
                             else dec.first_input_rows)
        return functions

    def context(self, problem, options, ocp, scenario, preset: str) -> dict:
        dec = ocp.decomposition
        subs = [{"name": sub.name, "force": inst.force, "force_name": sub.force,
                 "states": inst.states}
                for sub, inst in zip(problem.subsystems, dec.subsystems)]
        constants = c_constants(options) + [
            {"name": "TAU_MAX", "value": dec.force_bound, "integer": False,
             "doc": "force bound u_max / ||B^+||_inf (Proposition 1)"},
            {"name": "DTAU", "value": problem.prediction_step, "integer": False,
             "doc": "prediction step (s)"}]
        first_lo, first_hi = dec.first_bounds
        centralized = options.controller in ("nmpc", "lmpc")
        nqprow = (options.controller == "lmpc") \
            + (sum(math.isfinite(v) for v in first_lo + first_hi) if centralized else 0)
        return {
            "first_rows": dec.first_rows is not None and not centralized,
            "first_input_rows": dec.first_rows is not None and centralized,
            # the centralized QP's rows at most: LMPC's contraction row, the finite sides
            "nqprow": nqprow,
            "nfirst": len(first_lo),
            "first_lo": first_lo, "first_hi": first_hi,
            "nforce": dec.nforce, "nsub": len(subs), "subsystems": subs,
            "instances": [dec.central] + dec.subsystems,
            "opts": options, "preset": preset, "constants": constants,
            "controller_code": CONTROLLERS.index(options.controller),
            "controllers": CONTROLLERS,
            "B": [float(v) for v in dec.B.ravel()],
            "B_pinv": [float(v) for v in dec.B_pinv.ravel()],
            "state_size": self.solution_size(problem, options),
            "solution_size": self.solution_size(problem, options),
        }

    def metadata_settings(self, problem, options, scenario, preset, single_precision) -> dict:
        out = super().metadata_settings(problem, options, scenario, preset, single_precision)
        return {k: out[k] for k in ("preset", "options", "N", "step", "scenario",
                                    "single_precision")}


FAMILY = DmpcFamily()
