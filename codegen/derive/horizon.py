"""The prediction horizon at time t: the stage times, the step dtau(t) of the horizon
schedule, and the reference at the stages (compiled: evaluated and unwrapped; runtime: as
given). Shared by the Python solvers, so that they all solve the same OCP at a given time."""

from __future__ import annotations

import math

import numpy as np

from ..problem import Problem
from ..vec import unwrap_stages
from .evaluate import Evaluator


class StageReference:
    """T(t) = T_f (1 - exp(-alpha (t - t_start))) (alpha = 0: T_f always), dtau = T / N."""

    def __init__(self, problem: Problem, alpha: float = 0.0, reference=None,
                 runtime: bool | None = None):
        self.N, self.nref = problem.N, problem.nref
        self.T_f = problem.N * problem.prediction_step
        self.alpha = alpha
        self.runtime = problem.reference_mode == "runtime" if runtime is None else runtime
        if not self.runtime and reference is None:
            raise ValueError("a compiled reference needs the scenario's reference function")
        self._map = None if self.runtime else Evaluator(reference.map(self.N + 1))
        self.angles = [k for k, r in enumerate(problem.reference_specs) if r.angle]
        self.anchor = None
        self.given = None

    def step(self, t: float, t_start: float) -> tuple[float, float]:
        """(dtau, d dtau / dt) at time t."""
        a = self.alpha
        if a > 0.0:
            e = math.exp(-a * (t - t_start))
            return self.T_f * (1.0 - e) / self.N, self.T_f * a * e / self.N
        return self.T_f / self.N, 0.0

    def stage_times(self, t: float, t_start: float) -> np.ndarray:
        dtau, _ = self.step(t, t_start)
        return np.array([t + float(i) * dtau for i in range(self.N + 1)])

    def set_given(self, P, Pdot) -> None:
        """Runtime reference for the next evaluation (stage values and rates)."""
        self.given = (np.array(P, dtype=float).ravel(), np.array(Pdot, dtype=float).ravel())

    def evaluate(self, t: float, t_start: float):
        """(finite, (P, Pdot, dtau, dtau_rate), anchor): the stacked stage references, their
        total rates and the step at t; `anchor` is committed by the caller on success. A
        runtime reference is consumed."""
        dtau, dtau_rate = self.step(t, t_start)
        anchor = None
        if self.runtime:
            P, pdot = (a.copy() for a in self.given)
            self.given = None
        else:
            times = np.array([t + float(i) * dtau for i in range(self.N + 1)])
            p, pd = self._map(times.reshape(1, -1))
            P = np.array(p).T.ravel()
            pdot = np.array(pd).T.ravel()
            anchor = P[:self.nref].copy() if self.anchor is None else self.anchor.copy()
            unwrap_stages(P, self.nref, self.angles, anchor)
        scale = np.repeat(1.0 + np.arange(self.N + 1, dtype=float) * dtau_rate, self.nref)
        Pdot = pdot * scale
        finite = bool(np.all(np.isfinite(P)) and np.all(np.isfinite(Pdot))
                      and math.isfinite(dtau))
        return finite, (P, Pdot, dtau, dtau_rate), anchor

    def commit(self, anchor) -> None:
        self.anchor = anchor
