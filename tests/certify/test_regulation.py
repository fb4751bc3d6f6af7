"""The necessary test: regulation at q*, its exact witness, and what it separates."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import elgain_opt as eo
from elgain_opt.certify.regulation import (
    joint_condition,
    numeric_terms,
    regulation_matrix,
    regulation_test,
    routh_rhp_count,
)

PAPER_BOX = [[0.0, 2 / math.pi], [0.0, 2 / math.pi]]  # the positions the paper's q_d visits


@pytest.fixture(scope="module")
def paper():
    return eo.load_model("paper_2dof")


def _max_real(model, q, g, gravity=True):
    fM, fG = numeric_terms(model)
    q = np.asarray(q, float)[None]
    G = fG(q)[0] if gravity else np.zeros((model.n, model.n))
    return float(np.linalg.eigvals(regulation_matrix(fM(q)[0], G, g.kp, g.ki, g.alpha))
                 .real.max())


def test_table1_first_column_frozen_at_q2_0_is_unstable(paper):
    # the figure: M frozen at q2 = 0, G left out: an eigenvalue with Re ~ +0.21
    g = eo.PIDGains([15, 15], [15, 15], 2, 4)
    assert _max_real(paper, [0.0, 0.0], g, gravity=False) == pytest.approx(0.2094, abs=1e-3)


@pytest.mark.parametrize("gains", [([15, 15], [15, 15], 2, 4), ([50, 50], [400, 400], 2, 32)])
def test_unstable_gains_are_disproved_with_an_exact_witness(paper, gains):
    g = eo.PIDGains(*gains)
    r = regulation_test(g, paper, PAPER_BOX)
    assert r.disproved and r.witness.exact and r.witness.rhp_roots >= 1
    # the witness is in the box and its linearisation is unstable in floating point too
    assert all(lo - 1e-6 <= v <= hi + 1e-6 for v, (lo, hi) in zip(r.witness.q, PAPER_BOX,
                                                                   strict=True))
    assert _max_real(paper, r.witness.q, g) > 0
    assert r.witness.eigenvalue.real == pytest.approx(_max_real(paper, r.witness.q, g))


def test_stable_gains_are_not_disproved(paper):
    r = regulation_test(eo.PIDGains([15, 15], [15, 15], 2, 32), paper, PAPER_BOX)
    assert not r.disproved and r.witness is None and r.max_real < -0.5


def _poly(roots):
    p = [Fraction(1)]
    for r in roots:
        p = [a - r * b for a, b in zip([*p, Fraction(0)], [Fraction(0), *p], strict=True)]
    return p


@given(st.lists(st.integers(-6, 6).filter(lambda v: v != 0), min_size=1, max_size=5),
       st.lists(st.tuples(st.integers(-5, 5).filter(lambda v: v != 0), st.integers(1, 5)),
                max_size=2))
def test_routh_counts_the_right_half_plane_roots(real_roots, pairs):
    # real roots r and complex pairs a +- b i: (s - a)^2 + b^2 = s^2 - 2 a s + a^2 + b^2
    p = _poly([Fraction(r) for r in real_roots])
    for a, b in pairs:
        q = [Fraction(1), Fraction(-2 * a), Fraction(a * a + b * b)]
        p = [sum(p[i] * q[k - i] for i in range(len(p)) if 0 <= k - i < len(q))
             for k in range(len(p) + len(q) - 1)]
    expected = sum(r > 0 for r in real_roots) + 2 * sum(a > 0 for a, _ in pairs)
    count = routh_rhp_count(p)
    assert count is None or count == expected
    if count is None:  # only degenerate arrays (a zero in the first column) give None
        assert any(r == -s for r in real_roots for s in real_roots) or pairs


@given(st.floats(1, 100), st.floats(0.1, 500), st.floats(0.5, 200), st.floats(0.5, 20))
def test_joint_condition_is_necessary(kp, ki, alpha, m):
    # a negative margin means the decoupled cubic m s^3 + alpha s^2 + alpha kp s + alpha ki is
    # not Hurwitz: it has a root with real part >= 0
    margin = joint_condition([kp], [ki], alpha, m)[0]
    roots = np.roots([m, alpha, alpha * kp, alpha * ki])
    if margin < -1e-9:
        assert roots.real.max() > -1e-7
    if margin > 1e-9:
        assert roots.real.max() < 0


def test_random_gain_sets_are_separated_by_the_test(paper):
    """44 random gain sets (K_P^2 > 2 K_I): the regulation test over the reference's box
    separates the loops that diverge in a long noise-free simulation from the bounded ones."""
    rng = np.random.default_rng(13)
    sets = []
    while len(sets) < 44:
        kp = np.exp(rng.uniform(np.log(2), np.log(100), 2))
        ki = np.array([np.exp(rng.uniform(0, np.log(min(1000, p * p / 2.2)))) for p in kp])
        sets.append(eo.PIDGains(kp, ki, 2.0, float(np.exp(rng.uniform(0, np.log(100))))))
    diverged = disproved = 0
    for g in sets:
        run = eo.simulate(paper, g, "paper", duration=96.0, dt=1e-3,
                          disturbance=["0.5*sin(t)", "0.5*sin(2*t)"], bounds=False)
        X = np.abs(np.hstack([run.eps, run.e, run.edot]))
        X = np.where(np.isfinite(X), X, np.inf).max(axis=1)
        w = [X[k * 8000:(k + 1) * 8000].max() for k in range(12)]
        grows = run.diverged or w[-1] > 2 * w[5]
        r = regulation_test(g, paper, PAPER_BOX)
        assert r.disproved == grows, (g, w, r.max_real)
        diverged += grows
        disproved += r.disproved
    assert 5 <= diverged <= 39  # both kinds occur, so the test could have failed
