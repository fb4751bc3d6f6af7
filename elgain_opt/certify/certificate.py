"""Certificates for PID gains: Theorems 1 and 2, their SDP versions, exact re-checks, peak bounds.

:func:`certify` computes, for :class:`~elgain_opt.gains.PIDGains` alone (Section 4.1):

* lambda_min(T) of Theorem 2, joint by joint (T is a permutation of n 3 x 3 blocks);
* the paper's measure sqrt(1 / (alpha1 lambda_min(T))) (Table 1's last row) and the L_inf gain
  sqrt(n / alpha0) times it (4.22) -- both *the paper's*, bounding gamma of Theorem 2, which is
  not ||x||_inf (README, "How to read a certificate");
* eta of (4.20) and Theorem 1's conditions (disturbance ISS);
* SDP versions with cvxpy + Clarabel (:mod:`elgain_opt.certify.lmi`): (a) lambda_min(T) as
  max t s.t. T - t I >= 0; (b) the decay rate certified by the dissipation inequality (4.24)
  written as an LMI in (x, w); (c) with inertia data, min over the inertia range of
  lambda_min(P(M)) of (4.9);
* an exact rational re-check of every eigenvalue and LMI margin (:mod:`elgain_opt.certify.exact`);

and, given inertia bounds (from a model or explicitly), sound bounds on ||x||_inf
(:mod:`elgain_opt.certify.peak`), available through :meth:`Certificate.x_bound`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from ..errors import CertificateFailed, ValidationError
from ..gains import PIDGains, as_gains
from ..model.euler_lagrange import EulerLagrangeModel
from .cache import cached_closed_loop, cached_margin, cached_reference_bounds
from .closed_loop import ClosedLoopResult, NoiseBound, Status, closed_loop_certificate
from .exact import (
    ExactBound,
    float_up,
    fraction,
    fraction_matrix,
    ldl_psd,
    prove_lower_bound,
    rayleigh_quotient,
)
from .joint_blocks import d_block, dissipation_block, p_block, p_dense, stack, t_block
from .peak import PeakBounds, peak_bounds
from .reference import ReferenceBounds

__all__ = ["Certificate", "InertiaData", "certify", "lambda_min_T", "paper_measure"]

_EPS = np.finfo(float).eps


def _accuracy(tolerance: float | None, scale: float) -> float:
    """Absolute accuracy of a claimed margin of matrices of entries up to ``scale``.

    An eigenvalue from LAPACK is accurate to a few ulps of the norm; an SDP value to about the
    solver tolerance times it. Used as the absolute slack floor of the exact re-check.
    """
    rel = 64 * _EPS if tolerance is None else max(64 * _EPS, 10 * tolerance)
    return rel * scale


def lambda_min_T(kp: Sequence[float], ki: Sequence[float]) -> tuple[float, np.ndarray]:
    """lambda_min(T) of Theorem 2 from the per-joint 3 x 3 blocks, and each block's value."""
    blocks = stack(t_block, np.asarray(kp, dtype=float), np.asarray(ki, dtype=float))
    per_joint = np.linalg.eigvalsh(blocks)[:, 0]
    return float(per_joint.min()), per_joint


def paper_measure(alpha1: float, lam: float) -> float:
    """The paper's performance measure sqrt(1 / (alpha1 lambda_min(T))) (Table 1, (4.22))."""
    return math.sqrt(1.0 / (alpha1 * lam))


@dataclass(frozen=True)
class InertiaData:
    """Inertia information used by the model-dependent certificates.

    Attributes
    ----------
    m_lo, m_hi : float
        m_lo I <= M(q) <= m_hi I over the joint ranges (3.3).
    certified : bool
        Whether both bounds are proved (not merely sampled).
    source : str
        Where they come from.
    vertices : list of ndarray or None
        Matrices whose convex hull contains M(q) over the ranges (P(M) is affine in M, so an
        LMI holding at the vertices holds on the range).
    vertices_exact : list or None
        The same as exact rationals (for the exact re-check), when available.
    """

    m_lo: float
    m_hi: float
    certified: bool
    source: str
    vertices: list[np.ndarray] | None = None
    vertices_exact: list[list[list[Fraction]]] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"m_lo": self.m_lo, "m_hi": self.m_hi, "certified": self.certified,
                "source": self.source,
                "vertices": None if self.vertices is None else len(self.vertices)}


@dataclass(frozen=True)
class Certificate:
    """What :func:`certify` proves about a set of gains.

    The documented fields (docs/architecture.md, ``elgain certify``) are ``n``,
    ``lambda_min_T``, ``paper_measure``, ``linf_gain``, ``eta``, ``iss``, ``lmi`` and
    ``exact_verified``. ``paper_measure`` and ``linf_gain`` are the
    paper's quantities (they bound gamma of Theorem 2, not ||x||_inf); the sound ||x||_inf
    bounds are in ``peak`` and :meth:`x_bound`.

    Attributes
    ----------
    gains : PIDGains
    n : int
    lambda_min_T : float
        lambda_min(T) (numpy, per-joint blocks).
    lambda_min_T_interval : (float, float)
        Exactly proved lo <= lambda_min(T) <= hi (LDL^T of T - lo I; a Rayleigh quotient).
    lambda_per_joint : tuple of float
        lambda_min of each joint's block of T.
    paper_measure : float
        sqrt(1 / (alpha1 lambda_min(T))), the paper's measure (Table 1).
    linf_gain : float
        sqrt(n / alpha0) * paper_measure, the paper's bound (4.22) on ||gamma||_inf/||w||_inf.
    eta : float
        min(lambda_min(K_I^2), lambda_min(K_P^2 - 2 K_I), 1) of (4.20).
    iss_if_w_external : bool
        Theorem 1's conditions hold (decided in exact arithmetic). Theorem 1 treats w of (4.3)
        as an external input; w contains the error itself, so this is *not* stability of the
        closed loop (that is ``closed_loop``). ``iss`` is an alias kept for old callers.
    iss_conditions : dict
        Each condition of Theorem 1.
    lmi : dict or None
        SDP results: ``lambda``/``status`` (a), ``dissipation`` (b), ``inertia`` (c).
    exact : tuple of ExactBound
        Every exact re-check performed.
    exact_verified : bool
        True when every eigenvalue/LMI margin claimed here was proved exactly (an SDP that did
        not end ``optimal`` is not a certificate and counts as not verified) and T > 0 was
        proved by exact LDL^T.
    t_positive_definite : bool
        T > 0 proved exactly (every pivot of the rational LDL^T of each block positive).
    inertia : InertiaData or None
    inertia_P_min : float or None
        Proved lower bound on lambda_min(P(M)) over the inertia range ((4.9), V > 0).
    peak : PeakBounds or None
        Sound ||x||_inf bounds per unit W (needs inertia data).
    closed_loop : ClosedLoopResult or None
        The closed-loop certificate (:mod:`elgain_opt.certify.closed_loop`): ``proved`` with a
        priori bounds, ``not_proved`` or ``disproved``; None without a model.
    timings : dict
        Seconds per stage (numpy, sdp, exact, peak, closed_loop).
    """

    gains: PIDGains
    n: int
    lambda_min_T: float
    lambda_min_T_interval: tuple[float, float]
    lambda_per_joint: tuple[float, ...]
    paper_measure: float
    linf_gain: float
    eta: float
    iss_if_w_external: bool
    iss_conditions: dict[str, bool]
    lmi: dict[str, Any] | None
    exact: tuple[ExactBound, ...]
    exact_verified: bool
    t_positive_definite: bool = True
    inertia: InertiaData | None = None
    inertia_P_min: float | None = None
    peak: PeakBounds | None = None
    closed_loop: ClosedLoopResult | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def iss(self) -> bool:
        """Alias of :attr:`iss_if_w_external` (Theorem 1, conditional on w being external)."""
        return self.iss_if_w_external

    # ---- verdicts ---------------------------------------------------------------------------
    def failures(self) -> list[str]:
        """What does not hold, in words (empty when everything certified holds).

        The closed-loop certificate comes first: without a model it was not computed, which is
        a failure (nothing then says the loop stays bounded).
        """
        out: list[str] = []
        cl = self.closed_loop
        if cl is None:
            out.append("closed-loop certificate not computed (it needs a model)")
        elif cl.status is not Status.PROVED:
            out.append(f"closed loop {cl.status.value}: {cl.summary()}")
        if not self.iss_if_w_external:
            bad = [k for k, v in self.iss_conditions.items() if not v]
            out.append(f"Theorem 1's conditions fail: {', '.join(bad)}")
        if not self.t_positive_definite:
            out.append("T > 0 not proved by exact LDL^T")
        out.extend(f"exact re-check of {e.name} failed: {e.reason}"
                   for e in self.exact if not e.verified)
        if self.lmi is not None:
            for key, res in (("lambda_min(T) SDP", self.lmi),
                             ("dissipation SDP", self.lmi.get("dissipation")),
                             ("inertia SDP", self.lmi.get("inertia"))):
                if res is not None and res.get("status") != "optimal":
                    out.append(f"{key} ended {res.get('status')!r}, which is not a certificate")
        if self.inertia is not None:
            if self.inertia_P_min is None or self.inertia_P_min <= 0:
                out.append("P(M) > 0 over the inertia range is not proved")
            if not self.inertia.certified:
                out.append("inertia bounds are estimates, not proved")
        return out

    @property
    def holds(self) -> bool:
        """Every certificate computed holds (see :meth:`failures`)."""
        return not self.failures()

    def require(self) -> Certificate:
        """Return self if :attr:`holds`, else raise :class:`CertificateFailed`."""
        bad = self.failures()
        if bad:
            raise CertificateFailed("; ".join(bad))
        return self

    # ---- bounds -----------------------------------------------------------------------------
    def x_bound(self, W: float, x0: Sequence[float] | None = None) -> dict[str, Any]:
        """Bounds for sup_t |w(t)|_2 <= W: sound ||x||_inf bounds and, apart, the paper's.

        Returns
        -------
        dict
            ``level_set`` (a) and ``sdp`` (b): sound per-component bounds (``eps``, ``e``,
            ``edot`` per joint, their ``*_inf`` maxima and ``x_inf``), ``x_inf`` the best
            sound bound, ``sound``; and ``paper``: the paper's measure, L_inf gain and
            ``gamma_bound`` = linf_gain * W (Theorem 2 with ||w||_inf <= |w|_2 <= W), which
            bounds gamma of Theorem 2 and is *not* a bound on ||x||_inf.
        """
        if self.peak is None:
            raise ValidationError(
                "model", "a model or inertia_bounds=(m_lo, m_hi) for the sound ||x||_inf bound",
                "neither was given to certify()")
        out = self.peak.x_bound(W, x0)
        out["paper"] = {
            "measure": self.paper_measure,
            "linf_gain": self.linf_gain,
            "gamma_bound": self.linf_gain * out["W"],
            "note": "the paper's (4.22): bounds gamma of Theorem 2 for ||w||_inf <= W; "
                    "not a bound on ||x||_inf",
        }
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form with the documented keys first (docs/architecture.md)."""
        lo, hi = self.lambda_min_T_interval
        return {
            "n": self.n,
            "lambda_min_T": self.lambda_min_T,
            "paper_measure": self.paper_measure,
            "linf_gain": self.linf_gain,
            "closed_loop": None if self.closed_loop is None else self.closed_loop.to_dict(),
            "eta": self.eta,
            "iss_if_w_external": self.iss_if_w_external,
            "lmi": self.lmi,
            "exact_verified": self.exact_verified,
            "holds": self.holds,
            "failures": self.failures(),
            "gains": self.gains.to_dict(),
            "lambda_min_T_certified": {"lower": lo, "upper": hi},
            "lambda_per_joint": list(self.lambda_per_joint),
            "iss_conditions": self.iss_conditions,
            "T_positive_definite": self.t_positive_definite,
            "exact": [e.to_dict() for e in self.exact],
            "inertia": None if self.inertia is None else self.inertia.to_dict(),
            "inertia_P_min": self.inertia_P_min,
            "peak": None if self.peak is None else self.peak.to_dict(),
            "timings": self.timings,
            "labels": {
                "paper_measure": "the paper's measure sqrt(1/(alpha1 lambda_min(T))) (Table 1)",
                "linf_gain": "the paper's (4.22): bound on ||gamma||_inf / ||w||_inf, not on "
                             "||x||_inf",
                "peak": "sound bounds on ||x||_inf per unit sup|w|_2 (zero initial state), "
                        "conditional on w being external",
                "iss_if_w_external": "Theorem 1's conditions; Theorem 1 treats w of (4.3) as "
                                     "external, but w contains the error: not stability",
                "closed_loop": "the closed-loop certificate: a priori bounds for every run of "
                               "the reference and disturbance class (status proved), or the "
                               "inequality that failed, or a witness of instability",
            },
        }


# ---- inputs ---------------------------------------------------------------------------------

def _bound_value(b: Any, name: str, certified: bool) -> tuple[float, bool]:
    """(value, certified) from a Bound-like object or a number (certified only when the caller
    says so, ``inertia_certified=True``)."""
    if hasattr(b, "value"):
        return float(b.value), bool(getattr(b, "certified", False))
    try:
        return float(b), bool(certified)
    except (TypeError, ValueError):
        raise ValidationError(name, "a number or a Bound", b) from None


def _inertia(model: EulerLagrangeModel | None, n: int, bounds: Any,
             vertices: Any, bounds_certified: bool = False) -> InertiaData | None:
    source = "given"
    certified = True
    lo = hi = None
    if bounds is not None:
        if isinstance(bounds, (str, bytes)) or not hasattr(bounds, "__len__") or len(bounds) != 2:
            raise ValidationError("inertia_bounds", "a pair (m_lo, m_hi)", bounds)
        (lo, c1), (hi, c2) = (_bound_value(bounds[0], "inertia_bounds[0]", bounds_certified),
                              _bound_value(bounds[1], "inertia_bounds[1]", bounds_certified))
        certified = c1 and c2
    elif model is not None:
        from ..model.properties import inertia_bounds as model_inertia_bounds

        blo, bhi = model_inertia_bounds(model)
        lo, hi = float(blo.value), float(bhi.value)
        certified = bool(blo.certified and bhi.certified)
        source = f"model {model.name}: {blo.method}"
    verts = verts_exact = None
    if vertices is not None:
        verts = [np.asarray(v, dtype=float) for v in vertices]
        verts_exact = [fraction_matrix(v) for v in vertices]
    elif model is not None:
        from ..model.properties import inertia_vertices

        numeric = inertia_vertices(model)
        if numeric is not None:
            verts = [np.asarray(v, dtype=float) for v in numeric]
            verts_exact = [fraction_matrix(v) for v in inertia_vertices(model, exact=True)]
    if verts is not None:
        for k, v in enumerate(verts):
            if v.shape != (n, n) or not np.all(np.isfinite(v)) or not np.allclose(v, v.T):
                raise ValidationError(f"inertia_vertices[{k}]",
                                      f"a finite symmetric {n}x{n} matrix", v.tolist())
        if lo is None:
            eigs = np.array([np.linalg.eigvalsh(v) for v in verts])
            lo, hi = float(eigs[:, 0].min()), float(eigs[:, -1].max())
            lo, hi = lo * (1 - 1e-12), hi * (1 + 1e-12)
            source = "extreme eigenvalues of the given vertices (widened by 1e-12)"
    if lo is None or hi is None:
        return None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValidationError("inertia_bounds", "finite 0 < m_lo <= m_hi", (lo, hi))
    return InertiaData(lo, hi, certified, source, verts, verts_exact)


# ---- the certificate, step by step -------------------------------------------------------------

@dataclass(frozen=True)
class TheoremQuantities:
    """Step 1: Theorems 1 and 2 from the gains alone (numpy, per-joint 3 x 3 blocks of T)."""

    blocks: np.ndarray
    vectors: np.ndarray
    per_joint: np.ndarray
    jmin: int
    lam: float
    measure: float
    linf: float
    eta: float
    conditions: dict[str, bool]


def theorem_quantities(g: PIDGains) -> TheoremQuantities:
    """lambda_min(T), the paper's measure and L_inf gain (4.22), eta (4.20), Theorem 1's
    conditions (decided in exact arithmetic)."""
    blocks = stack(t_block, g.kp, g.ki)
    w, vecs = np.linalg.eigh(blocks)
    per_joint = w[:, 0]
    jmin = int(np.argmin(per_joint))
    lam = float(per_joint[jmin])
    measure = paper_measure(g.alpha1, lam)
    kp_fr = [fraction(v) for v in g.kp]
    ki_fr = [fraction(v) for v in g.ki]
    conditions = {
        "alpha_positive": fraction(g.alpha0) + fraction(g.alpha1) > 0,
        "kp_positive_diagonal": all(v > 0 for v in kp_fr),
        "ki_positive_diagonal": all(v > 0 for v in ki_fr),
        "kp2_greater_than_2ki": all(p * p > 2 * i for p, i in zip(kp_fr, ki_fr, strict=True)),
    }
    conditions["eta_positive"] = conditions["ki_positive_diagonal"] and \
        conditions["kp2_greater_than_2ki"]
    return TheoremQuantities(blocks, vecs, per_joint, jmin, lam, measure,
                             math.sqrt(g.n / g.alpha0) * measure,
                             float(min(np.min(g.ki ** 2), np.min(g.kp ** 2 - 2 * g.ki), 1.0)),
                             conditions)


@dataclass(frozen=True)
class InertiaLMIs:
    """The P(M) matrices of (4.9) whose positivity is certified over the inertia range."""

    matrices: tuple[np.ndarray, ...]
    method: str


def inertia_lmis(g: PIDGains, inertia: InertiaData) -> InertiaLMIs:
    """P(M) at the inertia vertices, or per joint at m_lo (P(M) >= P(m_lo I))."""
    if inertia.vertices is not None:
        mats = [np.array(p_dense(list(g.kp), list(g.ki), g.alpha, v.tolist()), dtype=float)
                for v in inertia.vertices]
        return InertiaLMIs(tuple(mats), f"P(M) at the {len(mats)} vertices of the inertia range")
    return InertiaLMIs(tuple(stack(p_block, g.kp, g.ki, g.alpha, inertia.m_lo)),
                       "P(m_lo I) per joint (P(M) >= P(m_lo I) for M >= m_lo I)")


@dataclass(frozen=True)
class SDPStep:
    """Step 2: the SDPs (a) lambda_min(T), (b) the dissipation rate of (4.24), (c) P(M) > 0."""

    a: Any
    b: Any
    c: Any
    dissipation_blocks: tuple[np.ndarray, ...]


def sdp_step(g: PIDGains, th: TheoremQuantities, lmis: InertiaLMIs | None,
             run: bool) -> SDPStep:
    """Solve the SDPs with cvxpy + Clarabel (only status ``optimal`` counts)."""
    diss_A = tuple(np.array(dissipation_block(float(p), float(i), g.alpha0, g.alpha1, 0.0))
                   for p, i in zip(g.kp, g.ki, strict=True))
    if not run:
        return SDPStep(None, None, None, diss_A)

    def margin(name: str, A: list, B: list | None = None) -> Any:
        # solver outputs recorded on disk (elgain_opt.certify.cache): exact_step re-proves
        # every value either way; a hit spares importing cvxpy and the solve
        def solve() -> Any:
            from .lmi import max_margin  # cvxpy loads only when an SDP is solved

            return max_margin(name, A, B)

        return cached_margin(name, A, B, solve)

    diss_B = np.diag([g.alpha1] * 3 + [0.0])
    a = margin("lambda_min(T)", list(th.blocks))
    b = margin("dissipation rate rho of (4.24)", list(diss_A), [diss_B] * g.n)
    c = margin("min lambda_min(P(M))", list(lmis.matrices)) if lmis is not None else None
    return SDPStep(a, b, c, diss_A)


@dataclass(frozen=True)
class ExactStep:
    """Step 3: every margin re-proved in rational arithmetic."""

    proofs: tuple[ExactBound, ...]
    interval: tuple[float, float]
    t_definite: bool
    all_ok: bool
    P_min: float | None
    rho_numpy: float


def exact_step(g: PIDGains, th: TheoremQuantities, sdps: SDPStep, inertia: InertiaData | None,
               lmis: InertiaLMIs | None, run_sdp: bool) -> ExactStep:
    """Exact LDL^T of T - t I, the dissipation blocks and P(M) - t I at the claimed margins."""
    kp_fr = [fraction(v) for v in g.kp]
    ki_fr = [fraction(v) for v in g.ki]
    a0_fr, a1_fr = fraction(g.alpha0), fraction(g.alpha1)
    proofs: list[ExactBound] = []
    T_fr = [t_block(p, i) for p, i in zip(kp_fr, ki_fr, strict=True)]
    t_scale = float(np.abs(th.blocks).max())

    def t_minus(t: Fraction) -> list:
        return [[[b[r][c] - (t if r == c else 0) for c in range(3)] for r in range(3)]
                for b in T_fr]

    proof_T = prove_lower_bound("lambda_min(T) [numpy]", th.lam, t_minus,
                                floor=_accuracy(None, t_scale))
    proofs.append(proof_T)
    # T > 0 itself, by exact LDL^T with every pivot positive (holds even when the margin is
    # too small to be separated from 0 by the rounding above)
    t_definite = all(ldl_psd(b).definite for b in T_fr)
    upper = rayleigh_quotient(T_fr[th.jmin], th.vectors[th.jmin, :, 0])
    interval = (proof_T.certified_float if proof_T.verified else -math.inf, float_up(upper))
    all_ok = proof_T.verified and t_definite

    def diss_minus(rho: Fraction) -> list:
        return [dissipation_block(p, i, a0_fr, a1_fr, rho)
                for p, i in zip(kp_fr, ki_fr, strict=True)]

    D = stack(d_block, g.kp, g.ki)
    rho_np = float(np.linalg.eigvalsh(th.blocks + (g.alpha0 / g.alpha1) * D)[:, 0].min())
    d_scale = max(float(np.abs(a).max()) for a in sdps.dissipation_blocks)
    if run_sdp:
        for res, build, scale in ((sdps.a, t_minus, t_scale), (sdps.b, diss_minus, d_scale)):
            if res is not None and res.certificate and res.value is not None:
                pr = prove_lower_bound(f"{res.name} [SDP]", res.value, build,
                                       floor=_accuracy(res.tolerance, scale))
                proofs.append(pr)
                all_ok = all_ok and pr.verified
            else:
                all_ok = False
    P_min = None
    if inertia is not None and lmis is not None:
        if inertia.vertices_exact is not None:
            P_fr = [p_dense(kp_fr, ki_fr, a0_fr + a1_fr, v) for v in inertia.vertices_exact]
        else:
            P_fr = [p_block(p, i, a0_fr + a1_fr, fraction(inertia.m_lo))
                    for p, i in zip(kp_fr, ki_fr, strict=True)]

        def p_minus(t: Fraction) -> list:
            k = len(P_fr[0])
            return [[[m[r][c] - (t if r == c else 0) for c in range(k)] for r in range(k)]
                    for m in P_fr]

        p_np = float(min(np.linalg.eigvalsh(m)[0] for m in lmis.matrices))
        p_scale = max(float(np.abs(m).max()) for m in lmis.matrices)
        claims = [("min lambda_min(P(M)) [numpy]", p_np, _accuracy(None, p_scale))]
        if run_sdp:
            if sdps.c is not None and sdps.c.certificate and sdps.c.value is not None:
                claims.append(("min lambda_min(P(M)) [SDP]", sdps.c.value,
                               _accuracy(sdps.c.tolerance, p_scale)))
            else:
                all_ok = False
        for name, val, floor in claims:
            pr = prove_lower_bound(name, val, p_minus, floor=floor)
            proofs.append(pr)
            all_ok = all_ok and pr.verified
            if pr.verified and pr.certified is not None:
                P_min = pr.certified_float if P_min is None else min(P_min, pr.certified_float)
    return ExactStep(tuple(proofs), interval, t_definite, bool(all_ok), P_min, rho_np)


def lmi_report(g: PIDGains, sdps: SDPStep, ex: ExactStep, lmis: InertiaLMIs | None,
               inertia: InertiaData | None) -> dict[str, Any]:
    """The ``lmi`` entry of the certificate (JSON-ready)."""
    sdp_a, sdp_b, sdp_c = sdps.a, sdps.b, sdps.c
    return {
        "lambda": sdp_a.value if sdp_a else None,
        "status": sdp_a.status if sdp_a else "not run",
        "certified_lower": next((p.certified_float for p in ex.proofs
                                 if p.name == "lambda_min(T) [SDP]"), None),
        "dual_trace": float(sum(np.trace(z) for z in sdp_a.dual)) if sdp_a else None,
        "solve_time": sdp_a.solve_time if sdp_a else None,
        "dissipation": {
            "rho": sdp_b.value if sdp_b else None,
            "rho_numpy": ex.rho_numpy,
            "status": sdp_b.status if sdp_b else "not run",
            "certified_lower": next((p.certified_float for p in ex.proofs
                                     if p.name.startswith("dissipation") and
                                     p.name.endswith("[SDP]")), None),
            "measure": (paper_measure(g.alpha1, sdp_b.value)
                        if sdp_b and sdp_b.value and sdp_b.value > 0 else None),
            "note": "max rho with Vdot <= |w|^2/(2 alpha0) - alpha1 rho/2 |x|^2 (4.24) as an "
                    "LMI in (x, w); equals lambda_min(T + (alpha0/alpha1) D) >= "
                    "lambda_min(T)",
        },
        "inertia": None if inertia is None else {
            "lambda": sdp_c.value if sdp_c else None,
            "status": sdp_c.status if sdp_c else "not run",
            "method": None if lmis is None else lmis.method,
            "certified_lower": ex.P_min,
        },
    }


def default_reference(model: EulerLagrangeModel) -> Any:
    """The paper's reference for ``paper_2dof``, regulation anywhere in the ranges otherwise."""
    if model.name == "paper_2dof":
        return PAPER_REFERENCE
    return "regulation"


@dataclass(frozen=True)
class _PaperPieces:
    """The paper's reference (Section 5) as exact pieces, from the model stage."""

    name: str = "paper"

    def sympy_pieces(self, horizon: float | None = None):
        from ..model.robots import paper_reference_pieces

        return paper_reference_pieces()


#: The paper's reference, as the closed-loop certificate reads it.
PAPER_REFERENCE = _PaperPieces()


def closed_loop_step(g: PIDGains, model: EulerLagrangeModel | None, reference: Any,
                     disturbance_bound: float, dt: float | None, noise: NoiseBound | None,
                     horizon: float | None) -> ClosedLoopResult | None:
    """The closed-loop certificate (memoized per gains, model and scenario in the process, and
    on disk across processes: :mod:`elgain_opt.certify.cache`)."""
    if model is None:
        return None
    from ..numeric.cache import memoized

    ref = default_reference(model) if reference is None else reference
    if getattr(ref, "describe", None) and getattr(ref, "sympy_pieces", None) and \
            "paper (Section 5)" in ref.describe():
        ref = PAPER_REFERENCE  # the same trajectories: share the cached bounds
    key = ("closed_loop", g, model.fingerprint, ref, float(disturbance_bound), dt, noise,
           horizon)
    return memoized(key, lambda: cached_closed_loop(
        g, model, reference=ref, disturbance_bound=disturbance_bound, dt=dt, noise=noise,
        horizon=horizon, reference_key=_code_reference_key(ref),
        compute=lambda: closed_loop_certificate(
            g, model, reference=ref, reference_bounds=_bounds_or_none(model, ref, horizon),
            disturbance_bound=disturbance_bound, dt=dt, noise=noise, horizon=horizon)))


def _bounds_or_none(model: EulerLagrangeModel, ref: Any, horizon: float | None) -> Any:
    """The cached bounds of a reference with exact pieces (the certificate still takes the
    pieces themselves: its vertices follow the reference's tube); None otherwise."""
    rb = _reference_bounds(model, ref, horizon)
    return rb if isinstance(rb, ReferenceBounds) and hasattr(ref, "sympy_pieces") else None


def _reference_bounds(model: EulerLagrangeModel, ref: Any, horizon: float | None) -> Any:
    """The sound bounds of a reference with exact pieces, on disk
    (:func:`elgain_opt.certify.cache.cached_reference_bounds`) and computed by the
    certificate's own step (``closed_loop._ref_bounds``: its loop constants, its memo), so the
    certificate given them proves exactly what it would have from the pieces; other
    references as given."""
    if not hasattr(ref, "sympy_pieces") or isinstance(ref, (str, ReferenceBounds)):
        return ref
    from ..numeric.cache import memoized
    from .closed_loop import _loop_model, _ref_bounds

    def compute() -> ReferenceBounds:
        return _ref_bounds(model, ref, _loop_model(model), horizon)

    # a key of its own: closed_loop's memo (inside compute) keeps the computed bounds
    return memoized(("closed_loop_reference_cached", model.fingerprint, ref, horizon),
                    lambda: cached_reference_bounds(model, ref, horizon, compute,
                                                    _code_reference_key(ref)))


def _code_reference_key(ref: Any) -> list | None:
    """The certificate cache's key of the paper's reference: its pieces are
    :func:`elgain_opt.model.robots.paper_reference_pieces`, fixed by the package's sources
    (in every key), so building them with SymPy to key them (~50 ms) is not needed."""
    return ["code", "elgain_opt.model.robots.paper_reference_pieces"] \
        if ref is PAPER_REFERENCE else None


def certify(gains: PIDGains | Mapping[str, Any], model: EulerLagrangeModel | str | None = None,
            *, inertia_bounds: Sequence[Any] | None = None,
            inertia_vertices: Sequence[Any] | None = None, sdp: bool = True,
            peak: bool = True, peak_sdp: bool = True, strict: bool = False,
            inertia_certified: bool = False, closed_loop: bool | None = None,
            reference: Any = None, disturbance_bound: float = 0.0, dt: float | None = None,
            noise: NoiseBound | None = None, horizon: float | None = None) -> Certificate:
    """Certify PID gains: the closed loop first, then Theorems 1 and 2, SDPs, exact re-checks.

    Parameters
    ----------
    gains : PIDGains or any form :func:`elgain_opt.gains.as_gains` accepts
        The gains (a mapping, design.json, a gains file, ...), validated there.
    model : EulerLagrangeModel or str, optional
        For the model-dependent parts: the closed-loop certificate, inertia bounds m_lo, m_hi
        (3.3) and vertex matrices. A string goes through :func:`elgain_opt.load_model`.
    inertia_bounds : (m_lo, m_hi), optional
        ``Bound`` objects, or numbers -- proved only when ``inertia_certified=True``.
    inertia_vertices : sequence of (n, n) arrays, optional
        Matrices whose convex hull contains M(q); override the model's.
    sdp, peak, peak_sdp : bool
        Run the SDPs (a)-(c); compute the sound ||x||_inf bounds for external w (needs
        inertia data); include their SDP method (b).
    strict : bool
        Raise :class:`CertificateFailed` when something does not hold.
    inertia_certified : bool
        Plain numbers in ``inertia_bounds`` are proved bounds (the caller says so).
    closed_loop : bool, optional
        Compute the closed-loop certificate (default: when a model is given).
    reference, disturbance_bound, dt, noise, horizon
        The scenario of the closed-loop certificate
        (:func:`elgain_opt.certify.closed_loop.closed_loop_certificate`); the default reference
        is the paper's for ``paper_2dof`` and regulation anywhere in the ranges otherwise.

    Returns
    -------
    Certificate
        ``holds`` only when the closed loop is ``proved`` and every other check holds.

    Examples
    --------
    >>> c = certify(PIDGains([15, 15], [15, 15], 2, 32), sdp=False)
    >>> round(c.paper_measure, 4)
    0.1541
    """
    g = as_gains(gains)
    if isinstance(model, str):
        from ..model.load import load_model

        model = load_model(model)
    if model is not None and not isinstance(model, EulerLagrangeModel):
        raise ValidationError("model", "an EulerLagrangeModel or a model name/file",
                              type(model).__name__)
    if model is not None and model.n != g.n:
        raise ValidationError("model", f"a model with {g.n} joints like the gains",
                              f"{model.name} with n = {model.n}")
    timings: dict[str, float] = {}

    def timed(name: str, fn: Any, *args: Any) -> Any:
        t0 = time.perf_counter()
        out = fn(*args)
        timings[name] = time.perf_counter() - t0
        return out

    run_cl = model is not None if closed_loop is None else bool(closed_loop)
    cl = timed("closed_loop", closed_loop_step, g, model if run_cl else None, reference,
               disturbance_bound, dt, noise, horizon)
    th = timed("numpy", theorem_quantities, g)
    inertia = timed("inertia", _inertia, model, g.n, inertia_bounds, inertia_vertices,
                    inertia_certified)
    lmis = None if inertia is None else inertia_lmis(g, inertia)
    sdps = timed("sdp", sdp_step, g, th, lmis, sdp)
    ex = timed("exact", exact_step, g, th, sdps, inertia, lmis, sdp)
    lmi = lmi_report(g, sdps, ex, lmis, inertia) if sdp else None
    pk = None
    if peak and inertia is not None:
        pk = timed("peak", lambda: peak_bounds(g, inertia.m_lo, inertia.m_hi,
                                               certified=inertia.certified, sdp=peak_sdp))
    cert = Certificate(
        gains=g, n=g.n, lambda_min_T=th.lam, lambda_min_T_interval=ex.interval,
        lambda_per_joint=tuple(float(v) for v in th.per_joint), paper_measure=th.measure,
        linf_gain=th.linf, eta=th.eta, iss_if_w_external=all(th.conditions.values()),
        iss_conditions=th.conditions, lmi=lmi, exact=ex.proofs, exact_verified=ex.all_ok,
        t_positive_definite=ex.t_definite, inertia=inertia, inertia_P_min=ex.P_min, peak=pk,
        closed_loop=cl, timings=timings,
    )
    if strict:
        cert.require()
    return cert
