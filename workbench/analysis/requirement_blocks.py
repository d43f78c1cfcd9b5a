"""The requirements of a block of runs at once (runs x N+1 rows, one run a row): the arithmetic of
:mod:`workbench.analysis.requirements` in one numpy call per family for the block, equal to it run by
run (tests/test_montecarlo_reduction.py).  The Monte Carlo reduces each evaluated block with it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.analysis.requirements import (
    AFTER_THE_END,
    BOUNDED_TILT_SQ,
    NO_INITIAL_ERROR,
    RISE_FROM,
    RISE_TO,
    ROTOR_COMMANDS,
    ROTORS,
    SETPOINT_TOL,
    TILT_BOUND_MARGIN,
    Requirement,
    clipped_input_saturation,
    crossing,
    hover_thrust,
    no_step,
    peak_tilt,
    rise_time,
    saturated,
    settings_of,
    settled_at,
    with_rotor_limits,
)
from workbench.model.plant import TRACKED
from workbench.study.requirement_names import INPUTS, NAMES, RequirementSettings

if TYPE_CHECKING:
    from workbench.study.build import Experiment


def requirements_of_runs(
    t: np.ndarray, signals: Mapping[str, np.ndarray], hover_thrust: float, settings: RequirementSettings = RequirementSettings()
) -> list[dict[str, Requirement]]:
    """:func:`requirements` of each run of a block: ``signals`` maps a row name to its values in every
    run (runs x N+1, one run a row).  The same arithmetic, in one numpy call per family for the block.

    >>> t = np.linspace(0, 1, 11); e = -np.exp(-np.outer([5.0, 4.0], t))
    >>> [round(r["settling_time.z"].value, 3) for r in requirements_of_runs(t, {"err_z": e}, 0.0)]
    [0.786, 0.981]
    """
    t = np.asarray(t, dtype=float)
    rows = {n: np.atleast_2d(np.asarray(v)) for n, v in signals.items()}
    out: list[dict[str, Requirement]] = [{} for _ in range(max((v.shape[0] for v in rows.values()), default=0))]

    def add(suffix: str, got: list[dict[str, Requirement]]) -> None:
        for o, g in zip(out, got, strict=True):
            o.update({f"{f}.{suffix}": r for f, r in g.items()})

    for c in TRACKED:
        if f"err_{c}" in rows:
            E = DISPLAY_SCALE[c] * np.asarray(rows[f"err_{c}"], dtype=float)
            add(c, _channel_block(t, E, rows.get(f"ref_{c}"), rows.get(f"obs_err_{c}"), settings))
    cmds = [rows[n] for n in ROTOR_COMMANDS] if set(ROTORS) <= set(rows) and set(ROTOR_COMMANDS) <= set(rows) else None
    clipping = cmds is not None and settings.rotor_limits is not None  # saturation.u: the clipped commands' (below)
    for u in INPUTS:
        if u in rows:
            commanded = None if clipping else rows.get(f"{u}_cmd")
            add(u, _input_block(t, np.asarray(rows[u], dtype=float), hover_thrust if u == "uF" else 0.0, commanded, settings))
    if set(ROTORS) <= set(rows):
        outside = None
        if clipping:
            assert cmds is not None and settings.rotor_limits is not None
            lo, hi = settings.rotor_limits
            outside = np.logical_or.reduce([(c < lo) | (c > hi) for c in cmds])  # (runs, N+1): a command beyond the limits
            unclipped = {f"saturation.{u}": Requirement(0.0) for u in INPUTS if f"{u}_cmd" in rows}  # clipping changes nothing
            for j, o in enumerate(out):
                if outside[j].any():
                    o.update(clipped_input_saturation({n: v[j] for n, v in rows.items()}, np.vstack([c[j] for c in cmds]), settings))
                else:
                    o.update(unclipped)
        add("rotor", _rotor_block([rows[n] for n in ROTORS], cmds, settings, outside))
    if {"phi", "theta"} <= set(rows):
        for o, v in zip(out, _peak_tilts(np.asarray(rows["phi"], dtype=float), np.asarray(rows["theta"], dtype=float)), strict=True):
            o["peak_tilt"] = Requirement(v)
    return [{n: o[n] for n in NAMES if n in o} for o in out]


def _peak_tilts(phi: np.ndarray, theta: np.ndarray) -> list[float]:
    """:func:`peak_tilt` of each row, on the samples where the peak can be: for |phi|, |theta| < pi/2,
    cos phi cos theta >= 1 - (phi^2 + theta^2)/2, so no sample with phi^2 + theta^2 below 2 (1 - c) is
    the least product, c the product at the largest phi^2 + theta^2 (the others: the exact definition)."""
    s = phi**2 + theta**2
    out = []
    for j, k in enumerate(np.argmax(s, axis=1).tolist()):
        near: slice | np.ndarray = slice(None)
        if s[j, k] < BOUNDED_TILT_SQ:  # not NaN either
            c = float(np.cos(phi[j, k]) * np.cos(theta[j, k]))
            near = np.flatnonzero(s[j] >= 2.0 * (1.0 - c) - TILT_BOUND_MARGIN)
        out.append(peak_tilt(phi[j, near], theta[j, near]))
    return out


def _first_true(mask: np.ndarray) -> np.ndarray:
    """Per row of a 2-D mask, the index of its first True, or -1."""
    i = np.argmax(mask, axis=1)
    return np.where(mask[np.arange(mask.shape[0]), i], i, -1)


def _last_true(mask: np.ndarray) -> np.ndarray:
    """Per row of a 2-D mask, the index of its last True, or -1."""
    i = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    return np.where(mask[np.arange(mask.shape[0]), i], i, -1)


def _columns(A: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``A[:, mask]`` with C-contiguous rows (a slice when ``mask`` is one run of True), so that a reduction
    along a row sums in the order of a 1-D array's (``A[:, mask]`` itself is laid out by columns)."""
    k = np.flatnonzero(mask)
    if k.size and k[-1] - k[0] + 1 == k.size:
        return A[:, k[0] : k[-1] + 1]
    return np.ascontiguousarray(A[:, mask])


def _channel_block(
    t: np.ndarray, E: np.ndarray, ref: np.ndarray | None, obs_err: np.ndarray | None, settings: RequirementSettings
) -> list[dict[str, Requirement]]:
    """:func:`channel_requirements` of each row of ``E`` (and of ``ref``, ``obs_err``)."""
    runs, e0 = E.shape[0], E[:, 0]
    moving = (
        np.zeros(runs, dtype=bool)
        if ref is None
        else np.ptp(ref, axis=1) > SETPOINT_TOL * np.fmax(1.0, np.max(np.abs(ref), axis=1))  # fmax: as max(1.0, nan)
    )
    step = np.flatnonzero(~moving & (e0 != 0.0))
    Es = E if step.size == runs else E[step]
    overshoot = np.max(-Es * np.sign(Es[:, :1]), axis=1)
    Q = 1.0 - Es / Es[:, :1]
    rise = _first_true(Q >= RISE_FROM), _first_true(Q >= RISE_TO)
    A = np.abs(E)
    width = settings.band * np.abs(e0)
    beyond = np.greater(A, width[:, None])  # outside the band
    outside = _last_true(beyond)
    duration = float(t[-1] - t[0])
    steady = np.mean(_columns(A, t >= t[-1] - settings.tail * duration), axis=1).tolist()
    after = t >= t[0] + settings.after_time(duration)
    peak_after = np.max(_columns(A, after), axis=1).tolist() if after.any() else None
    rms = None if obs_err is None else np.sqrt(np.mean(np.asarray(obs_err) ** 2, axis=1)).tolist()
    at_step = {int(j): i for i, j in enumerate(step)}
    out: list[dict[str, Requirement]] = []
    for j in range(runs):
        r: dict[str, Requirement] = {}
        why = no_step(bool(moving[j]), e0[j] == 0.0)
        if why is None:
            i = at_step[j]
            lo, hi = (None if k[i] < 0 else crossing(t, Q[i], level, int(k[i])) for k, level in zip(rise, (RISE_FROM, RISE_TO)))
            r["overshoot"] = Requirement(max(0.0, float(overshoot[i])) / abs(float(e0[j])))
            r["rise_time"] = rise_time(lo, hi)
        else:
            r["overshoot"] = r["rise_time"] = Requirement(None, why)
        last = None if outside[j] < 0 else int(outside[j])
        settled = settled_at(t, E[j], settings.band, float(width[j]), last) if e0[j] != 0.0 else Requirement(None, NO_INITIAL_ERROR)
        r["settling_time"] = settled
        r["steady_state_error"] = Requirement(steady[j])
        r["peak_error_after"] = Requirement(None, AFTER_THE_END) if peak_after is None else Requirement(peak_after[j])
        if rms is not None:
            r["eso_error_rms"] = Requirement(rms[j])
        out.append(r)
    return out


def _input_block(
    t: np.ndarray, U: np.ndarray, hover: float, commanded: np.ndarray | None, settings: RequirementSettings
) -> list[dict[str, Requirement]]:
    """:func:`input_requirements` of each row of ``U`` (and of ``commanded``)."""
    peak, low = np.max(np.abs(U), axis=1).tolist(), np.min(U, axis=1).tolist()
    rms = np.sqrt(np.mean((U - hover) ** 2, axis=1)).tolist()
    tv = (np.sum(np.abs(np.diff(U, axis=1)), axis=1) / (t[-1] - t[0])).tolist()
    sat = None if commanded is None else np.mean(saturated(U, commanded, settings.saturation_tol), axis=1).tolist()
    return [
        {
            "peak": Requirement(peak[j]),
            "min": Requirement(low[j]),
            "rms": Requirement(rms[j]),
            "tv": Requirement(tv[j]),
            **({} if sat is None else {"saturation": Requirement(sat[j])}),
        }
        for j in range(U.shape[0])
    ]


def _rotor_block(
    rotors: list[np.ndarray], commands: list[np.ndarray] | None, settings: RequirementSettings, outside: np.ndarray | None = None
) -> list[dict[str, Requirement]]:
    """:func:`rotor_requirements` of each run, ``rotors`` and ``commands`` one (runs x N+1) array per rotor;
    ``outside``: where some command is beyond the declared limits, if already known."""
    peak = np.max([np.max(r, axis=1) for r in rotors], axis=0).tolist()
    low = np.min([np.min(r, axis=1) for r in rotors], axis=0).tolist()
    sat = None
    if settings.rotor_limits is not None and commands is not None:
        lo, hi = settings.rotor_limits
        outside = np.logical_or.reduce([(c < lo) | (c > hi) for c in commands]) if outside is None else outside
        sat = np.mean(outside, axis=1).tolist()
    elif commands is not None:
        hit = [saturated(r, c, settings.saturation_tol) for r, c in zip(rotors, commands, strict=True)]
        sat = np.mean(np.logical_or.reduce(hit), axis=1).tolist()
    return [
        {"peak": Requirement(peak[j]), "min": Requirement(low[j]), **({} if sat is None else {"saturation": Requirement(sat[j])})}
        for j in range(len(peak))
    ]


def of_runs(exp: Experiment, t: np.ndarray, signals: Mapping[str, np.ndarray]) -> list[dict[str, Requirement]]:
    """:func:`of_run` of each run of a block (``signals``: row name -> runs x N+1, see :func:`requirements_of_runs`)."""
    return requirements_of_runs(t, signals, hover_thrust(exp), with_rotor_limits(settings_of(exp.study), exp.model.layout, exp.p))
