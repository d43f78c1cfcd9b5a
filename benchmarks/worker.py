"""One horizon's time and peak memory, measured in a subprocess.

``python -m benchmarks.worker STUDY --duration T`` starts itself once more as
a child (``--child``) and reports, with the child's JSON, the child's peak RSS
from ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` (exact: it is the only
child).  CasADi allocates in C++, which ``tracemalloc`` does not see, so RSS is
the measure.  The child also reports its own high-water mark after the build
and after the forward runs, so the gradient's share can be told apart.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time


def _rss_mb() -> float:
    """High-water RSS of this process so far (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(study_path: str, duration: float, repeats: int) -> dict:
    import numpy as np

    from workbench.analysis.metrics import TrackingMetrics
    from workbench.sensitivity.gradients import MetricGradients, cost_weights
    from workbench.study.build import build_experiment
    from workbench.study.overrides import with_duration
    from workbench.study.schema import load_study

    study = load_study(study_path)
    study = with_duration(study, duration)
    t0 = time.perf_counter()
    exp = build_experiment(study)
    build_s = time.perf_counter() - t0
    rss_build = _rss_mb()
    metrics = TrackingMetrics(exp.simulation).function
    forward = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        metrics(exp.x0, exp.p, exp.w)
        forward.append(time.perf_counter() - t0)
    rss_forward = _rss_mb()
    t0 = time.perf_counter()
    grad = MetricGradients(TrackingMetrics(exp.simulation)).function
    gradient_build_s = time.perf_counter() - t0
    v = cost_weights(exp.study.tuning)  # the tuning cost over METRIC_KEYS
    gradient = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        g = np.asarray(grad(exp.x0, exp.p, exp.w, v)).ravel()
        gradient.append(time.perf_counter() - t0)
    return {
        "duration_s": duration,
        "steps": exp.simulation.horizon.steps,
        "build_s": build_s,
        "forward_s": statistics.median(forward[1:]),
        "forward_first_s": forward[0],
        "gradient_build_s": gradient_build_s,
        "gradient_s": statistics.median(gradient[1:]),
        "gradient_first_s": gradient[0],
        "gradient_finite": bool(np.all(np.isfinite(g))),
        "rss_after_build_mb": rss_build,
        "rss_after_forward_mb": rss_forward,
        "rss_peak_self_mb": _rss_mb(),
    }


def montecarlo_child(study_path: str, duration: float, runs: int) -> dict:
    """Peak RSS of one Monte Carlo of ``runs`` runs, against the estimate it was admitted with."""
    from workbench.analysis.montecarlo import memory_needed, run_montecarlo
    from workbench.study.build import build_experiment
    from workbench.study.overrides import with_duration
    from workbench.study.schema import load_study

    exp = build_experiment(with_duration(load_study(study_path), duration), montecarlo=True)
    rss_build = _rss_mb()
    t0 = time.perf_counter()
    res = run_montecarlo(exp, runs, seed=0)
    return {
        "duration_s": duration,
        "runs": runs,
        "wall_s": time.perf_counter() - t0,
        "failed": len(res.failed),
        "estimate_mb": memory_needed(exp, runs) / 2**20,
        "rss_after_build_mb": rss_build,
        "rss_peak_self_mb": _rss_mb(),
    }


def measure(study_path: str, duration: float, repeats: int, env: dict | None = None, montecarlo: int | None = None) -> dict:
    """Run the child and add its peak RSS as seen by RUSAGE_CHILDREN (call from a process with no other child)."""
    cmd = [sys.executable, "-m", "benchmarks.worker", study_path, "--duration", str(duration), "--repeats", str(repeats), "--child"] + (
        [] if montecarlo is None else ["--montecarlo", str(montecarlo)]
    )
    done = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"bench worker failed: {done.stderr.strip().splitlines()[-1:]}")
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out["rss_peak_children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.worker")
    ap.add_argument("study")
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--child", action="store_true", help="measure in this process (else in a child)")
    ap.add_argument("--montecarlo", type=int, metavar="RUNS", help="measure a Monte Carlo of RUNS runs instead")
    args = ap.parse_args(argv)
    if args.child:
        out = (
            child(args.study, args.duration, args.repeats)
            if args.montecarlo is None
            else montecarlo_child(args.study, args.duration, args.montecarlo)
        )
    else:
        out = measure(args.study, args.duration, args.repeats, montecarlo=args.montecarlo)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
