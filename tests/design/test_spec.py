import math
from dataclasses import replace
from pathlib import Path

import pytest

from elgain_opt import ValidationError
from elgain_opt.design.spec import PerformanceSpec, default_spec_path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "paper_2dof.toml"

BASE = """
[spec]
model = "paper_2dof"
duration = 8.0
period = 0.001
objective = "paper"
[spec.limits]
torque = 40.0
torque_rate = 14.0
"""


def load(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return PerformanceSpec.from_toml(p)


def test_shipped_example_is_the_paper_setting():
    spec = PerformanceSpec.from_toml(EXAMPLE)
    packaged = PerformanceSpec.from_toml(default_spec_path())
    assert replace(spec, source="") == replace(packaged, source="")  # examples/ links to it
    assert spec.model == "paper_2dof" and spec.reference == "paper"
    assert spec.duration == 8.0 and spec.period == 0.001 and spec.alpha0 == 2.0
    assert spec.objective == "paper"
    assert math.isclose(spec.velocity_noise_std, math.sqrt(5e-3))
    per = spec.for_joints(2)
    assert per.torque_limit == (40.0, 40.0) and per.torque_rate_limit == (14.0, 14.0)
    assert 'objective = "paper"' in EXAMPLE.read_text()


def test_objective_line_selects_objective(tmp_path):
    spec = load(tmp_path, BASE.replace('objective = "paper"', 'objective = "tracking"'))
    assert spec.objective == "tracking"


def test_relative_model_path_resolves_against_spec_file(tmp_path):
    (tmp_path / "arm.toml").write_text("x")
    spec = load(tmp_path, BASE.replace('"paper_2dof"', '"arm.toml"'))
    assert Path(spec.model) == (tmp_path / "arm.toml").resolve()


def test_default_torque_from_model_fills_unset_limit(tmp_path):
    spec = load(tmp_path, BASE.replace("torque = 40.0\n", ""))
    assert spec.for_joints(2, default_torque=(30.0, 20.0)).torque_limit == (30.0, 20.0)


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace('model = "paper_2dof"\n', ""),
     r"spec.model: expected a built-in model name or a model/URDF file path, received missing"),
    (lambda t: t.replace("torque = 40.0", "torque = -40.0"),
     r"spec.limits.torque: expected a positive limit, received -40.0"),
    (lambda t: t.replace("torque_rate = 14.0", "torque_rate = [14.0, 0]"),
     r"spec.limits.torque_rate\[1\]: expected a positive limit"),
    (lambda t: t + "colour = 'red'\n",
     r"spec.limits.colour: expected one of \['torque', 'torque_rate'\], received colour "
     r"\(unknown key\)"),
    (lambda t: t.replace("[spec.limits]", "speed = 3\n[spec.limits]"),
     r"spec.speed: expected one of .*\(unknown key\)"),
    (lambda t: t.replace('objective = "paper"', 'objective = "fastest"'),
     r"spec.objective: expected one of \['paper', 'bound', 'tracking'\], received fastest"),
    (lambda t: t.replace("duration = 8.0", "duration = 8.0005"),
     r"spec.duration: expected a multiple of spec.period \(0.001 s\)"),
    (lambda t: t.replace("period = 0.001", "period = 0"),
     r"spec.period: expected a positive number, received 0"),
    (lambda t: t + "[spec.noise]\nvelocity_std = 'lots'\n",
     r"spec.noise.velocity_std: expected a number, received lots \(unknown name 'lots'"),
    (lambda t: t + "[spec.gains]\nkp = [10, 1]\n", r"spec.gains.kp: expected 0 < low < high"),
    (lambda t: t + "[spec.targets]\nx_inf = -1\n", r"spec.targets.x_inf: expected a positive"),
    (lambda t: t.replace("[spec]", "[spec\n"), r"spec file: expected valid TOML"),
])
def test_malformed_specs_name_the_field(tmp_path, edit, match):
    with pytest.raises(ValidationError, match=match):
        load(tmp_path, edit(BASE))


def test_wrong_number_of_joints(tmp_path):
    spec = load(tmp_path, BASE.replace("torque = 40.0", "torque = [40.0, 40.0, 40.0]"))
    with pytest.raises(ValidationError, match=r"spec.limits.torque: expected one number or 2 "
                       r"numbers \(the model has 2 joints\), received 3 numbers"):
        spec.for_joints(2)


def test_all_problems_reported_together(tmp_path):
    text = BASE.replace("torque = 40.0", "torque = -1").replace("period = 0.001", "period = -1")
    with pytest.raises(ValidationError) as info:
        load(tmp_path, text)
    assert "spec.limits.torque" in str(info.value) and "spec.period" in str(info.value)
