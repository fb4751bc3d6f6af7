"""Sound bounds on ||x||_inf (not the paper's measure).

Theorem 2 bounds gamma(t), which equals |x(t)|_inf only at instants where Vdot >= 0, so the
paper's (4.22) is not a bound on ||x||_inf (README, "How to read a certificate"). Here are two
bounds that are, for the closed loop (4.14) M hdot + C h = w - alpha h, zero initial state,
m_lo I <= M(q) <= m_hi I (3.3) and |w(t)|_2 <= W for all t:

(a) level set of the paper's V = 1/2 x^T P x (4.9). By (4.17) and (4.23)
    Vdot <= |w|^2 / (2 alpha0) - 1/2 x^T Q x with Q = alpha1 T + alpha0 D (the paper's (4.24)
    keeps only alpha1 T). With P(m_lo I) <= P(M) <= P(m_hi I) and c = min_i lambda_min of the
    pencil (Q_i, P_i(m_hi)), Vdot <= W^2 / (2 alpha0) - c V, so V(t) <= W^2 / (2 alpha0 c) and
    |x_k| <= W sqrt((P(m_lo I)^{-1})_kk / (alpha0 c)).
(b) invariant ellipsoids (Boyd et al., LMIs in System and Control Theory, 1994, sec. 6.2.2) over
    the family V = s/2 h^T M h + 1/2 xi^T P_xi xi, xi = (eps, e), which contains the paper's V
    (s = 1, P_xi = alpha [[K_I K_P, K_I], [K_I, K_P]], the form (4.10)). Mdot = C + C^T cancels
    the Coriolis terms, so Vdot + beta V <= mu |w|^2 is an LMI in (P_xi, s, mu) for fixed beta
    (line search), and V(t) <= mu W^2 / beta.

Both decouple by joint: gains are diagonal and M enters only through m_lo, m_hi. For (b) a bound
on a component of joint j may use P_xi zero on the other joints (their LMI blocks then reduce
to the (h, w) part of joint j's, which holds), so each (joint, component) is its own small SDP;
the sign symmetry of every other joint shows that cross-joint terms in P_xi cannot help.

Every bound reported as sound is re-proved exactly (:mod:`elgain_opt.certify.exact`): the level-set
rate c and each SDP candidate's LMI are checked by rational LDL^T, the squared bound computed in
rationals and its square root rounded up. Soundness further requires certified m_lo, m_hi.
Bounds scale linearly in W (zero initial state); a nonzero initial state is handled too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..gains import PIDGains
from .exact import fraction, ldl_psd, prove_lower_bound, solve_exact, sqrt_up
from .joint_blocks import (
    COMPONENTS,
    output_vectors,
    p_block,
    peak_dissipation_block,
    peak_output_block,
    q_block,
)

__all__ = [
    "MethodBounds",
    "PeakBounds",
    "beta_max",
    "level_set_bound",
    "level_set_core",
    "peak_bounds",
]

# Relative backs-off (beta -> beta (1 - d), mu -> mu (1 + d)) tried when an SDP candidate is
# re-checked exactly; the first that proves the LMI is kept.
_REPAIRS: tuple[float, ...] = (0.0, 1e-9, 1e-7, 1e-5, 1e-3)
# Line search on beta: a log grid of ratios of beta_max, then golden-section steps (measured:
# 7 + 8 is within 1e-5 relative of 10 + 10 at 3/4 of the time; see benchmarks/bench_certify.py).
_GRID: tuple[float, ...] = tuple(np.geomspace(1e-3, 1 - 1e-3, 7))
_GOLDEN_STEPS = 8


# ---- (a) the level-set bound: numpy core (for the design stage) ------------------------------

def level_set_core(kp: Any, ki: Any, alpha0: float, alpha1: float, m_lo: float,
                   m_hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint pieces of the level-set bound (a), in floating point.

    Parameters
    ----------
    kp, ki : float or array_like (n,)
        Diagonal gains of one joint or of every joint.
    alpha0, alpha1 : float
        The split of alpha of Theorem 2.
    m_lo, m_hi : float
        Bounds m_lo I <= M(q) <= m_hi I (3.3).

    Returns
    -------
    c : ndarray (n,)
        c_i = lambda_min of the pencil (Q_i, P_i(m_hi I)), Q_i = alpha1 T_i + alpha0 D_i; the
        rate in Vdot <= |w|^2 / (2 alpha0) - c V is c = min_i c_i.
    pinv : ndarray (n, 3)
        Diagonals of P_i(m_lo I)^{-1}: kp/(alpha ki (kp^2 - ki)), kp/(alpha (kp^2 - ki)) and
        kp/alpha + 1/m_lo for (eps_i, e_i, edot_i).

    Notes
    -----
    The bound on component k of joint i is W sqrt(pinv[i, k] / (alpha0 min(c))); see
    :func:`level_set_bound`.
    """
    kp = np.atleast_1d(np.asarray(kp, dtype=float))
    ki = np.atleast_1d(np.asarray(ki, dtype=float))
    alpha = alpha0 + alpha1
    Q = np.array([q_block(p, i, alpha0, alpha1) for p, i in zip(kp, ki, strict=True)], float)
    Phi = np.array([p_block(p, i, alpha, m_hi) for p, i in zip(kp, ki, strict=True)], float)
    L = np.linalg.cholesky(Phi)
    Linv = np.linalg.inv(L)
    c = np.linalg.eigvalsh(Linv @ Q @ np.swapaxes(Linv, 1, 2))[:, 0]
    den = kp * kp - ki
    pinv = np.stack([kp / (alpha * ki * den), kp / (alpha * den), kp / alpha + 1.0 / m_lo], 1)
    return c, pinv


def level_set_bound(kp: Any, ki: Any, alpha0: float, alpha1: float, m_lo: float, m_hi: float,
                    W: float = 1.0) -> np.ndarray:
    """The level-set bound (a) in floating point: array (3, n) for (eps, e, edot) x joints.

    Fast, for optimisation; :func:`peak_bounds` gives the exactly re-checked version.
    """
    c, pinv = level_set_core(kp, ki, alpha0, alpha1, m_lo, m_hi)
    return W * np.sqrt(pinv.T / (alpha0 * c.min()))


def beta_max(kp: float, ki: float, alpha: float, m_hi: float) -> float:
    """Supremum of decay rates beta for which the LMI of (b) can hold for one joint.

    beta < 2 alpha / m_hi (the h-h entry) and beta / 2 below the decay rate of
    xi' = A xi (roots of s^2 + kp s + ki).
    """
    disc = kp * kp - 4 * ki
    sigma = (kp - math.sqrt(disc)) / 2 if disc >= 0 else kp / 2
    return min(2 * alpha / m_hi, 2 * sigma)


# ---- results --------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Ellipsoid:
    """One proved bound: V(t) <= max(V(0), level * W^2) and x_k^2 <= 2 V(t) * d (exact)."""

    level: Fraction          # per unit W^2
    d: Fraction              # l^T R^{-1} l
    joint: int
    component: int
    params: dict[str, Any]   # data of V (for V(0) and for the record)

    def v0(self, ctx: dict[str, Any]) -> Fraction:
        """An upper bound on V(x0, 0) over all M in the inertia range (``ctx``: see
        :func:`_initial_context`)."""
        if self.params["kind"] == "level_set":
            return ctx["level_set_v0"]
        p11, p12, p22, s = self.params["exact"]
        j = self.joint
        eps, e = ctx["eps"][j], ctx["e"][j]
        xiq = p11 * eps * eps + 2 * p12 * eps * e + p22 * e * e
        return (s * ctx["m_hi"] * ctx["h2"] + xiq) / 2

    def bound_sq(self, W: Fraction, v0: Fraction | None = None) -> Fraction:
        level = self.level * W * W
        if v0 is not None and v0 > level:
            level = v0
        return 2 * level * self.d


@dataclass(frozen=True)
class MethodBounds:
    """Sound bounds of one method, per unit W (zero initial state).

    Attributes
    ----------
    method : str
        ``"level_set"`` (a) or ``"sdp"`` (b).
    description : str
        What the bound rests on, in words.
    per_unit : ndarray (3, n)
        Bounds on ||eps_i||_inf, ||e_i||_inf, ||edot_i||_inf for W = 1 (rounded up).
    verified : ndarray (3, n) of bool
        Entry proved exactly (False: no candidate survived the exact re-check; the entry is
        then +inf).
    sound : bool
        Every entry verified and the inertia bounds certified.
    details : list of dict
        Per (component, joint): the Lyapunov data, decay rate beta, solver status.
    time : float
        Seconds spent.
    """

    method: str
    description: str
    per_unit: np.ndarray
    verified: np.ndarray
    sound: bool
    details: list[dict[str, Any]] = field(default_factory=list)
    time: float = 0.0
    _ellipsoids: dict[tuple[int, int], _Ellipsoid] = field(default_factory=dict, repr=False)


@dataclass(frozen=True)
class PeakBounds:
    """Sound ||x||_inf bounds (a) and (b) for given gains and inertia bounds.

    Use :meth:`x_bound` for a bound W on sup_t |w(t)|_2 (w of (4.3), or w_eff = w - (tau - alpha h)
    in a sampled or noisy loop, for which (4.13)-(4.14) hold exactly).
    """

    gains: PIDGains
    m_lo: float
    m_hi: float
    inertia_certified: bool
    level_set: MethodBounds
    sdp: MethodBounds | None

    def methods(self) -> list[MethodBounds]:
        return [m for m in (self.level_set, self.sdp) if m is not None]

    def x_bound(self, W: float, x0: Sequence[float] | None = None) -> dict[str, Any]:
        """Sound bounds on ||eps||_inf, ||e||_inf, ||edot||_inf and ||x||_inf.

        Parameters
        ----------
        W : float
            Bound on sup_t |w(t)|_2 (W >= 0).
        x0 : sequence of 3n floats, optional
            Initial state (eps, e, edot) (4.5); zero by default (then bounds are W times the
            per-unit ones).

        Returns
        -------
        dict
            ``{"W", "x0_zero", "level_set": {...}, "sdp": {...} or None, "x_inf", "sound"}``;
            each method gives per-joint lists ``eps``, ``e``, ``edot``, their maxima
            ``eps_inf``, ``e_inf``, ``edot_inf``, ``x_inf`` and ``sound``. The top-level
            ``x_inf`` is the smaller method's (both are sound when ``sound`` is true).
        """
        try:
            Wf = float(W)
        except (TypeError, ValueError):
            raise ValidationError("w_bound", "a finite number >= 0", W) from None
        if not math.isfinite(Wf) or Wf < 0:
            raise ValidationError("w_bound", "a finite number >= 0", W)
        n = self.gains.n
        x0_fr = None
        if x0 is not None:
            arr = np.asarray(x0, dtype=float).ravel()
            if arr.size != 3 * n or not np.all(np.isfinite(arr)):
                raise ValidationError("x0", f"{3 * n} finite numbers (eps, e, edot)", x0)
            if np.any(arr != 0):
                x0_fr = [Fraction(float(v)) for v in arr]
        ctx = None if x0_fr is None else _initial_context(self.gains, self.m_hi, x0_fr)
        Wq = Fraction(Wf)
        out: dict[str, Any] = {"W": Wf, "x0_zero": x0_fr is None}
        best = math.inf
        for m in self.methods():
            table = np.full((3, n), math.inf)
            for (k, j), ell in m._ellipsoids.items():
                v0 = None if ctx is None else ell.v0(ctx)
                table[k, j] = sqrt_up(ell.bound_sq(Wq, v0))
            entry = {name: table[k].tolist() for k, name in enumerate(COMPONENTS)}
            entry.update({f"{name}_inf": float(table[k].max())
                          for k, name in enumerate(COMPONENTS)})
            entry["x_inf"] = float(table.max())
            entry["sound"] = m.sound
            entry["label"] = ("sound bound on ||x||_inf" if m.sound else
                              "NOT sound (inertia bounds not certified or a proof failed)")
            entry["method"] = m.description
            out[m.method] = entry
            if m.sound:
                best = min(best, entry["x_inf"])
        out.setdefault("sdp", None)
        out["x_inf"] = best if math.isfinite(best) else None
        out["sound"] = math.isfinite(best)
        return out

    def to_dict(self) -> dict[str, Any]:
        """Per-unit-W bounds and their provenance."""
        d: dict[str, Any] = {"m_lo": self.m_lo, "m_hi": self.m_hi,
                             "inertia_certified": self.inertia_certified}
        for m in (self.level_set, self.sdp):
            if m is None:
                d["sdp"] = None
                continue
            d[m.method] = {
                "description": m.description,
                "sound": m.sound,
                "per_unit_w": {name: m.per_unit[k].tolist() for k, name in enumerate(COMPONENTS)},
                "x_inf_per_unit_w": float(m.per_unit.max()),
                "time_s": m.time,
            }
        return d


# ---- (a) exact ----------------------------------------------------------------------------

def _initial_context(gains: PIDGains, m_hi: float, x0: list[Fraction]) -> dict[str, Any]:
    """Exact pieces of V(x0) shared by every ellipsoid: h(0), |h(0)|^2 and the paper's V."""
    n = gains.n
    kp = [fraction(v) for v in gains.kp]
    ki = [fraction(v) for v in gains.ki]
    alpha = fraction(gains.alpha0) + fraction(gains.alpha1)
    mhi = fraction(m_hi)
    eps, e, ed = x0[:n], x0[n:2 * n], x0[2 * n:]
    h = [ki[i] * eps[i] + kp[i] * e[i] + ed[i] for i in range(n)]
    # paper's V(x0) <= 1/2 x0^T P(m_hi I) x0 = 1/2 (m_hi |h|^2 + xi^T alpha Xi xi) by (4.10)
    h2 = sum((v * v for v in h), Fraction(0))
    xi = sum((ki[i] * kp[i] * eps[i] ** 2 + 2 * ki[i] * eps[i] * e[i] + kp[i] * e[i] ** 2
              for i in range(n)), Fraction(0))
    return {"eps": eps, "e": e, "h2": h2, "m_hi": mhi,
            "level_set_v0": (mhi * h2 + alpha * xi) / 2}


def _unique_joints(gains: PIDGains) -> tuple[list[tuple[float, float]], list[int]]:
    """Distinct (kp_i, ki_i) pairs and the index of each joint's pair."""
    pairs: list[tuple[float, float]] = []
    index: list[int] = []
    for p, i in zip(gains.kp.tolist(), gains.ki.tolist(), strict=True):
        if (p, i) not in pairs:
            pairs.append((p, i))
        index.append(pairs.index((p, i)))
    return pairs, index


def _level_set(gains: PIDGains, m_lo: float, m_hi: float, certified: bool) -> MethodBounds:
    t0 = time.perf_counter()
    pairs, index = _unique_joints(gains)
    kp = np.array([p for p, _ in pairs])
    ki = np.array([i for _, i in pairs])
    c, _pinv = level_set_core(kp, ki, gains.alpha0, gains.alpha1, m_lo, m_hi)
    a0, a1 = fraction(gains.alpha0), fraction(gains.alpha1)
    alpha = a0 + a1
    mlo, mhi = fraction(m_lo), fraction(m_hi)
    fr = [(fraction(p), fraction(i)) for p, i in pairs]

    def build(t: Fraction) -> list:
        out = []
        for p, i in fr:
            Q = q_block(p, i, a0, a1)
            Ph = p_block(p, i, alpha, mhi)
            out.append([[Q[r][s] - t * Ph[r][s] for s in range(3)] for r in range(3)])
        return out

    proof = prove_lower_bound("level-set rate c", float(c.min()), build,
                              floor=1e-15 * float(np.abs(c).max()))
    n = gains.n
    per_unit = np.full((3, n), math.inf)
    verified = np.zeros((3, n), dtype=bool)
    ellipsoids: dict[tuple[int, int], _Ellipsoid] = {}
    details: list[dict[str, Any]] = []
    if proof.verified and proof.certified is not None and proof.certified > 0:
        cq = proof.certified
        level = 1 / (2 * a0 * cq)
        diag_cache: dict[int, list[Fraction]] = {}
        for u, (p, i) in enumerate(fr):
            Pl = p_block(p, i, alpha, mlo)
            diag_cache[u] = [solve_exact(Pl, [int(r == k) for r in range(3)])[k]
                             for k in range(3)]
        for j in range(n):
            for k in range(3):
                ell = _Ellipsoid(level, diag_cache[index[j]][k], j, k,
                                 {"kind": "level_set"})
                ellipsoids[(k, j)] = ell
                per_unit[k, j] = sqrt_up(ell.bound_sq(Fraction(1)))
                verified[k, j] = True
        details.append({"c": float(c.min()), "c_certified": proof.certified_float,
                        "c_per_joint": [float(c[u]) for u in index]})
    else:
        details.append({"c": float(c.min()), "error": proof.reason or "rate not positive"})
    return MethodBounds(
        "level_set",
        "level set of the paper's V = 1/2 x^T P x (4.9) with Vdot <= |w|^2/(2 alpha0) - "
        "1/2 x^T (alpha1 T + alpha0 D) x from (4.17), (4.23); P(m_lo I) <= P(M) <= P(m_hi I)",
        per_unit, verified, bool(verified.all()) and certified, details,
        time.perf_counter() - t0, ellipsoids)


# ---- (b) invariant ellipsoids by SDP --------------------------------------------------------

def _coeffs(kp: float, ki: float, alpha0: float, alpha: float, beta: float, m_lo: float,
            m_hi: float, out: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Scaled coefficient matrices of the two LMIs of one block.

    The LMIs are affine in v = (p11, p12, p22, s) and g. Raw magnitudes span many decades
    (P ~ alpha kp^2, g ~ 1e-5), which stalls an interior-point solver, so the variables are
    measured in units of the paper's V scaled to mu = 1 (v = r * v~, g = g_ref g~) and each LMI
    is congruence-scaled by its diagonal at that reference point. Congruence preserves
    semidefiniteness, and the exact re-check uses the unscaled v, so this affects only
    conditioning.

    Returns
    -------
    F, G : ndarray (5, 4, 4)
        Coefficients of v~_1..4 and the constant term (mu = 1); g~ enters G through E_44.
    r : ndarray (4,)
        Units of v.
    g_ref : float
        Unit of g.
    """
    r = np.array([2 * alpha0 * alpha * ki * kp, 2 * alpha0 * alpha * ki, 2 * alpha0 * alpha * kp,
                  2 * alpha0])
    g_ref = _g_reference(kp, ki, alpha0, alpha, m_lo, out)
    F = np.empty((5, 4, 4))
    G = np.empty((5, 4, 4))
    unit = np.eye(4)
    zero_l = (0.0, 0.0, 0.0)
    for i in range(4):
        F[i] = r[i] * np.array(peak_dissipation_block(kp, ki, alpha, beta, m_hi, *unit[i], 0.0))
        G[i] = r[i] * np.array(peak_output_block(m_lo, *unit[i], zero_l, 0.0))
    F[4] = peak_dissipation_block(kp, ki, alpha, beta, m_hi, 0.0, 0.0, 0.0, 0.0, 1.0)
    G[4] = peak_output_block(m_lo, 0.0, 0.0, 0.0, 0.0, out, 0.0)
    for M, extra in ((F, 0.0), (G, g_ref)):
        ref = M[:4].sum(axis=0) + M[4]
        dg = np.abs(np.diag(ref)).copy()
        dg[3] += extra
        dg = np.maximum(dg, 1e-12 * dg.max())
        tau = 1.0 / np.sqrt(dg)
        M *= np.outer(tau, tau)
    return F, G, r, g_ref


def _g_reference(kp: float, ki: float, alpha0: float, alpha: float, m_lo: float,
                 out: Sequence[float]) -> float:
    """l^T R^{-1} l for the paper's V scaled to mu = 1 (R = 2 alpha0 blkdiag(alpha Xi, m_lo))."""
    xi = np.array([[ki * kp, ki], [ki, kp]]) * alpha
    lx = np.asarray(out[:2], dtype=float)
    return float((lx @ np.linalg.solve(xi, lx) + out[2] ** 2 / m_lo) / (2 * alpha0))


def _verify_candidate(kp: Fraction, ki: Fraction, alpha: Fraction, m_lo: Fraction,
                      m_hi: Fraction, k: int, beta: float,
                      v: np.ndarray) -> tuple[Fraction, Fraction, Fraction, dict] | None:
    """Exact re-check of one SDP candidate; returns (level, d, beta', data) or None."""
    p11, p12, p22, s = (Fraction(float(x)) for x in v)
    if not (p11 > 0 and s > 0 and p11 * p22 - p12 * p12 > 0):
        return None
    o = output_vectors(kp, ki)[k]
    det = p11 * p22 - p12 * p12
    # l^T R^{-1} l with R = blkdiag([[p11, p12], [p12, p22]], s m_lo), exactly.
    d = (p22 * o[0] ** 2 - 2 * p12 * o[0] * o[1] + p11 * o[1] ** 2) / det + o[2] ** 2 / (s * m_lo)
    b = Fraction(float(beta))
    for rep in _REPAIRS:
        bq = b * (1 - Fraction(rep))
        mu = 1 + Fraction(rep)
        if ldl_psd(peak_dissipation_block(kp, ki, alpha, bq, m_hi, p11, p12, p22, s, mu)).psd:
            return mu / bq, d, bq, {"repair": rep, "exact": (p11, p12, p22, s), "mu": mu}
    return None


def _sdp(gains: PIDGains, m_lo: float, m_hi: float, certified: bool) -> MethodBounds:
    from .cache import cached_peak_solve  # recorded solver outputs: every one is re-proved
    from .lmi import PeakProblem  # (cvxpy loads only when a problem is built)

    t0 = time.perf_counter()
    pairs, index = _unique_joints(gains)
    alpha = gains.alpha
    blocks = [(u, k) for u in range(len(pairs)) for k in range(3)]
    count = len(blocks)
    kp_u = np.array([p for p, _ in pairs])
    ki_u = np.array([i for _, i in pairs])
    c_u, _pinv = level_set_core(kp_u, ki_u, gains.alpha0, gains.alpha1, m_lo, m_hi)
    bmax = np.array([beta_max(pairs[u][0], pairs[u][1], alpha, m_hi) for u, _ in blocks])
    c_b = np.array([c_u[u] for u, _ in blocks])
    weight = np.ones(count)  # the blocks are scaled so that every g~ is of order 1
    lvec = [output_vectors(pairs[u][0], pairs[u][1])[k] for u, k in blocks]

    history: list[list[tuple[float, float, np.ndarray]]] = [[] for _ in range(count)]
    statuses: list[str] = []

    def evaluate(betas: np.ndarray) -> np.ndarray:
        F = np.empty((count, 5, 4, 4))
        G = np.empty((count, 5, 4, 4))
        R = np.empty((count, 4))
        gref = np.empty(count)
        for b, (u, _k) in enumerate(blocks):
            F[b], G[b], R[b], gref[b] = _coeffs(pairs[u][0], pairs[u][1], gains.alpha0, alpha,
                                                float(betas[b]), m_lo, m_hi, lvec[b])
        status, ok, v, g, _dt = cached_peak_solve(
            F, G, weight, lambda: PeakProblem.get(count).solve(F, G, weight))
        statuses.append(status)
        vals = np.full(count, math.inf)
        if ok and v is not None and g is not None:
            for b in range(count):
                if g[b] > 0:
                    vals[b] = math.sqrt(2 * g[b] * gref[b] / betas[b])
                    history[b].append((vals[b], float(betas[b]), v[b] * R[b]))
        return vals

    # coarse grid (shared ratios of each block's beta_max) plus the level-set rate itself
    grid_r = np.array(_GRID)
    grid_vals = np.array([evaluate(bmax * r) for r in grid_r])           # (len, count)
    evaluate(np.minimum(c_b, bmax * (1 - 1e-9)))
    # golden-section refinement in log(beta) around each block's best grid point
    lo = np.empty(count)
    hi = np.empty(count)
    for b in range(count):
        i = int(np.argmin(grid_vals[:, b]))
        lo[b] = math.log(bmax[b] * grid_r[max(i - 1, 0)] * (0.5 if i == 0 else 1.0))
        hi[b] = math.log(bmax[b] * (grid_r[i + 1] if i + 1 < len(grid_r) else 1 - 1e-6))
    phi = (math.sqrt(5) - 1) / 2
    x1 = hi - phi * (hi - lo)
    x2 = lo + phi * (hi - lo)
    f1 = evaluate(np.exp(x1))
    f2 = evaluate(np.exp(x2))
    for _ in range(_GOLDEN_STEPS):
        left = f1 <= f2  # minimum in [lo, x2] where True, in [x1, hi] where False
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        nx1 = np.where(left, hi - phi * (hi - lo), x2)
        nx2 = np.where(left, x1, lo + phi * (hi - lo))
        fe = evaluate(np.exp(np.where(left, nx1, nx2)))
        f1, f2 = np.where(left, fe, f2), np.where(left, f1, fe)
        x1, x2 = nx1, nx2

    a_fr = fraction(gains.alpha0) + fraction(gains.alpha1)
    mlo, mhi = fraction(m_lo), fraction(m_hi)
    n = gains.n
    per_unit = np.full((3, n), math.inf)
    verified = np.zeros((3, n), dtype=bool)
    ellipsoids: dict[tuple[int, int], _Ellipsoid] = {}
    details: list[dict[str, Any]] = []
    for b, (u, k) in enumerate(blocks):
        kp, ki = fraction(pairs[u][0]), fraction(pairs[u][1])
        cands = sorted(history[b], key=lambda c: c[0])
        found = None
        for val, beta, v in cands[:4]:
            res = _verify_candidate(kp, ki, a_fr, mlo, mhi, k, beta, v)
            if res is not None:
                found = (val, beta, v, res)
                break
        info: dict[str, Any] = {"joint_gains": pairs[u], "component": COMPONENTS[k],
                                "candidates": len(cands)}
        if found is not None:
            val, beta, v, (lev, d, bq, data) = found
            for j in range(n):
                if index[j] != u:
                    continue
                ell = _Ellipsoid(lev, d, j, k, {"kind": "sdp", **data})
                ellipsoids[(k, j)] = ell
                per_unit[k, j] = sqrt_up(ell.bound_sq(Fraction(1)))
                verified[k, j] = True
            info.update({"beta": float(bq), "p_xi": [[float(v[0]), float(v[1])],
                                                     [float(v[1]), float(v[2])]],
                         "s": float(v[3]), "mu": float(data["mu"]), "repair": data["repair"],
                         "solver_value": val})
        else:
            info["error"] = "no candidate passed the exact re-check"
        details.append(info)
    details.append({"solves": len(statuses),
                    "non_optimal": sum(s != "optimal" for s in statuses)})
    return MethodBounds(
        "sdp",
        "invariant ellipsoid of V = s/2 h^T M h + 1/2 xi^T P_xi xi (family containing the "
        "paper's V), Vdot + beta V <= mu |w|^2 by SDP with a line search on beta, m_lo <= M <= "
        "m_hi; one certificate per joint and component",
        per_unit, verified, bool(verified.all()) and certified, details,
        time.perf_counter() - t0, ellipsoids)


def peak_bounds(gains: PIDGains, m_lo: float, m_hi: float, *, certified: bool = True,
                sdp: bool = True) -> PeakBounds:
    """Sound ||x||_inf bounds (a) and, if ``sdp``, (b), per unit W.

    Parameters
    ----------
    gains : PIDGains
    m_lo, m_hi : float
        Inertia bounds m_lo I <= M(q) <= m_hi I over the joint ranges (3.3), 0 < m_lo <= m_hi.
    certified : bool
        Whether m_lo, m_hi are proved (``Bound.certified``); bounds are marked sound only then.
    sdp : bool
        Also run the SDP method (b).
    """
    try:
        lo, hi = float(m_lo), float(m_hi)
    except (TypeError, ValueError):
        raise ValidationError("inertia_bounds", "two numbers 0 < m_lo <= m_hi",
                              (m_lo, m_hi)) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValidationError("inertia_bounds", "two finite numbers 0 < m_lo <= m_hi", (lo, hi))
    level = _level_set(gains, lo, hi, certified)
    sdp_bounds = _sdp(gains, lo, hi, certified) if sdp else None
    return PeakBounds(gains, lo, hi, bool(certified), level, sdp_bounds)
