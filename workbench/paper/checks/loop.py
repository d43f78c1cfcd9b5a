"""Our closed loop, symbolic, for checks along the ODE: ``d/dt y = dy/dx · xdot + dy/dt``.

The model is the package's own :class:`~workbench.loop.closed_loop.ClosedLoop`
with a time-varying scenario (references, disturbances and inertia errors all
non-zero), so the chain rule exercises every term.  States, gains and times are
sampled at random; samples near the nonsmooth points (e = 0, s = 0, …) are
rejected, and the evidence says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from workbench.control.ntsm_dsc import NtsmDsc
from workbench.loop.closed_loop import ClosedLoop, Scenario
from workbench.model.parameters import FILTER_EXPONENT, POSITIVE, UNIT_OPEN, ParamSpec, scalar
from workbench.model.plant import DISTURBANCE_NAMES, STATE_NAMES, TRACKED

# Scenario of the checks (not the paper's): every signal moves, so every term of the chain rule is exercised.
REFERENCE_TEXT: tuple[str, ...] = ("1 + 0.5 sin(0.7 t)", "0.2 sin(0.5 t)", "0.15 cos(0.4 t)", "0.3 sin(0.3 t)")
DISTURBANCE_AMPLITUDE: tuple[float, ...] = (0.1, 0.1, 0.3, 0.5, 0.6, 0.2, 0.1, 0.2, 0.2)  # d1..d6 (§4.1 sizes), dJ1..dJ3
DISTURBANCE_RATE: tuple[float, ...] = (0.3, 0.4, 0.2, 0.1, 0.5, 0.2, 0.2, 0.3, 0.5)  # rad/s
SAMPLE_BOX: dict[str, tuple[float, float]] = {  # plant states, SI units; |phi|, |theta| < 1.2 keeps cos > 0.36
    "x": (-2, 2),
    "y": (-2, 2),
    "z": (-1, 3),
    "xdot": (-2, 2),
    "ydot": (-2, 2),
    "zdot": (-2, 2),
    "phi": (-1.2, 1.2),
    "theta": (-1.2, 1.2),
    "psi": (-3, 3),
    "phidot": (-2, 2),
    "thetadot": (-2, 2),
    "psidot": (-2, 2),
}
CONTROLLER_BOX = (-1.5, 1.5)  # ESO, filter states
ADAPTIVE_BOX = (0.0, 1.5)  # a-hat >= 0 (37)/(65) keep it so
POSITIVE_GAIN_BOX = (0.1, 5.0)  # log-uniform
ZETA_RHO_BOX = (1e-3, 1.0)  # larger than §4.1's 1e-4, so the G terms are far above round-off
TIME_BOX = (0.0, 30.0)
NONSMOOTH_MARGIN = 1e-3  # rejected: |e|, |s|, |Z~1|, |filter error| below this
PLANT_SPREAD = 0.3  # plant parameters drawn in default * (1 ± 0.3)
RATE_PREFIXES = ("s", "eso_err", "err")  # signals differentiated along the ODE
_SPREAD_NAMES = ("m", "l", "c", "J1", "J2", "J3", "k1", "k2", "k3", "k4", "k5", "k6")


def scenario() -> Scenario:
    t = ca.SX.sym("t")
    ref = ca.vertcat(1 + 0.5 * ca.sin(0.7 * t), 0.2 * ca.sin(0.5 * t), 0.15 * ca.cos(0.4 * t), 0.3 * ca.sin(0.3 * t))
    waves = [ca.cos, ca.sin]
    dist = ca.vertcat(*(a * waves[i % 2](w * t) for i, (a, w) in enumerate(zip(DISTURBANCE_AMPLITUDE, DISTURBANCE_RATE))))
    return Scenario(t=t, reference=ref, disturbance=dist)


def disturbance_domain() -> str:
    names = DISTURBANCE_NAMES
    return ", ".join(
        f"{n} = {a:g} {'cos' if i % 2 == 0 else 'sin'}({w:g} t)"
        for i, (n, a, w) in enumerate(zip(names, DISTURBANCE_AMPLITUDE, DISTURBANCE_RATE))
    )


@dataclass(frozen=True)
class Samples:
    """A batch of closed-loop points: columns of ``t``, ``x``, ``p`` and the model's values there."""

    t: np.ndarray  # (n,)
    x: np.ndarray  # (nx, n)
    p: np.ndarray  # (np, n)
    xdot: np.ndarray
    y: np.ndarray  # signals (ny, n)
    ydot: np.ndarray  # d/dt of the signals of RATE_PREFIXES, chain rule
    rejected: int

    @property
    def n(self) -> int:
        return self.t.size


@dataclass(frozen=True)
class LoopModel:
    """The sealed closed loop and compiled chain-rule derivatives of selected signals."""

    model: ClosedLoop = field(default_factory=lambda: ClosedLoop(NtsmDsc(), scenario()))

    @cached_property
    def rate_names(self) -> tuple[str, ...]:
        return tuple(f"{r}_{c}" for r in RATE_PREFIXES for c in TRACKED)

    @cached_property
    def function(self) -> ca.Function:
        m = self.model
        t, x, p = ca.SX.sym("t"), ca.SX.sym("x", m.nx), ca.SX.sym("p", m.layout.size)
        w = ca.SX(0, 1)
        xdot = m.ode(t, x, p, w)
        y = m.outputs(t, x, p, w)
        rows = ca.vertcat(*(y[m.signal_names.index(n)] for n in self.rate_names))
        ydot = ca.mtimes(ca.jacobian(rows, x), xdot) + ca.jacobian(rows, t)
        return ca.Function("loop_rates", [t, x, p], [xdot, y, ydot], ["t", "x", "p"], ["xdot", "y", "ydot"])

    def signal(self, s: Samples, name: str) -> np.ndarray:
        return s.y[self.model.signal_names.index(name)]

    def rate(self, s: Samples, name: str) -> np.ndarray:
        return s.ydot[self.rate_names.index(name)]

    def state(self, s: Samples, name: str) -> np.ndarray:
        return s.x[self.model.state_names.index(name)]

    def gain(self, s: Samples, name: str) -> np.ndarray:
        """A gain over the samples: (n,) for a scalar, (3, n) for a per-axis gain."""
        return (
            s.p[self.model.layout.slice(name)].squeeze(axis=0)
            if self.model.layout.spec(name).size == 1
            else s.p[self.model.layout.slice(name)]
        )

    def channel_gain(self, s: Samples, altitude: str, attitude: str) -> np.ndarray:
        """(4, n): altitude gain then the three attitude axes, as the controller stacks them."""
        return np.vstack([self.gain(s, altitude)[None, :], self.gain(s, attitude)])

    def channel(self, s: Samples, prefix: str, rate: bool = False) -> np.ndarray:
        """(4, n): signal ``prefix_c`` over (z, phi, theta, psi)."""
        get = self.rate if rate else self.signal
        return np.vstack([get(s, f"{prefix}_{c}") for c in TRACKED])

    def sample(self, gen: np.random.Generator, n: int) -> Samples:
        """``n`` accepted random points (rejecting those within NONSMOOTH_MARGIN of a switching surface)."""
        t, x, p = self._draw(gen, 2 * n + 50)
        xdot, y, ydot = (np.asarray(v) for v in self.function.map(t.size)(t[None, :], x, p))
        names = self.model.signal_names
        near = np.zeros(t.size, dtype=bool)
        for prefix in ("err", "s", "eso_err", "filter_err", "obs_err"):
            for c in TRACKED:
                near |= np.abs(y[names.index(f"{prefix}_{c}")]) < NONSMOOTH_MARGIN
        near |= np.abs(x[STATE_NAMES.index("z")]) < NONSMOOTH_MARGIN  # G(y1) of the ESO variable (15)/(51)
        for a in ("phi", "theta", "psi"):
            near |= np.abs(x[STATE_NAMES.index(a)]) < NONSMOOTH_MARGIN
        keep = np.flatnonzero(~near)[:n]
        return Samples(
            t[keep],
            x[:, keep],
            p[:, keep],
            xdot[:, keep],
            y[:, keep],
            ydot[:, keep],
            rejected=int(near[: keep[-1] + 1].sum()) if keep.size else int(near.sum()),
        )

    def _draw(self, gen: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = self.model
        x = np.empty((m.nx, n))
        for i, name in enumerate(m.state_names):
            lo, hi = SAMPLE_BOX.get(name, ADAPTIVE_BOX if "hat" in name and name.startswith("a") else CONTROLLER_BOX)
            x[i] = gen.uniform(lo, hi, n)
        p = np.empty((m.layout.size, n))
        for spec in m.layout.specs:
            p[m.layout.slice(spec.name)] = self._draw_gain(gen, spec, n)
        for big, small in (("L1", "L2"), ("L3", "L4")):  # (22) L1^2 >= 4 L2, (58) L3^2 > 4 L4
            sl = m.layout.slice(small)
            p[sl] = p[m.layout.slice(big)] ** 2 / 4 * gen.uniform(0.05, 0.99, p[sl].shape)
        return gen.uniform(*TIME_BOX, n), x, p

    def _draw_gain(self, gen: np.random.Generator, spec: ParamSpec, n: int) -> np.ndarray:
        shape = (spec.size, n)
        if spec.name in ("zeta", "rho"):
            return 10 ** gen.uniform(np.log10(ZETA_RHO_BOX[0]), np.log10(ZETA_RHO_BOX[1]), shape)
        if spec.name in _SPREAD_NAMES or spec.name == "g":
            spread = 0.0 if spec.name == "g" else PLANT_SPREAD
            return scalar(spec.default) * gen.uniform(1 - spread, 1 + spread, shape)
        if spec.interval == FILTER_EXPONENT:
            return gen.uniform(0.5, 0.99, shape)
        if spec.interval == UNIT_OPEN:
            return gen.uniform(0.05, 0.95, shape)
        if spec.interval == POSITIVE:
            return 10 ** gen.uniform(np.log10(POSITIVE_GAIN_BOX[0]), np.log10(POSITIVE_GAIN_BOX[1]), shape)
        raise ValueError(f"no sampling rule for {spec.name}")


def domain_text(samples: Samples) -> str:
    return (
        f"{samples.n} random closed-loop points (t ∈ [{TIME_BOX[0]:g}, {TIME_BOX[1]:g}] s; plant states in "
        f"{SAMPLE_BOX}; ESO/filter states ∈ {list(CONTROLLER_BOX)}, â ∈ {list(ADAPTIVE_BOX)}; positive gains "
        f"log-uniform in {list(POSITIVE_GAIN_BOX)}, ζ, ρ in {list(ZETA_RHO_BOX)}, exponents in (0.05, 0.95), "
        f"p1, p3 in [0.5, 0.99), L2 < L1²/4, L4 < L3²/4; plant parameters ±{PLANT_SPREAD:g}); references "
        f"{', '.join(REFERENCE_TEXT)}; {disturbance_domain()}; {samples.rejected} draws rejected within "
        f"{NONSMOOTH_MARGIN:g} of e = 0, s = 0, Z̃1 = 0, filter error = 0, y1 = 0"
    )
