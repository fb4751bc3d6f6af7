"""Why the closed-loop certificate does not prove arm7_real's design (issue 14): figures.

    python benchmarks/diag_arm7_closed_loop.py [GAINS.json]

(default gains: those `elgain design examples/arm7_real.toml` returns). Prints

1. each loop constant the decoupled LMI uses -- structural (every q), the sound box bounds of
   :mod:`elgain_opt.model.chain_bounds` over the reference's box + 0.05 rad, and the largest
   value sampled at 3000 random q in that box (not a bound);
2. the certificate with the sound constants (status, time);
3. the certificate with the *sampled* constants substituted (unsound; if even this fails, the
   decoupled form itself -- not the constants -- is what blocks the proof);
4. one joint's LMI (joint 2, nominal inertia, no sectors) with and without the integrator's
   initial offset phi(0) = ID(0) / (alpha K_I) and the reference drift U_p: the a priori
   bounds (eps~, e, edot) show what the quadratic invariant set must absorb.
"""

from __future__ import annotations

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

DESIGNED = {"kp": [68.2, 67.78, 68.19, 67.72, 67.79, 58.93, 17.65],
            "ki": [6.875, 6.869, 6.875, 6.868, 6.869, 6.734, 7.312],
            "alpha0": 1.0, "alpha1": 33.97}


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
    t0 = time.perf_counter()
    c = cl.closed_loop_certificate(gains, model, **kw)
    print(f"2. sound constants: {c.summary()} ({time.perf_counter() - t0:.2f} s)")
    # 3. the sampled constants substituted (unsound: a diagnosis only)
    lm.constants = lambda _box: sampled
    rb_s = reference_bounds(model, sc.reference, horizon=sc.horizon, constants=sampled,
                            inertia_upper=float(np.max([hi for _, hi in sampled.M_diag])) * 1.2)
    c = cl.closed_loop_certificate(gains, model, **{**kw, "reference": rb_s})
    print(f"3. SAMPLED constants (unsound): {c.summary()}")
    # 4. one joint, nominal inertia, no sectors
    n = model.n
    kp, ki, alpha = np.asarray(gains.kp, float), np.asarray(gains.ki, float), float(gains.alpha)
    inputs = dict(lam=0.03, lc=sampled, rb=rb_s, reg=cl._Region(0, 0, 0), kp=kp, ki=ki,
                  alpha=alpha, D=0.0, dt=sc.dt, noise=cl.NoiseBound(), m_lo=0.1, m_hi=4.4,
                  k_vertex=False, n=n)
    co, _ = cl._coeffs(float, **inputs)
    j = 1
    lo = sampled.M_diag[j][0]
    one = replace(sampled, M_diag=(sampled.M_diag[j],), M_off=((0.0,),), M_floor=(lo,),
                  G_diag=((0.0, 0.0),), G_off=((0.0,),), g_joint=(sampled.g_joint[j],))
    phi0 = rb_s.ID0[j] / (alpha * ki[j])
    print(f"4. joint {j + 1} alone, M_22 in [{lo:.2f}, {sampled.M_diag[j][1]:.2f}], no sectors "
          f"(phi(0) = {phi0:.3f} rad, U_p = {co.U[0]:.3f} rad/s); a priori bounds "
          "(eps~, e, edot):")
    for label, up, ph in (("phi(0) = 0, U_p = 0.02", 0.02, 0.0),
                          ("phi(0) as is, U_p = 0.02", 0.02, phi0),
                          ("phi(0) as is, U_p as is", co.U[0], phi0)):
        pb = cl._Problem(kp[j:j + 1], ki[j:j + 1], alpha, True, None,
                         replace(co, U=(up, 0.0, 0.0, 0.0), a_e=0.0, b=0.0, kappa=0.0),
                         np.array([ph]), one)
        sol = cl._solve_sdp(pb)
        if "failed" in sol:
            print(f"   {label}: SDP {sol['failed']}")
            continue
        _, comps = cl._region_float(pb, sol)
        print(f"   {label}: {np.round(comps[:, 0], 4).tolist()}")


if __name__ == "__main__":
    main(sys.argv[1:])
