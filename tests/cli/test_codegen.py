"""``elgain codegen --gains``: every gains form, validated as certify validates them (exit 2)."""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess

import numpy as np
import pytest

from elgain_opt.cli import main

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler")


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """``elgain design --out d``: the files the README hands to codegen."""
    out = tmp_path_factory.mktemp("design")
    assert main(["design", "--quiet", "--out", str(out)]) == 0
    return out


def _pid_step(out, prefix="paper_2dof"):
    """The generated C controller step, compiled on its own and loaded."""
    lib = out / f"lib{prefix}_test.so"
    subprocess.run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib),
                    f"{prefix}.c", "-lm"], cwd=out, check=True)
    step = getattr(ctypes.CDLL(str(lib)), f"{prefix}_pid_step")
    vec = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    step.argtypes = [vec] * 7
    step.restype = ctypes.c_int
    return step


@needs_cc
def test_design_gains_file_hands_over_to_codegen(designed, tmp_path, capsys):
    """The README's hand-off: design --out d && codegen --gains d/gains.json exits 0, and the
    compiled controller computes tau = alpha (K_I eps + K_P e + edot) with design.json's gains."""
    c = tmp_path / "c"
    code, out, err = _run(capsys, "codegen", "paper_2dof", "--gains",
                          str(designed / "gains.json"), "--dt", "0.001", "--out", str(c),
                          "--states", "2", "--json")
    assert code == 0, err
    assert json.loads(out)["verified"] is True
    d = json.loads((designed / "design.json").read_text())
    kp, ki, alpha = np.array(d["kp"]), np.array(d["ki"]), d["alpha0"] + d["alpha1"]
    step = _pid_step(c)
    rng = np.random.default_rng(5)
    q, qd, q_d, qd_d, eps = (rng.normal(size=2) for _ in range(5))
    tau, eps_next = np.empty(2), np.empty(2)
    assert step(q, qd, q_d, qd_d, eps, tau, eps_next) == 0
    expected = alpha * (ki * eps + kp * (q_d - q) + (qd_d - qd))
    np.testing.assert_allclose(tau, expected, rtol=1e-13)
    np.testing.assert_allclose(eps_next, eps + 1e-3 * (q_d - q), rtol=1e-13)


@pytest.mark.parametrize("name", ["gains.yaml", "design.json"])
def test_the_other_design_files(designed, tmp_path, capsys, name):
    code, out, err = _run(capsys, "codegen", "paper_2dof", "--gains", str(designed / name),
                          "--out", str(tmp_path), "--no-verify", "--json")
    assert code == 0, err
    d = json.loads((designed / "design.json").read_text())
    assert json.loads(out)["gains"] == {k: d[k] for k in ("kp", "ki", "alpha0", "alpha1",
                                                           "alpha")}


def test_per_joint_gains_and_a_certificate(tmp_path, capsys):
    code, out, err = _run(capsys, "codegen", "paper_2dof", "--gains", "15,20,15,10,2,32",
                          "--out", str(tmp_path / "c"), "--no-verify", "--json")
    assert code == 0, err
    assert json.loads(out)["gains"] == {"kp": [15.0, 20.0], "ki": [15.0, 10.0], "alpha0": 2.0,
                                        "alpha1": 32.0, "alpha": 34.0}
    assert "kp = [15.0, 20.0]" in (tmp_path / "c" / "paper_2dof.h").read_text().replace(
        "np.float64(", "").replace(")", "")
    # without --model the closed loop is not certified (exit 3); the gains hand over anyway
    assert main(["certify", "--kp", "15,20", "--ki", "15,10", "--alpha0", "2", "--alpha1", "32",
                 "--no-sdp", "--json"]) == 3
    (tmp_path / "cert.json").write_text(capsys.readouterr().out)
    code, out, err = _run(capsys, "codegen", "paper_2dof", "--gains", str(tmp_path / "cert.json"),
                          "--out", str(tmp_path / "c"), "--no-verify", "--json")
    assert code == 0, err
    assert json.loads(out)["gains"]["kp"] == [15.0, 20.0]


@pytest.mark.parametrize(("gains", "message"), [
    ("15,15,2,-32", "--gains (alpha1): expected a positive number, received -32.0"),
    ("15,-1,15,15,2,32", "--gains (kp, joint 2): expected a positive number, received -1.0"),
    ("1,15,2,32", "--gains (kp, joint 1), --gains (ki, joint 1): expected K_P^2 > 2 K_I at "
                  "joint 1"),
    ("15,15,15,15,15,15,2,32", "--gains: expected 4 or 6 comma-separated numbers"),
    ('{"kp": 15}', "--gains: expected"),
])
def test_codegen_refuses_what_certify_refuses(tmp_path, capsys, gains, message):
    code, out, err = _run(capsys, "codegen", "paper_2dof", "--gains", gains, "--out",
                          str(tmp_path), "--no-verify")
    assert code == 2 and out == ""
    assert err.startswith("elgain: error: " + message), err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "paper_2dof.c").exists()  # nothing written for refused gains
