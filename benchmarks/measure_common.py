"""The helpers every measurement of ``workbench bench`` shares: the machine, its calibration,
median wall times, temporary environment variables, the compiler settings."""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from workbench.simulation import compile as jit
from workbench.simulation import rk4
from workbench.study.overrides import with_duration
from workbench.study.schema import Study


def machine() -> dict:
    """The host: platform, CPU model, core count, the vector ISA the lane kernel is built for and its lanes."""
    from workbench.simulation.lanes import LaneConfig, cpu_model, host_isas

    lanes = LaneConfig.from_env()
    return {
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "isa": lanes.isa.name,
        "host_isas": list(host_isas()),
        "lanes": lanes.lanes,
        "python": sys.version.split()[0],
    }


# The calibration workload: libm's pow over this many values, this many times (~0.1 s on one
# core: long enough that starting threads does not count; pow/exp/log dominate our step).
CALIBRATION_VALUES = 1_000_000
CALIBRATION_ROUNDS = 25


def calibration(repeats: int) -> dict:
    """How fast this machine is right now, and what a second core adds.

    A fixed CPU-bound workload (numpy ``power`` over CALIBRATION_VALUES values, no
    allocation) timed alone, then on every core at once (threads: numpy releases the
    GIL in its loops), the fastest of several samples each.  ``scaling`` is the ceiling
    of every threaded speed-up below; on machines whose cores share a physical core (or
    a busy host) it is well under the core count.  Rerunning the bench when ``single_s`` differs tells noise from change."""
    import threading

    cores = os.cpu_count() or 1
    x = np.linspace(0.01, 10.0, CALIBRATION_VALUES)
    outs = [np.empty_like(x) for _ in range(cores)]

    def work(k: int = 0) -> None:
        for _ in range(CALIBRATION_ROUNDS):
            np.power(x, 0.6, out=outs[k])

    def parallel() -> None:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(cores)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    # minima of at least 5 samples: the machine's capability, not its momentary load
    single = min(timed(work, max(5, repeats))[1])
    together = min(timed(parallel, max(5, repeats))[1])
    return {
        "workload": f"numpy.power over {CALIBRATION_VALUES} values x {CALIBRATION_ROUNDS}",
        "single_s": single,
        "all_cores_s": together,
        "cores": cores,
        "scaling": cores * single / together,
    }


def timed(fn: Callable[[], object], repeats: int, warmup: bool = True) -> tuple[float, list[float]]:
    """Median wall time of ``repeats`` calls of ``fn`` (and every sample)."""
    if warmup:
        fn()
    samples = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), samples


def shortened(study: Study, duration: float) -> Study:
    return with_duration(study, duration)


@contextmanager
def environment(**values: str | None) -> Iterator[None]:
    """Temporarily set (or, with None, remove) environment variables."""
    old = {k: os.environ.get(k) for k in values}
    try:
        for k, v in values.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def jit_description() -> dict:
    cfg = jit.JitConfig.from_env()
    return {
        "enabled": cfg.enabled,
        "active": jit.jit_active(cfg),
        "compiler": cfg.compiler,
        "compiler_version": jit.compiler_identity(cfg.compiler).splitlines()[-1] if cfg.compiler else None,
        "flags": list(cfg.flags),
        "cache_dir": str(cfg.cache_dir),
        "backend": "native" if jit.jit_active(cfg) else "vm",
        "vm_block_steps": rk4.BLOCK_STEPS,
    }
