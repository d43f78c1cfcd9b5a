"""The requirement vocabulary a study may name: requirement names and the settings of their definitions.

The definitions themselves (numpy and CasADi) are :mod:`workbench.analysis.requirements`; the names and
settings live here, below the study, so that the ``[tuning]`` schema can validate constraints without the
analysis layer.
"""

from __future__ import annotations

from dataclasses import dataclass

from workbench.model.plant import CONTROL_OF, TRACKED

INPUTS: tuple[str, ...] = tuple(CONTROL_OF[c] for c in TRACKED)  # uF, u1, u2, u3
CHANNEL_FAMILIES: tuple[str, ...] = ("overshoot", "rise_time", "settling_time", "steady_state_error", "peak_error_after", "eso_error_rms")
INPUT_FAMILIES: tuple[str, ...] = ("peak", "min", "rms", "tv", "saturation")
ROTOR_FAMILIES: tuple[str, ...] = ("peak", "min", "saturation")
NAMES: tuple[str, ...] = (
    tuple(f"{f}.{c}" for f in CHANNEL_FAMILIES for c in TRACKED)
    + tuple(f"{f}.{u}" for f in INPUT_FAMILIES for u in INPUTS)
    + tuple(f"{f}.rotor" for f in ROTOR_FAMILIES)
    + ("peak_tilt",)
)


@dataclass(frozen=True)
class RequirementSettings:
    """The declared numbers the definitions use (the docstring of :mod:`workbench.analysis.requirements`)."""

    band: float = 0.02  # settling band, fraction of |e0|
    tail: float = 0.1  # steady-state window, fraction of the run
    after: float | None = None  # s; None: the last third of the run
    saturation_tol: float = 1e-9  # relative |applied - commanded| counted as saturated
    rotor_limits: tuple[float, float] | None = None  # (T_min, T_max), N

    def after_time(self, duration: float) -> float:
        return duration * (2 / 3) if self.after is None else self.after
