"""The tuning rows of ``workbench bench``: the cost's throughput, the real search loop, and what
the loop costs besides the simulation."""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from functools import partial

import numpy as np

from benchmarks.measure_common import timed
from workbench.study.build import Experiment, build_experiment

TUNED = ("lambda1", "lambda2", "l1", "eps", "lambda3", "lambda4", "l2", "eps2")


def tuning_experiment(exp: Experiment) -> Experiment:
    """The experiment ``workbench tune`` evaluates: ``exp``'s study with its ``[tuning.<section>]``
    flight conditions (``exp`` itself when there are none)."""
    study = exp.study.for_tuning()
    return exp if study is exp.study else build_experiment(study)


def tuning_throughput(exp: Experiment, trials: int | None, repeats: int, seed: int = 0) -> dict:
    """Trials per second of ``CostModel.evaluate`` on random gain columns (+-10 % on the tuned gains),
    in batches of ``trials`` (default: the study's ``[tuning] batch``, as ``workbench tune`` asks them)."""
    from workbench.tuning.objective import CostModel

    if exp.study.tuning is None:
        return {"skipped": "the study has no [tuning] section"}
    exp = tuning_experiment(exp)
    spec = exp.study.tuning
    assert spec is not None  # Study.for_tuning keeps [tuning]
    trials = spec.batch if trials is None else trials
    cost = CostModel(exp, spec, exp.w[:, None])
    rng = np.random.default_rng(seed)
    P = np.repeat(exp.p[:, None], trials, axis=1)
    for name in TUNED:
        sl = exp.model.layout.slice(name)
        P[sl, :] *= np.exp(rng.uniform(-0.1, 0.1, size=(sl.stop - sl.start, trials)))
    out: dict = {"trials": trials, "constraints": len(spec.constraints)}
    for workers in (1, 2):
        cpu0 = time.process_time()
        seconds, samples = timed(partial(cost.evaluate, P, threads=workers), repeats, warmup=workers == 1)
        cpu = (time.process_time() - cpu0) / (len(samples) + (workers == 1))  # per batch, warm-up included
        out[f"workers{workers}_trials_per_s"] = trials / seconds
        # CPU time (all threads) per trial: what a busy host changes least; 2 / this = trials/s on 2 free cores
        out[f"workers{workers}_cpu_ms_per_trial"] = cpu / trials * 1e3
    out["kernel"] = cost.kernel
    return out


def tuning_search(exp: Experiment, trials: int) -> dict:
    """The real search loop of ``workbench tune`` (optuna's sampler, ask/tell, a SQLite file, the
    batched cost) for ``trials`` trials on 1 and on all workers; once each (the sampler's cost per
    trial grows with the trials already told, so the count matters more than a median).  Also the
    CPU time of the loop's own thread per trial: the sampler and the storage, without the cost,
    which runs in another thread (a number a busy host changes less than the wall time)."""
    import optuna

    from workbench.tuning.objective import CostModel
    from workbench.tuning.optimize import global_search, make_sampler
    from workbench.tuning.space import SearchSpace
    from workbench.tuning.storage import open_storage

    spec = exp.study.tuning
    if spec is None:
        return {"skipped": "the study has no [tuning] section"}
    spec = dataclasses.replace(spec, trials=trials)
    exp = tuning_experiment(exp)
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p, tuple(g.name for g in exp.model.controller.gain_specs))
    cost = CostModel(exp, spec, exp.w[:, None])
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out: dict = {"trials": trials, "storage": "sqlite", "sampler": spec.sampler, "workers": sorted({1, os.cpu_count() or 1})}
    for workers in out["workers"]:
        with tempfile.TemporaryDirectory(prefix="workbench-bench-tune-") as folder:
            handle = open_storage(f"sqlite:///{folder}/optuna.db")
            try:
                study = optuna.create_study(storage=handle.storage, study_name="bench", sampler=make_sampler(spec))
                t0, cpu0 = time.perf_counter(), time.thread_time()
                global_search(study, cost, space, spec, workers, shared=False)  # SQLite: this process alone
                seconds, cpu = time.perf_counter() - t0, time.thread_time() - cpu0
            finally:
                handle.close()
        out[f"workers{workers}_s"] = seconds
        out[f"workers{workers}_trials_per_s"] = trials / seconds
        out[f"workers{workers}_loop_cpu_ms"] = cpu / trials * 1e3  # this thread: sampler + storage, not the cost
    return out


def tuning_overhead(exp: Experiment, trials: int) -> dict:
    """Milliseconds per trial the search loop costs besides the simulation, on 1 and on all workers:
    ``workbench tune``'s loop with a cost that does not simulate
    (:class:`benchmarks.optuna_reference.SurrogateCost`) on an in-memory study (the sampler
    and the loop: what bounds it) and on a SQLite file (+ the storage), and the storage-backed
    optuna ask/tell loop (:func:`benchmarks.optuna_reference.storage_ask_tell`, the loop
    ``workbench tune`` once ran) on a SQLite file.  Same sampler and seed; once each, like ``tuning_search``."""
    import optuna

    from benchmarks.optuna_reference import SurrogateCost, storage_ask_tell
    from workbench.tuning.optimize import global_search, make_sampler
    from workbench.tuning.space import SearchSpace
    from workbench.tuning.storage import open_storage

    spec = exp.study.tuning
    if spec is None:
        return {"skipped": "the study has no [tuning] section"}
    spec = dataclasses.replace(spec, trials=trials)
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p, tuple(g.name for g in exp.model.controller.gain_specs))
    cost = SurrogateCost(exp.p, spec)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    loops = {
        "memory": lambda study, w: global_search(study, cost, space, spec, w, shared=False),
        "sqlite": lambda study, w: global_search(study, cost, space, spec, w, shared=False),
        "storage_ask_tell": lambda study, w: storage_ask_tell(study, cost, space, spec, w),
    }
    out: dict = {"trials": trials, "sampler": spec.sampler, "workers": sorted({1, os.cpu_count() or 1})}
    for workers in out["workers"]:
        for label, loop in loops.items():
            with tempfile.TemporaryDirectory(prefix="workbench-bench-loop-") as folder:
                handle = open_storage(f"sqlite:///{folder}/optuna.db") if label != "memory" else None
                try:
                    study = optuna.create_study(storage=handle.storage if handle else None, study_name="bench", sampler=make_sampler(spec))
                    t0 = time.perf_counter()
                    loop(study, workers)
                    out[f"workers{workers}_{label}_ms"] = (time.perf_counter() - t0) / trials * 1e3
                finally:
                    if handle is not None:
                        handle.close()
    return out
