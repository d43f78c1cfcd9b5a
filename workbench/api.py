"""The public Python API: ``import workbench as wb``.

The CLI's commands are thin layers over the same functions: ``simulate`` and ``compare`` over
:func:`workbench.analysis.run.run_study` / :func:`workbench.analysis.comparison.compare`;
``montecarlo``, ``sensitivity`` and ``tune`` over their command's ``execute(study, args)``,
which :meth:`Study.montecarlo`, :meth:`Study.sensitivity` and :meth:`Study.tune` call with
the command's own defaults, so a result here has the content of the command's ``--json``.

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

import argparse
import contextlib
import dataclasses
import hashlib
import io
import json
import tempfile
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from workbench.analysis.run import RunResult, run_experiment
from workbench.control.registry import class_gain_specs, controller_class
from workbench.errors import DivergenceError
from workbench.model.parameters import AXES
from workbench.resources import resolve_study, study_names
from workbench.simulation.result import Trajectory
from workbench.study import schema
from workbench.study.build import Experiment, build_experiment, parameter_values
from workbench.study.overrides import apply_gains_file

ROLES = ("controller", "baseline")
SIGNAL_UNITS = ("time s; positions m, velocities m/s; angles rad, rates rad/s; uF N, u1..u3 N·m; "
                "metrics: z in m, angles in deg (Table 1)")

Gains = Mapping[str, float | list[float] | tuple[float, float, float]]


@dataclass(frozen=True)
class Run:
    """One simulated run: every named state and signal as a numpy array over :attr:`t`.

    ``run["z"]`` (m), ``run["phi"]`` (rad), ``run["err_z"]``, ``run["uF"]`` (N), ``run["est_z"]`` …;
    :attr:`names` lists them.  :attr:`metrics` is Table 1's ``{"mae"|"rmse": {channel: value}}``
    with z in m and the angles in deg.

    Example::

        >>> run = wb.load_study("paper", overrides={"simulation.duration": 1.0}).simulate()
        >>> float(run.t[-1])
        1.0
    """

    result: RunResult

    def __getitem__(self, name: str) -> np.ndarray:
        return self.result.trajectory[name]

    @property
    def t(self) -> np.ndarray:
        """The time grid (s), ``k dt`` for ``k = 0..N``."""
        return self.result.trajectory.t

    @property
    def names(self) -> tuple[str, ...]:
        """Every name ``run[...]`` accepts."""
        return self.result.trajectory.names

    @property
    def metrics(self) -> dict[str, dict[str, float]]:
        """Table 1's MAE and RMSE per channel (z m; phi, theta, psi deg)."""
        return self.result.metrics

    @property
    def kind(self) -> str:
        """The controller kind that ran."""
        return self.result.experiment.kind

    @property
    def trajectory(self) -> Trajectory:
        """The underlying trajectory (``.write("run.csv")`` exports it)."""
        return self.result.trajectory

    @property
    def diverged(self) -> DivergenceError | None:
        """Why the run left the model's domain, or None."""
        return self.result.diverged

    def summary(self) -> dict[str, Any]:
        """The record ``workbench simulate --json`` writes (without provenance)."""
        return self.result.summary()


@dataclass(frozen=True)
class Study:
    """A validated study and the entry points of every analysis.

    Build it with :func:`load_study` or :func:`parse_study`.  Experiments (the sealed model
    and its compiled simulation) are built on first use and reused across calls.
    """

    spec: schema.Study
    _experiments: dict[tuple[str, bool], Experiment] = field(default_factory=dict, repr=False, compare=False)

    @property
    def name(self) -> str:
        return self.spec.name

    def with_gains(self, gains: Gains, role: str = "controller") -> Study:
        """This study with ``gains`` over the ``role`` section's; slot names such as ``"eps2[theta]"`` allowed.

        Example::

            >>> tuned = study.with_gains({"lambda1": 2.0})
        """
        return Study(_merge_gains(self.spec, gains, role), self._experiments)

    def gains(self, role: str = "controller") -> dict[str, float]:
        """The gains the ``role`` controller runs with, by slot name (``"eps2[theta]"`` …).

        Example::

            >>> study.gains()["lambda1"]
            0.2
        """
        exp = self._experiment(role)
        names = {n for s in exp.model.controller.gain_specs for n in s.slot_names()}
        return {n: float(v) for n, v in zip(exp.model.layout.slot_names(), exp.p) if n in names}

    def simulate(self, gains: Gains | None = None, baseline: bool = False) -> Run:
        """Simulate the ``[controller]`` (or ``[baseline]``) with ``gains`` over the study's.

        Gains are validated as in a study file, with the same one-line :class:`StudyError`.

        Example::

            >>> run = study.simulate(gains={"lambda1": 2.0})
            >>> sorted(run.metrics["rmse"])
            ['phi', 'psi', 'theta', 'z']
        """
        role = "baseline" if baseline else "controller"
        spec = self.spec if gains is None else _merge_gains(self.spec, gains, role)
        exp = self._experiment(role)
        exp = dataclasses.replace(exp, study=spec, p=parameter_values(spec, exp.model, role))
        return Run(run_experiment(exp))

    def compare(self, gains: Gains | None = None) -> dict[str, Run]:
        """``[controller]`` and ``[baseline]`` on the same scenario, by kind (``workbench compare``)."""
        return {r.kind: r for r in (self.simulate(gains), self.simulate(baseline=True))}

    def montecarlo(self, runs: int | None = None, seed: int | None = None, baseline: bool = False,
                   threads: int | None = None) -> dict[str, Any]:
        """The Monte Carlo study of (68)-(69): the content of ``workbench montecarlo --json``.

        Example::

            >>> mc = study.montecarlo(runs=4, seed=0)
            >>> mc["runs"], sorted(mc["metrics"])
            (4, ['mae', 'rmse'])
        """
        from workbench.cli.montecarlo import MonteCarlo

        return _execute(MonteCarlo(), self.spec, runs=runs, seed=seed, baseline=baseline, threads=threads)

    def sensitivity(self, plant: bool = False, top: int | None = None, duration: float | None = None,
                    method: str | None = None) -> dict[str, Any]:
        """Reported gradients (each with its verdict) and elasticities of the metrics: the content of
        ``workbench sensitivity --json``; ``method`` as ``--method`` (default: the study's, else linearised).

        Example::

            >>> sens = study.sensitivity()
            >>> sens["gradients"]["rmse.z"]["lambda1"]  # doctest: +SKIP
        """
        from workbench.cli.sensitivity import Sensitivity

        return _execute(Sensitivity(), self.spec, plant=plant, top=top, duration=duration, method=method)

    def tune(self, trials: int | None = None, storage: str | None = None, seed: int | None = None,
             out: str | Path | None = None, duration: float | None = None, workers: int = 1,
             study_name: str | None = None) -> dict[str, Any]:
        """Tune ``[tuning.gains]``: the record ``workbench tune`` writes (``result.json``).

        ``out`` is the report folder (default: a temporary one, deleted afterwards); ``storage`` an
        optuna URL (default: SQLite in ``out``).

        Example::

            >>> result = study.tune(trials=4, storage="sqlite:///t.db")  # doctest: +SKIP
            >>> result["best_gains"]  # doctest: +SKIP
        """
        from workbench.cli.tune import Tune

        options = {"trials": trials, "storage": storage, "seed": seed, "duration": duration, "workers": workers,
                   "study_name": study_name}
        if out is not None:
            return _execute(Tune(), self.spec, out=Path(out), **options, result=Path(out) / "result.json")
        with tempfile.TemporaryDirectory(prefix="workbench-tune-") as tmp:
            return _execute(Tune(), self.spec, out=Path(tmp), **options, result=Path(tmp) / "result.json")

    def _experiment(self, role: str) -> Experiment:
        key = (role, False)
        if key not in self._experiments:
            self._experiments[key] = build_experiment(self.spec, role)
        return self._experiments[key]


def _execute(command: Any, spec: schema.Study, result: Path | None = None, **options: Any) -> dict[str, Any]:
    """Run ``command.execute(spec, args)`` with the command's own defaults, ``options`` set; return its JSON."""
    parser = argparse.ArgumentParser(prog=f"workbench {command.name}")
    command.add_arguments(parser)
    args = parser.parse_args([spec.path])
    for key, value in options.items():
        if not hasattr(args, key):
            raise TypeError(f"{command.name}: no option {key!r}")
        if value is not None:
            setattr(args, key, value)
    with tempfile.TemporaryDirectory(prefix="workbench-api-") as tmp:
        if result is None:
            args.json = Path(tmp) / "result.json"
        with contextlib.redirect_stdout(io.StringIO()):
            command.execute(spec, args)
        return json.loads((result or args.json).read_text())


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
    out = json.loads(json.dumps(data))  # a deep copy of plain TOML data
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


def load_study(path_or_name: str | Path, overrides: Mapping[str, Any] | None = None,
               gains_file: str | Path | None = None) -> Study:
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
