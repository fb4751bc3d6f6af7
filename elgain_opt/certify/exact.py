"""Exact (rational) proofs that symmetric matrices are positive semidefinite.

Every eigenvalue or LMI certificate of :mod:`elgain_opt.certify.certificate` is re-checked here
without floating point: the matrices are rebuilt in :class:`fractions.Fraction` arithmetic from the
gains converted exactly (every float is a dyadic rational, so ``Fraction(x)`` loses nothing),
the claimed margin is rounded *down* to a rational, and positive semidefiniteness is proved by
a symmetric-pivoting LDL^T factorisation carried out exactly (:func:`ldl_psd`).

The proof is independent of the SDP solver and of LAPACK: if the factorisation succeeds the
matrix is PSD, full stop.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from numbers import Rational
from typing import Any

__all__ = [
    "ExactBound",
    "PSDProof",
    "float_down",
    "float_up",
    "fraction",
    "fraction_matrix",
    "ldl_psd",
    "prove_lower_bound",
    "rayleigh_quotient",
    "solve_exact",
    "sqrt_up",
]

Matrix = list[list[Fraction]]

#: Relative slacks tried, in order, when rounding a claimed margin down (see prove_lower_bound).
DEFAULT_SLACKS: tuple[float, ...] = (1e-12, 1e-10, 1e-8, 1e-6)


def fraction(value: Any) -> Fraction:
    """``value`` as an exact :class:`~fractions.Fraction`.

    Floats convert exactly (binary value, not the decimal repr); SymPy Rationals and integers
    via their numerator and denominator. Non-finite values raise ``ValueError``.
    """
    if isinstance(value, Fraction):
        return value
    if isinstance(value, Rational):
        return Fraction(int(value.numerator), int(value.denominator))
    p = getattr(value, "p", None)
    q = getattr(value, "q", None)
    if isinstance(p, int) and isinstance(q, int):  # sympy.Rational / Integer
        return Fraction(p, q)
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"cannot convert non-finite {value!r} to a Fraction")
    return Fraction(x)


def fraction_matrix(a: Any) -> Matrix:
    """A square matrix (nested sequences, numpy array or SymPy matrix) as lists of Fractions."""
    if hasattr(a, "tolist"):
        a = a.tolist()
    rows = [[fraction(v) for v in row] for row in a]
    n = len(rows)
    if any(len(r) != n for r in rows):
        raise ValueError("fraction_matrix needs a square matrix")
    return rows


@dataclass(frozen=True)
class PSDProof:
    """Outcome of an exact LDL^T positive-semidefiniteness test.

    Attributes
    ----------
    psd : bool
        True when the matrix is proved positive semidefinite.
    definite : bool
        True when moreover every pivot is positive (positive definite).
    pivots : tuple of Fraction
        The pivots D of P A P^T = L D L^T, in elimination order.
    reason : str
        Why the test failed ("" on success).
    """

    psd: bool
    definite: bool
    pivots: tuple[Fraction, ...]
    reason: str = ""

    def __bool__(self) -> bool:
        return self.psd


def ldl_psd(a: Any) -> PSDProof:
    """Prove that a symmetric matrix is positive semidefinite by exact LDL^T.

    Symmetric (diagonal) pivoting: each step eliminates the largest remaining diagonal entry
    d. If d > 0, A is PSD iff its Schur complement is. If d == 0, every remaining diagonal
    entry is <= 0, so the remaining block is PSD iff it is identically zero (a PSD matrix with a
    zero diagonal entry has a zero row). If d < 0, A is not PSD. This handles singular PSD
    matrices (zero pivots) correctly, which a plain Cholesky would not.

    Parameters
    ----------
    a : square matrix of exact numbers
        Converted with :func:`fraction_matrix` (floats exactly).

    Returns
    -------
    PSDProof
    """
    m = fraction_matrix(a)
    n = len(m)
    for i in range(n):
        for j in range(i + 1, n):
            if m[i][j] != m[j][i]:
                return PSDProof(False, False, (), f"not symmetric at ({i}, {j})")
    remaining = list(range(n))
    pivots: list[Fraction] = []
    while remaining:
        k = max(remaining, key=lambda i: m[i][i])
        d = m[k][k]
        if d < 0:
            return PSDProof(False, False, tuple(pivots), f"negative pivot {float(d):.3g}")
        if d == 0:
            for i in remaining:
                for j in remaining:
                    if m[i][j] != 0:
                        return PSDProof(False, False, tuple(pivots),
                                        "zero pivot with a nonzero entry in its row")
            return PSDProof(True, False, (*pivots, *([Fraction(0)] * len(remaining))))
        remaining.remove(k)
        row_k = m[k]
        for i in remaining:
            lik = m[i][k] / d
            if lik:
                row_i = m[i]
                for j in remaining:
                    row_i[j] -= lik * row_k[j]
        pivots.append(d)
    return PSDProof(True, True, tuple(pivots))


def solve_exact(a: Any, b: Sequence[Any]) -> list[Fraction]:
    """Solve A y = b exactly (Gaussian elimination with nonzero pivots); A must be nonsingular."""
    m = fraction_matrix(a)
    n = len(m)
    rhs = [fraction(v) for v in b]
    for col in range(n):
        piv = next((r for r in range(col, n) if m[r][col] != 0), None)
        if piv is None:
            raise ZeroDivisionError("singular matrix in solve_exact")
        if piv != col:
            m[col], m[piv] = m[piv], m[col]
            rhs[col], rhs[piv] = rhs[piv], rhs[col]
        for r in range(col + 1, n):
            f = m[r][col] / m[col][col]
            if f:
                for c in range(col, n):
                    m[r][c] -= f * m[col][c]
                rhs[r] -= f * rhs[col]
    y = [Fraction(0)] * n
    for r in range(n - 1, -1, -1):
        s = rhs[r] - sum((m[r][c] * y[c] for c in range(r + 1, n)), Fraction(0))
        y[r] = s / m[r][r]
    return y


def rayleigh_quotient(a: Any, v: Sequence[Any]) -> Fraction:
    """v^T A v / v^T v exactly: an upper bound on lambda_min(A) for any nonzero v."""
    m = fraction_matrix(a)
    x = [fraction(t) for t in v]
    num = sum((x[i] * m[i][j] * x[j] for i in range(len(x)) for j in range(len(x))), Fraction(0))
    den = sum((t * t for t in x), Fraction(0))
    if den == 0:
        raise ValueError("rayleigh_quotient needs a nonzero vector")
    return num / den


def float_down(q: Fraction) -> float:
    """The largest float <= q."""
    f = float(q)
    while Fraction(f) > q:
        f = math.nextafter(f, -math.inf)
    return f


def float_up(q: Fraction) -> float:
    """The smallest float >= q."""
    f = float(q)
    while Fraction(f) < q:
        f = math.nextafter(f, math.inf)
    return f


def sqrt_up(q: Fraction) -> float:
    """The smallest float r with r**2 >= q (so r >= sqrt(q)), decided exactly (q >= 0)."""
    if q < 0:
        raise ValueError("sqrt_up of a negative number")
    r = math.sqrt(float(q))
    while Fraction(r) * Fraction(r) < q:
        r = math.nextafter(r, math.inf)
    while r > 0:
        below = math.nextafter(r, 0.0)
        if Fraction(below) * Fraction(below) < q:
            break
        r = below
    return r


@dataclass(frozen=True)
class ExactBound:
    """An exactly proved lower bound ``certified`` on a claimed margin ``claimed``.

    Attributes
    ----------
    name : str
        What is bounded, e.g. ``"lambda_min(T)"``.
    claimed : float
        The floating-point value (numpy or SDP) being re-checked.
    certified : Fraction or None
        A rational t <= claimed for which every matrix was proved PSD; None if no slack worked.
    slack : float or None
        Slack used, relative to |claimed|: certified = claimed - slack * |claimed|.
    matrices : int
        How many matrices were proved PSD at ``certified``.
    reason : str
        Why the proof failed ("" on success).
    """

    name: str
    claimed: float
    certified: Fraction | None
    slack: float | None
    matrices: int
    reason: str = ""

    @property
    def verified(self) -> bool:
        return self.certified is not None

    @property
    def certified_float(self) -> float | None:
        """The proved lower bound rounded down to a float (still a proved bound)."""
        return None if self.certified is None else float_down(self.certified)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "claimed": self.claimed,
            "certified_lower": self.certified_float,
            "certified_lower_exact": None if self.certified is None else str(self.certified),
            "slack": self.slack,
            "matrices": self.matrices,
            "verified": self.verified,
            "reason": self.reason,
        }


def prove_lower_bound(name: str, claimed: float, build: Callable[[Fraction], Sequence[Any]], *,
                      floor: float = 0.0, slacks: Sequence[float] = DEFAULT_SLACKS) -> ExactBound:
    """Round ``claimed`` down to a rational t and prove every matrix ``build(t)`` PSD exactly.

    Parameters
    ----------
    name : str
        Label of the margin.
    claimed : float
        Floating-point margin (an eigenvalue or an SDP optimum).
    build : callable
        ``build(t)`` returns the exact matrices that must be PSD for the margin t to hold
        (e.g. the per-joint blocks of T - t I).
    floor : float
        An absolute slack tried as well: the accuracy of the claim itself (a few ulps times the
        matrix norm for an eigenvalue, the solver tolerance times it for an SDP value), so that
        a margin near 0 is still rounded down by more than the error of its computation.
    slacks : sequence of float
        Relative slacks tried in increasing order; the first that gives a proof is kept. The
        largest (1e-6 by default) bounds how far a claim may be above the truth and still count
        as verified; the proved value ``certified`` is what is reported as the certified margin.

    Returns
    -------
    ExactBound
    """
    if not math.isfinite(claimed):
        return ExactBound(name, claimed, None, None, 0, "claimed value is not finite")
    base = Fraction(claimed)
    # the relative slacks, and the absolute floor (the claim's own accuracy), smallest first
    deltas = sorted({*(r * abs(claimed) for r in slacks), *((floor,) if floor > 0 else ())})
    reason = ""
    for delta in deltas:
        t = base - Fraction(delta)
        mats = list(build(t))
        failed = next((p for p in (ldl_psd(m) for m in mats) if not p.psd), None)
        if failed is None:
            rel = delta / abs(claimed) if claimed else math.inf
            return ExactBound(name, claimed, t, float(rel), len(mats))
        reason = failed.reason
    return ExactBound(name, claimed, None, None, 0,
                      f"no PSD proof with slack up to {deltas[-1]:.3g}: {reason}")
