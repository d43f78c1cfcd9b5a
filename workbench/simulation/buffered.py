"""A ``casadi.Function`` evaluated again and again in memory allocated once.

A call from Python allocates the Function's work vector anew, which for the adjoint sweeps (whole
trajectories and their adjoints, above glibc's mmap threshold) means fresh pages and page faults on
every call.  :class:`Buffered` keeps one work vector (``Function.buffer()``, CasADi >= 3.6) with numpy
arrays for the inputs and outputs, and falls back to the plain call where a signature is not dense.

>>> import casadi as ca
>>> x = ca.SX.sym("x", 2)
>>> f = Buffered(ca.Function("f", [x], [x * 2, ca.sum1(x)]))
>>> [a.tolist() for a in f([1.0, 2.0])]
[[[2.0], [4.0]], [[3.0]]]
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np


def _dense(f: ca.Function) -> bool:
    return all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) and all(f.sparsity_out(i).is_dense() for i in range(f.n_out()))


@dataclass(frozen=True)
class Buffered:
    """``function(*args)`` as numpy arrays of its output shapes (copies: the buffer is reused), the work
    vector allocated once; one call at a time (a lock: calls from several threads wait for each other)."""

    function: ca.Function
    _state: dict[str, Any] = field(init=False, default_factory=dict, repr=False, compare=False)
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock, repr=False, compare=False)

    def __post_init__(self) -> None:
        f = self.function
        if not hasattr(f, "buffer") or not _dense(f):
            return
        ins = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        try:
            buf, trigger = f.buffer()
            # CasADi 3.8's Python binding takes (i, memoryview) and sizes the buffer itself; its stub declares the
            # C++ signature (i, buffer, bytes), which the binding refuses
            for i, a in enumerate(ins):
                buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
            for i, r in enumerate(outs):
                buf.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]
        except (TypeError, NotImplementedError, RuntimeError):  # another binding of buffers: the plain call
            return
        # the buffer reads and writes these arrays: they live as long as it does
        self._state.update(buffer=buf, trigger=trigger, ins=ins, outs=outs)

    @property
    def buffered(self) -> bool:
        """Whether calls run in the kept buffer (False: the plain call)."""
        return bool(self._state)

    def __call__(self, *args: Any) -> list[np.ndarray]:
        """``function(*args)``: numbers (arrays, lists, DMs) in, numpy arrays of the output shapes out."""
        f = self.function
        if not self._state:
            return [np.asarray(r, dtype=float) for r in f.call([ca.DM(np.asarray(a, dtype=float)) for a in args])]
        if len(args) != f.n_in():
            raise ValueError(f"{f.name()}: {f.n_in()} inputs expected, got {len(args)}")
        with self._lock:
            for i, (a, dst) in enumerate(zip(args, self._state["ins"])):
                src = np.asarray(a, dtype=float)
                if src.size != dst.size:
                    raise ValueError(f"{f.name()}: input {f.name_in(i)} has {src.size} entries, expected {dst.size}")
                dst[:] = src.ravel(order="F")
            self._state["trigger"]()
            return [r.reshape(f.size_out(i), order="F").copy() for i, r in enumerate(self._state["outs"])]
