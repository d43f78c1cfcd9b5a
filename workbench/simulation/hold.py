"""Hold steps of a sampled loop: the steps between samples, where the controller holds its command.

Under ``[sampling]`` the control law runs on sample steps only (the clock ``v[0]`` is ``Ts``, else 0).
:func:`hold_adjoint` is the reverse derivative of a hold step without the law's signal rows, which the
native driver (native.py) takes where their seeds are zero; :func:`in_force` reports a trajectory's
controller signals on hold steps as those of the last sample, the law in force.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from workbench.loop.closed_loop import ClosedLoop

# The row of the per-step input v that is the sample clock: Ts on a sample step, 0 on a hold step
# (workbench/loop/hybrid.py, FlightModel._jump; workbench/model/conditions.py builds V).
CLOCK = 0


@dataclass(frozen=True)
class HoldAdjoint:
    """``reverse``: a function with the signature of ``step.reverse(1)``, equal to it wherever ``v[CLOCK] == 0``
    and the seeds of ``rows`` of ``y`` are zero (it ignores those seeds)."""

    reverse: ca.Function
    rows: tuple[int, ...]


def held_input(v: ca.SX) -> ca.SX:
    """``v`` with the clock at 0 (a hold step).

    >>> held_input(ca.SX.sym("v", 3))
    SX([0, v_1, v_2])
    """
    return ca.vertcat(*(ca.SX.zeros(1) if i == CLOCK else v[i] for i in range(v.numel())))


def dropped(y: ca.SX, rows: Sequence[int]) -> ca.SX:
    """``y`` with ``rows`` structurally zero.

    >>> dropped(ca.SX.sym("y", 3), (1,))
    SX([y_0, 00, y_2])
    """
    keep = set(range(y.numel())) - set(rows)
    out = ca.SX(y.numel(), 1)
    for i in sorted(keep):
        out[i] = y[i]
    return out


def hold_step(step: ca.Function, rows: Sequence[int]) -> ca.Function:
    """``step`` (x, t, p, w, v) -> (x_next, y) at clock 0, ``rows`` of ``y`` structurally zero.

    >>> x, t, p, w, v = (ca.SX.sym(n) for n in "xtpwv")
    >>> step = ca.Function("step", [x, t, p, w, v], [x + v * p, ca.vertcat(p * x, x)])
    >>> hold_step(step, (0,))(1.0, 0.0, 2.0, 0.0, 0.5)
    (DM(1), DM([00, 1]))
    """
    if step.n_in() != 5:
        raise ValueError("a hold step needs the per-step input v (flight conditions with [sampling])")
    x, t, p, w, v = step.sx_in()
    x_next, y = step(x, t, p, w, held_input(v))
    return ca.Function("hold_step", [x, t, p, w, v], [x_next, dropped(y, rows)], step.name_in(), step.name_out())


def hold_adjoint(step: ca.Function, rows: Sequence[int]) -> HoldAdjoint:
    """The reverse derivative of :func:`hold_step`."""
    return HoldAdjoint(hold_step(step, rows).reverse(1), tuple(rows))


def law_rows(loop: ClosedLoop) -> tuple[int, ...] | None:
    """The rows of ``loop``'s signals computed by the control law, if it is sampled (it has hold steps); else None."""
    flight = loop.flight
    return None if flight is None or flight.reset is None else flight.law_rows


def loop_hold_adjoint(loop: ClosedLoop, step: ca.Function) -> HoldAdjoint | None:
    """:func:`hold_adjoint` of ``loop``'s ``step`` if the loop is sampled, else None."""
    rows = law_rows(loop)
    return None if rows is None else hold_adjoint(step, rows)


def controller_rows(loop: ClosedLoop) -> tuple[int, ...] | None:
    """The rows of ``loop``'s signals that the controller declares, if it is sampled; else None."""
    flight = loop.flight
    return None if flight is None or flight.reset is None else flight.controller_rows


def in_force(Y: np.ndarray, clock: np.ndarray, rows: Sequence[int]) -> np.ndarray:
    """``Y`` (signals x grid points) with ``rows`` on each hold step (``clock == 0``) as at the last sample step
    before it; hold steps before the first sample keep their own values.

    >>> Y = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [1.0, 2.0, 3.0, 4.0, 5.0]])
    >>> in_force(Y, np.array([0.002, 0.0, 0.0, 0.002, 0.0]), (1,))
    array([[1., 2., 3., 4., 5.],
           [1., 1., 1., 4., 4.]])
    """
    steps = np.arange(clock.size)
    last_sample = np.maximum.accumulate(np.where(np.asarray(clock) > 0, steps, -1))
    source = np.where(last_sample < 0, steps, last_sample)
    out = np.array(Y, dtype=float)
    rows = list(rows)
    out[rows, :] = out[rows][:, source]
    return out
