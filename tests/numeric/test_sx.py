"""SymPy -> CasADi SX translation (elgain_opt.numeric.sx)."""

from __future__ import annotations

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.errors import UnsupportedExpression
from elgain_opt.model.robots import paper_2dof, planar_arm
from elgain_opt.numeric.sx import SXTranslator, to_sx

x, y, z = sp.symbols("x y z", real=True)
X = ca.SX.sym("X", 3)
TABLE = {x: X[0], y: X[1], z: X[2]}


def _eval_sx(expr, point, **kw):
    f = ca.Function("f", [X], [to_sx([expr], TABLE, **kw)[0]])
    return float(f(point))


def _eval_exact(expr, point):
    with mpmath.workdps(40):
        val = expr.subs({x: sp.Float(point[0], 40), y: sp.Float(point[1], 40),
                         z: sp.Float(point[2], 40)}).evalf(40)
        return float(val)


SUPPORTED = [
    x + y * z - 3, x * y / 7, sp.Rational(3, 7) * x, sp.Float(0.125) * y, sp.pi * x,
    sp.E + x, x**2, x**3, x**7, x**-1, x**-3, sp.sqrt(x), x ** sp.Rational(3, 2),
    x ** sp.Rational(-1, 2), x ** sp.Rational(-5, 2), x ** sp.Rational(1, 3), x**y, x**1.5,
    sp.exp(y), sp.log(x), sp.sin(x), sp.cos(y), sp.tan(z), sp.asin(z / 3), sp.acos(z / 3),
    sp.atan(y), sp.atan2(y, z), sp.sinh(y), sp.cosh(y), sp.tanh(y), sp.Abs(y), sp.sign(y),
    sp.sign(-x), sp.sin(x + y), sp.cos(x - 2 * y + 3 * z), sp.sin(-x + sp.pi / 3),
    sp.cos(4 * y), sp.sin(7 * z), sp.sin(x / 2 + y), sp.cos(sp.Rational(3, 2) * x - z),
    sp.tan(x + y), sp.exp(sp.sin(x) * sp.cos(y)) / (1 + x**2),
]


@pytest.mark.parametrize("expr", SUPPORTED, ids=[str(e) for e in SUPPORTED])
@pytest.mark.parametrize("expand_trig", [True, False])
def test_supported_nodes_match_sympy(expr, expand_trig):
    for point in ([0.7, -0.3, 1.1], [1.9, 0.8, -0.4]):
        got = _eval_sx(expr, point, expand_trig=expand_trig)
        want = _eval_exact(expr, point)
        assert got == pytest.approx(want, rel=1e-13, abs=1e-14)


@pytest.mark.parametrize(("expr", "node"), [
    (sp.floor(x), "floor"),
    (sp.gamma(x), "gamma"),
    (sp.Function("f")(x), "f"),
    (sp.Max(x, y), "Max"),
    (sp.Piecewise((x, x > 0), (y, True)), "Piecewise"),
    (sp.I * x, "ImaginaryUnit"),
    (sp.zoo * x, "ComplexInfinity"),
    (sp.oo + x, "finite real"),
    (sp.Symbol("w") + x, "unknown symbol w"),
    (sp.sin(sp.Symbol("w")), "unknown symbol w"),
])
def test_unsupported_nodes_are_named(expr, node):
    with pytest.raises(UnsupportedExpression, match=node):
        to_sx([expr], TABLE)


def test_unsupported_is_a_validation_error_with_field():
    with pytest.raises(ValueError, match=r"^expression: expected"):
        SXTranslator(TABLE)(sp.floor(x))


def _trig_calls(f: ca.Function) -> int:
    ops = {ca.OP_SIN, ca.OP_COS, ca.OP_TAN}
    return sum(f.instruction_id(k) in ops for k in range(f.n_instructions()))


def test_angle_sums_reuse_joint_sincos():
    """An n-link arm needs sin/cos of its n joint angles only (addition theorems)."""
    model = planar_arm([1.0, 0.8, 0.6], [0.5, 0.4, 0.3])
    q = ca.SX.sym("q", 3)
    qd = ca.SX.sym("qd", 3)
    table = {s: q[i] for i, s in enumerate(model.q)} | {s: qd[i] for i, s in enumerate(model.qd)}
    M, C, g = to_sx([model.M, model.C, model.g], table)
    f = ca.Function("f", [q, qd], [M, C, g], {"cse": True})
    assert _trig_calls(f) <= 2 * 3
    M2, C2, g2 = to_sx([model.M, model.C, model.g], table, expand_trig=False)
    f2 = ca.Function("f", [q, qd], [M2, C2, g2], {"cse": True})
    assert _trig_calls(f2) > _trig_calls(f)
    point = [0.3, -1.2, 2.0], [0.5, -0.1, 0.9]
    for a, b in zip(f(*point), f2(*point), strict=True):
        assert np.allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13)


def test_repeated_subtrees_are_shared():
    model = paper_2dof()
    q = ca.SX.sym("q", 2)
    qd = ca.SX.sym("qd", 2)
    table = {s: q[i] for i, s in enumerate(model.q)} | {s: qd[i] for i, s in enumerate(model.qd)}
    outs = to_sx([model.M, model.C, model.g], table)
    f = ca.Function("f", [q, qd], outs)
    # cos q2 and sin q2 occur in 6 entries, sin(q1 + q2) in 2: each is computed once
    assert _trig_calls(f) <= 4
    assert f.n_instructions() < 45


@given(st.lists(st.integers(-3, 3), min_size=3, max_size=3),
       st.lists(st.floats(-3.5, 3.5), min_size=3, max_size=3),
       st.sampled_from([sp.sin, sp.cos]))
def test_trig_of_integer_combinations_is_accurate(coeffs, point, fn):
    expr = fn(coeffs[0] * x + coeffs[1] * y + coeffs[2] * z)
    got = _eval_sx(expr, point)
    assert got == pytest.approx(_eval_exact(expr, point), abs=5e-15)


def test_matrix_shape_and_scalar_mix():
    out = to_sx([sp.Matrix([[x, y], [z, 1]]), x * y], TABLE)
    assert out[0].shape == (2, 2)
    f = ca.Function("f", [X], out)
    m, s = f([1.0, 2.0, 3.0])
    assert np.array_equal(np.asarray(m), [[1, 2], [3, 1]])
    assert float(s) == 2.0
