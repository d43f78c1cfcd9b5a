"""The public Python API: ``import workbench as wb``.

Every entry point of :class:`Study` returns the typed result of the command of its name
(:mod:`workbench.application`); the CLI calls the same use cases, and ``result.to_json()`` is the
command's ``--json``.

Example::

    >>> import workbench as wb
    >>> study = wb.load_study("paper", overrides={"simulation.duration": 1.0})
    >>> run = study.simulate(gains={"lambda1": 2.0, "eps2[theta]": 4.0})
    >>> run["z"].shape == run.t.shape
    True

Units: time in s; states and signals in SI units, angles in rad (``run["phi"]``); the metrics
(``run.metrics["rmse"]["z"]``) in the units of Table 1: z in m, angles in deg.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from workbench.analysis.certificate import DEFAULT_CONFIDENCE, DEFAULT_DRAWS
from workbench.application import compare as compare_case
from workbench.application import montecarlo as montecarlo_case
from workbench.application import simulate as simulate_case
from workbench.application.compare import ComparisonResult
from workbench.application.montecarlo import MonteCarloResult
from workbench.application.simulate import SimulationResult
from workbench.application.tune_result import TuneResult
from workbench.control.registry import class_gain_specs, controller_class
from workbench.export.use_case import ExportResult

if TYPE_CHECKING:
    from workbench.tuning.certification import CertifyResult
from workbench.model.parameters import AXES
from workbench.resources import resolve_study, study_names
from workbench.sensitivity import SensitivityResult
from workbench.study import schema
from workbench.study.build import build_experiment
from workbench.study.overrides import ROLES, apply_gains_file, with_duration

__all__ = [
    "ComparisonResult",
    "MonteCarloResult",
    "SensitivityResult",
    "SimulationResult",
    "Study",
    "TuneResult",
    "load_study",
    "parse_study",
]

Gains = Mapping[str, float | list[float] | tuple[float, float, float]]


@dataclass(frozen=True)
class Study:
    """A validated study and the entry points of every analysis.

    Build it with :func:`load_study` or :func:`parse_study`.  ``duration`` (s) runs any analysis on
    another horizon (same ``dt``), as ``--duration`` does.
    """

    spec: schema.Study

    @property
    def name(self) -> str:
        return self.spec.name

    def with_gains(self, gains: Gains, role: str = "controller") -> Study:
        """This study with ``gains`` over the ``role`` section's; slot names such as ``"eps2[theta]"`` allowed.

        Example::

            >>> import workbench as wb
            >>> wb.load_study("paper").with_gains({"lambda1": 2.0}).gains()["lambda1"]
            2.0
        """
        return Study(_merge_gains(self.spec, gains, role))

    def gains(self, role: str = "controller") -> dict[str, float]:
        """The gains the ``role`` controller runs with, by slot name (``"eps2[theta]"`` …).

        Example::

            >>> import workbench as wb
            >>> wb.load_study("paper").gains()["lambda1"]
            0.2
        """
        exp = build_experiment(self.spec, role)
        names = {n for s in exp.model.controller.gain_specs for n in s.slot_names()}
        return {n: float(v) for n, v in zip(exp.model.layout.slot_names(), exp.p) if n in names}

    def simulate(
        self, gains: Gains | None = None, baseline: bool = False, duration: float | None = None, discretisation: bool = False
    ) -> SimulationResult:
        """Simulate the ``[controller]`` (or ``[baseline]``) with ``gains`` over the study's (``workbench simulate``).

        Gains are validated as in a study file, with the same one-line :class:`StudyError`.

        Example::

            >>> import workbench as wb
            >>> run = wb.load_study("paper").simulate(gains={"lambda1": 2.0}, duration=0.2)
            >>> sorted(run.metrics["rmse"]), float(run.t[-1])
            (['phi', 'psi', 'theta', 'z'], 0.2)
        """
        spec = self.spec if gains is None else _merge_gains(self.spec, gains, "baseline" if baseline else "controller")
        return simulate_case.simulate(spec, baseline=baseline, discretisation=discretisation, duration=duration)

    def compare(self, gains: Gains | None = None, duration: float | None = None, discretisation: bool = False) -> ComparisonResult:
        """``[controller]`` (with ``gains``) and ``[baseline]`` on the same scenario (``workbench compare``).

        Example::

            >>> import workbench as wb
            >>> comparison = wb.load_study("paper").compare(duration=0.2)
            >>> list(comparison), comparison["ftdsc"].kind
            (['ntsm-dsc', 'ftdsc'], 'ftdsc')
        """
        spec = self.spec if gains is None else _merge_gains(self.spec, gains, "controller")
        return compare_case.compare(spec, discretisation=discretisation, duration=duration)

    def montecarlo(
        self,
        runs: int | None = None,
        seed: int | None = None,
        baseline: bool = False,
        threads: int | None = None,
        duration: float | None = None,
        discretisation: bool = False,
    ) -> MonteCarloResult:
        """The Monte Carlo study of (68)-(69) (``workbench montecarlo``).

        Example::

            >>> import workbench as wb
            >>> mc = wb.load_study("paper").montecarlo(runs=2, seed=0, duration=0.2)
            >>> mc.to_json()["runs"], sorted(mc.metrics)
            (2, ['mae', 'rmse'])
        """
        return montecarlo_case.montecarlo(
            self.spec, runs=runs, seed=seed, baseline=baseline, threads=threads, discretisation=discretisation, duration=duration
        )

    def certify(
        self,
        draws: int = DEFAULT_DRAWS,
        probability: float | None = None,
        confidence: float = DEFAULT_CONFIDENCE,
        duration: float | None = None,
    ) -> CertifyResult:
        """The study's gains on ``draws`` held-out draws under its tuning conditions (``workbench certify``).

        Example::

            >>> import workbench as wb
            >>> c = wb.load_study("paper").certify(draws=3, duration=0.2).certificate
            >>> c.draws, c.verdict
            (3, 'not certified')
        """
        from workbench.application.certify import certify

        return certify(self.spec, draws=draws, probability=probability, confidence=confidence, duration=duration)

    def sensitivity(
        self, plant: bool = False, top: int | None = None, duration: float | None = None, method: str | None = None
    ) -> SensitivityResult:
        """Reported gradients (each with its verdict) and elasticities of the metrics (``workbench sensitivity``);
        ``method`` as ``--method`` (default: the study's, else linearised)."""
        from workbench.sensitivity import analyse
        from workbench.sensitivity.use_case import DEFAULT_TOP

        return analyse(
            with_duration(self.spec, duration), plant=plant, top=DEFAULT_TOP if top is None else top, method=method, threads=None
        )

    def tune(
        self,
        trials: int | None = None,
        storage: str | None = None,
        seed: int | None = None,
        out: str | Path | None = None,
        duration: float | None = None,
        workers: int = 1,
        study_name: str | None = None,
        multistart: int | None = None,
        refine_only: bool = False,
        certify_draws: int = DEFAULT_DRAWS,
        fresh: bool = False,
    ) -> TuneResult:
        """Tune ``[tuning.gains]`` (``workbench tune``); ``out``: write the report folder there.

        ``storage`` is an optuna URL (default: SQLite in ``out``, or in a temporary folder without ``out``);
        ``certify_draws``: held-out draws certifying the tuned gains under ``[tuning.constraints]`` (0: none);
        ``fresh``: move the SQLite database aside first and start a new optuna study (``tune --fresh``).
        """
        from workbench.application.tune import default_storage, tune
        from workbench.application.tune_report import write_report

        def run(folder: Path) -> TuneResult:
            return tune(
                self.spec,
                storage=storage or default_storage(folder),
                trials=trials,
                seed=seed,
                multistart=multistart,
                refine_only=refine_only,
                duration=duration,
                workers=workers,
                study_name=study_name,
                certify_draws=certify_draws,
                fresh=fresh,
            )

        if out is None:
            with tempfile.TemporaryDirectory(prefix="workbench-tune-") as tmp:
                return run(Path(tmp))
        result = run(Path(out))
        write_report(result, Path(out))
        return result

    def export(
        self,
        out: str | Path,
        gains: Gains | None = None,
        precision: str = "double",
        prefix: str | None = None,
        rate: float | None = None,
        verify: bool = False,
    ) -> ExportResult:
        """The sampled ``[controller]`` (with ``gains``) as a C99 library in ``out`` (``workbench export``);
        ``rate`` (Hz) when the study has no ``[sampling]``; ``wb.load_exported(out)`` loads it."""
        from workbench.export import use_case

        spec = self.spec if gains is None else _merge_gains(self.spec, gains, "controller")
        return use_case.export(spec, out, prefix=prefix, precision=precision, rate=rate, verify=verify)


def _merge_gains(spec: schema.Study, gains: Gains, role: str) -> schema.Study:
    """``spec`` with ``gains`` merged over the ``role`` section's; slot names update one axis."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    section = spec.role(role)
    merged: dict[str, Any] = dict(section.gains)
    for name, value in gains.items():
        base, bracket, axis = name.partition("[")
        if not bracket:
            merged[name] = value
            continue
        axis = axis.removesuffix("]")
        if axis not in AXES:
            raise schema.StudyError(spec.source, f"{role}.gains.{name}", f"unknown axis {axis!r}; allowed: {', '.join(AXES)}")
        current = merged.get(base, _default(section.kind, base, spec.source, role))
        values = list(current) if isinstance(current, (list, tuple)) else [current] * len(AXES)
        values[AXES.index(axis)] = value
        merged[base] = values
    return spec.with_role(role, dataclasses.replace(section, gains=MappingProxyType(merged)))


def _default(kind: str, name: str, source: str, role: str) -> Any:
    try:
        specs = {s.name: s for s in class_gain_specs(controller_class(kind))}
    except KeyError:
        raise schema.StudyError(source, f"{role}.kind", f"unknown controller {kind!r}") from None
    if name not in specs:
        raise schema.StudyError(source, f"{role}.gains.{name}", f"unknown name; allowed: {', '.join(specs)}")
    if not specs[name].per_axis:
        raise schema.StudyError(source, f"{role}.gains.{name}", f"{name} is a scalar: no [axis] slots")
    return specs[name].default


def _apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any], path: str) -> dict[str, Any]:
    """Dotted names over the decoded TOML, e.g. ``{"simulation.duration": 2.0, "controller.gains.l1": 1.5}``."""
    out: dict[str, Any] = json.loads(json.dumps(data))  # a deep copy of plain TOML data
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        node = out
        for k in keys[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise schema.StudyError(path, dotted, f"{k} is not a table, cannot set {dotted}")
        node[keys[-1]] = value
    return out


def parse_study(text: str, overrides: Mapping[str, Any] | None = None, path: str = "<text>") -> Study:
    """A study from TOML text, ``overrides`` by dotted name, validated as a file is.

    Example::

        >>> import workbench as wb
        >>> text = (wb.studies_dir() / "paper.toml").read_text()
        >>> wb.parse_study(text, {"simulation.duration": 2.0}).spec.simulation.duration
        2.0
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise schema.StudyError(path, "", f"malformed TOML ({exc})") from None
    if overrides:
        data = _apply_overrides(data, overrides, path)
    digest = hashlib.sha256((text + json.dumps(dict(overrides or {}), sort_keys=True, default=str)).encode()).hexdigest()
    return Study(schema.parse_study(data, path=path, sha256=digest))


def load_study(path_or_name: str | Path, overrides: Mapping[str, Any] | None = None, gains_file: str | Path | None = None) -> Study:
    """A study file, or a shipped study by name (``"paper"``), with ``overrides`` by dotted name.

    ``gains_file`` is a ``--gains`` fragment (a file or a shipped name such as ``"filter-fix"``).

    Example::

        >>> import workbench as wb
        >>> wb.load_study("paper").name
        'paper-4.1'
    """
    path = resolve_study(path_or_name)
    if overrides:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise schema.StudyError(path, "", f"file not found (shipped study names: {', '.join(study_names())})") from None
        spec = parse_study(text, overrides, path=str(path)).spec
    else:
        spec = schema.load_study(path)
    return Study(spec if gains_file is None else apply_gains_file(spec, gains_file))
