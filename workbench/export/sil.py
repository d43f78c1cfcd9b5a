"""Software-in-the-loop: the compiled controller closing the workbench's own loop.

The plant is the study's :class:`~workbench.loop.hybrid.FlightModel`, unchanged.  On a hold step the
loop runs the workbench's step as ``simulate`` does (clock 0: no law, the held command).  On a sample
step it runs the workbench's jump (the delay line shifts), then replaces the law's part of it, the
controller states and the held command, by the C step's, called on the measurement the law would
read (``FlightModel.law_input``: noisy, low-passed, delayed) and the references at the sample time; the
plant then integrates under the C command (the same step at clock 0).  The law's own signal rows
(``est``, ``s``, ``obs_err``) of a sample step are the workbench's law at the C controller's states.
Metrics and requirements are computed from the trajectory as ``simulate`` computes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.analysis.metrics import metrics_from_errors, tracking_errors
from workbench.analysis.requirements import of_run, values
from workbench.export.compiled import ExportedController
from workbench.loop.hybrid import FlightModel
from workbench.model import actuators as act
from workbench.model.conditions import COMMAND_NAMES
from workbench.model.parameters import scalar
from workbench.model.plant import STATE_NAMES
from workbench.simulation.domain import first_exit
from workbench.simulation.hold import CLOCK, controller_rows, held_input, in_force
from workbench.simulation.result import Trajectory
from workbench.simulation.rk4 import DenseCall
from workbench.study.build import Experiment


@dataclass(frozen=True)
class LoopRun:
    """One closed-loop run: its trajectory, Table 1 metrics, requirement values and the C commands."""

    trajectory: Trajectory
    metrics: dict[str, dict[str, float]]
    requirements: dict[str, float | None]
    commands: np.ndarray  # (N_CMD, N+1): the C step's command in force at each grid point
    samples: np.ndarray  # grid points of the samples (where the C step ran)
    meas: np.ndarray  # (N_MEAS, samples): what the C step read
    ref: np.ndarray  # (N_REF, samples)


def sample_step(fm: FlightModel, dt: float) -> ca.Function:
    """``(x, t, p, w, v, xc, u) -> (x_next, y)``: a sample step whose jump takes the controller states
    ``xc`` and held command ``u`` (the C step's); the law's signal rows as the workbench's law at ``x``."""
    assert fm.reset is not None
    step = fm.step(dt)
    x, t, p, w, v = (ca.SX.sym(n, step.size_in(n)) for n in ("x", "t", "p", "w", "v"))
    n_ctrl = len(fm.controller.state_names)
    xc, u = ca.SX.sym("xc", n_ctrl), ca.SX.sym("u", len(COMMAND_NAMES))
    post = fm.reset(t, x, p, w, v)
    ctrl0 = len(STATE_NAMES)
    held0 = fm.state_names.index("held[uF]")
    post[ctrl0 : ctrl0 + n_ctrl] = xc
    post[held0 : held0 + len(COMMAND_NAMES)] = u
    x_next, y_hold = step(post, t, p, w, held_input(v))
    y_law = fm.outputs(t, x, p, w, v)
    law = set(fm.law_rows)
    y = ca.vertcat(*(y_law[i] if i in law else y_hold[i] for i in range(y_hold.numel())))
    return ca.Function("sample_step", [x, t, p, w, v, xc, u], [x_next, y], ["x", "t", "p", "w", "v", "xc", "u"], ["x_next", "y"])


def reference_values(exp: Experiment, order: int, time: bool) -> ca.Function:
    """``t -> ref``: the study's references and their derivatives 0..order (and ``t`` first if ``time``)."""
    sc = exp.model.scenario
    parts, r = ([sc.t] if time else []), sc.reference
    for _ in range(order + 1):
        parts.append(r)
        r = ca.jacobian(r, sc.t)
    return ca.Function("ref", [sc.t], [ca.vertcat(*parts)])


def close_loop(exp: Experiment, controller: ExportedController) -> LoopRun:
    """Run ``exp`` (a study with ``[sampling]``) with ``controller`` in place of the law."""
    model, fm = exp.model, exp.model.flight
    if fm is None or fm.reset is None or exp.V is None:
        raise ValueError("the software-in-the-loop run needs a study with [sampling]")
    h = exp.simulation.horizon
    dt, grid, V = h.dt, h.grid, np.asarray(exp.V, dtype=float)
    m = controller.manifest
    hold = DenseCall(fm.step(dt))
    sample = DenseCall(sample_step(fm, dt))
    read = DenseCall(fm.law_input)
    meas_index = [STATE_NAMES.index(n) for n in controller.meas_names]
    refs = reference_values(exp, int(m["ref_order"]), bool(m["ref_time"]))
    sample_k = np.flatnonzero(V[CLOCK] > 0)
    R = np.asarray(refs.map(sample_k.size)(ca.DM(grid[sample_k]).T), dtype=float)
    X = np.empty((model.nx, grid.size))
    Y = np.empty((len(model.signal_names), grid.size))
    C = np.empty((len(controller.cmd_names), grid.size))
    M = np.empty((len(meas_index), sample_k.size))
    controller.reset()
    x, cmd, j = np.array(exp.x0, dtype=float), np.zeros(len(controller.cmd_names)), 0
    for k, tk in enumerate(grid):
        X[:, k] = x
        if V[CLOCK, k] > 0:
            M[:, j] = read(tk, x, exp.p, exp.w, V[:, k])[0].ravel()[meas_index]
            cmd = controller.step(M[:, j], R[:, j])
            j += 1
            x_next, y = sample(x, tk, exp.p, exp.w, V[:, k], controller.state, cmd[: len(COMMAND_NAMES)])
        else:
            x_next, y = hold(x, tk, exp.p, exp.w, V[:, k])
        Y[:, k] = y.ravel()
        C[:, k] = cmd
        x = np.array(x_next, dtype=float).ravel()
    rows = controller_rows(model)
    if rows is not None:
        Y = in_force(Y, V[CLOCK], rows)
    tr = Trajectory(t=grid, states=X, signals=Y, state_names=model.state_names, signal_names=model.signal_names)
    errors = np.asarray(tracking_errors(model.signal_names, tr.signals))
    exit_k = first_exit(tr)
    metrics = metrics_from_errors(errors if exit_k is None else errors[:, : max(exit_k, 1)])
    return LoopRun(tr, metrics, values(of_run(exp, grid, tr)), C, sample_k, M, R)


def expected_commands(exp: Experiment, tr: Trajectory, names: tuple[str, ...]) -> np.ndarray:
    """What the C command array should hold along ``simulate``'s trajectory ``tr``: the commanded
    ``u`` and, with rotor limits, the commanded rotor thrusts clipped to them."""
    rows = []
    values_ = exp.model.layout.values(exp.p)
    for n in names:
        if n in COMMAND_NAMES:
            rows.append(tr[n])
        else:
            i = act.ROTOR_NAMES.index(n)
            rows.append(np.clip(tr[act.ROTOR_CMD_NAMES[i]], scalar(values_["T_min"]), scalar(values_["T_max"])))
    return np.vstack(rows)


def relative(a: float | None, b: float | None) -> float:
    """``|a - b| / |b|`` (the absolute difference where ``b`` is 0; 0 when both are None; inf for one None)."""
    if a is None or b is None:
        return 0.0 if a is b else math.inf
    return abs(a - b) / abs(b) if b != 0 else abs(a - b)
