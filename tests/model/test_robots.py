import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt import ValidationError
from elgain_opt.model.identities import prove_zero
from elgain_opt.model.robots import paper_2dof, paper_2dof_nominal, planar_arm

# The physical reading stated in paper_2dof's docstring.
PAPER_ARM = dict(masses=[1.0, 2.0], lengths=[1.0, 1.2], com=[0.0, 0.6], inertias=[0.0, 0.24],
                 rotor_inertias=[5.0, 5.0], gravity=9.81)


def _matrix_equal(A, B):
    return all(prove_zero(x) for x in (sp.Matrix(A) - sp.Matrix(B)))


def test_paper_matrices_as_printed():
    m = paper_2dof()
    q1, q2 = m.q
    v1, v2 = m.qd
    R = sp.Rational
    assert m.M == sp.Matrix([[R("7.96") + R("2.4") * sp.cos(q2), R("0.96") + R("1.2") * sp.cos(q2)],
                             [R("0.96") + R("1.2") * sp.cos(q2), R("5.96")]])
    assert _matrix_equal(m.C, [[-R("1.2") * sp.sin(q2) * v2, -R("1.2") * sp.sin(q2) * (v1 + v2)],
                               [R("1.2") * sp.sin(q2) * v1, 0]])
    assert _matrix_equal(m.g, [R("11.77") * sp.sin(q1 + q2) + R("19.62") * sp.sin(q1),
                               R("11.77") * sp.sin(q1 + q2)])


def test_paper_model_is_a_planar_arm_with_the_stated_parameters():
    paper = paper_2dof()
    arm = planar_arm(**PAPER_ARM)
    assert _matrix_equal(arm.M, paper.M)
    assert _matrix_equal(arm.C, paper.C)
    # gravity: m2 lc2 g = 11.772 is printed as 11.77 (two decimals)
    diff = sp.lambdify(arm.q, list(arm.g - paper.g))
    for qq in np.random.default_rng(1).uniform(-np.pi, np.pi, (50, 2)):
        assert np.max(np.abs(diff(*qq))) <= 0.0021


def test_nominal_model_as_printed_and_its_mismatch_with_the_true_one():
    nom, true = paper_2dof_nominal(), paper_2dof()
    q2 = nom.q[1]
    assert nom.M[0, 0] == sp.Rational("9.52") + sp.Rational("2.88") * sp.cos(q2)
    assert nom.M[1, 1] == sp.Rational("7.15")
    # every printed coefficient is 1.2x the true one to the printed digits, except M11's constant
    ratio = (nom.M[1, 1] / true.M[1, 1])
    assert abs(float(ratio) - 1.2) < 1e-3


@pytest.mark.parametrize("factory", [paper_2dof, paper_2dof_nominal])
def test_builtins_satisfy_skew_property(factory):
    m = factory()
    assert all(prove_zero(e) for e in (m.Mdot - m.C - m.C.T))


def test_builtin_potentials_give_gravity():
    for m in (paper_2dof(), paper_2dof_nominal()):
        assert all(prove_zero(sp.diff(m.potential, qi) - gi) for qi, gi in zip(m.q, m.g))


lengths = st.floats(0.2, 2.0)
masses = st.floats(0.1, 10.0)


@given(st.integers(1, 3).flatmap(lambda n: st.tuples(
    st.lists(masses, min_size=n, max_size=n), st.lists(lengths, min_size=n, max_size=n),
    st.lists(st.floats(0.0, 2.0), min_size=n, max_size=n))))
def test_random_planar_arms_satisfy_skew_property(arm):
    ms, ls, rotors = arm
    m = planar_arm(ms, ls, rotor_inertias=rotors)
    assert m.n == len(ms)
    assert all(prove_zero(e) for e in (m.Mdot - m.C - m.C.T))
    assert all(prove_zero(sp.diff(m.potential, qi) - gi) for qi, gi in zip(m.q, m.g))


def test_planar_arm_kinetic_energy_matches_point_kinematics():
    """M from the closed form equals the one from COM velocities (independent derivation)."""
    arm = planar_arm([1.3, 0.7, 0.4], [0.9, 0.6, 0.3], inertias=[0.1, 0.05, 0.02])
    q, qd = arm.q, arm.qd
    p = arm.parameters
    theta = [sum(q[: i + 1]) for i in range(3)]
    T = 0
    for i in range(3):
        pos = sp.Matrix([0, 0])
        for j in range(i):
            pos += p[f"l{j+1}"] * sp.Matrix([sp.sin(theta[j]), -sp.cos(theta[j])])
        pos += p[f"c{i+1}"] * sp.Matrix([sp.sin(theta[i]), -sp.cos(theta[i])])
        vel = pos.jacobian(q) * sp.Matrix(qd)
        omega = sum(qd[: i + 1])
        half = sp.Rational(1, 2)
        T += half * p[f"m{i+1}"] * (vel.T * vel)[0] + half * p[f"I{i+1}"] * omega**2
    f_T = sp.lambdify([*q, *qd], T)
    f_M = sp.lambdify(list(q), arm.M)
    for s in np.random.default_rng(0).uniform(-3, 3, (20, 6)):
        v = s[3:]
        assert np.isclose(f_T(*s), 0.5 * v @ np.array(f_M(*s[:3]), dtype=float) @ v, rtol=1e-12)


def test_planar_arm_parameters_stay_symbolic_for_monte_carlo():
    arm = planar_arm([1.0, 2.0], [1.0, 1.0])
    heavier = arm.with_parameters(m2=3.0)
    assert heavier.parameters["m2"] == 3.0 and arm.parameters["m2"] == 2.0
    assert heavier.M != arm.M
    with pytest.raises(ValidationError, match="parameters: expected names among"):
        arm.with_parameters(m9=1.0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(masses=[1.0, -2.0], lengths=[1, 1]), r"masses\[1\]: expected a finite number > 0"),
    (dict(masses=[1.0, 2.0], lengths=[1]),
     r"lengths: expected 2 values \(one per link\), received 1 values"),
    (dict(masses=[1.0], lengths=[float("nan")]), r"lengths\[0\]: expected a finite number > 0"),
    (dict(masses=[1.0], lengths=[1.0], gravity=-9.81), r"gravity: expected a finite number >= 0"),
    (dict(masses=[], lengths=[]), r"masses: expected at least one link"),
    (dict(masses=[1.0], lengths=[1.0], com=["x"]), r"com\[0\]: expected a real number"),
])
def test_planar_arm_bad_input(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        planar_arm(**kwargs)


def test_planar_arm_reports_all_problems_together():
    with pytest.raises(ValidationError) as info:
        planar_arm([-1.0, 1.0], [1.0, 0.0])
    assert "masses[0]" in str(info.value) and "lengths[1]" in str(info.value)
