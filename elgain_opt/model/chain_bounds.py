"""Sound bounds of a serial chain's M, C, g and their q-derivatives over a box of joint positions.

The structural constants of :meth:`elgain_opt.model.chain.SerialChain.loop_constants` hold for
every q but are 5-100x above the values a 7-joint arm attains (they multiply worst-case lever
arms). The closed-loop certificate only needs them over the region's box B of q (the
reference's box widened by the region's e bound). This module bounds them there by evaluating
the chain's Jacobian formula (the identities of :func:`elgain_opt.model.chain.
_jacobian_formula`, levers summed link by link, :func:`_relative_formula`) in *Taylor-model
arithmetic* with *second-order forward-mode automatic differentiation* carried along, so one
vectorised evaluation encloses M(q), dM/dq, d^2M/dq^2, V(q), g = dV/dq and G = d^2V/dq^2 for
every q in each sub-box.

Why the bounds are sound
------------------------
* Taylor models (:class:`_AF`): a quantity is c + L . delta + [-r, r] with delta = q - centre
  in [-rho, rho]. Sums and products are formed exactly in real arithmetic except for what
  goes into the remainder: the quadratic term (a.L . delta)(b.L . delta), the products with the
  other remainders (each bounded by sup |a.L . delta| = sum |L_k| rho_k), and the float
  rounding of c and L (IEEE 754 + and * are correctly rounded: at most half an ulp, counted
  as 2 ulp). Remainders are rounded up (a factor 1 + 1e-12 and 1e-300 per operation).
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
  a point for the entries concerned, their linear terms dropped.
* The box is split into sub-boxes; a bound over the box is the worst over its sub-boxes (every
  q lies in one of them).

The result is a :class:`ChainBoxBounds`: per-entry hulls and per-sub-box Frobenius norms, from
which :func:`box_loop_constants` forms the :class:`elgain_opt.model.properties.LoopConstants`
of the closed-loop certificate (scalar and per joint). The tests compare every bound with
values of the independent CasADi recursions sampled in the box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from .chain import add_body_inertia
from .vec3 import add, cross, dot, mm, mv, rotation, scale, transpose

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
        B, n = self.rho.shape
        return self.rho.reshape((B,) + (1,) * (ndim - 1) + (n,))

    def lin(self) -> np.ndarray:
        """sup |L . delta| = sum_k |L_k| rho_k (rounded up; computed once)."""
        if self._lin is None:
            L = self.L
            self._lin = np.sum(np.abs(L) * self._rho(L.ndim - 1), axis=-1) * (1 + 1e-12) \
                + _TINY
        return self._lin

    def _round(self, r: np.ndarray, c: np.ndarray, L: np.ndarray, lin_err: np.ndarray) -> _AF:
        """A new model with the rounding of c (|c| _EPS) and of L (``lin_err`` >= sum_k |L_k|
        rho_k of the exact products before rounding, times _EPS) added to the remainder."""
        r = (r + np.abs(c) * _EPS + lin_err * _EPS) * (1 + 1e-12) + _TINY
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
                   np.expand_dims(self.r, axis), self.rho)

    def swap(self) -> _AF:
        """Transpose of the last two value axes."""
        return _AF(np.swapaxes(self.c, -1, -2), np.swapaxes(self.L, -2, -3),
                   np.swapaxes(self.r, -1, -2), self.rho)

    def take(self, rows: slice) -> _AF:
        return _AF(self.c[rows], self.L[rows], self.r[rows], self.rho[rows])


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


def _exact_fraction(v: Any) -> Fraction:
    try:
        return Fraction(int(v.p), int(v.q))  # SymPy Rational / Integer
    except AttributeError:
        return Fraction(v)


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


def _evaluate(chain: Any, boxes: np.ndarray, second: bool = True
              ) -> tuple[list[list[_HD]], _HD]:
    """M (n x n of _HD, armature included) and V over each sub-box (vectorised); with
    ``second=False`` values and gradients only (no Hessians: much cheaper)."""
    n = chain.n
    B = len(boxes)
    c, rho = _centre_radius(boxes)
    zB, zBn, zBnn = np.zeros(B), np.zeros((B, n)), np.zeros((B, n, n))
    zBnnn = np.zeros((B, n, n, n)) if second else None

    def af(cv, L, r):
        return _AF(cv, L, r, rho)

    def const(v: Any) -> Any:
        fr = _exact_fraction(v)
        f = float(fr)
        if Fraction(f) == fr and f in (0.0, 1.0, -1.0):
            return f  # products of these are exact in floats
        err = 0.0 if Fraction(f) == fr else float(np.spacing(abs(f)))
        return _HD(af(np.full(B, f), zBn, np.full(B, err)))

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
                out.append(_HD(v, d, h, not second))
            motion.append(tuple(out))
        else:
            e = _put(zBn, (slice(None), k), 1.0)
            motion.append(_HD(af(ck, e, zB), af(e, zBnn, zBn), None, not second))
    data = chain._numbers(const)
    M, V = _relative_formula(data, motion, const(chain.gravity), 0.0, 1.0)
    for i, j in enumerate(chain.joints):
        if j.armature:
            M[i][i] = M[i][i] + const(j.armature)
    return M, V


def _relative_formula(data: list[dict[str, Any]], motion: list[Any], g0: Any, zero: Any,
                      one: Any) -> tuple[list[list[Any]], Any]:
    """M and V by the Jacobian formula of :func:`elgain_opt.model.chain._jacobian_formula`
    (the same identities), with each lever c_b - o_j summed from the link offsets between
    joint j and body b instead of taken as a difference of world positions.

    Equal in exact arithmetic; in interval (Taylor-model) arithmetic the difference of two
    long world-position sums keeps the error of their common part twice, the direct sum not
    at all, so the levers of distal bodies about proximal joints (M_1j) come out much tighter.
    """
    n = len(data)
    R = [[one if r == c else zero for c in range(3)] for r in range(3)]
    p = [zero, zero, zero]
    axes, offsets, tails, rotations, origins = [], [], [], [], []
    slide = None
    for d, mo in zip(data, motion, strict=True):
        R0 = mm(R, d["rot"])
        lever = mv(R, d["trans"])                      # o_k - p_{k-1}
        offsets.append(lever if slide is None else add(slide, lever))   # o_k - o_{k-1}
        o = add(p, lever)
        z = mv(R0, d["axis"])
        if d["revolute"]:
            R, p, slide = mm(R0, rotation(d["axis"], mo[0], mo[1])), o, None
        else:
            slide = scale(mo, z)
            R, p = R0, add(o, slide)
        com = mv(R, d["com"])                          # c_k - p_k
        tails.append(com if slide is None else add(slide, com))        # c_k - o_k
        axes.append(z)
        rotations.append(R)
        origins.append(o)
    # r[j][b] = c_b - o_j = tail_b + sum_{j < k <= b} (o_k - o_{k-1})
    r = [[None] * n for _ in range(n)]
    for b in range(n):
        r[b][b] = tails[b]
        for j in range(b - 1, -1, -1):
            r[j][b] = add(offsets[j + 1], r[j + 1][b])
    M = [[zero] * n for _ in range(n)]
    V = zero
    for b, d in enumerate(data):
        inertia = mm(mm(rotations[b], d["inertia"]), transpose(rotations[b]))
        Jv = [cross(axes[j], r[j][b]) if data[j]["revolute"] else axes[j] for j in range(b + 1)]
        Jw = [axes[j] if data[j]["revolute"] else None for j in range(b + 1)]
        IJw = [None if w is None else mv(inertia, w) for w in Jw]
        add_body_inertia(M, d["mass"], Jv, Jw, IJw, dot)
        V = V + g0 * d["mass"] * add(origins[b], tails[b])[2]
    for j in range(n):
        for k in range(j):
            M[j][k] = M[k][j]
    return M, V


def _put(zeros: np.ndarray, index: tuple, values: Any) -> np.ndarray:
    out = zeros.copy()
    out[index] = values
    return out


def _part(x: Any, order: int, B: int, n: int, rho: np.ndarray) -> _AF:
    """Value (0), gradient (1) or Hessian (2) of an _HD or constant as a dense _AF."""
    shape = [(B,), (B, n), (B, n, n)][order]
    if isinstance(x, _HD):
        p = [x.v, x.d, x.h][order]
        if p is not None:
            return _AF(np.broadcast_to(p.c, shape), np.broadcast_to(p.L, (*shape, n)),
                       np.broadcast_to(p.r, shape), rho)
        x = 0.0
    v = float(x) if order == 0 else 0.0
    return _AF(np.full(shape, v), np.zeros((*shape, n)), np.zeros(shape), rho)


def _stack(items: list[list[_AF]]) -> _AF:
    """[i][j] models of value shape (B, *s) into one of shape (B, *s, i, j)."""
    c = np.stack([np.stack([a.c for a in row], -1) for row in items], -2)
    L = np.stack([np.stack([a.L for a in row], -2) for row in items], -3)
    r = np.stack([np.stack([a.r for a in row], -1) for row in items], -2)
    return _AF(c, L, r, items[0][0].rho)


def _transpose(x: _AF, perm: tuple[int, ...]) -> _AF:
    """Permute the value axes (not the box axis 0, nor L's last axis)."""
    p = (0, *(1 + a for a in perm))
    return _AF(np.transpose(x.c, p), np.transpose(x.L, (*p, len(p))), np.transpose(x.r, p),
               x.rho)


def _levels(chain: Any, box: np.ndarray, max_boxes: int, second: bool):
    """One evaluation over a partition of ``box``: per entry of M its models on the level that
    entry lives on, and V's, all aligned on the same sub-boxes (see :func:`chain_box_bounds`).

    Returns ``level(x, order, m)`` (the models of derivative ``order`` of ``x`` on level m's
    rows), M's and V's _HD, the number of sub-boxes and their radius.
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
    Mx, V = _evaluate(chain, allb, second)
    rho_all = _centre_radius(allb)[1]
    rho = _centre_radius(part_boxes)[1]

    def level(x: Any, order: int, m: int) -> _AF:
        """Rows of level m of one derivative of an entry, its linear terms in the collapsed
        coordinates dropped: the function does not depend on them, and on its level they had
        radius 0, so c + L . delta + r with those L_k = 0 encloses it over the whole sub-box
        (the same delta as every other level's model: they can be combined)."""
        full = _part(x, order, B * (n + 1), n, rho_all)
        rows = slice(m * B, (m + 1) * B)
        L = np.array(full.L[rows])
        L[..., :levels[m][1]] = 0.0
        return _AF(full.c[rows], L, full.r[rows], rho)

    return level, Mx, V, B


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
        level, Mx, V, B = _levels(chain, box, boxes, second)
        Mv = _stack([[level(Mx[i][j], 0, min(i, j)) for j in range(n)] for i in range(n)])
        dM = _stack([[level(Mx[i][j], 1, min(i, j)) for j in range(n)] for i in range(n)])
        # dM: (B, k, i, j) = dM_ij/dq_k;  d2M: (B, l, k, i, j) = d^2 M_ij / dq_l dq_k
        lo, hi = Mv.bounds()
        g = level(V, 1, n)
        g_lo, g_hi = g.bounds()
        res = {"M_lo": lo.min(axis=0), "M_hi": hi.max(axis=0),
               "g": g.mag().max(axis=0), "g_lo": g_lo.min(axis=0), "g_hi": g_hi.max(axis=0),
               "c_star": _frob(_christoffel(dM, 0)), "L_M": _frob(dM), "boxes": B}
        if second:
            d2M = _stack([[level(Mx[i][j], 2, min(i, j)) for j in range(n)]
                          for i in range(n)])
            G = level(V, 2, n)             # (B, n, n)
            glo, ghi = G.bounds()
            res.update({"L_C": _frob(_christoffel(d2M, 1)), "L_g": _frob(G),
                        "G_lo": glo.min(axis=0), "G_hi": ghi.max(axis=0)})
        out[key] = res
    a, b = out["one"], out["two"]
    return ChainBoxBounds(
        M=(np.maximum(a["M_lo"], b["M_lo"]), np.minimum(a["M_hi"], b["M_hi"])),
        G=(b["G_lo"], b["G_hi"]), g_abs=np.minimum(a["g"], b["g"]),
        g=(np.maximum(a["g_lo"], b["g_lo"]), np.minimum(a["g_hi"], b["g_hi"])),
        c_star=min(a["c_star"], b["c_star"]), L_M=min(a["L_M"], b["L_M"]), L_C=b["L_C"],
        L_g=b["L_g"], boxes=a["boxes"] + b["boxes"])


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
        g_range=tuple((float(lo), float(hi)) for lo, hi in zip(*b.g, strict=True)))
