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
