"""Discretisation error of every reported metric: runs at dt/2 and dt/4, Richardson with the observed order.

Fixed-step RK4 has a global error ``C dt^q``; for a metric ``m`` computed at ``dt``,
``dt/2`` and ``dt/4`` the differences ``d1 = m(dt) - m(dt/2)`` and ``d2 = m(dt/2) - m(dt/4)``
give the observed order ``q = log2(d1 / d2)`` and the error of the reported value
``m(dt) - m(0) = d1 r / (r - 1)`` with ``r = d1 / d2 = 2^q`` (Richardson).  When the
differences do not shrink monotonically (``d1``, ``d2`` of opposite sign or ``|d2| >= |d1|``)
the asymptotic regime is not reached: the estimate falls back to the plain ``|d1|`` and
says so (``monotone`` false, no order for that metric).

On the paper study the order is 1, not 4.  :func:`smooth_loop_order` shows the same RK4 step at
order 4 on a smooth loop, and Table 1's metric (the mean over the N+1 grid points) at order 1 there
too: that quadrature is most of the error (:func:`trapezoid_metrics`, the remedy, an option).  What
remains comes from the ``sign`` and ``|x|^b`` terms evaluated inside the RK4 stages, whose arguments
change sign in up to 31 % of the steps (:func:`switching_fraction`).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.analysis.metrics import metrics_from_errors, tracking_errors
from workbench.analysis.run import RunResult
from workbench.simulation.rk4 import rk4_step
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import SimulationSpec, Study

# dt, dt/2, dt/4: two differences, the fewest that give an order and an error; dt/8 would
# cost 8x the reported run again for a check the test suite makes (tests/test_discretisation.py).
REFINEMENTS: tuple[int, ...] = (1, 2, 4)
# Monte Carlo: the estimate is made on this many runs (the first run seeds), not on all of them:
# the error is a property of the scheme and the loop, which the draws change little, and 3 runs
# at dt/2 and dt/4 cost 3 x 6 = 18 runs' work instead of 6 x the whole batch.
REPRESENTATIVE_RUNS = 3
# Table 1's metrics, the keys of ``family.channel`` (docs/core.md section 4).
TABLE1_FAMILIES: tuple[str, ...] = ("rmse", "mae")

Metrics = Mapping[str, Mapping[str, float]]  # family -> channel -> value
DISCRETISATION_HELP = (
    "also run at dt/2 and dt/4: the observed order and an error estimate beside every metric "
    "(two more step libraries to compile, cached; about 6x the simulation's steps)"
)


def flatten(metrics: Metrics) -> dict[str, float]:
    """``{"rmse": {"z": v}}`` -> ``{"rmse.z": v}`` (Table 1's families only).

    >>> flatten({"rmse": {"z": 0.5}, "mae": {"z": 0.1}})
    {'rmse.z': 0.5, 'mae.z': 0.1}
    """
    return {f"{fam}.{ch}": float(v) for fam in TABLE1_FAMILIES if fam in metrics for ch, v in metrics[fam].items()}


@dataclass(frozen=True)
class Richardson:
    """The error of ``values[0]`` from runs at dt, dt/2, dt/4: order (None if not monotone), error, signed bias."""

    order: float | None
    error: float  # |m(dt) - m(0)|, estimated
    bias: float  # m(dt) - m(0), estimated (signed)
    monotone: bool


def richardson(values: Sequence[float]) -> Richardson:
    """Observed order and Richardson error of ``values[0]``; ``values`` at dt, dt/2, dt/4.

    >>> r = richardson([1.0 + 0.1, 1.0 + 0.05, 1.0 + 0.025])  # first order: error = 2 d1
    >>> round(r.order, 6), round(r.error, 6)
    (1.0, 0.1)
    >>> richardson([1.0, 1.1, 1.0]).monotone  # not shrinking: the plain difference, flagged
    False
    """
    if len(values) != len(REFINEMENTS):
        raise ValueError(f"need {len(REFINEMENTS)} values (dt, dt/2, dt/4), got {len(values)}")
    v0, v1, v2 = (float(v) for v in values)
    d1, d2 = v0 - v1, v1 - v2
    if d1 == 0.0 and d2 == 0.0:
        return Richardson(order=None, error=0.0, bias=0.0, monotone=True)
    if d2 == 0.0 or d1 * d2 < 0 or abs(d2) >= abs(d1):
        return Richardson(order=None, error=abs(d1), bias=d1, monotone=False)
    r = d1 / d2
    bias = d1 * r / (r - 1.0)
    return Richardson(order=math.log2(r), error=abs(bias), bias=bias, monotone=True)


@dataclass(frozen=True)
class Estimate:
    """Discretisation error of every metric of one run; ``values[k]`` are the metrics at ``dt / REFINEMENTS[k]``."""

    dt: float
    values: tuple[Mapping[str, float], ...]
    fits: Mapping[str, Richardson]
    note: str = ""

    @property
    def error(self) -> dict[str, float]:
        return {k: f.error for k, f in self.fits.items()}

    @property
    def observed_order(self) -> float | None:
        """Median of the per-metric orders over the metrics that converge monotonically (None if none does)."""
        orders = [f.order for f in self.fits.values() if f.order is not None]
        return statistics.median(orders) if orders else None

    def line(self) -> str:
        """One line for the terminal: the order and the largest error."""
        q = self.observed_order
        key = max(self.fits, key=lambda k: self.fits[k].error)
        flat = [k for k, f in self.fits.items() if not f.monotone]
        return (
            f"discretisation: observed order {'n/a' if q is None else f'{q:.2f}'} (dt, dt/2, dt/4 = "
            f"{self.dt:g}, {self.dt / 2:g}, {self.dt / 4:g} s); largest error {key} {self.fits[key].error:.1e}"
            + (f"; not monotone (plain difference used): {', '.join(flat)}" if flat else "")
            + (f"; {self.note}" if self.note else "")
        )

    def record(self) -> dict:
        """The ``"discretisation"`` JSON object (docs/numerics.md)."""
        return {
            "observed_order": self.observed_order,
            "error": self.error,
            "order": {k: f.order for k, f in self.fits.items()},
            "monotone": {k: f.monotone for k, f in self.fits.items()},
            "extrapolated": {k: self.values[0][k] - f.bias for k, f in self.fits.items()},
            "dt": [self.dt / n for n in REFINEMENTS],
            "values": [dict(v) for v in self.values],
            "method": "Richardson from dt, dt/2, dt/4 with the observed order; the plain |m(dt) - m(dt/2)| "
            "where the differences do not shrink monotonically",
            **({"note": self.note} if self.note else {}),
        }


def estimate_from_values(dt: float, values: Sequence[Mapping[str, float]], note: str = "") -> Estimate:
    """The estimate from flattened metrics at dt, dt/2, dt/4 (keys of ``values[0]``).

    >>> e = estimate_from_values(1e-3, [{"rmse.z": 1.2}, {"rmse.z": 1.1}, {"rmse.z": 1.05}])
    >>> round(e.error["rmse.z"], 6), round(e.observed_order, 6)
    (0.2, 1.0)
    """
    fits = {k: richardson([v[k] for v in values]) for k in values[0]}
    return Estimate(dt=dt, values=tuple(dict(v) for v in values), fits=fits, note=note)


def at_dt(study: Study, dt: float) -> Study:
    """``study`` with its step changed to ``dt`` (same horizon)."""
    return dataclasses.replace(study, simulation=SimulationSpec(study.simulation.duration, dt))


def run_metrics(exp: Experiment, quadrature: str = "grid") -> dict[str, float]:
    """Table 1's metrics of one run of ``exp``, flattened; ``quadrature="trapezoid"``: :func:`trapezoid_metrics`."""
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    E = np.asarray(tracking_errors(exp.model.signal_names, tr.signals))
    return trapezoid_metrics(tr.t, E) if quadrature == "trapezoid" else flatten(metrics_from_errors(E))


def estimate_study(study: Study, role: str = "controller", reported: Metrics | None = None, quadrature: str = "grid") -> Estimate:
    """The error of the metrics ``simulate`` reports for ``role`` (``reported``: those at dt, if already run;
    ``quadrature``: ``"grid"``, Table 1's mean over the grid points, or ``"trapezoid"``, the remedy).
    """
    dt = study.simulation.dt
    if quadrature not in ("grid", "trapezoid"):
        raise ValueError("quadrature must be 'grid' or 'trapezoid'")
    values = [
        flatten(reported)
        if reported is not None and n == 1 and quadrature == "grid"
        else run_metrics(build_experiment(at_dt(study, dt / n), role), quadrature)
        for n in REFINEMENTS
    ]
    return estimate_from_values(dt, values)


def estimate_comparison(study: Study, runs: Mapping[str, RunResult]) -> dict[str, Estimate]:
    """:func:`estimate_study` for each controller of a comparison (``runs``: kind -> its run at dt) that
    did not diverge.
    """
    return {kind: estimate_study(study, r.experiment.role, r.metrics) for kind, r in runs.items() if r.diverged is None}


def estimate_montecarlo(study: Study, role: str, seed: int, seeds: Sequence[int], threads: int | None = None) -> Estimate:
    """The error of the Monte Carlo summary, made on the runs with ``seeds`` (representative: the first
    :data:`REPRESENTATIVE_RUNS` of them; pass those that did not fail): per metric the largest per-run
    error, a bound on the error of the mean and of the worst run if those runs are typical (stated in the
    record's ``note``).  ValueError if none of them finishes at every step size.
    """
    from workbench.analysis.montecarlo import run_montecarlo

    chosen = np.asarray(list(seeds)[:REPRESENTATIVE_RUNS], dtype=np.uint64)
    dt = study.simulation.dt
    per_level: list[list[dict[str, float] | None]] = []
    for n in REFINEMENTS:
        exp = build_experiment(at_dt(study, dt / n), role, montecarlo=True)
        res = run_montecarlo(exp, chosen.size, seed, threads=threads, only_seeds=chosen)
        per_level.append([None if r["metrics"] is None else flatten(r["metrics"]) for r in res.per_run])
    ok = [k for k in range(chosen.size) if all(level[k] is not None for level in per_level)]
    if not ok:
        raise ValueError("no representative run finished at every step size")
    runs = [estimate_from_values(dt, [v for level in per_level if (v := level[k]) is not None]) for k in ok]
    worst = max(range(len(runs)), key=lambda i: sum(runs[i].error.values()))
    keys = runs[0].fits
    fits = {key: max((r.fits[key] for r in runs), key=lambda f: f.error) for key in keys}
    note = (
        f"estimated on {len(ok)} representative run(s), run seeds {[int(chosen[k]) for k in ok]}; "
        "per metric the largest per-run error (order and values: of that run)"
    )
    return Estimate(dt=dt, values=runs[worst].values, fits=fits, note=note)


# The arguments of sign(.) and |.|^b in the controllers, as named signals.
SWITCHING_SIGNALS: tuple[str, ...] = ("s_", "eso_err_", "filter_err_")


def switching_fraction(exp: Experiment, prefixes: tuple[str, ...] = SWITCHING_SIGNALS) -> dict[str, float]:
    """Fraction of RK4 steps over which each nonsmooth argument changes sign (sliding surfaces ``s_*``,
    ESO errors ``eso_err_*``, filter errors ``filter_err_*``): near 1, a discrete sliding mode where
    locating switches would mean one root-find per step; near 0, isolated switches that event location
    could repair.
    """
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    out = {}
    for i, name in enumerate(exp.model.signal_names):
        if name.startswith(prefixes):
            row = np.sign(tr.signals[i])
            out[name] = float(np.mean(row[1:] != row[:-1]))
    return out


# The smooth test loop: a damped oscillator driven by a smooth input, y = position.  Its period
# (2 pi s), damping and horizon resemble the paper's attitude loops.
SMOOTH_OMEGA = 1.0  # rad/s
SMOOTH_DAMPING = 0.2
SMOOTH_DURATION = 10.0  # s
QUANTITIES: tuple[str, ...] = ("state", "grid", "trapezoid")


def trapezoid_metrics(t: np.ndarray, E: np.ndarray) -> dict[str, float]:
    """Table 1's metrics as trapezoid-rule time averages ``(1/T) integral`` instead of the mean over the
    N+1 grid points: the mean weights both end points fully, a first-order quadrature error
    ``dt/T ((f(0) + f(T))/2 - mean f)`` that dominates the angles' discretisation error on the paper
    study (its initial tilt makes ``f(0)`` large).  An option (the remedy of the bench row), not the default.

    >>> t = np.linspace(0.0, 1.0, 11)
    >>> round(trapezoid_metrics(t, np.vstack([t] * 4))["mae.z"], 6)  # integral of t over [0, 1]
    0.5
    """
    from workbench.model.plant import TRACKED

    E, T = np.asarray(E, dtype=float), float(t[-1] - t[0])
    out = {f"rmse.{c}": float(np.sqrt(np.trapezoid(E[i] ** 2, t) / T)) for i, c in enumerate(TRACKED)}
    out.update({f"mae.{c}": float(np.trapezoid(np.abs(E[i]), t) / T) for i, c in enumerate(TRACKED)})
    return out


def smooth_loop_order(quantity: str = "state", dt: float = 0.05) -> Estimate:
    """The same RK4 step (:func:`workbench.simulation.rk4.rk4_step`) on a linear, smooth loop.

    ``quantity``: ``"state"`` the state at T (``x_T.y``, ``x_T.v``): RK4's order 4; ``"grid"`` the
    RMSE/MAE of y as Table 1 computes them (mean over the grid points): order 1, the metric's own
    quadrature; ``"trapezoid"`` the same metrics by :func:`trapezoid_metrics`: order 2.  Steps this
    coarse (50, 25, 12.5 ms) keep the differences far above round-off.

    >>> round(smooth_loop_order("state").observed_order)
    4
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {', '.join(QUANTITIES)}")
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 2)
    p, w = ca.SX.sym("p", 0), ca.SX.sym("w", 0)
    xdot = ca.vertcat(x[1], -(SMOOTH_OMEGA**2) * x[0] - 2 * SMOOTH_DAMPING * SMOOTH_OMEGA * x[1] + ca.sin(0.7 * t))
    ode = ca.Function("smooth_ode", [t, x, p, w], [xdot])
    values = []
    for n in REFINEMENTS:
        h = dt / n
        step = rk4_step(ode, h)
        steps = round(SMOOTH_DURATION / h)
        xs = [np.array([1.0, 0.0])]
        for k in range(steps):
            xs.append(np.asarray(step(xs[-1], k * h, [], [])).ravel())
        X, grid = np.array(xs).T, np.arange(steps + 1) * h
        if quantity == "state":
            values.append({"x_T.y": float(X[0, -1]), "x_T.v": float(X[1, -1])})
        elif quantity == "grid":
            values.append({"rmse.y": float(np.sqrt(np.mean(X[0] ** 2))), "mae.y": float(np.mean(np.abs(X[0])))})
        else:
            trap = trapezoid_metrics(grid, np.vstack([X[0]] * 4))
            values.append({"rmse.y": trap["rmse.z"], "mae.y": trap["mae.z"]})
    return estimate_from_values(dt, values)
