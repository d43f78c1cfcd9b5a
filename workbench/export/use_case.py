"""``workbench export``: a study's sampled controller as a C99 library, and its verification.

:func:`export` writes the folder and returns an :class:`ExportResult`; with ``verify`` it also runs the
software-in-the-loop check (:mod:`workbench.export.sil`) against ``simulate`` of the same study at the
same rate, and the CSV example under the address and undefined-behaviour sanitizers.  Docs: docs/export.md.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from workbench.analysis.memory import check_export, check_horizon
from workbench.analysis.requirements import of_run, values
from workbench.analysis.run import run_study
from workbench.errors import InputError
from workbench.export import integration
from workbench.export.codegen import PRECISIONS, check_identifier, generate
from workbench.export.compiled import SANITIZE_FLAGS, STRICT_FLAGS, CompileError, ExportedController, run_compiler
from workbench.export.cost import Cost, measure
from workbench.export.folder import manifest_record, write_sources
from workbench.export.law import SampledLaw, sampled_law
from workbench.export.sil import LoopRun, close_loop, expected_commands, relative
from workbench.model.conditions import FlightConditions, Sampling
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import Study, StudyError

# The double export must reproduce simulate to this relative difference (metrics, requirements, commands).
DOUBLE_TOLERANCE = 1e-9
# main.c under the sanitizers must print the SIL's commands to this relative difference (%.17g round trip).
MAIN_TOLERANCE = 1e-12


def sampled_study(study: Study, rate: float | None) -> Study:
    """``study`` with ``[sampling] rate`` set to ``rate`` (its delay kept); its own rate without ``rate``;
    a StudyError (one line) when it has neither, or when ``1 / (rate dt)`` is not a whole number."""
    c = study.conditions or FlightConditions()
    if rate is None and c.sampling is None:
        raise StudyError(study.path, "sampling", "the export is a sampled controller: the study needs [sampling] rate, or give --rate HZ")
    if rate is not None:
        if not (np.isfinite(rate) and rate > 0):
            raise InputError(f"--rate {rate:g}: must be a number of Hz > 0")
        c = dataclasses.replace(c, sampling=Sampling(rate, 0 if c.sampling is None else c.sampling.delay))
    assert c.sampling is not None
    try:
        c.sampling.ratio(study.simulation.dt)
    except ValueError as exc:
        field = "--rate" if rate is not None else "sampling.rate"
        raise StudyError(study.path, field, f"{exc} (dt = {study.simulation.dt:g} s)") from None
    return dataclasses.replace(study, conditions=c)


@dataclass(frozen=True)
class Verification:
    """The software-in-the-loop figures: worst relative differences against ``simulate``."""

    duration: float  # s of the run
    metrics: float  # Table 1's MAE and RMSE
    requirements: float
    worst_requirement: str
    commands: float  # max |C - simulate| / max |simulate| over each command's trajectory
    worst_command: str
    tolerance: float | None  # the bound the double export must meet; None for float (measured, stated)
    sanitizer_clean: bool  # main.c + NAME.c under -fsanitize=address,undefined: exit 0, nothing on stderr
    main_agrees: bool  # and it printed the SIL's commands
    seconds: float

    @property
    def passed(self) -> bool:
        within = self.tolerance is None or max(self.metrics, self.requirements, self.commands) <= self.tolerance
        return within and self.sanitizer_clean and self.main_agrees

    def record(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "passed": self.passed}


@dataclass(frozen=True)
class ExportResult:
    """What ``workbench export`` produced: the folder, its files, the sizes, the cost and the check."""

    study: str
    kind: str
    prefix: str
    precision: str
    rate: float
    folder: Path
    files: tuple[Path, ...]
    sizes: dict[str, int]
    cost: Cost | None
    verification: Verification | None

    def to_json(self) -> dict[str, Any]:
        return {
            "study": self.study,
            "controller": self.kind,
            "prefix": self.prefix,
            "precision": self.precision,
            "rate": self.rate,
            "folder": str(self.folder),
            "files": [p.name for p in self.files],
            "sizes": self.sizes,
            "cost": None if self.cost is None else self.cost.record(),
            "verification": None if self.verification is None else self.verification.record(),
        }


def law_of(exp: Experiment) -> SampledLaw:
    """The sampled law of a built experiment (a study with ``[sampling]``) with its values as defaults."""
    c = exp.model.conditions
    assert c is not None and c.sampling is not None
    return sampled_law(exp.model.controller, exp.model.layout.values(exp.p), c.sampling.rate, c.actuators)


def export(
    study: Study,
    out: str | Path,
    *,
    prefix: str | None = None,
    precision: str = "double",
    rate: float | None = None,
    verify: bool = False,
    cost: bool = True,
    role: str = "controller",
) -> ExportResult:
    """Write the export folder ``out`` of ``study``'s ``role`` controller, sampled at its rate (or ``rate`` Hz)."""
    if precision not in PRECISIONS:
        raise InputError(f"--precision {precision!r}: must be one of {', '.join(PRECISIONS)}")
    name = prefix if prefix is not None else study.role(role).kind.replace("-", "_")
    try:
        check_identifier(name, "--prefix")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    spec = sampled_study(study, rate)
    check_horizon(spec, "export", experiments=2 if verify else 1)
    exp = build_experiment(spec, role)
    check_export(exp, verify)
    law = law_of(exp)
    gen = generate(law, name, precision, f"study {spec.name} ({spec.source}), controller {law.kind}")
    folder = Path(out)
    record = manifest_record(law, gen, name, precision, spec.name)
    files = write_sources(folder, name, gen, record)
    for fname, text in integration.sources(record).items():
        (folder / fname).write_text(text, encoding="utf-8")
        files.append(folder / fname)
    try:
        measured = measure(folder, law.function) if cost else None
        check = verification(spec, exp, folder, role) if verify else None
    except CompileError as exc:
        raise InputError(f"{folder}: {exc}") from None
    readme = folder / "README.md"
    readme.write_text(
        integration.readme(record, None if measured is None else measured.record(), None if check is None else check.record()),
        encoding="utf-8",
    )
    files.append(readme)
    return ExportResult(spec.name, law.kind, name, precision, law.rate, folder, tuple(files), gen.sizes, measured, check)


def verification(spec: Study, exp: Experiment, folder: Path, role: str = "controller") -> Verification:
    """The software-in-the-loop check of the export in ``folder`` against ``simulate`` of ``spec``."""
    t0 = time.perf_counter()
    reference = run_study(spec, role)
    controller = ExportedController(folder)
    run = close_loop(exp, controller)
    figures = compare(exp, reference.trajectory, reference.metrics, run, controller.cmd_names)
    clean, agrees = sanitizer_run(folder, run, controller.prefix)
    precision = controller.manifest["precision"]
    return Verification(
        duration=float(reference.trajectory.t[-1]),
        **figures,
        tolerance=DOUBLE_TOLERANCE if precision == "double" else None,
        sanitizer_clean=clean,
        main_agrees=agrees,
        seconds=time.perf_counter() - t0,
    )


def compare(
    exp: Experiment, trajectory: Any, metrics: dict[str, dict[str, float]], run: LoopRun, cmd_names: tuple[str, ...]
) -> dict[str, Any]:
    """Worst relative differences of ``run`` against ``simulate``'s ``trajectory`` and ``metrics``."""
    worst_metric = max(relative(run.metrics[a][c], metrics[a][c]) for a in metrics for c in metrics[a])
    req = values(of_run(exp, trajectory.t, trajectory))
    worst_req, req_name = max(((relative(run.requirements.get(n), v), n) for n, v in req.items()), default=(0.0, ""))
    expected = expected_commands(exp, trajectory, cmd_names)
    scale = np.maximum(np.abs(expected).max(axis=1), np.finfo(float).tiny)
    per_command = np.abs(run.commands - expected).max(axis=1) / scale
    k = int(np.argmax(per_command))
    return {
        "metrics": float(worst_metric),
        "requirements": float(worst_req),
        "worst_requirement": req_name if worst_req > 0 else "none",
        "commands": float(per_command[k]),
        "worst_command": cmd_names[k] if per_command[k] > 0 else "none",
    }


def sanitizer_run(folder: Path, run: LoopRun, prefix: str) -> tuple[bool, bool]:
    """``main.c`` with the export under ``-fsanitize=address,undefined`` on the SIL's inputs: whether it
    reported nothing, and whether it printed the SIL's commands."""
    with tempfile.TemporaryDirectory(prefix="workbench-asan-") as tmp:
        exe, inputs = Path(tmp) / "main", Path(tmp) / "inputs.csv"
        run_compiler([*STRICT_FLAGS, *SANITIZE_FLAGS, str(folder / "main.c"), str(folder / f"{prefix}.c"), "-o", str(exe), "-lm"])
        rows = np.vstack([run.meas, run.ref]).T
        np.savetxt(inputs, rows, delimiter=",", fmt="%.17g")
        env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"}
        proc = subprocess.run([str(exe), str(inputs)], capture_output=True, text=True, env=env, check=False)
    clean = proc.returncode == 0 and not proc.stderr.strip()
    lines = proc.stdout.splitlines()[1:]
    printed = np.array([[float(v) for v in ln.split(",")] for ln in lines]) if lines else np.zeros((0, run.commands.shape[0]))
    expected = run.commands[:, run.samples].T
    agrees = printed.shape == expected.shape and bool(
        np.all(np.abs(printed - expected) <= MAIN_TOLERANCE * np.maximum(1.0, np.abs(expected)))
    )
    return clean, agrees
