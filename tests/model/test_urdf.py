"""URDF import: exact agreement with planar_arm, agreement with Pinocchio, trees, bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import sympy as sp

from elgain_opt import load_model
from elgain_opt.cli import main
from elgain_opt.design.spec import PerformanceSpec
from elgain_opt.errors import ValidationError
from elgain_opt.model.chain import LAZY_MIN_JOINTS
from elgain_opt.model.identities import prove_zero
from elgain_opt.model.properties import skew_property
from elgain_opt.model.robots import planar_arm
from elgain_opt.model.urdf import load_urdf, read_chain

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
ARM7 = EXAMPLES / "arm7.urdf"
PLANAR2 = EXAMPLES / "planar2.urdf"


# ---- URDF text builders -----------------------------------------------------------------------
def link(name: str, mass: float | None = 1.0, com: str = "0 0 0.1", rpy: str = "0 0 0",
         inertia: str = 'ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0" izz="0.01"') -> str:
    if mass is None:
        return f'<link name="{name}"/>'
    return (f'<link name="{name}"><inertial><origin xyz="{com}" rpy="{rpy}"/>'
            f'<mass value="{mass}"/><inertia {inertia}/></inertial></link>')


def joint(name: str, kind: str, parent: str, child: str, xyz: str = "0 0 0.3",
          rpy: str = "0 0 0", axis: str = "0 0 1", extra: str = "",
          limit: str = '<limit lower="-2" upper="2" effort="50" velocity="2"/>') -> str:
    lim = "" if kind == "fixed" else limit
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'{lim}{extra}</joint>')


def robot(*parts: str, name: str = "r") -> str:
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(parts) + "\n</robot>\n"


def write(tmp_path: Path, text: str, name: str = "robot.urdf") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def gripper_arm() -> str:
    """Three revolute joints, a palm fixed to the last link, two prismatic fingers."""
    return robot(
        link("base", 2.0),
        joint("j1", "revolute", "base", "l1", xyz="0 0 0.2"),
        link("l1", 2.0, com="0 0.02 0.1"),
        joint("j2", "revolute", "l1", "l2", axis="0 1 0"),
        link("l2", 1.5, com="0.01 0 0.15", rpy="0.1 0.2 0.3"),
        joint("j3", "revolute", "l2", "l3", rpy="0 0.3 0", axis="0 1 0"),
        link("l3", 1.0),
        joint("palm_joint", "fixed", "l3", "palm", xyz="0 0 0.25", rpy="0 0 0.5"),
        link("palm", 0.5, com="0 0 0.03"),
        joint("finger_left", "prismatic", "palm", "left", xyz="0 0.02 0.05", axis="0 1 0",
              limit='<limit lower="0" upper="0.04" effort="20" velocity="0.1"/>'),
        link("left", 0.1, com="0 0.005 0.02", rpy="0 0 0.4"),
        joint("finger_right", "prismatic", "palm", "right", xyz="0 -0.02 0.05",
              axis="0 -1 0", limit='<limit lower="0" upper="0.04" effort="20" velocity="0.1"/>'),
        link("right", 0.1, com="0 -0.005 0.02"),
        name="gripper_arm",
    )


# ---- Pinocchio comparison ---------------------------------------------------------------------
def pinocchio_q(pmodel, q: np.ndarray) -> np.ndarray:
    """Our joint angles as Pinocchio's configuration (continuous joints are (cos, sin))."""
    out = []
    for j in pmodel.joints[1:]:
        x = q[j.idx_v]
        out += [np.cos(x), np.sin(x)] if j.nq == 2 else [x]
    return np.array(out)


def assert_matches_pinocchio(model, pmodel, *, states: int = 12, tol: float = 1e-9) -> None:
    assert list(pmodel.names[1:]) == [s.name for s in model.q]
    pdata = pmodel.createData()
    nm = model.numeric()
    rng = np.random.default_rng(7)
    qs = model.sample_states(states, seed=3)
    qds = rng.normal(size=qs.shape) * 2
    taus = rng.normal(size=qs.shape) * 10
    Ms, Cs, gs = nm.M(qs), nm.C(qs, qds), nm.g(qs)
    qdd = nm.forward_dynamics(qs, qds, taus)
    for k in range(states):
        qp = pinocchio_q(pmodel, qs[k])
        Mp = pin.crba(pmodel, pdata, qp)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        gp = pin.computeGeneralizedGravity(pmodel, pdata, qp)
        Cqd_p = pin.nonLinearEffects(pmodel, pdata, qp, qds[k]) - gp
        np.testing.assert_allclose(Ms[k], Mp, rtol=tol, atol=tol)
        np.testing.assert_allclose(Cs[k] @ qds[k], Cqd_p, rtol=tol, atol=tol)
        np.testing.assert_allclose(gs[k], gp, rtol=tol, atol=tol)
        np.testing.assert_allclose(qdd[k], pin.aba(pmodel, pdata, qp, qds[k], taus[k]),
                                   rtol=1e-8, atol=1e-8)


def test_arm7_matches_pinocchio():
    model = load_model(ARM7)
    assert model.n == 7 and model.n >= LAZY_MIN_JOINTS and not model.has_symbolic_terms
    pmodel = pin.buildModelFromUrdf(str(ARM7))  # gravity (0, 0, -9.81): ours
    assert np.allclose(pmodel.gravity.linear, [0, 0, -9.81])
    assert_matches_pinocchio(model, pmodel, states=24)
    assert not model.has_symbolic_terms  # nothing waited on SymPy


def test_arm7_metadata():
    model = load_model(ARM7)
    pmodel = pin.buildModelFromUrdf(str(ARM7))
    assert model.torque_limits == tuple(pmodel.effortLimit)
    r = model.ranges_float
    np.testing.assert_allclose(r[:6, 0], pmodel.lowerPositionLimit[:6])
    np.testing.assert_allclose(r[:6, 1], pmodel.upperPositionLimit[:6])
    assert model.ranges[6] == (-sp.pi, sp.pi)  # a7 is continuous
    chain = read_chain(ARM7)
    assert chain.bodies[-1].links == ("link7", "flange")  # flange folded, tool0 a pure frame
    assert float(chain.bodies[-1].mass) == pytest.approx(0.7)


def test_gripper_locked_fingers_match_pinocchio_reduced_model(tmp_path):
    path = write(tmp_path, gripper_arm())
    full = pin.buildModelFromUrdf(str(path))
    for locked in (["finger_left", "finger_right"], ["finger_right"]):
        model = load_urdf(path, locked_joints=locked)
        assert model.n == 5 - len(locked)
        ids = [full.getJointId(name) for name in locked]
        reduced = pin.buildReducedModel(full, ids, pin.neutral(full))
        assert_matches_pinocchio(model, reduced)
    small = load_urdf(path, locked_joints=["finger_left", "finger_right"])
    assert small.has_symbolic_terms and small.n < LAZY_MIN_JOINTS  # exact SymPy model
    assert skew_property(small)[0]  # Mdot = C + C^T proved symbolically


def test_tree_without_locking_names_branching_link_and_joints(tmp_path):
    path = write(tmp_path, gripper_arm())
    with pytest.raises(ValidationError) as info:
        load_model(path)
    msg = str(info.value)
    assert msg.startswith("link 'palm': expected a serial chain")
    assert "[finger_left]; [finger_right]" in msg
    assert "locked_joints=['finger_right']" in msg


# ---- planar2 equals planar_arm ----------------------------------------------------------------
def test_planar2_equals_planar_arm_exactly():
    urdf = load_model(PLANAR2)
    ref = planar_arm([3.0, 1.5], [1.0, 0.8])
    rename = dict(zip(ref.q, urdf.q, strict=True)) | dict(zip(ref.qd, urdf.qd, strict=True))
    for mine, theirs in ((urdf.M, ref.M), (urdf.C, ref.C), (urdf.g, ref.g)):
        diff = mine - theirs.xreplace(rename)
        assert all(prove_zero(e) for e in diff)  # exact: rational coefficients, trig identities
    assert prove_zero(urdf.potential - ref.potential.xreplace(rename))
    assert urdf.M == ref.M.xreplace(rename)  # even term by term for M
    assert urdf.ranges == ((-sp.pi, sp.pi), (sp.Rational(-13, 5), sp.Rational(13, 5)))
    assert urdf.torque_limits == (120.0, 60.0)


# ---- commands and specs -----------------------------------------------------------------------
def run_cli(capsys, *argv: str) -> tuple[int, dict]:
    code = main(list(argv))
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_check_model_cli_on_arm7(capsys):
    code, data = run_cli(capsys, "check-model", str(ARM7), "--json")
    assert code == 0
    assert data["n"] == 7 and data["symmetric"] and data["skew_symmetric"]
    assert data["verification"].startswith("numeric")
    assert not data["bounds"]["inertia_lower"]["certified"]
    assert 0 < data["inertia_bounds"][0] < data["inertia_bounds"][1]
    assert data["lyapunov_identity"] is None
    assert "not built" in data["lyapunov_skipped"]


def test_codegen_cli_on_arm7(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    code, data = run_cli(capsys, "codegen", str(ARM7), "--out", str(tmp_path / "cg"), "--json",
                         "--states", "4")
    assert code == 0
    assert data["compiled"] and data["example_ran"] and data["verified"]
    assert data["max_error"] < 1e-12
    assert "Jacobian formula" in data["verified_against"]
    assert (tmp_path / "cg" / "elgain_arm7.h").exists()


def test_certify_cli_runs_on_arm7(capsys):
    gains = ",".join(["15"] * 7)
    code, data = run_cli(capsys, "certify", "--kp", gains, "--ki", gains, "--alpha0", "2",
                         "--alpha1", "32", "--model", str(ARM7), "--json")
    assert data["n"] == 7
    assert data["exact_verified"]
    # sampled inertia bounds are not a proof, so the certificate must not claim to hold
    assert code == 3 and not data["holds"]


def test_spec_naming_urdf_takes_effort_limits(tmp_path):
    spec = PerformanceSpec.from_dict(
        {"spec": {"model": str(ARM7), "locked_joints": []}}, base_dir=tmp_path)
    model = load_model(spec.model, locked_joints=spec.locked_joints)
    filled = spec.for_joints(model.n, default_torque=model.torque_limits)
    assert filled.torque_limit == (176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0)


def test_load_model_passes_locked_joints(tmp_path):
    path = write(tmp_path, gripper_arm())
    model = load_model(str(path), locked_joints=["finger_left", "finger_right"])
    assert [s.name for s in model.q] == ["j1", "j2", "j3"]


# ---- bad URDFs --------------------------------------------------------------------------------
BASE = link("base", 1.0)
J1 = joint("j1", "revolute", "base", "l1")

BAD_URDFS = [
    ("missing inertial", robot(BASE, J1, link("l1", None)),
     r"^link 'l1'\.inertial: expected an <inertial> with <mass> and <inertia> \(it moves with "
     r"joint 'j1'\), received none"),
    ("zero-mass link with children",
     robot(BASE, J1, link("l1", 0.0), joint("j2", "revolute", "l1", "l2"), link("l2")),
     r"^link 'l1'\.mass: expected a positive mass for a link with children"),
    ("zero-mass moving leaf", robot(BASE, J1, link("l1", 0.0)),
     r"^link 'l1'\.mass: expected a positive mass \(joint 'j1' moves it"),
    ("non-PD inertia",
     robot(BASE, J1, link("l1", inertia='ixx="0.1" ixy="0.2" ixz="0" iyy="0.1" iyz="0" '
                                         'izz="0.1"')),
     r"^link 'l1'\.inertia: expected a positive definite inertia tensor, received principal "
     r"moments -0\.1, 0\.1, 0\.3"),
    ("unknown joint type", robot(BASE, joint("j1", "ball", "base", "l1"), link("l1")),
     r"^joint 'j1'\.type: expected one of revolute, continuous, prismatic, fixed, received ball"),
    ("not XML", "this is { not xml",
     r"^urdf: expected an XML file, received robot\.urdf: Start tag expected"),
    ("XML but not a robot", '<?xml version="1.0"?><sdf version="1.6"/>',
     r"^urdf: expected a <robot> root element, received <sdf>"),
    ("floating base", robot(link("world", None), joint("float", "floating", "world", "base"),
                            BASE, J1, link("l1")),
     r"^joint 'float'\.type: expected a fixed-base chain .* received a floating joint"),
    ("planar joint", robot(BASE, joint("j1", "planar", "base", "l1"), link("l1")),
     r"^joint 'j1'\.type: .*received a planar joint \(a floating base\)"),
    ("mimic joint",
     robot(BASE, J1, link("l1"),
           joint("j2", "revolute", "l1", "l2", extra='<mimic joint="j1" multiplier="1"/>'),
           link("l2")),
     r"^joint 'j2': expected no <mimic> .* received mimics joint 'j1' \(lock it, e\.g\. "
     r"locked_joints=\['j2'\]"),
    ("closed chain", robot(BASE, J1, link("l1"), joint("j2", "revolute", "l1", "l2"),
                           link("l2"), joint("loop", "revolute", "base", "l2")),
     r"^link 'l2': expected exactly one parent joint \(closed kinematic chains are not "
     r"supported\), received the child of joints 'j2' and 'loop'"),
    ("no root", robot(link("a"), link("b"), joint("ab", "revolute", "a", "b"),
                      joint("ba", "revolute", "b", "a")),
     r"^urdf: expected one root link \(a tree\), received no root"),
    ("two roots", robot(BASE, J1, link("l1"), link("stray")),
     r"^urdf: expected one root link \(a connected tree\), received 2 links without a parent: "
     r"base, stray"),
    ("revolute without limits",
     robot(BASE, joint("j1", "revolute", "base", "l1", limit=""), link("l1")),
     r"^joint 'j1'\.limit: expected lower and upper limits"),
    ("zero axis", robot(BASE, joint("j1", "revolute", "base", "l1", axis="0 0 0"), link("l1")),
     r"^joint 'j1'\.axis: expected a non-zero 3-vector"),
    ("unknown link", robot(BASE, joint("j1", "revolute", "base", "nowhere")),
     r"^joint 'j1'\.child: expected a link defined in the file, received nowhere"),
    ("nothing moves", robot(BASE, joint("j1", "fixed", "base", "l1"), link("l1")),
     r"^urdf: expected at least one movable"),
    ("joint without parent", robot(BASE, '<joint name="j1" type="revolute"><child link="l1"/>'
                                         '</joint>', link("l1")),
     r"^urdf: expected a valid URDF, received robot\.urdf: AttributeError"),
]


@pytest.mark.parametrize(("text", "match"), [pytest.param(t, m, id=i) for i, t, m in BAD_URDFS])
def test_bad_urdfs(tmp_path, text, match):
    path = write(tmp_path, text)
    with pytest.raises(ValidationError, match=match):
        load_model(path)


def test_bad_locked_joint_and_missing_file(tmp_path):
    path = write(tmp_path, gripper_arm())
    with pytest.raises(ValidationError, match=r"^locked_joints: expected names of movable "
                                              r"joints of the URDF \(j1, j2, j3, finger_left, "
                                              r"finger_right\), received thumb"):
        load_model(path, locked_joints=["thumb"])
    with pytest.raises(ValidationError, match=r"^model: expected an existing \.urdf file"):
        load_model(tmp_path / "missing.urdf")


def test_locking_a_mimic_joint_is_allowed(tmp_path):
    text = robot(BASE, J1, link("l1"),
                 joint("j2", "revolute", "l1", "l2", extra='<mimic joint="j1"/>'), link("l2"))
    model = load_model(write(tmp_path, text), locked_joints=["j2"])
    assert [s.name for s in model.q] == ["j1"]


def test_massless_frames_and_fixed_links_fold(tmp_path):
    """A fixed link's mass joins its body; a massless leaf frame is accepted."""
    text = robot(BASE, J1, link("l1", 1.0, com="0 0 0"),
                 joint("tip", "fixed", "l1", "tip_link", xyz="0.5 0 0"), link("tip_link", 1.0,
                                                                              com="0 0 0"),
                 joint("tcp", "fixed", "tip_link", "tcp_frame"), link("tcp_frame", None))
    chain = read_chain(write(tmp_path, text))
    body = chain.bodies[0]
    assert body.mass == 2 and list(body.com) == [sp.Rational(1, 4), 0, 0]
    assert body.links == ("l1", "tip_link")


def test_cli_locked_joints_and_tree_error(capsys, tmp_path):
    path = write(tmp_path, gripper_arm())
    code, data = run_cli(capsys, "check-model", str(path), "--locked-joints",
                         "finger_right", "--json")
    assert code == 0 and data["n"] == 4
    code = main(["check-model", str(path), "--json"])
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ""
    assert captured.err.startswith("elgain: error: link 'palm': expected a serial chain")
    assert "Traceback" not in captured.err


def test_without_the_urdf_extra_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "yourdfpy", None)  # import fails
    with pytest.raises(ValidationError, match=r"^model: expected a model this installation can "
                                              r"read .*pip install 'elgain_opt\[urdf\]'"):
        load_model(ARM7)
