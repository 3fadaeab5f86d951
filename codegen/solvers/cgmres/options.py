"""Generation-time settings of the single-shooting barrier NMPC family (modified C/GMRES,
SPEC 5.1) and its presets."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ...errors import ProblemError
from ...derive.ocp import HESSIANS
from ..base import setting, validate_settings


@dataclass(frozen=True)
class CGMRESOptions:
    """Every field: default, constraint, meaning; `c=` fields are config-header constants."""

    step: str = setting("continuation", "the step of an update: the continuation predictor "
                        "(Algorithm 6, + correctors), or the plan shifted by one sample and "
                        "Gauss-Newton steps solved by a Riccati sweep", kind="choice",
                        choices=("continuation", "gauss_newton"))
    gn_iterations: int = setting(1, "gauss_newton: Newton steps per update",
                                 kind="integer", minimum=1, c="GN_ITERATIONS")
    hessian: str = setting("gauss_newton", "gauss_newton: the LQ model's curvature, the stage "
                           "cost's Hessian (Gauss-Newton), the Hamiltonian's convexified by "
                           "the Gershgorin shift, the cost's on a stage where the shift "
                           "would freeze an input (exact), or the cost's plus the largest share "
                           "of the model's curvature of 1, 1/4, 0 that leaves the "
                           "stage half its convex curvature in every direction (blend)",
                           kind="choice",
                           choices=HESSIANS)
    init_hessian: str = setting("same", "gauss_newton: the curvature of the init's Newton "
                                "steps (same: hessian's; else one of its choices, a second set "
                                "of Riccati stage functions)", kind="choice",
                                choices=("same",) + HESSIANS)
    reuse_factorization: bool = setting(False, "gauss_newton: the Newton steps after the "
                                        "first of an update reuse its Riccati factorization "
                                        "(chord steps: new residual and right-hand side, the "
                                        "first step's LQ model)", kind="bool")
    barrier_log_products: bool = setting(False, "the barrier sum takes one log of the "
                                         "product of as many distance factors as stay normal "
                                         "numbers in float (barrier_chunk), not one log each",
                                         kind="bool")
    split_update: bool = setting(False, "gauss_newton: also the split update, prepare (the "
                                 "update at the predicted state, before the measurement) and "
                                 "feedback (the prepared input corrected by the first-stage "
                                 "gain: the latency path)", kind="bool")
    stagewise: bool = setting(False, "the horizon's model functions as per-stage CasADi "
                              "functions called in a C loop in every build: code size "
                              "independent of N (else the folder holds both layouts, and "
                              "<P>_STAGEWISE picks when compiling: the loops at -Os, the "
                              "straight-line functions, fewer instructions, otherwise)",
                              kind="bool")
    line_search: int = setting(0, "gauss_newton: step halvings tried on the barrier cost "
                               "(Armijo), all evaluated (constant time); 0: full steps",
                               kind="integer", minimum=0, c="LINE_SEARCH")
    zeta: float = setting(10.0, "continuation gain, A_s = -zeta I", minimum=0, open_min=True,
                          c="ZETA")
    k_max: int = setting(4, "GMRES iterations of the continuation step per update (fixed)",
                         kind="integer", minimum=1, c="K_MAX")
    fd_step: float = setting(1e-5, "forward-difference step delta", minimum=0, open_min=True,
                             c="FD_STEP")
    gamma_init: float = setting(1e2, "barrier weight of the first initialization solve",
                                minimum=0, open_min=True, c="GAMMA_INIT")
    gamma_factor: float = setting(0.1, "gamma_{l+1} = gamma_factor * gamma_l", minimum=0,
                                  maximum=1, open_min=True, c="GAMMA_FACTOR")
    gamma_levels: int = setting(6, "l_max: barrier levels at init; gamma stays at the last",
                                kind="integer", minimum=1, c="GAMMA_LEVELS")
    init_newton_iters: int = setting(20, "Newton iterations per gamma level at init (at most)",
                                     kind="integer", minimum=0, c="INIT_NEWTON_ITERS")
    init_krylov_dim: int = setting(0, "GMRES dimension of each Newton step at init (0: N nu)",
                                   kind="integer", minimum=0)
    init_gmres_restarts: int = setting(1, "GMRES cycles per Newton step at init",
                                       kind="integer", minimum=1, c="INIT_GMRES_RESTARTS")
    init_line_search: int = setting(8, "step halvings per Newton step at init, at most",
                                    kind="integer", minimum=0, c="INIT_LINE_SEARCH")
    armijo: float = setting(1e-4, "sufficient decrease of the barrier cost at init",
                            minimum=0, maximum=0.5, open_min=True, open_max=True, c="ARMIJO")
    horizon_alpha: float = setting(0.0, "T(t) = T_f (1 - exp(-alpha t)); 0: T = T_f always",
                                   minimum=0, c="HORIZON_ALPHA")
    fraction_to_boundary: float = setting(0.995, "an input moves at most this fraction of its "
                                          "distance to a bound per step", minimum=0, maximum=1,
                                          open_min=True, open_max=True,
                                          c="FRACTION_TO_BOUNDARY")
    residual_bound: float = setting(1e3, "||G|| above this reports DIVERGED (tracking lost); 0: "
                                    "automatic, max(1e3, 100 (||G|| of the initial input guess "
                                    "at the start + that of the hard constraints pulling at "
                                    "their boundary slopes))", minimum=0, c="RESIDUAL_BOUND")
    warm_start: bool = setting(True, "the continuation GMRES starts from the previous Udot",
                               kind="bool")
    formulation: str = setting("barrier", "input bounds: primal barrier or condensed "
                               "primal-dual", kind="choice", choices=("barrier", "primal_dual"))
    preconditioner: str = setting("none", "none, or diagonal (frozen diag F0_U + current "
                                  "Sigma)", kind="choice", choices=("none", "diagonal"))
    corrector_k: int = setting(0, "GMRES iterations of the Newton corrector (0: none)",
                               kind="integer", minimum=0, c="CORRECTOR_K")
    corrector_steps: int = setting(1, "Newton corrector steps per update", kind="integer",
                                   minimum=1, c="CORRECTOR_STEPS")
    mu_floor: float = setting(0.005, "primal-dual: mu never drops below mu_floor * mu_old",
                              minimum=0, maximum=1, open_min=True, open_max=True, c="MU_FLOOR")
    mu_band: float = setting(0.0, "primal-dual: after a step each mu is kept within "
                             "[1/mu_band, mu_band] times gamma / w(U) at the new U (IPOPT's "
                             "safeguard of the bound multipliers, its kappa_Sigma); 0: off",
                             minimum=0, c="MU_BAND")
    recovery: str = setting("none", "after DIVERGED: nothing, or re-initialize at the next "
                            "update (and apply the fallback law meanwhile)", kind="choice",
                            choices=("none", "reinit"))

    @property
    def init_curvature(self) -> str:
        """The curvature of the init's Newton steps."""
        return self.hessian if self.init_hessian == "same" else self.init_hessian

    def validated(self, problem) -> "CGMRESOptions":
        validate_settings(self)
        n = problem.N * problem.nu
        for name in ("k_max", "init_krylov_dim", "corrector_k"):
            if getattr(self, name) > n:
                raise ProblemError(f"solver option {name} = {getattr(self, name)}: at most "
                                   f"N * nu = {n} (the number of unknowns)")
        if self.reuse_factorization and self.step != "gauss_newton":
            raise ProblemError("solver option reuse_factorization: only for step = "
                               "gauss_newton (the continuation step has no factorization)")
        if self.split_update and self.step != "gauss_newton":
            raise ProblemError("solver option split_update: only for step = gauss_newton (its "
                               "feedback takes the Riccati sweep's first-stage gain)")
        equalities = [c.name for c in problem.general_constraints if c.is_hard_equality]
        if equalities and self.step != "gauss_newton":
            raise ProblemError(
                f"hard equality constraint {equalities[0]!r}: kept by the Riccati sweep of "
                "step = gauss_newton (the gauss-newton and gauss-newton-chord presets); the "
                "continuation step does not take it: declare it soft with a weight")
        if 0.0 < self.mu_band < 1.0:
            raise ProblemError(f"solver option mu_band = {self.mu_band}: 0 (off) or at least 1 "
                               "(the band [1/mu_band, mu_band] around gamma / w)")
        for inp in problem.input_specs:
            width = inp.upper - inp.lower
            if math.isfinite(width) and self.fd_step > 1e-3 * width:
                raise ProblemError(f"solver option fd_step = {self.fd_step}: too large for the "
                                   f"bounds of input {inp.name!r} (width {width}); use at most "
                                   f"{1e-3 * width:g}")
        return self

    @property
    def margin(self) -> float:
        """Inputs stay this far inside their bounds (finite-difference points too)."""
        return 2.0 * self.fd_step

    @property
    def gamma_final(self) -> float:
        gamma = self.gamma_init
        for _ in range(self.gamma_levels - 1):
            gamma = gamma * self.gamma_factor
        return gamma

    @property
    def evals_per_update(self) -> int:
        """Residual evaluations per update. Continuation: the shifted point, the warm-start
        product, the predictor's Krylov products, the correctors, and the monitor at the new
        point. Gauss-Newton: one linearization (the residual with the states and Jacobians)
        per step (the monitor takes the residual of the last one; the line search adds
        line_search cost evaluations per step)."""
        if self.step == "gauss_newton":
            return self.gn_iterations
        corr = self.corrector_steps * (1 + self.corrector_k) if self.corrector_k else 0
        return 1 + (1 if self.warm_start else 0) + self.k_max + corr + 1

    def oracle_settings(self) -> dict:
        """What defines the OCP this solver approximates, beyond the problem (for the oracle)."""
        return {"gamma": self.gamma_final, "horizon_alpha": self.horizon_alpha}


PRESETS = {
    # Algorithm 6 with the settings of section 6.2.4.
    "dissertation": CGMRESOptions(),
    # Condensed primal-dual bounds, frozen diagonal preconditioner, predictor GMRES(3) from
    # zero and one Newton corrector GMRES(5) per sample (docs/robust_cgmres.md).
    "robust": CGMRESOptions(formulation="primal_dual", preconditioner="diagonal", k_max=3,
                            warm_start=False, corrector_k=5, corrector_steps=1,
                            recovery="reinit"),
    # The plan shifted by one sample, then two Newton steps on the condensed primal-dual
    # system with the Hamiltonian's Hessian convexified, each solved exactly by a Riccati
    # sweep and tried at 1 and 1/2 (docs/cgmres.md, docs/vehicles.md); the barrier sum by
    # logs of products of distance factors (the same tracking, 6 % fewer instructions:
    # docs/firmware.md).
    "gauss-newton": CGMRESOptions(step="gauss_newton", formulation="primal_dual",
                                  recovery="reinit", residual_bound=0.0, gn_iterations=2,
                                  hessian="exact", line_search=1, barrier_log_products=True),
}
# gauss-newton with its second Newton step a chord step on the first's Riccati factorization:
# about 23 % fewer instructions per update (docs/benchmarks.md); not the default: it loses 12
# of the 110 cases of the vehicles table (docs/vehicles_chord.md) where the default loses 1.
PRESETS["gauss-newton-chord"] = replace(PRESETS["gauss-newton"], reuse_factorization=True)
DEFAULT_PRESET = "gauss-newton"
# the multiplier band the blend curvature is used with (examples/settings/blend_hessian.json,
# tune's blend candidates): its longer steps can cross an input's range (docs/cgmres.md)
BLEND_MU_BAND = 1e3

# Variants compared by `nmpc-codegen report variants` (docs/robust_cgmres.md): name ->
# (preset, option overrides, what it is).
VARIANTS = {
    "literal": ("dissertation", {}, "Algorithm 6 as published (primal barrier, GMRES(4) "
                                    "warm-started, no corrector)"),
    "robust": ("robust", {}, "the default: primal-dual condensed, diagonal preconditioner, "
                             "predictor GMRES(3) from zero, corrector GMRES(5)"),
    "note": ("robust", {"k_max": 4}, "the research note's configuration: robust with "
                                     "predictor GMRES(4)"),
    "robust-c4": ("robust", {"corrector_k": 4}, "robust with corrector GMRES(4)"),
    "robust-2c3": ("robust", {"k_max": 4, "corrector_k": 3, "corrector_steps": 2},
                   "predictor GMRES(4), two corrector steps of GMRES(3)"),
    "robust-warm": ("robust", {"warm_start": True},
                    "robust with the predictor warm-started by the previous Udot"),
    "no-preconditioner": ("robust", {"preconditioner": "none"},
                          "robust without the preconditioner"),
    "no-corrector": ("robust", {"corrector_k": 0, "k_max": 9},
                     "robust without the corrector, predictor GMRES(9)"),
    "primal-robust": ("robust", {"formulation": "barrier"},
                      "primal barrier with the preconditioner and the corrector"),
}

# The Newton budget of the gauss-newton step at least, where a problem declares general
# constraints: measured on tests/test_constraints.py's cart and the examples of
# docs/constraints.md (two or three steps lose the cart at its speed limit; the Falcon's hard
# no-sway equality at N = 5 on the eight, its inputs at their bounds for 40 samples: X 2.04x
# the exact NMPC's with two steps, 1.52x with three, 1.17x with four).
CONSTRAINED_BUDGET = {"gn_iterations": 4, "line_search": 1}

FLOAT_EPS = 1.1920929e-07
# Krylov dimensions of a preset larger than the N nu unknowns of a short horizon are capped
# at N nu (GMRES converges exactly there); a value the user sets is checked instead.
KRYLOV_SETTINGS = ("k_max", "corrector_k")


def float_fd_step(problem) -> float:
    """Forward-difference step for single precision: 0.2 sqrt(eps_float) times the input
    scale (the largest finite bound); the double default 1e-5 vanishes in float against
    inputs of hundreds. Measured on the 9 Falcon cases (docs/firmware.md): steps of 0.02 to
    0.05 N track all 9 within 1.05x / 1.11x of the double build's MSE; 0.01 and below lose a
    case to rounding noise, 0.17 (sqrt(eps) times the scale) to truncation error. The step
    must also stay below 1e-3 of the narrowest input range: when the two rules cannot both
    hold, the inputs differ too much in scale for float finite differences."""
    bounded = [i for i in problem.input_specs if i.bounded]
    scale = max([max(abs(b) for b in (i.lower, i.upper) if math.isfinite(b))
                 for i in bounded] or [1.0])
    step = float(f"{0.2 * math.sqrt(FLOAT_EPS) * max(scale, 1.0):.2g}")
    widths = [(i.upper - i.lower, i.name) for i in bounded if math.isfinite(i.upper - i.lower)]
    if widths:
        width, name = min(widths)
        if step > 1e-3 * width:
            smallest = 10.0 * FLOAT_EPS * max(scale, 1.0)  # rounding noise dominates below
            step = float(f"{1e-3 * width:.2g}")
            if step < smallest:
                big = max(bounded, key=lambda i: max(abs(b) for b in (i.lower, i.upper)
                                                     if math.isfinite(b)))
                raise ProblemError(
                    f"--float: input {name!r} (range {width:g}) and input {big.name!r} (scale "
                    f"{scale:g}) differ too much in scale for one float finite-difference "
                    "step; rescale the inputs (e.g. in kN) or build in double")
    return step


def options_for(problem, preset, single_precision: bool, merged: dict,
                base: CGMRESOptions) -> CGMRESOptions:
    """The validated options: `base` (the preset with `merged` applied); the preset's Krylov
    dimensions capped at N nu where the user did not set them; float's fd_step; the Newton
    budget of a problem with general constraints."""
    n = problem.N * problem.nu
    caps = {k: n for k in KRYLOV_SETTINGS if k not in merged and getattr(base, k) > n}
    opts = replace(base, **caps)
    if problem.general_constraints and opts.step == "gauss_newton":
        # a constraint's barrier changes its curvature along a step (docs/constraints.md)
        budget = {k: v for k, v in CONSTRAINED_BUDGET.items()
                  if k not in merged and getattr(opts, k) < v}
        opts = replace(opts, **budget)
    if "fd_step" not in merged:
        if single_precision:
            opts = replace(opts, fd_step=float_fd_step(problem))
        else:  # the preset's step, or 1e-3 of the narrowest input range if that is smaller
            widths = [i.upper - i.lower for i in problem.input_specs
                      if math.isfinite(i.upper - i.lower)]
            if widths and opts.fd_step > 1e-3 * min(widths):
                opts = replace(opts, fd_step=float(f"{1e-3 * min(widths):.2g}"))
    return opts.validated(problem)


# Products of distance factors stay within 2^+-LOG_PRODUCT_RANGE: normal in float and double.
LOG_PRODUCT_RANGE = 100.0


def barrier_chunk(problem, margin: float) -> int:
    """How many consecutive unknowns share one log in the barrier sum (the log of the
    product of their distance factors): as many as keep any such product, at inputs at least
    `margin` inside their boxes, within 2^+-LOG_PRODUCT_RANGE; 1 (a log each) when an input
    has a one-sided bound (its distance is unbounded)."""
    worst = 0.0
    for inp in problem.input_specs:
        lo, hi = math.isfinite(inp.lower), math.isfinite(inp.upper)
        if lo != hi:
            return 1
        if lo and hi:
            width = inp.upper - inp.lower
            smallest = margin * max(width - margin, margin)
            worst = max(worst, abs(math.log2(smallest)), abs(2.0 * math.log2(width / 2.0)))
    if worst == 0.0:
        return problem.N * problem.nu
    return max(1, min(problem.N * problem.nu, int(LOG_PRODUCT_RANGE // worst)))
