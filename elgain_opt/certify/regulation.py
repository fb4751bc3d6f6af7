"""The necessary test of the closed loop: regulation at a configuration q*, with a witness.

Regulation at q* (constant reference q_d = q*, no disturbance) under the law (4.1)-(4.2) has
the equilibrium e = edot = 0, alpha K_I eps = g(q*). Linearised there, with G = dg/dq and eps
measured from its equilibrium value, the error obeys

    M(q*) eps''' + alpha eps'' + (alpha K_P + G(q*)) eps' + alpha K_I eps = 0,

whose characteristic polynomial is det(M(q*) s^3 + alpha s^2 + (alpha K_P + G(q*)) s +
alpha K_I). If it has a root with positive real part, the equilibrium is unstable (Lyapunov's
indirect method): the gains do not hold q*, so no certificate of the closed loop that covers
holding q* can exist. This is what ``disproved`` means.

:func:`regulation_test` searches the configurations (the vertices of the trigonometric atoms'
box -- q_k in {0, pi/2, pi, ...} where they lie in the box -- the box corners and a grid) for
the largest real part, and confirms a positive one exactly: q* is moved to a nearby point whose
cos and sin are rational (t = tan(q/2) rational), M(q*) and G(q*) are then exact rationals, the
polynomial's coefficients are computed exactly and the sign changes of the first column of its
Routh array count the roots with positive real part (:func:`routh_rhp_count`). Models without
SymPy terms (many-joint chains) are confirmed on their floating-point M(q*), G(q*) taken
exactly, which the witness says.

A search finding every real part negative proves nothing (it only failed to disprove); the
sufficient certificate is :mod:`elgain_opt.certify.closed_loop`.

:func:`joint_condition` is the cheap, smooth, per-joint form for a design NLP: with M = m I
and G = 0 the loop decouples into m s^3 + alpha s^2 + alpha K_P,i s + alpha K_I,i, which is
Hurwitz with decay rate beta iff its beta-shifted Routh-Hurwitz inequalities hold. It is a
*necessary* condition of the decoupled closed-loop certificate (which covers M = m I for every
m in [m_*, m^*] and G = 0 inside its sectors), not a sufficient one.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

from ..model.euler_lagrange import EulerLagrangeModel
from ..model.identities import lambdify_numpy
from ..model.properties import numeric_only

__all__ = [
    "RegulationTest",
    "RegulationWitness",
    "joint_condition",
    "regulation_matrix",
    "regulation_test",
    "routh_rhp_count",
]

#: Above this many candidate configurations the grid is replaced by seeded random points.
MAX_CANDIDATES = 2_000
#: Candidates for models with more than 3 joints (random points and corners).
MAX_CANDIDATES_LARGE = 400


@dataclass(frozen=True)
class RegulationWitness:
    """A configuration at which regulation is unstable.

    Attributes
    ----------
    q : tuple of float
        q* (after moving it to a point with rational cos and sin, when ``exact``).
    eigenvalue : complex
        The eigenvalue of the linearisation with the largest real part at q*.
    rhp_roots : int or None
        Roots with positive real part, counted exactly by the Routh array (None: the Routh
        array had a zero in its first column, so no exact count).
    exact : bool
        True when the count is exact for the model's own M(q*), G(q*) (rational cos, sin).
    how : str
        What was confirmed, in words.
    """

    q: tuple[float, ...]
    eigenvalue: complex
    rhp_roots: int | None
    exact: bool
    how: str

    def to_dict(self) -> dict[str, Any]:
        return {"q": list(self.q), "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
                "real_part": self.eigenvalue.real, "rhp_roots": self.rhp_roots,
                "exact": self.exact, "how": self.how}


@dataclass(frozen=True)
class RegulationTest:
    """Outcome of :func:`regulation_test`.

    Attributes
    ----------
    disproved : bool
        True when an unstable configuration was found and confirmed (``witness``).
    max_real : float
        Largest real part of the linearisation's eigenvalues over the points searched.
    worst_q : tuple of float
        Where it was attained.
    witness : RegulationWitness or None
    points : int
        Configurations evaluated.
    searched : str
        The set searched, in words.
    """

    disproved: bool
    max_real: float
    worst_q: tuple[float, ...]
    witness: RegulationWitness | None
    points: int
    searched: str

    @property
    def decay_rate(self) -> float:
        """-max_real: an upper bound on any certified exponential decay rate."""
        return -self.max_real

    def to_dict(self) -> dict[str, Any]:
        return {"disproved": self.disproved, "max_real": self.max_real,
                "worst_q": list(self.worst_q), "points": self.points,
                "searched": self.searched,
                "witness": None if self.witness is None else self.witness.to_dict()}


def regulation_matrix(M: np.ndarray, G: np.ndarray, kp: Sequence[float], ki: Sequence[float],
                      alpha: float) -> np.ndarray:
    """First-order form of M eps''' + alpha eps'' + (alpha K_P + G) eps' + alpha K_I eps = 0."""
    n = len(kp)
    Mi = np.linalg.inv(np.asarray(M, dtype=float))
    Z, eye = np.zeros((n, n)), np.eye(n)
    return np.block([[Z, eye, Z], [Z, Z, eye],
                     [-alpha * Mi @ np.diag(ki), -Mi @ (alpha * np.diag(kp) + G), -alpha * Mi]])


def _max_real(M: np.ndarray, G: np.ndarray, kp, ki, alpha) -> tuple[float, complex]:
    ev = np.linalg.eigvals(regulation_matrix(M, G, kp, ki, alpha))
    k = int(np.argmax(ev.real))
    return float(ev.real[k]), complex(ev[k])


def routh_rhp_count(coeffs: Sequence[Any]) -> int | None:
    """Roots with positive real part of a real polynomial, exactly (Routh array).

    ``coeffs`` from the highest degree down, exact numbers (converted to Fractions). Returns
    the number of sign changes in the first column of the Routh array, which equals the number
    of roots in the open right half plane when no first-column entry is zero; None otherwise.
    """
    c = [Fraction(x) for x in coeffs]
    while c and c[0] == 0:
        c = c[1:]
    if len(c) < 2:
        return 0
    if c[0] < 0:
        c = [-x for x in c]
    deg = len(c) - 1
    width = deg // 2 + 1
    rows = [c[0::2] + [Fraction(0)] * (width - len(c[0::2])),
            c[1::2] + [Fraction(0)] * (width - len(c[1::2]))]
    for _ in range(deg - 1):
        a, b = rows[-2], rows[-1]
        if b[0] == 0:
            return None
        new = [(b[0] * a[i + 1] - a[0] * b[i + 1]) / b[0] for i in range(width - 1)]
        rows.append([*new, Fraction(0)])
    first = [r[0] for r in rows[: deg + 1]]
    if any(f == 0 for f in first):
        return None
    return sum(1 for x, y in itertools.pairwise(first) if (x > 0) != (y > 0))


def joint_condition(kp: Any, ki: Any, alpha: float, m_hi: float, rate: float = 0.0
                    ) -> np.ndarray:
    """Per-joint smooth *necessary* condition: each entry must be > 0.

    With M = m I (any m <= m_hi) and G = 0, joint i follows m s^3 + alpha s^2 + alpha K_P,i s
    + alpha K_I,i; with s = z - rate (decay rate ``rate``) its Routh-Hurwitz conditions for the
    worst m = m_hi reduce to a2 a1 - a3 a0 > 0 and a2, a1, a0 > 0 of the shifted cubic. Returns
    min over those of the (scaled) margins, one per joint; differentiable in the gains almost
    everywhere. Necessary for the closed-loop certificate's decoupled form; not sufficient.
    """
    kp = np.atleast_1d(np.asarray(kp, dtype=float))
    ki = np.atleast_1d(np.asarray(ki, dtype=float))
    m, b = float(m_hi), float(rate)
    # p(z) = m (z - b)^3 + alpha (z - b)^2 + alpha kp (z - b) + alpha ki
    a3 = m * np.ones_like(kp)
    a2 = alpha - 3 * m * b
    a1 = 3 * m * b * b - 2 * alpha * b + alpha * kp
    a0 = -m * b ** 3 + alpha * b * b - alpha * kp * b + alpha * ki
    hurwitz = (a2 * a1 - a3 * a0) / (alpha * alpha)
    return np.minimum.reduce([hurwitz, a2 / alpha * np.ones_like(kp), a1 / alpha, a0 / alpha])


# ---- numeric terms ----------------------------------------------------------------------------

def numeric_terms(model: EulerLagrangeModel) -> tuple[Callable, Callable]:
    """Batched float callables M(Q) (k, n, n) and G(Q) = dg/dq (symmetrised) for Q (k, n)."""
    n = model.n
    if numeric_only(model):
        import casadi as ca

        nm = model.numeric()
        qs = ca.SX.sym("q", n)
        fG = ca.Function("G", [qs], [ca.jacobian(nm.fn.g(qs), qs)])

        def G(Q: np.ndarray) -> np.ndarray:
            out = np.asarray(fG.map(len(Q))(np.asarray(Q, float).T), dtype=float)
            mats = out.reshape(n, len(Q), n, order="F").transpose(1, 0, 2)
            return (mats + mats.transpose(0, 2, 1)) / 2

        return (lambda Q: np.asarray(nm.M(np.asarray(Q, float)), dtype=float).reshape(-1, n, n)), G
    q = list(model.q)
    # the model's memo of dg/dq (the loop constants and the closed loop's Gbar use it too)
    Gx = model.gravity_jacobian
    fG = lambdify_numpy(q, Gx)

    def batch(f: Callable) -> Callable:
        def run(Q: np.ndarray) -> np.ndarray:
            Q = np.atleast_2d(np.asarray(Q, float))
            out = np.empty((len(Q), n, n))
            for k, row in enumerate(Q):
                out[k] = np.array(f(*row), dtype=float)
            return out
        return run

    bG = batch(fG)
    # M through the model's own compiled, batched M (built when the model was checked for a
    # positive definite M, so no second translation of a large M: ~0.25 s of a 7-link arm);
    # a search, not a proof -- a positive real part found with it is confirmed exactly
    return model._lambdified("M"), (lambda Q: _sym_batch(bG(Q)))


def _sym_batch(a: np.ndarray) -> np.ndarray:
    return (a + a.transpose(0, 2, 1)) / 2


def _candidates(box: np.ndarray, grid: int) -> list[np.ndarray]:
    special = (0.0, math.pi / 2, -math.pi / 2, math.pi, -math.pi)
    axes = []
    for lo, hi in box:
        pts = {float(lo), float(hi), *(s for s in special if lo <= s <= hi)}
        pts |= {float(v) for v in np.linspace(lo, hi, grid)}
        axes.append(sorted(pts))
    cap = MAX_CANDIDATES if len(box) <= 3 else MAX_CANDIDATES_LARGE
    if math.prod(len(a) for a in axes) > cap:
        rng = np.random.default_rng(0)
        corners = [np.array(c) for c in itertools.islice(itertools.product(*box), cap // 4)]
        rand = [np.array([rng.uniform(lo, hi) for lo, hi in box])
                for _ in range(cap - len(corners))]
        return corners + rand
    return [np.array(p) for p in itertools.product(*axes)]


def regulation_test(gains: Any, model: EulerLagrangeModel, box: Any = None, *,
                    grid: int = 9, confirm: bool = True) -> RegulationTest:
    """Search for a configuration in ``box`` at which regulation with ``gains`` is unstable.

    Parameters
    ----------
    gains : PIDGains
    model : EulerLagrangeModel
    box : (n, 2) array, optional
        Configurations searched; default the model's joint ranges.
    grid : int
        Points per joint of the grid (plus the box corners and the special angles).
    confirm : bool
        Confirm a positive real part exactly (:class:`RegulationWitness`).

    Returns
    -------
    RegulationTest
    """
    kp, ki, alpha = np.asarray(gains.kp, float), np.asarray(gains.ki, float), float(gains.alpha)
    box = model.ranges_float if box is None else np.asarray(box, dtype=float)
    fM, fG = numeric_terms(model)
    pts = np.array(_candidates(box, grid if model.n <= 3 else 3))
    Ms, Gs = fM(pts), fG(pts)
    best = (-math.inf, None, 0j)
    for q, M, G in zip(pts, Ms, Gs, strict=True):
        re, ev = _max_real(M, G, kp, ki, alpha)
        if re > best[0]:
            best = (re, q, ev)
    re, q, _ = best
    where = ", ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in box)
    searched = f"{len(pts)} configurations in {where} (grid, corners, multiples of pi/2)"
    witness = None
    if re > 0 and confirm:
        witness = _confirm(model, q, gains, fM, fG)
    disproved = witness is not None and bool(witness.rhp_roots)
    return RegulationTest(disproved, float(re), tuple(float(v) for v in q), witness,
                          len(pts), searched)


# ---- exact confirmation -----------------------------------------------------------------------

def _circle_point(theta: float, den: int = 10 ** 6) -> tuple[Fraction, Fraction]:
    """(cos, sin), both rational, of an angle near theta (t = tan(theta / 2) rational)."""
    if abs(abs(theta) - math.pi) < 1e-12:
        return Fraction(-1), Fraction(0)
    t = Fraction(math.tan(theta / 2)).limit_denominator(den)
    return (1 - t * t) / (1 + t * t), 2 * t / (1 + t * t)


def _rat(x: Fraction) -> sp.Rational:
    return sp.Rational(x.numerator, x.denominator)


def _exact_terms(model: EulerLagrangeModel, q: np.ndarray
                 ) -> tuple[sp.Matrix, sp.Matrix, np.ndarray] | None:
    """M(q*), G(q*) exactly at a point near q with rational cos and sin; None if impossible."""
    qs = list(model.q)
    rep: dict[sp.Expr, sp.Expr] = {}
    qf = []
    for sym, val in zip(qs, q, strict=True):
        c, s = _circle_point(float(val))
        rep[sp.cos(sym)] = _rat(c)
        rep[sp.sin(sym)] = _rat(s)
        qf.append(math.atan2(float(s), float(c)))
    Gx = sp.Matrix(model.g).jacobian(qs)

    def ev(e: sp.Expr) -> sp.Expr | None:
        e = sp.expand(sp.expand_trig(e)).xreplace(rep)
        return e if not (e.free_symbols & set(qs)) else None

    Me = sp.Matrix(model.M).applyfunc(ev)
    Ge = Gx.applyfunc(ev)
    if any(v is None for v in [*Me, *Ge]):
        return None
    return Me, (Ge + Ge.T) / 2, np.array(qf)


def _charpoly(M: sp.Matrix, G: sp.Matrix, kp, ki, alpha) -> list[Fraction]:
    """Exact coefficients of det(M s^3 + alpha s^2 + (alpha K_P + G) s + alpha K_I)."""
    n = M.shape[0]
    a = _rat(Fraction(alpha))
    KP = sp.diag(*[_rat(Fraction(float(v))) for v in kp])
    KI = sp.diag(*[_rat(Fraction(float(v))) for v in ki])
    Minv = M.inv()
    Z, eye = sp.zeros(n, n), sp.eye(n)
    A = sp.BlockMatrix([[Z, eye, Z], [Z, Z, eye],
                        [-a * Minv * KI, -Minv * (a * KP + G), -a * Minv]]).as_explicit()
    coeffs = A.to_DM().charpoly()
    return [Fraction(int(sp.numer(c)), int(sp.denom(c))) for c in
            (sp.Rational(x) for x in coeffs)]


def _confirm(model: EulerLagrangeModel, q: np.ndarray, gains: Any, fM: Callable,
             fG: Callable) -> RegulationWitness | None:
    kp, ki, alpha = gains.kp, gains.ki, gains.alpha
    exact = None if numeric_only(model) else _exact_terms(model, q)
    if exact is not None:
        Me, Ge, qf = exact
        how = ("Routh array of det(M s^3 + alpha s^2 + (alpha K_P + G) s + alpha K_I) in exact "
               "rationals at a q* with rational cos and sin (the model's own M and G)")
        is_exact = True
    else:
        qf = np.asarray(q, dtype=float)
        Me = sp.Matrix(fM(qf[None])[0].tolist()).applyfunc(lambda v: _rat(Fraction(float(v))))
        Ge = sp.Matrix(fG(qf[None])[0].tolist()).applyfunc(lambda v: _rat(Fraction(float(v))))
        how = ("Routh array in exact rationals of the floating-point M(q*), G(q*) (the model "
               "has no SymPy terms to evaluate exactly)")
        is_exact = False
    count = routh_rhp_count(_charpoly(Me, Ge, kp, ki, alpha))
    _, ev = _max_real(fM(qf[None])[0], fG(qf[None])[0], np.asarray(kp, float),
                      np.asarray(ki, float), float(alpha))
    if not count:
        return None
    return RegulationWitness(tuple(float(v) for v in qf), ev, count, is_exact, how)
