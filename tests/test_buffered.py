"""Buffered evaluation (workbench/simulation/buffered.py): the same numbers as the plain call, call after call
in the one kept buffer, with the outputs' shapes, and the plain call where a signature is sparse."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from workbench.simulation.buffered import Buffered


def _function() -> ca.Function:
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2, 2)
    return ca.Function("f", [x, y], [ca.horzcat(ca.sin(x), x * y[0, 1]), ca.sumsqr(x) + ca.trace(y)], ["x", "y"], ["a", "b"])


def test_buffered_calls_give_the_plain_calls_numbers_call_after_call():
    f = _function()
    b = Buffered(f)
    assert b.buffered
    rng = np.random.default_rng(0)
    kept = []
    for _ in range(4):
        x, y = rng.normal(size=3), rng.normal(size=(2, 2))
        got = b(x, y)
        want = [np.asarray(r) for r in f(x, y)]
        assert [g.shape for g in got] == [w.shape for w in want] == [(3, 2), (1, 1)]
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
        kept.append((got, want))
    for got, want in kept:  # earlier results are copies: the next call did not overwrite them
        np.testing.assert_array_equal(got[0], want[0])


def test_buffered_refuses_wrong_sizes_and_falls_back_on_sparse_signatures():
    b = Buffered(_function())
    with pytest.raises(ValueError, match="input x has 2 entries, expected 3"):
        b([1.0, 2.0], np.eye(2))
    with pytest.raises(ValueError, match="2 inputs expected, got 1"):
        b([1.0, 2.0, 3.0])
    x = ca.SX.sym("x", 3)
    sparse = ca.Function("g", [x], [ca.vertcat(x[0], ca.SX(1, 1), x[2])])
    plain = Buffered(sparse)
    assert not plain.buffered
    np.testing.assert_array_equal(plain([1.0, 2.0, 3.0])[0], np.asarray(sparse([1.0, 2.0, 3.0])))


class _OtherBinding:
    """A Function whose buffers take another signature (as a CasADi version might): every attribute the
    function's, ``buffer()`` one that refuses the memoryview call."""

    def __init__(self, f: ca.Function) -> None:
        self._f = f

    def __getattr__(self, name: str):
        return getattr(self._f, name)

    def buffer(self):
        class Refusing:
            def set_arg(self, *args):
                raise NotImplementedError("Wrong number or type of arguments")

            set_res = set_arg

        return Refusing(), lambda: None


def test_buffered_falls_back_when_the_binding_refuses_buffers():
    f = _function()
    b = Buffered(_OtherBinding(f))  # type: ignore[arg-type]
    assert not b.buffered
    x, y = np.array([0.1, 0.2, 0.3]), np.eye(2)
    for got, want in zip(b(x, y), f(x, y)):
        np.testing.assert_array_equal(got, np.asarray(want))
