"""Flight conditions inside the closed loop: actuators, sampled control, sensor noise, plant uncertainty.

Each condition is optional; :class:`FlightConditions` with every field None is never built
(the study's field is None then, and the closed loop is the idealised one, bit for bit).

One step of length ``dt`` of the loop under conditions, ``step(x, t, p, w, v) -> (x_next, y)``:

* the *physical* part (plant, motor lag, sensor low-pass) is integrated by classical RK4;
* the controller either runs continuously (no ``[sampling]``: its law is part of the RK4 stages,
  as in the idealised loop) or, with ``[sampling]``, once per sample period ``Ts = M dt``: on a
  sample step (``v[0] = 1``, the sample clock) it reads the (delayed) measurement, its states
  advance by one forward-Euler step of length ``Ts`` (a discrete-time controller), and its
  control is held (zero-order hold, a state) until the next sample.  The clock row of ``V``
  holds ``Ts`` at a sample step and 0 elsewhere, so the rate is data: one compiled step serves
  every rate;
* the measurement of a noisy channel is ``x + sigma xi_k`` (``xi_k`` the channel's entry of
  ``v``, a standard normal draw held over step ``k``), optionally through an analogue
  first-order low-pass (a state, integrated with the plant: an anti-aliasing filter);
* the commanded ``u`` goes through the mixer (:mod:`workbench.model.actuators`), per-rotor
  saturation and, optionally, a first-order motor lag; the plant sees the applied thrusts;
* the plant uses ``m (1 + delta_m)``, ``J_i (1 + delta_Ji)``, ``k_i (1 + delta_ki)`` for every
  uncertain parameter, the controller the nominal values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.control.base import ESTIMATE, ControlContext, ControlLaw, Controller
from workbench.model import actuators as act
from workbench.model.parameters import Interval, ParamSpec
from workbench.model.plant import (
    CONTROL_NAMES,
    DISTURBANCE_NAMES,
    STATE_NAMES,
    TRACKED,
    PlantParams,
    PlantState,
    plant_rhs,
)

# Unit of each plant state, for the noise standard deviations.
STATE_UNITS: dict[str, str] = {
    **dict.fromkeys(("x", "y", "z"), "m"), **dict.fromkeys(("xdot", "ydot", "zdot"), "m/s"),
    **dict.fromkeys(("phi", "theta", "psi"), "rad"), **dict.fromkeys(("phidot", "thetadot", "psidot"), "rad/s"),
}
UNCERTAIN: tuple[str, ...] = ("m", "J1", "J2", "J3", "k1", "k2", "k3", "k4", "k5", "k6")
DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal")
# A normal draw is truncated at this many standard deviations, so a declared std below
# 100 % / NORMAL_TRUNCATION keeps every drawn parameter positive.
NORMAL_TRUNCATION = 3.0
CLOCK = "clock"
# |1 / (rate dt) - M| below this (relative) counts as a whole number of steps (float round-off).
RATIO_TOLERANCE = 1e-9
COMMAND_NAMES = tuple(f"{n}_cmd" for n in CONTROL_NAMES)
# Independent random streams of one run seed (the disturbance draws use the seed alone).
NOISE_STREAM, PLANT_STREAM = 1, 2
_NOMINAL_SOURCE = "[sensors]"
RELATIVE = Interval(lo=-1.0)  # a relative deviation above -100 % keeps the parameter positive


@dataclass(frozen=True)
class Actuators:
    """Per-rotor limits (N) and the optional motor time constant (s); their values go into ``p``."""

    T_min: float
    T_max: float
    tau: float | None = None


@dataclass(frozen=True)
class Sampling:
    """Controller rate (Hz) with zero-order hold, and a measurement delay in samples."""

    rate: float
    delay: int = 0

    def ratio(self, dt: float) -> int:
        """Steps per sample period ``M = 1 / (rate dt)``; ValueError if it is not a whole number.

        >>> Sampling(500.0).ratio(0.001)
        2
        """
        m = 1.0 / (self.rate * dt)
        if abs(m - round(m)) > RATIO_TOLERANCE * max(1.0, m) or round(m) < 1:
            raise ValueError(f"1 / (rate dt) = {m:.6g} must be a whole number of steps")
        return round(m)


@dataclass(frozen=True)
class Sensors:
    """White measurement noise: standard deviation per plant state (its unit), optional low-pass (Hz)."""

    std: Mapping[str, float]
    cutoff: float | None = None
    seed: int = 0

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(n for n in STATE_NAMES if n in self.std)


@dataclass(frozen=True)
class Uncertainty:
    """Relative spread (percent) of each uncertain plant parameter: ``{name: (distribution, percent)}``."""

    spread: Mapping[str, tuple[str, float]]

    def deviations(self, seed: int) -> dict[str, float]:
        """One draw of the relative deviations ``delta_<name>``, reproducible from ``seed``.

        >>> d = Uncertainty({"m": ("uniform", 10.0)}).deviations(3)
        >>> -0.1 <= d["delta_m"] <= 0.1
        True
        """
        rng = np.random.default_rng([int(seed), PLANT_STREAM])
        out = {}
        for name in UNCERTAIN:
            if name not in self.spread:
                continue
            kind, pct = self.spread[name]
            z = rng.uniform(-1.0, 1.0) if kind == "uniform" else _truncated_normal(rng)
            out[f"delta_{name}"] = pct / 100.0 * z
        return out


def _truncated_normal(rng: np.random.Generator) -> float:
    while True:
        z = float(rng.standard_normal())
        if abs(z) <= NORMAL_TRUNCATION:
            return z


@dataclass(frozen=True)
class FlightConditions:
    """The declared conditions (each None when its section is absent)."""

    actuators: Actuators | None = None
    sampling: Sampling | None = None
    sensors: Sensors | None = None
    uncertainty: Uncertainty | None = None

    @property
    def noise_channels(self) -> tuple[str, ...]:
        return () if self.sensors is None else self.sensors.channels

    @property
    def input_names(self) -> tuple[str, ...]:
        """Rows of the per-step input ``V``: the sample clock, then one standard normal per noisy channel."""
        clock = (CLOCK,) if self.sampling is not None else ()
        return clock + tuple(f"noise[{n}]" for n in self.noise_channels)

    def specs(self) -> tuple[ParamSpec, ...]:
        """Entries of ``p`` the conditions add (present only for a declared section)."""
        out: list[ParamSpec] = []
        if self.actuators is not None:
            lo, hi = act.LIMIT_SPECS
            out += [_default(lo, self.actuators.T_min), _default(hi, self.actuators.T_max)]
            if self.actuators.tau is not None:
                out.append(_default(act.LAG_SPEC, self.actuators.tau))
        if self.sensors is not None:
            for n in self.noise_channels:
                out.append(ParamSpec(f"sigma_{n}", self.sensors.std[n], STATE_UNITS[n], Interval(lo=0.0, lo_open=False),
                                     f"standard deviation of the measurement noise on {n}", _NOMINAL_SOURCE))
            if self.sensors.cutoff is not None:
                out.append(ParamSpec("f_lowpass", self.sensors.cutoff, "Hz", Interval(lo=0.0),
                                     "cut-off of the sensors' first-order low-pass", _NOMINAL_SOURCE))
        if self.uncertainty is not None:
            for n in UNCERTAIN:
                if n in self.uncertainty.spread:
                    out.append(ParamSpec(f"delta_{n}", 0.0, "1", RELATIVE,
                                         f"relative deviation of the true {n} from its nominal value", "[uncertainty]"))
        return tuple(out)

    def inputs(self, steps: int, dt: float, seed: int | None = None) -> np.ndarray:
        """``V`` (nv x (steps + 1)): the sample clock (``Ts`` at a sample step, else 0) and the noise draws
        of ``seed`` (default: the sensors' seed).

        >>> FlightConditions(sampling=Sampling(500.0)).inputs(4, 0.001)
        array([[0.002, 0.   , 0.002, 0.   , 0.002]])
        """
        rows = []
        if self.sampling is not None:
            ratio = self.sampling.ratio(dt)
            rows.append(np.where(np.arange(steps + 1) % ratio == 0, 1.0 / self.sampling.rate, 0.0))
        if self.noise_channels:
            assert self.sensors is not None
            rng = np.random.default_rng([int(self.sensors.seed if seed is None else seed), NOISE_STREAM])
            rows.extend(rng.standard_normal((len(self.noise_channels), steps + 1)))
        return np.vstack(rows) if rows else np.zeros((0, steps + 1))


def _default(spec: ParamSpec, value: float) -> ParamSpec:
    return ParamSpec(spec.name, value, spec.unit, spec.interval, spec.description, spec.source, spec.per_axis)


@dataclass(frozen=True)
class FlightModel:
    """The closed loop under ``conditions`` as a hybrid system of named Functions of ``(t, x, p, w, v)``.

    ``reset`` is the sample-step jump (identity unless the clock ``v[0]`` is ``Ts > 0``; None without ``[sampling]``):
    the controller reads the (delayed) measurement, its states advance by ``Ts`` (forward Euler),
    the held control takes the new command, the delay line shifts.  ``ode`` is the continuous
    part: plant, motor lag and low-pass; without ``[sampling]`` also the controller (its law in
    every RK4 stage), with it the controller frozen and ``u`` the held control.  ``outputs``: the
    signals at the start of a step (after the jump)."""

    controller: Controller
    conditions: FlightConditions
    t: ca.SX
    w: ca.SX
    reference: ca.SX
    reference_dot: ca.SX
    disturbance: ca.SX
    base_specs: tuple[ParamSpec, ...]
    layout_specs: tuple[ParamSpec, ...] = field(init=False)
    state_names: tuple[str, ...] = field(init=False)
    signal_names: tuple[str, ...] = field(init=False)
    ode: ca.Function = field(init=False)
    reset: ca.Function | None = field(init=False)
    outputs: ca.Function = field(init=False)
    _sym: Mapping[str, ca.SX] = field(init=False, repr=False, compare=False)  # named entries of the symbolic p

    def __post_init__(self) -> None:
        c, ctrl = self.conditions, self.controller
        specs = self.base_specs + c.specs()
        object.__setattr__(self, "layout_specs", specs)
        extra = self._extra_states()
        states = STATE_NAMES + ctrl.state_names + extra
        object.__setattr__(self, "state_names", states)
        x = ca.SX.sym("x", len(states))
        p = ca.SX.sym("p", sum(s.size for s in specs))
        v = ca.SX.sym("v", len(c.input_names))
        sym, k = {}, 0
        for s in specs:
            sym[s.name] = p[k: k + s.size]
            k += s.size
        object.__setattr__(self, "_sym", sym)
        parts = self._split(x)
        ins, in_names = [self.t, x, p, self.w, v], ["t", "x", "p", "w", "v"]
        sampled = c.sampling is not None

        measured = self.measurement(parts["plant"], parts["lowpass"], v)
        used = parts["delayed"][-len(STATE_NAMES):] if parts["delayed"].numel() else measured
        law = self._law(used, parts["controller"])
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
            rows.update(zip(_channels(prefix), ca.vertsplit(vec)))
        rows.update(zip(DISTURBANCE_NAMES, ca.vertsplit(self.disturbance)))
        rows.update(zip(_channels("dist"), ca.vertsplit(truth)))
        rows.update(zip(_channels("obs_err"), ca.vertsplit(law.signals[ESTIMATE] - truth)))
        for name, vec in law.signals.items():
            rows.update(zip(_channels(name), ca.vertsplit(vec)))
        rows.update(zip(COMMAND_NAMES, ca.vertsplit(u_cmd)))
        rows.update(rotors)
        outputs = ca.Function("outputs", ins, [ca.vertcat(*rows.values())], in_names, ["y"])
        for f in (ode, outputs, *([reset] if reset is not None else [])):
            assert not f.has_free(), f"{f.name()} has free symbols: {f.free_sx()}"
        object.__setattr__(self, "signal_names", tuple(rows))
        object.__setattr__(self, "ode", ode)
        object.__setattr__(self, "reset", reset)
        object.__setattr__(self, "outputs", outputs)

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
        sizes = {"plant": len(STATE_NAMES), "controller": len(self.controller.state_names),
                 "lag": act.ROTORS if self.lag else 0, "lowpass": len(c.noise_channels) if self.lowpass else 0,
                 "held": len(CONTROL_NAMES) if c.sampling is not None else 0,
                 "delayed": len(STATE_NAMES) * (c.sampling.delay if c.sampling is not None else 0)}
        out, k = {}, 0
        for name, n in sizes.items():
            out[name] = x[k: k + n]
            k += n
        return out

    @staticmethod
    def _pack(parts: Mapping[str, ca.SX]) -> ca.SX:
        return ca.vertcat(*(parts[n] for n in ("plant", "controller", "lag", "lowpass", "held", "delayed")))

    def initial_extra(self, x_plant: np.ndarray, values: Mapping[str, float]) -> np.ndarray:
        """Initial extra states: motors at the nominal hover thrust ``m g / 4`` (within the limits),
        low-pass outputs and delay line at the initial plant values, held control 0 (replaced at
        the first sample, ``t = 0``)."""
        out: list[float] = []
        if self.lag:
            hover = float(values["m"]) * float(values["g"]) / act.ROTORS
            out += [min(max(hover, float(values["T_min"])), float(values["T_max"]))] * act.ROTORS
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
        return ca.vertcat(*(omega * (xp[STATE_NAMES.index(n)] + noise[n] - xf[i])
                            for i, n in enumerate(self.conditions.noise_channels)))

    def _law(self, measured: ca.SX, xc: ca.SX) -> ControlLaw:
        ctx = ControlContext(t=self.t, plant=PlantState.split(measured), pp=self._nominal(), gains=self._sym,
                             ref=self.reference, ref_dot=self.reference_dot,
                             smoothing=self._sym.get("delta"))  # the sensitivity surrogate, when present
        return self.controller.law(ctx, xc)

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
        signals = {**dict(zip(act.ROTOR_NAMES, ca.vertsplit(applied))),
                   **dict(zip(act.ROTOR_CMD_NAMES, ca.vertsplit(cmd)))}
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


def _channels(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{c}" for c in TRACKED)


def lumped_truth(xp: ca.SX, xp_dot: ca.SX, u_cmd: ca.SX, nominal: PlantParams) -> ca.SX:
    """The disturbance each ESO should estimate: the true accelerations minus the controller's
    model (nominal parameters, commanded ``u``), per channel (z, phi, theta, psi).

    With no uncertainty and no actuator limits it equals eq. (50)'s ``(d3, (d_j - dJ_i yddot_i) / J_i)``."""
    ctx = ControlContext(t=ca.SX(0), plant=PlantState.split(xp), pp=nominal, gains={}, ref=ca.SX(4, 1),
                         ref_dot=ca.SX(4, 1))
    drift, gain = ctx.drift_and_gain()
    accel = ca.vertcat(xp_dot[5], xp_dot[9:12])
    return accel - drift - gain * u_cmd
