"""The baselines of the tuning loop's overhead in ``workbench bench``: the search loop as one
writes it with optuna directly (ask and tell on the storage study, the way ``workbench tune``
once did), and a cost without simulation that every loop is timed with.

The overhead of a loop is what it costs besides the simulation: the sampler and the storage.
Timed with :class:`SurrogateCost` (a closed-form function of the gains, microseconds per
trial) the loop's time is all overhead; the same sampler, seed, study and constraint
attributes as ``workbench tune``, so the trials and their storage writes are those of a real
search.
"""

from __future__ import annotations

import numpy as np
import optuna
from optuna.trial import TrialState

from workbench.study.tuning_spec import TuningSpec
from workbench.tuning.constraints import STAGE, VIOLATION_CAP, best_feasible, constraint_attrs
from workbench.tuning.objective import Evaluation
from workbench.tuning.space import SearchSpace

FINISHED = (TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED)
# The surrogate's constraint i is violated by the amount its gain exceeds e**SURROGATE_MARGIN times
# the study's gain: some trials infeasible, as in a constrained search of the paper study.
SURROGATE_MARGIN = 0.5


class SurrogateCost:
    """``CostModel.evaluate`` without the simulation: the squared log-distance of the gains from
    the study's (``p0``), each constraint violated when one gain strays too far.

    Example::

        cost = SurrogateCost(exp.p, spec)
        cost.evaluate(exp.p[:, None])[0].value   # 0.0 at the study's gains, all constraints met
    """

    def __init__(self, p0: np.ndarray, spec: TuningSpec) -> None:
        self.log_p0 = np.log(np.abs(p0) + np.finfo(float).tiny)
        self.spec = spec

    def evaluate(self, P: np.ndarray, threads: int | None = None) -> list[Evaluation]:
        out = []
        for column in P.T:
            d = np.log(np.abs(column) + np.finfo(float).tiny) - self.log_p0
            value = float(d @ d)
            violations = tuple(max(0.0, float(d[i % d.size]) - SURROGATE_MARGIN) for i in range(len(self.spec.constraints)))
            out.append(Evaluation(value, 0.0, requirements={c.name: value for c in self.spec.constraints}, violations=violations))
        return out


def storage_ask_tell(study: optuna.Study, cost: SurrogateCost, space: SearchSpace, spec: TuningSpec, workers: int) -> int:
    """The search loop on the storage study: ``study.ask`` / ``study.tell``, one write per parameter,
    user attribute and constraint, and a scan of every trial for the best after each batch.

    Example: ``storage_ask_tell(study, SurrogateCost(exp.p, spec), space, spec, 1)`` returns ``spec.trials``.
    """
    dists = space.distributions()
    done = 0
    while done < spec.trials:
        batch = [study.ask(dists) for _ in range(min(workers, spec.trials - done))]
        for trial in batch:
            trial.set_user_attr(STAGE, "search")
        evaluations = cost.evaluate(np.column_stack([space.to_p(t.params) for t in batch]), workers)
        for trial, ev in zip(batch, evaluations):
            for k, v in constraint_attrs(ev).items():
                trial.set_user_attr(k, v)
            for c, v in zip(spec.constraints, ev.violations):
                trial.set_constraint(c.name, min(v, VIOLATION_CAP))
            study.tell(trial, ev.value)
        done += len(batch)
        best_feasible(study)
        len([t for t in study.get_trials(deepcopy=False, states=FINISHED) if t.user_attrs.get(STAGE) != "refine"])
    return done
