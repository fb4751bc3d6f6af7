import json
import subprocess
import sys

import numpy as np
import pytest

from elgain_opt.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_paper_json_contract(capsys):
    code, out, err = run(capsys, "check-model", "paper_2dof", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["n"] == 2 and d["skew_symmetric"] is True and d["lyapunov_identity"] is True
    lo, hi = d["inertia_bounds"]
    q2 = np.linspace(-np.pi, np.pi, 100001)
    c = np.cos(q2)
    tr, det = 7.96 + 2.4 * c + 5.96, (7.96 + 2.4 * c) * 5.96 - (0.96 + 1.2 * c) ** 2
    disc = np.sqrt(tr**2 / 4 - det)
    assert lo <= (tr / 2 - disc).min() and hi >= (tr / 2 + disc).max()
    assert d["bounds"]["inertia_lower"]["certified"] is True


def test_text_output_for_people(capsys):
    code, out, _ = run(capsys, "check-model", "paper_2dof", "--no-lyapunov")
    assert code == 0
    assert "Mdot = C + C^T" in out and "certified" in out


@pytest.mark.parametrize("argv, match", [
    (["check-model", "nope"], "model: expected a built-in name"),
    (["check-model", "paper_2dof", "--samples", "0"], "--samples: expected a whole number >= 1"),
    (["check-model"], "the following arguments are required: NAME_OR_FILE"),
])
def test_bad_input_exit_2_one_line(capsys, argv, match):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_bad_model_file_exit_2(capsys, tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[model\n")
    code, _, err = run(capsys, "check-model", str(p))
    assert code == 2 and "expected valid TOML" in err


def test_one_joint_model_file(capsys, tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[model]\ncoordinates = ["q1"]\nkinetic = "q1_dot**2"\npotential = "0"\n')
    code, out, _ = run(capsys, "check-model", str(p), "--json")
    d = json.loads(out)
    assert code == 0 and d["n"] == 1 and d["inertia_bounds"] == [pytest.approx(2.0)] * 2
    assert d["coriolis_bound"] == 0.0 and d["gravity_bound"] == 0.0


def test_console_script_runs():
    res = subprocess.run([sys.executable, "-m", "elgain_opt", "check-model", "nope"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr
