"""The Monte Carlo's block-wise reduction against the per-run definitions: the same numbers, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import PAPER_STUDY, shortened

from workbench.analysis.metrics import DISPLAY_SCALE, metrics_from_errors
from workbench.analysis.montecarlo import ERRORS, FIGURE_RUNS, _fold_envelope, _owned, run_montecarlo
from workbench.analysis.requirement_blocks import of_runs, requirements_of_runs
from workbench.analysis.requirements import (
    ROTOR_COMMANDS,
    ROTORS,
    RequirementSettings,
    of_run,
    peak_tilt,
    requirements,
    values,
)
from workbench.model.plant import TRACKED
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

RUNS, POINTS = 7, 2001


def _per_run(t: np.ndarray, block: dict[str, np.ndarray], hover: float, settings: RequirementSettings) -> list[dict]:
    return [requirements(t, {n: v[j] for n, v in block.items()}, hover, settings) for j in range(RUNS)]


@pytest.fixture(scope="module")
def block() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Runs that reach every branch: steps, a moving and a flat reference, no initial error, a run that
    never settles or never rises, saturated inputs and rotors, a tilt beyond the bounded range."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 4.0, POINTS)
    decay = rng.uniform(0.5, 4.0, (RUNS, 1))
    out: dict[str, np.ndarray] = {}
    for i, c in enumerate(TRACKED):
        e = -rng.uniform(0.2, 2.0, (RUNS, 1)) * np.exp(-decay * t) * np.cos(rng.uniform(1, 6, (RUNS, 1)) * t)
        e += 1e-3 * rng.standard_normal((RUNS, POINTS))
        ref = np.full((RUNS, POINTS), 1.0 + i)
        e[1] = 0.3 * np.sin(t)  # ends outside the band: never settles
        e[2, 0] = 0.0  # no initial error
        e[3] = -0.5 + 0.04 * t  # never reaches 90 % of the step
        ref[4] = np.sin(t)  # a reference that moves: no step response
        out[f"err_{c}"], out[f"ref_{c}"] = e / DISPLAY_SCALE[c], ref
        out[f"obs_err_{c}"] = rng.standard_normal((RUNS, POINTS))
    for u in ("uF", "u1", "u2", "u3"):
        out[f"{u}_cmd"] = rng.standard_normal((RUNS, POINTS))
        out[u] = np.clip(out[f"{u}_cmd"], -1.0, 1.0)
    for r, c in zip(ROTORS, ROTOR_COMMANDS, strict=True):
        out[c] = rng.uniform(-1.0, 6.0, (RUNS, POINTS))
        out[c][0] = np.clip(out[c][0], 0.5, 4.5)  # within the declared limits throughout
        out[r] = np.clip(out[c], 0.0, 5.0)
    out["phi"] = rng.uniform(0.05, 0.6, (RUNS, 1)) * np.sin(rng.uniform(1, 9, (RUNS, 1)) * t)
    out["theta"] = rng.uniform(0.05, 0.6, (RUNS, 1)) * np.cos(rng.uniform(1, 9, (RUNS, 1)) * t)
    out["phi"][5, 100] = 1.5  # beyond the bounded range of the tilt's shortcut
    out["theta"][6] = 0.0  # the peak on a single axis
    return t, out


@pytest.mark.parametrize(
    "settings",
    [RequirementSettings(), RequirementSettings(band=0.05, tail=0.3, after=1.0), RequirementSettings(after=9.0, rotor_limits=(0.0, 5.0))],
    ids=["defaults", "declared", "rotor-limits"],
)
def test_block_requirements_are_the_per_run_ones_bit_for_bit(block, settings) -> None:
    t, rows = block
    got = requirements_of_runs(t, rows, 10.8, settings)
    expected = _per_run(t, rows, 10.8, settings)
    assert got == expected  # values and reasons, exactly
    reasons = {r.reason for run in expected for r in run.values() if r.reason}
    assert len(reasons) >= 4  # the undefined branches were reached
    assert {n for n in expected[0]} >= {"settling_time.z", "saturation.u1", "saturation.rotor", "peak_tilt", "eso_error_rms.psi"}
    if settings.rotor_limits is not None:  # a run the limits never clip, the others clipped
        assert expected[0]["saturation.rotor"].value == 0.0 and all(expected[j]["saturation.u1"].value > 0.0 for j in range(1, RUNS))


def test_block_requirements_of_a_subset_of_rows(block) -> None:
    t, rows = block
    some = {n: rows[n] for n in ("err_z", "uF", "phi", "theta")}
    assert requirements_of_runs(t, some, 0.0) == _per_run(t, some, 0.0, RequirementSettings())


def test_peak_tilt_shortcut_is_the_definition_on_every_sample() -> None:
    """Many samples near the peak, a NaN, and angles close to pi/2: the shortcut's bound never drops the peak."""
    rng = np.random.default_rng(11)
    phi = rng.uniform(-1.0, 1.0, (6, 5001)) * rng.uniform(1e-6, 1.3, (6, 1))
    theta = rng.uniform(-1.0, 1.0, (6, 5001)) * rng.uniform(1e-6, 1.3, (6, 1))
    phi[1] = 0.7 * np.sin(np.linspace(0, 60, 5001))  # flat-topped oscillation: a long list of candidates
    theta[1] = 0.7 * np.cos(np.linspace(0, 60, 5001))
    phi[2, 7] = np.nan
    phi[3, 9] = 1.5
    phi[4, 10], theta[4, 10] = 0.6, 0.6  # the largest phi^2 + theta^2 ...
    phi[4, 20], theta[4, 20] = 0.845, 0.0  # ... is not the largest tilt: this is
    theta[4, :10] = theta[4, 11:20] = theta[4, 21:] = phi[4, :10] = phi[4, 11:20] = phi[4, 21:] = 0.1
    t = np.linspace(0, 1, 5001)
    got = requirements_of_runs(t, {"phi": phi, "theta": theta}, 0.0)
    assert got[4]["peak_tilt"].value == peak_tilt(phi[4, 20:21], theta[4, 20:21])
    for j in range(6):
        want = peak_tilt(phi[j], theta[j])
        assert got[j]["peak_tilt"].value == want or (np.isnan(want) and np.isnan(got[j]["peak_tilt"].value))


def test_fold_envelope_is_the_min_max_over_the_finite_rows() -> None:
    rng = np.random.default_rng(5)
    for bad in ((), ((1, 0, 3, np.nan), (2, 1, 0, np.inf), (2, 2, 5, -np.inf))):
        S = rng.standard_normal((4, 3, 9))
        for j, r, k, v in bad:
            S[j, r, k] = v
        low, high = np.full((3, 9), 0.5), np.full((3, 9), -0.5)
        finite = _fold_envelope(S, low, high)
        want = np.array([[np.all(np.isfinite(S[j, r])) for r in range(3)] for j in range(4)])
        np.testing.assert_array_equal(finite, want)
        for r in range(3):
            ok = S[want[:, r], r]
            np.testing.assert_array_equal(low[r], np.minimum(0.5, ok.min(axis=0)))
            np.testing.assert_array_equal(high[r], np.maximum(-0.5, ok.max(axis=0)))


def test_kept_runs_hold_no_more_memory_than_their_own() -> None:
    out = np.zeros((8, 2, 5))
    assert _owned(out[:8]) is not out and np.shares_memory(_owned(out[:8]), out)
    part = _owned(out[:3])
    assert not np.shares_memory(part, out) and part.shape == (3, 2, 5)


@pytest.fixture(scope="module")
def flight_mc():
    """Flight conditions (noise, plant draws, rotors): the paper study's tuning conditions, 2 s."""
    study = shortened(load_study(PAPER_STUDY), 2.0).for_tuning()
    exp = build_experiment(study, montecarlo=True)
    return exp, run_montecarlo(exp, 11, seed=4, threads=2)


def test_montecarlo_records_are_the_per_run_definitions(flight_mc) -> None:
    """Every record against :func:`of_run` and the metric code on the kept signals, the envelope against numpy."""
    exp, res = flight_mc
    S, rows = res.signals, res.rows
    assert S.shape == (11, len(rows), res.t.size) and len(res.kept_blocks) == 1  # joined once, the blocks freed
    assert res.signals is S
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
    for j, record in enumerate(res.per_run):
        assert record["requirements"] == values(of_run(exp, res.t, dict(zip(rows, S[j], strict=True))))
        assert record["metrics"] == metrics_from_errors(scale * S[j, : len(ERRORS)])
    np.testing.assert_array_equal(res.envelope_low, S.min(axis=0))
    np.testing.assert_array_equal(res.envelope_high, S.max(axis=0))
    assert list(res.envelope_runs) == [11] * len(rows)
    assert res.per_run[0]["requirements"]["saturation.rotor"] is not None


def test_block_of_real_runs_with_some_left_out(flight_mc) -> None:
    """of_runs on rows picked from a block (as for a block with failed runs) equals of_run per run."""
    exp, res = flight_mc
    pick = [0, 3, 4, 9]
    block = {n: res.signals[pick, i] for i, n in enumerate(res.rows)}
    assert of_runs(exp, res.t, block) == [of_run(exp, res.t, {n: v[j] for n, v in block.items()}) for j in range(len(pick))]


def test_signals_kept_across_blocks_are_the_first_figure_runs() -> None:
    exp = build_experiment(shortened(load_study(PAPER_STUDY), 0.5), montecarlo=True)
    res = run_montecarlo(exp, FIGURE_RUNS + 3, seed=1, threads=2)
    alone = run_montecarlo(exp, 1, seed=0, only_seeds=np.array([res.per_run[FIGURE_RUNS - 1]["run_seed"]]))
    assert res.signals.shape[0] == FIGURE_RUNS
    np.testing.assert_array_equal(res.signals[-1], alone.signals[0])
    assert res.per_run[FIGURE_RUNS - 1]["requirements"] == alone.per_run[0]["requirements"]
    assert dataclasses.replace(res).signals is res.signals  # a copy of the result has the same kept runs
