"""Sound bounds of model terms over the joint ranges, and sampled estimates beside them.

Three ways to bound a quantity such as lambda_min(M(q)) over a box of joint positions, tried in
this order by :mod:`elgain_opt.model.properties`:

``vertices``
    M is affine in a few trigonometric atoms phi_k(q) (cos q2 for the paper's arm; cos of joint
    sums for planar arms). Over the box of the atoms' ranges, lambda_min is concave and
    lambda_max convex in M, so their extremes over the box are attained at its vertices. The box
    contains {phi(q)}, so the vertex values bound the true extremes; they are the true extremes
    when the atoms move independently over their full ranges (one atom: the paper's model).
``interval``
    Interval arithmetic (:mod:`mpmath.iv`) with branch and bound: on a sub-box B with centre c,
    every M(q) with q in B is M(c) + E with |E| <= R entrywise, so
    lambda_min(M(q)) >= lambda_min(M(c)) - ||R||_2 (Weyl; R >= 0 so ||E||_2 <= ||R||_2).
    Boxes are split until the bound meets the sampled estimate or the budget ends.
``sampling``
    Only an estimate; reported as not certified.

Floating-point eigenvalues of the small matrices above are widened by a relative 1e-12 so that
rounding cannot turn a bound into a non-bound.
"""

from __future__ import annotations

import functools
import heapq
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp
from mpmath import iv

from .identities import lambdify_numpy

__all__ = [
    "Bound",
    "affine_monomials",
    "affine_vertices",
    "eig_extremes_vertices",
    "interval_function",
    "interval_sup",
    "trig_affine_decomposition",
    "vertex_matrices",
]

_ROUND = 1e-12  # relative widening of float eigenvalues


@dataclass(frozen=True)
class Bound:
    """A bound on a model quantity over the joint ranges.

    Attributes
    ----------
    value : float
        The bound (a lower bound for m_*, an upper bound for m^*, c^*, g^*).
    certified : bool
        True when ``value`` is proved (vertices or interval arithmetic); False when it is only
        a sampled estimate.
    method : str
        How it was obtained, in words.
    estimate : float
        The extreme seen by sampling (always inside the certified bound).
    """

    value: float
    certified: bool
    method: str
    estimate: float

    def to_dict(self) -> dict:
        return {"value": self.value, "certified": self.certified, "method": self.method,
                "estimate": self.estimate}


_IV_MODULES = {"sin": iv.sin, "cos": iv.cos, "tan": iv.tan, "exp": iv.exp, "log": iv.log,
               "sqrt": iv.sqrt, "mpf": iv.mpf, "pi": iv.pi, "Abs": abs}


def interval_function(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol], *,
                      cse: bool = True) -> Callable[..., list]:
    """Compile expressions for evaluation on mpmath intervals (outward-rounded).

    Printed with ``order='none'``: the terms of each sum and the factors of each product in
    SymPy's stored order instead of sorted (sorting was most of the compile time of a 7-link
    planar arm's derivatives, ~2 of 5 s). The printed expression tree is the same up to the
    order of the operands of each n-ary + and *, and interval + and * are commutative and
    associative, so the enclosure is the same up to the outward rounding of the partial
    results (each evaluation is sound whatever the order). ``cse``: shared subexpressions
    evaluated once (see below); False only to compare against.
    """
    from sympy.printing.pycode import MpmathPrinter

    # the settings lambdify gives its own MpmathPrinter for these modules, plus the order
    printer = MpmathPrinter({"fully_qualified_modules": False, "inline": True,
                             "allow_unknown_functions": True,
                             "user_functions": {k: k for k in _IV_MODULES}, "order": "none"})
    # docstring_limit=0: lambdify would otherwise print every expression again (str, its
    # terms sorted) only for the function's docstring, ~0.1 s of the 7-link arm's compiles.
    # cse (the default; False only to compare): a subexpression shared by several terms
    # (sin(0.5 t) and its powers in the reference's inverse dynamics) is evaluated once per
    # call and its interval reused; each use then encloses it exactly as its own evaluation
    # would, so the result is still an interval evaluation of the same expressions (sound),
    # and Python's per-operation cost on mpmath intervals is paid once: the paper
    # reference's bounds 2.0 s -> 0.8 s
    return sp.lambdify(list(args), list(exprs), modules=[_IV_MODULES, "mpmath"],
                       printer=printer, docstring_limit=0, cse=cse)


def trig_affine_decomposition(M: sp.Matrix, q: Sequence[sp.Symbol]
                              ) -> tuple[list[sp.Expr], sp.ImmutableMatrix,
                                         list[sp.ImmutableMatrix]] | None:
    """Write M(q) = M0 + sum_k phi_k(q) A_k with trig atoms phi_k, if M has that form.

    Returns (atoms, M0, [A_k]) with exact SymPy coefficient matrices, or None when some entry
    is not affine in sin/cos atoms of linear combinations of q (e.g. a prismatic q2**2 term).

    Memoised by the exact (structurally equal) M and q: a design asks for it of the same M
    from its inertia bounds, the trigonometric reduction and the vertices (each time ~3 ms
    of SymPy for the paper's arm).
    """
    dec = _trig_affine_decomposition(sp.ImmutableMatrix(M), tuple(q))
    return None if dec is None else (list(dec[0]), dec[1], list(dec[2]))


def _affine_terms(e: sp.Expr, dummies: Sequence[sp.Symbol]
                  ) -> tuple[sp.Expr, dict[int, sp.Expr]] | None:
    """(constant, {k: coefficient of dummies[k]}) of an expanded ``e`` whose every term is a
    Rational or a Rational times one dummy; None for any other form (the caller then asks
    :class:`sympy.Poly`).

    In an expanded sum SymPy has combined like terms, so each dummy is in at most one term
    and the constant is the one Rational term: these are exactly the coefficients
    ``Poly(e, *dummies).terms()`` gives (Rationals, the domain QQ), read off the stored terms
    instead of through a polynomial conversion in ~20 generators (a 7-link planar arm's M:
    49 such conversions were a third of this decomposition).
    """
    index = {d: k for k, d in enumerate(dummies)}
    const: sp.Expr = sp.Integer(0)
    coeffs: dict[int, sp.Expr] = {}
    for term in sp.Add.make_args(e):
        if term.is_Rational:
            if const != 0:
                return None
            const = term
            continue
        c, rest = term.as_coeff_Mul()
        k = index.get(rest)
        if k is None or not c.is_Rational or k in coeffs:
            return None
        coeffs[k] = c
    return const, coeffs


@functools.lru_cache(maxsize=64)
def _trig_affine_decomposition(M: sp.ImmutableMatrix, q: tuple[sp.Symbol, ...]
                               ) -> tuple[tuple[sp.Expr, ...], sp.ImmutableMatrix,
                                          tuple[sp.ImmutableMatrix, ...]] | None:
    qset = set(q)
    expanded = [sp.expand(e) for e in M]
    # keyed by the atom itself (structural equality, as its srepr was), the linearity of its
    # argument asked once per distinct atom (a 7-link planar arm: 448 occurrences, 21 atoms)
    atoms: dict[sp.Expr, sp.Expr] = {}
    for e in expanded:
        for f in e.atoms(sp.sin, sp.cos):
            if f in atoms or not (f.free_symbols & qset):
                continue
            try:
                linear = sp.Poly(f.args[0], *q).is_linear
            except sp.PolynomialError:
                return None
            if not linear:
                return None
            atoms[f] = f
    atom_list = sorted(atoms.values(), key=sp.default_sort_key)
    dummies = sp.symbols(f"phi0:{len(atom_list)}") if atom_list else ()
    rep = dict(zip(atom_list, dummies, strict=True))
    n = M.shape[0]
    M0 = sp.zeros(n, n)
    A = [sp.zeros(n, n) for _ in atom_list]
    for idx, ex in enumerate(expanded):
        i, j = divmod(idx, n)
        e = ex.xreplace(rep)
        if e.free_symbols & qset:
            return None
        if not dummies:
            M0[i, j] = e
            continue
        fast = _affine_terms(e, dummies)
        if fast is not None:
            M0[i, j] = fast[0]
            for k, c in fast[1].items():
                A[k][i, j] = c
            continue
        try:
            poly = sp.Poly(e, *dummies)
        except sp.PolynomialError:
            return None
        for monom, coeff in poly.terms():
            if sum(monom) > 1:
                return None
            if sum(monom) == 0:
                M0[i, j] = coeff
            else:
                A[monom.index(1)][i, j] = coeff
    return tuple(atom_list), sp.ImmutableMatrix(M0), tuple(sp.ImmutableMatrix(a) for a in A)


def _atom_range(atom: sp.Expr, q: Sequence[sp.Symbol], ranges: np.ndarray) -> tuple[float, float]:
    f = interval_function([atom], q)
    box = [iv.mpf([lo, hi]) for lo, hi in ranges]
    val = f(*box)[0]
    return float(val.a), float(val.b)


def _exact_corners(A0: sp.Matrix, mats: Sequence[sp.Matrix], corners: Sequence[Sequence[float]]
                   ) -> list[sp.ImmutableMatrix]:
    """A0 + sum_k c_k A_k at each corner c, the floats c_k taken exactly as Rationals."""
    verts = []
    for corner in corners:
        Mv = sp.Matrix(A0)
        for c, Ak in zip(corner, mats, strict=True):
            Mv += sp.Rational(c) * Ak
        verts.append(sp.ImmutableMatrix(Mv))
    return verts


def vertex_matrices(M: sp.Matrix, q: Sequence[sp.Symbol], ranges: np.ndarray,
                    max_atoms: int = 16, exact: bool = False):
    """Matrices whose convex hull contains M(q) for every q in the box ``ranges``.

    Returns (atoms, vertices) or None when M is not affine in at most ``max_atoms``
    trigonometric atoms. ``vertices`` is a float array of shape (2**K, n, n), or with
    ``exact=True`` a list of SymPy Rational matrices (atom ranges rounded outward to the
    enclosing floats, taken exactly).
    """
    dec = trig_affine_decomposition(M, q)
    if dec is None:
        return None
    atoms, M0, A = dec
    if len(atoms) > max_atoms:
        return None
    lo_hi = [_atom_range(a, q, ranges) for a in atoms]
    corners = list(itertools.product(*lo_hi)) if atoms else [()]
    if exact:
        return atoms, _exact_corners(M0, A, corners)
    M0f = np.array(M0.tolist(), dtype=float)
    if not atoms:
        return atoms, M0f[None]
    Af = np.array([np.array(a.tolist(), dtype=float) for a in A])
    stack = M0f[None] + np.einsum("vk,kij->vij", np.array(corners), Af)
    return atoms, stack


def _widen(x: float, scale: float, down: bool) -> float:
    d = _ROUND * max(1.0, abs(scale))
    return x - d if down else x + d


def eig_extremes_vertices(stack: np.ndarray) -> tuple[float, float]:
    """(min lambda_min, max lambda_max) over a stack of symmetric matrices, widened."""
    eig = np.linalg.eigvalsh(stack)
    scale = float(np.max(np.abs(eig)))
    return _widen(float(eig[:, 0].min()), scale, True), _widen(float(eig[:, -1].max()), scale,
                                                                False)


def _interval_matrix(vals: list, n: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([float(v.a) if hasattr(v, "a") else float(v) for v in vals]).reshape(n, n)
    hi = np.array([float(v.b) if hasattr(v, "b") else float(v) for v in vals]).reshape(n, n)
    return lo, hi


def _interval_box_bound(M: sp.Matrix, q: Sequence[sp.Symbol]):
    """Per-box bound on (lambda_min, lambda_max) by a centred interval form."""
    n = M.shape[0]
    f_iv = interval_function(list(M), q)
    f_pt = lambdify_numpy(q, list(M))

    def evaluate(box: np.ndarray) -> tuple[float, float]:
        lo, hi = _interval_matrix(f_iv(*[iv.mpf([a, b]) for a, b in box]), n)
        Mc = np.array(f_pt(*box.mean(axis=1)), dtype=float).reshape(n, n)
        r = float(np.linalg.norm(np.maximum(hi - Mc, Mc - lo), 2))
        eig = np.linalg.eigvalsh(Mc)
        scale = float(np.max(np.abs(eig)))
        return _widen(eig[0] - r, scale, True), _widen(eig[-1] + r, scale, False)

    return evaluate


#: Above this many trigonometric atoms, a box is bounded by the centred form in the atoms
#: instead of its 2**K vertices.
MAX_VERTEX_ATOMS = 10


def _vertex_box_bound(M: sp.Matrix, q: Sequence[sp.Symbol]):
    """Per-box bound on (lambda_min, lambda_max) for M affine in trigonometric atoms.

    With K <= :data:`MAX_VERTEX_ATOMS` atoms, from the 2**K vertices of the atoms' box.
    With more, by the centred form in the atoms: with phi_k in [c_k - r_k, c_k + r_k],
    M = M(c) + sum_k (phi_k - c_k) A_k, so by Weyl
    lambda_min(M) >= lambda_min(M(c)) - sum_k r_k ||A_k||_2 (and likewise for lambda_max).
    """
    dec = trig_affine_decomposition(M, q)
    if dec is None:
        return None
    atoms, M0, A = dec
    M0f = np.array(M0.tolist(), dtype=float)
    Af = np.array([np.array(a.tolist(), dtype=float) for a in A]) if A else None
    norms = np.linalg.norm(Af, 2, axis=(1, 2)) if A else None
    atom_ranges = _atom_ranges(atoms, q) if atoms else None

    def evaluate(box: np.ndarray) -> tuple[float, float]:
        if atom_ranges is None:
            return eig_extremes_vertices(M0f[None])
        lo_hi = atom_ranges(box)
        if len(atoms) <= MAX_VERTEX_ATOMS:
            corners = np.array(list(itertools.product(*lo_hi)))
            return eig_extremes_vertices(M0f[None] + np.einsum("vk,kij->vij", corners, Af))
        centre, radius = lo_hi.mean(axis=1), (lo_hi[:, 1] - lo_hi[:, 0]) / 2
        eig = np.linalg.eigvalsh(M0f + np.einsum("k,kij->ij", centre, Af))
        spread = float(radius @ norms)
        scale = float(np.max(np.abs(eig)))
        return _widen(eig[0] - spread, scale, True), _widen(eig[-1] + spread, scale, False)

    return evaluate, atoms


def _atom_ranges(atoms: Sequence[sp.Expr], q: Sequence[sp.Symbol]
                 ) -> Callable[[np.ndarray], np.ndarray]:
    """``box -> (K, 2)`` array of the trigonometric atoms' interval ranges over the box.

    The same enclosures as evaluating the atoms' :func:`interval_function` on the box (so
    sound, outward rounded), bit for bit: the atoms' arguments are evaluated by the compiled
    interval code of the arguments (the operations ``cos(<argument>)``'s code does first),
    and ``iv.cos``/``iv.sin`` of an argument interval is a function of its endpoints alone,
    so it is computed once per distinct argument interval and remembered (for this
    function's life). A branch and bound splits one coordinate per box, so most atoms of a
    child box have their parent's argument (a 7-link planar arm: 21 atoms, ~12600 interval
    cosines over 600 boxes, the most of its inertia bounds' time, now ~3x fewer).
    """
    funcs = [iv.cos if isinstance(a, sp.cos) else iv.sin for a in atoms]
    f_args = interval_function([a.args[0] for a in atoms], q)
    memo: dict[tuple, tuple[float, float]] = {}
    rows: dict[tuple[float, float], Any] = {}  # box rows as (immutable) intervals, likewise

    def interval(a: float, b: float) -> Any:
        got = rows.get((a, b))
        if got is None:
            got = rows[(a, b)] = iv.mpf([a, b])
        return got

    def ranges(box: np.ndarray) -> np.ndarray:
        out = np.empty((len(funcs), 2))
        args = f_args(*[interval(float(a), float(b)) for a, b in box])
        for k, (fn, arg) in enumerate(zip(funcs, args, strict=True)):
            # the endpoints exactly (mpmath's own tuples) and the working precision
            key = (k, arg._mpi_, iv.prec)
            got = memo.get(key)
            if got is None:
                val = fn(arg)
                got = memo[key] = (float(val.a), float(val.b))
            out[k] = got
        return out

    return ranges


def _halves(box: np.ndarray, used: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Split a box in two across its widest coordinate among ``used``."""
    k = used[int(np.argmax([box[i, 1] - box[i, 0] for i in used]))]
    mid = box[k].mean()
    a, b = box.copy(), box.copy()
    a[k, 1] = mid
    b[k, 0] = mid
    return a, b


def eig_extremes_bnb(M: sp.Matrix, q: Sequence[sp.Symbol], ranges: np.ndarray,
                     targets: tuple[float, float], evaluate: Callable, *,
                     max_boxes: int = 600, rel_tol: float = 1e-3) -> tuple[float, float, int]:
    """Branch and bound for a lower bound on lambda_min and an upper bound on lambda_max.

    ``evaluate(box) -> (lower, upper)`` must be sound on every box. Only coordinates that M
    depends on are split. ``targets`` are the sampled (lambda_min, lambda_max); refinement
    stops once both bounds are within ``rel_tol`` of them or ``max_boxes`` boxes were
    evaluated. Returns (lower, upper, boxes evaluated).
    """
    used = [i for i, s in enumerate(q) if s in M.free_symbols]
    counter = itertools.count()
    box0 = np.array(ranges, dtype=float)
    lo0, hi0 = evaluate(box0)
    heap_lo = [(lo0, next(counter), box0)]
    heap_hi = [(-hi0, next(counter), box0)]
    evals = 1
    tmin, tmax = targets

    def refine(heap: list, upper: bool) -> None:
        nonlocal evals
        _, _, box = heapq.heappop(heap)
        for child in _halves(box, used):
            clo, chi = evaluate(child)
            evals += 1
            heapq.heappush(heap, (-chi if upper else clo, next(counter), child))

    while evals < max_boxes and used:
        done_lo = heap_lo[0][0] >= tmin - rel_tol * abs(tmin)
        done_hi = -heap_hi[0][0] <= tmax + rel_tol * abs(tmax)
        if done_lo and done_hi:
            break
        if not done_lo:
            refine(heap_lo, upper=False)
        if not done_hi and evals < max_boxes:
            refine(heap_hi, upper=True)
    return heap_lo[0][0], -heap_hi[0][0], evals


def interval_sup(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol], ranges: np.ndarray,
                 combine: Callable[[np.ndarray], float], target: float, *,
                 max_boxes: int = 400, rel_tol: float = 1e-3) -> tuple[float, int]:
    """Upper bound of combine(|expr_k|) over a box, by interval branch and bound.

    ``combine`` maps the vector of entrywise sup |expr_k| on a box to a scalar bound (e.g. the
    Euclidean norm), and must be monotone in each entry.
    """
    used = [i for i, s in enumerate(args) if any(s in e.free_symbols for e in exprs)]
    f_iv = interval_function(exprs, args)

    def evaluate(box: np.ndarray) -> float:
        vals = f_iv(*[iv.mpf([a, b]) for a, b in box])
        mags = np.array([float(abs(v).b) if hasattr(v, "b") else abs(float(v)) for v in vals])
        return _widen(combine(mags), combine(mags), False)

    counter = itertools.count()
    box0 = np.array(ranges, dtype=float)
    heap = [(-evaluate(box0), next(counter), box0)]
    evals = 1
    while evals < max_boxes and used:
        ub = -heap[0][0]
        if ub <= target + rel_tol * abs(target):
            break
        _, _, box = heapq.heappop(heap)
        for child in _halves(box, used):
            heapq.heappush(heap, (-evaluate(child), next(counter), child))
            evals += 1
    return -heap[0][0], evals


def affine_monomials(M: sp.Matrix, symbols: Sequence[sp.Symbol]
                     ) -> tuple[sp.ImmutableMatrix, list[sp.Expr], list[sp.ImmutableMatrix]]:
    """Write M = A0 + sum_k mu_k A_k with mu_k the distinct monomials in ``symbols``.

    After expansion, every term of every entry is (rational coefficient) x (a product of
    functions of ``symbols``); each distinct product is one mu_k (e.g. sin(q2) v1 for the
    Coriolis Jacobian of the paper's arm). Exact SymPy coefficient matrices.
    """
    Mx = sp.Matrix(M).applyfunc(sp.expand)
    rows, cols = Mx.shape
    A0 = sp.zeros(rows, cols)
    found: dict[sp.Expr, tuple[sp.Expr, sp.Matrix]] = {}
    for i in range(rows):
        for j in range(cols):
            for term in sp.Add.make_args(Mx[i, j]):
                if term == 0:
                    continue
                coeff, rest = term.as_independent(*symbols, as_Add=False)
                if rest == 1:
                    A0[i, j] += coeff
                    continue
                key = rest  # structural equality, as its srepr was (and no printing)
                if key not in found:
                    found[key] = (rest, sp.zeros(rows, cols))
                found[key][1][i, j] += coeff
    monos = [v[0] for v in found.values()]
    return (sp.ImmutableMatrix(A0), monos,
            [sp.ImmutableMatrix(v[1]) for v in found.values()])


def affine_vertices(M: sp.Matrix, symbols: Sequence[sp.Symbol], box: np.ndarray, *,
                    max_monomials: int = 6):
    """Matrices whose convex hull contains M(x) for every x in ``box``, or None.

    M = A0 + sum_k mu_k(x) A_k (:func:`affine_monomials`); each mu_k ranges in an interval over
    the box (interval arithmetic, outward rounded), and M(x) lies in the hull of the 2**K
    corner matrices. Returns (float vertices (2**K, r, c), exact vertices as lists of SymPy
    Rationals) or None with more than ``max_monomials`` monomials.
    """
    A0, monos, mats = affine_monomials(M, symbols)
    if len(monos) > max_monomials:
        return None
    lo_hi = []
    if monos:
        f = interval_function(monos, symbols)
        vals = f(*[iv.mpf([float(a), float(b)]) for a, b in box])
        for v in vals:
            lo_hi.append((float(v.a), float(v.b)) if hasattr(v, "a") else (float(v), float(v)))
    corners = list(itertools.product(*lo_hi)) if monos else [()]
    exact = _exact_corners(A0, mats, corners)
    floats = np.array([np.array(m.tolist(), dtype=float) for m in exact])
    return floats, exact
