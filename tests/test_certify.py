"""Chance constraints and certification: the bounds against closed forms, the counts against independent recounts.

The Clopper–Pearson bound is checked against the binomial tail it inverts (scipy.stats.binom) and the
closed form of n of n; the quantile against numpy's sort; the certificate's pass counts against a
recount from ``workbench montecarlo --json`` on the same run seeds.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from scipy.stats import binom

from workbench.analysis.certificate import certify_runs, held_out_seeds
from workbench.analysis.chance import clopper_pearson_lower, passes_to_certify, required_passes, tail, value_over_draws
from workbench.analysis.montecarlo import run_seeds
from workbench.cli.main import main
from workbench.study.tuning_spec import Constraint

# A 3 s altitude step under rotor limits with a motor lag, noise and +-10 % mass: small enough for a test.
SCENARIO = """name = "{name}"
[simulation]
duration = 3.0
dt = 0.002
[initial]
phi = 0.1
[reference]
z = "1"
[controller]
kind = "ntsm-dsc"
{conditions}
[tuning]
trials = {trials}
batch = 4
seed = 3
refine_iterations = 2
holdout = 4
[tuning.gains]
eps = {{ low = 0.1, high = 2.0, log = true }}
l1 = {{ low = 0.5, high = 2.0 }}
[tuning.robust]
draws = 8
[tuning.constraints]
{constraints}
"""
CONDITIONS = """[{prefix}actuators]
T_min = 0.0
T_max = 6.0
tau = 0.02
[{prefix}sensors]
std = {{ z = 0.01, phi = 0.002 }}
[{prefix}uncertainty]
m = {{ uniform = 10 }}
"""


def study_text(name: str, constraints: str, trials: int = 0, top_level: bool = False) -> str:
    """The study with its flight conditions as [tuning.*] sections, or (``top_level``) as the study's own."""
    conditions = CONDITIONS.format(prefix="" if top_level else "tuning.")
    if top_level:  # a study's own sections come before [tuning]
        return SCENARIO.format(name=name, conditions=conditions, trials=trials, constraints=constraints)
    return SCENARIO.format(name=name, conditions="", trials=trials, constraints=constraints) + conditions


@pytest.mark.parametrize("n", [1, 20, 200, 500])
def test_clopper_pearson_all_pass_is_the_closed_form(n):
    """n of n: the bound p solves p^n = 1 - C."""
    assert clopper_pearson_lower(n, n, 0.95) == pytest.approx(0.05 ** (1 / n), rel=1e-12)


@pytest.mark.parametrize(("k", "n", "c"), [(195, 200, 0.95), (484, 500, 0.95), (10, 40, 0.9), (1, 3, 0.99)])
def test_clopper_pearson_inverts_the_binomial_tail(k, n, c):
    """P(X >= k | p = lower) = 1 - C: the exact one-sided bound, checked by the binomial tail itself."""
    lower = clopper_pearson_lower(k, n, c)
    assert binom.sf(k - 1, n, lower) == pytest.approx(1 - c, rel=1e-9)
    assert round(clopper_pearson_lower(195, 200, 0.95), 5) == 0.94816  # a known value (e.g. R's binom.test)


def test_passes_to_certify_is_the_first_count_that_reaches():
    for n, p in ((200, 0.95), (500, 0.95), (100, 0.9)):
        brute = next(k for k in range(n + 1) if clopper_pearson_lower(k, n, 0.95) >= p)
        assert passes_to_certify(p, n, 0.95) == brute
    assert passes_to_certify(0.95, 58, 0.95) is None and passes_to_certify(0.95, 59, 0.95) == 59  # ln 0.05 / ln 0.95 = 58.4


def test_value_over_draws_is_the_empirical_quantile():
    rng = np.random.default_rng(1)
    values = rng.normal(size=40).tolist()
    for p in (None, 0.5, 0.9, 0.95, 1.0):
        k = required_passes(p, 40)
        assert value_over_draws(Constraint("peak.uF", max=0.0, probability=p), values) == np.sort(values)[k - 1]
        assert value_over_draws(Constraint("min.uF", min=0.0, probability=p), values) == np.sort(values)[::-1][k - 1]
    c = Constraint("peak.uF", max=0.5, probability=0.9)
    worst = tail(c, values)
    assert len(worst) == 40 - 36 and np.mean(np.asarray(values)[worst]) >= value_over_draws(c, values)  # CVaR >= quantile
    assert value_over_draws(c, [*values[:39], None]) == np.sort(values[:39])[35]  # an undefined draw counts as the worst


def test_held_out_seeds_avoid_the_tuning_draws():
    tuning = run_seeds(3, 8)
    seeds = held_out_seeds(3, 200, exclude=tuning)
    assert len(set(seeds.tolist())) == 200 and not set(seeds.tolist()) & set(tuning.tolist())
    assert held_out_seeds(3, 200, exclude=tuning).tolist() == seeds.tolist()  # reproducible


def test_certificate_counts_failed_runs_as_failing():
    c = Constraint("peak.uF", max=25.0)
    runs = [{"requirements": {"peak.uF": 20.0}}] * 196 + [{"requirements": {"peak.uF": 26.0}}] * 3 + [{"requirements": None}]
    row = certify_runs(runs, [c]).requirements[0]
    assert (row.passes, row.undefined, row.worst, row.margin) == (196, 1, 26.0, -1.0)
    assert row.certified == (clopper_pearson_lower(196, 200, 0.95) >= 0.95)


def test_the_certificate_shows_the_undeclared_transient_beside_the_verdict():
    """What the verdict does not cover is shown, not certified: each undeclared transient requirement's worst
    over the draws that ran, with the draws it is undefined in; a settling time that never settled from a
    step is shown too; a declared one is only in the table."""
    c = Constraint("overshoot.z", max=2.0)
    runs = [
        {"requirements": {"overshoot.z": 0.5, "settling_time.z": 3.0, "peak_tilt": 4.0, "overshoot.phi": None, "settling_time.phi": None}},
        {"requirements": {"overshoot.z": 0.7, "settling_time.z": None, "peak_tilt": 9.5, "overshoot.phi": None, "settling_time.phi": None}},
        {"requirements": None},
    ]
    cert = certify_runs(runs, [c])
    assert [(u.name, u.worst, u.undefined) for u in cert.undeclared] == [("settling_time.z", 3.0, 1), ("peak_tilt", 9.5, 0)]
    assert cert.record()["undeclared"] == {"settling_time.z": {"worst": 3.0, "undefined": 1}, "peak_tilt": {"worst": 9.5, "undefined": 0}}
    assert cert.scope().startswith(
        "not declared, so not certified: worst settling_time.z 3 s (did not settle in 1 of 2 draws), peak_tilt 9.5 deg;"
    )
    never = [{"requirements": {"overshoot.z": 0.5, "settling_time.z": None}}] * 3
    assert (
        certify_runs(never, [])
        .scope()
        .startswith("not declared, so not certified: worst overshoot.z 50 %, settling_time.z did not settle in 3 of 3")
    )
    declared = [Constraint(n, max=1e9) for n in ("settling_time.z", "peak_tilt", "overshoot.z")]
    assert certify_runs(runs[:1], declared).scope() == ""


def test_certify_recount_from_montecarlo(tmp_path, capsys):
    """The certificate's pass counts equal a recount from ``montecarlo --json`` per-run values on the same seeds,
    the montecarlo run on a study that declares the same conditions as its own sections."""
    constraints = '"peak.uF" = { max = 30.0, probability = 0.9 }\n"tv.uF" = { max = 60.0 }\n"saturation.rotor" = { max = 0.01 }\n'
    tuned = tmp_path / "study.toml"
    tuned.write_text(study_text("recount", constraints))
    flat = tmp_path / "flat.toml"
    flat.write_text(study_text("recount", constraints, top_level=True))
    code = main(["certify", str(tuned), "--draws", "12", "--json", str(tmp_path / "cert.json")])
    cert = json.loads((tmp_path / "cert.json").read_text())
    assert code == (0 if cert["certified"] else 5)
    seeds = [r["run_seed"] for r in cert["per_run"]]
    args = ["montecarlo", str(flat), "--json", str(tmp_path / "mc.json")]
    for s in seeds:
        args += ["--run-seed", str(s)]
    assert main(args) == 0
    mc = json.loads((tmp_path / "mc.json").read_text())
    assert [r["run_seed"] for r in mc["per_run"]] == seeds
    for row in cert["requirements"]:
        bound = row["bound"]
        values = [r["requirements"][row["name"]] if r["requirements"] else None for r in mc["per_run"]]
        recount = sum(
            1
            for v in values
            if v is not None
            and math.isfinite(v)
            and (bound["max"] is None or v <= bound["max"])
            and (bound["min"] is None or v >= bound["min"])
        )
        assert row["passes"] == recount, row["name"]
        assert row["lower_bound"] == pytest.approx(clopper_pearson_lower(recount, len(seeds), 0.95))
    rates = {r["name"]: r for r in mc["constraints"]}  # montecarlo reports the constraints' pass rates too
    assert {n: r["passes"] for n, r in rates.items()} == {r["name"]: r["passes"] for r in cert["requirements"]}
    capsys.readouterr()


def test_certify_not_certified_names_the_requirement(tmp_path, capsys):
    """A bound between the draws' values: broken in some draws, exit 5, the line names it."""
    path = tmp_path / "study.toml"
    path.write_text(study_text("broken", '"tv.uF" = { max = 60.0 }\n'))
    main(["certify", str(path), "--draws", "6", "--json", str(tmp_path / "a.json")])
    values = sorted(r["requirements"]["tv.uF"] for r in json.loads((tmp_path / "a.json").read_text())["per_run"])
    assert values[0] < values[-1]
    middle = (values[2] + values[3]) / 2
    path.write_text(study_text("broken", f'"tv.uF" = {{ max = {middle!r} }}\n"peak.uF" = {{ max = 1e3 }}\n'))
    capsys.readouterr()
    assert main(["certify", str(path), "--draws", "6", "--probability", "0.5"]) == 5  # 6 of 6 would certify 0.5
    *_, scope, last = capsys.readouterr().out.strip().splitlines()
    assert scope.startswith("not declared, so not certified: worst overshoot.z ")  # the study's 1 m step, no bound on it
    assert last.startswith("NOT CERTIFIED: tv.uF <=") and "3/6 pass" in last and "peak.uF" not in last
    assert "broken in some draws" in last


def test_certify_bad_input_exits_2(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text(study_text("bad", '"peak.uF" = { max = 30.0, probability = 1.5 }\n'))
    assert main(["certify", str(path)]) == 2
    assert 'tuning.constraints."peak.uF".probability: must be in (0, 1], got 1.5' in capsys.readouterr().err
    path.write_text(study_text("bad", '"peak.uF" = { max = 30.0 }\n'))
    assert main(["certify", str(path), "--confidence", "1.2"]) == 2
    assert "--confidence" in capsys.readouterr().err


@pytest.mark.slow
def test_tune_with_chance_constraint_certifies_and_report_matches_simulate(tmp_path, capsys):
    """A small tune under noise, plant uncertainty, rotor limits and a motor lag: the certificate is in
    result.json; the report's saturation.* rows equal ``simulate --json`` (the idealised-loop bug)."""
    path = tmp_path / "study.toml"
    constraints = '"peak.uF" = { max = 30.0, probability = 0.9 }\n"min.uF" = { min = 1.0 }\n'
    path.write_text(study_text("tuned", constraints, trials=8, top_level=True))
    code = main(["tune", str(path), "--out", str(tmp_path / "out"), "--certify-draws", "60"])
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    cert = result["certificate"]
    assert code == (0 if cert["certified"] else 5) and cert["draws"] == 60
    assert [r["name"] for r in cert["requirements"]] == ["peak.uF", "min.uF"]
    for f in ("certificate_response.png", "certificate_inputs.png", "certificate_requirements.png"):
        assert (tmp_path / "out" / f).stat().st_size > 10_000
    assert "## Verdict" in (tmp_path / "out" / "index.md").read_text()
    assert main(["simulate", str(path), "--json", str(tmp_path / "sim.json")]) == 0
    sim = json.loads((tmp_path / "sim.json").read_text())["requirements"]
    for u in ("uF", "u1", "u2", "u3"):
        assert result["requirements"][f"saturation.{u}"]["start"] == pytest.approx(sim[f"saturation.{u}"], abs=1e-12)
    capsys.readouterr()


def test_constraint_margin_tightens_what_the_tuning_holds():
    from workbench.study.tuning_spec import TuningSpecError, parse_tuning

    table = {"gains": {"eps": {"low": 0.1, "high": 1.0}}, "constraints": {"tv.uF": {"max": 80.0, "probability": 0.95}}}
    spec = parse_tuning({**table, "constraint_margin": 0.05})
    assert spec.constraints[0].max == 80.0 and spec.designed().constraints[0] == Constraint("tv.uF", max=76.0, probability=0.95)
    assert parse_tuning(table).designed() == parse_tuning(table)
    with pytest.raises(TuningSpecError, match=r"must be in \[0, 0.5\), got 0.6"):
        parse_tuning({**table, "constraint_margin": 0.6})


@pytest.mark.slow
def test_bench_certification_row():
    """The bench's certification row, on a short horizon: the same verdict as certify, a ratio against the loop."""
    from conftest import PAPER_STUDY

    from benchmarks.runner import format_table, run_bench

    res = run_bench(PAPER_STUDY, quick=True, duration=0.05, horizons=(), sections=("certify",))
    c = res["certification"]
    assert c["draws"] == 200 and c["verdict"] in ("certified", "not certified") and c["ratio"] > 0
    assert "certify, 200 held-out draws" in format_table(res) and "robust_tune" not in res  # no full tune on a short horizon


@pytest.mark.slow
def test_refine_only_under_constraints_starts_from_the_study_gains(tmp_path):
    """--refine-only with [tuning.constraints]: SLSQP from the study's own gains (recorded first), not nothing."""
    import tomllib

    from workbench.application.tune import tune
    from workbench.study.schema import parse_study

    study = parse_study(tomllib.loads(study_text("own", '"peak.uF" = { max = 30.0, probability = 0.9 }\n')))
    result = tune(study, storage=f"sqlite:///{tmp_path}/o.db", refine_only=True, certify_draws=0)
    assert result.refine is not None and result.refine["method"] == "SLSQP"
    first = result.history[0]
    assert first.user_attrs["stage"] == "refine" and result.refine["start_value"] == pytest.approx(first.user_attrs["cost"])
    assert result.best_value is not None and result.best_value <= result.refine["start_value"]


def test_certify_refuses_a_probability_or_confidence_outside_its_range(tmp_path, capsys):
    from workbench.application.certify import certify
    from workbench.errors import InputError
    from workbench.study.schema import load_study

    for kwargs, words in (({"probability": 1.5}, "--probability must be in (0, 1], got 1.5"), ({"confidence": 1.0}, "(0, 1), got 1")):
        with pytest.raises(InputError, match=re.escape(words)):
            certify(load_study("paper"), **kwargs)
    assert main(["certify", "paper", "--confidence", "1"]) == 2
    assert "--confidence must be in (0, 1), got 1" in capsys.readouterr().err
