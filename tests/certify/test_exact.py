"""Exact rational PSD proofs (LDL^T with symmetric pivoting) and outward rounding."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from elgain_opt.certify.exact import (
    float_down,
    float_up,
    fraction,
    fraction_matrix,
    ldl_psd,
    prove_lower_bound,
    rayleigh_quotient,
    solve_exact,
    sqrt_up,
)


@pytest.mark.parametrize(("matrix", "psd", "definite"), [
    ([[2, 1], [1, 2]], True, True),
    ([[1, 1], [1, 1]], True, False),               # singular PSD: a zero pivot after one step
    ([[0, 0], [0, 0]], True, False),
    ([[0, 0, 0], [0, 3, 1], [0, 1, 1]], True, False),  # zero pivot first, handled by pivoting
    ([[0, 1], [1, 0]], False, False),              # zero diagonal with a nonzero row
    ([[1, 2], [2, 1]], False, False),              # indefinite
    ([[-1]], False, False),
    ([[1, 0], [1e-300, 1]], False, False),         # not symmetric (exactly)
])
def test_ldl_psd_table(matrix, psd, definite):
    proof = ldl_psd(matrix)
    assert proof.psd is psd
    assert proof.definite is definite
    assert bool(proof) is psd


def test_ldl_psd_reason_on_failure():
    assert "negative pivot" in ldl_psd([[1, 2], [2, 1]]).reason
    assert "not symmetric" in ldl_psd([[1, 2], [0, 1]]).reason
    assert "zero pivot" in ldl_psd([[0, 1], [1, 0]]).reason


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(-5, 5), min_size=12, max_size=12), st.integers(1, 3))
def test_gram_matrices_are_psd_and_shifted_ones_are_not(entries, rank):
    """B^T B is PSD (rank-deficient whenever rank < 4); B^T B - t I with t > lambda_min is not."""
    B = np.array(entries[: rank * 4], dtype=object).reshape(rank, 4)
    G = [[Fraction(int(sum(B[k, i] * B[k, j] for k in range(rank)))) for j in range(4)]
         for i in range(4)]
    assert ldl_psd(G).psd
    assert not ldl_psd(G).definite  # rank <= 3 < 4
    lam = np.linalg.eigvalsh(np.array(G, dtype=float))[0]
    shifted = [[G[i][j] - (Fraction(lam + 0.5) if i == j else 0) for j in range(4)]
               for i in range(4)]
    assert not ldl_psd(shifted).psd


def test_fraction_conversions_are_exact():
    assert fraction(0.1) == Fraction(3602879701896397, 36028797018963968)  # binary value
    assert fraction(sp.Rational(139, 25)) == Fraction(139, 25)
    assert fraction(sp.Integer(3)) == 3
    assert fraction(Fraction(1, 3)) == Fraction(1, 3)
    assert fraction_matrix(sp.Matrix([[1, sp.Rational(1, 2)], [sp.Rational(1, 2), 1]])) == \
        [[1, Fraction(1, 2)], [Fraction(1, 2), 1]]
    with pytest.raises(ValueError):
        fraction(math.nan)
    with pytest.raises(ValueError):
        fraction_matrix([[1, 2]])


@settings(max_examples=100, deadline=None)
@given(st.fractions(min_value=0, max_value=10**6, max_denominator=10**9))
def test_outward_rounding(q):
    r = sqrt_up(q)
    assert Fraction(r) ** 2 >= q
    below = math.nextafter(r, 0.0)
    assert Fraction(below) ** 2 < q or r == 0.0  # the smallest such float (to one ulp)
    assert Fraction(float_down(q)) <= q <= Fraction(float_up(q))


def test_solve_and_rayleigh():
    A = [[4, 1, 0], [1, 3, 1], [0, 1, 2]]
    y = solve_exact(A, [1, 2, 3])
    assert [sum(Fraction(A[i][j]) * y[j] for j in range(3)) for i in range(3)] == [1, 2, 3]
    lam = np.linalg.eigvalsh(np.array(A, dtype=float))[0]
    assert float(rayleigh_quotient(A, [1, -2, 3])) >= lam
    with pytest.raises(ZeroDivisionError):
        solve_exact([[1, 1], [1, 1]], [1, 2])


def test_prove_lower_bound_accepts_true_margins_and_rejects_false_ones():
    A = [[Fraction(2), Fraction(1)], [Fraction(1), Fraction(2)]]  # eigenvalues 1 and 3

    def build(t):
        return [[[A[i][j] - (t if i == j else 0) for j in range(2)] for i in range(2)]]

    ok = prove_lower_bound("toy", 1.0, build)
    assert ok.verified and ok.certified < 1 and 1 - ok.certified < 1e-11
    assert ok.certified_float <= 1.0
    bad = prove_lower_bound("toy", 1.0 + 1e-5, build)  # 1e-5 above the truth: no slack helps
    assert not bad.verified and "negative pivot" in bad.reason
    assert not prove_lower_bound("toy", math.nan, build).verified
