"""Serial chains: three independent builders of M, C, g agree, and the laws they must obey hold.

The builders are the exact SymPy Jacobian formula (small n), the CasADi recursions
(composite-rigid-body M, Newton-Euler bias, Christoffel C by AD, g by AD of V) and the 40-digit
mpmath Jacobian formula used to verify generated code. Pinocchio checks them on real URDFs in
tests/test_urdf.py.
"""

from __future__ import annotations

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from elgain_opt.errors import ValidationError
from elgain_opt.model.chain import (
    LAZY_MIN_JOINTS,
    Body,
    Joint,
    SerialChain,
    chain_model,
    combine_inertials,
    coordinate_name,
    exact_rotation,
    reference_terms,
    sympy_terms,
)
from elgain_opt.model.identities import exact_number, prove_zero
from elgain_opt.numeric.recursions import ChainDynamics


def random_chain(seed: int, n: int, *, aligned: bool = False) -> SerialChain:
    """A random chain: mixed joint kinds, random poses, masses and PD inertias."""
    rng = np.random.default_rng(seed)
    joints, bodies = [], []
    for i in range(n):
        kind = ["revolute", "continuous", "prismatic"][rng.integers(3)]
        if aligned:
            axis = np.eye(3)[rng.integers(3)] * rng.choice([-1.0, 1.0])
            rot = Rotation.from_euler("xyz", rng.integers(-2, 3, 3) * np.pi / 2).as_matrix()
        else:
            axis = rng.normal(size=3)
            rot = Rotation.from_euler("xyz", rng.uniform(-np.pi, np.pi, 3)).as_matrix()
        lim = {} if kind == "continuous" else {"lower": -1.5, "upper": 2.0}
        joints.append(Joint.create(f"j{i}", kind, axis, rotation=rot,
                                   translation=rng.uniform(-0.5, 0.5, 3), effort=10.0, **lim))
        A = rng.normal(size=(3, 3))
        bodies.append(Body.create(f"b{i}", rng.uniform(0.5, 3.0), rng.uniform(-0.2, 0.2, 3),
                                  0.02 * A @ A.T + 0.005 * np.eye(3)))
    return SerialChain(name=f"random{n}", joints=tuple(joints), bodies=tuple(bodies))


def casadi_functions(chain: SerialChain):
    dyn = ChainDynamics(chain)
    q, qd, qdd = (ca.SX.sym(s, chain.n) for s in ("q", "qd", "qdd"))
    M, C, g = dyn(q, qd)
    return ca.Function("f", [q, qd, qdd], [M, C, g, dyn.bias(q, qd),
                                           dyn.inverse_dynamics(q, qd, qdd)])


def evaluate(f, q, qd, qdd):
    return [np.array(o) for o in f(q, qd, qdd)]


# ---- the builders agree ------------------------------------------------------------------------
@given(seed=st.integers(0, 10_000), n=st.integers(1, 3), aligned=st.booleans())
@settings(max_examples=12)
def test_sympy_terms_equal_casadi_recursions(seed, n, aligned):
    # generic poses with 17-digit rationals make 3-joint SymPy terms large (seconds): n <= 2
    n = n if aligned else min(n, 2)
    chain = random_chain(seed, n, aligned=aligned)
    M, C, g, V = sympy_terms(chain)
    q, qd = chain.coordinates()
    fM = sp.lambdify([q], M)
    fC = sp.lambdify([q, qd], C)
    fg = sp.lambdify([q], g)
    f = casadi_functions(chain)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        qv, vv, av = rng.uniform(-2, 2, n), rng.normal(size=n), rng.normal(size=n)
        Mx, Cx, gx, bx, taux = evaluate(f, qv, vv, av)
        np.testing.assert_allclose(Mx, np.array(fM(qv), float), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Cx, np.array(fC(qv, vv), float), rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(gx.ravel(), np.array(fg(qv), float).ravel(), rtol=1e-12,
                                   atol=1e-11)
        # Newton-Euler bias and inverse dynamics against the Christoffel C and the CRBA M
        np.testing.assert_allclose(bx.ravel(), Cx @ vv + gx.ravel(), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(taux.ravel(), Mx @ av + bx.ravel(), rtol=1e-11, atol=1e-11)
    # g = dV/dq exactly
    for k in range(n):
        assert prove_zero(sp.diff(V, q[k]) - g[k])


@given(seed=st.integers(0, 10_000), n=st.integers(4, 7))
@settings(max_examples=8)
def test_casadi_recursions_equal_high_precision_reference(seed, n):
    chain = random_chain(seed, n)
    f = casadi_functions(chain)
    rng = np.random.default_rng(seed)
    qv, vv = rng.uniform(-2, 2, n), rng.normal(size=n)
    Mx, Cx, gx, bx, _ = evaluate(f, qv, vv, np.zeros(n))
    Mr, Cr, gr = (np.array(m.tolist(), dtype=float) for m in reference_terms(chain, qv, vv))
    np.testing.assert_allclose(Mx, Mr, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(Cx, Cr, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gx.ravel(), gr.ravel(), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(bx.ravel(), Cx @ vv + gx.ravel(), rtol=1e-11, atol=1e-11)


def test_reference_is_accurate_beyond_double_precision():
    """The central differences of the reference do not limit its 40 digits."""
    chain = random_chain(1, 2, aligned=True)
    _, C, g, _ = sympy_terms(chain)
    assert C != sp.zeros(2, 2) and g != sp.zeros(2, 1)
    q, qd = chain.coordinates()
    qv, vv = [0.3, -1.1], [0.7, 0.2]
    # the reference reads the doubles exactly (binary fractions), so must the SymPy side
    subs = dict(zip(q, [sp.Rational(v) for v in qv], strict=True))
    subs.update(zip(qd, [sp.Rational(v) for v in vv], strict=True))
    _, Cr, gr = reference_terms(chain, qv, vv, dps=40)
    with mpmath.workdps(40):
        for (i, j), e in np.ndenumerate(np.array(C.tolist(), dtype=object)):
            exact = sp.N(e.xreplace(subs), 45)
            assert abs(mpmath.mpf(str(exact)) - Cr[i, j]) < mpmath.mpf(10) ** -35
        for i in range(2):
            exact = sp.N(g[i].xreplace(subs), 45)
            assert abs(mpmath.mpf(str(exact)) - gr[i]) < mpmath.mpf(10) ** -33


@given(seed=st.integers(0, 10_000), n=st.integers(1, 7))
@settings(max_examples=10)
def test_skew_property_and_symmetry(seed, n):
    """Mdot = C + C^T (property (iv)) and M = M^T > 0 for the recursions' terms."""
    chain = random_chain(seed, n)
    dyn = ChainDynamics(chain)
    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    M, C, _ = dyn(q, qd)
    Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, qd), n, n)
    f = ca.Function("f", [q, qd], [M, Mdot - C - C.T])
    rng = np.random.default_rng(seed)
    for _ in range(5):
        Mx, R = (np.array(o) for o in f(rng.uniform(-3, 3, n), rng.normal(size=n)))
        assert np.abs(R).max() <= 1e-12 * max(1.0, np.abs(Mx).max())
        assert np.abs(Mx - Mx.T).max() == 0
        assert np.linalg.eigvalsh(Mx)[0] > 0


def test_prismatic_only_chain_has_constant_mass_matrix():
    """Three orthogonal sliders: M = diag of the moved masses, C = 0, g = gravity on z."""
    joints, bodies = [], []
    for i, axis in enumerate(np.eye(3)):
        joints.append(Joint.create(f"s{i}", "prismatic", axis, lower=-1, upper=1))
        bodies.append(Body.create(f"b{i}", 1.0 + i, [0.1, 0, 0], np.eye(3) * 0.01))
    chain = SerialChain("gantry", tuple(joints), tuple(bodies))
    M, C, g, _ = sympy_terms(chain)
    assert M == sp.diag(6, 5, 3)
    assert C == sp.zeros(3, 3)
    assert list(g) == [0, 0, 3 * sp.Rational(981, 100)]


# ---- building blocks ---------------------------------------------------------------------------
def test_combine_inertials_parallel_axis():
    """Two point-like halves of a dumbbell: I = 2 m d^2 about the perpendicular axes."""
    small = sp.eye(3) * sp.Rational(1, 10**6)
    m, com, inertia = combine_inertials([
        (sp.Integer(1), sp.Matrix([1, 0, 0]), small), (sp.Integer(1), sp.Matrix([-1, 0, 0]),
                                                      small)])
    assert m == 2 and com == sp.zeros(3, 1)
    assert inertia == sp.diag(0, 2, 2) + 2 * small


@given(seed=st.integers(0, 10_000))
@settings(max_examples=10)
def test_combine_inertials_matches_split_body(seed):
    """Splitting a body in two and recombining gives its mass, centre and inertia back."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(6, 3))
    ms = rng.uniform(0.5, 2.0, 6)
    parts = []
    for sel in (slice(0, 3), slice(3, 6)):
        m = sum(exact_number(v) for v in ms[sel])
        c = sum((exact_number(v) * sp.Matrix([exact_number(x) for x in p])
                 for v, p in zip(ms[sel], pts[sel], strict=True)), sp.zeros(3, 1)) / m
        inertia = sp.zeros(3, 3)
        for v, p in zip(ms[sel], pts[sel], strict=True):
            d = sp.Matrix([exact_number(x) for x in p]) - c
            inertia += exact_number(v) * ((d.T * d)[0] * sp.eye(3) - d * d.T)
        parts.append((m, c, inertia))
    m, com, inertia = combine_inertials(parts)
    direct = combine_inertials([(exact_number(v), sp.Matrix([exact_number(x)
                                                                   for x in p]), sp.zeros(3, 3))
                                for v, p in zip(ms, pts, strict=True)])
    assert (m, com, inertia) == direct


def test_exact_rotation_snaps_rounding_of_quarter_turns():
    R = Rotation.from_euler("xyz", [np.pi / 2, 0, 0]).as_matrix()
    assert abs(R[1, 1]) > 0  # 6e-17, the rounding of an exact 0
    assert exact_rotation(R) == sp.Matrix([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    R45 = exact_rotation(Rotation.from_euler("z", 0.7).as_matrix())
    assert all(isinstance(v, sp.Rational) for v in R45)


def test_coordinate_names_are_unique_identifiers():
    taken: set[str] = set()
    names = [coordinate_name(s, taken) for s in ("a-1", "a_1", "2nd", "lambda", "x_dot", "a-1")]
    assert names == ["a_1", "a_1_2", "q_2nd", "lambda_", "x_dot_", "a_1_3"]
    assert all(n.isidentifier() for n in names)


def test_lazy_threshold_and_lazy_sympy_terms():
    small = chain_model(random_chain(5, LAZY_MIN_JOINTS - 1, aligned=True))
    assert small.has_symbolic_terms and small.chain is None
    big = chain_model(random_chain(5, LAZY_MIN_JOINTS, aligned=True))
    assert not big.has_symbolic_terms and big.chain is not None
    # the lazily built SymPy M equals the recursions' M
    q = ca.SX.sym("q", big.n)
    fM = ca.Function("M", [q], [ChainDynamics(big.chain).mass_matrix(q)])
    qv = np.linspace(-1, 1, big.n)
    exact = sp.lambdify([big.q], big.M)(qv)
    assert big.has_symbolic_terms
    np.testing.assert_allclose(np.array(fM(qv)), np.array(exact, float), rtol=1e-12, atol=1e-13)


def test_fingerprint_follows_content():
    a = chain_model(random_chain(1, 4))
    b = chain_model(random_chain(1, 4))
    c = chain_model(random_chain(2, 4))
    assert a.fingerprint == b.fingerprint != c.fingerprint


# ---- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"kind": "ball"}, r"joint 'j'\.type: expected one of revolute, continuous, prismatic"),
    ({"axis": [0, 0, 0]}, r"joint 'j'\.axis: expected a non-zero 3-vector"),
    ({"lower": None}, r"joint 'j'\.limit: expected lower and upper limits"),
    ({"lower": 1.0, "upper": 1.0}, r"joint 'j'\.limit: expected finite limits with lower < up"),
    ({"effort": 0.0}, r"joint 'j'\.limit\.effort: expected a positive effort limit"),
    ({"rotation": np.diag([1.0, 1.0, -1.0])}, r"joint 'j'\.origin: expected a proper rotation"),
    ({"translation": [0, np.nan, 0]}, r"joint 'j'\.origin\.xyz: expected 3 finite numbers"),
])
def test_bad_joints(kwargs, match):
    args = {"kind": "revolute", "axis": [0, 0, 1], "lower": -1.0, "upper": 1.0, **kwargs}
    kind, axis = args.pop("kind"), args.pop("axis")
    with pytest.raises(ValidationError, match=match):
        Joint.create("j", kind, axis, **args)


@pytest.mark.parametrize(("mass", "inertia", "match"), [
    (0.0, np.eye(3), r"link 'b'\.mass: expected a positive mass"),
    (-1.0, np.eye(3), r"link 'b'\.mass: expected a positive mass"),
    (1.0, np.diag([1.0, 1.0, 0.0]), r"link 'b'\.inertia: expected a positive definite inertia"),
    (1.0, np.diag([1.0, -1.0, 1.0]), r"principal moments -1, 1, 1"),
])
def test_bad_bodies(mass, inertia, match):
    with pytest.raises(ValidationError, match=match):
        Body.create("b", mass, [0, 0, 0], inertia)


def test_chain_needs_one_body_per_joint():
    j = Joint.create("j", "continuous", [0, 0, 1])
    with pytest.raises(ValidationError, match=r"chain\.bodies: expected one body per joint"):
        SerialChain("x", (j,), ())
    with pytest.raises(ValidationError, match=r"chain: expected at least one movable joint"):
        SerialChain("x", (), ())


# ---- armature (reflected drive inertia) -------------------------------------------------------
def test_armature_adds_to_the_diagonal_and_certifies_m_lo():
    from pathlib import Path

    from elgain_opt import ValidationError, load_model
    from elgain_opt.model.properties import inertia_bounds

    urdf = Path(__file__).resolve().parents[2] / "examples"
    plain = load_model(urdf / "planar2.urdf")
    geared = load_model(urdf / "planar2.urdf", armature=[0.1, 0.2])
    assert geared.M - plain.M == sp.diag(sp.Rational(1, 10), sp.Rational(1, 5))
    lo, hi = inertia_bounds(load_model(urdf / "arm7.urdf", armature=0.2))
    assert lo.certified and lo.value <= lo.estimate and abs(lo.value - 0.2) < 1e-9
    assert hi.certified and hi.value >= hi.estimate
    arm7 = load_model(urdf / "arm7.urdf", armature=0.3).numeric()
    rng = np.random.default_rng(5)
    q, qd, qdd = rng.uniform(-1, 1, (3, 7))
    tau = arm7.inverse_dynamics(q, qd, qdd)
    assert np.allclose(arm7.forward_dynamics(q, qd, tau), qdd, atol=1e-10)
    M0 = load_model(urdf / "arm7.urdf").numeric().M(q)
    assert np.allclose(arm7.M(q) - M0, 0.3 * np.eye(7), atol=1e-12)
    with pytest.raises(ValidationError, match=r"armature: expected one number or 7 numbers"):
        load_model(urdf / "arm7.urdf", armature=[0.1, 0.2])
    with pytest.raises(ValidationError, match=r"armature\[0\]: expected a finite number >= 0"):
        load_model(urdf / "planar2.urdf", armature=[-1, 0])
    with pytest.raises(ValidationError, match=r"armature: expected only with a URDF model"):
        load_model("paper_2dof", armature=0.1)
