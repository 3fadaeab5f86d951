"""Where the package's data lives: inside the installed package, or next to it in a checkout."""

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def _data_dir(name: str) -> Path:
    installed = _PKG / name
    if installed.is_dir():
        return installed
    return _PKG.parent / name


def template_root() -> Path:
    return _data_dir("templates")


def harness_root() -> Path:
    return _data_dir("harness")
