"""The closed-loop certificate's exact re-proof: every inequality of an SDP's candidate
rebuilt in rational arithmetic (:func:`_exact_proof`: the LMI blocks, the level c, P > 0, the
region's strict inequalities, the bounds; :func:`_prove_inertia`: m_* I <= M_v <= m^* I).

What is re-proved, and why that is the proof, is in :mod:`elgain_opt.certify.closed_loop`
(its docstring, "Exact re-proof").
"""

from __future__ import annotations

from dataclasses import replace
from fractions import Fraction
from typing import Any

from .exact import fraction, ldl_psd, solve_exact, sqrt_up
from .loop_lmi import (
    _assemble_exact,
    _blocks_of,
    _input_bounds,
    _lk_level,
    _n_v0,
    _p_lo,
    _pi_matrix,
    _Problem,
    _problem_joint_terms,
    _s_matrix,
    _v0_matrix,
)
from .loop_model import _Vertices
from .loop_region import _coeffs, _Region


def _exact_forms(pb: _Problem, Pi: Any, S: list) -> Any:
    """(block, exact P) pairs bounding V's form (see :func:`.loop_lmi._forms`)."""
    if pb.decoupled:
        for blk in range(len(S)):
            yield blk, _p_lo(pb, Pi, S, blk, exact=True)
        return
    n = len(pb.kp)
    for Mv in pb.verts.M_exact:
        Me = [[fraction(x) for x in row] for row in Mv.tolist()]
        P = [[Pi[a][b] * Me[i][j] for b in range(3) for j in range(n)]
             for a in range(3) for i in range(n)]
        for i in range(len(S[0])):
            for j in range(len(S[0])):
                P[i][j] += S[0][i][j]
        yield 0, P


def _exact_proof(pb_float: _Problem, sol: dict[str, Any], reg: _Region, num_inputs: dict,
                 ) -> tuple[bool, str, dict[str, float], dict[str, Any]]:
    """Re-prove every inequality in rationals. Returns (ok, reason, margins, exact results)."""
    n = len(pb_float.kp)
    co, room = _coeffs(fraction, **num_inputs)
    margins: dict[str, float] = {"alpha_dt_below_m_lo": float(room)}
    if room <= 0:
        return False, "alpha dt < m_* fails", margins, {}
    pb = replace(pb_float, co=co)
    theta = [Fraction(float(v)) for v in sol["theta"]]
    ns, nblocks = sol["ns"], sol["nblocks"]
    nb = 1 if pb.decoupled else n
    s0 = 6 + ns * nblocks
    Pi = _pi_matrix(theta[:6])
    S = [_s_matrix(theta[6 + ns * k: 6 + ns * (k + 1)], 2 * nb) for k in range(nblocks)]
    sig = theta[s0: s0 + sol.get("nsig", 4)]
    nfin = sol.get("nfin", 0)
    skew = not pb.decoupled and pb.verts.CK is not None
    if not skew and not ldl_psd(Pi).psd:  # the Mdot bound needs Pi >= 0 (not the skew form)
        return False, "Pi >= 0 not proved exactly", margins, {}
    for blk, groups, _ in _blocks_of(pb, exact=True):
        th = [*theta[:6], *theta[6 + ns * blk: 6 + ns * (blk + 1)], *theta[6 + ns * nblocks:]]
        F = _assemble_exact(groups, th)
        proof = ldl_psd([[-x for x in row] for row in F])
        if not proof.psd:
            return False, f"LMI block {blk} not negative semidefinite in exact arithmetic " \
                          f"({proof.reason})", margins, {}
    # the level c = max(sum sigma U^2 / lambda, V(0))
    tau = theta[s0 + len(sig): s0 + len(sig) + sol["ntau"]]
    if any(v < 0 for v in [*sig, *tau]):
        return False, "a multiplier sigma or tau is negative", margins, {}
    lk = _lk_level(co, [fraction(v) for v in pb_float.ki], Fraction(0))
    level = (sum(s_ * u * u for s_, u in zip(sig, _input_bounds(co, pb.decoupled), strict=True))
             + sum(r * w for r, w in zip(tau[len(tau) - len(lk):], lk, strict=True))) / co.lam
    phi0 = [fraction(v) for v in pb_float.phi0]
    v0 = Fraction(0)
    if any(phi0):
        if pb.decoupled:
            ups = [co.m_hi] * n if pb.joint is None else \
                [t["mu_up"] for t in _problem_joint_terms(pb, True)]
            v0 = sum(abs(S[j][0][0] + ups[j] * Pi[0][0]) * phi0[j] ** 2 for j in range(n)) / 2
        else:
            m0 = co.m_hi if Pi[0][0] >= 0 else co.m_lo  # Pi_00 M <= m0 Pi_00 I
            Q = [[S[0][i][j] + (m0 * Pi[0][0] if i == j else 0) for j in range(n)]
                 for i in range(n)]
            v0 = sum(abs(Q[i][j]) * phi0[i] * phi0[j] for i in range(n) for j in range(n)) / 2
    if nfin:  # the constant edot part V0 (eps~ untouched, so V(0) above is unchanged)
        f0 = s0 + sol["nsig"] + sol["ntau"]
        V0 = _v0_matrix(theta[f0: f0 + _n_v0(nb)], nb)
        S = [[[V0[i][j] + (S[0][i][j] if i < 2 * nb and j < 2 * nb else 0)
               for j in range(3 * nb)] for i in range(3 * nb)]]
    c = max(level, v0, Fraction(1, 10 ** 30))
    margins["level_c"] = float(c)
    # P > 0 and the region's strict inequalities sup < R (1 - 1e-9), as Schur complements, for
    # P = P_lo (decoupled) or P = P(M_v) at every exact inertia vertex (vertex form, _forms)
    shrink = 1 - Fraction(1, 10 ** 9)
    targets = {"edot": fraction(reg.Ev) * shrink, "e": fraction(reg.Ee) * shrink,
               "h": fraction(reg.H) * shrink}
    kp = [fraction(v) for v in pb_float.kp]
    ki = [fraction(v) for v in pb_float.ki]
    comps = [[0.0] * n for _ in range(3)]
    hvals = [0.0] * n
    for blk, P in _exact_forms(pb, Pi, S):
        if not ldl_psd(P).definite:
            return False, "P_lo > 0 not proved exactly", margins, {}
        size = len(P)
        joints = [blk] if pb.decoupled else list(range(n))
        rows = {}
        for name in ("edot", "e", "h"):
            A = [[Fraction(0)] * size for _ in range(nb)]
            for r, j in enumerate(joints):
                if name == "edot":
                    A[r][2 * nb + r] = Fraction(1)
                elif name == "e":
                    A[r][nb + r] = Fraction(1)
                else:
                    A[r][r], A[r][nb + r], A[r][2 * nb + r] = ki[j], kp[j], Fraction(1)
            rows[name] = A
            R2 = targets[name] ** 2 / (2 * c)
            big = [P[i] + [A[r][i] for r in range(nb)] for i in range(size)]
            big += [A[r] + [R2 if r == k else Fraction(0) for k in range(nb)]
                    for r in range(nb)]
            if not ldl_psd(big).psd:
                return False, f"region: sup |{name}| over the ellipsoid is not below the " \
                              f"assumed {float(targets[name]):.4g}", margins, {}
        for r, j in enumerate(joints):
            for k in range(3):
                ell = [Fraction(0)] * size
                ell[k * nb + r] = Fraction(1)
                y = solve_exact(P, ell)
                comps[k][j] = max(comps[k][j], sqrt_up(2 * c * y[k * nb + r]))
            a_h = rows["h"][r]
            y = solve_exact(P, a_h)
            hvals[j] = max(hvals[j], sqrt_up(2 * c * sum(a * b for a, b in zip(a_h, y,
                                                                                 strict=True))))
    return True, "", margins, {"comps": comps, "h": hvals, "c": c, "co": co}


def _prove_inertia(verts: _Vertices, m_lo: float, m_hi: float) -> tuple[bool, str]:
    """m_lo I <= M_v <= m_hi I at every exact vertex (rational LDL^T)."""
    lo, hi = fraction(m_lo), fraction(m_hi)
    for Mv in verts.M_exact:
        A = [[fraction(x) for x in row] for row in Mv.tolist()]
        k = len(A)
        low = [[A[i][j] - (lo if i == j else 0) for j in range(k)] for i in range(k)]
        up = [[(hi if i == j else 0) - A[i][j] for j in range(k)] for i in range(k)]
        if not (ldl_psd(low).psd and ldl_psd(up).psd):
            return False, "m_* I <= M <= m^* I not proved at a vertex"
    return True, ""
