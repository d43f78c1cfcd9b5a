"""Safe parsing of a study's signal expressions (``"0.1*sin(0.5*t)"``) into CasADi SX.

No Python code is ever evaluated: the text is parsed with ``ast.parse(text, mode="eval")`` and the tree
walked against a whitelist (numbers, ``+ - * / **``, ``t``, ``pi`` and the caller's symbols,
``sin cos tan exp log sqrt abs atan tanh``, ``min max``).  Anything else, or a constant part that is not
finite (``1/0``, ``log(0)``), is an :class:`ExpressionError`.  Grammar: docs/study-files.md.

>>> import casadi
>>> t = casadi.SX.sym("t")
>>> casadi.Function("r", [t], [parse_expression("2*max(t, 1) + pi", {"t": t})])(3.0)
DM(9.14159)
"""

from __future__ import annotations

import ast
import difflib
import keyword
import math
import operator
from collections.abc import Callable, Mapping
from typing import NoReturn

import casadi

MAX_LENGTH = 1000
"""Longest accepted expression text, in characters."""

MAX_DEPTH = 50
"""Deepest accepted nesting, both of brackets in the text and of the tree."""

MAX_LITERAL = 1e300
"""Largest accepted magnitude of a numeric literal."""

CONSTANTS: Mapping[str, float] = {"pi": math.pi}
"""Names that are always available."""

FUNCTIONS: Mapping[str, tuple[Callable[..., casadi.SX], int]] = {
    "sin": (casadi.sin, 1),
    "cos": (casadi.cos, 1),
    "tan": (casadi.tan, 1),
    "exp": (casadi.exp, 1),
    "log": (casadi.log, 1),
    "sqrt": (casadi.sqrt, 1),
    "abs": (casadi.fabs, 1),
    "atan": (casadi.atan, 1),
    "tanh": (casadi.tanh, 1),
    "min": (casadi.fmin, 2),
    "max": (casadi.fmax, 2),
}
"""Allowed functions: name -> (CasADi function, number of arguments)."""

BINARY_OPERATORS: Mapping[type[ast.operator], Callable[[casadi.SX, casadi.SX], casadi.SX]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
"""Allowed binary operators."""

OPERATOR_SPELLING: Mapping[type[ast.AST], str] = {
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitOr: "|",
    ast.BitAnd: "&",
    ast.BitXor: "^",
    ast.Invert: "~",
    ast.Not: "not",
}
"""How refused operators are written, for error messages."""

REFUSED_SYNTAX: Mapping[type[ast.AST], str] = {
    ast.Attribute: "attribute access is not allowed",
    ast.Subscript: "subscripts are not allowed",
    ast.Lambda: "lambda expressions are not allowed",
    ast.Compare: "comparisons are not allowed",
    ast.BoolOp: "boolean operators (and/or) are not allowed",
    ast.IfExp: "conditional expressions (x if c else y) are not allowed",
    ast.NamedExpr: "assignment expressions (:=) are not allowed",
    ast.Starred: "starred expressions are not allowed",
    ast.JoinedStr: "f-strings are not allowed",
    ast.FormattedValue: "f-strings are not allowed",
    ast.List: "lists are not allowed",
    ast.Tuple: "tuples are not allowed",
    ast.Set: "sets are not allowed",
    ast.Dict: "dicts are not allowed",
    ast.ListComp: "comprehensions are not allowed",
    ast.SetComp: "comprehensions are not allowed",
    ast.DictComp: "comprehensions are not allowed",
    ast.GeneratorExp: "generator expressions are not allowed",
    ast.Await: "await is not allowed",
    ast.Yield: "yield is not allowed",
    ast.YieldFrom: "yield is not allowed",
    ast.Slice: "slices are not allowed",
}
"""Messages for syntax that is recognised but refused."""

_OPEN_BRACKETS = "([{"
_CLOSE_BRACKETS = ")]}"
_PREVIEW_LENGTH = 40


class ExpressionError(ValueError):
    """A signal expression was refused.

    Attributes:
        text: the offending expression (``repr`` of it for non-strings).
        reason: a one-line explanation of why it was refused.
    """

    def __init__(self, text: object, reason: str) -> None:
        self.text: str = text if isinstance(text, str) else repr(text)
        self.reason: str = " ".join(reason.split())
        super().__init__(f"{_preview(text)}: {self.reason}")


def parse_expression(text: str, symbols: Mapping[str, casadi.SX]) -> casadi.SX:
    """Parse ``text`` into a CasADi SX expression.

    Args:
        text: the expression, e.g. ``"0.1*sin(0.5*t)"``.
        symbols: names usable in the expression; must contain ``"t"``.
            Values must be :class:`casadi.SX`.

    Returns:
        The expression as :class:`casadi.SX`.

    Raises:
        ExpressionError: if ``text`` is not a string or not an allowed
            expression.
        ValueError, TypeError: if ``symbols`` itself is malformed (a
            programming error of the caller, not of the study file).
    """
    _check_symbols(symbols)
    body = _parse(_check_text(text), text)
    return casadi.SX(_Converter(text, symbols).convert(body, 1))


def _preview(text: object) -> str:
    """Short one-line rendering of the offending input for messages."""
    if not isinstance(text, str):
        return repr(text)
    if len(text) <= _PREVIEW_LENGTH:
        return repr(text)
    return f"{text[:_PREVIEW_LENGTH]!r}... ({len(text)} characters)"


def _check_symbols(symbols: Mapping[str, casadi.SX]) -> None:
    """Validate the caller-supplied symbol table."""
    if "t" not in symbols:
        raise ValueError("symbols must contain 't'")
    for name, value in symbols.items():
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ValueError(f"symbol name {name!r} is not a valid identifier")
        if name.startswith("__") or name in CONSTANTS or name in FUNCTIONS:
            raise ValueError(f"symbol name {name!r} is reserved")
        if not isinstance(value, casadi.SX):
            raise TypeError(f"symbol {name!r} must be casadi.SX, got {type(value).__name__}")


def _check_text(text: object) -> str:
    """Refuse non-strings, blank, overlong and too deeply bracketed text.

    Returns the text stripped of surrounding whitespace.
    """
    if not isinstance(text, str):
        raise ExpressionError(text, f"expression must be a string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(text, f"expression is too long ({len(text)} > {MAX_LENGTH} characters)")
    if not text.strip():
        raise ExpressionError(text, "expression is empty")
    if _bracket_depth(text) > MAX_DEPTH:
        raise ExpressionError(text, f"expression is nested deeper than {MAX_DEPTH} levels")
    return text.strip()


def _bracket_depth(text: str) -> int:
    """Maximum nesting depth of brackets in ``text``."""
    depth = deepest = 0
    for char in text:
        if char in _OPEN_BRACKETS:
            depth += 1
            deepest = max(deepest, depth)
        elif char in _CLOSE_BRACKETS:
            depth -= 1
    return deepest


def _parse(stripped: str, text: str) -> ast.expr:
    """Parse to a syntax tree only (no code object is ever created)."""
    try:
        return ast.parse(stripped, mode="eval").body
    except SyntaxError as error:
        raise ExpressionError(text, _syntax_reason(error, stripped, text)) from None
    except ValueError as error:  # e.g. null bytes on some Python versions
        raise ExpressionError(text, f"invalid syntax ({error})") from None


def _syntax_reason(error: SyntaxError, stripped: str, text: str) -> str:
    """One-line description of a syntax error, positioned in the original text."""
    lead = text[: len(text) - len(text.lstrip())]
    lead_lines = lead.count("\n")
    line = error.lineno or 1
    lines = stripped.splitlines() or [""]
    column = error.offset if error.offset and error.offset > 0 else len(lines[min(line, len(lines)) - 1]) + 1
    if line == 1:
        column += len(lead) - (lead.rfind("\n") + 1)
    line += lead_lines
    where = f"column {column}" if "\n" not in text else f"line {line}, column {column}"
    detail = "" if error.msg == "invalid syntax" else f" ({error.msg})"
    return f"invalid syntax at {where}{detail}"


def _suggestion(name: str, allowed: list[str]) -> str:
    """'(did you mean ...?)' if something is close, else the allowed list."""
    close = difflib.get_close_matches(name, allowed, n=1)
    if close:
        return f"(did you mean {close[0]!r}?)"
    return f"(allowed: {', '.join(sorted(allowed))})"


class _Converter:
    """Walks a whitelisted syntax tree and builds the SX expression."""

    def __init__(self, text: str, symbols: Mapping[str, casadi.SX]) -> None:
        self._text = text
        self._symbols = symbols

    def convert(self, node: ast.expr, depth: int) -> casadi.SX:
        """Convert one node, refusing anything not whitelisted."""
        if depth > MAX_DEPTH:
            self._refuse(f"expression is nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            return self._name(node)
        if isinstance(node, ast.UnaryOp):
            return self._unary(node, depth)
        if isinstance(node, ast.BinOp):
            return self._binary(node, depth)
        if isinstance(node, ast.Call):
            return self._call(node, depth)
        self._refuse(REFUSED_SYNTAX.get(type(node), f"unsupported syntax ({type(node).__name__})"))

    def _refuse(self, reason: str) -> NoReturn:
        raise ExpressionError(self._text, reason)

    def _constant(self, node: ast.Constant) -> casadi.SX:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self._refuse(f"only numbers are allowed as literals, got {type(value).__name__} {value!r}")
        if not abs(value) <= MAX_LITERAL:  # also catches inf and nan
            self._refuse(f"number is too large (magnitude above {MAX_LITERAL:g})")
        return casadi.SX(float(value))

    def _name(self, node: ast.Name) -> casadi.SX:
        name = node.id
        if name.startswith("__"):
            self._refuse(f"dunder names are not allowed ({name!r})")
        if name in self._symbols:
            return self._symbols[name]
        if name in CONSTANTS:
            return casadi.SX(CONSTANTS[name])
        if name in FUNCTIONS:
            self._refuse(f"{name!r} is a function; call it as {name}(...)")
        allowed = sorted({*self._symbols, *CONSTANTS})
        self._refuse(f"unknown name {name!r} {_suggestion(name, allowed)}")

    def _unary(self, node: ast.UnaryOp, depth: int) -> casadi.SX:
        if isinstance(node.op, ast.UAdd):
            return self.convert(node.operand, depth + 1)
        if isinstance(node.op, ast.USub):
            return self._finite(-self.convert(node.operand, depth + 1), node)
        self._refuse(f"operator {OPERATOR_SPELLING.get(type(node.op), '?')!r} is not allowed")

    def _binary(self, node: ast.BinOp, depth: int) -> casadi.SX:
        combine = BINARY_OPERATORS.get(type(node.op))
        if combine is None:
            if isinstance(node.op, ast.BitXor):
                self._refuse("operator '^' is not allowed; use '**' for powers")
            self._refuse(f"operator {OPERATOR_SPELLING.get(type(node.op), '?')!r} is not allowed")
        left = self.convert(node.left, depth + 1)
        right = self.convert(node.right, depth + 1)
        return self._finite(combine(left, right), node)

    def _call(self, node: ast.Call, depth: int) -> casadi.SX:
        name = self._callee(node)
        function, arity = FUNCTIONS[name]
        if node.keywords:
            self._refuse(f"keyword arguments are not allowed (in call of {name!r})")
        if any(isinstance(arg, ast.Starred) for arg in node.args):
            self._refuse(f"starred arguments are not allowed (in call of {name!r})")
        if len(node.args) != arity:
            plural = "argument" if arity == 1 else "arguments"
            self._refuse(f"{name}() takes exactly {arity} {plural} (got {len(node.args)})")
        args = [self.convert(arg, depth + 1) for arg in node.args]
        return self._finite(function(*args), node)

    def _finite(self, value: casadi.SX, node: ast.expr) -> casadi.SX:
        """``value``, unless it is a constant that is not finite (nan, inf)."""
        if value.is_constant() and not math.isfinite(float(casadi.DM(value))):
            part = ast.get_source_segment(self._text.strip(), node) or ast.unparse(node)
            self._refuse(f"{part} is not a finite number ({float(casadi.DM(value))})")
        return value

    def _callee(self, node: ast.Call) -> str:
        """Name of an allowed function being called, or refuse."""
        if not isinstance(node.func, ast.Name):
            self._refuse("only calls of plain function names are allowed")
        name = node.func.id
        if name.startswith("__"):
            self._refuse(f"dunder names are not allowed ({name!r})")
        if name in FUNCTIONS:
            return name
        if name in self._symbols or name in CONSTANTS:
            self._refuse(f"{name!r} is not a function")
        self._refuse(f"unknown function {name!r} {_suggestion(name, sorted(FUNCTIONS))}")
