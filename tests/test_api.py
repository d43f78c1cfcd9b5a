"""The public API (``import workbench as wb``), the controller registry and the contract suite."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT
from test_golden import GOLDEN, stable

import workbench as wb
from workbench.analysis.comparison import LABELS
from workbench.cli.main import main
from workbench.control import ESTIMATE, NtsmDsc
from workbench.control.base import ControlLaw
from workbench.model.parameters import ParameterError
from workbench.study.build import build_experiment
from workbench.study.schema import StudyError, load_study

SHORT = {"simulation.duration": 0.5}


@pytest.fixture(scope="module")
def study() -> wb.Study:
    return wb.load_study("paper", overrides=SHORT)


def test_simulate_by_name_matches_the_layout_path(study: wb.Study) -> None:
    run = study.simulate(gains={"lambda1": 2.0, "eps2[theta]": 4.0})
    # the same run built by hand: the internal modules and p indexed by slot name
    exp = build_experiment(load_study(PAPER_STUDY).__class__(**{**load_study(PAPER_STUDY).__dict__, "simulation": study.spec.simulation}))
    p = exp.p.copy()
    slots = exp.model.layout.slot_names()
    p[slots.index("lambda1")] = 2.0
    p[slots.index("eps2[theta]")] = 4.0
    ref = exp.simulation.run(exp.x0, p, exp.w)
    np.testing.assert_array_equal(run["z"], ref["z"])
    np.testing.assert_array_equal(run.t, np.arange(501) * 1e-3)
    e = ref["err_z"]
    assert run.metrics["rmse"]["z"] == pytest.approx(float(np.sqrt(np.mean(e**2))), rel=1e-12)
    assert run.kind == "ntsm-dsc" and "est_z" in run.names


def _with_gain(text: str, name: str, value: str) -> str:
    """The study text with ``name = value`` in [controller.gains] (replacing its line if it has one)."""
    head, sep, tail = text.partition("[controller.gains]\n")
    body, rest = tail.split("\n[baseline]", 1)
    lines = [ln for ln in body.splitlines() if not re.match(rf"{re.escape(name)}\s*=", ln)]
    return head + sep + f"{name} = {value}\n" + "\n".join(lines) + "\n[baseline]" + rest


def test_gains_by_name_fail_as_in_a_study_file(study: wb.Study, write_study) -> None:
    text = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 0.5")
    for name, value in (("p3", 0.3), ("L2", 5), ("lamda1", 1.0)):
        with pytest.raises(StudyError) as from_file:
            build_experiment(load_study(write_study(_with_gain(text, name, repr(value)))))
        with pytest.raises(StudyError) as from_api:
            study.simulate(gains={name: value})
        assert from_api.value.field == from_file.value.field
        assert from_api.value.rule == from_file.value.rule
        assert "\n" not in str(from_api.value)


def test_simulation_run_refuses_broken_gains() -> None:
    exp = build_experiment(
        load_study(PAPER_STUDY).__class__(
            **{**load_study(PAPER_STUDY).__dict__, "simulation": wb.load_study("paper", overrides=SHORT).spec.simulation}
        )
    )
    p = exp.p.copy()
    p[exp.model.layout.slot_names().index("L2")] = 5.0
    with pytest.raises(ParameterError, match=r"L1\^2 >= 4\*L2"):
        exp.simulation.run(exp.x0, p, exp.w)


def test_parse_study_overrides_and_errors() -> None:
    text = PAPER_STUDY.read_text()
    s = wb.parse_study(text, {"simulation.duration": 2.0, "controller.gains.l1": 1.5})
    assert s.spec.simulation.duration == 2.0 and s.spec.controller.gains["l1"] == 1.5
    with pytest.raises(StudyError, match=r"simulation\.duration: must be a whole multiple"):
        wb.parse_study(text, {"simulation.duration": 0.0005})
    with pytest.raises(StudyError, match=r"shipped study names: (\w+, )*paper"):
        wb.load_study("no-such-study")


def test_version_and_lazy_import() -> None:
    assert wb.__version__ != "" and isinstance(wb.__version__, str)
    out = subprocess.run(
        [sys.executable, "-c", "import sys, workbench; print('casadi' in sys.modules)"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.stdout.strip() == "False"
    assert main(["--version"]) == 0


def test_every_module_keeps_the_backend() -> None:
    code = (
        "import importlib, pkgutil, matplotlib\n"
        "matplotlib.use('svg')\n"
        "import workbench\n"
        "for m in pkgutil.walk_packages(workbench.__path__, 'workbench.'):\n"
        "    if m.name != 'workbench.__main__':\n"
        "        importlib.import_module(m.name)\n"
        "print(matplotlib.get_backend())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    assert out.stdout.strip() == "svg"


class Renamed(NtsmDsc):
    kind = "ntsm-renamed"
    label = "renamed NTSM-DSC (test)"


def test_registered_controller_everywhere(capsys) -> None:
    wb.register_controller(Renamed)
    try:
        assert wb.controllers()["ntsm-renamed"] is Renamed
        assert LABELS["ntsm-renamed"] == "renamed NTSM-DSC (test)"
        study = wb.load_study("paper", overrides={**SHORT, "controller.kind": "ntsm-renamed"})
        a = study.simulate()
        b = wb.load_study("paper", overrides=SHORT).simulate()
        np.testing.assert_array_equal(a["theta"], b["theta"])
        assert main(["gains", "--kind", "ntsm-renamed"]) == 0
        assert "lambda1" in capsys.readouterr().out
        with pytest.raises(wb.InputError, match="already registered"):
            wb.register_controller(type("Clash", (NtsmDsc,), {"kind": "ftdsc"}))
    finally:
        wb.unregister_controller("ntsm-renamed")
    assert "ntsm-renamed" not in wb.controllers()
    assert main(["gains", "--kind", "ntsm-renamed"]) == 2


def test_builtins_pass_the_contract() -> None:
    for cls in wb.controllers().values():
        if cls.__module__.startswith("workbench."):
            report = wb.check_controller(cls).raise_if_failed()
            assert {"declarations", "gradient", "finite at t = 0", "signals"} <= {f.check for f in report.findings}


class NoEstimate(NtsmDsc):
    kind = "no-estimate"

    def law(self, ctx, xc) -> ControlLaw:
        law = super().law(ctx, xc)
        return ControlLaw(law.u, law.state_dot, {k: v for k, v in law.signals.items() if k != ESTIMATE})


class BrokenDefault(NtsmDsc):
    kind = "broken-default"
    gain_specs = tuple(s if s.name != "L2" else s.__class__(**{**s.__dict__, "default": 5.0}) for s in NtsmDsc.gain_specs)


class NanAtZero(NtsmDsc):
    kind = "nan-at-zero"

    def law(self, ctx, xc) -> ControlLaw:
        law = super().law(ctx, xc)
        return ControlLaw(law.u + 1e-9 * ca.log(ctx.y1[0] ** 2), law.state_dot, law.signals)


def test_the_contract_names_what_is_broken() -> None:
    failed = {cls.kind: {f.check for f in wb.check_controller(cls).failures()} for cls in (NoEstimate, BrokenDefault, NanAtZero)}
    assert failed == {"no-estimate": {"signals"}, "broken-default": {"declarations"}, "nan-at-zero": {"finite at t = 0"}}
    with pytest.raises(AssertionError, match="signals: ValueError: missing signal"):
        wb.check_controller(NoEstimate).raise_if_failed()


def test_shipped_studies_by_name(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert wb.study_names() == tuple(sorted(p.stem for p in (ROOT / "studies").glob("*.toml")))
    assert wb.load_study("paper").spec.sha256 == load_study(PAPER_STUDY).sha256
    assert wb.load_study("paper", gains_file="filter-fix").spec.controller.gains["lambda1"] == 2.0


def test_a_broken_plugin_is_one_line_and_only_where_used(tmp_path: Path, monkeypatch) -> None:
    info = tmp_path / "broken_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[workbench.controllers]\nbroken = no_such_module:Controller\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "ntsm-dsc" in wb.controllers() and "broken" not in wb.controllers()
    with pytest.raises(StudyError, match=r"controller\.kind: entry point workbench\.controllers:broken .*cannot be loaded"):
        wb.load_study("paper", overrides={**SHORT, "controller.kind": "broken"}).simulate()


def test_sensitivity_by_method(study: wb.Study) -> None:
    """``Study.sensitivity(method=...)``: the default method, the smoothed one on request, each entry with a verdict."""
    default, smoothed = study.sensitivity().to_json(), study.sensitivity(method="smoothed").to_json()
    assert default["method"]["method"] == "linearised" and smoothed["method"]["method"] == "smoothed"
    # each method at its own default width (the study sets none)
    assert default["method"]["smoothing"]["widths"] == [3e-4] and smoothed["method"]["smoothing"]["widths"] == [1e-3]
    for doc in (default, smoothed):
        for gain, value in doc["gradients"]["cost"].items():
            verdict = doc["verdicts"]["cost"][gain]
            assert (value is not None) == (verdict["status"] == "ok") and verdict["reason"]
    with pytest.raises(ValueError, match="method must be one of"):
        study.sensitivity(method="smooth")


GOLDEN_STUDY = GOLDEN / "paper-small.toml"  # a 2 s study with [baseline] and [tuning]
# (command, its flags, the Study method, its keyword arguments): the same analysis asked both ways
SAME_ANALYSIS = (
    ("simulate", ("--duration", "0.5"), "simulate", {"duration": 0.5}),
    ("simulate", ("--duration", "0.5", "--baseline"), "simulate", {"duration": 0.5, "baseline": True}),
    ("compare", ("--duration", "0.5"), "compare", {"duration": 0.5}),
    ("montecarlo", ("--duration", "0.5", "--runs", "3", "--seed", "7"), "montecarlo", {"duration": 0.5, "runs": 3, "seed": 7}),
    ("sensitivity", ("--duration", "0.5", "--top", "3"), "sensitivity", {"duration": 0.5, "top": 3}),
    ("tune", ("--trials", "3", "--duration", "1.0"), "tune", {"trials": 3, "duration": 1.0}),
)


@pytest.mark.parametrize(
    "command, flags, method, options",
    [pytest.param(*c, marks=pytest.mark.slow) if c[0] == "tune" else c for c in SAME_ANALYSIS],  # tune: 20 robust draws, 200 certified
    ids=[f"{c[0]}{c[1]}" for c in SAME_ANALYSIS],
)
def test_each_typed_result_is_the_commands_json(
    command: str, flags: tuple[str, ...], method: str, options: dict, tmp_path: Path, capsys
) -> None:
    """``result.to_json()`` of the API is the ``--json`` of the CLI on the same study, but for wall times and
    provenance; each result is frozen."""
    out = ("--out", str(tmp_path / "cli")) if command == "tune" else ()
    assert main([command, str(GOLDEN_STUDY), *flags, *out, "--json", str(tmp_path / "cli.json")]) == 0
    capsys.readouterr()
    api_options = {**options, "out": tmp_path / "api"} if command == "tune" else options
    result = getattr(wb.load_study(GOLDEN_STUDY), method)(**api_options)
    assert stable(result.to_json()) == stable(json.loads((tmp_path / "cli.json").read_text()))
    assert type(result).__name__ in wb.__all__ and getattr(wb, type(result).__name__) is type(result)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.study = None  # type: ignore[misc]
    if command == "tune":  # the report folder, written by the API as by the CLI
        assert (tmp_path / "api" / "tuned-gains.toml").read_text().splitlines()[1:] == (
            tmp_path / "cli" / "tuned-gains.toml"
        ).read_text().splitlines()[1:]
        assert json.loads((tmp_path / "api" / "result.json").read_text())["best_gains"] == result.best_gains


def test_duration_is_the_horizon_of_a_study_file(study: wb.Study) -> None:
    """``duration=`` gives the run of the same study written with that horizon."""
    short = study.simulate(duration=0.2)
    written = wb.load_study("paper", overrides={"simulation.duration": 0.2}).simulate()
    np.testing.assert_array_equal(short.t, written.t)
    np.testing.assert_array_equal(short["theta"], written["theta"])
    assert short.study.simulation.duration == 0.2 and study.spec.simulation.duration == 0.5
    with pytest.raises(wb.InputError, match="whole multiple"):
        study.simulate(duration=0.0005)


def test_the_api_runs_without_argparse_or_optuna() -> None:
    """The library is not a command line: importing the API loads neither argparse nor optuna (tune's, lazily)."""
    code = "import sys, workbench.api\nprint('argparse' in sys.modules, 'optuna' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    assert out.stdout.split() == ["False", "False"]
