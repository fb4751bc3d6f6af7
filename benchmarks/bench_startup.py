"""Start-up: importing the package and the CLI, and ``elgain design`` end to end.

Each figure is a fresh interpreter (what a user waits for):

* ``python -X importtime -c "import elgain_opt"`` and the same for ``elgain_opt.cli`` with its
  parser built: the cumulative import time (the facade loads every stage on first use);
* ``elgain --help``: wall time of the process;
* ``elgain design`` on the shipped example with a warm compile cache (one run first to fill
  it): wall time, best of 3, and where its imports go (the top-level packages by their own
  import time, from ``-X importtime``).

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


def _import_time(code: str, env: dict) -> tuple[float, dict[str, float]]:
    """Total cumulative import time [s] of ``code`` and self time per top-level package."""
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
    return total, per


def _wall(argv: list[str], env: dict, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(argv, env=env, capture_output=True, check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def run() -> dict:
    rows: list[list] = []
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "ELGAIN_CACHE_DIR": str(Path(tmp) / "cache")}
        t_pkg, _ = _import_time("import elgain_opt", env)
        t_cli, _ = _import_time("import elgain_opt.cli as c; c.build_parser()", env)
        t_help = _wall([sys.executable, "-m", "elgain_opt", "--help"], env)
        design = [sys.executable, "-m", "elgain_opt", "design", "--json"]
        subprocess.run(design, env=env, capture_output=True, check=True)  # fill the cache
        t_design = _wall(design, env)
        t_imp, per = _import_time("import elgain_opt.cli as c; c.main(['design', '--json'])",
                                  env)
    rows += [
        ["import elgain_opt", f"{t_pkg * 1e3:.0f} ms", "imports (-X importtime, cumulative)"],
        ["import elgain_opt.cli + build_parser()", f"{t_cli * 1e3:.0f} ms", "imports"],
        ["elgain --help", f"{t_help * 1e3:.0f} ms", "process wall time, best of 3"],
        ["elgain design (shipped example, warm cache)", f"{t_design:.2f} s",
         f"process wall time, best of 3 (target 1.5 s: "
         f"{'met' if t_design <= 1.5 else 'NOT met'})"],
        ["  of which imports", f"{t_imp:.2f} s", "-X importtime of the same run"],
    ]
    top = sorted(per.items(), key=lambda kv: -kv[1])[:8]
    notes = ["elgain design's imports by top-level package (own time): "
             + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in top) + ".",
             "scipy comes with cvxpy (cvxpy.atoms imports scipy.stats) and the torque model's "
             "root finder (scipy.optimize.brentq); sympy is the model stage; the facade and "
             "the CLI load a stage only when a name or command needs it."]
    return {"title": "Start-up: imports and elgain design", "columns": ["what", "time", "how"],
            "rows": rows, "notes": "\n".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
