"""The ``bound`` objective minimises the sound level-set bound."""

from __future__ import annotations

import pytest

from elgain_opt.certify.peak import level_set_bound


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
