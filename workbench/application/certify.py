"""``certify``: the study's gains on held-out draws under its tuning conditions (:mod:`workbench.tuning.certification`)."""

from __future__ import annotations

import dataclasses

from workbench.analysis.certificate import DEFAULT_CONFIDENCE, DEFAULT_DRAWS
from workbench.analysis.memory import check_horizon
from workbench.errors import InputError
from workbench.simulation.batch import Progress
from workbench.study.build import build_experiment
from workbench.study.overrides import with_duration
from workbench.study.schema import Study, StudyError
from workbench.tuning.certification import CertifyResult, certify_experiment

MAX_DRAWS = 100_000


def certify(
    study: Study,
    *,
    draws: int = DEFAULT_DRAWS,
    probability: float | None = None,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = None,
    duration: float | None = None,
    threads: int | None = None,
    progress: Progress | None = None,
) -> CertifyResult:
    """Certify the study's gains on ``draws`` held-out draws under its tuning conditions.

    ``probability`` (default: each constraint's own, else 0.95) is the share of draws each requirement of
    ``[tuning.constraints]`` must hold on; ``confidence`` that of the Clopper–Pearson lower bound;
    ``seed`` (default ``[tuning] seed``) the stream the held-out run seeds come from.

    >>> from workbench.study.schema import load_study
    >>> result = certify(load_study("paper"), draws=2, duration=0.2)
    >>> result.certificate.draws, [r.constraint.name for r in result.certificate.requirements][:2]
    (2, ['peak.uF', 'min.uF'])
    """
    if not 1 <= draws <= MAX_DRAWS:
        raise InputError(f"--draws must be in [1, {MAX_DRAWS}], got {draws}")
    if probability is not None and not 0.0 < probability <= 1.0:
        raise InputError(f"--probability must be in (0, 1], got {probability:g}")
    if not 0.0 < confidence < 1.0:
        raise InputError(f"--confidence must be in (0, 1), got {confidence:g}")
    if study.tuning is None or not study.tuning.constraints:
        raise StudyError(study.path, "tuning.constraints", "certify needs [tuning.constraints]: the requirements to certify")
    spec = study.tuning if seed is None else dataclasses.replace(study.tuning, seed=seed)
    flying = with_duration(study, duration).for_tuning()
    check_horizon(flying, "certify", experiments=2)
    mc = build_experiment(flying, montecarlo=True)
    nominal = build_experiment(flying)
    return certify_experiment(
        mc, nominal, spec, mc.p, draws=draws, probability=probability, confidence=confidence, threads=threads, progress=progress
    )
