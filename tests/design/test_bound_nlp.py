"""The ``bound`` objective minimises the sound level-set bound."""

from __future__ import annotations

import pytest

from elgain_opt.certify.peak import level_set_bound
from elgain_opt.design.bound_nlp import solve_bound


def test_bound_objective_minimises_the_level_set_bound(paper):
    p = paper.problem
    sol = solve_bound(p, start=paper.gains)

    def value(g):
        W = float(p.w_model(g.alpha, g.kp, g.ki))
        return float(level_set_bound(g.kp, g.ki, g.alpha0, g.alpha1, p.m_lo, p.m_hi, W).max())

    assert value(sol.gains) <= value(paper.gains) * (1 + 1e-6)
    assert sol.objective == pytest.approx(value(sol.gains), rel=1e-6)


def test_bound_design_returns_only_proved_gains(bound):
    """The bound's minimiser keeps the gains low; its closed loop may not be provable, and
    then the proved paper solution is returned, said so."""
    assert bound.proved and bound.certificate.closed_loop.proved
    if bound.solution["objective_name"].startswith("level-set"):
        ls = next(b for b in bound.validation["x_bound"] if b["method"] == "level_set")
        assert ls["held"] and ls["sound"]
    else:
        assert any("closed loop is not proved" in n for n in bound.notes)
