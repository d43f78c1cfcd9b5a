"""The requirements as CasADi expressions of a run's rows: for exact gradients and for batches.

Two uses of one set of definitions, each checked against the numpy reference definitions of
:mod:`workbench.analysis.requirements` (tests/test_requirements.py, to 1e-12):

- :func:`symbolic_requirement`: the families that are differentiable almost everywhere (max, RMS,
  total variation, ...), whose exact gradients the constrained refinement uses
  (:mod:`workbench.tuning.constraints`);
- :func:`graph_requirement`: every requirement a batched cost evaluation can compute inside its
  compiled graph (the symbolic families and the saturation fractions, which are counts of
  comparisons), so that a batch returns a few numbers per run instead of its trajectory rows
  (:class:`workbench.tuning.objective.CostModel`).  The rotor limits and the hover thrust are
  expressions of ``p``, so tuned limits and plant masses count.  A requirement the numpy definition
  may leave undefined (with a reason: overshoot without a set-point, a settling time) is not
  offered here; its rows are returned and the numpy definition applies.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np

from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.analysis.requirements import DEG_PER_RAD, MIXER_SIGNS, ROTOR_COMMANDS, ROTORS, family
from workbench.model.plant import TRACKED
from workbench.study.requirement_names import INPUTS, RequirementSettings

# The families with a CasADi definition (differentiable almost everywhere: max, RMS, total variation).
SYMBOLIC_FAMILIES: tuple[str, ...] = (
    "peak",
    "min",
    "rms",
    "tv",
    "peak_error_after",
    "steady_state_error",
    "eso_error_rms",
    "overshoot",
    "peak_tilt",
)


def is_symbolic(name: str) -> bool:
    """Whether ``name`` has a CasADi definition (usable with exact gradients in refinement)."""
    return family(name) in SYMBOLIC_FAMILIES and not name.endswith(".rotor")


def symbolic_requirement(
    name: str,
    t: np.ndarray,
    rows: Mapping[str, ca.MX],
    hover_thrust: ca.MX | float,
    e0: float | None = None,
    settings: RequirementSettings = RequirementSettings(),
) -> ca.MX:
    """The CasADi expression of ``name`` from the MX rows of :func:`signals_needed` (1 x N+1 each).

    ``overshoot`` needs the (gain-independent) initial error ``e0`` in display units.  Agrees with
    :func:`requirements` (tests/test_requirements.py).

    >>> y = ca.MX.sym("y", 1, 3); f = ca.Function("f", [y], [symbolic_requirement("peak.uF", np.arange(3.0), {"uF": y}, 0.0)])
    >>> float(f(ca.DM([[1, -4, 2]])))
    4.0
    """
    fam, _, ch = name.partition(".")
    t = np.asarray(t, dtype=float)
    duration = float(t[-1] - t[0])
    if fam == "peak_tilt":
        return ca.mmax(ca.acos(ca.cos(rows["phi"]) * ca.cos(rows["theta"]))) * DEG_PER_RAD
    if ch in INPUTS:
        u = rows[ch]
        if fam == "peak":
            return ca.mmax(ca.fabs(u))
        if fam == "min":
            return ca.mmin(u)
        if fam == "rms":
            return ca.sqrt(ca.sum2((u - (hover_thrust if ch == "uF" else 0.0)) ** 2) / u.shape[1])
        if fam == "tv":
            return ca.sum2(ca.fabs(u[:, 1:] - u[:, :-1])) / duration
    if fam == "eso_error_rms":
        o = rows[f"obs_err_{ch}"]
        return ca.sqrt(ca.sum2(o**2) / o.shape[1])
    if ch in TRACKED:
        e = DISPLAY_SCALE[ch] * rows[f"err_{ch}"]
        if fam == "peak_error_after":
            idx = np.flatnonzero(t >= t[0] + settings.after_time(duration)).tolist()
            return ca.mmax(ca.fabs(e[:, idx]))
        if fam == "steady_state_error":
            idx = np.flatnonzero(t >= t[-1] - settings.tail * duration).tolist()
            return ca.sum2(ca.fabs(e[:, idx])) / len(idx)
        if fam == "overshoot" and e0:
            return ca.fmax(0.0, ca.mmax(-e * float(np.sign(e0)))) / abs(e0)
    raise ValueError(f"{name}: no symbolic definition (only {', '.join(SYMBOLIC_FAMILIES)}, not .rotor)")


# Families :func:`graph_requirement` computes: the symbolic ones whose numpy definition is never
# undefined on a run (overshoot is, without a set-point), and the saturation fractions.
GRAPH_FAMILIES: tuple[str, ...] = ("peak", "min", "rms", "tv", "steady_state_error", "eso_error_rms", "peak_tilt", "saturation")


def is_graph(name: str, duration: float, settings: RequirementSettings) -> bool:
    """Whether :func:`graph_requirement` computes ``name`` (``peak_error_after`` only where its time
    lies inside the run, as the numpy definition requires).

    >>> is_graph("saturation.rotor", 30.0, RequirementSettings()), is_graph("settling_time.z", 30.0, RequirementSettings())
    (True, False)
    """
    if family(name) == "peak_error_after":
        return settings.after_time(duration) <= duration
    return family(name) in GRAPH_FAMILIES


def _count(mask: ca.MX) -> ca.MX:
    """The fraction of the columns of a 0/1 row ``mask`` that are 1."""
    return ca.sum2(mask) / mask.shape[1]


def _any(flags: list[ca.MX]) -> ca.MX:
    """Per column, whether any of the 0/1 (or counting) rows ``flags`` is non-zero."""
    return ca.sum1(ca.vertcat(*flags)) > 0


def _saturated(applied: ca.MX, commanded: ca.MX, tol: float) -> ca.MX:
    return ca.fabs(applied - commanded) > tol * ca.fmax(1.0, ca.fabs(commanded))


def graph_requirement(
    name: str,
    t: np.ndarray,
    rows: Mapping[str, ca.MX],
    hover_thrust: ca.MX | float,
    settings: RequirementSettings = RequirementSettings(),
    rotor_limits: tuple[ca.MX, ca.MX] | None = None,
) -> ca.MX:
    """The CasADi expression of ``name`` (:func:`is_graph`) from the MX rows (1 x N+1) that
    :func:`~workbench.analysis.requirements.signals_needed` names for it.

    ``rotor_limits``: ``(T_min, T_max)`` as expressions (entries of ``p``) when an ``[actuators]``
    section declares them; saturation then counts commands outside them, as
    :func:`workbench.analysis.requirements.requirements` with ``settings.rotor_limits`` does.

    >>> r = {n: ca.MX.sym(n, 1, 2) for n in (*ROTORS, *ROTOR_COMMANDS)}
    >>> f = ca.Function("f", list(r.values()), [graph_requirement("saturation.rotor", np.arange(2.0), r, 0.0,
    ...                 rotor_limits=(ca.MX(0.0), ca.MX(5.0)))])
    >>> float(f(*[ca.DM([[1.0, 1.0]])] * 4, ca.DM([[1.0, 6.0]]), *[ca.DM([[1.0, 1.0]])] * 3))
    0.5
    """
    fam, _, ch = name.partition(".")
    if ch == "rotor" and fam in ("peak", "min"):  # over all rotors and samples, signed
        rotors = ca.vertcat(*[rows[r] for r in ROTORS])
        return ca.mmax(rotors) if fam == "peak" else ca.mmin(rotors)
    if fam != "saturation":
        return symbolic_requirement(name, t, rows, hover_thrust, None, settings)
    commands = [rows[n] for n in ROTOR_COMMANDS] if all(n in rows for n in ROTOR_COMMANDS) else None
    if ch == "rotor":
        if commands is None:
            raise ValueError(f"{name}: needs the rotor commands {', '.join(ROTOR_COMMANDS)}")
        if rotor_limits is not None:
            lo, hi = rotor_limits
            flags = [(c < lo) + (c > hi) for c in commands]
        else:
            flags = [_saturated(rows[r], c, settings.saturation_tol) for r, c in zip(ROTORS, commands)]
        return _count(_any(flags))
    if rotor_limits is not None and commands is not None:  # the change clipping makes to u, through the mixer
        lo, hi = rotor_limits
        i = INPUTS.index(ch)
        change = sum(s * (ca.fmin(ca.fmax(c, lo), hi) - c) for s, c in zip(MIXER_SIGNS[i], commands) if s)
        return _count(ca.fabs(change) > settings.saturation_tol * ca.fmax(1.0, ca.fabs(rows[f"{ch}_cmd"])))
    return _count(_saturated(rows[ch], rows[f"{ch}_cmd"], settings.saturation_tol))
