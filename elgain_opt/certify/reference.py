"""The inputs of the closed-loop certificate: sound bounds of a reference class and of the noise.

The certificate (:mod:`elgain_opt.certify.closed_loop`) treats the reference q_d(t), its
derivatives and the inverse dynamics along it as exogenous; it needs sound sup-bounds of each
(interval arithmetic on the exact pieces) and per-sample bounds of the measurement noise.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, Protocol

import numpy as np
import sympy as sp

from ..errors import ValidationError
from ..model.euler_lagrange import EulerLagrangeModel
from ..model.identities import lambdify_numpy
from ..model.properties import LoopConstants, inertia_bounds, loop_constants, numeric_only

__all__ = ["NoiseBound", "ReferenceBounds", "SympyReference", "gaussian_noise_bound",
           "reference_bounds"]


@dataclass(frozen=True)
class NoiseBound:
    """Per-joint bounds on the measurement noise, per controller sample.

    Attributes
    ----------
    position, velocity : float
        |n_q,i(t_k)| <= position, |n_v,i(t_k)| <= velocity for every joint and sample.
    probability : float
        Probability with which the bounds hold over the stated horizon (1 for a hard bound).
    description : str
        Where the bounds come from.
    """

    position: float = 0.0
    velocity: float = 0.0
    probability: float = 1.0
    description: str = "no measurement noise"

    def to_dict(self) -> dict[str, Any]:
        return {"position": self.position, "velocity": self.velocity,
                "probability": self.probability, "description": self.description}


def gaussian_noise_bound(velocity_std: float, position_std: float = 0.0, *, joints: int,
                         samples: int, confidence: float = 0.99) -> NoiseBound:
    """Bounds that Gaussian noise stays within over ``samples`` samples of ``joints`` joints.

    For N(0, s^2), P(|n| > z s) = 2 (1 - Phi(z)); with the union bound over the k = samples x
    joints x (number of noisy channels) draws, z = Phi^{-1}(1 - (1 - confidence) / (2 k))
    gives P(every draw within z s) >= confidence.
    """
    channels = (velocity_std > 0) + (position_std > 0)
    if channels == 0:
        return NoiseBound()
    k = samples * joints * channels
    z = NormalDist().inv_cdf(1 - (1 - confidence) / (2 * k))
    return NoiseBound(position=z * position_std, velocity=z * velocity_std,
                      probability=confidence,
                      description=f"Gaussian quantile z = {z:.4g} (union bound over {k} draws: "
                                  f"{samples} samples x {joints} joints x {channels} channel(s));"
                                  f" holds with probability >= {confidence}")


class SympyReference(Protocol):
    """What the certificate needs of a reference: exact pieces (see :func:`reference_bounds`)."""

    def sympy_pieces(self, horizon: float | None = None
                     ) -> tuple[sp.Symbol, list[tuple[float, float, list[sp.Expr]]], bool]:
        """(t, [(t0, t1, [q_d,i(t)])], periodic): q_d on [t0, t1] per piece; periodic means
        the pieces cover one period and repeat (else they cover [0, horizon])."""


@dataclass(frozen=True)
class ReferenceSlice:
    """Sound bounds of the reference over one slice [t0, t1] of its time (a chain's).

    Attributes
    ----------
    t0, t1 : float
        The slice.
    box : tuple of (lo, hi)
        Per joint, an interval containing q_d(t) for t in the slice.
    qd_joint, qdd_joint : tuple of float
        sup |qd_d,i| and sup |qdd_d,i| over the slice.
    """

    t0: float
    t1: float
    box: tuple[tuple[float, float], ...]
    qd_joint: tuple[float, ...]
    qdd_joint: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"t0": self.t0, "t1": self.t1, "box": [list(b) for b in self.box],
                "qd_joint": list(self.qd_joint), "qdd_joint": list(self.qdd_joint)}


@dataclass(frozen=True)
class ReferenceBounds:
    """Sound bounds of a reference class used by the certificate.

    Attributes
    ----------
    box : tuple of (lo, hi)
        Per joint, an interval containing q_d(t) for all t.
    qd_joint : tuple of float
        sup |qd_d,i|.
    Q1, Q2, Q3 : float
        sup |qd_d|_2, sup |qdd_d|_2, sup |qddd_d|_2.
    ID_joint : tuple of float
        sup |ID_i(t)|, ID = M(q_d) qdd_d + C(q_d, qd_d) qd_d + g(q_d).
    dID : float
        sup |d/dt ID(t)|_2.
    ID0 : tuple of float
        |ID_i(0)| (bounded; exact zero when the reference starts at rest where g = 0).
    dID_joint : tuple of float or None
        sup |d/dt ID_i(t)| per joint (None: only the 2-norm bound ``dID`` is known).
    slices : tuple of ReferenceSlice or None
        A chain's reference slice by slice (its whole time as one slice when it gets no
        more): the closed-loop certificate bounds the D1 sector on each slice's box
        (:meth:`elgain_opt.certify.loop_model._LoopModel.d1_gain`); None for other models.
    horizon : float
        The bounds hold on [0, horizon] (inf: for all t).
    method : str
        How they were computed.
    """

    box: tuple[tuple[float, float], ...]
    qd_joint: tuple[float, ...]
    Q1: float
    Q2: float
    Q3: float
    ID_joint: tuple[float, ...]
    dID: float
    ID0: tuple[float, ...]
    horizon: float
    method: str
    dID_joint: tuple[float, ...] | None = None
    slices: tuple[ReferenceSlice, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"box": [list(b) for b in self.box], "qd_joint": list(self.qd_joint),
                "dID_joint": None if self.dID_joint is None else list(self.dID_joint),
                "Q1": self.Q1, "Q2": self.Q2, "Q3": self.Q3, "ID_joint": list(self.ID_joint),
                "dID": self.dID, "ID0": list(self.ID0), "horizon": self.horizon,
                "method": self.method,
                "slices": None if self.slices is None else [s.to_dict() for s in self.slices]}


def _up(x: float) -> float:
    return math.nextafter(float(x), math.inf) * (1 + 1e-12) if x > 0 else 0.0


def _regulation_bounds(model: EulerLagrangeModel, lc: LoopConstants,
                       box: np.ndarray) -> ReferenceBounds:
    n = model.n
    return ReferenceBounds(tuple((float(lo), float(hi)) for lo, hi in box), (0.0,) * n,
                           0.0, 0.0, 0.0, tuple(lc.g_joint), 0.0, tuple(lc.g_joint), math.inf,
                           "regulation: constant q_d anywhere in the box (ID = g(q_d))")


def _piece_sup(exprs: list[sp.Expr], t: sp.Symbol, lo: float, hi: float,
               combine: Callable[[np.ndarray], float]) -> float:
    from ..model.bounds import interval_sup

    exprs = [e for e in exprs]
    if all(not e.free_symbols for e in exprs):
        return float(combine(np.abs(np.array([float(e) for e in exprs]))))
    f = lambdify_numpy([t], exprs)
    ts = np.linspace(lo, hi, 401)
    vals = np.array([np.broadcast_to(np.asarray(v, float), ts.shape) for v in f(ts)])
    est = max(combine(np.abs(vals[:, i])) for i in range(len(ts)))
    ub, _ = interval_sup(exprs, [t], np.array([[lo, hi]], float), combine, est,
                         max_boxes=120, rel_tol=2e-2)
    return float(ub)


def _range(expr: sp.Expr, t: sp.Symbol, lo: float, hi: float, pieces: int = 64
           ) -> tuple[float, float]:
    """An interval containing expr(t) for t in [lo, hi] (interval arithmetic on sub-intervals)."""
    from mpmath import iv

    from ..model.bounds import interval_function

    if not expr.free_symbols:
        v = float(expr)
        return v, v
    f = interval_function([expr], [t])
    edges = np.linspace(lo, hi, pieces + 1)
    a, b = math.inf, -math.inf
    for u, w in itertools.pairwise(edges):
        val = f(iv.mpf([float(u), float(w)]))[0]
        a, b = min(a, float(val.a)), max(b, float(val.b))
    return a, b


def _l2(m: np.ndarray) -> float:
    return float(np.sqrt(np.sum(np.asarray(m, float) ** 2)))


def _lmax(m: np.ndarray) -> float:
    return float(np.max(m))


def _entrywise_inverse_dynamics(lc: LoopConstants, qd_joint: np.ndarray, Q: np.ndarray,
                                qd0: list[float], qdd0: list[float]
                                ) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Per-joint sup|ID_k|, sup|ID_k'| and |ID_k(0)| from entrywise bounds over q_d's box.

    ID = M(q) qdd + C(q, qd) qd + g(q) along q_d, (C qd)_k = sum_ij Gamma_ikj qd_i qd_j, so
    with a_i = sup|qd_i|, |qdd_i| <= Q2, |qddd_i| <= Q3 (each component is at most the 2-norm)
    and |.| the entrywise sup magnitudes over the box (``lc.entry_bounds``, ``lc.M_*``,
    ``lc.G_*``):

        |ID_k|  <= |g_k| + sum_j |M_kj| Q2 + sum_ij |Gamma_ikj| a_i a_j,
        |ID_k'| <= sum_j |G_kj| a_j + sum_j |M_kj| Q3 + sum_ij |dM_kj/dq_i| a_i Q2
                   + sum_lij |dGamma_ikj/dq_l| a_l a_i a_j + sum_ij |Gamma_ikj| Q2 (a_i + a_j),

    (d/dt g = G qd, d/dt M = sum_i dM/dq_i qd_i, d/dt of the Christoffel sum by the product
    rule), and |ID_k(0)| the first with qd(0), qdd(0) in place of a, Q2. Sums of non-negative
    floats: the caller rounds every result up (a relative 1e-12 covers the rounding of these
    at most n^3-term sums). About 10x below the structural formula on examples/arm7.urdf
    (sup|ID'|_2 10.1 sampled along arm7_real's reference).
    """
    dM, Gam, dGam = (np.asarray(x, float) for x in lc.entry_bounds)
    n = len(lc.g_joint)
    Mabs = np.array(lc.M_off, float)
    Gabs = np.array(lc.G_off, float)
    for i in range(n):
        Mabs[i, i] = max(abs(lc.M_diag[i][0]), abs(lc.M_diag[i][1]))
        Gabs[i, i] = max(abs(lc.G_diag[i][0]), abs(lc.G_diag[i][1]))
    a = np.asarray(qd_joint, float)
    g = np.asarray(lc.g_joint, float)
    Q2, Q3 = float(Q[1]), float(Q[2])
    quad = np.einsum("ikj,i,j->k", Gam, a, a)
    ID = g + Mabs.sum(axis=1) * Q2 + quad
    dID = (Gabs @ a + Mabs.sum(axis=1) * Q3 + np.einsum("ikj,i->k", dM, a) * Q2
           + np.einsum("likj,l,i,j->k", dGam, a, a, a)
           + Q2 * (np.einsum("ikj,j->k", Gam, a) + np.einsum("ikj,i->k", Gam, a)))
    v0, w0 = np.asarray(qd0, float), np.asarray(qdd0, float)
    ID0 = g + Mabs @ w0 + np.einsum("ikj,i,j->k", Gam, v0, v0)
    return ID, dID, ID0.tolist()


#: A chain's inverse dynamics along q_d are bounded on slices of about _SLICE_SECONDS each,
#: fewer where the reference's box is narrow (about _SLICE_WIDTH of its widest joint's range a
#: slice), at most _MAX_SLICES a piece: over a slice the reference's box and speeds are small,
#: so the entrywise sums of :func:`_entrywise_inverse_dynamics` lose less to joints that do
#: not peak together. On examples/arm7_real.toml (8 s, joint 7 over 1 rad: 8 slices)
#: sup|ID_2'| drops from 27.6 to 14.3 N m/s (sampled: 8.9), for about 0.5 s a slice; a
#: reference that hardly moves gets one slice, i.e. none beyond the whole box (the first
#: certificate of a 7-joint chain has a 2 s target, issue 13).
_SLICE_SECONDS = 1.0
_SLICE_WIDTH = 0.125
_MAX_SLICES = 8


def _slices(ex: list[sp.Expr], t: sp.Symbol, t0: float, t1: float) -> int:
    """How many slices a piece of the reference gets (module constants above)."""
    width = max(b - a for a, b in (_range(e, t, t0, t1, pieces=4) for e in ex))
    return max(1, min(_MAX_SLICES, math.ceil((t1 - t0) / _SLICE_SECONDS),
                      math.ceil(width / _SLICE_WIDTH)))


def _sliced_inverse_dynamics(model: EulerLagrangeModel, t: sp.Symbol, pieces: list,
                             start: list[list[float]] | None
                             ) -> tuple[np.ndarray | None, np.ndarray | None, list[float] | None,
                                        list[ReferenceSlice]]:
    """Per-joint sup|ID_k|, sup|ID_k'| and |ID_k(0)| of a chain, slice by slice, and the
    slices' bounds (:class:`ReferenceSlice`; empty when there is one slice).

    Each piece is cut into slices (:func:`_slices`, one at least); on each, the reference's box
    (interval arithmetic on its pieces), its per-joint speeds and the 2-norms of its
    derivatives bound the entrywise sums of :func:`_entrywise_inverse_dynamics` with the
    chain's constants over that slice's box (:func:`loop_constants`); the largest over every
    slice of every piece bounds the whole reference. A reference of one piece that gets one
    slice gives None for the first two (that slice is the whole box, which the caller has
    bounded already). |ID(0)| uses the constants over the box that encloses q_d(0) alone (a
    point, up to rounding). Each result is a sound upper bound on its own; the caller keeps
    the smaller of it and the whole box's.
    """
    n = model.n
    counts = [_slices(ex, t, t0, t1) for t0, t1, ex in pieces]
    IDj, dIDj = (None, None) if counts == [1] else (np.zeros(n), np.zeros(n))
    ID0 = None
    slices: list[ReferenceSlice] = []
    for (t0, t1, ex), k in zip(pieces, counts, strict=True):
        d1 = [sp.diff(e, t) for e in ex]
        d2 = [sp.diff(e, t) for e in d1]
        d3 = [sp.diff(e, t) for e in d2]
        for u, w in itertools.pairwise(np.linspace(t0, t1, k + 1) if IDj is not None else []):
            box = np.array([_range(e, t, u, w, pieces=4) for e in ex])
            qdj = np.array([_piece_sup([e], t, u, w, _lmax) for e in d1])
            qddj = np.array([_piece_sup([e], t, u, w, _lmax) for e in d2])
            Q = np.array([_piece_sup(dd, t, u, w, _l2) for dd in (d1, d2, d3)])
            slice_id, slice_did, _ = _entrywise_inverse_dynamics(
                loop_constants(model, box), qdj, Q, [0.0] * n, [0.0] * n)
            IDj, dIDj = np.maximum(IDj, slice_id), np.maximum(dIDj, slice_did)
            slices.append(_slice(u, w, box, qdj, qddj))
        if t0 == 0 and start is not None:
            point = np.array([_range(e, t, 0.0, 0.0, pieces=1) for e in ex])
            lc0 = loop_constants(model, point)
            if lc0.entry_bounds is not None and lc0.per_joint:
                ID0 = _entrywise_inverse_dynamics(lc0, np.zeros(n), np.zeros(3), *start)[2]
    return IDj, dIDj, ID0, slices


def _slice(t0: float, t1: float, box: np.ndarray, qdj: Any, qddj: Any) -> ReferenceSlice:
    """A :class:`ReferenceSlice` of interval-arithmetic results (each rounded outward)."""
    return ReferenceSlice(float(t0), float(t1),
                          tuple((float(lo), float(hi)) for lo, hi in np.asarray(box, float)),
                          tuple(_up(v) for v in qdj), tuple(_up(v) for v in qddj))


def reference_bounds(model: EulerLagrangeModel, reference: Any = None, *,
                     constants: LoopConstants | None = None,
                     inertia_upper: float | None = None,
                     horizon: float | None = None) -> ReferenceBounds:
    """Sound :class:`ReferenceBounds` of a reference for ``model``.

    Parameters
    ----------
    reference : None, "regulation", ReferenceBounds or an object with ``sympy_pieces()``
        None / "regulation": constant references anywhere in the joint ranges. Pieces
        (e.g. :class:`elgain_opt.simulate.signals.PaperReference`): every bound by interval
        arithmetic on the exact expressions of each piece and of their derivatives (the
        inverse dynamics too when the model has SymPy terms; otherwise from the structural
        constants: |ID_i| <= m^* Q2 + c^* Q1^2 + sup|g_i|, |ID'| <= m^* Q3 + (L_M + 2 c^*)
        Q1 Q2 + L_C Q1^3 + L_g Q1).
    """
    lc = constants if constants is not None else loop_constants(model)
    if reference is None or (isinstance(reference, str) and reference == "regulation"):
        return _regulation_bounds(model, lc, model.ranges_float)
    if isinstance(reference, ReferenceBounds):
        return reference
    if not hasattr(reference, "sympy_pieces"):
        raise ValidationError("reference", "None, 'regulation', ReferenceBounds or a reference "
                              "with exact pieces (sympy_pieces())", type(reference).__name__)
    t, pieces, periodic = reference.sympy_pieces(horizon)
    n = model.n
    if any(len(ex) != n for _, _, ex in pieces):
        raise ValidationError("reference", f"{n} joint trajectories", len(pieces[0][2]))
    symbolic = not numeric_only(model)
    lo = np.full(n, np.inf)
    hi = np.full(n, -np.inf)
    qdj = np.zeros(n)
    qddj = np.zeros(n)
    Q = np.zeros(3)
    IDj = np.zeros(n)
    dID = 0.0
    dIDj = np.zeros(n)
    ID0 = None
    start = None
    sliced = ""  # what the chain's slices added to the method, if anything
    slices = None
    if symbolic:
        q, qd = list(model.q), list(model.qd)
        Mx, Cx, gx = sp.Matrix(model.M), sp.Matrix(model.C), sp.Matrix(model.g)
    for t0, t1, ex in pieces:
        d1 = [sp.diff(e, t) for e in ex]
        d2 = [sp.diff(e, t) for e in d1]
        d3 = [sp.diff(e, t) for e in d2]
        for i in range(n):
            a, b = _range(ex[i], t, t0, t1)
            lo[i], hi[i] = min(lo[i], a), max(hi[i], b)
            qdj[i] = max(qdj[i], _piece_sup([d1[i]], t, t0, t1, _lmax))
            if not symbolic:  # a chain's D1 sector is bounded per slice (ReferenceSlice)
                qddj[i] = max(qddj[i], _piece_sup([d2[i]], t, t0, t1, _lmax))
        for k, dd in enumerate((d1, d2, d3)):
            Q[k] = max(Q[k], _piece_sup(dd, t, t0, t1, _l2))
        if symbolic:
            rep = dict(zip(q, ex, strict=True)) | dict(zip(qd, d1, strict=True))
            ID = [sp.expand(e) for e in
                  (Mx * sp.Matrix(d2) + Cx * sp.Matrix(d1) + gx).xreplace(rep)]
            for i in range(n):
                IDj[i] = max(IDj[i], _piece_sup([ID[i]], t, t0, t1, _lmax))
            dIDt = [sp.diff(e, t) for e in ID]
            dID = max(dID, _piece_sup(dIDt, t, t0, t1, _l2))
            for i in range(n):
                dIDj[i] = max(dIDj[i], _piece_sup([dIDt[i]], t, t0, t1, _lmax))
            if t0 == 0:
                ID0 = [abs(float(e.subs(t, 0))) for e in ID]
        if t0 == 0:  # the reference's start, for a chain's |ID(0)| (rounding: a relative 1e-12)
            start = [[abs(float(e.subs(t, 0))) * (1 + 1e-12) for e in dd] for dd in (d1, d2)]
    if not symbolic:
        m_hi = inertia_upper if inertia_upper is not None else inertia_bounds(model)[1].value
        IDj = np.array([m_hi * Q[1] + lc.c_star * Q[0] ** 2 + g for g in lc.g_joint])
        dID = (m_hi * Q[2] + (lc.L_M + 2 * lc.c_star) * Q[0] * Q[1] + lc.L_C * Q[0] ** 3
               + lc.L_g * Q[0])
        if lc.entry_bounds is not None and lc.per_joint and start is not None:
            IDj_e, dIDj, ID0 = _entrywise_inverse_dynamics(lc, qdj, Q, *start)
            IDj = np.minimum(IDj, IDj_e)
            if getattr(model, "chain", None) is not None:
                IDj_s, dIDj_s, ID0_s, cut = _sliced_inverse_dynamics(model, t, pieces, start)
                slices = tuple(cut) if cut else (
                    _slice(min(pc[0] for pc in pieces), max(pc[1] for pc in pieces),
                           np.column_stack([lo, hi]), qdj, qddj),)
                if IDj_s is not None:
                    IDj, dIDj = np.minimum(IDj, IDj_s), np.minimum(dIDj, dIDj_s)
                if ID0_s is not None:
                    ID0 = np.minimum(ID0, ID0_s).tolist()
                sliced = ((", and over the box of each slice of the reference"
                           if IDj_s is not None else "")
                          + (" and of q_d(0)" if ID0_s is not None else ""))
            dID = min(dID, float(np.linalg.norm(dIDj)))
    if ID0 is None:
        ID0 = list(IDj)
    per_entry = not symbolic and dIDj.any()
    how = ("interval arithmetic on the exact pieces of q_d and their derivatives"
           + (" and on the inverse dynamics along them" if symbolic else
              "; inverse dynamics from the entrywise bounds of M, G, dM/dq and the Christoffel "
              "symbols over q_d's box" + sliced if per_entry else
              "; inverse dynamics from the structural constants"))
    return ReferenceBounds(tuple(zip(lo.tolist(), hi.tolist(), strict=True)),
                           tuple(_up(v) for v in qdj), *(_up(v) for v in Q),
                           tuple(_up(v) for v in IDj), _up(dID),
                           tuple(_up(v) if v > 0 else 0.0 for v in ID0),
                           math.inf if periodic else max(p[1] for p in pieces), how,
                           tuple(_up(v) for v in dIDj) if symbolic or per_entry else None,
                           slices)
