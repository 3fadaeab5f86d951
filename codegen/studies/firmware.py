"""Firmware measurements of a generated folder: ARM Cortex-M builds (code and data sizes, the
workspace size, a link check for heap and stdio), and per-update instruction counts for the
constant-time argument."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..errors import BuildError

TARGETS = {  # name: gcc flags (hard float)
    "cortex-m4f": "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard",
    "cortex-m7": "-mcpu=cortex-m7 -mthumb -mfpu=fpv5-d16 -mfloat-abi=hard",
}
# Never referenced by the solver's objects; never in a linked image either, except exit (the C
# start-up code calls it after main).
FORBIDDEN = ("malloc", "free", "calloc", "realloc", "_sbrk", "_malloc_r", "_free_r", "printf",
             "puts", "exit", "abort")
FORBIDDEN_IN_IMAGE = ("malloc", "free", "calloc", "realloc", "_sbrk", "_malloc_r", "_free_r",
                      "printf", "puts")
ARM_GCC = "arm-none-eabi-gcc"

MAIN = """#include "{p}.h"
static {p}_workspace ws;
volatile {p}_real sink;
int main(void)
{{
    {p}_real x[{P}_NX] = {{0}}, u[{P}_NU];
    int k;
    {p}_setup(&ws);
    (void){p}_init(&ws, ({p}_real)0, x, u);
    for (k = 1; k < 10; ++k) {{
        (void){p}_update(&ws, ({p}_real)k, x, u);
        sink = u[0];
    }}
    return 0;
}}
"""


def arm_available() -> str | None:
    """None if arm-none-eabi-gcc (with newlib) is installed, else what is missing."""
    for tool in (ARM_GCC, "arm-none-eabi-size", "arm-none-eabi-nm"):
        if not shutil.which(tool):
            return f"{tool} not found (apt install gcc-arm-none-eabi libnewlib-arm-none-eabi)"
    return None


def _run(cmd, what):
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{what} failed:\n{proc.stderr.strip()[-1500:]}")
    return proc.stdout


def arm_size(folder: Path, prefix: str, target: str, opt: str, single: bool,
             work: Path, parts: tuple = ()) -> dict:
    """Sections of the solver library's objects (sum over its .c files), sizeof(workspace),
    and the symbols a linked firmware image would pull in from the heap or stdio. `parts`:
    (folder, prefix) of generated folders the folder is built over (a lexicographic folder's
    two solvers), compiled and counted with it."""
    why = arm_available()
    if why:
        raise BuildError(why)
    work.mkdir(parents=True, exist_ok=True)
    precision = "SINGLE" if single else "DOUBLE"
    flags = TARGETS[target].split() + [opt, "-std=c99", "-Wall", "-Wextra", "-Wpedantic",
                                       "-Werror", "-ffunction-sections", "-fdata-sections"]
    for f, p in ((folder, prefix),) + tuple(parts):
        flags += ["-I", str(f), f"-D{p.upper()}_{precision}_PRECISION"]
    objects, sections = [], {".text": 0, ".rodata": 0, ".data": 0, ".bss": 0}
    undefined = set()
    own = {p for _, p in parts} | {prefix}
    for c in sorted(c for f in [folder] + [f for f, _ in parts] for c in Path(f).glob("*.c")):
        obj = work / (c.stem + ".o")
        _run([ARM_GCC, *flags, "-c", str(c), "-o", str(obj)], f"{ARM_GCC} {c.name}")
        objects.append(obj)
        undefined |= {line.split()[-1] for line in
                      _run(["arm-none-eabi-nm", "-u", str(obj)], "nm").splitlines() if line}
        for line in _run(["arm-none-eabi-size", "-A", str(obj)], "size").splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[1].isdigit():
                for name in sections:
                    if parts[0] == name or parts[0].startswith(name + "."):
                        sections[name] += int(parts[1])
    probe = work / "sizeof_probe.c"
    probe.write_text(f'#include "{prefix}.h"\n'
                     f"char {prefix}_sizeof_probe[sizeof({prefix}_workspace)];\n")
    _run([ARM_GCC, *flags, "-c", str(probe), "-o", str(work / "probe.o")], "workspace probe")
    m = re.search(rf"^([0-9a-f]+) ([0-9a-f]+) \w {prefix}_sizeof_probe$",
                  _run(["arm-none-eabi-nm", "-S", str(work / "probe.o")], "nm"), re.M)
    workspace = int(m.group(2), 16) if m else -1
    main = work / "fw_main.c"
    main.write_text(MAIN.format(p=prefix, P=prefix.upper()))
    elf = work / "fw.elf"
    _run([ARM_GCC, *flags, str(main), *map(str, objects), "-Wl,--gc-sections",
          "--specs=nano.specs", "--specs=nosys.specs", "-lm", "-o", str(elf)], "firmware link")
    symbols = {line.split()[-1] for line in
               _run(["arm-none-eabi-nm", str(elf)], "nm").splitlines() if line.strip()}
    image = _run(["arm-none-eabi-size", str(elf)], "size").splitlines()[1].split()
    return {"target": target, "opt": opt, "precision": "float" if single else "double",
            **{k.lstrip("."): v for k, v in sections.items()}, "workspace_bytes": workspace,
            "firmware_text": int(image[0]),
            "forbidden_symbols": sorted((undefined & set(FORBIDDEN))
                                        | (symbols & set(FORBIDDEN_IN_IMAGE))),
            "libm_calls": sorted(u for u in undefined
                                 if not any(u.startswith(p) for p in own))}


def per_update_instructions(harness, settings, work: Path):
    """Instructions of every single update over a closed loop (callgrind, one dump per
    call of <prefix>_update), and the part of each spent in libm: the distributions behind
    the constant-time claim (libm's sin/cos cost depends on the argument)."""
    if not shutil.which("valgrind"):
        raise BuildError("valgrind not found (apt install valgrind)")
    prefix = harness.generated.problem.name
    work.mkdir(parents=True, exist_ok=True)
    for old in work.glob("cg.out*"):
        old.unlink()
    cfg = work / "run.cfg"
    harness._write_config({"mode": "timing", **harness._settings(settings, None, None),
                           "repeat": 1, "output": work / "times.txt"}, cfg)
    proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={work}/cg.out",
                           "--compress-strings=no", "--compress-pos=no",
                           f"--toggle-collect={prefix}_update", f"--dump-after={prefix}_update",
                           str(harness.executable), str(cfg)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"callgrind failed: {proc.stderr.strip()[-500:]}")
    rows = []
    for path in work.glob("cg.out.*"):
        text = path.read_text()
        m = re.search(r"^part: (\d+)", text, re.M)
        t = re.search(r"^(?:totals|summary):\s+(\d+)", text, re.M)
        if m and t and int(t.group(1)) > 0:
            rows.append((int(m.group(1)), int(t.group(1)), _libm_cost(text)))
    rows.sort()
    return np.array([r[1] for r in rows], float), np.array([r[2] for r in rows], float)


def _libm_cost(text: str) -> int:
    """Self cost of the functions of libm in one callgrind dump (uncompressed format)."""
    current, total, call_line = "", 0, False
    for line in text.splitlines():
        if line.startswith("ob="):
            current = line[3:]
            continue
        if line.startswith(("fn=", "fl=", "fi=", "fe=", "cfn=", "cob=", "cfi=", "cfl=")):
            continue
        if line.startswith("calls="):
            call_line = True  # the next cost line is the inclusive cost of that call
            continue
        if call_line:
            call_line = False
            continue
        if "libm" in current:
            parts = line.split()
            if len(parts) >= 2 and parts[0].lstrip("+-*").isdigit() and parts[1].isdigit():
                total += int(parts[1])
    return total
