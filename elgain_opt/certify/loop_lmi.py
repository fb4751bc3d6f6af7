"""The closed-loop LMI as quadratic forms: the scalars of one build (:class:`_Coeffs`), one
SDP's data (:class:`_Problem`), the constant matrices of each block's form grouped by decision
variable (:func:`_block`, :func:`_blocks_of`), the per-joint terms of the decoupled form
(:func:`_joint_terms`), the inputs' bounds and the Krasovskii term's share of the level, and
the matrices of V's form (:func:`_p_lo`, :func:`_forms`) -- in floats or exact Fractions.

The LMI and why it proves the loop bounded are in :mod:`elgain_opt.certify.closed_loop`:
"the module docstring" below is that module's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from .exact import fraction
from .loop_model import _Vertices

#: Young's weight Y of the Krasovskii term: (x + K_I delta)^2 <= (1 + 1/Y) x^2 + (1 + Y)
#: (K_I delta)^2; delta (dt E_v) is about 1e-3 of e, so a small weight on x's side.
_LK_YOUNG = 100

_PI = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


@dataclass(frozen=True)
class _Coeffs:
    """Scalars of one LMI build (floats or Fractions)."""

    lam: Any
    kappa: Any      # L_M (Q1 + E_v) / 2
    a_e: Any        # L_M Q2 + L_C Q1^2
    b: Any          # c^* E_v (+ 2 c^* Q1 when Kc is a sector)
    L_g: Any        # gravity sector [-L_g, L_g] when G is not a vertex
    m_lo: Any
    m_hi: Any
    U: tuple        # bounds of p, d, nu, delta
    U_pj: tuple | None = None   # sup |p_i| per joint (vertex form: one multiplier per joint)
    dt_lk: Any = 0  # the period when sampling is a Krasovskii term (vertex form), else 0


Rows = list  # a linear map: one dict {column: coefficient} per row


def _var(k: int, nb: int) -> Rows:
    return [{k * nb + i: 1} for i in range(nb)]


def _lin(*terms: tuple[Any, Rows]) -> Rows:
    """sum_t c_t A_t of linear maps with the same number of rows."""
    out = [dict() for _ in terms[0][1]]
    for c, A in terms:
        for i, row in enumerate(A):
            o = out[i]
            for col, v in row.items():
                o[col] = o.get(col, 0) + c * v
    return out


def _mat(W: Any, A: Rows) -> Rows:
    """W A for a (nb x nb) matrix W."""
    out = []
    for i in range(len(A)):
        o: dict[int, Any] = {}
        for j, row in enumerate(A):
            w = W[i][j]
            if w:
                for col, v in row.items():
                    o[col] = o.get(col, 0) + w * v
        out.append(o)
    return out


def _quad(A: Rows, B: Rows, N: int, zero: Any, into: list | None = None, c: Any = 1
          ) -> list[list[Any]]:
    """The symmetric matrix of x -> c (A x)^T (B x), added to ``into`` when given."""
    Q = [[zero] * N for _ in range(N)] if into is None else into
    for ra, rb in zip(A, B, strict=True):
        for p, a in ra.items():
            for q, b in rb.items():
                h = c * a * b / 2
                Q[p][q] += h
                Q[q][p] += h
    return Q


def _block(kp, ki, alpha, Mv, Gv, Kv, co: _Coeffs, decoupled: bool, exact: bool,
           jt: dict[str, Any] | None = None, CKv: Any = None
           ) -> tuple[dict[str, list[list[list[Any]]]], int]:
    """Constant matrices of one block's quadratic form, grouped by decision variable.

    The variables of a block of nb joints: eps~, e, edot (the state), p, d, nu, delta (the
    bounded inputs), D1, D2 (the sectors of Drho), and where needed dg (gravity as a sector)
    and v0, v1 (M's spread as norm-bounded inputs, decoupled form). With ``CKv`` = [C_v | K2_v]
    (a vertex of C(q, qd_d) and of K2(q, qd_d), skew form): no D2 and no Mdot bound; instead
    u0 = C(q, edot) eps~, u1 = C(q, edot) e with |u_b| <= c^* E_v |zeta_b| (module docstring).

    ``jt`` (decoupled form, one joint, see :func:`_joint_terms`): the joint's own inertia
    centre (``Mv``), spread weight ``w_M``, Gershgorin ceiling ``mu_up``, gravity-stiffness
    centre ``g_c`` and sector weight ``w_G``, replacing the scalar m^*, (m^* - m_*) / 2 and
    L_g.
    """
    nb = len(kp)
    skew = CKv is not None
    # vertex form: p - delta and d + nu enter as one input each (the same direction, so one
    # multiplier for the sum, bounded by the sum of the bounds, loses nothing); the PSD
    # cones then have 4 fewer rows, which is what the interior point's cost grows with
    merged = not decoupled
    # sampling as a Krasovskii term (vertex form, module docstring): nu_s = alpha (h(t_k) -
    # h(t)) is a variable of the form
    lk = not decoupled and bool(co.dt_lk)
    names = ["eps", "e", "ed", "p", "d"] + ([] if merged else ["nu", "de"]) + ["d1"] \
        + (["u0", "u1"] if skew else ["d2"]) + (["ns"] if lk else [])
    fin = not decoupled  # the constant edot part of V, eddot = a bound by Finsler's slack
    if fin:
        names.append("a")
    if Gv is None:
        names.append("dg")
    if decoupled:
        names += ["v0", "v1"]
    N = nb * len(names)
    zero = Fraction(0) if exact else 0.0
    V = {nm: _var(k, nb) for k, nm in enumerate(names)}
    KP = [[kp[i] if i == j else 0 for j in range(nb)] for i in range(nb)]
    KI = [[ki[i] if i == j else 0 for j in range(nb)] for i in range(nb)]
    zeta = [V["eps"], V["e"], V["ed"]]
    y = [_lin((1, V["e"]), (-1, V["p"])) if merged else
         _lin((1, V["e"]), (-1, V["p"]), (1, V["de"])), V["ed"]]
    R = _lin((-alpha, _mat(KI, V["eps"])), (-alpha, _mat(KP, V["e"])), (-alpha, V["ed"]),
             (1, V["d1"]), (-1, V["d"]))
    if not merged:
        R = _lin((1, R), (-1, V["nu"]))
    if lk:
        R = _lin((1, R), (-1, V["ns"]))
    R = _lin((1, R), (1, V["dg"]) if Gv is None else (-1, _mat(Gv, V["e"])))
    if jt is not None and jt["g_c"]:  # the joint's own gravity stiffness, centre of G_jj
        R = _lin((1, R), (-jt["g_c"], V["e"]))
    if skew:  # R = M eddot + C(q, qd) edot: the K2 part of C(q, qd) qd_d (module docstring)
        Cv = [row[:nb] for row in CKv]
        R = _lin((1, R), (-1, _mat([row[nb:] for row in CKv], V["ed"])))
    else:
        R = _lin((1, R), (1, V["d2"]))
    if Kv is not None:
        R = _lin((1, R), (-1, _mat(Kv, V["ed"])))
    I_nb = [[1 if i == j else 0 for j in range(nb)] for i in range(nb)]
    m_up = co.m_hi if jt is None else jt["mu_up"]
    Mlam = Mv if not decoupled else [[m_up if i == j else 0 for j in range(nb)]
                                     for i in range(nb)]

    My = [_mat(Mv, y[0]), _mat(Mv, y[1])]

    def mdz(a: int, b: int, Q: list) -> None:
        if b == 2:
            _quad(zeta[a], R, N, zero, Q)
            return
        _quad(zeta[a], My[b], N, zero, Q)
        if skew:  # + zeta_a^T C(q, qd) zeta_b = zeta_a^T (C_v zeta_b - u_b)
            _quad(zeta[a], _lin((1, _mat(Cv, zeta[b])), (-1, V["u0" if b == 0 else "u1"])),
                  N, zero, Q)
        if decoupled:
            _quad(zeta[a], V["v0" if b == 0 else "v1"], N, zero, Q)

    def new() -> list:
        return [[zero] * N for _ in range(N)]

    groups: dict[str, list] = {"pi": [], "s": [], "sig": [], "tau": [], "fin": []}
    for a, b in _PI:
        k = 1 if a == b else 2
        Q = new()
        mdz(a, b, Q)
        if a != b:
            mdz(b, a, Q)
        _quad(zeta[a], _lin((0 if skew else k * co.kappa, _mat(I_nb, zeta[b])),
                            (k * co.lam / 2, _mat(Mlam, zeta[b]))), N, zero, Q)
        groups["pi"].append(Q)
    X = [*V["eps"], *V["e"]]
    Xd = [*y[0], *V["ed"]]
    half = co.lam / 2
    for i in range(2 * nb):
        for j in range(i, 2 * nb):
            # x^T (X^T E Xd + lam/2 X^T E X) x with E = e_i e_j^T + e_j e_i^T (i != j)
            Q = new()
            pairs = [(i, j)] if i == j else [(i, j), (j, i)]
            for u, w in pairs:
                _quad([X[u]], [Xd[w]], N, zero, Q)
                _quad([X[u]], [X[w]], N, zero, Q, half)
            groups["s"].append(Q)
    for nm in ("p", "d", "nu", "de"):
        groups["sig"].append(_quad(V[nm], V[nm], N, zero, None, -1) if nm in V else new())
    if _per_joint_p(co):  # also |p_i| <= U_p,i: a box inside the ball, more freedom
        for i in range(nb):
            groups["sig"].append(_quad([V["p"][i]], [V["p"][i]], N, zero, None, -1))
    t1 = _quad(V["e"], V["e"], N, zero, None, co.a_e * co.a_e)
    _quad(V["d1"], V["d1"], N, zero, t1, -1)
    taus = [t1]
    for z, nm in ((V["eps"], "u0"), (V["e"], "u1")) if skew else ((V["ed"], "d2"),):
        tb = _quad(z, z, N, zero, None, co.b * co.b)
        _quad(V[nm], V[nm], N, zero, tb, -1)
        taus.append(tb)
    if Gv is None and jt is not None:
        tg = _quad(V["e"], V["e"], N, zero, None, jt["w_G"])
        taus.append(_quad(V["dg"], V["dg"], N, zero, tg, -1))
    elif Gv is None:
        taus.append(_quad(_lin((1, V["dg"]), (-co.L_g, V["e"])),
                          _lin((1, V["dg"]), (co.L_g, V["e"])), N, zero, None, -1))
    if decoupled:
        r = (co.m_hi - co.m_lo) / 2
        r2 = r * r if jt is None else jt["w_M"]
        for b, nm in ((0, "v0"), (1, "v1")):
            tb = _quad(y[b], y[b], N, zero, None, r2)
            _quad(V[nm], V[nm], N, zero, tb, -1)
            taus.append(tb)
    if lk:  # W' + lam W <= dt hdot^T R hdot - (1 - lam dt) / (dt alpha^2) nu_s^T R nu_s,
        # hdot_i = x_i + K_I,i delta_i with x = K_I e + K_P edot + eddot: (x + y)^2 <=
        # (1 + 1/_LK_YOUNG) x^2 + (1 + _LK_YOUNG) y^2, the y part to the level (_lk_level)
        dtk = co.dt_lk
        c_lk = max(1 - co.lam * dtk, zero) / (dtk * alpha * alpha)
        grow = 1 + 1 / _lk_young(zero)
        for i in range(nb):
            x = _lin((ki[i], [V["e"][i]]), (kp[i], [V["ed"][i]]), (1, [V["a"][i]]))
            Q = _quad(x, x, N, zero, None, dtk * grow)
            taus.append(_quad([V["ns"][i]], [V["ns"][i]], N, zero, Q, -c_lk))
    groups["tau"] = taus
    if decoupled:
        return groups, N
    # V0 = xi^T W edot + 1/2 edot^T Y edot (constant): V0' + lam V0 uses a = eddot, which the
    # slack term 2 (L w)^T (M a - R) ties to the dynamics (Finsler; module docstring)
    for i in range(2 * nb):
        for j in range(nb):
            Q = _quad([X[i]], [V["ed"][j]], N, zero, None, co.lam)
            _quad([Xd[i]], [V["ed"][j]], N, zero, Q)
            _quad([X[i]], [V["a"][j]], N, zero, Q)
            groups["fin"].append(Q)
    for j in range(nb):
        for k in range(j, nb):
            c = 1 if j == k else 2
            Q = _quad([V["ed"][j]], [V["ed"][k]], N, zero, None, c * co.lam / 2)
            _quad([V["ed"][j]], [V["a"][k]], N, zero, Q, c / 2)
            _quad([V["ed"][k]], [V["a"][j]], N, zero, Q, c / 2)
            groups["fin"].append(Q)
    gamma = _lin((1, _mat(Mv, V["a"])), (-1, R))  # M a - R = 0 along every solution
    # inputs bounded by 0 vanish: the form need only be negative where they are 0, so keep the
    # principal submatrix without them (the SDP is then better conditioned; same statement)
    U = dict(zip(("p", "d", "nu", "de"), _input_bounds(co, False)[:4], strict=True))
    zero_in = {(nm, i) for nm in U for i in range(nb) if not U[nm]}
    if _per_joint_p(co):
        zero_in |= {("p", i) for i in range(nb) if not co.U_pj[i]}
    keep = [k * nb + i for k, nm in enumerate(names) for i in range(nb)
            if (nm, i) not in zero_in]
    if len(keep) < N:
        groups = {key: [[[Q[r][c] for c in keep] for r in keep] for Q in mats]
                  for key, mats in groups.items()}
    pos = {c: k for k, c in enumerate(keep)}
    gamma = [{pos[c]: v for c, v in row.items() if c in pos} for row in gamma]
    Nk = len(keep)
    for r in range(nb):
        for c in range(Nk):
            groups["fin"].append(_quad([{c: 1}], [gamma[r]], Nk, zero))
    return groups, Nk


def _per_joint_p(co: _Coeffs) -> bool:
    """Whether p also has one multiplier per joint (|p_i| <= U_p,i) besides its ball: in both
    forms when the per-joint bounds are known. In the decoupled form that is what lets a joint
    whose drift is small (arm7_real: U_p,7 = 5e-4 against |p|_2 <= 0.07) pay only for its own
    drift; with the ball alone every joint's block is charged the whole ball's level."""
    return co.U_pj is not None


def _lk_young(zero: Any) -> Any:
    """Young's weight of the Krasovskii term's delta part, exact (Fraction) or float."""
    return Fraction(_LK_YOUNG) if isinstance(zero, Fraction) else float(_LK_YOUNG)


def _lk_level(co: _Coeffs, ki: Sequence[Any], zero: Any) -> list:
    """Per joint, what R_i adds to lambda c: dt (1 + Y) K_I,i^2 U_delta^2 (|delta_i| <=
    U_delta, Young's weight Y = _LK_YOUNG); empty without the Krasovskii term. The R_i are
    the last len(ki) multipliers of the tau group."""
    if not co.dt_lk:
        return []
    w = co.dt_lk * (1 + _lk_young(zero)) * co.U[3] * co.U[3]
    return [w * k * k for k in ki]


def _input_bounds(co: _Coeffs, decoupled: bool) -> list:
    """The bounds U_k of the multipliers' inputs, in the order of ``groups["sig"]``.

    Decoupled form: p, d, nu, delta, then p_i per joint (each joint's block has its own p_i's
    slot, the others empty: :func:`_blocks_of`).
    Vertex form: the inputs are p - delta (|.| <= U_p + U_delta, per joint U_p,i + U_delta)
    and d + nu (|.| <= D + U_nu); the slots of nu and delta are empty (bound 0). With
    sampling as a Krasovskii term (``co.dt_lk``) U_nu is the noise's part of nu only.
    """
    if decoupled:
        return list(co.U) + (list(co.U_pj) if _per_joint_p(co) else [])
    U_p, D, U_nu, U_de = co.U
    out = [U_p + U_de, D + U_nu, 0 * U_nu, 0 * U_de]
    return out + ([u + U_de for u in co.U_pj] if _per_joint_p(co) else [])


@dataclass
class _Problem:
    """Everything one SDP build needs."""

    kp: np.ndarray
    ki: np.ndarray
    alpha: float
    decoupled: bool
    verts: _Vertices | None
    co: _Coeffs
    phi0: np.ndarray          # |phi_i(0)| bounds
    joint: Any = None         # decoupled form: LoopConstants with per-joint data, or None


def _per_joint_tighter(lc: Any, co: _Coeffs) -> bool:
    """Use the per-joint terms only where each is at least as tight as the scalar one it
    replaces (over a wide box the per-joint hulls can be worse; both forms are sound)."""
    if not getattr(lc, "per_joint", False):
        return False
    jt = _joint_terms(lc, float, co.m_lo)
    r2 = ((co.m_hi - co.m_lo) / 2) ** 2
    return all(t["mu_up"] <= co.m_hi and t["w_M"] <= r2 and t["w_G"] <= co.L_g ** 2
               for t in jt)


def _joint_terms(lc: Any, conv: Callable[[Any], Any], m_lo: Any) -> list[dict[str, Any]]:
    """Per-joint terms of the decoupled LMI from per-joint model bounds (``lc.per_joint``).

    Inertia: M = diag(m_c) + Delta with m_c,j the centre of M_jj's interval, |Delta_jj| <=
    r_j (its half-width), |Delta_jk| <= o_jk (off-diagonal magnitudes). For v = Delta y,
    |v_j| <= sum_k mu_jk |y_k| (mu_jj = r_j, mu_jk = o_jk), so by Cauchy-Schwarz
    |v_j|^2 <= s_j sum_k mu_jk y_k^2 (s_j = sum_k mu_jk) and, summed over j,
    |v|^2 <= sum_k w_k y_k^2 with w_k = sum_j s_j mu_jk: the norm-bounded input of the scalar
    form with r^2 |y|^2 replaced by a per-joint weight (one multiplier, shared by the blocks,
    so the blocks' sum is the S-procedure term).
    Ceiling: M <= diag(M_jj^hi + sum_k o_jk) (Gershgorin: the difference is diagonally
    dominant with a non-negative diagonal, so PSD; and Pi (x) PSD is PSD for Pi >= 0).
    Floor: M >= diag(M_floor) (armature; the rigid-body rest is PSD) when every floor_j is at
    least the scalar m_*, else m_* I.
    Gravity: the mean Gbar of G on the segment [q_d, q] has entries in the hulls over the box
    (a mean of values in a convex set), so (Gbar e)_j = g_c,j e_j + dg_j with g_c,j the centre
    of G_jj's interval and |dg_j| <= rho_j |e_j| + sum_k Goff_jk |e_k|; the same
    Cauchy-Schwarz step gives |dg|^2 <= sum_k wG_k e_k^2.
    Every number is formed in ``conv``'s arithmetic (exact Fractions in the re-proof).
    """
    n = len(lc.M_diag)
    lo = [conv(a) for a, _ in lc.M_diag]
    hi = [conv(b) for _, b in lc.M_diag]
    mu = [[(hi[j] - lo[j]) / 2 if j == k else conv(lc.M_off[j][k]) for k in range(n)]
          for j in range(n)]
    glo = [conv(a) for a, _ in lc.G_diag]
    ghi = [conv(b) for _, b in lc.G_diag]
    gm = [[(ghi[j] - glo[j]) / 2 if j == k else conv(lc.G_off[j][k]) for k in range(n)]
          for j in range(n)]
    s = [sum(row) for row in mu]
    sg = [sum(row) for row in gm]
    floors = [conv(v) for v in lc.M_floor]
    use_floor = all(f >= m_lo for f in floors)
    out = []
    for k in range(n):
        out.append({
            "m_c": (hi[k] + lo[k]) / 2,
            "w_M": sum(s[j] * mu[j][k] for j in range(n)),
            "mu_up": hi[k] + sum(mu[k][j] for j in range(n) if j != k),
            "floor": floors[k] if use_floor else m_lo,
            "g_c": (ghi[k] + glo[k]) / 2,
            "w_G": sum(sg[j] * gm[j][k] for j in range(n)),
        })
    return out


def _problem_joint_terms(pb: _Problem, exact: bool) -> list[dict[str, Any]]:
    """:func:`_joint_terms` of ``pb.joint`` in float or exact arithmetic, formed once per
    problem (the solve, its blocks, the region and the re-proof's blocks, V(0) and P_lo all
    use them; in Fractions each formation costs about 10 ms at n = 7).

    Parameters
    ----------
    pb : _Problem
        A decoupled problem with per-joint data (``pb.joint`` not None).
    exact : bool
        Fractions (the re-proof, with ``pb.co`` exact) or floats.

    Returns
    -------
    list of dict
        One dict of terms per joint (:func:`_joint_terms`).
    """
    key = "_joint_terms_exact" if exact else "_joint_terms_float"
    if key not in pb.__dict__:  # replace() builds a new problem, so a new co gets new terms
        pb.__dict__[key] = _joint_terms(pb.joint, fraction if exact else float, pb.co.m_lo)
    return pb.__dict__[key]


def _blocks_of(pb: _Problem, exact: bool):
    """Yield (block index, groups, N) for every LMI block (vertex or joint)."""
    n = len(pb.kp)
    if exact:
        kp = [fraction(v) for v in pb.kp]
        ki = [fraction(v) for v in pb.ki]
        alpha = fraction(pb.alpha)
    else:
        kp, ki, alpha = [float(v) for v in pb.kp], [float(v) for v in pb.ki], pb.alpha
    if pb.decoupled:
        mc = (pb.co.m_hi + pb.co.m_lo) / 2
        jts = None if pb.joint is None else _problem_joint_terms(pb, exact)
        for j in range(n):
            jt = None if jts is None else jts[j]
            g, N = _block([kp[j]], [ki[j]], alpha, [[mc if jt is None else jt["m_c"]]], None,
                          None, pb.co, True, exact, jt)
            if _per_joint_p(pb.co):  # the block's own p_j in slot j of the n per joint
                sig = g["sig"]
                empty = [[sig[0][0][0] * 0] * N for _ in range(N)]
                g = {**g, "sig": sig[:4] + [empty] * j + sig[4:] + [empty] * (n - 1 - j)}
            yield j, g, N
        return
    conv = fraction if exact else float
    for Mv, Gv, Kv, CKv in pb.verts.triples(exact):
        Mv = [[conv(x) for x in row] for row in Mv.tolist()]
        Gv = None if Gv is None else [[conv(x) for x in row] for row in Gv.tolist()]
        Kv = None if Kv is None else [[conv(x) for x in row] for row in Kv.tolist()]
        CKv = None if CKv is None else [[conv(x) for x in row] for row in CKv.tolist()]
        g, N = _block(kp, ki, alpha, Mv, Gv, Kv, pb.co, False, exact, CKv=CKv)
        yield 0, g, N


def _layout(n_s: int, ntau: int, nsig: int = 4) -> dict[str, slice]:
    """Positions of the decision variables in the SDP's vector theta."""
    k = 0
    out = {}
    for name, size in (("pi", 6), ("s", n_s), ("sig", nsig), ("tau", ntau)):
        out[name] = slice(k, k + size)
        k += size
    out["size"] = k
    return out


def _theta_groups(groups: dict[str, list]) -> list:
    return [*groups["pi"], *groups["s"], *groups["sig"], *groups["tau"], *groups.get("fin", [])]


def _assemble_exact(groups: dict[str, list], theta: list[Fraction]) -> list[list[Fraction]]:
    mats = _theta_groups(groups)
    N = len(mats[0])
    F = [[Fraction(0)] * N for _ in range(N)]
    for c, B in zip(theta, mats, strict=True):
        if c:
            for i in range(N):
                Fi, Bi = F[i], B[i]
                for j in range(N):
                    if Bi[j]:
                        Fi[j] += c * Bi[j]
    return F


def _pi_matrix(vec: Any) -> Any:
    """The symmetric 3 x 3 Pi from its 6 entries (order of _PI)."""
    m = [[None] * 3 for _ in range(3)]
    for (a, b), v in zip(_PI, vec, strict=True):
        m[a][b] = m[b][a] = v
    return m


def _s_matrix(vec: Any, size: int) -> Any:
    m = [[None] * size for _ in range(size)]
    k = 0
    for i in range(size):
        for j in range(i, size):
            m[i][j] = m[j][i] = vec[k]
            k += 1
    return m


def _p_lo(pb: _Problem, Pi, S_list, block: int, exact: bool = False):
    """The lower form P_lo of V in (eps~, e, edot) order (component-major)."""
    nb = 1 if pb.decoupled else len(pb.kp)
    m_lo = pb.co.m_lo
    if pb.decoupled and pb.joint is not None:
        m_lo = _problem_joint_terms(pb, exact)[block]["floor"]
    if exact:
        P = [[Fraction(0)] * (3 * nb) for _ in range(3 * nb)]
        for a in range(3):
            for b in range(3):
                for i in range(nb):
                    P[a * nb + i][b * nb + i] += Pi[a][b] * m_lo
        S = S_list[block]
        for i in range(2 * nb):
            for j in range(2 * nb):
                P[i][j] += S[i][j]
        return P
    P = np.kron(np.array(Pi, float), m_lo * np.eye(nb))
    P[:2 * nb, :2 * nb] += np.array(S_list[block], float)
    return P


def _n_v0(nb: int) -> int:
    """Entries of V0 = xi^T W edot + 1/2 edot^T Y edot: W (2 nb x nb), then Y's upper part."""
    return 2 * nb * nb + nb * (nb + 1) // 2


def _v0_matrix(vec: Any, nb: int) -> Any:
    """The (3 nb)^2 matrix of V0 (order of the "fin" groups of :func:`_block`)."""
    size = 3 * nb
    m = [[0] * size for _ in range(size)]
    k = 0
    for i in range(2 * nb):
        for j in range(nb):
            m[i][2 * nb + j] = m[2 * nb + j][i] = vec[k]
            k += 1
    for j in range(nb):
        for i in range(j, nb):
            m[2 * nb + j][2 * nb + i] = m[2 * nb + i][2 * nb + j] = vec[k]
            k += 1
    return m


def _forms(pb: _Problem) -> list[np.ndarray]:
    """The matrices of the inertia vertices that bound V's form from below (float).

    Vertex form: V = 1/2 x^T P(M(q)) x with P(M) = S (+) 0 + Pi (x) M affine in M, so the
    ellipsoid {V <= c} lies, for the current M, in {x^T P(M_v-hull) x <= 2 c}; sup of a linear
    function over it is sqrt(2 c l^T P(M)^{-1} l), convex in P hence largest at a vertex.
    Decoupled form: the one lower form P_lo (M >= m_* I).
    """
    if pb.decoupled:
        return []
    return [np.asarray(Mv, float) for Mv in pb.verts.M]
