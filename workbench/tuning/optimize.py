"""Global search with optuna (ask/tell, trials batched over threads), then gradient refinement.

Failures are data: a trial whose simulation diverges or leaves the domain is
told FAIL with its reason and the study goes on; a failed trial is never
best.  Every completed trial satisfies the paper's conditions by construction
of the search space, and is checked again before it is simulated.  The
refinement (bounded L-BFGS-B on the exact gradient) writes its evaluations
into the same optuna study with the user attribute ``stage = "refine"``.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import optuna
from optuna.trial import TrialState

from workbench.model.parameters import ParameterError
from workbench.tuning.objective import CostModel
from workbench.tuning.space import SearchSpace
from workbench.tuning.spec import TuningSpec

STAGE = "stage"
FAIL_REASON = "fail_reason"
FINISHED = (TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED)

Progress = Callable[[int, int, str], None]


def make_sampler(spec: TuningSpec) -> optuna.samplers.BaseSampler:
    if spec.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=spec.seed)
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=spec.seed)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=spec.seed)
    return optuna.samplers.TPESampler(seed=spec.seed)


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


def _search_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    return [t for t in study.get_trials(deepcopy=False, states=FINISHED) if t.user_attrs.get(STAGE) != "refine"]


def _best(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.values]
    return min(done, key=lambda t: t.values[0]) if done else None


def _tell(study: optuna.Study, trial: optuna.Trial, value: float | None, effort: float | None,
          reason: str | None, multi: bool) -> None:
    if value is None:
        trial.set_user_attr(FAIL_REASON, reason or "failed")
        study.tell(trial, state=TrialState.FAIL)
    else:
        study.tell(trial, [value, effort] if multi else value)


def global_search(study: optuna.Study, cost: CostModel, space: SearchSpace, spec: TuningSpec, workers: int,
                  progress: Progress | None = None, heartbeat: bool = False) -> int:
    """Ask batches of ``workers`` trials, evaluate each batch in one threaded map, tell; returns how many.

    Pipelined: the next batch is asked (the sampler's Python work) while the current one is
    evaluated in a background thread (CasADi releases the GIL), so the sampler sees the
    trials up to the one before last.  Measured on the paper study, one worker: 200 trials in
    25 s without the overlap, 16-22 s with it.  Ctrl-C (SIGINT) stops asking; the batches under way are
    evaluated and told, so everything asked ends in the storage (a second Ctrl-C interrupts
    at once).
    """
    dists = space.distributions()
    remaining = spec.trials - len(_search_trials(study))
    total, done = max(remaining, 0), 0
    running: tuple[list[optuna.Trial], Future | None] | None = None
    with StopOnSigint() as stop, ThreadPoolExecutor(max_workers=1, thread_name_prefix="workbench-cost") as pool:
        while True:
            following = None
            if remaining > 0 and not stop.requested:
                batch = [study.ask(dists) for _ in range(min(workers, remaining))]
                remaining -= len(batch)
                following = (batch, *_prepare(study, batch, space, spec, heartbeat))
            finished = running
            results = finished[1].result() if finished is not None and finished[1] is not None else []
            running = None
            if following is not None:  # start the next evaluation before telling the last one
                batch, ok, P = following
                running = (ok, pool.submit(cost.evaluate, P, workers) if ok else None)
                done += len(batch) - len(ok)  # told already (constraint failures)
            if finished is not None:
                _tell_batch(study, finished[0], results, spec)
                done += len(finished[0])
                if progress is not None:
                    best = _best(study)
                    progress(done, total, f"best {best.values[0]:.5g}" if best else "no completed trial yet")
                in_flight = len(running[0]) if running is not None else 0
                remaining = min(remaining, spec.trials - len(_search_trials(study)) - in_flight)  # other workers
            if running is None:
                break
    if stop.requested:
        raise KeyboardInterrupt
    return done


def _prepare(study: optuna.Study, batch: list[optuna.Trial], space: SearchSpace, spec: TuningSpec,
             heartbeat: bool) -> tuple[list[optuna.Trial], np.ndarray | None]:
    """Mark the batch as search trials and check every condition: breaking trials are told as
    failed now; returns the others and their parameter columns."""
    if heartbeat:
        for trial in batch:
            study._storage.record_heartbeat(trial._trial_id)
    ps, ok = [], []
    for trial in batch:
        trial.set_user_attr(STAGE, "search")
        p = space.to_p(trial.params)
        try:
            space.layout.validate(space.layout.values(p))
        except ParameterError as exc:
            _tell(study, trial, None, None, f"constraint: {exc}", spec.multi_objective)
            continue
        ps.append(p)
        ok.append(trial)
    return ok, (np.column_stack(ps) if ps else None)


def _tell_batch(study: optuna.Study, trials: list[optuna.Trial], evaluations: list, spec: TuningSpec) -> None:
    for trial, ev in zip(trials, evaluations):
        _tell(study, trial, ev.value, ev.effort, ev.reason, spec.multi_objective)


class StopOnSigint:
    """The first Ctrl-C asks the loop to stop after the batch under way (no trial is left
    half-told); a second one interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopOnSigint:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def refine(study: optuna.Study, cost: CostModel, space: SearchSpace, spec: TuningSpec, own: bool = False) -> dict | None:
    """Gradient refinement (``workbench/tuning/refine.py``): the smoothed surrogate's L-BFGS-B with a width
    continuation, judged by the unsmoothed cost, from the best trial (or the study's gains with ``own``)."""
    from workbench.tuning.refine import refine_study

    return refine_study(study, cost, space, spec, own=own)


def tune(study: optuna.Study, cost: CostModel, space: SearchSpace, spec: TuningSpec, workers: int,
         progress: Progress | None = None, heartbeat: bool = False) -> TuneOutcome:
    """Search then refine; on Ctrl-C the outcome holds what was done (``interrupted``)."""
    t0 = time.perf_counter()
    start = cost.evaluate(space.p0[:, None])[0].value
    if "start_value" not in study.user_attrs and start is not None:
        study.set_user_attr("start_value", start)
    refined, interrupted, ran = None, False, 0
    try:
        ran = global_search(study, cost, space, spec, workers, progress, heartbeat) if spec.trials > 0 else 0
        refined = refine(study, cost, space, spec, own=spec.trials == 0)
    except KeyboardInterrupt:
        interrupted = True
    best = _best(study)
    return TuneOutcome(study=study, start_value=start, best_params=None if best is None else dict(best.params),
                       best_value=None if best is None else best.values[0], refine=refined,
                       wall_s=time.perf_counter() - t0, interrupted=interrupted, search_trials_run=ran)
