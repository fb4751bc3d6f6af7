import dataclasses

import numpy as np
import pytest
import sympy as sp

from elgain_opt import EulerLagrangeModel, ValidationError
from elgain_opt.model.euler_lagrange import christoffel_matrix, mass_matrix_from_kinetic
from elgain_opt.model.identities import prove_zero
from elgain_opt.model.robots import paper_2dof

q1, q2, v1, v2, m, L, g0 = sp.symbols("q1 q2 q1_dot q2_dot m L g0", real=True)
PEND_T = sp.Rational(1, 2) * m * L**2 * v1**2 + sp.Rational(1, 2) * m * (v2**2)
PEND_V = -m * g0 * L * sp.cos(q1) + m * g0 * q2


def test_from_energies_derives_M_C_g():
    model = EulerLagrangeModel.from_energies(PEND_T, PEND_V, [q1, q2], [v1, v2],
                                             parameters={"m": 2.0, "L": 0.5, "g0": 9.81})
    assert model.n == 2
    assert model.M == sp.Matrix([[sp.Rational(1, 2), 0], [0, 2]])
    assert model.C == sp.zeros(2, 2)
    assert model.g == sp.Matrix([sp.Rational(981, 100) * sp.sin(q1), sp.Rational(981, 50)])
    assert model.parameters == {"m": 2.0, "L": 0.5, "g0": 9.81}


def test_from_lagrangian_equals_from_energies():
    T = (sp.Rational(1, 2) * (3 + sp.cos(q2)) * v1**2 + sp.cos(q2) * v1 * v2
         + sp.Rational(1, 2) * v2**2)
    V = 4 * sp.cos(q1)
    a = EulerLagrangeModel.from_lagrangian(T - V, [q1, q2], [v1, v2])
    b = EulerLagrangeModel.from_energies(T, V, [q1, q2], [v1, v2])
    assert a == b
    assert all(prove_zero(e) for e in (a.Mdot - a.C - a.C.T))


def test_christoffel_matrix_of_paper_M_is_the_printed_C():
    p = paper_2dof()
    assert all(prove_zero(e) for e in (christoffel_matrix(p.M, p.q, p.qd) - p.C))


def test_model_is_immutable_and_hashable_by_content():
    a, b = paper_2dof(), paper_2dof()
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.M = sp.eye(2)
    assert a == b and hash(a) == hash(b) and a.fingerprint == b.fingerprint
    assert len({a, b}) == 1


def test_names_are_accepted_for_symbols_and_ranges_default_to_pi():
    model = EulerLagrangeModel.from_energies("q1_dot**2", "cos(q1)", ["q1"], ["q1_dot"])
    assert model.ranges == ((-sp.pi, sp.pi),)
    assert np.allclose(model.ranges_float, [[-np.pi, np.pi]])


def test_mass_matrix_from_kinetic_rejects_linear_terms():
    with pytest.raises(ValidationError, match=r"term .*q1_dot.* has degree 1 in the velocities"):
        mass_matrix_from_kinetic(v1**2 + v1, [v1])


BAD = [
    (lambda: EulerLagrangeModel.from_energies(v1**2 * v2, 0, [q1, q2], [v1, v2]),
     r"kinetic: expected an energy quadratic in the velocities.*degree 3"),
    (lambda: EulerLagrangeModel.from_energies(sp.sin(v1) + v2**2, 0, [q1, q2], [v1, v2]),
     r"kinetic: .*not polynomial"),
    (lambda: EulerLagrangeModel.from_energies(v1**2 + v2**2, q1 * m, [q1, q2], [v1, v2]),
     r"potential: expected only coordinates, velocities and declared parameters, received "
     r"unknown symbol\(s\) m"),
    (lambda: EulerLagrangeModel.from_energies(v1**2, 0, [q1, q1], [v1, v2]),
     r"coordinates\[1\]: expected each symbol listed once, received q1 \('q1' is listed twice\)"),
    (lambda: EulerLagrangeModel.from_energies(v1**2 + v2**2, 0, [q1, q2], [v1]),
     r"velocities: expected one velocity per coordinate \(2\), received 1 velocities"),
    (lambda: EulerLagrangeModel.from_energies(v1**2, 0, [q1, q2], [v1, v2]),
     r"M: expected a positive definite inertia matrix over the joint ranges, received "
     r"lambda_min\(M\) = 0 at q1=.*, q2="),
    (lambda: EulerLagrangeModel.from_energies(sp.cos(q2) * v1**2 + v2**2, 0, [q1, q2], [v1, v2]),
     r"M: expected a positive definite .* received lambda_min\(M\) = -.* at q1=.*, q2="),
    (lambda: EulerLagrangeModel.from_energies(v1**2 + v2**2, v1, [q1, q2], [v1, v2]),
     r"potential: expected a function of q only"),
    (lambda: EulerLagrangeModel.from_lagrangian(v1**2 + v1 * sp.cos(q1), [q1], [v1]),
     r"lagrangian: .*has degree 1 in the velocities"),
    (lambda: EulerLagrangeModel.from_matrices(sp.eye(3), sp.zeros(2, 2), [0, 0], [q1, q2],
                                              [v1, v2]),
     r"M: expected a 2x2 matrix \(n = number of coordinates\), received shape 3x3"),
    (lambda: EulerLagrangeModel.from_matrices(sp.eye(2), sp.zeros(2, 3), [0, 0], [q1, q2],
                                              [v1, v2]),
     r"C: expected a 2x2 matrix"),
    (lambda: EulerLagrangeModel.from_matrices(sp.eye(2), sp.zeros(2, 2), [0, 0, 0], [q1, q2],
                                              [v1, v2]),
     r"g: expected a vector of length 2"),
    (lambda: EulerLagrangeModel.from_matrices([[2, q2], [0, 2]], None, [0, 0], [q1, q2],
                                              [v1, v2]),
     r"M\[0,1\]: expected equal to M\[1,0\] \(M is symmetric\)"),
    (lambda: EulerLagrangeModel.from_matrices([[2, 0], [0, 2 + v1]], None, [0, 0], [q1, q2],
                                              [v1, v2]),
     r"M\[3\]: expected a function of q only"),
    (lambda: EulerLagrangeModel.from_matrices(sp.eye(2), [[v1**2, 0], [0, 0]], [0, 0],
                                              [q1, q2], [v1, v2]),
     r"C\[0,0\]: expected an expression linear in the velocities"),
    (lambda: EulerLagrangeModel.from_energies(v1**2, 0, [q1], [v1], parameters={"m": "heavy"}),
     r"parameters.m: expected a real number, received heavy"),
    (lambda: EulerLagrangeModel.from_energies(v1**2, 0, [q1], [v1], parameters={"m": np.nan}),
     r"parameters.m: expected a finite real number"),
    (lambda: EulerLagrangeModel.from_energies(v1**2, 0, [q1], [v1], ranges={"q1": [1, 0]}),
     r"ranges.q1: expected finite numbers with low < high, received \[1, 0\]"),
    (lambda: EulerLagrangeModel.from_energies(v1**2, 0, [q1], [v1], ranges={"q7": [0, 1]}),
     r"ranges: expected keys among the coordinates \['q1'\], received q7"),
]


@pytest.mark.parametrize("build, match", BAD)
def test_bad_input_names_the_field(build, match):
    with pytest.raises(ValidationError, match=match):
        build()


def test_several_problems_are_reported_together():
    with pytest.raises(ValidationError) as info:
        EulerLagrangeModel.from_matrices([[2, v1], [v1, 2]], None, [v2, 0], [q1, q2], [v1, v2])
    text = str(info.value)
    assert "M[1]" in text and "M[2]" in text and "g[0]" in text


def test_user_C_breaking_skew_property_is_accepted_then_reported():
    p = paper_2dof()
    wrong_C = sp.Matrix(p.C)
    wrong_C[1, 0] = 0
    m = EulerLagrangeModel.from_matrices(p.M, wrong_C, p.g, p.q, p.qd)
    report = m.check_properties(lyapunov=False, samples=50)
    assert report.skew_symmetric is False
    assert report.christoffel_C is not None
    assert all(prove_zero(e) for e in (report.christoffel_C - p.C))


def test_sample_states_respect_ranges():
    m = EulerLagrangeModel.from_energies(v1**2 + v2**2, 0, [q1, q2], [v1, v2],
                                         ranges={"q2": [0.5, 1.0]})
    pts = m.sample_states(200, include_corners=True)
    assert pts[:, 1].min() >= 0.5 and pts[:, 1].max() <= 1.0
    assert np.isclose(pts[:, 1].min(), 0.5) and np.isclose(pts[:, 0].max(), np.pi)
