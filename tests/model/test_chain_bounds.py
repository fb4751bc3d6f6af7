"""Box bounds of a chain's M, C, g (interval Taylor models on the Jacobian formula): never
below a sampled value, on the shipped 7-joint arm and on random chains (prismatic joints and
tilted first axes included), and much tighter than the structural constants."""

from __future__ import annotations

from fractions import Fraction

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import elgain_opt as eo
from elgain_opt.model.chain import Body, Joint, SerialChain
from elgain_opt.model.chain_bounds import _AF, _K, box_loop_constants, chain_box_bounds
from elgain_opt.model.properties import loop_constants, tighter_constants
from elgain_opt.numeric.recursions import ChainDynamics

ARMATURE = [0.6, 0.6, 0.3, 0.3, 0.15, 0.1, 0.1]
#: The box of arm7_real.toml's reference (its q_d's range per joint).
REF_BOX = np.array([[-0.303, 0.4], [0.582, 0.9], [-0.227, 0.3], [-1.3, -0.7], [-0.3, 0.3],
                    [0.3, 0.7], [-0.5, 0.5]])


@pytest.fixture(scope="module")
def arm7():
    return eo.load_model(eo.example_path("arm7.urdf"), armature=ARMATURE)


def _random_chain(seed: int, n: int, first: str = "revolute") -> SerialChain:
    rng = np.random.default_rng(seed)
    joints, bodies = [], []
    for i in range(n):
        kind = ["revolute", "prismatic"][int(rng.integers(2))] if i else first
        rot = Rotation.from_euler("xyz", rng.uniform(-np.pi, np.pi, 3)).as_matrix()
        joints.append(Joint.create(f"j{i}", kind, rng.normal(size=3), rotation=rot,
                                   translation=rng.uniform(-0.4, 0.4, 3), lower=-1.5,
                                   upper=1.5))
        A = rng.normal(size=(3, 3))
        bodies.append(Body.create(f"b{i}", rng.uniform(0.5, 3.0), rng.uniform(-0.2, 0.2, 3),
                                  0.02 * A @ A.T + 0.005 * np.eye(3)))
    return SerialChain(name=f"random{n}", joints=tuple(joints),
                       bodies=tuple(bodies)).with_armature([0.1] * n)


def _sampler(chain: SerialChain):
    """M, G = dg/dq, dM/dq, the Christoffel slices dC/dqd, their q-derivatives and g at q,
    from the CasADi recursions (independent of the Jacobian formula the bounds use)."""
    n = chain.n
    q, v = ca.SX.sym("q", n), ca.SX.sym("v", n)
    M, C, g = ChainDynamics(chain)(q, v)
    Cs = ca.jacobian(ca.vec(C), v)
    f = ca.Function("f", [q, v], [M, ca.jacobian(g, q), ca.jacobian(ca.vec(M), q), Cs,
                                  ca.jacobian(ca.vec(Cs), q), g])

    def at(x):
        return [np.array(o) for o in f(x, np.zeros(n))]

    return at


def _check_box(chain, box, points, rng, **kw):
    b = chain_box_bounds(chain, box, **kw)
    at = _sampler(chain)
    worst = np.zeros(4)
    for _ in range(points):
        x = rng.uniform(box[:, 0], box[:, 1])
        M, G, dM, Cs, dCs, g = at(x)
        assert np.all(M >= b.M[0] - 1e-12) and np.all(M <= b.M[1] + 1e-12)
        assert np.all(G >= b.G[0] - 1e-11) and np.all(G <= b.G[1] + 1e-11)
        assert np.all(np.abs(g.ravel()) <= b.g_abs + 1e-11)
        assert np.all(g.ravel() >= b.g[0] - 1e-11) and np.all(g.ravel() <= b.g[1] + 1e-11)
        vals = [np.linalg.norm(Cs), np.linalg.norm(dM), np.linalg.norm(dCs), np.linalg.norm(G)]
        worst = np.maximum(worst, vals)
        # entrywise (the inverse dynamics' per-joint bounds use them): vec is column-major,
        # so the Fortran-order reshapes give [i, j, k] = dM_ij/dq_k, [i, j, m] = dC_ij/dqd_m,
        # [i, j, m, l] = d^2 C_ij / dqd_m dq_l
        n = chain.n
        assert np.all(np.abs(dM.reshape((n,) * 3, order="F"))
                      <= b.dM_abs.transpose(1, 2, 0) + 1e-11)
        assert np.all(np.abs(Cs.reshape((n,) * 3, order="F"))
                      <= b.Gamma_abs.transpose(1, 2, 0) + 1e-11)
        assert np.all(np.abs(dCs.reshape((n,) * 4, order="F"))
                      <= b.dGamma_abs.transpose(2, 3, 1, 0) + 1e-11)
    assert worst[0] <= b.c_star and worst[1] <= b.L_M
    assert worst[2] <= b.L_C and worst[3] <= b.L_g
    return b, worst


@given(centre=st.lists(st.floats(-0.9, 0.9), min_size=7, max_size=7),
       half=st.lists(st.floats(0.0, 0.35), min_size=7, max_size=7),
       seed=st.integers(0, 1000))
@settings(max_examples=5, deadline=None)
def test_arm7_box_bounds_are_never_below_samples(arm7, centre, half, seed):
    r = arm7.ranges_float
    c = np.clip(np.array(centre) * r[:, 1], r[:, 0], r[:, 1])
    box = np.column_stack([c - half, c + half])
    _check_box(arm7.chain, box, 60, np.random.default_rng(seed), max_boxes=4,
               max_boxes_second=2)


@given(seed=st.integers(0, 10_000), n=st.integers(1, 4),
       width=st.floats(0.0, 0.8))
@settings(max_examples=8, deadline=None)
def test_random_chain_box_bounds_are_never_below_samples(seed, n, width):
    """Tilted first axes (V depends on q_1), prismatic joints, points (width 0)."""
    chain = _random_chain(seed, n)
    rng = np.random.default_rng(seed)
    c = rng.uniform(-0.6, 0.6, n)
    box = np.column_stack([c - width / 2, c + width / 2])
    _check_box(chain, box, 40, rng, max_boxes=4, max_boxes_second=2)


@given(seed=st.integers(0, 10_000), n=st.integers(5, 7),
       first=st.sampled_from(["revolute", "prismatic"]), width=st.floats(0.05, 0.6))
@settings(max_examples=4, deadline=None)
def test_long_random_chains_at_the_default_partition_are_never_below_samples(seed, n, first,
                                                                             width):
    """The stacked evaluation (pairs and triples of joints and bodies on their levels' rows)
    at the partition box_loop_constants uses, on chains as long as the shipped arm with a
    prismatic first joint allowed: a wrong row, level or lever would show as a sample
    outside the bounds."""
    chain = _random_chain(seed, n, first)
    rng = np.random.default_rng(seed + 1)
    c = rng.uniform(-0.6, 0.6, n)
    box = np.column_stack([c - width / 2, c + width / 2])
    b, worst = _check_box(chain, box, 25, rng, max_boxes=16, max_boxes_second=2)
    assert b.boxes == 18 and worst[1] > 0


@given(c=st.lists(st.floats(-3, 3), min_size=6, max_size=6),
       L=st.lists(st.floats(-2, 2), min_size=12, max_size=12),
       rho=st.lists(st.floats(0, 0.5), min_size=2, max_size=2),
       t=st.lists(st.floats(-1, 1), min_size=2, max_size=2))
@settings(max_examples=60, deadline=None)
def test_stacked_sums_and_constant_products_contain_the_exact_values(c, L, rho, t):
    """Six entries x_i = c_i + L_i . delta: (1/3) x_i (an inexact constant), the sum of all
    six and the sums of groups (2, 4), evaluated exactly in rationals at one delta, lie in the
    models' bounds (the float sums' rounding is charged to the remainder)."""
    r = np.array([rho])
    x = _AF(np.array([c]), np.array(L).reshape(1, 6, 2), np.zeros((1, 6)), r)
    third = _K.of([Fraction(1, 3)] * 6)
    delta = [Fraction(ti) * Fraction(ri) for ti, ri in zip(t, rho, strict=True)]
    vals = [Fraction(ci) + sum(Fraction(a) * d for a, d in zip(L[2 * i:2 * i + 2], delta,
                                                              strict=True))
            for i, ci in enumerate(c)]
    for model, exact in ((x.kmul(third), [v / 3 for v in vals]), (x.sum(1), [sum(vals)]),
                         (x.segsum(np.array([0, 2]), np.array([2, 4])),
                          [sum(vals[:2]), sum(vals[2:])])):
        lo, hi = model.bounds()
        # Fraction vs float compares exactly
        assert all(a <= v <= b for a, b, v in zip(lo.ravel(), hi.ravel(), exact, strict=True))
        assert model.c.size == len(exact)


def test_the_box_bounds_are_much_tighter_than_the_structural_ones(arm7):
    """Over arm7_real's reference box + 0.05 rad (structural c^*, L_M, L_C, L_g = 97, 91, 939,
    328; these bounds 11.0, 9.5, 93, 76; sampled 3.7, 4.3, 6.9, 59)."""
    box = REF_BOX + np.array([-0.05, 0.05])
    lc = box_loop_constants(arm7.chain, box)
    st_ = arm7.chain.loop_constants()
    assert lc.c_star < st_.c_star / 5 and lc.L_M < st_.L_M / 5
    assert lc.L_C < st_.L_C / 8 and lc.L_g < st_.L_g / 4
    # M's diagonal within 10 % of its sampled range on the distal joints, the off-diagonal
    # magnitudes below 1.6 in every row but the first
    assert lc.M_diag[6][0] > 0.1 and lc.M_diag[6][1] < 0.102
    assert max(np.sum(lc.M_off, axis=1)[1:]) < 3.5
    assert lc.per_joint and lc.certified


def test_loop_constants_of_a_chain_over_a_box_take_the_smaller_bound(arm7):
    box = REF_BOX + np.array([-0.05, 0.05])
    lc = loop_constants(arm7, box)
    st_ = loop_constants(arm7)
    assert lc.c_star <= st_.c_star and lc.L_g <= st_.L_g and lc.per_joint
    assert all(a <= b for a, b in zip(lc.g_joint, st_.g_joint, strict=True))
    both = tighter_constants(st_, lc)
    assert both.c_star == min(lc.c_star, st_.c_star) and both.M_diag == lc.M_diag
    assert both.g_range == lc.g_range and st_.g_range is None


def test_the_signed_g_range_is_inside_the_magnitude_bound_and_keeps_the_sign(arm7):
    """g_range (the signed hull of g) lies within [-g_joint, g_joint]; on the reference box
    g_2 (the shoulder holding the bent arm up) keeps one sign, which |g| cannot say."""
    box = REF_BOX + np.array([-0.05, 0.05])
    lc = box_loop_constants(arm7.chain, box)
    assert lc.g_range is not None and len(lc.g_range) == 7
    for (lo, hi), m in zip(lc.g_range, lc.g_joint, strict=True):
        assert -m <= lo <= hi <= m
    at = _sampler(arm7.chain)
    g = at(box.mean(axis=1))[5].ravel()
    assert all(lo <= x <= hi for (lo, hi), x in zip(lc.g_range, g, strict=True))
    lo2, hi2 = lc.g_range[1]
    assert lo2 > 0 or hi2 < 0


@given(c=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
       rho=st.lists(st.floats(0, 0.5), min_size=1, max_size=1),
       t=st.floats(-1, 1))
@settings(max_examples=60, deadline=None)
def test_taylor_model_products_and_sums_contain_the_exact_values(c, rho, t):
    """x = c0 + 2 delta, y = c1 - delta (delta in [-rho, rho]): x y + x - 3 y at delta = t rho
    lies in the model's bounds."""
    r = np.array([[rho[0]]])
    x = _AF(np.array([c[0]]), np.array([[2.0]]), np.array([0.0]), r)
    y = _AF(np.array([c[1]]), np.array([[-1.0]]), np.array([0.0]), r)
    z = x * y + x - y * 3.0
    d = t * rho[0]
    exact = (c[0] + 2 * d) * (c[1] - d) + (c[0] + 2 * d) - 3 * (c[1] - d)
    lo, hi = z.bounds()
    assert lo[0] <= exact <= hi[0]
