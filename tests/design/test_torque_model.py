"""The torque model against simulation: it tracks the simulated peaks (not a worst case)."""

from __future__ import annotations

import numpy as np
import pytest

from elgain_opt.design.problem import refine_load
from elgain_opt.gains import PIDGains
from elgain_opt.simulate.horizon import build_horizon


@pytest.mark.parametrize("gains", [PIDGains([100, 100], [23.7, 23.7], 2, 27.16),
                                   PIDGains([15, 15], [15, 15], 2, 32),
                                   PIDGains([50, 50], [10, 10], 2, 8)],
                         ids=["paper-design", "hand-picked", "low-alpha"])
def test_torque_model_tracks_simulated_peaks(problem, gains):
    """Over the validation horizon (the model's) and 10 noise seeds, the median predicted
    Delta tau peak is within 5% of the simulated median; the tau peak within 15% with a_k from
    the reference alone (11% at alpha = 10, where the tracking error adds most) and within 3%
    with a_k refined by one noise-free run at the gains (as the design does); every simulated
    Delta tau peak is below the 1 - beta quantile the design constrains."""
    p, g = problem, gains
    s = p.spec
    hz = build_horizon(p.model, "pid", p.horizon, s.period, outputs="peaks", compiled="auto")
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


def test_torque_model_with_encoder_rounding_tracks_the_simulated_peaks(spec_with):
    """Velocity noise plus a 2^12-count encoder's rounding (variance Delta^2 / 12 per sample
    in the position): the model's median Delta tau peak within 10 % of the simulated median
    over 8 seeds, and the design quantile above every run."""
    from elgain_opt.design.problem import prepare
    from elgain_opt.design.validation import reseeded, run_scenarios

    p = prepare(spec_with(actuator__quantization=2 ** 12))
    assert p.noise.quantization_step and not p.noise.zero
    g = PIDGains([40, 40], [10, 10], 2, 6)
    runs = run_scenarios(p, g, reseeded(p, range(30, 38)))
    sim = np.array([r.per_joint["dtau"] for r in runs])
    pred = p.predicted_peaks(g)
    assert np.all(np.abs(np.array(pred["dtau_median"]) / np.median(sim, axis=0) - 1) < 0.10)
    assert np.all(sim <= np.array(pred["dtau_bound"]))


def test_torque_model_of_a_differenced_encoder_velocity_is_an_upper_model(spec_with):
    """The velocity differenced from a 2^14-count encoder, no other noise: rounding errors are
    bounded (|eta| <= Delta / 2) and, at 1 kHz on slow joints, correlated, so the Gaussian
    model overestimates the torque rate they cause -- by less than 4x here -- while the
    simulated peak stays below the worst case alpha Delta / 2 sum |c_j| of the coefficients
    of eta_{k+1}, eta_k, eta_{k-1} in Delta tau / alpha."""
    from elgain_opt.design.problem import prepare
    from elgain_opt.design.validation import reseeded, run_scenarios

    p = prepare(spec_with(actuator__quantization=2 ** 14, actuator__velocity="difference",
                          noise__velocity_std=0.0))
    g = PIDGains([40, 40], [10, 10], 2, 6)
    sim = np.array([r.per_joint["dtau"] for r in run_scenarios(p, g, reseeded(p, [30]))])[0]
    pred = np.array(p.predicted_peaks(g)["dtau_median"])
    assert np.all(sim <= pred) and np.all(pred <= 4 * sim)
    dt, step = p.spec.period, p.noise.quantization_step[0]
    worst = g.alpha * step / 2 * ((1 / dt + 40) + (2 / dt + 40 - 10 * dt) + 1 / dt)
    assert np.all(sim <= worst + np.array(p.load.rate_peak))
