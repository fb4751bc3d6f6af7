"""The closed-loop certificate: statuses, exactness, and tests that can catch a wrong proof.

Whenever the certificate says ``proved``, long simulations -- the README's disturbance,
bang-bang disturbances built from frozen-M impulse responses, fast q2 sweeps -- must stay
inside its a priori bounds; whenever it says ``disproved``, the witness's linearisation must
be unstable. The tightness tests fail when a bound becomes much looser than today's figure.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import elgain_opt as eo
from elgain_opt.certify.certificate import PAPER_REFERENCE, closed_loop_step
from elgain_opt.certify.closed_loop import (
    Status,
    closed_loop_certificate,
    gaussian_noise_bound,
)
from elgain_opt.certify.regulation import numeric_terms, regulation_matrix
from elgain_opt.simulate.signals import ExpressionReference, Signal

D_README = ["0.5*sin(t)", "0.5*sin(2*t)"]
D_BOUND = 0.5 * math.sqrt(2) * (1 + 1e-12)   # sup |d|_2 of the README disturbance
DT = 1e-3
SHIPPED = ([100, 100], [23.67, 23.67], 2, 27.16)   # `elgain design` on the shipped example


@pytest.fixture(scope="module")
def paper():
    return eo.load_model("paper_2dof")


def _cert(model, gains, **kw):
    """The certificate of these gains in the README's scenario unless told otherwise -- through
    the disk cache the package itself uses (``closed_loop_step``), so the suite computes each
    of the paper arm's certificates once, whether this file, the reproduction or notebook 01
    asks first (tests/certify/test_cache.py: a hit is the same certificate, and only what the
    same code computed); the per-joint form, which that step does not choose, directly."""
    kw.setdefault("reference", PAPER_REFERENCE)
    kw.setdefault("disturbance_bound", D_BOUND)
    kw.setdefault("dt", DT)
    if "decoupled" in kw:
        return closed_loop_certificate(eo.PIDGains(*gains), model, **kw)
    return closed_loop_step(eo.PIDGains(*gains), model, kw["reference"],
                            kw["disturbance_bound"], kw["dt"], kw.get("noise"),
                            kw.get("horizon"))


@pytest.fixture(scope="module")
def proved32(paper):
    return _cert(paper, ([15, 15], [15, 15], 2, 32))


@pytest.fixture(scope="module")
def shipped(paper):
    return _cert(paper, SHIPPED)


def _inside(run, bounds, slack=1.0):
    """Every simulated peak (eps, e, edot, tau per joint) within its a priori bound."""
    for key in ("eps", "e", "edot", "tau"):
        sim = np.asarray(run.per_joint[key])
        bnd = np.asarray(getattr(bounds, key))
        assert np.all(sim <= bnd * slack), (key, sim, bnd)
    return max(float(np.max(np.asarray(run.per_joint[k]) / np.asarray(getattr(bounds, k))))
               for k in ("eps", "e", "edot"))


# ---- statuses -------------------------------------------------------------------------------

def test_paper_alpha1_32_is_proved_and_reproved_exactly(proved32):
    c = proved32
    assert c.status is Status.PROVED and c.exact_verified and c.method == "vertex"
    assert all(v > 0 for v in c.margins.values() if isinstance(v, float))
    d = c.to_dict()
    for key in ("status", "method", "witness", "region", "x_inf_bound", "eps_bound", "e_bound",
                "edot_bound", "tau_bound", "margins", "exact_verified"):
        assert key in d
    assert d["region"]["level_c"] > 0 and d["x_inf_bound"] == max(*d["eps_bound"],
                                                                  *d["e_bound"],
                                                                  *d["edot_bound"])


def test_shipped_design_gains_are_proved(shipped):
    assert shipped.status is Status.PROVED and shipped.exact_verified


def test_paper_alpha1_16_is_proved_at_1ms_with_the_readme_disturbance(paper):
    """Table 1's alpha1 = 16 in the README's scenario (sup|d|_2 = 0.707, 1 ms hold): proved
    (the hold is a Krasovskii term of the vertex form; as a bounded input it was not), and
    96 s of that scenario, simulated at 1 ms with the hold, stay inside the a priori bounds."""
    g = ([15, 15], [15, 15], 2, 16)
    c = _cert(paper, g)
    assert c.status is Status.PROVED and c.exact_verified and c.method == "vertex"
    assert c.region["sampling"].startswith("Krasovskii")
    run = eo.simulate(paper, eo.PIDGains(*g), "paper", duration=96.0, dt=DT,
                      disturbance=D_README, bounds=False)
    assert not run.diverged
    _inside(run, c.bounds)
    assert c.bounds.x_inf <= 20 * run.x_inf     # today 2.39 against 0.156 noise-free


@pytest.mark.parametrize("gains", [([15, 15], [15, 15], 2, 4), ([50, 50], [400, 400], 2, 32)])
def test_diverging_gains_are_disproved(paper, gains):
    c = _cert(paper, gains)
    assert c.status is Status.DISPROVED and c.witness.exact and c.witness.rhp_roots >= 1
    assert c.bounds is None and not c.proved


def test_not_proved_names_the_failed_inequality(paper):
    # Table 1's alpha1 = 8: regulation is stable everywhere (not disproved), but with the
    # README disturbance and 1 ms sampling the sufficient certificate does not close
    c = _cert(paper, ([15, 15], [15, 15], 2, 8))
    assert c.status is Status.NOT_PROVED and c.failed and c.bounds is None


def test_a_20ms_hold_is_proved_and_its_runs_stay_inside(paper):
    """The Krasovskii term where the hold matters: alpha1 = 32 at dt = 20 ms (alpha dt is
    above m_*, so the bounded-input argument cannot even start) is proved, and runs with that
    hold -- the README disturbance and bang-bang disturbances on each joint -- stay inside."""
    g = ([15, 15], [15, 15], 2, 32)
    c = _cert(paper, g, dt=0.02)
    assert c.status is Status.PROVED and c.exact_verified
    for dist in (D_README, ["0.7071*tanh(50*sin(3*t))", "0"], ["0", "0.7071*tanh(50*sin(7*t))"]):
        run = eo.simulate(paper, eo.PIDGains(*g), "paper", duration=48.0, dt=0.02,
                          disturbance=dist, bounds=False)
        assert not run.diverged
        _inside(run, c.bounds)


def test_a_slow_hold_is_not_proved_and_the_bounded_input_says_why(paper):
    # a 0.2 s hold at alpha1 = 32: the Krasovskii term does not close (the LMI has no
    # solution), and the decoupled form, which bounds the hold's error as an input, names its
    # condition alpha dt < m_*, which fails
    c = _cert(paper, ([15, 15], [15, 15], 2, 32), dt=0.2)
    assert c.status is Status.NOT_PROVED and c.bounds is None and c.method == "vertex"
    c = _cert(paper, ([15, 15], [15, 15], 2, 32), dt=0.2, decoupled=True)
    assert c.status is Status.NOT_PROVED and "alpha dt" in c.failed


def test_noise_bound_is_a_union_bound():
    nb = gaussian_noise_bound(0.07, joints=2, samples=16000, confidence=0.99)
    z = nb.velocity / 0.07
    # P(|n| > z s) = 2 (1 - Phi(z)) per draw; times the draws it is 1 - confidence
    tail = math.erfc(z / math.sqrt(2))
    assert tail * 2 * 16000 == pytest.approx(0.01, rel=1e-6)
    assert nb.probability == 0.99 and "union bound" in nb.description


# ---- tightness (today's figures; fail if a bound becomes much looser) -------------------------

def _noise_free_peak(model, gains, duration=16.0, **kw):
    run = eo.simulate(model, eo.PIDGains(*gains), "paper", duration=duration, dt=DT,
                      disturbance=D_README, bounds=False, **kw)
    return run


def test_tightness_paper_alpha1_32(paper, proved32):
    run = _noise_free_peak(paper, ([15, 15], [15, 15], 2, 32))
    ratio = proved32.bounds.x_inf / run.metrics["x_inf"]
    # today 3.87 (0.2454 / 0.0634; 9.0 before the skew form, the Finsler slack and the tube,
    # 4.24 with the hold as a bounded input; issue 13's target: within 10x)
    assert ratio <= 3.87 * 1.25, ratio
    b = proved32.bounds
    assert max(b.eps) <= 0.0953 * 1.25 and max(b.e) <= 0.0748 * 1.25
    assert max(b.edot) <= 0.2454 * 1.25 and max(b.tau) <= 36.84 * 1.25


def test_tightness_shipped_design(paper, shipped):
    run = _noise_free_peak(paper, SHIPPED)
    ratio = shipped.bounds.x_inf / run.metrics["x_inf"]
    assert ratio <= 12.2 * 1.25, ratio   # today 12.2 (0.2508 / 0.0206: a small peak)
    b = shipped.bounds
    assert max(b.eps) <= 0.2508 * 1.25 and max(b.e) <= 0.0538 * 1.25
    assert max(b.edot) <= 0.2238 * 1.25 and max(b.tau) <= 57.33 * 1.25


# ---- adversarial runs against the a priori bounds --------------------------------------------

@pytest.mark.parametrize("seed", [3, 7])
def test_long_runs_stay_inside(paper, proved32, seed):
    # 96 s with the README disturbance (the certificate covers every |d|_2 <= D, noise-free);
    # the seed only sets a random phase of the disturbance
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, 2)
    d = [f"0.5*sin(t + {phase[0]})", f"0.5*sin(2*t + {phase[1]})"]
    run = eo.simulate(paper, eo.PIDGains([15, 15], [15, 15], 2, 32), "paper", duration=96.0,
                      dt=DT, disturbance=d, bounds=False)
    assert not run.diverged
    _inside(run, proved32.bounds)


class _Table(Signal):
    """A disturbance given by samples (zero-order hold on a fine grid)."""

    def __init__(self, t: np.ndarray, values: np.ndarray):
        self.t, self.values, self.n = t, values, values.shape[1]

    def evaluate(self, t):
        idx = np.clip(np.searchsorted(self.t, np.atleast_1d(t), side="right") - 1, 0,
                      len(self.t) - 1)
        return self.values[idx]

    def casadi(self, t):  # pragma: no cover - the zero-order-hold horizon samples in numpy
        raise NotImplementedError

    def describe(self):
        return "bang-bang (tabulated)"


def _bang_bang(model, gains, D, T, horizon):
    """d(t) = D sign(h(T - t)) per joint, h the impulse response from d_j to edot_j of the
    loop with M frozen at its heaviest vertex (q2 = 0) and G at q = 0: the disturbance that
    drives edot_j(T) to its worst value, repeated with period T."""
    from scipy.signal import impulse, lti

    fM, fG = numeric_terms(model)
    g = eo.PIDGains(*gains)
    n = model.n
    A = regulation_matrix(fM(np.zeros((1, n)))[0], fG(np.zeros((1, n)))[0], g.kp, g.ki,
                          g.alpha)
    Minv = np.linalg.inv(fM(np.zeros((1, n)))[0])
    ts = np.linspace(0, T, 4001)
    vals = np.zeros((len(ts), n))
    for j in range(n):
        B = np.zeros((3 * n, 1))
        B[2 * n:, 0] = -Minv[:, j]
        C = np.zeros((1, 3 * n))
        C[0, 2 * n + j] = 1.0
        _, h = impulse(lti(A, B, C, np.zeros((1, 1))), T=ts)
        vals[:, j] = D / math.sqrt(n) * np.sign(h[::-1])
    reps = math.ceil(horizon / T)
    tt = np.concatenate([ts[:-1] + k * T for k in range(reps)])
    vv = np.vstack([vals[:-1]] * reps)
    return _Table(tt, vv)


@pytest.mark.parametrize("gains_fixture", ["proved32", "shipped"])
def test_bang_bang_disturbances_stay_inside(paper, request, gains_fixture):
    cert = request.getfixturevalue(gains_fixture)
    gains = ([15, 15], [15, 15], 2, 32) if gains_fixture == "proved32" else SHIPPED
    d = _bang_bang(paper, gains, D_BOUND * (1 - 1e-9), 4.0, 48.0)
    run = eo.simulate(paper, eo.PIDGains(*gains), "paper", duration=48.0, dt=DT,
                      disturbance=d, bounds=False)
    assert not run.diverged
    _inside(run, cert.bounds)


def test_fast_q2_sweep_stays_inside(paper):
    # M varies in time: q2 sweeps 0..0.6 at 2 rad/s; the certificate covers this reference
    ref = ExpressionReference(["0.2*sin(0.5*t)", "0.3 + 0.3*sin(2*t)"])
    c = _cert(paper, ([15, 15], [15, 15], 2, 32), reference=ref, horizon=32.0)
    assert c.status is Status.PROVED
    run = eo.simulate(paper, eo.PIDGains([15, 15], [15, 15], 2, 32), ref, duration=32.0,
                      dt=DT, disturbance=D_README, bounds=False)
    _inside(run, c.bounds)


# ---- property: random gains ----------------------------------------------------------------

@settings(max_examples=5, deadline=None)
@given(st.floats(8, 100), st.floats(0.05, 0.45), st.floats(6, 80))
def test_random_gains_proved_runs_stay_inside_disproved_witnesses_unstable(kp, ki_ratio, a1):
    paper = eo.load_model("paper_2dof")
    ki = kp * kp * ki_ratio            # K_P^2 > 2 K_I
    gains = ([kp, kp], [ki, ki], 2.0, a1)
    c = _cert(paper, gains)
    if c.status is Status.PROVED:
        run = eo.simulate(paper, eo.PIDGains(*gains), "paper", duration=48.0, dt=DT,
                          disturbance=D_README, bounds=False)
        assert not run.diverged
        _inside(run, c.bounds)
    elif c.status is Status.DISPROVED:
        fM, fG = numeric_terms(paper)
        q = np.asarray(c.witness.q)[None]
        g = eo.PIDGains(*gains)
        A = regulation_matrix(fM(q)[0], fG(q)[0], g.kp, g.ki, g.alpha)
        assert np.linalg.eigvals(A).real.max() > 0
    else:
        assert c.failed


@pytest.mark.slow  # about 2 minutes (64 vertex LMIs of size 27); benchmarks/bench_certify.py
def test_three_link_arm_proved_runs_stay_inside():
    arm = eo.robots.planar_arm([1.0, 1.0, 1.0], [0.5, 0.5, 0.5], rotor_inertias=[2.0] * 3)
    ref = ExpressionReference(["0.3*sin(t)", "0.3*sin(0.7*t)", "0.2*sin(0.5*t)"])
    gains = ([15] * 3, [5] * 3, 2, 40)
    c = closed_loop_certificate(eo.PIDGains(*gains), arm, reference=ref, horizon=64.0,
                                disturbance_bound=0.5, dt=DT)
    assert c.status is Status.PROVED and c.exact_verified
    run = eo.simulate(arm, eo.PIDGains(*gains), ref, duration=64.0, dt=DT,
                      disturbance=["0.3*sin(t)", "0.3*cos(1.3*t)", "0.2*sin(2*t)"],
                      bounds=False)
    _inside(run, c.bounds)


def test_three_link_arm_diverging_gains_disproved():
    arm = eo.robots.planar_arm([1.0, 1.0, 1.0], [0.5, 0.5, 0.5], rotor_inertias=[2.0] * 3)
    ref = ExpressionReference(["0.3*sin(t)", "0.3*sin(0.7*t)", "0.2*sin(0.5*t)"])
    g = eo.PIDGains([50] * 3, [400] * 3, 2, 4)
    bad = closed_loop_certificate(g, arm, reference=ref, horizon=64.0, disturbance_bound=0.5,
                                  dt=DT)
    assert bad.status is Status.DISPROVED and bad.witness.rhp_roots >= 1
    fM, fG = numeric_terms(arm)
    q = np.asarray(bad.witness.q)[None]
    A = regulation_matrix(fM(q)[0], fG(q)[0], g.kp, g.ki, g.alpha)
    assert np.linalg.eigvals(A).real.max() > 0
    run = eo.simulate(arm, g, ref, duration=16.0, dt=DT, bounds=False)
    assert run.diverged


# ---- the vertex form's pieces (skew form, Finsler slack, tube, direct Clarabel) --------------

def test_tube_ranges_contain_the_monomials_along_the_tube(paper):
    """The tube's interval ranges (sound by outward rounding) contain every sampled value of
    the monomials of M, G and [C | K2] at q = q_d(t) - e, v = qd_d(t), |e_j| <= E_e."""
    import sympy as sp

    from elgain_opt.certify.closed_loop import _loop_model, _Tube
    from elgain_opt.model.bounds import affine_monomials

    lm = _loop_model(paper)
    tube = _Tube(paper, PAPER_REFERENCE, None, lm._v)
    Ee = 0.3
    rng = np.random.default_rng(1)
    t_s, pieces, _ = PAPER_REFERENCE.sympy_pieces(None)
    q, v = list(paper.q), list(lm._v)
    for mat, syms in ((lm._M, q), (lm._G, q), (lm._CK, [*q, *v])):
        _, monos, _ = affine_monomials(mat, syms)
        ranges = tube.ranges(monos, Ee)
        f = sp.lambdify(syms, monos, "numpy")
        for t0, t1, ex in pieces:
            qd = sp.lambdify(t_s, ex, "numpy")
            vd = sp.lambdify(t_s, [sp.diff(e, t_s) for e in ex], "numpy")
            for tt in rng.uniform(t0, t1, 200):
                e = rng.uniform(-Ee, Ee, paper.n)
                args = [*(np.asarray(qd(tt), float) - e)]
                if len(syms) > paper.n:
                    args += list(np.asarray(vd(tt), float))
                for val, (lo, hi) in zip(f(*args), ranges, strict=True):
                    assert lo - 1e-12 <= float(val) <= hi + 1e-12
    # and the tube is tighter than the box where the joints do not peak together: along it
    # q1 + q2 <= 1.05 + 2 E_e, at the box's corner 1.29 + 2 E_e
    _, monos, _ = affine_monomials(lm._G, q)
    k = [str(m) for m in monos].index("cos(q1 + q2)")
    assert tube.ranges(monos, Ee)[k][0] > math.cos(1.29 + 2 * Ee) + 0.15


def test_gravity_mean_ranges_contain_the_mean_along_the_segment(paper):
    """Gbar = int_0^1 G(q_d - s e) ds: its monomials' means (Gauss-Legendre, exact for these
    smooth integrands to 1e-14) lie in the mean ranges, which are narrower than the tube's."""
    import sympy as sp

    from elgain_opt.certify.closed_loop import _loop_model, _Tube
    from elgain_opt.model.bounds import affine_monomials

    lm = _loop_model(paper)
    tube = _Tube(paper, PAPER_REFERENCE, None, lm._v)
    Ee = 0.3
    q = list(paper.q)
    box = np.array([[-3.0, 3.0]] * paper.n)
    _, monos, _ = affine_monomials(lm._G, q)
    mean = tube.monomial_ranges(monos, q, box, Ee, mean=True)
    plain = tube.monomial_ranges(monos, q, box, Ee)
    f = sp.lambdify(q, monos, "numpy")
    s_nodes, s_w = np.polynomial.legendre.leggauss(20)
    s_nodes, s_w = (s_nodes + 1) / 2, s_w / 2
    rng = np.random.default_rng(3)
    t_s, pieces, _ = PAPER_REFERENCE.sympy_pieces(None)
    for t0, t1, ex in pieces:
        qd = sp.lambdify(t_s, ex, "numpy")
        for tt in rng.uniform(t0, t1, 100):
            e = rng.uniform(-Ee, Ee, paper.n) * rng.choice([0.5, 1.0])
            q0 = np.asarray(qd(tt), float)
            vals = sum(w * np.asarray(f(*(q0 - s * e)), float)
                       for s, w in zip(s_nodes, s_w, strict=True))
            for val, (lo, hi) in zip(vals, mean, strict=True):
                assert lo - 1e-12 <= float(val) <= hi + 1e-12
    widths = [(b - a, d - c) for (a, b), (c, d) in zip(mean, plain, strict=True)]
    assert all(wm <= wp + 1e-15 for wm, wp in widths)
    assert any(wm < 0.9 * wp for wm, wp in widths)


def test_direct_clarabel_matches_the_cvxpy_form(paper, direct_and_cvxpy):
    """The vertex SDP posed to Clarabel directly (svec layout, cones) is the cvxpy problem."""
    from dataclasses import replace as _replace

    import elgain_opt.certify.closed_loop as cl
    from elgain_opt.certify.reference import NoiseBound

    lm = cl._loop_model(paper)
    rb = cl._ref_bounds(paper, PAPER_REFERENCE, lm, None)
    g = eo.PIDGains([15, 15], [15, 15], 2, 32)
    kp, ki = np.array(g.kp, float), np.array(g.ki, float)
    region = cl._Region(0.2, 0.07, 0.4)
    qbox = np.array(rb.box) + np.array([-1.0, 1.0]) * region.Ee
    verts = lm.vertices(qbox, rb.qd_joint, cl._Tube(paper, PAPER_REFERENCE, None, lm._v),
                        region.Ee)
    m_lo, m_hi, _ = lm.inertia(verts)
    co, _ = cl._coeffs(float, lam=1.0, lc=lm.constants(qbox), rb=rb, reg=region, kp=kp, ki=ki,
                       alpha=float(g.alpha), D=D_BOUND, dt=DT, noise=NoiseBound(), m_lo=m_lo,
                       m_hi=m_hi, k_vertex=True, n=2)
    pb = cl._Problem(kp, ki, float(g.alpha), False, verts, _replace(co, lam=1.0),
                     np.zeros(2))
    direct, via_cvxpy = direct_and_cvxpy(pb)
    # the same optimum up to the solvers' tolerances (the direct solve stops at a relative gap
    # of 1e-4 without iterative refinement, cvxpy's at Clarabel's defaults): a wrong layout
    # would move t by far more than 1 %
    assert 0.95 * via_cvxpy["t"] <= direct["t"] <= via_cvxpy["t"] * (1 + 1e-2)
    # and the direct solution satisfies the LMI blocks of the problem (floating check)
    for _, groups, _ in cl._blocks_of(pb, exact=False):
        F = np.tensordot(direct["theta"], np.array(cl._theta_groups(groups), float), 1)
        assert np.linalg.eigvalsh((F + F.T) / 2).max() < 0
