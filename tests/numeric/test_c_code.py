"""C code generation (elgain_opt.numeric.c_code) and the ``elgain codegen`` command."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import pytest

from elgain_opt.cli import main
from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof, planar_arm
from elgain_opt.numeric.c_code import (
    CFLAGS,
    _silence_unused_parameters,
    c_prefix,
    codegen,
    generate_c,
)
from elgain_opt.numeric.cache import find_compiler

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="needs a C compiler")


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path_factory.mktemp("elgain_cache")))


@pytest.fixture(scope="module")
def paper_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("cg_paper")
    mp = pytest.MonkeyPatch()
    mp.setenv("ELGAIN_CACHE_DIR", str(tmp_path_factory.mktemp("cache_paper")))
    try:
        return codegen(paper_2dof(), out)
    finally:
        mp.undo()


@needs_cc
def test_paper_codegen_compiles_runs_and_matches(paper_result):
    r = paper_result
    assert r.compiled and r.example_ran, r.notes
    assert r.example_output.splitlines()[-1] == "ok"
    assert r.verified and r.max_error <= 1e-12
    assert set(r.errors) == {"M", "C", "g", "forward_dynamics", "inverse_dynamics",
                             "closed_loop", "pid_step"}
    assert r.verified_against.startswith("compiled C")


def test_sources_are_allocation_free_and_documented(paper_result):
    out = paper_result.out_dir
    for name in paper_result.files:
        if name.endswith((".c", ".h")):
            text = (out / name).read_text()
            assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), name
    header = (out / "paper_2dof.h").read_text()
    for f in paper_result.functions:
        assert f.signature() + ";" in header
    assert "int paper_2dof_forward_dynamics(const double q[2], const double qd[2], " \
           "const double tau[2], const double d[2], double qdd[2]);" in header
    assert "eps_next = eps + dt e" in header
    assert paper_result.build_command in header
    assert "-std=c99 -Wall -Wextra -Werror -O2" in paper_result.build_command


@needs_cc
def test_makefile_builds_the_example(paper_result, tmp_path):
    out = paper_result.out_dir
    proc = subprocess.run(["make", "-s", "-B", "example_main"], cwd=out, capture_output=True,
                          text=True)
    if proc.returncode == 127 or "not found" in proc.stderr:
        pytest.skip("make not available")
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(out / "example_main")], capture_output=True, text=True)
    assert run.returncode == 0 and "forward dynamics qdd =" in run.stdout


@needs_cc
def test_baked_gains_and_period(tmp_path):
    r = codegen(paper_2dof(), tmp_path, gains=(15, 15, 2, 32), dt=0.001)
    pid = next(f for f in r.functions if f.name == "pid_step")
    assert [a for a, _ in pid.inputs] == ["q", "qd", "q_d", "qd_d", "eps"]
    assert r.compiled and r.example_ran and r.verified
    assert r.gains == PIDGains([15, 15], [15, 15], 2, 32) and r.dt == 0.001
    # the example's first step: q = (0.1, 0.2), qd = (-0.2, -0.4), q_d = 0.5, eps = 0
    first = r.example_output.splitlines()[2].split("=")[1].split()
    e = [0.4, 0.3]
    edot = [0.2, 0.4]
    assert [float(v) for v in first] == pytest.approx(
        [34 * (15 * e[i] + edot[i]) for i in range(2)], rel=1e-12)


@needs_cc
def test_parametric_planar_arm(tmp_path):
    model = planar_arm([1.0, 0.7, 0.4], [0.5, 0.4, 0.3], rotor_inertias=[0.1, 0.1, 0.1])
    r = codegen(model, tmp_path, parametric=True, states=4)
    assert r.compiled and r.example_ran and r.verified, (r.errors, r.notes)
    fd = next(f for f in r.functions if f.name == "forward_dynamics")
    assert fd.inputs[-1] == ("p", len(model.parametric.symbols))
    assert "#define PLANAR_3LINK_NP" in (tmp_path / "planar_3link.h").read_text()


@needs_cc
def test_strict_pedantic_compile(paper_result, tmp_path):
    out = paper_result.out_dir
    cmd = [find_compiler(), *CFLAGS, "-pedantic", "-c", "paper_2dof.c", "paper_2dof_casadi.c",
           "example_main.c"]
    proc = subprocess.run(cmd, cwd=out, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


_BOTH_CONVENTIONS = r"""
#include <math.h>
#include <stdio.h>
#include "paper_2dof.h"
#include "paper_2dof_casadi.h"
int main(void) {
  const double q[2] = {0.3, -1.1}, qd[2] = {0.7, -0.2}, tau[2] = {1.5, -2.0}, d[2] = {0, 0};
  double a[2], b[2];
  const double *arg[4] = {q, qd, tau, d};
  double *res[1] = {b};
  int iw[paper_2dof_casadi_forward_dynamics_SZ_IW + 1];
  double w[paper_2dof_casadi_forward_dynamics_SZ_W + 1];
  if (paper_2dof_forward_dynamics(q, qd, tau, d, a) != 0) return 2;
  if (paper_2dof_casadi_forward_dynamics(arg, res, iw, w, 0) != 0) return 3;
  printf("%.17g %.17g %.17g %.17g\n", a[0], a[1], b[0], b[1]);
  return a[0] == b[0] && a[1] == b[1] ? 0 : 1;
}
"""


@needs_cc
def test_documented_api_links_next_to_casadis_own_convention(paper_result, tmp_path):
    # PREFIX.c includes PREFIX_casadi.c with its symbols made static, so a program may link
    # both (one for the documented API, one for CasADi's calling convention)
    out = paper_result.out_dir
    (out / "both.c").write_text(_BOTH_CONVENTIONS)
    cmd = [find_compiler(), *CFLAGS, "-pedantic", "-o", str(tmp_path / "both"), "both.c",
           "paper_2dof.c", "paper_2dof_casadi.c", "-lm"]
    proc = subprocess.run(cmd, cwd=out, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(tmp_path / "both")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout  # the two conventions give identical doubles
    assert "-lm" in paper_result.build_command
    assert "paper_2dof_casadi.c" not in paper_result.build_command  # one file to compile


@needs_cc
def test_forward_dynamics_computes_each_angles_sin_and_cos_in_one_call(paper_result, tmp_path):
    # the point of handing CasADi's code a local copy of q (codegen._wrappers): gcc then sees
    # one value per angle and fuses sin and cos into sincos; before, it made three libm calls
    cc, objdump = find_compiler(), shutil.which("objdump")
    ident = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    if objdump is None or "gcc" not in ident.lower():
        pytest.skip("needs gcc and objdump")
    obj = tmp_path / "paper_2dof.o"
    subprocess.run([cc, *CFLAGS, "-c", "paper_2dof.c", "-o", str(obj)], cwd=paper_result.out_dir,
                   check=True)
    dump = subprocess.run([objdump, "-dr", "--no-show-raw-insn", str(obj)], capture_output=True,
                          text=True, check=True).stdout
    # in an object file each call to libm carries a relocation naming its target
    body = dump.split("<paper_2dof_forward_dynamics>:\n", 1)[1].split("\n\n", 1)[0]
    libm = re.findall(r"R_\w+\s+(sin|cos|sincos)\b", body)
    assert sorted(libm) == ["sincos", "sincos"], libm


def test_silence_unused_parameters():
    src = ("static int f(const double** arg, double** res, int* iw, double* w, int mem) {\n"
           "  res[0][0] = arg[0][0];\n  return 0;\n}\n"
           "int g(void) {\n  return 1;\n}\n")
    out = _silence_unused_parameters(src)
    assert "(void)iw;" in out and "(void)w;" in out and "(void)mem;" in out
    assert "(void)arg;" not in out and "(void)res;" not in out
    assert "int g(void) {\n  return 1;\n}" in out


def test_prefix_is_a_c_identifier():
    assert c_prefix("planar-7 link") == "planar_7_link"
    assert c_prefix("7dof") == "m_7dof"


def test_unwritable_out_is_a_validation_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ValidationError, match=r"^out: expected a directory that can be created"):
        generate_c(paper_2dof(), blocker / "sub")


# ---- CLI ----------------------------------------------------------------------------------
@needs_cc
def test_cli_json(tmp_path, capsys):
    code = main(["codegen", "paper_2dof", "--out", str(tmp_path / "cg"), "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    data = json.loads(out.out)
    for key in ("files", "functions", "compiled", "max_error", "example_ran", "build_command"):
        assert key in data
    assert data["compiled"] is True and data["example_ran"] is True
    assert data["max_error"] <= 1e-12
    assert "paper_2dof.h" in data["files"]
    assert {f["name"] for f in data["functions"]} >= {"forward_dynamics", "pid_step"}


@needs_cc
def test_cli_gains_file(tmp_path, capsys):
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps({"kp": [15, 12], "ki": 15, "alpha0": 2, "alpha1": 32}))
    code = main(["codegen", "paper_2dof", "--out", str(tmp_path / "cg"), "--gains", str(gains),
                 "--json", "--states", "2"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    assert data["gains"] == {"kp": [15.0, 12.0], "ki": [15.0, 15.0], "alpha0": 2.0,
                             "alpha1": 32.0, "alpha": 34.0}


@pytest.mark.parametrize(("argv", "message"), [
    (["codegen", "no_such_robot", "--out", "{tmp}/x"], r"model: expected a built-in name"),
    (["codegen", "paper_2dof", "--out", "{tmp}/file/sub"], r"out: expected a directory"),
    (["codegen", "paper_2dof", "--out", "{tmp}/x", "--gains", "15,15,2"],
     r"--gains: expected 4 or 6 comma-separated numbers"),
    (["codegen", "paper_2dof", "--out", "{tmp}/x", "--gains", "15,a,2,3"],
     r"--gains \(ki\): expected a number"),
    (["codegen", "paper_2dof", "--out", "{tmp}/x", "--gains", "{tmp}/missing.json"],
     r"--gains: expected a readable gains file"),
    (["codegen", "paper_2dof", "--out", "{tmp}/x", "--gains", "15,15,2,3", "--dt", "-1"],
     r"--dt: expected a positive number"),
    (["codegen", "paper_2dof", "--out", "{tmp}/x", "--gains", "nan,15,2,3"],
     r"--gains \(kp, joint 1\): expected a finite positive number"),
    (["codegen", "paper_2dof", "--out", "{tmp}/x", "--parametric"],
     r"parametric: expected a model with physical parameters"),
])
def test_cli_bad_input_exit_2_one_line(tmp_path, capsys, argv, message):
    (tmp_path / "file").write_text("")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code = main([*argv, "--no-verify"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and re.search(message, err), err


def test_header_prints_baked_gains_and_parameters_as_plain_numbers(tmp_path):
    # numpy scalars repr as np.float64(15.0): C readers want 15.0
    r = generate_c(paper_2dof(), tmp_path / "baked", gains=(15, [15, 16], 2, 32), dt=0.001)
    header = (r.out_dir / "paper_2dof.h").read_text()
    assert " *   kp = [15.0, 15.0]\n" in header
    assert " *   ki = [15.0, 16.0]\n" in header
    assert " *   alpha = 34.0\n" in header
    model = planar_arm([1.0, 0.7], [0.5, 0.4])
    rp = generate_c(model, tmp_path / "par", parametric=True)
    text = "".join((rp.out_dir / f).read_text() for f in rp.files)
    assert "np." not in text and "float64" not in text
    assert re.search(r"p\[0\] = \w+ \(model value [0-9.e+-]+\)", text)


def _global_symbols(obj) -> set[str]:
    out = subprocess.run([shutil.which("nm"), "-g", "--defined-only", str(obj)],
                         capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


@needs_cc
def test_only_the_documented_functions_are_global_symbols(paper_result, tmp_path):
    # README: CasADi's symbols are static inside PREFIX.c; its helpers (casadi_sq, ...) too,
    # in both files (so the two link together without clashes)
    if shutil.which("nm") is None:
        pytest.skip("needs nm")
    out = paper_result.out_dir
    cc = find_compiler()
    api, raw = tmp_path / "api.o", tmp_path / "raw.o"
    subprocess.run([cc, *CFLAGS, "-c", "paper_2dof.c", "-o", str(api)], cwd=out, check=True)
    subprocess.run([cc, *CFLAGS, "-c", "paper_2dof_casadi.c", "-o", str(raw)], cwd=out,
                   check=True)
    assert _global_symbols(api) == {f.c_name for f in paper_result.functions}
    raw_symbols = _global_symbols(raw)
    # CasADi's own API of each function (paper_2dof_casadi_M, ..._M_work, ...) and of the file
    # (paper_2dof_casadi_casadi_version, ...), nothing else
    names = [f.casadi_name for f in paper_result.functions] + ["paper_2dof_casadi_casadi"]
    stray = [s for s in raw_symbols if not any(s == nm_ or s.startswith(nm_ + "_")
                                               for nm_ in names)]
    assert not stray, stray
    assert not any(s.endswith(("_sq", "_fmax", "_sign", "_copy", "_fill")) for s in raw_symbols)
