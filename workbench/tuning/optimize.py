"""Global search with optuna (ask/tell, trials batched over threads), then gradient refinement.

A trial that diverges or leaves the domain is told FAIL with its reason and the study goes on.  With
``[tuning.constraints]`` each trial stores its constrained values, violations and ``feasible``; TPE and
NSGA-II use them as optuna constraints, CMA-ES and random search get a penalised value
(:func:`workbench.tuning.constraints.penalised`).  An infeasible or failed trial is never best.
"""

from __future__ import annotations

import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any, Literal, Protocol

import numpy as np
import optuna
from optuna.trial import TrialState

from workbench.model.parameters import ParameterError
from workbench.study.tuning_spec import TuningSpec, TuningSpecError
from workbench.tuning.constraints import (
    COST,
    FAIL_REASON,
    FEASIBLE,
    REQUIREMENTS,
    STAGE,
    VIOLATION,
    VIOLATION_CAP,
    best_feasible,
    constrained_refine,
    constraint_attrs,
    penalised,
    trial_cost,
)
from workbench.tuning.mirror import Lock, SearchMirror
from workbench.tuning.objective import CostModel, Evaluation
from workbench.tuning.space import SearchSpace

CONSTRAINED_SAMPLERS = ("tpe", "nsga2")  # optuna samplers that use the trials' constraints
WAIT_S = 0.5  # a worker with nothing left to ask polls the others' reservations this often

Progress = Callable[[int, int, str], None]
__all__ = ["COST", "FAIL_REASON", "FEASIBLE", "REQUIREMENTS", "STAGE", "VIOLATION", "trial_cost"]


def make_sampler(spec: TuningSpec) -> optuna.samplers.BaseSampler:
    if spec.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=spec.seed)
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=spec.seed)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=spec.seed)
    # constant liar (optuna 5's default, not 4's): the trials of a batch in flight count as bad, so a
    # batch spreads out (measured on studies/paper.toml, batches of 8-32, 2 seeds: best of 200 as good or better)
    return optuna.samplers.TPESampler(seed=spec.seed, constant_liar=True)


def worker_seed(seed: int, worker: int) -> int:
    """The sampler seed of worker number ``worker`` of a study seeded ``seed``: the seed itself for worker 0
    (one process reproduces the single-process study), otherwise a 32-bit word of numpy's ``SeedSequence``.

    >>> worker_seed(7, 0), worker_seed(7, 1) == worker_seed(7, 1) != worker_seed(7, 2)
    (7, True)
    """
    return seed if worker == 0 else int(np.random.SeedSequence((seed, worker)).generate_state(1)[0])


SAMPLER_PROBE_TRIALS = 3  # enough for every sampler to leave its start-up (independent) sampling


def check_sampler(spec: TuningSpec, distributions: dict[str, optuna.distributions.BaseDistribution]) -> None:
    """Start a fresh copy of the study's sampler on a throw-away in-memory study, before any real trial
    is asked: a missing package or an unsupported search space is a ``TuningSpecError`` on ``tuning.sampler``.

    Example: ``check_sampler(spec, space.distributions())`` returns ``None`` or raises
    ``TuningSpecError("tuning.sampler", "'cmaes' cannot start (ModuleNotFoundError: …); pip install cmaes")``.
    """
    directions: list[Literal["minimize"]] = ["minimize", "minimize"] if spec.multi_objective else ["minimize"]
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        probe = optuna.create_study(sampler=make_sampler(spec), directions=directions)
        for k in range(SAMPLER_PROBE_TRIALS):
            trial = probe.ask(distributions)
            probe.tell(trial, [float(k)] * len(directions) if spec.multi_objective else float(k))
    except Exception as exc:  # noqa: BLE001 -- whatever stops the sampler is the study's to fix
        hint = f"; pip install {exc.name}" if isinstance(exc, ImportError) and exc.name else ""
        raise TuningSpecError(
            "tuning.sampler", f"{spec.sampler!r} cannot start ({type(exc).__name__}: {exc}){hint}".split("\n")[0]
        ) from None
    finally:
        optuna.logging.set_verbosity(verbosity)


class BatchCost(Protocol):
    """What the search loop needs of a cost: :class:`~workbench.tuning.objective.CostModel`, or a stand-in
    that does not simulate (the benchmarks time the loop's overhead with one)."""

    def evaluate(self, P: np.ndarray, threads: int | None = None) -> list[Evaluation]: ...


@dataclass(frozen=True)
class TuneOutcome:
    study: optuna.Study
    start_value: float | None
    best_params: dict[str, float] | None
    best_value: float | None
    refine: dict | None
    wall_s: float
    interrupted: bool = False
    search_trials_run: int = 0  # by this process (several workers share one study)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for t in self.study.get_trials(deepcopy=False):
            key = t.state.name.lower() + ("(refine)" if t.user_attrs.get(STAGE) == "refine" else "")
            out[key] = out.get(key, 0) + 1
        return out


def _best(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    return best_feasible(study)


def _tell(mirror: SearchMirror, trial: optuna.Trial, ev: Evaluation, spec: TuningSpec) -> None:
    """Tell ``trial`` its evaluation on the in-memory study (:meth:`SearchMirror.journal` then stores it)."""
    memory = mirror.memory
    if ev.value is None:
        trial.set_user_attr(FAIL_REASON, ev.reason or "failed")
        memory.tell(trial, state=TrialState.FAIL)
        return
    for k, v in constraint_attrs(ev).items():
        trial.set_user_attr(k, v)
    for c, v in zip(spec.constraints, ev.violations):
        trial.set_constraint(c.name, min(v, VIOLATION_CAP))
    value: float = ev.value
    with warnings.catch_warnings():
        if ev.violations and spec.sampler not in CONSTRAINED_SAMPLERS:
            value = penalised(ev, spec, mirror.worst_feasible)
            warnings.filterwarnings("ignore", message="Constraints have been set", category=UserWarning)
        told: float | list[float] = value
        if spec.multi_objective:
            if ev.effort is None:
                raise ValueError("a multi-objective evaluation needs its effort")
            told = [value, ev.effort]
        memory.tell(trial, told)


def global_search(
    study: optuna.Study,
    cost: BatchCost,
    space: SearchSpace,
    spec: TuningSpec,
    workers: int,
    progress: Progress | None = None,
    shared: bool = True,
    lock: Lock | None = None,
) -> int:
    """Ask batches of ``spec.batch`` trials, evaluate each batch on ``workers`` threads (x SIMD lanes),
    tell; returns how many.  The trials depend on the seed and the batch, not on ``workers``.

    Pipelined: the next batch is asked (the sampler's Python work) while the current one is
    evaluated in a background thread (CasADi releases the GIL), so the sampler sees the
    trials up to the one before last (``workbench bench`` measures the loop).  The sampler
    works on an in-memory copy of the study and every told trial is journaled to ``study``
    in one transaction (:class:`SearchMirror`); ``shared``: other processes may write to the
    storage (a database server), whose trials are then read before every batch.  ``spec.trials`` is
    the total of all workers: each batch is reserved under ``lock``, the storage's worker lock
    (:meth:`SearchMirror.claim`).  A worker with nothing left to ask waits until the other workers'
    trials are stored (or their reservations expire after the grace period, and it asks them).  A
    sampler that proposes only known parameters for a whole batch ends the search.  Ctrl-C (SIGINT)
    stops asking; the batches under way are evaluated and told, so everything asked ends in the
    storage (a second Ctrl-C interrupts at once).

    Example: ``global_search(study, cost, space, spec, workers=2)`` returns ``spec.trials``
    minus the search trials the study already held (fewer if other workers share it).
    """
    dists = space.distributions()
    mirror = SearchMirror(study, shared, lock)
    total, done = max(spec.trials - mirror.search_count, 0), 0
    running: tuple[list[optuna.Trial], Future | None] | None = None
    exhausted = False  # the sampler proposed nothing new for a whole batch
    with StopOnSigint() as stop, ThreadPoolExecutor(max_workers=1, thread_name_prefix="workbench-cost") as pool, _released(mirror):
        while True:
            following = None
            wanted = 0 if stop.requested or exhausted else mirror.claim(spec.trials, spec.batch)
            if wanted > 0:
                batch = [t for t in (mirror.ask(dists) for _ in range(wanted)) if t is not None]
                exhausted = not batch
                following = (batch, *_prepare(mirror, batch, space, spec))
            finished = running
            results = _wait(finished[1], mirror) if finished is not None and finished[1] is not None else []
            running = None
            if following is not None:  # start the next evaluation before telling the last one
                batch, ok, P = following
                running = (ok, pool.submit(cost.evaluate, P, workers) if ok and P is not None else None)
                done += len(batch) - len(ok)  # told already (constraint failures)
            if finished is not None:
                _tell_batch(mirror, finished[0], results, spec)
                mirror.publish()  # after the trials are stored: a reader may count them twice, never miss them
                done += len(finished[0])
                if progress is not None:
                    best = mirror.best
                    progress(done, total, f"best {trial_cost(best):.5g}" if best else "no feasible trial yet")
            if running is None:
                if wanted <= 0 and mirror.others > 0 and not (stop.requested or exhausted):
                    time.sleep(WAIT_S)  # the other workers' trials will complete the study, or their reservations expire
                    continue
                break
    if stop.requested:
        raise KeyboardInterrupt
    return done


@contextmanager
def _released(mirror: SearchMirror) -> Iterator[None]:
    """:meth:`SearchMirror.release` when the block ends on an exception."""
    try:
        yield
    except BaseException:
        mirror.release()
        raise


def _wait(future: Future, mirror: SearchMirror) -> list:
    """The batch's evaluations; on a shared storage the worker's count is republished every heartbeat meanwhile."""
    if not mirror.shared:
        return future.result()
    while True:
        try:
            return future.result(timeout=mirror.heartbeat_s)
        except TimeoutError:
            mirror.publish()


def _prepare(
    mirror: SearchMirror, batch: list[optuna.Trial], space: SearchSpace, spec: TuningSpec
) -> tuple[list[optuna.Trial], np.ndarray | None]:
    """Check every condition of the batch: breaking trials are told as failed now; returns the
    others and their parameter columns."""
    ps, ok = [], []
    for trial in batch:
        p = space.to_p(trial.params)
        try:
            space.layout.validate(space.layout.values(p))
        except ParameterError as exc:
            _tell(mirror, trial, Evaluation(None, None, f"constraint: {exc}"), spec)
            mirror.journal(trial)
            continue
        ps.append(p)
        ok.append(trial)
    return ok, (np.column_stack(ps) if ps else None)


def _tell_batch(mirror: SearchMirror, trials: list[optuna.Trial], evaluations: list, spec: TuningSpec) -> None:
    for trial, ev in zip(trials, evaluations):
        _tell(mirror, trial, ev, spec)
        mirror.stage(trial)  # counted at once: the next trial's penalty sees it
    mirror.flush()  # the batch in one transaction: a SIGKILL loses all of it or none


class StopOnSigint:
    """The first Ctrl-C asks the loop to stop after the batch under way (no trial is left
    half-told); a second one interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Callable[[int, FrameType | None], Any] | int | None = None

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopOnSigint:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def refine(
    study: optuna.Study, cost: CostModel, space: SearchSpace, spec: TuningSpec, own: bool = False, progress: Progress | None = None
) -> dict | None:
    """Gradient refinement: with ``[tuning.constraints]`` SLSQP on exact constraint gradients
    (``workbench/tuning/constraints.py``); otherwise the smoothed surrogate's L-BFGS-B with a width
    continuation, judged by the unsmoothed cost (``workbench/tuning/refine.py``), from the best trial
    (or the study's gains with ``own``); ``progress`` after every evaluation."""
    if spec.constraints and spec.refine and spec.refine_iterations and not spec.multi_objective:
        return constrained_refine(study, cost, space, spec, progress=progress, own=own)
    from workbench.tuning.refine import refine_study

    return refine_study(study, cost, space, spec, own=own, progress=progress)


def tune(
    study: optuna.Study,
    cost: CostModel,
    space: SearchSpace,
    spec: TuningSpec,
    workers: int,
    progress: Progress | None = None,
    shared: bool = True,
    lock: Lock | None = None,
    refine_progress: Progress | None = None,
) -> TuneOutcome:
    """Search then refine; on Ctrl-C the outcome holds what was done (``interrupted``); ``shared``, ``lock``:
    see :func:`global_search`; ``refine_progress``: the refinement's (:func:`refine`)."""
    t0 = time.perf_counter()
    start = cost.evaluate(space.p0[:, None])[0].value
    if "start_value" not in study.user_attrs and start is not None:
        study.set_user_attr("start_value", start)
    refined, interrupted, ran = None, False, 0
    try:
        ran = global_search(study, cost, space, spec, workers, progress, shared, lock) if spec.trials > 0 else 0
        refined = refine(study, cost, space, spec, own=spec.trials == 0, progress=refine_progress)
    except KeyboardInterrupt:
        interrupted = True
    best = _best(study)
    return TuneOutcome(
        study=study,
        start_value=start,
        best_params=None if best is None else dict(best.params),
        best_value=None if best is None else trial_cost(best),
        refine=refined,
        wall_s=time.perf_counter() - t0,
        interrupted=interrupted,
        search_trials_run=ran,
    )
