from pathlib import Path

import pytest
import sympy as sp

from elgain_opt import ValidationError, load_model
from elgain_opt.model.modelfile import parse_expression

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

RP = '''
[model]
name = "rp_arm"
coordinates = ["q1", "q2"]
kinetic = "0.5*(m1*L1**2/3 + m2*q2**2)*q1_dot**2 + 0.5*m2*q2_dot**2"
potential = "(m1*L1/2 + m2*q2)*g*sin(q1)"
[model.parameters]
m1 = 2.5
L1 = 1.0
m2 = 1.2
g = 9.81
[model.ranges]
q2 = [0.2, 1.5]
'''


def write(tmp_path, text, name="m.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_design_md_example_loads_with_parameters_and_ranges(tmp_path):
    model = load_model(write(tmp_path, RP))
    q2 = model.q[1]
    assert model.name == "rp_arm" and model.n == 2
    assert model.M == sp.Matrix([[sp.Rational(6, 5) * q2**2 + sp.Rational(5, 6), 0],
                                 [0, sp.Rational(6, 5)]])
    assert model.ranges[1] == (sp.Rational(1, 5), sp.Rational(3, 2))
    assert model.ranges[0] == (-sp.pi, sp.pi)
    assert model.parameters["m2"] == 1.2
    assert model.parametric is not None and len(model.parametric.symbols) == 4


def test_shipped_examples_load():
    for path in sorted(EXAMPLES.glob("*.toml")):
        text = path.read_text()
        if "[model]" in text:
            assert load_model(path).n >= 1


def test_lagrangian_and_range_expressions(tmp_path):
    text = '''
[model]
coordinates = ["th"]
lagrangian = """
  0.5*m*l**2*th_dot**2
  + m*g*l*cos(th)
"""
[model.parameters]
m = 1
l = 2
g = 10
[model.ranges]
th = ["-pi/2", "pi/2"]
'''
    model = load_model(write(tmp_path, text, "pend.toml"))
    assert model.M == sp.Matrix([[4]])
    assert model.g == sp.Matrix([20 * sp.sin(model.q[0])])
    assert model.ranges == ((-sp.pi / 2, sp.pi / 2),)
    assert model.name == "pend"


def test_sympy_constant_names_are_symbols_not_constants():
    e = parse_expression("I*E + S", "x")
    assert {s.name for s in e.free_symbols} == {"I", "E", "S"}


@pytest.mark.parametrize("text, match", [
    (RP.replace("m2 = 1.2\n", ""),
     r"model.kinetic: expected only coordinates, <coordinate>_dot velocities and declared "
     r"parameters, received unknown symbol\(s\) m2 \(declare them in \[model.parameters\]\)"),
    (RP.replace('["q1", "q2"]', '["q1", "q1"]'),
     r"model.coordinates\[1\]: expected each coordinate listed once, received q1"),
    (RP.replace("q2_dot**2", "q2dot**2"),
     r"model.kinetic: .*unknown symbol\(s\) q2dot"),
    (RP.replace("q2_dot**2", "q3_dot**2"),
     r"model.kinetic: .*q3_dot \(velocities are named <coordinate>_dot; q3_dot is not the "
     r"velocity of a listed coordinate\)"),
    (RP.replace("q2_dot**2", "q2_dot**3"),
     r"kinetic: expected an energy quadratic in the velocities"),
    (RP.replace("+ 0.5*m2*q2_dot**2", ""),
     r"M: expected a positive definite inertia matrix over the joint ranges, received "
     r"lambda_min\(M\) = 0 at q1=.*, q2="),
    (RP.replace("m1*L1**2/3 + m2*q2**2", "m1*L1**2/3 - m2*q2**2"),
     r"M: expected a positive definite .* at q1=.*, q2=1.5"),
    (RP.replace("m1 = 2.5", "m1 = \"heavy\""),
     r"model.parameters.m1: expected a number, received heavy"),
    (RP.replace("[model.ranges]", "[model.ranges\n"), r"model file: expected valid TOML"),
    (RP.replace("q2 = [0.2, 1.5]", "q2 = [1.5, 0.2]"),
     r"ranges.q2: expected finite numbers with low < high"),
    (RP.replace("q2 = [0.2, 1.5]", "q9 = [0.2, 1.5]"),
     r"model.ranges.q9: expected a coordinate among \['q1', 'q2'\]"),
    (RP.replace("kinetic =", "kinetik ="),
     r"model.kinetik: expected one of .* received kinetik \(unknown key\)"),
    (RP.replace('kinetic = "0.5*(', 'kinetic = "0.5*(('),
     r"model.kinetic: expected a valid expression"),
    ("[other]\nx = 1\n", r"model: expected a \[model\] table"),
])
def test_bad_model_files(tmp_path, text, match):
    with pytest.raises(ValidationError, match=match):
        load_model(write(tmp_path, text))


def test_load_model_errors(tmp_path):
    with pytest.raises(ValidationError, match=r"model: expected a built-in name"):
        load_model("no_such_robot")
    with pytest.raises(ValidationError, match=r"model: expected an existing model file"):
        load_model(tmp_path / "missing.toml")
    with pytest.raises(ValidationError, match=r"locked_joints: expected only with a URDF"):
        load_model(write(tmp_path, RP), locked_joints=["j1"])


def test_builtin_names():
    assert load_model("paper_2dof").name == "paper_2dof"
    assert load_model("paper_2dof_nominal").name == "paper_2dof_nominal"
