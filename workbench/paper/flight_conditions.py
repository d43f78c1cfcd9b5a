"""The gain sets under flight conditions: what ``workbench reproduce`` adds after
Table 1, which is computed in the paper's idealised loop.

Each gain set (the printed gains, a second set such as ``filter-fix``, the tuned gains when there
are some) flies the study's random disturbances (68)-(69) under :func:`reproduce_conditions`:
the study's ``[tuning.*]`` flight conditions (``studies/paper.toml``: 500 Hz sampled control,
sensor noise, rotor limits and +-10 % mass and inertia), the same definition ``tune`` and
``certify`` use.  With ``[tuning.constraints]`` the runs are exactly ``workbench certify`` on the
gain set (held-out draws, one certificate per set); without, a Monte Carlo.  The defaults below
serve a study that declares no flight conditions, each named with its reason.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import MappingProxyType

from workbench.analysis.certificate import Certificate
from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.analysis.montecarlo import MonteCarloRuns, run_montecarlo
from workbench.model.conditions import STATE_UNITS, Actuators, FlightConditions, Sampling, Sensors, Uncertainty
from workbench.model.plant import TRACKED
from workbench.study.build import build_experiment
from workbench.study.schema import Study
from workbench.tuning.certification import certify_experiment

# Hz: a usual flight-controller loop rate (attitude loops run at 250-1000 Hz); with the paper
# study's dt = 1 ms, one sample every 2 steps.
CONTROL_RATE = 500.0
# Standard deviations of the white measurement noise, per measured signal (its unit), at each
# sample: the error of a typical onboard state estimate, not of a raw sensor.
SENSOR_STD: dict[str, float] = {
    "z": 0.02,  # m: barometer/range-finder fusion holds altitude to about 2 cm
    "zdot": 0.05,  # m/s: climb rate from the same fusion, an order noisier per sample
    "phi": 0.005,  # rad (0.3 deg): attitude estimate of a MEMS IMU with a complementary filter
    "theta": 0.005,  # rad (0.3 deg)
    "psi": 0.01,  # rad (0.6 deg): heading from a magnetometer, twice the tilt error
    "phidot": 0.002,  # rad/s (0.1 deg/s): gyro noise density 0.005 deg/s/sqrt(Hz) over 250 Hz (Nyquist at 500 Hz)
    "thetadot": 0.002,  # rad/s
    "psidot": 0.002,  # rad/s
}
SENSOR_SEED = 0  # the nominal noise sequence; every Monte Carlo run draws its own from its run seed
# Thrust-to-weight ratio 2, usual for small quadrotors: each rotor gives at most 2 m g / 4 (5.4 N
# for the paper's 1.1 kg); T_min = 0 N, a fixed-pitch rotor cannot push.  studies/paper.toml's
# [tuning.actuators] declares the same limits (T_max rounded to 5.4 N).
THRUST_TO_WEIGHT = 2.0
T_MIN = 0.0
ROTORS = 4
# Percent, uniform: mass and the three inertias off their nominal values by up to 10 % (payload,
# battery, the CAD-vs-real inertia of a small airframe).
SPREAD_PERCENT = 10.0
UNCERTAIN = ("m", "J1", "J2", "J3")
# Draws per gain set: the 500 held-out draws a shipped certificate is judged on (at 0.95 / 0.95,
# 484 passes certify); --runs lowers it for a quick look.
RUNS = 500


@dataclass(frozen=True)
class GainSetUnderConditions:
    """One gain set's Monte Carlo under :func:`reproduce_conditions`."""

    label: str
    study: Study  # the study with the conditions declared (what ``workbench montecarlo`` would run)
    result: MonteCarloRuns
    certificate: Certificate | None = None  # under [tuning.constraints]: the runs' certificate

    def record(self) -> dict:
        """The summary for results.json: Table-1 metrics and every requirement, mean / std / worst; the certificate."""
        return {
            "runs": len(self.result.per_run),
            "failed": len(self.result.failed),
            "metrics": self.result.summary(),
            "requirements": self.result.requirements_summary(),
            "certificate": None if self.certificate is None else self.certificate.record(),
            "run_seeds": [int(x) for x in self.result.run_seeds],
        }


def reproduce_conditions(study: Study) -> FlightConditions:
    """The flight conditions of the section, for ``study``'s plant (its mass sets the rotor limit).

    >>> from workbench.study.schema import load_study
    >>> c = reproduce_conditions(load_study("paper"))
    >>> round(c.actuators.T_max, 2), c.sampling.rate
    (5.4, 500.0)
    """
    declared = study.for_tuning().conditions if study.tuning is not None and study.tuning.conditions is not None else None
    if declared is not None:
        return declared
    hover = float(study.plant.get("m", 1.1)) * float(study.plant.get("g", 9.81))
    return FlightConditions(
        actuators=Actuators(T_min=T_MIN, T_max=THRUST_TO_WEIGHT * hover / ROTORS),
        sampling=Sampling(rate=CONTROL_RATE),
        sensors=Sensors(std=MappingProxyType(dict(SENSOR_STD)), seed=SENSOR_SEED),
        uncertainty=Uncertainty(spread=MappingProxyType({n: ("uniform", SPREAD_PERCENT) for n in UNCERTAIN})),
    )


def run_under_conditions(
    gain_sets: dict[str, Study], runs: int = RUNS, seed: int | None = None, threads: int | None = None
) -> list[GainSetUnderConditions]:
    """Each labelled study under :func:`reproduce_conditions` (its own conditions replaced): certified on
    ``runs`` held-out draws under ``[tuning.constraints]``, else a Monte Carlo of ``runs`` runs from ``seed``."""
    out = []
    for label, study in gain_sets.items():
        flying = dataclasses.replace(study, conditions=reproduce_conditions(study))
        exp = build_experiment(flying, montecarlo=True)
        spec = study.tuning
        if spec is not None and spec.constraints:
            c = certify_experiment(exp, build_experiment(flying), spec, exp.p, draws=runs, threads=threads)
            out.append(GainSetUnderConditions(label, flying, c.runs, c.certificate))
        else:
            result = run_montecarlo(exp, runs, study.montecarlo.seed if seed is None else seed, threads=threads)
            out.append(GainSetUnderConditions(label, flying, result))
    return out


def describe(c: FlightConditions) -> str:
    """One sentence naming the conditions, for the report (values from ``c``, not typed in)."""
    assert c.actuators is not None and c.sampling is not None and c.sensors is not None and c.uncertainty is not None
    noise = ", ".join(f"{k} {v:g} {STATE_UNITS[k]}" for k, v in c.sensors.std.items())
    spread = ", ".join(f"{k} ±{pct:g} % ({kind})" for k, (kind, pct) in c.uncertainty.spread.items())
    return (
        f"control sampled at {c.sampling.rate:g} Hz with zero-order hold; rotor thrusts limited to "
        f"[{c.actuators.T_min:g}, {c.actuators.T_max:.3g}] N; white measurement noise (std) {noise}; "
        f"plant {spread}; random disturbances (68)-(69)."
    )


# The columns of the section's table: (label, statistic name, scale to display units).
# Table 1's display units (z in m, angles in deg): the Monte Carlo summary is in them already.
TRACKING = tuple((f"RMSE {c} ({DISPLAY_UNIT[c]})", f"rmse.{c}", 1.0) for c in TRACKED)
COLUMNS: tuple[tuple[str, str, float], ...] = (
    *TRACKING,
    ("rms uF (N)", "rms.uF", 1.0),
    ("tv uF (N/s)", "tv.uF", 1.0),
    ("peak uF (N)", "peak.uF", 1.0),
    ("min uF (N)", "min.uF", 1.0),
    ("peak u1..u3 (N·m)", "peak.torque", 1.0),
    ("tv u1..u3 (N·m/s)", "tv.torque", 1.0),
    ("peak rotor (N)", "peak.rotor", 1.0),
    ("saturation rotor (%)", "saturation.rotor", 100.0),
)
TORQUES = ("u1", "u2", "u3")


def cells(g: GainSetUnderConditions, statistic: str) -> dict[str, float | None]:
    """The table's values of one gain set (``statistic`` "mean" or "worst"), keyed by column name.

    The torque columns are the largest over u1..u3 of that statistic."""
    metrics, reqs = g.result.summary(), g.result.requirements_summary()
    out: dict[str, float | None] = {f"rmse.{c}": metrics["rmse"][c][statistic] for c in TRACKED}
    for fam in ("peak", "tv"):
        values = [reqs[f"{fam}.{u}"][statistic] for u in TORQUES if reqs.get(f"{fam}.{u}")]
        out[f"{fam}.torque"] = max(v for v in values if v is not None) if values else None
    for name in ("rms.uF", "tv.uF", "peak.uF", "min.uF", "peak.rotor", "saturation.rotor"):
        out[name] = reqs[name][statistic] if name in reqs else None
    return out
