"""Exact positive-semidefiniteness of 3 x 3 blocks, as constraints an NLP can hold.

A symmetric matrix is positive *semi*definite iff every principal minor is >= 0 -- all seven
of a 3 x 3 matrix, not only the three leading ones (which would not suffice). The design's
epigraphs of lambda_min(T) (Theorem 2) and of the level-set pencil are written this way, one
3 x 3 joint block at a time (T, P and Q are permutations of n such blocks).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["psd3_minors"]

_SUBSETS = ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2))


def psd3_minors(A: Sequence[Sequence[Any]], scale: Sequence[Any] | None = None) -> list[Any]:
    """The seven principal minors of a symmetric 3 x 3 matrix, optionally normalised.

    ``all(m >= 0 for m in psd3_minors(A))`` is exactly ``A >= 0``. With ``scale`` (positive
    numbers d_i) minor S is divided by prod_{i in S} d_i, which keeps its sign and brings it to
    O(1) for the NLP. Works on floats, Fractions and CasADi symbols.

    Parameters
    ----------
    A : 3 x 3 nested sequence
        Symmetric.
    scale : sequence of 3 positive numbers or symbols, optional

    Returns
    -------
    list
        Minors of the index sets (0), (1), (2), (0, 1), (0, 2), (1, 2), (0, 1, 2).
    """
    out = []
    for s in _SUBSETS:
        if len(s) == 1:
            m = A[s[0]][s[0]]
        elif len(s) == 2:
            i, j = s
            m = A[i][i] * A[j][j] - A[i][j] * A[j][i]
        else:
            m = (A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1])
                 - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0])
                 + A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]))
        if scale is not None:
            for i in s:
                m = m / scale[i]
        out.append(m)
    return out
