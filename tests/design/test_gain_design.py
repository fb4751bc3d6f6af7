"""Gain design (issue 6): the three objectives, torque model, guards, back-off, infeasibility."""

from __future__ import annotations

import copy
import math
import tomllib
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.certify.certificate import lambda_min_T
from elgain_opt.certify.joint_blocks import t_block
from elgain_opt.certify.peak import level_set_bound
from elgain_opt.design.gain_design import (
    PAPER_HAND_PICKED,
    _back_off,
    design,
    prepare,
    psd3_minors,
)
from elgain_opt.design.spec import PerformanceSpec, default_spec_path
from elgain_opt.errors import SpecificationInfeasible
from elgain_opt.gains import PIDGains
from elgain_opt.simulate.horizon import build_horizon, simulate

SPEC_DATA = tomllib.loads(default_spec_path().read_text())


def spec_with(**changes) -> PerformanceSpec:
    """The shipped example with ``table__key=value`` changes."""
    data = copy.deepcopy(SPEC_DATA)
    for key, value in changes.items():
        table, _, name = key.partition("__")
        if name:
            data["spec"].setdefault(table, {})[name] = value
        else:
            data["spec"][table] = value
    return PerformanceSpec.from_dict(data)


@pytest.fixture(scope="module")
def paper():
    return design(None, objective="paper")


@pytest.fixture(scope="module")
def bound():
    return design(None, objective="bound")


@pytest.fixture(scope="module")
def tracking():
    return design(None, objective="tracking")


@pytest.fixture(scope="module")
def problem():
    return prepare(PerformanceSpec.from_toml())


# ---- the exact PSD description ---------------------------------------------------------------

def test_leading_minors_would_not_be_exact_but_principal_minors_are():
    A = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]  # leading minors all 0, not PSD
    assert min(psd3_minors(A)) < 0
    assert min(psd3_minors(np.eye(3).tolist())) >= 0


@given(st.lists(st.floats(-3, 3), min_size=6, max_size=6),
       st.floats(0.05, 3.0), st.booleans())
def test_principal_minors_decide_psd_exactly(entries, gap, psd):
    a, b, c, d, e, f = entries
    A = np.array([[a, b, c], [b, d, e], [c, e, f]])
    lam = np.linalg.eigvalsh(A)[0]
    # shift so the smallest eigenvalue is +gap (PSD) or -gap (not), away from the boundary
    A = A + ((gap if psd else -gap) - lam) * np.eye(3)
    Af = [[Fraction(float(x)) for x in row] for row in A]
    assert (min(psd3_minors(Af)) >= 0) == psd


@given(st.floats(1.0, 100.0), st.floats(0.1, 0.49), st.floats(-0.5, 0.5))
def test_epigraph_of_lambda_min_T_is_exact(kp, ratio, rel):
    ki = ratio * kp * kp  # K_P^2 > 2 K_I
    T = np.array(t_block(kp, ki), dtype=float)
    lam = np.linalg.eigvalsh(T)[0]
    t = lam * (1 + rel)
    if abs(rel) < 1e-3:
        return
    shifted = (T - t * np.eye(3)).tolist()
    scale = np.diag(T).tolist()
    assert (min(psd3_minors(shifted, scale)) >= 0) == (t <= lam)


# ---- guards ----------------------------------------------------------------------------------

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


# ---- the torque model against simulation -----------------------------------------------------

@pytest.mark.parametrize("gains", [PIDGains([100, 100], [23.7, 23.7], 2, 27.16),
                                   PIDGains([15, 15], [15, 15], 2, 32),
                                   PIDGains([50, 50], [10, 10], 2, 8)],
                         ids=["paper-design", "hand-picked", "low-alpha"])
def test_torque_model_tracks_simulated_peaks(problem, gains):
    """The model *tracks* the simulated peaks (it is not a worst-case bound): over 10 noise
    seeds, the median predicted Delta tau peak is within 5% of the simulated median; the tau
    peak within 15% with a_k from the reference alone (11% at alpha = 10, where the tracking
    error adds most) and within 3% with a_k refined by one
    noise-free run at the gains (as the design does); every simulated Delta tau peak is below
    the 1 - beta quantile the design constrains."""
    from elgain_opt.design.gain_design import refine_load

    p, g = problem, gains
    s = p.spec
    hz = build_horizon(p.model, "pid", s.duration, s.period, outputs="peaks", compiled="auto")
    r = hz.signal_samples(p.reference, p.disturbance)
    sims = []
    for seed in range(10, 20):
        nz = hz.noise_samples(s.velocity_noise_std, 0.0, seed)
        sims.append(hz.evaluate(r=r, noise=nz, kp=g.kp, ki=g.ki,
                                alpha=np.array([g.alpha]))["peaks"][6:10])
    sims = np.array(sims)
    med_tau, med_dtau = np.median(sims[:, :2], axis=0), np.median(sims[:, 2:], axis=0)
    base = p.predicted_peaks(g)
    refined = refine_load(p, g).predicted_peaks(g)
    assert np.all(np.abs(np.array(base["dtau_median"]) / med_dtau - 1) < 0.05)
    assert np.all(np.abs(np.array(base["tau_median"]) / med_tau - 1) < 0.15)
    assert np.all(np.abs(np.array(refined["tau_median"]) / med_tau - 1) < 0.03)
    assert np.all(sims[:, 2:].max(axis=0) <= np.array(base["dtau_bound"]))


# ---- each objective's result -----------------------------------------------------------------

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
    # an independent run with the reported seed reproduces the validation peaks
    s = d.problem.spec
    res = simulate("paper_2dof", d.gains, "paper", s.duration, s.period,
                   disturbance=list(s.disturbance), noise_std=s.velocity_noise_std,
                   seed=v["seed"], bounds=False)
    assert res.metrics["x_inf"] == pytest.approx(v["x_inf"], rel=1e-9)
    for i in range(2):
        assert res.per_joint["tau"][i] <= s.torque_limit[i]
        assert res.per_joint["dtau"][i] <= s.torque_rate_limit[i]
    c = d.certificate
    assert c.iss and c.exact_verified and c.holds
    assert v["bounds_held"]
    assert {"kp", "ki", "alpha0", "alpha1", "objective", "certificate", "validation",
            "active_constraints"} <= set(d.to_dict())


def test_paper_objective_is_optimal(paper):
    """alpha1 is the largest the torque model allows and lambda_min(T) the largest in the box."""
    p = paper.problem
    s = p.spec
    alpha_rate = min(p.S_rate[i] / p.noise.rate_std(1.0, 1.0, 1.0) for i in range(p.n))
    alpha_tau = min(p.S_tau[i] / p.noise.torque_std(1.0, 1.0, 1.0) for i in range(p.n))
    a1_best = min(alpha_rate, alpha_tau, p.alpha_max_sampling) - s.alpha0
    assert paper.alpha1 == pytest.approx(min(a1_best, s.alpha1_bounds[1]), rel=1e-6)
    lam, _ = lambda_min_T(paper.gains.kp, paper.gains.ki)
    assert paper.solution["lambda_min_T"] == pytest.approx(lam, rel=1e-12)
    assert paper.solution["t"] == pytest.approx(lam, rel=1e-6)
    best = 0.0
    for kp in np.geomspace(*s.kp_bounds, 60):
        for ki in np.geomspace(*s.ki_bounds, 80):
            guard = paper.alpha * kp >= p.stability_factor * p.m_hi * ki
            if kp * kp >= (2 + s.margin) * ki and guard:
                best = max(best, np.linalg.eigvalsh(np.array(t_block(kp, ki), float))[0])
    assert best <= lam * (1 + 1e-7)
    names = {a["name"] for a in paper.active_constraints}
    assert "spec.limits.torque_rate[0]" in names or "spec.limits.torque_rate[1]" in names
    assert "spec.gains.kp[0] upper bound" in names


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


def test_tracking_no_worse_than_its_paper_start(tracking):
    sol = tracking.solution
    assert sol["design_seed"] == tracking.problem.spec.noise_seed
    assert tracking.validation["seed"] != sol["design_seed"]
    assert sol["objective"] <= sol["start_metric"]
    start_val = sol["paper_start"]["validation_x_inf"]
    assert tracking.validation["x_inf"] <= start_val
    stages = sol["stages"]
    assert stages[0]["kappa"] is None and len(stages) >= 2
    # the reported objective is the true maximum of the best stage meeting every limit
    assert sol["objective"] == min(st_["metric"] for st_ in stages if st_["feasible"])


def test_bound_objective_minimises_the_level_set_bound(bound, paper):
    p = bound.problem
    offset = bound.solution.get("W_calibration", {}).get("offset", 0.0)
    if abs(offset) <= 0.02 * bound.solution["W_model"]:
        offset = 0.0

    def value(g):
        W = float(p.w_model(g.alpha, g.kp, g.ki, offset))
        return float(level_set_bound(g.kp, g.ki, g.alpha0, g.alpha1, p.m_lo, p.m_hi, W).max())

    assert value(bound.gains) <= value(paper.gains) * (1 + 1e-6)
    assert bound.solution["objective"] == pytest.approx(value(bound.gains), rel=1e-6)
    # the certificate's exactly re-proved level-set bound at the validation run's W held
    ls = next(b for b in bound.validation["x_bound"] if b["method"] == "level_set")
    assert ls["held"] and ls["sound"]


# ---- back-off and infeasibility --------------------------------------------------------------

def test_back_off_reduces_alpha1_until_the_validation_run_meets_the_limits(problem):
    too_fast = PIDGains([15, 15], [15, 15], 2.0, 45.0)  # Delta tau well above 14 N m
    gains, val, _res, steps = _back_off(problem, too_fast, lambda _m: None)
    assert steps and steps[0]["reason"]
    assert gains.alpha1 < too_fast.alpha1
    assert val["all_limits_met"]
    assert all(item["met"] for item in val["limits"])


def _holding_torque(joint: int) -> float:
    """max_t |tau_i| the reference needs: inverse dynamics along q_d minus d (recomputed)."""
    from elgain_opt import load_model
    from elgain_opt.simulate.signals import PaperReference

    t = np.arange(8000) * 1e-3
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
def test_unmeetable_limits_raise_naming_the_binding_limit(changes, binding, joint):
    with pytest.raises(SpecificationInfeasible, match=binding) as info:
        design(spec_with(**changes))
    err = info.value
    assert err.best > err.limit
    if joint is not None:  # the best value is the torque the reference itself needs
        assert err.best == pytest.approx(_holding_torque(joint), rel=1e-9)


def test_unreachable_target_raises_with_the_best_value(paper):
    with pytest.raises(SpecificationInfeasible, match=r"spec\.targets\.x_inf") as info:
        design(spec_with(targets__x_inf=1e-4))
    assert info.value.best == pytest.approx(paper.validation["x_inf"], rel=1e-6)
    assert info.value.limit == 1e-4


def test_reachable_target_is_reported_met(paper):
    d = design(spec_with(targets__x_inf=0.05))
    item = next(i for i in d.validation["limits"] if i["name"] == "spec.targets.x_inf")
    assert item["met"] and item["value"] <= 0.05
