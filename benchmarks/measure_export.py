"""The exported controller's step (``workbench export``) against what a user would otherwise call.

Three evaluations of the same sampled law, each the median time per call over batches:

- the generated C step, timed by the export's own ``bench.c`` (``BENCH_CALLS`` calls, -O2);
- the law's CasADi Function (:func:`workbench.export.use_case.law_of`) called from Python on numpy
  arrays, the controller states advanced by its output, as a user would step it in a Python loop;
- the control law of the numpy reference (``tests/reference_numpy.py``, ``controls``: both
  channels' laws, the same equations written in numpy), one call per sample.

The inputs cycle through the same small varying set about hover as ``bench.c``.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmarks.reference import numpy_reference
from workbench.export.compiled import CompileError, compiler
from workbench.export.cost import BENCH_CALLS
from workbench.export.use_case import export, law_of, sampled_study
from workbench.model.plant import PLANT_SPECS, TRACKED
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import Study

# The rate of a study without [sampling]: studies/paper.toml's loop sampled at 500 Hz, the rate of
# the export's agreement figures (docs/export.md) and of studies/flight.toml.
EXPORT_RATE_HZ = 500.0
# Calls from Python, each about 1 ms (the conversion of the law's 43 numpy arguments dominates the
# CasADi call): fewer than the C step's 1e5, the median of batches all the same; --quick takes fewer.
PYTHON_CALLS = {False: 10_000, True: 1_000}
PYTHON_BATCH = 100
NUMPY_CALLS = {False: 5_000, True: 500}
NUMPY_BATCH = 10
INPUT_SETS = 1000  # as bench.c
NUMPY_KIND = "ntsm-dsc"  # the law the numpy reference implements


def _inputs(n_meas: int, n_ref: int) -> tuple[np.ndarray, np.ndarray]:
    """bench.c's input sets: ``meas[j][i] = 0.1 sin(0.01 j + i)``, ``ref[j][i] = 0.1 cos(0.01 j + i)``."""
    j = np.arange(INPUT_SETS)[:, None]
    return 0.1 * np.sin(0.01 * j + np.arange(n_meas)), 0.1 * np.cos(0.01 * j + np.arange(n_ref))


def _median_per_call(call: Callable[[int], None], calls: int, batch: int) -> float:
    """Median over batches of ``batch`` calls of the seconds per call (``call(k)`` is the k-th call)."""
    times, k = [], 0
    for _ in range(max(1, calls // batch)):
        t0 = time.perf_counter()
        for _ in range(batch):
            call(k)
            k += 1
        times.append((time.perf_counter() - t0) / batch)
    return statistics.median(times)


def _numpy_law(exp: Experiment, meas_index: tuple[int, ...], meas: np.ndarray, ref: np.ndarray, quick: bool) -> float:
    """Seconds per call of the numpy reference's ``controls`` (its 32 states: plant, then controller)."""
    module = numpy_reference()
    values = exp.model.layout.values(exp.p)  # as benchmarks.measure.numpy_inputs
    plant = {s.name: values.pop(s.name) for s in PLANT_SPECS}
    gains = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    x = module.pad_state(np.asarray(exp.x0, dtype=float)[: module.N_STATE])
    index = list(meas_index)

    def call(k: int) -> None:
        j = k % INPUT_SETS
        x[index] = meas[j]
        module.controls(0.0, x, gains, plant, lambda t: (ref[j][: len(TRACKED)], ref[j][len(TRACKED) : 2 * len(TRACKED)]))

    call(0)
    return _median_per_call(call, NUMPY_CALLS[quick], NUMPY_BATCH)


def export_step(study: Study, quick: bool = False) -> dict:
    """Median µs per call of the exported step (C), its CasADi Function from Python and the numpy law
    (None for a kind the numpy reference does not implement); ``skipped`` without a C compiler."""
    try:
        compiler()
    except CompileError as exc:
        return {"skipped": str(exc)}
    spec = sampled_study(study, None if study.conditions is not None and study.conditions.sampling is not None else EXPORT_RATE_HZ)
    exp = build_experiment(spec)
    law = law_of(exp)
    with tempfile.TemporaryDirectory(prefix="workbench-bench-export-") as tmp:
        result = export(spec, Path(tmp), cost=True)
    assert result.cost is not None
    f = law.function
    meas, ref = _inputs(len(law.meas), len(law.ref))
    params = [np.asarray(p.value, dtype=float) for p in law.params]
    xc = [np.asarray(law.initial_state, dtype=float)]

    def casadi_call(k: int) -> None:
        out = f(meas[k % INPUT_SETS], ref[k % INPUT_SETS], xc[0], *params)
        xc[0] = np.asarray(out[0], dtype=float).ravel()
        np.asarray(out[1], dtype=float)  # the command, as numpy: what the caller uses

    casadi_call(0)  # warm-up: the first call allocates
    casadi_s = _median_per_call(casadi_call, PYTHON_CALLS[quick], PYTHON_BATCH)
    numpy_us = _numpy_law(exp, law.meas_index, meas, ref, quick) * 1e6 if law.kind == NUMPY_KIND else None
    c_us = result.cost.median_us
    return {
        "kind": law.kind,
        "rate_hz": law.rate,
        "c_median_us": c_us,
        "c_calls": BENCH_CALLS,
        "casadi_python_median_us": casadi_s * 1e6,
        "casadi_python_calls": PYTHON_CALLS[quick],
        "numpy_median_us": numpy_us,
        "numpy_calls": NUMPY_CALLS[quick] if numpy_us is not None else 0,
        "ratio_casadi": casadi_s * 1e6 / c_us,
        "ratio_numpy": None if numpy_us is None else numpy_us / c_us,
        "operations": result.cost.operations,
        "m7_estimate_us": result.cost.m7_estimate_us,
    }
