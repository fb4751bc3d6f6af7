"""Scenario sets (elgain_opt.design.scenarios): composition, fresh seeds, replayable scenarios,
bounds over the whole set, and the spec fields that build them."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from elgain_opt.design.scenarios import ScenarioKind, ScenarioSet
from elgain_opt.design.spec import PerformanceSpec
from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains

GAINS = PIDGains([15, 15], [15, 15], 2, 32)


def paper_table(**tables):
    base = {"spec": {
        "model": "paper_2dof", "reference": "paper", "duration": 0.5, "period": 0.001,
        "alpha0": 2.0, "limits": {"torque": 40.0, "torque_rate": 14.0},
        "noise": {"velocity_std": "sqrt(5e-3)", "seed": 3},
        "disturbance": {"expressions": ["0.5*sin(t)", "0.5*sin(2*t)"]},
        "actuator": {"delay_samples": 1, "quantization": 2**17, "velocity": "difference"},
        "friction": {"viscous": [0.3, 0.2], "coulomb": 0.5},
        "uncertainty": {"payload_mass": [0.0, 2.0], "masses": 0.2, "inertias": [-0.1, 0.3],
                        "samples": 6, "seed": 4},
    }}
    for key, value in tables.items():
        if value is None:
            base["spec"].pop(key, None)
        else:
            base["spec"][key] = value
    return base


SPEC = PerformanceSpec.from_dict(paper_table())
SET = ScenarioSet.from_spec(SPEC)


@pytest.fixture(scope="module")
def runs():
    return SET.run(GAINS)


def test_the_set_is_nominal_corners_and_a_population():
    kinds = [s.kind for s in SET.scenarios]
    assert kinds.count(ScenarioKind.NOMINAL) == 1 and kinds.count(ScenarioKind.CORNER) == 4
    assert kinds.count(ScenarioKind.MONTE_CARLO) == 6 and len(SET.scenarios) == 11
    assert SET.duration == 1.0  # horizon_factor 2 by default
    seeds = SET.seeds()
    assert len(set(seeds.tolist())) == len(seeds) and not {3, 4} & set(seeds.tolist())
    nominal = SET.scenarios[0]
    assert nominal.payload_mass == 1.0 and all(v == 0 for v in nominal.deviations.values())


def test_corners_bracket_the_population():
    names = list(SET.plant.parameter_names)
    m1 = names.index("m1")
    by = {s.name: s for s in SET.scenarios}
    lo, hi = by["light"].parameters[m1], by["heavy"].parameters[m1]
    assert lo == pytest.approx(0.8) and hi == pytest.approx(1.2)
    for s in SET.scenarios:
        assert lo - 1e-12 <= s.parameters[m1] <= hi + 1e-12
        assert 0.0 <= s.payload_mass <= 2.0
    assert by["heavy payload, light arm"].payload_mass == 2.0


def test_every_scenario_replays_exactly(runs):
    for quantity in ("x_inf", "torque", "torque_rate"):
        worst = runs.worst(quantity)
        again = ScenarioSet.from_spec(PerformanceSpec.from_dict(worst.scenario.to_spec()))
        assert len(again.scenarios) == 1 and again.scenarios[0].kind is ScenarioKind.PINNED
        rerun = again.run(GAINS, bounds=False)
        i = worst.scenario.index
        assert np.array_equal(rerun.peaks.tau[0], runs.peaks.tau[i])
        assert np.array_equal(rerun.peaks.dtau[0], runs.peaks.dtau[i])
        assert rerun.peaks.x_inf[0] == runs.peaks.x_inf[i]


def test_a_scenario_simulated_alone_has_the_peaks_of_its_run(runs):
    sim = SET.simulate(GAINS, 4)
    assert np.allclose(sim.per_joint["tau"], runs.peaks.tau[4], rtol=1e-13)
    assert sim.metrics["x_inf"] == pytest.approx(runs.peaks.x_inf[4], rel=1e-13)
    assert sim.tau_applied is not None  # the effects are on


def test_bounds_over_the_whole_set_hold_in_every_run(runs):
    assert runs.fraction_bounds_held == 1.0
    ib = SET.inertia_bounds()
    assert ib.certified and ib.lo < 5.5 < 14.0 < ib.hi  # wider than the nominal [5.0..13.9]


def test_result_keys_and_limits(runs):
    d = runs.to_dict()
    for key in ("runs", "all_limits_met", "fraction_limits_met", "worst",
                "fraction_bounds_held", "quantiles"):
        assert key in d
    assert set(d["worst"]) == {"x_inf", "torque", "torque_rate"}
    w = d["worst"]["torque"]
    assert w["ratio"] == pytest.approx(w["value"] / w["limit"])
    assert w["value"] == pytest.approx(float(np.max(runs.peaks.tau)))
    assert d["quantiles"]["x_inf"][-1] <= float(np.max(runs.peaks.x_inf))
    assert len(runs.rows()) == d["runs"]


def test_a_broken_limit_is_found_and_bounded():
    tight = ScenarioSet.from_spec(PerformanceSpec.from_dict(paper_table(
        limits={"torque": 40.0, "torque_rate": 2.0})))
    res = tight.run(GAINS, bounds=False)
    assert not res.all_limits_met and res.fraction_limits_met < 1
    assert res.to_dict()["broken"][0]["limit"].startswith("spec.limits.torque_rate")
    k, n = int(np.sum(~res.run_met)), res.runs
    bound = res.failure_probability_bound()
    assert k / n < bound < 1 or k == n
    # with no failure the bound is 1 - (1 - c)^(1/n) (zero failures in n runs)
    ok = ScenarioSet.from_spec(SPEC).run(GAINS, bounds=False)
    if ok.all_limits_met:
        assert ok.failure_probability_bound() == pytest.approx(1 - 0.05 ** (1 / ok.runs))


def test_a_diverging_loop_breaks_the_limits_and_holds_no_bound():
    unstable = ScenarioSet.from_spec(PerformanceSpec.from_dict(paper_table(
        actuator={"delay_samples": 30, "saturation": False})))
    res = unstable.run(PIDGains([15, 15], [15, 15], 2, 500))
    diverged = ~np.isfinite(res.peaks.x_inf) | (res.peaks.x_inf > 10)
    assert diverged.any() and not res.all_limits_met
    assert not np.any(res.bounds_held[diverged]) and res.fraction_bounds_held < 1
    assert res.worst("x_inf").value == np.inf or res.worst("x_inf").value > 10


def test_runs_cycle_the_plants_with_fresh_seeds():
    more = ScenarioSet.from_spec(SPEC, runs=25)
    assert len(more.scenarios) == 25
    assert more.scenarios[11].parameters == more.scenarios[0].parameters
    assert more.scenarios[11].noise_seed != more.scenarios[0].noise_seed
    assert more.scenarios[11].name == "nominal #2"


def test_a_urdf_chain_with_a_payload_on_its_tool_frame():
    table = {"spec": {
        "model": "arm7.urdf", "armature": [0.6, 0.6, 0.3, 0.3, 0.15, 0.1, 0.1],
        "reference": ["0.4*sin(0.5*t)", "0.6", "0.3*sin(0.5*t)", "-1.0", "0.0", "0.5", "0.0"],
        "duration": 0.2, "period": 0.001, "alpha0": 1.0,
        "limits": {"torque_rate": 10.0},
        "uncertainty": {"payload_mass": [0.0, 2.0], "masses": 0.1, "armature": 0.2,
                        "samples": 2}}}
    spec = PerformanceSpec.from_dict(table, base_dir="examples")
    sset = ScenarioSet.from_spec(spec)
    assert sset.plant.kind.value == "chain"
    heavy = next(s for s in sset.scenarios if s.name == "heavy")
    names = list(sset.plant.parameter_names)
    assert heavy.parameters[names.index("link7.mass")] == pytest.approx(0.7 * 1.1 + 2.0)
    ib = sset.inertia_bounds()
    assert ib.lo == pytest.approx(0.1 * 0.8)  # the smallest armature of the lightest plant
    res = sset.run(PIDGains([20.0] * 7, [40.0] * 7, 1.0, 20.0))
    assert np.all(np.isfinite(res.peaks.x_inf)) and res.fraction_bounds_held == 1.0


BAD = [
    (dict(uncertainty={"payload_mass": [0, 1], "payload_link": "gripper"}),
     r"^spec\.uncertainty\.payload_link: expected a link moved by the chain's joints \(one of "
     r"link1, link2, tip\), received gripper"),
    (dict(uncertainty={"payload_mass": [2, 1]}),
     r"^spec\.uncertainty\.payload_mass: expected a range \[low, high\] with low <= high, "
     r"received \[2, 1\] \(an empty range\)"),
    (dict(uncertainty={"masses": [0.2, -0.2]}),
     r"^spec\.uncertainty\.masses: expected a range \[low, high\] with low <= high.*empty"),
    (dict(uncertainty={"masses": -0.2}),
     r"^spec\.uncertainty\.masses: expected a relative half-width s >= 0"),
    (dict(uncertainty={"armature": 0.1}),
     r"^spec\.uncertainty\.armature: expected a kind of parameter the model has \(com, "
     r"inertias, lengths, masses, rotor_inertia\)"),
    (dict(uncertainty={"parameters": {"m9": 0.1}}),
     r"^spec\.uncertainty\.parameters\.m9: expected a parameter of the model"),
    (dict(actuator={"delay_samples": -1}),
     r"^spec\.actuator\.delay_samples: expected a whole number of controller periods"),
    (dict(actuator={"velocity": "filtered"}), r"^spec\.actuator\.velocity: expected one of"),
    (dict(actuator={"quantization": [1000, 1000, 1000]}),
     r"^spec\.actuator\.quantization: expected one number or 2 numbers \(one per joint\)"),
    (dict(friction={"viscous": [0.1, 0.2, 0.3]}),
     r"^spec\.friction\.viscous: expected one number or 2 numbers \(one per joint\), "
     r"received 3 numbers"),
    (dict(friction={"coulomb": [-1, 0]}),
     r"^spec\.friction\.coulomb\[0\]: expected a finite number >= 0"),
    (dict(validation={"horizon_factor": 0.5}),
     r"^spec\.validation\.horizon_factor: expected a number >= 1"),
    (dict(validation={"confidence": 1.5}),
     r"^spec\.validation\.confidence: expected a probability"),
    (dict(validation={"runs": 0}), r"^spec\.validation\.runs: expected a whole number >= 1"),
    (dict(scenario={"parameters": {"m1": 1.0}}),
     r"^spec\.scenario\.parameters: expected every parameter of the plant"),
    (dict(uncertainty={"bogus": 1}), r"^spec\.uncertainty\.bogus: expected one of"),
]


@pytest.mark.parametrize("tables, message", BAD)
def test_bad_input_names_the_field(tables, message):
    with pytest.raises(ValidationError, match=message):
        ScenarioSet.from_spec(PerformanceSpec.from_dict(paper_table(**tables)))


def test_the_spec_round_trips_through_its_table():
    again = PerformanceSpec.from_dict(copy.deepcopy(SPEC.to_table()))
    assert again == SPEC
    assert again.effects() == SPEC.effects()
