"""The closed loop with its switching terms held over each RK4 step: a measurement, not a model.

The remedy "evaluate the switching terms once per step" of the discretisation study
(:mod:`workbench.analysis.discretisation`): every ``sign(a)`` of the control primitives is held at
its value at the step's start.  The loop is built with an explicit option, ``ClosedLoop(...,
held_signs=HeldSigns(n))`` (:class:`workbench.control.primitives.HeldSigns`): each sign becomes an
entry ``sigma[k]`` of an extra input and its argument is recorded; the step here evaluates ``sigma``
once and uses it in all four stages.  The default model and its numbers are untouched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca

from workbench.control.primitives import HeldSigns
from workbench.control.registry import controller_class
from workbench.loop.closed_loop import ClosedLoop, Scenario
from workbench.study.build import scenario_from_study
from workbench.study.schema import Study

# Frozen switching terms: the most sign(.) elements a controller may have (NTSM-DSC has 32).
MAX_SIGNS = 128


@dataclass(frozen=True)
class FrozenSignLoop:
    """The closed loop with every ``sign(a)`` held over each RK4 step at its value at the step's start;
    ``step(x, t, p, w) -> (x_next, y)`` like :func:`workbench.simulation.rk4.step_function`."""

    model: ClosedLoop
    step: ca.Function
    signs: int  # number of sign(.) elements frozen


def frozen_sign_loop(study: Study, dt: float, role: str = "controller") -> FrozenSignLoop:
    """Build :class:`FrozenSignLoop`: the controller is built with its signs held (values ``sigma``,
    appended to ``w``), then one RK4 step evaluates ``sigma = sign(a(x_k))`` once and uses it in all
    four stages.

    >>> loop = frozen_sign_loop(load_study("studies/paper.toml"), 1e-3)  # doctest: +SKIP
    >>> loop.signs  # doctest: +SKIP
    32
    """
    base = scenario_from_study(study)
    held = HeldSigns(MAX_SIGNS)
    sigma = held.sigma
    n_w = base.w.numel()
    scenario = Scenario(t=base.t, reference=base.reference, disturbance=base.disturbance,
                        w=ca.vertcat(base.w, sigma), w_names=base.w_names + tuple(f"sigma{i}" for i in range(MAX_SIGNS)))
    model = ClosedLoop(controller_class(study.role(role).kind)(), scenario, held_signs=held)
    recorded, n = held.arguments, held.count
    t_in, x_in, p_in, w_in = model.ode.sx_in()
    args = ca.Function("sign_args", [t_in, x_in, p_in, w_in], [ca.vertcat(*(ca.vec(r) for r in recorded))])
    # a sign's argument may contain other signs (nested): resolve level by level, as deep as the nesting
    deps = [ca.which_depends(ca.vec(r), sigma[:n], 1, True) for r in recorded]
    depth = _nesting_depth(recorded, deps)
    x, t = ca.SX.sym("x", model.nx), ca.SX.sym("t")
    p, w = ca.SX.sym("p", model.layout.size), ca.SX.sym("w", n_w)
    s = ca.SX.zeros(MAX_SIGNS)
    for _ in range(depth + 1):
        s = ca.vertcat(ca.sign(args(t, x, p, ca.vertcat(w, s))), ca.SX.zeros(MAX_SIGNS - n))
    ws = ca.vertcat(w, s)

    def f(tt: ca.SX, xx: ca.SX) -> ca.SX:
        return model.ode(tt, xx, p, ws)

    k1 = f(t, x)
    k2 = f(t + dt / 2, x + dt / 2 * k1)
    k3 = f(t + dt / 2, x + dt / 2 * k2)
    k4 = f(t + dt, x + dt * k3)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    outs = ca.cse([ca.densify(x_next), ca.densify(model.outputs(t, x, p, ws))])
    step = ca.Function("rk4_frozen_step_y", [x, t, p, w], outs, ["x", "t", "p", "w"], ["x_next", "y"])
    return FrozenSignLoop(model=model, step=step, signs=n)


def _nesting_depth(recorded: Sequence[ca.SX], deps: Sequence[Sequence[bool]]) -> int:
    """Longest chain sign(... sign(...) ...) among the recorded arguments."""
    owner = [k for k, r in enumerate(recorded) for _ in range(r.numel())]
    depth: dict[int, int] = {}

    def level(k: int) -> int:
        if k not in depth:
            depth[k] = 0  # guards a (impossible) cycle
            depth[k] = 1 + max((level(owner[j]) for j, d in enumerate(deps[k]) if d), default=-1)
        return depth[k]

    return max((level(k) for k in range(len(recorded))), default=0)
