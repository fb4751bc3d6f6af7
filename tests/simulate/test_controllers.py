"""Controller strategies (elgain_opt.simulate.controllers): the laws (4.2) and (5.3), the paper's
PID-CTC gain rule and its marginal stability, and bad input."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import expm

from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof, paper_2dof_nominal
from elgain_opt.numeric.functions import numeric_model
from elgain_opt.simulate.controllers import (
    ComputedTorquePID,
    ModelFreePID,
    ZeroTorque,
    paper_ctc_gains,
)
from elgain_opt.simulate.horizon import simulate

PAPER = paper_2dof()


def _eval(ctrl, n, values):
    syms = [ca.SX.sym(k, n) for k in ("q", "qd", "eps", "q_d", "qd_d", "qdd_d")]
    gsym = {name: ca.SX.sym(name, size) for name, size in ctrl.gain_inputs(n)}
    tau = ctrl.torque(*syms, gsym)
    f = ca.Function("law", [*syms, *gsym.values()], [tau])
    return f(*values, *ctrl.gain_values(n).values()).full().ravel()


def test_model_free_pid_is_the_numeric_layers_pid_step():
    ctrl = ModelFreePID.from_values([15, 12], [15, 10], 2, 32)
    rng = np.random.default_rng(0)
    nm = numeric_model(PAPER)
    for _ in range(5):
        q, qd, eps, q_d, qd_d, qdd_d = rng.normal(size=(6, 2))
        tau = _eval(ctrl, 2, [q, qd, eps, q_d, qd_d, qdd_d])
        ref, _ = nm.pid_step(q, qd, q_d, qd_d, eps, ctrl.gains, 1e-3)
        assert np.allclose(tau, ref, rtol=1e-14, atol=1e-12)
        h = ctrl.ki * eps + ctrl.kp * (q_d - q) + (qd_d - qd)
        assert np.allclose(tau, 34 * h)


def test_computed_torque_law_is_5_3():
    nominal = paper_2dof_nominal()
    ctrl = ComputedTorquePID(nominal, [4, 5], [6, 7], [8, 9])
    rng = np.random.default_rng(1)
    nm = numeric_model(nominal)
    q, qd, eps, q_d, qd_d, qdd_d = rng.normal(size=(6, 2))
    tau = _eval(ctrl, 2, [q, qd, eps, q_d, qd_d, qdd_d])
    v = qdd_d + np.array([4, 5]) * (qd_d - qd) + np.array([6, 7]) * (q_d - q) + \
        np.array([8, 9]) * eps
    ref = nm.M(q) @ v + nm.C(q, qd) @ qd + nm.g(q)
    assert np.allclose(tau, ref, rtol=1e-13)


@given(st.floats(1e-2, 1e3))
def test_paper_rule_sits_on_the_routh_hurwitz_boundary(w):
    kd, kp, ki = paper_ctc_gains(w, 2)
    assert kd[0] * kp[0] == pytest.approx(ki[0], rel=1e-14)  # K_D K_P = K_I: marginal
    roots = np.roots([1, kd[0], kp[0], ki[0]])
    assert np.max(roots.real) == pytest.approx(0.0, abs=1e-6 * w)
    assert np.sort(np.abs(roots.imag))[-1] == pytest.approx(w, rel=1e-6)


def test_paper_rule_docstring_flags_marginal_stability():
    ctrl = ComputedTorquePID.paper_rule(2.5)
    assert ctrl.omega_c == 2.5 and ctrl.kd == (5.0, 5.0) and ctrl.ki == (31.25, 31.25)
    assert "marginal" in ctrl.describe()
    assert "Routh-Hurwitz boundary" in ComputedTorquePID.__doc__
    assert "Routh-Hurwitz boundary" in paper_ctc_gains.__doc__
    assert ctrl.nominal.name == "paper_2dof_nominal"


def test_exact_computed_torque_gives_linear_error_dynamics():
    """Nominal model = plant: (5.3) gives e''' + K_D e'' + K_P e' + K_I e = 0."""
    kd, kp, ki = 6.0, 11.0, 6.0  # poles -1, -2, -3
    ctrl = ComputedTorquePID(PAPER, [kd, kd], [kp, kp], [ki, ki])
    q0 = np.array([0.1, -0.05])
    res = simulate(PAPER, ctrl, "paper", 2.0, 1e-3, x0=[*q0, 0, 0], sampling="continuous",
                   compiled=False)
    A = np.array([[0, 1, 0], [0, 0, 1], [-ki, -kp, -kd]])
    for j in range(2):
        z0 = np.array([0.0, -q0[j], 0.0])  # e(0) = q_d(0) - q(0)
        Z = np.array([expm(A * t) @ z0 for t in res.t])
        X = np.column_stack([res.eps[:, j], res.e[:, j], res.edot[:, j]])
        assert np.max(np.abs(X - Z)) < 1e-8
    assert res.x_bound == [] and res.paper_bound is None


def test_zero_torque_has_no_gains():
    z = ZeroTorque()
    assert z.gain_inputs(3) == () and z.gain_values(3) == {}
    assert z.to_dict() == {"controller": "zero"}


@pytest.mark.parametrize("make, message", [
    (lambda: ComputedTorquePID(paper_2dof_nominal(), [-1, 2], [1, 1], [1, 1]),
     r"^kd\[0\]: expected a finite number > 0"),
    (lambda: ComputedTorquePID(paper_2dof_nominal(), [1, 2, 3], [1, 1], [1, 1]),
     r"^kd: expected a number or 2 numbers"),
    (lambda: ComputedTorquePID(paper_2dof_nominal(), [1, 1], [1, float("nan")], [1, 1]),
     r"^kp\[1\]: expected a finite number > 0"),
    (lambda: ComputedTorquePID("paper_2dof_nominal", 1, 1, 1),
     r"^nominal: expected an EulerLagrangeModel"),
    (lambda: ComputedTorquePID.paper_rule(0.0), r"^omega_c: expected a finite number > 0"),
    (lambda: ComputedTorquePID.paper_rule(float("inf")), r"^omega_c: expected a finite"),
    (lambda: ComputedTorquePID.paper_rule("fast"), r"^omega_c: expected a finite"),
    (lambda: ModelFreePID((15, 15, 34)), r"^gains: expected a PIDGains"),
])
def test_bad_controllers(make, message):
    with pytest.raises(ValidationError, match=message):
        make()


def test_to_dict_round_trips_the_gains():
    pid = ModelFreePID(PIDGains([15, 15], [15, 15], 2, 32))
    assert pid.to_dict() == {"controller": "pid", "kp": [15.0, 15.0], "ki": [15.0, 15.0],
                             "alpha0": 2.0, "alpha1": 32.0}
    ctc = ComputedTorquePID.paper_rule(2.0)
    assert ctc.to_dict()["kp"] == [4.0, 4.0] and ctc.to_dict()["omega_c"] == 2.0
    assert ctc.structure() == ("pid-ctc", paper_2dof_nominal().fingerprint)
