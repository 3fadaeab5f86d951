"""Validation of a problem as a whole: one pass, no side effects, the first malformed item
named in a one-line ProblemError. Solver families check what only they need (their options,
and for the distributed solvers the decomposition's mathematics) in their own `validate`."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..errors import ProblemError
from .declarations import (DISCRETIZATIONS, IDENTIFIER, REFERENCE_MODES, Problem, Scenario,
                           column, number)

# Finite bounds beyond this magnitude are almost surely "no bound" written as a number: the
# bound terms (u - lo)(hi - u) would overflow or lose every digit of u.
LARGEST_BOUND = 1e12
FLOAT_MAX = 3.4028234663852886e38
FLOAT_TINY = 1.1754943508222875e-38


def validate(pr: Problem) -> None:
    """Raise ProblemError naming the first malformed item; return None when well formed."""
    _settings(pr)
    _model(pr)
    _weights(pr)
    _constraints(pr)
    _sample_values(pr)
    _output_errors(pr)
    if not pr.scenarios:
        raise ProblemError("no scenario declared: add one with problem.add_scenario(...)")
    for sc in pr.scenarios.values():
        validate_scenario(pr, sc)
    _hessian(pr)
    if pr.allocation is not None or pr.subsystems or pr.auxiliary is not None:
        _distributed(pr)


def check_symbols(what: str, expr, allowed, hint: str) -> None:
    """Every free symbol of expr must be one of the `allowed` symbol vectors."""
    allowed_vars = set()
    for group in allowed:
        for k in range(group.numel()):
            allowed_vars.add(group[k].element_hash())
    for v in ca.symvar(expr):
        if v.element_hash() not in allowed_vars:
            raise ProblemError(f"{what}: uses the undeclared symbol {v.name()!r}; {hint}")


def _settings(pr: Problem) -> None:
    if not isinstance(pr.N, (int, np.integer)) or isinstance(pr.N, bool) or pr.N < 1:
        raise ProblemError(f"horizon N = {pr.N!r}: must be an integer >= 1")
    dt = number(pr.sample_time, "sample_time")
    if dt <= 0:
        raise ProblemError(f"sample_time = {dt}: must be positive")
    h = number(pr.prediction_step, "prediction step")
    if h <= 0:
        raise ProblemError(f"prediction step = {h}: must be positive")
    if pr.discretization not in DISCRETIZATIONS:
        raise ProblemError(f"discretization {pr.discretization!r}: choose one of "
                           + ", ".join(DISCRETIZATIONS))
    if pr.reference_mode not in REFERENCE_MODES:
        raise ProblemError(f"reference_mode {pr.reference_mode!r}: choose one of "
                           + ", ".join(REFERENCE_MODES))
    if not isinstance(pr.solver_options, dict):
        raise ProblemError("solver_options: must be a dict of option names and values")


def _model(pr: Problem) -> None:
    if pr.nx == 0:
        raise ProblemError("no state declared: declare states with problem.states([...])")
    if pr.nu == 0:
        raise ProblemError("no input declared: declare inputs with problem.inputs([...])")
    if pr.dynamics is None:
        raise ProblemError("dynamics not set: call problem.set_dynamics(xdot)")
    if pr.dynamics.numel() != pr.nx:
        raise ProblemError(f"dynamics: {pr.dynamics.numel()} entries given, expected "
                           f"{pr.nx} (one per state: {', '.join(pr.state_names)})")
    if pr.stage_cost is None:
        raise ProblemError("stage cost not set: call problem.set_stage_cost(expr)")
    check_symbols("dynamics", pr.dynamics, [pr.x_sym, pr.u_sym, pr.param_sym, pr.dist_sym],
                  "the dynamics may use states, inputs, parameters and disturbances")
    check_symbols("stage cost", pr.stage_cost,
                  [pr.x_sym, pr.u_sym, pr.param_sym, pr.weight_sym, pr.ref_sym],
                  "the stage cost may use states, inputs, parameters, weights, references")
    check_symbols("terminal cost", pr.terminal_cost,
                  [pr.x_sym, pr.param_sym, pr.weight_sym, pr.ref_sym],
                  "the terminal cost may use states, parameters, weights, references "
                  "(not inputs)")
    if pr.fallback is not None:
        if pr.fallback.numel() != pr.nu:
            raise ProblemError(f"fallback law: {pr.fallback.numel()} entries given, "
                               f"expected {pr.nu} (one per input: "
                               f"{', '.join(pr.input_names)})")
        check_symbols("fallback law", pr.fallback,
                      [pr.x_sym, pr.ref_sym, pr.ref_rate_sym, pr.param_sym],
                      "a fallback law may use states, references, reference_rates() "
                      "and parameters")
    for k, name in enumerate(pr.input_names):
        if not ca.depends_on(pr.dynamics, pr.u_sym[k]):
            raise ProblemError(f"input {name!r}: the dynamics do not depend on it; "
                               "remove it or use it in set_dynamics()")


def _weights(pr: Problem) -> None:
    """Cost weights are non-negative, and a weight vector is not longer than its use."""
    used_in = ca.vertcat(pr.stage_cost, pr.terminal_cost,
                         *[c.expr for c in pr.constraints])
    offset = 0
    force_weight = pr.allocation.force_weight if pr.allocation is not None else None
    for w in pr.weight_specs:
        for k, v in enumerate(w.default):
            if v < 0:
                raise ProblemError(
                    f"weight {w.name!r} entry {k} = {v}: cost weights must be non-negative (a "
                    "negative weight rewards the error it should penalize); use a parameter for "
                    "a signed coefficient")
        sym = pr.weight_sym[offset:offset + len(w.default)]
        offset += len(w.default)
        if w.name == force_weight:
            continue
        used = [ca.depends_on(used_in, sym[k]) for k in range(sym.numel())]
        if any(used) and not all(used):
            unused = [k for k, u in enumerate(used) if not u]
            raise ProblemError(
                f"weight {w.name!r}: entr{'y' if len(unused) == 1 else 'ies'} "
                f"{', '.join(map(str, unused))} of {len(w.default)} used by no cost or "
                "constraint while the others are: is the weight longer than its use?")


def _output_errors(pr: Problem) -> None:
    held = [pr.param_sym[k] for k, _, _ in pr.held_values]
    for label, expr in pr.output_errors:
        check_symbols(f"output error {label!r}", expr, [pr.x_sym, pr.ref_sym, pr.param_sym],
                      "an output error may use states, references and parameters")
        if not ca.depends_on(expr, pr.x_sym):
            raise ProblemError(f"output error {label!r}: depends on no state, so no "
                               "controller changes it")
        if held and ca.depends_on(expr, ca.vertcat(*held)):
            raise ProblemError(f"output error {label!r}: uses a sample value; write its "
                               "expression of the state instead")


def _sample_values(pr: Problem) -> None:
    """A sample value is a function of the measured state (and parameters) that only the
    costs use: the plant, the constraints and the laws never see it."""
    held = pr.held_values
    if not held:
        return
    names = {k for k, _, _ in held}
    user = ca.vertcat(*[pr.param_sym[k] for k in range(pr.nparam) if k not in names]) \
        if pr.nparam > len(held) else ca.SX(0, 1)
    for k, name, expr in held:
        check_symbols(f"sample value {name!r}", expr, [pr.x_sym, user],
                      "a sample value may use states and parameters (not inputs, "
                      "references, weights or other sample values)")
        if not ca.depends_on(expr, pr.x_sym):
            raise ProblemError(f"sample value {name!r}: depends on no state, so it never "
                               "changes; declare a parameter instead")
    users = [("dynamics", pr.dynamics), ("fallback law", pr.fallback)]
    users += [(f"constraint {c.name!r}", c.expr) for c in pr.general_constraints]
    if pr.auxiliary is not None:
        users += [("auxiliary law", pr.auxiliary[0]), ("Lyapunov function", pr.auxiliary[1])]
    for what, expr in users:
        if expr is None:
            continue
        for k, name, _ in held:
            if ca.depends_on(expr, pr.param_sym[k]):
                raise ProblemError(f"{what}: uses the sample value {name!r}; a sample value "
                                   "may appear in the stage and terminal costs only")


def _constraints(pr: Problem) -> None:
    decision = ca.vertcat(pr.x_sym, pr.u_sym)
    for c in pr.constraints:
        where = f"constraint {c.name!r}"
        for bound in (*c.lower, *c.upper):
            if math.isfinite(bound) and abs(bound) > LARGEST_BOUND:
                raise ProblemError(
                    f"{where}: bound {bound:g} is beyond +-{LARGEST_BOUND:g}; leave that side "
                    "unbounded (math.inf) instead of a huge number")
        if c.is_input_box:
            continue
        if c.stage == "terminal":
            check_symbols(where, c.expr, [pr.x_sym, pr.param_sym, pr.ref_sym],
                          "a terminal constraint may use states, parameters and references "
                          "(not inputs)")
        else:
            check_symbols(where, c.expr, [pr.x_sym, pr.u_sym, pr.param_sym, pr.ref_sym],
                          "a constraint may use states, inputs, parameters and references")
        for k in range(c.size):
            if not ca.depends_on(c.expr[k], decision):
                raise ProblemError(
                    f"{where}" + (f" entry {k}" if c.size > 1 else "")
                    + ": depends on no state or input, so no decision can satisfy or violate "
                    "it")
        if c.soft is None and c.is_equality and not c.is_hard_equality:
            raise ProblemError(f"{where}: hard, with equality and inequality entries; declare "
                               "the equality entries as a constraint of their own")


def validate_scenario(pr: Problem, sc: Scenario) -> None:
    where = f"scenario {sc.name!r}"
    if not isinstance(sc.name, str) or not IDENTIFIER.fullmatch(
            sc.name.replace("-", "_").replace(".", "_")):
        raise ProblemError(f"{where}: the name must be letters, digits, '_', '-' or '.' "
                           "(starting with a letter or '_')")
    duration = number(sc.duration, f"{where} duration")
    if duration < pr.sample_time:
        raise ProblemError(f"{where}: duration {duration} shorter than one sample")
    t = ca.SX.sym("t")
    exprs = scenario_reference_exprs(pr, sc, t)
    scenario_x0(pr, sc)
    pnames = [p.name for p in pr.parameter_specs]
    for key, value in dict(sc.plant_parameters).items():
        if key not in pnames:
            raise ProblemError(f"{where}: plant parameter {key!r} is not a declared "
                               f"parameter ({', '.join(pnames) or 'none'})")
        if pr.parameter_specs[pnames.index(key)].held:
            raise ProblemError(f"{where}: plant parameter {key!r} is a sample value (computed "
                               "from the measured state), not a parameter of the plant")
        number(value, f"{where} plant parameter {key!r}")
    for key, value in dict(sc.disturbance).items():
        if key not in pr.disturbance_names:
            raise ProblemError(f"{where}: disturbance {key!r} is not declared "
                               f"({', '.join(pr.disturbance_names) or 'none'})")
        number(value, f"{where} disturbance {key!r}")
    values = np.array(ca.Function("r", [t], [exprs])(0.0)).ravel()
    if not np.all(np.isfinite(values)):
        bad = [r.name for r, v in zip(pr.reference_specs, values) if not np.isfinite(v)]
        raise ProblemError(f"{where}: the reference is not finite at t = 0 "
                           f"({', '.join(bad)})")
    _initial_point(pr, sc, values)


def scenario_x0(pr: Problem, sc: Scenario):
    """The scenario's x0 as an array, or "reference"; refused with a message otherwise."""
    where = f"scenario {sc.name!r}"
    if isinstance(sc.x0, str):
        if sc.x0 != "reference":
            raise ProblemError(f"{where}: x0 {sc.x0!r}: give numbers or 'reference'")
        missing = [s for s, k in zip(pr.state_names, pr.reference_targets()) if k is None]
        if missing:
            raise ProblemError(f"{where}: x0 'reference' needs a reference for every state; "
                               f"{', '.join(repr(m) for m in missing)} ha"
                               f"{'s' if len(missing) == 1 else 've'} none (declare "
                               "references(..., states=[...]))")
        return "reference"
    values = sc.x0
    if np.ndim(values) == 0 and not isinstance(values, (list, tuple)):
        if pr.nx != 1:
            raise ProblemError(f"{where}: x0 is one number, expected {pr.nx} "
                               f"({', '.join(pr.state_names)})")
        values = [values]
    try:
        values = list(values)
    except TypeError:
        raise ProblemError(f"{where}: x0 must be a list of numbers or 'reference', got "
                           f"{type(sc.x0).__name__}") from None
    if len(values) != pr.nx:
        raise ProblemError(f"{where}: x0 has {len(values)} entries, expected {pr.nx} "
                           f"({', '.join(pr.state_names)})")
    return np.array([number(v, f"{where} x0[{k}] ({pr.state_names[k]})")
                     for k, v in enumerate(values)])


def reference_start(pr: Problem, ref0) -> np.ndarray:
    """x_d: each state at the value of the reference that targets it."""
    return np.array([ref0[k] for k in pr.reference_targets()], dtype=float)


def _initial_point(pr: Problem, sc: Scenario, ref0) -> None:
    """The model and the costs must be finite at the scenario's first point."""
    where = f"scenario {sc.name!r}"
    x0 = scenario_x0(pr, sc)
    x0 = reference_start(pr, ref0) if isinstance(x0, str) else x0
    args = [pr.x_sym, pr.u_sym, pr.param_sym, pr.weight_sym, pr.ref_sym, pr.dist_sym]
    values = [x0, [i.initial for i in pr.input_specs], pr.hold(x0, pr.default_parameters()),
              pr.default_weights(), ref0, np.zeros(pr.ndist)]
    checks = [("dynamics", pr.dynamics, pr.state_names),
              *[(f"sample value {n!r}", e, None) for _, n, e in pr.held_values],
              *[(f"output error {lab!r}", e, None) for lab, e in pr.output_errors],
              ("stage cost", pr.stage_cost, None),
              ("stage cost gradient in the inputs",
               ca.gradient(pr.stage_cost, pr.u_sym), pr.input_names),
              ("terminal cost", pr.terminal_cost, None)]
    checks += [(f"constraint {c.name!r}", c.expr, None) for c in pr.general_constraints]
    for what, expr, names in checks:
        out = np.array(ca.Function("chk", args, [expr])(*values)).ravel()
        if not np.all(np.isfinite(out)):
            k = int(np.flatnonzero(~np.isfinite(out))[0])
            item = f" (entry {names[k]!r})" if names else ""
            raise ProblemError(
                f"{where}: the {what}{item} is not finite at the initial point (x0, the "
                "inputs' initial values, p(0), default parameters); check divisions, "
                "logs, square roots and powers there, or change x0 or the input's initial "
                "value")
    for c in pr.general_constraints:
        if c.soft is None and c.stage != "terminal" and not (
                c.is_hard_equality and not ca.depends_on(c.expr, pr.u_sym)):
            _feasible_at_start(pr, c, x0, ref0, where)  # a state equality: from x_1 on


def _feasible_at_start(pr: Problem, c, x0, ref0, where: str) -> None:
    """A hard constraint on the first stage that no input inside the bounds satisfies at the
    scenario's start is refused: the solver would start outside it whatever it does."""
    viol = ca.SX(0)
    for k, (lo, hi) in enumerate(zip(c.lower, c.upper)):
        if math.isfinite(hi):
            viol += ca.fmax(0, c.expr[k] - hi) ** 2
        if math.isfinite(lo):
            viol += ca.fmax(0, lo - c.expr[k]) ** 2
    args = [pr.x_sym, pr.param_sym, pr.ref_sym]
    values = [x0, pr.default_parameters(), ref0]
    if not ca.depends_on(c.expr, pr.u_sym):
        worst = float(ca.Function("v", args, [viol])(*values))
    else:
        f = ca.substitute([viol], args, [ca.DM(v) for v in values])[0]
        solver = ca.nlpsol("feasible", "ipopt", {"x": pr.u_sym, "f": f},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.tol": 1e-14})
        lo = [i.lower for i in pr.input_specs]
        hi = [i.upper for i in pr.input_specs]
        start = [i.initial for i in pr.input_specs]
        worst = float(solver(x0=start, lbx=lo, ubx=hi)["f"])
    if math.sqrt(max(worst, 0.0)) > 1e-6 * max(1.0, *(abs(b) for b in (*c.lower, *c.upper)
                                                       if math.isfinite(b))):
        raise ProblemError(
            f"constraint {c.name!r}: hard, and violated at the start of {where} by every "
            f"input inside the bounds (by {math.sqrt(worst):.3g} at best); the solver would "
            "start outside it whatever it does: move x0 inside, relax the bound, or declare it "
            "soft with a weight")


def scenario_reference_exprs(pr: Problem, sc: Scenario, t: ca.SX | None = None) -> ca.SX:
    """The scenario's reference as an SX column in the symbol t (a fresh one if None)."""
    where = f"scenario {sc.name!r}"
    t = ca.SX.sym("t") if t is None else t
    if not callable(sc.reference):
        raise ProblemError(f"{where}: reference must be a function of time t")
    try:
        out = sc.reference(t)
    except ProblemError:
        raise
    except Exception as exc:  # the user's function: report, do not trace back
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ProblemError(f"{where}: the reference function failed: {first}") from None
    col = column(out, f"{where} reference")
    if col.numel() != pr.nref:
        raise ProblemError(f"{where}: reference gives {col.numel()} values, expected "
                           f"{pr.nref} ({', '.join(r.name for r in pr.reference_specs)})")
    for v in ca.symvar(col):
        if v.element_hash() != t.element_hash():
            raise ProblemError(f"{where}: the reference may depend on time only, "
                               f"not on {v.name()!r}")
    return col


def _hessian(pr: Problem) -> None:
    """Each input must enter the stage cost's curvature (H_uu regular)."""
    u = pr.u_sym
    for k, name in enumerate(pr.input_names):
        grad = ca.gradient(pr.stage_cost, u[k])
        if not ca.depends_on(grad, u[k]):
            raise ProblemError(
                f"stage cost: does not depend on input {name!r} quadratically (its row "
                "of the Hessian H_uu is zero, so the optimality system is singular); add a "
                f"term such as r * {name}**2")
    # Numerically at a nominal point: the default weights, initial inputs, x0, p(0).
    sc = next(iter(pr.scenarios.values()))
    t = ca.SX.sym("t")
    ref0 = np.array(ca.Function("r", [t], [scenario_reference_exprs(pr, sc, t)])(0.0)).ravel()
    x0 = scenario_x0(pr, sc)
    x0 = reference_start(pr, ref0) if isinstance(x0, str) else x0
    huu = ca.Function("huu", [pr.x_sym, pr.u_sym, pr.param_sym, pr.weight_sym, pr.ref_sym],
                      [ca.hessian(pr.stage_cost, u)[0]])
    H = np.array(huu(x0, [i.initial for i in pr.input_specs],
                     pr.hold(x0, pr.default_parameters()),
                     pr.default_weights(), ref0))
    if not np.all(np.isfinite(H)):
        raise ProblemError("stage cost: its Hessian in the inputs is not finite at the "
                           "initial point (check divisions, logs and sqrt)")
    eig = np.linalg.eigvalsh(0.5 * (H + H.T))
    if eig.min() <= 1e-14 * max(1.0, abs(eig).max()):
        weak = pr.input_names[int(np.argmin(np.abs(np.diag(H))))]
        raise ProblemError(
            "stage cost: its Hessian in the inputs is not positive definite at the initial "
            f"point (smallest eigenvalue {eig.min():.3g}; weakest input {weak!r}); give "
            "every input a positive quadratic weight")


def check_precision(pr: Problem, values: dict, single_precision: bool) -> None:
    """Every constant the generated C embeds must be representable in its real type:
    `values` maps a description to a number (solver settings), the problem's own constants
    (parameters, weights, bounds, initial inputs) are added here."""
    if not single_precision:
        return
    items = dict(values)
    items.update({f"parameter {p.name!r} default": p.default for p in pr.parameter_specs})
    items.update({f"weight {w.name!r} entry {k}": v for w in pr.weight_specs
                  for k, v in enumerate(w.default)})
    for c in pr.constraints:
        for k, (lo, hi) in enumerate(zip(c.lower, c.upper)):
            items[f"constraint {c.name!r} lower bound"] = lo
            items[f"constraint {c.name!r} upper bound"] = hi
    items.update({f"input {i.name!r} initial value": i.initial for i in pr.input_specs})
    for what, v in items.items():
        if math.isfinite(v) and abs(v) > FLOAT_MAX:
            raise ProblemError(f"{what} = {v:g}: does not fit a float (largest {FLOAT_MAX:.3g}); "
                               "--float cannot represent it: rescale, or build in double")
        if v != 0 and math.isfinite(v) and abs(v) < FLOAT_TINY:
            raise ProblemError(f"{what} = {v:g}: underflows to 0 in float (smallest normal "
                               f"{FLOAT_TINY:.3g}); rescale, or build in double")


# ---- distributed NMPC: the declarations themselves ---------------------------------------
def _distributed(pr: Problem) -> None:
    """The allocation, subsystems and auxiliary law as declared (the dmpc family checks the
    mathematics of the decomposition)."""
    alloc = pr.allocation
    if alloc is None:
        raise ProblemError("subsystems or an auxiliary law are declared but no allocation: "
                           "call problem.set_allocation(B, forces, force_weight) first")
    B = alloc.B
    nf = len(alloc.forces)
    if B.ndim != 2 or B.shape != (nf, pr.nu):
        raise ProblemError(f"allocation: B is {'x'.join(map(str, B.shape))}, expected "
                           f"{nf}x{pr.nu} (one row per force: {', '.join(alloc.forces)}; one "
                           f"column per input: {', '.join(pr.input_names)})")
    if not np.all(np.isfinite(B)):
        raise ProblemError("allocation: B has non-finite entries")
    if np.linalg.cond(B @ B.T) > 1e12:
        raise ProblemError("allocation: B B^T is singular (property P-5): the forces cannot "
                           "all be produced; check B's rows")
    weight = next(w for w in pr.weight_specs if w.name == alloc.force_weight)
    if len(weight.default) != nf:
        raise ProblemError(f"allocation force_weight {weight.name!r}: {len(weight.default)} "
                           f"entries, expected {nf} (one per force)")
    if any(v <= 0 for v in weight.default):
        raise ProblemError(f"allocation force_weight {weight.name!r}: entries must be "
                           "positive (each subproblem needs curvature in its force)")
    if not pr.subsystems:
        raise ProblemError("no subsystem declared: declare one per force with "
                           "problem.add_subsystem(name, force, states)")
    seen_forces, seen_states = {}, {}
    for sub in pr.subsystems:
        if sub.force not in alloc.forces:
            raise ProblemError(f"subsystem {sub.name!r}: force {sub.force!r} is not a force of "
                               f"the allocation ({', '.join(alloc.forces)})")
        if sub.force in seen_forces:
            raise ProblemError(f"subsystem {sub.name!r}: force {sub.force!r} is already decided "
                               f"by subsystem {seen_forces[sub.force]!r}")
        seen_forces[sub.force] = sub.name
        if not sub.states:
            raise ProblemError(f"subsystem {sub.name!r}: owns no state (give the states whose "
                               "dynamics its force drives, e.g. its velocity)")
        for s in sub.states:
            if s not in pr.state_names:
                raise ProblemError(f"subsystem {sub.name!r}: {s!r} is not a declared state")
            if s in seen_states:
                raise ProblemError(f"subsystem {sub.name!r}: state {s!r} is already owned by "
                                   f"subsystem {seen_states[s]!r}")
            seen_states[s] = sub.name
    missing = [f for f in alloc.forces if f not in seen_forces]
    if missing:
        raise ProblemError(f"force {missing[0]!r}: no subsystem decides it; add one with "
                           "problem.add_subsystem(...)")
    if pr.auxiliary is not None:
        law, V = pr.auxiliary
        if law.numel() != nf:
            raise ProblemError(f"auxiliary law: {law.numel()} entries given, expected {nf} "
                               f"(one per force: {', '.join(alloc.forces)})")
        check_symbols("auxiliary law", law, [pr.x_sym, pr.ref_sym, pr.ref_rate_sym,
                                             pr.param_sym],
                      "an auxiliary law may use states, references, reference_rates() and "
                      "parameters")
        check_symbols("Lyapunov function", V, [pr.x_sym, pr.ref_sym, pr.param_sym],
                      "a Lyapunov function may use states, references and parameters")
