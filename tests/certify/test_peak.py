"""Sound ||x||_inf bounds: closed forms, exactness, (b) <= (a), and soundness against L1 gains."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sl
from hypothesis import given, settings
from hypothesis import strategies as st

from elgain_opt import PIDGains, ValidationError
from elgain_opt.certify.joint_blocks import p_block, q_block
from elgain_opt.certify.peak import beta_max, level_set_bound, level_set_core, peak_bounds

PAPER_M = (5.076884692381854, 11.243115307618146)  # m_lo, m_hi of the paper's arm (computed
# by elgain_opt.model.properties; test_certify checks them against the model)


def test_level_set_core_closed_forms_match_matrices():
    kp, ki, a0, a1, mlo, mhi = 12.0, 30.0, 1.5, 7.0, 0.8, 2.5
    c, pinv = level_set_core(kp, ki, a0, a1, mlo, mhi)
    Plo = np.array(p_block(kp, ki, a0 + a1, mlo))
    assert np.allclose(pinv[0], np.diag(np.linalg.inv(Plo)), rtol=1e-12)
    Q = np.array(q_block(kp, ki, a0, a1))
    Phi = np.array(p_block(kp, ki, a0 + a1, mhi))
    assert abs(c[0] - sl.eigh(Q, Phi, eigvals_only=True)[0]) < 1e-12 * abs(c[0]) * 100


def test_exact_level_set_matches_float_core_and_rounds_up():
    g = PIDGains([15, 10], [15, 40], 2, 32)
    pb = peak_bounds(g, *PAPER_M, sdp=False)
    fl = level_set_bound(g.kp, g.ki, g.alpha0, g.alpha1, *PAPER_M)
    assert pb.level_set.sound and pb.level_set.verified.all()
    assert np.all(pb.level_set.per_unit >= fl * (1 - 1e-9))
    assert np.allclose(pb.level_set.per_unit, fl, rtol=1e-8)
    assert pb.sdp is None


def test_bounds_scale_linearly_and_initial_state_counts():
    g = PIDGains([15, 15], [15, 15], 2, 8)
    pb = peak_bounds(g, *PAPER_M)
    b1, b3 = pb.x_bound(1.0), pb.x_bound(3.0)
    for method in ("level_set", "sdp"):
        assert b3[method]["x_inf"] == pytest.approx(3 * b1[method]["x_inf"], rel=1e-12)
        assert b1[method]["sound"]
    assert b1["x_inf"] == min(b1["level_set"]["x_inf"], b1["sdp"]["x_inf"])
    # with W = 0 the state never leaves V's level through x0, which contains x0 itself
    x0 = [0.01, -0.02, 0.03, 0.0, 0.1, -0.2]
    b0 = pb.x_bound(0.0, x0=x0)
    assert not b0["x0_zero"]
    for method in ("level_set", "sdp"):
        comp = [b0[method]["eps"], b0[method]["e"], b0[method]["edot"]]
        for k in range(3):
            for j in range(2):
                assert comp[k][j] >= abs(x0[2 * k + j])
    assert pb.x_bound(0.0)["x_inf"] == 0.0


def _l1_gains(kp, ki, alpha, m, horizon=40.0, steps=40001):
    """L1 norms of the impulse responses w_j -> (eps_j, e_j, edot_j) for constant M = m I.

    A constant M with C = 0 satisfies Mdot = C + C^T, so it is one admissible closed loop
    (4.14); its worst peak over |w_j| <= 1 is exactly this L1 norm.
    """
    A = np.array([[0, 1, 0], [-ki, -kp, 1], [0, 0, -alpha / m]])
    z = np.array([0.0, 0.0, 1.0 / m])
    out = np.array([[1, 0, 0], [0, 1, 0], [-ki, -kp, 1]])
    dt = horizon / (steps - 1)
    step = sl.expm(A * dt)
    ys = np.empty((steps, 3))
    for i in range(steps):
        ys[i] = out @ z
        z = step @ z
    ys = np.abs(ys)
    return (ys[:-1] + ys[1:]).sum(axis=0) * dt / 2


@pytest.mark.parametrize(("kp", "ki", "a0", "a1", "mlo", "mhi"), [
    (15, 15, 2, 32, *PAPER_M),
    (15, 15, 2, 4, *PAPER_M),
    (3, 1, 0.5, 2, 1.0, 4.0),
    (40, 700, 1, 50, 0.2, 3.0),
])
def test_bounds_are_never_below_a_realisable_peak(kp, ki, a0, a1, mlo, mhi):
    pb = peak_bounds(PIDGains([kp], [ki], a0, a1), mlo, mhi)
    for m in (mlo, mhi):
        l1 = _l1_gains(kp, ki, a0 + a1, m)
        # 0.5 % margin for the quadrature of the L1 norm
        assert np.all(pb.sdp.per_unit[:, 0] >= 0.995 * l1)
        assert np.all(pb.level_set.per_unit[:, 0] >= 0.995 * l1)


@st.composite
def gains_and_inertia(draw):
    n = draw(st.integers(1, 3))
    kp = [draw(st.floats(0.5, 60)) for _ in range(n)]
    ki = [draw(st.floats(0.02, 0.98)) * p * p / 2 for p in kp]
    a0 = draw(st.floats(0.1, 20))
    a1 = draw(st.floats(0.1, 100))
    mlo = draw(st.floats(0.05, 20))
    mhi = mlo * draw(st.floats(1.0, 10))
    return PIDGains(kp, ki, a0, a1), mlo, mhi


@settings(max_examples=15, deadline=None)
@given(gains_and_inertia())
def test_sdp_bound_is_never_larger_than_level_set(case):
    g, mlo, mhi = case
    pb = peak_bounds(g, mlo, mhi)
    assert pb.level_set.sound
    assert pb.sdp.verified.all(), pb.sdp.details
    assert np.all(pb.sdp.per_unit <= pb.level_set.per_unit * (1 + 1e-6)), (
        pb.sdp.per_unit, pb.level_set.per_unit)


def test_uncertified_inertia_is_not_sound():
    pb = peak_bounds(PIDGains([15], [15], 2, 8), 5.0, 11.0, certified=False)
    assert not pb.level_set.sound and not pb.sdp.sound
    out = pb.x_bound(1.0)
    assert out["x_inf"] is None and not out["sound"]


def test_beta_max():
    assert beta_max(15, 15, 34, 11.0) == pytest.approx(2 * (15 - math.sqrt(225 - 60)) / 2)
    assert beta_max(2, 3, 34, 11.0) == pytest.approx(2.0)  # complex roots: real part kp/2
    assert beta_max(50, 10, 1, 10.0) == pytest.approx(0.2)  # the h-h entry binds


@pytest.mark.parametrize(("args", "message"), [
    ((0.0, 1.0), r"inertia_bounds: expected two finite numbers 0 < m_lo <= m_hi"),
    ((2.0, 1.0), r"inertia_bounds: expected two finite numbers"),
    ((math.nan, 1.0), r"inertia_bounds: expected two finite numbers"),
    (("a", 1.0), r"inertia_bounds: expected two numbers"),
])
def test_bad_inertia_bounds(args, message):
    with pytest.raises(ValidationError, match=message):
        peak_bounds(PIDGains([15], [15], 2, 8), *args, sdp=False)


def test_bad_w_and_x0():
    pb = peak_bounds(PIDGains([15], [15], 2, 8), 1.0, 2.0, sdp=False)
    with pytest.raises(ValidationError, match=r"w_bound: expected a finite number >= 0"):
        pb.x_bound(-1.0)
    with pytest.raises(ValidationError, match=r"x0: expected 3 finite numbers"):
        pb.x_bound(1.0, x0=[0.0, 1.0])
