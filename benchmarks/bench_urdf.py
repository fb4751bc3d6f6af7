"""URDF chains: derivation + code generation + compilation, and forward dynamics vs Pinocchio.

Three tables in one (the ``part`` column):

``derive+codegen``
    ``examples/arm7.urdf`` (7 joints) from file to compiled C, in a fresh temporary
    ``ELGAIN_CACHE_DIR`` (cold cache): ``load_urdf`` (yourdfpy parse, folding, model with the
    CasADi recursions), ``numeric_model`` (every CasADi Function), ``generate_c`` (sources) and
    one ``gcc -std=c99 -Wall -Wextra -Werror -O2`` build of them (the documented build line).
    Verification (``verify_c``: a second compile as a shared library, the example run and the
    check against the chain's 40-digit reference) is timed separately. Target: the total
    under 5 s.
``forward dynamics``
    One qdd = M^-1 (tau - C qd - g) of the 7-joint arm: the generated
    ``elgain_arm7_forward_dynamics`` in a C loop over 64 states read from a ``volatile`` array
    (best of 5 runs; the input copy is inside the timing), Pinocchio's ``aba`` in C++ on the
    same URDF (built by ``pinocchio.buildModelFromUrdf`` and handed to C++ through Pinocchio's
    own serialization, as the pin wheel lacks the urdfdom headers its C++ parser needs; the
    same loop, -O3, compiled against the wheel's headers and library; cached), and from its
    Python binding; our numpy entry points.
    Both C outputs are compared with each other. Target: generated C within 2x of Pinocchio.
``sympy vs casadi``
    Why the CasADi path exists: the arms made of arm7's first 4, 5 and 6 joints, each built
    once exactly in SymPy (``chain_model(..., lazy=False)``: exact trigonometric polynomials,
    validated by ``from_matrices`` and translated to CasADi by the numeric layer) and once
    through the recursions, to compiled C; the SymPy terms alone for 7 joints with
    ``ELGAIN_BENCH_FULL=1`` (about a minute).

Run: ``python benchmarks/bench_urdf.py`` (about 2 minutes; 1 more the first time: Pinocchio's C++
build takes ~90 s and is cached).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _pinocchio import build_program
from _timing import C_FORWARD_DYNAMICS_LOOP, per_call

from elgain_opt.model.chain import SerialChain, chain_model, sympy_terms
from elgain_opt.model.urdf import load_urdf, read_chain
from elgain_opt.numeric.c_code import CFLAGS, generate_c, verify_c
from elgain_opt.numeric.cache import cache_dir, clear_cache, find_compiler
from elgain_opt.numeric.functions import numeric_model

ROOT = Path(__file__).resolve().parents[1]
ARM7 = ROOT / "examples" / "arm7.urdf"
STATES = 64


_PIN_CPP = r"""
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <vector>
int main(int argc, char **argv) {
  using namespace pinocchio;
  Model model;
  /* the model pinocchio.buildModelFromUrdf built in Python, via Pinocchio's serialization
     (the pin wheel ships no urdfdom headers for the C++ URDF parser) */
  model.loadFromText(argv[1]);
  Data data(model);
  std::ifstream in(argv[2]);
  long iters = std::atol(argv[3]);
  int S; in >> S;
  const int nq = model.nq, nv = model.nv, w = nq + 2 * nv;
  std::vector<double> raw(S * w);
  for (auto &v : raw) in >> v;
  volatile double *states = new double[S * w];
  for (int k = 0; k < S * w; ++k) states[k] = raw[k];
  Eigen::VectorXd q(nq), v(nv), tau(nv);
  for (int k = 0; k < S; ++k) {
    for (int i = 0; i < nq; ++i) q[i] = states[k * w + i];
    for (int i = 0; i < nv; ++i) {
      v[i] = states[k * w + nq + i]; tau[i] = states[k * w + nq + nv + i];
    }
    aba(model, data, q, v, tau);
    for (int i = 0; i < nv; ++i) std::printf("%.17g ", data.ddq[i]);
    std::printf("\n");
  }
  volatile double sink = 0;
  double best = 1e300;
  for (int rep = 0; rep < 5; ++rep) {
    auto t0 = std::chrono::steady_clock::now();
    for (long k = 0; k < iters; ++k) {
      const long b = (k % S) * w;
      for (int i = 0; i < nq; ++i) q[i] = states[b + i];
      for (int i = 0; i < nv; ++i) { v[i] = states[b + nq + i]; tau[i] = states[b + nq + nv + i]; }
      aba(model, data, q, v, tau);
      sink = sink + data.ddq[0];
    }
    auto t1 = std::chrono::steady_clock::now();
    double ns = std::chrono::duration<double, std::nano>(t1 - t0).count() / iters;
    if (ns < best) best = ns;
  }
  std::printf("TIME %.6f\n", best);
  delete[] states;
  return 0;
}
"""


def _fmt(t: float) -> str:
    if t < 1e-6:
        return f"{t * 1e9:.0f} ns"
    if t < 1e-3:
        return f"{t * 1e6:.2f} us"
    return f"{t * 1e3:.1f} ms" if t < 1 else f"{t:.2f} s"


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _compile(out_dir: Path, prefix: str, flags, exe: str, main_c: str) -> None:
    cmd = [find_compiler(), *flags, "-o", exe, main_c, f"{prefix}.c", "-lm"]
    subprocess.run(cmd, cwd=out_dir, check=True, capture_output=True, text=True)


# ---- Pinocchio --------------------------------------------------------------------------------
def _pinocchio_cpp(persistent_cache: Path) -> tuple[Path | None, str]:
    return build_program(_PIN_CPP, "bench_urdf_pinocchio_aba", persistent_cache,
                         libs=["-lboost_serialization"], about="Pinocchio's URDF ABA benchmark")


def _pinocchio_q(pmodel, q: np.ndarray) -> np.ndarray:
    out = []
    for j in pmodel.joints[1:]:
        out += [np.cos(q[j.idx_v]), np.sin(q[j.idx_v])] if j.nq == 2 else [q[j.idx_v]]
    return np.array(out)


# ---- parts ------------------------------------------------------------------------------------
def _derive_codegen(work: Path, rows: list, notes: list) -> tuple:
    import lxml.etree  # noqa: F401  - imports are not part of the timing
    import yourdfpy  # noqa: F401

    clear_cache(disk=False)  # memory cache only; the disk cache is the fresh temporary one
    model, t_load = _timed(lambda: load_urdf(ARM7))
    nm, t_num = _timed(lambda: numeric_model(model))
    out = work / "cg_arm7"
    res, t_gen = _timed(lambda: generate_c(model, out))
    _, t_cc = _timed(lambda: _compile(out, res.prefix, CFLAGS, "example_main",
                                      "example_main.c"))
    total = t_load + t_num + t_gen + t_cc
    checked, t_ver = _timed(lambda: verify_c(res, model, states=8))
    part = "derive+codegen (arm7, cold cache)"
    rows += [
        [part, "load_urdf: parse, fold, model with CasADi recursions", _fmt(t_load), ""],
        [part, "numeric_model: every CasADi Function", _fmt(t_num), ""],
        [part, f"generate_c: {len(res.files)} files", _fmt(t_gen), ""],
        [part, "gcc -O2 build of the generated sources + example_main", _fmt(t_cc), ""],
        [part, "**total (target < 5 s)**", f"**{_fmt(total)}**", f"{total / 5:.2f} of target"],
        [part, "verify_c (2nd compile as .so, run example, 40-digit check)", _fmt(t_ver),
         f"max rel. error {checked.max_error:.1e}"],
    ]
    notes.append(f"arm7 generated C verified against {checked.verified_against}: max relative "
                 f"error {checked.max_error:.2g} over {checked.states_checked} states per "
                 f"function (tolerance 1e-12); compiled {checked.compiled}, example ran "
                 f"{checked.example_ran}.")
    return model, nm, res


def _forward_dynamics(model, nm, res, work: Path, persistent: Path, rows: list,
                      notes: list) -> None:
    n = model.n
    t_c, X, c_qdd = _time_fd_c(model, res, work)
    q, qd, tau = X[:, :n], X[:, n:2 * n], X[:, 2 * n:]
    ours = nm.forward_dynamics(q, qd, tau)
    part = "forward dynamics (arm7)"
    table = [("generated C, -O2 (documented build), C loop", t_c)]
    err_c = float(np.max(np.abs(c_qdd - ours)) / np.max(np.abs(ours)))
    notes.append(f"generated C vs NumericModel.forward_dynamics: max rel. diff {err_c:.2g}.")
    t_pin = None
    pexe, why = _pinocchio_cpp(persistent)
    if pexe is not None:
        import pinocchio as pin

        pmodel = pin.buildModelFromUrdf(str(ARM7))  # gravity (0, 0, -9.81), as ours
        model_file = work / "arm7_pinocchio.txt"
        pmodel.saveToText(str(model_file))
        pin_file = work / "pin_states.txt"
        lines = [str(STATES)] + [" ".join(repr(float(v)) for v in
                                          (*_pinocchio_q(pmodel, q[k]), *qd[k], *tau[k]))
                                 for k in range(STATES)]
        pin_file.write_text("\n".join(lines) + "\n")
        lines = subprocess.run([str(pexe), str(model_file), str(pin_file), "200000"], check=True,
                               capture_output=True, text=True).stdout.splitlines()
        pin_qdd = np.array([[float(v) for v in line.split()] for line in lines[:STATES]])
        t_pin = float(lines[STATES].split()[1]) * 1e-9
        err = float(np.max(np.abs(pin_qdd - c_qdd)) / np.max(np.abs(pin_qdd)))
        notes.append(f"Pinocchio ABA (C++) vs the generated C on the same 64 states: max rel. "
                     f"diff {err:.2g}.")
        table.append(("Pinocchio aba, C++ -O3, same loop", t_pin))
    else:
        notes.append(f"Pinocchio ABA in C++ not measured: {why}")
    try:
        import pinocchio as pin

        pmodel = pin.buildModelFromUrdf(str(ARM7))
        pdata = pmodel.createData()
        qp = _pinocchio_q(pmodel, q[0])
        table.append(("Pinocchio aba, Python binding (one call, incl. binding overhead)",
                      per_call(lambda: pin.aba(pmodel, pdata, qp, qd[0], tau[0]), 20000)))
    except ImportError:
        notes.append("pinocchio not installed: its rows are missing")
    z = np.zeros(n)
    fd = nm.fn.forward_dynamics
    table.append(("CasADi SX Function from Python (one state)",
                  per_call(lambda: fd(q[0], qd[0], tau[0], z), 2000)))
    table.append(("NumericModel.forward_dynamics (one state, validated)",
                  per_call(lambda: nm.forward_dynamics(q[0], qd[0], tau[0]), 2000)))
    N = 10_000
    QB, QDB, TB = (np.tile(a, (N // STATES + 1, 1))[:N] for a in (q, qd, tau))
    cm = nm.compiled()
    table.append((f"NumericModel.compiled(), batch of {N} (per state)",
                  per_call(lambda: cm.forward_dynamics(QB, QDB, TB), 5) / N))
    for label, t in table:
        ratio = ("baseline" if label.startswith("Pinocchio aba, C++") else
                 f"{t / t_pin:.2f}x Pinocchio C++") if t_pin else ""
        rows.append([part, label, _fmt(t), ratio])
    if t_pin:
        notes.append(f"Generated C / Pinocchio ABA (C++) = {t_c / t_pin:.2f} (target <= 2).")
    ops = nm.fn.forward_dynamics.n_instructions()
    notes.append(f"arm7 forward_dynamics: {ops} CasADi SX instructions (CRBA M, Newton-Euler "
                 "bias, LDL^T solve).")


def _time_fd_c(model, res, work: Path) -> tuple[float, np.ndarray, np.ndarray]:
    """Seconds per generated forward-dynamics call in a C loop; the states and outputs."""
    n = model.n
    rng = np.random.default_rng(1)
    X = np.hstack([model.sample_states(STATES, seed=2), rng.normal(size=(STATES, n)),
                   rng.normal(size=(STATES, n)) * 10])
    states_file = work / f"states_{model.name}_{n}.txt"
    np.savetxt(states_file, X, fmt="%.17g")
    out = res.out_dir
    src = (C_FORWARD_DYNAMICS_LOOP.replace("PREFIX", res.prefix).replace("NJOINTS", str(n))
           .replace("NSTATES", str(STATES)))
    (out / "bench_loop.c").write_text(src)
    _compile(out, res.prefix, CFLAGS, "bench_loop", "bench_loop.c")
    exe = str(out / "bench_loop")
    c_out = subprocess.run([exe, "1", str(states_file), "print"], check=True,
                           capture_output=True, text=True).stdout
    qdd = np.array([[float(v) for v in line.split()] for line in c_out.splitlines()])
    t = min(float(subprocess.run([exe, "400000", str(states_file)], check=True,
                                 capture_output=True, text=True).stdout) for _ in range(5))
    return t * 1e-9, X, qdd


def _sympy_vs_casadi(work: Path, rows: list, notes: list) -> None:
    full = read_chain(ARM7)

    def sub(k: int) -> SerialChain:
        return SerialChain(name=f"arm{k}", joints=full.joints[:k], bodies=full.bodies[:k])

    for k in (4, 5, 6):
        part = f"sympy vs casadi (arm{k} = arm7's first {k} joints)"
        results = {}
        for label, lazy in (("SymPy exact (Jacobian formula, trig reduction)", False),
                            ("CasADi recursions (CRBA, Newton-Euler, AD)", True)):
            clear_cache(disk=False)
            chain = sub(k)
            model, t_model = _timed(lambda lazy=lazy, chain=chain: chain_model(chain,
                                                                               lazy=lazy))
            nm, t_num = _timed(lambda model=model: numeric_model(model))
            out = work / f"cg_arm{k}_{'lazy' if lazy else 'sympy'}"
            res, t_gen = _timed(lambda model=model, out=out: generate_c(model, out))
            _, t_cc = _timed(lambda res=res, out=out: _compile(
                out, res.prefix, CFLAGS, "example_main", "example_main.c"))
            t_fd, X, qdd = _time_fd_c(model, res, work)
            ops = nm.fn.forward_dynamics.n_instructions()
            total = t_model + t_num + t_gen + t_cc
            results[lazy] = (total, ops, t_fd, X, qdd)
            rows.append([part, f"{label}: model {_fmt(t_model)}, numeric {_fmt(t_num)}, "
                         f"codegen {_fmt(t_gen)}, gcc {_fmt(t_cc)}; forward_dynamics {ops} SX "
                         f"instructions, {_fmt(t_fd)} per call in C", _fmt(total), ""])
        (ts, os_, fs, X, qs), (tc, oc, fc, _, qc) = results[False], results[True]
        rows[-2][3] = (f"{ts / tc:.1f}x the CasADi time; {os_ / oc:.1f}x its instructions, "
                       f"{fs / fc:.1f}x its C time")
        err = float(np.max(np.abs(qs - qc)) / np.max(np.abs(qc)))
        notes.append(f"arm{k}: the two paths' generated forward dynamics agree to {err:.1g} "
                     "(max rel. diff over 64 states).")
    if os.environ.get("ELGAIN_BENCH_FULL"):
        _, t = _timed(lambda: sympy_terms(sub(7)))
        rows.append(["sympy vs casadi (arm7)", "SymPy exact terms alone, 7 joints", _fmt(t), ""])
    else:
        notes.append("SymPy exact terms of all 7 joints alone: about 50 s here (run with "
                     "ELGAIN_BENCH_FULL=1 to measure; C then has ~390 000 operations), before "
                     "any model checks, translation or compilation.")


def run() -> dict:
    """Derivation + codegen of the 7-joint URDF arm, its forward dynamics vs Pinocchio."""
    persistent = cache_dir()  # where the Pinocchio binary is kept between runs
    rows: list[list] = []
    notes: list[str] = []
    saved = os.environ.get("ELGAIN_CACHE_DIR")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        os.environ["ELGAIN_CACHE_DIR"] = str(work / "cache")  # cold compile cache
        try:
            model, nm, res = _derive_codegen(work, rows, notes)
            _forward_dynamics(model, nm, res, work, persistent, rows, notes)
            _sympy_vs_casadi(work, rows, notes)
        finally:
            if saved is None:
                os.environ.pop("ELGAIN_CACHE_DIR", None)
            else:
                os.environ["ELGAIN_CACHE_DIR"] = saved
    notes += [
        "Targets (issue 8): derivation + code generation + compilation of the 7-joint arm "
        "under 5 s; generated forward dynamics within 2x of Pinocchio's ABA (C++).",
        "States: q uniform in the joint ranges, qd ~ N(0, 1), tau ~ N(0, 100). Python rows "
        "are best of 3 repeats; imports are not timed. Compile and Python times vary by up to "
        "2x with the load of the (2-core) machine; ratios measured in the same run.",
    ]
    return {
        "title": "URDF 7-joint arm: derivation + codegen, forward dynamics vs Pinocchio",
        "columns": ["part", "what", "time", "ratio / check"],
        "rows": rows,
        "notes": "\n".join(notes),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _table import markdown

    print(markdown(run()))
