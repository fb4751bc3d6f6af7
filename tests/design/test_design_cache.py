"""A warm design repeats its validation runs: their peaks come from the disk cache
(DesignLoop.peaks), the same numbers as running them, and any changed input is a miss."""

from __future__ import annotations

import numpy as np

from elgain_opt.gains import PIDGains


def _peaks_vector(pk):
    return np.concatenate([np.ravel(v) for v in pk.per_joint().values()])


def test_cached_validation_peaks_are_the_runs_peaks(problem, monkeypatch, tmp_path):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    loop, s = problem.loop, problem.spec
    sc = problem.scenarios.scenarios[0]
    g = PIDGains([100, 100], [23.67, 23.67], 2, 27.16)
    calls = []
    real = type(loop).run

    def counting(self, *a, **k):
        calls.append(1)
        return real(self, *a, **k)

    monkeypatch.setattr(type(loop), "run", counting)
    first = loop.peaks(g, sc, s.velocity_noise_std, s.position_noise_std)
    again = loop.peaks(g, sc, s.velocity_noise_std, s.position_noise_std)
    assert len(calls) == 1
    assert np.array_equal(_peaks_vector(first), _peaks_vector(again))
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")
    fresh = loop.peaks(g, sc, s.velocity_noise_std, s.position_noise_std)
    assert len(calls) == 2 and np.array_equal(_peaks_vector(first), _peaks_vector(fresh))
    monkeypatch.delenv("ELGAIN_CERT_CACHE")
    # another seed, another gain, another noise level: each runs
    loop.peaks(g, problem.scenarios.scenarios[1], s.velocity_noise_std, s.position_noise_std)
    loop.peaks(PIDGains([100, 100], [23.67, 23.67], 2, 27.17), sc, s.velocity_noise_std,
               s.position_noise_std)
    loop.peaks(g, sc, s.velocity_noise_std * 1.01, s.position_noise_std)
    assert len(calls) == 5


def test_problems_made_from_one_share_its_loop_and_a_new_set_gets_its_own(problem):
    """refine_load and the stages' caps ``replace`` the problem: the loop (a function of the
    scenario set alone) is built once; another scenario set is another loop."""
    import pickle
    from dataclasses import replace

    from elgain_opt.design.problem import refine_load

    g = PIDGains([100, 100], [23.67, 23.67], 2, 27.16)
    refined = refine_load(problem, g)
    assert refined is not problem and refined.scenarios is problem.scenarios
    assert refined.loop is problem.loop
    capped = replace(problem, alpha_cap=(40.0, "test"))
    assert capped.loop is problem.loop
    other = replace(problem, scenarios=replace(problem.scenarios,
                                               scenarios=problem.scenarios.scenarios[:1]))
    assert other.loop is not problem.loop
    # the memo (a loaded library) stays out of a pickled scenario set
    again = pickle.loads(pickle.dumps(problem.scenarios))
    assert "_design_loop" not in vars(again) and "_design_loop" in vars(problem.scenarios)


def test_cached_array_round_trips_and_misses_on_any_change(monkeypatch, tmp_path):
    from elgain_opt.design.torque_model import cached_array

    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    calls = []
    value = np.random.default_rng(0).normal(size=(50, 3)) * 1e3

    def compute():
        calls.append(1)
        return value

    first = cached_array("t", ["a", 1], compute)
    again = cached_array("t", ["a", 1], compute)
    assert len(calls) == 1 and np.array_equal(again, value) and again.shape == (50, 3)
    again[0, 0] = 0.0  # the caller's copy, not the record
    assert np.array_equal(cached_array("t", ["a", 1], compute), first)
    cached_array("t", ["a", 2], compute)
    cached_array("u", ["a", 1], compute)
    assert len(calls) == 3
    for rec in (tmp_path / "cache" / "numbers").glob("*.f64"):
        rec.write_bytes(rec.read_bytes()[:-8])  # a torn record is recomputed
    assert np.array_equal(cached_array("t", ["a", 1], compute), value) and len(calls) == 4
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")
    cached_array("t", ["a", 1], compute)
    assert len(calls) == 5


def test_cached_torque_loads_are_the_computed_ones(problem, monkeypatch, tmp_path):
    """The reference's inverse dynamics and the refined load from the disk cache equal
    their computation, and another model or other gains are a miss."""
    from elgain_opt.design.torque_model import reference_load

    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    p, sc = problem, problem.scenarios
    args = (sc.reference, sc.disturbance, p.horizon, p.spec.period)
    cold = reference_load(p.model, *args)
    warm = reference_load(p.model, *args)
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")
    plain = reference_load(p.model, *args)
    g = PIDGains([100, 100], [23.67, 23.67], 2, 27.16)
    tau_plain = np.asarray(p.loop.run(g)["tau"], dtype=float)
    monkeypatch.delenv("ELGAIN_CERT_CACHE")
    assert np.array_equal(cold.tau, plain.tau) and np.array_equal(warm.tau, plain.tau)
    assert np.array_equal(warm.dtau, plain.dtau)
    assert np.array_equal(p.loop.nominal_torque(g), tau_plain)
    assert np.array_equal(p.loop.nominal_torque(g), tau_plain)  # from the record
    g2 = PIDGains([100, 100], [23.67, 23.67], 2, 27.17)
    assert not np.array_equal(p.loop.nominal_torque(g2), tau_plain)
    # another model (heavier link 2: a different fingerprint) is a miss, not the old record
    from elgain_opt.model.robots import planar_arm

    other = planar_arm([1.0, 3.0], [1.0, 1.2], rotor_inertias=[5.0, 5.0])
    assert other.fingerprint != p.model.fingerprint
    assert not np.allclose(reference_load(other, *args).tau, plain.tau)
