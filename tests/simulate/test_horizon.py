"""Simulation (elgain_opt.simulate.horizon): closed forms, energy, sampling, the identities of
Section 4, sound bounds, the horizon function, and bad input."""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from elgain_opt import EulerLagrangeModel
from elgain_opt.certify.certificate import certify
from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.numeric.cache import find_compiler
from elgain_opt.simulate.controllers import ComputedTorquePID, ModelFreePID, ZeroTorque
from elgain_opt.simulate.horizon import build_horizon, check_bounds, simulate
from elgain_opt.simulate.signals import ExpressionReference, PaperReference, ZeroSignal

PAPER = paper_2dof()
PAPER_GAINS = PIDGains([15, 15], [15, 15], 2, 32)
MASS = 2.0
JOINT = EulerLagrangeModel.from_matrices([[MASS]], [[0]], [0], ["q1"], ["q1_dot"],
                                         name="free_joint")
needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


# ---- the analytic case: one joint, M constant, C = 0, g = 0 ---------------------------------

def _zoh_exact(kp, ki, alpha, q_ref, dt, steps):
    """The sampled loop on m qdd = tau in closed form (tau constant over each period)."""
    q = qd = eps = epsc = 0.0
    out = []
    for _ in range(steps):
        e = q_ref - q
        tau = alpha * (ki * epsc + kp * e + (0.0 - qd))
        out.append((q, qd, eps, tau))
        a = tau / MASS
        # exact over [t_k, t_k + dt]: q quadratic, eps = integral of (q_ref - q) cubic
        eps += q_ref * dt - (q * dt + qd * dt**2 / 2 + a * dt**3 / 6)
        q, qd = q + qd * dt + a * dt**2 / 2, qd + a * dt
        epsc += dt * e
    return np.array(out)


def test_single_joint_zero_order_hold_matches_closed_form():
    kp, ki, a0, a1 = 3.0, 2.0, 1.0, 3.0
    dt, dur = 1e-3, 2.0
    # a step: the joint starts at rest at 0 (x0), not on the reference
    res = simulate(JOINT, ModelFreePID.from_values(kp, ki, a0, a1), ["0.3"], dur, dt,
                   x0=[0.0, 0.0], compiled=False, bounds=False)
    exact = _zoh_exact(kp, ki, a0 + a1, 0.3, dt, round(dur / dt))
    # RK4 is exact for these polynomial pieces: agreement to rounding
    assert np.max(np.abs(res.q[:, 0] - exact[:, 0])) < 1e-12
    assert np.max(np.abs(res.qd[:, 0] - exact[:, 1])) < 1e-12
    assert np.max(np.abs(res.eps[:, 0] - exact[:, 2])) < 1e-12
    assert np.max(np.abs(res.tau[:, 0] - exact[:, 3])) < 1e-10
    assert np.allclose(res.e[:, 0], 0.3 - res.q[:, 0], atol=1e-15)


def test_single_joint_continuous_law_matches_matrix_exponential():
    kp, ki, a0, a1 = 3.0, 2.0, 1.0, 3.0
    alpha = a0 + a1
    res = simulate(JOINT, ModelFreePID.from_values(kp, ki, a0, a1), ["0.3"], 2.0, 1e-3,
                   x0=[0.0, 0.0], sampling="continuous", compiled=False, bounds=False)
    # z = (eps, e, edot): eps' = e, e' = edot, edot' = -qdd = -(alpha/m)(ki eps + kp e + edot)
    A = np.array([[0, 1, 0], [0, 0, 1], [-alpha * ki / MASS, -alpha * kp / MASS, -alpha / MASS]])
    z0 = np.array([0.0, 0.3, 0.0])
    Z = np.array([expm(A * t) @ z0 for t in res.t])
    X = np.column_stack([res.eps[:, 0], res.e[:, 0], res.edot[:, 0]])
    assert np.max(np.abs(X - Z)) < 1e-9
    # the continuous law applies exactly alpha h: w_eff = w
    assert np.max(np.abs(res.w_eff - res.w)) < 1e-12


# ---- energy ---------------------------------------------------------------------------------

def test_energy_is_conserved_with_zero_torque_and_no_damping():
    x0 = [0.5, -0.3, 0.2, 0.1]
    res = simulate(PAPER, ZeroTorque(), "paper", 2.0, 1e-3, x0=x0, compiled=False)
    V = sp.lambdify(PAPER.q, PAPER.potential, "numpy")
    M = PAPER.numeric().M(res.q)
    kinetic = 0.5 * np.einsum("ki,kij,kj->k", res.qd, M, res.qd)
    E = kinetic + V(res.q[:, 0], res.q[:, 1])
    assert np.ptp(res.qd[:, 0]) > 0.5  # it really moves
    assert np.max(np.abs(E - E[0])) < 1e-9 * (abs(E[0]) + 1)
    assert res.x_bound == [] and res.metrics["w_inf"] is None
    assert np.all(res.tau == 0)


# ---- sampled against continuous -------------------------------------------------------------

def test_sampled_converges_to_continuous_as_dt_shrinks():
    ctrl = ModelFreePID(PAPER_GAINS)
    ref = simulate(PAPER, ctrl, "paper", 2.0, 5e-4, sampling="continuous", compiled=False,
                   bounds=False)
    errors = []
    for dt in (4e-3, 2e-3, 1e-3):
        res = simulate(PAPER, ctrl, "paper", 2.0, dt, compiled=False, bounds=False)
        stride = round(dt / 5e-4)
        errors.append(np.max(np.abs(res.q - ref.q[::stride])))
    assert errors[0] > errors[1] > errors[2]
    # zero-order hold is first order in dt
    for coarse, fine in itertools.pairwise(errors):
        assert 0.3 < fine / coarse < 0.7


def test_substeps_agree_and_are_rk4_accurate():
    ctrl = ModelFreePID(PAPER_GAINS)
    one = simulate(PAPER, ctrl, "paper", 1.0, 1e-3, compiled=False, bounds=False)
    two = simulate(PAPER, ctrl, "paper", 1.0, 1e-3, substeps=2, compiled=False, bounds=False)
    assert np.max(np.abs(one.q - two.q)) < 1e-10
    assert two.metrics["x_inf"] >= one.metrics["x_inf"] - 1e-10


# ---- the exogenous input (4.3) and the closed loop (4.13) ----------------------------------

def _w_numpy(model, res, gains, d):
    """w of (4.3) recomputed with numpy from the series (independent of the horizon's)."""
    ref = PaperReference()
    _, _, qdd_d = ref.evaluate(res.t)
    s = res.qd_d + gains.kp * res.e + gains.ki * res.eps
    sdot = qdd_d + gains.kp * res.edot + gains.ki * res.e
    nm = model.numeric()
    M, C, g = nm.M(res.q), nm.C(res.q, res.qd), nm.g(res.q)
    return np.einsum("kij,kj->ki", M, sdot) + np.einsum("kij,kj->ki", C, s) + g - d


def test_w_is_equation_4_3_and_closes_the_loop_as_4_13():
    dist = ["0.5*sin(t)", "0.5*sin(2*t)"]
    res = simulate(PAPER, ModelFreePID(PAPER_GAINS), "paper", 2.0, 1e-3, disturbance=dist,
                   sampling="continuous", compiled=False, bounds=False)
    d = np.column_stack([0.5 * np.sin(res.t), 0.5 * np.sin(2 * res.t)])
    w = _w_numpy(PAPER, res, PAPER_GAINS, d)
    assert np.max(np.abs(res.w - w)) < 1e-9 * np.max(np.abs(w))
    # (4.13)/(4.14): M hdot + C h = w - alpha h along the simulated trajectory
    g = PAPER_GAINS
    h = g.ki * res.eps + g.kp * res.e + res.edot
    dt = res.t[1] - res.t[0]
    hdot = (h[2:] - h[:-2]) / (2 * dt)
    nm = PAPER.numeric()
    M, C = nm.M(res.q[1:-1]), nm.C(res.q[1:-1], res.qd[1:-1])
    lhs = np.einsum("kij,kj->ki", M, hdot) + np.einsum("kij,kj->ki", C, h[1:-1])
    rhs = res.w[1:-1] - g.alpha * h[1:-1]
    assert np.max(np.abs(lhs - rhs)) < 1e-4 * np.max(np.abs(rhs))


def test_w_eff_carries_the_noise_under_the_continuous_law():
    hz = build_horizon(PAPER, ModelFreePID(PAPER_GAINS), 0.5, 1e-3, sampling="continuous")
    noise = hz.noise_samples(0.05, 0.0, seed=3)
    res = simulate(PAPER, ModelFreePID(PAPER_GAINS), "paper", 0.5, 1e-3, noise=noise,
                   sampling="continuous", compiled=False, bounds=False)
    # tau = alpha (h - n_v)  =>  w_eff = w - (tau - alpha h) = w + alpha n_v
    assert np.max(np.abs(res.w_eff - res.w - PAPER_GAINS.alpha * noise[:, 2:])) < 1e-10


# ---- sound bounds ---------------------------------------------------------------------------

def test_sound_bounds_hold_in_the_paper_scenario_with_noise():
    res = simulate(PAPER, PAPER_GAINS, "paper", 4.0, 1e-3,
                   disturbance=["0.5*sin(t)", "0.5*sin(2*t)"], noise_std=math.sqrt(5e-3),
                   compiled=False)
    methods = {b["method"] for b in res.x_bound}
    assert methods == {"level_set", "sdp"}
    for b in res.x_bound:
        assert b["sound"] and b["held"]
        assert b["W"] == res.metrics["w_eff_sup2"]
        for comp in ("eps", "e", "edot"):
            assert max(res.per_joint[comp]) <= max(b[comp])
    assert res.bounds_held is True
    # noise and sampling: w_eff is larger than w here
    assert res.metrics["w_eff_sup2"] > res.metrics["w_sup2"]
    assert res.paper_bound["note"].endswith("not ||x||_inf")


def test_bounds_with_an_initial_error_use_the_initial_state():
    ref = ["0.2 + 0.3*sin(t)", "0.1*cos(2*t)"]  # e(0) != 0 from rest at q = 0
    res = simulate(PAPER, PAPER_GAINS, ref, 2.0, 1e-3, noise_std=0.05, x0=[0, 0, 0, 0],
                   compiled=False)
    assert abs(res.e[0, 0] - 0.2) < 1e-12
    assert res.bounds_held is True


@settings(max_examples=6, deadline=None)
@given(kp=st.floats(4.0, 30.0), ratio=st.floats(0.05, 0.45), alpha1=st.floats(2.0, 60.0),
       std=st.floats(0.0, 0.1), seed=st.integers(0, 1000))
def test_level_set_bound_holds_for_random_gains_and_noise(kp, ratio, alpha1, std, seed):
    gains = PIDGains([kp, 0.8 * kp], [ratio * kp**2, ratio * (0.8 * kp) ** 2], 2.0, alpha1)
    res = simulate(PAPER, gains, "paper", 1.0, 1e-3, noise_std=std, seed=seed,
                   disturbance=["sin(3*t)", "0.5"], compiled=False, bounds=False)
    cert = certify(gains, PAPER, sdp=False, peak_sdp=False)
    x0 = [*res.eps[0], *res.e[0], *res.edot[0]]
    (b,) = check_bounds(cert, res.metrics["w_eff_sup2"], res.per_joint, x0)
    assert b["method"] == "level_set" and b["held"], b


# ---- the horizon function -------------------------------------------------------------------

def test_horizon_has_named_symbolic_gain_inputs_and_gradients():
    hz = build_horizon(PAPER, "pid", 0.2, 1e-3, outputs="peaks")
    f = hz.function
    assert f.name_in() == ["x0", "r", "noise", "kp", "ki", "alpha"]
    assert f.name_out() == ["peaks", "xf"]
    assert hz.peak_names[-1] == "w_eff_2" and len(hz.peak_names) == f.numel_out(0)
    r = hz.signal_samples(PaperReference(), ZeroSignal(2)).T
    kp = ca.MX.sym("kp", 2)
    out = f(x0=np.zeros(6), r=r, noise=np.zeros((4, hz.steps)), kp=kp, ki=15, alpha=34)
    e1 = out["peaks"][2]  # sup |e_1|
    grad = ca.Function("g", [kp], [ca.jacobian(e1, kp)])([15, 15]).full().ravel()

    def val(k):
        return float(f(x0=np.zeros(6), r=r, noise=np.zeros((4, hz.steps)), kp=k, ki=15,
                       alpha=34)["peaks"][2])

    h = 1e-6
    fd = [(val([15 + h, 15]) - val([15 - h, 15])) / (2 * h),
          (val([15, 15 + h]) - val([15, 15 - h])) / (2 * h)]
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-9)
    assert grad[0] < 0  # more K_P, less position error


def test_computed_torque_horizon_inputs():
    ctrl = ComputedTorquePID.paper_rule(3.0)
    hz = build_horizon(PAPER, ctrl, 0.1, 1e-3)
    assert hz.function.name_in() == ["x0", "r", "noise", "kd", "kp", "ki"]
    assert "w" not in hz.function.name_out()


@needs_cc
def test_compiled_horizon_equals_the_casadi_graph():
    ctrl = ModelFreePID(PAPER_GAINS)
    args = dict(disturbance=["0.5*sin(t)", "0.5*sin(2*t)"], noise_std=0.07, seed=1)
    a = simulate(PAPER, ctrl, "paper", 1.0, 1e-3, compiled=False, bounds=False, **args)
    b = simulate(PAPER, ctrl, "paper", 1.0, 1e-3, compiled=True, bounds=False, **args)
    assert b.settings["compiled"] and not a.settings["compiled"]
    for k in ("q", "qd", "eps", "tau", "w_eff"):
        assert np.max(np.abs(getattr(a, k) - getattr(b, k))) < 1e-10
    for k, v in a.metrics.items():
        assert v == pytest.approx(b.metrics[k], rel=1e-10, abs=1e-12)


@needs_cc
def test_compiled_horizon_keeps_its_derivatives():
    hz = build_horizon(PAPER, "pid", 0.1, 1e-3, outputs="peaks", compiled=True,
                       derivatives=True)
    ref = build_horizon(PAPER, "pid", 0.1, 1e-3, outputs="peaks")
    r = hz.signal_samples(PaperReference(), ZeroSignal(2)).T
    grads = []
    for f in (hz.function, ref.function):
        a = ca.MX.sym("alpha")
        out = f(x0=np.zeros(6), r=r, noise=np.zeros((4, hz.steps)), kp=15, ki=15, alpha=a)
        # sup |edot_1| and W = sup |w_eff|_2 (w = 0 at t = 0: the gradient must stay finite)
        y = ca.vertcat(out["peaks"][6], out["peaks"][-1])
        grads.append(ca.Function("g", [a], [ca.jacobian(y, a)])(34.0).full().ravel())

    def val(alpha):
        pk = hz.evaluate(r=r.T, kp=15, ki=15, alpha=alpha)["peaks"]
        return np.array([pk[6], pk[-1]])

    fd = (val(34.0 + 1e-5) - val(34.0 - 1e-5)) / 2e-5
    assert np.all(np.isfinite(grads[0]))
    assert np.allclose(grads[0], grads[1], rtol=1e-9)
    assert np.allclose(grads[0], fd, rtol=1e-5)


def test_peaks_match_the_series():
    res = simulate(PAPER, PAPER_GAINS, "paper", 1.0, 1e-3, noise_std=0.07, compiled=False,
                   bounds=False)
    m = res.metrics
    assert m["tau_inf"] == pytest.approx(np.max(np.abs(res.tau)))
    assert m["dtau_inf"] == pytest.approx(np.max(np.abs(np.diff(res.tau, axis=0))))
    assert m["x_inf"] >= np.max(np.abs(np.hstack([res.eps, res.e, res.edot])))
    assert m["w_inf"] >= np.max(np.abs(res.w)) - 1e-12
    assert m["w_eff_sup2"] >= np.max(np.linalg.norm(res.w_eff, axis=1)) - 1e-12
    # the left limits w_eff(t_k^-) = w_eff(t_k^+) + tau_k - tau_{k-1} are included
    left = res.w_eff[1:] + res.tau[1:] - res.tau[:-1]
    assert m["w_eff_sup2"] >= np.max(np.linalg.norm(left, axis=1)) - 1e-12
    d = res.to_dict()
    for key in ("x_inf", "eps_inf", "e_inf", "edot_inf", "tau_inf", "dtau_inf", "w_inf",
                "w_eff_inf", "x_bound"):
        assert key in d


def test_reference_is_sampled_exactly():
    hz = build_horizon(PAPER, "pid", 1.0, 1e-3)
    ref = ExpressionReference(["sin(t)", "t**2"])
    r = hz.signal_samples(ref, ZeroSignal(2))
    t = hz.sample_times()
    assert r.shape == (hz.steps, 8 * 3)
    assert np.allclose(r[:, 0], np.sin(t[:, 0])) and np.allclose(r[:, 8 + 1], t[:, 1] ** 2)
    # blocks (q_d, qd_d, qdd_d, d) per sample instant; joint 2 at t_k + dt:
    assert np.allclose(r[:, 2 * 8 + 3], 2 * t[:, 2]) and np.allclose(r[:, 2 * 8 + 5], 2.0)


# ---- bad input ------------------------------------------------------------------------------

BAD = [
    (dict(dt=0.0), r"^dt: expected a positive controller period"),
    (dict(dt=-1e-3), r"^dt: expected a positive controller period"),
    (dict(dt=float("nan")), r"^dt: expected a finite positive controller period"),
    (dict(duration=1.0005), r"^duration: expected a whole multiple of dt = 0.001 s"),
    (dict(duration=0.0), r"^duration: expected a positive duration"),
    (dict(disturbance=["sin(t)"]), r"^disturbance: expected 2 expressions \(one per joint\), "
                                   r"received 1"),
    (dict(disturbance=["sin(t)", "x*t"]), r"^disturbance\[1\]: expected an expression in t"),
    (dict(reference=["sin(t)"]), r"^reference: expected 2 joint trajectories"),
    (dict(noise_std=-0.1), r"^noise_std: expected a standard deviation >= 0"),
    (dict(seed=-1), r"^seed: expected a whole number >= 0"),
    (dict(substeps=0), r"^substeps: expected a whole number >= 1"),
    (dict(sampling="foh"), r"^sampling: expected one of 'zoh', 'continuous'"),
    (dict(x0=[1, 2, 3]), r"^x0: expected 4 or 6 finite numbers"),
    (dict(noise=np.zeros((3, 4))), r"^noise: expected a finite \(1000, 4\) array"),
    (dict(p=[1.0]), r"^parametric: expected a model with physical parameters"),
]


@pytest.mark.parametrize("kwargs, message", BAD)
def test_bad_input_is_named(kwargs, message):
    args = dict(model=PAPER, controller=PAPER_GAINS, reference="paper", duration=1.0, dt=1e-3,
                compiled=False, bounds=False)
    args.update(kwargs)
    with pytest.raises(ValidationError, match=message):
        simulate(**args)


@pytest.mark.parametrize("gains, message", [
    (([float("nan"), 15], [15, 15], 2, 32), r"^kp\[0\]: expected a finite positive number"),
    (([15, 15], [15, 15], float("nan"), 32), r"^alpha0: expected a finite positive number"),
    (([15, 15], [200, 15], 2, 32), r"K_P\^2 > 2 K_I at joint 1"),
])
def test_bad_gains_are_named(gains, message):
    with pytest.raises(ValidationError, match=message):
        simulate(PAPER, ModelFreePID.from_values(*gains), duration=1.0, compiled=False)


def test_wrong_controller_and_joint_count():
    with pytest.raises(ValidationError, match=r"^controller: expected a Controller"):
        simulate(PAPER, (15, 15, 34), duration=1.0, compiled=False)
    with pytest.raises(ValidationError, match=r"^gains: expected gains for 2 joints"):
        simulate(PAPER, PIDGains([15, 15, 15], [15, 15, 15], 2, 32), duration=1.0,
                 compiled=False)
    with pytest.raises(ValidationError, match=r"^nominal: expected a nominal model with 1"):
        simulate(JOINT, ComputedTorquePID.paper_rule(2.0), ["0"], 1.0, compiled=False)


def test_default_start_is_at_rest_on_the_reference():
    res = simulate(JOINT, ModelFreePID.from_values(3.0, 2.0, 1.0, 3.0), ["0.3 + 0.1*t"], 0.2,
                   1e-3, compiled=False, bounds=False)
    assert res.q[0, 0] == pytest.approx(0.3) and res.qd[0, 0] == pytest.approx(0.1)
    assert np.abs(res.e).max() < 1e-12  # a ramp of a free mass is followed exactly


def test_summary_counts_in_words():
    one = simulate(JOINT, ModelFreePID.from_values(3.0, 2.0, 1.0, 3.0), ["0"], 0.01,
                   compiled=False, bounds=False)
    assert "(zoh, 1 RK4 step per period)" in one.summary()
    two = simulate(JOINT, ModelFreePID.from_values(3.0, 2.0, 1.0, 3.0), ["0"], 0.01,
                   substeps=2, compiled=False, bounds=False)
    assert "(zoh, 2 RK4 steps per period)" in two.summary()
