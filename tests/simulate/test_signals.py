import casadi as ca
import numpy as np
import pytest

from elgain_opt import ValidationError
from elgain_opt.simulate.signals import (
    ExpressionReference,
    PaperReference,
    expression_signal,
    make_reference,
)


def test_paper_reference_pieces_as_printed():
    ref = PaperReference()
    t = np.array([1.0, 5.0, 9.0, 3.0])
    q, _, _ = ref.evaluate(t)
    pi = np.pi
    assert np.isclose(q[0, 0], -np.sin(pi / 2) / pi**2 + 1 / (2 * pi))
    assert np.isclose(q[1, 0], np.sin(5 * pi / 2) / pi**2 - (5 - 8) / (2 * pi))
    assert np.isclose(q[2, 0], q[0, 0])  # period 8
    assert np.isclose(q[3, 1], np.sin(3 * pi) / pi**2 - (3 - 4) / pi)


def test_paper_reference_derivatives_are_exact_and_continuous():
    ref = PaperReference()
    t = np.linspace(0.013, 15.9, 4000)
    h = 1e-6
    q_p, qd_p, _ = ref.evaluate(t + h)
    q_m, qd_m, _ = ref.evaluate(t - h)
    _, qd, qdd = ref.evaluate(t)
    assert np.allclose((q_p - q_m) / (2 * h), qd, atol=1e-7)
    assert np.allclose((qd_p - qd_m) / (2 * h), qdd, atol=1e-6)
    # q, qd, qdd continuous across the piece joints; qdd has kinks there
    for tk in (2.0, 4.0, 8.0):
        a = ref.evaluate([tk - 1e-9])
        b = ref.evaluate([tk + 1e-9])
        for x, y in zip(a, b):
            assert np.allclose(x, y, atol=1e-7)
    assert list(ref.kinks(8.0)) == [2.0, 4.0, 6.0, 8.0]


def test_paper_reference_casadi_matches_numpy():
    ref = PaperReference()
    t = ca.SX.sym("t")
    f = ca.Function("r", [t], list(ref.casadi(t)))
    for tk in (0.0, 0.7, 3.99, 4.0, 6.5, 13.2):
        got = [np.array(v).ravel() for v in f(tk)]
        want = [v[0] for v in ref.evaluate([tk])]
        for a, b in zip(got, want):
            assert np.allclose(a, b, atol=1e-14)


def test_expression_reference_derivatives():
    ref = ExpressionReference(["0.5*sin(2*t)", "t**2"])
    q, qd, qdd = ref.evaluate(np.array([0.3]))
    assert np.allclose(q, [[0.5 * np.sin(0.6), 0.09]])
    assert np.allclose(qd, [[np.cos(0.6), 0.6]])
    assert np.allclose(qdd, [[-2 * np.sin(0.6), 2.0]])
    t = ca.SX.sym("t")
    f = ca.Function("r", [t], list(ref.casadi(t)))
    assert np.allclose(np.array(f(0.3)[2]).ravel(), [-2 * np.sin(0.6), 2.0])


def test_disturbance_signal():
    d = expression_signal(["0.1*sin(t)", "0"], 2)
    assert np.allclose(d.evaluate(np.array([0.0, np.pi / 2])), [[0, 0], [0.1, 0]])
    assert np.allclose(expression_signal(None, 3).evaluate(np.zeros(4)), 0)


@pytest.mark.parametrize("build, match", [
    (lambda: make_reference("papr"), r'reference: expected "paper" or a list of expressions'),
    (lambda: make_reference(["sin(t)"], n=2), r"reference: expected 2 joint trajectories"),
    (lambda: ExpressionReference(["sin(x)"]), r"reference\[0\]: expected an expression in t only"),
    (lambda: expression_signal(["sin(t)"], 2), r"disturbance: expected 2 expressions"),
    (lambda: expression_signal(["sin(t"], 1), r"disturbance\[0\]: expected a valid expression"),
    (lambda: expression_signal("sin(t)", 1), r"disturbance: expected a list of expressions"),
])
def test_bad_signals(build, match):
    with pytest.raises(ValidationError, match=match):
        build()
