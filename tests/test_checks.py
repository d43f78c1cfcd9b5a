"""`workbench check`: every check can fail, the records' JSON contract, the command (in-process and subprocess)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT

from workbench.control.primitives import nts_slope, nts_term, sig
from workbench.paper.checks import (
    bounds,
    control_law,
    discretisation,
    lemma5,
    notes,
    observer,
    selfchecks,
    settling,
    settling_run,
    sliding,
    theorem1,
    theorem1_bound,
)
from workbench.paper.checks import filter as filt
from workbench.paper.checks.record import KINDS, METHODS, RECORD_KEYS, SUMMARY, VERDICTS, Check
from workbench.paper.checks.registry import REGISTRY, run, select
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.result import CheckReport


@pytest.fixture(scope="module")
def resources() -> Resources:
    return Resources(study_path=PAPER_STUDY)


@pytest.fixture(scope="module")
def baseline(resources: Resources) -> dict[str, Check]:
    result = run(resources)
    assert not result.errors, result.errors
    return {c.id: c for c in result.checks}


# ---------------------------------------------------------------------------------------------------------------
# Deliberately wrong inputs: one per check, each must change the verdict.


def _f2_without_4(e, edot, zeta, rho):
    """(17) with the factor 4 dropped."""
    e, edot = np.asarray(e, float), np.asarray(edot, float)
    a = np.arctan(e)
    pos = zeta * edot * (1 + e * (a + rho)) / np.sqrt(np.where(e > 0, rho + a, 1.0))
    neg = zeta * edot * (1 + e * (a - rho)) / np.sqrt(np.where(e < 0, rho - a, 1.0))
    return np.where(e < 0, neg, np.where(e > 0, pos, 0.0))


def _f2_sign_swapped(e, edot, zeta, rho):
    return -sliding.f2_printed(e, edot, zeta, rho)


def _eso_plus_z2dot(z1, z2, w, ra, rb, b, la, lb):
    """(21) with + Ż2 instead of − Ż2."""
    return z2 - ra * sig(z1, b) - la * z1, -rb * ca.sign(z1) - lb * z1 + w


def _eso_wrong_l2(z1, z2, w, ra, rb, b, la, lb):
    d1, d2 = observer.eso_error_rhs(z1, z2, w, ra, rb, b, la, lb)
    return d1, d2 + 2 * lb * z1


def _damped(z1, z2, w, ra, rb, b, la, lb):
    """A strictly dissipative error system: with it V1 = ½‖Z̃‖² decreases outside a ball."""
    return -ra * sig(z1, b) - la * z1, -la * z2 - w


def _fast(z1, z2, w, ra, rb, b, la, lb):
    return -5 * z1, -5 * z2


def _q_plus(l1, l2):
    return theorem1.q_printed(l1, l2) * np.array([[1.0, -1.0], [1.0, 1.0]])  # [[L1, +1], [L2, 0]]


def _q_minus_l2(l1, l2):
    return theorem1.q_printed(l1, l2) * np.array([[1.0, 1.0], [-1.0, 1.0]])  # [[L1, −1], [−L2, 0]]


def _q_diag(l1, l2):
    l1, l2 = np.broadcast_arrays(np.asarray(l1, float), np.asarray(l2, float))
    z = np.zeros_like(l1)
    return np.stack([np.stack([l1, z], -1), np.stack([z, l2], -1)], -2)


def _line3_wrong_sign(c):
    return theorem1.line3(c) - 2 * c["r2"] * np.abs(c["Z2"])


def _law_wrong_adaptive_sign(q):
    return selfchecks.law_printed({**q, "ahat": -q["ahat"]})


MUTATIONS: dict[str, tuple[Callable[..., Check], dict[str, Any]]] = {
    "sliding.f2_closed_form": (sliding.check_f2_closed_form, {"closed_form": _f2_without_4}),
    "sliding.f2prime_closed_form": (sliding.check_f2prime_closed_form, {"closed_form": _f2_sign_swapped}),
    "sliding.g_at_zero": (sliding.check_g_jump, {"term": lambda e, z, r: 2 * z * e**3}),
    "sliding.nonsingular": (sliding.check_nonsingular, {"rho": (0.0,)}),
    "lemma4.fixed_time": (lemma5.check_lemma4_fixed_time, {"bound": lambda z: 0.9 * np.sqrt(np.pi / 2) / z}),
    "lemma5.derivative": (lemma5.check_derivative, {"printed": (nts_term, lemma5.line1_reading)}),
    "lemma5.inequality": (lemma5.check_inequality, {"line1": lemma5.line1_reading}),
    "lemma5.lemma1_step": (lemma5.check_lemma1_step, {"t4": lambda q, m, v: q / m * v**q}),
    "observer.error_dynamics_21": (observer.check_error_dynamics, {"claimed": _eso_plus_z2dot}),
    "observer.error_dynamics_57": (observer.check_error_dynamics_attitude, {"claimed": _eso_plus_z2dot}),
    "theorem1.24_line2": (theorem1.check_line2, {"error_rhs": _eso_wrong_l2}),
    "theorem1.24_line3": (theorem1.check_line3, {"bound": _line3_wrong_sign}),
    "theorem1.24_line4": (theorem1.check_line4, {"q": _q_plus}),
    "theorem1.25": (theorem1.check_charpoly, {"q": _q_minus_l2}),
    "theorem1.26": (theorem1.check_eigen_positive, {"q": _q_minus_l2}),
    "theorem1.27": (theorem1.check_rayleigh, {"q": _q_diag}),
    "theorem1.gain_condition": (theorem1_bound.check_gain_condition, {"q": _q_diag}),
    "theorem1.28": (theorem1_bound.check_28, {"half": 0.4}),
    "theorem1.vdot_sign": (theorem1_bound.check_vdot_sign, {"error_rhs": _damped}),
    "theorem1.29": (theorem1_bound.check_29, {"m1": lambda r2, mu, th: np.sqrt(2) * (r2 + mu) / th}),
    "theorem1.residual_set": (theorem1_bound.check_residual_set, {"radius_factor": lambda th: 1 / th}),
    "theorem1.30": (theorem1_bound.check_30, {"p": 1 / 3}),
    "filter.exponent_domain": (filt.check_exponent_domain, {"p_range": (0.5, 1.0)}),
    "filter.exact_convergence": (filt.check_exact_convergence, {"cases": ((0.5, 2.1, 2.2),)}),
    "theorem2.34": (bounds.check_34, {"reading": bounds.beta_printed}),
    "control_law.40": (control_law.check_closed_loop, {"sign_ztilde": 1.0}),
    "control_law.64": (control_law.check_closed_loop_attitude, {"exponent": ("b1", "b3")}),
    "theorem2.41_line3": (bounds.check_41_line3, {"bound_sign": -1.0}),
    "theorem2.41_line4": (bounds.check_41_line4, {"reading": sliding.g_printed}),
    "theorem2.42": (bounds.check_42, {"ahat_low": -3.0}),
    "theorem2.43": (bounds.check_43, {"bound": lambda c1: 0.9 * bounds.varsigma(c1)}),
    "theorem2.44": (bounds.check_44, {"exponent": lambda c1: c1 + 2}),
    "theorem2.45": (bounds.check_45, {"constant": lambda c1: 0 * c1}),
    "theorem2.46": (
        bounds.check_46,
        {"m3": lambda l1, eps, n1, m1, c1: 2 ** ((c1 + 1) / 2) * np.minimum(np.minimum(l1, eps), n1 * m1 ** ((1 - c1) / 2))},
    ),
    "remark2.48": (bounds.check_48, {"reading": (nts_term, bounds.beta_printed)}),
    "remark2.49": (bounds.check_49, {"factor": lambda c1: 2 ** ((c1 + 3) / 2)}),
    "settling.lemma1": (settling.check_lemma1, {"bound": lambda nu, p, v0: v0 ** (1 - p) / (nu * (2 - p))}),
    "settling.lemma2": (settling.check_lemma2, {"bound": lambda a, b, p, v0: theorem1_bound.lemma2_time(a, b, p, v0) / 2}),
    "settling.lemma3": (settling.check_lemma3, {"bound": lambda nu, p, th, v0: v0 ** (1 - p) / (nu * (1 - p))}),
    "settling.t4": (settling.check_t4, {"bound": lambda d0, z, r: abs(np.arctan(d0)) / (2 * z * np.sqrt(r)) / 1e3}),
    "settling.eso_theorem1": (settling_run.check_eso_simulated, {"error_rhs": _fast}),
    "settling.eso_bound": (settling_run.check_eso_bound, {"bound": lambda m1, m2, v0: -1.0}),
    "settling.fig6": (settling_run.check_fig6, {"claim_s": 1.0}),
    "settling.theorem2": (settling_run.check_theorem2_bound, {"m3": lambda *a: 1e-6}),
    "settling.remark2": (settling.check_remark2, {"factor": lambda c: 1e6}),
    "notes.sqrt_reading": (notes.check_sqrt_reading, {"reading": sliding.g_printed}),
    "notes.beta_reading": (notes.check_beta_reading, {"reading": bounds.beta_printed}),
    "notes.p2": (notes.check_p2, {"p2": 0.3}),
    "notes.eso_states": (notes.check_eso_states, {"lumped": lambda d, dj, y, j: d / j}),
    "notes.strictness": (notes.check_strictness, {"condition": lambda l1, l2: l1**2 >= 2 * l2}),
    "notes.varsigma": (notes.check_varsigma, {"zeta": 1.0}),
    "notes.m1_min": (notes.check_m1_min, {"m1": lambda r2, mu, th: 1 + th}),
    "notes.lemma_vdot": (notes.check_lemma_vdot, {"lhs": lambda v: -1e9 * v}),
    "self.nts_slope": (sliding.check_slope_self, {"slope": lambda e, z, r: 2 * nts_slope(e, z, r)}),
    "self.control_law": (selfchecks.check_control_law, {"law": _law_wrong_adaptive_sign}),
    "self.eso_in_loop": (selfchecks.check_eso_in_loop, {"exponent": ("c1", "c2")}),
    "self.controller_states": (selfchecks.check_states_in_loop, {"p2": lambda p: 2 * p - 0.5}),
    "self.gain_rules": (selfchecks.check_gain_rules, {"cases": (("p1 < 1/2 wrongly expected", {"p1": 0.4}, True),)}),
    "self.rk4_order": (discretisation.check_rk4_order, {"expected": 2.0}),
    "self.discretisation": (discretisation.check_discretisation, {"dt": 0.002}),
}


def test_every_registered_check_has_a_mutation():
    assert set(MUTATIONS) == {cid for cid, _ in REGISTRY}


@pytest.mark.parametrize("cid", list(MUTATIONS))
def test_each_check_can_change_its_verdict(cid, resources, baseline):
    fn, wrong = MUTATIONS[cid]
    mutated = fn(resources, **wrong)
    assert mutated.id == cid
    assert mutated.verdict != baseline[cid].verdict, (cid, baseline[cid].verdict, mutated.summary)


def test_key_findings_on_the_paper(baseline):
    """What the run must keep finding (a regression here changes a reported finding)."""
    expect = {
        "theorem1.27": "fails",
        "theorem1.vdot_sign": "fails",
        "theorem1.gain_condition": "fails",
        "theorem1.26": "holds",
        "sliding.g_at_zero": "conditional",
        "notes.sqrt_reading": "holds",
        "notes.beta_reading": "holds",
        "filter.exponent_domain": "conditional",
        "control_law.40": "conditional",
        "theorem2.43": "holds",
        "observer.error_dynamics_21": "holds",
    }
    assert {k: baseline[k].verdict for k in expect} == expect
    cx = baseline["theorem1.vdot_sign"].evidence["counterexample"]
    z1, z2, w = float(cx["Z1"]), float(cx["Z2"]), float(cx["Z2dot"])
    by_hand = z1 * (z2 - 2.0 * abs(z1) ** 0.9 * np.sign(z1) - 1.0 * z1) + z2 * (-0.02 * np.sign(z1) - 0.2 * z1 - w)
    assert by_hand == float(cx["V1dot"]) and by_hand > 0  # verifiable by hand from the printed floats
    assert all(c.verdict == "holds" for c in baseline.values() if c.kind == "self")


# ---------------------------------------------------------------------------------------------------------------
# The JSON contract.


def validate_record(rec: dict[str, Any]) -> None:
    assert set(rec) == set(RECORD_KEYS), set(rec) ^ set(RECORD_KEYS)
    assert isinstance(rec["id"], str) and rec["id"]
    assert isinstance(rec["equations"], list) and rec["equations"]
    assert all(isinstance(e, str) and e.isdigit() for e in rec["equations"])
    assert isinstance(rec["claim"], str) and rec["claim"]
    assert rec["method"] in METHODS
    assert rec["verdict"] in VERDICTS
    assert rec["kind"] in KINDS
    assert (rec["condition"] is None) == (rec["verdict"] != "conditional")
    assert rec["condition"] is None or (isinstance(rec["condition"], str) and rec["condition"])
    assert isinstance(rec["evidence"], dict) and isinstance(rec["evidence"][SUMMARY], str)
    if "samples" in rec["evidence"]:
        assert isinstance(rec["evidence"]["samples"], int)
    cx = rec["evidence"].get("counterexample")
    if isinstance(cx, dict) and cx and all(isinstance(v, str) for v in cx.values()):
        for v in cx.values():  # counterexample points are exact reprs of floats
            assert float(v) == float(repr(float(v)))


def validate_document(doc: dict[str, Any]) -> None:
    assert isinstance(doc["checks"], list) and doc["checks"]
    for rec in doc["checks"]:
        validate_record(rec)
    assert len({r["id"] for r in doc["checks"]}) == len(doc["checks"])
    s = doc["summary"]
    assert s["total"] == len(doc["checks"])
    assert sum(s["by_verdict"].values()) == s["total"] and set(s["by_verdict"]) == set(VERDICTS)
    assert sum(s["by_kind"].values()) == s["total"] and set(s["by_kind"]) == set(KINDS)
    for k in KINDS:
        assert sum(s["by_kind_and_verdict"][k].values()) == s["by_kind"][k]


def test_json_validator_rejects_a_broken_record(baseline):
    good = baseline["theorem1.27"].to_json()
    validate_record(good)
    for broken in (
        {**good, "verdict": "maybe"},
        {**good, "equations": [27]},
        {**good, "kind": "other"},
        {k: v for k, v in good.items() if k != "claim"},
        {**good, "condition": "x"},
    ):
        with pytest.raises(AssertionError):
            validate_record(broken)


def test_record_refuses_bad_values():
    ok = dict(id="x", equations=("1",), claim="c", method="symbolic", verdict="holds", kind="paper", evidence={SUMMARY: "s"})
    Check(**ok)
    for bad in (
        {"verdict": "maybe"},
        {"kind": "mine"},
        {"method": "guess"},
        {"equations": (1,)},
        {"verdict": "conditional"},
        {"evidence": {}},
    ):
        with pytest.raises(ValueError):
            Check(**{**ok, **bad})


# ---------------------------------------------------------------------------------------------------------------
# The command.


def _command_args(*argv: str) -> tuple[Any, argparse.Namespace]:
    from workbench.cli.check import Check as Command

    parser = argparse.ArgumentParser(prog="workbench check")
    cmd = Command()
    cmd.add_arguments(parser)
    assert cmd.name == "check" and cmd.help
    return cmd, parser.parse_args(list(argv))


@pytest.mark.slow
def test_command_in_process_writes_json_and_report(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    cmd, args = _command_args("--json", str(tmp_path / "c.json"), "--report", str(tmp_path / "rep"))
    assert cmd.run(args) == 0
    out = capsys.readouterr().out
    assert "theorem1.27" in out and "fails" in out and "self" in out
    doc = json.loads((tmp_path / "c.json").read_text())
    validate_document(doc)
    assert doc["summary"]["self_checks_pass"] is True
    assert {r["id"] for r in doc["checks"]} == {cid for cid, _ in REGISTRY}
    md, page = (tmp_path / "rep" / "index.md").read_text(), (tmp_path / "rep" / "index.html").read_text()
    assert "Z̃ᵀQZ̃" in md and "Readings of the paper" in md and "docs/paper-readings.md" in md
    assert page.startswith("<!DOCTYPE html>") and "<script" not in page and "http" not in page.split("</head>")[0]


def _fake_result(verdict: str) -> CheckReport:
    def mk(cid: str, kind: str, v: str) -> Check:
        return Check(cid, ("1",), "c", "symbolic", v, kind, {SUMMARY: "s"}, "cond" if v == "conditional" else None)

    return CheckReport((mk("p.one", "paper", "fails"), mk("self.one", "self", verdict)), ())


@pytest.mark.parametrize("verdict, normal, strict", [("holds", 0, 0), ("inconclusive", 0, 1), ("fails", 1, 1)])
def test_exit_status_follows_self_checks_only(verdict, normal, strict, tmp_path, monkeypatch):
    import workbench.cli.check as module

    monkeypatch.setattr(module, "run_checks", lambda study, only: _fake_result(verdict))
    for extra, code in (((), normal), (("--strict",), strict)):
        cmd, args = _command_args("--no-report", *extra)
        assert cmd.run(args) == code, (verdict, extra)


def test_only_selects_and_unknown_pattern_is_an_input_error():
    from workbench.errors import InputError

    assert [i for i, _ in select(["theorem1.2*"])] == [
        "theorem1.24_line2",
        "theorem1.24_line3",
        "theorem1.24_line4",
        "theorem1.25",
        "theorem1.26",
        "theorem1.27",
        "theorem1.28",
        "theorem1.29",
    ]
    cmd, args = _command_args("--only", "nothing.*", "--no-report")
    with pytest.raises(InputError):
        cmd.run(args)


@pytest.mark.slow
def test_cli_subprocess(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "workbench", "check", "--json", str(tmp_path / "c.json"), "--report", str(tmp_path / "rep")],
        check=False,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    validate_document(json.loads((tmp_path / "c.json").read_text()))
    assert (tmp_path / "rep" / "index.md").is_file() and (tmp_path / "rep" / "index.html").is_file()
    bad = subprocess.run(
        [sys.executable, "-m", "workbench", "check", "--only", "zzz", "--no-report"],
        check=False,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert bad.returncode == 2 and "no check id matches" in bad.stderr


def test_report_paths_are_under_the_given_directory(tmp_path, baseline):
    from workbench.paper.checks.report import write_report

    result = CheckReport(tuple(baseline.values()), ())
    md, page = write_report(tmp_path / "r", result)
    assert md.parent == page.parent == tmp_path / "r"
    assert Path(md).read_text().count("### ") == len(baseline)


def _floats(obj: Any) -> list[float]:
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _floats(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _floats(v)]
    return [obj] if isinstance(obj, float) else []


@pytest.mark.slow
def test_run_report_for_reproduce(tmp_path, baseline):
    """The entry point `workbench reproduce` looks for: every check, the report files, a one-line summary; the
    committed checks.json names no machine and keeps RESULTS_DIGITS significant digits, verdicts unchanged."""
    from workbench.paper.checks import run_report
    from workbench.paper.digits import RESULTS_DIGITS
    from workbench.paper.report import checks_summary

    rep = run_report(tmp_path / "checks", PAPER_STUDY)
    assert all(p.is_file() for p in rep.paths)
    doc = json.loads((tmp_path / "checks" / "checks.json").read_text())
    validate_document(doc)
    assert "machine" not in doc["provenance"] and doc["provenance"]["study_sha256"] == rep.result.study_sha256 != ""
    assert {r["id"]: r["verdict"] for r in doc["checks"]} == {c.id: c.verdict for c in baseline.values()}
    numbers = _floats([r["evidence"] for r in doc["checks"]])
    assert numbers and all(x == float(f"{x:.{RESULTS_DIGITS}g}") for x in numbers)
    written = {r["id"]: r["evidence"] for r in doc["checks"]}
    tiny = [
        (c.id, k) for c in baseline.values() for k, v in c.to_json()["evidence"].items() if isinstance(v, float) and 0 < abs(v) < 1e-12
    ]  # round-off: its digits differ between machines
    assert tiny and all(written[i][k] == 0.0 for i, k in tiny)
    line = checks_summary(rep)
    assert line.startswith(f"{len(REGISTRY)} checks") and "self-checks" in line


def test_check_report_is_the_documented_json_and_counts_failures():
    from workbench.paper.checks import run_checks
    from workbench.paper.checks.result import PAPER, SCHEMA

    report = run_checks(PAPER_STUDY, ["theorem1.2*", "self.nts_slope"])
    doc = report.to_json({"study_sha256": report.study_sha256})
    assert list(doc) == ["schema", "paper", "checks", "summary", "provenance"]
    assert (doc["schema"], doc["paper"]) == (SCHEMA, PAPER) and doc["summary"] == report.summary()
    validate_document(doc)
    wanted = [i for i, _ in select(["theorem1.2*", "self.nts_slope"])]
    assert [r["id"] for r in doc["checks"]] == [c.id for c in report.checks] == wanted
    assert report.failures() == [] and report.self_checks_pass(strict=True)
    broken = CheckReport(report.checks, (("self.x", "ValueError: boom"),))
    assert broken.failures() == ["self.x"] and not broken.self_checks_pass(strict=False)
    assert broken.summary()["errors"] == [{"id": "self.x", "message": "ValueError: boom"}]
