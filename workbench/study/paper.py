"""Numbers printed in Niu et al. 2021, to compare against (Table 1, §4)."""

from __future__ import annotations

from types import MappingProxyType

# Table 1: MAE and RMSE over the run; z in m, angles in degrees.
TABLE1 = MappingProxyType({
    "ntsm-dsc": {"mae": {"z": 0.0870, "phi": 0.1322, "theta": 0.9053, "psi": 0.7940},
                 "rmse": {"z": 0.4258, "phi": 0.9800, "theta": 3.8043, "psi": 3.5587}},
    "ftdsc": {"mae": {"z": 0.2032, "phi": 0.2789, "theta": 1.0750, "psi": 1.6784},
              "rmse": {"z": 0.5119, "phi": 0.8936, "theta": 2.8448, "psi": 4.2335}},
})
TABLE1_SOURCE = "Niu et al. 2021, Table 1"
PAPER_STUDY_NAME = "paper-4.1"  # the name of studies/paper.toml, the §4.1 scenario


def is_paper_study(study: object) -> bool:
    """Whether ``study`` is the paper's §4.1 scenario (by its name), so figures may cite the paper's numbers.

    Example: ``is_paper_study(load_study("studies/paper.toml"))`` is ``True``.
    """
    return getattr(study, "name", None) == PAPER_STUDY_NAME

# (68)-(69): the Monte Carlo disturbances; every `rand` an independent U(0, 1) draw per run (docs/paper-readings.md).
MONTE_CARLO_68_69 = MappingProxyType({
    "d3": "0.1*cos(rand1*0.2*t)",
    "d4": "rand2*0.2*sin(rand3*0.1*t)",
    "d5": "rand4*0.1*cos(rand5*0.1*t)",
    "d6": "rand6*0.2*sin(rand7*0.2*t)",
    "dJ1": "rand8*0.1*cos(rand9*0.2*t)",
    "dJ2": "rand10*0.1*sin(rand11*0.1*t)",
    "dJ3": "rand12*0.1*cos(rand13*0.5*t)",
})
MONTE_CARLO_RUNS = 50  # §4.2
