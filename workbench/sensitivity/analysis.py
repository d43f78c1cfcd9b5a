"""Reported sensitivities of the tracking metrics and of the tuning cost to every gain, with a verdict each.

Gradients are reverse-mode AD through the whole simulation, one adjoint sweep per weight vector over
METRIC_KEYS (the cost is linear in the metrics: one sweep); elasticities ``p/J dJ/dp``.  Method
``linearised`` (the default) differentiates the unmodified loop as a smoothed one along its own
trajectory, method ``smoothed`` simulates the smoothed surrogate, ``exact`` reports the raw derivative;
:mod:`workbench.sensitivity.verdict` judges each entry.  The method and its measurements:
docs/sensitivities.md.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.analysis.metrics import METRICS, TrackingMetrics
from workbench.control.base import shared_gains
from workbench.sensitivity.gradients import METRIC_KEYS, MetricGradients, cost_weights
from workbench.sensitivity.linearised import LinearisedSimulation, view
from workbench.sensitivity.method import linearised_record, smoothed_record
from workbench.sensitivity.results import COST, EFFORT, EFFORT_KEYS, KEYS, MetricSensitivities, reported_slots
from workbench.sensitivity.smoothed import cost_sweep_function, smoothed_experiment
from workbench.sensitivity.sweeps import linearised_cost_function, linearised_metric_function
from workbench.sensitivity.trajectory import Target, TrajectorySensitivities, seeded_time_series
from workbench.sensitivity.verdict import (
    Verdict,
    channels_of,
    exact_verdict,
    faithful_channels,
    flight_check_width,
    judge,
    judge_flight_linearised,
    judge_linearised,
)
from workbench.simulation.buffered import Buffered
from workbench.simulation.compile import warn
from workbench.study.build import Experiment
from workbench.study.sensitivity_spec import DEFAULT_WIDTHS, EXACT, LINEARISED, METHODS, SMOOTHED

# per key: the raw estimates by name, the (value, verdict) of each slot; the method record; sweep wall, CPU s
_Judged = tuple[dict[str, dict[str, np.ndarray]], dict[str, list[tuple[float, Verdict]]], dict[str, object], float, float]


@dataclass(frozen=True)
class SensitivityAnalysis:
    """The compiled metrics and gradient functions for one experiment: the unmodified loop's and, with
    ``method = "linearised"``, its copied loop (:mod:`workbench.sensitivity.linearised`), with ``method =
    "smoothed"`` the surrogate's (built once; the widths are values of ``p``, nothing recompiles)."""

    experiment: Experiment
    method: str = LINEARISED
    # (width,) or (check, width): the last one is reported; None: the method's default (DEFAULT_WIDTHS)
    widths: tuple[float, ...] | None = None
    metrics: TrackingMetrics = field(init=False)
    gradients: MetricGradients = field(init=False)
    surrogate: Experiment | None = field(init=False)
    surrogate_gradients: MetricGradients | None = field(init=False)
    cost_sweeps: tuple[ca.Function, ...] = field(init=False)  # (x0, p, w) -> (dJ/dp, rmse, J): unmodified, surrogate
    # methods exact and smoothed: each sweep's own kept buffer (they run side by side in threads), by estimate name
    sweep_buffers: dict[str, Buffered] = field(init=False)
    # method "linearised": the unmodified loop with one smoothed copy per width, and its sweeps
    linearised: LinearisedSimulation | None = field(init=False)
    # cost (in a kept buffer: its work vector holds whole trajectories, simulation/buffered.py), metric weights
    linearised_sweeps: tuple[Buffered, ca.Function] | None = field(init=False)
    build_s: float = field(init=False)
    # the metrics of one forward run in a kept buffer, as the sweeps: the unit of the cost gradient's timings
    forward: Buffered = field(init=False)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        t0 = time.perf_counter()
        metrics = TrackingMetrics(self.experiment.simulation)
        object.__setattr__(self, "metrics", metrics)
        object.__setattr__(self, "forward", Buffered(metrics.function))
        object.__setattr__(self, "gradients", MetricGradients(metrics))
        linearised = None
        if self.method == LINEARISED:
            linearised = LinearisedSimulation(self.experiment.simulation, copies=len(self._widths(LINEARISED)), exact_copy=not self.flight)
            if not linearised.available:  # no C compiler: the smoothed surrogate, on the VM
                warn("the linearised estimate needs the native loop; using method 'smoothed'")
                object.__setattr__(self, "method", SMOOTHED)
                object.__setattr__(self, "widths", None)
                linearised = None
        object.__setattr__(self, "widths", self._widths(self.method))
        object.__setattr__(self, "linearised", linearised)
        object.__setattr__(
            self,
            "linearised_sweeps",
            None
            if linearised is None
            else (Buffered(linearised_cost_function(linearised, self.cost_vector)), linearised_metric_function(linearised)),
        )
        surrogate = smoothed_experiment(self.experiment, self.width) if self.method == SMOOTHED else None
        object.__setattr__(self, "surrogate", surrogate)
        surrogate_metrics = None if surrogate is None else TrackingMetrics(surrogate.simulation)
        object.__setattr__(self, "surrogate_gradients", None if surrogate_metrics is None else MetricGradients(surrogate_metrics))
        sweeps = (metrics,) + (() if surrogate_metrics is None else (surrogate_metrics,))
        object.__setattr__(self, "cost_sweeps", tuple(cost_sweep_function(m, self.cost_vector) for m in sweeps))
        swept = (
            {}
            if self.method == LINEARISED
            else {
                EXACT: Buffered(self.cost_sweeps[0]),
                **({} if surrogate is None else {f"{SMOOTHED}@{w:g}": Buffered(self.cost_sweeps[1]) for w in self.reported_widths}),
            }
        )
        object.__setattr__(self, "sweep_buffers", swept)  # a buffer holds its work vector: only those used
        object.__setattr__(self, "build_s", time.perf_counter() - t0)

    @property
    def flight(self) -> bool:
        """Whether the loop is under flight conditions (the verdicts then follow FLIGHT_LINEARISED_RULE, method
        smoothed FLIGHT_RULE)."""
        return self.experiment.model.conditions is not None

    def _widths(self, method: str) -> tuple[float, ...]:
        """``widths`` checked for ``method`` (linearised: check != width; smoothed: check > width), or its default;
        linearised under flight conditions always with a check width (FLIGHT_CHECK_FACTOR times the width)."""
        widths = DEFAULT_WIDTHS[method] if self.widths is None else tuple(self.widths)
        if method == LINEARISED and self.flight and len(widths) == 1:
            widths = (flight_check_width(widths[0]), widths[0])
        ordered = len(widths) == 1 or (widths[0] != widths[1] if method == LINEARISED else widths[0] > widths[1])
        if len(widths) not in (1, 2) or not ordered or min(widths) <= 0:
            raise ValueError(
                f"widths must be (width,) or (check, width) with "
                f"{'check != width' if method == LINEARISED else 'check > width'}, got {widths!r}"
            )
        return widths

    @property
    def width(self) -> float:
        """The reported width (of the surrogate or of the linearised estimate)."""
        assert self.widths is not None
        return self.widths[-1]

    @property
    def reported_widths(self) -> tuple[float, ...]:
        """``widths``, resolved."""
        assert self.widths is not None
        return self.widths

    @property
    def cost_vector(self) -> np.ndarray:
        """The tuning cost over METRIC_KEYS: the study's ``[tuning]`` weights and objective, else the
        default cost (the RMSE summed over the channels), :func:`~workbench.sensitivity.gradients.cost_weights`."""
        return cost_weights(self.experiment.study.tuning)

    def forward_run(self) -> list[np.ndarray]:
        """One forward run of the unmodified loop: its metrics (the outputs of ``metrics.function``).  The unit
        of "forward runs", evaluated as the cost gradient's sweep is: in a kept buffer."""
        exp = self.experiment
        return self.forward(exp.x0, exp.p, exp.w)

    def slot_indices(self, slots: Sequence[str]) -> list[int]:
        names = self.experiment.model.layout.slot_names()
        return [names.index(s) for s in slots]

    def metric_values(self) -> dict[str, float]:
        """Every key of KEYS at the experiment's ``p`` (the unmodified loop)."""
        exp = self.experiment
        out = self.metrics.function(x0=exp.x0, p=exp.p, w=exp.w)
        flat = np.concatenate([np.asarray(out[m]).ravel() for m in METRICS])
        values = {k: float(v) for k, v in zip(METRIC_KEYS, flat)}
        values[EFFORT] = sum(values[k] for k in EFFORT_KEYS)
        values[COST] = sum(w * values[k] for k, w in zip(METRIC_KEYS, self.cost_vector) if w)
        return values

    def surrogate_p(self, width: float) -> np.ndarray:
        """``p`` of the smoothed loop at ``width``."""
        return np.append(self.experiment.p, width)

    def cost_sweep(self, function: ca.Function, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The cost's gradient over all of ``p``, the run's RMSE per channel and the cost: one adjoint sweep."""
        exp = self.experiment
        g, rmse, J = function(exp.x0, p, exp.w)
        return np.asarray(g).ravel(), np.asarray(rmse).ravel(), float(J)

    def _buffered_sweep(self, name: str, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """:meth:`cost_sweep` of estimate ``name`` in its kept buffer."""
        exp = self.experiment
        g, rmse, J = self.sweep_buffers[name](exp.x0, p, exp.w)
        return g.ravel(), rmse.ravel(), float(J.item())

    def _metric_rows(self, gradients: MetricGradients, p: np.ndarray, idx: list[int], threads: int) -> dict[str, np.ndarray]:
        """The 16 metrics' gradients over ``idx`` (batched sweeps) and the total effort's."""
        exp = self.experiment
        rows = gradients.jacobian(exp.x0, p, exp.w, keys=METRIC_KEYS, threads=min(threads, len(METRIC_KEYS)))
        grads = {k: rows[i, idx] for i, k in enumerate(METRIC_KEYS)}
        grads[EFFORT] = np.sum([grads[k] for k in EFFORT_KEYS], axis=0)
        return grads

    def metric_sensitivities(self, slots: Sequence[str], threads: int = 1, cost_only: bool = False) -> MetricSensitivities:
        """Reported gradients of every key of KEYS (only ``cost`` with ``cost_only``) with their verdicts.

        Method ``linearised``: one sweep of the copied loop gives every estimate of the cost (and one per
        metric).  Method ``smoothed``: the cost's sweeps (exact, the surrogate, and the surrogate at the check
        width if any) run side by side in up to ``threads`` threads (CasADi releases the GIL).
        ``cost_gradient_s`` is the cost sweeps' wall time, ``cost_gradient_cpu_s`` their CPU time."""
        idx = self.slot_indices(slots)
        keys = (COST,) if cost_only else KEYS
        exp = self.experiment
        if self.linearised is not None:
            t0 = time.perf_counter()
            estimates, judged, method, cost_s, cost_cpu_s = self._linearised(slots, idx, keys, threads)
        else:
            t0 = time.perf_counter()
            estimates, judged, method, cost_s, cost_cpu_s = self._swept(slots, idx, keys, threads)
        total_s = time.perf_counter() - t0
        grads = {k: np.array([v for v, _ in judged[k]]) for k in keys}
        verdicts = {k: tuple(v for _, v in judged[k]) for k in keys}
        metrics = self.metric_values()
        return MetricSensitivities(
            slots=tuple(slots),
            values=exp.p[idx].copy(),
            metrics={k: metrics[k] for k in keys},
            gradients=grads,
            cost_gradient_s=cost_s,
            gradient_s=total_s,
            verdicts=verdicts,
            cost_gradient_cpu_s=cost_cpu_s,
            method=method,
            estimates=estimates,
        )

    def _swept(self, slots: Sequence[str], idx: list[int], keys: tuple[str, ...], threads: int) -> _Judged:
        """Methods ``exact`` and ``smoothed``: one sweep per estimate, side by side in threads."""
        exp = self.experiment
        # (name, cost sweep, metric gradients, p): exact first, the reported surrogate last
        runs: list[tuple[str, ca.Function, MetricGradients, np.ndarray]] = [(EXACT, self.cost_sweeps[0], self.gradients, exp.p)]
        if self.surrogate_gradients is not None:
            runs += [
                (f"{SMOOTHED}@{w:g}", self.cost_sweeps[1], self.surrogate_gradients, self.surrogate_p(w)) for w in self.reported_widths
            ]
        t0, c0 = time.perf_counter(), time.process_time()
        with ThreadPoolExecutor(max_workers=max(1, min(threads, len(runs))), thread_name_prefix="workbench-sweep") as pool:
            costs = list(pool.map(lambda run: self._buffered_sweep(run[0], run[3]), runs))
        cost_s, cost_cpu_s = time.perf_counter() - t0, time.process_time() - c0
        estimates: dict[str, dict[str, np.ndarray]] = {k: {} for k in keys}
        for (name, _, gradients, p), (cost, _, _) in zip(runs, costs):
            rows = {} if keys == (COST,) else self._metric_rows(gradients, p, idx, threads)
            for k in keys:
                estimates[k][name] = cost[idx] if k == COST else rows[k]
        method: dict[str, object] = {"method": self.method}
        if self.surrogate_gradients is None:
            judged = {k: [exact_verdict(float(e)) for e in estimates[k][EXACT]] for k in keys}
        else:
            faithful = faithful_channels(costs[-1][1], costs[0][1])
            controller, shared = reported_slots(exp), shared_gains(exp.model.controller)
            ok_channels = [all(faithful[c] for c in channels_of(s, controller, shared)) for s in slots]
            values = {COST: costs[0][2]} if keys == (COST,) else self.metric_values()
            names = [name for name, *_ in runs]
            check = names[1] if len(names) == 3 else None
            flight = self.flight
            judged = {
                k: [
                    judge(
                        float(estimates[k][EXACT][j]),
                        float(estimates[k][names[-1]][j]),
                        float(exp.p[i]),
                        values[k],
                        ok_channels[j],
                        self.width,
                        None if check is None else float(estimates[k][check][j]),
                        flight,
                    )
                    for j, i in enumerate(idx)
                ]
                for k in keys
            }
            method = smoothed_record(self.reported_widths, faithful, check is not None, flight, len(runs))
        return estimates, judged, method, cost_s, cost_cpu_s

    def _linearised(self, slots: Sequence[str], idx: list[int], keys: tuple[str, ...], threads: int) -> _Judged:
        """Method ``linearised``: the exact and the linearised estimates of the cost from one sweep of the
        copied loop (and one per metric), judged by :func:`judge_linearised`; under flight conditions the
        linearised estimates at the check width and at the width, judged by :func:`judge_flight_linearised`."""
        assert self.linearised is not None and self.linearised_sweeps is not None
        exp, lin = self.experiment, self.linearised
        cost_f, metric_f = self.linearised_sweeps
        P = lin.stacked(exp.p, self.reported_widths)
        t0, c0 = time.perf_counter(), time.process_time()
        G, _, J = (np.asarray(a) for a in cost_f(exp.x0, P, exp.w))
        cost_s, cost_cpu_s = time.perf_counter() - t0, time.process_time() - c0
        names = ([EXACT] if lin.exact_copy else []) + [f"{LINEARISED}@{w:g}" for w in self.reported_widths]
        per_key: dict[str, np.ndarray] = {COST: G[idx, :]}  # slots x copies
        if keys != (COST,):
            V = np.eye(len(METRIC_KEYS))
            n = min(threads, len(METRIC_KEYS))
            mapped = metric_f.map(len(METRIC_KEYS), "thread", n) if n > 1 else metric_f.map(len(METRIC_KEYS))
            rows = np.asarray(mapped(exp.x0, P, exp.w, V))  # block x (copies * keys), key-major
            k = lin.blocks
            for j, key in enumerate(METRIC_KEYS):
                per_key[key] = rows[idx, j * k : (j + 1) * k]
            per_key[EFFORT] = np.sum([per_key[key] for key in EFFORT_KEYS], axis=0)
        estimates = {key: {name: per_key[key][:, i] for i, name in enumerate(names)} for key in keys}
        values = {COST: float(J.item())} if keys == (COST,) else self.metric_values()
        reported = names[-1]
        check = f"{LINEARISED}@{self.reported_widths[0]:g}" if len(self.reported_widths) == 2 else None
        if self.flight:
            assert check is not None
            judged = {
                key: [
                    judge_flight_linearised(
                        float(estimates[key][reported][j]),
                        float(estimates[key][check][j]),
                        float(exp.p[i]),
                        values[key],
                        self.width,
                        self.reported_widths[0],
                    )
                    for j, i in enumerate(idx)
                ]
                for key in keys
            }
        else:
            judged = {
                key: [
                    judge_linearised(
                        float(estimates[key][EXACT][j]),
                        float(estimates[key][reported][j]),
                        float(exp.p[i]),
                        values[key],
                        self.width,
                        None if check is None else float(estimates[key][check][j]),
                    )
                    for j, i in enumerate(idx)
                ]
                for key in keys
            }
        method = linearised_record(self.reported_widths, check is not None, self.flight, lin.exact_copy, len(names))
        return estimates, judged, method, cost_s, cost_cpu_s

    def trajectory_sensitivities(
        self, slots: Sequence[str], threads: int = 1, sources: Sequence[str] | None = None
    ) -> TrajectorySensitivities:
        """Forward-mode ``∂y(t)/∂p`` seeded with the unit vectors of ``slots``: one evaluation per loop.

        ``sources`` (default: all exact) says per slot which loop the curve comes from: the unmodified
        one (``"exact"``), the surrogate at the reported width (``"smoothed"``) or the linearised copy
        (``"linearised"``), as the verdict of the slot's cost gradient says.  A curve that is not finite is
        NaN (not drawn)."""
        sources = tuple(sources) if sources is not None else (EXACT,) * len(slots)
        targets = {source: self._target(source) for source in set(sources)}
        return seeded_time_series(self.experiment, slots, targets, sources, threads)

    def _target(self, source: str) -> Target:
        """The loop the curves of ``source`` come from, and its ``p``."""
        exp = self.experiment
        if source == LINEARISED:
            if self.linearised is None:
                raise ValueError("linearised curves need method = 'linearised'")
            return view(self.linearised, self.linearised.reported_copy, self.reported_widths), exp.p
        if source == SMOOTHED:
            if self.surrogate is None:
                raise ValueError("smoothed curves need method = 'smoothed'")
            return self.surrogate.simulation, self.surrogate_p(self.width)
        return exp.simulation, exp.p
