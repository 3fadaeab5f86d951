"""Stage 5: a problem to a generated solver folder (validate, pick the family and its options,
derive, emit), and compiling C with CMake."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path

from . import emit, solvers
from .derive import OcpFunctions
from .errors import BuildError, ProblemError, UsageError
from .paths import exclusive
from .problem import Problem, Scenario
from .problem.validation import check_precision, validate
from .solvers.base import SolverFamily, c_constants
from .solvers.settings import settings_of


@dataclass
class Generated:
    """A generated solver folder and everything that defined it."""

    path: Path
    problem: Problem
    family: SolverFamily
    preset: str
    options: object
    scenario: Scenario
    ocp: OcpFunctions
    single_precision: bool = False

    @property
    def solver_name(self) -> str:
        return self.family.name

    @property
    def settings(self) -> dict:
        """What identifies this build in a report: solver, preset and, for families with a
        choice of controllers, the controller."""
        return self.family.identity(self.preset, self.options)

    def controller(self, scenario: Scenario | None = None):
        """The Python reference of this solver (compiled reference: this folder's scenario)."""
        return self.family.controller(self.problem, self.options, self.ocp,
                                      scenario or self.scenario)


def prepare(problem: Problem, solver: str | None = None, preset: str | None = None,
            scenario: str | None = None, single_precision: bool = False,
            controller: str | None = None, **overrides):
    """Validate the problem, pick its family, validate the options:
    (family, preset, options, scenario)."""
    validate(problem)
    chosen = settings_of(problem)
    if chosen is not None and solver is None and controller is None:
        solver = chosen.solver
    family = solvers.family_for(problem, solver, controller)
    family.validate(problem)
    if controller is not None:
        overrides["controller"] = controller
    if chosen is not None and chosen.applies_to(family.name, preset):
        preset = chosen.preset
        overrides = {**chosen.options, **overrides}
    preset = preset or family.default_preset
    options = family.options_for(problem, preset, single_precision, **overrides)
    check_precision(problem, {f"solver option {c['option']}": float(c["value"])
                              for c in c_constants(options)}, single_precision)
    return family, preset, options, problem.scenario(scenario)


def generate(problem: Problem, out: str | Path, solver: str | None = None,
             preset: str | None = None, scenario: str | None = None,
             single_precision: bool = False, force: bool = False,
             controller: str | None = None, **overrides) -> Generated:
    """Emit the solver folder for `problem` into `out`. With a compiled reference the folder
    tracks `scenario` (default: the problem's first). `force`: write into a folder that this
    tool did not generate."""
    family, preset, options, sc = prepare(problem, solver, preset, scenario, single_precision,
                                          controller, **overrides)
    emit.check_output_folder(Path(out), force)
    ocp = OcpFunctions(problem)
    files = emit.solver_folder(family, problem, options, ocp, sc, preset, single_precision)
    emit.write_folder(Path(out), files, force)
    return Generated(Path(out), problem, family, preset, options, sc, ocp, single_precision)


def cmake_available() -> bool:
    return shutil.which("cmake") is not None


def run_tool(cmd: list[str], what: str, cwd: Path | None = None) -> str:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    except FileNotFoundError:
        raise BuildError(f"{what}: {cmd[0]} not found (install CMake and a C compiler)") from None
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
        raise BuildError(f"{what} failed:\n{tail}")
    return proc.stdout


def cmake_build(source: Path, build: Path, definitions: dict[str, str], what: str,
                target: str | None = None) -> None:
    """Configure and build a CMake project (Ninja when available)."""
    build.mkdir(parents=True, exist_ok=True)
    cmd = ["cmake", "-S", str(source), "-B", str(build)]
    if shutil.which("ninja") and not (build / "CMakeCache.txt").exists():
        cmd += ["-G", "Ninja"]
    cmd += [f"-D{k}={v}" for k, v in sorted(definitions.items())]
    run_tool(cmd, f"{what}: cmake configure")
    cmd = ["cmake", "--build", str(build)]
    if target:
        cmd += ["--target", target]
    run_tool(cmd, f"{what}: build")


def folder_prefix(generated: Path) -> str:
    from .emit.folder import is_generated_folder
    if not is_generated_folder(generated):
        raise UsageError(f"{generated}: not a folder generated by nmpc-codegen (no "
                         "metadata.json of ours)")
    return json.loads((Path(generated) / "metadata.json").read_text())["problem"]


def workspace_bytes(generated: Path, build: Path, c_compiler: str | None = None,
                    single_precision: bool | None = None) -> int:
    """sizeof(<prefix>_workspace), by compiling and running a probe against the folder (in
    the folder's precision, or the one given)."""
    prefix = folder_prefix(generated)
    precision = [] if single_precision is None else \
        [f"-D{prefix.upper()}_{'SINGLE' if single_precision else 'DOUBLE'}_PRECISION"]
    suffix = "" if single_precision is None else f"_{int(single_precision)}"
    probe = Path(build) / f"sizeof_probe{suffix}.c"
    probe.write_text(f'#include <stdio.h>\n#include "{prefix}.h"\n'
                     f'int main(void) {{ printf("%lu\\n", (unsigned long)sizeof({prefix}_workspace));'
                     " return 0; }\n")
    exe = probe.with_suffix("")
    cc = c_compiler or shutil.which("cc") or "gcc"
    run_tool([cc, "-std=c99", *precision, "-I", str(generated), str(probe), "-o", str(exe)],
             "workspace size probe")
    return int(run_tool([str(exe)], "workspace size probe").strip())


def compile_library(generated: Path, build: Path, c_compiler: str | None = None,
                    werror: bool = True, c_flags: str = "-O2") -> Path:
    """Build the generated folder on its own (as a firmware tree would); the .a path."""
    generated = Path(generated)
    prefix = folder_prefix(generated)
    defs = {f"{prefix.upper()}_WERROR": "ON" if werror else "OFF", "CMAKE_C_FLAGS": c_flags}
    if c_compiler:
        defs["CMAKE_C_COMPILER"] = c_compiler
    cmake_build(generated, Path(build), defs, f"compiling {generated}")
    lib = next(Path(build).glob(f"lib{prefix}.a"), None)
    if lib is None:
        raise BuildError(f"compiling {generated}: lib{prefix}.a not produced")
    return lib


def shared_library(folder: Path, single_precision: bool, root: Path) -> Path:
    """Build (once per problem hash, source digest and precision) the folder's shared
    library with its own CMake project, under a path of its own: a process loads one library
    per path, so a regenerated folder is never served by the library of an earlier one."""
    folder = Path(folder).resolve()
    folder_prefix(folder)  # refuses a folder this tool did not write
    meta = json.loads((folder / "metadata.json").read_text())
    prefix = meta["problem"]
    digest = hashlib.sha256()
    for name in sorted(meta["files"]):  # a hand-edited folder gets its own build
        digest.update(name.encode() + b"\0" + (folder / name).read_bytes())
    tag = (f"{prefix}-{meta['problem_hash']}-{digest.hexdigest()[:12]}-"
           f"{'f32' if single_precision else 'f64'}")
    build = Path(root) / "binding" / tag
    lib = build / f"lib{prefix}.so"
    with exclusive(build):
        if not lib.exists():
            P = prefix.upper()
            cmake_build(folder, build / "cmake", {
                f"{P}_SHARED": "ON", f"{P}_SINGLE_PRECISION": "ON" if single_precision else "OFF",
                f"{P}_WERROR": "ON", "CMAKE_BUILD_TYPE": "",
                "CMAKE_C_FLAGS": "-O2 -ffp-contract=off"}, f"building {folder} for Python")
            built = build / "cmake" / f"lib{prefix}.so"
            if not built.exists():
                raise UsageError(f"building {folder} for Python: lib{prefix}.so not produced")
            os.replace(built, lib)
    return lib


def generate_lexicographic(decl, out: str | Path, force: bool = False):
    """A lexicographic controller's folder (codegen/solvers/lexicographic.py): both solver
    folders (the weighted one with `second_iterations` Newton steps), the objectives (CasADi),
    the driver (templates/lexicographic) and a CMakeLists that builds them as one library."""
    from . import __version__
    from .emit.casadi_c import casadi_sources, casadi_work_sizes
    from .emit.folder import check_output_folder, metadata, problem_hash, write_folder
    from .emit.render import environment, render
    from .paths import template_root
    from .solvers.lexicographic import LexicographicFolder, objectives_function
    primary, weighted, secondary = decl.primary, decl.weighted, decl.secondary
    settings, name = decl.settings, decl.name
    out = Path(out)
    check_output_folder(out, force)
    first = generate(primary, out / primary.name, force=force,
                     **({"gn_iterations": settings.first_iterations}
                        if settings.first_iterations else {}))
    second = generate(weighted, out / weighted.name, force=force,
                      gn_iterations=settings.second_iterations)
    for g in (first, second):
        if getattr(g.options, "step", None) != "gauss_newton":
            raise ProblemError(f"lexicographic MPC: {g.problem.name} builds a "
                               f"{g.solver_name} solver without the gauss_newton step (its "
                               "updates must take a plan set between them)")
    pd = first.options.formulation == "primal_dual"
    if (second.options.formulation == "primal_dual") != pd:
        raise ProblemError(f"lexicographic MPC: {primary.name} and {weighted.name} build "
                           "different input-bound formulations")
    fn = objectives_function(primary, secondary, name)
    files = casadi_sources([fn], name, f"{name}_objectives")
    ctx = {"p": name, "P": name.upper(), "a": primary.name, "A": primary.name.upper(),
           "b": weighted.name, "B": weighted.name.upper(), "pd": pd, "version": __version__,
           "casadi": casadi_work_sizes([fn], files), "single_precision": False,
           **{k: v for k, v in asdict(settings).items()
              if k not in ("first_iterations", "second_iterations")}}
    digest = problem_hash({"objectives": files, "context": {k: str(v) for k, v in ctx.items()},
                           "first": _lexicographic_hash(out / primary.name),
                           "second": _lexicographic_hash(out / weighted.name)})
    ctx["problem_hash"] = digest
    env = environment(template_root() / "lexicographic")
    files[f"{name}_config.h"] = render(env, "config.h.j2", ctx)
    files[f"{name}.h"] = render(env, "lexicographic.h.j2", ctx)
    files[f"{name}.c"] = render(env, "lexicographic.c.j2", ctx)
    files["CMakeLists.txt"] = render(env, "CMakeLists.txt.j2", ctx)
    files["metadata.json"] = metadata(
        "lexicographic", name, digest, {**asdict(settings), "first": primary.name,
                                        "second": weighted.name}, list(files),
        {"states": list(primary.state_names), "inputs": list(primary.input_names),
         "N": int(primary.N), "sample_time": float(primary.sample_time)})
    write_folder(out, files, force=True)  # checked above, before the solver folders went in
    return LexicographicFolder(out, name, first, second, fn, secondary, settings)


def _lexicographic_hash(folder: Path) -> str:
    return json.loads((folder / "metadata.json").read_text())["problem_hash"]
