"""Closed-loop simulation shared by the Python backends; harness/main.cpp mirrors it in C++.

Plant: the continuous model with its own parameters and a constant disturbance, integrated by
RK4 with `substeps` steps per sample, input held (zero-order hold). Sample k is at t = k * dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..derive import OcpFunctions
from ..derive.evaluate import Evaluator
from ..errors import UsageError
from ..problem import Problem, Scenario
from ..problem.validation import reference_start, scenario_reference_exprs
from ..vec import unwrap_stages


# Samples of one closed loop at most (every sample is kept in memory: about 200 bytes each
# for a six-state problem; a day at 10 Hz is 864,000 samples).
MAX_SAMPLES = 5_000_000


@dataclass
class RunSettings:
    """Everything that defines one closed-loop run besides the controller."""

    scenario: str
    duration: float
    x0: np.ndarray
    plant_parameters: np.ndarray
    disturbance: np.ndarray
    substeps: int = 10
    # Added to the true state before the controller sees it, row k at sample k (noise, or a
    # fault: NaN, an absurd value); None: exact measurements.
    measurement_offsets: np.ndarray | None = None
    # Samples at which the controller is re-initialized (init instead of update) mid-run.
    reinit_at: tuple = ()

    @classmethod
    def from_scenario(cls, problem: Problem, scenario: Scenario, duration=None, x0=None,
                      substeps: int = 10, plant_overrides: dict | None = None,
                      disturbance: dict | None = None) -> "RunSettings":
        duration = scenario.duration if duration is None else float(duration)
        if not (math.isfinite(duration) and duration >= problem.sample_time):
            raise UsageError(f"duration {duration}: must be at least one sample "
                             f"({problem.sample_time} s)")
        if duration / problem.sample_time > MAX_SAMPLES:
            raise UsageError(f"duration {duration:g} s: {duration / problem.sample_time:.3g} "
                             f"samples of {problem.sample_time} s, above the limit of "
                             f"{MAX_SAMPLES:,} samples of one closed loop (a run keeps every "
                             "sample in memory); split it or shorten it")
        x0 = scenario.x0 if x0 is None else x0
        if isinstance(x0, str):
            if x0 != "reference":
                raise UsageError(f"x0 {x0!r}: give {problem.nx} numbers or 'reference'")
            x0 = reference_state(problem, scenario, 0.0)
        x0 = np.atleast_1d(np.array(x0, dtype=float))
        if x0.shape != (problem.nx,) or not np.all(np.isfinite(x0)):
            raise UsageError(f"x0: expected {problem.nx} finite numbers "
                             f"({', '.join(problem.state_names)}), got {list(x0)}")
        names = [p.name for p in problem.parameter_specs]
        params = problem.default_parameters()
        for key, value in {**scenario.plant_parameters, **(plant_overrides or {})}.items():
            if key not in names:
                raise UsageError(f"plant parameter {key!r}: not a parameter of the problem "
                                 f"({', '.join(names)})")
            params[names.index(key)] = float(value)
        dist = np.zeros(problem.ndist)
        for key, value in {**scenario.disturbance, **(disturbance or {})}.items():
            if key not in problem.disturbance_names:
                raise UsageError(f"disturbance {key!r}: not declared by the problem "
                                 f"({', '.join(problem.disturbance_names) or 'none'})")
            dist[problem.disturbance_names.index(key)] = float(value)
        return cls(scenario.name, duration, x0, params, dist, substeps)

    def steps(self, dt: float) -> int:
        return int(round(self.duration / dt))

    def as_json(self) -> dict:
        """Every field as JSON values (what keys a run's files and cached results)."""
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(self).items()}


def reference_state(problem: Problem, scenario: Scenario, t: float) -> np.ndarray:
    """x_d(t): every state at the value of the reference that targets it
    (Problem.reference_targets), which is how tracking problems start 'on the reference'."""
    missing = [s for s, k in zip(problem.state_names, problem.reference_targets()) if k is None]
    if missing:
        raise UsageError(f"x0 'reference': state{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing)} of problem {problem.name!r} ha"
                         f"{'ve' if len(missing) > 1 else 's'} no reference (declare "
                         "references(..., states=[...]))")
    tt = ca.SX.sym("t")
    p = ca.Function("p", [tt], [scenario_reference_exprs(problem, scenario, tt)])
    return reference_start(problem, np.array(p(t)).ravel())


@dataclass
class Trajectory:
    """One closed-loop run: sample k holds t_k, x_k, the input applied on [t_k, t_k+1)."""

    t: np.ndarray
    x: np.ndarray          # (K+1, nx)
    u: np.ndarray          # (K+1, nu)
    ref: np.ndarray        # (K+1, nref), angles unwrapped along time
    status: np.ndarray     # (K+1,) bit mask
    residual: np.ndarray   # (K+1,) ||G|| of the returned solution
    meta: dict = field(default_factory=dict)
    solution: np.ndarray | None = None  # (K+1, ...): the solver state after sample k, U first

    def replay_trace(self) -> np.ndarray:
        """Rows t_k, x_k, state_k (U_k first): the input of the step-by-step replay check."""
        if self.solution is None:
            raise ValueError("this run did not record the solver state")
        return np.hstack([self.t[:, None], self.x, self.solution])


class ReferenceSignal:
    """The scenario reference at given times, angles unwrapped along successive calls (the
    runtime-reference supplier of the closed loop; the harness does the same in C++)."""

    def __init__(self, problem: Problem, scenario: Scenario, ocp: OcpFunctions):
        self.fun = ocp.reference(scenario, f"{problem.name}_scenario_reference")
        self.nref = problem.nref
        self.angles = [k for k, r in enumerate(problem.reference_specs) if r.angle]
        self.anchor = None
        self._mapped = {}  # number of times -> the evaluator of fun mapped over them

    def __call__(self, times) -> tuple[np.ndarray, np.ndarray]:
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if times.size not in self._mapped:
            self._mapped[times.size] = Evaluator(self.fun.map(times.size))
        p, pd = self._mapped[times.size](times.reshape(1, -1))
        P, Pdot = np.array(p).T.ravel(), np.array(pd).T.ravel()
        if self.anchor is None:
            self.anchor = P[:self.nref].copy()
        unwrap_stages(P, self.nref, self.angles, self.anchor)
        return P, Pdot


class Plant:
    def __init__(self, ocp: OcpFunctions, settings: RunSettings, dt: float):
        self.f = Evaluator(ocp.plant)
        self.params = settings.plant_parameters
        self.dist = settings.disturbance
        self.h = dt / settings.substeps
        self.substeps = settings.substeps

    def _f(self, x, u):
        return np.array(self.f(x, u, self.params, self.dist)).ravel()

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        h = self.h
        for _ in range(self.substeps):
            k1 = self._f(x, u)
            k2 = self._f(x + (0.5 * h) * k1, u)
            k3 = self._f(x + (0.5 * h) * k2, u)
            k4 = self._f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x


class SplitUpdate:
    """A controller with a split update (prepare/feedback: the C/GMRES family's option
    split_update) driven as init/update, as the harness's `split` mode drives the C: at every
    sample after init, prepare from the previous sample's measured state and applied input,
    then feedback at the new measurement."""

    def __init__(self, controller):
        self.controller = controller
        self._last = None

    def init(self, t0: float, x0):
        u, status = self.controller.init(t0, x0)
        self._last = (np.array(x0, dtype=float), u.copy())
        return u, status

    def update(self, t: float, x):
        self.controller.prepare(t, *self._last)
        u, status = self.controller.feedback(x)
        self._last = (np.array(x, dtype=float), u.copy())
        return u, status

    def __getattr__(self, name):
        return getattr(self.controller, name)


def simulate(problem: Problem, controller, settings: RunSettings, ocp: OcpFunctions | None = None,
             progress=None, record_solution: bool = False) -> Trajectory:
    """Run `controller` (init(t, x) / update(t, x) -> (u, status)) against the plant; with
    record_solution, also its state get_solution() after every sample (for the replay)."""
    ocp = ocp or OcpFunctions(problem)
    scenario = problem.scenario(settings.scenario)
    dt = problem.sample_time
    steps = settings.steps(dt)
    plant = Plant(ocp, settings, dt)
    record_ref = ReferenceSignal(problem, scenario, ocp)
    supply = ReferenceSignal(problem, scenario, ocp) if problem.reference_mode == "runtime" else None
    K = steps + 1
    T = np.arange(K) * dt
    X = np.zeros((K, problem.nx))
    Uo = np.zeros((K, problem.nu))
    REF = np.zeros((K, problem.nref))
    ST = np.zeros(K, dtype=np.int64)
    RES = np.zeros(K)
    SOL = [] if record_solution else None
    x = settings.x0.copy()
    for k in range(K):
        t = float(k) * dt
        if k > 0:
            x = plant.step(x, u)
        measured = x if settings.measurement_offsets is None else \
            x + settings.measurement_offsets[k]
        if supply is not None:
            controller.set_reference(*supply(controller.stage_times(t)))
        if k == 0 or k in settings.reinit_at:
            u, status = controller.init(t, measured)
        else:
            u, status = controller.update(t, measured)
        X[k], Uo[k], ST[k], RES[k] = x, u, status, controller.residual_norm
        REF[k] = record_ref(t)[0]
        if SOL is not None:
            SOL.append(controller.get_state() if hasattr(controller, "get_state")
                       else np.concatenate(controller.get_solution()))
        if progress is not None:
            progress(k + 1, K)
    return Trajectory(T, X, Uo, REF, ST, RES,
                      solution=None if SOL is None else np.array(SOL))


def measurement_noise(problem: Problem, settings: RunSettings, std, seed: int = 0) -> np.ndarray:
    """Gaussian measurement noise, one row per sample (std: one value per state)."""
    rng = np.random.default_rng(seed)
    std = np.broadcast_to(np.asarray(std, dtype=float), (problem.nx,))
    return rng.normal(size=(settings.steps(problem.sample_time) + 1, problem.nx)) * std
