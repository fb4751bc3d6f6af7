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
    iss : bool
        Theorem 1's conditions hold (decided in exact arithmetic).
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
    timings : dict
        Seconds per stage (numpy, sdp, exact, peak).
    """

    gains: PIDGains
    n: int
    lambda_min_T: float
    lambda_min_T_interval: tuple[float, float]
    lambda_per_joint: tuple[float, ...]
    paper_measure: float
    linf_gain: float
    eta: float
    iss: bool
    iss_conditions: dict[str, bool]
    lmi: dict[str, Any] | None
    exact: tuple[ExactBound, ...]
    exact_verified: bool
    t_positive_definite: bool = True
    inertia: InertiaData | None = None
    inertia_P_min: float | None = None
    peak: PeakBounds | None = None
    timings: dict[str, float] = field(default_factory=dict)

    # ---- verdicts ---------------------------------------------------------------------------
    def failures(self) -> list[str]:
        """What does not hold, in words (empty when everything certified holds)."""
        out: list[str] = []
        if not self.iss:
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
            "eta": self.eta,
            "iss": self.iss,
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
                "peak": "sound bounds on ||x||_inf per unit sup|w|_2 (zero initial state)",
            },
        }


# ---- inputs ---------------------------------------------------------------------------------

def _bound_value(b: Any, name: str) -> tuple[float, bool]:
    """(value, certified) from a Bound-like object or a number (a number counts as given)."""
    if hasattr(b, "value"):
        return float(b.value), bool(getattr(b, "certified", False))
    try:
        return float(b), True
    except (TypeError, ValueError):
        raise ValidationError(name, "a number or a Bound", b) from None


def _inertia(model: EulerLagrangeModel | None, n: int, bounds: Any,
             vertices: Any) -> InertiaData | None:
    source = "given"
    certified = True
    lo = hi = None
    if bounds is not None:
        if isinstance(bounds, (str, bytes)) or not hasattr(bounds, "__len__") or len(bounds) != 2:
            raise ValidationError("inertia_bounds", "a pair (m_lo, m_hi)", bounds)
        (lo, c1), (hi, c2) = (_bound_value(bounds[0], "inertia_bounds[0]"),
                              _bound_value(bounds[1], "inertia_bounds[1]"))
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


# ---- the certificate --------------------------------------------------------------------------

def certify(gains: PIDGains | Mapping[str, Any], model: EulerLagrangeModel | str | None = None,
            *, inertia_bounds: Sequence[Any] | None = None,
            inertia_vertices: Sequence[Any] | None = None, sdp: bool = True,
            peak: bool = True, peak_sdp: bool = True, strict: bool = False) -> Certificate:
    """Certify PID gains (Theorems 1 and 2, SDP versions, exact re-checks, peak bounds).

    Parameters
    ----------
    gains : PIDGains or any form :func:`elgain_opt.gains.as_gains` accepts
        The gains (a mapping, design.json, a gains file, ...), validated there.
    model : EulerLagrangeModel or str, optional
        For the model-dependent parts: inertia bounds m_lo, m_hi (3.3) from
        :func:`elgain_opt.model.properties.inertia_bounds` and vertex matrices from
        :func:`elgain_opt.model.properties.inertia_vertices`. A string goes through
        :func:`elgain_opt.load_model`.
    inertia_bounds : (m_lo, m_hi), optional
        Numbers (taken as proved by the caller) or ``Bound`` objects; override the model's.
    inertia_vertices : sequence of (n, n) arrays, optional
        Matrices whose convex hull contains M(q); override the model's.
    sdp : bool
        Run the SDPs (a)-(c) with cvxpy + Clarabel.
    peak : bool
        Compute the sound ||x||_inf bounds (needs inertia data).
    peak_sdp : bool
        Include the SDP method (b) of the peak bounds.
    strict : bool
        Raise :class:`CertificateFailed` when something does not hold.

    Returns
    -------
    Certificate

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
    n = g.n

    # ---- numpy path ------------------------------------------------------------------------
    t0 = time.perf_counter()
    blocks = stack(t_block, g.kp, g.ki)
    w, vecs = np.linalg.eigh(blocks)
    per_joint = w[:, 0]
    jmin = int(np.argmin(per_joint))
    lam = float(per_joint[jmin])
    measure = paper_measure(g.alpha1, lam)
    linf = math.sqrt(n / g.alpha0) * measure
    eta = float(min(np.min(g.ki ** 2), np.min(g.kp ** 2 - 2 * g.ki), 1.0))
    kp_fr = [fraction(v) for v in g.kp]
    ki_fr = [fraction(v) for v in g.ki]
    a0_fr, a1_fr = fraction(g.alpha0), fraction(g.alpha1)
    conditions = {
        "alpha_positive": a0_fr + a1_fr > 0,
        "kp_positive_diagonal": all(v > 0 for v in kp_fr),
        "ki_positive_diagonal": all(v > 0 for v in ki_fr),
        "kp2_greater_than_2ki": all(p * p > 2 * i for p, i in zip(kp_fr, ki_fr, strict=True)),
    }
    conditions["eta_positive"] = conditions["ki_positive_diagonal"] and \
        conditions["kp2_greater_than_2ki"]
    inertia = _inertia(model, n, inertia_bounds, inertia_vertices)
    timings["numpy"] = time.perf_counter() - t0

    # ---- SDPs ------------------------------------------------------------------------------
    lmi: dict[str, Any] | None = None
    sdp_a = sdp_b = sdp_c = None
    t0 = time.perf_counter()
    diss_B = np.diag([g.alpha1] * 3 + [0.0])
    diss_A = [np.array(dissipation_block(float(p), float(i), g.alpha0, g.alpha1, 0.0))
              for p, i in zip(g.kp, g.ki, strict=True)]
    if inertia is not None:
        if inertia.vertices is not None:
            P_mats = [np.array(p_dense(list(g.kp), list(g.ki), g.alpha, v.tolist()), dtype=float)
                      for v in inertia.vertices]
            P_method = f"P(M) at the {len(P_mats)} vertices of the inertia range"
        else:
            P_mats = list(stack(p_block, g.kp, g.ki, g.alpha, inertia.m_lo))
            P_method = "P(m_lo I) per joint (P(M) >= P(m_lo I) for M >= m_lo I)"
    if sdp:
        from .lmi import max_margin  # cvxpy loads only when an SDP is asked for

        sdp_a = max_margin("lambda_min(T)", list(blocks))
        sdp_b = max_margin("dissipation rate rho of (4.24)", diss_A, [diss_B] * n)
        if inertia is not None:
            sdp_c = max_margin("min lambda_min(P(M))", P_mats)
    timings["sdp"] = time.perf_counter() - t0

    # ---- exact re-checks -------------------------------------------------------------------
    t0 = time.perf_counter()
    proofs: list[ExactBound] = []
    T_fr = [t_block(p, i) for p, i in zip(kp_fr, ki_fr, strict=True)]
    t_scale = float(np.abs(blocks).max())
    t_floor = _accuracy(None, t_scale)

    def t_minus(t: Fraction) -> list:
        return [[[b[r][c] - (t if r == c else 0) for c in range(3)] for r in range(3)]
                for b in T_fr]

    proof_T = prove_lower_bound("lambda_min(T) [numpy]", lam, t_minus, floor=t_floor)
    proofs.append(proof_T)
    # T > 0 itself, by exact LDL^T with every pivot positive (holds even when the margin is
    # too small to be separated from 0 by the rounding above)
    t_definite = all(ldl_psd(b).definite for b in T_fr)
    upper = rayleigh_quotient(T_fr[jmin], vecs[jmin, :, 0])
    interval = (proof_T.certified_float if proof_T.verified else -math.inf, float_up(upper))
    all_ok = proof_T.verified and t_definite

    def diss_minus(rho: Fraction) -> list:
        return [dissipation_block(p, i, a0_fr, a1_fr, rho)
                for p, i in zip(kp_fr, ki_fr, strict=True)]

    D = stack(d_block, g.kp, g.ki)
    rho_np = float(np.linalg.eigvalsh(blocks + (g.alpha0 / g.alpha1) * D)[:, 0].min())
    d_scale = max(float(np.abs(a).max()) for a in diss_A)
    if sdp:
        for res, build, scale in ((sdp_a, t_minus, t_scale), (sdp_b, diss_minus, d_scale)):
            if res is not None and res.certificate and res.value is not None:
                pr = prove_lower_bound(f"{res.name} [SDP]", res.value, build,
                                       floor=_accuracy(res.tolerance, scale))
                proofs.append(pr)
                all_ok = all_ok and pr.verified
            else:
                all_ok = False
    P_min = None
    if inertia is not None:
        if inertia.vertices_exact is not None:
            P_fr = [p_dense(kp_fr, ki_fr, a0_fr + a1_fr, v) for v in inertia.vertices_exact]
        else:
            P_fr = [p_block(p, i, a0_fr + a1_fr, fraction(inertia.m_lo))
                    for p, i in zip(kp_fr, ki_fr, strict=True)]

        def p_minus(t: Fraction) -> list:
            k = len(P_fr[0])
            return [[[m[r][c] - (t if r == c else 0) for c in range(k)] for r in range(k)]
                    for m in P_fr]

        p_np = float(min(np.linalg.eigvalsh(m)[0] for m in P_mats))
        p_scale = max(float(np.abs(m).max()) for m in P_mats)
        claims = [("min lambda_min(P(M)) [numpy]", p_np, _accuracy(None, p_scale))]
        if sdp:
            if sdp_c is not None and sdp_c.certificate and sdp_c.value is not None:
                claims.append(("min lambda_min(P(M)) [SDP]", sdp_c.value,
                               _accuracy(sdp_c.tolerance, p_scale)))
            else:
                all_ok = False
        for name, val, floor in claims:
            pr = prove_lower_bound(name, val, p_minus, floor=floor)
            proofs.append(pr)
            all_ok = all_ok and pr.verified
            if pr.verified and pr.certified is not None:
                P_min = pr.certified_float if P_min is None else min(P_min, pr.certified_float)
    timings["exact"] = time.perf_counter() - t0

    if sdp:
        lmi = {
            "lambda": sdp_a.value if sdp_a else None,
            "status": sdp_a.status if sdp_a else "not run",
            "certified_lower": next((p.certified_float for p in proofs
                                     if p.name == "lambda_min(T) [SDP]"), None),
            "dual_trace": float(sum(np.trace(z) for z in sdp_a.dual)) if sdp_a else None,
            "solve_time": sdp_a.solve_time if sdp_a else None,
            "dissipation": {
                "rho": sdp_b.value if sdp_b else None,
                "rho_numpy": rho_np,
                "status": sdp_b.status if sdp_b else "not run",
                "certified_lower": next((p.certified_float for p in proofs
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
                "method": P_method,
                "certified_lower": P_min,
            },
        }

    # ---- peak bounds -----------------------------------------------------------------------
    t0 = time.perf_counter()
    pk = None
    if peak and inertia is not None:
        pk = peak_bounds(g, inertia.m_lo, inertia.m_hi, certified=inertia.certified,
                         sdp=peak_sdp)
    timings["peak"] = time.perf_counter() - t0

    cert = Certificate(
        gains=g, n=n, lambda_min_T=lam, lambda_min_T_interval=interval,
        lambda_per_joint=tuple(float(v) for v in per_joint), paper_measure=measure,
        linf_gain=linf, eta=eta, iss=all(conditions.values()), iss_conditions=conditions,
        lmi=lmi, exact=tuple(proofs), exact_verified=bool(all_ok),
        t_positive_definite=t_definite, inertia=inertia,
        inertia_P_min=P_min, peak=pk, timings=timings,
    )
    if strict:
        cert.require()
    return cert
