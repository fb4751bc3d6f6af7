from fractions import Fraction

import pytest
import sympy as sp

from elgain_opt.model.identities import exact_number, prove_zero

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
