"""The decoupled closed-loop certificate on URDF chains (numeric-only models): the per-joint
inequalities it adds are sound (sampled M, G never break them), a 7-joint arm is proved with
an exact re-check, and its a priori bounds hold in simulations; the arm7_real design's gains
are not (yet) proved, and the certificate says why."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st

import elgain_opt as eo
from elgain_opt.certify.closed_loop import Status, _joint_terms, closed_loop_certificate
from elgain_opt.certify.exact import fraction
from elgain_opt.model.chain import chain_model
from elgain_opt.model.properties import loop_constants
from elgain_opt.simulate.signals import ExpressionReference

ARMATURE = [0.6, 0.6, 0.3, 0.3, 0.15, 0.1, 0.1]
REF_BOX = np.array([[-0.303, 0.4], [0.582, 0.9], [-0.227, 0.3], [-1.3, -0.7], [-0.3, 0.3],
                    [0.3, 0.7], [-0.5, 0.5]])
#: A slow sinusoid about a bent pose (joint 1 moves), for the proved 7-joint case.
REFERENCE = ["0.1*sin(0.5*t)", "0.6", "0", "-1.0", "0", "0.5", "0"]


@pytest.fixture(scope="module")
def arm7():
    return eo.load_model(eo.example_path("arm7.urdf"), armature=ARMATURE)


@pytest.fixture(scope="module")
def terms(arm7):
    box = REF_BOX + np.array([-0.05, 0.05])
    lc = loop_constants(arm7, box)
    return box, lc, _joint_terms(lc, float, 0.1)


@pytest.fixture(scope="module")
def sample(arm7):
    n = arm7.n
    q = ca.SX.sym("q", n)
    nm = arm7.numeric()
    f = ca.Function("f", [q], [nm.fn.M(q), ca.jacobian(nm.fn.g(q), q)])
    return lambda x: [np.array(o) for o in f(x)]


@given(seed=st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_each_per_joint_inequality_holds_at_sampled_states(terms, sample, seed):
    """M <= diag(mu_up) (Gershgorin), M >= diag(floor) (armature), |(M - diag(m_c)) y|^2 <=
    sum_k w_M,k y_k^2 and |(G - diag(g_c)) e|^2 <= sum_k w_G,k e_k^2 (Cauchy-Schwarz per
    row), for M, G at random q in the box and random y, e."""
    box, _, jt = terms
    rng = np.random.default_rng(seed)
    M, G = sample(rng.uniform(box[:, 0], box[:, 1]))
    up = np.diag([t["mu_up"] for t in jt])
    lo = np.diag([t["floor"] for t in jt])
    assert np.linalg.eigvalsh(up - M)[0] >= -1e-12
    assert np.linalg.eigvalsh(M - lo)[0] >= -1e-12
    for _ in range(5):
        y = rng.normal(size=7) * rng.uniform(0, 3, 7)
        dM = M - np.diag([t["m_c"] for t in jt])
        assert np.sum((dM @ y) ** 2) <= sum(t["w_M"] * v * v for t, v in zip(jt, y,
                                                                              strict=True))
        dG = G - np.diag([t["g_c"] for t in jt])
        assert np.sum((dG @ y) ** 2) <= sum(t["w_G"] * v * v for t, v in zip(jt, y,
                                                                              strict=True))


def test_exact_per_joint_terms_are_the_float_ones(terms):
    """The re-proof forms the same numbers in rationals (no float rounding in the proof)."""
    _, lc, jt = terms
    ex = _joint_terms(lc, fraction, fraction(0.1))
    for a, b in zip(jt, ex, strict=True):
        for k in a:
            assert float(b[k]) == pytest.approx(a[k], rel=1e-12, abs=1e-300)


@pytest.fixture(scope="module")
def heavy7():
    """arm7.urdf with 3 kg m^2 of armature per joint (gravity on): numeric-only, 7 joints."""
    base = eo.load_model(eo.example_path("arm7.urdf"), armature=[3.0] * 7)
    return chain_model(base.chain, lazy=True)


@pytest.fixture(scope="module")
def proved7(heavy7):
    g = eo.PIDGains([20] * 7, [20] * 7, 1, 60)
    return g, closed_loop_certificate(g, heavy7, reference=ExpressionReference(REFERENCE),
                                      disturbance_bound=0.5, dt=1e-3, horizon=8.0)


def test_a_seven_joint_chain_is_proved_with_an_exact_recheck(proved7):
    _, c = proved7
    assert c.status is Status.PROVED and c.method == "decoupled" and c.exact_verified
    assert c.region["constants"]["method"].startswith("interval arithmetic")
    assert "M_diag" in c.region["constants"]
    assert c.bounds.x_inf < 1.0


@pytest.mark.parametrize("disturbance", [
    ["0.5*sin(3*t)", "0", "0", "0", "0", "0", "0"],
    ["0", "0", "0", "0", "0", "0", "0.5*tanh(50*sin(20*t))"],
    [f"{0.5 / np.sqrt(7):.6f}*sin({k + 1}*t)" for k in range(7)],
], ids=["joint1", "bang-bang-joint7", "spread"])
def test_the_proved_chain_stays_inside_its_a_priori_bounds(heavy7, proved7, disturbance):
    g, c = proved7
    run = eo.simulate(heavy7, g, REFERENCE, duration=8.0, dt=1e-3, disturbance=disturbance,
                      bounds=False)
    for key in ("eps", "e", "edot", "tau"):
        sim = np.asarray(run.per_joint[key])
        assert np.all(sim <= np.asarray(getattr(c.bounds, key))), (key, sim)


def test_gravity_free_chain_bounds_are_smaller(heavy7, proved7):
    """Sanity of the inverse-dynamics shift: without gravity the integrator has nothing to
    build up, and the a priori eps bound drops."""
    g, c = proved7
    free = chain_model(replace(heavy7.chain, gravity=sp.Integer(0)), lazy=True)
    c0 = closed_loop_certificate(g, free, reference=ExpressionReference(REFERENCE),
                                 disturbance_bound=0.5, dt=1e-3, horizon=8.0)
    assert c0.proved and max(c0.bounds.eps) < max(c.bounds.eps)


def test_direct_clarabel_matches_the_cvxpy_form_decoupled(heavy7, direct_and_cvxpy):
    """The decoupled SDP posed to Clarabel directly (svec layout, cones) is the cvxpy problem:
    the same optimum up to the solvers' tolerance, and the direct solution satisfies every
    joint's block, Pi > 0 and the Schur rows of t in floating point."""
    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.reference import NoiseBound

    lm = cl._loop_model(heavy7)
    rb = cl._ref_bounds(heavy7, ExpressionReference(REFERENCE), lm, 8.0)
    g = eo.PIDGains([20] * 7, [20] * 7, 1, 60)
    kp, ki, alpha = np.array(g.kp, float), np.array(g.ki, float), float(g.alpha)
    region = cl._Region(0.33, 0.06, 0.49)
    qbox = np.array(rb.box) + np.array([-1.0, 1.0]) * region.Ee
    lc = lm.constants(qbox)
    m_lo, m_hi, _ = lm.inertia(None)
    co, _ = cl._coeffs(float, lam=0.3, lc=lc, rb=rb, reg=region, kp=kp, ki=ki, alpha=alpha,
                       D=0.5, dt=1e-3, noise=NoiseBound(), m_lo=m_lo, m_hi=m_hi,
                       k_vertex=False, n=7)
    pb = cl._Problem(kp, ki, alpha, True, None, co, np.array(rb.ID0) / (alpha * ki),
                     lc if cl._per_joint_tighter(lc, co) else None)
    assert pb.joint is not None and np.any(pb.phi0 > 0)  # the per-joint terms and V(0) rows
    direct, via_cvxpy = direct_and_cvxpy(pb)
    # the direct optimum may be lower: cvxpy's Clarabel (Ruiz equilibration on) stalls above it
    # (here 16 %, its V(0) row not tight; 11 % before the reference's |ID(0)| was bounded at
    # q_d(0) itself); every constraint of the direct solution is then checked in floating
    # point below, so a lower t is not a missing constraint
    assert 0.8 * via_cvxpy["t"] <= direct["t"] <= via_cvxpy["t"] * (1 + 1e-2)
    th = direct["theta"]
    assert np.linalg.eigvalsh(direct["Pi"]).min() > 0
    from elgain_opt.certify.loop_lmi import _input_bounds, _problem_joint_terms

    U = np.array([float(u) for u in _input_bounds(pb.co, True)])
    assert np.all(direct["sig"] >= 0) and np.all(direct["tau"] >= 0)
    assert direct["sig"] @ U ** 2 <= pb.co.lam * (1 + 1e-6)       # the level's budget
    ups = [t["mu_up"] for t in _problem_joint_terms(pb, False)]
    v0 = sum((direct["S"][j][0][0] + ups[j] * direct["Pi"][0][0]) * pb.phi0[j] ** 2
             for j in range(7)) / 2
    assert v0 <= 1 + 1e-6                                          # V(0) <= c = 1
    s0 = 6 + 3 * 7
    for blk, groups, _ in cl._blocks_of(pb, exact=False):
        cols = np.r_[0:6, 6 + 3 * blk: 9 + 3 * blk, s0: len(th)]
        F = np.tensordot(th[cols], np.array(cl._theta_groups(groups), float), 1)
        assert np.linalg.eigvalsh((F + F.T) / 2).max() < 0
        Pinv = np.linalg.inv(cl._p_lo(pb, direct["Pi"], direct["S"], blk))
        assert np.all(2 * np.diag(Pinv) <= direct["t"] * (1 + 1e-6))


def test_entrywise_inverse_dynamics_bounds_contain_the_sampled_ones(arm7):
    """A chain's per-joint bounds of ID = M qdd_d + C qd_d + g along a reference (from the
    entrywise bounds of M, G, dM/dq and the Christoffel symbols over q_d's box and over each
    slice of the reference's time, and at q_d(0)): sampled ID, ID' (finite differences, 1 ms)
    and ID(0) stay inside, they are well below the structural formula (which they replace
    where tighter), and within a factor 2 of the sampled ones."""
    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.reference import reference_bounds

    exprs = ["0.4*sin(0.5*t)", "0.6 + 0.3*sin(0.4*t)", "0.3*sin(0.5*t)", "-1.0 + 0.3*sin(0.6*t)",
             "0.3*sin(0.7*t)", "0.5 + 0.2*sin(0.8*t)", "0.5*sin(t)"]
    ref = ExpressionReference(exprs)
    lm = cl._loop_model(arm7)
    rb = cl._ref_bounds(arm7, ref, lm, 8.0)
    assert rb.dID_joint is not None and "entrywise" in rb.method
    structural = reference_bounds(arm7, ref, horizon=8.0, constants=loop_constants(arm7))
    assert rb.dID < 0.5 * structural.dID
    ts = np.arange(0.0, 8.0 + 1e-9, 1e-3)
    ID = np.asarray(arm7.numeric().inverse_dynamics(*ref.evaluate(ts)), float).reshape(len(ts), -1)
    dID = np.diff(ID, axis=0) / 1e-3   # a mean of ID' over each step: within sup|ID'|
    assert np.all(np.abs(ID).max(axis=0) <= np.array(rb.ID_joint))
    assert np.all(np.abs(dID).max(axis=0) <= np.array(rb.dID_joint))
    assert np.linalg.norm(dID, axis=1).max() <= rb.dID
    assert np.all(np.abs(ID[0]) <= np.array(rb.ID0))
    # ... and close to them: over the whole box, joint 2's sup|ID'| bound was 3.1x the sampled
    # one and |ID(0)| 2.7x; slice by slice (and at the point q_d(0)) 1.6x and 1.02x
    assert "each slice" in rb.method
    assert rb.dID_joint[1] <= 2 * np.abs(dID[:, 1]).max()
    assert rb.dID <= 2 * np.linalg.norm(dID, axis=1).max()
    assert np.all(np.array(rb.ID0) <= 1.05 * np.abs(ID[0]) + 0.01)


def test_a_reference_that_hardly_moves_keeps_sound_inverse_dynamics_bounds(arm7):
    """One slice (a reference of one piece that hardly moves) adds nothing to the whole box's
    bounds, and must not take anything away: sampled ID (gravity at the pose, mostly), ID'
    and ID(0) stay inside."""
    import elgain_opt.certify.closed_loop as cl

    ref = ExpressionReference(["0.01*sin(t)", "0.6", "0", "-1.0", "0", "0.5", "0"])
    rb = cl._ref_bounds(arm7, ref, cl._loop_model(arm7), 8.0)
    assert "each slice" not in rb.method and "q_d(0)" in rb.method
    ts = np.arange(0.0, 8.0 + 1e-9, 1e-3)
    ID = np.asarray(arm7.numeric().inverse_dynamics(*ref.evaluate(ts)), float).reshape(len(ts), -1)
    dID = np.diff(ID, axis=0) / 1e-3
    assert np.abs(ID).max() > 10    # the shoulder holds the arm up: a bound of 0 would fail
    assert np.all(np.abs(ID).max(axis=0) <= np.array(rb.ID_joint))
    assert np.all(np.abs(dID).max(axis=0) <= np.array(rb.dID_joint))
    assert np.all(np.abs(ID[0]) <= np.array(rb.ID0))


@pytest.fixture(scope="module")
def planar2():
    """The two-link URDF arm as a chain without SymPy terms (the chain's own bounds)."""
    from pathlib import Path

    from elgain_opt.model.urdf import read_chain

    urdf = Path(__file__).resolve().parents[2] / "examples" / "planar2.urdf"
    return chain_model(read_chain(str(urdf)).with_armature(0.1), lazy=True)


@given(lo=st.lists(st.floats(-1.5, 1.0), min_size=2, max_size=2),
       width=st.lists(st.floats(0.0, 0.5), min_size=2, max_size=2),
       before=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2))
@settings(max_examples=20, deadline=None)
def test_a_chain_box_contains_the_request_and_does_not_depend_on_history(planar2, lo, width,
                                                                         before):
    """The constants a chain's loop model gives for a box hold on a box containing it, and
    are those a fresh loop model gives: a wider box asked for first (an earlier certificate's
    region) does not loosen them."""
    from elgain_opt.certify.loop_model import _LoopModel

    box = np.column_stack([lo, np.array(lo) + np.array(width)])
    fresh = _LoopModel(planar2).constants(box)
    used = _LoopModel(planar2)
    used.constants(box + np.column_stack([-np.array(before), np.array(before)]))
    again = used.constants(box)
    held = np.array(fresh.box)
    assert np.all(held[:, 0] <= box[:, 0]) and np.all(box[:, 1] <= held[:, 1])
    assert again.box == fresh.box and again.to_dict() == fresh.to_dict()


def test_the_sliced_d1_sector_holds_at_sampled_states_and_is_tighter(arm7):
    """|D1| <= a |e|_2 with a = d1_gain over the reference's slices (D1 = [M(q) - M(q_d)]
    qdd_d + [C(q, qd_d) - C(q_d, qd_d)] qd_d, q = q_d - e, |e_j| <= E_e): sampled D1 and its
    Jacobian stay inside, and a is far below the scalar L_M Q2 + L_C Q1^2 it caps; kc_gain
    is below half of 2 c^* Q1 (its containment: the test after this one); the slices and the
    bounds survive the disk cache's JSON round trip."""
    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.cache import bounds_from_dict

    exprs = ["0.4*sin(0.5*t)", "0.6 + 0.3*sin(0.4*t)", "0.3*sin(0.5*t)", "-1.0 + 0.3*sin(0.6*t)",
             "0.3*sin(0.7*t)", "0.5 + 0.2*sin(0.8*t)", "0.5*sin(t)"]
    ref = ExpressionReference(exprs)
    lm = cl._loop_model(arm7)
    rb = cl._ref_bounds(arm7, ref, lm, 8.0)
    assert rb.slices is not None and len(rb.slices) == 8
    assert bounds_from_dict(rb.to_dict()) == rb
    Ee = 0.1
    a = lm.d1_gain(rb.slices, Ee)
    k = lm.kc_gain(rb.slices, Ee)
    lc = lm.constants(np.array(rb.box) + np.array([-Ee, Ee]))
    assert a is not None and a < 0.2 * (lc.L_M * rb.Q2 + lc.L_C * rb.Q1 ** 2)
    assert k is not None and k < 0.5 * 2 * lc.c_star * rb.Q1
    n = arm7.n
    nm = arm7.numeric()
    q, v, w = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("w", n)
    f = nm.fn.M(q) @ w + nm.fn.C(q, v) @ v
    F = ca.Function("F", [q, v, w], [f, ca.jacobian(f, q)])
    rng = np.random.default_rng(3)
    ts = rng.uniform(0.0, 8.0, 400)
    Q, QD, QDD = (np.asarray(x, float).reshape(len(ts), -1) for x in ref.evaluate(ts))
    worst = 0.0
    for i in range(len(ts)):
        e = rng.uniform(-Ee, Ee, n) * (rng.uniform() < 0.5 or rng.uniform(0, 1, n))
        D1 = np.array(F(Q[i] - e, QD[i], QDD[i])[0]) - np.array(F(Q[i], QD[i], QDD[i])[0])
        assert np.linalg.norm(D1) <= a * np.linalg.norm(e) + 1e-12
        worst = max(worst, np.linalg.norm(np.array(F(Q[i] - e, QD[i], QDD[i])[1]), 2))
    assert worst <= a and worst > 0.01 * a   # inside, and not vacuous by orders of magnitude


@given(amp=st.lists(st.floats(0.0, 0.8), min_size=2, max_size=2),
       freq=st.lists(st.floats(0.1, 3.0), min_size=2, max_size=2),
       offset=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
       Ee=st.floats(0.0, 0.3), seed=st.integers(0, 1000), ramp=st.booleans())
@example(amp=[0.05, 0.05], freq=[3.0, 3.0], offset=[0.0, 0.5], Ee=0.05, seed=0, ramp=False)
@example(amp=[0.8, 0.8], freq=[1.0, 1.0], offset=[0.0, 0.5], Ee=0.05, seed=0, ramp=True)
@settings(max_examples=15, deadline=None)
def test_the_sliced_d1_sector_holds_for_any_reference(planar2, amp, freq, offset, Ee, seed,
                                                      ramp):
    """For sinusoids of any amplitude, frequency and offset (one to eight slices), or ramps
    over the same amplitude in the 4 s (qdd_d = 0: D1 is all Christoffel), and any E_e:
    |D1(t, e)| <= d1_gain |e|_2 and |Kc(q, qd_d) u| <= kc_gain |u|_2 at sampled t, |e_j| <=
    E_e, q = q_d - e and any u. The examples: a fast small
    sinusoid, where the inertia term dominates,
    and a ramp, where only the Christoffel term is left (each fails when its part of
    d1_gain is dropped)."""
    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.loop_model import _LoopModel

    # within the elbow's range +-2.6 (outside it the chain's box bounds, and d1_gain, are not
    # available: the certificate keeps the scalar bound)
    form = "{o:.4f} + {a:.4f}*t/4" if ramp else "{o:.4f} + {a:.4f}*sin({w:.4f}*t)"
    exprs = [form.format(o=o, a=a, w=w) for a, w, o in zip(amp, freq, offset, strict=True)]
    ref = ExpressionReference(exprs)
    lm = _LoopModel(planar2)
    rb = cl._ref_bounds(planar2, ref, lm, 4.0)
    a = lm.d1_gain(rb.slices, Ee)
    k = lm.kc_gain(rb.slices, Ee)
    assert a is not None and k is not None
    nm = planar2.numeric()
    q, v, w = ca.SX.sym("q", 2), ca.SX.sym("v", 2), ca.SX.sym("w", 2)
    F = ca.Function("F", [q, v, w], [nm.fn.M(q) @ w + nm.fn.C(q, v) @ v])
    Kc = ca.Function("Kc", [q, v, w], [nm.fn.C(q, v) @ w + nm.fn.C(q, w) @ v])
    rng = np.random.default_rng(seed)
    ts = rng.uniform(0.0, 4.0, 200)
    Q, QD, QDD = (np.asarray(x, float).reshape(len(ts), -1) for x in ref.evaluate(ts))
    for i in range(len(ts)):
        e = rng.uniform(-Ee, Ee, 2)
        D1 = np.array(F(Q[i] - e, QD[i], QDD[i])) - np.array(F(Q[i], QD[i], QDD[i]))
        assert np.linalg.norm(D1) <= a * np.linalg.norm(e) + 1e-12
        u = rng.normal(size=2)
        assert np.linalg.norm(np.array(Kc(Q[i] - e, QD[i], u))) <= k * np.linalg.norm(u) + 1e-12


def test_each_joint_block_has_its_own_drift_multiplier(heavy7):
    """Decoupled form: the inputs are p, d, nu, delta and then p_j per joint; joint j's block
    has a term only in its own p_j slot (so a joint with a small drift pays only for it),
    the bounds of those slots are the per-joint U_p,j, and their sum of squares is the
    ball's square, which stays an input too."""
    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.loop_lmi import _input_bounds
    from elgain_opt.certify.reference import NoiseBound

    lm = cl._loop_model(heavy7)
    rb = cl._ref_bounds(heavy7, ExpressionReference(REFERENCE), lm, 8.0)
    g = eo.PIDGains([20] * 7, [20] * 7, 1, 60)
    kp, ki, alpha = np.array(g.kp, float), np.array(g.ki, float), float(g.alpha)
    lc = lm.constants(np.array(rb.box))
    co, _ = cl._coeffs(float, lam=0.3, lc=lc, rb=rb, reg=cl._Region(0.0, 0.0, 0.0), kp=kp,
                       ki=ki, alpha=alpha, D=0.5, dt=1e-3, noise=NoiseBound(), m_lo=1.0,
                       m_hi=10.0, k_vertex=False, n=7)
    U = _input_bounds(co, True)
    assert len(U) == 4 + 7 and tuple(U[4:]) == co.U_pj
    assert U[0] <= np.linalg.norm(U[4:]) * (1 + 1e-12)
    pb = cl._Problem(kp, ki, alpha, True, None, co, np.zeros(7), None)
    for j, groups, _ in cl._blocks_of(pb, exact=False):
        slots = [np.abs(np.array(Q, float)).max() > 0 for Q in groups["sig"][4:]]
        assert slots == [k == j for k in range(7)]


def test_a_solution_whose_lower_forms_are_not_positive_is_a_failed_solve(heavy7):
    """The fixed point reads bounds from the inverse of V's lower forms; a solution whose
    forms are not positive definite bounds nothing, and is a failure, not a region."""
    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.loop_region import _forms_positive
    from elgain_opt.certify.reference import NoiseBound

    lm = cl._loop_model(heavy7)
    rb = cl._ref_bounds(heavy7, ExpressionReference(REFERENCE), lm, 8.0)
    g = eo.PIDGains([20] * 7, [20] * 7, 1, 60)
    kp, ki, alpha = np.array(g.kp, float), np.array(g.ki, float), float(g.alpha)
    lc = lm.constants(np.array(rb.box))
    m_lo, m_hi, _ = lm.inertia(None)
    co, _ = cl._coeffs(float, lam=0.3, lc=lc, rb=rb, reg=cl._Region(0.0, 0.0, 0.0), kp=kp,
                       ki=ki, alpha=alpha, D=0.5, dt=1e-3, noise=NoiseBound(), m_lo=m_lo,
                       m_hi=m_hi, k_vertex=False, n=7)
    pb = cl._Problem(kp, ki, alpha, True, None, co, np.array(rb.ID0) / (alpha * ki),
                     lc if cl._per_joint_tighter(lc, co) else None)
    sol = cl._solve_sdp(pb)
    assert "failed" not in sol and _forms_positive(pb, sol)
    bad = dict(sol, S=[np.array(S) - np.eye(2) * 10 * np.abs(S).max() for S in sol["S"]])
    assert not _forms_positive(pb, bad)


@pytest.fixture(scope="module")
def real7():
    """examples/arm7_real.toml's arm, reference and design gains (8 slices of its time)."""
    from elgain_opt.design.problem import prepare
    from elgain_opt.design.proof import proof_scenario

    p = prepare(eo.PerformanceSpec.from_toml(eo.example_path("arm7_real.toml")))
    return p.model, proof_scenario(p)


def test_the_constants_along_the_slices_hold_at_sampled_states(real7):
    """The region's constants tightened slice by slice (scalars the largest over the slices,
    hulls their union): M(q) and G(q) at q = q_d(t) - e, |e_j| <= E_e, stay in the hulls,
    |C(q, x)| <= c^* |x|, |M(q) - M(q_d)| <= L_M |e| and |g(q)_j| <= sup|g_j|; and c^* and
    L_C are well below the whole box's."""
    import elgain_opt.certify.closed_loop as cl

    model, sc = real7
    lm = cl._loop_model(model)
    rb = cl._ref_bounds(model, sc.reference, lm, sc.horizon)
    Ee = 0.05
    whole = lm.constants(np.array(rb.box) + np.array([-Ee, Ee]))
    lc = lm.along_slices(whole, rb.slices, Ee)
    assert lc.c_star < 0.6 * whole.c_star and lc.L_C < 0.3 * whole.L_C
    n = model.n
    nm = model.numeric()
    q, x = ca.SX.sym("q", n), ca.SX.sym("x", n)
    F = ca.Function("F", [q, x], [nm.fn.M(q), ca.jacobian(nm.fn.g(q), q), nm.fn.C(q, x) @ x,
                                  nm.fn.g(q)])
    rng = np.random.default_rng(5)
    ts = rng.uniform(0.0, sc.horizon, 300)
    Q = np.asarray(sc.reference.evaluate(ts)[0], float).reshape(len(ts), -1)
    for i in range(len(ts)):
        e = rng.uniform(-Ee, Ee, n)
        xv = rng.normal(size=n)
        M, G, Cx, g = (np.array(o) for o in F(Q[i] - e, xv))
        M0 = np.array(F(Q[i], xv)[0])
        for j in range(n):
            assert lc.M_diag[j][0] - 1e-12 <= M[j, j] <= lc.M_diag[j][1] + 1e-12
            assert lc.G_diag[j][0] - 1e-12 <= G[j, j] <= lc.G_diag[j][1] + 1e-12
            assert abs(g.ravel()[j]) <= lc.g_joint[j] + 1e-12
            for k in range(n):
                if k != j:
                    assert abs(M[j, k]) <= lc.M_off[j][k] + 1e-12
                    assert abs(G[j, k]) <= lc.G_off[j][k] + 1e-12
        assert np.linalg.norm(Cx) <= lc.c_star * np.linalg.norm(xv) ** 2 + 1e-12
        assert np.linalg.norm(M - M0, 2) <= lc.L_M * np.linalg.norm(e) + 1e-12


#: The gains `elgain design examples/arm7_real.toml` returns (benchmarks/diag_arm7_closed_loop.py).
REAL7_GAINS = eo.PIDGains(
    [68.2017664972604, 67.7765011359625, 68.18517958636406, 67.71857502090234,
     67.78935608013096, 58.92622748090812, 17.65027343446445],
    [6.875104919901791, 6.868917728258151, 6.8747414320988405, 6.867977827704342,
     6.869020705988381, 6.733592820314715, 7.311650981263536], 1.0, 33.96540647250584)


def test_the_real_arm_without_gravity_is_proved_with_the_continuous_law(real7):
    """With the constants and sectors slice by slice, arm7_real's arm without gravity (a model
    of its own), with its reference and design gains and the continuous law, is proved with
    an exact re-check; its a priori bounds hold in a simulation with a 0.1 ms controller.
    (With gravity, or with the 1 ms hold, it is not: README, Limitations.)"""
    model, sc = real7
    free = chain_model(replace(model.chain, gravity=sp.Integer(0)), lazy=True)
    c = closed_loop_certificate(REAL7_GAINS, free, reference=sc.reference,
                                disturbance_bound=0.0, dt=None, horizon=sc.horizon)
    assert c.status is Status.PROVED and c.method == "decoupled" and c.exact_verified
    assert "slices" in c.region["constants"]["method"]
    run = eo.simulate(free, REAL7_GAINS, sc.reference, duration=sc.horizon, dt=1e-4,
                      bounds=False)
    for key in ("e", "edot"):
        sim = np.asarray(run.per_joint[key])
        assert np.all(sim <= np.asarray(getattr(c.bounds, key))), (key, sim)
