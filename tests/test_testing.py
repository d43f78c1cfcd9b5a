"""The test helpers: the contract suite's report (``check_controller``) for every kind of interval, and
the compiler requirement of tests/needs.py."""

from __future__ import annotations

import sys

import casadi as ca
import needs
import pytest

from workbench.control.base import ESTIMATE, SLIDING, ControlContext, ControlLaw
from workbench.model.parameters import Interval, ParamSpec
from workbench.testing import check_controller


def _spec(name: str, default: float, interval: Interval) -> ParamSpec:
    return ParamSpec(name, default, "-", interval, f"test gain {name}", "tests/test_testing.py")


class Pd:
    """A PD law on the tracking errors, with one gain per kind of interval."""

    kind = "test-pd"
    label = "PD"
    gain_specs = (
        _spec("kp", 4.0, Interval(lo=0.0)),  # (0, inf)
        _spec("kd", 2.0, Interval(lo=0.0, lo_open=False)),  # [0, inf)
        _spec("bias", 0.5, Interval(hi=2.0, hi_open=False)),  # (-inf, 2]
        _spec("trim", 0.0, Interval()),  # (-inf, inf)
        _spec("mix", 0.25, Interval(lo=0.0, hi=1.0)),  # (0, 1)
    )
    conditions = ()
    state_names = ()

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        g = ctx.gains
        err, rate = ctx.ref - ctx.y1, ctx.ref_dot - ctx.y2
        s = g["kp"] * err + g["kd"] * rate
        hover = ctx.pp.m * ctx.pp.g + 1e-3 * (g["bias"] + g["trim"] + g["mix"])
        u = ca.vertcat(hover + s[0], s[1:])
        return ControlLaw(u, ca.SX(0, 1), {ESTIMATE: ca.SX.zeros(4), SLIDING: s})


@pytest.fixture(scope="module")
def details() -> dict[str, str]:
    report = check_controller(Pd).raise_if_failed()
    return {f.check: f.detail for f in report.findings}


@pytest.mark.parametrize(
    ("name", "notation", "tried"),
    [
        ("kp", "(0, ∞)", "0, nan"),
        ("kd", "[0, ∞)", "-1, nan"),
        ("bias", "(-∞, 2]", "3, nan"),
        ("trim", "(-∞, ∞)", "nan"),
        ("mix", "(0, 1)", "0, 1, nan"),
    ],
)
def test_an_unbounded_side_prints_as_infinity(details: dict[str, str], name: str, notation: str, tried: str) -> None:
    assert details[f"interval {name}"] == f"{name} in {notation}: {tried} refused"


@pytest.mark.parametrize(
    ("interval", "inside", "outside"),
    [
        (Interval(lo=0.0), (1e-300, 1e300), (0.0, -1.0)),
        (Interval(lo=0.0, lo_open=False), (0.0, 1e300), (-1e-300,)),
        (Interval(hi=2.0, hi_open=False), (-1e300, 2.0), (2.0 + 1e-12,)),
        (Interval(), (-1e300, 1e300), ()),
        (Interval(lo=0.0, hi=1.0), (0.5,), (0.0, 1.0)),
    ],
)
def test_the_notation_states_the_admissible_set(interval: Interval, inside: tuple[float, ...], outside: tuple[float, ...]) -> None:
    """Read the notation back as a set and compare membership with ``Interval.contains``."""
    text = interval.notation()
    left, right = text[1:-1].split(", ")
    lo, hi = float(left.replace("∞", "inf")), float(right.replace("∞", "inf"))

    def member(v: float) -> bool:
        above = v > lo or (text[0] == "[" and v == lo)
        below = v < hi or (text[-1] == "]" and v == hi)
        return above and below

    for v in (*inside, *outside, float("inf"), float("-inf"), float("nan")):
        assert member(v) == interval.contains(v), (text, v)
    assert all(member(v) for v in inside) and not any(member(v) for v in outside)


# ---- tests/needs.py: a missing compiler skips, or fails where one is required ----------------------


@pytest.fixture
def no_cc(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    monkeypatch.setenv("WORKBENCH_CC", "no-such-compiler-on-path")
    monkeypatch.delenv(needs.REQUIRE_COMPILER, raising=False)
    return monkeypatch


def test_a_missing_compiler_skips(no_cc: pytest.MonkeyPatch) -> None:
    mark = needs.needs_compiler()
    assert mark.args == (True,) and mark.kwargs["reason"] == needs.REASON
    with pytest.raises(pytest.skip.Exception, match="no C compiler"):
        needs.no_compiler()


def test_a_missing_compiler_fails_where_one_is_required(no_cc: pytest.MonkeyPatch) -> None:
    no_cc.setenv(needs.REQUIRE_COMPILER, "1")
    with pytest.raises(RuntimeError, match="WORKBENCH_REQUIRE_COMPILER=1 requires one"):
        needs.needs_compiler()
    with pytest.raises(pytest.fail.Exception, match="requires one"):
        needs.no_compiler()


def test_a_present_compiler_runs_the_test(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WORKBENCH_CC", sys.executable)  # any executable on the path counts as found
    monkeypatch.setenv(needs.REQUIRE_COMPILER, "1")
    assert needs.needs_compiler().args == (False,)
    monkeypatch.setenv("WORKBENCH_JIT", "0")
    assert needs.needs_compiler().args == (False,)
    with pytest.raises(RuntimeError, match="WORKBENCH_JIT=0"):
        needs.needs_compiler(jit=True)
