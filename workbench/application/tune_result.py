"""The result of ``tune``: the search's outcome, the tuned gains, and the before/after comparison.

Kept apart from :mod:`workbench.application.tune` so that the API names it without importing optuna.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from workbench.provenance import provenance
from workbench.study.flight import conditions_toml
from workbench.study.schema import Study
from workbench.study.tuning_spec import TuningSpec

if TYPE_CHECKING:
    from optuna.trial import FrozenTrial

    from workbench.tuning.certification import CertifyResult
    from workbench.tuning.space import SearchSpace


@dataclass(frozen=True)
class TuneResult:
    """One ``tune``: search then refinement, stored in the optuna study :attr:`optuna_study` on :attr:`storage`.

    :attr:`best_gains` are the tuned gains by slot name (None: no feasible trial); :attr:`before_after` the
    Table 1 metrics of the starting and tuned gains; :meth:`to_json` is ``tune --json`` (and ``result.json``).
    """

    study: Study  # as tuned: the horizon and the [tuning.<section>] conditions applied
    spec: TuningSpec  # [tuning], with the call's trials, seed and refinement starts
    optuna_study: str
    storage: str  # the optuna storage URL
    space: SearchSpace
    start_value: float | None  # the cost of the study's own gains (None: undefined there)
    best_value: float | None  # the least cost of a feasible trial (None: none)
    best_params: Mapping[str, float] | None  # that trial's parameters, by search dimension
    refine: Mapping[str, Any] | None  # the refinement's record (None: not run)
    wall_s: float
    interrupted: bool  # stopped by Ctrl-C: what finished is kept
    search_trials_run: int  # search trials this process ran (workers may share the study)
    trials: Mapping[str, int]  # trials of the optuna study by state ("complete", "fail(refine)", ...)
    history: tuple[FrozenTrial, ...]  # every trial of the optuna study, as it stood at the end
    pareto: tuple[int, ...]  # numbers of the trials on the Pareto front (multi-objective; else empty)
    importances: Mapping[str, float]  # optuna's parameter importances ({}: too few trials, several objectives)
    before_after: Mapping[str, Mapping[str, Any]]  # scenario -> "start"/"tuned" -> Table 1 metrics
    requirements: Mapping[str, Mapping[str, Any]] | None  # requirement -> start/tuned values and verdicts
    stale_trials: int = 0  # RUNNING trials of a dead worker, failed before the search
    certification: CertifyResult | None = None  # the tuned gains on held-out draws (None: no constraints, or not asked)

    @property
    def p_best(self) -> np.ndarray | None:
        """The parameter vector of the tuned gains (None: no feasible trial)."""
        return None if self.best_params is None else self.space.to_p(dict(self.best_params))

    @property
    def best_gains(self) -> dict[str, float] | None:
        """The tuned gains by slot name (``"eps2[theta]"`` …): those of the tuned dimensions only."""
        p = self.p_best
        if p is None:
            return None
        tuned = {d.param.split("/")[0].partition("[")[0] for d in self.space.dims}
        return {n: float(v) for n, v in zip(self.space.layout.slot_names(), p) if n.partition("[")[0] in tuned}

    @property
    def conditions(self) -> str | None:
        """The flight conditions tuned under, as study sections (None: the idealised loop)."""
        return None if self.study.conditions is None else conditions_toml(self.study.conditions)

    def to_json(self) -> dict[str, Any]:
        """The record of ``workbench tune --json`` and of the report folder's ``result.json``."""
        return {
            "study": self.study.name,
            "optuna_study": self.optuna_study,
            "storage": self.storage,
            "best_value": self.best_value,
            "start_value": self.start_value,
            "best_gains": self.best_gains,
            "trials": dict(self.trials),
            "refine": self.refine,
            "wall_s": self.wall_s,
            "interrupted": self.interrupted,
            "search_trials_this_worker": self.search_trials_run,
            "before_after": self.before_after,
            "requirements": self.requirements,
            "conditions": self.conditions,
            "constraints": [dataclasses.asdict(c) for c in self.spec.constraints],
            "certificate": None if self.certification is None else self.certification.certificate_json(),
            "provenance": provenance(self.study.sha256, seed=self.spec.seed),
        }
