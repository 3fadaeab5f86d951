"""Modified C/GMRES (dissertation section 6.2, Algorithms 6 and 10): single shooting over the
input sequence, input bounds by a barrier (primal, or condensed primal-dual), the
continuation step by forward-difference GMRES, optionally a Newton corrector. Presets:
`dissertation` (Algorithm 6 as published) and `robust` (the default)."""

from __future__ import annotations

from ...derive import OcpFunctions
from ...derive.constraints import hard_equalities
from ...derive.ocp import HESSIANS
from ...problem import Problem
from ..base import SolverFamily, c_constants, merge_options
from . import options as _options
from .options import CGMRESOptions, barrier_chunk
from .reference import BOTH, CGMRESController, bound_kind

__all__ = ["FAMILY", "CGMRESOptions", "CGMRESController", "bound_kind", "BOTH"]


def _own_stage_note(suffix: str) -> str:
    """Why a stage has a Riccati function of its own (the comment of its call in the C)."""
    if suffix == "first":
        return "stage 0: the first-stage constraints' terms and rows (and any kept there)"
    return "its own hard equality rows near the end (ocp.stage_equalities)"


class CgmresFamily(SolverFamily):
    name = "cgmres"
    summary = ("single shooting with barrier input bounds: modified C/GMRES (dissertation, "
               "robust presets) or the shifted Gauss-Newton step with a Riccati sweep")
    presets = _options.PRESETS
    default_preset = _options.DEFAULT_PRESET
    baseline_preset = "dissertation"  # Algorithm 6 as published
    split_option = "split_update"
    variants = _options.VARIANTS
    status_flags = ("CLIPPED", "NO_REFERENCE", "RECOVERED", "FALLBACK", "SOFT_ACTIVE")
    # every general constraint as a term of the costs (derive/constraints.py), but a hard
    # equality: the Riccati sweep's stage equations (options.validated says which steps)
    constraint_kinds = frozenset({"input_box", "equality", "equality_soft"} | {
        f"{stage}_inequality{soft}" for stage in ("path", "first", "terminal")
        for soft in ("", "_soft")})
    sample_values = True
    reports = {"variants": ("codegen.studies.reports:variants_table",
                            "the C/GMRES variants against the oracle (MSE ratio, residual, "
                            "instructions)", ("variants", "offsets")),
               "mompc": ("codegen.studies.mompc_figures:mompc_report",
                         "WS-MOMPC path following against section 5.5.1 (Figures 5.1-5.3 for "
                         "three beta, the exact WS-MOMPC by IPOPT, C against Python)",
                         ("no_timing",))}

    def priority(self, problem: Problem) -> int:
        return 1  # any problem: the general-purpose family

    def options_for(self, problem, preset=None, single_precision=False, **overrides):
        base, merged = merge_options(self, problem, preset, overrides)
        return _options.options_for(problem, preset, single_precision, merged, base)

    def evaluations_per_update(self, options) -> int:
        return options.evals_per_update

    def describe(self, options) -> str:
        if options.step == "gauss_newton":
            return (f"shifted plan, {options.gn_iterations} Newton step(s) by a Riccati sweep, "
                    f"{options.line_search} trial cost evaluation(s) per step")
        return f"{options.evals_per_update} residual evaluations per update"

    def floor_function(self, problem, options):
        if options.stagewise:
            return None  # loops over stage functions: no whole-horizon function to count
        if options.step == "gauss_newton":  # the linearizations (no plain residual per update)
            if options.reuse_factorization:
                return None  # one linearization and chord steps: no single dominant function
            return f"{problem.name}_residual_lin", options.gn_iterations
        return f"{problem.name}_residual", options.evals_per_update

    def tune_candidates(self, problem):
        """The gauss-newton step over its budget (Hessian, Newton steps, trial lengths; the
        preset's own settings first), its chord variants, then the continuation presets."""
        base = self.presets["gauss-newton"]

        def differing(hessian, gn, ls):  # from the preset; the blend with its multiplier band
            diff = {k: v for k, v in (("hessian", hessian), ("gn_iterations", gn),
                                      ("line_search", ls)) if getattr(base, k) != v}
            return {**diff, "mu_band": _options.BLEND_MU_BAND} if hessian == "blend" else diff

        out = [("gauss-newton", {})]
        out += [("gauss-newton", differing(h, gn, ls)) for h in HESSIANS for gn in (1, 2, 3, 5)
                for ls in (0, 1, 2) if differing(h, gn, ls)]
        # the chord variants (gauss-newton-chord's options): cheaper, lose the hardest starts
        # of some vehicles (docs/vehicles_chord.md)
        out += [("gauss-newton", {**differing(h, gn, ls), "reuse_factorization": True})
                for h in HESSIANS for gn in (2, 3) for ls in (0, 1)]
        out += [("robust", {}), ("dissertation", {})]
        if hard_equalities(problem):  # only the Riccati sweep keeps them (options.validated)
            out = [(preset, o) for preset, o in out if preset == "gauss-newton"]
        return out

    def calls_per_update(self, problem, options):
        p, N = problem.name, problem.N
        ocp = OcpFunctions(problem)
        calls = {f"{p}_reference": 1} if problem.reference_mode == "compiled" else {}
        if options.step == "gauss_newton":
            gn = options.gn_iterations
            full = 1 if options.reuse_factorization else gn  # steps that factorize
            calls.update({f"{p}_residual_lin": full, f"{p}_terminal_hessian": full,
                          f"{p}_riccati_backward": full * N, f"{p}_riccati_forward": gn * N,
                          f"{p}_cost": gn * options.line_search})
            if gn > full:
                calls.update({f"{p}_residual_cost": gn - full,
                              f"{p}_riccati_backward_vector": (gn - full) * N})
            for suffix in ocp.riccati_stages.values():  # their own functions
                calls[f"{p}_riccati_backward"] -= full
                calls[f"{p}_riccati_backward_{suffix}"] = full
                if gn > full and ocp.riccati_backward_vector_own:  # the chord steps' too
                    calls[f"{p}_riccati_backward_vector"] -= gn - full
                    calls[f"{p}_riccati_backward_vector_{suffix}"] = gn - full
        else:
            calls[f"{p}_residual"] = options.evals_per_update
        if options.stagewise:  # each pass over the horizon: N stage calls and the terminal
            passes = {"residual": (0, 1), "cost": (1, 0), "residual_lin": (1, 1),
                      "residual_cost": (1, 1)}
            out = {k: v for k, v in calls.items()
                   if k.removeprefix(f"{p}_") not in passes}
            for name, count in calls.items():
                fwd, adj = passes.get(name.removeprefix(f"{p}_"), (0, 0))
                if fwd or adj:
                    step = f"{p}_stage_lin" if name == f"{p}_residual_lin" else f"{p}_stage_step"
                    out[step] = out.get(step, 0) + count * N
                    out[f"{p}_terminal"] = out.get(f"{p}_terminal", 0) + count
                    if adj:
                        out[f"{p}_stage_adjoint"] = out.get(f"{p}_stage_adjoint", 0) + count * N
                    if fwd and ocp.equality_merit is not None:  # from the pass's states
                        out[f"{p}_equality_merit"] = out.get(f"{p}_equality_merit", 0) + count
            for f in ocp.first_stage_loops:  # stage 0 of each pass calls its own
                base = f.name().removesuffix("_first")
                passes = out.get(base, 0) // N
                if passes:
                    out[base] -= passes
                    out[f.name()] = passes
            calls = out
        if problem.general_constraints:
            calls[f"{p}_violation"] = 1
        return calls

    def solution_size(self, problem, options) -> int:
        return problem.N * problem.nu  # U; the state adds Udot (and mu)

    def oracle_settings(self, options) -> dict:
        return options.oracle_settings()

    def controller(self, problem, options, ocp, scenario):
        ref = None if problem.reference_mode == "runtime" else \
            ocp.reference(scenario, f"{problem.name}_reference")
        return CGMRESController(problem, options, ocp, ref)

    @staticmethod
    def layouts(problem, options) -> str:
        """The layouts of the passes over the horizon a folder holds: "stages" (the option
        stagewise: C loops over per-stage functions in every build), else "both": <P>_STAGEWISE
        (config.h) chooses when compiling, the loops when optimizing for size (-Os: code
        that does not grow with N), the whole-horizon functions otherwise (the fewest
        instructions). Both do the same operations in the same order."""
        return "stages" if options.stagewise else "both"

    def model_functions(self, problem, options, ocp, scenario) -> list:
        if options.stagewise:
            return self._functions(problem, options, ocp, scenario, True)
        return [f for _, functions, _ in self.model_files(problem, options, ocp, scenario)
                for f in functions]

    def model_files(self, problem, options, ocp, scenario):
        if options.stagewise:
            return super().model_files(problem, options, ocp, scenario)
        horizon = self._functions(problem, options, ocp, scenario, False)
        stages = self._functions(problem, options, ocp, scenario, True)
        shared = {f.name() for f in horizon} & {f.name() for f in stages}
        P = problem.name.upper()
        return [("model", [f for f in horizon if f.name() in shared], None),
                ("model_horizon", [f for f in horizon if f.name() not in shared],
                 f"!{P}_STAGEWISE"),
                ("model_stages", [f for f in stages if f.name() not in shared],
                 f"{P}_STAGEWISE")]

    def _functions(self, problem, options, ocp, scenario, stagewise: bool) -> list:
        """The model functions of one layout (stagewise: the per-stage functions)."""
        gn = options.step == "gauss_newton"
        if stagewise:  # the passes over the horizon as C loops over these
            functions = [ocp.stage_step, ocp.stage_adjoint, ocp.terminal]
            functions += [ocp.stage_lin] if gn else []
            # stage 0's own where first-stage constraints add to its cost (stage_lin_first
            # only for the Newton step), the hard equalities' merit of the cost
            functions += [f for f in ocp.first_stage_loops if gn or "_stage_lin" not in f.name()]
            functions += [ocp.equality_merit] if ocp.equality_merit is not None else []
        else:
            functions = [ocp.residual, ocp.cost]
        if gn:
            reuse = options.reuse_factorization
            if not stagewise:
                functions.append(ocp.residual_lin)
            functions += [ocp.terminal_hessian(options.hessian),
                          ocp.riccati_backward(options.hessian, reuse), ocp.riccati_forward]
            functions += [ocp.sample_prediction] if options.split_update else []
            if reuse:
                functions += [] if stagewise else [ocp.residual_cost]
                functions.append(ocp.riccati_backward_vector)
                functions += list(ocp.riccati_backward_vector_own.values())
            functions += list(ocp.riccati_backward_own(options.hessian, reuse).values())
            if options.init_curvature != options.hessian:  # the init's own sweep
                init = options.init_curvature
                functions += [ocp.terminal_hessian(init, "init_"),
                              ocp.riccati_backward(init, False, "init_"),
                              *ocp.riccati_backward_own(init, False, "init_").values()]
        if ocp.violation is not None:
            functions.append(ocp.violation)
        if self._pulls(options, ocp):
            functions.append(ocp.constraint_pull)
        if ocp.hold is not None:
            functions.append(ocp.hold)
        if problem.reference_mode == "compiled":
            functions.append(ocp.reference(scenario, f"{problem.name}_reference"))
        if ocp.fallback is not None and options.recovery == "reinit":
            functions.append(ocp.fallback)
        return functions

    @staticmethod
    def _pulls(options, ocp) -> bool:
        """Whether the automatic residual bound takes the hard constraints' pull."""
        return not options.residual_bound > 0.0 and ocp.constraint_pull is not None

    def context(self, problem, options, ocp, scenario, preset: str) -> dict:
        n = problem.N * problem.nu
        pd = options.formulation == "primal_dual"
        constants = c_constants(options) + [
            {"name": "GAMMA_FINAL", "value": options.gamma_final, "integer": False,
             "doc": "barrier weight after init (the OCP the solver tracks)"},
            {"name": "MARGIN", "value": options.margin, "integer": False,
             "doc": "inputs stay this far inside their bounds (2 fd_step)"},
            {"name": "T_F", "value": problem.N * problem.prediction_step, "integer": False,
             "doc": "prediction horizon length N * step (s)"}]
        spA, spB = ocp.jacobian_sparsity
        gn = options.step == "gauss_newton"
        return {
            "gauss_newton": options.step == "gauss_newton",
            "constraint_pull": self._pulls(options, ocp),
            "layouts": self.layouts(problem, options),
            "constraints": ocp.violation is not None,
            "equalities": ocp.has_hard_equalities,
            "first_stage": ocp.first_stage_cost is not None,
            "state_equalities": ocp.state_equality_rows,
            "coupled_stages": ocp.coupled_stages,
            "init_sweep": gn and options.init_curvature != options.hessian,
            "own_stages": [("0" if i == 0 else f"N - {problem.N - i}", suffix,
                            _own_stage_note(suffix))
                           for i, suffix in ocp.riccati_stages.items()] if gn else [],
            "nnz_a": spA.nnz(), "nnz_b": spB.nnz(), "npacked": problem.nx * (problem.nx + 1) // 2,
            "nfactor": problem.nu * (problem.nu + 1) // 2,
            # the chord steps' factors of each stage's hard equality rows (the longest)
            "nequality_factor": max([ocp.equality_factor_size(None)]
                                    + [ocp.equality_factor_size(i) for i in ocp.riccati_stages])
            if gn and ocp.has_hard_equalities else 0,
            "barrier_chunk": barrier_chunk(problem, options.margin)
            if options.barrier_log_products else 1,
            "nun": n, "kdim": max(options.k_max, options.corrector_k,
                                  options.init_krylov_dim or n),
            "init_kdim": options.init_krylov_dim or n,
            "opts": options, "preset": preset, "constants": constants,
            "fallback": problem.fallback is not None and options.recovery == "reinit",
            "pd": pd, "precond": options.preconditioner == "diagonal",
            "bound_kinds": [bound_kind(i) for i in problem.input_specs],
            "evals_per_update": options.evals_per_update,
            "state_size": (3 if pd else 2) * n,
            "solution_size": n,
        }


FAMILY = CgmresFamily()
