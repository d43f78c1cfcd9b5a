"""From a validated study to a sealed model, its simulation and numeric inputs."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.control.base import one_line
from workbench.control.registry import available, broken_plugins, is_builtin
from workbench.errors import ControllerError, InputError
from workbench.loop.closed_loop import ClosedLoop, Scenario
from workbench.model.parameters import ParameterError, suggest
from workbench.model.plant import DISTURBANCE_NAMES, PLANT_SPECS, STATE_NAMES, TRACKED
from workbench.simulation.rk4 import Horizon, Simulation
from workbench.study.expressions import ExpressionError, parse_expression
from workbench.study.montecarlo_spec import MONTE_CARLO_68_69
from workbench.study.schema import Study, StudyError

PLANT_NAMES = tuple(s.name for s in PLANT_SPECS)


@dataclass(frozen=True)
class Experiment:
    """A study made runnable: the sealed model, its compiled simulation, ``x0`` and ``p``."""

    study: Study
    model: ClosedLoop
    simulation: Simulation
    x0: np.ndarray
    p: np.ndarray
    w: np.ndarray

    role: str = "controller"

    @property
    def kind(self) -> str:
        return self.study.role(self.role).kind

    @property
    def V(self) -> np.ndarray | None:
        """The nominal per-step inputs (sample clock, the sensors' seeded noise), or None (idealised loop)."""
        return self.simulation.inputs

    def run_inputs(self, seeds: np.ndarray) -> np.ndarray:
        """Per-step inputs of each run: (runs, nv, N+1), the noise drawn from each run's seed
        (common random numbers: fixed per seed, so a run's gradients are exact)."""
        c, h = self.model.conditions, self.simulation.horizon
        if c is None or not self.model.nv:
            return np.zeros((len(seeds), 0, h.steps + 1))
        return np.stack([c.inputs(h.steps, h.dt, int(s)) for s in seeds])

    def parameter_draws(self, seeds: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """``P`` (len(p) x runs): ``p`` (default the study's) with the ``[uncertainty]`` deviations of
        each run's seed; every column equals ``p`` without that section."""
        base = self.p if p is None else np.asarray(p, dtype=float)
        P = np.repeat(base[:, None], len(seeds), axis=1)
        c = self.model.conditions
        if c is None or c.uncertainty is None:
            return P
        for k, s in enumerate(seeds):
            for name, value in c.uncertainty.deviations(int(s)).items():
                P[self.model.layout.slice(name), k] = value
        return P


# Monte Carlo expressions may use rand1 .. rand{MAX_RANDS}, each an independent U(0, 1) draw per run.
MAX_RANDS = 64
# The non-finite check of the signals: at most this many times, evaluated this many at once.
MAX_CHECK_POINTS = 2_000_001
CHECK_CHUNK = 100_000


def scenario_from_study(study: Study, montecarlo: bool = False) -> Scenario:
    """Symbolic references and disturbances; with ``montecarlo`` the random disturbances
    of ``[montecarlo.disturbance]`` (default (68)-(69)) with their draws as ``w``."""
    t = ca.SX.sym("t")
    rands = {f"rand{k}": ca.SX.sym(f"rand{k}") for k in range(1, MAX_RANDS + 1)} if montecarlo else {}

    def parse(section: str, name: str, text: str) -> ca.SX:
        try:
            return parse_expression(text, {"t": t, **rands})
        except ExpressionError as exc:
            raise StudyError(study.path, f"{section}.{name}", str(exc)) from None

    ref = ca.vertcat(*(parse("reference", n, study.reference[n]) for n in TRACKED))
    texts = {n: ("disturbance", study.disturbance[n]) for n in DISTURBANCE_NAMES}
    if montecarlo:
        random = study.montecarlo.disturbance if study.montecarlo.disturbance is not None else MONTE_CARLO_68_69
        texts.update({n: ("montecarlo.disturbance", v) for n, v in random.items()})
    dist = ca.vertcat(*(parse(section, n, text) for n, (section, text) in texts.items()))
    signals = [(f"reference.{n}", ref[i]) for i, n in enumerate(TRACKED)]
    signals += [(f"reference.{n} (its time derivative)", ca.jacobian(ref[i], t)) for i, n in enumerate(TRACKED)]
    signals += [(f"{section}.{n}", dist[i]) for i, (n, (section, _)) in enumerate(texts.items())]
    check_finite_signals(study, t, [(name, e) for name, e in signals if not any(ca.depends_on(e, r) for r in rands.values())])
    used = [s for s in rands.values() if ca.depends_on(dist, s)]
    return Scenario(
        t=t, reference=ref, disturbance=dist, w=ca.vertcat(*used) if used else ca.SX(0, 1), w_names=tuple(s.name() for s in used)
    )


def check_finite_signals(study: Study, t: ca.SX, signals: list[tuple[str, ca.SX]]) -> None:
    """Refuse a signal of ``t`` that is not finite somewhere on the run (``log(t)`` at 0, ``sqrt(t-2)``
    before 2 s, ``t**1e300`` after 1 s), naming its field and the first such time. Evaluated where RK4
    evaluates it (every half step), or on ``MAX_CHECK_POINTS`` evenly spaced times of a longer run."""
    if not signals:
        return
    duration, dt = study.simulation.duration, study.simulation.dt
    points = 2 * round(duration / dt) + 1
    times = np.linspace(0.0, duration, min(points, MAX_CHECK_POINTS))
    f = ca.Function("signals", [t], [ca.vertcat(*(e for _, e in signals))])
    for start in range(0, times.size, CHECK_CHUNK):
        chunk = times[start : start + CHECK_CHUNK]
        values = np.asarray(f(chunk[None, :])).reshape(len(signals), chunk.size)
        bad = ~np.isfinite(values)
        if bad.any():
            col = int(np.flatnonzero(bad.any(axis=0))[0])
            row = int(np.flatnonzero(bad[:, col])[0])
            rule = f"is {values[row, col]} at t = {chunk[col]:.6g} s: a signal must be finite over the run"
            raise StudyError(study.source, signals[row][0], rule)


def parameter_values(study: Study, model: ClosedLoop, role: str = "controller") -> np.ndarray:
    """Validated ``p``: controller gains and plant overrides, each checked in its own section."""
    gain_names = tuple(s.name for s in model.controller.gain_specs)
    gains = study.role(role).gains
    for section, table, allowed in ((f"{role}.gains", gains, gain_names), ("plant", study.plant, PLANT_NAMES)):
        for name in table:
            if name not in allowed:
                raise StudyError(study.source, f"{section}.{name}", f"unknown name{suggest(name, allowed)}; allowed: {', '.join(allowed)}")
    try:
        return model.layout.vector({**gains, **study.plant})
    except ParameterError as exc:
        section = "plant" if exc.field in PLANT_NAMES else f"{role}.gains"
        raise StudyError(study.source, f"{section}.{exc.field}", exc.message) from None


def build_experiment(study: Study, role: str = "controller", montecarlo: bool = False) -> Experiment:
    """Seal the closed loop of ``study``'s ``[controller]`` (or ``[baseline]``) and compile its simulation.

    With ``montecarlo`` the disturbances are the random ones and ``w`` holds their draws."""
    kind, controllers = study.role(role).kind, available()
    if kind not in controllers:
        if kind in broken_plugins():
            raise StudyError(study.path, f"{role}.kind", broken_plugins()[kind])
        kinds = tuple(controllers)
        raise StudyError(study.path, f"{role}.kind", f"unknown controller {kind!r}{suggest(kind, kinds)}; allowed: {', '.join(kinds)}")
    try:
        controller = controllers[kind]()
        names = tuple(controller.state_names)
    except Exception as exc:
        raise ControllerError(kind, f"cannot be built ({one_line(exc)})") from exc
    clash = sorted({n for n in names if n in STATE_NAMES} | {n for n in names if names.count(n) > 1})
    if clash:
        raise StudyError(
            study.path, f"{role}.kind", f"controller {kind!r} declares state(s) {', '.join(clash)}: a plant state's name or declared twice"
        )
    scenario = scenario_from_study(study, montecarlo)
    try:
        model = ClosedLoop(controller, scenario, study.conditions)
    except InputError:
        raise
    except Exception as exc:  # a plug-in's law that breaks the loop (a built-in's is a bug: raised as it is)
        if is_builtin(kind):
            raise
        raise ControllerError(kind, f"the closed loop cannot be built ({one_line(exc)})") from exc
    p = parameter_values(study, model, role)
    horizon = Horizon(study.simulation.duration, study.simulation.dt)
    conditions = study.conditions
    inputs = conditions.inputs(horizon.steps, horizon.dt) if conditions is not None and model.nv else None
    return Experiment(
        study=study,
        model=model,
        simulation=Simulation(model, horizon, inputs),
        x0=model.initial_state(dict(study.initial), p),
        p=p,
        w=np.full(model.scenario.w.numel(), 0.5),
        role=role,
    )
