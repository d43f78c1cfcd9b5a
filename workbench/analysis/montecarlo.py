"""Monte Carlo study (68)-(69): seeded draws, batched evaluation, summary statistics.

Each run has its own integer seed derived from the study seed, so any run,
failed or not, is reproduced alone with ``--run-seed``.  Under flight conditions the
run seed also draws the run's sensor noise (its ``V``) and its plant parameters
(``[uncertainty]``), each from its own stream, so the disturbance draws are unchanged.

Memory is bounded: runs are evaluated in blocks, each block is reduced to its
metrics, requirements and failures at once (its draws, noise included, are made per
block; its requirements in one numpy call per family, :func:`~workbench.analysis.requirement_blocks.requirements_of_runs`), and
only the signals of the first ``FIGURE_RUNS`` runs (drawn in Figures 7-8) and the min/max
envelope over all runs are kept.  A request whose memory would not fit
is refused before any run (:func:`check_draws_memory`), with an estimate of what it needs.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from workbench.analysis.memory import BUILD_COPIES, FLOAT_BYTES, KERNEL_COPIES, MAX_LANE_WIDTH, SHORTER, check, trajectory_bytes
from workbench.analysis.metrics import DISPLAY_SCALE, metrics_from_errors
from workbench.analysis.requirement_blocks import of_runs
from workbench.analysis.requirements import rows_of, summary, values
from workbench.analysis.run import replayed_fault
from workbench.control.registry import is_builtin
from workbench.model.plant import TRACKED, channel_names
from workbench.simulation.batch import Batch, Progress, default_threads
from workbench.simulation.domain import beyond_tilt, first_index, outside
from workbench.study.build import Experiment

ERRORS = channel_names("err")
OBSERVATION = channel_names("obs_err")
ROWS = ERRORS + OBSERVATION + ("phi", "theta")

FIGURE_RUNS = 50  # runs whose signals are kept and drawn in Figures 7-8 (the paper's 50); the envelope has all
BLOCK_PER_THREAD = 4  # runs per thread in one evaluated block, reduced before the next block
# a plug-in's non-finite runs replayed alone to tell its law's fault from a divergence: the first few
# (each costs one single run), so that a study whose runs all diverge stays a Monte Carlo of failures
FAULT_REPLAYS = 3
# one run's record (draws, metrics, seed as Python dicts and floats): ~1.7 KB by tracemalloc on the paper study
RECORD_BYTES = 2048


def run_seeds(seed: int, runs: int) -> np.ndarray:
    """One integer seed per run, derived from the study seed."""
    return np.array([s.generate_state(1)[0] for s in np.random.SeedSequence(seed).spawn(runs)], dtype=np.uint64)


def draws(run_seed: int, n: int) -> np.ndarray:
    """The ``n`` U(0, 1) draws (rand1 .. randn) of one run."""
    return np.random.default_rng(int(run_seed)).uniform(size=n)


def memory_needed(exp: Experiment, runs: int, threads: int | None = None) -> int:
    """Estimated peak bytes of :func:`run_montecarlo` with ``runs`` runs (not counting the process itself).

    The built experiment; the kept figure signals (whole blocks, up to the one holding run FIGURE_RUNS)
    and the envelope; the blocks in flight beyond them (the one reduced and the one simulated; without
    any, one block for joining the kept ones); the whole trajectory (every state and signal) each thread
    integrates; the per-run records.  Example: the paper study (30 001 points), 50 runs, 2 threads: about 0.25 GB.
    """
    points = exp.simulation.horizon.steps + 1
    threads = threads or default_threads()
    row = len(monte_carlo_rows(exp)) * points * FLOAT_BYTES
    noise = exp.model.nv * points * FLOAT_BYTES  # one V per run of a block
    block = min(runs, threads * max(BLOCK_PER_THREAD, MAX_LANE_WIDTH))
    kept_runs = min(runs, -(-FIGURE_RUNS // block) * block)
    in_flight = 2 * block if runs > kept_runs else block
    kept = (kept_runs + in_flight + 2) * row + block * noise + runs * RECORD_BYTES
    return trajectory_bytes(exp, BUILD_COPIES) + kept + min(threads, block) * trajectory_bytes(exp, KERNEL_COPIES)


def check_draws_memory(exp: Experiment, draws: int, threads: int | None = None, command: str = "montecarlo", extra: int = 0) -> int:
    """Refuse (``InputError``) ``draws`` Monte Carlo runs whose estimated memory, with ``extra`` bytes, exceeds
    what is available; else the estimate (bytes beyond the process); ``command`` starts the message.

    Example: ``check_draws_memory(exp, 50)`` returns about 2.5e8 on the paper study; on a 10^8-step
    horizon it raises ``montecarlo: 50 runs of 100000001 points need about … GiB of memory, …``.
    """
    points = exp.simulation.horizon.steps + 1
    change = "use fewer runs, " + SHORTER.removeprefix("use ")
    return check(command, memory_needed(exp, draws, threads) + extra, f"{draws} runs of {points} points", change)


def monte_carlo_rows(exp: Experiment) -> tuple[str, ...]:
    """The rows a Monte Carlo keeps per run: :data:`ROWS`, then those the requirements read."""
    return ROWS + tuple(r for r in rows_of(exp) if r not in ROWS)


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
    """
    seeds = np.asarray(seeds, dtype=np.uint64)
    n = exp.model.scenario.w.numel()
    W = np.column_stack([draws(s, n) for s in seeds]) if n else np.zeros((0, seeds.size))
    V = exp.run_inputs(seeds) if exp.model.nv else None
    return RunDraws(seeds=seeds, W=W, P=exp.parameter_draws(seeds, p), V=V)


@dataclass(frozen=True)
class MonteCarloRuns:
    """The runs of a Monte Carlo study: kept signals, per-run metrics and failures (the command's result wraps it)."""

    t: np.ndarray
    run_seeds: np.ndarray
    W: np.ndarray  # (n_rand, runs)
    per_run: list[dict]  # metrics (and "requirements") of each run, or the failure
    failed: list[dict]
    envelope_low: np.ndarray  # (len(rows), N+1): min over the runs whose row is finite throughout
    envelope_high: np.ndarray
    envelope_runs: np.ndarray  # (len(rows),): how many runs each row's envelope covers
    rows: tuple[str, ...] = ROWS  # the rows of signals: ROWS first, then the requirements' rows
    # the figure runs' signals as simulated, block by block (runs, rows, N+1), until `signals` joins them into one
    kept_blocks: list[np.ndarray] = field(default_factory=list, repr=False, compare=False)

    @property
    def signals(self) -> np.ndarray:
        """(min(runs, FIGURE_RUNS), len(rows), N+1): the runs drawn in the figures, joined on first use
        (each block freed once copied: no second copy of them all, and none when nobody reads them)."""
        if len(self.kept_blocks) != 1:
            joined = np.empty((sum(len(b) for b in self.kept_blocks), len(self.rows), self.t.size))
            start = 0
            while self.kept_blocks:
                block = self.kept_blocks.pop(0)
                joined[start : start + len(block)] = block
                start += len(block)
                del block
            self.kept_blocks.append(joined)
        return self.kept_blocks[0]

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
                out[metric][ch] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "worst": float(v.max())}
        return out


def _failure(t: np.ndarray, S: np.ndarray) -> dict | None:
    k = first_index(outside(S, S[ROWS.index("phi")], S[ROWS.index("theta")]))
    if k is None:
        return None
    reason = "non-finite" if not np.all(np.isfinite(S[:, k])) else "|phi| or |theta| reached pi/2"
    return {"time": float(t[k]), "reason": reason}


def _fold_envelope(S: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Fold a block ``S`` (runs, rows, N+1) into the envelope ``low``/``high``, each row of each run only
    if finite throughout; returns which are (runs, rows).  Row by row, so that the max reads what the
    min just brought into the cache; a NaN or an infinity reaches the min or the max, so a finite row
    needs no other pass."""
    finite = np.ones(S.shape[:2], dtype=bool)
    for r in range(S.shape[1]):
        X = S[:, r]
        row_low, row_high = X.min(axis=0), X.max(axis=0)
        if not (np.isfinite(row_low).all() and np.isfinite(row_high).all()):
            finite[:, r] = ok = np.all(np.isfinite(X), axis=1)
            row_low = np.where(ok[:, None], X, np.inf).min(axis=0)
            row_high = np.where(ok[:, None], X, -np.inf).max(axis=0)
        np.minimum(low[r], row_low, out=low[r])
        np.maximum(high[r], row_high, out=high[r])
    return finite


def _owned(S: np.ndarray) -> np.ndarray:
    """``S`` itself if it holds all the memory it keeps alive, else a copy (a few runs of a bigger block)."""
    base = S if S.base is None else S.base
    return S if getattr(base, "nbytes", 0) == S.nbytes else S.copy()


def run_montecarlo(
    exp: Experiment,
    runs: int,
    seed: int,
    threads: int | None = None,
    progress: Progress | None = None,
    only_seeds: np.ndarray | None = None,
) -> MonteCarloRuns:
    """All runs, evaluated in blocks that are reduced to metrics as they come (bounded memory).

    Example: ``run_montecarlo(exp, 50, seed=0).summary()["rmse"]["z"]["mean"]``.
    """
    seeds = run_seeds(seed, runs) if only_seeds is None else np.asarray(only_seeds, dtype=np.uint64)
    total = int(seeds.size)
    check_draws_memory(exp, total, threads)
    rows = monte_carlo_rows(exp)
    batch = Batch(exp.simulation, rows)
    uncertain = [n for n in exp.model.layout.names if n.startswith("delta_")]
    W = np.zeros((exp.model.scenario.w.numel(), total))
    t = exp.simulation.horizon.grid
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
    n_kept = min(total, FIGURE_RUNS)
    kept: list[np.ndarray] = []
    low = np.full((len(rows), t.size), np.inf)
    high = np.full((len(rows), t.size), -np.inf)
    covered = np.zeros(len(rows), dtype=int)
    threads = threads or default_threads()
    block = threads * max(BLOCK_PER_THREAD, batch.lane_width)  # whole lane chunks per thread
    # the lane kernel whenever there is one, even for a single run (a chunk costs ~1.2 scalar runs): the same
    # bits for any thread count, any block, and for a run reproduced alone with --run-seed
    use_lanes = batch.lane is not None
    deviations = {name: exp.model.layout.slice(name) for name in uncertain}
    phi, theta = rows.index("phi"), rows.index("theta")
    per_run: list[dict] = []
    failed: list[dict] = []
    starts = list(range(0, total, block))
    replays = 0 if is_builtin(exp.kind) else FAULT_REPLAYS

    def simulate(start: int) -> tuple[slice, RunDraws, np.ndarray]:
        cols = slice(start, min(start + block, total))

        def report(done: int, _: int) -> None:
            if progress is not None:
                progress(start + done, total)

        d = run_draws(exp, seeds[cols])
        return cols, d, batch.evaluate(exp.x0, d.P, d.W, threads=threads, progress=report, V=d.V, use_lanes=use_lanes)

    # Pipelined: the next block is simulated (native threads, the GIL released) while this one is reduced.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="workbench-mc") as pool:
        pending = pool.submit(simulate, starts[0]) if starts else None
        for i in range(len(starts)):
            assert pending is not None
            cols, d, S = pending.result()
            pending = pool.submit(simulate, starts[i + 1]) if i + 1 < len(starts) else None
            W[:, cols] = d.W
            if cols.start < n_kept:
                kept.append(_owned(S[: min(n_kept, cols.stop) - cols.start]))
            finite = _fold_envelope(S, low, high)  # (runs, rows): a row enters the envelope only if finite throughout
            covered += finite.sum(axis=0)
            tilt = np.maximum(np.abs(S[:, phi]).max(axis=1), np.abs(S[:, theta]).max(axis=1))
            healthy = finite.all(axis=1) & ~beyond_tilt(tilt)
            fails = [None if healthy[j] else _failure(t, S[j]) for j in range(len(S))]
            for j in [j for j, f in enumerate(fails) if f is not None and f["reason"] == "non-finite"][:replays]:
                replays -= 1  # a plug-in law that turned non-finite on finite states: its fault, exit 2
                if (fault := replayed_fault(exp, d.P[:, j], d.W[:, j], None if d.V is None else d.V[j])) is not None:
                    raise fault
            ok = [j for j, f in enumerate(fails) if f is None]
            # the requirements of the block's finished runs at once (their rows, views when all finished)
            done = {name: S[:, r] if len(ok) == len(S) else S[ok, r] for r, name in enumerate(rows)}
            reqs = iter(of_runs(exp, t, done) if ok else [])
            for j, k in enumerate(range(cols.start, cols.stop)):
                record = {"run": k, "run_seed": int(seeds[k]), "draws": d.W[:, j].tolist()}
                if uncertain:
                    record["plant_deviations"] = {name: float(d.P[at, j][0]) for name, at in deviations.items()}
                fail = fails[j]
                if fail is None:
                    record["metrics"] = metrics_from_errors(scale * S[j, : len(ERRORS)])
                    record["requirements"] = values(next(reqs))
                else:
                    record["metrics"] = record["requirements"] = None
                    record["failure"] = fail
                    failed.append(record)
                per_run.append(record)
            del S, d, done
    return MonteCarloRuns(
        t=t,
        run_seeds=seeds,
        W=W,
        per_run=per_run,
        failed=failed,
        envelope_low=low,
        envelope_high=high,
        envelope_runs=covered,
        rows=rows,
        kept_blocks=kept,
    )
