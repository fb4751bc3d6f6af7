"""The certificate cache: a hit is the same certificate, any changed input misses, a broken
record is recomputed (elgain_opt.certify.cache)."""

from __future__ import annotations

import dataclasses
import json
import threading
import time

import pytest
import sympy as sp

import elgain_opt as eo
from elgain_opt.certify import cache, certificate
from elgain_opt.certify.closed_loop import Status, closed_loop_certificate
from elgain_opt.certify.reference import NoiseBound, reference_bounds
from elgain_opt.numeric.cache import clear_cache
from elgain_opt.simulate.signals import ExpressionReference

GAINS = eo.PIDGains([15, 15], [15, 15], 2, 32)
REF = ExpressionReference(["0.2*sin(0.5*t)", "0.3 + 0.3*sin(2*t)"])


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """Each test starts with an empty disk cache and an empty memory cache."""
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("ELGAIN_CERT_CACHE", raising=False)
    clear_cache(disk=False)
    yield
    clear_cache(disk=False)


@pytest.fixture(scope="module")
def paper():
    return eo.load_model("paper_2dof")


@pytest.fixture(scope="module")
def regulation_result(paper):
    """A real, exactly verified certificate (regulation: a few seconds)."""
    res = closed_loop_certificate(GAINS, paper, reference="regulation", dt=1e-3)
    assert res.proved and res.exact_verified
    return res


class Counter:
    """A ``compute`` that counts its calls and returns ``result``."""

    def __init__(self, result):
        self.result, self.calls = result, 0

    def __call__(self):
        self.calls += 1
        return self.result


def _cached(compute, model, gains=GAINS, reference="regulation", **kw):
    args = dict(disturbance_bound=0.0, dt=1e-3, noise=None, horizon=None) | kw
    return cache.cached_closed_loop(gains, model, reference=reference, compute=compute, **args)


def _same(a, b):
    da, db = a.to_dict(), b.to_dict()
    da.pop("timings"), db.pop("timings")
    assert json.dumps(da) == json.dumps(db)
    assert a.status is b.status and a.bounds == b.bounds and a.regulation == b.regulation


def test_certify_hit_across_processes_is_the_same_certificate(paper, monkeypatch):
    calls = []
    real = certificate.closed_loop_certificate
    monkeypatch.setattr(certificate, "closed_loop_certificate",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    first = eo.certify(GAINS, paper, reference="regulation", dt=1e-3, sdp=False)
    assert len(calls) == 1 and first.closed_loop.proved
    clear_cache(disk=False)  # a new process: only the disk remains
    again = eo.certify(GAINS, paper, reference="regulation", dt=1e-3, sdp=False)
    assert len(calls) == 1, "the second certify() recomputed the closed loop"
    _same(first.closed_loop, again.closed_loop)
    assert set(again.closed_loop.timings) == {"cache_load"}
    assert again.holds == first.holds
    # another controller period is another scenario: certify() asks for a new certificate
    # (stopped there: computing it would only repeat the first one's cost)
    def recompute(*a, **k):
        raise _Recomputed

    monkeypatch.setattr(certificate, "closed_loop_certificate", recompute)
    with pytest.raises(_Recomputed):
        eo.certify(GAINS, paper, reference="regulation", dt=2e-3, sdp=False)


class _Recomputed(Exception):
    """Raised by a stand-in certificate: the cache missed."""


def test_changed_gain_model_reference_or_scenario_misses(paper, regulation_result):
    c = Counter(regulation_result)
    _cached(c, paper)
    _cached(c, paper)
    assert c.calls == 1
    misses = [
        lambda: _cached(c, paper, gains=eo.PIDGains([15, 15], [15, 15], 2, 32.000000001)),
        lambda: _cached(c, paper, gains=eo.PIDGains([15, 15.5], [15, 15], 2, 32)),
        lambda: _cached(c, eo.load_model("paper_2dof_nominal")),
        # what the fingerprint leaves out but the certificate reads (m_* of a planar arm)
        lambda: _cached(c, dataclasses.replace(paper, inertia_floor=sp.eye(2).as_immutable())),
        lambda: _cached(c, paper, reference=REF, horizon=8.0),
        lambda: _cached(c, paper, reference=REF, horizon=9.0),
        lambda: _cached(c, paper, reference=ExpressionReference(["0.2*sin(0.5*t)",
                                                                 "0.3 + 0.31*sin(2*t)"]),
                        horizon=8.0),
        lambda: _cached(c, paper, disturbance_bound=0.1),
        lambda: _cached(c, paper, dt=None),
        lambda: _cached(c, paper, noise=NoiseBound(velocity=0.01, probability=0.99)),
    ]
    for k, miss in enumerate(misses):
        miss()
        assert c.calls == k + 2, f"miss {k} was a hit"
    # None and an empty NoiseBound are the same certificate input
    _cached(c, paper, noise=NoiseBound())
    assert c.calls == len(misses) + 1


def test_a_code_change_misses(paper, regulation_result, monkeypatch):
    c = Counter(regulation_result)
    _cached(c, paper)
    monkeypatch.setattr(cache, "code_version", lambda: "other sources")
    _cached(c, paper)
    assert c.calls == 2


@pytest.mark.parametrize("status", [Status.PROVED, Status.DISPROVED])
def test_a_claim_is_kept_only_when_exactly_verified(paper, regulation_result, status):
    c = Counter(dataclasses.replace(regulation_result, status=status, exact_verified=False))
    _cached(c, paper)
    _cached(c, paper)
    assert c.calls == 2
    assert not list((cache.record_path("certificates", "x").parent).glob("*.json"))


def test_a_not_proved_outcome_is_kept_since_it_claims_nothing(paper, regulation_result):
    """A design that tries the same gains twice (the ``bound`` objective's own minimiser, in
    every cold ``elgain design --objective bound``) reads the failure back instead of
    re-running its SDPs; the record says not_proved, names what failed, and bounds nothing."""
    failed = dataclasses.replace(regulation_result, status=Status.NOT_PROVED, bounds=None,
                                 region=None, exact_verified=False,
                                 failed="the LMI is infeasible for every decay rate tried",
                                 failed_by=None)
    c = Counter(failed)
    first = _cached(c, paper)
    clear_cache(disk=False)
    again = _cached(c, paper)
    assert c.calls == 1
    _same(first, again)
    assert again.status is Status.NOT_PROVED and not again.proved and again.bounds is None
    assert again.failed == failed.failed and set(again.timings) == {"cache_load"}


def test_two_asking_at_once_compute_once(paper, regulation_result):
    """Two threads (each with its own lock handle, as two processes would have) ask for the
    same certificate at once: the first computes it, the second waits for its record and
    reads it, instead of computing it again."""
    pytest.importorskip("fcntl")  # without flock there is no lock, by design
    started = threading.Barrier(2)
    calls = []

    def slow():
        calls.append(1)
        time.sleep(0.5)
        return regulation_result

    out = []

    def ask():
        started.wait()
        out.append(_cached(slow, paper))

    threads = [threading.Thread(target=ask) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and len(out) == 2
    _same(out[0], out[1])
    assert sum(set(r.timings) == {"cache_load"} for r in out) == 1


@pytest.mark.parametrize("garbage", [b"", b"{not json", b'{"format": 1, "key": "wrong"}',
                                     b"\x00\xff" * 10])
def test_a_corrupted_record_is_recomputed(paper, regulation_result, garbage):
    c = Counter(regulation_result)
    _cached(c, paper)
    (record,) = cache.record_path("certificates", "x").parent.glob("*.json")
    record.write_bytes(garbage)
    res = _cached(c, paper)
    assert c.calls == 2
    _same(res, regulation_result)
    # the record is rewritten: the next call is a hit
    _cached(c, paper)
    assert c.calls == 2


def test_a_record_that_no_longer_verifies_is_recomputed(paper, regulation_result):
    c = Counter(regulation_result)
    _cached(c, paper)
    (record,) = cache.record_path("certificates", "x").parent.glob("*.json")
    data = json.loads(record.read_text())
    data["value"]["exact_verified"] = False
    record.write_text(json.dumps(data))
    _cached(c, paper)
    assert c.calls == 2


def test_env_var_bypasses_the_cache(paper, regulation_result, monkeypatch):
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")
    c = Counter(regulation_result)
    _cached(c, paper)
    _cached(c, paper)
    assert c.calls == 2
    assert not cache.record_path("certificates", "x").parent.exists()


def test_reference_bounds_hit_and_miss(paper):
    calls = []

    def compute(horizon):
        calls.append(horizon)
        return reference_bounds(paper, REF, horizon=horizon)

    a = cache.cached_reference_bounds(paper, REF, 4.0, lambda: compute(4.0))
    b = cache.cached_reference_bounds(paper, REF, 4.0, lambda: compute(4.0))
    assert calls == [4.0] and a == b
    cache.cached_reference_bounds(paper, REF, 5.0, lambda: compute(5.0))
    assert calls == [4.0, 5.0]
    for record in cache.record_path("reference_bounds", "x").parent.glob("*.json"):
        record.write_text("[1, 2")
    assert cache.cached_reference_bounds(paper, REF, 4.0, lambda: compute(4.0)) == a
    assert calls == [4.0, 5.0, 4.0]


def test_recorded_sdp_outputs_give_the_same_certificate_without_cvxpy(tmp_path):
    """Two processes: the second certifies from the recorded solver outputs (cvxpy is never
    imported) and reports the same exactly re-proved margins and peak bounds."""
    import os
    import subprocess
    import sys

    code = (
        "import json, sys\n"
        "import elgain_opt as eo\n"
        "def untimed(o):\n"
        "    if isinstance(o, dict):\n"
        "        return {k: untimed(v) for k, v in o.items()\n"
        "                if k not in ('timings', 'time_s', 'solve_time')}\n"
        "    return [untimed(v) for v in o] if isinstance(o, list) else o\n"
        "c = eo.certify(eo.PIDGains([15, 9], [15, 20], 2, 12), inertia_bounds=(5.0, 11.3),"
        " inertia_certified=True)\n"
        "print(json.dumps({'cert': untimed(c.to_dict()), 'holds': c.exact_verified,"
        " 'x': c.x_bound(1.0), 'cvxpy': 'cvxpy' in sys.modules}, default=str))\n"
    )
    env = {**os.environ, "ELGAIN_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("ELGAIN_CERT_CACHE", None)
    runs = [json.loads(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                      capture_output=True, text=True).stdout)
            for _ in range(2)]
    assert runs[0]["cvxpy"] and not runs[1]["cvxpy"]
    assert runs[0]["holds"] and runs[1]["holds"]  # every margin re-proved exactly
    assert runs[1]["cert"]["lmi"]["status"] == "optimal"
    assert runs[0]["cert"] == runs[1]["cert"]
    assert runs[0]["x"] == runs[1]["x"]


def test_cached_numbers_hit_miss_and_the_torque_model_unchanged():
    import numpy as np

    from elgain_opt.certify import cache as c
    from elgain_opt.design import torque_model as tm

    a = np.sin(np.linspace(0, 20, 4000)) * 30
    calls = []

    def compute():
        calls.append(1)
        return tm._max_noise_std(a, float(np.abs(a).max()), 40.0, 1e-3)

    first = c.cached_number("t", [a], [40.0, 1e-3], compute)
    c._NUMBERS.clear()  # a new process: the disk record answers
    assert c.cached_number("t", [a], [40.0, 1e-3], compute) == first and len(calls) == 1
    b = a.copy()
    b[17] = np.nextafter(b[17], np.inf)  # one ulp of one sample is another input
    c.cached_number("t", [b], [40.0, 1e-3], compute)
    c.cached_number("t", [a], [40.0, 1.0000000001e-3], compute)
    c.cached_number("t", [a], [40.0, 1e-3], compute, texts=("other",))
    assert len(calls) == 4
    # the public functions return exactly what the search computes
    assert tm.max_noise_std(a, 40.0, 1e-3) == first
    assert tm.peak_quantile(a, 0.5, 0.99) == tm._peak_quantile(a, float(np.abs(a).max()),
                                                                 0.5, 0.99)


def test_bounds_handed_to_the_certificate_are_its_own(paper):
    """closed_loop_step computes the reference's bounds through the certificate's own step
    (its loop constants), on disk; a disk hit equals what the certificate computes itself."""
    from elgain_opt.certify.closed_loop import _loop_model, _ref_bounds

    for ref, horizon in ((certificate.PAPER_REFERENCE, None), (REF, 8.0)):
        made = certificate._reference_bounds(paper, ref, horizon)
        clear_cache(disk=False)
        read = certificate._reference_bounds(paper, ref, horizon)
        clear_cache(disk=False)
        own = _ref_bounds(paper, ref, _loop_model(paper), horizon)
        assert made == own and read == own
