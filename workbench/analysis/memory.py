"""Memory estimates, checked before any work: a command that would not fit exits 2 at once.

A command that allocates per step or per draw estimates its peak resident memory from the horizon's
points, the rows of its model (states, signals, per-step inputs) and its runs, draws or batch, and
refuses (:class:`~workbench.errors.InputError`, one line: the estimate, what is available, what to
change) when that exceeds the available memory (``WORKBENCH_MEMORY_MB`` overrides it).  The factors
come from peaks of RSS measured per command: docs/cli.md, "Memory".

>>> gib(3 * 2**30), gib(5 * 2**20), gib(2**41)
('3.00 GiB', '5 MiB', '2.0 TiB')
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

from workbench.analysis.requirement_graphs import is_graph
from workbench.analysis.requirements import signals_needed
from workbench.errors import InputError
from workbench.model.plant import STATE_NAMES
from workbench.study.build import Experiment
from workbench.study.schema import Study
from workbench.study.tuning_spec import TuningSpec

MEMORY_ENV = "WORKBENCH_MEMORY_MB"  # overrides the available memory (MiB)
BASELINE_BYTES = 160 * 2**20  # the process itself: 55 MiB of RSS after a 0.1 s simulate, 129 MiB after 3 s under flight conditions
FLOAT_BYTES = 8
# The widest lane chunk (workbench.simulation.lanes: K = 8 with AVX-512).
MAX_LANE_WIDTH = 8
# Copies of a trajectory (one float per point and row of the model), measured peaks with a margin:
# a built experiment holds CasADi's dense sparsity patterns of X and Y (one 8-byte index per entry),
# made twice while building (peak 2.1 copies on the paper study, 300k points).
BUILD_COPIES = 2.5
# simulate: the build, the warm run's X and Y, the tracking errors and the requirements (peak 2.5 on the
# paper study, 3.1 under flight conditions: the per-step inputs and the held signals)
SIMULATE_COPIES = 4.0
# sensitivity, every method: the metric and cost-gradient graphs on the native loop, their adjoint tapes
# (the reverse sweep stores every state) and the forward time series of the top gains (peaks 20.4
# linearised, 13.7 smoothed, 10.2 exact; paper study, 10k-100k points)
SENSITIVITY_COPIES = 24.0
# a threaded map or a lane chunk working on one run: its X and Y (the scalar kernel's work arrays)
KERNEL_COPIES = 2.0
# the refinement's gradient per thread: the reverse sweep's tape and its work arrays
ADJOINT_COPIES = 4.0
# the draw columns of robust tuning: run_draws' V, its column-major copy and the stacked draws
DRAW_COPIES = 3
# export --verify: the software-in-the-loop run's own X, Y and commands, beside the reference simulate it is
# compared with (a second build, its run and requirements)
SIL_COPIES = 2.0
# discretisation: the runs at dt/2 and dt/4 (REFINEMENTS of analysis/discretisation.py), the last the largest
FINEST = 4


def available_memory() -> int:
    """Bytes this process may use: ``WORKBENCH_MEMORY_MB`` if set, else the kernel's MemAvailable.

    Example: with ``WORKBENCH_MEMORY_MB=512``, ``available_memory() == 512 * 2**20``.
    """
    if MEMORY_ENV in os.environ:
        text = os.environ[MEMORY_ENV]
        if not text.isdigit():
            raise InputError(f"environment {MEMORY_ENV}={text!r}: must be a whole number of MiB")
        return int(text) * 2**20
    try:
        with open("/proc/meminfo") as fh:
            info = dict(line.split(":", 1) for line in fh)
        return int(info["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


def gib(n: float) -> str:
    """``n`` bytes for a message: TiB from 1 TiB on, GiB from 1 GiB on, else MiB."""
    if n >= 2**40:
        return f"{n / 2**40:.1f} TiB"
    return f"{n / 2**30:.2f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


def check(command: str, need: int, what: str, change: str, bound: str = "about") -> int:
    """Refuse (``InputError``) when ``need`` bytes beyond the process itself do not fit; else ``need``.

    The message: ``"{command}: {what} need {bound} X of memory, Y available; {change}"``, X the estimated
    peak with the process itself (``bound`` "at least" for a lower bound)."""
    total, have = need + BASELINE_BYTES, available_memory()
    if total > have:
        raise InputError(f"{command}: {what} need {bound} {gib(total)} of memory, {gib(have)} available; {change}")
    return need


def study_points(study: Study) -> int:
    """Points of the study's horizon, ``N + 1``."""
    return round(study.simulation.duration / study.simulation.dt) + 1


def rows(exp: Experiment) -> int:
    """Rows of one point of a run of ``exp``: its states, signals and per-step inputs."""
    model = exp.model
    return len(model.state_names) + len(model.signal_names) + model.nv


def trajectory_bytes(exp: Experiment, copies: float = 1.0, points: int | None = None) -> int:
    """``copies`` trajectories of ``exp`` (every row at every point), at ``points`` (default its horizon's)."""
    n = exp.simulation.horizon.steps + 1 if points is None else points
    return math.ceil(copies * n * rows(exp) * FLOAT_BYTES)


SHORTER = "use a shorter --duration or a larger dt"


def check_horizon(study: Study, command: str, experiments: int = 1) -> int:
    """Before building: refuse a horizon whose ``experiments`` builds alone cannot fit, counting only the
    plant's states (every closed loop has them), so this never refuses what the full estimate would not.

    >>> from workbench.study.schema import load_study
    >>> check_horizon(load_study("paper"), "simulate") < 2**30
    True
    """
    points = study_points(study)
    need = math.ceil(experiments * BUILD_COPIES * points * len(STATE_NAMES) * FLOAT_BYTES)
    return check(command, need, f"{points} points", SHORTER, bound="at least")


def simulate_memory(exp: Experiment, discretisation: bool = False) -> int:
    """Peak bytes of ``simulate`` on ``exp`` beyond the process; with ``discretisation`` also its runs at
    dt/2 and dt/4, built and run while the first is kept."""
    return trajectory_bytes(exp, SIMULATE_COPIES) + (discretisation_memory(exp) if discretisation else 0)


def discretisation_memory(exp: Experiment) -> int:
    """Peak bytes of a discretisation estimate on ``exp``: its run at dt/4, built and run."""
    return trajectory_bytes(exp, SIMULATE_COPIES, FINEST * (exp.simulation.horizon.steps + 1))


def check_simulate(experiments: Sequence[Experiment], discretisation: bool = False, command: str = "simulate") -> int:
    """Refuse ``simulate`` (one experiment) or ``compare`` (both, kept together) when they cannot fit."""
    need = sum(simulate_memory(e, discretisation) for e in experiments)
    points = experiments[0].simulation.horizon.steps + 1
    return check(command, need, f"{points} points", SHORTER + (" or no --discretisation" if discretisation else ""))


def check_parts(command: str, kept: Sequence[int], passing: Sequence[int], what: str, change: str) -> int:
    """Refuse a command of several parts: those it keeps to the end (``kept``, summed) and the largest of
    those it makes and drops (``passing``).

    >>> check_parts("reproduce", [2**20, 2**20], [3 * 2**20, 2**20], "3 parts", SHORTER)
    5242880
    """
    return check(command, sum(kept) + max(passing, default=0), what, change)


def export_memory(exp: Experiment, verify: bool) -> int:
    """Peak bytes of ``export`` on the built ``exp`` beyond the process: the build; with ``verify`` also the
    reference ``simulate`` (built and run) and the software-in-the-loop run beside it."""
    return trajectory_bytes(exp, BUILD_COPIES) + (simulate_memory(exp) + trajectory_bytes(exp, SIL_COPIES) if verify else 0)


def check_export(exp: Experiment, verify: bool) -> int:
    """Refuse an export whose build (and with ``verify`` its software-in-the-loop check) cannot fit."""
    points = exp.simulation.horizon.steps + 1
    return check("export", export_memory(exp, verify), f"{points} points", SHORTER + (" or no --verify" if verify else ""))


def sensitivity_memory(exp: Experiment) -> int:
    """Peak bytes of ``sensitivity`` on ``exp`` beyond the process (any method)."""
    return trajectory_bytes(exp, SENSITIVITY_COPIES)


def check_sensitivity(exp: Experiment) -> int:
    """Refuse a sensitivity analysis whose graphs and adjoint tapes cannot fit."""
    points = exp.simulation.horizon.steps + 1
    return check("sensitivity", sensitivity_memory(exp), f"{points} points", SHORTER)


def tune_memory(mc: Experiment, spec: TuningSpec, workers: int, rows_read: int = 0) -> int:
    """Peak bytes of ``tune`` beyond the process: the nominal and the Monte Carlo builds, the robust
    draw columns (per-step inputs included), one batch's tiled columns, each run's rows that the
    constrained requirements read (``rows_read``), the kernels' work per thread and the refinement's
    gradients (a tape per thread)."""
    points = mc.simulation.horizon.steps + 1
    draws = spec.robust.draws if spec.robust is not None else 1
    column = mc.model.scenario.w.numel() + len(mc.model.layout.names) + mc.model.nv * points
    draw_bytes = draws * column * FLOAT_BYTES
    threads = max(1, workers)
    runs = spec.batch * draws
    build = 2 * trajectory_bytes(mc, BUILD_COPIES)
    evaluate = spec.batch * draw_bytes + 2 * runs * rows_read * points * FLOAT_BYTES
    evaluate += min(runs, threads * MAX_LANE_WIDTH) * trajectory_bytes(mc, KERNEL_COPIES)
    refine = min(draws, threads) * trajectory_bytes(mc, ADJOINT_COPIES) if spec.refine else 0
    return build + max(DRAW_COPIES * draw_bytes, draw_bytes + max(evaluate, refine))


def check_tune_memory(mc: Experiment, spec: TuningSpec, workers: int) -> int:
    """Refuse a tuning whose robust draws, batch or horizon cannot fit (``mc``: the Monte Carlo experiment
    the draws run on; ``workers``: the threads a batch runs on)."""
    duration = mc.simulation.horizon.duration
    numpy_defined = tuple(c.name for c in spec.constraints if not is_graph(c.name, duration, spec.requirements))
    need = tune_memory(mc, spec, workers, len(signals_needed(numpy_defined)))
    points = mc.simulation.horizon.steps + 1
    draws = spec.robust.draws if spec.robust is not None else 1
    what = f"{draws} draws x batch {spec.batch} of {points} points"
    return check("tune", need, what, "use fewer [tuning.robust] draws, a smaller [tuning] batch, a shorter --duration or a larger dt")
