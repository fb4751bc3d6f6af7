"""``elgain design``: JSON and text output, files, exit codes 0 / 2 / 3."""

from __future__ import annotations

import json

import pytest

from elgain_opt.cli import main
from elgain_opt.design.spec import default_spec_path

EXAMPLE = default_spec_path().read_text()
KEYS = {"kp", "ki", "alpha0", "alpha1", "objective", "certificate", "validation",
        "active_constraints"}


def write_spec(tmp_path, text: str, name: str = "spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_default_json_meets_every_limit(capsys, json_contract):
    rc = main(["design", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0
    data = json.loads(out)  # stdout is one JSON object and nothing else
    assert KEYS <= set(data)
    json_contract("design", data)  # the keys of docs/architecture.md
    assert data["objective"] == "paper" and len(data["kp"]) == 2
    assert data["validation"]["all_limits_met"] is True
    assert data["certificate"]["exact_verified"] is True
    assert any(a["name"].startswith("spec.limits.torque_rate") for a in
               data["active_constraints"])
    assert "design: solving the paper objective" in err  # progress on stderr


def test_text_output_and_out_dir(tmp_path, capsys):
    out_dir = tmp_path / "out"
    rc = main(["design", "--quiet", "--out", str(out_dir), "--objective", "bound"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    assert "objective 'bound'" in out and "validation run" in out and "wrote" in out
    for name in ("gains.json", "gains.yaml", "validation.png", "design.json"):
        assert (out_dir / name).stat().st_size > 0
    assert json.loads((out_dir / "design.json").read_text())["objective"] == "bound"


def test_tracking_on_a_short_horizon(tmp_path, capsys):
    text = EXAMPLE.replace("duration = 8.0", "duration = 2.0").replace(
        'objective = "paper"', 'objective = "tracking"')
    rc = main(["design", "--json", "--quiet", write_spec(tmp_path, text)])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["objective"] == "tracking"
    assert data["validation"]["all_limits_met"]
    sol = data["solution"]
    assert sol["objective"] <= sol["start_metric"]
    assert len(set(data["seeds"]["validation"])) == 20
    assert data["seeds"]["design"] not in data["seeds"]["validation"]


def test_infeasible_spec_exits_3_naming_the_limit(tmp_path, capsys):
    text = EXAMPLE.replace("torque = 40.0", "torque = 15.0")
    rc = main(["design", "--json", "--quiet", write_spec(tmp_path, text)])
    out, err = capsys.readouterr()
    assert rc == 3 and out == ""
    assert "spec.limits.torque[0]" in err and "best reached" in err


@pytest.mark.parametrize(("old", "new", "field"), [
    ('model = "paper_2dof"\n', "", "spec.model"),
    ("torque = 40.0", "torque = -40.0", "spec.limits.torque"),
    ("torque_rate = 14.0", "torque_rate = 14.0\ntorqe = 3", "spec.limits.torqe"),
    ("torque = 40.0", "torque = [40.0, 40.0, 40.0]", "spec.limits.torque"),
    ('expressions = ["0.5*sin(t)", "0.5*sin(2*t)"]', 'expressions = ["0.5*sin(t)"]',
     "spec.disturbance.expressions"),
    ('reference = "paper"', 'reference = ["sin(t)", "cos(t)", "t"]', "spec.reference"),
], ids=["missing-model", "negative-limit", "unknown-key", "wrong-joint-count",
        "disturbance-count", "reference-count"])
def test_malformed_specs_exit_2_naming_the_field(tmp_path, capsys, old, new, field):
    text = EXAMPLE.replace(old, new)
    assert text != EXAMPLE
    rc = main(["design", "--json", "--quiet", write_spec(tmp_path, text)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert field in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("args", "field"), [
    (["--confidence", "1.5"], "--confidence"),
    (["--confidence", "x"], "--confidence"),
    (["--validation-seed", "-1"], "--validation-seed"),
    (["/nonexistent/spec.toml"], "spec file"),
])
def test_bad_options_exit_2(capsys, args, field):
    rc = main(["design", "--quiet", *args])
    _, err = capsys.readouterr()
    assert rc == 2 and field in err


def test_design_on_the_seven_joint_urdf_arm_is_validated_but_not_proved(capsys, tmp_path):
    """Issue 8's arm (examples/arm7.urdf via its shipped spec): the gains meet every limit in
    every validation run, but the closed-loop certificate does not prove the 7-joint loop, so
    the design exits 3 naming what blocked the proof (issue 13: only proved gains are returned)
    and still writes the validated gains, marked.

    Why (issue 14's diagnosis): the decoupled per-joint LMI, over sound box bounds of M, C, g
    (model.chain_bounds), has no solution for these gains (K_I / K_P ~ 0.1 s^-1): the
    integrator starts ID(0) / (alpha K_I) ~ 0.16 rad from its shifted equilibrium and the
    reference drives it by up to sup|ID'| / (alpha K_I) ~ 0.2 rad/s, which an invariant
    ellipsoid must absorb over the 10 s integrator time constant; with the input treated as
    that bound (not as the zero-mean sinusoid it is) the LMI is infeasible even with sampled
    (unsound, ideal) constants. A 7-joint chain the certificate does prove:
    tests/certify/test_closed_loop_chain.py."""
    from pathlib import Path

    spec = Path(__file__).resolve().parents[2] / "examples" / "arm7_spec.toml"
    code = main(["design", str(spec), "--json", "--quiet", "--out", str(tmp_path / "d")])
    out, err = capsys.readouterr()
    data = json.loads(out)
    assert code == 3 and "the closed loop is not proved" in err
    assert "validated gains are kept" in err and "marked proved = false" in err
    assert data["certificate"]["closed_loop"]["method"] == "decoupled"
    assert data["proved"] is False and data["status"].startswith("CLOSED LOOP NOT PROVED")
    assert len(data["kp"]) == 7 and data["certificate"]["exact_verified"] is True
    limits = data["validation"]["limits"]
    assert limits and all(v["met"] for v in limits)
    gains = json.loads((tmp_path / "d" / "gains.json").read_text())
    assert gains["status"].startswith("CLOSED LOOP NOT PROVED")


def test_a_missed_target_still_writes_the_best_gains_marked_and_exits_3(tmp_path, capsys):
    """Issue 12: a missed [spec.targets] value used to write nothing."""
    from elgain_opt.gains import as_gains

    text = EXAMPLE + "\n[spec.targets]\nx_inf = 0.001\n"
    out_dir = tmp_path / "out"
    rc = main(["design", "--json", "--quiet", "--out", str(out_dir), write_spec(tmp_path, text)])
    out, err = capsys.readouterr()
    assert rc == 3
    assert "spec.targets.x_inf" in err and "best reached" in err
    data = json.loads(out)
    assert data["targets_met"] is False and data["status"].startswith("TARGET NOT MET")
    assert data["validation"]["all_limits_met"] is False  # the target is one of its checks
    limits = {i["name"]: i["met"] for i in data["validation"]["limits"]}
    assert not limits.pop("spec.targets.x_inf") and all(limits.values())
    gains = json.loads((out_dir / "gains.json").read_text())
    assert gains["status"].startswith("TARGET NOT MET")
    assert gains["provenance"]["validation"]["targets_met"] is False
    design_json = json.loads((out_dir / "design.json").read_text())
    assert design_json["targets_met"] is False and design_json["kp"] == data["kp"]
    assert as_gains(str(out_dir / "gains.json")).kp.tolist() == data["kp"]
