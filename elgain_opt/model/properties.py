"""Properties (ii)-(iv) of Section 3, checked for a model in one call.

(ii)  0 < m_* I <= M(q) <= m^* I over the joint ranges      (3.3)
(iii) |C(q, x) y|_2 <= c^* |x|_2 |y|_2,  |g(q)|_2 <= g^*       (3.4)-(3.5)
(iv)  Mdot = C + C^T                                          (used in (4.16))

Every bound says whether it is certified (vertices or interval arithmetic,
:mod:`elgain_opt.model.bounds`) or only estimated by sampling. A C that breaks (iv) is reported with
the Christoffel C offered instead. The Lyapunov identity of Section 4 is checked too
(:mod:`elgain_opt.model.lyapunov`).

Models whose SymPy terms are not built (many-joint URDF chains, whose terms come from CasADi;
see :func:`numeric_only`) are checked numerically instead: M's symmetry and Mdot = C + C^T at
random states (Mdot by automatic differentiation of M), and m_*, m^*, c^*, g^* sampled in
batches through CasADi. Those results are estimates (``certified=False``) and "numerically
verified", never "proved"; the symbolic Lyapunov proof is skipped with a statement saying so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from .backend import numeric_backend
from .bounds import (
    Bound,
    _interval_box_bound,
    _vertex_box_bound,
    eig_extremes_bnb,
    interval_sup,
    trig_affine_decomposition,
    vertex_matrices,
)
from .identities import exact_diff, lambdify_numpy, prove_zero

if TYPE_CHECKING:  # pragma: no cover
    from .euler_lagrange import EulerLagrangeModel
    from .lyapunov import LyapunovCheck

__all__ = ["Bound", "LoopConstants", "PropertyReport", "check", "coriolis_slices",
           "inertia_bounds", "inertia_vertices", "loop_constants", "tighter_constants"]

#: Expressions larger than this (operation count) skip interval arithmetic, which would be
#: slow, and report sampled estimates only.
INTERVAL_MAX_OPS = 4000


@dataclass(frozen=True)
class PropertyReport:
    """Result of :func:`check`.

    Attributes
    ----------
    symmetric : bool
        M = M^T (proved).
    skew_symmetric : bool
        Mdot = C + C^T (iv), proved symbolically.
    skew_method : str
        How (iv) was decided.
    christoffel_C : sympy.ImmutableMatrix or None
        The Christoffel C, offered when the model's C breaks (iv).
    inertia_lower, inertia_upper : Bound
        m_* and m^* of (3.3).
    coriolis : Bound
        c^* of (3.4).
    gravity : Bound
        g^* of (3.5).
    lyapunov : LyapunovCheck or None
        The identities of Section 4 (None when not requested).
    """

    name: str
    n: int
    symmetric: bool
    skew_symmetric: bool
    skew_method: str
    christoffel_C: sp.ImmutableMatrix | None
    inertia_lower: Bound
    inertia_upper: Bound
    coriolis: Bound
    gravity: Bound
    lyapunov: LyapunovCheck | None
    #: True when the checks were numerical (sampled), not symbolic (see :func:`numeric_only`).
    numeric: bool = False
    #: Why the Lyapunov identity was not checked, when it was requested but skipped.
    lyapunov_skipped: str = ""
    #: How symmetry was decided.
    symmetric_method: str = "proved (exact zero test)"

    @property
    def positive_definite(self) -> bool | None:
        """True if m_* > 0 is certified; False if sampling found M not PD; None otherwise."""
        if self.inertia_lower.value > 0 and self.inertia_lower.certified:
            return True
        if self.inertia_lower.estimate <= 0:
            return False
        return None

    @property
    def ok(self) -> bool:
        """Every property holds (bounds certified, identities proved)."""
        bounds_ok = all(b.certified for b in (self.inertia_lower, self.inertia_upper,
                                              self.coriolis, self.gravity))
        lyap_ok = self.lyapunov is None or self.lyapunov.holds
        return (self.symmetric and self.skew_symmetric and bool(self.positive_definite)
                and bounds_ok and lyap_ok)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the keys of ``elgain check-model --json`` (docs/architecture.md)."""
        d: dict[str, Any] = {
            "model": self.name,
            "n": self.n,
            "symmetric": self.symmetric,
            "skew_symmetric": self.skew_symmetric,
            "skew_method": self.skew_method,
            "positive_definite": self.positive_definite,
            "inertia_bounds": [self.inertia_lower.value, self.inertia_upper.value],
            "coriolis_bound": self.coriolis.value,
            "gravity_bound": self.gravity.value,
            "lyapunov_identity": None if self.lyapunov is None else self.lyapunov.holds,
            "verification": "numeric (sampled states; estimates, not proofs)" if self.numeric
                            else "symbolic",
            "symmetric_method": self.symmetric_method,
            "bounds": {
                "inertia_lower": self.inertia_lower.to_dict(),
                "inertia_upper": self.inertia_upper.to_dict(),
                "coriolis": self.coriolis.to_dict(),
                "gravity": self.gravity.to_dict(),
            },
        }
        if self.christoffel_C is not None:
            d["christoffel_C"] = [[str(e) for e in row] for row in self.christoffel_C.tolist()]
        if self.lyapunov is not None:
            d["lyapunov"] = self.lyapunov.to_dict()
        if self.lyapunov_skipped:
            d["lyapunov_skipped"] = self.lyapunov_skipped
        return d

    def summary(self) -> str:
        """Plain-text report for people."""
        def tick(ok: bool | None) -> str:
            return {True: "yes", False: "NO", None: "unknown"}[ok]

        def bound(label: str, b: Bound, sym: str) -> str:
            how = "certified" if b.certified else "ESTIMATED only"
            return (f"  {label:<26}{sym} {b.value:.6g}   ({how}: {b.method}; "
                    f"sampled extreme {b.estimate:.6g})")

        lines = [
            f"Model {self.name}: n = {self.n}"
            + ("  (numeric checks at sampled states: estimates, not proofs)"
               if self.numeric else ""),
            f"  M symmetric               {tick(self.symmetric)}"
            + (f"  ({self.symmetric_method})" if self.numeric else ""),
            f"  Mdot = C + C^T  (iv)      {tick(self.skew_symmetric)}  ({self.skew_method})",
            f"  M positive definite       {tick(self.positive_definite)}",
            bound("m_*  (3.3)", self.inertia_lower, ">="),
            bound("m^*  (3.3)", self.inertia_upper, "<="),
            bound("c^*  (3.4)", self.coriolis, "<="),
            bound("g^*  (3.5)", self.gravity, "<="),
        ]
        if self.christoffel_C is not None:
            lines.append("  The given C breaks (iv). The Christoffel C of this M is:")
            for row in self.christoffel_C.tolist():
                lines.append("    [" + ", ".join(str(e) for e in row) + "]")
        if self.lyapunov is not None:
            lines.append(self.lyapunov.summary(indent="  "))
        if self.lyapunov_skipped:
            lines.append(f"  Lyapunov identity (4.17)  skipped: {self.lyapunov_skipped}")
        return "\n".join(lines)


def inertia_vertices(model: EulerLagrangeModel, *, exact: bool = False):
    """Matrices whose convex hull contains M(q) for all q in the ranges, or None.

    For the paper's model M is affine in cos q2, so the two matrices M(cos q2 = -1) and
    M(cos q2 = 1) suffice. With ``exact=True`` the matrices are SymPy Rationals (for exact
    re-checks of LMIs that are affine in M).
    None too for :func:`numeric_only` models (their SymPy M is not built).
    """
    if numeric_only(model):
        return None
    if model.M.free_symbols - set(model.q):
        return None

    def compute():
        res = vertex_matrices(trig_reduced(model.M, model.q), model.q, model.ranges_float,
                              exact=exact)
        return None if res is None else res[1]

    verts = _per_model(model, ("inertia_vertices", exact), compute)
    # copies (of the float stack, of the list of immutable exact matrices): what the memo
    # holds must not change when a caller edits what it got
    if verts is None:
        return None
    return verts.copy() if isinstance(verts, np.ndarray) else list(verts)


def _sampled_eigs(model: EulerLagrangeModel, samples: int, seed: int) -> tuple[float, float]:
    pts = model.sample_states(samples, seed=seed, include_corners=True)
    eig = np.linalg.eigvalsh(model._lambdified("M")(pts))
    return float(eig[:, 0].min()), float(eig[:, -1].max())


def inertia_bounds(model: EulerLagrangeModel, *, samples: int = 2000, seed: int = 0,
                   max_boxes: int = 600) -> tuple[Bound, Bound]:
    """Certified (where possible) m_* and m^* of (3.3) over the joint ranges.

    When M is affine in trigonometric atoms, each box is bounded by the vertices of its atoms'
    box (exact at once for the paper's arm, whose M is affine in cos q2 alone); otherwise by a
    centred interval form. Boxes are split until the bounds meet the sampled extremes.

    Computed once per model object and arguments (the design and its certificate both ask for
    them; a model is immutable, so the second answer is the first).
    """
    # numeric_only in the key: a lazy chain whose SymPy terms get built meanwhile is bounded
    # by the certified path from then on, as without the memo
    return _per_model(model, ("inertia_bounds", samples, seed, max_boxes, numeric_only(model)),
                      lambda: _inertia_bounds(model, samples, seed, max_boxes))


def _per_model(model: EulerLagrangeModel, key: tuple, compute: Any) -> Any:
    """``compute()``, memoised on the model object under ``key``.

    A model is immutable (its terms, ranges and parameters are fixed when it is built, and
    ``replace``/``with_parameters`` make new objects with empty memos), so a value derived
    from it alone is the same on every call; the memo lives in the instance's ``__dict__``
    like its lambdified terms and is dropped when the model is pickled.
    """
    memo = model.__dict__.setdefault("_derived_memo", {})
    if key not in memo:
        memo[key] = compute()
    return memo[key]


def _inertia_bounds(model: EulerLagrangeModel, samples: int, seed: int, max_boxes: int
                    ) -> tuple[Bound, Bound]:
    if numeric_only(model):
        lo, hi, _ = _numeric_inertia_bounds(model, samples, seed)
        return _structural(model, lo, hi)
    est_lo, est_hi = _sampled_eigs(model, samples, seed)
    Mx = trig_reduced(model.M, model.q)
    vertex = _vertex_box_bound(Mx, model.q)
    if vertex is not None:
        evaluate, atoms = vertex
        if not atoms:
            lo, hi = evaluate(model.ranges_float)
            method = "M is constant"
            return Bound(lo, True, method, est_lo), Bound(hi, True, method, est_hi)
        what = f"vertices of the box of ({', '.join(map(str, atoms))}), M being affine in them"
    elif sp.count_ops(Mx) <= INTERVAL_MAX_OPS:
        evaluate = _interval_box_bound(Mx, model.q)
        what = "centred interval arithmetic"
    else:
        method = f"sampling {samples} points and the range corners (not a proof)"
        return _structural(model, Bound(est_lo, False, method, est_lo),
                           Bound(est_hi, False, method, est_hi))
    floor = _floor_bound(model)
    floor_tight = floor is not None and floor >= est_lo - 1e-3 * abs(est_lo)
    lo, hi, boxes = eig_extremes_bnb(Mx, model.q, model.ranges_float,
                                     (-np.inf if floor_tight else est_lo, est_hi),
                                     evaluate, max_boxes=max_boxes)
    method = f"{what}, branch and bound over {boxes} box{'es' if boxes != 1 else ''}"
    lower, upper = _structural(model, Bound(lo, True, method, est_lo),
                               Bound(hi, True, method, est_hi))
    if lower.value <= 0 < est_lo:
        lower = Bound(lower.value, lower.certified, lower.method + VACUOUS_M_LO, lower.estimate)
    return lower, upper


#: What a vacuous m_* says (a bound <= 0 proves nothing about (3.3)).
VACUOUS_M_LO = ("; m_* could not be proved positive over the ranges: give rotor "
                "inertias/armature or narrower ranges")


def trig_reduced(M: sp.Matrix, q: Sequence[sp.Symbol]) -> sp.ImmutableMatrix:
    """M with products of sines and cosines turned into sums (SymPy's TR8), when that makes it
    affine in trigonometric atoms; M itself otherwise.

    A model file written in Cartesian form (|v|^2 of each link from x, y) gives entries such as
    cos(q1) cos(q1 + q2) + sin(q1) sin(q1 + q2), which are cos(q2): the identity is exact, and
    the reduced form lets the vertex bounds apply (instead of a centred interval form whose
    bound on m_* can be far below zero).
    """
    from sympy.simplify.fu import TR8

    if trig_affine_decomposition(M, q) is not None:
        return sp.ImmutableMatrix(M)
    R = sp.ImmutableMatrix(sp.Matrix(M).applyfunc(lambda e: sp.expand(TR8(sp.expand(e)))))
    return R if trig_affine_decomposition(R, q) is not None else sp.ImmutableMatrix(M)


def _structural(model: EulerLagrangeModel, lower: Bound, upper: Bound) -> tuple[Bound, Bound]:
    """Improve (or certify) m_*, m^* by the model's structural floor and ceiling, if any."""
    floor = _floor_bound(model)
    if floor is not None and floor > 0 and (not lower.certified or floor > lower.value):
        lower = Bound(floor, True, "structural floor: M(q) >= a constant matrix (rotor and "
                      "rotational link inertias; the rest of M is positive semidefinite)",
                      lower.estimate)
    ceiling = model.inertia_ceiling
    if ceiling is not None and (not upper.certified or ceiling < upper.value):
        upper = Bound(float(ceiling), True, "structural ceiling: lambda_max(M) <= tr(M) bounded "
                      "by link masses, inertias and joint offsets (sound, conservative)",
                      upper.estimate)
    return lower, upper


def _floor_bound(model: EulerLagrangeModel) -> float | None:
    """lambda_min of the model's certified constant floor of M, widened for rounding."""
    if model.inertia_floor is None:
        return None
    eig = np.linalg.eigvalsh(np.array(model.inertia_floor.tolist(), dtype=float))
    return float(eig[0] - 1e-12 * max(1.0, float(np.abs(eig).max())))


def _distinct(exprs: list[sp.Expr], weights: list[int] | None = None
              ) -> tuple[list[sp.Expr], np.ndarray]:
    """The nonzero expressions, one per class of structurally equal ones up to sign, and each
    class's total weight (default 1 per expression): sum_i w_i |e_i|^2 is sum over the classes
    of weight |e|^2, since |-e| = |e|."""
    weights = [1] * len(exprs) if weights is None else weights
    count: dict[sp.Expr, int] = {}
    for e, w in zip(exprs, weights, strict=True):
        if e != 0:
            count[e] = count.get(e, 0) + w
    out: dict[sp.Expr, int] = {}
    for e, w in count.items():
        ne = -e
        if ne in out:
            out[ne] += w
        else:
            out[e] = w
    return list(out), np.array(list(out.values()), dtype=float)


def coriolis_slices(model: EulerLagrangeModel) -> list[sp.ImmutableMatrix]:
    """C_k = dC/dqd_k, k = 1..n (C is linear in qd: C(q, x) = sum_k x_k C_k(q)).

    Memoised per model content (its fingerprint; the last 16 models) for the life of the
    process: a 7-link planar arm's take ~0.65 s of SymPy, and the loop constants, the
    Coriolis bound and the closed-loop certificate's forms all start from them (e.g.
    d(C(q, v) v)/dv = C(q, v) + [C_1 v, ..., C_n v] needs no further differentiation).
    The model stage keeps its own small cache (it may not import the numeric stage's)."""
    return list(_slices_read(model)[0])


def _slices_read(model: EulerLagrangeModel) -> tuple[list[sp.ImmutableMatrix], bool]:
    """(C_k, read_off): read_off is True when the slices were read off C = sum_k qd_k C_k
    with C_k free of qd (C's linearity in qd then holds by construction), False when they
    came from dC/dqd_k."""
    key = model.fingerprint
    if key not in _SLICES:
        if len(_SLICES) >= 16:
            _SLICES.pop(next(iter(_SLICES)))
        slices = _linear_slices(sp.ImmutableMatrix(model.C), list(model.qd))
        _SLICES[key] = (slices, True) if slices is not None else \
            ([sp.ImmutableMatrix(model.C.diff(v)) for v in model.qd], False)
    return _SLICES[key]


#: fingerprint -> (C_k, read off C's terms): :func:`_slices_read`
_SLICES: dict[str, tuple[list[sp.ImmutableMatrix], bool]] = {}


def _linear_slices(C: sp.ImmutableMatrix, qd: list[sp.Symbol]
                   ) -> list[sp.ImmutableMatrix] | None:
    """dC/dqd_k read off C's terms when every entry is a sum of terms coefficient * qd_k
    with a coefficient free of qd (the form the Christoffel construction gives): then
    dC/dqd_k is the sum of the coefficients of qd_k, exactly. None when some term is not of
    that form (the caller differentiates). ~10x faster than SymPy's diff on a 7-link arm's C
    (0.65 s), which walks and rebuilds every term for each k."""
    index = {v: k for k, v in enumerate(qd)}
    parts: list[dict[tuple[int, int], list[sp.Expr]]] = [{} for _ in qd]
    rows, cols = C.shape
    for i in range(rows):
        for j in range(cols):
            e = C[i, j]
            if e == 0:
                continue
            for term in (e.args if e.is_Add else (e,)):
                factors = term.args if term.is_Mul else (term,)
                hits = [f for f in factors if f in index]
                if len(hits) != 1:
                    return None
                rest = [f for f in factors if f is not hits[0]]
                if len(rest) != len(factors) - 1 or any(f.has(*qd) for f in rest):
                    return None
                parts[index[hits[0]]].setdefault((i, j), []).append(sp.Mul(*rest))
    return [sp.ImmutableMatrix(rows, cols, lambda i, j, p=p: sp.Add(*p.get((i, j), [])))
            for p in parts]


_coriolis_slices = coriolis_slices


def coriolis_bound(model: EulerLagrangeModel, *, samples: int = 400, seed: int = 0,
                   directions: int = 64) -> Bound:
    """c^* of (3.4): sup over q, unit x, unit y of |C(q, x) y|_2.

    Writing C(q, x) = sum_k x_k C_k(q) (C is linear in qd), Cauchy-Schwarz gives
    |C(q, x) y| <= |x| |y| (sum_k ||C_k(q)||_F^2)^(1/2); the certified value bounds that sum's
    root by interval arithmetic. The estimate samples q and directions x (each giving
    ||C(q, x)||_2 for the best y).
    """
    if numeric_only(model):
        return _numeric_coriolis_bound(model, samples, seed, directions)
    slices = _coriolis_slices(model)
    entries = [e for Ck in slices for e in Ck]
    rng = np.random.default_rng(seed)
    pts = model.sample_states(samples, seed=seed, include_corners=True)
    f = lambdify_numpy(model.q, [sp.Matrix(Ck) for Ck in slices])
    xs = rng.standard_normal((directions, model.n))
    xs = np.vstack([np.eye(model.n), xs / np.linalg.norm(xs, axis=1, keepdims=True)])
    est = frob = 0.0
    for p in pts:
        Ck = np.array([np.asarray(m, dtype=float) for m in f(*p)])  # (n, n, n)
        mats = np.einsum("dk,kij->dij", xs, Ck)
        est = max(est, float(np.linalg.norm(mats, 2, axis=(1, 2)).max()))
        frob = max(frob, float(np.sqrt(np.sum(Ck**2))))
    if all(e == 0 for e in entries):
        return Bound(0.0, True, "C is identically zero", 0.0)
    if sum(sp.count_ops(e) for e in entries) <= INTERVAL_MAX_OPS:
        ub, boxes = interval_sup(entries, model.q, model.ranges_float,
                                 lambda m: float(np.sqrt(np.sum(m**2))), frob)
        return Bound(ub, True, "interval bound on (sum_k ||dC/dqd_k||_F^2)^(1/2) over "
                     f"{boxes} box{'es' if boxes != 1 else ''}", est)
    return Bound(est, False, f"sampling {samples} points x {len(xs)} directions (not a proof)",
                 est)


def gravity_bound(model: EulerLagrangeModel, *, samples: int = 2000, seed: int = 0) -> Bound:
    """g^* of (3.5): sup over the ranges of |g(q)|_2."""
    if numeric_only(model):
        pts = model.sample_states(samples, seed=seed, include_corners=True)
        est = float(np.linalg.norm(model.numeric().g(pts), axis=1).max())
        return Bound(est, False, f"sampling {len(pts)} states (estimate, not a proof)", est)
    pts = model.sample_states(samples, seed=seed, include_corners=True)
    vals = model._lambdified("g")(pts).reshape(len(pts), -1)
    est = float(np.linalg.norm(vals, axis=1).max())
    entries = list(model.g)
    if all(e == 0 for e in entries):
        return Bound(0.0, True, "g is identically zero", 0.0)
    if sum(sp.count_ops(e) for e in entries) <= INTERVAL_MAX_OPS:
        ub, boxes = interval_sup(entries, model.q, model.ranges_float,
                                 lambda m: float(np.sqrt(np.sum(m**2))), est)
        return Bound(ub, True, f"interval arithmetic over {boxes} box{'es' if boxes != 1 else ''}",
                     est)
    return Bound(est, False, f"sampling {samples} points (not a proof)", est)


def skew_property(model: EulerLagrangeModel) -> tuple[bool, str]:
    """Decide Mdot = C + C^T (property (iv)) symbolically.

    First per velocity: when C = sum_k qd_k C_k(q) with C_k free of qd (read off C's terms,
    :func:`coriolis_slices`), Mdot - C - C^T = sum_k qd_k (dM/dq_k - C_k - C_k^T), a
    polynomial in the independent qd_k with coefficients free of qd, so it vanishes
    identically exactly when each coefficient R_k = dM/dq_k - C_k - C_k^T does. Each R_k
    entry is proved zero by :func:`prove_zero` (for a Christoffel C the sums cancel term by
    term, so R_k is 0 as built). This needs neither Mdot nor its expansion (~0.3 s of a 7-link
    planar arm). Any R_k entry not proved zero sends the decision to the direct test below on
    Mdot - C - C^T, whose verdict and residual are then reported as before.
    """
    proved = _skew_by_velocity(model)
    if proved is not None:
        return True, proved
    residual = model.Mdot - model.C - model.C.T
    methods = set()
    for e in residual:
        verdict = prove_zero(e)
        methods.add(verdict.method)
        if not verdict:
            where = f"Mdot - C - C^T has entry {verdict.residual}"
            return False, f"{verdict.method}: {where}"
    return True, "proved by " + ", ".join(sorted(methods))


def _skew_by_velocity(model: EulerLagrangeModel) -> str | None:
    """The method of the proof of (iv) by coefficients of qd (see :func:`skew_property`), or
    None when C is not read off as sum_k qd_k C_k or some coefficient is not proved zero."""
    slices, read_off = _slices_read(model)
    if not read_off:
        return None  # the slices came from diff: C's linearity in qd is not established here
    methods = set()
    for dMk, Ck in zip(model.mass_partials, slices, strict=True):
        for e in dMk - Ck - Ck.T:
            verdict = prove_zero(e)
            if not verdict:
                return None
            methods.add(verdict.method)
    return "proved by " + ", ".join(sorted(methods))


def check(model: EulerLagrangeModel, *, lyapunov: bool = True, samples: int = 2000,
          seed: int = 0, symbolic: bool | None = None) -> PropertyReport:
    """Check properties (ii)-(iv) of Section 3 and, optionally, the Lyapunov identity.

    Parameters
    ----------
    model : EulerLagrangeModel
    lyapunov : bool
        Also verify (4.9) = (4.10), Vdot = (4.17) and the form of T (Theorem 2).
    samples : int
        Sample count for the estimates shown beside certified bounds.
    seed : int
        Seed of the sampling.
    symbolic : bool, optional
        Force the symbolic (True) or the numeric (False) checks; default: numeric exactly for
        :func:`numeric_only` models (see :func:`elgain_opt.numeric.sampled.sampled_properties`).
    """
    if not (numeric_only(model) if symbolic is None else not symbolic):
        return _check_symbolic(model, lyapunov=lyapunov, samples=samples, seed=seed)
    report = numeric_backend().sampled_properties(model, samples=samples, seed=seed)
    if lyapunov:
        report = replace(report, lyapunov_skipped=(
            f"the symbolic proof needs this {model.n}-joint model's SymPy terms, which are not "
            "built (model.M would build them, slowly); (4.17) follows from Mdot = C + C^T, "
            "which was checked numerically above"))
    return report


def numeric_only(model: EulerLagrangeModel) -> bool:
    """True for models with CasADi terms whose SymPy terms are not built (lazy chains).

    Reading ``model.M`` of such a model builds large SymPy expressions (about a minute for a
    7-joint arm), so the property checks use the CasADi terms instead.
    """
    return model.chain is not None and not model.has_symbolic_terms


def _numeric_inertia_bounds(model: EulerLagrangeModel, samples: int, seed: int
                            ) -> tuple[Bound, Bound, np.ndarray]:
    """Sampled m_*, m^* through CasADi (one batched call), and the sampled matrices."""
    pts = model.sample_states(samples, seed=seed, include_corners=True)
    Ms = model.numeric().M(pts)
    eig = np.linalg.eigvalsh((Ms + Ms.transpose(0, 2, 1)) / 2)
    est_lo, est_hi = float(eig[:, 0].min()), float(eig[:, -1].max())
    where = f"sampling {len(pts)} states incl. the range corners (estimate, not a proof)"
    return Bound(est_lo, False, where, est_lo), Bound(est_hi, False, where, est_hi), Ms


def _numeric_coriolis_bound(model: EulerLagrangeModel, samples: int, seed: int,
                            directions: int) -> Bound:
    """Sampled c^*: ||C(q, x)||_2 over unit x, with C(q, x) = sum_k x_k C(q, e_k)."""
    n = model.n
    nm = model.numeric()
    rng = np.random.default_rng(seed)
    qc = model.sample_states(samples, seed=seed, include_corners=True)
    Ck = np.stack([nm.C(qc, np.broadcast_to(e, (len(qc), n))) for e in np.eye(n)], axis=1)
    xs = rng.standard_normal((directions, n))
    xs = np.vstack([np.eye(n), xs / np.linalg.norm(xs, axis=1, keepdims=True)])
    mats = np.einsum("dk,qkij->qdij", xs, Ck)
    est = float(np.linalg.norm(mats, 2, axis=(2, 3)).max())
    return Bound(est, False, f"sampling {len(qc)} states x {len(xs)} directions "
                 "(estimate, not a proof)", est)


def _check_symbolic(model: EulerLagrangeModel, *, lyapunov: bool, samples: int,
                    seed: int) -> PropertyReport:
    symmetric = all(prove_zero(model.M[i, j] - model.M[j, i])
                    for i in range(model.n) for j in range(i + 1, model.n))
    skew, method = skew_property(model)
    lo, hi = inertia_bounds(model, samples=samples, seed=seed)
    from .lyapunov import verify_lyapunov_identity  # only a full check needs (4.17)

    lyap = verify_lyapunov_identity(model) if lyapunov else None
    return PropertyReport(
        name=model.name, n=model.n, symmetric=symmetric, skew_symmetric=skew,
        skew_method=method, christoffel_C=None if skew else model.christoffel_C,
        inertia_lower=lo, inertia_upper=hi,
        coriolis=coriolis_bound(model, seed=seed), gravity=gravity_bound(model, samples=samples,
                                                                          seed=seed),
        lyapunov=lyap,
    )


# ---- constants of the closed-loop certificate --------------------------------------------------

@dataclass(frozen=True)
class LoopConstants:
    """Sound constants of the model over a box of joint positions (closed-loop certificate).

    Attributes
    ----------
    c_star : float
        |C(q, x) y| <= c_star |x| |y| (3.4), as (sum_k ||dC/dqd_k||_F^2)^(1/2).
    L_M : float
        ||M(q) - M(q')||_2 <= L_M |q - q'| and ||Mdot|| <= L_M |qd|, as
        (sum_k ||dM/dq_k||_F^2)^(1/2).
    L_C : float
        |C(q, x) x - C(q', x) x| <= L_C |q - q'| |x|^2, as the Frobenius norm of the
        q-derivatives of the Christoffel coefficients.
    L_g : float
        ||G(q)||_2 <= L_g with G = dg/dq (so g is L_g-Lipschitz), as a Frobenius bound.
    g_joint : tuple of float
        sup |g_i(q)| per joint.
    everywhere : bool
        True when the constants hold for every q (structural bounds), not only in the box.
    certified : bool
        True when every constant is proved (interval arithmetic or structure).
    method : str
        How they were obtained.
    M_diag : tuple of (lo, hi) or None
        Per joint, an interval containing M_ii(q) over the box.
    M_off : n x n tuple or None
        sup |M_ij(q)| over the box for i != j (zero diagonal).
    M_floor : tuple of float or None
        M(q) >= diag(M_floor) for every q (the armature: M minus it is the rigid-body part,
        positive semidefinite).
    G_diag, G_off : like M_diag, M_off, for G = dg/dq, or None
    box : tuple of (lo, hi) or None
        The box of q the constants hold on (None: the joint ranges, or everywhere).
    g_range : tuple of (lo, hi) or None
        Per joint, an interval containing the signed g_i(q) over the box (None: not
        computed). Tighter than [-g_joint_i, g_joint_i] where g keeps one sign, e.g. for the
        range of the inverse dynamics M(q_d) qdd_d + C qd_d + g(q_d) along a reference.
        Not part of :meth:`to_dict` (the certificate records the constants it uses).
    entry_bounds : (dM_abs, Gamma_abs, dGamma_abs) arrays or None
        Entrywise sup magnitudes over the box of dM_ij/dq_k ([k, i, j]), of the Christoffel
        symbols Gamma_ikj = dC_kj/dqd_i ([i, k, j]) and of their q-derivatives ([l, i, k, j])
        (chains: :class:`elgain_opt.model.chain_bounds.ChainBoxBounds`), for per-joint bounds
        of the inverse dynamics along a reference. Not compared, hashed or in :meth:`to_dict`.

    The per-joint fields (None when not computed) let the decoupled LMI of the closed-loop
    certificate treat each joint with its own inertia and gravity stiffness instead of one
    scalar spread for all joints.
    """

    c_star: float
    L_M: float
    L_C: float
    L_g: float
    g_joint: tuple[float, ...]
    everywhere: bool
    certified: bool
    method: str
    M_diag: tuple[tuple[float, float], ...] | None = None
    M_off: tuple[tuple[float, ...], ...] | None = None
    M_floor: tuple[float, ...] | None = None
    G_diag: tuple[tuple[float, float], ...] | None = None
    G_off: tuple[tuple[float, ...], ...] | None = None
    box: tuple[tuple[float, float], ...] | None = None
    g_range: tuple[tuple[float, float], ...] | None = None
    entry_bounds: tuple[Any, ...] | None = field(default=None, compare=False, hash=False)

    @property
    def per_joint(self) -> bool:
        """True when the per-joint inertia and gravity data are present."""
        return None not in (self.M_diag, self.M_off, self.M_floor, self.G_diag, self.G_off)

    def to_dict(self) -> dict[str, Any]:
        d = {"c_star": self.c_star, "L_M": self.L_M, "L_C": self.L_C, "L_g": self.L_g,
             "g_joint": list(self.g_joint), "everywhere": self.everywhere,
             "certified": self.certified, "method": self.method}
        if self.per_joint:
            d.update({"M_diag": [list(v) for v in self.M_diag],
                      "M_off": [list(r) for r in self.M_off], "M_floor": list(self.M_floor),
                      "G_diag": [list(v) for v in self.G_diag],
                      "G_off": [list(r) for r in self.G_off]})
        if self.box is not None:
            d["box"] = [list(b) for b in self.box]
        return d


class LoopConstantsEvaluator:
    """Compiles the interval forms of a SymPy model's derivatives once; evaluates on boxes.

    Each quantity is bounded on a box by splitting it into at most ``splits`` sub-boxes along
    the coordinates the expressions depend on and taking the largest interval bound (sound:
    interval arithmetic with outward rounding on each sub-box).
    """

    def __init__(self, model: EulerLagrangeModel, splits: int | None = None):
        from .bounds import interval_function

        self.model = model
        self.splits = splits if splits is not None else (16 if model.n <= 3 else 1)
        q = list(model.q)
        slices = _coriolis_slices(model)
        # the model's memo (the same matrices as Matrix.diff; Mdot and (iv) use them too)
        dM = model.mass_partials
        Gx = model.gravity_jacobian
        # Each constant is the Frobenius norm of a list of entries; entries that are the same
        # expression up to sign have the same magnitude, so each distinct one is compiled and
        # bounded once and counted with its multiplicity (a 7-link planar arm: 294 nonzero
        # Christoffel entries are 21 distinct ones, their 1134 q-derivatives 56): the
        # compile and the interval evaluations shrink by that factor, the bounds do not move.
        cs, cs_n = _distinct([e for Ck in slices for e in Ck])
        groups = {
            "c_star": (cs, cs_n),
            "L_M": _distinct([e for D in dM for e in D]),
            # d(-e)/dq = -de/dq: the derivatives of the distinct entries, with their counts
            "L_C": _distinct([exact_diff(e, k) for e in cs for k in q],
                             [m for m in cs_n for _ in q]),
            "L_g": _distinct(list(Gx)),
        }
        self._fn = {}
        for name, (exprs, counts) in groups.items():
            used = [i for i, s in enumerate(q) if any(s in e.free_symbols for e in exprs)]
            self._fn[name] = (interval_function(exprs, q) if exprs else None, used, counts)
        g = [e for e in model.g]
        used_g = [i for i, s in enumerate(q) if any(s in e.free_symbols for e in g)]
        self._g = (interval_function(g, q), used_g)

    def _boxes(self, box: np.ndarray, used: list[int]) -> list[np.ndarray]:
        boxes = [np.array(box, dtype=float)]
        while used and len(boxes) * 2 <= self.splits:
            nxt = []
            for b in boxes:
                k = used[int(np.argmax([b[i, 1] - b[i, 0] for i in used]))]
                mid = b[k].mean()
                lo, hi = b.copy(), b.copy()
                lo[k, 1] = mid
                hi[k, 0] = mid
                nxt += [lo, hi]
            boxes = nxt
        return boxes

    def _sup(self, f: Any, used: list[int], box: np.ndarray) -> np.ndarray:
        from mpmath import iv

        best = None
        for b in self._boxes(box, used):
            vals = f(*[iv.mpf([float(lo), float(hi)]) for lo, hi in b])
            mags = np.array([float(abs(v).b) if hasattr(v, "b") else abs(float(v))
                             for v in vals])
            best = mags if best is None else np.maximum(best, mags)
        return best

    def __call__(self, box: Any = None) -> LoopConstants:
        box = self.model.ranges_float if box is None else np.asarray(box, dtype=float)
        out = {}
        for name, (f, used, counts) in self._fn.items():
            if f is None:
                out[name] = 0.0
                continue
            mags = self._sup(f, used, box)
            out[name] = float(np.sqrt(np.sum(counts * mags ** 2))) * (1 + 1e-12)
        fg, used_g = self._g
        gj = tuple(float(v) * (1 + 1e-12) for v in self._sup(fg, used_g, box))
        return LoopConstants(out["c_star"], out["L_M"], out["L_C"], out["L_g"], gj,
                             everywhere=False, certified=True,
                             method="interval arithmetic on the SymPy derivatives over "
                                    f"{self.splits} sub-boxes of the box")


def loop_constants(model: EulerLagrangeModel, box: Any = None) -> LoopConstants:
    """Sound :class:`LoopConstants` over ``box`` (default the ranges).

    SymPy models: interval arithmetic (:class:`LoopConstantsEvaluator`). Chains without SymPy
    terms: the structural bounds of :meth:`elgain_opt.model.chain.SerialChain.loop_constants`
    (valid for every q) without ``box``; with it, the smaller of those and the interval
    bounds over the box of :func:`elgain_opt.model.chain_bounds.box_loop_constants` (with
    per-joint data). Otherwise a ``ValueError``.
    """
    if numeric_only(model):
        chain = getattr(model, "chain", None)
        if chain is None:
            raise ValueError(f"model {model.name} has neither SymPy terms nor a chain to bound")
        structural = chain.loop_constants()
        if box is None:
            return structural
        from .chain_bounds import box_loop_constants

        return tighter_constants(structural, box_loop_constants(chain, np.asarray(box, float)))
    return LoopConstantsEvaluator(model)(box)


def tighter_constants(a: LoopConstants, b: LoopConstants) -> LoopConstants:
    """The smaller of two sound sets of constants, constant by constant (each is an upper
    bound of the same quantity, so the smaller is one too); the per-joint data and the box
    of ``b`` (the set that holds on the smaller domain: ``b`` must hold where it is used)."""
    pick = [min(x, y) for x, y in ((a.c_star, b.c_star), (a.L_M, b.L_M), (a.L_C, b.L_C),
                                   (a.L_g, b.L_g))]
    gj = tuple(min(x, y) for x, y in zip(a.g_joint, b.g_joint, strict=True))
    names = [nm for nm, x, y in (("c_star", a.c_star, b.c_star), ("L_M", a.L_M, b.L_M),
                                 ("L_C", a.L_C, b.L_C), ("L_g", a.L_g, b.L_g)) if x < y]
    method = b.method if not names else \
        f"{b.method}; {', '.join(names)} from: {a.method}"
    return replace(b, c_star=pick[0], L_M=pick[1], L_C=pick[2], L_g=pick[3], g_joint=gj,
                   everywhere=False, certified=a.certified and b.certified, method=method)
