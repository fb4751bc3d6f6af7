"""Per-joint blocks of the matrices of Section 4, in any exact or floating arithmetic.

With diagonal K_P, K_I every matrix of Section 4 is, after permuting the state
x = (eps, e, edot) (4.5) to joint order (eps_1, e_1, edot_1, eps_2, ...), block diagonal with one
3 x 3 block per joint (plus one w_i entry per joint for the LMIs in (x, w)). Only the inertia
matrix M couples joints, and the certificates enter it through scalar bounds m_lo I <= M <= m_hi I
(3.3) or through its vertex matrices.

The functions here write each block once, with plain ``+ - * /``, so the same formula serves the
floating-point path (floats) and the exact re-check (:class:`fractions.Fraction`); the dense
3n x 3n versions at the end are the paper's matrices literally, used by tests and baselines.

Notation (one joint): kp, ki the diagonal entries, H_i = [ki, kp, 1] so that h_i = H_i x_i (4.2),
D_i = diag(ki^2, kp^2 - 2 ki, 1) the matrix of (4.17), and T_i = H_i^T H_i + D_i the block of
Theorem 2's T.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "COMPONENTS",
    "d_block",
    "dense_P",
    "dense_T",
    "dissipation_block",
    "h_row",
    "output_vectors",
    "p_block",
    "p_dense",
    "peak_dissipation_block",
    "peak_output_block",
    "q_block",
    "stack",
    "t_block",
]

Block = list[list[Any]]

#: Names of the three state components of (4.5), in order.
COMPONENTS: tuple[str, str, str] = ("eps", "e", "edot")


def h_row(kp: Any, ki: Any) -> list[Any]:
    """H_i = [ki, kp, 1]: h_i = ki eps_i + kp e_i + edot_i (4.2)."""
    return [ki, kp, 1]


def t_block(kp: Any, ki: Any) -> Block:
    """Joint block of T (Theorem 2).

    [[2 ki^2, ki kp, ki], [kp ki, 2 (kp^2 - ki), kp], [ki, kp, 2]].
    """
    return [[2 * ki * ki, ki * kp, ki],
            [kp * ki, 2 * (kp * kp - ki), kp],
            [ki, kp, 2 + 0 * kp]]


def d_block(kp: Any, ki: Any) -> Block:
    """Joint block of diag(K_I^2, K_P^2 - 2 K_I, I) in (4.17)."""
    z = 0 * kp
    return [[ki * ki, z, z], [z, kp * kp - 2 * ki, z], [z, z, 1 + z]]


def q_block(kp: Any, ki: Any, alpha0: Any, alpha1: Any) -> Block:
    """Q_i = alpha1 T_i + alpha0 D_i = alpha1 H_i^T H_i + alpha D_i.

    From (4.17) and (4.23): Vdot <= |w|^2 / (2 alpha0) - 1/2 x^T Q x. The paper's (4.24) keeps
    only alpha1 T (it drops the alpha0 D part of the alpha D term).
    """
    t = t_block(kp, ki)
    d = d_block(kp, ki)
    return [[alpha1 * t[i][j] + alpha0 * d[i][j] for j in range(3)] for i in range(3)]


def p_block(kp: Any, ki: Any, alpha: Any, m: Any) -> Block:
    """Joint block of P of (4.9) with M replaced by m I.

    P(m I) = m H^T H + alpha [[ki kp, ki, 0], [ki, kp, 0], [0, 0, 0]] (the form (4.10)).
    P is affine and nondecreasing in M, so m_lo I <= M <= m_hi I gives
    P(m_lo I) <= P(M) <= P(m_hi I).
    """
    h = h_row(kp, ki)
    z = 0 * kp
    xi = [[ki * kp, ki, z], [ki, kp, z], [z, z, z]]
    return [[m * h[i] * h[j] + alpha * xi[i][j] for j in range(3)] for i in range(3)]


def dissipation_block(kp: Any, ki: Any, alpha0: Any, alpha1: Any, rho: Any) -> Block:
    """Joint block (in (x_i, w_i)) of the LMI form of the dissipation inequality (4.24).

    Vdot = h^T w - alpha/2 (x^T H^T H x + x^T D x) by (4.17); requiring
    Vdot <= |w|^2 / (2 alpha0) - alpha1 rho / 2 |x|^2 for all (x, w) is, times 2, the 4 x 4 block

        [[alpha (H^T H + D) - alpha1 rho I,  -H^T],
         [-H,                                1 / alpha0]]  >= 0.

    What it gains over lambda_min(T): by a Schur complement on the w entry the block is PSD
    iff alpha (H^T H + D) - alpha0 H^T H - alpha1 rho I >= 0, i.e.
    T + (alpha0 / alpha1) D >= rho I, so the best rho is lambda_min(T + (alpha0/alpha1) D),
    never below lambda_min(T) since D >= 0 (K_P^2 > 2 K_I). The paper's (4.24) reaches
    lambda_min(T) because, after using (4.23), it bounds -alpha/2 x^T D x by -alpha1/2 x^T D x,
    dropping the -alpha0/2 x^T D x part; the LMI keeps it. The gain is largest for small
    alpha1 / alpha0 and vanishes as alpha0 / alpha1 -> 0. The same V, the same inequality
    shape, hence the same use in Theorem 2 with rho in place of lambda_min(T).
    """
    h = h_row(kp, ki)
    d = d_block(kp, ki)
    alpha = alpha0 + alpha1
    top = [[alpha * (h[i] * h[j] + d[i][j]) - (alpha1 * rho if i == j else 0) for j in range(3)]
           + [-h[i]] for i in range(3)]
    return [*top, [-h[0], -h[1], -h[2], 1 / alpha0 + 0 * kp]]


def output_vectors(kp: Any, ki: Any) -> list[list[Any]]:
    """Rows l_k with x_k = l_k . (eps_i, e_i, h_i) for k = eps, e, edot.

    edot = h - ki eps - kp e by (4.2).
    """
    z = 0 * kp
    return [[1 + z, z, z], [z, 1 + z, z], [-ki, -kp, 1 + z]]


def peak_dissipation_block(kp: Any, ki: Any, alpha: Any, beta: Any, m_hi: Any,
                           p11: Any, p12: Any, p22: Any, s: Any, mu: Any) -> Block:
    """Matrix that must be PSD for Vdot + beta V <= mu |w|^2 (invariant ellipsoid, one joint).

    V = s/2 h^T M h + 1/2 xi^T P xi with xi_i = (eps_i, e_i), P_i = [[p11, p12], [p12, p22]].
    By Mdot = C + C^T (property (iv)) and M hdot + C h = w - alpha h (4.14) the Coriolis terms
    cancel: d/dt (1/2 h^T M h) = h^T w - alpha |h|^2. With xi' = A xi + B h,
    A = [[0, 1], [-ki, -kp]], B = [0, 1]^T (edot = h - ki eps - kp e), and
    beta V <= beta (s m_hi / 2 |h|^2 + 1/2 xi^T P xi) (M <= m_hi I), the condition holds for
    all M in range if, in z = (eps_i, e_i, h_i, w_i),

        -[[ sym(P A) + beta/2 P,   P B / 2,              0   ],
          [ B^T P / 2,             -s (alpha - beta m_hi / 2),  s / 2],
          [ 0,                     s / 2,                -mu ]]  >= 0.

    The block is linear in (p11, p12, p22, s, mu) for fixed (kp, ki, alpha, beta, m_hi).
    """
    b = beta / 2
    n11 = -ki * p12 + b * p11
    n12 = (p11 - kp * p12 - ki * p22) / 2 + b * p12
    n22 = p12 - kp * p22 + b * p22
    hh = -s * (alpha - beta * m_hi / 2)
    z = 0 * p11
    n = [[n11, n12, p12 / 2, z],
         [n12, n22, p22 / 2, z],
         [p12 / 2, p22 / 2, hh, s / 2],
         [z, z, s / 2, -mu]]
    return [[-v for v in row] for row in n]


def peak_output_block(m_lo: Any, p11: Any, p12: Any, p22: Any, s: Any, out: Sequence[Any],
                      g: Any) -> Block:
    """Schur form of l^T R^{-1} l <= g (l = ``out``), R = blkdiag(P, s m_lo), V >= 1/2 z^T R z."""
    z = 0 * p11
    return [[p11, p12, z, out[0]],
            [p12, p22, z, out[1]],
            [z, z, s * m_lo, out[2]],
            [out[0], out[1], out[2], g]]


def p_dense(kp: Sequence[Any], ki: Sequence[Any], alpha: Any, M: Sequence[Sequence[Any]]) -> Block:
    """P of (4.9) for an inertia matrix M, in any arithmetic (state order eps, e, edot).

    Entry ((a, i), (b, j)) is H_i[a] M_ij H_j[b] + alpha Xi_i[a][b] [i == j], the form (4.10)
    with Xi_i = [[ki kp, ki, 0], [ki, kp, 0], [0, 0, 0]]; index a * n + i.
    """
    n = len(kp)
    rows: Block = [[0] * (3 * n) for _ in range(3 * n)]
    hs = [h_row(kp[i], ki[i]) for i in range(n)]
    xis = [[[ki[i] * kp[i], ki[i], 0], [ki[i], kp[i], 0], [0, 0, 0]] for i in range(n)]
    for a in range(3):
        for i in range(n):
            for b in range(3):
                for j in range(n):
                    v = hs[i][a] * M[i][j] * hs[j][b]
                    if i == j:
                        v = v + alpha * xis[i][a][b]
                    rows[a * n + i][b * n + j] = v
    return rows


def stack(block: Callable[..., Block], kp: np.ndarray, ki: np.ndarray, *args: Any) -> np.ndarray:
    """Evaluate a block function for all joints at once in floats: array of shape (n, k, k).

    The block formulas are elementwise, so they run on the gain vectors directly (entries
    that do not depend on the gains broadcast).
    """
    kp = np.asarray(kp, dtype=float)
    ki = np.asarray(ki, dtype=float)
    raw = block(kp, ki, *args)
    out = np.empty((kp.size, len(raw), len(raw[0])))
    for r, row in enumerate(raw):
        for c, v in enumerate(row):
            out[:, r, c] = v
    return out


def dense_T(kp: Sequence[float], ki: Sequence[float]) -> np.ndarray:
    """T of Theorem 2 as printed (state order eps, e, edot; 3n x 3n)."""
    KP = np.diag(np.asarray(kp, dtype=float))
    KI = np.diag(np.asarray(ki, dtype=float))
    eye = np.eye(KP.shape[0])
    return np.block([[2 * KI @ KI, KI @ KP, KI],
                     [KP @ KI, 2 * (KP @ KP - KI), KP],
                     [KI, KP, 2 * eye]])


def dense_P(kp: Sequence[float], ki: Sequence[float], alpha: float, M: np.ndarray) -> np.ndarray:
    """P of (4.9) as printed, for a given inertia matrix M (state order eps, e, edot)."""
    KP = np.diag(np.asarray(kp, dtype=float))
    KI = np.diag(np.asarray(ki, dtype=float))
    M = np.asarray(M, dtype=float)
    return np.block([[KI @ M @ KI + alpha * KI @ KP, KI @ M @ KP + alpha * KI, KI @ M],
                     [KP @ M @ KI + alpha * KI, KP @ M @ KP + alpha * KP, KP @ M],
                     [M @ KI, M @ KP, M]])
