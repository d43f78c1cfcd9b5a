"""``workbench sensitivity``: exact gradients against central finite differences, elasticities,
ranking, forward-mode trajectory sensitivities, the JSON contract (in-process and subprocess).

Finite differences need a smooth piece of the cost.  The study here is the paper's with
well-damped filters (lambda1 = lambda3 = 3, lambda2 = lambda4 = 2) on a 1.5 s horizon: the
transient, before the filter and ESO errors reach their chattering band.  On 3 s the ψ and φ
filter errors already chatter and some attitude gains are rough; that is documented by a
separate test instead of loosening every tolerance.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY

from workbench.analysis.metrics import DISPLAY_SCALE, METRICS
from workbench.cli.main import main
from workbench.cli.sensitivity import Sensitivity
from workbench.control import ESTIMATE, POSITIVE, SLIDING, ControlContext, ControlLaw, Ftdsc, NtsmDsc, ParamSpec
from workbench.control.base import has_kinks, shared_gains
from workbench.control.registry import available, controller_class, register_controller, unregister_controller
from workbench.errors import InputError
from workbench.model.plant import PLANT_SPECS, TRACKED
from workbench.sensitivity.analysis import SensitivityAnalysis
from workbench.sensitivity.results import (
    COST,
    COST_KEYS,
    EFFORT_KEYS,
    KEYS,
    MetricSensitivities,
    elasticity,
    ranking,
    reported_slots,
)
from workbench.sensitivity.use_case import FD_NOTE
from workbench.sensitivity.verdict import NULL_KINDS
from workbench.study.build import build_experiment
from workbench.study.schema import load_study
from workbench.study.sensitivity_spec import EXACT

DAMPED = {"lambda1": 3.0, "lambda2": 2.0, "lambda3": 3.0, "lambda4": 2.0}
SMOOTH_DURATION = 1.5  # s
ROUGH_DURATION = 3.0  # s
REL_STEP = 1e-6  # central FD step, relative to the gain
TOLERANCE = 1e-4  # relative, where the cost is smooth (measured: 1e-9 .. 5e-7)
SCALAR_GAINS = ("l1", "eps", "c1", "m1", "lambda1")
AXIS_GAINS = ("eps2[theta]", "l2[psi]", "c2[phi]", "c2[theta]", "lambda3[psi]")
PNG = b"\x89PNG\r\n\x1a\n"


def damped_study_text(duration: float) -> str:
    """studies/paper.toml with well-damped filter gains and a short horizon."""
    text, n = re.subn(r"(?m)^duration = 30\.0$", f"duration = {duration}", PAPER_STUDY.read_text())
    assert n == 1, "studies/paper.toml: [simulation] duration line not found"
    gains = text.index("[controller.gains]")
    head, tail = text[:gains], text[gains:]
    for name, value in DAMPED.items():
        tail, n = re.subn(rf"(?m)^{name} = [0-9.]+", f"{name} = {value}", tail, count=1)
        assert n == 1, f"studies/paper.toml: [controller.gains] {name} not found"
    return head + tail


def write_damped(folder: Path, duration: float) -> Path:
    path = folder / f"damped-{duration:g}s.toml"
    path.write_text(damped_study_text(duration))
    return path


@pytest.fixture(scope="module")
def smooth(tmp_path_factory) -> SensitivityAnalysis:
    """The exact derivative of the discrete map (``method = "exact"``): what these FD tests check."""
    study = write_damped(tmp_path_factory.mktemp("smooth"), SMOOTH_DURATION)
    return SensitivityAnalysis(build_experiment(load_study(study)), method=EXACT)


# where the cost is smooth the default method must keep the exact derivative's agreement with FD
SMOOTH_DEFAULT_TOLERANCE = 1e-5


def test_default_method_reports_the_exact_derivative_where_the_cost_is_smooth(smooth, smooth_record):
    """The default method (linearised) reports the exact derivative wherever the linearised estimate
    confirms it; on the smooth study those entries still agree with a small-step FD."""
    default = SensitivityAnalysis(smooth.experiment)
    ms = default.metric_sensitivities(SCALAR_GAINS + AXIS_GAINS, cost_only=True)
    from_exact = [s for j, s in enumerate(ms.slots) if ms.verdicts[COST][j].source == EXACT]
    assert len(from_exact) >= len(ms.slots) // 2, [v.reason for v in ms.verdicts[COST]]
    for slot in from_exact:
        g = float(ms.gradients[COST][ms.slots.index(slot)])
        assert g == float(smooth_record.gradients[COST][smooth_record.slots.index(slot)])
        fd, _ = central_difference(smooth, slot, COST)
        assert relative_error(g, fd) <= SMOOTH_DEFAULT_TOLERANCE, (slot, g, fd)


@pytest.fixture(scope="module")
def smooth_record(smooth) -> MetricSensitivities:
    return smooth.metric_sensitivities(reported_slots(smooth.experiment, plant=True), threads=2)


def metric(analysis: SensitivityAnalysis, p: np.ndarray, key: str) -> float:
    """One key of KEYS at ``p`` (a plain simulation, no AD)."""
    exp = analysis.experiment
    out = analysis.metrics.function(x0=exp.x0, p=p, w=exp.w)
    values = {f"{m}.{c}": float(out[m][i]) for m in METRICS for i, c in enumerate(TRACKED)}
    values[COST] = sum(values[k] for k in COST_KEYS)
    values["effort"] = sum(values[k] for k in EFFORT_KEYS)
    return values[key]


def central_difference(analysis: SensitivityAnalysis, slot: str, key: str, rel: float = REL_STEP) -> tuple[float, float]:
    """``(dJ/dp, h)`` by a central difference of step ``h = rel · |p|``."""
    exp = analysis.experiment
    j = exp.model.layout.slot_names().index(slot)
    h = rel * abs(exp.p[j])
    plus, minus = exp.p.copy(), exp.p.copy()
    plus[j] += h
    minus[j] -= h
    return (metric(analysis, plus, key) - metric(analysis, minus, key)) / (2 * h), h


def relative_error(exact: float, fd: float) -> float:
    return abs(exact - fd) / max(abs(fd), 1e-12)


@pytest.mark.parametrize("slot", SCALAR_GAINS + AXIS_GAINS)
def test_cost_gradient_matches_central_difference(smooth, smooth_record, slot):
    exact = float(smooth_record.gradients[COST][smooth_record.slots.index(slot)])
    fd, h = central_difference(smooth, slot, COST)
    rel = relative_error(exact, fd)
    assert rel <= TOLERANCE, (
        f"{slot}: exact dJ/dp = {exact:.9e}, central FD = {fd:.9e} (h = {h:.2e}): relative error {rel:.2e} > {TOLERANCE:g}"
    )


@pytest.mark.parametrize(
    ("key", "slot"), [("mae.z", "l1"), ("effort", "c1"), ("effort.theta", "c2[theta]"), ("rmse.phi", "c2[phi]"), ("mae.psi", "l2[psi]")]
)
def test_metric_gradients_match_central_difference(smooth, smooth_record, key, slot):
    exact = float(smooth_record.gradients[key][smooth_record.slots.index(slot)])
    fd, h = central_difference(smooth, slot, key)
    rel = relative_error(exact, fd)
    assert rel <= TOLERANCE, (
        f"d {key}/d {slot}: exact {exact:.9e}, central FD {fd:.9e} (h = {h:.2e}): relative error {rel:.2e} > {TOLERANCE:g}"
    )


def test_cost_sweep_equals_the_sum_of_the_rmse_gradients(smooth_record):
    rec = smooth_record
    summed = sum(rec.gradients[k] for k in COST_KEYS)
    scale = np.abs(rec.gradients[COST]).max()
    assert np.max(np.abs(rec.gradients[COST] - summed)) <= 1e-10 * scale
    assert set(rec.gradients) == set(KEYS) == set(rec.elasticities)


# attitude gains whose small changes can move the chattering filter errors' sign switches
CHATTER_GAINS = ("p3[psi]", "l2[psi]", "p3[theta]", "l2[theta]", "p3[phi]", "l2[phi]")
CHATTER_CHANGES = (-1e-6, -1e-7, 0.0, 1e-7, 1e-6)  # relative changes of the gain


def test_once_a_filter_error_chatters_its_sign_switches_move_with_tiny_gain_changes(tmp_path):
    """On 3 s a finite-time filter error reaches its chattering band: the number of its sign switches
    over the horizon changes with relative gain changes of 1e-6 or less, each change a kink of the
    cost, so kinks are dense and a finite difference measures a secant (docs/sensitivities.md).
    Which gain shows it first depends on round-off, so the test asks only that one of the attitude filter
    gains does; on the 1.5 s transient none does."""

    def moving(duration: float) -> list[str]:
        exp = build_experiment(load_study(write_damped(tmp_path, duration)))
        names = exp.model.layout.slot_names()
        found = []
        for slot in CHATTER_GAINS:
            channel = slot[slot.index("[") + 1 : -1]
            counts = set()
            for rel in CHATTER_CHANGES:
                p = exp.p.copy()
                p[names.index(slot)] *= 1 + rel
                e = exp.simulation.run(exp.x0, p, exp.w)[f"filter_err_{channel}"]
                counts.add(int(np.count_nonzero(np.diff(np.sign(e)))))
            if len(counts) > 1:
                found.append(slot)
        return found

    assert moving(ROUGH_DURATION), f"no sign-switch count of {CHATTER_GAINS} moved on {ROUGH_DURATION} s"
    assert moving(SMOOTH_DURATION) == [], "the transient alone should be smooth in these gains"


def test_elasticity_formula():
    assert elasticity(2.0, 4.0, 3.0) == pytest.approx(1.5)
    assert elasticity(-0.5, 2.0, 4.0) == pytest.approx(-1.0)
    assert elasticity(0.0, 2.0, 4.0) is None  # p = 0
    assert elasticity(1.0, 0.0, 4.0) is None  # J = 0
    assert elasticity(1.0, 2.0, math.nan) is None


def test_elasticities_are_p_over_J_times_the_gradient_and_the_log_derivative(smooth, smooth_record):
    rec = smooth_record
    # d ln J / d ln p by a central difference in ln p
    slot, h = "c2[phi]", 1e-6
    exp = smooth.experiment
    j = exp.model.layout.slot_names().index(slot)
    plus, minus = exp.p.copy(), exp.p.copy()
    plus[j] *= math.exp(h)
    minus[j] *= math.exp(-h)
    fd = (math.log(metric(smooth, plus, COST)) - math.log(metric(smooth, minus, COST))) / (2 * h)
    exact = float(rec.elasticities[COST][rec.slots.index(slot)])
    rel = relative_error(exact, fd)
    assert rel <= TOLERANCE, f"elasticity of {slot}: exact {exact:.9e}, FD in ln p {fd:.9e}: relative error {rel:.2e}"


def test_ranking_orders_by_absolute_elasticity_undefined_last():
    ranked = ranking(("a", "b", "c", "d", "e"), np.array([0.1, -0.5, np.nan, 0.3, -0.1]))
    assert ranked == (("b", -0.5), ("d", 0.3), ("a", 0.1), ("e", -0.1), ("c", None))


def test_ranking_of_the_real_cost(smooth_record):
    rec = smooth_record
    ranked = rec.ranking(COST)
    assert sorted(name for name, _ in ranked) == sorted(rec.slots)
    size = [abs(e) for _, e in ranked if e is not None]
    assert size == sorted(size, reverse=True) and size[0] > 0


def test_forward_time_series_matches_finite_differences_of_the_trajectory(smooth):
    exp = smooth.experiment
    slots = ("c2[theta]", "l1")
    ts = smooth.trajectory_sensitivities(slots)
    n = exp.simulation.horizon.steps + 1
    assert ts.derivative.shape == (2, 4, n) and ts.nominal.shape == (4, n)
    rows = [exp.model.state_names.index(c) for c in TRACKED]
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]

    def tracked(p: np.ndarray) -> np.ndarray:
        return scale * exp.simulation.run(exp.x0, p, exp.w).states[rows]

    assert np.allclose(ts.nominal, tracked(exp.p), rtol=0, atol=1e-12)
    j = exp.model.layout.slot_names().index("c2[theta]")
    h = REL_STEP * exp.p[j]
    plus, minus = exp.p.copy(), exp.p.copy()
    plus[j] += h
    minus[j] -= h
    fd = (tracked(plus) - tracked(minus)) / (2 * h)
    theta = TRACKED.index("theta")
    rel = np.max(np.abs(ts.derivative[0, theta] - fd[theta])) / np.max(np.abs(fd[theta]))
    assert rel <= TOLERANCE, f"dθ(t)/dc2[theta]: max |forward AD - FD| / max |FD| = {rel:.2e}"
    # structure: an attitude gain of θ moves neither φ nor ψ; l1 (altitude) no angle
    assert np.all(ts.derivative[0, [TRACKED.index("phi"), TRACKED.index("psi")]] == 0.0)
    assert np.all(ts.derivative[1, 1:] == 0.0) and np.max(np.abs(ts.derivative[1, 0])) > 1e-3


def controller_slots() -> tuple[str, ...]:
    """The ParameterLayout slot names of the ntsm-dsc gains (no simulation built)."""
    return tuple(n for s in controller_class("ntsm-dsc")().gain_specs for n in s.slot_names())


def _check_contract(doc: dict, slots: tuple[str, ...], figures: Path) -> None:
    assert set(doc) >= {"gradients", "elasticities", "metrics", "ranking", "timing", "provenance", "verdicts", "method"}
    assert doc["method"]["method"] in ("linearised", "smoothed", "exact")
    assert list(doc["gradients"]) == list(KEYS) and list(doc["elasticities"]) == list(KEYS)
    assert {"rmse.z", "rmse.phi", "rmse.theta", "rmse.psi", "effort", COST} <= set(doc["gradients"])
    for key in KEYS:
        assert list(doc["gradients"][key]) == list(slots), key
        assert list(doc["elasticities"][key]) == list(slots), key
        assert list(doc["verdicts"][key]) == list(slots), key
        for slot, v in doc["gradients"][key].items():
            verdict = doc["verdicts"][key][slot]
            assert verdict["status"] in ("ok", "unreliable") and verdict["reason"], (key, slot)
            assert (v is None) == (verdict["status"] == "unreliable"), (key, slot, v, verdict)
            assert (verdict["kind"] in NULL_KINDS) == (v is None), (key, slot, verdict)  # why, in one word
            assert v is None or isinstance(v, float), (key, slot)
        assert all(v is None or isinstance(v, float) for v in doc["elasticities"][key].values()), key
    assert list(doc["metrics"]) == list(KEYS)
    assert [name for name, _ in doc["ranking"]] == sorted(
        slots, key=lambda s: (doc["elasticities"][COST][s] is None, -abs(doc["elasticities"][COST][s] or 0.0))
    )
    for name, e in doc["ranking"]:
        assert e == doc["elasticities"][COST][name]
    assert doc["provenance"]["study_sha256"] and doc["provenance"]["versions"]["casadi"]
    assert doc["notes"]["finite_differences"] == FD_NOTE  # ntsm-dsc has sign() and |x|^b terms
    timing = doc["timing"]
    assert timing["cost_gradient_forward_runs"] == pytest.approx(timing["cost_gradient_s"] / timing["metrics_forward_s"])
    for name in ("tornado_cost.png", "tornado_rmse.png", "time_sensitivities.png"):
        assert (figures / name).read_bytes()[:8] == PNG, name


def test_command_in_process_with_plant_parameters(tmp_path, capsys):
    cmd = Sensitivity()
    parser = argparse.ArgumentParser()
    cmd.add_arguments(parser)
    study = write_damped(tmp_path, 1.0)
    args = parser.parse_args(
        [str(study), "--json", str(tmp_path / "s.json"), "--plots", str(tmp_path / "fig"), "--plant", "--top", "5", "--duration", "0.5"]
    )
    assert cmd.name == "sensitivity" and cmd.help
    assert cmd.run(args) == 0
    out = capsys.readouterr().out
    assert "elasticity" in out and f"note: {FD_NOTE}" in out and "T = 0.5 s" in out
    table = out[out.index("rank  gain") :].splitlines()[1:6]
    assert [line.split()[0] for line in table] == ["1", "2", "3", "4", "5"]
    doc = json.loads((tmp_path / "s.json").read_text())
    gains = controller_slots()
    plant = tuple(n for s in PLANT_SPECS for n in s.slot_names())
    assert {"eps", "c2[phi]", "c2[theta]", "c2[psi]", "m", "J1"} <= set(gains + plant)
    _check_contract(doc, gains + plant, tmp_path / "fig")
    assert doc["duration_s"] == 0.5
    assert [name for name, _ in doc["ranking"]][:5] == [line.split()[1] for line in table]


def test_command_rejects_a_duration_off_the_grid(tmp_path):
    parser = argparse.ArgumentParser()
    Sensitivity().add_arguments(parser)
    with pytest.raises(InputError, match="--duration"):
        Sensitivity().run(parser.parse_args([str(PAPER_STUDY), "--duration", "0.0005"]))


@pytest.mark.slow
def test_cli_subprocess_json_contract(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench",
            "sensitivity",
            str(PAPER_STUDY),
            "--json",
            str(tmp_path / "s.json"),
            "--plots",
            str(tmp_path / "fig"),
            "--duration",
            "2",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "note: " in out.stdout
    doc = json.loads((tmp_path / "s.json").read_text())
    slots = controller_slots()
    # the printed count of the cost's reported gains and of its nulls per kind, against the JSON
    cost = doc["gradients"][COST]
    line = next(x for x in out.stdout.splitlines() if x.startswith("cost gradient: "))
    assert line.startswith(f"cost gradient: {sum(v is not None for v in cost.values())} of {len(cost)} gains reported")
    kinds = [v["kind"] for v in doc["verdicts"][COST].values() if v["kind"] is not None]
    words = {
        "negligible": "of negligible effect",
        "unconfirmed": "unconfirmed",
        "flight": "not confirmed under flight",
        "overflow": "overflowed",
    }
    for kind in set(kinds):
        assert f"{kinds.count(kind)} {words[kind]}" in line, (kind, line)
    assert "m" not in doc["gradients"][COST]  # plant parameters only with --plant
    _check_contract(doc, slots, tmp_path / "fig")


def test_time_series_panels_say_what_they_leave_out_above_the_legend(tmp_path, monkeypatch):
    """Each panel names the gains it leaves out (zero there, or not trustworthy) in its title, where no legend
    covers it; a panel with nothing to draw says so and has no legend."""
    import workbench.reports.sensitivity_plots as sp
    from workbench.sensitivity.trajectory import TrajectorySensitivities

    t = np.linspace(0.0, 1.0, 11)
    nominal = np.ones((4, t.size))
    derivative = np.zeros((3, 4, t.size))
    derivative[0, 0] = np.sin(t)  # gain a moves z only
    derivative[1, :] = np.nan  # gain b: not trustworthy anywhere
    derivative[2, 0] = 0.5 * t  # gain c moves z only
    ts = TrajectorySensitivities(
        t=t, slots=("a", "b", "c"), values=np.ones(3), nominal=nominal, derivative=derivative, forward_build_s=0.0, forward_run_s=0.0
    )
    figures = []
    monkeypatch.setattr(sp, "save_figure", lambda fig, path: figures.append(fig) or path)
    sp.plot_time_series(ts, tmp_path / "ts.png")
    z, phi = figures[0].axes[0], figures[0].axes[1]
    assert z.get_title(loc="left") == "1 not trustworthy, not drawn" and z.get_legend() is not None
    labels = [text.get_text() for text in z.get_legend().get_texts()]
    assert len(labels) == 2 and labels[0].startswith("a = 1") and labels[1].startswith("c = 1")
    assert phi.get_title(loc="left") == "2 gain(s) ≡ 0 here, 1 not trustworthy, not drawn"
    assert phi.get_legend() is None and any("nothing trustworthy to plot" in x.get_text() for x in phi.texts)


class SmoothPd:
    """A PD law on the tracking errors: no sign() or |x|^b term, and it says so (``kinks = False``)."""

    kind = "test-smooth-pd"
    label = "PD"
    gain_specs = (
        ParamSpec("kp", 4.0, "1/s^2", POSITIVE, "proportional gain", "tests/test_sensitivity.py"),
        ParamSpec("kd", 2.0, "1/s", POSITIVE, "derivative gain", "tests/test_sensitivity.py"),
    )
    conditions = ()
    state_names = ()
    kinks = False

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        s = ctx.gains["kp"] * (ctx.ref - ctx.y1) + ctx.gains["kd"] * (ctx.ref_dot - ctx.y2)
        u = ca.vertcat(ctx.pp.m * ctx.pp.g + s[0], s[1:])
        return ControlLaw(u, ca.SX(0, 1), {ESTIMATE: ca.SX.zeros(4), SLIDING: s})


# tilted start: no tracking error stays exactly 0 (the RMSE's derivative at 0 is not finite)
SMOOTH_PD_STUDY = """name = "smooth-pd"
[simulation]
duration = 0.2
dt = 0.001
[initial]
phi = 0.1
theta = -0.1
psi = 0.05
[reference]
z = "1"
[controller]
kind = "test-smooth-pd"
"""


def test_the_kink_note_only_where_the_controller_has_kinks(tmp_path, capsys):
    """A smooth plug-in gets no note about sign() and |x|^b kinks, printed or in the JSON; with no primitive the
    linearised copy is the exact loop, so every cost entry reports the exact derivative.  The built-ins declare
    their kinks; a plug-in that declares nothing (the example stsmc) keeps the note."""
    register_controller(SmoothPd)
    try:
        path = tmp_path / "pd.toml"
        path.write_text(SMOOTH_PD_STUDY)
        assert main(["sensitivity", str(path), "--json", str(tmp_path / "pd.json")]) == 0
    finally:
        unregister_controller(SmoothPd.kind)
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "pd.json").read_text())
    assert "note:" not in out and "finite_differences" not in doc["notes"] and doc["controller"] == SmoothPd.kind
    assert {v["source"] for v in doc["verdicts"][COST].values()} == {EXACT}
    assert has_kinks(NtsmDsc()) and has_kinks(Ftdsc()) and not has_kinks(SmoothPd())
    assert shared_gains(NtsmDsc()) == ("zeta", "rho") and shared_gains(Ftdsc()) == shared_gains(SmoothPd()) == ()
    if "stsmc" in available():  # the example plug-in, installed in the dev venv
        assert has_kinks(available()["stsmc"]())
