"""Monte Carlo study (68)-(69): seeded draws, one batched evaluation, summary statistics.

Each run has its own integer seed derived from the study seed, so any run,
failed or not, is reproduced alone with ``--run-seed``.  Under flight conditions the
run seed also draws the run's sensor noise (its ``V``) and its plant parameters
(``[uncertainty]``), each from its own stream, so the disturbance draws are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.analysis.metrics import DISPLAY_SCALE, metrics_from_errors
from workbench.analysis.requirements import of_run, rows_of, summary, values
from workbench.model.closed_loop import channel_names
from workbench.model.plant import TRACKED
from workbench.simulation.batch import Batch, Progress
from workbench.simulation.domain import TILT_LIMIT
from workbench.study.build import Experiment

ERRORS = channel_names("err")
OBSERVATION = channel_names("obs_err")
ROWS = ERRORS + OBSERVATION + ("phi", "theta")


def run_seeds(seed: int, runs: int) -> np.ndarray:
    """One integer seed per run, derived from the study seed."""
    return np.array([s.generate_state(1)[0] for s in np.random.SeedSequence(seed).spawn(runs)], dtype=np.uint64)


def draws(run_seed: int, n: int) -> np.ndarray:
    """The ``n`` U(0, 1) draws (rand1 .. randn) of one run."""
    return np.random.default_rng(int(run_seed)).uniform(size=n)


@dataclass(frozen=True)
class RunDraws:
    """Everything random about a set of runs, from their seeds: disturbance draws ``W`` (n_rand x runs),
    parameter columns ``P`` (len(p) x runs, ``[uncertainty]`` deviations) and per-step inputs ``V``
    ((runs, nv, N+1), sensor noise; None without per-step inputs)."""

    seeds: np.ndarray
    W: np.ndarray
    P: np.ndarray
    V: np.ndarray | None


def run_draws(exp: Experiment, seeds: np.ndarray, p: np.ndarray | None = None) -> RunDraws:
    """The draws of the runs ``seeds`` (see :func:`run_seeds`) around ``p`` (default the study's), for
    Monte Carlo and robust tuning: K fixed runs are ``run_draws(exp, run_seeds(seed, K))``.

    >>> d = run_draws(exp, run_seeds(0, 8))  # doctest: +SKIP
    >>> d.P.shape[1], d.W.shape[1]  # doctest: +SKIP
    (8, 8)
    """
    seeds = np.asarray(seeds, dtype=np.uint64)
    n = exp.model.scenario.w.numel()
    W = np.column_stack([draws(s, n) for s in seeds]) if n else np.zeros((0, seeds.size))
    V = exp.run_inputs(seeds) if exp.model.nv else None
    return RunDraws(seeds=seeds, W=W, P=exp.parameter_draws(seeds, p), V=V)


@dataclass(frozen=True)
class MonteCarloResult:
    t: np.ndarray
    run_seeds: np.ndarray
    W: np.ndarray  # (n_rand, runs)
    signals: np.ndarray  # (runs, len(ROWS), N+1)
    per_run: list[dict]  # metrics (and "requirements") of each run, or the failure
    failed: list[dict]
    rows: tuple[str, ...] = ROWS  # the rows of signals: ROWS first, then the requirements' rows

    def requirements_summary(self) -> dict[str, dict[str, float | None]]:
        """mean, std, worst of each requirement over the runs that did not fail."""
        return summary([r["requirements"] for r in self.per_run if r["metrics"] is not None])

    def summary(self) -> dict[str, dict[str, dict[str, float]]]:
        """mean, std and worst of each metric and channel over the runs that did not fail."""
        ok = [r["metrics"] for r in self.per_run if r["metrics"] is not None]
        out: dict[str, dict[str, dict[str, float]]] = {}
        for metric in ("rmse", "mae"):
            out[metric] = {}
            for ch in TRACKED:
                v = np.array([m[metric][ch] for m in ok]) if ok else np.array([np.nan])
                out[metric][ch] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
                                   "worst": float(v.max())}
        return out


def _failure(t: np.ndarray, S: np.ndarray) -> dict | None:
    bad = ~np.all(np.isfinite(S), axis=0)
    for name in ("phi", "theta"):
        bad |= np.abs(S[ROWS.index(name)]) >= TILT_LIMIT
    hits = np.flatnonzero(bad)
    if not hits.size:
        return None
    k = int(hits[0])
    reason = "non-finite" if not np.all(np.isfinite(S[:, k])) else "|phi| or |theta| reached pi/2"
    return {"time": float(t[k]), "reason": reason}


def run_montecarlo(exp: Experiment, runs: int, seed: int, threads: int | None = None,
                   progress: Progress | None = None, only_seeds: np.ndarray | None = None) -> MonteCarloResult:
    """All runs as one batched evaluation over the draws."""
    seeds = run_seeds(seed, runs) if only_seeds is None else np.asarray(only_seeds, dtype=np.uint64)
    d = run_draws(exp, seeds)
    W, P = d.W, d.P
    rows = ROWS + tuple(r for r in rows_of(exp) if r not in ROWS)
    batch = Batch(exp.simulation, rows)
    S = batch.evaluate(exp.x0, P, W, threads=threads, progress=progress, V=d.V)
    uncertain = [n for n in exp.model.layout.names if n.startswith("delta_")]
    t = exp.simulation.horizon.grid
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
    per_run, failed = [], []
    for k, s in enumerate(seeds):
        fail = _failure(t, S[k])
        record = {"run": k, "run_seed": int(s), "draws": W[:, k].tolist()}
        if uncertain:
            record["plant_deviations"] = {name: float(P[exp.model.layout.slice(name), k][0]) for name in uncertain}
        if fail is None:
            record["metrics"] = metrics_from_errors(scale * S[k, : len(ERRORS)])
            record["requirements"] = values(of_run(exp, t, dict(zip(rows, S[k]))))
        else:
            record["metrics"] = record["requirements"] = None
            record["failure"] = fail
            failed.append(record)
        per_run.append(record)
    return MonteCarloResult(t=t, run_seeds=seeds, W=W, signals=S, per_run=per_run, failed=failed, rows=rows)
