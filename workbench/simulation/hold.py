"""Hold steps of a sampled loop: the step's adjoint where the controller does not run.

Under ``[sampling]`` the control law runs on sample steps only (the clock ``v[0]`` is ``Ts``; with dt = 1 ms
and 500 Hz, every other step).  On a hold step (clock 0) the jump is the identity and the step moves the
plant, the motors and the low-pass under the held control: the law's outputs are computed (SX evaluates
both branches of ``if_else``) and thrown away.  The step's reverse derivative does the same work once more
and multiplies it by zero, which also turns an infinite partial of the law (``|x|^b`` at 0) into NaN.

:func:`hold_adjoint` is the reverse derivative of the step at clock 0 with the law's signal rows dropped
(``FlightModel.law_rows``): the law is not in its graph at all.  The native driver (native.py) calls it on
step ``k`` when ``V[0, k] == 0`` and the seeds of those rows are zero there (the cost and the metrics read
none of them), else the full reverse: it is the same function at those inputs, so the gradient is the
same, at about half the adjoint's work on a hold step.

>>> # hold = hold_adjoint(step_function(loop, dt), loop.flight.law_rows)
>>> # horizon_kernel(step, n, JitConfig.from_env(), hold=hold)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca

if TYPE_CHECKING:
    from workbench.loop.closed_loop import ClosedLoop

# The row of the per-step input v that is the sample clock: Ts on a sample step, 0 on a hold step
# (workbench/loop/hybrid.py, FlightModel._jump; workbench/model/conditions.py builds V).
CLOCK = 0


@dataclass(frozen=True)
class HoldAdjoint:
    """``reverse``: a function with the signature of ``step.reverse(1)``, equal to it wherever ``v[CLOCK] == 0``
    and the seeds of ``rows`` of ``y`` are zero (it ignores those seeds).

    >>> # HoldAdjoint(hold_step(step, rows).reverse(1), rows)
    """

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

    >>> # hold_step(step_function(loop, dt), loop.flight.law_rows).n_instructions() < step.n_instructions()
    """
    if step.n_in() != 5:
        raise ValueError("a hold step needs the per-step input v (flight conditions with [sampling])")
    x, t, p, w, v = step.sx_in()
    x_next, y = step(x, t, p, w, held_input(v))
    return ca.Function("hold_step", [x, t, p, w, v], [x_next, dropped(y, rows)], step.name_in(), step.name_out())


def hold_adjoint(step: ca.Function, rows: Sequence[int]) -> HoldAdjoint:
    """The reverse derivative of :func:`hold_step` (module docstring).

    >>> # hold_adjoint(step, loop.flight.law_rows).reverse.n_instructions()
    """
    return HoldAdjoint(hold_step(step, rows).reverse(1), tuple(rows))


def law_rows(loop: ClosedLoop) -> tuple[int, ...] | None:
    """The rows of ``loop``'s signals computed by the control law, if it is sampled (it has hold steps); else None.

    >>> # law_rows(build_experiment(load_study("studies/flight.toml")).model)  ->  (29, 30, ..., 60)
    """
    flight = loop.flight
    return None if flight is None or flight.reset is None else flight.law_rows


def loop_hold_adjoint(loop: ClosedLoop, step: ca.Function) -> HoldAdjoint | None:
    """:func:`hold_adjoint` of ``loop``'s ``step`` if the loop is sampled, else None.

    >>> # horizon_kernel(step, n, config, hold=loop_hold_adjoint(loop, step))
    """
    rows = law_rows(loop)
    return None if rows is None else hold_adjoint(step, rows)
