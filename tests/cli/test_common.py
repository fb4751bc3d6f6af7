"""The CLI names fields one way: ``--opt``, ``--opt (joint k)``, ``--gains (part)``; its hints
use its own syntax (``--locked-joints a,b``), whatever the stage's Python-style message says."""

from __future__ import annotations

import pytest

from elgain_opt.cli import main
from elgain_opt.cli._common import cli_error
from elgain_opt.errors import Problems, ValidationError

URDF_TREE = """<robot name="tree">
  <link name="base"/>
  <link name="a"><inertial><mass value="1"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="b"><inertial><mass value="1"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="ja" type="continuous"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="jb" type="continuous"><parent link="base"/><child link="b"/><axis xyz="0 0 1"/>
  </joint>
</robot>
"""


@pytest.mark.parametrize(("field", "hint", "options", "source", "expected"), [
    ("kp[1]", None, {"--kp"}, None, "--kp (joint 2): expected x, received y"),
    ("--kp[0]", None, {"--kp"}, None, "--kp (joint 1): expected x, received y"),
    ("--inertia[1]", None, {"--inertia"}, None, "--inertia (value 2): expected x, received y"),
    ("alpha0", None, {"--alpha0"}, None, "--alpha0: expected x, received y"),
    ("noise_std", None, {"--noise-std"}, None, "--noise-std: expected x, received y"),
    ("kp[0], ki[0]", "raise kp[0] or lower ki[0]", {"--kp", "--ki"}, None,
     "--kp (joint 1), --ki (joint 1): expected x, received y (raise --kp (joint 1) or lower "
     "--ki (joint 1))"),
    ("alpha1", None, {"--gains"}, "--gains", "--gains (alpha1): expected x, received y"),
    ("kp[1]", None, {"--gains"}, "--gains", "--gains (kp, joint 2): expected x, received y"),
    ("spec.limits.torque[0]", None, {"--kp"}, None,
     "spec.limits.torque[0]: expected x, received y"),
    ("model", "e.g. locked_joints=['a', 'b']", {"--locked-joints", "--model"}, None,
     "--model: expected x, received y (e.g. --locked-joints a,b)"),
    ("link 'palm'", "locked_joints=['a']", set(), None,
     "link 'palm': expected x, received y (locked_joints=['a'])"),
])
def test_fields_and_hints_in_cli_syntax(field, hint, options, source, expected):
    assert str(cli_error(ValidationError(field, "x", "y", hint=hint), options, source)) == \
        expected


def test_every_problem_of_a_report_is_renamed():
    p = Problems()
    p.add("kp[0]", "a", 1)
    p.add("alpha1", "b", 2)
    with pytest.raises(ValidationError) as info:
        p.raise_if_any()
    text = str(cli_error(info.value, {"--kp", "--alpha1"}))
    assert text == "--kp (joint 1): expected a, received 1; --alpha1: expected b, received 2"


@pytest.mark.parametrize(("argv", "message"), [
    (["certify", "--kp", "15,-1", "--ki", "15,15", "--alpha0", "2", "--alpha1", "32"],
     "--kp (joint 2): expected a positive number, received -1.0"),
    (["certify", "--kp", "15,15", "--ki", "15,nan", "--alpha0", "2", "--alpha1", "32"],
     "--ki (joint 2): expected a finite number, received nan"),
    (["certify", "--kp", "15,15", "--ki", "15,15", "--alpha0", "-2", "--alpha1", "32"],
     "--alpha0: expected a positive number, received -2.0"),
    (["simulate", "--kp", "15,0", "--ki", "15", "--alpha0", "2", "--alpha1", "32"],
     "--kp (joint 2): expected a positive number, received 0.0"),
    (["simulate", "--kp", "15", "--ki", "15", "--alpha0", "2", "--alpha1", "32",
      "--noise-std", "-1"], "--noise-std: expected a number >= 0, received -1"),
    (["simulate", "--kp", "15", "--ki", "15", "--alpha0", "2", "--alpha1", "32",
      "--armature", "1,-1"], "--armature (joint 2): expected a number >= 0, received -1"),
    (["codegen", "paper_2dof", "--out", "{tmp}", "--gains", "15,15,2,-32", "--no-verify"],
     "--gains (alpha1): expected a positive number, received -32.0"),
    (["check-model", "{tree}"], "(lock the joints of all branches but one, e.g. "
                                "--locked-joints jb (or all of them: --locked-joints ja,jb))"),
])
def test_messages_name_fields_the_cli_way(tmp_path, capsys, argv, message):
    (tmp_path / "tree.urdf").write_text(URDF_TREE)
    argv = [a.replace("{tmp}", str(tmp_path / "c")).replace("{tree}", str(tmp_path / "tree.urdf"))
            for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert message in err, err
    assert "kp[" not in err and "locked_joints=" not in err
    assert len(err.strip().splitlines()) == 1


SIMULATE = ["simulate", "--kp", "15", "--ki", "15", "--alpha0", "2", "--alpha1", "32"]


@pytest.mark.parametrize("out", ["/proc/elgain-test/out", "{file}/sub"])
@pytest.mark.parametrize(("argv", "module", "work"), [
    (["design", "--quiet"], "elgain_opt.design.gain_design", "design"),
    (["reproduce-paper"], "elgain_opt.simulate.reproduce", "reproduce_paper"),
    (SIMULATE, "elgain_opt.simulate.horizon", "simulate"),
], ids=["design", "reproduce-paper", "simulate"])
def test_unwritable_out_fails_before_the_work(capsys, tmp_path, monkeypatch, out, argv, module,
                                              work):
    """--out is checked first (exit 2), not after seconds of work that are then lost."""
    def no_work(*args, **kwargs):
        raise AssertionError(f"{work} ran although --out cannot be written")

    monkeypatch.setattr(f"{module}.{work}", no_work)
    (tmp_path / "file").write_text("")
    code = main([*argv, "--out", out.replace("{file}", str(tmp_path / "file"))])
    stdout, err = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert err.startswith("elgain: error: --out: expected a directory that can be created and "
                          "written"), err
    assert len(err.strip().splitlines()) == 1
