"""Which surrogate of a chance constraint SLSQP should see: measured, not assumed.

The constrained refinement of the shipped paper study (10 s, its [tuning.*] flight conditions) from
the printed gains, with one chance constraint (``tv.u1`` at 0.9 over 20 draws) whose bound is the
start's value (active from the first step), in three forms:

- ``cvar``: the mean of the max(1, K - k) worst draws (what the package uses);
- ``quantile``: the k-th best draw's value and gradient (the chance constraint itself: it jumps);
- ``every draw``: one constraint per draw (the worst-draw meaning: conservative).

Each is judged as the package judges it: the best feasible point under the empirical quantile on
the unsmoothed loop, and its certificate on 200 held-out draws.  Run from a checkout:
``python tools/chance_surrogate/measure.py``.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time

import numpy as np

import workbench.tuning.constraints as constraints
from workbench.analysis.chance import required_passes
from workbench.analysis.montecarlo import run_draws, run_seeds
from workbench.application.tune import tune
from workbench.study.build import build_experiment
from workbench.study.overrides import with_duration
from workbench.study.schema import Study, load_study
from workbench.study.tuning_spec import Constraint, RobustSpec
from workbench.tuning.objective import CostModel

DRAWS = 20
PROBABILITY = 0.9
DURATION = 10.0
ITERATIONS = 6
NAME = "tv.u1"
ORIGINAL = constraints._margins


def quantile_margins(cons: tuple[Constraint, ...], outs: list) -> tuple[np.ndarray, np.ndarray]:
    """The k-th best draw's margin and gradient per chance constraint."""
    values = np.array([np.asarray(o[2]).ravel() for o in outs])
    d = np.array([np.asarray(o[3]) for o in outs])
    g, jac = [], []
    for i, c in enumerate(cons):
        order = np.argsort(values[:, i])
        j = order[required_passes(c.probability, len(outs)) - 1]
        assert c.max is not None
        g.append(-(values[j, i] - c.max) / constraints.scale(c))
        jac.append(-d[j, i] / constraints.scale(c))
    return np.array(g), np.vstack(jac)


def every_draw_margins(cons: tuple[Constraint, ...], outs: list) -> tuple[np.ndarray, np.ndarray]:
    """One constraint per draw, as without ``probability``."""
    return ORIGINAL(tuple(dataclasses.replace(c, probability=None) for c in cons), outs)


def study_with(bound: float) -> Study:
    """The shipped paper study on 10 s, refined from its own gains under one chance constraint on tv.u1."""
    paper = with_duration(load_study("paper"), DURATION)
    assert paper.tuning is not None
    spec = dataclasses.replace(
        paper.tuning,
        trials=0,
        refine_iterations=ITERATIONS,
        holdout=0,
        constraint_margin=0.0,
        robust=RobustSpec(DRAWS, "mean"),
        constraints=(Constraint(NAME, max=bound, probability=PROBABILITY),),
    )
    return dataclasses.replace(paper, tuning=spec)


def main() -> None:
    probe = study_with(1e6)
    assert probe.tuning is not None
    mc = build_experiment(probe.for_tuning(), montecarlo=True)
    cost = CostModel.from_runs(mc, probe.tuning, run_draws(mc, run_seeds(probe.tuning.seed, DRAWS)))
    value = cost.evaluate(mc.p[:, None])[0].requirements[NAME]
    assert value is not None
    bound = round(value, 3)
    print(f"{NAME} of the printed gains at the {PROBABILITY} quantile of {DRAWS} draws: {value:.4f}; bound {bound}")
    rows = []
    for label, margins in (("cvar", ORIGINAL), ("quantile", quantile_margins), ("every draw", every_draw_margins)):
        constraints._margins = margins
        s = study_with(bound)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            r = tune(s, storage=f"sqlite:///{tmp}/o.db", certify_draws=200)
            wall = time.perf_counter() - t0
        ref = r.refine or {}
        cert = r.certification.certificate.requirements[0] if r.certification else None
        rows.append(
            (
                label,
                f"{ref.get('start_value', float('nan')):.5f}",
                "-" if ref.get("end_value") is None else f"{ref['end_value']:.5f}",
                str(ref.get("evaluations", "-")),
                "-" if cert is None else f"{cert.passes}/{cert.draws}",
                f"{wall:.1f}",
            )
        )
    constraints._margins = ORIGINAL
    head = ("surrogate", "start", "refined (feasible)", "points", "held-out passes", "wall s")
    widths = [max(len(x) for x in col) for col in zip(head, *rows)]
    for row in (head, *rows):
        print("  ".join(x.ljust(w) for x, w in zip(row, widths)))


if __name__ == "__main__":
    main()
