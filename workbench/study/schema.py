"""Study files (TOML) validated into frozen dataclasses.

Every section and field is checked against the contract of docs/study-files.md; expressions are kept
as text here and parsed by the safe parser when the model is built.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import sys
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, TypeVar

from workbench.errors import InputError
from workbench.model.conditions import FlightConditions, horizon_rules, hover_rule
from workbench.model.parameters import suggest
from workbench.model.plant import DISTURBANCE_NAMES, PLANT_SPECS, STATE_NAMES, TRACKED
from workbench.study.discretisation_spec import DiscretisationSpec, DiscretisationSpecError, parse_discretisation
from workbench.study.flight import SECTIONS as FLIGHT_SECTIONS
from workbench.study.flight import FlightSpecError, merge_conditions, parse_conditions
from workbench.study.sensitivity_spec import SensitivitySpec, SensitivitySpecError, parse_sensitivity
from workbench.study.tuning_spec import TuningSpec, TuningSpecError, parse_tuning

SECTIONS = (
    "name",
    "description",
    "simulation",
    "initial",
    "reference",
    "disturbance",
    "plant",
    "controller",
    "baseline",
    "montecarlo",
    "tuning",
    "discretisation",
    "sensitivity",
    *FLIGHT_SECTIONS,
)
MONTECARLO_FIELDS = ("runs", "seed", "disturbance")
MAX_RUNS = 100_000
SIMULATION_FIELDS = ("duration", "dt")
CONTROLLER_FIELDS = ("kind", "gains")
# dt above this cannot resolve the closed loop (the ESO and filter poles are O(1..100) 1/s)
MAX_DT = 0.1
# TOML 1.0: integers are signed 64-bit; a larger literal "must" be an error (toml.io/en/v1.0.0#integer)
TOML_INT_MIN, TOML_INT_MAX = -(2**63), 2**63 - 1


class StudyError(InputError):
    """One-line error naming the file, the field and the rule."""

    def __init__(self, path: str | Path, field: str, rule: str) -> None:
        self.path, self.field, self.rule = str(path), field, rule
        where = f"{self.path}: {field}: " if field else f"{self.path}: "
        super().__init__(where + rule)


@dataclass(frozen=True)
class SimulationSpec:
    duration: float  # s
    dt: float  # s


@dataclass(frozen=True)
class ControllerSpec:
    kind: str
    gains: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True)
class MonteCarloSpec:
    """(68)-(69): random disturbances; ``disturbance`` overrides the defaults, symbols rand1, rand2, … ~ U(0, 1)."""

    runs: int = 50
    seed: int = 0
    disturbance: Mapping[str, str] | None = None  # None: the paper's (68)-(69)


@dataclass(frozen=True)
class Study:
    path: str
    sha256: str
    name: str
    description: str
    simulation: SimulationSpec
    initial: Mapping[str, float]
    reference: Mapping[str, str]
    disturbance: Mapping[str, str]
    plant: Mapping[str, float]
    controller: ControllerSpec
    baseline: ControllerSpec | None = None
    montecarlo: MonteCarloSpec = field(default_factory=MonteCarloSpec)
    tuning: TuningSpec | None = None
    sensitivity: SensitivitySpec | None = None  # [sensitivity]; None: the defaults
    gains_file: str | None = None  # a --gains fragment merged over the study (its hash is in sha256)
    conditions: FlightConditions | None = None  # [actuators], [sampling], [sensors], [uncertainty]; None: idealised
    discretisation: DiscretisationSpec | None = None  # [discretisation]; None: estimate only when asked

    @property
    def source(self) -> str:
        """The file(s) values came from, for error messages."""
        return self.path if self.gains_file is None else f"{self.path} + {self.gains_file}"

    def for_tuning(self) -> Study:
        """The study ``tune`` builds its experiments from: the ``[tuning.<section>]`` flight conditions
        merged over the study's own (a tuning section replaces the study's section of that name).

        >>> load_study("paper").for_tuning().conditions.actuators.T_max
        5.4
        """
        extra = self.tuning.conditions if self.tuning is not None else None
        if extra is None:
            return self
        return dataclasses.replace(self, conditions=merge_conditions(self.conditions, extra))

    def role(self, role: str) -> ControllerSpec:
        """The ``controller`` or the ``baseline`` section."""
        spec = self.controller if role == "controller" else self.baseline
        if spec is None:
            raise StudyError(self.path, role, f"missing section [{role}] (needed to compare against a baseline)")
        return spec

    def with_role(self, role: str, spec: ControllerSpec) -> Study:
        """A copy with the ``controller`` or the ``baseline`` section replaced.

        Example::

            >>> study = load_study("paper")
            >>> study.with_role("baseline", study.controller).baseline.kind == study.controller.kind
            True
        """
        if role == "controller":
            return dataclasses.replace(self, controller=spec)
        if role == "baseline":
            return dataclasses.replace(self, baseline=spec)
        raise StudyError(self.path, role, "unknown role; allowed: controller, baseline")


def load_study(path: str | Path) -> Study:
    """Read and validate a study file, or a shipped study by name (``"paper"``); raises :class:`StudyError`."""
    from workbench.resources import resolve_study, study_names

    path = resolve_study(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise StudyError(path, "", f"file not found (shipped study names: {', '.join(study_names())})") from None
    except OSError as exc:
        raise StudyError(path, "", f"cannot read file ({exc.strerror or exc})") from None
    return parse_study(decode_toml(path, raw), path=str(path), sha256=hashlib.sha256(raw).hexdigest())


def decode_toml(path: str | Path, raw: bytes) -> dict[str, Any]:
    """The TOML document of ``raw`` (a leading UTF-8 byte-order mark is ignored); every fault of the
    text is a :class:`StudyError`: not UTF-8, malformed, nested too deep, an integer outside 64 bits.

    >>> decode_toml("s.toml", b"\\xef\\xbb\\xbfa = 1")
    {'a': 1}
    """
    try:
        data = tomllib.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise StudyError(path, "", "not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(path, "", f"malformed TOML ({exc})") from None
    except RecursionError:
        raise StudyError(path, "", "tables or arrays nested too deep to read") from None
    except ValueError:  # an integer literal beyond Python's digit limit
        limit = sys.get_int_max_str_digits()
        raise StudyError(path, "", f"an integer literal of more than {limit} digits: too long, TOML integers are 64-bit") from None
    _check_integers(path, data)
    return data


def _check_integers(path: str | Path, data: Mapping[str, Any]) -> None:
    """Refuse integers outside the signed 64 bits TOML allows (they overflow a float: 10**400)."""
    todo: list[tuple[str, Any]] = [("", data)]
    while todo:
        where, value = todo.pop()
        if isinstance(value, dict):
            todo.extend((f"{where}.{k}" if where else str(k), v) for k, v in value.items())
        elif isinstance(value, list):
            todo.extend((f"{where}[{i}]", v) for i, v in enumerate(value))
        elif isinstance(value, int) and not isinstance(value, bool) and not TOML_INT_MIN <= value <= TOML_INT_MAX:
            raise StudyError(path, where, f"integer outside TOML's 64-bit range [-2**63, 2**63 - 1] ({len(str(abs(value)))} digits)")


def parse_study(data: Mapping[str, Any], path: str = "<study>", sha256: str = "") -> Study:
    """Validate a decoded TOML document."""
    if not data:
        raise StudyError(path, "", "empty study (needs at least [simulation] and [controller])")
    _known(path, "", data, SECTIONS)
    sim = _table(path, "simulation", data.get("simulation"), required=True)
    _known(path, "simulation", sim, SIMULATION_FIELDS)
    simulation = _simulation(path, sim)
    study = Study(
        path=path,
        sha256=sha256,
        name=_string(path, "name", data.get("name", Path(path).stem)),
        description=_string(path, "description", data.get("description", "")),
        simulation=simulation,
        initial=_numbers(path, "initial", _table(path, "initial", data.get("initial")), STATE_NAMES),
        reference=_expressions(path, "reference", data.get("reference"), TRACKED),
        disturbance=_expressions(path, "disturbance", data.get("disturbance"), DISTURBANCE_NAMES),
        plant=MappingProxyType(dict(_table(path, "plant", data.get("plant")))),
        controller=_controller(path, "controller", data.get("controller")),
        baseline=_controller(path, "baseline", data.get("baseline")) if "baseline" in data else None,
        montecarlo=_montecarlo(path, data.get("montecarlo")),
        tuning=_tuning(path, data.get("tuning"), simulation.dt),
        conditions=_conditions(path, data, simulation.dt),
        discretisation=_section(path, "discretisation", data.get("discretisation"), parse_discretisation, DiscretisationSpecError),
        sensitivity=_section(path, "sensitivity", data.get("sensitivity"), parse_sensitivity, SensitivitySpecError),
    )
    check_physics(study)
    return study


def check_physics(study: Study, duration: float | None = None) -> None:
    """Refuse flight conditions the vehicle or the run of ``duration`` (default the study's) cannot
    have: rotors too weak to hover, a sample period or a delay not within the run."""
    duration = study.simulation.duration if duration is None else duration
    defaults = {s.name: s.default for s in PLANT_SPECS}
    m, g = (_number(study.path, f"plant.{k}", study.plant.get(k, defaults[k])) for k in ("m", "g"))
    tuning = study.tuning.conditions if study.tuning is not None else None
    for prefix, conditions in (("", study.conditions), ("tuning.", tuning)):
        if conditions is None:
            continue
        rule = hover_rule(conditions.actuators, m, g) if conditions.actuators is not None else None
        if rule is not None:
            raise StudyError(study.path, f"{prefix}actuators.T_max", rule)
        for field_name, why in horizon_rules(conditions, duration):
            raise StudyError(study.path, prefix + field_name, why)


def _conditions(path: str, data: Mapping[str, Any], dt: float) -> FlightConditions | None:
    try:
        return parse_conditions(data, dt)
    except FlightSpecError as exc:
        raise StudyError(path, exc.field, exc.rule) from None


T = TypeVar("T")  # the frozen dataclass a section parses into


def _section(
    path: str,
    name: str,
    value: Any,
    parse: Callable[[Mapping[str, Any]], T],
    error: type[DiscretisationSpecError] | type[SensitivitySpecError],
) -> T | None:
    """An optional section parsed by the parser of its concern (None when absent); the parser's error
    (``field``, ``rule``) becomes a one-line :class:`StudyError` naming the file."""
    if value is None:
        return None
    try:
        return parse(_table(path, name, value))
    except error as exc:
        raise StudyError(path, exc.field, exc.rule) from None


def _tuning(path: str, value: Any, dt: float) -> TuningSpec | None:
    if value is None:
        return None
    try:
        return parse_tuning(_table(path, "tuning", value), dt)
    except TuningSpecError as exc:
        raise StudyError(path, exc.field, exc.rule) from None


def _montecarlo(path: str, value: Any) -> MonteCarloSpec:
    table = _table(path, "montecarlo", value)
    _known(path, "montecarlo", table, MONTECARLO_FIELDS)
    runs = table.get("runs", MonteCarloSpec.runs)
    seed = table.get("seed", MonteCarloSpec.seed)
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise StudyError(path, "montecarlo.runs", f"must be an integer in [1, {MAX_RUNS}], got {runs!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise StudyError(path, "montecarlo.seed", f"must be a non-negative integer, got {seed!r}")
    dist = None
    if "disturbance" in table:
        dist = {
            k: v
            for k, v in _expressions(path, "montecarlo.disturbance", table["disturbance"], DISTURBANCE_NAMES).items()
            if k in table["disturbance"]
        }
    return MonteCarloSpec(runs=runs, seed=seed, disturbance=None if dist is None else MappingProxyType(dist))


def _controller(path: str, section: str, value: Any) -> ControllerSpec:
    ctrl = _table(path, section, value, required=True)
    _known(path, section, ctrl, CONTROLLER_FIELDS)
    kind = ctrl.get("kind")
    if not isinstance(kind, str):
        raise StudyError(path, f"{section}.kind", 'required string (e.g. "ntsm-dsc" or "ftdsc")')
    gains = _table(path, f"{section}.gains", ctrl.get("gains"))
    return ControllerSpec(kind=kind, gains=MappingProxyType(dict(gains)))


def _known(path: str, section: str, table: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            where = f"{section}.{key}" if section else key
            what = "section" if not section else "field"
            raise StudyError(path, where, f"unknown {what}{suggest(key, allowed)}; allowed: {', '.join(allowed)}")


def _table(path: str, name: str, value: Any, required: bool = False) -> Mapping[str, Any]:
    if value is None:
        if required:
            raise StudyError(path, name, f"missing section [{name}]")
        return {}
    if not isinstance(value, dict):
        raise StudyError(path, name, f"must be a table [{name}], got {type(value).__name__}")
    return value


def _string(path: str, name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise StudyError(path, name, f"must be a string, got {type(value).__name__}")
    return value


def _number(path: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StudyError(path, name, f"must be a finite number, got {value!r}")
    return float(value)


def _simulation(path: str, sim: Mapping[str, Any]) -> SimulationSpec:
    for key in SIMULATION_FIELDS:
        if key not in sim:
            raise StudyError(path, f"simulation.{key}", "required (seconds)")
    duration = _number(path, "simulation.duration", sim["duration"])
    dt = _number(path, "simulation.dt", sim["dt"])
    if dt <= 0 or dt > MAX_DT:
        raise StudyError(path, "simulation.dt", f"must satisfy 0 < dt <= {MAX_DT:g} s, got {dt:g}")
    if duration <= 0:
        raise StudyError(path, "simulation.duration", f"must be > 0 s, got {duration:g}")
    steps = duration / dt
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise StudyError(path, "simulation.duration", f"must be a whole multiple of dt = {dt:g} ({steps:.6g} steps)")
    return SimulationSpec(duration=duration, dt=dt)


def _numbers(path: str, section: str, table: Mapping[str, Any], allowed: tuple[str, ...]) -> Mapping[str, float]:
    _known(path, section, table, allowed)
    return MappingProxyType({k: _number(path, f"{section}.{k}", v) for k, v in table.items()})


def _expressions(path: str, section: str, value: Any, allowed: tuple[str, ...]) -> Mapping[str, str]:
    table = _table(path, section, value)
    _known(path, section, table, allowed)
    out = {name: "0" for name in allowed}
    for key, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (str, int, float)):
            raise StudyError(path, f"{section}.{key}", f"must be an expression string in t, got {type(v).__name__}")
        out[key] = v if isinstance(v, str) else repr(float(v))
    return MappingProxyType(out)


def simulation_spec(path: str | Path, duration: float, dt: float) -> SimulationSpec:
    """The horizon ``(duration, dt)`` under the rules of ``[simulation]``; a ``StudyError`` otherwise.

    Example: ``simulation_spec("s.toml", 2.0, 0.001)`` is ``SimulationSpec(2.0, 0.001)``;
    ``simulation_spec("s.toml", 0.0005, 0.001)`` raises (not a whole multiple of dt).
    """
    return _simulation(str(path), {"duration": duration, "dt": dt})
