"""Numbers at the boundary: the one parser of numbers, lists of numbers and whole numbers.

Every numeric option of the CLI and every spec-file field that takes "numbers or expressions of
numbers" (``"sqrt(5e-3)"``, ``"2*pi"``, ``"-1/3"``) goes through :func:`number`,
:func:`numbers` or :func:`whole`, so a value is read, checked and reported the same way
everywhere: a :class:`~elgain_opt.errors.ValidationError` naming the field, what was expected
and what was received.

An expression is read by Python's own parser (:mod:`ast`) and evaluated in floating point over
a fixed table of functions (:data:`FUNCTIONS`) and the constant ``pi``; nothing else in the text
can run, and no SymPy import is needed to read a number.

Fields are named the Python way: ``kp[1]`` is the second entry of ``kp`` (0-based). The CLI
renders the same fields its own way, ``--kp (joint 2)`` (:mod:`elgain_opt.cli._common`).
"""

from __future__ import annotations

import ast
import math
import numbers as _numbers
from collections.abc import Callable, Sequence
from typing import Any, Literal

from .errors import ValidationError

__all__ = ["FUNCTIONS", "Check", "number", "numbers", "split_list", "whole"]

#: What a number must be: any finite number, a positive one, or one >= 0.
Check = Literal["any", "positive", "nonnegative"]

#: The functions an expression of numbers may call (the model files' table, in floats).
FUNCTIONS: dict[str, Callable[..., float]] = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos,
    "atan": math.atan, "atan2": math.atan2, "sinh": math.sinh, "cosh": math.cosh,
    "tanh": math.tanh, "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "abs": abs,
    "Abs": abs,
}
_CONSTANTS = {"pi": math.pi}
_BINARY: dict[type, Callable[[float, float], float]] = {
    ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a ** b,
}


class _NotANumber(Exception):
    """The text is not an expression of numbers (the message says why)."""


def _evaluate(node: ast.AST) -> float:
    if isinstance(node, ast.Expression):
        return _evaluate(node.body)
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise _NotANumber(f"{node.value!r} is not a number")
        return float(node.value)  # floats throughout: 10**10**10 overflows, it is not computed
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _evaluate(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        return _BINARY[type(node.op)](_evaluate(node.left), _evaluate(node.right))
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitXor):
        raise _NotANumber("'^' is not a power here; write '**'")
    if isinstance(node, ast.Name):
        if node.id in _CONSTANTS:
            return _CONSTANTS[node.id]
        raise _NotANumber(f"unknown name '{node.id}'; only numbers, pi and functions such "
                          "as sqrt")
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id in FUNCTIONS and not node.keywords):
        return float(FUNCTIONS[node.func.id](*(_evaluate(a) for a in node.args)))
    raise _NotANumber(f"'{ast.unparse(node)}' is not an expression of numbers")


def _value(value: Any) -> float:
    """The float a value stands for; raises _NotANumber, or ValueError for a bad literal."""
    if isinstance(value, bool):
        raise _NotANumber("a truth value is not a number")
    if isinstance(value, _numbers.Real):  # int, float, numpy scalars, Fraction
        return float(value)
    if not isinstance(value, str):
        raise _NotANumber(f"a {type(value).__name__} is not a number")
    text = " ".join(value.split())
    try:
        return float(text)  # the common case, without building a syntax tree
    except ValueError:
        pass
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise _NotANumber(f"not an expression ({exc.msg})") from None
    try:
        return _evaluate(tree)
    except (ArithmeticError, ValueError, TypeError) as exc:
        raise _NotANumber(f"{type(exc).__name__}: {exc}") from None


def _expected(check: Check, what: str, finite: bool = False) -> str:
    """``a positive number``, ``a finite number >= 0``, ``a positive controller period [s]``."""
    words = ["a"] + (["finite"] if finite else []) + (["positive"] if check == "positive" else [])
    return " ".join([*words, what]) + (" >= 0" if check == "nonnegative" else "")


def number(value: Any, field: str, check: Check = "any", what: str = "number") -> float:
    """One finite number: a number, or a string with a number or an expression of numbers.

    Parameters
    ----------
    value : object
        ``2``, ``0.5``, ``"1e-3"``, ``"sqrt(5e-3)"``, ``"-pi/2"``; not a bool.
    field : str
        Name of the input, for the error (``"--dt"``, ``"spec.period"``, ``"kp[1]"``).
    check : {"any", "positive", "nonnegative"}
        What the number must be besides finite.
    what : str
        The quantity, for the message: ``"controller period [s]"`` gives ``expected a positive
        controller period [s]``.

    Raises
    ------
    ValidationError
        ``field: expected a positive number, received -1`` (``a finite ...`` for nan, inf).

    Examples
    --------
    >>> number("sqrt(4e-2)", "noise")
    0.2
    >>> number("-2*pi", "q0") == -2 * math.pi
    True
    """
    expected = _expected(check, what)
    try:
        x = _value(value)
    except _NotANumber as exc:
        reason = str(exc)
        hint = None if reason.startswith(("a ", "not an expression")) else reason
        raise ValidationError(field, expected, value, hint=hint) from None
    if not math.isfinite(x):
        raise ValidationError(field, _expected(check, what, finite=True), value)
    if (check == "positive" and x <= 0) or (check == "nonnegative" and x < 0):
        raise ValidationError(field, expected, value)
    return x


def split_list(text: str) -> list[str]:
    """Split ``"1, 2, atan2(1, 2)"`` at its top-level commas (not those inside parentheses)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def numbers(value: Any, field: str, *, n: int | None = None, check: Check = "any",
            broadcast: bool = False) -> list[float]:
    """A list of numbers: ``"15,15"``, ``"sqrt(2), 1"``, a sequence, or one number.

    Entry ``i`` is reported as ``field[i]``. With ``n``, exactly n entries are expected, or one
    that ``broadcast`` repeats n times.

    Raises
    ------
    ValidationError
        For an empty list, a wrong count or a bad entry (each naming the field).
    """
    if isinstance(value, str):
        items: Sequence[Any] = [] if not value.strip() else split_list(value)
        listing = "comma-separated numbers"
    elif isinstance(value, Sequence) or hasattr(value, "tolist"):
        items = value.tolist() if hasattr(value, "tolist") else list(value)
        items = items if isinstance(items, list) else [items]
        listing = "numbers"
    else:
        items, listing = [value], "numbers"
    if not items:
        raise ValidationError(field, f"a list of {listing}", value)
    out = [number(v, f"{field}[{i}]", check) for i, v in enumerate(items)]
    if n is not None:
        if broadcast and len(out) == 1:
            return out * n
        if len(out) != n:
            count = f"1 or {n}" if broadcast and n != 1 else f"{n}"
            raise ValidationError(field, f"{count} {listing}", f"{len(out)}: {value}")
    return out


def whole(value: Any, field: str, minimum: int = 0) -> int:
    """A whole number >= ``minimum`` (an int, or a string of digits such as ``"10"``)."""
    expected = f"a whole number >= {minimum}"
    if isinstance(value, bool):
        raise ValidationError(field, expected, value)
    if isinstance(value, _numbers.Integral):
        v = int(value)
    else:
        try:
            v = int(str(value).strip())
        except ValueError:
            raise ValidationError(field, expected, value) from None
    if v < minimum:
        raise ValidationError(field, expected, value)
    return v
