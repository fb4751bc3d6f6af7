"""Robustness studies: 1000 runs of 8 s with every real-robot effect on, threads against Dask.

The scenario set of a spec on the paper's arm (its physical planar form) with every effect of
issue 14 on: one sample of delay, saturation at 40 N m, a 2^17-count encoder, the velocity by
backward difference, viscous 0.3 and Coulomb 0.5 N m friction, a 0-1 kg payload at the tip,
masses and inertias +-10 %; design duration 4 s, validation horizon 2 x 4 = 8 s; nominal, 4
corners and 995 Monte Carlo plants = 1000 runs, each with a fresh noise seed (velocity noise
std sqrt(5e-3)). The model-free PID at the paper's gains (K_P = K_I = 15, alpha = 2 + 32).

Compared in the same run, on the same 1000 scenarios:

* the default: chunks of 50 runs mapped over 2 CasADi threads, one chunk after another;
* a Dask ``LocalCluster`` with 2 worker *processes* (one thread each), the chunks submitted to
  it (:meth:`ScenarioSet.run` with ``executor=client``); the workers are warmed first (each
  builds the horizon once per process; the compiled library comes from the disk cache).

The results must be equal (the benchmark asserts it). The sound-bound check of every run
(certificate over inertia bounds containing all 1000 plants) is timed apart. A 7-joint row
(examples/arm7.urdf with the same effects, 100 runs of 8 s) gives the per-run cost of a larger
arm.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _table import markdown

from elgain_opt.design.scenarios import ScenarioSet
from elgain_opt.design.spec import PerformanceSpec
from elgain_opt.gains import PIDGains

ROOT = Path(__file__).resolve().parent.parent
RUNS = 1000
GAINS = PIDGains([15, 15], [15, 15], 2, 32)
EFFECTS = {"actuator": {"delay_samples": 1, "saturation": True, "quantization": 2**17,
                        "velocity": "difference"},
           "friction": {"viscous": 0.3, "coulomb": 0.5}}


def paper_spec(samples: int) -> PerformanceSpec:
    return PerformanceSpec.from_dict({"spec": {
        "model": "paper_2dof", "reference": "paper", "duration": 4.0, "period": 0.001,
        "alpha0": 2.0, "limits": {"torque": 40.0, "torque_rate": 14.0},
        "noise": {"velocity_std": "sqrt(5e-3)", "seed": 0},
        "disturbance": {"expressions": ["0.5*sin(t)", "0.5*sin(2*t)"]}, **EFFECTS,
        "uncertainty": {"payload_mass": [0.0, 1.0], "masses": 0.1, "inertias": 0.1,
                        "samples": samples, "seed": 1},
        "validation": {"horizon_factor": 2.0}}})


def arm7_spec(samples: int) -> PerformanceSpec:
    base = PerformanceSpec.from_toml(ROOT / "examples" / "arm7_spec.toml").to_table()
    s = base["spec"]
    s.update(EFFECTS)
    s["uncertainty"] = {"payload_mass": [0.0, 2.0], "masses": 0.1, "samples": samples,
                        "seed": 1}
    s["validation"] = {"horizon_factor": 2.0}
    return PerformanceSpec.from_dict(base)


def _fmt(t: float) -> str:
    return f"{t * 1e3:.1f} ms" if t < 1 else f"{t:.2f} s"


def run() -> dict:
    from distributed import Client, LocalCluster

    sset = ScenarioSet.from_spec(paper_spec(RUNS - 5))
    assert len(sset.scenarios) == RUNS and sset.duration == 8.0
    t0 = time.perf_counter()
    sset.run(GAINS, bounds=False, chunk=10)  # warm: horizon built and compiled (empty cache)
    t_first = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    threaded = sset.run(GAINS, bounds=False)
    t_threads, cpu = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    checked = sset.run(GAINS, bounds=True)
    t_checked = time.perf_counter() - t0
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        t0 = time.perf_counter()
        sset.run(GAINS, bounds=False, executor=client)  # warm: each worker builds its horizon
        t_warm = time.perf_counter() - t0
        t0 = time.perf_counter()
        remote = sset.run(GAINS, bounds=False, executor=client)
        t_dask = time.perf_counter() - t0
    same = np.array_equal(np.nan_to_num(remote.peaks.tau), np.nan_to_num(threaded.peaks.tau)) \
        and np.array_equal(remote.peaks.dtau, threaded.peaks.dtau) \
        and np.array_equal(remote.peaks.x_inf, threaded.peaks.x_inf)
    assert same, "Dask and threaded runs differ"
    big = ScenarioSet.from_spec(arm7_spec(95))
    big.run(PIDGains([20.0] * 7, [40.0] * 7, 1.0, 20.0), bounds=False, chunk=5)  # warm
    t0 = time.perf_counter()
    arm7 = big.run(PIDGains([20.0] * 7, [40.0] * 7, 1.0, 20.0), bounds=False)
    t_arm7 = time.perf_counter() - t0
    xq = np.quantile(threaded.peaks.x_inf, [0.5, 1.0])
    rows = [
        ["paper arm, 1000 x 8 s, every effect", "2 CasADi threads (default), warm",
         _fmt(t_threads), f"{RUNS / t_threads:.0f} runs/s", "1x", "reference"],
        ["", "Dask LocalCluster, 2 worker processes, warm", _fmt(t_dask),
         f"{RUNS / t_dask:.0f} runs/s", f"{t_dask / t_threads:.2f}x",
         "equal peaks in all 1000 runs" if same else "DIFFERENT"],
        ["", "2 threads + sound-bound check of every run", _fmt(t_checked),
         f"{RUNS / t_checked:.0f} runs/s", f"{t_checked / t_threads:.2f}x",
         f"bounds held in {checked.fraction_bounds_held:.1%} of runs"],
        ["", "first call: horizon build + compile (empty cache), 10-run chunks",
         _fmt(t_first), "", f"{t_first / t_threads:.2f}x", ""],
        ["", "Dask, first call: each worker builds its horizon and map once", _fmt(t_warm), "",
         f"{t_warm / t_threads:.2f}x", ""],
        ["arm7 (7 joints), 100 x 8 s, same effects", "2 CasADi threads, warm", _fmt(t_arm7),
         f"{len(big.scenarios) / t_arm7:.1f} runs/s", "",
         f"{int(arm7.run_met.sum())}/{len(big.scenarios)} runs meet every limit"],
    ]
    notes = [
        f"Target (issue 14): 1000 robustness runs of 8 s with every effect on under 10 s on 2 "
        f"cores. Measured: {t_threads:.2f} s threaded ({t_threads / 10:.2f} of the target), "
        f"{t_dask:.2f} s on 2 Dask worker processes (ratio {t_dask / t_threads:.2f}). The "
        f"threaded runs took {cpu:.2f} s of CPU time (both threads), i.e. {cpu / 2:.2f} s of "
        "wall time on 2 otherwise idle cores: a figure that the machine's load hardly moves.",
        f"||x||_inf over the 1000 runs: median {xq[0]:.4f}, max {xq[1]:.4f}; limits met in "
        f"{int(threaded.run_met.sum())}/{RUNS} runs; inertia bounds over the set "
        f"[{checked.inertia.lo:.3f}, {checked.inertia.hi:.3f}] (certified "
        f"{checked.inertia.certified}).",
        "Timings vary with the load of the 2-core machine; the ratios are from one run.",
    ]
    return {"title": "Robustness: 1000 runs with every real-robot effect, threads vs Dask",
            "columns": ["case", "executor", "wall time", "throughput", "vs threaded",
                        "check"], "rows": rows, "notes": "\n".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
