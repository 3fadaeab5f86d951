"""A campaign's SPEC.toml: what varies, how it is drawn, and its expansion into tasks.

The expansion is a pure function of the problem, the spec and its seed: every closed loop's
random values come from its own generator (seeded by the campaign seed and the loop's index),
so the same spec gives the same loops and the same tasks whatever runs them.

    [campaign]   loops (per grid point), seed, batch (loops per task), timeout (s per task),
                 duration (s; default: each scenario's), metrics (columns to keep)
    [grid]       scenario, N, preset, precision ("double"/"float"), solver, controller,
                 options (tables of solver settings over the preset, e.g.
                 {gn_iterations = 2}): lists; every combination is a grid point (each is one
                 generated controller)
    [plant]      per parameter (or "*": every parameter not named): a factor on its default
    [disturbance]  per declared disturbance: its constant value
    [start]      per state (or "*"): added to the scenario's x0; units = "scale" (default:
                 in units of each state's declared scale) or "absolute"
    [noise]      per state (or "*"): the std of Gaussian measurement noise
    [faults]     dropout, spike: probability per sample (dropout: every state reads NaN;
                 spike: every state reads + spike_size, default 1e6)

A value is a number, or {value = v}, {uniform = [a, b]}, {normal = [mean, std]},
{choice = [v, ...]} drawn per loop, or {grid = [v, ...]}, which makes it a grid axis.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..problem import Problem

GRID_KEYS = ("scenario", "N", "preset", "precision", "solver", "controller", "options")
SECTIONS = ("campaign", "grid", "plant", "disturbance", "start", "noise", "faults")
CAMPAIGN_KEYS = ("loops", "seed", "batch", "timeout", "duration", "metrics", "name")
FAULT_KEYS = ("dropout", "spike", "spike_size")
DISTRIBUTIONS = ("value", "uniform", "normal", "choice", "grid")


@dataclass(frozen=True)
class Axis:
    """One varied quantity: its column name and how its value is chosen."""
    column: str
    kind: str            # one of DISTRIBUTIONS
    args: tuple

    def draw(self, rng: np.random.Generator):
        if self.kind == "value":
            return self.args[0]
        if self.kind == "uniform":
            return float(rng.uniform(*self.args))
        if self.kind == "normal":
            return float(rng.normal(*self.args))
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        raise AssertionError(self.kind)


@dataclass
class Spec:
    path: Path
    loops: int
    seed: int
    batch: int
    timeout: float
    duration: float | None
    metrics: list[str] | None
    grid: list[Axis]          # grid axes (the GRID_KEYS and any {grid = [...]})
    draws: list[Axis]         # per-loop values
    start_units: str = "scale"
    spike_size: float = 1e6
    text: str = field(default="", repr=False)
    canonical: str = field(default="", repr=False)  # the parsed spec as JSON (comments aside)

    @property
    def grid_points(self) -> list[dict]:
        names = [a.column for a in self.grid]
        return [dict(zip(names, values))
                for values in itertools.product(*(a.args for a in self.grid))]


def _where(path, section, key=None) -> str:
    return f"{path}: [{section}]" + (f" {key}" if key is not None else "")


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value):
        raise UsageError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _axis(column: str, value, where: str, numeric: bool = True) -> Axis:
    """A value of the spec as an Axis (see the module doc)."""
    if not isinstance(value, dict):
        value = {"value": value}
    if len(value) != 1 or next(iter(value)) not in DISTRIBUTIONS:
        raise UsageError(f"{where}: give one of {', '.join(DISTRIBUTIONS)} (a table like "
                         f"{{uniform = [0.7, 1.3]}}), got {value!r}")
    kind, args = next(iter(value.items()))
    if kind == "value":
        args = [args]
    if not isinstance(args, list) or not args:
        raise UsageError(f"{where}: {kind} needs a non-empty list, got {args!r}")
    if numeric:
        args = [_number(a, f"{where} {kind}") for a in args]
    if kind in ("uniform", "normal"):
        if len(args) != 2:
            form = "a, b" if kind == "uniform" else "mean, std"
            raise UsageError(f"{where}: {kind} needs two numbers [{form}], got {args}")
        if kind == "uniform" and args[0] > args[1]:
            raise UsageError(f"{where}: uniform [{args[0]}, {args[1]}]: lower above upper")
        if kind == "normal" and args[1] < 0:
            raise UsageError(f"{where}: normal std {args[1]} is negative")
    return Axis(column, kind, tuple(args))


def _per_name(table: dict, names: list[str], section: str, path, prefix: str,
              check=None) -> list[Axis]:
    """The axes of a per-name section: named entries and "*" for every other name."""
    unknown = [k for k in table if k != "*" and k not in names]
    if unknown:
        raise UsageError(f"{_where(path, section, unknown[0])}: not a name of the problem "
                         f"({', '.join(names) or 'none declared'})")
    axes = []
    for name in names:
        if name in table or "*" in table:
            key = name if name in table else "*"
            axis = _axis(f"{prefix}.{name}", table[key], _where(path, section, key))
            if check:
                check(axis, _where(path, section, key))
            axes.append(axis)
    return axes


def load_spec(path: str | Path, problem: Problem) -> Spec:
    """Parse and check SPEC.toml against the problem; every error names its section and key."""
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"campaign spec {path}: not found")
    return parse_spec(path.read_text(), problem, path)


def parse_spec(text: str, problem: Problem, path: str | Path = "SPEC.toml") -> Spec:
    """load_spec of a spec's text (what a worker does with the text its task carries)."""
    path = Path(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"campaign spec {path}: not valid TOML ({exc})") from None
    for section in raw:
        if section not in SECTIONS:
            raise UsageError(f"{path}: unknown section [{section}] (sections: "
                             f"{', '.join(SECTIONS)})")
        if not isinstance(raw[section], dict):
            raise UsageError(f"{path}: {section} must be a [section]")
    camp = raw.get("campaign", {})
    for key in camp:
        if key not in CAMPAIGN_KEYS:
            raise UsageError(f"{_where(path, 'campaign', key)}: unknown key (keys: "
                             f"{', '.join(CAMPAIGN_KEYS)})")

    def integer(key, default, minimum):
        v = camp.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise UsageError(f"{_where(path, 'campaign', key)}: expected an integer >= "
                             f"{minimum}, got {v!r}")
        return v

    loops, seed = integer("loops", 1, 1), integer("seed", 0, 0)
    batch = integer("batch", 50, 1)
    timeout = _number(camp.get("timeout", 600.0), _where(path, "campaign", "timeout"))
    if timeout <= 0:
        raise UsageError(f"{_where(path, 'campaign', 'timeout')}: must be positive")
    duration = camp.get("duration")
    if duration is not None:
        duration = _number(duration, _where(path, "campaign", "duration"))
        if duration < problem.sample_time:
            raise UsageError(f"{_where(path, 'campaign', 'duration')}: {duration} s is below "
                             f"one sample ({problem.sample_time} s)")
    metrics = camp.get("metrics")
    if metrics is not None and (not isinstance(metrics, list) or
                                not all(isinstance(m, str) for m in metrics)):
        raise UsageError(f"{_where(path, 'campaign', 'metrics')}: a list of column names")

    grid = []
    for key, value in raw.get("grid", {}).items():
        where = _where(path, "grid", key)
        if key not in GRID_KEYS:
            raise UsageError(f"{where}: unknown grid axis (axes: {', '.join(GRID_KEYS)})")
        values = value if isinstance(value, list) else [value]
        if not values:
            raise UsageError(f"{where}: empty list")
        if key == "scenario":
            for v in values:
                problem.scenario(v)  # refused with the known names
        elif key == "N":
            if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in values):
                raise UsageError(f"{where}: horizons are integers >= 1, got {values}")
        elif key == "options":
            if not all(isinstance(v, dict) for v in values):
                raise UsageError(f"{where}: tables of solver settings, e.g. "
                                 "[{gn_iterations = 2}, {gn_iterations = 4}]")
            values = [json.dumps(v, sort_keys=True) for v in values]  # one column value each
        elif key == "precision":
            bad = [v for v in values if v not in ("double", "float")]
            if bad:
                raise UsageError(f"{where}: {bad[0]!r}: use \"double\" or \"float\"")
        elif not all(isinstance(v, str) for v in values):
            raise UsageError(f"{where}: names (strings), got {values}")
        grid.append(Axis(key, "grid", tuple(values)))

    def factor_check(axis, where):
        if axis.kind != "normal" and min(axis.args) < 0:
            raise UsageError(f"{where}: a negative factor on a plant parameter")

    def non_negative(axis, where):
        low = axis.args[0] if axis.kind == "normal" else min(axis.args)
        if axis.kind == "normal" or low < 0:
            raise UsageError(f"{where}: a noise std must be a non-negative number (value, "
                             "uniform, choice or grid)")

    start = dict(raw.get("start", {}))
    units = start.pop("units", "scale")
    if units not in ("scale", "absolute"):
        raise UsageError(f"{_where(path, 'start', 'units')}: \"scale\" or \"absolute\", got "
                         f"{units!r}")
    draws = (_per_name(raw.get("plant", {}), [p.name for p in problem.parameter_specs],
                       "plant", path, "plant", factor_check)
             + _per_name(raw.get("disturbance", {}), list(problem.disturbance_names),
                         "disturbance", path, "disturbance")
             + _per_name(start, list(problem.state_names), "start", path, "start")
             + _per_name(raw.get("noise", {}), list(problem.state_names), "noise", path,
                         "noise", non_negative))
    faults = raw.get("faults", {})
    for key in faults:
        if key not in FAULT_KEYS:
            raise UsageError(f"{_where(path, 'faults', key)}: unknown key (keys: "
                             f"{', '.join(FAULT_KEYS)})")
    spike_size = _number(faults.get("spike_size", 1e6), _where(path, "faults", "spike_size"))
    for key in ("dropout", "spike"):
        if key in faults:
            axis = _axis(key, faults[key], _where(path, "faults", key))
            if axis.kind == "normal" or min(axis.args) < 0 or max(axis.args) > 1:
                raise UsageError(f"{_where(path, 'faults', key)}: a probability in [0, 1]")
            draws.append(axis)
    grid += [a for a in draws if a.kind == "grid"]
    draws = [a for a in draws if a.kind != "grid"]
    _check_builds(problem, grid, path)
    if metrics is not None:
        from .worker import metric_columns
        known = set(metric_columns(problem).values())
        unknown = [m for m in metrics if m not in known]
        if unknown:
            raise UsageError(f"{_where(path, 'campaign', 'metrics')}: {unknown[0]!r} is not a "
                             f"metric (metrics: {', '.join(sorted(known))})")
    return Spec(path, loops, seed, batch, timeout, duration, metrics, grid, draws, units,
                spike_size, text, json.dumps(raw, sort_keys=True, default=str))


def _check_builds(problem: Problem, grid: list[Axis], path) -> None:
    """Every solver, controller and preset of the grid exists for the problem (refused here,
    not by a worker)."""
    from .. import solvers
    from ..solvers.base import merge_options
    values = {a.column: a.args for a in grid
              if a.column in ("solver", "controller", "preset", "options")}
    for solver, controller, preset, options in itertools.product(
            values.get("solver", (None,)), values.get("controller", (None,)),
            values.get("preset", (None,)), values.get("options", ("{}",))):
        try:
            family = solvers.family_for(problem, solver, controller)
            merge_options(family, problem, preset, json.loads(options))
        except UsageError as exc:
            raise UsageError(f"{_where(path, 'grid')}: {exc}") from None


# ---- expansion ---------------------------------------------------------------------------------

BUILD_KEYS = GRID_KEYS


@dataclass
class Loop:
    """One closed loop of a campaign: its index, its axis values, what the harness needs."""
    loop: int
    axes: dict
    x0: list
    plant: list
    disturbance: list
    noise: list
    seed: int
    events: list  # [first sample, length, kind (0 dropout, 1 spike), value]

    @classmethod
    def of_settings(cls, index: int, settings, noise=None, seed: int = 0,
                    events=()) -> "Loop":
        """The loop of one check.closed_loop.RunSettings (start, plant, disturbance)."""
        nx = settings.x0.size
        return cls(index, {}, settings.x0.tolist(), settings.plant_parameters.tolist(),
                   settings.disturbance.tolist(),
                   [0.0] * nx if noise is None else [float(v) for v in noise], seed,
                   [list(e) for e in events])

    def line(self) -> str:
        """The loop as a line of the harness batch file (harness/main.cpp parse_loop)."""
        words = [str(self.loop), *map(repr, self.x0), *map(repr, self.plant),
                 *map(repr, self.disturbance), *map(repr, self.noise), str(self.seed),
                 str(len(self.events))]
        for first, length, kind, value in self.events:
            words += [str(first), str(length), str(kind), repr(float(value))]
        return " ".join(words)


@dataclass
class Task:
    """A batch of closed loops of one generated controller: the unit of work. It carries what
    draws its loops (the spec, the grid point, the range of loop indices), not the loops: they
    are drawn where the task runs (`loops`), so the driver's work and memory grow with the
    number of tasks, not of loops."""
    key: str
    build: dict
    duration: float
    timeout: float
    point: dict
    first: int
    count: int
    problem: Problem = field(repr=False)
    spec: Spec = field(repr=False)

    @property
    def loops(self) -> list[Loop]:
        return draw_loops(self.problem, self.spec, self.point, self.first, self.count,
                          self.duration)

    def loop(self, index: int) -> Loop:
        """Loop `index` of this task alone."""
        if not self.first <= index < self.first + self.count:
            raise IndexError(index)
        return draw_loops(self.problem, self.spec, self.point, index, 1, self.duration)[0]

    def payload(self) -> dict:
        """What a worker gets: the loops are drawn there (worker.run_task)."""
        return {"key": self.key, "build": self.build, "duration": self.duration,
                "timeout": self.timeout, "point": self.point, "first": self.first,
                "count": self.count, "spec_text": self.spec.text,
                "spec_name": self.spec.path.name}


def draw_loops(problem: Problem, spec: Spec, point: dict, first: int, count: int,
               duration: float) -> list[Loop]:
    """Loops first .. first + count - 1 of a grid point."""
    from ..check.closed_loop import RunSettings
    build = build_of(problem, point)
    pr = problem.replace(N=build["N"])
    base = RunSettings.from_scenario(pr, pr.scenario(build["scenario"]), duration)
    steps = base.steps(pr.sample_time)
    return [_loop(pr, spec, first + s, point, base, steps) for s in range(count)]


def _loop(problem: Problem, spec: Spec, index: int, point: dict, base, steps: int) -> Loop:
    """Loop `index` at a grid point; `base`: the scenario's RunSettings."""
    rng = np.random.default_rng([spec.seed, index])
    values = {a.column: a.draw(rng) for a in spec.draws}
    values.update({k: v for k, v in point.items() if k not in BUILD_KEYS})
    plant = [float(base.plant_parameters[k]) * values.get(f"plant.{p.name}", 1.0)
             for k, p in enumerate(problem.parameter_specs)]
    dist = [float(base.disturbance[k]) if f"disturbance.{d}" not in values else
            float(values[f"disturbance.{d}"]) for k, d in enumerate(problem.disturbance_names)]
    scale = [s if spec.start_units == "scale" else 1.0 for s in problem.state_scales]
    x0 = [float(base.x0[i]) + scale[i] * values.get(f"start.{s}", 0.0)
          for i, s in enumerate(problem.state_names)]
    noise = [float(values.get(f"noise.{s}", 0.0)) for s in problem.state_names]
    events = []
    for kind, key, value in ((0, "dropout", 0.0), (1, "spike", spec.spike_size)):
        p = values.get(key, 0.0)
        if p > 0:
            hits = np.flatnonzero(rng.random(steps + 1) < p)
            events += [[int(k), 1, kind, float(value)] for k in hits if k > 0]
    axes = {**{k: point[k] for k in point if k in BUILD_KEYS}, **values}
    return Loop(index, axes, x0, plant, dist, noise, int(rng.integers(0, 2**63 - 1)), events)


def build_of(problem: Problem, point: dict) -> dict:
    """The generated controller of a grid point (every build key filled in)."""
    return {"scenario": problem.scenario(point.get("scenario")).name,
            "N": int(point.get("N", problem.N)), "preset": point.get("preset"),
            "precision": point.get("precision", "double"), "solver": point.get("solver"),
            "controller": point.get("controller"), "options": point.get("options", "{}")}


def expand(problem: Problem, spec: Spec, identity: str) -> list[Task]:
    """Every task of the campaign, in loop order. `identity`: what else defines a result
    (the problem files and the code), part of every task's key with the parsed spec, the
    controller and the task's loop range."""
    tasks, index = [], 0
    for point in spec.grid_points:
        build = build_of(problem, point)
        duration = spec.duration if spec.duration is not None else \
            problem.scenario(build["scenario"]).duration
        for start in range(0, spec.loops, spec.batch):
            count = min(spec.batch, spec.loops - start)
            body = json.dumps({"identity": identity, "spec": spec.canonical, "build": build,
                               "duration": duration, "point": point, "first": index + start,
                               "count": count}, sort_keys=True)
            key = hashlib.sha256(body.encode()).hexdigest()[:20]
            tasks.append(Task(key, build, duration, spec.timeout, point, index + start, count,
                              problem, spec))
        index += spec.loops
    return tasks
