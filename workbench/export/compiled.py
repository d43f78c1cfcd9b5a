"""Compiling an export folder and calling its step through ctypes.

``STRICT_FLAGS`` are the flags the export must pass (C99, every warning an error).  The folder's
``export.json`` (written with the C files) names the prefix, precision, sizes and parameters, so
:func:`load_exported` needs nothing else.
"""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MANIFEST = "export.json"
STRICT_FLAGS: tuple[str, ...] = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")
SANITIZE_FLAGS: tuple[str, ...] = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1")
COMPILERS: tuple[str, ...] = ("cc", "gcc", "clang")


class CompileError(RuntimeError):
    """The compiler refused the generated code (its last line of output)."""


def compiler() -> str:
    """The C compiler on PATH (``cc``, ``gcc`` or ``clang``); CompileError if there is none."""
    found = next(filter(None, map(shutil.which, COMPILERS)), None)
    if found is None:
        raise CompileError("no C compiler found (cc, gcc or clang)")
    return found


def run_compiler(args: Sequence[str]) -> None:
    """Run the compiler with ``args``; CompileError with its first diagnostic if it fails."""
    proc = subprocess.run([compiler(), *args], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if "error" in ln] or proc.stderr.splitlines() or ["(no output)"]
        raise CompileError(f"cc exited with {proc.returncode}: {lines[0].strip()}")


def manifest(folder: Path) -> dict[str, Any]:
    path = Path(folder) / MANIFEST
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: not an export folder (no {MANIFEST}; run `workbench export`)") from None
    return data


def build_shared(folder: Path, out: Path | None = None) -> Path:
    """``lib<prefix>.so`` of the export in ``folder`` under ``STRICT_FLAGS`` (in ``out``, default ``folder/build``)."""
    m = manifest(folder)
    target = (Path(folder) / "build" if out is None else out) / f"lib{m['prefix']}.so"
    target.parent.mkdir(parents=True, exist_ok=True)
    run_compiler([*STRICT_FLAGS, "-shared", "-fPIC", str(Path(folder) / f"{m['prefix']}.c"), "-o", str(target), "-lm"])
    return target


@dataclass(frozen=True)
class _Layout:
    real: type[ctypes.c_double] | type[ctypes.c_float]
    params: type[ctypes.Structure]
    state: type[ctypes.Structure]


def _layout(m: dict[str, Any]) -> _Layout:
    real: type[ctypes.c_double] | type[ctypes.c_float] = ctypes.c_float if m["precision"] == "float" else ctypes.c_double
    fields = [(p["name"], real * p["size"] if p["size"] > 1 else real) for p in m["params"]]
    params = type("Params", (ctypes.Structure,), {"_fields_": fields})
    n = m["sizes"]["N_STATE"]
    state_fields: list[tuple[str, Any]] = [("x", real * n), ("x_next", real * n)]
    if m["uses_w"]:
        state_fields.append(("w", real * m["sizes"]["SZ_W"]))
    if m["uses_iw"]:
        state_fields.append(("iw", ctypes.c_int * m["sizes"]["SZ_IW"]))
    state = type("State", (ctypes.Structure,), {"_fields_": state_fields})
    return _Layout(real, params, state)


class ExportedController:
    """The compiled step of an export folder: ``cmd = ctrl.step(meas, ref)`` (numpy in, numpy out).

    ``params`` is the C params struct (starts as ``NAME_default_params``); :meth:`set` changes a field,
    :meth:`reset` calls ``NAME_init``; ``state`` the controller states (a copy)."""

    def __init__(self, folder: str | Path, library: Path | None = None) -> None:
        self.folder = Path(folder)
        self.manifest = manifest(self.folder)
        m, self.prefix = self.manifest, self.manifest["prefix"]
        self.library = build_shared(self.folder) if library is None else library
        self._lib = ctypes.CDLL(str(self.library))
        layout = _layout(m)
        self._real = layout.real
        self.dtype = np.float32 if m["precision"] == "float" else np.float64
        # a copy: the defaults are const (read-only memory)
        self.params = layout.params.from_buffer_copy(layout.params.in_dll(self._lib, f"{self.prefix}_default_params"))
        self._state = layout.state()
        sizes = m["sizes"]
        self._meas = np.zeros(sizes["N_MEAS"], dtype=self.dtype)
        self._ref = np.zeros(sizes["N_REF"], dtype=self.dtype)
        self._cmd = np.zeros(sizes["N_CMD"], dtype=self.dtype)
        self._step = getattr(self._lib, f"{self.prefix}_step")
        self._step.restype = ctypes.c_int
        self._step.argtypes = [ctypes.c_void_p] * 5
        self._init = getattr(self._lib, f"{self.prefix}_init")
        self._init.restype = None
        self._init.argtypes = [ctypes.c_void_p] * 2
        self._args = (
            ctypes.addressof(self._state),
            ctypes.addressof(self.params),
            self._meas.ctypes.data,
            self._ref.ctypes.data,
            self._cmd.ctypes.data,
        )
        self.reset()

    @property
    def meas_names(self) -> tuple[str, ...]:
        return tuple(e["name"] for e in self.manifest["meas"])

    @property
    def ref_names(self) -> tuple[str, ...]:
        return tuple(e["name"] for e in self.manifest["ref"])

    @property
    def cmd_names(self) -> tuple[str, ...]:
        return tuple(e["name"] for e in self.manifest["cmd"])

    @property
    def state(self) -> np.ndarray:
        return np.array(self._state.x[:], dtype=float)

    def set(self, name: str, value: float | Sequence[float]) -> None:
        """Set the params field ``name`` (a per-axis field takes 3 values, or ``name[axis]`` one)."""
        base, _, axis = name.partition("[")
        names = [f[0] for f in self.params._fields_]
        if base not in names:
            raise KeyError(f"{name}: not a parameter of {self.prefix} (allowed: {', '.join(names)})")
        current = getattr(self.params, base)
        if axis:
            current[("phi", "theta", "psi").index(axis.removesuffix("]"))] = float(value)  # type: ignore[arg-type]
        elif isinstance(value, (int, float)):
            setattr(self.params, base, float(value))
        else:
            for i, v in enumerate(value):
                current[i] = float(v)

    def reset(self) -> None:
        """``NAME_init``: the controller states to their initial values."""
        self._init(self._args[0], self._args[1])

    def step(self, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One sample: ``NAME_step``; the command (a new array)."""
        self._meas[:] = meas
        self._ref[:] = ref
        if self._step(*self._args) != 0:
            raise RuntimeError(f"{self.prefix}_step failed")
        return self._cmd.astype(float)

    def __call__(self, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        return self.step(meas, ref)


def load_exported(folder: str | Path) -> ExportedController:
    """The controller of an export folder, compiled (``-std=c99 -Wall -Wextra -Werror -pedantic``) and loaded."""
    return ExportedController(folder)
