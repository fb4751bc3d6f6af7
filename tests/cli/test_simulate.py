"""``elgain simulate``: its documented JSON keys, text, files, exit codes and one-line errors."""

from __future__ import annotations

import json

import pytest

from elgain_opt.cli import main

PID = ["simulate", "--kp", "15", "--ki", "15,15", "--alpha0", "2", "--alpha1", "32",
       "--duration", "2"]


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_json_has_the_design_keys(capsys):
    code, out, err = _run(capsys, [*PID, "--noise-std", "sqrt(5e-3)", "--disturbance",
                                   "0.5*sin(t)", "0.5*sin(2*t)", "--json"])
    assert code == 0, err
    data = json.loads(out)
    for key in ("x_inf", "eps_inf", "e_inf", "edot_inf", "tau_inf", "dtau_inf", "w_inf",
                "w_eff_inf", "x_bound"):
        assert key in data
    assert data["x_inf"] == max(data["eps_inf"], data["e_inf"], data["edot_inf"])
    assert {b["method"] for b in data["x_bound"]} == {"level_set", "sdp"}
    assert all(b["held"] for b in data["x_bound"])
    assert "variance 0.005" in data["settings"]["noise"]
    assert data["settings"]["disturbance"] == "d1(t) = sin(t)/2, d2(t) = sin(2*t)/2"


def test_text_and_files(capsys, tmp_path):
    code, out, err = _run(capsys, [*PID, "--out", str(tmp_path / "run")])
    assert code == 0, err
    assert "||x||_inf" in out and "sound bound (sdp)" in out and "held" in out
    files = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert files == ["series.csv", "simulation.json", "simulation.png"]
    header = (tmp_path / "run" / "series.csv").read_text().splitlines()[0]
    assert header.startswith("t,q1,q2,q_d1,q_d2,")
    lines = (tmp_path / "run" / "series.csv").read_text().splitlines()
    assert len(lines) == 2001


def test_pid_ctc_with_the_paper_rule(capsys):
    code, out, err = _run(capsys, ["simulate", "--controller", "pid-ctc", "--omega-c", "3",
                                   "--duration", "1", "--noise-std", "0.07", "--json"])
    assert code == 0, err
    data = json.loads(out)
    assert data["x_bound"] == [] and data["w_inf"] is None
    assert "marginal" in data["settings"]["controller"]


def test_pid_ctc_with_its_own_gains(capsys):
    code, out, err = _run(capsys, ["simulate", "--controller", "pid-ctc", "--kd", "6",
                                   "--kp", "11", "--ki", "6", "--duration", "1", "--json"])
    assert code == 0, err
    assert "K_D = diag(6, 6)" in json.loads(out)["settings"]["controller"]


@pytest.mark.parametrize("argv, message", [
    ([*PID, "--dt", "0"], "--dt: expected a positive number, received 0"),
    ([*PID, "--dt", "-0.001"], "--dt: expected a positive number, received -0.001"),
    ([*PID, "--duration", "1.0005"], "--duration: expected a whole multiple of dt = 0.001 s"),
    ([*PID, "--disturbance", "sin(t)"], "--disturbance: expected 2 expressions (one per "
                                        "joint), received 1"),
    (["simulate", "--kp", "nan", "--ki", "15", "--alpha0", "2", "--alpha1", "32"],
     "--kp (joint 1): expected a finite number, received nan"),
    (["simulate", "--kp", "15", "--ki", "15", "--alpha0", "2"],
     "--alpha1: expected a positive number (alpha = alpha0 + alpha1), received nothing"),
    (["simulate", "--ki", "15", "--alpha0", "2", "--alpha1", "3"],
     "--kp: expected 2 comma-separated numbers"),
    (["simulate", "--kp", "1,2,3", "--ki", "15", "--alpha0", "2", "--alpha1", "3"],
     "--kp: expected 1 or 2 comma-separated numbers, received 3: 1,2,3"),
    ([*PID, "--omega-c", "3"], "--omega-c: expected no value with --controller pid"),
    (["simulate", "--controller", "pid-ctc"], "--omega-c: expected a cut-off frequency"),
    (["simulate", "--controller", "pid-ctc", "--omega-c", "3", "--alpha1", "2"],
     "--alpha1: expected no value with --controller pid-ctc"),
    (["simulate", "--controller", "pid-ctc", "--omega-c", "-3"],
     "--omega-c: expected a positive number, received -3"),
    ([*PID, "--noise-std", "-1"], "--noise-std: expected a number >= 0, received -1"),
    ([*PID, "--noise-std", "sigma"], "--noise-std: expected a number >= 0, received sigma"),
    ([*PID, "--seed", "x"], "--seed: expected a whole number >= 0, received x"),
    ([*PID, "--model", "no_such_robot"], "model"),
])
def test_bad_input_exit_2_one_line(capsys, argv, message):
    code, out, err = _run(capsys, argv)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err


def test_expressions_and_numbers_that_start_with_a_minus_sign(capsys):
    """argparse took "-2*cos(t)" for an unknown option ("unrecognized arguments")."""
    code, out, err = _run(capsys, [*PID, "--disturbance", "3*sin(t)", "-2*cos(t)",
                                   "--reference", "-0.1*t", "-sin(t)", "--json"])
    assert code == 0, err
    settings = json.loads(out)["settings"]
    assert settings["disturbance"] == "d1(t) = 3*sin(t), d2(t) = -2*cos(t)"
    code, out, err = _run(capsys, ["simulate", "--kp", "-1,15", "--ki", "15", "--alpha0", "2",
                                   "--alpha1", "32"])
    assert code == 2 and "--kp (joint 1): expected a positive number, received -1.0" in err


def test_real_robot_effects_as_options(capsys):
    from elgain_opt.cli import main

    code = main(["simulate", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2", "--alpha1",
                 "32", "--duration", "0.5", "--noise-std", "sqrt(5e-3)", "--delay-samples", "1",
                 "--saturation", "--torque-limit", "10", "--quantization", "4096",
                 "--velocity", "difference", "--viscous", "0.3", "--coulomb", "0.5,1",
                 "--json"])
    import json

    out = capsys.readouterr()
    assert code == 0, out.err
    data = json.loads(out.out)
    eff = data["settings"]["effects"]
    assert eff["actuator"] == {"delay_samples": 1, "saturation": True, "torque_limit": [10, 10],
                               "quantization": [4096, 4096], "velocity": "difference"}
    assert eff["friction"]["coulomb"] == [0.5, 1.0] and data["bounds_held"] is True


def test_effect_options_name_themselves(capsys):
    from elgain_opt.cli import main

    base = ["simulate", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2", "--alpha1", "32"]
    for extra, message in ((["--delay-samples", "-1"], "--delay-samples: expected a whole"),
                           (["--saturation"], "--saturation: expected a --torque-limit"),
                           (["--viscous", "1,2,3"], "--viscous: expected 1 or 2"),
                           (["--coulomb", "-1"], "--coulomb (value 1): expected a number >= 0"),
                           (["--quantization", "0"],
                            "--quantization (value 1): expected a positive number")):
        assert main(base + extra) == 2
        assert message in capsys.readouterr().err
