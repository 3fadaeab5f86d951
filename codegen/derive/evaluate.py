"""Calling CasADi functions from the Python references at the cost of their evaluation.

`fn(*numpy_arrays)` converts every argument to a DM and every result back, which costs about
50 times the evaluation of a Riccati stage function (300 us against 6 us for the Falcon's);
the closed loops of the tests and studies spent most of their time there. An `Evaluator`
calls the same function through CasADi's preallocated buffers (`Function.buffer`): the same
virtual machine on the same numbers, so the same results to the bit, without the
conversions. Each controller owns its evaluators (a buffer must not be shared between
threads).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class Evaluator:
    """`fn` callable as `fn(*args)` with NumPy arrays or floats, results as NumPy arrays
    (shape of the output, a 0-d array for a 1x1 one; a tuple when there are several)."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.name = fn.name()
        self._buffer, self._evaluate = fn.buffer()
        self._args = []
        for i in range(fn.n_in()):
            sp = fn.sparsity_in(i)
            arg = np.zeros(sp.nnz())
            self._buffer.set_arg(i, memoryview(arg))
            self._args.append((arg, None if sp.is_dense() else np.array(sp.find()), sp.size(),
                               fn.name_in(i)))
        self._results = []
        for i in range(fn.n_out()):
            sp = fn.sparsity_out(i)
            res = np.zeros(sp.nnz())
            self._buffer.set_res(i, memoryview(res))
            shape = () if sp.size() == (1, 1) else sp.size()
            self._results.append((res, None if sp.is_dense() else np.array(sp.find()), shape))

    def __call__(self, *args):
        if len(args) != len(self._args):
            raise TypeError(f"{self.name}: {len(self._args)} arguments expected, "
                            f"got {len(args)}")
        for (arg, nonzeros, (rows, cols), name), value in zip(self._args, args):
            value = _dense(value, rows, cols, self.name, name)
            arg[:] = value if nonzeros is None else value[nonzeros]
        self._evaluate()
        out = tuple(self._result(*r) for r in self._results)
        return out[0] if len(out) == 1 else out

    @staticmethod
    def _result(res, nonzeros, shape):
        if nonzeros is None:
            return res.reshape(shape, order="F").copy()
        dense = np.zeros(int(np.prod(shape)))
        dense[nonzeros] = res
        return dense.reshape(shape, order="F")


def _dense(value, rows: int, cols: int, fn: str, name: str) -> np.ndarray:
    """value as the column-major numbers of a rows x cols argument, with CasADi's rules: a
    scalar fills it, a vector of rows * cols numbers is taken as it is, and the arguments of
    a mapped function may be given once for all its columns (repeated)."""
    value = np.asarray(value, dtype=float)
    if value.size == rows * cols:
        return value.ravel(order="F")
    if value.size == 1:
        return np.full(rows * cols, value.flat[0])
    block = value.reshape(-1, 1) if value.ndim < 2 else value
    if block.shape[0] == rows and block.shape[1] and cols % block.shape[1] == 0:
        return np.tile(block, (1, cols // block.shape[1])).ravel(order="F")
    raise ValueError(f"{fn}: argument {name} of shape {value.shape}, expected {rows}x{cols}")


def evaluator(fn: ca.Function | None) -> Evaluator | None:
    return None if fn is None else Evaluator(fn)
