"""design(): each objective's result meets every limit; infeasible specs and targets."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from elgain_opt.design.gain_design import PAPER_HAND_PICKED, design
from elgain_opt.design.validation_plan import ValidationPlan
from elgain_opt.errors import SpecificationInfeasible
from elgain_opt.gains import PIDGains
from elgain_opt.simulate.horizon import simulate


@pytest.mark.parametrize("name", ["paper", "bound", "tracking"])
def test_result_meets_every_limit_and_kp2_above_2ki(name, request):
    d = request.getfixturevalue(name)
    assert d.objective == name
    for p, k in zip(d.kp, d.ki):
        assert Fraction(p) ** 2 > 2 * Fraction(k)
        assert p * p >= (2 + d.problem.spec.margin) * k * (1 - 1e-9)
    v = d.validation
    assert v["all_limits_met"] and v["finite"]
    assert {item["name"] for item in v["limits"]} >= {
        "spec.limits.torque[0]", "spec.limits.torque[1]", "spec.limits.torque_rate[0]",
        "spec.limits.torque_rate[1]"}
    # an independent run of the worst scenario (its seed, over T_v) reproduces its peaks
    s = d.problem.spec
    assert v["horizon"] >= 2 * s.duration and v["runs"] >= 10
    res = simulate("paper_2dof", d.gains, "paper", v["horizon"], s.period,
                   disturbance=list(s.disturbance), noise_std=s.velocity_noise_std,
                   seed=v["seed"], bounds=False)
    assert res.metrics["x_inf"] == pytest.approx(v["x_inf"], rel=1e-9)
    for i in range(2):
        assert res.per_joint["tau"][i] <= s.torque_limit[i]
        assert res.per_joint["dtau"][i] <= s.torque_rate_limit[i]
    c = d.certificate
    assert c.iss_if_w_external and c.exact_verified
    # the closed-loop certificate (issue 13) is computed for every design and never disproves
    # a validated one; that design returns only *proved* gains is issue 13's item 4, the
    # design stage's job -- until then the paper objective's gains are proved, the others
    # may be not_proved (a slow integrator mode: K_I,2 = 4.6 for tracking)
    assert c.closed_loop is not None and c.closed_loop.status.value != "disproved"
    assert not [f for f in c.failures() if not f.startswith("closed loop")]
    if name == "paper":
        assert c.holds, c.failures()
    assert v["bounds_held"]
    assert {"kp", "ki", "alpha0", "alpha1", "objective", "certificate", "validation",
            "active_constraints"} <= set(d.to_dict())


def test_paper_design_beats_hand_picked_gains_on_the_same_run(paper, tracking):
    """Checked-by: tracking's ||x||_inf <= 0.75 x the paper's hand-picked gains' (same run)."""
    s = paper.problem.spec
    hp = PAPER_HAND_PICKED
    g = PIDGains([hp["kp"]] * 2, [hp["ki"]] * 2, hp["alpha0"], hp["alpha1"])
    seed = tracking.validation["seed"]
    res = simulate("paper_2dof", g, "paper", s.duration, s.period,
                   disturbance=list(s.disturbance), noise_std=s.velocity_noise_std, seed=seed,
                   bounds=False)
    assert all(res.per_joint["dtau"][i] <= 14.0 for i in range(2))  # it "just meets" them
    assert tracking.validation["x_inf"] <= 0.75 * res.metrics["x_inf"]
    assert paper.validation["x_inf"] <= res.metrics["x_inf"]


def _holding_torque(joint: int) -> float:
    """max_t |tau_i| the reference needs over the validation horizon: inverse dynamics along
    q_d minus d (recomputed)."""
    from elgain_opt import load_model
    from elgain_opt.simulate.signals import PaperReference

    t = np.arange(round(ValidationPlan().horizon(8.0, 1e-3) / 1e-3)) * 1e-3  # over T_v
    q_d, qd_d, qdd_d = PaperReference().evaluate(t)
    d = np.stack([0.5 * np.sin(t), 0.5 * np.sin(2 * t)], axis=1)
    tau = load_model("paper_2dof").numeric().inverse_dynamics(q_d, qd_d, qdd_d) - d
    return float(np.abs(tau[:, joint]).max())


@pytest.mark.parametrize(("changes", "binding", "joint"), [
    ({"limits__torque": 15.0}, r"spec\.limits\.torque\[0\]", 0),
    ({"limits__torque": [40.0, 12.5]}, r"spec\.limits\.torque\[1\]", 1),
    ({"limits__torque": [40.0, 13.3]}, r"spec\.limits\.torque\[1\]", None),
    ({"limits__torque_rate": 0.2}, r"spec\.limits\.torque_rate\[\d\]", None),
])
def test_unmeetable_limits_raise_naming_the_binding_limit(spec_with, changes, binding, joint):
    with pytest.raises(SpecificationInfeasible, match=binding) as info:
        design(spec_with(**changes))
    err = info.value
    assert err.best > err.limit
    if joint is not None:  # the best value is the torque the reference itself needs
        assert err.best == pytest.approx(_holding_torque(joint), rel=1e-9)


def test_unreachable_target_raises_with_the_best_value(paper, spec_with):
    with pytest.raises(SpecificationInfeasible, match=r"spec\.targets\.x_inf") as info:
        design(spec_with(targets__x_inf=1e-4))
    assert info.value.best == pytest.approx(paper.validation["x_inf"], rel=1e-6)
    assert info.value.limit == 1e-4
    best = info.value.design  # the certified best gains come with the error, marked
    assert best.gains.kp.tolist() == paper.kp and not best.targets_met
    assert best.status.startswith("TARGET NOT MET") and best.certificate.holds
    assert all(c.met for c in best.validated.limits if c.kind.is_actuator_limit)


def test_reachable_target_is_reported_met(spec_with):
    d = design(spec_with(targets__x_inf=0.05))
    item = next(i for i in d.validation["limits"] if i["name"] == "spec.targets.x_inf")
    assert item["met"] and item["value"] <= 0.05
