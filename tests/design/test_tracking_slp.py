"""The ``tracking`` objective: an exact minimax over design runs that generalises."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.design.problem import prepare, refine_load
from elgain_opt.design.tracking_slp import DesignRuns, solve_tracking, window_peaks
from elgain_opt.design.validation import reseeded, run_scenarios
from elgain_opt.design.validation_plan import ValidationPlan, design_seeds


@given(st.lists(st.floats(0, 10), min_size=1, max_size=60), st.integers(1, 9),
       st.floats(0, 10))
def test_window_peaks_are_the_window_maxima_that_reach_the_threshold(values, width, thr):
    a = np.array(values)
    idx = window_peaks(a, width, thr)
    starts = range(0, a.size, width)
    expected = [s + int(a[s:s + width].argmax()) for s in starts]
    assert idx.tolist() == [j for j in expected if a[j] >= thr]


def test_tracking_improves_on_its_start_by_true_maxima_and_stays_feasible(tracking):
    sol = tracking.solution
    assert tracking.validation["seed"] not in sol["design_seeds"]
    assert sol["objective"] <= sol["start_metric"]
    accepted = [h["trial"] for h in sol["history"] if h["accepted"]]
    assert accepted == sorted(accepted, reverse=True)  # every accepted step lowers it
    # the reported objective is the true mean peak of the design runs at the returned gains
    # (tracking's own, or its start's when those validated worse: then to 1e-5, the start
    # having been brought onto its torque-model limit at its own simulated load)
    p = tracking.problem
    runs = DesignRuns(p, sol["design_seeds"], "x")
    theta = np.r_[np.log(tracking.gains.kp), np.log(tracking.gains.ki),
                  math.log(tracking.gains.alpha1)]
    peaks = [np.abs(X).max() for X in runs.states(theta)]
    assert sol["objective"] == pytest.approx(np.mean(peaks), rel=1e-9 if "tracked" not in sol
                                             else 1e-5)
    # the proof guard: no K_I below the start's
    start = sol["paper_start"]["gains"]["ki"]
    assert all(k >= s * (1 - 1e-9) for k, s in zip(tracking.ki, start, strict=True))
    assert tracking.proved


def test_tracking_generalises_out_of_sample(paper, tracking):
    """Issue 14: on fresh seeds over 32 s (4 x the design duration, twice the validation
    horizon) tracking's worst and median ||x||_inf are no worse than paper's (the former
    8-s tracking gave 0.0385 against 0.0246), and on the validation set it is better."""
    spec = paper.problem.spec
    p32 = prepare(spec, plan=ValidationPlan(horizon_factor=4))
    scen = reseeded(p32, [500 + k for k in range(20)])
    x_paper = [r.x_inf for r in run_scenarios(p32, paper.gains, scen)]
    x_track = [r.x_inf for r in run_scenarios(p32, tracking.gains, scen)]
    assert max(x_track) <= max(x_paper)
    assert np.median(x_track) <= np.median(x_paper)
    assert tracking.validation["x_inf"] <= paper.validation["x_inf"]


def test_forward_differences_match_the_derivative_of_the_simulation(spec_with):
    """The LP's sensitivities: forward differences of the compiled horizon against CasADi's
    derivative of the same (uncompiled) horizon, on a short run."""
    import casadi as ca

    from elgain_opt.simulate.horizon import build_horizon

    p = refine_load(prepare(spec_with(duration=0.25)), _gains())
    runs = DesignRuns(p, design_seeds(p.spec.noise_seed, 1), "x")
    theta = np.r_[np.log([60.0, 40.0]), np.log([20.0, 10.0]), math.log(10.0)]
    X0 = runs.states(theta)[1]
    loop = runs.loop
    hz = build_horizon(p.model, "pid", p.horizon, p.spec.period, outputs="series",
                       effects=p.scenarios.effects)  # the same loop, uncompiled
    th = ca.MX.sym("th", 5)
    fixed = {k: ca.DM(np.asarray(v, dtype=float)) for k, v in loop.fixed.items()}
    out = hz.function(r=ca.DM(loop.r.T), noise=ca.DM(runs.noises[1].T), kp=ca.exp(th[:2]),
                      ki=ca.exp(th[2:4]), alpha=p.spec.alpha0 + ca.exp(th[4]), **fixed)
    J = ca.Function("J", [th], [ca.jacobian(ca.vec(out["eps"][:, -1]), th)])(theta)
    for k in range(5):
        step = np.zeros(5)
        step[k] = 1e-6
        fd = (runs.states(theta + step)[1][-1, :2] - X0[-1, :2]) / 1e-6
        assert fd == pytest.approx(np.asarray(J)[:, k], rel=1e-4, abs=1e-9)


def test_design_seeds_are_never_validation_seeds(spec_with, paper):
    """With the validation seeds starting at the spec's own seed, tracking moves its design
    seed off them."""
    p = prepare(spec_with(), plan=ValidationPlan(first_seed=0))
    taken = {sc.noise_seed for sc in p.scenarios.scenarios}
    assert 0 in taken
    sol = solve_tracking(p, paper.gains)
    assert not set(sol.extra["design_seeds"]) & taken


def _gains():
    from elgain_opt.gains import PIDGains

    return PIDGains([60.0, 40.0], [20.0, 10.0], 2.0, 10.0)
