"""Requirements on a simulated trajectory: named metrics ``family.channel`` (overshoot, settling time, peaks, chattering, saturation ...).

The numpy functions here are the reference definitions; :func:`symbolic_requirement` gives the
differentiable ones as CasADi expressions (for gradient refinement under constraints) and agrees
with them to rounding.  Units as Table 1: errors in m and deg, inputs in N and N·m, times in s.
Every name and its exact definition: docs/requirements.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.model.actuators import PITCH_SIGNS, ROLL_SIGNS, ROTOR_CMD_NAMES, ROTOR_NAMES, YAW_SIGNS
from workbench.model.parameters import ParameterLayout, scalar
from workbench.model.plant import TRACKED
from workbench.simulation.result import Trajectory
from workbench.study.requirement_names import INPUTS, NAMES, RequirementSettings  # the vocabulary: below the study

# Named rows of one run: a mapping, or a simulated Trajectory (addressable by name, not a Mapping).
Signals = Mapping[str, np.ndarray] | Trajectory

if TYPE_CHECKING:
    from workbench.study.build import Experiment
    from workbench.study.schema import Study

ROTORS: tuple[str, ...] = ROTOR_NAMES
ROTOR_COMMANDS: tuple[str, ...] = ROTOR_CMD_NAMES
# rows of the "+" mixer of eq. (1) in the units of (uF, u1, u2, u3): F = ΣT, u1 = T2 − T4, ...
MIXER_SIGNS: tuple[tuple[int, ...], ...] = ((1, 1, 1, 1), ROLL_SIGNS, PITCH_SIGNS, YAW_SIGNS)
# Families whose value is best large: their Monte Carlo "worst" is the minimum.
LOWER_IS_WORSE: tuple[str, ...] = ("min",)
_CHANNEL_UNIT = {"z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}
_ACCEL_UNIT = {"z": "m/s^2", "phi": "rad/s^2", "theta": "rad/s^2", "psi": "rad/s^2"}
_INPUT_UNIT = {"uF": "N", "u1": "N·m", "u2": "N·m", "u3": "N·m", "rotor": "N"}
DEG_PER_RAD = 180.0 / math.pi
# Fraction of the 10 %-90 % rise (the usual definition of rise time).
RISE_FROM, RISE_TO = 0.1, 0.9
# A reference is a set-point when it moves less than this (relative to max(1, |r|)) over the run.
SETPOINT_TOL = 1e-12
# _peak_tilts' bound holds below (pi/2)^2 (rad^2; this keeps clear of it), and its rounding is far below the margin
BOUNDED_TILT_SQ = 2.0
TILT_BOUND_MARGIN = 1e-12
NO_INITIAL_ERROR = "no initial error to settle from"
AFTER_THE_END = "declared time is after the end of the run"


def family(name: str) -> str:
    """``"overshoot.z" -> "overshoot"``."""
    return name.partition(".")[0]


def unit(name: str) -> str:
    """Unit of a requirement, e.g. ``unit("peak.uF") == "N"``."""
    fam, _, ch = name.partition(".")
    if fam in ("overshoot", "saturation"):
        return "fraction"
    if fam in ("rise_time", "settling_time"):
        return "s"
    if fam in ("steady_state_error", "peak_error_after"):
        return _CHANNEL_UNIT[ch]
    if fam == "eso_error_rms":
        return _ACCEL_UNIT[ch]
    if fam == "tv":
        return f"{_INPUT_UNIT[ch]}/s"
    if fam == "peak_tilt":
        return "deg"
    return _INPUT_UNIT[ch]


@dataclass(frozen=True)
class Requirement:
    """One value, or ``None`` with the reason it is undefined."""

    value: float | None
    reason: str | None = None


def _first_crossing(t: np.ndarray, q: np.ndarray, level: float) -> float | None:
    k = np.flatnonzero(q >= level)
    return crossing(t, q, level, int(k[0])) if k.size else None


def crossing(t: np.ndarray, q: np.ndarray, level: float, i: int) -> float:
    """The time ``q`` reaches ``level``, interpolated into the sample before ``i`` (its first at or above)."""
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - q[i - 1]) / (q[i] - q[i - 1]) * (t[i] - t[i - 1]))


def settling_time(t: np.ndarray, e: np.ndarray, band: float) -> Requirement:
    """Time after which ``|e| <= band |e(0)|`` to the end (interpolated into the last sample outside).

    >>> t = np.linspace(0, 4, 5); round(settling_time(t, np.array([1, 0.5, 0.1, 0.01, 0.0]), 0.02).value, 3)
    2.889
    """
    e0 = abs(float(e[0]))
    if e0 == 0.0:
        return Requirement(None, NO_INITIAL_ERROR)
    width = band * e0
    outside = np.flatnonzero(np.abs(e) > width)
    return settled_at(t, e, band, width, int(outside[-1]) if outside.size else None)


def settled_at(t: np.ndarray, e: np.ndarray, band: float, width: float, i: int | None) -> Requirement:
    """The settling time of ``e`` whose last sample outside ``width`` is ``i`` (None: none outside)."""
    if i is None:
        return Requirement(0.0)
    if i == e.size - 1:
        return Requirement(None, f"did not settle within {band:.0%} by the end of the run")
    a, b = abs(float(e[i])), abs(float(e[i + 1]))
    return Requirement(float(t[i] + (a - width) / (a - b) * (t[i + 1] - t[i])))


def _step(ref: np.ndarray | None, e: np.ndarray) -> str | None:
    """Why the step-response measures are undefined, or None."""
    return no_step(ref is not None and bool(np.ptp(ref) > SETPOINT_TOL * max(1.0, float(np.max(np.abs(ref))))), e[0] == 0.0)


def no_step(moving: bool, flat: bool) -> str | None:
    """Why a channel has no step response (its reference ``moving``, or ``flat`` at the start), or None."""
    if moving:
        return "reference is not a set-point (it varies in time): no step response"
    if flat:
        return "reference equals the initial value: no step"
    return None


def channel_requirements(
    t: np.ndarray, e: np.ndarray, ref: np.ndarray | None, obs_err: np.ndarray | None, settings: RequirementSettings = RequirementSettings()
) -> dict[str, Requirement]:
    """The channel families of one channel's error ``e`` (display units), keyed by family.

    >>> t = np.linspace(0, 1, 3); sorted(channel_requirements(t, np.array([-1, 0.2, 0]), None, None))[0]
    'overshoot'
    """
    out: dict[str, Requirement] = {}
    why = _step(ref, e)
    if why is None:
        e0 = float(e[0])
        out["overshoot"] = Requirement(max(0.0, float(np.max(-e * np.sign(e0)))) / abs(e0))
        q = 1.0 - e / e0
        lo, hi = _first_crossing(t, q, RISE_FROM), _first_crossing(t, q, RISE_TO)
        out["rise_time"] = rise_time(lo, hi)
    else:
        out["overshoot"] = out["rise_time"] = Requirement(None, why)
    out["settling_time"] = settling_time(t, e, settings.band)
    duration = float(t[-1] - t[0])
    out["steady_state_error"] = Requirement(float(np.mean(np.abs(e[t >= t[-1] - settings.tail * duration]))))
    after = t >= t[0] + settings.after_time(duration)
    out["peak_error_after"] = Requirement(float(np.max(np.abs(e[after])))) if after.any() else Requirement(None, AFTER_THE_END)
    if obs_err is not None:
        out["eso_error_rms"] = Requirement(float(np.sqrt(np.mean(obs_err**2))))
    return out


def rise_time(lo: float | None, hi: float | None) -> Requirement:
    """The rise time from the crossings ``lo`` and ``hi`` of the step's RISE_FROM and RISE_TO fractions."""
    return Requirement(None, f"never reached {RISE_TO:.0%} of the step") if hi is None or lo is None else Requirement(hi - lo)


def input_requirements(
    t: np.ndarray, u: np.ndarray, hover: float, commanded: np.ndarray | None, settings: RequirementSettings = RequirementSettings()
) -> dict[str, Requirement]:
    """The input families of one input ``u`` (about its hover value ``hover`` for the RMS).

    >>> sorted(input_requirements(np.array([0.0, 1.0]), np.array([1.0, -2.0]), 0.0, None))
    ['min', 'peak', 'rms', 'tv']
    """
    out = {
        "peak": Requirement(float(np.max(np.abs(u)))),
        "min": Requirement(float(np.min(u))),
        "rms": Requirement(float(np.sqrt(np.mean((u - hover) ** 2)))),
        "tv": Requirement(float(np.sum(np.abs(np.diff(u))) / (t[-1] - t[0]))),
    }
    if commanded is not None:
        out["saturation"] = Requirement(float(np.mean(saturated(u, commanded, settings.saturation_tol))))
    return out


def clipped_input_saturation(signals: Signals, rotor_commands: np.ndarray, settings: RequirementSettings) -> dict[str, Requirement]:
    """``saturation.u`` with declared rotor limits: the fraction of time at which clipping the rotor
    commands to ``[T_min, T_max]`` changes input ``u`` (the mixer's rows of eq. (1), in the units of u).
    Applied and commanded inputs also differ under a motor lag, which is not saturation."""
    lo, hi = settings.rotor_limits or (-np.inf, np.inf)
    change = np.asarray(MIXER_SIGNS) @ (np.clip(rotor_commands, lo, hi) - rotor_commands)
    out, names = {}, set(_names(signals))
    for i, u in enumerate(INPUTS):
        if f"{u}_cmd" in names:
            sat = np.abs(change[i]) > settings.saturation_tol * np.maximum(1.0, np.abs(np.asarray(signals[f"{u}_cmd"])))
            out[f"saturation.{u}"] = Requirement(float(np.mean(sat)))
    return out


def saturated(applied: np.ndarray, commanded: np.ndarray, tol: float) -> np.ndarray:
    """Where the ``applied`` input differs from the ``commanded`` one by more than ``tol`` (relative, at least 1)."""
    return np.abs(applied - commanded) > tol * np.maximum(1.0, np.abs(commanded))


def rotor_requirements(
    rotors: np.ndarray, commands: np.ndarray | None, settings: RequirementSettings = RequirementSettings()
) -> dict[str, Requirement]:
    """``peak``, ``min`` and ``saturation`` over the rotors (rows of ``rotors``, N).

    >>> rotor_requirements(np.array([[1.0, 3.0], [2.0, 0.5]]), None)["peak"].value
    3.0
    """
    out = {"peak": Requirement(float(np.max(rotors))), "min": Requirement(float(np.min(rotors)))}
    if settings.rotor_limits is not None and commands is not None:
        lo, hi = settings.rotor_limits
        out["saturation"] = Requirement(float(np.mean(np.any((commands < lo) | (commands > hi), axis=0))))
    elif commands is not None:
        out["saturation"] = Requirement(float(np.mean(np.any(saturated(rotors, commands, settings.saturation_tol), axis=0))))
    return out


def peak_tilt(phi: np.ndarray, theta: np.ndarray) -> float:
    """``max arccos(cos phi cos theta)`` in deg.

    >>> round(peak_tilt(np.array([0.0, 0.1]), np.array([0.0, 0.0])), 4)
    5.7296
    """
    return float(np.max(np.arccos(np.clip(np.cos(phi) * np.cos(theta), -1.0, 1.0)))) * DEG_PER_RAD


def requirements(
    t: np.ndarray, signals: Signals, hover_thrust: float, settings: RequirementSettings = RequirementSettings()
) -> dict[str, Requirement]:
    """Every requirement whose signals are in ``signals`` (a :class:`Trajectory` works), in :data:`NAMES` order.

    ``signals`` needs ``err_c`` (rad for the angles, as simulated); ``ref_c``, ``obs_err_c``, the
    inputs, ``*_cmd``, ``rotor*``, ``phi``, ``theta`` are used when present.

    >>> t = np.linspace(0, 1, 11); s = {"err_z": -np.exp(-5 * t)}
    >>> round(requirements(t, s, 0.0)["settling_time.z"].value, 3)
    0.786
    """
    names = set(_names(signals))
    t = np.asarray(t, dtype=float)
    out: dict[str, Requirement] = {}
    for c in TRACKED:
        if f"err_{c}" not in names:
            continue
        got = channel_requirements(
            t,
            DISPLAY_SCALE[c] * np.asarray(signals[f"err_{c}"], dtype=float),
            np.asarray(signals[f"ref_{c}"]) if f"ref_{c}" in names else None,
            np.asarray(signals[f"obs_err_{c}"]) if f"obs_err_{c}" in names else None,
            settings,
        )
        out.update({f"{f}.{c}": r for f, r in got.items()})
    for u in INPUTS:
        if u in names:
            cmd = np.asarray(signals[f"{u}_cmd"]) if f"{u}_cmd" in names else None
            got = input_requirements(t, np.asarray(signals[u], dtype=float), hover_thrust if u == "uF" else 0.0, cmd, settings)
            out.update({f"{f}.{u}": r for f, r in got.items()})
    if set(ROTORS) <= names:
        cmds = np.vstack([signals[n] for n in ROTOR_COMMANDS]) if set(ROTOR_COMMANDS) <= names else None
        if cmds is not None and settings.rotor_limits is not None:
            out.update(clipped_input_saturation(signals, cmds, settings))
        got = rotor_requirements(np.vstack([signals[n] for n in ROTORS]), cmds, settings)
        out.update({f"{f}.rotor": r for f, r in got.items()})
    if {"phi", "theta"} <= names:
        out["peak_tilt"] = Requirement(peak_tilt(np.asarray(signals["phi"]), np.asarray(signals["theta"])))
    return {n: out[n] for n in NAMES if n in out}


def _names(signals: Signals) -> tuple[str, ...]:
    return tuple(signals.names) if isinstance(signals, Trajectory) else tuple(signals)


def values(reqs: Mapping[str, Requirement]) -> dict[str, float | None]:
    """The ``"requirements"`` JSON object: name -> value or null."""
    return {n: r.value for n, r in reqs.items()}


def notes(reqs: Mapping[str, Requirement]) -> dict[str, str]:
    """Why each null requirement is null (the ``"requirement_notes"`` JSON object)."""
    return {n: r.reason for n, r in reqs.items() if r.value is None and r.reason}


def signals_needed(names: tuple[str, ...]) -> tuple[str, ...]:
    """The trajectory rows the numpy definitions of ``names`` read (for a batched evaluation).

    >>> signals_needed(("overshoot.z", "peak.uF"))
    ('err_z', 'ref_z', 'uF')
    """
    rows: list[str] = []
    for n in names:
        fam, _, ch = n.partition(".")
        if n == "peak_tilt":
            new = ["phi", "theta"]
        elif ch == "rotor":
            new = [*ROTORS, *ROTOR_COMMANDS] if fam == "saturation" else list(ROTORS)
        elif ch in INPUTS:
            new = [ch, f"{ch}_cmd", *ROTOR_COMMANDS] if fam == "saturation" else [ch]
        elif fam == "eso_error_rms":
            new = [f"obs_err_{ch}"]
        else:
            new = [f"err_{ch}", f"ref_{ch}"]
        rows.extend(r for r in new if r not in rows)
    return tuple(rows)


def settings_of(study: Study) -> RequirementSettings:
    """The study's ``[tuning.requirements]`` settings, or the defaults."""
    return study.tuning.requirements if study.tuning is not None else RequirementSettings()


def with_rotor_limits(settings: RequirementSettings, layout: ParameterLayout, p: np.ndarray) -> RequirementSettings:
    """``settings`` with the rotor limits in ``p`` (entries ``T_min``, ``T_max`` of an ``[actuators]``
    section), so that saturation counts commands outside the limits, right under a motor lag too;
    ``settings`` itself when the layout has no limits.
    """
    if "T_min" not in layout.names or "T_max" not in layout.names:
        return settings
    v = layout.values(p)
    return dataclasses.replace(settings, rotor_limits=(scalar(v["T_min"]), scalar(v["T_max"])))


def hover_thrust_of(layout: ParameterLayout, p: np.ndarray) -> float:
    """``m g`` (N) of the plant in ``p``."""
    v = layout.values(p)
    return scalar(v["m"]) * scalar(v["g"])


def hover_thrust(exp: Experiment) -> float:
    """``m g`` of the experiment's plant (N)."""
    return hover_thrust_of(exp.model.layout, exp.p)


def rows_of(exp: Experiment) -> tuple[str, ...]:
    """Every row the requirements of ``exp``'s model read (for a batched evaluation)."""
    known = set(exp.model.state_names) | set(exp.model.signal_names)
    return tuple(r for r in signals_needed(NAMES) if r in known)


def of_run(exp: Experiment, t: np.ndarray, signals: Signals) -> dict[str, Requirement]:
    """The requirements of one run of ``exp`` (its study's settings, its plant's hover thrust)."""
    return requirements(t, signals, hover_thrust(exp), with_rotor_limits(settings_of(exp.study), exp.model.layout, exp.p))


def summary(runs: Sequence[Mapping[str, float | None]]) -> dict[str, dict[str, float | None]]:
    """mean, std and worst of each requirement over runs (worst: max, or min for ``min.*``); a
    requirement null in some run is summarised over the others, ``undefined`` counts those.

    >>> summary([{"peak.uF": 1.0}, {"peak.uF": 3.0}])["peak.uF"]["worst"]
    3.0
    """
    out: dict[str, dict[str, float | None]] = {}
    for name in runs[0] if runs else {}:
        v = np.array([r[name] for r in runs if r.get(name) is not None], dtype=float)
        worst = (float(v.min()) if family(name) in LOWER_IS_WORSE else float(v.max())) if v.size else None
        out[name] = {
            "mean": float(v.mean()) if v.size else None,
            "std": float(v.std(ddof=1)) if v.size > 1 else (0.0 if v.size else None),
            "worst": worst,
            "undefined": int(len(runs) - v.size),
        }
    return out
