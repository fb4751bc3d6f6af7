"""Long serial chains: ``elgain codegen`` of 7- to 30-joint spatial chains, and their forward
dynamics against Pinocchio's ABA in C++.

The chains come from :func:`chains.chain_urdf` (random non-planar axes, aluminium links with
motors, 0.5 to 5 kg per link). For each n:

* the user's command, ``elgain codegen chainN.urdf --out DIR --json`` with its defaults
  (verification on: one compile, the example run, 8 states against the chain's 40-digit
  Jacobian formula), in a fresh interpreter and an empty compile cache: its wall time (start-up,
  URDF parsing, derivation, generation, compilation, verification) and its maximum error;
* the size of the generated C and the CPU time of gcc for the documented build line (``gcc
  -std=c99 -Wall -Wextra -Werror -O2 -o example_main example_main.c PREFIX.c -lm``);
* one forward dynamics of the generated C (-O2) in a C loop over 64 random states read from a
  ``volatile`` array, and Pinocchio's ``aba`` in C++ (-O3) on the same URDF (via Pinocchio's
  serialization, as in bench_urdf), the same states, the same loop, in the same run; the two
  results are compared.

Chains of :data:`elgain_opt.numeric.chain_loops.LOOP_MIN_JOINTS` or more joints are generated as
loops of joint steps, shorter ones as unrolled graphs. Targets (issue 15): a 20-joint chain under
30 s with the default codegen, 30 joints work, and at n = 20 the generated forward dynamics at
least 2x faster than Pinocchio's ABA in C++.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _table import markdown
from _timing import C_FORWARD_DYNAMICS_LOOP
from bench_urdf import _fmt, _pinocchio_cpp
from chains import chain_urdf

from elgain_opt.numeric.c_code import CFLAGS
from elgain_opt.numeric.cache import cache_dir, find_compiler
from elgain_opt.numeric.chain_loops import LOOP_MIN_JOINTS

SIZES = (7, 12, 20, 30)
STATES = 64


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _codegen(urdf: Path, out: Path, cache: Path) -> tuple[dict, float, float]:
    """The codegen command's JSON, wall time and CPU time (itself and its compilers)."""
    env = {**os.environ, "ELGAIN_CACHE_DIR": str(cache)}
    cpu0, t0 = _children_cpu(), time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "elgain_opt", "codegen", str(urdf), "--out",
                           str(out), "--json"], env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if proc.returncode != 0:
        raise RuntimeError(f"elgain codegen failed: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout), wall, cpu


def _c_loop(out: Path, prefix: str, n: int, X: np.ndarray) -> tuple[float, np.ndarray]:
    states = out / "states.txt"
    np.savetxt(states, X, fmt="%.17g")
    src = (C_FORWARD_DYNAMICS_LOOP.replace("PREFIX", prefix).replace("NJOINTS", str(n))
           .replace("NSTATES", str(STATES)))
    (out / "bench_loop.c").write_text(src)
    subprocess.run([find_compiler(), *CFLAGS, "-o", "bench_loop", "bench_loop.c",
                    f"{prefix}.c", "-lm"], cwd=out, check=True, capture_output=True)
    exe = str(out / "bench_loop")
    lines = subprocess.run([exe, "1", str(states), "print"], check=True, capture_output=True,
                           text=True).stdout.splitlines()
    qdd = np.array([[float(v) for v in line.split()] for line in lines])
    iters = max(20_000, 2_000_000 // n)
    t = min(float(subprocess.run([exe, str(iters), str(states)], check=True,
                                 capture_output=True, text=True).stdout) for _ in range(5))
    return t * 1e-9, qdd


def _pinocchio(exe: Path, urdf: Path, out: Path, X: np.ndarray, n: int
               ) -> tuple[float, np.ndarray]:
    import pinocchio as pin

    pmodel = pin.buildModelFromUrdf(str(urdf))  # revolute joints only: nq = nv = n
    model_file = out / "pinocchio.txt"
    pmodel.saveToText(str(model_file))
    states = out / "pin_states.txt"
    states.write_text("\n".join([str(STATES)] + [" ".join(repr(float(v)) for v in row)
                                                 for row in X]) + "\n")
    iters = max(10_000, 1_000_000 // n)
    lines = subprocess.run([str(exe), str(model_file), str(states), str(iters)], check=True,
                           capture_output=True, text=True).stdout.splitlines()
    qdd = np.array([[float(v) for v in line.split()] for line in lines[:STATES]])
    return float(lines[STATES].split()[1]) * 1e-9, qdd


def run() -> dict:
    """codegen of 7- to 30-joint chains; their forward dynamics against Pinocchio's ABA."""
    rows: list[list] = []
    notes: list[str] = []
    if find_compiler() is None:
        return {"title": "Long serial chains", "columns": ["n"], "rows": [],
                "notes": "no C compiler"}
    exe, why = _pinocchio_cpp(cache_dir())
    if exe is None:
        notes.append(f"Pinocchio's ABA in C++ not measured: {why}")
    ratio20 = None
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for n in SIZES:
            urdf = work / f"chain{n}.urdf"
            urdf.write_text(chain_urdf(n))
            out = work / f"cg{n}"
            res, wall, cpu = _codegen(urdf, out, work / f"cache{n}")
            prefix = res["prefix"]
            size = sum((out / f).stat().st_size for f in (f"{prefix}.c", f"{prefix}_casadi.c"))
            cpu0 = _children_cpu()
            subprocess.run([find_compiler(), *CFLAGS, "-o", "example_main", "example_main.c",
                            f"{prefix}.c", "-lm"], cwd=out, check=True, capture_output=True)
            t_gcc = _children_cpu() - cpu0
            rng = np.random.default_rng(n)
            X = np.hstack([rng.uniform(-2.9, 2.9, (STATES, n)), rng.normal(size=(STATES, n)),
                           rng.normal(size=(STATES, n)) * 10])
            t_c, qdd = _c_loop(out, prefix, n, X)
            kind = "loops of joint steps" if n >= LOOP_MIN_JOINTS else "unrolled graphs"
            pin_cell, ratio = "-", "-"
            if exe is not None:
                t_pin, pqdd = _pinocchio(exe, urdf, out, X, n)
                diff = float(np.max(np.abs(pqdd - qdd)) / np.max(np.abs(pqdd)))
                pin_cell = _fmt(t_pin)
                ratio = f"{t_pin / t_c:.2f}"
                if n == 20:
                    ratio20 = t_pin / t_c
                notes.append(f"n = {n}: generated C vs Pinocchio's ABA on the same 64 states: "
                             f"max rel. diff {diff:.1e}.")
            rows.append([n, kind, f"{wall:.1f} s (CPU {cpu:.1f} s)"
                         + (" (target < 30 s)" if n == 20 else ""),
                         f"{res['max_error']:.1e}", f"{size / 1e3:.0f} kB", f"{t_gcc:.1f} s",
                         _fmt(t_c), pin_cell, ratio])
    target = "-" if ratio20 is None else ("met" if ratio20 >= 2 else "NOT met")
    notes += [
        f"Targets (issue 15): n = 20 codegen under 30 s (see its row), 30 joints work, n = 20 "
        f"forward dynamics at least 2x faster than Pinocchio's ABA in C++: {target}.",
        "codegen: wall time of `elgain codegen chainN.urdf --out DIR --json` in a fresh "
        "interpreter with an empty compile cache (verification on: 8 states against the "
        "40-digit Jacobian formula; the compiler runs while the reference is evaluated), and "
        "the CPU time of the process and its compilers (on a quiet 2-core machine the wall "
        "time is at most that; under load it is what the load leaves). "
        "gcc: CPU time of the documented build of the example (one file, -O2). C loop: best of "
        "5 runs; Pinocchio: best of 5 repeats of its loop, -O3.",
    ]
    return {"title": "Long serial chains: codegen and forward dynamics vs Pinocchio",
            "columns": ["joints", "generated as", "elgain codegen (wall)", "max error",
                        "C size", "gcc -O2 (CPU)", "forward dynamics, C loop",
                        "Pinocchio ABA, C++", "Pinocchio / ours"],
            "rows": rows, "notes": "\n".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
