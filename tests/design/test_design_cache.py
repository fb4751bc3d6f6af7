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

