"""design(): solve time per objective for the paper's 2-DOF arm and a 7-link planar arm.

Specifications:

* 2-DOF: the shipped ``examples/paper_2dof.toml`` (the paper's arm and reference over 8 s,
  1 ms, velocity noise std sqrt(5e-3), limits 40 N m and 14 N m per period, the reproduction's
  disturbance);
* 7-link: :func:`elgain_opt.model.robots.planar_arm` with bench_dynamics' ARM7 parameters (masses,
  lengths, reflected rotor inertias), built in code: references q_d,i = 0.3 (1 - cos(w_i t)),
  w_i = 0.5 + 0.1 i rad/s (zero initial velocity), 8 s at 1 ms, the same noise, torque limits
  1.3 x (what the reference needs) + 5 N m, torque-rate limit 14 N m per period.

Columns: "solve" is the objective's own NLP (model, IPOPT; for ``paper`` and ``bound`` the
fixed-point step with one noise-free simulation included; for ``tracking`` the simulation-in-
the-loop NLP, with the compiled tracking function already in the disk cache -- its cold compile
is in the notes); "design" is the whole ``design()`` call (torque model, every solve,
validation run, certificate with SDPs and exact re-checks). Targets (issue 6): paper < 1 s for 2
joints and < 5 s for 7, tracking < 60 s for 2 joints.

Baselines measured in the same run, on the same constraints:

* ``paper``: scipy SLSQP over the same log variables with lambda_min(T) from numpy's
  ``eigvalsh`` and finite-difference gradients (what one writes without the exact minor
  formulation and CasADi's derivatives);
* ``tracking``: scipy Nelder-Mead (derivative-free) on the true simulated ||x||_inf with a
  penalty for broken limits, from the same start, 400 simulations of the compiled horizon;
* quality: the paper's hand-picked gains (K_P = K_I = 15 I, alpha1 = 32) on the same validation
  run (2-DOF).
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _table import markdown
from _timing import best_of

from elgain_opt.certify.joint_blocks import stack, t_block
from elgain_opt.design.bound_nlp import solve_bound
from elgain_opt.design.gain_design import PAPER_HAND_PICKED, design
from elgain_opt.design.paper_nlp import solve_paper
from elgain_opt.design.problem import prepare, refine_load
from elgain_opt.design.spec import PerformanceSpec
from elgain_opt.design.tracking_nlp import _Tracker
from elgain_opt.design.validation import validate
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import planar_arm

ARM7 = {
    "masses": [4.0, 3.5, 3.0, 2.5, 2.0, 1.5, 1.0],
    "lengths": [0.40, 0.35, 0.30, 0.30, 0.25, 0.20, 0.15],
    "rotor_inertias": [0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.02],
}


def arm7_spec():
    model = planar_arm(ARM7["masses"], ARM7["lengths"], rotor_inertias=ARM7["rotor_inertias"],
                       name="planar_7link")
    refs = tuple(f"0.3*(1 - cos({0.5 + 0.1 * i:g}*t))" for i in range(7))
    base = PerformanceSpec(model="planar_7link", reference=refs, duration=8.0, period=1e-3,
                           alpha0=2.0, velocity_noise_std=math.sqrt(5e-3), noise_seed=0,
                           kp_bounds=(1.0, 100.0), ki_bounds=(0.1, 1000.0),
                           alpha1_bounds=(0.1, 500.0), name="planar_7link")
    need = prepare(base, model=model).load.peak
    limits = tuple(float(round(1.3 * v + 5.0)) for v in need)
    spec = PerformanceSpec(**{**base.__dict__, "torque_limit": limits,
                              "torque_rate_limit": (14.0,)})
    return spec, model


def paper_fixed_point(p):
    sol = solve_paper(p)
    return solve_paper(refine_load(p, sol.gains))


def slsqp_paper(p):
    """Baseline: the paper objective with scipy SLSQP, numpy eigvalsh, finite differences."""
    from scipy.optimize import minimize

    n, s = p.n, p.spec
    margin = max(s.margin, 1e-9)

    def split(x):
        return np.exp(x[:n]), np.exp(x[n:2 * n]), math.exp(x[2 * n])

    def f(x):
        kp, ki, a1 = split(x)
        lam = np.linalg.eigvalsh(stack(t_block, kp, ki))[:, 0].min()
        return -(math.log(a1) + math.log(max(lam, 1e-300)))

    def g(x):
        kp, ki, a1 = split(x)
        alpha = s.alpha0 + a1
        out = list(2 * x[:n] - x[n:2 * n] - math.log(2 + margin))
        out += list(math.log(alpha) + x[:n] - x[n:2 * n]
                    - math.log(p.stability_factor * p.m_hi))
        for i in range(n):
            for S, std in ((p.S_tau[i], p.noise.torque_std), (p.S_rate[i], p.noise.rate_std)):
                if math.isfinite(S):
                    out.append(math.log(S) - math.log(std(alpha, kp[i], ki[i])))
        return np.array(out)

    x0 = np.array([math.log(15.0)] * n + [math.log(15.0)] * n + [0.0])
    a1_hi = min(s.alpha1_bounds[1], p.alpha_max_sampling - s.alpha0)
    bounds = [(math.log(s.kp_bounds[0]), math.log(s.kp_bounds[1]))] * n + \
        [(math.log(s.ki_bounds[0]), math.log(s.ki_bounds[1]))] * n + \
        [(math.log(s.alpha1_bounds[0]), math.log(a1_hi))]
    res = minimize(f, x0, method="SLSQP", bounds=bounds,
                   constraints=[{"type": "ineq", "fun": g}], options={"maxiter": 500})
    kp, ki, a1 = split(res.x)
    lam = np.linalg.eigvalsh(stack(t_block, kp, ki))[:, 0].min()
    return a1 * lam, bool(res.success)


def nelder_mead_tracking(p, start, evals: int = 400):
    """Baseline: derivative-free minimisation of the true simulated ||x||_inf."""
    from scipy.optimize import minimize

    tr = _Tracker.__new__(_Tracker)  # only the compiled evaluator is needed
    from elgain_opt.simulate.horizon import build_horizon

    s = p.spec
    tr.p = p
    tr.rows = ["eps", "e", "edot"]
    tr.hz = build_horizon(p.model, "pid", s.duration, s.period, outputs="series",
                          compiled="auto")
    tr.r = tr.hz.signal_samples(p.reference, p.disturbance)
    tr.noise = tr.hz.noise_samples(s.velocity_noise_std, s.position_noise_std, s.noise_seed)
    n = p.n
    margin = max(s.margin, 1e-9)

    def cost(x):
        kp, ki = np.exp(x[:n]), np.exp(x[n:2 * n])
        a1 = math.exp(x[2 * n])
        pen = 0.0
        pen += np.maximum(0, (2 + margin) * ki / (kp * kp) - 1).sum()
        alpha = s.alpha0 + a1
        pen += np.maximum(0, p.stability_factor * p.m_hi * ki / (alpha * kp) - 1).sum()
        for i in range(n):
            pen += max(0.0, float(p.noise.rate_std(alpha, kp[i], ki[i])) / p.S_rate[i] - 1)
            pen += max(0.0, float(p.noise.torque_std(alpha, kp[i], ki[i])) / p.S_tau[i] - 1)
        box = np.all(kp >= s.kp_bounds[0]) and np.all(kp <= s.kp_bounds[1] * (1 + 1e-12))
        if pen > 1e-6 or not box:  # IPOPT meets constraints to ~1e-8
            return 1e3 + pen
        ev = tr.evaluate(PIDGains(kp, ki, s.alpha0, a1))
        if not ev["finite"]:
            return 1e3
        over = np.maximum(0, ev["per"]["tau"] - p.torque_limit).sum() + \
            np.maximum(0, ev["per"]["dtau"] - p.rate_limit).sum()
        return ev["metric"] + 10 * over

    x0 = np.array([*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)])
    t0 = time.perf_counter()
    res = minimize(cost, x0, method="Nelder-Mead", options={"maxfev": evals, "xatol": 1e-6,
                                                            "fatol": 1e-9})
    return time.perf_counter() - t0, float(res.fun)


def run() -> dict:
    rows = []
    notes = []
    cases = [("paper_2dof (2)", PerformanceSpec.from_toml(), None), ("planar_7link (7)",
                                                                     *arm7_spec())]
    for label, spec, model in cases:
        p = prepare(spec, model=model)
        # ---- paper
        t_paper, sol = best_of(lambda p=p: paper_fixed_point(p))
        t_single, sol_one = best_of(lambda p=p: solve_paper(p))
        t_slsqp, (obj_slsqp, ok_slsqp) = best_of(lambda p=p: slsqp_paper(p))
        t_design, d = best_of(lambda spec=spec, model=model:
                              design(spec, objective="paper", model=model), repeat=2)
        target = 1.0 if p.n == 2 else 5.0
        rows.append([label, "paper", f"{t_paper:.3f}", f"{t_design:.2f}",
                     f"< {target:g} s: {'met' if t_paper < target else 'MISSED'}",
                     f"{sol.objective:.5g}", f"{d.validation['x_inf']:.4g}",
                     d.validation["all_limits_met"],
                     f"one IPOPT solve (incl. building the NLP) {t_single:.3f} s vs SLSQP + "
                     f"eigvalsh {t_slsqp:.3f} s (ratio SLSQP/ours {t_slsqp / t_single:.2f}), "
                     f"objective {sol_one.objective:.5g} vs {obj_slsqp:.5g}"
                     f"{'' if ok_slsqp else ' (SLSQP not converged)'}"])
        # ---- bound
        t_bound, bsol = best_of(lambda p=p, g=sol.gains: solve_bound(
            refine_load(p, solve_bound(p, start=g).gains), start=g))
        t_design_b, db = best_of(lambda spec=spec, model=model:
                                 design(spec, objective="bound", model=model), repeat=1)
        rows.append([label, "bound", f"{t_bound:.3f}", f"{t_design_b:.2f}", "--",
                     f"{bsol.objective:.5g}", f"{db.validation['x_inf']:.4g}",
                     db.validation["all_limits_met"], "--"])
        # ---- tracking: the whole design() (paper stage, tracking NLP, validation, back-off)
        runs = 2 if p.n == 2 else 1  # 2-DOF: the second run finds the compiled NLP cached
        dts = []
        for _ in range(runs):
            t0 = time.perf_counter()
            dt_ = design(spec, objective="tracking", model=model)
            dts.append(time.perf_counter() - t0)
        sol_t = dt_.solution
        t_track = sol_t["time"]
        nm_time, nm_val = nelder_mead_tracking(dt_.problem, d.gains)
        extra = (f"Nelder-Mead, 400 sims: {nm_time:.2f} s, sim. ||x||_inf {nm_val:.4g} (ours "
                 f"{sol_t['objective']:.4g}, same seed)")
        if p.n == 2:
            hp = PAPER_HAND_PICKED
            g_hp = PIDGains([hp["kp"]] * 2, [hp["ki"]] * 2, hp["alpha0"], hp["alpha1"])
            val_hp = validate(dt_.problem, g_hp).metrics
            ratio = dt_.validation["x_inf"] / val_hp["x_inf"]
            extra += (f"; hand-picked gains: ||x||_inf {val_hp['x_inf']:.4g} on the same "
                      f"validation run, ratio {ratio:.2f} (check <= 0.75: "
                      f"{'met' if ratio <= 0.75 else 'MISSED'})")
        target = ("< 60 s: " + ("met" if t_track < 60 else "MISSED")) if p.n == 2 else "--"
        rows.append([label, "tracking", f"{t_track:.2f}", " / ".join(f"{v:.1f}" for v in dts),
                     target, f"{sol_t['objective']:.5g}", f"{dt_.validation['x_inf']:.4g}",
                     dt_.validation["all_limits_met"], extra])
        notes.append(f"{label}: tracking IPOPT iterations {sol_t['iterations']}, back-off "
                     f"steps {len(dt_.backoff)}, design times "
                     + ("cold / warm compile cache" if runs == 2 else "cold compile cache")
                     + f"; paper stage validation ||x||_inf {d.validation['x_inf']:.4g}.")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    notes.append(f"Times: best of 3 (paper, bound solves), best of 2 (paper design); load average "
                 f"{load:.2f} on {os.cpu_count()} cores. 'objective': alpha1 lambda_min(T) "
                 "(paper), the level-set bound on ||x||_inf at the modelled W (bound), the "
                 "simulated ||x||_inf on the design noise seed (tracking). ||x||_inf: "
                 "validation run (seed + 1). The SLSQP baseline solves the paper NLP once; our "
                 "'solve' includes the second solve after the noise-free simulation.")
    return {"title": "design(): solve time per objective (2-DOF paper arm, 7-link planar arm)",
            "columns": ["model (joints)", "objective", "solve [s]", "design [s]", "target",
                        "objective value", "validation ||x||_inf", "limits met",
                        "baseline / comparison"],
            "rows": rows, "notes": " ".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
