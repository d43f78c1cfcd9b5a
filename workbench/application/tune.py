"""``tune``: optuna search under the study's constraints, then gradient refinement; the report is
:func:`workbench.application.tune_report.write_report`."""

from __future__ import annotations

import dataclasses
import os
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import optuna

from workbench.analysis.certificate import DEFAULT_DRAWS
from workbench.analysis.memory import check_horizon, check_tune_memory
from workbench.analysis.montecarlo import run_draws, run_seeds
from workbench.application.tune_result import TuneResult
from workbench.errors import InputError
from workbench.io import safe_folder
from workbench.simulation import batch
from workbench.study.build import Experiment, build_experiment
from workbench.study.overrides import with_duration
from workbench.study.schema import Study, StudyError
from workbench.study.tuning_spec import MAX_REFINE_STARTS, Constraint, TuningSpec, TuningSpecError
from workbench.tuning.certification import certify_experiment
from workbench.tuning.constraints import stored_violations
from workbench.tuning.objective import CostModel
from workbench.tuning.optimize import Progress, check_sampler, make_sampler, worker_seed
from workbench.tuning.optimize import tune as search
from workbench.tuning.report import holdout_metrics, importances, mean_metrics, metrics_of, requirements_before_after
from workbench.tuning.space import SearchSpace
from workbench.tuning.storage import claim_worker, exclusive, fail_stale, open_storage, set_aside

DEFAULT_REPORTS = Path("reports/tune")
# Reasons for which a requirement is undefined whatever the gains (the study's reference or horizon).
STRUCTURAL = ("not a set-point", "no step", "after the end of the run")


def default_out(study: Study, study_name: str | None = None) -> Path:
    """The report folder by default: ``reports/tune/<optuna study name>``.

    >>> from workbench.study.schema import load_study
    >>> default_out(load_study("paper")).as_posix()
    'reports/tune/paper-4.1'
    """
    name = study_name or study.name
    return safe_folder(DEFAULT_REPORTS, name, "--study-name" if study_name else f"{study.path}: name")


def default_storage(out: Path) -> str:
    """The optuna storage by default: SQLite in the report folder.

    >>> default_storage(Path("reports/tune/x"))
    'sqlite:///reports/tune/x/optuna.db'
    """
    return f"sqlite:///{(out / 'optuna.db').as_posix()}"


def tune(
    study: Study,
    *,
    storage: str,
    trials: int | None = None,
    seed: int | None = None,
    multistart: int | None = None,
    refine_only: bool = False,
    duration: float | None = None,
    workers: int = 1,
    study_name: str | None = None,
    progress: Progress | None = None,
    refine_progress: Progress | None = None,
    certify_draws: int = DEFAULT_DRAWS,
    certify_progress: batch.Progress | None = None,
    fresh: bool = False,
    on_set_aside: Callable[[Path], None] | None = None,
) -> TuneResult:
    """Tune ``[tuning.gains]`` of ``study`` in the optuna study ``study_name`` (default the study's name) on ``storage``.

    ``trials``, ``seed``, ``multistart`` override ``[tuning]`` trials, seed and refine_starts; ``refine_only``
    is ``trials = 0``; ``workers`` trials are evaluated together.  A study that already holds trials is
    continued.  Every process that joins the optuna study gets a worker number from the storage and
    samples with :func:`~workbench.tuning.optimize.worker_seed` of it (the first one: ``seed``).
    ``progress``, ``refine_progress``: called as the search and the refinement go.  Ctrl-C stops the
    search: the result holds what finished (``interrupted``).  ``fresh``: once the study, its gains
    and its memory are checked, the SQLite database is moved aside (:func:`~workbench.tuning.storage.set_aside`;
    ``on_set_aside`` is told where) and a new optuna study starts.
    """
    if study.tuning is None:
        raise StudyError(study.path, "tuning", "missing section [tuning] (see docs/tuning.md)")
    if multistart is not None and not 1 <= multistart <= MAX_REFINE_STARTS:
        raise InputError(f"--multistart must be in [1, {MAX_REFINE_STARTS}], got {multistart}")
    n_trials = 0 if refine_only else trials
    spec = dataclasses.replace(
        study.tuning,
        trials=study.tuning.trials if n_trials is None else n_trials,
        seed=study.tuning.seed if seed is None else seed,
        refine_starts=study.tuning.refine_starts if multistart is None else multistart,
    )
    if spec.trials == 0 and (not spec.refine or spec.refine_iterations == 0):
        raise InputError("--refine-only / trials = 0 needs refine = true and refine_iterations >= 1")
    declared, spec = spec, spec.designed()  # the search and the refinement hold the bounds tightened by constraint_margin
    study = with_duration(study, duration).for_tuning()  # [tuning.actuators] ... over the study's conditions
    name = study_name or study.name

    check_horizon(study, "tune", experiments=2)
    nominal = build_experiment(study)
    try:
        space = SearchSpace.build(spec.gains, nominal.model.layout, nominal.p, tuple(s.name for s in nominal.model.controller.gain_specs))
        check_sampler(spec, space.distributions())
    except TuningSpecError as exc:
        raise StudyError(study.path, exc.field, exc.rule) from None
    mc = build_experiment(study, montecarlo=True)
    check_tune_memory(mc, spec, workers)
    try:
        if spec.robust is not None:  # K runs seeded from the tuning seed: disturbances, plants, noise
            cost = CostModel.from_runs(mc, spec, run_draws(mc, run_seeds(spec.seed, spec.robust.draws)))
        else:
            cost = CostModel(nominal, spec, nominal.w[:, None])
    except TuningSpecError as exc:
        raise StudyError(study.path, exc.field, exc.rule) from None
    check_defined(study, cost, space)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    directions: list[Literal["minimize"]] = ["minimize", "minimize"] if spec.multi_objective else ["minimize"]
    if fresh and (aside := set_aside(storage)) is not None and on_set_aside is not None:
        on_set_aside(aside)
    handle = open_storage(storage)
    try:
        ostudy = optuna.create_study(
            storage=handle.storage, study_name=name, load_if_exists=True, directions=directions, sampler=make_sampler(spec)
        )
        stale = fail_stale(ostudy, handle)
        ostudy.set_user_attr("study_sha256", study.sha256)
        same_constraints(ostudy, spec, name)
        host, pid = socket.gethostname(), os.getpid()
        worker = claim_worker(ostudy, handle, lambda k: {"seed": worker_seed(spec.seed, k), "host": host, "pid": pid})
        ostudy.sampler = make_sampler(dataclasses.replace(spec, seed=worker_seed(spec.seed, worker)))  # worker 0: the study's seed
        outcome = search(
            ostudy,
            cost,
            space,
            spec,
            workers,
            progress=progress,
            shared=handle.shared,
            lock=lambda: exclusive(handle),
            refine_progress=refine_progress,
        )
        history = tuple(ostudy.get_trials(deepcopy=False))
        pareto = tuple(t.number for t in ostudy.best_trials) if spec.multi_objective else ()
        counts, imp = outcome.counts(), importances(ostudy)
    finally:
        handle.close()
    p_best = None if outcome.best_params is None else space.to_p(outcome.best_params)
    before_after, reqs = compare_gains(study, spec, nominal, mc, cost, space.p0, p_best)
    certification = None
    if spec.constraints and p_best is not None and certify_draws and not outcome.interrupted:
        certification = certify_experiment(mc, nominal, declared, p_best, draws=certify_draws, progress=certify_progress)
    return TuneResult(
        study=study,
        spec=spec,
        optuna_study=name,
        storage=storage,
        space=space,
        start_value=outcome.start_value,
        best_value=outcome.best_value,
        best_params=outcome.best_params,
        refine=outcome.refine,
        wall_s=outcome.wall_s,
        interrupted=outcome.interrupted,
        search_trials_run=outcome.search_trials_run,
        trials=counts,
        history=history,
        pareto=pareto,
        importances=imp,
        before_after=before_after,
        requirements=reqs,
        stale_trials=stale,
        certification=certification,
    )


def compare_gains(
    study: Study, spec: TuningSpec, nominal: Experiment, mc: Experiment, cost: CostModel, p0: np.ndarray, p_best: np.ndarray | None
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]] | None]:
    """The starting and the tuned gains side by side: Table 1 metrics (nominal and held-out draws) and requirements."""
    if p_best is None:
        return {}, None
    both = np.column_stack([p0, p_best])
    before_after = {"nominal": dict(zip(("start", "tuned"), [metrics_of(nominal, both[:, i], nominal.w[:, None])[0] for i in range(2)]))}
    if spec.holdout:
        before_after[f"held-out draws ({spec.holdout})"] = {
            label: mean_metrics(holdout_metrics(mc, both[:, i], spec.seed, spec.holdout)) for i, label in enumerate(("start", "tuned"))
        }
    return before_after, requirements_before_after(nominal, cost, spec, {"start": p0, "tuned": p_best})


def check_defined(study: Study, cost: CostModel, space: SearchSpace) -> None:
    """A constraint on a requirement the study cannot define (overshoot of a moving reference) is
    bad input: exit 2 naming the field, before any trial runs."""
    if not cost.spec.constraints:
        return
    ev = cost.evaluate(space.p0[:, None])[0]
    for name, why in ev.notes.items():
        if any(s in why for s in STRUCTURAL):
            raise StudyError(study.path, f'tuning.constraints."{name}"', f"undefined on this study: {why}")


def same_constraints(ostudy: optuna.Study, spec: TuningSpec, name: str) -> None:
    """Trials told under other constraints would carry a stale feasibility: refuse to continue them."""
    mine = [dataclasses.asdict(c) for c in spec.constraints]
    theirs = [Constraint(**c) for c in ostudy.user_attrs.get("constraints", [])]
    if ostudy.trials and theirs != list(spec.constraints):
        text = ", ".join(f"{c.name} {c.describe()}" for c in theirs) or "none"
        raise InputError(
            f"optuna study {name!r} was tuned under other [tuning.constraints] ({text}); "
            "use --fresh to start anew in this folder (the old database is moved aside), or another --study-name or --out"
        )
    ostudy.set_user_attr("constraints", mine)


def no_feasible_message(result: TuneResult) -> str:
    """One line: why there is no result (no completed trial, or none meets the constraints)."""
    spec = result.spec
    done = [t for t in result.history if t.state.name == "COMPLETE"]
    if not spec.constraints or not done:
        return f"no completed trial ({len(result.history)} trials, all failed): no tuned gains"
    broken = {c.name: sum(1 for t in done if stored_violations(t)[i] > 0) for i, c in enumerate(spec.constraints)}
    worst = ", ".join(f"{n} {c.describe()} broken by {broken[n]}" for c in spec.constraints for n in (c.name,) if broken[n])
    return (
        f"no feasible trial: none of {len(done)} completed trials meets every constraint ({worst} of "
        f"{len(done)}); loosen [tuning.constraints] or widen [tuning.gains]"
    )
