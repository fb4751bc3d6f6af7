"""Model files (TOML): a robot described by its energies or Lagrangian (docs/architecture.md).

::

    [model]
    name = "rp_arm"
    coordinates = ["q1", "q2"]
    kinetic = "0.5*(m1*L1**2/3 + m2*q2**2)*q1_dot**2 + 0.5*m2*q2_dot**2"   # or lagrangian = "..."
    potential = "(m1*L1/2 + m2*q2)*g*sin(q1)"
    [model.parameters]
    m1 = 2.5
    [model.ranges]
    q2 = [0.2, 1.5]

Velocities are named ``<coordinate>_dot``; ranges default to [-pi, pi] and may be numbers or
expressions such as ``"-pi/2"``. Expressions are parsed with a fixed table of functions so that
a name SymPy would otherwise read as a constant (``I``, ``E``, ``S``, ``N``, ...) is a symbol
and unknown names are reported instead of silently meaning something else.
"""

from __future__ import annotations

import io
import tokenize
import tomllib
from pathlib import Path
from typing import Any

import sympy as sp
from sympy.parsing.sympy_parser import (
    auto_number,
    factorial_notation,
    parse_expr,
)

from ..errors import Problems, ValidationError
from .euler_lagrange import EulerLagrangeModel

__all__ = ["FUNCTIONS", "load_model_file", "model_from_toml", "parse_expression", "read_toml"]

#: Functions and constants allowed in model-file expressions.
FUNCTIONS: dict[str, Any] = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "asin": sp.asin, "acos": sp.acos,
    "atan": sp.atan, "atan2": sp.atan2, "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh,
    "exp": sp.exp, "log": sp.log, "sqrt": sp.sqrt, "abs": sp.Abs, "Abs": sp.Abs,
    "sign": sp.sign, "pi": sp.pi,
}

_ALLOWED_KEYS = {
    "model": {"name", "coordinates", "kinetic", "potential", "lagrangian", "parameters",
              "ranges", "description", "torque_limits"},
}


def parse_expression(text: Any, field: str, extra: dict[str, Any] | None = None) -> sp.Expr:
    """Parse one expression; every name not in :data:`FUNCTIONS` becomes a real Symbol.

    Raises
    ------
    ValidationError
        Naming ``field`` when the text is not a valid expression.
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return sp.Rational(repr(float(text))) if isinstance(text, float) else sp.Integer(text)
    if not isinstance(text, str):
        raise ValidationError(field, "an expression as a string", text)
    text = " ".join(text.split())  # multi-line TOML strings: newlines are spaces here
    local: dict[str, Any] = dict(FUNCTIONS)
    try:
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.NAME and tok.string not in local:
                local[tok.string] = sp.Symbol(tok.string, real=True)
    except (tokenize.TokenError, IndentationError, SyntaxError) as exc:
        raise ValidationError(field, "a valid expression", text, hint=str(exc)) from None
    if extra:
        local.update(extra)
    # auto_number turns literals into Integer('2') / Float('0.5'): read decimals exactly.
    numbers = {"Integer": sp.Integer, "Float": lambda s, *_: sp.Rational(s),
               "Rational": sp.Rational}
    try:
        expr = parse_expr(text, local_dict=local,
                          global_dict={"__builtins__": {}, **numbers, **local},
                          transformations=(auto_number, factorial_notation), evaluate=True)
    except Exception as exc:  # SymPy raises many types for malformed text
        raise ValidationError(field, "a valid expression", text,
                              hint=f"{type(exc).__name__}: {exc}") from None
    if not isinstance(expr, sp.Expr):
        raise ValidationError(field, "an algebraic expression", text)
    return expr


def model_from_toml(data: dict[str, Any], *, source: str = "") -> EulerLagrangeModel:
    """Build a model from parsed TOML data (the ``[model]`` table)."""
    if not isinstance(data, dict) or "model" not in data:
        raise ValidationError("model", "a [model] table", sorted(data) if data else "nothing")
    unknown_top = sorted(set(data) - {"model"})
    if unknown_top:
        raise ValidationError(unknown_top[0], "only a [model] table in a model file",
                              unknown_top[0])
    m = data["model"]
    problems = Problems()
    for key in sorted(set(m) - _ALLOWED_KEYS["model"]):
        problems.add(f"model.{key}", f"one of {sorted(_ALLOWED_KEYS['model'])}", key,
                     hint="unknown key")
    coords = m.get("coordinates")
    if (not isinstance(coords, list) or not coords
            or not all(isinstance(c, str) for c in coords)):
        problems.add("model.coordinates", "a non-empty list of coordinate names", coords)
    has_l = "lagrangian" in m
    has_tv = "kinetic" in m or "potential" in m
    if has_l and has_tv:
        problems.add("model", "either lagrangian or kinetic + potential, not both",
                     "both given")
    elif not has_l and not ("kinetic" in m and "potential" in m):
        missing = [k for k in ("kinetic", "potential") if k not in m]
        problems.add(f"model.{missing[0] if missing else 'lagrangian'}",
                     "lagrangian, or kinetic and potential", "missing")
    params = m.get("parameters", {})
    if not isinstance(params, dict):
        problems.add("model.parameters", "a table of name = number", params)
        params = {}
    for k, v in params.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            problems.add(f"model.parameters.{k}", "a number", v)
    ranges = m.get("ranges")
    if ranges is not None and not isinstance(ranges, dict):
        problems.add("model.ranges", "a table of coordinate = [low, high]", ranges)
    problems.raise_if_any()

    names = list(coords)
    for i, c in enumerate(names):
        if names.index(c) != i:
            raise ValidationError(f"model.coordinates[{i}]", "each coordinate listed once", c,
                                  hint=f"'{c}' is listed twice")
        if not c.isidentifier():
            raise ValidationError(f"model.coordinates[{i}]", "a valid identifier", c)
    q = [sp.Symbol(c, real=True) for c in names]
    qd = [sp.Symbol(f"{c}_dot", real=True) for c in names]
    range_exprs = None
    if ranges:
        range_exprs = {}
        for key, pair in ranges.items():
            if key not in names:
                problems.add(f"model.ranges.{key}", f"a coordinate among {names}", key)
                continue
            if not isinstance(pair, list) or len(pair) != 2:
                problems.add(f"model.ranges.{key}", "a pair [low, high]", pair)
                continue
            try:
                range_exprs[key] = [parse_expression(v, f"model.ranges.{key}") for v in pair]
            except ValidationError as exc:
                problems.extend(exc)
        problems.raise_if_any()

    known = {s.name for s in (*q, *qd)} | set(params)

    def parsed(key: str) -> sp.Expr:
        expr = parse_expression(m[key], f"model.{key}")
        unknown = sorted(s.name for s in expr.free_symbols if s.name not in known)
        if unknown:
            hint = "declare them in [model.parameters]"
            missing_dots = [u for u in unknown if u.endswith("_dot")]
            if missing_dots:
                hint = (f"velocities are named <coordinate>_dot; {missing_dots[0]} is not the "
                        f"velocity of a listed coordinate")
            problems.add(f"model.{key}", "only coordinates, <coordinate>_dot velocities and "
                         "declared parameters", f"unknown symbol(s) {', '.join(unknown)}",
                         hint=hint)
        return expr

    exprs = {k: parsed(k) for k in ("lagrangian", "kinetic", "potential") if k in m}
    problems.raise_if_any()
    if "kinetic" in exprs and not (exprs["kinetic"].free_symbols & set(qd)):
        raise ValidationError("model.kinetic", "an energy in the velocities <coordinate>_dot",
                              m["kinetic"], hint="no velocity symbol appears in it")
    kwargs = dict(parameters=params or None, ranges=range_exprs,
                  name=str(m.get("name", Path(source).stem if source else "model")),
                  source=source, description=str(m.get("description", "")))
    if "torque_limits" in m:
        tl = m["torque_limits"]
        if (not isinstance(tl, list) or len(tl) != len(q)
                or not all(isinstance(v, (int, float)) and v > 0 for v in tl)):
            raise ValidationError("model.torque_limits", f"{len(q)} positive numbers", tl)
        kwargs["torque_limits"] = tuple(float(v) for v in tl)
    if "lagrangian" in exprs:
        return EulerLagrangeModel.from_lagrangian(exprs["lagrangian"], q, qd, **kwargs)
    return EulerLagrangeModel.from_energies(exprs["kinetic"], exprs["potential"], q, qd,
                                            **kwargs)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse a TOML file; errors name ``what`` (e.g. "model file") and the path."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValidationError(what, "a readable TOML file", str(p), hint=exc.strerror) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError(what, "valid TOML", str(p), hint=str(exc)) from None


def load_model_file(path: str | Path) -> EulerLagrangeModel:
    """Read a TOML model file (the format above; docs/architecture.md, "Model files")."""
    return model_from_toml(read_toml(path, "model file"), source=str(path))
