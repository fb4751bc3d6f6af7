"""The ``paper`` objective: optimal in its box, its binding constraints named."""

from __future__ import annotations

import numpy as np
import pytest

from elgain_opt.certify.certificate import lambda_min_T
from elgain_opt.certify.joint_blocks import t_block
from elgain_opt.design.constraints import ConstraintKind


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
    names = {a.name for a in paper.active_constraints}
    assert "spec.limits.torque_rate[0]" in names or "spec.limits.torque_rate[1]" in names
    assert "spec.gains.kp[0] upper bound" in names
    epi = [a for a in paper.active_constraints if a.kind is ConstraintKind.EPIGRAPH]
    assert epi and all(a.joint in (0, 1) for a in epi)
