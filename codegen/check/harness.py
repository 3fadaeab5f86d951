"""Build and run the C closed-loop harness (harness/) against a generated solver folder."""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import emit
from ..build import Generated, cmake_build
from ..errors import BuildError
from ..paths import exclusive, harness_root
from .closed_loop import RunSettings, Trajectory

# Bit-for-bit agreement with the Python reference needs the same operations: no FMA
# contraction (GCC contracts by default in GNU mode), no fast-math.
REPRODUCIBLE_FLAGS = "-O2 -ffp-contract=off"
EIGEN_MISSING = ("building the GMRES check: Eigen 3 not found; install the test extra (pip "
                 "install 'nmpc-codegen[test]', which brings cmeel-eigen) or libeigen3-dev")


def eigen_prefix() -> str | None:
    """CMake prefix of the Eigen headers installed by the cmeel-eigen wheel, if any."""
    spec = importlib.util.find_spec("cmeel")
    if spec is None or not spec.origin:
        return None
    prefix = Path(spec.origin).resolve().parent.parent / "cmeel.prefix"
    return str(prefix) if (prefix / "share" / "eigen3").is_dir() else None


@dataclass
class Harness:
    executable: Path
    generated: Generated
    runner: tuple[str, ...] = ()  # an emulator prefix, e.g. qemu-arm -L <sysroot>

    def command(self, *args) -> list[str]:
        return [*self.runner, str(self.executable), *map(str, args)]

    def info(self) -> dict:
        out = subprocess.run(self.command("--info"), capture_output=True, text=True,
                             check=True).stdout
        return {k: int(v) for k, v in (line.split() for line in out.splitlines())}

    @staticmethod
    def _write_config(config: dict, path: Path) -> None:
        lines = []
        for key, value in config.items():
            if isinstance(value, (list, tuple, np.ndarray)):
                value = " ".join(emit.c_double(v) for v in np.ravel(value))
            lines.append(f"{key} {value}")
        path.write_text("\n".join(lines) + "\n")

    def _run(self, config: dict, work: Path) -> None:
        cfg = work / "run.cfg"
        self._write_config(config, cfg)
        proc = subprocess.run(self.command(cfg), capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"harness run failed: {proc.stderr.strip() or proc.returncode}")

    def _settings(self, settings: RunSettings, params, weights) -> dict:
        pr = self.generated.problem
        cfg = {"dt": emit.c_double(pr.sample_time), "steps": settings.steps(pr.sample_time),
               "substeps": settings.substeps, "x0": settings.x0,
               "plant_params": settings.plant_parameters, "disturbance": settings.disturbance}
        if pr.ndist == 0:
            cfg["disturbance"] = []
        if settings.reinit_at:
            cfg["reinit_at"] = " ".join(str(int(k)) for k in settings.reinit_at)
        if params is not None:
            cfg["params"] = params
        if weights is not None:
            cfg["weights"] = weights
        return cfg

    def closed_loop(self, settings: RunSettings, work: Path, params=None, weights=None,
                    record_solution: bool = False, split: bool = False) -> Trajectory:
        """The C closed loop; with record_solution, also the input sequence U of every sample
        (Trajectory.solution holds U, then zeros in place of Udot); with split, through the
        split update (prepare, then feedback: as closed_loop.SplitUpdate drives the reference)."""
        pr = self.generated.problem
        out = work / "closed_loop.csv"
        extra = {}
        if settings.measurement_offsets is not None:
            path = work / "offsets.txt"
            np.savetxt(path, settings.measurement_offsets, fmt="%.17g")
            extra["offsets"] = path
        self._run({"mode": "closed_loop", **self._settings(settings, params, weights),
                   "solution": int(record_solution), "split": int(split), "output": out,
                   **extra}, work)
        return self.parse_closed_loop(pr, out, record_solution)

    @staticmethod
    def parse_closed_loop(pr, out: Path, record_solution: bool = False) -> Trajectory:
        """The closed-loop CSV of the harness (main.cpp TrajectoryWriter) as a Trajectory."""
        data = np.loadtxt(out, delimiter=",", skiprows=1, ndmin=2)
        nx, nu, nr = pr.nx, pr.nu, pr.nref
        k = 1 + nx + nu + nr
        solution = None
        if record_solution:
            U = data[:, k + 2:]
            solution = np.hstack([U, np.zeros_like(U)])
        return Trajectory(t=data[:, 0], x=data[:, 1:1 + nx], u=data[:, 1 + nx:1 + nx + nu],
                          ref=data[:, 1 + nx + nu:k], status=data[:, k].astype(np.int64),
                          residual=data[:, k + 1], meta={"csv": str(out)}, solution=solution)

    def fuzz(self, seed: int, ops: int, work: Path) -> dict:
        """The seeded random driver (fuzz_driver.hpp): counts; raises on a violation."""
        cfg = work / f"fuzz-{seed}.cfg"
        self._write_config({"mode": "fuzz", "seed": seed, "ops": ops}, cfg)
        proc = subprocess.run(self.command(cfg), capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"fuzz driver (seed {seed}) failed: {proc.stdout.strip()} "
                             f"{proc.stderr.strip()[-2000:]}")
        words = proc.stdout.split()
        counts = {words[i]: int(words[i + 1]) for i in range(0, 8, 2)}
        counts["status_bits"] = [int(w) for w in words[9:]]
        return counts

    def gmres_check(self, settings: RunSettings, work: Path) -> np.ndarray:
        """Rows k, relative error of the full GMRES against Eigen, the GMRES estimate and the
        true residual at the solver's Krylov dimension, ||b||, cond (main.cpp gmres_check)."""
        build = self.executable.parent
        exe = build / "nmpc_gmres_check"
        with exclusive(build.parent):
            if not exe.exists():
                try:
                    cmake_build(harness_root(), build, {}, "building the GMRES check",
                                target="nmpc_gmres_check")
                except BuildError:
                    if "Eigen3_DIR-NOTFOUND" in (build / "CMakeCache.txt").read_text():
                        raise BuildError(EIGEN_MISSING) from None
                    raise
        out = work / "gmres_check.txt"
        replace(self, executable=exe)._run(
            {"mode": "gmres_check", **self._settings(settings, None, None), "output": out}, work)
        return np.loadtxt(out, ndmin=2)

    def timing(self, settings: RunSettings, work: Path, repeat: int = 3,
               split: bool = False) -> np.ndarray:
        """Wall time (ns) of every update over `repeat` closed loops; with split, of every
        feedback of the split update (the latency from measurement to input)."""
        out = work / "timing.txt"
        self._run({"mode": "timing", **self._settings(settings, None, None), "repeat": repeat,
                   "split": int(split), "output": out}, work)
        return np.loadtxt(out, ndmin=1)

    def replay(self, settings: RunSettings, trace: np.ndarray, work: Path, params=None,
               weights=None) -> np.ndarray:
        """Replay a Python trace (rows t, x, solver state); rows k, status, residual, state."""
        path = work / "trace.txt"
        nx = self.generated.problem.nx
        with open(path, "w") as f:
            f.write(f"{trace.shape[0]} {trace.shape[1] - 1 - nx} {nx}\n")
            for row in trace:
                f.write(" ".join(repr(float(v)) for v in row) + "\n")
        out = work / "replay.csv"
        self._run({"mode": "replay", **self._settings(settings, params, weights),
                   "trace": path, "output": out}, work)
        return np.loadtxt(out, delimiter=",", ndmin=2)


ARMHF = {"CMAKE_SYSTEM_NAME": "Linux", "CMAKE_SYSTEM_PROCESSOR": "arm",
         "CMAKE_C_COMPILER": "arm-linux-gnueabihf-gcc",
         "CMAKE_CXX_COMPILER": "arm-linux-gnueabihf-g++",
         "CMAKE_FIND_ROOT_PATH_MODE_PACKAGE": "BOTH"}
ARMHF_SYSROOT = "/usr/arm-linux-gnueabihf"


def armhf_available() -> str | None:
    """None if the armhf cross compilers and qemu-arm are installed, else what is missing."""
    import shutil
    for tool in ("arm-linux-gnueabihf-gcc", "arm-linux-gnueabihf-g++", "qemu-arm"):
        if not shutil.which(tool):
            return (f"{tool} not found (apt install gcc-arm-linux-gnueabihf "
                    "g++-arm-linux-gnueabihf qemu-user)")
    return None


def build_arm_harness(generated: Generated, build_root: Path,
                      c_flags: str = REPRODUCIBLE_FLAGS) -> Harness:
    """The harness for 32-bit ARM Linux (hard float), run under qemu-user."""
    why = armhf_available()
    if why:
        raise BuildError(why)
    h = build_harness(generated, build_root, c_flags=c_flags, toolchain=ARMHF)
    return Harness(h.executable, generated, ("qemu-arm", "-L", ARMHF_SYSROOT))


def build_harness(generated: Generated, build_root: Path, c_flags: str = REPRODUCIBLE_FLAGS,
                  c_compiler: str | None = None, cxx_compiler: str | None = None,
                  ld_flags: str = "", toolchain: dict | None = None) -> Harness:
    """Compile harness/ against the generated folder; reused when nothing changed.
    `toolchain`: extra CMake definitions (a cross compiler, its sysroot)."""
    pr = generated.problem
    reference = None
    if pr.planner is not None and generated.scenario.name in pr.planner.corridors:
        from ..planning.harness import reference_files
        reference = reference_files(pr, generated.scenario.name)
    support = emit.harness_support(generated.family, pr, generated.options, generated.ocp,
                                   generated.scenario, reference)
    digest = hashlib.sha256()
    sources = {p.name: p.read_text() for p in sorted(harness_root().iterdir()) if p.is_file()}
    folder = {p.name: p.read_text() for p in sorted(generated.path.iterdir()) if p.is_file()}
    for folder_files in (support, folder, sources):
        for name, text in sorted(folder_files.items()):
            digest.update(name.encode() + b"\0" + text.encode() + b"\0")
    digest.update(f"{c_flags}|{c_compiler}|{cxx_compiler}|{ld_flags}|{toolchain}".encode())
    key = digest.hexdigest()[:16]
    root = Path(build_root) / f"harness-{pr.name}-{key}"
    exe = root / "build" / "nmpc_harness"
    with exclusive(root):
        if not exe.exists():
            _compile_harness(generated, root, c_flags, c_compiler, cxx_compiler, ld_flags,
                             toolchain, support)
    return Harness(exe, generated)


def _compile_harness(generated, root, c_flags, c_compiler, cxx_compiler, ld_flags, toolchain,
                     support) -> None:
    pr = generated.problem
    emit.write_folder(root / "support", support, force=True)  # our cache folder
    defs = {"NMPC_GENERATED_DIR": str(generated.path.resolve()),
            "NMPC_SUPPORT_DIR": str((root / "support").resolve()),
            "NMPC_TARGET": pr.name, f"{pr.name.upper()}_WERROR": "ON",
            "CMAKE_C_FLAGS": c_flags, "CMAKE_CXX_FLAGS": c_flags}
    if generated.single_precision:
        defs[f"{pr.name.upper()}_SINGLE_PRECISION"] = "ON"
    prefix = eigen_prefix()
    if prefix:
        defs["CMAKE_PREFIX_PATH"] = prefix
    if c_compiler:
        defs["CMAKE_C_COMPILER"] = c_compiler
    if cxx_compiler:
        defs["CMAKE_CXX_COMPILER"] = cxx_compiler
    if ld_flags:
        defs["CMAKE_EXE_LINKER_FLAGS"] = ld_flags
    defs.update(toolchain or {})
    cmake_build(harness_root(), root / "build", defs, "building the harness")


def build_fuzzer(generated: Generated, build_root: Path) -> Path:
    """The libFuzzer target harness/fuzz.cpp against the generated folder (clang,
    -fsanitize=fuzzer,address,undefined)."""
    import shutil
    for tool in ("clang", "clang++"):
        if not shutil.which(tool):
            raise BuildError(f"{tool} not found: the fuzzer needs clang with libFuzzer")
    h = build_harness(generated, build_root, c_flags=REPRODUCIBLE_FLAGS + " -g",
                      c_compiler="clang", cxx_compiler="clang++",
                      toolchain={"NMPC_FUZZ": "ON"})
    exe = h.executable.parent / "nmpc_fuzz"
    if not exe.exists():
        cmake_build(harness_root(), h.executable.parent, {}, "building the fuzzer",
                    target="nmpc_fuzz")
    return exe
