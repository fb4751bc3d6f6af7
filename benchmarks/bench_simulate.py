"""Closed-loop simulation: the paper's scenario and a 1000-run Monte Carlo study.

The paper's scenario: the 2-DOF arm of Section 5 under the model-free PID (K_P = K_I = 15 I,
alpha = 2 + 32), 16 s at a 1 kHz controller with zero-order hold, velocity noise std sqrt(5e-3),
disturbance (0.5 sin t, 0.5 sin 2t). Compared in the same run:

* elgain_opt: :func:`elgain_opt.simulate.horizon.simulate` (compiled horizon, one CasADi function of
  the 16 000 steps), end to end and the horizon evaluation alone; the uncompiled CasADi graph;
  the first call with ``compiled=True`` (graph building + C compilation into an empty cache);
  and a user's first and second run, each in a fresh interpreter: simulate() with its defaults
  into an empty cache (the horizon runs on CasADi's VM while gcc compiles it in a separate
  process), then with the library that process left in the cache;
* a plain numpy RK4 loop: one Python iteration per period, classical RK4 on the printed M, C,
  g written out with ``math``/``numpy`` and ``numpy.linalg.solve`` -- the same controller,
  noise and step;
* scipy ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-10) with the same numpy right-hand side, one
  call per controller period (the torque is held over each).

Monte Carlo: 1000 runs of 8 s of the paper's arm read as a planar arm
(:func:`elgain_opt.simulate.montecarlo.paper_arm_physical`) with masses, lengths, centres of mass
and link inertias +-20% and a noise seed per run, CasADi ``map`` with 2 threads, every run checked
against the certificate's sound bounds.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _table import markdown
from _timing import best_of

from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.simulate.horizon import build_horizon, simulate
from elgain_opt.simulate.montecarlo import monte_carlo, paper_arm_physical
from elgain_opt.simulate.signals import PaperReference, expression_signal

DURATION, DT = 16.0, 1e-3
GAINS = PIDGains([15, 15], [15, 15], 2, 32)
DIST = ["0.5*sin(t)", "0.5*sin(2*t)"]
STD = math.sqrt(5e-3)


def _q_d(t: float) -> np.ndarray:
    """The paper's reference q_d(t) (Section 5), scalar math."""
    out = np.empty(2)
    for j, (period, slope, freq) in enumerate(((8.0, 1 / (2 * math.pi), math.pi / 2),
                                               (4.0, 1 / math.pi, math.pi))):
        tau = math.fmod(t, period)
        s = math.sin(freq * tau) / math.pi**2
        out[j] = -s + slope * tau if tau <= period / 2 else s - slope * (tau - period)
    return out


def _rhs(t: float, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Plant (3.1) with the printed M, C, g, and eps' = q_d - q: plain numpy."""
    q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
    c2, s2 = math.cos(q2), math.sin(q2)
    M = np.array([[7.96 + 2.4 * c2, 0.96 + 1.2 * c2], [0.96 + 1.2 * c2, 5.96]])
    bias = np.array([-1.2 * s2 * v2 * v1 - 1.2 * s2 * (v1 + v2) * v2, 1.2 * s2 * v1 * v1])
    g12 = 11.77 * math.sin(q1 + q2)
    g = np.array([g12 + 19.62 * math.sin(q1), g12])
    d = np.array([0.5 * math.sin(t), 0.5 * math.sin(2 * t)])
    qdd = np.linalg.solve(M, tau + d - bias - g)
    return np.concatenate([x[2:4], qdd, _q_d(t) - x[:2]])


def _numpy_loop(noise: np.ndarray, integrator: str) -> np.ndarray:
    """The sampled loop in plain numpy; returns q at the sample instants (N, 2)."""
    ref = PaperReference()
    steps = noise.shape[0]
    t_k = np.arange(steps) * DT
    q_d, qd_d, _ = ref.evaluate(t_k)
    x = np.zeros(6)  # q, qd, eps (true)
    epsc = np.zeros(2)
    kp, ki, alpha = GAINS.kp, GAINS.ki, GAINS.alpha
    out = np.empty((steps, 2))
    for k in range(steps):
        q, qd = x[:2], x[2:4]
        out[k] = q
        e = q_d[k] - q
        tau = alpha * (ki * epsc + kp * e + (qd_d[k] - (qd + noise[k, 2:])))
        epsc = epsc + DT * e
        t = t_k[k]
        if integrator == "rk4":
            k1 = _rhs(t, x, tau)
            k2 = _rhs(t + DT / 2, x + DT / 2 * k1, tau)
            k3 = _rhs(t + DT / 2, x + DT / 2 * k2, tau)
            k4 = _rhs(t + DT, x + DT * k3, tau)
            x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:
            sol = solve_ivp(_rhs, (t, t + DT), x, args=(tau,), rtol=1e-8, atol=1e-10)
            x = sol.y[:, -1]
    return out


def _fmt(t: float) -> str:
    return f"{t * 1e3:.2f} ms" if t < 1 else f"{t:.2f} s"


#: A user's first run: a fresh interpreter, the paper scenario with simulate()'s defaults.
_FRESH = r"""
import json, sys, time
t0 = time.perf_counter()
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.simulate.horizon import simulate
t1 = time.perf_counter()
model, gains = paper_2dof(), PIDGains([15, 15], [15, 15], 2, 32)
t2 = time.perf_counter()
run = simulate(model, gains, "paper", DURATION, DT, disturbance=DIST, noise_std=STD, seed=0,
               bounds=False)
t3 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "model": t2 - t1, "call": t3 - t2, "q": run.q.tolist()}))
"""


def _fresh_process(cache: Path) -> tuple[dict, float]:
    """simulate() in a new interpreter with ``cache`` as its compile cache; (its report, the
    process's wall time including start-up and imports)."""
    code = (_FRESH.replace("DURATION", repr(DURATION)).replace("DT", repr(DT))
            .replace("DIST", repr(DIST)).replace("STD", repr(STD)))
    env = {**os.environ, "ELGAIN_CACHE_DIR": str(cache)}
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout
    return json.loads(out), time.perf_counter() - t0


def _library_ready(cache: Path, timeout: float = 120.0) -> float:
    """Seconds until the background build publishes a library in ``cache``."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if any(cache.glob("*/lib*.so")):
            return time.perf_counter() - t0
        time.sleep(0.01)
    return math.nan


def _first_runs(rows: list, notes: list, q_np, t_np: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        cold, wall_cold = _fresh_process(cache)
        t_ready = _library_ready(cache)
        warm, wall_warm = _fresh_process(cache)
    notes.append(f"Whole processes: first run {wall_cold:.2f} s, second run {wall_warm:.2f} s "
                 "(interpreter start-up and imports included).")
    err = lambda q: f"{np.max(np.abs(np.array(q) - q_np)):.1e}"  # noqa: E731
    rows += [
        ["", "first run: fresh process, empty compile cache, simulate() call (CasADi VM while "
             "gcc compiles in the background)", _fmt(cold["call"]),
         f"{t_np / cold['call']:.2g}x", err(cold["q"])],
        ["", "first run: the same, whole process (start-up, imports, call)", _fmt(wall_cold),
         "", ""],
        ["", "second run: fresh process, library in the cache, simulate() call",
         _fmt(warm["call"]), f"{t_np / warm['call']:.2g}x", err(warm["q"])],
    ]
    notes.append(f"First runs (issue 15, targets: first call in a fresh process with an empty "
                 f"cache under 300 ms, warm under 5 ms): call {cold['call'] * 1e3:.0f} ms "
                 f"(before it: imports {cold['imports'] * 1e3:.0f} ms, building the SymPy model "
                 f"{cold['model'] * 1e3:.0f} ms); the background build "
                 f"published the library {t_ready:.2f} s after that process ended; a second "
                 f"fresh process called simulate() in {warm['call'] * 1e3:.0f} ms (imports "
                 f"{warm['imports'] * 1e3:.0f} ms).")


def run() -> dict:
    model = paper_2dof()
    kw = dict(disturbance=DIST, noise_std=STD, seed=0)
    t0 = time.perf_counter()
    first = simulate(model, GAINS, "paper", DURATION, DT, compiled=True, bounds=False, **kw)
    t_first = time.perf_counter() - t0
    t_sim, res = best_of(lambda: simulate(model, GAINS, "paper", DURATION, DT, compiled=True,
                                        bounds=False, **kw), 20)
    t_bounds, res_b = best_of(lambda: simulate(model, GAINS, "paper", DURATION, DT,
                                             compiled=True, **kw), 5)
    hz = build_horizon(model, res.controller, DURATION, DT, compiled=True)
    r = hz.signal_samples(PaperReference(), expression_signal(DIST, 2))
    noise = hz.noise_samples(STD, 0.0, 0)
    gains = res.controller.gain_values(2)
    t_hz, _ = best_of(lambda: hz.evaluate(r=r, noise=noise, **gains), 20)
    t_vm, res_vm = best_of(lambda: simulate(model, GAINS, "paper", DURATION, DT, compiled=False,
                                          bounds=False, **kw), 3)
    t_np, q_np = best_of(lambda: _numpy_loop(noise, "rk4"), 2)
    t_ivp, q_ivp = best_of(lambda: _numpy_loop(noise, "ivp"), 1)
    err = lambda q: f"{np.max(np.abs(q - q_np)):.1e}"  # noqa: E731
    rows = [
        ["paper, 16 s at 1 kHz", "elgain_opt simulate() (compiled, warm)", _fmt(t_sim),
         f"{t_np / t_sim:.0f}x", err(res.q)],
        ["", "elgain_opt horizon evaluation only", _fmt(t_hz), f"{t_np / t_hz:.0f}x",
         err(res.q)],
        ["", "elgain_opt simulate() + sound-bound check (certificate cached)", _fmt(t_bounds),
         f"{t_np / t_bounds:.0f}x", err(res_b.q)],
        ["", "elgain_opt uncompiled CasADi graph (VM)", _fmt(t_vm), f"{t_np / t_vm:.0f}x",
         err(res_vm.q)],
        ["", "elgain_opt first call with compiled=True (waits for gcc, empty cache)",
         _fmt(t_first), f"{t_np / t_first:.2g}x", err(first.q)],
        ["", "numpy RK4 loop (baseline)", _fmt(t_np), "1x", "0"],
        ["", "scipy solve_ivp RK45 per period", _fmt(t_ivp), f"{t_np / t_ivp:.2g}x",
         err(q_ivp)],
    ]
    notes: list[str] = []
    _first_runs(rows, notes, q_np, t_np)
    arm = paper_arm_physical()
    t0 = time.perf_counter()
    mc = monte_carlo(arm, GAINS, "paper", 8.0, DT, runs=1000, disturbance=DIST, noise_std=STD,
                     threads=2, progress=False)
    t_mc = time.perf_counter() - t0
    held = {m: int(b["held"].sum()) for m, b in mc.bounds.items()}
    rows.append(["Monte Carlo, 1000 runs x 8 s", "elgain_opt monte_carlo(), 2 threads, "
                 "with bound checks", _fmt(t_mc), f"{1000 / t_mc:.0f} runs/s",
                 f"bounds held: level set {held['level_set']}/1000, SDP {held['sdp']}/1000"])
    dx = mc.distribution("x_inf")
    notes += [
        f"Targets (issue 5): at least 100x faster than the numpy loop; 1000 Monte Carlo runs "
        f"of 8 s in under 30 s on 2 cores. Measured: simulate() {t_np / t_sim:.0f}x, horizon "
        f"alone {t_np / t_hz:.0f}x; Monte Carlo {t_mc:.1f} s (runs {mc.elapsed:.1f} s, "
        f"certificate and checks the rest).",
        "Times are the best of 20 (compiled), 3 (VM), 2 (numpy) and 1 (solve_ivp) calls. The "
        "last column compares q with the numpy RK4 loop, which integrates the same sampled "
        "loop with the same noise and step (RK4 both: agreement to rounding; the printed "
        "g coefficients are the model's own). The numpy loop's time is dominated by Python "
        "per-step overhead, as any per-step Python loop is.",
        f"Monte Carlo ||x||_inf over the runs: min {dx['min']:.4f}, median {dx['median']:.4f},"
        f" max {dx['max']:.4f}; inertia bounds over the population [{mc.inertia['m_lo']:.3f},"
        f" {mc.inertia['m_hi']:.3f}] ({'certified' if mc.inertia['certified'] else 'sampled'})"
        ".",
    ]
    return {"title": "Closed-loop simulation: paper scenario and Monte Carlo",
            "columns": ["case", "method", "wall time", "speed-up vs numpy RK4 loop",
                        "max |q - q_numpy| / check"],
            "rows": rows, "notes": "\n".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
