"""What the closed-loop certificate asks of a model: :class:`_LoopModel` (loop constants per
region box, inertia bounds, the vertices of M, Gbar and [C | K2] or Kc), :class:`_Vertices`
and :class:`_Tube` (the monomials' ranges along the reference's tube).

Why these vertices and this tube are what the LMI needs is in
:mod:`elgain_opt.certify.closed_loop`: "the module docstring" below is that module's.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import sympy as sp

from ..model.euler_lagrange import EulerLagrangeModel
from ..model.properties import (
    LoopConstants,
    LoopConstantsEvaluator,
    inertia_bounds,
    loop_constants,
    numeric_only,
    skew_property,
    trig_reduced,
)

#: Models with more joints get their constants once, over the ranges (interval arithmetic on
#: their large SymPy derivatives is slow), instead of per region box.
SMALL_MODEL = 3
#: Chains without SymPy terms: the constants are bounded over the box widened by this much
#: [rad or m] (at least) and rounded outward to multiples of it, so the region's fixed point
#: rarely needs a new bound, and the box a request gets depends on that request alone.
CHAIN_BOX_PAD = 0.05
#: How many chain boxes a loop model keeps (each a pure function of its key: dropping one
#: only costs its recomputation).
_CHAIN_BOXES = 16
#: More vertices than this switch the LMI to its decoupled (per-joint) form.
MAX_VERTICES = 64


@dataclass(frozen=True)
class _Vertices:
    """(M, G, Kc) vertex triples over a box: floats and exact; None entries: sector instead."""

    M: list[np.ndarray]
    M_exact: list[Any]
    G: list[np.ndarray] | None
    G_exact: list[Any] | None
    K: list[np.ndarray] | None
    K_exact: list[Any] | None
    #: skew form (property (iv) used): vertices of [C(q, v) | K2(q, v)], v over the
    #: reference's velocity box, K2(q, v) w = C(q, w) v; None: the Mdot-bound form.
    CK: list[np.ndarray] | None = None
    CK_exact: list[Any] | None = None

    @property
    def count(self) -> int:
        return len(self.M) * (len(self.G) if self.G else 1) * (len(self.K) if self.K else 1) \
            * (len(self.CK) if self.CK else 1)

    def triples(self, exact: bool = False):
        Ms = self.M_exact if exact else self.M
        Gs = (self.G_exact if exact else self.G) or [None]
        Ks = (self.K_exact if exact else self.K) or [None]
        CKs = (self.CK_exact if exact else self.CK) or [None]
        for a in Ms:
            for b in Gs:
                for c in Ks:
                    for d in CKs:
                        yield a, b, c, d


def _symbols_outside_trig(exprs: Sequence[Any]) -> set[sp.Symbol]:
    """The symbols that occur in ``exprs`` somewhere not inside a sin or cos.

    A symbol s is absent from this set exactly when every occurrence of s lies inside some
    sin(...) or cos(...), i.e. when replacing each sin/cos atom that contains s by a fresh
    symbol removes s (the test this replaces, per symbol and expression): the outermost
    sin/cos above an occurrence contains s and is replaced whole. One walk of each tree that
    does not descend into sin/cos instead of an atoms() scan and a rebuild per symbol and
    entry (a 7-link arm: 7 x 56 of them, ~0.15 s).
    """
    out: set[sp.Symbol] = set()
    stack = [sp.sympify(e) for e in exprs]
    while stack:
        e = stack.pop()
        if isinstance(e, (sp.sin, sp.cos)):
            continue
        if e.is_Symbol:
            out.add(e)
        else:
            stack.extend(e.args)
    return out


class _LoopModel:
    """What the certificate asks of a model, computed once and evaluated per region box."""

    def __init__(self, model: EulerLagrangeModel):
        self.model = model
        self.n = model.n
        self._global: LoopConstants | None = None
        self._boxes: dict[tuple, LoopConstants] = {}
        self.symbolic = not numeric_only(model)
        self.ranges = model.ranges_float
        if self.symbolic:
            self._lc = LoopConstantsEvaluator(model)
            q = list(model.q)
            v = sp.symbols(f"_v1:{model.n + 1}", real=True)
            self._v = v
            G = sp.Matrix(model.gravity_jacobian)  # the model's memo (the loop constants')
            self._G = (G + G.T) / 2
            # C is linear in qd, C(q, v) = sum_k v_k C_k: d(C(q, v) v)/dv = C(q, v) +
            # [C_1 v, ..., C_n v] and d(C(q, w) v)/dw = [C_1 v, ..., C_n v], from the slices
            # the loop constants already took (no differentiation of C v)
            from ..model.properties import coriolis_slices

            Cq = sp.Matrix(model.C).xreplace(dict(zip(model.qd, v, strict=True)))
            Sv = sp.Matrix.hstack(*[sp.Matrix(Sk) * sp.Matrix(v) for Sk in coriolis_slices(model)])
            self._K = Cq + Sv
            self._M = sp.Matrix(trig_reduced(model.M, q))
            # the skew form needs (iv), Mdot = C + C^T, proved symbolically for this C
            self.skew = skew_property(model)[0]
            self._CK = Cq.row_join(Sv)
            # periodic joints: M and g depend on them only through sines and cosines
            outside = _symbols_outside_trig([*model.M, *model.g])
            self.periodic = [s not in outside for s in q]
        else:
            self._lc = None
            chain = getattr(model, "chain", None)
            self.periodic = [bool(j.revolute) for j in chain.joints] if chain else \
                [False] * model.n
        lo, hi = inertia_bounds(model)
        self.m_global = (lo, hi)

    def constants(self, box: np.ndarray) -> LoopConstants:
        """Over ``box`` for small models; over the ranges (computed once) for large SymPy
        ones; for chains without SymPy terms over a box containing ``box`` (interval bounds
        on the chain's Jacobian formula, :func:`loop_constants` with a box): ``box`` widened
        by a tenth of its width, at least CHAIN_BOX_PAD, rounded outward to multiples of
        CHAIN_BOX_PAD and clipped to the ranges. That box is a function of ``box`` alone, so
        a certificate's constants do not depend on which certificates this model ran before
        (a box held from an earlier, wider region would give looser ones), and the boxes of
        a fixed point's iterations mostly round to the same one."""
        if self._lc is None:
            box = np.asarray(box, dtype=float)
            if getattr(self.model, "chain", None) is None or np.array_equal(box, self.ranges):
                if self._global is None:  # the structural constants (every q)
                    self._global = loop_constants(self.model)
                return self._global
            if np.any((box[:, 1] - box[:, 0] > math.pi) & np.array(self.periodic)):
                # Taylor models over more than half a turn bound nothing useful
                if self._global is None:
                    self._global = loop_constants(self.model)
                return self._global
            # room for the region's growth: a tenth of the width and at least CHAIN_BOX_PAD
            pad = np.maximum(0.1 * (box[:, 1] - box[:, 0]), CHAIN_BOX_PAD)[:, None] * \
                np.array([-1.0, 1.0])
            grid = np.column_stack([np.floor((box[:, 0] + pad[:, 0]) / CHAIN_BOX_PAD),
                                    np.ceil((box[:, 1] + pad[:, 1]) / CHAIN_BOX_PAD)])
            # clipped to the ranges only on a side where the box is inside them (a full-turn
            # joint's box may leave them); the box fixes both, so the key does too
            inside = np.column_stack([box[:, 0] >= self.ranges[:, 0],
                                      box[:, 1] <= self.ranges[:, 1]])
            key = (tuple(grid.astype(int).ravel().tolist()), tuple(inside.ravel().tolist()))
            lc = self._boxes.get(key)
            if lc is None:
                # 1e-9 outward: grid * CHAIN_BOX_PAD is rounded, and every box of this key must
                # lie inside (its padded ends lie at least 0 inside the grid's)
                wide = grid * CHAIN_BOX_PAD + np.array([-1e-9, 1e-9])
                wide = np.where(inside, np.clip(wide, self.ranges[:, :1], self.ranges[:, 1:]),
                                wide)
                lc = loop_constants(self.model, wide)
                if len(self._boxes) >= _CHAIN_BOXES:
                    self._boxes.pop(next(iter(self._boxes)))
                self._boxes[key] = lc
            return lc
        if self.n > SMALL_MODEL:
            if self._global is None:
                self._global = self._lc(self.ranges)
            return self._global
        return self._lc(box)

    def d1_gain(self, slices: Sequence[Any] | None, Ee: float) -> float | None:
        """A chain's bound a with |D1| <= a |e|_2 over the reference's slices (the module
        docstring of :mod:`.closed_loop`: D1 = [M(q) - M(q_d)] qdd_d + [C(q, qd_d) -
        C(q_d, qd_d)] qd_d), or None where the chain's entrywise bounds are not available.

        At a time t of a slice, q_d(t) lies in the slice's box and q = q_d - e within Ee of it
        per joint, so the segment [q_d, q] does too; by the mean value theorem entry by entry,
        |D1_k| <= sum_l A_kl |e_l| with A_kl = sum_j sup|dM_kj/dq_l| |qdd_d,j| + sum_ij
        sup|dGamma_ikj/dq_l| |qd_d,i| |qd_d,j| ((C(q, v) v)_k = sum_ij Gamma_ikj v_i v_j),
        the sups over that box (:meth:`constants`: a box containing it) and the speeds over the
        slice. Then |D1|_2 <= ||A||_F |e|_2; the largest over the slices holds at every t.
        Against the scalar L_M Q2 + L_C Q1^2 it keeps which joints move and how fast (on
        examples/arm7_real.toml's reference 70.6 against 2.85 at E_e = 0; sampled 0.35).

        Parameters
        ----------
        slices : sequence of ReferenceSlice or None
            The reference's slices (:attr:`.reference.ReferenceBounds.slices`).
        Ee : float
            The region's bound on each |e_j|.

        Returns
        -------
        float or None
            The bound, rounded up: A sums at most n + n^2 non-negative products and the
            Frobenius norm n^2 squares, so the float result is within a relative 1e-12 of the
            exact one and a factor 1 + 1e-9 covers it.
        """
        pairs = self._slice_entry_bounds(slices, Ee)
        if pairs is None:
            return None
        worst = 0.0
        for s, (dM, _, dGam) in pairs:
            qd, qdd = np.asarray(s.qd_joint, float), np.asarray(s.qdd_joint, float)
            A = np.einsum("lkj,j->kl", dM, qdd) + np.einsum("likj,i,j->kl", dGam, qd, qd)
            worst = max(worst, math.sqrt(float(np.sum(A * A))))
        return worst * (1 + 1e-9)

    def kc_gain(self, slices: Sequence[Any] | None, Ee: float) -> float | None:
        """A chain's bound k with |Kc(q, qd_d) w| <= k |w|_2 over the reference's slices
        (Kc(q, v) w = C(q, v) w + C(q, w) v, the Jacobian of C(q, v) v in v: the module
        docstring of :mod:`.closed_loop`), or None as for :meth:`d1_gain`.

        (Kc(q, v))_kl = sum_i Gamma_ikl v_i + sum_i Gamma_lki v_i, so |Kc_kl| <= sum_i
        (sup|Gamma_ikl| + sup|Gamma_lki|) |qd_d,i| over the slice's box widened by Ee and its
        speeds, and |Kc w|_2 <= ||.||_F |w|_2; the largest over the slices. It replaces 2 c^*
        Q1 where smaller: on examples/arm7_real.toml the joints move at 0.12 to 0.5 rad/s and
        the Christoffel symbols that multiply the fast wrist are small.

        Parameters and rounding as for :meth:`d1_gain` (at most 2 n non-negative products a
        sum).
        """
        pairs = self._slice_entry_bounds(slices, Ee)
        if pairs is None:
            return None
        worst = 0.0
        for s, (_, Gam, _) in pairs:
            v = np.asarray(s.qd_joint, float)
            A = np.einsum("ikl,i->kl", Gam, v) + np.einsum("lki,i->kl", Gam, v)
            worst = max(worst, math.sqrt(float(np.sum(A * A))))
        return worst * (1 + 1e-9)

    def along_slices(self, lc: LoopConstants, slices: Sequence[Any] | None,
                     Ee: float) -> LoopConstants:
        """``lc`` (a chain's constants over the region's box, q_d's box widened by Ee) made
        tighter with those of each slice of the reference's time.

        At a time t of a slice, q_d(t) lies in the slice's box and q within Ee of it per joint,
        so the segment [q_d, q] does too: every bound over that box widened by Ee (c^*, L_M,
        L_C, L_g, sup|g_j|, and the hulls of M's and G's entries, which also contain the mean
        Gbar of G on the segment) holds at t. The largest over the slices (for the hulls,
        their union) then holds at every t, and so does its minimum (intersection) with
        ``lc``'s. On examples/arm7_real.toml's reference (8 slices, the region 0), c^* drops
        from 14.9 to 5.7, L_C from 148 to 19, L_g from 82 to 64 and G_22's hull from -45.5 +-
        16.9 to -45.1 +- 8.6; the same arm without gravity is then proved with the continuous
        law (``benchmarks/diag_arm7_closed_loop.py``, section 2). Returns ``lc`` itself
        where there is nothing to tighten (one slice, no chain, no per-joint data)."""
        ss = self._slice_constants(slices, Ee) if slices and len(slices) > 1 else None
        if ss is None or not lc.per_joint or not all(s.per_joint for s in ss):
            return lc
        n = len(lc.M_diag)

        def hull(name: str) -> tuple[tuple[float, float], ...]:
            return tuple((max(getattr(lc, name)[j][0], min(getattr(s, name)[j][0] for s in ss)),
                          min(getattr(lc, name)[j][1], max(getattr(s, name)[j][1] for s in ss)))
                         for j in range(n))

        def mags(name: str) -> tuple[tuple[float, ...], ...]:
            return tuple(tuple(min(getattr(lc, name)[j][k], max(getattr(s, name)[j][k]
                                                                for s in ss))
                               for k in range(n)) for j in range(n))

        def top(name: str) -> float:
            return min(getattr(lc, name), max(getattr(s, name) for s in ss))

        return replace(lc, c_star=top("c_star"), L_M=top("L_M"), L_C=top("L_C"),
                       L_g=top("L_g"),
                       g_joint=tuple(min(lc.g_joint[j], max(s.g_joint[j] for s in ss))
                                     for j in range(n)),
                       M_diag=hull("M_diag"), M_off=mags("M_off"), G_diag=hull("G_diag"),
                       G_off=mags("G_off"),
                       method=f"{lc.method}; tightened over each of the reference's "
                              f"{len(slices)} slices (the region's box per slice)")

    def _slice_constants(self, slices: Sequence[Any] | None, Ee: float
                         ) -> list[LoopConstants] | None:
        """The constants over each slice's box widened by Ee (:meth:`constants`, so a box
        asked for again in the same region is read back), or None for no slices or no
        chain."""
        if not slices or getattr(self.model, "chain", None) is None:
            return None
        return [self.constants(np.array(s.box, dtype=float) + np.array([-1.0, 1.0]) * Ee)
                for s in slices]

    def _slice_entry_bounds(self, slices: Sequence[Any] | None, Ee: float) -> list | None:
        """(slice, (dM_abs, Gamma_abs, dGamma_abs)) of each slice's box widened by Ee, or None
        when the model is no chain or a slice's entrywise bounds are not available."""
        ss = self._slice_constants(slices, Ee)
        if ss is None or any(lc.entry_bounds is None or any(b is None for b in lc.entry_bounds)
                             for lc in ss):
            return None
        return [(s, lc.entry_bounds) for s, lc in zip(slices, ss, strict=True)]

    def vertices(self, box: np.ndarray, qd_joint: Sequence[float],
                 tube: _Tube | None = None, Ee: float = 0.0) -> _Vertices | None:
        if not self.symbolic:
            return None
        from ..model.bounds import affine_vertices as box_vertices

        def affine_vertices(M, symbols, bx, mean=False):  # ranges along the tube where known
            return box_vertices(M, symbols, bx) if tube is None else \
                tube.vertices(M, symbols, bx, Ee, mean=mean)

        q = list(self.model.q)
        Mv = affine_vertices(self._M, q, box)
        if Mv is None:
            return None
        Gv = affine_vertices(self._G, q, box, mean=True)  # Gbar: G's mean on [q_d, q]
        vb = np.array([[-w, w] for w in qd_joint])
        moving = any(w > 0 for w in qd_joint)
        if self.skew:
            n = self.n
            CK = affine_vertices(self._CK, [*q, *self._v], np.vstack([box, vb])) if moving \
                else ([np.zeros((n, 2 * n))], [sp.zeros(n, 2 * n)])
            if CK is not None:
                verts = _Vertices(list(Mv[0]), list(Mv[1]),
                                  None if Gv is None else list(Gv[0]),
                                  None if Gv is None else list(Gv[1]), None, None,
                                  list(CK[0]), list(CK[1]))
                if verts.G and verts.count > MAX_VERTICES:
                    verts = replace(verts, G=None, G_exact=None)
                if verts.count <= MAX_VERTICES:
                    return verts
        Kv = affine_vertices(self._K, [*q, *self._v], np.vstack([box, vb])) if moving else None
        verts = _Vertices(list(Mv[0]), list(Mv[1]), None if Gv is None else list(Gv[0]),
                          None if Gv is None else list(Gv[1]),
                          None if Kv is None else list(Kv[0]),
                          None if Kv is None else list(Kv[1]))
        while verts.count > MAX_VERTICES and (verts.K or verts.G):
            verts = replace(verts, K=None, K_exact=None) if verts.K else \
                replace(verts, G=None, G_exact=None)
        return verts if verts.count <= MAX_VERTICES else None

    def inertia(self, verts: _Vertices | None) -> tuple[float, float, str]:
        if verts is not None:
            ev = np.linalg.eigvalsh(np.array(verts.M))
            lo = float(ev[:, 0].min())
            hi = float(ev[:, -1].max())
            d = 1e-9 * max(1.0, abs(hi))
            return lo - d, hi + d, "eigenvalues of the vertices of M over the region's box"
        lo, hi = self.m_global
        return float(lo.value), float(hi.value), f"model bounds: {lo.method}"


class _Tube:
    """Ranges of the model's monomials along the reference's tube {(q_d(t) - e, qd_d(t))}.

    The box of q_d loses how the joints move together (the paper's q_d1 and q_d2 never peak
    at once: q_d1 + q_d2 <= 1.05 where the box allows 1.29), and the gravity stiffness at
    the box's far corner is what an LMI over the box must stand. Along the tube, with
    |e_j| <= E_e, each monomial mu(q, v) of M, G and [C | K2] is bounded by interval
    arithmetic on mu(q_d(t) - E_e s, qd_d(t)) with t in sub-intervals of each piece and
    s in [-1, 1]^n (outward rounded, so sound); the range used is its intersection with the
    box's. Gbar, the mean of G on the segment [q_d, q], stays in the tube's hull.
    """

    SUBINTERVALS = 24

    def __init__(self, model: EulerLagrangeModel, reference: Any, horizon: float | None,
                 v: Sequence[sp.Symbol]):
        self.t, self.pieces, _ = reference.sympy_pieces(horizon)
        n = model.n
        self.q, self.v = list(model.q), list(v)
        self.s = sp.symbols(f"_s1:{n + 1}", real=True)
        self.E = sp.Symbol("_E", positive=True)
        self._fns: dict[str, list] = {}

    def _compiled(self, monos: list[sp.Expr]) -> list:
        from ..model.bounds import interval_function

        key = sp.srepr(monos)
        if key not in self._fns:
            out = []
            for t0, t1, ex in self.pieces:
                rep = {qi: e - self.E * si for qi, e, si in zip(self.q, ex, self.s, strict=True)}
                rep |= {vi: sp.diff(e, self.t) for vi, e in zip(self.v, ex, strict=True)}
                subs = [sp.sympify(m).xreplace(rep) for m in monos]
                out.append((t0, t1, interval_function(subs, [self.t, *self.s, self.E])))
            self._fns[key] = out
        return self._fns[key]

    def ranges(self, monos: list[sp.Expr], Ee: float) -> list[tuple[float, float]]:
        from mpmath import iv

        lo = np.full(len(monos), np.inf)
        hi = np.full(len(monos), -np.inf)
        s_iv = [iv.mpf([-1, 1])] * len(self.s)
        E_iv = iv.mpf([float(Ee), float(Ee)])
        for t0, t1, f in self._compiled(monos):
            edges = np.linspace(t0, t1, self.SUBINTERVALS + 1)
            for a, b in itertools.pairwise(edges):
                vals = f(iv.mpf([float(a), float(b)]), *s_iv, E_iv)
                for k, val in enumerate(vals):
                    a_, b_ = (float(val.a), float(val.b)) if hasattr(val, "a") else \
                        (float(val), float(val))
                    lo[k], hi[k] = min(lo[k], a_), max(hi[k], b_)
        return list(zip(lo.tolist(), hi.tolist(), strict=True))

    def mean_widening(self, monos: list[sp.Expr], Ee: float) -> list[float]:
        """Half-widths w_k with |mu_k-bar - mu_k(q_d)| <= w_k, mu_k-bar the mean on [q_d, q].

        mu(q_d - s e) - mu(q_d) = -int_0^s grad mu(q_d - u e) . e du, so the mean over
        s in [0, 1] differs from mu(q_d) by -int_0^1 (1 - u) grad mu(q_d - u e) . e du, at
        most 1/2 sum_j sup_tube |d mu / d q_j| E_e: half of what the tube's own range adds.
        """
        derivs = [sp.diff(m, qj) for m in monos for qj in self.q]
        rng = self.ranges(derivs, Ee) if derivs else []
        n = len(self.q)
        out = []
        for k in range(len(monos)):
            sup = sum(max(abs(a), abs(b)) for a, b in rng[k * n:(k + 1) * n])
            out.append(math.nextafter(0.5 * sup * float(Ee) * (1 + 1e-12), math.inf))
        return out

    def monomial_ranges(self, monos: list[sp.Expr], symbols: Sequence[sp.Symbol],
                        box: np.ndarray, Ee: float, mean: bool = False
                        ) -> list[tuple[float, float]]:
        """Each monomial's range: along the tube, within the box's; ``mean`` as in
        :meth:`vertices`."""
        from mpmath import iv

        from ..model.bounds import interval_function

        vals = interval_function(monos, symbols)(*[iv.mpf([float(a), float(b)])
                                                    for a, b in box])
        lo_hi = []
        for val, (a, b) in zip(vals, self.ranges(monos, Ee), strict=True):
            ba, bb = (float(val.a), float(val.b)) if hasattr(val, "a") else \
                (float(val), float(val))
            lo_hi.append((max(a, ba), min(b, bb)))
        if mean and Ee > 0:
            for k, ((a, b), w) in enumerate(zip(self.ranges(monos, 0.0),
                                                self.mean_widening(monos, Ee), strict=True)):
                lo, hi = lo_hi[k]
                lo_hi[k] = (max(lo, math.nextafter(a - w, -math.inf)),
                            min(hi, math.nextafter(b + w, math.inf)))
        return lo_hi

    def vertices(self, M: sp.Matrix, symbols: Sequence[sp.Symbol], box: np.ndarray,
                 Ee: float, max_monomials: int = 6, mean: bool = False):
        """As :func:`elgain_opt.model.bounds.affine_vertices`, monomials over the tube.

        ``mean``: the vertices of the mean of M on the segment [q_d, q] (Gbar of the error
        dynamics): each range is also within the reference's own range widened by
        :meth:`mean_widening`.
        """
        from ..model.bounds import affine_monomials, affine_vertices

        A0, monos, mats = affine_monomials(M, symbols)
        if len(monos) > max_monomials:
            return None
        if not monos:
            return affine_vertices(M, symbols, box, max_monomials=max_monomials)
        lo_hi = self.monomial_ranges(monos, symbols, box, Ee, mean)
        exact = []
        for corner in itertools.product(*lo_hi):
            Mv = sp.Matrix(A0)
            for c, Ak in zip(corner, mats, strict=True):
                Mv += sp.Rational(c) * Ak
            exact.append(sp.ImmutableMatrix(Mv))
        return np.array([np.array(m.tolist(), dtype=float) for m in exact]), exact
