"""The registry of checks (one tuple) and a run over it (a :class:`~workbench.paper.checks.result.CheckReport`)."""

from __future__ import annotations

import fnmatch
from collections.abc import Callable, Sequence

from workbench.errors import InputError
from workbench.paper.checks import (
    bounds,
    control_law,
    discretisation,
    lemma5,
    notes,
    observer,
    selfchecks,
    settling,
    settling_run,
    sliding,
    theorem1,
    theorem1_bound,
)
from workbench.paper.checks import filter as filt
from workbench.paper.checks.record import Check
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.result import CheckReport

CheckFn = Callable[[Resources], Check]

# (id, function): run in this order; every function takes the shared Resources only (defaults = the paper).
REGISTRY: tuple[tuple[str, CheckFn], ...] = (
    ("sliding.f2_closed_form", sliding.check_f2_closed_form),
    ("sliding.f2prime_closed_form", sliding.check_f2prime_closed_form),
    ("sliding.g_at_zero", sliding.check_g_jump),
    ("sliding.nonsingular", sliding.check_nonsingular),
    ("lemma4.fixed_time", lemma5.check_lemma4_fixed_time),
    ("lemma5.derivative", lemma5.check_derivative),
    ("lemma5.inequality", lemma5.check_inequality),
    ("lemma5.lemma1_step", lemma5.check_lemma1_step),
    ("observer.error_dynamics_21", observer.check_error_dynamics),
    ("observer.error_dynamics_57", observer.check_error_dynamics_attitude),
    ("theorem1.24_line2", theorem1.check_line2),
    ("theorem1.24_line3", theorem1.check_line3),
    ("theorem1.24_line4", theorem1.check_line4),
    ("theorem1.25", theorem1.check_charpoly),
    ("theorem1.26", theorem1.check_eigen_positive),
    ("theorem1.27", theorem1.check_rayleigh),
    ("theorem1.gain_condition", theorem1_bound.check_gain_condition),
    ("theorem1.28", theorem1_bound.check_28),
    ("theorem1.vdot_sign", theorem1_bound.check_vdot_sign),
    ("theorem1.29", theorem1_bound.check_29),
    ("theorem1.residual_set", theorem1_bound.check_residual_set),
    ("theorem1.30", theorem1_bound.check_30),
    ("filter.exponent_domain", filt.check_exponent_domain),
    ("filter.exact_convergence", filt.check_exact_convergence),
    ("theorem2.34", bounds.check_34),
    ("control_law.40", control_law.check_closed_loop),
    ("control_law.64", control_law.check_closed_loop_attitude),
    ("theorem2.41_line3", bounds.check_41_line3),
    ("theorem2.41_line4", bounds.check_41_line4),
    ("theorem2.42", bounds.check_42),
    ("theorem2.43", bounds.check_43),
    ("theorem2.44", bounds.check_44),
    ("theorem2.45", bounds.check_45),
    ("theorem2.46", bounds.check_46),
    ("remark2.48", bounds.check_48),
    ("remark2.49", bounds.check_49),
    ("settling.lemma1", settling.check_lemma1),
    ("settling.lemma2", settling.check_lemma2),
    ("settling.lemma3", settling.check_lemma3),
    ("settling.t4", settling.check_t4),
    ("settling.eso_theorem1", settling_run.check_eso_simulated),
    ("settling.eso_bound", settling_run.check_eso_bound),
    ("settling.fig6", settling_run.check_fig6),
    ("settling.theorem2", settling_run.check_theorem2_bound),
    ("settling.remark2", settling.check_remark2),
    ("notes.sqrt_reading", notes.check_sqrt_reading),
    ("notes.beta_reading", notes.check_beta_reading),
    ("notes.p2", notes.check_p2),
    ("notes.eso_states", notes.check_eso_states),
    ("notes.strictness", notes.check_strictness),
    ("notes.varsigma", notes.check_varsigma),
    ("notes.m1_min", notes.check_m1_min),
    ("notes.lemma_vdot", notes.check_lemma_vdot),
    ("self.nts_slope", sliding.check_slope_self),
    ("self.control_law", selfchecks.check_control_law),
    ("self.eso_in_loop", selfchecks.check_eso_in_loop),
    ("self.controller_states", selfchecks.check_states_in_loop),
    ("self.gain_rules", selfchecks.check_gain_rules),
    ("self.rk4_order", discretisation.check_rk4_order),
    ("self.discretisation", discretisation.check_discretisation),
)

# Which docs/paper-readings.md item each check answers (for the report).
NOTES_MAP: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "G(e): √(ρ + |atan e|) reading of (11), (15), (35), (51), (63)",
        ("notes.sqrt_reading", "lemma5.derivative", "theorem2.41_line4", "remark2.48"),
    ),
    ("f2 at x1 = 0 and the jump 4ζ√ρ of G", ("sliding.g_at_zero", "control_law.40", "control_law.64")),
    ("f2' uses ė = x2 − ẋ1d", ("sliding.f2prime_closed_form",)),
    ("(31) needs β = ẋ1d − l1 sig^c1(e_z1)", ("notes.beta_reading", "theorem2.34", "remark2.48")),
    ("(32)/(61): p2 = 2p1 − 1; β̇_f is the filter's right-hand side", ("notes.p2", "filter.exponent_domain", "control_law.40")),
    ("ESO: Z1 = s_x from measured states, Z2 = d3; Z4 lumps d_j and ΔJ_i ÿ_i", ("notes.eso_states", "self.eso_in_loop")),
    ("(22) ≥ vs (58) >", ("notes.strictness", "theorem1.26", "theorem1.gain_condition")),
    ("ς ≠ ζ in (42)-(46)", ("notes.varsigma", "theorem2.43")),
    ("M1's 'min' over a single expression", ("notes.m1_min",)),
    ("Lemmas 2, 3: V̇ on the left; Lemma 1: 0 < p < 1", ("notes.lemma_vdot", "settling.lemma1", "settling.lemma2")),
)


def select(patterns: Sequence[str] | None) -> tuple[tuple[str, CheckFn], ...]:
    """Registry entries whose id matches any glob pattern (all if none given)."""
    if not patterns:
        return REGISTRY
    return tuple((i, f) for i, f in REGISTRY if any(fnmatch.fnmatchcase(i, p) for p in patterns))


def run(
    resources: Resources, entries: Sequence[tuple[str, CheckFn]] = REGISTRY, progress: Callable[[str], None] | None = None
) -> CheckReport:
    """Every check of ``entries`` on ``resources``; a check that raises is recorded as an error (a bug of ours)."""
    checks, errors = [], []
    for cid, fn in entries:
        if progress is not None:
            progress(cid)
        try:
            c = fn(resources)
        except InputError:  # e.g. the study file: the user's input, reported by the CLI as such
            raise
        except Exception as exc:  # noqa: BLE001 -- a crashing check is a bug of ours: reported, never hidden
            errors.append((cid, f"{type(exc).__name__}: {exc}"))
            continue
        if c.id != cid:
            errors.append((cid, f"check returned id {c.id!r}"))
            continue
        checks.append(c)
    return CheckReport(tuple(checks), tuple(errors))
