"""certify() for n = 2 and n = 7: numpy path, SDP path, exact re-check, peak bounds.

Cases: the paper's gains (K_P = K_I = 15 I_2, alpha0 = 2, alpha1 = 32) with the paper's
inertia bounds; seven joints with equal gains (15, 15); seven joints with distinct gains
(seeded). Inertia bounds are given explicitly (m_lo, m_hi), so the model's property check
(the lead's code) is not part of the figures.

Each stage is compared with the same computation done without the per-joint structure, in
the same run:

* numpy path: lambda_min(T) from the n 3x3 blocks vs ``eigvalsh`` of the dense 3n x 3n T;
* SDP path: the SDPs (a)-(c) of :func:`elgain_opt.certify.certificate.certify` (per-block, cvxpy +
  Clarabel, tolerance tiers until "optimal") vs the same three as single dense cvxpy problems
  (T - t I, the 4n x 4n dissipation LMI in (x, w), P(m_lo I) - t I) at the tightest tolerance,
  compiled once, then re-solved: only their solves are timed, and their statuses shown (a
  dense problem that ends "optimal_inaccurate" would not be a certificate);
* exact re-check: rational LDL^T of the n blocks of T - t I vs of the dense 3n x 3n matrix;
* peak bounds: level set (a) and invariant ellipsoids by SDP (b) (no baseline: the dense SDP
  over all joints would be the same certificate, with 3n x 3n LMIs).

"full certify" is one call of ``certify(gains, inertia_bounds=...)`` with everything on,
after a first call that compiles the cvxpy problems (its time is "first call"). Times are the
best of repeated calls (the machine is shared; load is printed in the notes).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _table import markdown

from elgain_opt.certify.certificate import certify, lambda_min_T
from elgain_opt.certify.exact import ldl_psd
from elgain_opt.certify.joint_blocks import dense_P, dense_T, t_block
from elgain_opt.certify.lmi import CLARABEL_TIGHT
from elgain_opt.gains import PIDGains

PAPER_M = (5.076884692381854, 11.243115307618146)


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)  # best of: the machine is shared, the minimum is the least disturbed


def _cases() -> list[tuple[str, PIDGains, tuple[float, float]]]:
    rng = np.random.default_rng(1)
    kp = rng.uniform(5, 30, 7)
    ki = rng.uniform(0.1, 0.9, 7) * kp ** 2 / 2
    return [
        ("n = 2, paper gains", PIDGains([15, 15], [15, 15], 2, 32), PAPER_M),
        ("n = 7, equal gains", PIDGains([15] * 7, [15] * 7, 2, 32), (0.5, 3.0)),
        ("n = 7, distinct gains", PIDGains(kp, ki, 2, 20), (0.5, 3.0)),
    ]


def _dense_sdps(g: PIDGains, m_lo: float):
    """The three SDPs without the per-joint structure: one cvxpy problem each, dense."""
    import cvxpy as cp

    n = g.n
    T = dense_T(g.kp, g.ki)
    KP, KI, eye = np.diag(g.kp), np.diag(g.ki), np.eye(n)
    H = np.hstack([KI, KP, eye])
    D = np.diag(np.concatenate([g.ki ** 2, g.kp ** 2 - 2 * g.ki, np.ones(n)]))
    diss = np.block([[g.alpha * (H.T @ H + D), -H.T], [-H, eye / g.alpha0]])
    Bd = np.diag([g.alpha1] * (3 * n) + [0.0] * n)
    P = dense_P(g.kp, g.ki, g.alpha, m_lo * eye)
    problems = []
    for A, B in ((T, np.eye(3 * n)), (diss, Bd), (P, np.eye(3 * n))):
        Ap = cp.Parameter(A.shape, symmetric=True)
        t = cp.Variable()
        prob = cp.Problem(cp.Maximize(t), [Ap - t * B >> 0])
        Ap.value = A
        problems.append(prob)
    return problems


def _ms(x: float) -> str:
    return f"{1e3 * x:.2f}"


def run() -> dict:
    import warnings

    import cvxpy as cp

    # the dense baselines' inaccurate statuses are reported in the table instead
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")

    rows = []
    full_times = {}
    for label, g, inertia in _cases():
        n = g.n
        first = time.perf_counter()
        cert = certify(g, inertia_bounds=inertia, inertia_certified=True)
        first = time.perf_counter() - first
        # no model here: the closed-loop certificate is benchmarked apart (closed_loop_table)
        bad = [f for f in cert.failures() if not f.startswith("closed-loop certificate not")]
        if bad:
            raise RuntimeError(f"{label}: certificate does not hold: {bad}")

        t_np = _median_time(lambda g=g: lambda_min_T(g.kp, g.ki), 200)
        T = dense_T(g.kp, g.ki)
        t_dense = _median_time(lambda T=T: np.linalg.eigvalsh(T)[0], 200)

        runs = [certify(g, inertia_bounds=inertia, inertia_certified=True) for _ in range(5)]
        t_sdp = min(r.timings["sdp"] for r in runs)
        t_exact = min(r.timings["exact"] for r in runs)
        t_peak = min(r.timings["peak"] for r in runs)
        t_full = _median_time(lambda g=g, inertia=inertia: certify(
            g, inertia_bounds=inertia, inertia_certified=True), 5)
        full_times[label] = t_full

        dense = _dense_sdps(g, inertia[0])
        for prob in dense:
            prob.solve(solver=cp.CLARABEL, warm_start=False, **CLARABEL_TIGHT)  # compile once

        def solve_dense(dense=dense):
            for prob in dense:
                prob.solve(solver=cp.CLARABEL, warm_start=False, **CLARABEL_TIGHT)

        t_dense_sdp = _median_time(solve_dense, 5)
        dense_status = "/".join("ok" if p.status == cp.OPTIMAL else "inacc." for p in dense)

        lam = Fraction(cert.lambda_min_T_interval[0])
        blocks = [t_block(Fraction(p), Fraction(i)) for p, i in zip(g.kp, g.ki, strict=True)]
        shifted = [[[b[r][c] - (lam if r == c else 0) for c in range(3)] for r in range(3)]
                   for b in blocks]
        dense_fr = [[Fraction(v) for v in row] for row in T]
        dense_shift = [[dense_fr[r][c] - (lam if r == c else 0) for c in range(3 * n)]
                       for r in range(3 * n)]
        t_ldl_blocks = _median_time(lambda s=shifted: [ldl_psd(b) for b in s], 20)
        t_ldl_dense = _median_time(lambda d=dense_shift: ldl_psd(d), 5)
        if not ldl_psd(dense_shift).psd:
            raise RuntimeError("dense exact check disagrees with the block one")

        rows.append([
            label,
            f"{1e6 * t_np:.0f} us / {1e6 * t_dense:.0f} us ({t_dense / t_np:.1f}x)",
            f"{_ms(t_sdp)} / {_ms(t_dense_sdp)} ({t_dense_sdp / max(t_sdp, 1e-12):.2f}x; dense "
            f"status {dense_status})",
            f"{_ms(t_exact)} (T blocks alone {_ms(t_ldl_blocks)} / dense {_ms(t_ldl_dense)}, "
            f"{t_ldl_dense / t_ldl_blocks:.1f}x)",
            _ms(t_peak),
            _ms(t_full),
            _ms(first),
            f"{t_full / 1.0:.2f}",
        ])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    notes = (
        f"1-minute load average at the end of the run: {load:.2f} (2 cores). "
        "Columns: numpy path = lambda_min(T) from per-joint 3x3 blocks / dense 3n x 3n "
        "eigvalsh (ratio dense/blocks); SDP path = the per-block SDPs (a) lambda_min(T), (b) "
        "dissipation rate of (4.24), (c) P(M) > 0 (m_lo form), all three / the same three as "
        "dense single problems (ratio dense/ours; their statuses a/b/c); exact = all rational "
        "re-checks of certify() (in parentheses the LDL^T of "
        "T - tI on the blocks / on the dense matrix); peak = sound ||x||_inf bounds (level set "
        "and SDP line search, 18 conic solves of 3 blocks per distinct joint). All times in ms "
        "unless marked. Target (issue 3): full certificate for n = 7 under 1 s; the last "
        "column is full-certify time / 1 s. 'first call' includes building the cvxpy problems "
        "(cvxpy import excluded)."
    )
    notes += "\n\n" + closed_loop_table()
    return {
        "title": "certify(): per-joint structure vs dense matrices",
        "columns": ["case", "numpy path: blocks / dense", "SDP path (ms): ours / dense",
                    "exact re-check (ms)", "peak bounds (ms)", "full certify (ms)",
                    "first call (ms)", "fraction of 1 s target"],
        "rows": rows,
        "notes": notes,
    }


def closed_loop_cases(names: list[str] | None = None) -> list[tuple]:
    """(label, model, gains, reference, disturbance bound, extra keywords) of the table's rows
    (``names``: only the rows whose key is listed: paper32, shipped, arm7, planar7, chain7)."""
    import math

    import elgain_opt as eo
    from elgain_opt.certify.certificate import PAPER_REFERENCE
    from elgain_opt.model.chain import chain_model
    from elgain_opt.simulate.signals import ExpressionReference

    examples = Path(__file__).resolve().parents[1] / "examples"
    D = 0.5 * math.sqrt(2) * (1 + 1e-12)
    rows = {
        "paper32": lambda: ("paper_2dof (2), paper gains alpha1 = 32", eo.load_model("paper_2dof"),
                            ([15, 15], [15, 15], 2, 32), PAPER_REFERENCE, D, {}),
        "shipped": lambda: ("paper_2dof (2), shipped design gains", eo.load_model("paper_2dof"),
                            ([100, 100], [23.67, 23.67], 2, 27.16), PAPER_REFERENCE, D, {}),
        "arm7": lambda: ("arm7.urdf (7), armature 0.3, regulation",
                         eo.load_model(str(examples / "arm7.urdf"), armature=0.3),
                         ([20] * 7, [5] * 7, 2, 60), None, 0.5, {}),
        "planar7": lambda: ("planar_7link (7), rotor 5, regulation",
                            eo.robots.planar_arm([1.0] * 7, [0.3] * 7, rotor_inertias=[5.0] * 7),
                            ([20] * 7, [5] * 7, 2, 60), None, 0.5, {}),
        "chain7": lambda: ("arm7.urdf chain (7), armature 3, sinusoid, 8 s",
                           chain_model(eo.load_model(str(examples / "arm7.urdf"),
                                                     armature=[3.0] * 7).chain, lazy=True),
                           ([20] * 7, [20] * 7, 1, 60),
                           ExpressionReference(["0.1*sin(0.5*t)", "0.6", "0", "-1.0", "0",
                                                "0.5", "0"]), 0.5, {"horizon": 8.0}),
    }
    return [(key, *rows[key]()) for key in (names or list(rows))]


def _fresh_first_call(key: str) -> float:
    """The row's first certificate in a fresh interpreter (model built before the clock)."""
    code = ("import os, sys, time; os.environ['ELGAIN_CERT_CACHE'] = '0'; "
            f"sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            "import bench_certify as b; "
            "from elgain_opt.certify.closed_loop import closed_loop_certificate; "
            "import elgain_opt as eo; "
            f"_, _, m, g, ref, db, kw = b.closed_loop_cases([{key!r}])[0]; "
            "t0 = time.perf_counter(); "
            "closed_loop_certificate(eo.PIDGains(*g), m, reference=ref, disturbance_bound=db, "
            "dt=1e-3, **kw); print(time.perf_counter() - t0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "ELGAIN_CERT_CACHE": "0"})
    return float(out.stdout.strip().splitlines()[-1])


def closed_loop_table() -> str:
    """The closed-loop certificate: time (first call / again) and tightness.

    Tightness = the a priori ||x||_inf bound / the simulated peak of a noise-free run (16 s,
    the README disturbance (0.5 sin t, 0.5 sin 2t), sup|d|_2 <= 0.7072, 1 ms zero-order hold)
    on the paper's reference; the n = 7 regulation rows certify regulation anywhere in the
    ranges with |d|_2 <= 0.5; the 7-joint chain row is the proved case of
    tests/certify/test_closed_loop_chain.py (arm7.urdf with 3 kg m^2 armature as a numeric-only
    chain, a slow sinusoid about a bent pose, |d|_2 <= 0.5, 8 s horizon). Run with
    ELGAIN_CERT_CACHE=0 (the disk cache of certificates would answer "again"); CPU is
    ``time.process_time`` (the machine is shared: wall includes waiting for a core). For the
    n = 7 rows also the first call in a fresh interpreter (the model built before the clock
    starts; imports excluded), what issue 13's 2 s target is about.
    """
    import elgain_opt as eo
    from elgain_opt.certify.closed_loop import closed_loop_certificate
    from elgain_opt.numeric.cache import clear_cache

    lines = ["| case | status | method | first call (s) | first call, fresh process (s) | "
             "again (s) | again, CPU (s) | a priori x_inf | simulated x_inf | "
             "bound / simulated |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for key, label, model, gains, ref, dbound, extra in closed_loop_cases():
        g = eo.PIDGains(*gains)
        clear_cache(memory=True, disk=False)
        t0 = time.perf_counter()
        kw = dict(reference=ref, disturbance_bound=dbound, dt=1e-3, **extra)
        c = closed_loop_certificate(g, model, **kw)
        first = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), time.process_time()
        closed_loop_certificate(g, model, **kw)
        again, again_cpu = time.perf_counter() - t0, time.process_time() - c0
        fresh = f"{_fresh_first_call(key):.2f}" if model.n == 7 else "-"
        sim = ratio = "-"
        if c.bounds is not None and ref is not None and key != "chain7":
            run = eo.simulate(model, g, "paper", duration=16.0, dt=1e-3,
                              disturbance=["0.5*sin(t)", "0.5*sin(2*t)"], bounds=False)
            sim = f"{run.metrics['x_inf']:.4f}"
            ratio = f"{c.bounds.x_inf / run.metrics['x_inf']:.1f}"
        xb = "-" if c.bounds is None else f"{c.bounds.x_inf:.4f}"
        status = c.status.value + ("" if c.bounds is not None else f" ({c.failed[:60]})")
        lines.append(f"| {label} | {status} | {c.method} | {first:.2f} | {fresh} | "
                     f"{again:.2f} | {again_cpu:.2f} | {xb} | {sim} | {ratio} |")
    return ("Closed-loop certificate (issue 13): time at n = 2 and n = 7 and tightness "
            "(targets: under 2 s at n = 7; a priori bound within 10x of the simulated peak on "
            "the noise-free paper scenario at alpha1 = 32). 'first call' builds the model's "
            "interval forms and the reference's bounds in this process (after the rows "
            "before it); 'fresh process' is the same call as the first thing a new "
            "interpreter does after building the model; 'again' is the same call with those "
            "cached.\n\n" + "\n".join(lines))


if __name__ == "__main__":
    print(markdown(run()))
