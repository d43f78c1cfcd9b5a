"""Certification and the shipped robust tune: wall times against what a user would otherwise run.

The certification of N held-out draws is compared with the same draws simulated one at a time
(``Simulation.run`` per draw, then the requirements in numpy: the loop a user writes by hand),
timed on a sample of draws and scaled linearly (every draw is the same horizon).  The robust tune
is ``workbench tune`` of the study as shipped (search, refinement, certification) in a subprocess,
outside ``--quick`` only.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from workbench.analysis.certificate import held_out_seeds
from workbench.analysis.montecarlo import run_draws
from workbench.analysis.requirements import of_run
from workbench.application.certify import certify
from workbench.study.build import build_experiment
from workbench.study.schema import Study
from workbench.tuning.certification import tuning_seeds

SAMPLE_DRAWS = 10  # draws of the one-at-a-time loop, scaled to N
TUNE_BUDGET_S = 600.0  # the shipped robust tune's target (search + refinement + certification)


def certification(study: Study, draws: int) -> dict:
    """``certify`` of ``draws`` draws (warm compile cache) and the one-at-a-time loop over a sample, scaled."""
    assert study.tuning is not None
    certify(study, draws=2)  # builds and compiles once, as a second command on the same study would find it
    t0 = time.perf_counter()
    result = certify(study, draws=draws)
    wall = time.perf_counter() - t0
    flying = study.for_tuning()
    mc = build_experiment(flying, montecarlo=True)
    seeds = held_out_seeds(study.tuning.seed, SAMPLE_DRAWS, exclude=tuning_seeds(study.tuning))
    d = run_draws(mc, seeds)
    t0 = time.perf_counter()
    for k in range(SAMPLE_DRAWS):
        tr = mc.simulation.run(mc.x0, d.P[:, k], d.W[:, k], None if d.V is None else d.V[k])
        of_run(mc, tr.t, tr)
    loop = (time.perf_counter() - t0) * draws / SAMPLE_DRAWS
    return {
        "draws": draws,
        "wall_s": wall,
        "run_s": result.wall_s,
        "threads": result.threads,
        "one_at_a_time_s": loop,
        "ratio": loop / wall,
        "verdict": result.certificate.verdict,
        "target_s": 10.0,
    }


def robust_tune(study_path: Path) -> dict:
    """``workbench tune`` of the shipped study as committed, in a fresh folder, certified on 500 draws
    (not in --quick: a shortened search would measure another tune, and none of its trials may be feasible)."""
    extra = ["--certify-draws", "500"]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "workbench", "tune", str(study_path), "--out", tmp, *extra], capture_output=True, text=True, check=False
        )
        wall = time.perf_counter() - t0
    lines = [line for line in proc.stdout.splitlines() if line.startswith(("CERTIFIED", "NOT CERTIFIED"))]
    return {
        "args": extra,
        "wall_s": wall,
        "returncode": proc.returncode,
        "verdict": lines[-1].split(":")[0] if lines else None,
        "target_s": TUNE_BUDGET_S,
        "within_target": wall <= TUNE_BUDGET_S,
    }


def summary_rows(res: dict) -> list[tuple[str, str, str]]:
    """The table rows of both measurements (those present)."""
    rows = []
    if "certification" in res:
        c = res["certification"]
        rows.append(
            (
                f"certify, {c['draws']} held-out draws ({c['threads']} threads)",
                f"{c['wall_s']:.2f} s",
                f"x{c['ratio']:.1f} the draws one at a time ({c['one_at_a_time_s']:.1f} s, scaled from {SAMPLE_DRAWS}); "
                f"target <= {c['target_s']:g} s; {c['verdict']}",
            )
        )
    if "robust_tune" in res:
        t = res["robust_tune"]
        rows.append(
            (
                "robust tune of the shipped study (search, refinement, certification)",
                f"{t['wall_s']:.1f} s",
                f"tune {' '.join(t['args'])}; target <= {t['target_s']:g} s; exit {t['returncode']}, {t['verdict']}",
            )
        )
    return rows
