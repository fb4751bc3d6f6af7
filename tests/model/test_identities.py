import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from elgain_opt.model.identities import exact_number, lambdify_numpy, prove_zero

a, b, c = sp.symbols("a b c", real=True)


@pytest.mark.parametrize("expr", [
    sp.sin(a) ** 2 + sp.cos(a) ** 2 - 1,
    sp.cos(a - b) - sp.cos(a) * sp.cos(b) - sp.sin(a) * sp.sin(b),
    sp.sin(2 * a) - 2 * sp.sin(a) * sp.cos(a),
    (c * sp.sin(a + b)) ** 2 + (c * sp.cos(a + b)) ** 2 - c**2,
])
def test_trig_identities_are_proved(expr):
    verdict = prove_zero(expr)
    assert verdict.proved and verdict.method == "trig-polynomial reduction"


@pytest.mark.parametrize("expr", [
    sp.sin(a),
    sp.sin(a) ** 2 - sp.cos(a) ** 2,
    sp.Integer(3),
    sp.cos(a + b) - sp.cos(a) * sp.cos(b),
])
def test_non_identities_are_not_proved(expr):
    verdict = prove_zero(expr)
    assert not verdict.proved
    assert verdict.residual != 0


def test_residual_is_expressed_in_original_functions():
    verdict = prove_zero(sp.sin(a) + sp.cos(a + b))
    assert verdict.residual.has(sp.sin(a))
    assert not any(isinstance(s, sp.Dummy) for s in verdict.residual.free_symbols)


def test_non_polynomial_falls_back_and_says_so():
    verdict = prove_zero(sp.sqrt(a**2) - a)
    assert not verdict.proved and verdict.method == "not proved"


def test_exact_number_reads_shortest_decimal():
    assert exact_number(0.1) == sp.Rational(1, 10)
    assert exact_number(9.81) == sp.Rational(981, 100)
    assert exact_number(3) == 3 and exact_number(Fraction(1, 3)) == sp.Rational(1, 3)
    with pytest.raises(TypeError):
        exact_number(True)


x_, y_ = sp.symbols("x y", real=True)


@pytest.mark.parametrize("expr", [
    sp.Rational(3, 7) * sp.sin(x_) + sp.cos(y_) * x_, sp.sqrt(x_**2 + 1), sp.Abs(x_ - y_),
    sp.Piecewise((x_, x_ < 0), (y_, True)), sp.Heaviside(x_), sp.exp(x_) * sp.log(1 + y_**2),
    sp.pi * x_, sp.Max(x_, y_), sp.Min(x_, y_, 1), sp.sign(x_), sp.atan2(y_, x_), sp.tan(x_),
    sp.Matrix([[sp.cos(x_) + 2, 1], [0, x_ * y_]]), [sp.sin(x_), sp.Integer(5)],
    sp.Float("1.5") * x_ + sp.floor(y_), sp.cosh(y_) - sp.asin(x_ / 10),
])
@pytest.mark.parametrize("cse", [False, True])
def test_lambdify_numpy_matches_sympy_lambdify(expr, cse):
    """The same printed code as lambdify(..., "numpy"): equal values at every point, on
    floats and on arrays."""
    ours = lambdify_numpy([x_, y_], expr, cse=cse)
    stock = sp.lambdify([x_, y_], expr, "numpy", cse=cse)
    pts = np.random.default_rng(3).uniform(-2, 2, (40, 2))
    for p in pts:
        np.testing.assert_array_equal(np.asarray(ours(*p), dtype=float),
                                      np.asarray(stock(*p), dtype=float))
    if not isinstance(expr, (list, sp.MatrixBase)):
        np.testing.assert_array_equal(ours(pts[:, 0], pts[:, 1]), stock(pts[:, 0], pts[:, 1]))


def test_lambdify_numpy_does_not_star_import_numpy():
    """The point of the helper: numpy's lazily loaded submodules stay unloaded."""
    code = ("import sys, sympy as sp; from elgain_opt.model.identities import lambdify_numpy; "
            "x = sp.Symbol('x'); f = lambdify_numpy([x], sp.Matrix([[sp.cos(x), x**2]])); "
            "assert f(0.5).shape == (1, 2); "
            "print(sorted(m for m in ('numpy.f2py', 'numpy.testing', 'numpy.ma') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
