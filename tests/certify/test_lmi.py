"""The SDP layer: one status table, margins against eigenvalue solvers."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as sl

from elgain_opt.certify.lmi import STATUS_TABLE, map_status, max_margin


def test_only_optimal_is_a_certificate():
    assert [k for k, (_, ok) in STATUS_TABLE.items() if ok] == [cp.OPTIMAL]
    assert map_status(cp.OPTIMAL_INACCURATE) == ("optimal_inaccurate", False)
    assert map_status(None) == ("solver_error", False)
    assert map_status("something new") == ("unknown:something new", False)
    # the table is keyed by cvxpy's own status strings (lmi.py does not import cvxpy for it)
    every = [cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE,
             cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE, cp.USER_LIMIT, cp.SOLVER_ERROR]
    assert sorted(STATUS_TABLE) == sorted(every)


def _random_symmetric(rng, count, k):
    out = []
    for _ in range(count):
        X = rng.normal(size=(k, k))
        out.append(X @ X.T / k + rng.normal() * np.eye(k))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_margin_is_the_smallest_eigenvalue(seed):
    rng = np.random.default_rng(seed)
    A = _random_symmetric(rng, 4, 3)
    res = max_margin("toy", A)
    assert res.status == "optimal" and res.certificate
    assert abs(res.value - min(np.linalg.eigvalsh(a)[0] for a in A)) < 1e-8
    # the duals certify the value from above: sum <A_j, Z_j> with sum tr Z_j = 1
    assert abs(sum(np.trace(z) for z in res.dual) - 1) < 1e-8
    assert abs(sum(np.sum(a * z) for a, z in zip(A, res.dual, strict=True)) - res.value) < 1e-8


def test_generalized_margin_and_scaling():
    rng = np.random.default_rng(3)
    A = _random_symmetric(rng, 2, 4)
    B = [np.diag([1.0, 2.0, 3.0, 0.5]), np.diag([2.0, 1.0, 1.0, 1.0])]
    ref = min(sl.eigh(a, b, eigvals_only=True)[0] for a, b in zip(A, B, strict=True))
    for scale in (False, True):
        res = max_margin("toy", [a + 10 * np.eye(4) for a in A], B, scale=scale)
        ref_shifted = min(sl.eigh(a + 10 * np.eye(4), b, eigvals_only=True)[0]
                          for a, b in zip(A, B, strict=True))
        assert res.status == "optimal"
        assert abs(res.value - ref_shifted) < 1e-7
    assert np.isfinite(ref)


def test_unbounded_problem_is_not_a_certificate():
    res = max_margin("unbounded", [np.eye(2)], [np.zeros((2, 2))])
    assert res.status != "optimal"
    assert not res.certificate
