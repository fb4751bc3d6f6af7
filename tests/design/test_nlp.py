"""The NLPs' common parts: which constraints bind, and what each is called."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.design.constraints import ConstraintKind
from elgain_opt.design.nlp import ACTIVE_MULTIPLIER, binds
from elgain_opt.design.paper_nlp import solve_paper
from elgain_opt.design.problem import prepare


@given(st.floats(-10, 10), st.floats(0, 1))
def test_a_constraint_binds_when_its_multiplier_dominates_its_slack(lam, slack):
    assert binds(lam, slack) == (abs(lam) >= ACTIVE_MULTIPLIER and abs(lam) > slack)


def test_constraints_with_negligible_multipliers_are_not_listed_as_active(paper):
    """On the shipped example IPOPT puts the torque-rate multiplier on one joint (the two are
    twins) and leaves about 1e-6 on the other: only the one that binds is listed."""
    solved = [a for a in paper.active_constraints if a.multiplier is not None]
    assert solved
    assert all(abs(a.multiplier) >= ACTIVE_MULTIPLIER for a in solved)
    rates = [a for a in solved if a.kind is ConstraintKind.TORQUE_MODEL]
    assert len(rates) == 1 and rates[0].multiplier > 0.5


def test_the_sampling_guard_is_named_for_what_it_is(spec_with):
    """Without noise nothing else caps alpha; at dt = 20 ms the sampling guard alpha dt <= m_*
    does, below the box's alpha1 <= 500: it is reported as the guard, not as the gain box."""
    p = prepare(spec_with(period=0.02, noise__velocity_std=0.0))
    sol = solve_paper(p)
    assert p.guards.alpha_max() - p.spec.alpha0 < p.spec.alpha1_bounds[1]
    guard = [a for a in sol.active if a.kind is ConstraintKind.SAMPLING_GUARD]
    assert len(guard) == 1 and guard[0].name.startswith("sampling guard: alpha dt <= m_*")
    assert guard[0].value == pytest.approx(guard[0].limit, rel=1e-6)
    assert guard[0].limit == pytest.approx(p.guards.alpha_max(), rel=1e-12)
    assert not any("alpha1 upper bound" in a.name for a in sol.active)


def test_an_alpha_cap_from_a_validation_back_off_binds_under_its_own_name(problem):
    """tracking after a back-off: alpha stays below where a validation run broke a limit."""
    from dataclasses import replace

    p = replace(problem, alpha_cap=(20.0, "a validation run broke spec.limits.torque[1] "
                                          "above it"))
    sol = solve_paper(p)
    assert sol.gains.alpha == pytest.approx(20.0, rel=1e-6)
    cap = [a for a in sol.active if a.kind is ConstraintKind.VALIDATION_CAP]
    assert len(cap) == 1 and cap[0].limit == 20.0 and "torque[1]" in cap[0].name


def test_ipopt_answers_are_kept_under_the_exact_problem(problem, monkeypatch, tmp_path):
    """A repeated solve reads IPOPT's answer back (the same x, multipliers, status), IPOPT
    is deterministic (a bypassed cache gives the same answer), and any change of the problem
    -- a constant of a constraint, a bound -- solves again."""
    from dataclasses import replace

    import elgain_opt.design.nlp as nlp_mod
    from elgain_opt.design.paper_nlp import solve_paper

    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    calls = []
    real = nlp_mod.ca.nlpsol
    monkeypatch.setattr(nlp_mod.ca, "nlpsol", lambda *a, **k: calls.append(1) or real(*a, **k))
    first = solve_paper(problem)
    again = solve_paper(problem)
    assert len(calls) == 1 and again.time == 0.0 and first.time > 0
    assert again.gains == first.gains and again.objective == first.objective
    assert again.active == first.active and again.status == first.status
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")
    fresh = solve_paper(problem)
    assert len(calls) == 2 and fresh.gains == first.gains
    monkeypatch.delenv("ELGAIN_CERT_CACHE")
    capped = replace(problem, alpha_cap=(0.9 * first.gains.alpha, "test"))
    solve_paper(capped)  # a bound changed
    tighter = replace(problem, S_tau=problem.S_tau * (1 - 1e-15))  # a constant, by one ulp
    solve_paper(tighter)
    assert len(calls) == 4
