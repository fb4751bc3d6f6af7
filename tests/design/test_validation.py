"""Validation runs and the back-off of alpha1."""

from __future__ import annotations

import json

import numpy as np
import pytest

from elgain_opt.cli import main
from elgain_opt.design.scenarios import ScenarioSet
from elgain_opt.design.spec import PerformanceSpec
from elgain_opt.design.validation import back_off
from elgain_opt.design.validation_plan import MIN_RUNS, ValidationPlan, design_seeds
from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains


def test_back_off_reduces_alpha1_until_the_validation_run_meets_the_limits(problem):
    too_fast = PIDGains([15, 15], [15, 15], 2.0, 45.0)  # Delta tau well above 14 N m
    bo = back_off(problem, too_fast, lambda _m: None)
    assert bo.steps and bo.steps[0].reason
    assert bo.gains.alpha1 < too_fast.alpha1
    assert bo.validation.all_limits_met
    assert all(item.met for item in bo.validation.limits)






def test_validation_is_out_of_sample_over_twice_the_design_horizon(paper):
    """Issue 14: fresh seeds (none a design optimises on), T_v = 2 x duration, every run."""
    v, p = paper.validated, paper.problem
    assert v.horizon == pytest.approx(2 * p.spec.duration)
    assert p.load.tau.shape[0] == round(v.horizon / p.spec.period)  # the torque model's too
    seeds = [r.scenario.noise_seed for r in v.runs]
    assert len(set(seeds)) == len(seeds) == MIN_RUNS
    assert not set(seeds) & (set(design_seeds(p.spec.noise_seed, 3, avoid=seeds))
                             | {p.spec.noise_seed})
    worst = 0.0
    for r in v.runs:  # each run, simulated independently (simulate()), meets every limit
        res = p.scenarios.simulate(paper.gains, r.scenario, bounds=False)
        assert res.metrics["x_inf"] == pytest.approx(r.x_inf, rel=1e-9)
        assert all(np.array(res.per_joint["tau"]) <= p.torque_limit)
        assert all(np.array(res.per_joint["dtau"]) <= p.rate_limit)
        worst = max(worst, res.metrics["x_inf"])
    assert paper.validation["x_inf"] == pytest.approx(worst, rel=1e-9)
    for item in paper.validation["limits"]:
        assert item["scenario"].startswith("nominal") and "noise seed" in item["scenario"]


def test_the_report_says_over_what_horizon_and_with_what_probability(paper):
    g = paper.validation["guarantee"]
    p = paper.problem
    assert g["horizon_s"] == paper.validated.horizon
    assert g["model_per_limit"] == pytest.approx(1 - (1 - p.confidence) / 4)
    assert g["runs_failed"] == 0
    assert g["empirical_failure_bound"] == pytest.approx(1 - 0.05 ** (1 / MIN_RUNS))
    assert "16 s" in g["statement"] and "Clopper-Pearson" in g["statement"]


def test_the_worst_run_replays_from_its_spec(paper, tmp_path, capsys):
    """The replay spec (written by design --out) reproduces the worst run, from Python and
    through the robustness command it names."""
    rep = paper.validation["replay"]
    again = ScenarioSet.from_spec(PerformanceSpec.from_dict(rep["spec"]))
    assert len(again.scenarios) == 1 and again.scenarios[0].noise_seed == rep["noise_seed"]
    res = again.run(paper.gains, bounds=False)
    assert float(res.peaks.x_inf[0]) == pytest.approx(paper.validation["x_inf"], rel=1e-9)
    spec_file = tmp_path / rep["file"]
    spec_file.write_text(json.dumps(rep["spec"]))
    gains_file = tmp_path / "gains.json"
    gains_file.write_text(json.dumps(paper.gains.to_dict()))
    assert rep["command"].startswith("elgain robustness DIR/")
    main(["robustness", str(spec_file), "--gains", str(gains_file), "--json"])
    data = json.loads(capsys.readouterr().out)
    assert data["worst"]["x_inf"]["value"] == pytest.approx(paper.validation["x_inf"],
                                                             rel=1e-9)


def test_limits_hold_with_the_stated_probability_on_fresh_runs(paper):
    """40 more fresh runs over T_v: under the torque model each breaks a limit with probability
    <= 1 - confidence = 1 %; more than 3 failures would happen with probability < 0.1 %."""
    p = paper.problem
    from elgain_opt.design.validation import reseeded, run_scenarios

    runs = run_scenarios(p, paper.gains, reseeded(p, [1000 + k for k in range(40)]))
    failed = [r for r in runs if any(r.per_joint["dtau"][i] > p.rate_limit[i] or
                                     r.per_joint["tau"][i] > p.torque_limit[i]
                                     for i in range(p.n))]
    assert len(failed) <= 3


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"horizon_factor": 0.5}, "validation.horizon_factor"),
    ({"runs": 0}, "validation.runs"),
    ({"confidence": 1.0}, "validation.confidence"),
    ({"first_seed": -1}, "validation_seed"),
])
def test_a_bad_validation_plan_names_its_field(kwargs, field):
    with pytest.raises(ValidationError, match=field.replace(".", r"\.")):
        ValidationPlan(**kwargs)
