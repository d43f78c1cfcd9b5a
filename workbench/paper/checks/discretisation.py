"""Self-checks of the time discretisation: RK4's order on a smooth loop, and the paper study's dt.

``self.rk4_order``: the generated RK4 step has order 4 ± :data:`ORDER_BAND` where the right-hand side is
smooth (:func:`~workbench.analysis.discretisation.smooth_loop_order`).

``self.discretisation``: on the paper study, the observed order of Table 1's metrics and their
Richardson error at the study's dt (runs at dt, dt/2, dt/4); every metric's error must be below
:data:`RELATIVE_TOLERANCE` of its value, else the check fails (a study whose dt is too coarse).
"""

from __future__ import annotations

from dataclasses import replace

from workbench.analysis.discretisation import estimate_study, smooth_loop_order
from workbench.paper.checks.record import COUNTEREXAMPLE, DOMAIN, SAMPLES, SEED, SUMMARY, TOLERANCE, Check
from workbench.paper.checks.resources import Resources
from workbench.study.schema import SimulationSpec, load_study

# RK4's order 4, to this much: the observed order of a smooth loop at 50/25/12.5 ms is 4 + O(dt).
ORDER_BAND = 0.3
# 0.1 % of each Table 1 metric.  Why: the report compares ours with the paper as ratios printed to
# 0.01 (1 %), and a tuning or a controller comparison decides at about 1 %; an error ten times below
# that resolution cannot decide either.  Measured at the shipped dt = 1 ms: at most 8.2e-4 of the value
# (MAE ψ), so it holds; dt = 2 ms doubles the errors (first order) and fails (MAE θ 4.5e-3).  Not the last printed
# digit of Table 1 (5e-5 absolute): at 1 ms the angle errors are about 1e-3 deg, and meeting it would
# take dt ~ 50 µs (20x the steps); instead the tables print only the digits the error supports.
RELATIVE_TOLERANCE = 1e-3
# The closed loop whose simulation gives Table 1: ESOs (20)/(56), filters (32)/(61), laws (40)/(64).
LOOP_EQUATIONS: tuple[str, ...] = ("20", "32", "40", "56", "61", "64")


def check_rk4_order(res: Resources, dt: float = 0.05, expected: float = 4.0) -> Check:
    """The RK4 step's observed order on the smooth test loop is ``expected`` (4) ± ORDER_BAND."""
    e = smooth_loop_order("state", dt)
    q = e.observed_order
    ok = q is not None and abs(q - expected) <= ORDER_BAND
    return Check(
        "self.rk4_order",
        LOOP_EQUATIONS,
        "the RK4 step that integrates the loop converges at order 4 where the right-hand side is smooth (linear test loop)",
        "simulation",
        "holds" if ok else "fails",
        "self",
        {
            SUMMARY: f"observed order {'n/a' if q is None else f'{q:.3f}'} of x(T) (dt = {dt:g}, {dt / 2:g}, "
            f"{dt / 4:g} s), expected {expected:g} ± {ORDER_BAND:g}",
            "order": {k: f.order for k, f in e.fits.items()},
            "error": e.error,
            TOLERANCE: ORDER_BAND,
            DOMAIN: "damped oscillator x'' + 0.4 x' + x = sin(0.7 t), x(0) = 1, 10 s",
            SAMPLES: 3,
            SEED: None,
            COUNTEREXAMPLE: None if ok else {"observed_order": q},
        },
    )


def check_discretisation(
    res: Resources, dt: float | None = None, duration: float | None = None, tolerance: float = RELATIVE_TOLERANCE
) -> Check:
    """Observed order of Table 1's metrics on the paper study, and every error below ``tolerance`` x value.

    ``dt`` (default: the study's), ``duration`` (default: the study's): to test the check on a coarse step.
    """
    study = load_study(res.study_path)
    sim = study.simulation
    dt = sim.dt if dt is None else dt
    study = replace(study, simulation=SimulationSpec(sim.duration if duration is None else duration, dt))
    e = estimate_study(study)
    values = e.values[0]
    relative = {k: err / abs(values[k]) if values[k] else float("inf") for k, err in e.error.items()}
    bad = {k: r for k, r in relative.items() if r > tolerance}
    worst = max(relative, key=relative.__getitem__)
    q = e.observed_order
    flat = [k for k, f in e.fits.items() if not f.monotone]
    return Check(
        "self.discretisation",
        LOOP_EQUATIONS,
        f"at the study's dt every Table 1 metric's discretisation error is below {tolerance:g} of its value "
        "(Richardson from dt, dt/2, dt/4 with the observed order)",
        "simulation",
        "fails" if bad else "holds",
        "self",
        {
            SUMMARY: f"dt = {dt:g} s: observed order {'n/a' if q is None else f'{q:.2f}'}; largest error {worst} "
            f"{e.error[worst]:.1e} = {relative[worst]:.1e} of the value (tolerance {tolerance:g})"
            + (f"; not monotone: {', '.join(flat)}" if flat else ""),
            "observed_order": q,
            "order": {k: f.order for k, f in e.fits.items()},
            "error": e.error,
            "relative_error": relative,
            "values": dict(values),
            TOLERANCE: tolerance,
            DOMAIN: f"{res.study_path}, controller, T = {study.simulation.duration:g} s, dt = {dt:g}, {dt / 2:g}, {dt / 4:g} s",
            SAMPLES: 3,
            SEED: None,
            COUNTEREXAMPLE: bad or None,
        },
    )
