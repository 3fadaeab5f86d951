"""The generated C of a lexicographic controller (codegen.build.generate_lexicographic) as a
Python object: the folder built as one shared library (build.shared_library, as any generated
folder) and called through ctypes with the calls of its Python reference (LexicographicReference)."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ..build import shared_library
from ..solvers.lexicographic import REFUSED, Decision, LexicographicFolder


class LexicographicBinding:
    """The generated C (double) through ctypes: the same calls as LexicographicReference."""

    NSAMPLE = 7

    def __init__(self, folder: LexicographicFolder, root: Path):
        self.folder = folder
        lib = shared_library(folder.path, False, Path(root))
        self.lib = ctypes.CDLL(str(lib))
        p = folder.name
        pr = folder.first.problem
        self.nx, self.nu, self.n = pr.nx, pr.nu, pr.N * pr.nu
        D, V = ctypes.c_double, ctypes.c_void_p
        arr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
        self._f = {}
        for fn, res, args in (("workspace_bytes", ctypes.c_size_t, []),
                              ("setup", None, [V]),
                              ("init", ctypes.c_uint, [V, D, arr, arr]),
                              ("update", ctypes.c_uint, [V, D, arr, arr]),
                              ("set_tolerance", ctypes.c_uint, [V, D, D]),
                              ("last_sample", None, [V, arr]),
                              ("get_solution", None, [V, arr]),
                              ("get_first_solution", None, [V, arr])):
            f = getattr(self.lib, f"{p}_{fn}")
            f.restype, f.argtypes = res, args
            self._f[fn] = f
        self.ws = ctypes.create_string_buffer(int(self._f["workspace_bytes"]()))
        self._f["setup"](self.ws)
        self.residual_norm = 0.0
        self.log: list[Decision] = []

    def _call(self, fn, t, x):
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (self.nx,):
            raise ValueError(f"x: expected shape ({self.nx},), got {x.shape}")
        u = np.zeros(self.nu)
        status = int(self._f[fn](self.ws, float(t), x, u))
        if not status & REFUSED:
            s = np.zeros(self.NSAMPLE)
            self._f["last_sample"](self.ws, s)
            self.log.append(Decision(*[float(v) for v in s[:6]], int(s[6])))
        return u, status

    def init(self, t, x):
        self.log.clear()
        return self._call("init", t, x)

    def update(self, t, x):
        return self._call("update", t, x)

    def set_tolerance(self, relative, absolute) -> int:
        return int(self._f["set_tolerance"](self.ws, float(relative), float(absolute)))

    def get_solution(self) -> np.ndarray:
        U = np.zeros(self.n)
        self._f["get_solution"](self.ws, U)
        return U

    def get_first_solution(self) -> np.ndarray:
        U = np.zeros(self.n)
        self._f["get_first_solution"](self.ws, U)
        return U


def load_lexicographic(folder: LexicographicFolder, root: Path) -> LexicographicBinding:
    return LexicographicBinding(folder, root)
