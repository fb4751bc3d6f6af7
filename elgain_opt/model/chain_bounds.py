"""Sound bounds of a serial chain's M, C, g and their q-derivatives over a box of joint positions.

The structural constants of :meth:`elgain_opt.model.chain.SerialChain.loop_constants` hold for
every q but are 5-100x above the values a 7-joint arm attains (they multiply worst-case lever
arms). The closed-loop certificate only needs them over the region's box B of q (the
reference's box widened by the region's e bound). This module bounds them there by evaluating
the chain's Jacobian formula (the identities of :func:`elgain_opt.model.chain.
_jacobian_formula`, levers summed link by link, :func:`_evaluate`) in *Taylor-model
arithmetic* with *second-order forward-mode automatic differentiation* carried along, so one
vectorised evaluation encloses M(q), dM/dq, d^2M/dq^2, V(q), g = dV/dq and G = d^2V/dq^2 for
every q in each sub-box. The evaluation works on stacked models: one numpy operation does a
3x3 product, or the dot products of all (joint, joint, body) triples, for every sub-box at
once (a few hundred operations on arrays instead of tens of thousands on scalars).

Why the bounds are sound
------------------------
* Taylor models (:class:`_AF`): a quantity is c + L . delta + [-r, r] with delta = q - centre
  in [-rho, rho]. Sums and products are formed exactly in real arithmetic except for what
  goes into the remainder: the quadratic term (a.L . delta)(b.L . delta), the products with the
  other remainders (each bounded by sup |a.L . delta| = sum |L_k| rho_k), and the float
  rounding of c and L (IEEE 754 + and * are correctly rounded: at most half an ulp, counted
  as 2 ulp). Remainders are rounded up (a factor 1 + 1e-12 and 1e-300 per operation).
  Products by a constant that is exactly 0 or +-1 are exact and charged no rounding.
* Stacked models (:meth:`_AF.map`, broadcasting): indexing, inserting or permuting value
  axes only rearranges entries, and an elementwise operation on broadcast arrays is the same
  scalar operation on each entry, so the enclosures are those of the scalar formula. A sum
  of k models (:meth:`_AF.sum`, :meth:`_AF.segsum`) is exact in its linear parts and
  remainders; the float sums of k terms, in any order, are within (k - 1) u sum |terms| of
  the exact ones (Higham, Accuracy and Stability of Numerical Algorithms, 2nd ed., (4.4)),
  charged as (k - 1) * 2 ulp to the remainder. Matrix and dot products
  (:func:`_contract`) form the k products and their sum in one einsum: the same linear
  parts and remainders as products then sum, and k * 2 ulp of the k-term sums charged for
  the einsums' rounding (within (k + 1) u).
* The inputs: cos q_k = cos c_k - sin c_k delta_k + R with |R| <= rho_k^2 / 2 (Taylor with
  Lagrange remainder, |cos''| <= 1), likewise sin, and their derivatives (cos' = -sin,
  cos'' = -cos); libm's cos and sin (< 1 ulp) are widened by 4 ulp. Prismatic q_k = c_k +
  delta_k exactly.
* Forward-mode AD (:class:`_HD`: value, gradient, Hessian): (a b)' = a' b + a b',
  (a b)'' = a'' b + a b'' + a' b'^T + b' a'^T and the sum rules are exact identities, so their
  Taylor models enclose the derivatives at every q of the sub-box.
* The chain's numbers (masses, offsets, inertias, axes) are exact rationals; each enters as its
  nearest float with one ulp of remainder unless the float is exact.
* Invariances (exact identities, so fixing a coordinate loses nothing): M(q) does not depend on
  q_1 (a rigid motion of the whole moving chain), more generally M_ij does not depend on q_k
  for k <= min(i, j) (every vector of its formula moves rigidly with joint k), and V does not
  depend on q_1 when joint 1 is revolute about the vertical. Those coordinates are collapsed to
  a point for the entries concerned, their linear terms dropped. Each entry M_jk is formed
  only on the rows of its level (the sub-boxes with q_1 .. q_{j+1} collapsed), from the
  pairs (joint, body) evaluated on those rows: every model carries the radii of the rows it
  was evaluated on (rho of shape (B, C, n)), so each remainder is that of its own sub-box.
* The box is split into sub-boxes; a bound over the box is the worst over its sub-boxes (every
  q lies in one of them).

The result is a :class:`ChainBoxBounds`: per-entry hulls and per-sub-box Frobenius norms, from
which :func:`box_loop_constants` forms the :class:`elgain_opt.model.properties.LoopConstants`
of the closed-loop certificate (scalar and per joint). The tests compare every bound with
values of the independent CasADi recursions sampled in the box.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = ["ChainBoxBounds", "box_loop_constants", "chain_box_bounds", "sub_boxes"]

_INF = math.inf


def _down(x: np.ndarray) -> np.ndarray:
    return np.nextafter(x, -_INF)


def _up(x: np.ndarray) -> np.ndarray:
    return np.nextafter(x, _INF)


#: Relative rounding allowance of one float64 operation (2 ulp, conservative: 1 ulp suffices
#: for a correctly rounded + or *).
_EPS = 4.5e-16
_TINY = 1e-300


class _AF:
    """First-order Taylor models over a box: x = c + L . delta + [-r, r], delta in [-rho, rho].

    ``c`` has shape S, ``L`` shape S + (n,), ``r`` shape S (>= 0); ``rho`` (B, n) is the box's
    half-width per coordinate (the leading axis of S is the box). Every operation returns a
    model that contains every value of the exact operation on members: the linear parts are
    combined exactly in real arithmetic, the quadratic part of a product
    (a.L . delta)(b.L . delta) and the products with the remainders go to the new remainder,
    and the float rounding of c and L (at most _EPS relative per operation) is added to it too.
    All remainder arithmetic rounds up (a factor 1 + 1e-12 and _TINY on each new remainder).
    """

    __slots__ = ("L", "_lin", "c", "r", "rho")

    def __init__(self, c: Any, L: Any, r: Any, rho: np.ndarray, lin: Any = None):
        self.c = np.asarray(c, dtype=float)
        self.L = np.asarray(L, dtype=float)
        self.r = np.asarray(r, dtype=float)
        self.rho = rho
        self._lin = lin

    def _rho(self, ndim: int) -> np.ndarray:
        """rho shaped to broadcast against L (value ndim ``ndim``): (B, n), or (B, C, n) for
        models whose entries along value axis 1 come from different sub-boxes."""
        pre = self.rho.shape[:-1]
        return self.rho.reshape(pre + (1,) * (ndim - len(pre)) + self.rho.shape[-1:])

    def lin(self) -> np.ndarray:
        """sup |L . delta| = sum_k |L_k| rho_k (rounded up; computed once).

        A matrix product when L's leading axes match rho's (one pass over L); the float dot
        product of n nonnegative terms is within n u of the exact one, covered by the factor
        1 + 1e-12."""
        if self._lin is None:
            L, rho = self.L, self.rho
            pre = rho.shape[:-1]
            if L.shape[:len(pre)] == pre:
                s = np.matmul(np.abs(L).reshape((*pre, -1, L.shape[-1])), rho[..., None])
                s = s.reshape(L.shape[:-1])
            else:
                s = np.sum(np.abs(L) * self._rho(L.ndim - 1), axis=-1)
            self._lin = s * (1 + 1e-12) + _TINY
        return self._lin

    def _round(self, r: np.ndarray, c: np.ndarray, L: np.ndarray, lin_err: np.ndarray,
               inexact: Any = 1.0) -> _AF:
        """A new model with the rounding of c (|c| _EPS) and of L (``lin_err`` >= sum_k |L_k|
        rho_k of the exact products before rounding, times _EPS) added to the remainder
        (only where ``inexact``: 0 marks products by exactly 0 or +-1, which do not round)."""
        r = (r + (np.abs(c) * _EPS + lin_err * _EPS) * inexact) * (1 + 1e-12) + _TINY
        return _AF(c, L, r, self.rho)

    def __add__(self, o: Any) -> _AF:
        if isinstance(o, _AF):
            c, L = self.c + o.c, self.L + o.L
            return self._round(self.r + o.r, c, L, self.lin() + o.lin())
        c = self.c + o
        return self._round(self.r, c, self.L, 0.0)

    __radd__ = __add__

    def __neg__(self) -> _AF:
        return _AF(-self.c, -self.L, self.r, self.rho, self._lin)

    def __sub__(self, o: Any) -> _AF:
        return self + (-o)

    def __rsub__(self, o: Any) -> _AF:
        return (-self) + o

    def __mul__(self, o: Any) -> _AF:
        if isinstance(o, _AF):
            ac, bc = self.c[..., None], o.c[..., None]
            c = self.c * o.c
            L = ac * o.L + bc * self.L
            la, lb = self.lin(), o.lin()
            aa, ab = np.abs(self.c), np.abs(o.c)
            r = la * lb + (aa + la) * o.r + (ab + lb) * self.r + self.r * o.r
            # lin(|a.c b.L| + |b.c a.L|) = |a.c| lin(b.L) + |b.c| lin(a.L)
            return self._round(r, c, L, aa * lb + ab * la)
        f = float(o)
        return self._round(self.r * abs(f), self.c * f, self.L * f, abs(f) * self.lin())

    __rmul__ = __mul__

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.lin() + self.r
        return _down(self.c - w), _up(self.c + w)

    def mag(self) -> np.ndarray:
        """sup |x| (rounded up)."""
        return _up(np.abs(self.c) + self.lin() + self.r)

    def expand(self, axis: int) -> _AF:
        """A new axis of length 1 in the value shape (axis counted from the end, < 0)."""
        return _AF(np.expand_dims(self.c, axis), np.expand_dims(self.L, axis - 1),
                   np.expand_dims(self.r, axis), self.rho,
                   None if self._lin is None else np.expand_dims(self._lin, axis))

    def swap(self) -> _AF:
        """Transpose of the last two value axes."""
        return _AF(np.swapaxes(self.c, -1, -2), np.swapaxes(self.L, -2, -3),
                   np.swapaxes(self.r, -1, -2), self.rho,
                   None if self._lin is None else np.swapaxes(self._lin, -1, -2))

    def take(self, rows: slice) -> _AF:
        return _AF(self.c[rows], self.L[rows], self.r[rows], self.rho[rows])

    def map(self, f: Any) -> _AF:
        """``f`` applied to c, L and r alike: an operation on the leading (box and value)
        axes only -- indexing, inserting or permuting value axes -- which L's trailing delta
        axis follows unchanged, so the result models the rearranged values exactly."""
        return _AF(f(self.c), f(self.L), f(self.r), self.rho,
                   None if self._lin is None else f(self._lin))

    def kmul(self, k: _K) -> _AF:
        """Product with a constant k = k.c + [-k.r, k.r] (broadcast over the value axes):
        x k = a.c k.c + k.c a.L . delta + k.c e_a + e_k (a.c + a.L . delta + e_a), so the
        remainder is a.r (|k.c| + k.r) + k.r (|a.c| + lin(a)) plus the rounding of c and L
        where k.c is not exactly 0 or +-1 (``k.ix``)."""
        kc = k.c
        c = self.c * kc
        L = self.L * kc[..., None]
        la = self.lin()
        akc = np.abs(kc)
        r = self.r * (akc + k.r) + (np.abs(self.c) + la) * k.r
        return self._round(r, c, L, akc * la, k.ix)

    def kadd(self, k: _K) -> _AF:
        """Sum with a constant: L unchanged; rounding of c where k.c is nonzero (x + 0 is
        exact in floats)."""
        c = self.c + k.c
        r = self.r + k.r
        r = (r + np.abs(c) * _EPS * (k.c != 0)) * (1 + 1e-12) + _TINY
        L = np.broadcast_to(self.L, c.shape + self.L.shape[-1:])
        return _AF(c, L, r, self.rho, None if self._lin is None
                   else np.broadcast_to(self._lin, c.shape))

    def sum(self, axis: int) -> _AF:
        """Sum over value axis ``axis`` (a numpy axis of c, counted from the front, >= 1).

        The exact sum of the models is sum c + (sum L) . delta + [-sum r, sum r]; the float
        sums of k terms, in whatever order numpy adds them, are within (k - 1) u sum |terms|
        of the exact ones (u = 2^-53 < _EPS / 4; Higham, Accuracy and Stability, (4.4)), for c
        and for each L_k (weighted by rho_k: (k - 1) _EPS sum lin)."""
        k = self.c.shape[axis]
        la = self.lin()
        c = self.c.sum(axis)
        L = self.L.sum(axis)
        err = (k - 1) * _EPS * (np.abs(self.c).sum(axis) + la.sum(axis)) if k > 1 else 0.0
        r = (self.r.sum(axis) + err) * (1 + 1e-12) + _TINY
        return _AF(c, L, r, self.rho)

    def segsum(self, starts: np.ndarray, counts: np.ndarray) -> _AF:
        """Sums over consecutive groups of value axis 1 (group g: ``counts[g]`` entries from
        ``starts[g]``), each bounded as in :meth:`sum`."""
        la = self.lin()

        def red(x: np.ndarray) -> np.ndarray:
            return np.add.reduceat(x, starts, axis=1)

        m = (np.maximum(counts - 1, 0) * _EPS).reshape((1, -1) + (1,) * (self.c.ndim - 2))
        r = (red(self.r) + m * (red(np.abs(self.c)) + red(la))) * (1 + 1e-12) + _TINY
        # per-entry radii: a group's entries share their sub-boxes (those of its first)
        rho = self.rho[:, starts] if self.rho.ndim == 3 else self.rho
        return _AF(red(self.c), red(self.L), r, rho)

    def items(self, index: np.ndarray) -> _AF:
        """Entries ``index`` of value axis 1 (with their radii when they have their own)."""
        rho = np.take(self.rho, index, axis=1) if self.rho.ndim == 3 else self.rho
        return _AF(np.take(self.c, index, axis=1), np.take(self.L, index, axis=1),
                   np.take(self.r, index, axis=1), rho,
                   None if self._lin is None else np.take(self._lin, index, axis=1))


class _HD:
    """Value, gradient and Hessian in the joint coordinates, each an interval array.

    Shapes: value (B,), gradient (B, n), Hessian (B, n, n); ``None`` for a derivative that is
    identically zero (constants), which keeps products of constants cheap.
    """

    __slots__ = ("d", "first", "h", "v")

    def __init__(self, v: Any, d: Any = None, h: Any = None, first: bool = False):
        self.v, self.d, self.h = v, d, h
        self.first = first  # first order only: no Hessian is formed (cheaper)

    @staticmethod
    def _plus(a: _AF | None, b: _AF | None) -> _AF | None:
        if a is None:
            return b
        if b is None:
            return a
        return a + b

    def __add__(self, o: Any) -> _HD:
        if isinstance(o, _HD):
            return _HD(self.v + o.v, self._plus(self.d, o.d), self._plus(self.h, o.h),
                       self.first or o.first)
        if isinstance(o, (int, float)) and o == 0:
            return self
        return _HD(self.v + o, self.d, self.h, self.first)

    __radd__ = __add__

    def __neg__(self) -> _HD:
        return _HD(-self.v, None if self.d is None else -self.d,
                   None if self.h is None else -self.h, self.first)

    def __sub__(self, o: Any) -> _HD:
        return self + (-o)

    def __rsub__(self, o: Any) -> _HD:
        return (-self) + o

    def __mul__(self, o: Any) -> Any:
        if not isinstance(o, _HD):
            if o == 0:
                return 0.0
            if o == 1:
                return self
            return _HD(self.v * o, None if self.d is None else self.d * o,
                       None if self.h is None else self.h * o, self.first)
        v = self.v * o.v
        bv, av = o.v.expand(-1), self.v.expand(-1)
        d = None
        if self.d is not None:
            d = self.d * bv
        if o.d is not None:
            d = self._plus(d, av * o.d)
        h = None
        bvv, avv = bv.expand(-1), av.expand(-1)
        if self.h is not None:
            h = self.h * bvv
        if o.h is not None:
            h = self._plus(h, avv * o.h)
        first = self.first or o.first
        if self.d is not None and o.d is not None and not first:
            outer = self.d.expand(-1) * o.d.expand(-2)
            h = self._plus(h, outer + outer.swap())
        return _HD(v, d, h, first)

    __rmul__ = __mul__

    def _each(self, f: Any) -> _HD:
        return _HD(f(self.v), None if self.d is None else f(self.d),
                   None if self.h is None else f(self.h), self.first)

    def map(self, f: Any) -> _HD:
        """``f`` (an operation on the leading axes, see :meth:`_AF.map`) on every
        component: the gradient's and Hessian's axes trail the value axes."""
        return self._each(lambda a: a.map(f))

    def kmul(self, k: _K) -> _HD:
        """Product with a constant: each derivative scaled by it (exact rule)."""
        return _HD(self.v.kmul(k), None if self.d is None else self.d.kmul(k.trail(1)),
                   None if self.h is None else self.h.kmul(k.trail(2)), self.first)

    def kadd(self, k: _K) -> _HD:
        return _HD(self.v.kadd(k), self.d, self.h, self.first)

    def sum(self, axis: int) -> _HD:
        """Sum over a value axis (numpy axis of the value, >= 1): the derivatives of a sum
        are the sums of the derivatives."""
        return self._each(lambda a: a.sum(axis))

    def segsum(self, starts: np.ndarray, counts: np.ndarray) -> _HD:
        return self._each(lambda a: a.segsum(starts, counts))

    def items(self, index: np.ndarray) -> _HD:
        return self._each(lambda a: a.items(index))


@dataclass(frozen=True)
class ChainBoxBounds:
    """Enclosures over a box (hulls over its sub-boxes) of a chain's terms.

    Attributes
    ----------
    M : (lo, hi) arrays (n, n)
        Entrywise hull of M(q) (armature included).
    G : (lo, hi) arrays (n, n)
        Entrywise hull of G(q) = dg/dq = d^2 V / dq^2.
    g_abs : array (n,)
        sup |g_i(q)|.
    g : (lo, hi) arrays (n,)
        Entrywise hull of the signed g(q) = dV/dq.
    c_star, L_M, L_C, L_g : float
        The Frobenius forms of :class:`elgain_opt.model.properties.LoopConstants`, each the
        largest over the sub-boxes of the Frobenius norm of the entrywise magnitudes.
    boxes : int
        Number of sub-boxes.
    dM_abs : array (n, n, n)
        [k, i, j]: sup |dM_ij / dq_k|.
    Gamma_abs : array (n, n, n)
        [i, k, j]: sup |Gamma_ikj| with Gamma_ikj = dC_kj / dqd_i (the Christoffel symbols:
        (C(q, qd) qd)_k = sum_ij Gamma_ikj qd_i qd_j).
    dGamma_abs : array (n, n, n, n)
        [l, i, k, j]: sup |d Gamma_ikj / dq_l|.
    """

    M: tuple[np.ndarray, np.ndarray]
    G: tuple[np.ndarray, np.ndarray]
    g_abs: np.ndarray
    g: tuple[np.ndarray, np.ndarray]
    c_star: float
    L_M: float
    L_C: float
    L_g: float
    boxes: int
    dM_abs: np.ndarray | None = None
    Gamma_abs: np.ndarray | None = None
    dGamma_abs: np.ndarray | None = None


def _exact_fraction(v: Any) -> Fraction:
    try:
        return Fraction(int(v.p), int(v.q))  # SymPy Rational / Integer
    except AttributeError:
        return Fraction(v)


class _K:
    """A constant array of the chain's data: float c with |exact - c| <= r entrywise.

    ``c`` has a leading axis of length 1 (it broadcasts against the box axis of the models).
    ``ix`` is 0 where c is exactly 0 or +-1 (r = 0): products with those entries are exact in
    floats, so no rounding is charged for them (as the scalar code, which kept such entries as
    Python floats, charged none).
    """

    __slots__ = ("c", "ix", "r")

    def __init__(self, c: np.ndarray, r: np.ndarray, ix: np.ndarray | None = None):
        self.c, self.r = c, r
        self.ix = ((r != 0) | ((c != 0) & (np.abs(c) != 1))).astype(float) if ix is None \
            else ix

    @staticmethod
    def of(values: Any) -> _K:
        """From a nested list of exact numbers (SymPy rationals, ints, Fractions): the
        nearest floats, with one ulp of error where the float is not exact."""
        fr = np.array(values, dtype=object)
        flat = [_exact_fraction(v) for v in fr.ravel()]
        c = np.array([float(f) for f in flat]).reshape(fr.shape)
        r = np.array([0.0 if Fraction(float(f)) == f else float(np.spacing(abs(float(f))))
                      for f in flat]).reshape(fr.shape)
        return _K(c[None], r[None])

    def __mul__(self, o: _K) -> _K:
        c = self.c * o.c
        r = np.abs(self.c) * o.r + np.abs(o.c) * self.r + self.r * o.r
        r = (r + np.abs(c) * _EPS * (self.ix * o.ix)) * (1 + 1e-12) + _TINY * (r > 0)
        return _K(c, r)

    def __add__(self, o: _K) -> _K:
        c = self.c + o.c
        r = (self.r + o.r + np.abs(c) * _EPS * ((self.c != 0) & (o.c != 0))) * (1 + 1e-12)
        return _K(c, r)

    def __neg__(self) -> _K:
        return _K(-self.c, self.r, self.ix)

    def __sub__(self, o: _K) -> _K:
        return self + (-o)

    def map(self, f: Any) -> _K:
        return _K(f(self.c), f(self.r), f(self.ix))

    def trail(self, m: int) -> _K:
        """m trailing axes of length 1 (to scale a gradient or Hessian component)."""
        shape = self.c.shape + (1,) * m
        return _K(self.c.reshape(shape), self.r.reshape(shape), self.ix.reshape(shape))


def sub_boxes(box: np.ndarray, used: list[int], count: int) -> np.ndarray:
    """Split ``box`` (n, 2) into at most ``count`` sub-boxes by halving the widest of the
    ``used`` coordinates repeatedly; returns (B, n, 2). Their union is the box."""
    boxes = [np.array(box, dtype=float)]
    while used and len(boxes) * 2 <= count:
        out = []
        for b in boxes:
            k = used[int(np.argmax([b[i, 1] - b[i, 0] for i in used]))]
            mid = 0.5 * (b[k, 0] + b[k, 1])
            lo, hi = b.copy(), b.copy()
            lo[k, 1] = mid
            hi[k, 0] = mid
            out += [lo, hi]
        boxes = out
    return np.array(boxes)


def _vertical_first_joint(chain: Any) -> bool:
    """Joint 1 revolute about the base's z axis (gravity's direction): V does not depend on
    q_1."""
    j = chain.joints[0]
    if not j.revolute:
        return False
    z = j.rotation * j.axis
    return z[0] == 0 and z[1] == 0 and abs(z[2]) == 1


def _centre_radius(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float centre c and a radius rho with [lo, hi] within [c - rho, c + rho]."""
    lo, hi = boxes[..., 0], boxes[..., 1]
    c = 0.5 * (lo + hi)
    rho = _up(np.maximum(_up(hi - c), _up(c - lo)))
    return c, np.where(hi > lo, rho, np.maximum(np.abs(hi - c), np.abs(c - lo)))


# ---- the Jacobian formula on stacked models ------------------------------------------------
# Values are _K (constants) or _HD (models with derivatives) whose value axes after the box
# axis hold 3-vector / 3x3 components, joints or bodies. Every elementwise operation below is
# the scalar operation the formula would do on each entry (the same expression tree as the
# formula written on scalars), so broadcasting changes no enclosure; the sums of a matrix
# product or of a dot product are bounded by _AF.sum.


def _mul(a: Any, b: Any) -> Any:
    if isinstance(a, _K):
        return a * b if isinstance(b, _K) else b.kmul(a)
    return a.kmul(b) if isinstance(b, _K) else a * b


def _add(a: Any, b: Any) -> Any:
    if isinstance(a, _K):
        return a + b if isinstance(b, _K) else b.kadd(a)
    return a.kadd(b) if isinstance(b, _K) else a + b


def _neg(a: Any) -> Any:
    return -a


def _ins(a: Any, axis: int) -> Any:
    return a.map(lambda x: np.expand_dims(x, axis))


def _nd(a: Any) -> int:
    return (a.c if isinstance(a, _K) else a.v.c).ndim


def _take(a: Any, index: Any, axis: int) -> Any:
    return a.map(lambda x: np.take(x, index, axis=axis))


def _csize(a: np.ndarray, sa: str, b: np.ndarray, sb: str, so: str) -> int:
    """Number of terms of each sum of a contraction (the summed indices' sizes)."""
    size = dict(zip(sa, a.shape[a.ndim - len(sa):], strict=True))
    size.update(zip(sb, b.shape[b.ndim - len(sb):], strict=True))
    return int(np.prod([size[i] for i in set(sa) | set(sb) if i not in so], dtype=int))


def _contract(a: _AF, b: _AF | _K, sa: str, sb: str, so: str) -> _AF:
    """The model of sum over the summed indices of a[sa] b[sb] (einsum notation over the last
    value axes; the leading ones broadcast), formed in one pass instead of as products and a
    sum.

    The same enclosure as :meth:`_AF.__mul__` (:meth:`_AF.kmul` for a constant) of every term
    followed by :meth:`_AF.sum`: the linear parts and the remainders of the terms are added
    exactly (the remainders' sums as einsums of nonnegative arrays, rounded up by the final
    1 + 1e-12), and the rounding charged is that of the k products and of summing k terms:
    k _EPS (sum |a||b| + sum (|a| lin b + lin a |b|)). That covers the float einsums of c and
    of the two halves of L and their addition: within (k + 1) u of those sums (Higham,
    (3.4)-(4.4)), and k _EPS >= 4 k u.
    """
    E = functools.partial(np.einsum, f"...{sa},...{sb}->...{so}")
    EL1 = functools.partial(np.einsum, f"...{sa}Z,...{sb}->...{so}Z")
    k = _csize(a.c, sa, b.c, sb, so)
    la, aa = a.lin(), np.abs(a.c)
    if isinstance(b, _K):
        kc = np.abs(b.c)
        c = E(a.c, b.c)
        L = EL1(a.L, b.c)
        r = E(a.r, kc + b.r) + E(aa + la, b.r)
        # products by exact 0 or +-1 (ix = 0) do not round; the sums of k terms do
        rnd = E(aa + la, kc * b.ix) + (k - 1) * E(aa + la, kc)
        r = (r + _EPS * rnd) * (1 + 1e-12) + _TINY
        return _AF(c, L, r, a.rho)
    EL2 = functools.partial(np.einsum, f"...{sa},...{sb}Z->...{so}Z")
    lb, ab = b.lin(), np.abs(b.c)
    c = E(a.c, b.c)
    L = EL1(a.L, b.c) + EL2(a.c, b.L)
    r = E(la, lb) + E(aa + la, b.r) + E(a.r, ab + lb) + E(a.r, b.r)
    rnd = k * (E(aa, ab) + E(aa, lb) + E(la, ab))
    r = (r + _EPS * rnd) * (1 + 1e-12) + _TINY
    return _AF(c, L, r, a.rho)


def _contract_hd(a: Any, b: Any, sa: str, sb: str, so: str) -> Any:
    """Contraction of models with derivatives (or constants): the product rule term by term,
    each a :func:`_contract` (P, Q: the derivative indices)."""
    if isinstance(a, _K):
        if isinstance(b, _K):
            return _ksum(a, b, sa, sb, so)
        return _contract_hd(b, a, sb, sa, so)
    if isinstance(b, _K):
        return _HD(_contract(a.v, b, sa, sb, so),
                   None if a.d is None else _contract(a.d, b, sa + "P", sb, so + "P"),
                   None if a.h is None else _contract(a.h, b, sa + "PQ", sb, so + "PQ"),
                   a.first)
    first = a.first or b.first
    v = _contract(a.v, b.v, sa, sb, so)
    d = None
    if a.d is not None:
        d = _contract(a.d, b.v, sa + "P", sb, so + "P")
    if b.d is not None:
        d = _HD._plus(d, _contract(b.d, a.v, sb + "P", sa, so + "P"))
    h = None
    if a.h is not None:
        h = _contract(a.h, b.v, sa + "PQ", sb, so + "PQ")
    if b.h is not None:
        h = _HD._plus(h, _contract(b.h, a.v, sb + "PQ", sa, so + "PQ"))
    if a.d is not None and b.d is not None and not first:
        outer = _contract(a.d, b.d, sa + "P", sb + "Q", so + "PQ")
        h = _HD._plus(h, outer + outer.swap())
    return _HD(v, d, h, first)


def _ksum(a: _K, b: _K, sa: str, sb: str, so: str) -> _K:
    """Contraction of two constants: the terms' errors |a| r_b + r_a |b| + r_a r_b, and the
    float einsum's rounding, within k u sum |a||b| (k terms), charged as k _EPS."""
    E = functools.partial(np.einsum, f"...{sa},...{sb}->...{so}")
    k = _csize(a.c, sa, b.c, sb, so)
    aa, ab = np.abs(a.c), np.abs(b.c)
    c = E(a.c, b.c)
    r = E(aa, b.r) + E(a.r, ab) + E(a.r, b.r)
    r = (r + _EPS * k * E(aa, ab)) * (1 + 1e-12) + _TINY
    return _K(c, r)


def _mm(A: Any, Bm: Any) -> Any:
    """A Bm over the last two value axes: sum_m A[.., r, m] Bm[.., m, c]."""
    return _contract_hd(A, Bm, "rm", "mc", "rc")


def _mv(A: Any, v: Any) -> Any:
    """A v: sum_m A[.., r, m] v[.., m]."""
    return _contract_hd(A, v, "rm", "m", "r")


def _dot(u: Any, v: Any) -> Any:
    return _contract_hd(u, v, "m", "m", "")


def _cross(u: Any, v: Any) -> Any:
    """u x v = u[1 2 0] v[2 0 1] - u[2 0 1] v[1 2 0] (each component u_i v_j - u_j v_i)."""
    a = _nd(u) - 1
    p, m = [1, 2, 0], [2, 0, 1]
    return _add(_mul(_take(u, p, a), _take(v, m, a)), _neg(_mul(_take(u, m, a), _take(v, p, a))))


def _swap_last(a: Any) -> Any:
    N = _nd(a)
    return a.map(lambda x: np.swapaxes(x, N - 2, N - 1))


def _promote(a: Any, rho: np.ndarray, first: bool) -> _HD:
    """A constant as a model over the sub-boxes of radius ``rho`` (no derivatives)."""
    if isinstance(a, _HD):
        return a
    B, n = rho.shape
    c = np.broadcast_to(a.c, (B, *a.c.shape[1:]))
    return _HD(_AF(c, np.zeros((*c.shape, n)), np.broadcast_to(a.r, c.shape), rho),
               None, None, first)


def _dense(x: _HD, order: int) -> _AF:
    """Derivative ``order`` of x as an _AF (zeros for an identically zero derivative)."""
    p = [x.v, x.d, x.h][order]
    if p is not None:
        return p
    shape = x.v.c.shape + (x.v.L.shape[-1],) * order
    return _AF(np.zeros(shape), np.zeros(shape + x.v.L.shape[-1:]), np.zeros(shape), x.v.rho)


def _concat(items: list[_HD], axis: int) -> _HD:
    """Models of equal shape but ``axis`` joined (identically zero derivatives filled)."""
    comps = []
    for order in range(3):
        if all([x.v, x.d, x.h][order] is None for x in items):
            comps.append(None)
            continue
        parts = [_dense(x, order) for x in items]
        comps.append(_AF(np.concatenate([p.c for p in parts], axis),
                         np.concatenate([p.L for p in parts], axis),
                         np.concatenate([p.r for p in parts], axis), items[0].v.rho))
    return _HD(*comps, items[0].first)


def _stack(items: list[Any], rho: np.ndarray, first: bool) -> _HD:
    """Models (or constants) of equal value shape stacked on a new value axis 1."""
    return _concat([_ins(_promote(x, rho, first), 1) for x in items], 1)


def _where(mask: np.ndarray, a: _HD, b: _HD) -> _HD:
    """Entry i of value axis 1 from a where mask[i], else from b (same shapes)."""
    def pick(x: _AF, y: _AF) -> _AF:
        def w(p: np.ndarray, q: np.ndarray) -> np.ndarray:
            return np.where(mask.reshape((1, -1) + (1,) * (p.ndim - 2)), p, q)
        return _AF(w(x.c, y.c), w(x.L, y.L), w(x.r, y.r), x.rho)
    comps = [None if pa is None and pb is None else pick(_dense(a, o), _dense(b, o))
             for o, pa, pb in ((0, a.v, b.v), (1, a.d, b.d), (2, a.h, b.h))]
    return _HD(*comps, a.first)


def _combos(X: _HD, level: np.ndarray, item: np.ndarray, Bp: int) -> _HD:
    """From X of value shape (levels * Bp, P, ...) (rows: level-major sub-boxes) the models
    of shape (Bp, C, ...) whose entry c is item ``item[c]`` of axis 1 on the rows of level
    ``level[c]``, each with its own radii (rho of shape (Bp, C, n)): a pure rearrangement."""
    def g(a: np.ndarray) -> np.ndarray:
        return np.moveaxis(a.reshape((-1, Bp, *a.shape[1:]))[level, :, item], 0, 1)

    def one(a: _AF) -> _AF:
        n = a.rho.shape[-1]
        rho = np.moveaxis(a.rho.reshape(-1, Bp, n)[level], 0, 1)
        return _AF(g(a.c), g(a.L), g(a.r), rho)
    return X._each(one)


def _evaluate(chain: Any, boxes: np.ndarray, second: bool = True, Bp: int | None = None
              ) -> tuple[_HD, _HD]:
    """M (value shape (Bp, n, n), armature included) and V (Bp,) with gradients, and
    Hessians when ``second``, over ``boxes``: n + 1 levels of ``Bp`` sub-boxes each (level
    major, see :func:`_levels`); entry M_ij only on the rows of level min(i, j) (with those
    rows' radii: rho of shape (Bp, n, n, n)), V on those of level n.

    The Jacobian formula of :func:`elgain_opt.model.chain._jacobian_formula` with each lever
    c_b - o_j summed from the link offsets between joint j and body b instead of taken as a
    difference of world positions (equal in exact arithmetic; in Taylor-model arithmetic the
    difference of two long world-position sums keeps the error of their common part twice,
    the direct sum not at all, so the levers of distal bodies about proximal joints come out
    much tighter). Each step is one operation on stacked models: the 3-vector and 3x3 axes,
    all pairs (joint j, body b >= j) and all triples j <= k <= b at once; the pairs and
    triples only on the levels whose entries of M use them.
    """
    n = chain.n
    B = len(boxes)
    Bp = B // (n + 1) if Bp is None else Bp
    first = not second
    c, rho = _centre_radius(boxes)
    zBn, zBnn = np.zeros((B, n)), np.zeros((B, n, n))
    zBnnn = np.zeros((B, n, n, n)) if second else None

    def af(cv, L, r):
        return _AF(cv, L, r, rho)

    motion = []
    for k, joint in enumerate(chain.joints):
        ck, rk = c[:, k], rho[:, k]
        rem = rk * rk / 2 * (1 + 1e-12)   # Taylor remainder of cos, sin: |f''| <= 1
        if joint.revolute:
            cs, sn = np.cos(ck), np.sin(ck)
            lib = 4 * np.spacing(1.0) * (1 + rk) + _TINY     # libm error of c, s (< 1 ulp)
            out = []
            for val, der in ((cs, -sn), (sn, cs)):          # f = cos, sin; f' = der
                # value: f(c) + f'(c) delta_k; gradient: f' at index k; Hessian: f'' = -f
                v = af(val, _put(zBn, (slice(None), k), der), rem + lib)
                d = af(_put(zBn, (slice(None), k), der),
                       _put(zBnn, (slice(None), k, k), -val),
                       _put(zBn, (slice(None), k), rem + lib))
                h = af(_put(zBnn, (slice(None), k, k), -val),
                       _put(zBnnn, (slice(None), k, k, k), -der),
                       _put(zBnn, (slice(None), k, k), rem + lib)) if second else None
                out.append(_HD(v, d, h, first))
            motion.append(tuple(out))
        else:
            e = _put(zBn, (slice(None), k), 1.0)
            motion.append(_HD(af(ck, e, np.zeros(B)), af(e, zBnn, zBn), None, first))
    data = chain._numbers(_exact_fraction)

    # kinematics, joint by joint (each step on 3-vectors / 3x3 matrices at once)
    R = p = slide = None        # R = identity, p = 0 before the first joint: exact
    axes, offsets, tails, rotations, origins = [], [], [], [], []
    for d, mo in zip(data, motion, strict=True):
        rot, trans, axis = _K.of(d["rot"]), _K.of(d["trans"]), _K.of(d["axis"])
        R0 = rot if R is None else _mm(R, rot)
        lever = trans if R is None else _mv(R, trans)            # o_k - p_{k-1}
        offsets.append(lever if slide is None else _add(slide, lever))   # o_k - o_{k-1}
        o = lever if p is None else _add(p, lever)
        z = _mv(R0, axis)
        if d["revolute"]:
            # Rodrigues as vec3.rotation writes it: a a^T + (E - a a^T) cos + [a]x sin
            aa = _K.of([[d["axis"][r] * d["axis"][q] for q in range(3)] for r in range(3)])
            coef = _K.of([[int(r == q) - d["axis"][r] * d["axis"][q] for q in range(3)]
                          for r in range(3)])
            A = d["axis"]
            ax = _K.of([[0, -A[2], A[1]], [A[2], 0, -A[0]], [-A[1], A[0], 0]])
            cs, sn = (_ins(_ins(m, 1), 1) for m in mo)
            Rq = _add(_add(cs.kmul(coef), aa), sn.kmul(ax))
            R, p, slide = _mm(R0, Rq), o, None
        else:
            slide = _mul(_ins(mo, 1), z)
            R, p = R0, _add(o, slide)
        com = _mv(R, _K.of(d["com"]))                           # c_k - p_k
        tails.append(com if slide is None else _add(slide, com))        # c_k - o_k
        axes.append(z)
        rotations.append(R)
        origins.append(o)
    Z, Off, T = (_stack(x, rho, first) for x in (axes, offsets, tails))   # (B, n, 3)
    Rot = _stack(rotations, rho, first)                                   # (B, n, 3, 3)
    Org = _stack(origins, rho, first)

    # levers r[j][b] = c_b - o_j = tail_b + sum_{j < k <= b} (o_k - o_{k-1}), b = j .. n-1
    lev = [None] * n
    lev[n - 1] = _take(T, [n - 1], 1)
    for j in range(n - 2, -1, -1):
        lev[j] = _concat([_take(T, [j], 1), _add(_take(Off, [j + 1], 1), lev[j + 1])], 1)
    pairs = [(j, b) for j in range(n) for b in range(j, n)]       # order of _concat(lev)
    rev = np.array([bool(x["revolute"]) for x in data])
    inertia = _mm(_mm(Rot, _K.of([x["inertia"] for x in data])), _swap_last(Rot))
    # pair (k, b) enters M_jk for j <= k, which lives on level j: only levels <= k needed
    combos = [(lv, i) for i, (k, _) in enumerate(pairs) for lv in range(k + 1)]
    cl = np.array([lv for lv, _ in combos])
    cp = np.array([i for _, i in combos])
    cj = np.array([pairs[i][0] for _, i in combos])
    cb = np.array([pairs[i][1] for _, i in combos])
    Zj = _combos(Z, cl, cj, Bp)                                    # (Bp, C, 3)
    lever = _combos(_concat(lev, 1), cl, cp, Bp)
    Jv = _where(rev[cj], _cross(Zj, lever), Zj)             # prismatic: the axis itself
    IJw = _mv(_combos(inertia, cl, cb, Bp), Zj)                    # I_b z_j

    # M_jk = sum_{b >= k} m_b Jv_jb . Jv_kb + Jw_j . I_b Jw_k (j <= k; Jw of prismatic: 0),
    # on level j's rows
    index = {pr: i for i, pr in enumerate(combos)}
    pair = {pr: i for i, pr in enumerate(pairs)}
    triples = [(j, k, b) for j in range(n) for k in range(j, n) for b in range(k, n)]
    tj = np.array([index[(j, pair[(j, b)])] for j, _, b in triples])
    tk = np.array([index[(j, pair[(k, b)])] for j, k, b in triples])
    mass = _K.of([data[b]["mass"] for _, _, b in triples])
    e = _dot(Jv.items(tj), Jv.items(tk)).kmul(mass)
    both = np.array([rev[j] and rev[k] for j, k, _ in triples])
    e = _where(both, e + _dot(Zj.items(tj), IJw.items(tk)), e)
    groups = [(j, k) for j in range(n) for k in range(j, n)]
    counts = np.array([n - k for _, k in groups])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    upper = e.segsum(starts, counts)                               # (Bp, G)
    gi = {g: i for i, g in enumerate(groups)}
    full = np.array([gi[(min(i, j), max(i, j))] for i in range(n) for j in range(n)])
    M = upper.items(full).map(lambda x: x.reshape((Bp, n, n, *x.shape[2:])))
    M = M._each(lambda a: _AF(a.c, a.L, a.r, a.rho.reshape(Bp, n, n, n)))
    arm = [[data[i]["armature"] if i == j else 0 for j in range(n)] for i in range(n)]
    M = M.kadd(_K.of(arm))
    # V = sum_b g0 m_b (o_b + tail_b)_z, on level n's rows
    gm = _K.of([chain.gravity]) * _K.of([x["mass"] for x in data])
    rows = slice(n * Bp, (n + 1) * Bp)
    height = _take(_add(Org, T), 2, 2)._each(lambda a: a.take(rows))   # (Bp, n)
    V = height.kmul(gm).sum(1)
    return M, V


def _put(zeros: np.ndarray, index: tuple, values: Any) -> np.ndarray:
    out = zeros.copy()
    out[index] = values
    return out


def _transpose(x: _AF, perm: tuple[int, ...]) -> _AF:
    """Permute the value axes (not the box axis 0, nor L's last axis)."""
    p = (0, *(1 + a for a in perm))
    return _AF(np.transpose(x.c, p), np.transpose(x.L, (*p, len(p))), np.transpose(x.r, p),
               x.rho)


def _levels(chain: Any, box: np.ndarray, max_boxes: int, second: bool):
    """One evaluation over a partition of ``box``: per entry of M its models on the level that
    entry lives on, and V's, all aligned on the same sub-boxes (see :func:`chain_box_bounds`).

    Returns ``level_M(order)`` and ``level_V(order)`` (the models of derivative ``order`` of
    M and V, each entry from its level's rows) and the number of sub-boxes.
    """
    n = chain.n
    vertical = _vertical_first_joint(chain)
    # one partition of the box, split along the widest coordinates (q_1 only when V needs it)
    part_boxes = sub_boxes(box, [i for i in range(1 if vertical else 0, n)
                                 if box[i, 1] > box[i, 0]], max_boxes)
    B = len(part_boxes)
    # level m < n: the same sub-boxes with q_1 .. q_{m+1} collapsed to their centres (M_ij,
    # min(i, j) = m, does not depend on them); level n: V's (q_1 collapsed when vertical)
    levels = []
    for m in range(n + 1):
        lv = part_boxes.copy()
        upto = m + 1 if m < n else (1 if vertical else 0)
        mid = lv[:, :upto].mean(axis=2)
        lv[:, :upto, 0] = mid
        lv[:, :upto, 1] = mid
        levels.append((lv, upto))
    allb = np.concatenate([lv for lv, _ in levels])
    M, V = _evaluate(chain, allb, second, B)
    rho = _centre_radius(part_boxes)[1]
    lv_ij = np.minimum.outer(np.arange(n), np.arange(n))      # M_ij lives on level min(i, j)

    def level_M(order: int) -> _AF:
        """Derivative ``order`` of M, each entry from its level's rows, value shape
        (B, i, j, *derivative axes), its linear terms in the collapsed coordinates dropped:
        the function does not depend on them, and on its level they had radius 0, so
        c + L . delta + r with those L_k = 0 encloses it over the whole sub-box (the same
        delta as every other level's model: they can be combined)."""
        x = _dense(M, order)
        keep = np.arange(n)[None, None, :] > lv_ij[:, :, None]   # coordinate k > min(i, j)
        L = x.L * keep.reshape((1, n, n) + (1,) * order + (n,))
        return _AF(x.c, L, x.r, rho)

    def level_V(order: int) -> _AF:
        """Derivative ``order`` of V on its level (q_1 collapsed when vertical), as above."""
        x = _dense(V, order)
        L = np.array(x.L)
        L[..., :levels[n][1]] = 0.0
        return _AF(x.c, L, x.r, rho)

    return level_M, level_V, B


def _christoffel(D: _AF, lead: int) -> _AF:
    """dC_kj/dqd_i = (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) / 2 from D[.., a, b, c] =
    dM_bc/dq_a (``lead`` derivative axes before them); returned as [.., i, k, j] (three
    permutations of the same models, so their linear parts cancel where the exact terms do)."""
    base = tuple(range(lead))
    t2 = _transpose(D, (*base, lead + 2, lead + 1, lead + 0))   # [i,k,j] = D[j,k,i]
    t3 = _transpose(D, (*base, lead + 1, lead + 0, lead + 2))   # [i,k,j] = D[k,i,j]
    return (D + t2 - t3) * 0.5


def _frob(x: _AF) -> float:
    """Largest over the sub-boxes of the Frobenius norm of the entrywise magnitudes."""
    m = x.mag().reshape(x.c.shape[0], -1)
    return float(_up(np.sqrt(_up(np.sum(m * m, axis=1)))).max()) * (1 + 1e-12)


def chain_box_bounds(chain: Any, box: np.ndarray, *, max_boxes: int = 32,
                     max_boxes_second: int = 4) -> ChainBoxBounds:
    """Sound enclosures of M, g, G and the derivative norms of a chain over ``box`` (n, 2).

    See the module docstring for why each is sound. Taylor models of first order in
    q - centre carry the dependence on every coordinate, so cancellations between terms are
    kept (plain interval arithmetic on the 7-joint Jacobian formula was 5-10x looser). M_ij
    does not depend on q_k for k <= min(i, j) (every vector of its formula moves rigidly
    with joint k), so the entries with min(i, j) = m are enclosed with q_1 .. q_{m+1}
    collapsed to a point: each level is evaluated on the same partition of the box, all in
    one vectorised pass, so the entries can be combined (Christoffel symbols).

    Two passes: values and gradients (M, dM: c^*, L_M; g) on ``max_boxes`` sub-boxes, then
    Hessians too (d^2 M: L_C; G) on ``max_boxes_second`` (the Hessians' models are the
    costly part). Where both passes bound the same quantity the smaller bound is taken (each
    is sound).
    """
    n = chain.n
    box = np.array(box, dtype=float)
    if box.shape != (n, 2) or np.any(box[:, 0] > box[:, 1]):
        raise ValueError(f"box must be ({n}, 2) with lo <= hi, got {box.tolist()}")
    out = {}
    for key, boxes, second in (("one", max_boxes, False), ("two", max_boxes_second, True)):
        level_M, level_V, B = _levels(chain, box, boxes, second)
        Mv = level_M(0)
        # dM: (B, k, i, j) = dM_ij/dq_k;  d2M: (B, l, k, i, j) = d^2 M_ij / dq_l dq_k
        dM = _transpose(level_M(1), (2, 0, 1))
        lo, hi = Mv.bounds()
        g = level_V(1)
        g_lo, g_hi = g.bounds()
        gam = _christoffel(dM, 0)
        res = {"M_lo": lo.min(axis=0), "M_hi": hi.max(axis=0),
               "g": g.mag().max(axis=0), "g_lo": g_lo.min(axis=0), "g_hi": g_hi.max(axis=0),
               "c_star": _frob(gam), "L_M": _frob(dM), "boxes": B,
               "dM_abs": dM.mag().max(axis=0), "Gamma_abs": gam.mag().max(axis=0)}
        if second:
            d2M = _transpose(level_M(2), (2, 3, 0, 1))
            G = level_V(2)                 # (B, n, n)
            glo, ghi = G.bounds()
            dgam = _christoffel(d2M, 1)
            res.update({"L_C": _frob(dgam), "L_g": _frob(G),
                        "G_lo": glo.min(axis=0), "G_hi": ghi.max(axis=0),
                        "dGamma_abs": dgam.mag().max(axis=0)})
        out[key] = res
    a, b = out["one"], out["two"]
    return ChainBoxBounds(
        M=(np.maximum(a["M_lo"], b["M_lo"]), np.minimum(a["M_hi"], b["M_hi"])),
        G=(b["G_lo"], b["G_hi"]), g_abs=np.minimum(a["g"], b["g"]),
        g=(np.maximum(a["g_lo"], b["g_lo"]), np.minimum(a["g_hi"], b["g_hi"])),
        c_star=min(a["c_star"], b["c_star"]), L_M=min(a["L_M"], b["L_M"]), L_C=b["L_C"],
        L_g=b["L_g"], boxes=a["boxes"] + b["boxes"],
        dM_abs=np.minimum(a["dM_abs"], b["dM_abs"]),
        Gamma_abs=np.minimum(a["Gamma_abs"], b["Gamma_abs"]), dGamma_abs=b["dGamma_abs"])


def box_loop_constants(chain: Any, box: np.ndarray, *, max_boxes: int = 16,
                       max_boxes_second: int = 2):
    """:class:`~elgain_opt.model.properties.LoopConstants` of a chain over ``box``, with the
    per-joint data (M's diagonal hull and off-diagonal magnitudes, G's) the decoupled LMI of
    the closed-loop certificate uses (see :func:`chain_box_bounds` for soundness)."""
    from .properties import LoopConstants

    b = chain_box_bounds(chain, box, max_boxes=max_boxes, max_boxes_second=max_boxes_second)
    n = chain.n
    off = np.maximum(np.abs(b.M[0]), np.abs(b.M[1]))
    Goff = np.maximum(np.abs(b.G[0]), np.abs(b.G[1]))
    np.fill_diagonal(off, 0.0)
    np.fill_diagonal(Goff, 0.0)
    floor = tuple(float(j.armature) * (1 - 1e-15) for j in chain.joints)
    return LoopConstants(
        b.c_star, b.L_M, b.L_C, b.L_g, tuple(float(v) * (1 + 1e-12) for v in b.g_abs),
        everywhere=False, certified=True,
        method=f"interval arithmetic with second-order AD on the chain's Jacobian formula "
               f"over {b.boxes} sub-boxes of the box (model.chain_bounds)",
        M_diag=tuple((float(b.M[0][i, i]), float(b.M[1][i, i])) for i in range(n)),
        M_off=tuple(tuple(float(v) for v in row) for row in off),
        M_floor=floor,
        G_diag=tuple((float(b.G[0][i, i]), float(b.G[1][i, i])) for i in range(n)),
        G_off=tuple(tuple(float(v) for v in row) for row in Goff),
        box=tuple((float(lo), float(hi)) for lo, hi in np.asarray(box, float)),
        g_range=tuple((float(lo), float(hi)) for lo, hi in zip(*b.g, strict=True)),
        entry_bounds=(b.dM_abs, b.Gamma_abs, b.dGamma_abs))
