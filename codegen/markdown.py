"""Markdown for the report tables: one table writer, one number format, the header every
generated document starts with."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

from . import __version__


def fmt(v: float) -> str:
    """Three significant digits; small magnitudes in exponent form."""
    return f"{v:.3g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def table(head: list[str], rows: list[list]) -> list[str]:
    """A Markdown table: the header, its separator, one line per row (cells as str)."""
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        if len(row) != len(head):
            raise ValueError(f"table row has {len(row)} cells for {len(head)} columns")
        out.append("| " + " | ".join(str(c) for c in row) + " |")
    return out


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cc = subprocess.run(["cc", "--version"], capture_output=True, text=True).stdout
    except OSError:
        cc = ""
    return f"{cpu}; {platform.system()} {platform.release()}; {cc.splitlines()[0] if cc else 'cc'}"


def preamble(title: str, command: str, *paragraphs: str) -> list[str]:
    """The title, the command that produced the document, the text, the machine."""
    out = [f"# {title}", "", f"Produced by `{command}` (nmpc-codegen {__version__}).", ""]
    for p in paragraphs:
        out += [p, ""]
    return out + [f"Machine: {machine()}.", ""]
