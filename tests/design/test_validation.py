"""Validation runs and the back-off of alpha1."""

from __future__ import annotations

from elgain_opt.design.validation import back_off
from elgain_opt.gains import PIDGains


def test_back_off_reduces_alpha1_until_the_validation_run_meets_the_limits(problem):
    too_fast = PIDGains([15, 15], [15, 15], 2.0, 45.0)  # Delta tau well above 14 N m
    bo = back_off(problem, too_fast, lambda _m: None)
    assert bo.steps and bo.steps[0].reason
    assert bo.gains.alpha1 < too_fast.alpha1
    assert bo.run.all_limits_met
    assert all(item.met for item in bo.run.limits)
