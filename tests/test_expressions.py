"""Tests for workbench.study.expressions (safe signal-expression parser)."""

from __future__ import annotations

import builtins
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import casadi
import numpy as np
import pytest

from workbench.study.expressions import (
    MAX_DEPTH,
    MAX_LENGTH,
    ExpressionError,
    parse_expression,
)

T_VALUES: tuple[float, ...] = (-1.5, 0.0, 0.3, 1.0, 2.0, 7.25)

PAYLOAD_MODULES: frozenset[str] = frozenset({"os", "pathlib", "subprocess", "shutil", "sys", "builtins"})

# Expression text -> independent reference computed with numpy.
ACCEPTED: tuple[tuple[str, Callable[[float], float]], ...] = (
    ("0.1*sin(0.5*t)", lambda t: 0.1 * np.sin(0.5 * t)),
    ("2 + 0.5*cos(0.2*t)**2", lambda t: 2 + 0.5 * np.cos(0.2 * t) ** 2),
    ("2**3**2", lambda t: 512.0),
    ("-2**2", lambda t: -4.0),
    ("(-2)**2", lambda t: 4.0),
    ("1/4*t", lambda t: 0.25 * t),
    ("7/2", lambda t: 3.5),
    ("1 + 2*3 - 4/8", lambda t: 6.5),
    ("(1 + 2)*t", lambda t: 3 * t),
    ("2*-t", lambda t: -2 * t),
    ("+t - -t", lambda t: 2 * t),
    ("t**2 - 3*t + 1", lambda t: t**2 - 3 * t + 1),
    ("min(t, 1)", lambda t: min(t, 1.0)),
    ("max(t, 1)", lambda t: max(t, 1.0)),
    ("max(min(t, 2), -1)", lambda t: float(np.clip(t, -1, 2))),
    ("abs(t - 2)", lambda t: abs(t - 2)),
    ("pi*t", lambda t: math.pi * t),
    ("sin(2*pi*0.1*t)", lambda t: np.sin(2 * np.pi * 0.1 * t)),
    ("sqrt(1 + t**2)", lambda t: np.sqrt(1 + t**2)),
    ("exp(-t)*log(2 + t**2)", lambda t: np.exp(-t) * np.log(2 + t**2)),
    ("tan(0.1*t)", lambda t: np.tan(0.1 * t)),
    ("atan(t) + tanh(t)", lambda t: np.arctan(t) + np.tanh(t)),
    ("sin(cos(exp(-abs(t))))", lambda t: np.sin(np.cos(np.exp(-abs(t))))),
    ("1e-3*t + 2.5E2", lambda t: 1e-3 * t + 250.0),
    ("  t  ", lambda t: t),
    ("(t\n + 1)", lambda t: t + 1),
    ("((((t))))", lambda t: t),
)

# Refused input -> fragment expected in the error message.
REFUSED: tuple[tuple[object, str], ...] = (
    ("__import__('os')", "dunder names are not allowed ('__import__')"),
    ("__builtins__", "dunder names are not allowed"),
    ("t.real", "attribute access is not allowed"),
    ("().__class__", "attribute access is not allowed"),
    ("sin.__call__(t)", "only calls of plain function names"),
    ("[t][0]", "subscripts are not allowed"),
    ("t[0:1]", "subscripts are not allowed"),
    ("lambda: 1", "lambda expressions are not allowed"),
    ("t if t else 1", "conditional expressions"),
    ("t > 1", "comparisons are not allowed"),
    ("t and 1", "boolean operators"),
    ("not t", "operator 'not' is not allowed"),
    ("~t", "operator '~' is not allowed"),
    ("t // 2", "operator '//' is not allowed"),
    ("t % 2", "operator '%' is not allowed"),
    ("sin(x=t)", "keyword arguments are not allowed"),
    ("foo(t)", "unknown function 'foo' (allowed: abs, atan, cos, exp, log, max, min, sin, sqrt, tan, tanh)"),
    ("sine(t)", "unknown function 'sine' (did you mean 'sin'?)"),
    ("getattr(t, 'x')", "unknown function 'getattr'"),
    ("open('x')", "unknown function 'open'"),
    ("t(1)", "'t' is not a function"),
    ("sin", "'sin' is a function"),
    ("tt", "unknown name 'tt' (did you mean 't'?)"),
    ("x", "unknown name 'x' (allowed: pi, t)"),
    ("2^t", "operator '^' is not allowed; use '**' for powers"),
    ("min(t)", "min() takes exactly 2 arguments (got 1)"),
    ("max(t, 1, 2)", "max() takes exactly 2 arguments (got 3)"),
    ("sin()", "sin() takes exactly 1 argument (got 0)"),
    ("", "expression is empty"),
    ("   ", "expression is empty"),
    ("\n\t", "expression is empty"),
    ("1 +", "invalid syntax at column 4"),
    ("  1 +", "invalid syntax at column 6"),
    ("sin(t)\n+ 1", "invalid syntax at line 2"),
    ("*t", "invalid syntax at column 1"),
    ("t\x00", "invalid syntax"),
    ("True", "only numbers are allowed as literals, got bool"),
    ("None", "got NoneType"),
    ("'a'", "got str"),
    ("b'a'", "got bytes"),
    ("1j", "got complex"),
    ("f'{t}'", "f-strings are not allowed"),
    ("(t := 1)", "assignment expressions (:=) are not allowed"),
    ("sin(*[t])", "starred arguments are not allowed"),
    ("[t]", "lists are not allowed"),
    ("(t, 1)", "tuples are not allowed"),
    ("{t}", "sets are not allowed"),
    ("{t: 1}", "dicts are not allowed"),
    ("[t for t in 'ab']", "comprehensions are not allowed"),
    ("(t for t in 'ab')", "generator expressions are not allowed"),
    ("1" + "0" * 301, "number is too large"),
    ("1e400", "number is too large"),
    ("+".join(["t"] * 1000) + " ", "expression is too long (2000 > 1000 characters)"),
    ("(" * 200 + "t" + ")" * 200, f"nested deeper than {MAX_DEPTH} levels"),
    ("-" * (MAX_DEPTH + 1) + "t", f"nested deeper than {MAX_DEPTH} levels"),
    (3.0, "expression must be a string, got float"),
    (2, "expression must be a string, got int"),
    (None, "expression must be a string, got NoneType"),
    (b"t", "expression must be a string, got bytes"),
)


def _symbols() -> dict[str, casadi.SX]:
    return {"t": casadi.SX.sym("t")}


def _evaluate(expr: casadi.SX, t: casadi.SX, values: tuple[float, ...]) -> np.ndarray:
    function = casadi.Function("f", [t], [expr])
    return np.array([float(function(value)) for value in values])


@pytest.fixture
def no_execution(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """Record eval/exec, payload-module imports or non-AST compiles during the test."""
    events: list[str] = []
    real_compile = builtins.compile

    def fake_compile(source: Any, filename: Any, mode: Any, flags: int = 0, *args: Any, **kwargs: Any) -> Any:
        if not flags & 0x400:  # ast.PyCF_ONLY_AST
            events.append(f"compile({source!r})")
        return real_compile(source, filename, mode, flags, *args, **kwargs)

    real_import = builtins.__import__

    def fake_import(name: str, *args: Any, **kwargs: Any) -> Any:
        # CasADi itself imports numpy lazily, so only payload modules are flagged.
        if name.partition(".")[0] in PAYLOAD_MODULES:
            events.append(f"import {name}")
        return real_import(name, *args, **kwargs)

    def recorder(name: str) -> Callable[..., Any]:
        def record(*args: Any, **kwargs: Any) -> Any:
            events.append(f"{name}{args!r}")
            raise AssertionError(f"{name} must not be called")

        return record

    monkeypatch.setattr(builtins, "compile", fake_compile)
    monkeypatch.setattr(builtins, "eval", recorder("eval"))
    monkeypatch.setattr(builtins, "exec", recorder("exec"))
    monkeypatch.setattr(builtins, "__import__", fake_import)
    yield events
    monkeypatch.undo()
    assert events == []


@pytest.mark.parametrize(("text", "reference"), ACCEPTED, ids=[text for text, _ in ACCEPTED])
def test_values_match_independent_reference(text: str, reference: Callable[[float], float]) -> None:
    symbols = _symbols()
    expr = parse_expression(text, symbols)
    assert isinstance(expr, casadi.SX)
    assert expr.shape == (1, 1)
    expected = np.array([reference(value) for value in T_VALUES])
    np.testing.assert_allclose(_evaluate(expr, symbols["t"], T_VALUES), expected, rtol=1e-12, atol=1e-14)


def test_accepted_inputs_execute_nothing(no_execution: list[str]) -> None:
    for text, _ in ACCEPTED:
        parse_expression(text, _symbols())
    assert no_execution == []


def test_derivative_matches_closed_form() -> None:
    symbols = _symbols()
    t = symbols["t"]
    expr = parse_expression("0.1*sin(0.5*t) + t**3 - exp(-2*t) + 4", symbols)
    derivative = casadi.jacobian(expr, t)
    expected = np.array([0.05 * np.cos(0.5 * v) + 3 * v**2 + 2 * np.exp(-2 * v) for v in T_VALUES])
    np.testing.assert_allclose(_evaluate(derivative, t, T_VALUES), expected, rtol=1e-12)


def test_extra_symbols() -> None:
    t, k, offset = casadi.SX.sym("t"), casadi.SX.sym("k"), casadi.SX.sym("offset")
    expr = parse_expression("k*sin(t) + offset", {"t": t, "k": k, "offset": offset})
    function = casadi.Function("f", [t, k, offset], [expr])
    assert float(function(0.7, 3.0, -1.0)) == pytest.approx(3.0 * math.sin(0.7) - 1.0, rel=1e-14)


def test_numbers_become_float_not_integer_division() -> None:
    expr = parse_expression("1/3 + 2**-1", _symbols())
    assert expr.is_constant()
    assert float(expr) == pytest.approx(1 / 3 + 0.5, rel=1e-15)


def test_limits_are_inclusive() -> None:
    symbols = _symbols()
    parse_expression("t" + " " * (MAX_LENGTH - 1), symbols)
    parse_expression("(" * MAX_DEPTH + "t" + ")" * MAX_DEPTH, symbols)
    parse_expression("-" * (MAX_DEPTH - 1) + "t", symbols)
    parse_expression("1" + "0" * 300, symbols)
    with pytest.raises(ExpressionError, match="nested deeper"):
        parse_expression("(" * (MAX_DEPTH + 1) + "t" + ")" * (MAX_DEPTH + 1), symbols)
    with pytest.raises(ExpressionError, match="too long"):
        parse_expression("t" + " " * MAX_LENGTH, symbols)


@pytest.mark.parametrize(("text", "fragment"), REFUSED, ids=[repr(text)[:30] for text, _ in REFUSED])
def test_refused_inputs(text: object, fragment: str, no_execution: list[str]) -> None:
    with pytest.raises(ExpressionError) as caught:
        parse_expression(text, _symbols())  # type: ignore[arg-type]
    error = caught.value
    message = str(error)
    assert fragment in message
    assert "\n" not in message
    assert isinstance(error, ValueError)
    assert error.reason in message
    assert error.text == (text if isinstance(text, str) else repr(text))
    assert no_execution == []


def test_message_format() -> None:
    with pytest.raises(ExpressionError) as caught:
        parse_expression("foo(t)", _symbols())
    assert str(caught.value).startswith("'foo(t)': unknown function 'foo' (allowed: abs, atan, cos, ")
    assert caught.value.text == "foo(t)"
    assert caught.value.reason.startswith("unknown function 'foo'")


def test_long_input_is_abbreviated_in_message() -> None:
    text = "+".join(["t"] * 1000) + " "
    assert len(text) == 2000
    with pytest.raises(ExpressionError) as caught:
        parse_expression(text, _symbols())
    assert len(str(caught.value)) < 200
    assert caught.value.text == text


def test_payloads_have_no_side_effect(tmp_path: Path) -> None:
    sentinel = tmp_path / "sentinel"
    payloads = (
        f"__import__('pathlib').Path({str(sentinel)!r}).write_text('x')",
        f"open({str(sentinel)!r}, 'w').write('x')",
        f"[open({str(sentinel)!r}, 'w') for _ in 'a']",
        f"(lambda: open({str(sentinel)!r}, 'w'))()",
    )
    for payload in payloads:
        with pytest.raises(ExpressionError):
            parse_expression(payload, _symbols())
    assert not sentinel.exists()


@pytest.mark.parametrize(
    ("symbols", "error"),
    (
        ({}, ValueError),
        ({"t": casadi.SX.sym("t"), "pi": casadi.SX.sym("p")}, ValueError),
        ({"t": casadi.SX.sym("t"), "sin": casadi.SX.sym("s")}, ValueError),
        ({"t": casadi.SX.sym("t"), "__x": casadi.SX.sym("x")}, ValueError),
        ({"t": casadi.SX.sym("t"), "a b": casadi.SX.sym("x")}, ValueError),
        ({"t": 1.0}, TypeError),
    ),
)
def test_bad_symbol_tables_are_caller_errors(symbols: dict[str, Any], error: type[Exception]) -> None:
    with pytest.raises(error):
        parse_expression("t", symbols)
