"""The solver-family interface: what the CLI, build, check and studies ask of a family.

A family is one Python module (a `SolverFamily` subclass, registered in solvers/__init__.py)
plus one template folder. Nothing outside a family's own module tests which family it is:
the callers ask it (`controllers`, `presets`, `evaluations_per_update`, `closed_loop_oracle`,
`reports`, ...).

Options are frozen dataclasses whose fields are declared with `setting(...)`: each states its
default, its constraint and its meaning, is validated by `validate_settings`, and (with
`c=NAME`) reaches the generated C as the named constant <PREFIX>_NAME of the config header.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import MISSING, asdict, field, fields, replace
from pathlib import Path
from typing import Any

from ..derive.constraints import check_hard_equalities
from ..errors import ProblemError, UsageError
from ..paths import template_root


def setting(default, doc: str, *, kind: str = "number", minimum=None, maximum=None,
            open_min: bool = False, open_max: bool = False, choices: tuple = (),
            c: str | None = None):
    """A documented, validated solver setting (a dataclass field).

    kind: "number", "integer", "bool" or "choice"; minimum/maximum: inclusive bounds unless
    open_min/open_max; c: the config-header macro name that carries it into the C."""
    return field(default=default, metadata={
        "doc": doc, "kind": kind, "minimum": minimum, "maximum": maximum,
        "open_min": open_min, "open_max": open_max, "choices": choices, "c": c})


def _describe_range(meta) -> str:
    lo, hi = meta["minimum"], meta["maximum"]
    if lo is not None and hi is not None:
        return (f"in {'(' if meta['open_min'] else '['}{lo:g}, {hi:g}"
                f"{')' if meta['open_max'] else ']'}")
    if lo is not None:
        return f"{'>' if meta['open_min'] else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if meta['open_max'] else '<='} {hi:g}"
    return "finite"


def validate_settings(options) -> None:
    """Check every field of an options dataclass against its declared constraint."""
    for f in fields(options):
        meta = f.metadata
        if "kind" not in meta:
            continue
        v = getattr(options, f.name)
        kind = meta["kind"]
        where = f"solver option {f.name} = {v!r}"
        if kind == "bool":
            if not isinstance(v, bool):
                raise ProblemError(f"{where}: must be True or False")
            continue
        if kind == "choice":
            if v not in meta["choices"]:
                raise ProblemError(f"{where}: choose " + " or ".join(
                    repr(c) for c in meta["choices"]))
            continue
        integer = kind == "integer"
        ok = (isinstance(v, numbers.Integral) and not isinstance(v, bool)) if integer else \
            (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v))
        lo, hi = meta["minimum"], meta["maximum"]
        if ok and lo is not None:
            ok = v > lo if meta["open_min"] else v >= lo
        if ok and hi is not None:
            ok = v < hi if meta["open_max"] else v <= hi
        if not ok:
            raise ProblemError(f"{where}: must be {'an integer' if integer else 'a number'} "
                               + _describe_range(meta))


def settings_doc(options_type) -> list[tuple[str, Any, str]]:
    """(name, default, documentation with its constraint) of every setting."""
    out = []
    for f in fields(options_type):
        if "doc" in f.metadata:
            default = f.default if f.default is not MISSING else None
            meta = f.metadata
            rule = ("one of " + ", ".join(map(str, meta["choices"])) if meta["kind"] == "choice"
                    else "True/False" if meta["kind"] == "bool" else _describe_range(meta))
            out.append((f.name, default, f"{meta['doc']} ({rule})"))
    return out


def c_constants(options) -> list[dict]:
    """The settings that reach the C: name, value, whether integer, documentation."""
    out = []
    for f in fields(options):
        if f.metadata.get("c"):
            v = getattr(options, f.name)
            out.append({"name": f.metadata["c"], "value": v,
                        "integer": f.metadata["kind"] in ("integer", "bool"),
                        "doc": f.metadata["doc"], "option": f.name})
    return out


def merge_options(family: "SolverFamily", problem, preset: str | None, overrides: dict):
    """The preset's options with the problem's solver_options and the overrides applied;
    an unknown preset or option is a message naming it."""
    name = preset or family.default_preset
    if name not in family.presets:
        raise UsageError(f"unknown preset {name!r} for the {family.name} solver; choose one of "
                         + ", ".join(family.presets))
    merged = {**problem.solver_options, **overrides}
    known = {f.name for f in fields(family.presets[name])}
    for key in merged:
        if key not in known:
            raise ProblemError(f"unknown {family.name} solver option {key!r}; known: "
                               + ", ".join(sorted(known)))
    return replace(family.presets[name], **merged), merged


class SolverFamily:
    """Base class of the solver families; each attribute and method is part of the contract.

    Attributes:
      name            the family's name (CLI --solver, metadata.json)
      summary         one line for --help and the docs
      presets         name -> options (a frozen dataclass declared with `setting`)
      default_preset
      controllers     the values of --controller it offers (empty: only its solver)
      variants        name -> (preset, overrides, description), compared by `report variants`
      reports         extra `report` kinds: name -> ("module:function", description, the
                      options of `report` it uses); the function takes (problem, scenarios,
                      horizons, root, command, progress, choice, **options)
      closed_loop_oracle  None if IPOPT on the same OCP in closed loop (--oracle, --backend
                      ipopt) applies to it; else the reason why not
      runtime_reference   True if it supports references supplied at run time
      constraint_kinds    the Constraint.kind values it takes (input boxes at least)
      sample_values   True if it evaluates Problem.sample_value at every update
      status_flags    the status flags (codegen/status.py macros) it returns beyond the
                      common ones
      baseline_preset the preset that cost figures are stated against (the published
                      algorithm as it stands), or None
      split_option    the boolean option that adds the split update (prepare/feedback:
                      harness key `split`) to its default preset's build, or None
    """

    name: str = ""
    summary: str = ""
    presets: dict = {}
    default_preset: str = ""
    controllers: tuple[str, ...] = ()
    variants: dict = {}
    reports: dict[str, tuple[str, str]] = {}
    closed_loop_oracle: str | None = None
    runtime_reference: bool = True
    constraint_kinds: frozenset = frozenset({"input_box"})
    sample_values: bool = False
    status_flags: tuple[str, ...] = ()
    baseline_preset: str | None = None
    split_option: str | None = None

    @property
    def template_dir(self) -> Path:
        """The family's templates (config.h.j2, solver.h.j2, solver.c.j2,
        harness_adapter.hpp.j2), next to templates/common."""
        return template_root() / self.name

    # ---- which problems ------------------------------------------------------------------
    def priority(self, problem) -> int:
        """0: this family cannot solve the problem; otherwise its rank as the default
        (the highest wins)."""
        raise NotImplementedError

    def validate(self, problem) -> None:
        """Family-specific checks of a validated problem (ProblemError naming the item)."""
        for c in problem.constraints:
            if c.kind not in self.constraint_kinds:
                hint = "; declare it soft with a weight" if c.soft is None and \
                    c.kind + "_soft" in self.constraint_kinds else ""
                kind = c.kind.replace("_", " ")
                article = "an" if kind[0] in "aeiou" else "a"
                raise ProblemError(f"constraint {c.name!r}: {article} {kind} "
                                   f"constraint, which the {self.name} solver does not take"
                                   + hint)
        if any(c.is_hard_equality for c in problem.general_constraints):
            check_hard_equalities(problem)  # the families left take them (rows per stage)
        if problem.reference_mode == "runtime" and not self.runtime_reference:
            raise UsageError(f"the {self.name} solver supports compiled references only")
        if problem.held_values and not self.sample_values:
            raise ProblemError(f"sample value {problem.held_values[0][1]!r}: the {self.name} "
                               "solver does not evaluate sample values")

    # ---- options -------------------------------------------------------------------------
    def options_for(self, problem, preset: str | None = None, single_precision: bool = False,
                    **overrides):
        """Validated options of a preset, with the problem's and the caller's overrides."""
        raise NotImplementedError

    def controller_of(self, options) -> str | None:
        """The controller (a value of `controllers`) these options run, if the family has
        several."""
        return None

    def identity(self, preset: str, options) -> dict:
        """What identifies a build in reports: solver, preset, controller."""
        out = {"solver": self.name, "preset": preset}
        ctl = self.controller_of(options)
        if ctl is not None:
            out["controller"] = ctl
        return out

    def describe(self, options) -> str:
        """One line about the work of an update (build prints it)."""
        evals = self.evaluations_per_update(options)
        return f"{evals} model evaluations per update" if evals else "fixed iterations"

    def evaluations_per_update(self, options) -> int | None:
        """The fixed number of evaluations of the floor function per update (None if none
        dominates)."""
        return None

    def floor_function(self, problem, options) -> tuple[str, int] | None:
        """(C name of the model function an update is made of, its evaluations per update),
        or None: the bench's floor."""
        return None

    def tune_candidates(self, problem) -> list[tuple[str, dict]]:
        """The settings `tune` chooses from: (preset, option overrides) pairs."""
        return [(preset, {}) for preset in self.presets]

    def calls_per_update(self, problem, options) -> dict[str, int]:
        """{C name of a generated model function: calls per update} (the operation estimate
        of `tune` without valgrind); empty if the family does not say."""
        return {}

    def solution_size(self, problem, options) -> int:
        """Entries of the solver state compared step by step in the replay (U first)."""
        raise NotImplementedError

    def oracle_settings(self, options) -> dict:
        """What defines the OCP this solver approximates beyond the problem (for the oracle)."""
        return {}

    def run_checks(self, problem, options, ocp, scenario, run) -> dict:
        """Properties of a closed-loop run that only this solver defines (verify adds them to
        its report); empty if none."""
        return {}

    # ---- the Python reference and the generated files -------------------------------------
    def controller(self, problem, options, ocp, scenario):
        """The Python reference controller (init/update/..., same operations as the C)."""
        raise NotImplementedError

    def model_functions(self, problem, options, ocp, scenario) -> list:
        """The CasADi functions generated into the folder's model sources."""
        raise NotImplementedError

    def model_files(self, problem, options, ocp, scenario) -> list[tuple[str, list, str | None]]:
        """The model sources: (file suffix, its CasADi functions, the preprocessor condition
        under which it is compiled, None: always), the first "model" (<prefix>_model.c, whose
        header declares them all). By default that one file with every model function."""
        return [("model", self.model_functions(problem, options, ocp, scenario), None)]

    def context(self, problem, options, ocp, scenario, preset: str) -> dict:
        """The template context of the solver files (beyond what emit adds)."""
        raise NotImplementedError

    def harness_context(self, problem, options, ocp, scenario) -> dict:
        """The context of harness_adapter.hpp.j2."""
        return self.context(problem, options, ocp, scenario, "")

    def metadata_settings(self, problem, options, scenario, preset: str,
                          single_precision: bool) -> dict:
        """The settings recorded in metadata.json (and hashed); settings_from: the settings
        file (or "problem file") whose choices this build's options are."""
        from .settings import settings_of
        chosen = settings_of(problem)
        used = chosen is not None and chosen.solver == self.name and \
            chosen.preset == preset and all(getattr(options, k, None) == v
                                            for k, v in chosen.options.items())
        return {"preset": preset, "options": asdict(options), "N": problem.N,
                "step": problem.prediction_step, "discretization": problem.discretization,
                "reference_mode": problem.reference_mode,
                "scenario": scenario.name if problem.reference_mode == "compiled" else None,
                "single_precision": single_precision,
                "settings_from": str(chosen.source) if used else None}
