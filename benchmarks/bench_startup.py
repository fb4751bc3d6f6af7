"""Start-up: importing the package and the CLI, and ``elgain design`` end to end.

Each figure is a fresh interpreter (what a user waits for):

* ``python -X importtime -c "import elgain_opt"`` and the same for ``elgain_opt.cli`` with its
  parser built: the cumulative import time (the facade loads every stage on first use);
* ``elgain --help``: wall time of the process;
* ``elgain design`` on the shipped example: the first run into an empty cache (it fills the
  compile cache and the certificate cache, :mod:`elgain_opt.certify.cache`), then with both
  warm: wall time, best of 5 (the machine is shared: the load average is reported), with
  ``--json`` and with ``--out`` (plot and files), and where its imports go (the top-level
  packages by their own import time, from ``-X importtime``, and the five slowest modules);
* ``elgain design --objective bound``: a first run (its failed proof of the bound's own
  minimiser computed) and a second (that failure read from the certificate cache).

The children run with Python's bytecode cache on (``PYTHONPYCACHEPREFIX`` in the temporary
directory, ``PYTHONDONTWRITEBYTECODE`` removed), as an installed package runs; one more row
gives the warm design with ``PYTHONDONTWRITEBYTECODE=1`` (the package's ~130 modules then
compile from source at every start).

Target (issue 15): ``elgain design`` under 1.5 s including interpreter start-up and imports.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _table import markdown


def _import_time(code: str, env: dict, modules: dict[str, float] | None = None
                 ) -> tuple[float, dict[str, float]]:
    """Total cumulative import time [s] of ``code`` and self time per top-level package
    (``modules``, if given, receives the self time of every module)."""
    err = subprocess.run([sys.executable, "-X", "importtime", "-c", code], env=env,
                         capture_output=True, text=True, check=True).stderr
    total, per = 0.0, {}
    for line in err.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        self_us, cum_us, name = line[len("import time:"):].split("|")
        if not name.startswith("  "):  # depth 0: imported by the code itself
            total += int(cum_us) * 1e-6
        top = name.strip().split(".")[0]
        per[top] = per.get(top, 0.0) + int(self_us) * 1e-6
        if modules is not None:
            modules[name.strip()] = int(self_us) * 1e-6
    return total, per


def _wall(argv: list[str], env: dict, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(argv, env=env, capture_output=True, check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def run() -> dict:
    rows: list[list] = []
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env |= {"ELGAIN_CACHE_DIR": str(Path(tmp) / "cache"),
                "PYTHONPYCACHEPREFIX": str(Path(tmp) / "pycache")}
        env.pop("ELGAIN_CERT_CACHE", None)
        subprocess.run([sys.executable, "-c", "import elgain_opt.cli"], env=env, check=True)
        t_pkg, _ = _import_time("import elgain_opt", env)
        t_cli, _ = _import_time("import elgain_opt.cli as c; c.build_parser()", env)
        t_help = _wall([sys.executable, "-m", "elgain_opt", "--help"], env)
        design = [sys.executable, "-m", "elgain_opt", "design", "--json"]
        t_first = _wall(design, env, repeat=1)  # empty caches: this run fills them
        t_design = _wall(design, env)
        out = str(Path(tmp) / "out")
        t_out = _wall([*design[:-1], "--out", out], env)
        t_nobc = _wall(design, {**env, "PYTHONDONTWRITEBYTECODE": "1"}, repeat=1)
        mods: dict[str, float] = {}
        t_imp, per = _import_time("import elgain_opt.cli as c; c.main(['design', '--json'])",
                                  env, mods)
        # the bound objective first tries to prove its own minimiser, and fails: the first
        # run pays that; a second reads the failure back (a not_proved outcome is cached)
        bound = [*design, "--objective", "bound"]
        t_bound_first = _wall(bound, env, repeat=1)
        t_bound = _wall(bound, env, repeat=3)
        load = os.getloadavg()
    rows += [
        ["import elgain_opt", f"{t_pkg * 1e3:.0f} ms", "imports (-X importtime, cumulative)"],
        ["import elgain_opt.cli + build_parser()", f"{t_cli * 1e3:.0f} ms", "imports"],
        ["elgain --help", f"{t_help * 1e3:.0f} ms", "process wall time, best of 5"],
        ["elgain design --json (shipped example, empty caches)", f"{t_first:.2f} s",
         "process wall time, one run (compiles the horizon, proves the closed loop)"],
        ["elgain design --json (shipped example, warm caches)", f"{t_design:.2f} s",
         f"process wall time, best of 5 (target 1.5 s: "
         f"{'met' if t_design <= 1.5 else 'NOT met'})"],
        ["  of which imports", f"{t_imp:.2f} s", "-X importtime of the same run"],
        ["elgain design --out DIR (warm caches)", f"{t_out:.2f} s",
         "process wall time, best of 5 (+ 4 files; the validation plot drawn by the first "
         "run, copied from the figure cache by the others)"],
        ["elgain design --json, PYTHONDONTWRITEBYTECODE=1", f"{t_nobc:.2f} s",
         "one run: every module of the package compiled from source"],
        ["elgain design --objective bound --json (first)", f"{t_bound_first:.2f} s",
         "one run after the rows above (compile cache warm): it tries, and fails, to prove the "
         "bound's own minimiser (15 vertex SDPs), then proves the paper start it returns"],
        ["elgain design --objective bound --json (second)", f"{t_bound:.2f} s",
         f"best of 3: the failed attempt is read from the certificate cache, "
         f"{t_bound_first / t_bound:.0f}x faster than the first run (before a not_proved "
         f"outcome was kept, every run repeated it)"],
    ]
    top = sorted(per.items(), key=lambda kv: -kv[1])[:8]
    slow = sorted(mods.items(), key=lambda kv: -kv[1])[:5]
    notes = ["elgain design's imports by top-level package (own time): "
             + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in top) + "; slowest modules: "
             + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in slow) + ".",
             f"Load average (1, 5, 15 min) when the rows were taken: "
             f"{load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} (2 cores).",
             "Warm, the closed-loop certificate, the reference and disturbance bounds, the SDP "
             "solver outputs (re-proved exactly), the torque model's root searches, the "
             "validation runs' peaks and the validation figure come from the disk cache "
             "(elgain_opt.certify.cache), and so do the design's torque inputs (the "
             "reference's inverse dynamics, the refined load) and IPOPT's answers to the "
             "exact NLPs (elgain_opt.design.torque_model.cached_array), so neither cvxpy (with "
             "scipy.stats), scipy.optimize, IPOPT nor matplotlib loads; sympy is the model "
             "stage (its own import, and the tensor/combinatorics modules its first sum "
             "imports); lambdify runs without its 'from numpy import *' (which loads numpy's "
             "f2py, testing, ma, ...); PyYAML loads only to write gains.yaml; the facade and "
             "the CLI load a stage only when a name or command needs it. Wall times on a "
             "shared machine vary with its load."]
    return {"title": "Start-up: imports and elgain design", "columns": ["what", "time", "how"],
            "rows": rows, "notes": "\n".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
