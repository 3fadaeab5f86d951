"""Measurements of the generated C: instructions per update (callgrind, repeatable on a
noisy machine) and wall time per update (median, p99)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .closed_loop import RunSettings
from .errors import BuildError
from .harness import Harness


def valgrind_available() -> bool:
    return shutil.which("valgrind") is not None


def instructions_per_update(harness: Harness, settings: RunSettings, work: Path) -> float:
    """Instructions executed inside <prefix>_update, per update, over one closed loop
    (valgrind --tool=callgrind --toggle-collect=<prefix>_update)."""
    if not valgrind_available():
        raise BuildError("valgrind not found (apt install valgrind): needed for instruction "
                         "counts")
    prefix = harness.generated.problem.name
    work.mkdir(parents=True, exist_ok=True)
    out = work / "callgrind.out"
    cfg = work / "callgrind.cfg"
    harness._write_config({"mode": "timing", **harness._settings(settings, None, None),
                           "repeat": 1, "output": work / "callgrind_times.txt"}, cfg)
    proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                           f"--toggle-collect={prefix}_update", str(harness.executable),
                           str(cfg)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"callgrind run failed: {proc.stderr.strip()[-500:]}")
    text = out.read_text()
    m = re.search(r"^(?:totals|summary):\s+(\d+)", text, re.M)
    if not m:
        raise BuildError("callgrind: no totals in its output")
    return int(m.group(1)) / settings.steps(harness.generated.problem.sample_time)


def wall_times_us(harness: Harness, settings: RunSettings, work: Path, repeat: int) -> np.ndarray:
    work.mkdir(parents=True, exist_ok=True)
    return harness.timing(settings, work, repeat) / 1e3
