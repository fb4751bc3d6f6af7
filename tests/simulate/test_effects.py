"""Real-robot effects in the horizon (elgain_opt.simulate.effects): delay, saturation,
quantization, difference velocity and friction, each checked against what it must do, and the
identities of Section 4 with them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from elgain_opt.certify.certificate import certify
from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.simulate.effects import Actuator, Effects, Friction
from elgain_opt.simulate.horizon import build_horizon, check_bounds, simulate

PAPER = paper_2dof()
GAINS = PIDGains([15, 15], [15, 15], 2, 32)
DIST = ["0.5*sin(t)", "0.5*sin(2*t)"]
STD = math.sqrt(5e-3)
KW = dict(disturbance=DIST, noise_std=STD, bounds=False)


def _run(duration=1.0, **kw):
    args = dict(KW)
    args.update(kw)
    return simulate(PAPER, GAINS, "paper", duration, 1e-3, **args)


def test_effects_off_is_the_ideal_horizon():
    base = _run(seed=3)
    off = _run(seed=3, actuator=Actuator(saturation=True), friction=Friction(viscous=[0, 0]))
    assert off.tau_applied is None and off.q_measured is None
    for key in ("q", "qd", "eps", "tau", "w_eff"):
        assert np.array_equal(getattr(base, key), getattr(off, key))
    assert off.metrics == base.metrics
    hz = build_horizon(PAPER, "pid", 1.0, 1e-3, effects=Effects())
    assert hz.function.name() == build_horizon(PAPER, "pid", 1.0, 1e-3).function.name()


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(1.01, 3.0))
def test_a_limit_above_every_command_changes_nothing(seed, scale):
    base = _run(seed=seed)
    limit = scale * base.metrics["tau_inf"]
    sat = _run(seed=seed, actuator=Actuator(saturation=True, torque_limit=limit))
    assert np.array_equal(sat.q, base.q) and np.array_equal(sat.tau_applied, base.tau)


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000), limit=st.floats(5.0, 25.0), delay=st.integers(0, 3))
def test_saturation_never_exceeds_the_limit(seed, limit, delay):
    res = _run(seed=seed, actuator=Actuator(delay_samples=delay, saturation=True,
                                            torque_limit=[limit, 0.7 * limit]))
    lim = np.array([limit, 0.7 * limit])
    assert np.all(np.abs(res.tau_applied) <= lim)
    assert np.any(np.abs(res.tau) > lim)  # the law asked for more: the limit did bind
    assert res.metrics["tau_inf"] == pytest.approx(np.abs(res.tau).max())  # peaks: commanded


@settings(max_examples=5, deadline=None)
@given(delay=st.integers(1, 5), seed=st.integers(0, 10_000))
def test_delay_applies_the_command_d_periods_later(delay, seed):
    res = _run(seed=seed, actuator=Actuator(delay_samples=delay))
    assert np.array_equal(res.tau_applied[delay:], res.tau[:-delay])
    assert np.all(res.tau_applied[:delay] == 0)  # nothing in flight before t = 0


@settings(max_examples=5, deadline=None)
@given(counts=st.sampled_from([2**10, 2**12, 2**17, 4096 * 3]), seed=st.integers(0, 10_000),
       pstd=st.floats(0.0, 1e-3))
def test_quantized_positions_are_whole_counts(counts, seed, pstd):
    res = _run(seed=seed, position_noise_std=pstd, actuator=Actuator(quantization=counts))
    counts_seen = res.q_measured / (2 * math.pi / counts)
    assert np.max(np.abs(counts_seen - np.round(counts_seen))) < 1e-6
    # the reading is the nearest count to the (noisy) position: within half a count of q
    if pstd == 0:
        assert np.max(np.abs(res.q_measured - res.q)) <= math.pi / counts * (1 + 1e-9)


def test_prismatic_joints_count_per_metre():
    hz = build_horizon(PAPER, "pid", 0.01, 1e-3,
                       effects=Effects(Actuator(quantization=[1000, 500])))
    effects = Effects(Actuator(quantization=[1000, 500]))
    assert np.allclose(hz.effect_inputs(effects, [True, False])["resolution"],
                       [2 * math.pi / 1000, 1 / 500])


def test_the_law_sees_the_backward_difference_of_the_quantized_position():
    counts = 2**14
    res = _run(duration=0.5, seed=5, actuator=Actuator(quantization=counts,
                                                       velocity="difference"))
    dt = 1e-3
    qm = res.q_measured
    prev = np.vstack([np.round((res.q[0] - dt * res.qd[0]) / (2 * math.pi / counts))
                      * (2 * math.pi / counts), qm[:-1]])
    v = (qm - prev) / dt
    epsc = np.vstack([np.zeros(2), np.cumsum(dt * (res.q_d - qm), axis=0)[:-1]])
    tau = GAINS.alpha * (GAINS.ki * epsc + GAINS.kp * (res.q_d - qm) + (res.qd_d - v))
    assert np.max(np.abs(tau - res.tau)) < 1e-9 * np.max(np.abs(tau))


def _closure_residual(res, gains, friction=None):
    """max |M hdot + C h - (w - tau_applied)| / max |w - tau_applied| inside the periods."""
    nm = PAPER.numeric()
    h = gains.ki * res.eps + gains.kp * res.e + res.edot
    dt = res.t[1] - res.t[0]
    hdot = (h[2:] - h[:-2]) / (2 * dt)
    M, C = nm.M(res.q[1:-1]), nm.C(res.q[1:-1], res.qd[1:-1])
    lhs = np.einsum("kij,kj->ki", M, hdot) + np.einsum("kij,kj->ki", C, h[1:-1])
    tau_a = res.tau if res.tau_applied is None else res.tau_applied
    rhs = res.w[1:-1] - tau_a[1:-1]
    return lhs, rhs


def test_friction_is_in_w_so_that_4_13_holds_exactly():
    fr = Friction(viscous=[2.0, 1.0], coulomb=[3.0, 2.0], smoothing_velocity=0.05)
    res = simulate(PAPER, GAINS, "paper", 2.0, 1e-3, disturbance=DIST, sampling="continuous",
                   friction=fr, compiled=False, bounds=False)
    ideal = simulate(PAPER, GAINS, "paper", 2.0, 1e-3, disturbance=DIST,
                     sampling="continuous", compiled=False, bounds=False)
    f = fr.viscous * res.qd + np.array(fr.coulomb) * np.tanh(res.qd / 0.05)
    nm = PAPER.numeric()
    g = GAINS
    s = res.qd_d + g.kp * res.e + g.ki * res.eps
    qdd_d = PAPER_REF_QDD(res.t)
    sdot = qdd_d + g.kp * res.edot + g.ki * res.e
    d = np.column_stack([0.5 * np.sin(res.t), 0.5 * np.sin(2 * res.t)])
    w = (np.einsum("kij,kj->ki", nm.M(res.q), sdot) + np.einsum("kij,kj->ki",
                                                                nm.C(res.q, res.qd), s)
         + nm.g(res.q) - d + f)
    assert np.max(np.abs(res.w - w)) < 1e-9 * np.max(np.abs(w))
    lhs, rhs = _closure_residual(res, g)
    assert np.max(np.abs(lhs - rhs)) < 1e-4 * np.max(np.abs(rhs))
    assert not np.allclose(res.q, ideal.q, atol=1e-6)  # friction did act on the plant


def PAPER_REF_QDD(t):
    from elgain_opt.simulate.signals import PaperReference

    return PaperReference().evaluate(t)[2]


def test_delay_and_saturation_are_carried_by_w_eff():
    act = Actuator(delay_samples=2, saturation=True, torque_limit=15.0)
    res = _run(duration=1.0, seed=1, actuator=act, friction=Friction(viscous=0.5, coulomb=0.5))
    h = GAINS.ki * res.eps + GAINS.kp * res.e + res.edot
    assert np.max(np.abs(res.w_eff - (res.w - (res.tau_applied - GAINS.alpha * h)))) < 1e-9


@settings(max_examples=5, deadline=None)
@given(delay=st.integers(0, 2), counts=st.sampled_from([None, 2**12, 2**17]),
       velocity=st.sampled_from(["measured", "difference"]), seed=st.integers(0, 1000),
       coulomb=st.floats(0.0, 2.0), limit=st.floats(15.0, 60.0))
def test_sound_bounds_hold_with_every_effect(delay, counts, velocity, seed, coulomb, limit):
    act = Actuator(delay_samples=delay, saturation=True, torque_limit=limit,
                   quantization=counts, velocity=velocity)
    res = _run(duration=1.0, seed=seed, actuator=act,
               friction=Friction(viscous=0.3, coulomb=coulomb))
    cert = certify(GAINS, PAPER, sdp=False, peak_sdp=False)
    (b,) = check_bounds(cert, res.metrics["w_eff_sup2"], res.per_joint, None)
    assert b["held"], b


def test_compiled_horizon_with_effects_equals_the_graph():
    act = Actuator(delay_samples=1, saturation=True, torque_limit=30.0, quantization=2**16,
                   velocity="difference")
    fr = Friction(viscous=0.2, coulomb=0.5)
    a = _run(seed=2, actuator=act, friction=fr, compiled=False)
    b = _run(seed=2, actuator=act, friction=fr, compiled=True)
    assert np.allclose(a.q, b.q, rtol=0, atol=1e-12)
    assert np.allclose(a.tau, b.tau, rtol=1e-12, atol=1e-10)


# ---- bad input ------------------------------------------------------------------------------

BAD = [
    (dict(actuator=dict(delay_samples=-1)), r"^actuator\.delay_samples: expected a whole number"),
    (dict(actuator=dict(delay_samples=1.5)), r"^actuator\.delay_samples: expected a whole"),
    (dict(actuator=dict(saturation="yes")), r"^actuator\.saturation: expected true or false"),
    (dict(actuator=dict(torque_limit=[10, -1])), r"^actuator\.torque_limit\[1\]: expected a "
                                                 r"number > 0"),
    (dict(actuator=dict(torque_limit=[10, 10, 10], saturation=True)),
     r"^actuator\.torque_limit: expected one number or 2 numbers \(one per joint\), "
     r"received 3 numbers"),
    (dict(actuator=dict(quantization=0)), r"^actuator\.quantization: expected a finite number"),
    (dict(actuator=dict(velocity="estimated")), r"^actuator\.velocity: expected one of "
                                                r"'measured', 'difference'"),
    (dict(actuator=dict(delay=1)), r"^actuator: expected keys among delay_samples"),
    (dict(friction=dict(viscous=[0.1, 0.2, 0.3])), r"^friction\.viscous: expected one number "
                                                   r"or 2 numbers \(one per joint\)"),
    (dict(friction=dict(coulomb=-1)), r"^friction\.coulomb: expected a finite number >= 0"),
    (dict(friction=dict(smoothing_velocity=0)), r"^friction\.smoothing_velocity: expected a "
                                                r"positive velocity"),
    (dict(actuator=dict(delay_samples=1), sampling="continuous"),
     r"^sampling: expected 'zoh' with actuator effects"),
    (dict(actuator=3), r"^actuator: expected an Actuator or a mapping"),
]


@pytest.mark.parametrize("kwargs, message", BAD)
def test_bad_effects_are_named(kwargs, message):
    with pytest.raises(ValidationError, match=message):
        _run(duration=0.1, compiled=False, **kwargs)


def test_for_joints_keeps_effects_already_per_joint():
    ideal = Effects()
    assert ideal.for_joints(2) is ideal
    one = Effects.of({"saturation": True, "torque_limit": [40.0]}, None)
    both = one.for_joints(2)
    assert both is not one and both.actuator.torque_limit == (40.0, 40.0)
    assert both.for_joints(2) is both
    with pytest.raises(ValidationError):
        both.for_joints(3)  # two limits for three joints
