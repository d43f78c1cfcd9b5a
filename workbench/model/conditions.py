"""Flight conditions of a study: actuators, sampled control, sensor noise, plant uncertainty.

Each is optional (none at all: the idealised loop, bit for bit).  This module declares them and
their draws, including the per-step input ``V`` (the sample clock: ``Ts`` on a sample step, else 0;
the noise draws); the loop that runs under them is :class:`workbench.loop.hybrid.FlightModel`.
Semantics: docs/flight-conditions.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from workbench.model import actuators as act
from workbench.model.parameters import Interval, ParamSpec
from workbench.model.plant import (
    CONTROL_NAMES,
    STATE_NAMES,
)

# Unit of each plant state, for the noise standard deviations.
STATE_UNITS: dict[str, str] = {
    **dict.fromkeys(("x", "y", "z"), "m"),
    **dict.fromkeys(("xdot", "ydot", "zdot"), "m/s"),
    **dict.fromkeys(("phi", "theta", "psi"), "rad"),
    **dict.fromkeys(("phidot", "thetadot", "psidot"), "rad/s"),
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
# Classical RK4 is stable on x' = -x / T for dt / T up to this (the real-axis end of its stability
# region, Hairer & Wanner, Solving ODEs II, IV.2); a motor lag or a low-pass beyond it blows up.
RK4_REAL_STABILITY = 2.785
ROTORS = 4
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
                out.append(
                    ParamSpec(
                        f"sigma_{n}",
                        self.sensors.std[n],
                        STATE_UNITS[n],
                        Interval(lo=0.0, lo_open=False),
                        f"standard deviation of the measurement noise on {n}",
                        _NOMINAL_SOURCE,
                    )
                )
            if self.sensors.cutoff is not None:
                out.append(
                    ParamSpec(
                        "f_lowpass",
                        self.sensors.cutoff,
                        "Hz",
                        Interval(lo=0.0),
                        "cut-off of the sensors' first-order low-pass",
                        _NOMINAL_SOURCE,
                    )
                )
        if self.uncertainty is not None:
            for n in UNCERTAIN:
                if n in self.uncertainty.spread:
                    out.append(
                        ParamSpec(
                            f"delta_{n}", 0.0, "1", RELATIVE, f"relative deviation of the true {n} from its nominal value", "[uncertainty]"
                        )
                    )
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


def stiffness_rule(rate: float, dt: float, what: str) -> str | None:
    """Why a first-order state of ``rate`` (1/s) cannot run under RK4 at ``dt``, or None.

    >>> stiffness_rule(1e9, 0.001, "1 / tau") is not None, stiffness_rule(50.0, 0.001, "1 / tau")
    (True, None)
    """
    if not rate * dt > RK4_REAL_STABILITY:  # also a dt not known yet (nan)
        return None
    return f"{what} = {rate:.4g} 1/s is beyond RK4's stability at dt = {dt:g} s (needs {what} * dt <= {RK4_REAL_STABILITY})"


def hover_rule(actuators: Actuators, m: float, g: float) -> str | None:
    """Why the rotors cannot hold the vehicle (4 T_max < m g), or None.

    >>> hover_rule(Actuators(0.0, 1e-300), 1.1, 9.81)
    '4 T_max = 4e-300 N is below the weight m g = 10.79 N: the vehicle cannot hover'
    """
    if ROTORS * actuators.T_max >= m * g:
        return None
    return f"{ROTORS} T_max = {ROTORS * actuators.T_max:.4g} N is below the weight m g = {m * g:.4g} N: the vehicle cannot hover"


def horizon_rules(conditions: FlightConditions, duration: float) -> list[tuple[str, str]]:
    """``(field, rule)`` of every condition the run of ``duration`` (s) cannot show: a sample period
    or a measurement delay not shorter than the run.

    >>> horizon_rules(FlightConditions(sampling=Sampling(1000.0, delay=100)), 0.05)
    [('sampling.delay', '100 samples = 0.1 s at 1000 Hz is not shorter than the run (0.05 s)')]
    """
    s = conditions.sampling
    if s is None:
        return []
    period, run = 1.0 / s.rate, f"the run ({duration:g} s)"
    if period >= duration:
        return [("sampling.rate", f"{s.rate:g} Hz samples every {period:g} s, not within {run}: needs rate > 1 / duration")]
    if s.delay * period >= duration:
        return [("sampling.delay", f"{s.delay} samples = {s.delay * period:g} s at {s.rate:g} Hz is not shorter than {run}")]
    return []
