"""Generate a solver folder from a problem, and compile C with CMake."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from . import emit, solvers
from .dsl import Problem, Scenario
from .errors import BuildError, UsageError
from .symbolic import OcpFunctions


@dataclass
class Generated:
    """A generated solver folder and everything that defined it."""

    path: Path
    problem: Problem
    solver_name: str
    preset: str
    options: object
    scenario: Scenario
    ocp: OcpFunctions
    single_precision: bool = False

    @property
    def solver(self):
        return solvers.get(self.solver_name)

    @property
    def settings(self) -> dict:
        """What identifies this build in a report: solver, preset and, for the distributed
        solvers, the controller."""
        extra = {"controller": self.options.controller} if self.solver_name == "dmpc" else {}
        return {"solver": self.solver_name, "preset": self.preset, **extra}

    def controller(self, scenario: Scenario | None = None):
        """The Python reference of this solver (compiled reference: this folder's scenario)."""
        return self.solver.controller(self.problem, self.options, self.ocp,
                                      scenario or self.scenario)


def prepare(problem: Problem, solver: str | None = None, preset: str | None = None,
            scenario: str | None = None, single_precision: bool = False, **overrides):
    """Validate the problem and the solver options; (module, preset, options, scenario)."""
    problem.validate()
    module = solvers.get(solver or solvers.default_for(problem))
    preset = preset or module.DEFAULT_PRESET
    options = module.options_for(problem, preset, single_precision, **overrides)
    return module, preset, options, problem.scenario(scenario)


def generate(problem: Problem, out: str | Path, solver: str | None = None,
             preset: str | None = None, scenario: str | None = None,
             single_precision: bool = False, **overrides) -> Generated:
    """Emit the solver folder for `problem` into `out`. With a compiled reference the folder
    tracks `scenario` (default: the problem's first)."""
    solver = solver or solvers.default_for(problem)
    module, preset, options, sc = prepare(problem, solver, preset, scenario, single_precision,
                                          **overrides)
    ocp = OcpFunctions(problem)
    files = module.generated_files(problem, options, ocp, sc, preset, single_precision)
    emit.write_folder(Path(out), files)
    return Generated(Path(out), problem, solver, preset, options, sc, ocp, single_precision)


def cmake_available() -> bool:
    return shutil.which("cmake") is not None


def _run(cmd: list[str], what: str, cwd: Path | None = None) -> str:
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
    _run(cmd, f"{what}: cmake configure")
    cmd = ["cmake", "--build", str(build)]
    if target:
        cmd += ["--target", target]
    _run(cmd, f"{what}: build")


def workspace_bytes(generated: Path, library: Path, prefix: str, build: Path,
                    c_compiler: str | None = None) -> int:
    """sizeof(<prefix>_workspace), by compiling and running a probe against the folder."""
    probe = Path(build) / "sizeof_probe.c"
    probe.write_text(f'#include <stdio.h>\n#include "{prefix}.h"\n'
                     f'int main(void) {{ printf("%lu\\n", (unsigned long)sizeof({prefix}_workspace));'
                     " return 0; }\n")
    exe = Path(build) / "sizeof_probe"
    cc = c_compiler or shutil.which("cc") or "gcc"
    _run([cc, "-std=c99", "-I", str(generated), str(probe), "-o", str(exe)],
         "workspace size probe")
    return int(_run([str(exe)], "workspace size probe").strip())


def compile_library(generated: Path, build: Path, c_compiler: str | None = None,
                    werror: bool = True, c_flags: str = "-O2") -> Path:
    """Build the generated folder on its own (as a firmware tree would); the .a path."""
    generated = Path(generated)
    meta = generated / "metadata.json"
    if not meta.exists():
        raise UsageError(f"{generated}: not a generated solver folder (no metadata.json)")
    import json
    prefix = json.loads(meta.read_text())["problem"]
    defs = {f"{prefix.upper()}_WERROR": "ON" if werror else "OFF", "CMAKE_C_FLAGS": c_flags}
    if c_compiler:
        defs["CMAKE_C_COMPILER"] = c_compiler
    cmake_build(generated, Path(build), defs, f"compiling {generated}")
    lib = next(Path(build).glob(f"lib{prefix}.a"), None)
    if lib is None:
        raise BuildError(f"compiling {generated}: lib{prefix}.a not produced")
    return lib
