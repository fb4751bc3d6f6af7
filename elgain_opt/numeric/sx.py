"""SymPy -> CasADi SX translation with shared subexpressions.

:class:`SXTranslator` walks SymPy expression trees and builds CasADi ``SX`` graphs. Every
sub-tree is memoised by its (hashable, canonical) SymPy form, so a sub-expression that occurs
in many matrix entries -- ``cos(q2)`` in every entry of the paper's M, a partial angle sum in
every entry of a planar arm's C -- becomes one SX node and is computed once by the generated
code. :func:`to_sx` additionally runs :func:`sympy.cse` first, which also shares common
*subsets* of sums and products that memoisation alone cannot see.

Trigonometric functions of sums of angles are the bulk of robot models (planar arms have
``cos(q2 + q3 + q4)`` and friends). With ``expand_trig=True`` (default) the translator computes
``sin``/``cos`` of an angle sum from those of its parts by the addition theorems,
``sin(a + b) = sin a cos b + cos a sin b`` and ``cos(a + b) = cos a cos b - sin a sin b``,
so an n-link arm needs the ``sin``/``cos`` of the n joint angles only (n ``sincos`` calls instead
of one call per distinct angle sum). The rounding error this adds is a few ulp per addition
(measured against high-precision SymPy in the tests).

Supported nodes: Add, Mul, Pow (integer, rational, sqrt, general real exponents), Integer,
Rational, Float, pi, E, sin, cos, tan, asin, acos, atan, atan2, sinh, cosh, tanh, exp, log, Abs,
sign, and symbols given in the symbol table. Anything else raises
:class:`~elgain_opt.errors.UnsupportedExpression` naming the node.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import casadi as ca
import sympy as sp

from ..errors import UnsupportedExpression

__all__ = ["SUPPORTED_NODES", "SXTranslator", "to_sx"]

_UNARY: dict[type, Callable[[Any], Any]] = {
    sp.asin: ca.asin,
    sp.acos: ca.acos,
    sp.atan: ca.atan,
    sp.sinh: ca.sinh,
    sp.cosh: ca.cosh,
    sp.tanh: ca.tanh,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.Abs: ca.fabs,
    sp.sign: ca.sign,
}

SUPPORTED_NODES: tuple[str, ...] = (
    "Add", "Mul", "Pow", "Integer", "Rational", "Float", "pi", "E", "sin", "cos", "tan",
    "atan2", *sorted(f.__name__ for f in _UNARY), "Symbol",
)

# Integer multiples k*x of an angle inside sin/cos use the addition theorem up to this |k|;
# larger multiples call sin/cos directly (the recursion would cost more than the call).
_MAX_TRIG_MULTIPLE = 4


class SXTranslator:
    """Translate SymPy expressions to CasADi SX, sharing every repeated sub-tree.

    Parameters
    ----------
    symbols : mapping of sympy.Symbol to casadi.SX
        The free symbols allowed in the expressions and the (scalar) SX each stands for.
    expand_trig : bool
        Compute sin/cos of sums of angles by the addition theorems from the sin/cos of the
        summands (see the module docstring); ``False`` calls sin/cos on every distinct angle.

    Notes
    -----
    One translator keeps its memo for its lifetime, so translating M, C and g of one model
    with the same instance shares their common parts (the trig functions of the angles).

    Examples
    --------
    >>> import casadi as ca, sympy as sp
    >>> q1, q2 = sp.symbols("q1 q2")
    >>> x = ca.SX.sym("x", 2)
    >>> tr = SXTranslator({q1: x[0], q2: x[1]})
    >>> ca.Function("f", [x], [tr(sp.cos(q1 + q2))])([0.1, 0.2])
    DM(0.955336)
    """

    def __init__(self, symbols: Mapping[sp.Symbol, Any], *, expand_trig: bool = True):
        self._symbols = dict(symbols)
        self._expand_trig = expand_trig
        self._memo: dict[sp.Basic, Any] = {}
        self._sincos_memo: dict[sp.Basic, tuple[Any, Any]] = {}

    # ---- public ---------------------------------------------------------------------------
    def __call__(self, expr: Any) -> Any:
        """SX of one scalar expression."""
        return self._tr(sp.sympify(expr))

    def matrix(self, mat: Any) -> ca.SX:
        """SX matrix of a SymPy matrix (or anything ``sympy.Matrix`` accepts)."""
        mat = sp.Matrix(mat)
        out = ca.SX(mat.rows, mat.cols)
        for i in range(mat.rows):
            for j in range(mat.cols):
                out[i, j] = self._tr(mat[i, j])
        return out

    def bind(self, symbol: sp.Symbol, value: Any) -> None:
        """Make ``symbol`` stand for ``value`` (used for sympy.cse's replacement symbols)."""
        self._symbols[symbol] = value
        self._memo[symbol] = value

    # ---- internals ------------------------------------------------------------------------
    def _tr(self, e: sp.Basic) -> Any:
        hit = self._memo.get(e)
        if hit is not None:
            return hit
        out = self._translate(e)
        self._memo[e] = out
        return out

    def _translate(self, e: sp.Basic) -> Any:
        if e.is_Symbol:
            if e in self._symbols:
                return self._symbols[e]
            raise UnsupportedExpression(
                "expression", "only the model's coordinates, velocities and parameters",
                f"unknown symbol {e}", hint="substitute its value or declare it a parameter",
            )
        if e.is_Number or e.is_NumberSymbol:
            if e.is_real is False or not e.is_finite:
                raise UnsupportedExpression("expression", "finite real numbers", str(e))
            return float(e)
        if e.is_Add:
            terms = [self._tr(a) for a in e.args]
            acc = terms[0]
            for t in terms[1:]:
                acc = acc + t
            return acc
        if e.is_Mul:
            return self._mul(e)
        if e.is_Pow:
            return self._pow(e)
        func = e.func
        if func in (sp.sin, sp.cos):
            s, c = self._sincos(e.args[0])
            return s if func is sp.sin else c
        if func is sp.tan:
            s, c = self._sincos(e.args[0])
            return s / c
        if func is sp.atan2:
            return ca.atan2(self._tr(e.args[0]), self._tr(e.args[1]))
        if func in _UNARY and len(e.args) == 1:
            return _UNARY[func](self._tr(e.args[0]))
        name = getattr(func, "__name__", type(e).__name__)
        hint = (f"rewrite {name}(...) in terms of supported functions"
                if isinstance(e, sp.Function) else "only real-valued expressions are supported")
        raise UnsupportedExpression(
            "expression", f"nodes among {', '.join(SUPPORTED_NODES)}", f"{name} in {e}",
            hint=hint,
        )

    def _mul(self, e: sp.Mul) -> Any:
        coeff, rest = e.as_coeff_Mul()
        factors = [self._tr(a) for a in sp.Mul.make_args(rest)]
        acc = factors[0]
        for f in factors[1:]:
            acc = acc * f
        if coeff == -1:
            return -acc
        if coeff != 1:
            return self._tr(coeff) * acc  # via _tr: rejects zoo, nan
        return acc

    def _pow(self, e: sp.Pow) -> Any:
        base, ex = e.args
        if ex.is_Integer:
            k = int(ex)
            if k < 0:
                return 1.0 / self._tr(sp.Pow(base, -k, evaluate=False) if k != -1 else base)
            return self._int_pow(self._tr(base), k)
        if ex.is_Rational:
            p, q = int(ex.p), int(ex.q)
            if q == 2:
                root = ca.sqrt(self._tr(base))
                if p == 1:
                    return root
                if p == -1:
                    return 1.0 / root
                whole = self._int_pow(self._tr(base), abs(p) // 2)
                val = whole * root
                return val if p > 0 else 1.0 / val
            return ca.power(self._tr(base), float(ex))
        if ex.is_Number or ex.is_NumberSymbol:
            return ca.power(self._tr(base), float(ex))
        if base is sp.E:
            return ca.exp(self._tr(ex))
        return ca.power(self._tr(base), self._tr(ex))

    @staticmethod
    def _int_pow(x: Any, k: int) -> Any:
        if k == 0:
            return 1.0
        if k == 1:
            return x
        # binary exponentiation: x**k in O(log k) multiplications, never a libm pow() call
        half = SXTranslator._int_pow(x, k // 2)
        sq = half * half
        return sq * x if k % 2 else sq

    def _sincos(self, arg: sp.Basic) -> tuple[Any, Any]:
        hit = self._sincos_memo.get(arg)
        if hit is not None:
            return hit
        out = self._sincos_new(arg)
        self._sincos_memo[arg] = out
        return out

    def _sincos_new(self, arg: sp.Basic) -> tuple[Any, Any]:
        if arg.is_Number or arg.is_NumberSymbol:
            return math.sin(float(arg)), math.cos(float(arg))
        if self._expand_trig:
            if arg.is_Add:
                # Split off the last summand: sums of consecutive joint angles then reuse the
                # sin/cos of their prefix (q2+q3+q4 = (q2+q3) + q4).
                head = sp.Add(*arg.args[:-1])
                sa, ca_ = self._sincos(head)
                sb, cb = self._sincos(arg.args[-1])
                return sa * cb + ca_ * sb, ca_ * cb - sa * sb
            coeff, rest = arg.as_coeff_Mul()
            if coeff == -1:
                s, c = self._sincos(rest)
                return -s, c
            if coeff.is_Integer and 2 <= abs(int(coeff)) <= _MAX_TRIG_MULTIPLE:
                k = int(coeff)
                s1, c1 = self._sincos(rest if k > 0 else -rest)
                s, c = s1, c1
                for _ in range(abs(k) - 1):
                    s, c = s * c1 + c * s1, c * c1 - s * s1
                return s, c
        x = self._tr(arg)
        return ca.sin(x), ca.cos(x)


def to_sx(exprs: Iterable[Any], symbols: Mapping[sp.Symbol, Any], *, cse: bool = True,
          expand_trig: bool = True) -> list[Any]:
    """Translate several SymPy expressions at once, sharing their common subexpressions.

    Parameters
    ----------
    exprs : iterable of sympy expressions or matrices
        Matrices come back as SX matrices of the same shape, scalars as SX scalars.
    symbols : mapping of sympy.Symbol to casadi.SX
        Free symbols and what they stand for.
    cse : bool
        Run :func:`sympy.cse` over all expressions first (shares sub-sums and sub-products
        across entries; the memo shares identical sub-trees in any case).
    expand_trig : bool
        See :class:`SXTranslator`.

    Raises
    ------
    UnsupportedExpression
        For a node outside :data:`SUPPORTED_NODES`, naming it.
    """
    items = [sp.Matrix(e) if isinstance(e, sp.MatrixBase) else sp.sympify(e) for e in exprs]
    tr = SXTranslator(symbols, expand_trig=expand_trig)
    if cse:
        taken = {s.name for it in items for s in it.free_symbols}
        fresh = (sp.Symbol(name) for name in (f"_cse{i}" for i in itertools.count())
                 if name not in taken)
        # Trig atoms are translated first and hidden from sympy.cse: cse would otherwise pull
        # partial angle sums out of their arguments (cos(x0 + q4)) and defeat the addition
        # theorems that share sin/cos across angle sums.
        atoms = sorted(set().union(*(it.atoms(sp.sin, sp.cos, sp.tan) for it in items)),
                       key=sp.default_sort_key)
        hide = {}
        for atom in atoms:
            sym = next(fresh)
            tr.bind(sym, tr(atom))
            hide[atom] = sym
        items = [it.xreplace(hide) for it in items]
        replacements, reduced = sp.cse(items, symbols=fresh, order="none")
        for sym, sub in replacements:
            tr.bind(sym, tr(sub))
    else:
        reduced = items
    return [tr.matrix(r) if isinstance(r, sp.MatrixBase) else tr(r) for r in reduced]

