"""Monte Carlo (elgain_opt.simulate.montecarlo): runs equal single simulations, sound bounds hold in
every run, executors (concurrent.futures, Dask) give the same results, and bad input."""

from __future__ import annotations

import concurrent.futures as cf
import math

import numpy as np
import pytest

from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.numeric.functions import numeric_model
from elgain_opt.simulate.horizon import simulate
from elgain_opt.simulate.montecarlo import (
    monte_carlo,
    paper_arm_physical,
    population_inertia_bounds,
    sample_parameters,
)

ARM = paper_arm_physical()
GAINS = PIDGains([15, 15], [15, 15], 2, 32)
DIST = ["0.5*sin(t)", "0.5*sin(2*t)"]
KW = dict(duration=1.0, dt=1e-3, disturbance=DIST, noise_std=math.sqrt(5e-3), seed=7)


@pytest.fixture(scope="module")
def study():
    seen = []
    res = monte_carlo(ARM, GAINS, runs=12, chunk=5, progress=lambda d, t: seen.append((d, t)),
                      **KW)
    return res, seen


def test_physical_twin_is_the_papers_arm():
    paper = paper_2dof().numeric()
    twin = ARM.numeric()
    q = np.random.default_rng(0).uniform(-3, 3, (20, 2))
    qd = np.random.default_rng(1).normal(size=(20, 2))
    assert np.allclose(twin.M(q), paper.M(q), atol=1e-12)
    assert np.allclose(twin.C(q, qd), paper.C(q, qd), atol=1e-12)
    assert np.max(np.abs(twin.g(q) - paper.g(q))) < 3e-3  # 11.772 printed as 11.77


def test_every_run_is_a_simulation_of_its_sample(study):
    res, _ = study
    for i in (0, 6, 11):
        one = simulate(ARM, GAINS, "paper", p=res.parameters[i], seed=int(res.seeds[i]),
                       duration=1.0, dt=1e-3, disturbance=DIST, noise_std=math.sqrt(5e-3),
                       bounds=False)
        for key in ("x_inf", "tau_inf", "dtau_inf", "w_eff_sup2"):
            assert res.peaks[key][i] == pytest.approx(one.metrics[key], rel=1e-12)


def test_sound_bounds_hold_in_every_run(study):
    res, seen = study
    assert set(res.bounds) == {"level_set", "sdp"}
    for b in res.bounds.values():
        assert b["sound"] and b["held"].all() and (b["worst_ratio"] < 1).all()
    assert res.fraction_held == 1.0
    assert res.inertia["certified"]
    assert seen == [(5, 12), (10, 12), (12, 12)]
    d = res.to_dict()
    assert d["distribution"]["x_inf"]["max"] >= d["distribution"]["x_inf"]["min"] > 0
    assert d["fraction_all_bounds_held"] == 1.0
    assert "12 runs" in res.summary()


def test_parameters_are_varied_within_the_spread(study):
    res, _ = study
    p0 = np.array([float(v) for v in ARM.parametric.values])
    names = list(res.parameter_names)
    for j, nm in enumerate(names):
        col = res.parameters[:, j]
        if nm in res.varied:
            assert np.all(np.abs(col - p0[j]) <= 0.2 * abs(p0[j]) + 1e-15)
        else:
            assert np.all(col == p0[j])
    assert "Jr1" not in res.varied and "g0" not in res.varied and "m2" in res.varied
    assert len(set(res.seeds.tolist())) == res.runs


def test_population_inertia_bounds_contain_every_sample():
    P, _ = sample_parameters(ARM, 20, seed=3)
    lo, hi, certified, _ = population_inertia_bounds(ARM, P)
    assert certified
    nmp = numeric_model(ARM, parametric=True)
    q = ARM.sample_states(200, seed=1, include_corners=True)
    for p in P:
        eig = np.linalg.eigvalsh(nmp.M(q, p=p))
        assert lo <= eig[:, 0].min() and eig[:, -1].max() <= hi


def test_thread_pool_executor_gives_the_same_runs(study):
    res, _ = study
    with cf.ThreadPoolExecutor(2) as ex:
        other = monte_carlo(ARM, GAINS, runs=12, chunk=4, executor=ex, progress=False,
                            bounds=False, **KW)
    assert np.array_equal(other.seeds, res.seeds)
    assert np.allclose(other.peaks["x_inf"], res.peaks["x_inf"], rtol=1e-12)


def test_chunks_pickle_for_remote_workers():
    import pickle

    from elgain_opt.simulate.controllers import ModelFreePID
    from elgain_opt.simulate.montecarlo import _Chunk, _Loop, _run_chunk
    from elgain_opt.simulate.plant import Plant
    from elgain_opt.simulate.signals import PaperReference, ZeroSignal

    P, _ = sample_parameters(ARM, 2)
    loop = _Loop(ModelFreePID(GAINS), PaperReference(), ZeroSignal(2), 0.05, 1e-3, 1, 0.01)
    job = _Chunk(Plant.of_model(ARM), loop, P, (1, 2), 1)
    again = pickle.loads(pickle.dumps(job))
    assert again.plant.model == ARM and again.loop.controller.gains == GAINS
    assert np.array_equal(_run_chunk(again), _run_chunk(job))


def test_dask_local_cluster_is_an_executor(study):
    distributed = pytest.importorskip("distributed")
    res, _ = study
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        other = monte_carlo(ARM, GAINS, runs=12, chunk=6, executor=client, progress=False,
                            bounds=False, **KW)
    assert np.allclose(other.peaks["x_inf"], res.peaks["x_inf"], rtol=1e-12)
    assert other.settings["executor"] == "Client"


@pytest.mark.parametrize("kwargs, message", [
    (dict(model=paper_2dof()), r"^model: expected a model with physical parameters"),
    (dict(runs=0), r"^runs: expected a whole number >= 1"),
    (dict(spread=1.5), r"^spread: expected a relative half-width 0 <= s < 1"),
    (dict(spread={"m2": -0.1}), r"^spread\[m2\]: expected a relative half-width"),
    (dict(vary=["m9"]), r"^vary: expected parameter names among"),
    (dict(noise_std=-1), r"^noise_std: expected a standard deviation >= 0"),
    (dict(dt=0), r"^dt: expected a positive controller period"),
    (dict(gains=(15, 15, 34)), r"^gains: expected \(kp, ki, alpha0, alpha1\)"),
    (dict(threads=0), r"^threads: expected a whole number >= 1"),
])
def test_bad_input(kwargs, message):
    args = dict(model=ARM, gains=GAINS, runs=2, duration=0.1, progress=False)
    args.update(kwargs)
    with pytest.raises(ValidationError, match=message):
        monte_carlo(**args)


def test_paper_model_has_a_hint():
    with pytest.raises(ValidationError, match=r"paper_arm_physical"):
        sample_parameters(paper_2dof(), 3)
