"""Exact zero tests for the symbolic identities the method relies on.

Most expressions in robot models are polynomials in sines and cosines of joint angles (and in
prismatic coordinates). For those, ``expr == 0`` is decided exactly: expand the trigonometric
functions of sums, replace each ``sin(q_i)``, ``cos(q_i)`` by fresh symbols ``s_i``, ``c_i`` and
reduce the polynomial modulo ``s_i**2 + c_i**2 - 1``. These generators form a Groebner basis
(their leading monomials are pairwise coprime), so the remainder is zero exactly when the
identity holds. Anything else falls back to :func:`sympy.simplify`, and a verdict that could not
be proved says so.

:func:`lambdify_numpy` is the model stage's numpy evaluator of SymPy expressions (the numeric
sampling of the checks, and of the reference's expressions in the simulate stage).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import sympy as sp

__all__ = ["ZeroVerdict", "exact_diff", "exact_number", "lambdify_numpy", "prove_zero"]


def exact_number(value: object) -> sp.Expr:
    """Return ``value`` as an exact SymPy number.

    Floats are read through their shortest round-trip decimal (``repr``), so ``0.1`` becomes
    ``1/10`` and ``9.81`` becomes ``981/100``: printed model data stay exact and symbolic
    identities such as ``Mdot = C + C^T`` cancel exactly instead of to 1e-16.
    """
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, bool):
        raise TypeError("booleans are not numbers")
    if isinstance(value, int):
        return sp.Integer(value)
    if isinstance(value, Fraction):
        return sp.Rational(value.numerator, value.denominator)
    return sp.Rational(repr(float(value)))


def lambdify_numpy(args: Sequence[sp.Symbol], expr: Any, *, cse: bool = False
                   ) -> Callable[..., Any]:
    """``sympy.lambdify(args, expr, "numpy", cse=cse)`` without its ``from numpy import *``.

    The generated code is the same (SymPy's :class:`~sympy.printing.numpy.NumPyPrinter`, as
    ``modules="numpy"`` selects), and every numpy function it calls is imported by name, as
    the printer records them. What is left out is the star import that ``modules="numpy"``
    does once per process to fill its namespace: with numpy 2 that import loads every
    submodule numpy exports lazily (``f2py``, ``testing``, ``ma``, ``polynomial``, ...),
    about 0.15 s of the start-up of ``elgain design``, for names the printed code never uses.

    Parameters
    ----------
    args : sequence of sympy.Symbol
        The arguments of the function, in order.
    expr : sympy expression, matrix or list of them
        What it returns (a matrix as a numpy array, a list as a list).
    cse : bool
        Evaluate common subexpressions once (``sympy.cse``), as ``lambdify``'s option.

    Returns
    -------
    callable
        ``f(*values)`` on floats or numpy arrays.
    """
    from sympy.printing.numpy import NumPyPrinter

    # the settings lambdify itself gives the printer it picks for modules="numpy"
    printer = NumPyPrinter({"fully_qualified_modules": False, "inline": True,
                            "allow_unknown_functions": True, "user_functions": {}})
    # {"I": 1j}: the one default of lambdify's numpy namespace the printer does not import
    # docstring_limit=0: no str(expr) for the docstring (printing a 7-link arm's M again,
    # its terms sorted, for text nobody reads)
    return sp.lambdify(list(args), expr, modules=[{"I": 1j}], printer=printer, cse=cse,
                       docstring_limit=0)


def exact_diff(expr: sp.Expr, s: sp.Symbol) -> sp.Expr:
    """d expr / d s, the same expression as ``sp.diff(expr, s)``, by the product rule on
    the terms of an expanded trigonometric polynomial; ``sp.diff`` for anything else.

    A model's M, C and g after expansion are sums of terms c * f_1 * ... * f_m with c a
    Rational and each f a symbol, an integer power of one, or sin/cos of a linear
    combination of symbols with Rational coefficients. For those, term by term:
    (prod f)' = sum_i (prod_{j != i} f_j) f_i' with s' = 1, (s**p)' = p s**(p - 1),
    sin(a)' = a_s cos(a), cos(a)' = -a_s sin(a) (a_s the coefficient of s in a). These are
    the products and sums SymPy's own ``diff`` forms (its product and chain rules), and
    SymPy's ``Mul``/``Add`` constructors put any product and sum of the same factors and
    terms in one canonical form, so the result is the same expression -- built without
    SymPy's derivative dispatch, which a 7-link planar arm's ~500 entry derivatives spent
    ~0.4 s in. Any other term (a quotient, sqrt, a nonlinear argument, ...) sends the whole
    expression to ``sp.diff``.
    """
    if not expr.has(s):
        return sp.Integer(0)
    out = []
    for term in sp.Add.make_args(expr):
        if not term.has(s):
            continue
        c, rest = term.as_coeff_Mul()
        if not c.is_Rational:
            return sp.diff(expr, s)
        factors = sp.Mul.make_args(rest)
        for i, f in enumerate(factors):
            if not f.has(s):
                continue
            d = _factor_diff(f, s)
            if d is None:
                return sp.diff(expr, s)
            out.append(sp.Mul(c, *factors[:i], d, *factors[i + 1:]))
    return sp.Add(*out)


def _factor_diff(f: sp.Expr, s: sp.Symbol) -> sp.Expr | None:
    """f' for f = s, s**p (integer p) or sin/cos of a Rational-linear argument; None else."""
    if f == s:
        return sp.Integer(1)
    if f.is_Pow and f.base == s and f.exp.is_Integer:
        return f.exp * s ** (f.exp - 1)
    if isinstance(f, (sp.sin, sp.cos)):
        a = f.args[0]
        coeff = sp.Integer(0)
        for t in sp.Add.make_args(a):
            tc, tr = t.as_coeff_Mul()
            if not tc.is_Rational or not (tr.is_Symbol or tr == 1):
                return None
            if tr == s:
                coeff += tc
        if coeff == 0:
            return None  # has(s) but not linearly: not this form
        return coeff * sp.cos(a) if isinstance(f, sp.sin) else -coeff * sp.sin(a)
    return None


@dataclass(frozen=True)
class ZeroVerdict:
    """Outcome of :func:`prove_zero`.

    Attributes
    ----------
    proved : bool
        True when the expression was shown to be identically zero.
    method : str
        ``"trig-polynomial reduction"``, ``"simplify"`` or ``"not proved"``.
    residual : sympy.Expr
        What was left (zero when proved).
    """

    proved: bool
    method: str
    residual: sp.Expr

    def __bool__(self) -> bool:
        return self.proved


def _trig_polynomial(expr: sp.Expr) -> tuple[sp.Expr, list[sp.Symbol], list[sp.Expr], dict] | None:
    """Rewrite ``expr`` as a polynomial in s_i, c_i and the remaining symbols, or None."""
    expr = sp.expand_trig(sp.expand(expr))
    trig_args = set()
    for f in expr.atoms(sp.sin, sp.cos):
        arg = f.args[0]
        if not arg.is_Symbol:
            return None
        trig_args.add(arg)
    replacements = {}
    ideal = []
    gens: list[sp.Symbol] = []
    for a in sorted(trig_args, key=sp.default_sort_key):
        s, c = sp.Dummy(f"s_{a}"), sp.Dummy(f"c_{a}")
        replacements[sp.sin(a)] = s
        replacements[sp.cos(a)] = c
        ideal.append(s**2 + c**2 - 1)
        gens.extend([s, c])
    poly_expr = sp.expand(expr.xreplace(replacements))
    others = sorted(poly_expr.free_symbols - set(gens), key=sp.default_sort_key)
    back = {v: k for k, v in replacements.items()}
    if not gens and not others:
        return poly_expr, [], [], back
    try:
        sp.Poly(poly_expr, *(gens + others))
    except sp.PolynomialError:
        return None
    return poly_expr, gens + others, ideal, back


def prove_zero(expr: sp.Expr) -> ZeroVerdict:
    """Decide whether ``expr`` is identically zero.

    Parameters
    ----------
    expr : sympy.Expr
        Expression in joint coordinates, velocities, gains and other symbols.

    Returns
    -------
    ZeroVerdict
        ``proved`` is exact for trigonometric polynomials; for other expressions it relies on
        :func:`sympy.simplify` and reports ``"not proved"`` when that leaves a remainder.
    """
    expr = sp.sympify(expr)
    if expr == 0:
        return ZeroVerdict(True, "trig-polynomial reduction", sp.Integer(0))
    rewritten = _trig_polynomial(expr)
    if rewritten is not None:
        poly_expr, gens, ideal, back = rewritten
        if poly_expr == 0:
            return ZeroVerdict(True, "trig-polynomial reduction", sp.Integer(0))
        if not gens:
            return ZeroVerdict(False, "trig-polynomial reduction", poly_expr.xreplace(back))
        if ideal:
            _, remainder = sp.reduced(poly_expr, ideal, *gens, order="lex")
        else:
            remainder = poly_expr
        remainder = sp.expand(remainder).xreplace(back)
        return ZeroVerdict(remainder == 0, "trig-polynomial reduction", remainder)
    residual = sp.simplify(expr)
    if residual == 0:
        return ZeroVerdict(True, "simplify", sp.Integer(0))
    return ZeroVerdict(False, "not proved", residual)
