"""The problem description: what the user declares (states, inputs, parameters, weights,
references, disturbances, constraints, model, costs, scenarios) and read-only views of it.

A `Problem` is declared in a Python file with CasADi SX expressions. Declaring checks the
arguments of each call (names, numbers); the problem as a whole is checked by
`codegen.problem.validation.validate` (also `Problem.validate()`), which changes nothing.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
import numbers
import re
from dataclasses import dataclass, field
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from ..errors import ProblemError, UsageError
from .constraints import STAGES, Constraint

IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
PREFIX = re.compile(r"[a-z_][a-z0-9_]*")
# Suffixes of the generated files and symbols of a problem p (p_model.h, p_config.h, the
# harness's p_harness_*): a problem named p_model would collide with p's files.
RESERVED_SUFFIXES = ("_model", "_config", "_kernels", "_harness")
# Columns of the closed-loop CSV besides the states, inputs and references.
RESERVED_SIGNAL_NAMES = ("t", "status", "residual")
DISCRETIZATIONS = ("euler", "rk4")
REFERENCE_MODES = ("compiled", "runtime")


def number(value, what: str, finite: bool = True) -> float:
    """A real number given as a number (not a string, not a bool): refused with a message
    naming `what` otherwise."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.floating,
                                                                        np.integer)):
        if isinstance(value, (ca.SX, ca.MX, ca.DM)) and value.numel() == 1 and value.is_constant():
            value = float(ca.DM(value))
        else:
            kind = "a string" if isinstance(value, str) else type(value).__name__
            raise ProblemError(f"{what}: expected a number, got {kind} {value!r}")
    value = float(value)
    if math.isnan(value):
        raise ProblemError(f"{what}: is NaN")
    if finite and not math.isfinite(value):
        raise ProblemError(f"{what}: must be finite, got {value}")
    return value


def identifier(name, what: str, pattern=IDENTIFIER) -> str:
    if not isinstance(name, str) or not pattern.fullmatch(name):
        raise ProblemError(f"{what} {name!r}: must be a C identifier (letters, digits, _, not "
                           "starting with a digit)")
    return name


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
    held: bool = False  # a sample value: computed from the measured state at every update


@dataclass(frozen=True)
class Weight:
    name: str
    default: tuple[float, ...]


@dataclass(frozen=True)
class ReferenceSignal:
    name: str
    angle: bool  # unwrapped to stay continuous in time (atan2 jumps at +-pi)
    state: str | None = None  # the state it is the target of (x0="reference" starts there)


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
    x0: initial state values, or the string "reference" for x_d(0) (started on the reference:
        each state with a reference declared for it starts at that reference's value).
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
    dynamics, the stage and terminal costs, constraints (`constrain`), and the scenarios.
    """

    def __init__(self, name: str, sample_time: float, horizon: int, step: float | None = None,
                 discretization: str = "euler", reference_mode: str = "compiled"):
        if not isinstance(name, str) or not PREFIX.fullmatch(name):
            raise ProblemError(
                f"problem name {name!r}: must be a lower-case C identifier (it prefixes every "
                "generated symbol), e.g. 'falcon_cgmres'")
        for suffix in RESERVED_SUFFIXES:
            if name.endswith(suffix):
                raise ProblemError(
                    f"problem name {name!r}: ends in {suffix!r}, which the generated files of "
                    f"a problem named {name[:-len(suffix)]!r} use ({name}.h); choose another")
        self.name = name
        self.sample_time = sample_time
        self.N = horizon
        self.step = step
        self.discretization = discretization
        self.reference_mode = reference_mode
        # a codegen.planning.Planner whose corridors are scenarios of this problem (chapter 3:
        # the scenario's reference is the planned path); None for a fixed reference
        self.planner = None
        # Solver settings chosen for this problem: a settings file (e.g. written by `tune`)
        # or {"solver", "preset", "options"}; None: the family's defaults.
        self.solver_settings: str | Path | dict | None = None
        self._states: list[tuple[str, ca.SX]] = []
        self._state_scales: list[float] = []
        self._inputs: list[tuple[str, float | None, ca.SX]] = []  # name, initial, symbol
        self._params: list[tuple[Parameter, ca.SX]] = []
        self._held: dict[str, ca.SX] = {}  # sample value name -> its expression
        self._hold_function = None  # numeric hold(), built at its first use
        self._weights: list[tuple[Weight, ca.SX]] = []
        self._refs: list[tuple[ReferenceSignal, ca.SX]] = []
        self._dists: list[tuple[str, ca.SX]] = []
        self._constraints: list[Constraint] = []
        self._dynamics = None
        self._stage_cost = None
        self._terminal_cost = None
        self._scenarios: dict[str, Scenario] = {}
        self._tracking: list[tuple[str, str, str]] = []
        self._outputs: list[tuple[str, ca.SX, bool]] = []  # label, error expression, judged
        self._ref_rates: list[ca.SX] = []
        self._fallback = None
        self._allocation: Allocation | None = None
        self._subsystems: list[Subsystem] = []
        self._auxiliary = None  # (law in forces, Lyapunov function)
        self.solver_options: dict = {}

    # ---- declarations -------------------------------------------------------------------
    def _new_name(self, name: str, kind: str) -> str:
        identifier(name, f"{kind} name")
        if name in self.symbol_names():
            raise ProblemError(f"{kind} name {name!r}: already declared (names must be unique "
                               "across states, inputs, parameters, weights, references, "
                               "disturbances)")
        if kind in ("state", "input", "reference") and (
                name in RESERVED_SIGNAL_NAMES or name.startswith("ref_")):
            raise ProblemError(f"{kind} name {name!r}: reserved for a column of the closed-loop "
                               "output (t, status, residual, ref_*); choose another")
        same_kind = {"parameter": [p.name for p, _ in self._params],
                     "weight": [w.name for w, _ in self._weights],
                     "reference": [r.name for r, _ in self._refs]}.get(kind, [])
        clash = [n for n in same_kind if n.upper() == name.upper()]
        if clash:
            raise ProblemError(f"{kind} name {name!r}: differs from {clash[0]!r} only in case; "
                               f"both would give the same C macro")
        return name

    def symbol_names(self) -> list[str]:
        return ([n for n, _ in self._states] + [n for n, _, _ in self._inputs]
                + [p.name for p, _ in self._params] + [w.name for w, _ in self._weights]
                + [r.name for r, _ in self._refs] + [n for n, _ in self._dists]
                + list(self._allocation.forces if self._allocation else ()))

    def state(self, name: str, scale: float = 1.0) -> ca.SX:
        """A state; `scale`: the size of a typical deviation (m, rad, ...), which sets the
        perturbed starts of the studies (`tune`, `report vehicles`)."""
        sym = ca.SX.sym(self._new_name(name, "state"))
        value = number(scale, f"state {name!r} scale")
        if value <= 0:
            raise ProblemError(f"state {name!r} scale {value}: must be positive")
        self._states.append((name, sym))
        self._state_scales.append(value)
        return sym

    def states(self, names: Sequence[str], scale=1.0) -> list[ca.SX]:
        names = _split(names, "states")
        scales = _bounds(scale, len(names), "states scale", 1.0)
        return [self.state(n, s) for n, s in zip(names, scales)]

    def input(self, name: str, lower: float = -math.inf, upper: float = math.inf,
              initial: float | None = None) -> ca.SX:
        """An input, bounded by the box lower < u < upper (a constraint of its own: see
        `constrain`); `initial`: the value the solver starts from (default: the middle of a
        finite box, 1 inside a one-sided bound, 0 without bounds)."""
        self._new_name(name, "input")
        lo = number(lower, f"input {name!r} lower bound", finite=False)
        hi = number(upper, f"input {name!r} upper bound", finite=False)
        if not lo < hi:
            raise ProblemError(f"input {name!r}: lower bound {lo} must be below upper bound {hi}")
        if initial is not None:
            initial = number(initial, f"input {name!r} initial value")
            if not lo < initial < hi:
                raise ProblemError(f"input {name!r}: initial value {initial} must lie strictly "
                                   f"inside the bounds ({lo}, {hi})")
        sym = ca.SX.sym(name)
        self._inputs.append((name, initial, sym))
        if math.isfinite(lo) or math.isfinite(hi):
            self.constrain(sym, lo, hi, name=f"{name} bounds")
        return sym

    def inputs(self, names: Sequence[str], lower: float = -math.inf,
               upper: float = math.inf) -> list[ca.SX]:
        return [self.input(n, lower, upper) for n in _split(names, "inputs")]

    def _check_initial(self, k: int) -> None:
        spec = self.input_specs[k]
        if not spec.lower < spec.initial < spec.upper:
            raise ProblemError(f"input {spec.name!r}: initial value {spec.initial} must lie "
                               f"strictly inside the bounds ({spec.lower}, {spec.upper})")

    def parameter(self, name: str, default: float) -> ca.SX:
        self._new_name(name, "parameter")
        value = number(default, f"parameter {name!r} default")
        sym = ca.SX.sym(name)
        self._params.append((Parameter(name, value), sym))
        self._hold_function = None
        return sym

    def sample_value(self, name: str, expr) -> ca.SX:
        """A value computed from the measured state at the start of every update and held
        constant over the horizon (for example the weight of Algorithm 3 of the dissertation,
        chosen at each sample from the current path error). `expr` may use the states and
        the parameters; the symbol returned may appear in the stage and terminal costs only.
        It is stored as a parameter (its index macro exists) that set_parameter refuses."""
        self._new_name(name, "parameter")
        expr = scalar(expr, f"sample value {name!r}")
        sym = ca.SX.sym(name)
        self._params.append((Parameter(name, 0.0, held=True), sym))
        self._held[name] = expr
        self._hold_function = None
        return sym

    def weight(self, name: str, default) -> ca.SX:
        """A cost weight (scalar or vector, e.g. the diagonal of Q), settable at run time."""
        self._new_name(name, "weight")
        values = np.atleast_1d(np.asarray(default, dtype=object)).ravel()
        if values.size == 0:
            raise ProblemError(f"weight {name!r}: needs at least one value")
        vals = tuple(number(v, f"weight {name!r} entry {k}") for k, v in enumerate(values))
        sym = ca.SX.sym(name, len(vals))
        self._weights.append((Weight(name, vals), sym))
        return sym

    def references(self, names: Sequence[str], angles: Sequence[str] = (),
                   states: Sequence[str] | None = None) -> list[ca.SX]:
        """Time-varying parameters p(t) (the reference), one value per prediction stage.

        Names listed in `angles` are headings: they are unwrapped so they stay continuous in
        time instead of jumping at +-pi. `states`: the state each reference is the target of
        (None for a reference that targets no state), which is where x0="reference" starts
        that state; by default the i-th reference targets the i-th state."""
        names = _split(names, "references")
        angles = _split(angles, "references angles")
        unknown = [a for a in angles if a not in names]
        if unknown:
            raise ProblemError(f"references: angle {unknown[0]!r} is not one of {names}")
        if states is not None:
            states = list(states)
            if len(states) != len(names):
                raise ProblemError(f"references: states has {len(states)} entries for "
                                   f"{len(names)} references ({', '.join(names)})")
            for s in states:
                if s is not None and s not in self.state_names:
                    raise ProblemError(f"references: {s!r} is not a declared state")
        out = []
        for k, n in enumerate(names):
            sym = ca.SX.sym(self._new_name(n, "reference"))
            target = states[k] if states is not None else None
            self._refs.append((ReferenceSignal(n, n in angles, target), sym))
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

    def use_settings(self, settings) -> None:
        """Build this problem with these solver settings unless told otherwise: the path of
        a settings file (`nmpc-codegen tune -o FILE`; relative to the problem file) or a
        dict {"solver": ..., "preset": ..., "options": {...}}. They decide the builds that
        name no preset; `solver_options` (values that hold for every preset, such as a
        residual bound in this problem's scale) apply under them."""
        if isinstance(settings, (str, Path)):
            if not str(settings).strip():
                raise ProblemError("use_settings: empty path")
            self.solver_settings = Path(settings)
        elif isinstance(settings, dict):
            missing = [k for k in ("solver", "preset", "options") if k not in settings]
            if missing:
                raise ProblemError(f"use_settings: missing {', '.join(missing)}")
            self.solver_settings = dict(settings)
        else:
            raise ProblemError("use_settings: expected a settings file path or a dict with "
                               f"solver, preset and options, got {type(settings).__name__}")

    def set_fallback(self, law) -> None:
        """A state-feedback law u = law(x, p(t), pdot(t), params) used while the solver
        recovers from divergence (clipped inside the input bounds), e.g. a backstepping law.
        It may use states, references, reference_rates() and parameters."""
        self._fallback = column(law, "fallback law")

    def constrain(self, expr, lower=-math.inf, upper=math.inf, *, name: str | None = None,
                  stage: str = "path", soft: float | None = None, scale: float = 1.0,
                  barrier: float = 1e-2) -> None:
        """lower <= expr <= upper entrywise (an equality where lower == upper), on every
        stage ("path"), the first stage only ("first") or the end of the horizon
        ("terminal"; states, parameters and references only). Hard, or soft with a penalty
        weight (a violation v costs soft * v**2 in the stage cost's units). The expression
        may use states, inputs, parameters and references; scalars lower/upper apply to
        every entry. A hard box on one input is that input's bounds. A hard constraint is
        kept by a relaxed log barrier of weight `barrier` on its margin in units of
        `scale` (docs/constraints.md: the margin it keeps and the pull it holds)."""
        label = name if name is not None else f"constraint {len(self._constraints) + 1}"
        if not isinstance(label, str) or not label.strip() or "\n" in label:
            raise ProblemError(f"constraint name {label!r}: must be a one-line text")
        where = f"constraint {label!r}"
        if any(c.name == label for c in self._constraints):
            raise ProblemError(f"{where}: declared twice")
        if stage not in STAGES:
            raise ProblemError(f"{where}: stage {stage!r}: choose one of " + ", ".join(STAGES))
        g = column(expr, where)
        if g.numel() == 0:
            raise ProblemError(f"{where}: the expression is empty")
        lo = _bounds(lower, g.numel(), f"{where} lower bound", -math.inf)
        hi = _bounds(upper, g.numel(), f"{where} upper bound", math.inf)
        for k, (a, b) in enumerate(zip(lo, hi)):
            if a > b:
                raise ProblemError(f"{where}: lower bound {a} above upper bound {b}"
                                   + (f" (entry {k})" if g.numel() > 1 else ""))
            if math.isinf(a) and math.isinf(b):
                raise ProblemError(f"{where}: no finite bound" + (
                    f" on entry {k}" if g.numel() > 1 else "") + "; give lower and/or upper")
        weight = None
        if soft is not None:
            weight = number(soft, f"{where} soft weight")
            if weight <= 0:
                raise ProblemError(f"{where}: soft weight {weight} must be positive")
        scale = number(scale, f"{where} scale")
        barrier = number(barrier, f"{where} barrier")
        if scale <= 0 or barrier <= 0:
            raise ProblemError(f"{where}: scale and barrier must be positive")
        box = self._input_of(g) if stage == "path" and weight is None else None
        if box is not None:
            if any(c.input_index == box for c in self._constraints):
                raise ProblemError(f"{where}: input {self.input_names[box]!r} is already "
                                   "bounded; give its bounds once")
            if lo[0] == hi[0]:
                raise ProblemError(f"input {self.input_names[box]!r}: lower bound {lo[0]} must "
                                   f"be below upper bound {hi[0]}")
        self._constraints.append(Constraint(label, g, tuple(lo), tuple(hi), stage, weight, box,
                                            scale, barrier))
        if box is not None and len(self._inputs) > box and self._inputs[box][1] is not None:
            self._check_initial(box)

    def _input_of(self, g: ca.SX) -> int | None:
        """The index of the input if g is exactly one input symbol."""
        if g.numel() != 1 or not g[0].is_symbolic():
            return None
        for k, (_, _, sym) in enumerate(self._inputs):
            if g[0].element_hash() == sym.element_hash():
                return k
        return None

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
        names = _split(forces, "allocation forces")
        for n in names:
            self._new_name(n, "force")
        if len(set(names)) != len(names):
            raise ProblemError(f"allocation: force names repeat ({', '.join(names)})")
        weight = self.weight_named(force_weight, "allocation force_weight")
        self._allocation = Allocation(matrix, tuple(names), weight)

    def add_subsystem(self, name: str, force: str, states: Sequence[str]) -> None:
        """A subsystem of the distributed decomposition: it decides the generalized force
        `force` and owns `states` (e.g. the surge subsystem: force Fu, state u)."""
        identifier(name, "subsystem name")
        if name == "central":
            raise ProblemError("subsystem name 'central': reserved for the centralized "
                               "problem; choose another name")
        if name in [sub.name for sub in self._subsystems]:
            raise ProblemError(f"subsystem {name!r}: declared twice")
        self._subsystems.append(Subsystem(name, force, tuple(_split(states, "subsystem states"))))

    def set_auxiliary_law(self, law, lyapunov) -> None:
        """A Lyapunov-based tracking law in the generalized forces, tau = law(x, p, pdot,
        params), and its Lyapunov function V(x, p, params) (e.g. the backstepping law (4.43)
        and V2 of (4.39)). mDMPC derives from them the contraction constraint on the first
        input of each subproblem; the BSC baseline applies the law alone."""
        self._auxiliary = (column(law, "auxiliary law"), scalar(lyapunov, "Lyapunov function"))

    def weight_named(self, weight, what: str) -> str:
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
        for n in _split(names, "disturbances"):
            sym = ca.SX.sym(self._new_name(n, "disturbance"))
            self._dists.append((n, sym))
            out.append(sym)
        return out

    def set_dynamics(self, xdot) -> None:
        self._dynamics = column(xdot, "dynamics")

    def set_stage_cost(self, expr) -> None:
        self._stage_cost = scalar(expr, "stage cost")

    def set_terminal_cost(self, expr) -> None:
        self._terminal_cost = scalar(expr, "terminal cost")

    def tracking_error(self, label: str, state: str, reference: str,
                       judged: bool = True) -> None:
        """Report the closed-loop MSE of state - reference under `label` (angles wrapped).
        judged=False: reported, but not an output the controller is judged on (for example a
        heading that even the exact NMPC does not track under the problem's weights)."""
        if not isinstance(label, str) or not label.strip() or "\n" in label:
            raise ProblemError(f"tracking error label {label!r}: must be a one-line text")
        if state not in self.state_names:
            raise ProblemError(f"tracking error {label!r}: {state!r} is not a declared state")
        refs = [r.name for r in self.reference_specs]
        if reference not in refs:
            raise ProblemError(f"tracking error {label!r}: {reference!r} is not a declared "
                               "reference")
        if label in self.error_labels:
            raise ProblemError(f"tracking error {label!r}: declared twice")
        self._tracking.append((label, state, reference, bool(judged)))

    def output_error(self, label: str, expr, judged: bool = True) -> None:
        """Report the closed-loop MSE of an error expression of the states, references and
        parameters under `label`: an output that is not one state against one reference
        (a distance to a path p(s) whose parameter s is a state, a speed, a combination).
        Judged like a tracking error unless judged=False."""
        if not isinstance(label, str) or not label.strip() or "\n" in label:
            raise ProblemError(f"output error label {label!r}: must be a one-line text")
        if label in self.error_labels:
            raise ProblemError(f"output error {label!r}: declared twice")
        self._outputs.append((label, scalar(expr, f"output error {label!r}"), bool(judged)))

    def add_scenario(self, scenario: Scenario) -> None:
        if not isinstance(scenario, Scenario):
            raise ProblemError(f"add_scenario: expected a Scenario, got {type(scenario).__name__}")
        if scenario.name in self._scenarios:
            raise ProblemError(f"scenario {scenario.name!r}: declared twice")
        self._scenarios[scenario.name] = scenario

    def validate(self) -> None:
        """Raise ProblemError naming the first malformed item; changes nothing."""
        from .validation import validate
        validate(self)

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
    state_scales = property(lambda self: list(self._state_scales))
    input_names = property(lambda self: [n for n, _, _ in self._inputs])
    parameter_specs = property(lambda self: [p for p, _ in self._params])
    weight_specs = property(lambda self: [w for w, _ in self._weights])
    reference_specs = property(lambda self: [r for r, _ in self._refs])
    disturbance_names = property(lambda self: [n for n, _ in self._dists])
    scenarios = property(lambda self: dict(self._scenarios))
    constraints = property(lambda self: list(self._constraints))

    @property
    def input_specs(self) -> list[Input]:
        """Each input with its bounds (from its box constraint) and its initial value."""
        out = []
        for k, (name, initial, _) in enumerate(self._inputs):
            box = next((c for c in self._constraints if c.input_index == k), None)
            lo, hi = (box.lower[0], box.upper[0]) if box else (-math.inf, math.inf)
            out.append(Input(name, lo, hi, _default_initial(lo, hi) if initial is None
                             else initial))
        return out

    @property
    def general_constraints(self) -> list[Constraint]:
        """Every constraint except the input boxes."""
        return [c for c in self._constraints if not c.is_input_box]

    @property
    def tracking(self) -> list[tuple[str, int, int, bool]]:
        """(label, state index, reference index, is angle) of each reported tracking error."""
        refs = self.reference_specs
        names = [r.name for r in refs]
        return [(lab, self.state_names.index(s), names.index(r), refs[names.index(r)].angle)
                for lab, s, r, _ in self._tracking]

    @property
    def output_errors(self) -> list[tuple[str, ca.SX]]:
        """(label, expression) of each output error, after the tracking errors in reports."""
        return [(lab, e) for lab, e, _ in self._outputs]

    @property
    def error_labels(self) -> list[str]:
        """Every reported error: the tracking errors, then the output errors."""
        return [t[0] for t in self._tracking] + [o[0] for o in self._outputs]

    @property
    def judged_outputs(self) -> list[str]:
        """The error labels the controller is judged on (all, unless declared
        judged=False)."""
        return [t[0] for t in self._tracking if t[3]] + [o[0] for o in self._outputs if o[2]]

    def reference_targets(self) -> list[int | None]:
        """For each state, the index of the reference that is its target (None: no target),
        which is where x0="reference" starts it: declared by references(..., states=[...]);
        else the reference of the state's tracking error; else the reference named after the
        state (X -> Xd, X_d, X_ref or Xref). Never by position: a list of references in
        another order than the states must not start a state on another state's target."""
        refs = self.reference_specs
        names = self.state_names
        if any(r.state is not None for r in refs):
            return [next((k for k, r in enumerate(refs) if r.state == s), None) for s in names]
        ref_names = [r.name for r in refs]
        targets: list[int | None] = [None] * self.nx
        for _, state, ref, _ in self._tracking:
            targets[names.index(state)] = ref_names.index(ref)
        for i, s in enumerate(names):
            if targets[i] is None:
                targets[i] = next((ref_names.index(c) for c in (s + "d", s + "_d", s + "_ref",
                                                                s + "ref") if c in ref_names),
                                  None)
        return targets

    @property
    def x_sym(self): return stack(s for _, s in self._states)
    @property
    def u_sym(self): return stack(s for _, _, s in self._inputs)
    @property
    def param_sym(self): return stack(s for _, s in self._params)
    @property
    def weight_sym(self): return stack(s for _, s in self._weights)
    @property
    def ref_sym(self): return stack(s for _, s in self._refs)
    @property
    def dist_sym(self): return stack(s for _, s in self._dists)
    @property
    def ref_rate_sym(self):
        # the same symbols on every call (a law that uses no rate still shares them with the
        # functions built around it, e.g. the distributed solvers' tau_d)
        if not self._ref_rates and self._refs:
            self._ref_rates = [ca.SX.sym(f"{r.name}_rate") for r, _ in self._refs]
        return stack(self._ref_rates) if self._ref_rates else ca.SX.sym("p_rate", self.nref)

    fallback = property(lambda self: self._fallback)
    allocation = property(lambda self: self._allocation)
    subsystems = property(lambda self: list(self._subsystems))
    auxiliary = property(lambda self: self._auxiliary)
    nforce = property(lambda self: len(self._allocation.forces) if self._allocation else 0)

    dynamics = property(lambda self: self._dynamics)
    stage_cost = property(lambda self: self._stage_cost)

    @property
    def terminal_cost(self) -> ca.SX:
        """The terminal cost (zero if none was set)."""
        return ca.SX(0) if self._terminal_cost is None else self._terminal_cost

    @property
    def prediction_step(self) -> float:
        return self.sample_time if self.step is None else self.step

    def default_parameters(self) -> np.ndarray:
        return np.array([p.default for p in self.parameter_specs], dtype=float)

    @property
    def held_values(self) -> list[tuple[int, str, ca.SX]]:
        """(parameter index, name, expression of x and the parameters) of each sample value."""
        return [(k, p.name, self._held[p.name]) for k, p in enumerate(self.parameter_specs)
                if p.held]

    def hold(self, x, params) -> np.ndarray:
        """params with every sample value evaluated at the measured state x (numeric)."""
        out = np.array(params, dtype=float)
        held = self.held_values
        if held:
            if self._hold_function is None:
                self._hold_function = ca.Function("hold", [self.x_sym, self.param_sym],
                                                  [ca.vertcat(*[e for _, _, e in held])])
            out[[k for k, _, _ in held]] = np.array(
                self._hold_function(np.asarray(x, float), out)).ravel()
        return out

    def default_weights(self) -> np.ndarray:
        return np.array([v for w in self.weight_specs for v in w.default], dtype=float)

    def weight_entry_names(self) -> list[str]:
        return [w.name if len(w.default) == 1 else f"{w.name}[{k}]"
                for w in self.weight_specs for k in range(len(w.default))]

    def scenario(self, name: str | None) -> Scenario:
        """The scenario of that name (the first one for None)."""
        if not self._scenarios:
            raise UsageError(f"problem {self.name!r} declares no scenario")
        if name is None:
            return next(iter(self._scenarios.values()))
        if name not in self._scenarios:
            raise UsageError(f"unknown scenario {name!r}; problem {self.name!r} has: "
                             + ", ".join(self._scenarios))
        return self._scenarios[name]

    def replace(self, **changes) -> "Problem":
        """A copy with some settings changed (horizon, name, discretization, ...); its
        declarations can be extended without touching the original."""
        new = copy.copy(self)
        for key, value in vars(self).items():
            if isinstance(value, (list, dict)):
                setattr(new, key, copy.copy(value))
        for key, value in changes.items():
            if key == "horizon":
                key = "N"
            if key not in ("name", "sample_time", "N", "step", "discretization",
                           "reference_mode"):
                raise ProblemError(f"replace: unknown setting {key!r}")
            setattr(new, key, value)
        return new


def stack(symbols) -> ca.SX:
    """The symbols as one SX column (an empty SX column, not a DM, when there are none)."""
    symbols = list(symbols)
    return ca.vertcat(*symbols) if symbols else ca.SX(0, 1)


def _split(names, what: str) -> list[str]:
    if isinstance(names, str):
        names = names.replace(",", " ").split()
    try:
        return list(names)
    except TypeError:
        raise ProblemError(f"{what}: expected a list of names, got {names!r}") from None


def _bounds(value, size: int, what: str, default: float) -> list[float]:
    if value is None:
        return [default] * size
    if isinstance(value, (list, tuple, np.ndarray)):
        values = list(np.ravel(np.asarray(value, dtype=object)))
        if len(values) != size:
            raise ProblemError(f"{what}: {len(values)} values for {size} entries")
    else:
        values = [value] * size
    return [number(v, what, finite=False) for v in values]


def _default_initial(lo: float, hi: float) -> float:
    if math.isfinite(lo) and math.isfinite(hi):
        return 0.5 * (lo + hi)
    if math.isfinite(lo):
        return lo + 1.0
    if math.isfinite(hi):
        return hi - 1.0
    return 0.0


def column(expr, what) -> ca.SX:
    try:
        if isinstance(expr, (list, tuple)) and not expr:
            return ca.SX(0, 1)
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


def scalar(expr, what) -> ca.SX:
    col = column(expr, what)
    if col.numel() != 1:
        raise ProblemError(f"{what}: expected a scalar expression, got {col.numel()} entries")
    return col
