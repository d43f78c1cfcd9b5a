"""The requirement metrics against hand-computed values on synthetic trajectories."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT
from scipy.optimize import brentq

from workbench.analysis.requirement_graphs import graph_requirement, is_graph, is_symbolic, symbolic_requirement
from workbench.analysis.requirements import (
    NAMES,
    ROTOR_COMMANDS,
    ROTORS,
    RequirementSettings,
    requirements,
    signals_needed,
    unit,
)

# A second-order step response y = A (1 - exp(-zeta wn t) sin(wd t + acos zeta) / sqrt(1 - zeta^2)).
ZETA, WN, STEP = 0.3, 2.0, 2.0
WD = WN * math.sqrt(1 - ZETA**2)
DT, T_END = 1e-4, 20.0


def _error(t: np.ndarray | float) -> np.ndarray | float:
    """``y - r`` of the step response (m)."""
    return -STEP * np.exp(-ZETA * WN * t) * np.sin(WD * t + math.acos(ZETA)) / math.sqrt(1 - ZETA**2)


@pytest.fixture(scope="module")
def step() -> tuple[np.ndarray, dict]:
    t = np.arange(0.0, T_END + DT / 2, DT)
    e = _error(t)
    return t, {"err_z": e, "ref_z": np.full_like(t, STEP)}


def test_overshoot_is_the_closed_form(step) -> None:
    t, s = step
    got = requirements(t, s, 0.0)["overshoot.z"].value
    assert got == pytest.approx(math.exp(-ZETA * math.pi / math.sqrt(1 - ZETA**2)), rel=1e-6)


def test_settling_time_is_the_last_crossing_of_the_band(step) -> None:
    """|e| has its extrema at k pi / wd with |e| = A exp(-zeta wn k pi / wd): the last one above 2 %
    of A brackets the last crossing, found by root finding on the continuous response."""
    t, s = step
    k = max(k for k in range(100) if math.exp(-ZETA * WN * k * math.pi / WD) > 0.02)
    a, b = k * math.pi / WD, (k + 1) * math.pi / WD
    expected = brentq(lambda x: abs(_error(x)) - 0.02 * STEP, a, b, xtol=1e-12)
    assert requirements(t, s, 0.0)["settling_time.z"].value == pytest.approx(expected, abs=1e-6)
    wider = requirements(t, s, 0.0, RequirementSettings(band=0.05))["settling_time.z"].value
    assert wider < expected


def test_rise_time_is_ten_to_ninety_percent(step) -> None:
    t, s = step
    t_peak = math.pi / WD
    y = lambda x, level: 1 + _error(x) / STEP - level  # noqa: E731
    expected = brentq(y, 0, t_peak, args=(0.9,), xtol=1e-12) - brentq(y, 0, t_peak, args=(0.1,), xtol=1e-12)
    assert requirements(t, s, 0.0)["rise_time.z"].value == pytest.approx(expected, abs=1e-6)


def test_steady_state_and_peak_after(step) -> None:
    t, s = step
    r = requirements(t, s, 0.0, RequirementSettings(after=5.0, tail=0.25))
    late = t >= 5.0
    assert r["peak_error_after.z"].value == pytest.approx(np.max(np.abs(_error(t[late]))), rel=1e-12)
    # the envelope bounds the peak after 5 s
    assert r["peak_error_after.z"].value <= STEP * math.exp(-ZETA * WN * 5.0) / math.sqrt(1 - ZETA**2)
    assert r["steady_state_error.z"].value == pytest.approx(np.mean(np.abs(_error(t[t >= 15.0]))), rel=1e-12)


def test_moving_reference_has_no_step_measures() -> None:
    t = np.linspace(0, 10, 1001)
    ref = 0.1 * np.sin(0.5 * t)
    r = requirements(t, {"err_phi": 0.2 * np.exp(-t), "ref_phi": ref}, 0.0)
    assert r["overshoot.phi"].value is None and "not a set-point" in r["overshoot.phi"].reason
    assert r["rise_time.phi"].value is None
    # settling on the error: |e| = 0.2 exp(-t) <= 0.02 * 0.2 from t = ln 50 on
    assert r["settling_time.phi"].value == pytest.approx(math.log(50), abs=1e-3)


def test_angles_are_in_degrees() -> None:
    t = np.linspace(0, 1, 101)
    r = requirements(t, {"err_theta": np.full_like(t, 0.01)}, 0.0)
    assert r["steady_state_error.theta"].value == pytest.approx(0.01 * 180 / math.pi)
    assert unit("steady_state_error.theta") == "deg" and unit("peak.uF") == "N" and unit("tv.u2") == "N·m/s"


def test_input_peak_rms_total_variation() -> None:
    """u = hover + A sin(2 pi f t) over whole periods: peak hover + A, RMS about hover A / sqrt 2,
    total variation 4 A per period."""
    hover, amp, freq = 10.791, 3.0, 2.0
    t = np.linspace(0, 5.0, 500_001)
    u = hover + amp * np.sin(2 * math.pi * freq * t)
    r = requirements(t, {"uF": u, "u1": -u}, hover)
    assert r["peak.uF"].value == pytest.approx(hover + amp, rel=1e-9)
    assert r["min.uF"].value == pytest.approx(hover - amp, rel=1e-9)
    assert r["rms.uF"].value == pytest.approx(amp / math.sqrt(2), rel=1e-5)
    assert r["tv.uF"].value == pytest.approx(4 * amp * freq, rel=1e-6)
    assert r["rms.u1"].value == pytest.approx(math.sqrt(hover**2 + amp**2 / 2), rel=1e-5)  # torques about 0


def test_saturation_fractions() -> None:
    """A commanded ramp 0 -> 10 N over 10 s clipped to [2, 7] N: saturated on 2 + 3 = 5 s of 10."""
    t = np.linspace(0, 10, 100_001)
    cmd = t.copy()
    applied = np.clip(cmd, 2.0, 7.0)
    rotors = {f"rotor{i}": applied for i in range(1, 5)} | {f"rotor_cmd{i}": cmd for i in range(1, 5)}
    r = requirements(t, {"uF": applied, "uF_cmd": cmd, **rotors}, 0.0)
    assert r["saturation.uF"].value == pytest.approx(0.5, abs=1e-4)
    assert r["saturation.rotor"].value == pytest.approx(0.5, abs=1e-4)
    assert r["peak.rotor"].value == 7.0 and r["min.rotor"].value == 2.0
    limits = requirements(t, {**rotors}, 0.0, RequirementSettings(rotor_limits=(1.0, 9.0)))
    assert limits["saturation.rotor"].value == pytest.approx(0.2, abs=1e-4)
    wide = requirements(t, {"uF": cmd, "uF_cmd": cmd}, 0.0)
    assert wide["saturation.uF"].value == 0.0
    assert "saturation.uF" not in requirements(t, {"uF": cmd}, 0.0)  # no actuator signals: absent


def test_peak_tilt() -> None:
    t = np.linspace(0, 1, 11)
    phi, theta = 0.3 * t, 0.4 * t
    got = requirements(t, {"phi": phi, "theta": theta}, 0.0)["peak_tilt"].value
    assert got == pytest.approx(math.degrees(math.acos(math.cos(0.3) * math.cos(0.4))), rel=1e-12)


def test_eso_error_rms() -> None:
    t = np.linspace(0, 1, 4)
    r = requirements(t, {"err_psi": np.ones(4), "obs_err_psi": np.array([1.0, -1.0, 2.0, 0.0])}, 0.0)
    assert r["eso_error_rms.psi"].value == pytest.approx(math.sqrt(6 / 4))


def test_symbolic_agrees_with_numpy() -> None:
    rng = np.random.default_rng(12)
    n = 2001
    t = np.linspace(0, 4, n)
    data = {name: rng.normal(size=n) for name in signals_needed(NAMES) if not name.startswith("rotor")}
    data["ref_z"] = np.full(n, 2.0)
    data["err_z"][0] = -2.0
    hover = 10.791
    ref = requirements(t, data, hover)
    checked = [name for name in NAMES if is_symbolic(name) and name in ref and ref[name].value is not None]
    assert {"peak.uF", "rms.uF", "tv.u3", "overshoot.z", "peak_tilt", "peak_error_after.phi"} <= set(checked)
    for name in checked:
        rows = signals_needed((name,))
        syms = {r: ca.MX.sym(r, 1, n) for r in rows}
        expr = symbolic_requirement(name, t, syms, hover, e0=float(data["err_z"][0]))
        f = ca.Function("f", list(syms.values()), [expr])
        got = float(f(*[ca.DM(data[r][None, :]) for r in rows]))
        assert got == pytest.approx(ref[name].value, rel=1e-12, abs=1e-12), name


@pytest.mark.parametrize("limits", [None, (0.5, 1.5)])
def test_graph_requirements_agree_with_numpy(limits) -> None:
    """Every requirement a batched cost computes in its graph equals the numpy definition on random
    rows, saturation included: commands inside and outside rotor limits, applied inputs that differ
    from the commanded ones at some samples."""
    rng = np.random.default_rng(5)
    n = 1001
    t = np.linspace(0, 2, n)
    data = {name: rng.normal(size=n) for name in signals_needed(NAMES)}
    for k, (r, c) in enumerate(zip(ROTORS, ROTOR_COMMANDS)):
        data[c] = rng.uniform(0.0, 2.0, size=n)
        data[r] = np.where(rng.uniform(size=n) < 0.3 + 0.1 * k, data[c] + 1e-3, data[c])
    for u in ("uF", "u1", "u2", "u3"):
        data[f"{u}_cmd"] = np.where(rng.uniform(size=n) < 0.5, data[u], data[u] + 0.1)
    settings = RequirementSettings(rotor_limits=limits)
    hover = 10.791
    ref = requirements(t, data, hover, settings)
    checked = [name for name in NAMES if is_graph(name, 2.0, settings) and name in ref]
    assert {"saturation.rotor", "saturation.uF", "saturation.u3", "peak.u1", "rms.uF", "peak_tilt"} <= set(checked)
    fractions = []
    for name in checked:
        rows = signals_needed((name,))
        syms = {r: ca.MX.sym(r, 1, n) for r in rows}
        lo, hi = ca.MX.sym("lo"), ca.MX.sym("hi")
        expr = graph_requirement(name, t, syms, hover, settings, None if limits is None else (lo, hi))
        f = ca.Function("f", [*syms.values(), lo, hi], [expr])
        got = float(f(*[ca.DM(data[r][None, :]) for r in rows], *(limits or (0.0, 0.0))))
        assert got == pytest.approx(ref[name].value, rel=1e-12, abs=1e-12), name
        if name.startswith("saturation."):
            fractions.append(got)
    assert all(0.0 < v < 1.0 for v in fractions)  # neither all nor nothing saturated: the counts are tested


@pytest.mark.slow
def test_simulate_compare_montecarlo_json_have_the_same_requirements(tmp_path):
    """One definition everywhere: simulate's requirements equal compare's and the one-run Monte Carlo's
    of the same scenario (no random input: the disturbance of the study)."""
    text = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 2.0")
    path = tmp_path / "s.toml"
    path.write_text(text + '\n[montecarlo]\nruns = 1\n[montecarlo.disturbance]\nd3 = "0.1*cos(0.2*t)"\n')

    def run(*args: str) -> dict:
        out = tmp_path / f"{args[0]}.json"
        res = subprocess.run(
            [sys.executable, "-m", "workbench", *args, str(path), "--json", str(out)],
            check=False,
            capture_output=True,
            text=True,
            timeout=900,
            cwd=ROOT,
        )
        assert res.returncode == 0, res.stderr
        return json.loads(out.read_text())

    sim, cmp, mc = run("simulate"), run("compare"), run("montecarlo")
    assert set(sim["requirements"]) == set(NAMES) - {n for n in NAMES if "saturation" in n or n.endswith(".rotor")}
    assert sim["requirements"] == cmp["requirements"]["ntsm-dsc"]
    assert sim["requirements"]["overshoot.phi"] is None and "set-point" in sim["requirement_notes"]["overshoot.phi"]
    assert set(mc["requirements"]["peak.uF"]) == {"mean", "std", "worst", "undefined"}
    assert mc["per_run"][0]["requirements"]["peak.uF"] > 0


def test_input_saturation_with_rotor_limits_counts_clipping_not_motor_lag():
    """With declared rotor limits, saturation.u is the time fraction at which clipping the rotor commands
    changes u (hand-mixed here): a lagging applied input that differs from its command is not saturation."""
    t = np.linspace(0.0, 1.0, 5)
    cmds = np.array(
        [
            [3.0, 3.0, 7.0, 3.0, 3.0],  # rotor 1 above T_max = 6 at one point
            [3.0, 3.0, 3.0, 3.0, -1.0],  # rotor 2 below T_min = 0 at another
            [3.0, 3.0, 3.0, 3.0, 3.0],
            [3.0, 3.0, 3.0, 3.0, 3.0],
        ]
    )
    s = {f"rotor_cmd{i + 1}": cmds[i] for i in range(4)}
    s.update({f"rotor{i + 1}": 0.9 * cmds[i] for i in range(4)})  # a lag: applied != commanded everywhere
    # commanded inputs by the "+" mixer: F = sum T, u1 = T2 - T4, u2 = T3 - T1, u3 = T1 - T2 + T3 - T4
    u_cmd = {"uF": cmds.sum(0), "u1": cmds[1] - cmds[3], "u2": cmds[2] - cmds[0], "u3": cmds[0] - cmds[1] + cmds[2] - cmds[3]}
    for u, v in u_cmd.items():
        s[u], s[f"{u}_cmd"] = 0.9 * v, v
    got = requirements(t, s, 0.0, RequirementSettings(rotor_limits=(0.0, 6.0)))
    # rotor 1 clipped at k=2 changes uF, u2, u3 (not u1); rotor 2 clipped at k=4 changes uF, u1, u3 (not u2)
    assert got["saturation.uF"].value == 2 / 5
    assert got["saturation.u1"].value == 1 / 5
    assert got["saturation.u2"].value == 1 / 5
    assert got["saturation.u3"].value == 2 / 5
    assert got["saturation.rotor"].value == 2 / 5
    wide = requirements(t, s, 0.0, RequirementSettings(rotor_limits=(-100.0, 100.0)))
    assert all(wide[f"saturation.{u}"].value == 0.0 for u in u_cmd)
