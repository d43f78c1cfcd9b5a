"""Numbers printed in Niu et al. 2021, to compare against (Table 1, §4)."""

from __future__ import annotations

from types import MappingProxyType

# Table 1: MAE and RMSE over the run; z in m, angles in degrees.
TABLE1 = MappingProxyType(
    {
        "ntsm-dsc": {
            "mae": {"z": 0.0870, "phi": 0.1322, "theta": 0.9053, "psi": 0.7940},
            "rmse": {"z": 0.4258, "phi": 0.9800, "theta": 3.8043, "psi": 3.5587},
        },
        "ftdsc": {
            "mae": {"z": 0.2032, "phi": 0.2789, "theta": 1.0750, "psi": 1.6784},
            "rmse": {"z": 0.5119, "phi": 0.8936, "theta": 2.8448, "psi": 4.2335},
        },
    }
)
TABLE1_SOURCE = "Niu et al. 2021, Table 1"
PAPER_STUDY_NAME = "paper-4.1"  # the name of studies/paper.toml, the §4.1 scenario


def is_paper_study(study: object) -> bool:
    """Whether ``study`` is the paper's §4.1 scenario (by its name), so figures may cite the paper's numbers.

    >>> from workbench.study.schema import load_study
    >>> is_paper_study(load_study("paper"))
    True
    """
    return getattr(study, "name", None) == PAPER_STUDY_NAME


MONTE_CARLO_RUNS = 50  # §4.2
