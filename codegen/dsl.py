"""The problem description: states, inputs, parameters, weights, references, model, costs.

A `Problem` is declared in a Python file with CasADi SX expressions and is validated as a
whole by `Problem.validate()` before anything is generated; every error names the item.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from .errors import ProblemError

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PREFIX = re.compile(r"^[a-z_][a-z0-9_]*$")
DISCRETIZATIONS = ("euler", "rk4")
REFERENCE_MODES = ("compiled", "runtime")


def _finite_number(value, what: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ProblemError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ProblemError(f"{what}: must be finite, got {number}")
    return number


@dataclass(frozen=True)
class Input:
    name: str
    lower: float
    upper: float
    initial: float

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.lower) or math.isfinite(self.upper)


@dataclass(frozen=True)
class Parameter:
    name: str
    default: float


@dataclass(frozen=True)
class Weight:
    name: str
    default: tuple[float, ...]


@dataclass(frozen=True)
class ReferenceSignal:
    name: str
    angle: bool  # unwrapped to stay continuous in time (atan2 jumps at +-pi)


@dataclass(frozen=True)
class Allocation:
    """Generalized forces tau = B u of the inputs (thrusters), and u = B^+ tau back."""
    B: np.ndarray            # (nforce, nu)
    forces: tuple[str, ...]
    force_weight: str        # a declared weight, one entry per force (subproblem input cost)


@dataclass(frozen=True)
class Subsystem:
    """One subproblem of distributed NMPC: it decides `force` and predicts the states it
    owns plus the shared ones (those no subsystem owns); other owned states are assumed."""
    name: str
    force: str
    states: tuple[str, ...]


@dataclass(frozen=True)
class Scenario:
    """A closed-loop test case: reference p(t), initial state, duration, plant deviations.

    reference: callable t -> sequence of SX expressions, one per declared reference signal.
    x0: initial state values, or the string "reference" for x_d(0) (started on the reference).
    plant_parameters: model parameters of the simulated plant that differ from the defaults
        (model mismatch), by name. disturbance: constant values of the declared disturbances.
    """

    name: str
    reference: Callable
    x0: Sequence[float] | str
    duration: float
    plant_parameters: dict = field(default_factory=dict)
    disturbance: dict = field(default_factory=dict)
    description: str = ""


class Problem:
    """An optimal-control problem for NMPC code generation.

    Declare symbols with `state`/`states`, `input`/`inputs`, `parameter`, `weight`,
    `references`, `disturbances` (each returns CasADi SX symbols), then the continuous
    dynamics, the stage and terminal costs, the horizon and the scenarios.
    """

    def __init__(self, name: str, sample_time: float, horizon: int, step: float | None = None,
                 discretization: str = "euler", reference_mode: str = "compiled"):
        if not isinstance(name, str) or not _PREFIX.match(name):
            raise ProblemError(
                f"problem name {name!r}: must be a lower-case C identifier (it prefixes every "
                "generated symbol), e.g. 'falcon_cgmres'")
        self.name = name
        self.sample_time = sample_time
        self.N = horizon
        self.step = step
        self.discretization = discretization
        self.reference_mode = reference_mode
        self._states: list[tuple[str, ca.SX]] = []
        self._inputs: list[tuple[Input, ca.SX]] = []
        self._params: list[tuple[Parameter, ca.SX]] = []
        self._weights: list[tuple[Weight, ca.SX]] = []
        self._refs: list[tuple[ReferenceSignal, ca.SX]] = []
        self._dists: list[tuple[str, ca.SX]] = []
        self._dynamics = None
        self._stage_cost = None
        self._terminal_cost = None
        self._scenarios: dict[str, Scenario] = {}
        self._tracking: list[tuple[str, str, str]] = []
        self._ref_rates: list[ca.SX] = []
        self._fallback = None
        self._allocation: Allocation | None = None
        self._subsystems: list[Subsystem] = []
        self._auxiliary = None  # (law in forces, Lyapunov function)
        self.solver_options: dict = {}

    # ---- declarations -------------------------------------------------------------------
    def _new_name(self, name: str, kind: str) -> str:
        if not isinstance(name, str) or not _IDENT.match(name):
            raise ProblemError(f"{kind} name {name!r}: must be a C identifier (letters, digits, _)")
        if name in self.symbol_names():
            raise ProblemError(f"{kind} name {name!r}: already declared (names must be unique "
                               "across states, inputs, parameters, weights, references, "
                               "disturbances)")
        same_kind = {"parameter": [p.name for p, _ in self._params],
                     "weight": [w.name for w, _ in self._weights],
                     "reference": [r.name for r, _ in self._refs]}.get(kind, [])
        clash = [n for n in same_kind if n.upper() == name.upper()]
        if clash:
            raise ProblemError(f"{kind} name {name!r}: differs from {clash[0]!r} only in case; "
                               f"both would give the same C macro")
        return name

    def symbol_names(self) -> list[str]:
        return ([n for n, _ in self._states] + [i.name for i, _ in self._inputs]
                + [p.name for p, _ in self._params] + [w.name for w, _ in self._weights]
                + [r.name for r, _ in self._refs] + [n for n, _ in self._dists]
                + list(self._allocation.forces if self._allocation else ()))

    def state(self, name: str) -> ca.SX:
        sym = ca.SX.sym(self._new_name(name, "state"))
        self._states.append((name, sym))
        return sym

    def states(self, names: Sequence[str]) -> list[ca.SX]:
        return [self.state(n) for n in _split(names)]

    def input(self, name: str, lower: float = -math.inf, upper: float = math.inf,
              initial: float | None = None) -> ca.SX:
        self._new_name(name, "input")
        lo = _bound(lower, f"input {name!r} lower bound")
        hi = _bound(upper, f"input {name!r} upper bound")
        if not lo < hi:
            raise ProblemError(f"input {name!r}: lower bound {lo} must be below upper bound {hi}")
        if initial is None:
            initial = _default_initial(lo, hi)
        initial = _finite_number(initial, f"input {name!r} initial value")
        if not lo < initial < hi:
            raise ProblemError(f"input {name!r}: initial value {initial} must lie strictly "
                               f"inside the bounds ({lo}, {hi})")
        sym = ca.SX.sym(name)
        self._inputs.append((Input(name, lo, hi, initial), sym))
        return sym

    def inputs(self, names: Sequence[str], lower: float = -math.inf,
               upper: float = math.inf) -> list[ca.SX]:
        return [self.input(n, lower, upper) for n in _split(names)]

    def parameter(self, name: str, default: float) -> ca.SX:
        self._new_name(name, "parameter")
        value = _finite_number(default, f"parameter {name!r} default")
        sym = ca.SX.sym(name)
        self._params.append((Parameter(name, value), sym))
        return sym

    def weight(self, name: str, default) -> ca.SX:
        """A cost weight (scalar or vector, e.g. the diagonal of Q), settable at run time."""
        self._new_name(name, "weight")
        values = np.atleast_1d(np.asarray(default, dtype=object)).ravel()
        if values.size == 0:
            raise ProblemError(f"weight {name!r}: needs at least one value")
        vals = tuple(_finite_number(v, f"weight {name!r} entry {k}") for k, v in enumerate(values))
        sym = ca.SX.sym(name, len(vals))
        self._weights.append((Weight(name, vals), sym))
        return sym

    def references(self, names: Sequence[str], angles: Sequence[str] = ()) -> list[ca.SX]:
        """Time-varying parameters p(t) (the reference), one value per prediction stage.

        Names listed in `angles` are headings: they are unwrapped so they stay continuous in
        time instead of jumping at +-pi."""
        names = _split(names)
        unknown = [a for a in angles if a not in names]
        if unknown:
            raise ProblemError(f"references: angle {unknown[0]!r} is not one of {names}")
        out = []
        for n in names:
            sym = ca.SX.sym(self._new_name(n, "reference"))
            self._refs.append((ReferenceSignal(n, n in angles), sym))
            out.append(sym)
        return out

    def reference_rates(self) -> list[ca.SX]:
        """Symbols of the time derivatives of the references (for fallback laws), in the order
        of the references; call after references()."""
        if not self._refs:
            raise ProblemError("reference_rates: declare the references first")
        if not self._ref_rates:
            self._ref_rates = [ca.SX.sym(f"{r.name}_rate") for r, _ in self._refs]
        return list(self._ref_rates)

    def set_fallback(self, law) -> None:
        """A state-feedback law u = law(x, p(t), pdot(t), params) used while the solver
        recovers from divergence (clipped inside the input bounds), e.g. a backstepping law.
        It may use states, references, reference_rates() and parameters."""
        self._fallback = _column(law, "fallback law")

    # ---- distributed NMPC (section 6.3) ---------------------------------------------------
    def set_allocation(self, B, forces: Sequence[str], force_weight) -> None:
        """The inputs act through generalized forces tau = B u (e.g. 4 thrusters giving surge,
        sway and yaw forces); allocation u = B^+ tau with B^+ = B^T (B B^T)^-1. The
        dynamics must depend on the inputs only through B u. `force_weight`: a declared
        weight with one entry per force, the input weight of each subproblem."""
        try:
            matrix = np.array(B, dtype=float)
        except (TypeError, ValueError):
            raise ProblemError("allocation: B must be a matrix of numbers") from None
        names = _split(forces)
        for n in names:
            self._new_name(n, "force")
        if len(set(names)) != len(names):
            raise ProblemError(f"allocation: force names repeat ({', '.join(names)})")
        weight = self._weight_named(force_weight, "allocation force_weight")
        self._allocation = Allocation(matrix, tuple(names), weight)

    def add_subsystem(self, name: str, force: str, states: Sequence[str]) -> None:
        """A subsystem of the distributed decomposition: it decides the generalized force
        `force` and owns `states` (e.g. the surge subsystem: force Fu, state u)."""
        if not isinstance(name, str) or not _IDENT.match(name):
            raise ProblemError(f"subsystem name {name!r}: must be a C identifier")
        if name == "central":
            raise ProblemError("subsystem name 'central': reserved for the centralized "
                               "problem; choose another name")
        if name in [sub.name for sub in self._subsystems]:
            raise ProblemError(f"subsystem {name!r}: declared twice")
        self._subsystems.append(Subsystem(name, force, tuple(_split(states))))

    def set_auxiliary_law(self, law, lyapunov) -> None:
        """A Lyapunov-based tracking law in the generalized forces, tau = law(x, p, pdot,
        params), and its Lyapunov function V(x, p, params) (e.g. the backstepping law (4.43)
        and V2 of (4.39)). mDMPC derives from them the contraction constraint on the first
        input of each subproblem; the BSC baseline applies the law alone."""
        self._auxiliary = (_column(law, "auxiliary law"), _scalar(lyapunov, "Lyapunov function"))

    def _weight_named(self, weight, what: str) -> str:
        """The declared weight given by its symbols or its name."""
        for w, sym in self._weights:
            if isinstance(weight, str) and weight == w.name:
                return w.name
            if isinstance(weight, ca.SX) and weight.shape == sym.shape and all(
                    weight[k].is_symbolic() and weight[k].element_hash() == sym[k].element_hash()
                    for k in range(sym.numel())):
                return w.name
        raise ProblemError(f"{what}: give a weight declared with problem.weight(...) (its "
                           "symbols or its name)")

    def disturbances(self, names: Sequence[str]) -> list[ca.SX]:
        """Unknown additive inputs of the plant (zero in the controller's model)."""
        out = []
        for n in _split(names):
            sym = ca.SX.sym(self._new_name(n, "disturbance"))
            self._dists.append((n, sym))
            out.append(sym)
        return out

    def set_dynamics(self, xdot) -> None:
        self._dynamics = _column(xdot, "dynamics")

    def set_stage_cost(self, expr) -> None:
        self._stage_cost = _scalar(expr, "stage cost")

    def set_terminal_cost(self, expr) -> None:
        self._terminal_cost = _scalar(expr, "terminal cost")

    def tracking_error(self, label: str, state: str, reference: str) -> None:
        """Report the closed-loop MSE of state - reference under `label` (angles wrapped)."""
        if state not in self.state_names:
            raise ProblemError(f"tracking error {label!r}: {state!r} is not a declared state")
        refs = [r.name for r in self.reference_specs]
        if reference not in refs:
            raise ProblemError(f"tracking error {label!r}: {reference!r} is not a declared "
                               "reference")
        if label in [lab for lab, _, _ in self._tracking]:
            raise ProblemError(f"tracking error {label!r}: declared twice")
        self._tracking.append((label, state, reference))

    @property
    def tracking(self) -> list[tuple[str, int, int, bool]]:
        """(label, state index, reference index, is angle) of each reported tracking error."""
        refs = self.reference_specs
        names = [r.name for r in refs]
        return [(lab, self.state_names.index(s), names.index(r), refs[names.index(r)].angle)
                for lab, s, r in self._tracking]

    def add_scenario(self, scenario: Scenario) -> None:
        if not isinstance(scenario, Scenario):
            raise ProblemError(f"add_scenario: expected a Scenario, got {type(scenario).__name__}")
        if scenario.name in self._scenarios:
            raise ProblemError(f"scenario {scenario.name!r}: declared twice")
        self._scenarios[scenario.name] = scenario

    # ---- views ----------------------------------------------------------------------------
    @property
    def nx(self) -> int: return len(self._states)
    @property
    def nu(self) -> int: return len(self._inputs)
    @property
    def nparam(self) -> int: return len(self._params)
    @property
    def nweight(self) -> int: return sum(len(w.default) for w, _ in self._weights)
    @property
    def nref(self) -> int: return len(self._refs)
    @property
    def ndist(self) -> int: return len(self._dists)

    state_names = property(lambda self: [n for n, _ in self._states])
    input_specs = property(lambda self: [i for i, _ in self._inputs])
    input_names = property(lambda self: [i.name for i, _ in self._inputs])
    parameter_specs = property(lambda self: [p for p, _ in self._params])
    weight_specs = property(lambda self: [w for w, _ in self._weights])
    reference_specs = property(lambda self: [r for r, _ in self._refs])
    disturbance_names = property(lambda self: [n for n, _ in self._dists])
    scenarios = property(lambda self: dict(self._scenarios))

    @property
    def x_sym(self): return _stack(s for _, s in self._states)
    @property
    def u_sym(self): return _stack(s for _, s in self._inputs)
    @property
    def param_sym(self): return _stack(s for _, s in self._params)
    @property
    def weight_sym(self): return _stack(s for _, s in self._weights)
    @property
    def ref_sym(self): return _stack(s for _, s in self._refs)
    @property
    def dist_sym(self): return _stack(s for _, s in self._dists)
    @property
    def ref_rate_sym(self):
        return _stack(self._ref_rates) if self._ref_rates else ca.SX.sym("p_rate", self.nref)

    fallback = property(lambda self: self._fallback)
    allocation = property(lambda self: self._allocation)
    subsystems = property(lambda self: list(self._subsystems))
    auxiliary = property(lambda self: self._auxiliary)
    nforce = property(lambda self: len(self._allocation.forces) if self._allocation else 0)

    @property
    def allocation_inverse(self) -> np.ndarray:
        """B^+ = B^T (B B^T)^-1 (the erratum of (4.11), (4.28), (6.24))."""
        B = self._allocation.B
        return B.T @ np.linalg.inv(B @ B.T)

    @property
    def force_bound(self) -> float:
        """tau_max = u_max / ||B^+||_inf (Proposition 1): every |tau_j| <= tau_max keeps
        every |u_i| <= u_max."""
        return self.input_specs[0].upper / float(np.max(np.sum(np.abs(self.allocation_inverse),
                                                               axis=1)))

    dynamics = property(lambda self: self._dynamics)
    stage_cost = property(lambda self: self._stage_cost)
    terminal_cost = property(lambda self: self._terminal_cost)

    @property
    def prediction_step(self) -> float:
        return self.sample_time if self.step is None else self.step

    def default_parameters(self) -> np.ndarray:
        return np.array([p.default for p in self.parameter_specs], dtype=float)

    def default_weights(self) -> np.ndarray:
        return np.array([v for w in self.weight_specs for v in w.default], dtype=float)

    def weight_entry_names(self) -> list[str]:
        return [w.name if len(w.default) == 1 else f"{w.name}[{k}]"
                for w in self.weight_specs for k in range(len(w.default))]

    def scenario(self, name: str | None) -> Scenario:
        from .errors import UsageError
        if not self._scenarios:
            raise UsageError(f"problem {self.name!r} declares no scenario")
        if name is None:
            return next(iter(self._scenarios.values()))
        if name not in self._scenarios:
            raise UsageError(f"unknown scenario {name!r}; problem {self.name!r} has: "
                             + ", ".join(self._scenarios))
        return self._scenarios[name]

    def replace(self, **changes) -> "Problem":
        """A copy with some settings changed (horizon, name, discretization, ...)."""
        new = copy.copy(self)
        new._scenarios = dict(self._scenarios)
        new._tracking = list(self._tracking)
        new._ref_rates = list(self._ref_rates)
        new.solver_options = dict(self.solver_options)
        new._subsystems = list(self._subsystems)
        for key, value in changes.items():
            if key == "horizon":
                key = "N"
            if not hasattr(new, key) or key.startswith("_"):
                raise ProblemError(f"replace: unknown setting {key!r}")
            setattr(new, key, value)
        return new

    # ---- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ProblemError naming the first malformed item; return None when well formed."""
        if not isinstance(self.N, (int, np.integer)) or isinstance(self.N, bool) or self.N < 1:
            raise ProblemError(f"horizon N = {self.N!r}: must be an integer >= 1")
        dt = _finite_number(self.sample_time, "sample_time")
        if dt <= 0:
            raise ProblemError(f"sample_time = {dt}: must be positive")
        h = _finite_number(self.prediction_step, "prediction step")
        if h <= 0:
            raise ProblemError(f"prediction step = {h}: must be positive")
        if self.discretization not in DISCRETIZATIONS:
            raise ProblemError(f"discretization {self.discretization!r}: choose one of "
                               + ", ".join(DISCRETIZATIONS))
        if self.reference_mode not in REFERENCE_MODES:
            raise ProblemError(f"reference_mode {self.reference_mode!r}: choose one of "
                               + ", ".join(REFERENCE_MODES))
        if self.nx == 0:
            raise ProblemError("no state declared: declare states with problem.states([...])")
        if self.nu == 0:
            raise ProblemError("no input declared: declare inputs with problem.inputs([...])")
        if self._dynamics is None:
            raise ProblemError("dynamics not set: call problem.set_dynamics(xdot)")
        if self._dynamics.numel() != self.nx:
            raise ProblemError(f"dynamics: {self._dynamics.numel()} entries given, expected "
                               f"{self.nx} (one per state: {', '.join(self.state_names)})")
        if self._stage_cost is None:
            raise ProblemError("stage cost not set: call problem.set_stage_cost(expr)")
        if self._terminal_cost is None:
            self._terminal_cost = ca.SX(0)
        model_syms = [self.x_sym, self.u_sym, self.param_sym, self.dist_sym]
        cost_syms = [self.x_sym, self.u_sym, self.param_sym, self.weight_sym, self.ref_sym]
        self._check_free("dynamics", self._dynamics, model_syms,
                         "the dynamics may use states, inputs, parameters and disturbances")
        self._check_free("stage cost", self._stage_cost, cost_syms,
                         "the stage cost may use states, inputs, parameters, weights, references")
        self._check_free("terminal cost", self._terminal_cost,
                         [self.x_sym, self.param_sym, self.weight_sym, self.ref_sym],
                         "the terminal cost may use states, parameters, weights, references "
                         "(not inputs)")
        if self._fallback is not None:
            if self._fallback.numel() != self.nu:
                raise ProblemError(f"fallback law: {self._fallback.numel()} entries given, "
                                   f"expected {self.nu} (one per input: "
                                   f"{', '.join(self.input_names)})")
            self._check_free("fallback law", self._fallback,
                             [self.x_sym, self.ref_sym, self.ref_rate_sym, self.param_sym],
                             "a fallback law may use states, references, reference_rates() "
                             "and parameters")
        for k, inp in enumerate(self.input_specs):
            if not ca.depends_on(self._dynamics, self.u_sym[k]):
                raise ProblemError(f"input {inp.name!r}: the dynamics do not depend on it; "
                                   "remove it or use it in set_dynamics()")
        if not self._scenarios:
            raise ProblemError("no scenario declared: add one with problem.add_scenario(...)")
        for sc in self._scenarios.values():
            self._validate_scenario(sc)
        self._check_hessian()
        if self._allocation is not None or self._subsystems or self._auxiliary is not None:
            from .decomposition import validate_decomposition
            validate_decomposition(self)

    def _check_free(self, what, expr, allowed, hint):
        allowed_vars = set()
        for group in allowed:
            for k in range(group.numel()):
                allowed_vars.add(group[k].element_hash())
        for v in ca.symvar(expr):
            if v.element_hash() not in allowed_vars:
                raise ProblemError(f"{what}: uses the undeclared symbol {v.name()!r}; {hint}")

    def _validate_scenario(self, sc: Scenario) -> None:
        where = f"scenario {sc.name!r}"
        if not isinstance(sc.name, str) or not _IDENT.match(
                sc.name.replace("-", "_").replace(".", "_")):
            raise ProblemError(f"{where}: the name must be letters, digits, '_', '-' or '.' "
                               "(starting with a letter or '_')")
        duration = _finite_number(sc.duration, f"{where} duration")
        if duration < self.sample_time:
            raise ProblemError(f"{where}: duration {duration} shorter than one sample")
        t = ca.SX.sym("t")
        exprs = self.scenario_reference_exprs(sc, t)
        if isinstance(sc.x0, str):
            if sc.x0 != "reference":
                raise ProblemError(f"{where}: x0 {sc.x0!r}: give numbers or 'reference'")
        else:
            x0 = list(sc.x0)
            if len(x0) != self.nx:
                raise ProblemError(f"{where}: x0 has {len(x0)} entries, expected {self.nx} "
                                   f"({', '.join(self.state_names)})")
            for k, v in enumerate(x0):
                _finite_number(v, f"{where} x0[{k}] ({self.state_names[k]})")
        pnames = [p.name for p in self.parameter_specs]
        for key, value in sc.plant_parameters.items():
            if key not in pnames:
                raise ProblemError(f"{where}: plant parameter {key!r} is not a declared "
                                   f"parameter ({', '.join(pnames) or 'none'})")
            _finite_number(value, f"{where} plant parameter {key!r}")
        for key, value in sc.disturbance.items():
            if key not in self.disturbance_names:
                raise ProblemError(f"{where}: disturbance {key!r} is not declared "
                                   f"({', '.join(self.disturbance_names) or 'none'})")
            _finite_number(value, f"{where} disturbance {key!r}")
        values = np.array(ca.Function("r", [t], [exprs])(0.0)).ravel()
        if not np.all(np.isfinite(values)):
            bad = [r.name for r, v in zip(self.reference_specs, values) if not np.isfinite(v)]
            raise ProblemError(f"{where}: the reference is not finite at t = 0 "
                               f"({', '.join(bad)})")
        self._check_initial_point(sc, values)

    def _check_initial_point(self, sc: Scenario, ref0) -> None:
        """The model and the costs must be finite at the scenario's first point."""
        where = f"scenario {sc.name!r}"
        if isinstance(sc.x0, str) and self.nref < self.nx:
            return  # a 'reference' start is refused where it is used
        x0 = ref0[:self.nx] if isinstance(sc.x0, str) else np.asarray(sc.x0, float)
        args = [self.x_sym, self.u_sym, self.param_sym, self.weight_sym, self.ref_sym,
                self.dist_sym]
        values = [x0, [i.initial for i in self.input_specs], self.default_parameters(),
                  self.default_weights(), ref0, np.zeros(self.ndist)]
        checks = [("dynamics", self._dynamics, self.state_names),
                  ("stage cost", self._stage_cost, None),
                  ("stage cost gradient in the inputs",
                   ca.gradient(self._stage_cost, self.u_sym), self.input_names),
                  ("terminal cost", self._terminal_cost, None)]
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

    def scenario_reference_exprs(self, sc: Scenario, t: ca.SX | None = None) -> ca.SX:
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
            raise ProblemError(f"{where}: the reference function failed: {exc}") from None
        col = _column(out, f"{where} reference")
        if col.numel() != self.nref:
            raise ProblemError(f"{where}: reference gives {col.numel()} values, expected "
                               f"{self.nref} ({', '.join(r.name for r in self.reference_specs)})")
        for v in ca.symvar(col):
            if v.element_hash() != t.element_hash():
                raise ProblemError(f"{where}: the reference may depend on time only, "
                                   f"not on {v.name()!r}")
        return col

    def _check_hessian(self) -> None:
        """C/GMRES needs H_uu regular: each input must enter the cost curvature."""
        u = self.u_sym
        for k, inp in enumerate(self.input_specs):
            grad = ca.gradient(self._stage_cost, u[k])
            if not ca.depends_on(grad, u[k]):
                raise ProblemError(
                    f"stage cost: does not depend on input {inp.name!r} quadratically (its row "
                    "of the Hessian H_uu is zero, so the optimality system is singular); add a "
                    f"term such as r * {inp.name}**2")
        # Numerically at a nominal point: the default weights, initial inputs, x0, p(0).
        sc = next(iter(self._scenarios.values()))
        t = ca.SX.sym("t")
        ref0 = np.array(ca.Function("r", [t], [self.scenario_reference_exprs(sc, t)])(0.0)).ravel()
        x0 = np.zeros(self.nx) if isinstance(sc.x0, str) else np.asarray(sc.x0, float)
        huu = ca.Function("huu", [self.x_sym, self.u_sym, self.param_sym, self.weight_sym,
                                  self.ref_sym], [ca.hessian(self._stage_cost, u)[0]])
        H = np.array(huu(x0, [i.initial for i in self.input_specs], self.default_parameters(),
                         self.default_weights(), ref0))
        if not np.all(np.isfinite(H)):
            raise ProblemError("stage cost: its Hessian in the inputs is not finite at the "
                               "initial point (check divisions, logs and sqrt)")
        eig = np.linalg.eigvalsh(0.5 * (H + H.T))
        if eig.min() <= 1e-14 * max(1.0, abs(eig).max()):
            weak = self.input_names[int(np.argmin(np.abs(np.diag(H))))]
            raise ProblemError(
                "stage cost: its Hessian in the inputs is not positive definite at the initial "
                f"point (smallest eigenvalue {eig.min():.3g}; weakest input {weak!r}); give "
                "every input a positive quadratic weight")


def _stack(symbols) -> ca.SX:
    """The symbols as one SX column (an empty SX column, not a DM, when there are none)."""
    symbols = list(symbols)
    return ca.vertcat(*symbols) if symbols else ca.SX(0, 1)


def _split(names) -> list[str]:
    if isinstance(names, str):
        names = names.replace(",", " ").split()
    return list(names)


def _bound(value, what) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ProblemError(f"{what}: expected a number, got {value!r}") from None
    if math.isnan(v):
        raise ProblemError(f"{what}: is NaN")
    return v


def _default_initial(lo: float, hi: float) -> float:
    if math.isfinite(lo) and math.isfinite(hi):
        return 0.5 * (lo + hi)
    if math.isfinite(lo):
        return lo + 1.0
    if math.isfinite(hi):
        return hi - 1.0
    return 0.0


def _column(expr, what) -> ca.SX:
    try:
        if isinstance(expr, (list, tuple)):
            expr = ca.vertcat(*[ca.SX(e) if not isinstance(e, ca.SX) else e for e in expr])
        expr = ca.SX(expr)
    except Exception:
        raise ProblemError(f"{what}: expected CasADi SX expressions (build them from the "
                           "declared symbols), got " + type(expr).__name__) from None
    if expr.size2() != 1:
        if expr.size1() == 1:
            expr = expr.T
        else:
            raise ProblemError(f"{what}: expected a vector, got a {expr.size1()}x{expr.size2()} "
                               "matrix")
    return expr


def _scalar(expr, what) -> ca.SX:
    col = _column(expr, what)
    if col.numel() != 1:
        raise ProblemError(f"{what}: expected a scalar expression, got {col.numel()} entries")
    return col
