"""A simulated trajectory with every named signal, and its export."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from workbench.io import atomic_write_bytes


@dataclass(frozen=True)
class Trajectory:
    """Time grid, states and signals, addressable by name."""

    t: np.ndarray  # (N+1,)
    states: np.ndarray  # (nx, N+1)
    signals: np.ndarray  # (ny, N+1)
    state_names: tuple[str, ...]
    signal_names: tuple[str, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return ("t",) + self.state_names + self.signal_names

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "t":
            return self.t
        if name in self.state_names:
            return self.states[self.state_names.index(name)]
        if name in self.signal_names:
            return self.signals[self.signal_names.index(name)]
        raise KeyError(name)

    def table(self) -> np.ndarray:
        """All columns, (N+1) x (1 + nx + ny), in the order of :attr:`names`."""
        return np.vstack([self.t[None, :], self.states, self.signals]).T

    def write(self, path: str | Path) -> None:
        """CSV (``.csv``) or NumPy archive (``.npz``) with named columns."""
        path = Path(path)
        if path.suffix == ".npz":
            buf = io.BytesIO()
            arrays: dict[str, Any] = {n: self[n] for n in self.names}  # Any: savez's own keywords are typed too
            np.savez_compressed(buf, **arrays)
            atomic_write_bytes(path, buf.getvalue())
        elif path.suffix == ".csv":
            text = io.StringIO()
            writer = csv.writer(text, lineterminator="\n")
            writer.writerow(self.names)
            writer.writerows(self.table().tolist())
            atomic_write_bytes(path, text.getvalue().encode())
        else:
            raise ValueError(f"{path}: trajectory format must be .csv or .npz")
