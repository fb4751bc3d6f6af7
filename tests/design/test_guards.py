"""The loop guards: what the heuristic family promises, and why it is needed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.gains import PIDGains
from elgain_opt.simulate.horizon import simulate


@given(st.integers(2, 4), st.integers(0, 10_000), st.floats(0.0, 0.99))
def test_stability_guard_implies_hurwitz_for_constant_inertia(n, seed, frac):
    """alpha K_P,i > m^* K_I,i (the guard with factor 1) makes the linear loop Hurwitz."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    M = A @ A.T + 0.1 * np.eye(n)
    m_hi = np.linalg.eigvalsh(M)[-1]
    alpha = float(np.exp(rng.uniform(0, 4)))
    kp = np.exp(rng.uniform(-1, 4, n))
    ki = alpha * kp / m_hi * frac + 1e-9
    Mi = np.linalg.inv(M)
    Z, eye = np.zeros((n, n)), np.eye(n)
    Acl = np.block([[Z, eye, Z], [Z, Z, eye],
                    [-alpha * Mi @ np.diag(ki), -alpha * Mi @ np.diag(kp), -alpha * Mi]])
    assert np.linalg.eigvals(Acl).real.max() < 0


def test_gains_breaking_the_guard_diverge_although_theorem1_applies():
    """The theory treats w as exogenous; alpha K_P < m K_I makes the real loop unstable."""
    g = PIDGains([50, 50], [400, 400], 2, 32)  # K_P^2 > 2 K_I holds
    res = simulate("paper_2dof", g, "paper", 8.0, 1e-3, bounds=False)
    assert not math.isfinite(res.metrics["x_inf"]) or res.metrics["x_inf"] > 1e3


def test_guard_family_caps_ki_and_alpha_as_it_states(problem):
    g = problem.guards
    kp = np.array([10.0, 40.0])
    cap = g.ki_cap(30.0, kp)
    assert np.allclose(30.0 * kp, problem.stability_factor * problem.m_hi * cap)
    assert g.alpha_max() * problem.spec.period == pytest.approx(problem.m_lo, rel=1e-12)


@given(st.integers(0, 6), st.floats(0.01, 0.99), st.booleans())
def test_the_sampling_guard_with_delay_is_the_schur_boundary(D, frac, inside):
    """z^(D+1) - z^D + a (the velocity loop with D samples of delay) is Schur stable iff
    a < 2 sin(pi / (2 (2D + 1))); the guard keeps half of that (alpha dt <= m_* factor)."""
    from elgain_opt.design.guards import HeuristicGuards

    g = HeuristicGuards(2.0, 1.0, 2.0, 1.0, D)
    bound = 2 * g.delay_factor
    a = bound * (frac if inside else 1 + frac)
    roots = np.roots([1.0, -1.0, *([0.0] * (D - 1)), a] if D else [1.0, a - 1.0])
    assert (np.abs(roots).max() < 1) == inside
    assert g.alpha_max() == pytest.approx(bound / 2)


@given(st.floats(0.5, 200), st.floats(0.05, 500), st.floats(0.5, 100), st.floats(0.5, 20))
def test_the_stability_guard_at_factor_one_is_the_certificates_necessary_condition(kp, ki,
                                                                                    alpha, m):
    """alpha K_P >= m K_I (the guard with f = 1) holds iff the closed-loop certificate's smooth
    necessary joint condition (Routh-Hurwitz at decay rate 0) is >= 0."""
    from elgain_opt.certify.regulation import joint_condition
    from elgain_opt.design.guards import HeuristicGuards

    margin = alpha * kp - m * ki
    if abs(margin) < 1e-9 * alpha * kp:
        return
    assert (margin > 0) == (joint_condition([kp], [ki], alpha, m)[0] > 0)
    assert np.allclose(HeuristicGuards(1.0, 1.0, m, 1e-3).ki_cap(alpha, [kp]), alpha * kp / m)
