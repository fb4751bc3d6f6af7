"""design(): solve time per objective for the paper's 2-DOF arm and a 7-link planar arm.

Specifications:

* 2-DOF: the shipped ``examples/paper_2dof.toml`` (the paper's arm and reference over 8 s,
  1 ms, velocity noise std sqrt(5e-3), limits 40 N m and 14 N m per period, the reproduction's
  disturbance);
* 7-link: :func:`elgain_opt.model.robots.planar_arm` with bench_dynamics' ARM7 parameters (masses,
  lengths, reflected rotor inertias), built in code: references q_d,i = 0.3 (1 - cos(w_i t)),
  w_i = 0.5 + 0.1 i rad/s (zero initial velocity), 8 s at 1 ms, the same noise, torque limits
  1.3 x (what the reference needs) + 5 N m, torque-rate limit 14 N m per period.

Columns: "solve" is the objective's own solver (model NLPs: IPOPT, for ``paper`` and ``bound``
the fixed-point step with one noise-free simulation included; ``tracking``: the trust-region SLP
over its design runs, compiled code in the disk cache); "design" is the whole ``design()`` call
(torque model, every solve, the 20 validation runs over T_v = 2 x duration, certificate with
SDPs and exact re-checks), cold / warm compile cache for ``tracking``. Targets: paper < 1 s for 2
joints and < 5 s for 7 (issue 6); tracking under 2 s on the paper arm and 10 s on the 7-link
arm, warm cache (issue 15).

Baselines measured in the same run, on the same constraints:

* ``paper``: scipy SLSQP over the same log variables with lambda_min(T) from numpy's
  ``eigvalsh`` and finite-difference gradients (what one writes without the exact minor
  formulation and CasADi's derivatives);
* ``tracking``: scipy Nelder-Mead (derivative-free) on the same objective (the mean true peak
  over the same design runs) with the shared constraints as a penalty, from the same start,
  given the same number of simulations as our SLP used; both judged out of sample (fresh seeds
  at T_v and 2 T_v), beside the ``paper`` gains;
* the cost of a forward difference (one simulation) against one forward-mode derivative
  direction of the same compiled horizon (2-DOF);
* quality: the paper's hand-picked gains (K_P = K_I = 15 I, alpha1 = 32) on the same validation
  runs (2-DOF).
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
from _timing import best_of, per_call

from elgain_opt.certify.joint_blocks import stack, t_block
from elgain_opt.design.bound_nlp import solve_bound
from elgain_opt.design.gain_design import PAPER_HAND_PICKED, design
from elgain_opt.design.paper_nlp import solve_paper
from elgain_opt.design.problem import prepare, refine_load
from elgain_opt.design.result import DesignNotAccepted
from elgain_opt.design.spec import PerformanceSpec
from elgain_opt.design.validation import validate
from elgain_opt.design.validation_plan import ValidationPlan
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
                    out.append(math.log(S) - math.log(std(alpha, kp[i], ki[i], i)))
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


def out_of_sample(p, gains, factors=(2, 4), runs: int = 20, first_seed: int = 500):
    """||x||_inf over fresh seeds (none a design or the validation used) at each horizon
    factor: (worst, median) per factor, and whether every run met every actuator limit."""
    from elgain_opt.design.validation import reseeded, run_scenarios

    out = {}
    for f in factors:
        pf = prepare(p.spec, model=p.model, inertia=p.inertia,
                     plan=ValidationPlan(horizon_factor=f))
        scen = reseeded(pf, [first_seed + k for k in range(runs)])
        peaks = run_scenarios(pf, gains, scen)
        xs = [r.x_inf for r in peaks]
        met = all(max(r.per_joint["tau"][i] - pf.torque_limit[i],
                      r.per_joint["dtau"][i] - pf.rate_limit[i]) <= 0
                  for r in peaks for i in range(pf.n))
        out[pf.horizon] = (max(xs), float(np.median(xs)), met)
    return out


def fmt_oos(o) -> str:
    return "; ".join(f"{T:g} s: {w:.4g} / {m:.4g}{'' if ok else ' (limit broken)'}"
                     for T, (w, m, ok) in o.items())


def nelder_mead_tracking(p, start, sol_t):
    """Baseline: Nelder-Mead (derivative-free) on the same objective as ``tracking`` (the mean
    true peak over the same design runs), with the same shared constraints as a penalty
    (torque model at the start's a_k), given the same number of simulations."""
    import casadi as ca
    from scipy.optimize import minimize

    from elgain_opt.design.nlp import GainVariables
    from elgain_opt.design.tracking_slp import DesignRuns

    runs = DesignRuns(p, sol_t["design_seeds"], "x")
    gv = GainVariables(p, extra=0)
    gv.shared()
    shared = ca.Function("shared", [gv.x], [ca.vertcat(*gv.g.exprs)])
    lb, ub = np.array(gv.g.lb), np.array(gv.g.ub)
    lbx, ubx = np.array(gv.lbx), np.array(gv.ubx)
    budget = sol_t["simulations"]
    per_eval = len(runs.noises)
    best = [math.inf, None]

    def cost(theta):
        g = np.asarray(shared(theta)).ravel()
        viol = float(np.maximum(lb - g, 0).sum() + np.maximum(g - ub, 0).sum()
                     + np.maximum(lbx - theta, 0).sum() + np.maximum(theta - ubx, 0).sum())
        if viol > 1e-9:
            return 1.0 + viol  # infeasible: no simulation spent
        if runs.simulations + per_eval > budget:
            return best[0] + 1.0
        f = float(np.mean([np.abs(X).max() for X in runs.states(theta)]))
        if f < best[0]:
            best[:] = [f, theta.copy()]
        return f

    x0 = np.array([*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)])
    t0 = time.perf_counter()
    minimize(cost, x0, method="Nelder-Mead",
             options={"maxfev": 20 * budget, "xatol": 1e-8, "fatol": 1e-12})
    elapsed = time.perf_counter() - t0
    theta = best[1] if best[1] is not None else x0
    n = p.n
    gains = PIDGains(np.exp(theta[:n]), np.exp(theta[n:2 * n]), p.spec.alpha0,
                     math.exp(theta[2 * n]))
    return elapsed, best[0], gains, runs.simulations


def derivative_cost(p, gains, repeat: int = 3):
    """One simulation over T_v against one forward-derivative direction of the same compiled
    horizon (CasADi's forward mode, generated and compiled): what a forward difference costs
    (one simulation per gain) against forward sensitivities."""
    from elgain_opt.simulate.horizon import build_horizon

    hz = build_horizon(p.model, "pid", p.horizon, p.spec.period, outputs="series",
                       compiled=True, derivatives=True)
    r = hz.signal_samples(p.reference, p.disturbance)
    args = {"r": r, "kp": gains.kp, "ki": gains.ki, "alpha": np.array([gains.alpha])}
    t_sim = per_call(lambda: hz.evaluate(**args), 1, repeat)
    F = hz.function
    fwd = F.forward(1)
    base = [hz.start_state(r), r.T, np.zeros((2 * p.n, hz.steps)), gains.kp, gains.ki,
            np.array([gains.alpha])]
    nominal = F(*base)
    seeds = [np.zeros(F.size_in(i)) for i in range(F.n_in())]
    seeds[3] = np.eye(p.n)[0]
    t_call = per_call(lambda: F(*base), 1, repeat)  # the DM call's own overhead, subtracted
    t_fwd = per_call(lambda: fwd(*base, *nominal, *seeds), 1, repeat)
    return t_sim, t_fwd - t_call + t_sim


def accepted(spec, **kw):
    """design(), or the validated gains of a design not accepted (its loop not proved: the
    7-link arm), for timing and comparison."""
    try:
        return design(spec, **kw)
    except DesignNotAccepted as exc:
        return exc.design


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
                              accepted(spec, objective="paper", model=model), repeat=2)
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
                                 accepted(spec, objective="bound", model=model), repeat=1)
        rows.append([label, "bound", f"{t_bound:.3f}", f"{t_design_b:.2f}", "--",
                     f"{bsol.objective:.5g}", f"{db.validation['x_inf']:.4g}",
                     db.validation["all_limits_met"], "--"])
        # ---- tracking: the whole design() twice (the second finds the compiled code cached)
        dts = []
        for _ in range(2):
            t0 = time.perf_counter()
            dt_ = accepted(spec, objective="tracking", model=model)
            dts.append(time.perf_counter() - t0)
        sol_t = dt_.solution
        t_track = sol_t["time"]
        start = PIDGains(**{k: sol_t["paper_start"]["gains"][k]
                            for k in ("kp", "ki", "alpha0", "alpha1")})
        nm_time, nm_val, nm_gains, nm_sims = nelder_mead_tracking(dt_.problem, start, sol_t)
        oos_paper = out_of_sample(dt_.problem, d.gains)
        oos_track = out_of_sample(dt_.problem, dt_.gains)
        oos_nm = out_of_sample(dt_.problem, nm_gains)
        target_s = 2.0 if p.n == 2 else 10.0
        extra = (f"{sol_t['simulations']} simulations; Nelder-Mead, the same "
                 f"{nm_sims} simulations: {nm_time:.2f} s, design-run objective "
                 f"{nm_val:.4g} (ours {sol_t['objective']:.4g}); out of sample, ||x||_inf "
                 f"worst / median of 20 fresh seeds -- tracking {fmt_oos(oos_track)}; "
                 f"Nelder-Mead {fmt_oos(oos_nm)}; paper {fmt_oos(oos_paper)}")
        if p.n == 2:
            hp = PAPER_HAND_PICKED
            g_hp = PIDGains([hp["kp"]] * 2, [hp["ki"]] * 2, hp["alpha0"], hp["alpha1"])
            val_hp = validate(dt_.problem, g_hp)
            ratio = dt_.validation["x_inf"] / val_hp.metrics["x_inf"]
            extra += (f"; hand-picked gains: worst ||x||_inf {val_hp.metrics['x_inf']:.4g} "
                      f"on the same validation runs (limits met: {val_hp.all_limits_met}), "
                      f"ratio {ratio:.2f}")
            t_sim, t_fwd = derivative_cost(dt_.problem, dt_.gains)
            notes.append(f"Sensitivities ({label}, {dt_.problem.horizon:g} s): one simulation "
                         f"{t_sim * 1e3:.1f} ms, one forward-mode derivative direction of the "
                         f"same compiled horizon {t_fwd * 1e3:.1f} ms ({t_fwd / t_sim:.1f} "
                         "simulations): a forward difference per gain costs one simulation.")
        rows.append([label, "tracking", f"{t_track:.2f}", " / ".join(f"{v:.1f}" for v in dts),
                     f"< {target_s:g} s: {'met' if t_track < target_s else 'MISSED'}",
                     f"{sol_t['objective']:.5g}", f"{dt_.validation['x_inf']:.4g}",
                     dt_.validation["all_limits_met"], extra])
        notes.append(f"{label}: tracking {sol_t['iterations']} LPs, back-off steps "
                     f"{len(dt_.backoff)}, design times cold / warm compile cache; paper "
                     f"design's validation ||x||_inf {d.validation['x_inf']:.4g}.")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    notes.append(f"Times: best of 3 (paper, bound solves), best of 2 (paper design); load average "
                 f"{load:.2f} on {os.cpu_count()} cores. 'objective': alpha1 lambda_min(T) "
                 "(paper), the level-set bound on ||x||_inf at the modelled W (bound), the mean "
                 "simulated ||x||_inf of the design runs (tracking: noise-free and one design "
                 "seed over T_v). 'validation ||x||_inf': the worst of the 20 validation runs "
                 "(fresh seeds, T_v = 2 x duration). Out of sample: 20 more fresh seeds at T_v "
                 "and at 2 T_v. The SLSQP baseline solves the paper NLP once; our 'solve' "
                 "includes the second solve after the noise-free simulation.")
    return {"title": "design(): solve time per objective (2-DOF paper arm, 7-link planar arm)",
            "columns": ["model (joints)", "objective", "solve [s]", "design [s]", "target",
                        "objective value", "validation ||x||_inf", "limits met",
                        "baseline / comparison"],
            "rows": rows, "notes": " ".join(notes)}


#: The former ``tracking`` formulation's result on the shipped example (IPOPT on a log-sum-exp
#: surrogate of one 8-s run on noise seed 0, before out-of-sample validation): its gains, for
#: comparison only.
FORMER_TRACKING = PIDGains([100.0, 100.0], [31.0032, 4.56546], 2.0, 27.1555)


def generalisation() -> dict:
    """In- and out-of-sample ||x||_inf on the shipped example (no timings: deterministic)."""
    spec = PerformanceSpec.from_toml()
    paper = design(spec, objective="paper")
    tracking = design(spec, objective="tracking")
    p, sol_t = tracking.problem, tracking.solution
    start = PIDGains(**{k: sol_t["paper_start"]["gains"][k]
                        for k in ("kp", "ki", "alpha0", "alpha1")})
    _, _, nm_gains, nm_sims = nelder_mead_tracking(p, start, sol_t)
    from elgain_opt.design.tracking_slp import DesignRuns

    runs = DesignRuns(p, sol_t["design_seeds"], "x")

    def in_sample(g):
        th = np.r_[np.log(g.kp), np.log(g.ki), math.log(g.alpha1)]
        return float(np.mean([np.abs(X).max() for X in runs.states(th)]))

    rows = []
    own = sol_t.get("tracked")
    cases = [("paper", paper.gains), ("tracking (returned)", tracking.gains)]
    if own is not None:
        cases.append(("tracking's own optimum (validated worse: not returned)",
                      PIDGains(**{k: own["gains"][k] for k in ("kp", "ki", "alpha0", "alpha1")})))
    cases += [(f"Nelder-Mead ({nm_sims} simulations, as tracking)", nm_gains),
              ("former tracking (8 s, one seed; not validated)", FORMER_TRACKING)]
    for label, g in cases:
        val = validate(p, g)
        o = out_of_sample(p, g, factors=(4,))
        (w32, m32, ok32), = o.values()
        rows.append([label, f"{in_sample(g):.4f}", f"{val.metrics['x_inf']:.4f}",
                     f"{float(np.median([r.x_inf for r in val.runs])):.4f}",
                     str(val.all_limits_met), f"{w32:.4f}", f"{m32:.4f}", str(ok32)])
    return {"title": "tracking in and out of sample (shipped example)",
            "columns": ["gains", "in sample: mean of the design runs (16 s)",
                        "validation worst (20 fresh seeds, 16 s)", "validation median",
                        "limits met", "worst, 20 more fresh seeds, 32 s", "median, 32 s",
                        "limits met (32 s)"],
            "rows": rows, "notes": ""}


if __name__ == "__main__":
    print(markdown(generalisation() if "--generalisation" in sys.argv else run()))
