"""3-vector and 3x3-matrix algebra on plain lists.

The serial-chain kinematics is written once over these and runs on any scalar type: floats,
CasADi SX (the numeric stage's recursions), mpmath numbers (the 40-digit reference) and
polynomial-ring elements (the exact SymPy terms).
"""

from __future__ import annotations

from typing import Any

__all__ = ["Mat", "Vec", "add", "cross", "dot", "mm", "mtv", "mv", "rotation", "scale", "sub",
           "transpose"]

Vec = list  # 3 scalars (float, SX, mpf or ring element)
Mat = list  # 3 rows of 3 scalars


def add(u: Vec, v: Vec) -> Vec:
    return [a + b for a, b in zip(u, v, strict=True)]


def sub(u: Vec, v: Vec) -> Vec:
    return [a - b for a, b in zip(u, v, strict=True)]


def scale(k: Any, u: Vec) -> Vec:
    return [k * a for a in u]


def dot(u: Vec, v: Vec) -> Any:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def cross(u: Vec, v: Vec) -> Vec:
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def mv(R: Mat, v: Vec) -> Vec:
    return [dot(row, v) for row in R]


def mtv(R: Mat, v: Vec) -> Vec:
    return [R[0][k] * v[0] + R[1][k] * v[1] + R[2][k] * v[2] for k in range(3)]


def mm(A: Mat, B: Mat) -> Mat:
    return [[A[r][0] * B[0][c] + A[r][1] * B[1][c] + A[r][2] * B[2][c] for c in range(3)]
            for r in range(3)]


def transpose(A: Mat) -> Mat:
    return [[A[c][r] for c in range(3)] for r in range(3)]


def rotation(axis: Vec, c: Any, s: Any) -> Mat:
    """Rodrigues: c E + s [a]x + (1 - c) a a^T, written so constant zeros stay zeros."""
    ax, ay, az = axis
    K = [[0, -az, ay], [az, 0, -ax], [-ay, ax, 0]]
    out = []
    for r in range(3):
        row = []
        for k in range(3):
            aa = axis[r] * axis[k]
            # coefficient of c is (delta_rk - a_r a_k), of the constant a_r a_k
            row.append(aa + (int(r == k) - aa) * c + K[r][k] * s)
        out.append(row)
    return out
