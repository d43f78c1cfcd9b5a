"""From a validated study to a sealed model, its simulation and numeric inputs."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.control import CONTROLLERS
from workbench.model.closed_loop import ClosedLoop, Scenario
from workbench.model.parameters import ParameterError, suggest
from workbench.model.plant import DISTURBANCE_NAMES, PLANT_SPECS, TRACKED
from workbench.simulation.rk4 import Horizon, Simulation
from workbench.study.expressions import ExpressionError, parse_expression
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


def scenario_from_study(study: Study) -> Scenario:
    t = ca.SX.sym("t")

    def parse(section: str, name: str, text: str) -> ca.SX:
        try:
            return parse_expression(text, {"t": t})
        except ExpressionError as exc:
            raise StudyError(study.path, f"{section}.{name}", str(exc)) from None

    ref = ca.vertcat(*(parse("reference", n, study.reference[n]) for n in TRACKED))
    dist = ca.vertcat(*(parse("disturbance", n, study.disturbance[n]) for n in DISTURBANCE_NAMES))
    return Scenario(t=t, reference=ref, disturbance=dist)


def parameter_values(study: Study, model: ClosedLoop, role: str = "controller") -> np.ndarray:
    """Validated ``p``: controller gains and plant overrides, each checked in its own section."""
    gain_names = tuple(s.name for s in model.controller.gain_specs)
    gains = study.role(role).gains
    for section, table, allowed in ((f"{role}.gains", gains, gain_names),
                                    ("plant", study.plant, PLANT_NAMES)):
        for name in table:
            if name not in allowed:
                raise StudyError(study.source, f"{section}.{name}",
                                 f"unknown name{suggest(name, allowed)}; allowed: {', '.join(allowed)}")
    try:
        return model.layout.vector({**gains, **study.plant})
    except ParameterError as exc:
        section = "plant" if exc.field in PLANT_NAMES else f"{role}.gains"
        raise StudyError(study.source, f"{section}.{exc.field}", exc.message) from None


def build_experiment(study: Study, role: str = "controller") -> Experiment:
    """Seal the closed loop of ``study``'s ``[controller]`` (or ``[baseline]``) and compile its simulation."""
    kind, kinds = study.role(role).kind, tuple(CONTROLLERS)
    if kind not in CONTROLLERS:
        raise StudyError(study.path, f"{role}.kind",
                         f"unknown controller {kind!r}{suggest(kind, kinds)}; allowed: {', '.join(kinds)}")
    model = ClosedLoop(CONTROLLERS[kind](), scenario_from_study(study))
    p = parameter_values(study, model, role)
    horizon = Horizon(study.simulation.duration, study.simulation.dt)
    return Experiment(study=study, model=model, simulation=Simulation(model, horizon),
                      x0=model.initial_state(dict(study.initial)), p=p, w=np.zeros(0), role=role)
