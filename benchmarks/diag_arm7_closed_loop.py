"""Why the closed-loop certificate does not prove arm7_real's design (issue 14): figures.

    python benchmarks/diag_arm7_closed_loop.py [GAINS.json] [--scan]

(default gains: those `elgain design examples/arm7_real.toml` returns). Prints

1. each loop constant the decoupled LMI uses -- structural (every q), the sound box bounds of
   :mod:`elgain_opt.model.chain_bounds` over the reference's box + 0.05 rad, and the largest
   value sampled at 3000 random q in that box (not a bound);
2. the certificate with the sound constants (status, time), and what each of its region
   iterations achieved: the decay rate and the per-joint e and edot bounds of the solve; then
   its first solve (region 0, sound constants) with one group of terms at a time removed --
   the sectors a_e, b, kappa, gravity, M's spread -- down to seven independent linear joints
   (unsound: where the bound goes, to compare with section 4's joint alone); and the
   certificate of the same arm without gravity, with the controller's hold (a bounded input
   nu, |nu| <= alpha dt sup|hdot|, sup|eddot| <= |R| / m_*) and with the continuous law;
3. the certificate with the *sampled* constants substituted (unsound; if even this fails, the
   decoupled form itself -- not the constants -- is what blocks the proof);
4. one joint's LMI (joint 2 alone, its sound inertia interval, no sectors) with and without
   the integrator's initial offset phi(0) = ID(0) / (alpha K_I) and the reference drift U_p
   (both sound, as the certificate uses them), then with its gravity row as a sector (centre
   of G_22's interval +- r, r up to the row's whole spread): the a priori bounds (eps~, e,
   edot) show what the quadratic invariant set must absorb for one joint, where the
   7-joint form (section 2) fails;
5. the inverse dynamics along the reference, sampled every 2 ms (not a bound), against the
   bounds the certificate uses for a chain (structural formulas: U_p = sup|ID'| / (alpha K_I));
6. the spectral radius of the normalised inertia spread N_jk = mu_jk / sqrt(m_c,j m_c,k)
   (mu_jj: half-width of M_jj's interval, mu_jk: |M_jk|; m_c: centre of M_jj), sampled and
   sound: >= 1 means M = diag(m_c) + Delta with Delta bounded entrywise cannot be inverted
   joint by joint, so the decoupled form cannot take a per-joint constant edot term (V0 with
   Finsler's slack, as the vertex form does); and the ratio of the edot bounds that V's
   Pi (x) M part then implies between the heaviest and the lightest joint, sqrt(m_hi / m_lo);
7. the decoupled SDP at region 0 with *both* the sampled constants and the sampled inverse
   dynamics (unsound): its a priori bounds (eps~, e, edot) per joint, and the bound of the
   hold's input nu at that region's edot bound;
8. the smallest eigenvalue over M's entrywise hull on the reference's box (Rohn's vertices),
   sound (16, 128, 512 sub-boxes) and sampled: negative means a coupled form that sees M
   through entrywise intervals cannot work, whatever its LMI (it must keep M's correlation
   over the box); and the same for the polytopes of the chain's first-order Taylor models
   per sub-box plus their remainders, the correlation-keeping description the bounds have;
9. (``--scan`` only) the certificate at the design's K_P for a grid of K_I and alpha1 (each
   joint's K_I the same): whether any nearby gains are proved, and what stops each. A larger
   K_I shrinks the integrator's shift phi = ID / (alpha K_I) and its drift p = phi'; the
   outcomes are not monotone in either gain (each is one SDP's float solution, then its
   exact re-check).
"""

from __future__ import annotations

import itertools
import math
import sys
import time
from dataclasses import replace

import casadi as ca
import numpy as np

import elgain_opt as eo
import elgain_opt.certify.closed_loop as cl
from elgain_opt.certify.reference import reference_bounds
from elgain_opt.design.problem import prepare
from elgain_opt.design.proof import proof_scenario
from elgain_opt.model.properties import LoopConstants, loop_constants

# the design's own gains, in full: rounded to four digits the certificate stops elsewhere
DESIGNED = {"kp": [68.2017664972604, 67.7765011359625, 68.18517958636406, 67.71857502090234,
                   67.78935608013096, 58.92622748090812, 17.65027343446445],
            "ki": [6.875104919901791, 6.868917728258151, 6.8747414320988405, 6.867977827704342,
                   6.869020705988381, 6.733592820314715, 7.311650981263536],
            "alpha0": 1.0, "alpha1": 33.96540647250584}


def sampled_constants(model, box, n_points=3000, seed=0) -> LoopConstants:
    n = model.n
    nm = model.numeric()
    q, v = ca.SX.sym("q", n), ca.SX.sym("v", n)
    M, g, C = nm.fn.M(q), nm.fn.g(q), nm.fn.C(q, v)
    Cs = ca.jacobian(ca.vec(C), v)
    f = ca.Function("f", [q, v], [M, ca.jacobian(g, q), ca.jacobian(ca.vec(M), q), Cs,
                                  ca.jacobian(ca.vec(Cs), q), g])
    rng = np.random.default_rng(seed)
    Mlo, Mhi = np.full((n, n), np.inf), np.full((n, n), -np.inf)
    Glo, Ghi = Mlo.copy(), Mhi.copy()
    fr = np.zeros(4)
    gj = np.zeros(n)
    for _ in range(n_points):
        Mv, Gv, dM, Csv, dCs, gv = (np.array(o) for o in f(rng.uniform(box[:, 0], box[:, 1]),
                                                           np.zeros(n)))
        Mlo, Mhi = np.minimum(Mlo, Mv), np.maximum(Mhi, Mv)
        Glo, Ghi = np.minimum(Glo, Gv), np.maximum(Ghi, Gv)
        fr = np.maximum(fr, [np.linalg.norm(Csv), np.linalg.norm(dM), np.linalg.norm(dCs),
                             np.linalg.norm(Gv)])
        gj = np.maximum(gj, np.abs(gv.ravel()))
    off = np.maximum(np.abs(Mlo), np.abs(Mhi))
    goff = np.maximum(np.abs(Glo), np.abs(Ghi))
    np.fill_diagonal(off, 0)
    np.fill_diagonal(goff, 0)
    arm = tuple(float(j.armature) for j in model.chain.joints)
    return LoopConstants(*fr, tuple(gj), False, True, "SAMPLED (not a bound)",
                         M_diag=tuple((Mlo[i, i], Mhi[i, i]) for i in range(n)),
                         M_off=tuple(map(tuple, off)), M_floor=arm,
                         G_diag=tuple((Glo[i, i], Ghi[i, i]) for i in range(n)),
                         G_off=tuple(map(tuple, goff)), box=tuple(map(tuple, box)))


def main(argv: list[str]) -> None:
    scan = "--scan" in argv
    argv = [a for a in argv if a != "--scan"]
    gains = eo.gains.as_gains(argv[0] if argv else DESIGNED)
    p = prepare(eo.PerformanceSpec.from_toml(eo.example_path("arm7_real.toml")))
    sc = proof_scenario(p)
    model = p.model
    lm = cl._loop_model(model)
    rb = cl._ref_bounds(model, sc.reference, lm, sc.horizon)
    box = np.array(rb.box) + np.array([-0.05, 0.05])
    structural = loop_constants(model)
    t0 = time.perf_counter()
    sound = loop_constants(model, box)
    t_box = time.perf_counter() - t0
    sampled = sampled_constants(model, box)
    print(f"1. constants over the reference box + 0.05 rad (box bounds: {t_box:.2f} s)")
    print(f"   {'':8s} {'structural':>11s} {'box bound':>10s} {'sampled':>9s}")
    for k in ("c_star", "L_M", "L_C", "L_g"):
        print(f"   {k:8s} {getattr(structural, k):11.4g} {getattr(sound, k):10.4g} "
              f"{getattr(sampled, k):9.4g}")
    for k in range(model.n):
        print(f"   joint {k + 1}: M_kk in [{sound.M_diag[k][0]:.3f}, {sound.M_diag[k][1]:.3f}] "
              f"(sampled [{sampled.M_diag[k][0]:.3f}, {sampled.M_diag[k][1]:.3f}]), "
              f"sum_j |M_kj| <= {sum(sound.M_off[k]):.3f} (sampled {sum(sampled.M_off[k]):.3f}),"
              f" |g_k| <= {sound.g_joint[k]:.2f} (structural {structural.g_joint[k]:.2f}, "
              f"sampled {sampled.g_joint[k]:.2f})")
    kw = dict(reference=sc.reference, disturbance_bound=sc.disturbance_bound, dt=sc.dt,
              horizon=sc.horizon)
    trace = []
    region_float = cl._region_float

    def traced(pb, sol):  # the fixed point's own call: record what each solve achieved
        achieved, comps = region_float(pb, sol)
        trace.append((pb.co.lam, comps))
        return achieved, comps

    cl._region_float = traced
    t0 = time.perf_counter()
    try:
        c = cl.closed_loop_certificate(gains, model, **kw)
    finally:
        cl._region_float = region_float
    print(f"2. sound constants: {c.summary()} ({time.perf_counter() - t0:.2f} s)")
    for k, (lam, comps) in enumerate(trace):
        print(f"   iteration {k + 1} (rate {lam:.3g}): e {np.round(comps[1], 3).tolist()}, "
              f"edot {np.round(comps[2], 2).tolist()}")
    term_sweep(gains, model, lm, rb, sc)
    without_gravity(gains, model, kw)
    # 3. the sampled constants substituted (unsound: a diagnosis only)
    lm.constants = lambda _box: sampled
    rb_s = reference_bounds(model, sc.reference, horizon=sc.horizon, constants=sampled,
                            inertia_upper=float(np.max([hi for _, hi in sampled.M_diag])) * 1.2)
    c = cl.closed_loop_certificate(gains, model, **{**kw, "reference": rb_s})
    del lm.constants  # the loop model is shared (memoized): back to the sound constants
    print(f"3. SAMPLED constants (unsound): {c.summary()}")
    # 4. one joint alone: its sound inertia interval, no sectors but (where said) its gravity
    n = model.n
    kp, ki, alpha = np.asarray(gains.kp, float), np.asarray(gains.ki, float), float(gains.alpha)
    inputs = dict(lam=0.03, lc=sound, rb=rb, reg=cl._Region(0, 0, 0), kp=kp, ki=ki,
                  alpha=alpha, D=0.0, dt=sc.dt, noise=cl.NoiseBound(), m_lo=0.1, m_hi=4.4,
                  k_vertex=False, n=n)
    co, _ = cl._coeffs(float, **inputs)
    j = 1
    lo, hi = sound.M_diag[j]
    glo, ghi = sound.G_diag[j]
    g_c = (glo + ghi) / 2
    # the joint's whole gravity row as its own spread: |G_22 - g_c| plus sum_k |G_2k|
    g_row = (ghi - glo) / 2 + sum(sound.G_off[j][k] for k in range(n) if k != j)
    phi0 = rb.ID0[j] / (alpha * ki[j])
    u_p = rb.dID_joint[j] / (alpha * ki[j])
    print(f"4. joint {j + 1} alone, M_22 in [{lo:.2f}, {hi:.2f}] (sound), phi(0) = {phi0:.4f} rad, "
          f"U_p = {u_p:.4f} rad/s (sound, sliced); gravity row G_22 = {g_c:.1f} +- r; best of "
          "4 decay rates; a priori bounds (eps~, e, edot):")
    for label, up, ph, r in (("phi(0) = 0, U_p = 0.02, no gravity", 0.02, 0.0, None),
                             ("phi(0), U_p = 0.02, no gravity", 0.02, phi0, None),
                             ("phi(0), U_p, no gravity", u_p, phi0, None),
                             ("phi(0), U_p, gravity r = 0", u_p, phi0, 0.0),
                             (f"phi(0), U_p, gravity r = row sum {g_row:.1f}", u_p, phi0, g_row),
                             (f"phi(0), U_p, gravity r = 3 x {g_row:.1f}", u_p, phi0, 3 * g_row)):
        g_int = (0.0, 0.0) if r is None else (g_c - r, g_c + r)
        one = replace(sound, M_diag=((lo, hi),), M_off=((0.0,),), M_floor=(lo,),
                      G_diag=(g_int,), G_off=((0.0,),), g_joint=(sound.g_joint[j],))
        best = best_rate(kp[j:j + 1], ki[j:j + 1], alpha,
                         replace(co, U=(up, 0.0, 0.0, 0.0), U_pj=(up,), a_e=0.0, b=0.0,
                                 kappa=0.0),
                         np.array([ph]), one, (0.01, 0.03, 0.05, 0.08))
        if best is None:
            print(f"   {label}: infeasible at every rate")
            continue
        lam, comps = best
        print(f"   {label} (rate {lam:g}): {np.round(comps[:, 0], 4).tolist()}")
    # 5. the inverse dynamics along the reference, sampled
    ID, dID = sampled_inverse_dynamics(model, sc.reference, sc.horizon)
    print("5. inverse dynamics along the reference (sampled every 2 ms; not a bound):")
    print(f"   sup |ID'|_2 {np.linalg.norm(dID, axis=1).max():.2f} N m/s (the certificate's "
          f"bound for this chain: {rb.dID:.2f}); per joint "
          f"{np.round(np.abs(dID).max(axis=0), 2).tolist()} (bounds used: "
          f"{None if rb.dID_joint is None else np.round(rb.dID_joint, 2).tolist()})")
    print(f"   |ID(0)| {np.round(np.abs(ID[0]), 2).tolist()} (bound used: "
          f"{np.round(rb.ID0, 2).tolist()})")
    print(f"   U_p sampled {np.linalg.norm(dID, axis=1).max() / (alpha * ki.min()):.3f} rad/s, "
          f"used {rb.dID / (alpha * ki.min()):.3f}")
    # 6. the normalised inertia spread
    sound = loop_constants(model, box)
    for name, lc_ in (("sampled", sampled), ("sound", sound)):
        lo_ = np.array([a for a, _ in lc_.M_diag])
        hi_ = np.array([b for _, b in lc_.M_diag])
        mu = np.array(lc_.M_off, float)
        np.fill_diagonal(mu, (hi_ - lo_) / 2)
        mc = (hi_ + lo_) / 2
        rho = max(abs(np.linalg.eigvals(mu / np.sqrt(np.outer(mc, mc)))))
        print(f"6. normalised inertia spread, {name}: spectral radius {rho:.3f}")
    floors = np.array(sampled.M_floor, float)
    print(f"   edot bound ratio heaviest / lightest floor: "
          f"sqrt({floors.max():.2f} / {floors.min():.2f}) = "
          f"{math.sqrt(floors.max() / floors.min()):.2f}")
    # 7. region 0 with sampled constants and sampled inverse dynamics (unsound)
    d_j = np.abs(dID).max(axis=0) * 1.05
    rb_t = replace(rb_s, dID_joint=tuple(d_j), dID=float(np.linalg.norm(d_j)),
                   ID0=tuple(np.abs(ID[0])), ID_joint=tuple(np.abs(ID).max(axis=0) * 1.05))
    co, _ = cl._coeffs(float, **{**inputs, "rb": rb_t})
    best = None
    for lam in (0.01, 0.03, 0.1, 0.3):
        pb = cl._Problem(kp, ki, alpha, True, None, replace(co, lam=lam),
                         np.abs(ID[0]) / (alpha * ki), None)
        sol = cl._solve_sdp(pb)
        if "failed" not in sol and (best is None or sol["t"] < best[1]["t"]):
            best = (pb, sol)
    if best is None:
        print("7. region 0, sampled constants and inverse dynamics: infeasible")
    else:
        reg0, comps = cl._region_float(*best)
        co1, _ = cl._coeffs(float, **{**inputs, "rb": rb_t, "reg": reg0})
        print(f"7. region 0, sampled constants and inverse dynamics (unsound), rate "
              f"{best[0].co.lam:g}: eps~ {np.round(comps[0], 3).tolist()}, e "
              f"{np.round(comps[1], 3).tolist()}, edot {np.round(comps[2], 3).tolist()}; "
              f"at that region the hold's input is bounded by |nu| <= {co1.U[2]:.1f} N m "
              f"(alpha dt / m_* = {alpha * sc.dt / 0.1:.2f})")
    interval_inertia(model, np.array(rb.box))
    if scan:
        gain_scan(gains, model, kw)


def term_sweep(gains, model, lm, rb, sc) -> None:
    """The certificate's first solve (region 0: E_v = E_e = H = 0, sound constants over the
    reference's box, continuous law) with groups of terms removed; best of six decay rates."""
    n = model.n
    kp, ki, alpha = np.asarray(gains.kp, float), np.asarray(gains.ki, float), float(gains.alpha)
    lc = lm.along_slices(lm.constants(np.array(rb.box, float)), rb.slices, 0.0)  # as it does
    m_lo, m_hi, _ = lm.inertia(None)
    kw = dict(lam=1.0, lc=lc, rb=rb, reg=cl._Region(0, 0, 0), kp=kp, ki=ki, alpha=alpha, D=0.0,
              dt=sc.dt, noise=cl.NoiseBound(), m_lo=m_lo, m_hi=m_hi, k_vertex=False, n=n,
              krasovskii=False)
    scalar = cl._coeffs(float, **kw)[0]
    co, _ = cl._coeffs(float, **kw, a_e_cap=lm.d1_gain(rb.slices, 0.0),  # as the certificate
                       kc_cap=lm.kc_gain(rb.slices, 0.0))
    phi0 = np.array(rb.ID0) / (alpha * ki)
    zeros = tuple(tuple(0.0 for _ in range(n)) for _ in range(n))
    no_g = replace(lc, G_diag=tuple((0.0, 0.0) for _ in range(n)), G_off=zeros)
    centre = tuple(((a + b) / 2, (a + b) / 2) for a, b in lc.M_diag)
    no_s = dict(a_e=0.0, b=0.0, kappa=0.0)
    # D1 = [M(q) - M(q_d)] qdd_d + [C(q, qd_d) - C(q_d, qd_d)] qd_d, |D1| <= a_e |e|: the
    # largest ||dD1/dq||_2 sampled near the reference (t, q = q_d(t) + U(-0.05, 0.05)^n)
    nm = model.numeric()
    q, v, a = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("a", n)
    jac = ca.Function("J", [q, v, a], [ca.jacobian(nm.fn.M(q) @ a + nm.fn.C(q, v) @ v, q)])
    rng = np.random.default_rng(0)
    ts = rng.uniform(0.0, sc.horizon, 2000)
    Q, QD, QDD = (np.asarray(x, float).reshape(len(ts), -1) for x in sc.reference.evaluate(ts))
    a_s = max(np.linalg.norm(np.array(jac(Q[i] + rng.uniform(-0.05, 0.05, n), QD[i], QDD[i])), 2)
              for i in range(len(ts)))
    print(f"   region 0 with terms removed (sectors a_e {co.a_e:.3g} over the reference's "
          f"slices -- {scalar.a_e:.3g} by L_M Q2 + L_C Q1^2, sampled near the reference, not a "
          f"bound: {a_s:.3g} --, b {co.b:.3g} -- {scalar.b:.3g} by 2 c^* Q1 --, kappa "
          f"{co.kappa:.3g}; unsound but for the first row):")
    for label, co2, lc2 in (
            ("as the certificate", co, lc),
            ("a_e = 0 (D1)", replace(co, a_e=0.0), lc),
            ("b = 0 (Kc, C(edot) edot)", replace(co, b=0.0), lc),
            ("kappa = 0 (Mdot)", replace(co, kappa=0.0), lc),
            ("no gravity", co, no_g),
            ("no M spread (M = its diagonal centres)", co, replace(lc, M_diag=centre,
                                                                   M_off=zeros)),
            ("no sectors", replace(co, **no_s), lc),
            ("no sectors, gravity, M spread: 7 independent linear joints",
             replace(co, **no_s), replace(no_g, M_diag=centre, M_off=zeros))):
        best = best_rate(kp, ki, alpha, co2, phi0,
                         lc2 if cl._per_joint_tighter(lc2, co2) else None,
                         (0.01, 0.03, 0.05, 0.08, 0.1, 0.15))
        if best is None:
            print(f"     {label}: infeasible at every rate")
            continue
        lam, comps = best
        print(f"     {label} (rate {lam:g}): e <= {np.round(comps[1], 3).tolist()}, "
              f"edot <= {np.round(comps[2], 2).tolist()}")


def without_gravity(gains, model, kw: dict) -> None:
    """The certificate of the arm without gravity (a model of its own: sound, but not the
    robot), with the sampled law and with the continuous one, and what the first sets' hold
    input is bounded by: what blocks once gravity's sector is gone."""
    import sympy as sp

    from elgain_opt.model.chain import chain_model

    free = chain_model(replace(model.chain, gravity=sp.Integer(0)), lazy=True)
    trace = []
    region_float = cl._region_float

    def traced(pb, sol):
        achieved, comps = region_float(pb, sol)
        trace.append((achieved, pb.co.U[2]))
        return achieved, comps

    cl._region_float = traced
    try:
        for label, dt in (("the hold at dt", kw["dt"]), ("the continuous law", None)):
            trace.clear()
            c = cl.closed_loop_certificate(gains, free, **{**kw, "dt": dt})
            print(f"   without gravity, {label}: {c.summary()}")
            for k, (r, u_nu) in enumerate(trace):
                print(f"     iteration {k + 1}: achieved E_v {r.Ev:.3g}, E_e {r.Ee:.3g}, H "
                      f"{r.H:.3g} (|nu| <= {u_nu:.3g} N m assumed)")
            if dt is not None and trace:  # the hold's input at the next region (grown 10 %)
                lm = cl._loop_model(free)
                rb = cl._ref_bounds(free, kw["reference"], lm, kw["horizon"])
                reg = cl._Region(0.0, 0.0, 0.0).grown(trace[0][0], 0.1)
                m_lo, m_hi, _ = lm.inertia(None)
                qbox = np.array(rb.box) + np.array([-1.0, 1.0]) * reg.Ee
                co, _ = cl._coeffs(float, lam=1.0, lc=lm.constants(qbox), rb=rb, reg=reg,
                                   kp=gains.kp, ki=gains.ki, alpha=gains.alpha, D=kw[
                                       "disturbance_bound"], dt=dt, noise=cl.NoiseBound(),
                                   m_lo=m_lo, m_hi=m_hi, k_vertex=False, n=free.n)
                print(f"     at the next region the hold's input is bounded by |nu| <= "
                      f"{co.U[2]:.3g} N m (alpha dt / m_* = {gains.alpha * dt / m_lo:.2f}: "
                      f"sup|eddot| <= |R| / m_*)")
    finally:
        cl._region_float = region_float


def best_rate(kp, ki, alpha, co, phi0, joint, rates):
    """(rate, component bounds (3, n)) of the decoupled SDP (coefficients ``co``, per-joint
    terms ``joint`` or None) with the smallest t over the decay ``rates``, or None when every
    rate is infeasible."""
    best = None
    for lam in rates:
        pb = cl._Problem(kp, ki, alpha, True, None, replace(co, lam=lam), phi0, joint)
        sol = cl._solve_sdp(pb)
        if "failed" not in sol and (best is None or sol["t"] < best[1]["t"]):
            best = (pb, sol)
    if best is None:
        return None
    return best[0].co.lam, cl._region_float(*best)[1]


def gain_scan(gains, model, kw: dict) -> None:
    """9. The certificate over a grid of (K_I, alpha1) at the given K_P and alpha0."""
    print(f"9. certificate at K_P = {np.round(gains.kp, 2).tolist()}, alpha0 = {gains.alpha0:g}:")
    for ki in (6.9, 20.0, 40.0, 60.0, 80.0):
        for a1 in (34.0, 60.0):
            g = eo.PIDGains(list(gains.kp), [ki] * len(gains.kp), gains.alpha0, a1)
            t0 = time.perf_counter()
            c = cl.closed_loop_certificate(g, model, **kw)
            print(f"   K_I = {ki:4g}, alpha1 = {a1:3g}: {c.summary()} "
                  f"({time.perf_counter() - t0:.1f} s)", flush=True)


def rohn_min_eig(centre: np.ndarray, radius: np.ndarray) -> float:
    """Smallest eigenvalue over the symmetric interval matrix [centre - radius, centre +
    radius]: by Rohn's theorem (1994) its extreme eigenvalues are attained at the 2^(n-1)
    matrices centre - diag(z) radius diag(z), z in {-1, 1}^n, z_1 = 1."""
    signs = [np.array((1.0, *rest)) for rest in
             itertools.product([1.0, -1.0], repeat=len(centre) - 1)]
    return min(float(np.linalg.eigvalsh(centre - np.outer(z, z) * radius)[0]) for z in signs)


def interval_inertia(model, box: np.ndarray) -> None:
    """8. Whether a coupled form could see M through entrywise intervals (the matrix cube or
    an S-procedure per entry of M - M_c): only if the interval matrix contains no singular
    member, since Finsler's slack needs M a = R solvable for every member."""
    from elgain_opt.model.chain_bounds import _levels, chain_box_bounds

    n = model.n
    print("8. smallest eigenvalue of M over its entrywise hull on the reference's box "
          "(Rohn's vertices; the true M is >= its armature floor):")
    for boxes in (16, 128, 512):
        b = chain_box_bounds(model.chain, box, max_boxes=boxes, max_boxes_second=2)
        print(f"   sound hull, {boxes} sub-boxes: "
              f"{rohn_min_eig((b.M[0] + b.M[1]) / 2, (b.M[1] - b.M[0]) / 2):.4f}")
    print("   first-order Taylor models per sub-box, M in {c + L delta + E : |delta_k| <= "
          "rho_k, |E| <= r}: min over sub-boxes of [min over delta's vertices of "
          "lambda_min(c + L delta)] - ||r||_2 (Weyl):")
    signs = np.array(list(itertools.product([1.0, -1.0], repeat=n)))
    for boxes in (16, 128, 512):
        level_M, _, count = _levels(model.chain, box, boxes, False)
        Mt = level_M(0)
        worst, rem = math.inf, 0.0
        for b in range(count):
            verts = Mt.c[b][None] + np.einsum("ijk,vk->vij", Mt.L[b], signs * Mt.rho[b][None])
            r2 = float(np.linalg.norm(Mt.r[b], 2))
            rem = max(rem, r2)
            worst = min(worst, float(np.linalg.eigvalsh(verts)[:, 0].min()) - r2)
        print(f"   {count} sub-boxes: {worst:.4f} (largest ||r||_2 {rem:.4f})")
    q = ca.SX.sym("q", n)
    f = ca.Function("M", [q], [model.numeric().fn.M(q)])
    Q = np.random.default_rng(0).uniform(box[:, 0], box[:, 1], size=(4000, n))
    Ms = np.array([np.array(f(x)) for x in Q])
    lo, hi = Ms.min(axis=0), Ms.max(axis=0)
    true_min = min(float(np.linalg.eigvalsh(m)[0]) for m in Ms)
    hull = rohn_min_eig((lo + hi) / 2, (hi - lo) / 2)
    print(f"   sampled hull (4000 q, not a bound): {hull:.4f}; smallest eigenvalue of the "
          f"sampled M themselves {true_min:.4f}")

def sampled_inverse_dynamics(model, reference, horizon, step=2e-3):
    """ID(t) = M qdd_d + C qd_d + g along the reference and its time derivative (finite
    differences), sampled; not a bound."""
    ts = np.arange(0.0, horizon + step / 2, step)
    ID = np.asarray(model.numeric().inverse_dynamics(*reference.evaluate(ts)),
                    float).reshape(len(ts), -1)
    return ID, np.gradient(ID, ts, axis=0)


if __name__ == "__main__":
    main(sys.argv[1:])
