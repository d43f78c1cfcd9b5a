"""The default random disturbances of a study's Monte Carlo (``[montecarlo.disturbance]`` overrides them)."""

from __future__ import annotations

from types import MappingProxyType

# Niu et al. 2021, (68)-(69): every `rand` an independent U(0, 1) draw per run (docs/paper-readings.md).
MONTE_CARLO_68_69 = MappingProxyType(
    {
        "d3": "0.1*cos(rand1*0.2*t)",
        "d4": "rand2*0.2*sin(rand3*0.1*t)",
        "d5": "rand4*0.1*cos(rand5*0.1*t)",
        "d6": "rand6*0.2*sin(rand7*0.2*t)",
        "dJ1": "rand8*0.1*cos(rand9*0.2*t)",
        "dJ2": "rand10*0.1*sin(rand11*0.1*t)",
        "dJ3": "rand12*0.1*cos(rand13*0.5*t)",
    }
)
