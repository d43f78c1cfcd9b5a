"""The closed loop under flight conditions as a hybrid system (sampled controller, actuators, sensors).

One step: the sample-step jump (the controller reads the delayed measurement, its states advance by
forward Euler over ``Ts``, the held command takes the new one, the delay line shifts), then RK4 of the
plant, motor lag and low-pass under the held command.  Conditions: :mod:`workbench.model.conditions`;
semantics: docs/flight-conditions.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.control.base import ESTIMATE, ControlContext, ControlLaw, Controller, evaluate_law
from workbench.control.primitives import SiteWidths
from workbench.model import actuators as act
from workbench.model.conditions import COMMAND_NAMES, UNCERTAIN, FlightConditions
from workbench.model.parameters import ParamSpec, Value, scalar
from workbench.model.plant import (
    CONTROL_NAMES,
    DISTURBANCE_NAMES,
    STATE_NAMES,
    PlantParams,
    PlantState,
    channel_names,
    plant_rhs,
)


@dataclass(frozen=True)
class FlightModel:
    """The closed loop under ``conditions`` as a hybrid system of named Functions of ``(t, x, p, w, v)``.

    ``reset`` is the sample-step jump (identity unless the clock ``v[0]`` is ``Ts > 0``; None without ``[sampling]``):
    the controller reads the (delayed) measurement, its states advance by ``Ts`` (forward Euler),
    the held control takes the new command, the delay line shifts.  ``ode`` is the continuous
    part: plant, motor lag and low-pass; without ``[sampling]`` also the controller (its law in
    every RK4 stage), with it the controller frozen and ``u`` the held control.  ``outputs``: the
    signals at the start of a step (after the jump).  ``law_input`` is what the law reads: the 12
    plant values at the end of the delay line, else the measurement (noisy, through the low-pass)."""

    controller: Controller
    conditions: FlightConditions
    t: ca.SX
    w: ca.SX
    reference: ca.SX
    reference_dot: ca.SX
    disturbance: ca.SX
    base_specs: tuple[ParamSpec, ...]
    # after the conditions' entries (the surrogate's smoothing width): p of the loop without them is a prefix
    tail_specs: tuple[ParamSpec, ...] = ()
    site_widths: SiteWidths | None = None  # one smoothing width per primitive site, entries of w (linearised.py)
    layout_specs: tuple[ParamSpec, ...] = field(init=False)
    state_names: tuple[str, ...] = field(init=False)
    signal_names: tuple[str, ...] = field(init=False)
    ode: ca.Function = field(init=False)
    reset: ca.Function | None = field(init=False)
    outputs: ca.Function = field(init=False)
    law_input: ca.Function = field(init=False)  # (t, x, p, w, v) -> m: the plant values the law reads
    # rows of the signals computed by the control law (its signals and the observer errors): on a hold step
    # (clock 0) every other row, and the next state, is computed without the law (workbench/simulation/hold.py)
    law_rows: tuple[int, ...] = field(init=False)
    # rows of the controller's own signals (a subset of law_rows): on a hold step they are reported as at the
    # last sample, the law in force (workbench/simulation/hold.py, in_force)
    controller_rows: tuple[int, ...] = field(init=False)
    _sym: Mapping[str, ca.SX] = field(init=False, repr=False, compare=False)  # named entries of the symbolic p

    def __post_init__(self) -> None:
        c, ctrl = self.conditions, self.controller
        specs = self.base_specs + c.specs() + self.tail_specs
        object.__setattr__(self, "layout_specs", specs)
        extra = self._extra_states()
        states = STATE_NAMES + ctrl.state_names + extra
        object.__setattr__(self, "state_names", states)
        x = ca.SX.sym("x", len(states))
        p = ca.SX.sym("p", sum(s.size for s in specs))
        v = ca.SX.sym("v", len(c.input_names))
        sym, k = {}, 0
        for s in specs:
            sym[s.name] = p[k : k + s.size]
            k += s.size
        object.__setattr__(self, "_sym", sym)
        parts = self._split(x)
        ins, in_names = [self.t, x, p, self.w, v], ["t", "x", "p", "w", "v"]
        sampled = c.sampling is not None

        measured = self.measurement(parts["plant"], parts["lowpass"], v)
        used = parts["delayed"][-len(STATE_NAMES) :] if parts["delayed"].numel() else measured
        law = self._law(used, parts["controller"])
        law_input = ca.Function("law_input", ins, [used], in_names, ["m"])
        post = self._jump(parts, measured, law, v) if sampled else dict(parts)

        # the ODE is evaluated at the post-jump state: with [sampling] the controller is frozen and
        # u is the held control; without, the law runs in every stage
        xp_dot, lag_dot, _, _ = self._physics(parts, parts["held"] if sampled else law.u)
        controller_dot = ca.SX.zeros(len(ctrl.state_names)) if sampled else law.state_dot
        frozen = ca.SX.zeros(parts["held"].numel() + parts["delayed"].numel())
        xdot = ca.vertcat(xp_dot, controller_dot, lag_dot, self._lowpass_dot(parts["plant"], parts["lowpass"], v), frozen)
        ode = ca.Function("ode", ins, [xdot], in_names, ["xdot"])
        reset = ca.Function("reset", ins, [self._pack(post)], in_names, ["x_reset"]) if sampled else None

        # signals at the start of the step, after the jump: the command in force and what it applies
        u_cmd = post["held"] if sampled else law.u
        xp_dot, _, u_app, rotors = self._physics(parts, u_cmd)
        truth = lumped_truth(parts["plant"], xp_dot, u_cmd, self._nominal())
        true_state = PlantState.split(parts["plant"])
        err = ca.vertcat(true_state.pos[2], true_state.att) - self.reference  # the true, not the measured, error
        rows: dict[str, ca.SX] = {}
        rows.update(zip(CONTROL_NAMES, ca.vertsplit(u_app)))
        for prefix, vec in (("ref", self.reference), ("dref", self.reference_dot), ("err", err)):
            rows.update(zip(channel_names(prefix), ca.vertsplit(vec)))
        rows.update(zip(DISTURBANCE_NAMES, ca.vertsplit(self.disturbance)))
        rows.update(zip(channel_names("dist"), ca.vertsplit(truth)))
        first_law_row = len(rows)
        rows.update(zip(channel_names("obs_err"), ca.vertsplit(law.signals[ESTIMATE] - truth)))
        first_controller_row = len(rows)
        for name, vec in law.signals.items():
            rows.update(zip(channel_names(name), ca.vertsplit(vec)))
        law_rows = tuple(range(first_law_row, len(rows)))
        controller_rows = tuple(range(first_controller_row, len(rows)))
        rows.update(zip(COMMAND_NAMES, ca.vertsplit(u_cmd)))
        rows.update(rotors)
        outputs = ca.Function("outputs", ins, [ca.vertcat(*rows.values())], in_names, ["y"])
        for f in (ode, outputs, law_input, *([reset] if reset is not None else [])):
            assert not f.has_free(), f"{f.name()} has free symbols: {f.free_sx()}"
        object.__setattr__(self, "signal_names", tuple(rows))
        object.__setattr__(self, "law_rows", law_rows)
        object.__setattr__(self, "controller_rows", controller_rows)
        object.__setattr__(self, "ode", ode)
        object.__setattr__(self, "reset", reset)
        object.__setattr__(self, "outputs", outputs)
        object.__setattr__(self, "law_input", law_input)

    def _physics(self, parts: Mapping[str, ca.SX], u_cmd: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, dict[str, ca.SX]]:
        """Plant and motor-lag derivatives, applied ``u`` and rotor signals for a commanded ``u``."""
        u_app, rotors, lag_dot = self._actuate(u_cmd, parts["lag"])
        xp_dot = plant_rhs(parts["plant"], u_app, self._true_plant(), self.disturbance)
        return xp_dot, lag_dot, u_app, rotors

    # ---- layout of the extra states -----------------------------------------------------------
    @property
    def lag(self) -> bool:
        return self.conditions.actuators is not None and self.conditions.actuators.tau is not None

    @property
    def lowpass(self) -> bool:
        return self.conditions.sensors is not None and self.conditions.sensors.cutoff is not None

    def _extra_states(self) -> tuple[str, ...]:
        c = self.conditions
        names: list[str] = list(act.LAG_STATE_NAMES) if self.lag else []
        if self.lowpass:
            names += [f"lowpass[{n}]" for n in c.noise_channels]
        if c.sampling is not None:
            names += [f"held[{n}]" for n in CONTROL_NAMES]
            names += [f"delayed{j + 1}[{n}]" for j in range(c.sampling.delay) for n in STATE_NAMES]
        return tuple(names)

    def _split(self, x: ca.SX) -> dict[str, ca.SX]:
        c = self.conditions
        sizes = {
            "plant": len(STATE_NAMES),
            "controller": len(self.controller.state_names),
            "lag": act.ROTORS if self.lag else 0,
            "lowpass": len(c.noise_channels) if self.lowpass else 0,
            "held": len(CONTROL_NAMES) if c.sampling is not None else 0,
            "delayed": len(STATE_NAMES) * (c.sampling.delay if c.sampling is not None else 0),
        }
        out, k = {}, 0
        for name, n in sizes.items():
            out[name] = x[k : k + n]
            k += n
        return out

    @staticmethod
    def _pack(parts: Mapping[str, ca.SX]) -> ca.SX:
        return ca.vertcat(*(parts[n] for n in ("plant", "controller", "lag", "lowpass", "held", "delayed")))

    def initial_extra(self, x_plant: np.ndarray, values: Mapping[str, Value]) -> np.ndarray:
        """Initial extra states: motors at the nominal hover thrust ``m g / 4`` (within the limits),
        low-pass outputs and delay line at the initial plant values, held control 0 (replaced at
        the first sample, ``t = 0``)."""
        out: list[float] = []
        if self.lag:
            hover = scalar(values["m"]) * scalar(values["g"]) / act.ROTORS
            out += [min(max(hover, scalar(values["T_min"])), scalar(values["T_max"]))] * act.ROTORS
        if self.lowpass:
            out += [float(x_plant[STATE_NAMES.index(n)]) for n in self.conditions.noise_channels]
        if self.conditions.sampling is not None:
            out += [0.0] * len(CONTROL_NAMES)
            out += list(x_plant) * self.conditions.sampling.delay
        return np.array(out)

    # ---- pieces -------------------------------------------------------------------------------
    def _nominal(self) -> PlantParams:
        return PlantParams.from_symbols(dict(self._sym))

    def _true_plant(self) -> PlantParams:
        s = dict(self._sym)
        for n in UNCERTAIN:
            if f"delta_{n}" in s:
                s[n] = s[n] * (1 + s[f"delta_{n}"])
        return PlantParams.from_symbols(s)

    def _noise(self, v: ca.SX) -> dict[str, ca.SX]:
        """``sigma xi`` of each noisy channel."""
        offset = 1 if self.conditions.sampling is not None else 0
        return {n: self._sym[f"sigma_{n}"] * v[offset + i] for i, n in enumerate(self.conditions.noise_channels)}

    def measurement(self, xp: ca.SX, xf: ca.SX, v: ca.SX) -> ca.SX:
        """The 12 measured plant states: noisy channels through the low-pass when there is one."""
        noise = self._noise(v)
        rows = []
        for i, n in enumerate(STATE_NAMES):
            if n not in noise:
                rows.append(xp[i])
            elif self.lowpass:
                rows.append(xf[self.conditions.noise_channels.index(n)])
            else:
                rows.append(xp[i] + noise[n])
        return ca.vertcat(*rows)

    def _lowpass_dot(self, xp: ca.SX, xf: ca.SX, v: ca.SX) -> ca.SX:
        if not self.lowpass:
            return ca.SX(0, 1)
        omega = 2 * math.pi * self._sym["f_lowpass"]
        noise = self._noise(v)
        return ca.vertcat(*(omega * (xp[STATE_NAMES.index(n)] + noise[n] - xf[i]) for i, n in enumerate(self.conditions.noise_channels)))

    def _law(self, measured: ca.SX, xc: ca.SX) -> ControlLaw:
        ctx = ControlContext(
            t=self.t,
            plant=PlantState.split(measured),
            pp=self._nominal(),
            gains=self._sym,
            ref=self.reference,
            ref_dot=self.reference_dot,
            smoothing=self._sym.get("delta", self.site_widths),
        )  # the sensitivity surrogate
        return evaluate_law(self.controller, ctx, xc)

    def _jump(self, parts: Mapping[str, ca.SX], measured: ca.SX, law: ControlLaw, v: ca.SX) -> dict[str, ca.SX]:
        """The state after a sample step's jump (unchanged when the clock ``v[0]`` is 0, else ``Ts``)."""
        period = v[0]
        clock = period > 0
        delayed = parts["delayed"]
        out = dict(parts)
        out["controller"] = ca.if_else(clock, parts["controller"] + period * law.state_dot, parts["controller"])
        out["held"] = ca.if_else(clock, law.u, parts["held"])
        if delayed.numel():
            out["delayed"] = ca.if_else(clock, ca.vertcat(measured, delayed[: -len(STATE_NAMES)]), delayed)
        return out

    def _actuate(self, u_cmd: ca.SX, xm: ca.SX) -> tuple[ca.SX, dict[str, ca.SX], ca.SX]:
        """Applied ``u``, the rotor signals and the motor-lag derivative, from the commanded ``u``."""
        if self.conditions.actuators is None:
            return u_cmd, {}, ca.SX(0, 1)
        pp = self._nominal()
        l_arm, c_drag = pp.xi2[0], pp.xi2[2]
        cmd = act.rotor_thrusts(u_cmd, l_arm, c_drag)
        limited = act.saturate(cmd, self._sym["T_min"], self._sym["T_max"])
        applied = xm if self.lag else limited
        lag_dot = (limited - xm) / self._sym["tau_motor"] if self.lag else ca.SX(0, 1)
        signals = {**dict(zip(act.ROTOR_NAMES, ca.vertsplit(applied))), **dict(zip(act.ROTOR_CMD_NAMES, ca.vertsplit(cmd)))}
        return act.generalised_inputs(applied, l_arm, c_drag), signals, lag_dot

    def step(self, dt: float) -> ca.Function:
        """``(x, t, p, w, v) -> (x_next, y)``: the jump, one RK4 step of ``ode`` (``v`` held), the signals."""
        x, t, p, w, v = (ca.SX.sym(n, self.ode.size_in(n)) for n in ("x", "t", "p", "w", "v"))
        x0 = self.reset(t, x, p, w, v) if self.reset is not None else x
        k1 = self.ode(t, x0, p, w, v)
        k2 = self.ode(t + dt / 2, x0 + dt / 2 * k1, p, w, v)
        k3 = self.ode(t + dt / 2, x0 + dt / 2 * k2, p, w, v)
        k4 = self.ode(t + dt, x0 + dt * k3, p, w, v)
        x_next = x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        outs = ca.cse([ca.densify(x_next), ca.densify(self.outputs(t, x, p, w, v))])
        n = 5 if v.numel() else 4  # no per-step input: the 4-input step of the idealised loop
        return ca.Function("rk4_step_y", [x, t, p, w, v][:n], outs, ["x", "t", "p", "w", "v"][:n], ["x_next", "y"])


def lumped_truth(xp: ca.SX, xp_dot: ca.SX, u_cmd: ca.SX, nominal: PlantParams) -> ca.SX:
    """The disturbance each ESO should estimate: the true accelerations minus the controller's
    model (nominal parameters, commanded ``u``), per channel (z, phi, theta, psi).

    With no uncertainty and no actuator limits it equals eq. (50)'s ``(d3, (d_j - dJ_i yddot_i) / J_i)``."""
    ctx = ControlContext(t=ca.SX(0), plant=PlantState.split(xp), pp=nominal, gains={}, ref=ca.SX(4, 1), ref_dot=ca.SX(4, 1))
    drift, gain = ctx.drift_and_gain()
    accel = ca.vertcat(xp_dot[5], xp_dot[9:12])
    return accel - drift - gain * u_cmd
