"""simulate()'s per-call shortcuts (issue 15) give exactly what the plain computations give:
the divergence and joint-range checks, the kept expressions, noise and reference columns."""

from __future__ import annotations

import numpy as np
import pytest

from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.simulate import horizon as H
from elgain_opt.simulate.signals import expression_signal, make_reference


def _divergence_plain(t, X):
    bad = ~np.isfinite(X).all(axis=1) | (np.abs(np.nan_to_num(X, nan=np.inf)).max(axis=1)
                                         > H.DIVERGENCE_THRESHOLD)
    k = np.flatnonzero(bad)
    return None if k.size == 0 else float(t[k[0]])


def _q_in_plain(qs, rng):
    return bool(np.all(np.isfinite(qs)) and np.all(qs >= rng[:, 0]) and np.all(qs <= rng[:, 1]))


def _cases(rng):
    base = rng.uniform(-0.5, 0.5, size=(400, 2))
    for k, v in [(None, None), (37, np.nan), (37, np.inf), (37, -np.inf), (200, 2e3),
                 (399, -1e3 - 1e-9), (0, 1e3)]:
        x = base.copy()
        if k is not None:
            x[k, 1] = v
        yield x


@pytest.mark.parametrize("seed", [0, 1])
def test_divergence_check_equals_the_row_scan(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(400) * 1e-3
    for x in _cases(rng):
        series = (x[:, :1].copy(), x[:, 1:].copy(), rng.uniform(-1, 1, size=(400, 2)))
        assert H._divergence(t, *series) == _divergence_plain(t, np.hstack(series))


def test_joint_range_check_equals_the_plain_one():
    rng = np.random.default_rng(3)
    finite = np.array([[-np.pi, np.pi], [-np.pi, np.pi]])
    unequal = np.array([[-0.4, 0.6], [-1.0, 1.0]])
    infinite = np.array([[-np.inf, np.inf], [-1.0, 1.0]])
    for ranges in (finite, unequal, infinite):
        for x in _cases(rng):
            assert H._q_in_ranges(x, ranges) == _q_in_plain(x, ranges), (ranges, x.max())
        # one joint out of its own (narrower) range while inside the other's
        y = rng.uniform(-0.3, 0.3, size=(50, 2))
        y[10, 0] = 0.59
        assert H._q_in_ranges(y, ranges) == _q_in_plain(y, ranges)
        y[10, 0] = 0.61
        assert H._q_in_ranges(y, ranges) == _q_in_plain(y, ranges)


def test_kept_signals_noise_and_columns_are_the_same_numbers():
    d = expression_signal(["0.5*sin(t)", "0.5*sin(2*t)"], 2)
    assert expression_signal(["0.5*sin(t)", "0.5*sin(2*t)"], 2) is d  # parsed once
    assert d.describe() == ", ".join(f"d{i + 1}(t) = {e}" for i, e in enumerate(d.exprs))
    assert make_reference(["sin(t)", "t**2"]) is make_reference(("sin(t)", "t**2"))
    model, gains = paper_2dof(), PIDGains([15, 15], [15, 15], 2, 32)
    hz = H.build_horizon(model, H.ModelFreePID(gains), 0.5, 1e-3, compiled=False)
    run = H._run_inputs(model, gains, "paper", 0.5, 1e-3, ["0.5*sin(t)", "0.5*sin(2*t)"],
                        0.07, 0.01, 4, None, None, None, None, None)
    kept = H._seeded_noise(hz, 0.07, 0.01, 4)
    assert np.array_equal(kept, hz.noise_samples(0.07, 0.01, 4)) and not kept.flags.writeable
    assert H._seeded_noise(hz, 0.07, 0.01, 4) is kept
    r = hz.signal_samples(run.reference, run.disturbance)
    q_d, qd_d = hz._reference_columns(r)
    assert np.array_equal(q_d, r[:, :2]) and np.array_equal(qd_d, r[:, 2:4])
    a = H.simulate(model, gains, "paper", 0.5, 1e-3, disturbance=["0.5*sin(t)", "0.5*sin(2*t)"],
                   noise_std=0.07, seed=4, compiled=False, bounds=False)
    b = H.simulate(model, gains, "paper", 0.5, 1e-3, disturbance=["0.5*sin(t)", "0.5*sin(2*t)"],
                   noise=hz.noise_samples(0.07, 0.0, 4), compiled=False, bounds=False)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)
    a.q_d[0, 0] = 99.0  # each result owns its arrays
    assert H.simulate(model, gains, "paper", 0.5, 1e-3, compiled=False,
                      bounds=False).q_d[0, 0] != 99.0
    assert a.q_in_ranges and a.diverged_at is None
