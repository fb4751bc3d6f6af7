"""The ``paper`` objective (Section 4.2): maximise alpha1 lambda_min(T) of Theorem 2.

Equivalently, minimise the paper's measure sqrt(1 / (alpha1 lambda_min(T))) of (4.22).
lambda_min(T) enters through an epigraph variable t and the joint blocks T_i of T (T is a
permutation of n 3 x 3 blocks): t <= lambda_min(T) iff T_i - t I >= 0 for every joint, written
exactly through all seven principal minors (:func:`elgain_opt.design.psd.psd3_minors`), each
divided by the product of the corresponding diagonal entries of T_i (positive), which keeps its
sign and scales it to O(1). Shared constraints: :meth:`GainVariables.shared`.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..certify.joint_blocks import t_block
from .constraints import ActiveConstraint, ConstraintKind, Side
from .nlp import GainVariables, Solution, solve_and_read, start_point
from .problem import DesignProblem
from .psd import psd3_minors

__all__ = ["solve_paper"]


def solve_paper(p: DesignProblem) -> Solution:
    """``paper``: maximise alpha1 lambda_min(T) under the shared constraints."""
    from ..certify.certificate import lambda_min_T

    gv = GainVariables(p, extra=1)
    gv.shared()
    tau_ = gv.extra[0]
    t = ca.exp(tau_)
    for i in range(p.n):
        T = t_block(gv.kp[i], gv.ki[i])
        scale = [T[0][0], T[1][1], T[2][2]]
        shifted = [[T[r][c] - (t if r == c else 0) for c in range(3)] for r in range(3)]
        for k, m in enumerate(psd3_minors(shifted, scale)):
            gv.g.add(f"t <= lambda_min(T) joint {i} (minor {k})", ConstraintKind.EPIGRAPH, m,
                     lb=0.0, joint=i)
    x0 = start_point(p)
    n = p.n
    lam0 = min(np.linalg.eigvalsh(np.array(t_block(math.exp(x0[i]), math.exp(x0[n + i])),
                                           float))[0] for i in range(n))
    x0 = [*x0, math.log(0.5 * lam0)]
    sv = solve_and_read(gv, -(gv.a + tau_), x0, "paper")
    res, gains, act = sv.res, sv.gains, list(sv.active)
    act = [a for a in act if a.kind is not ConstraintKind.EPIGRAPH] + _epigraph_summary(act)
    lam, _ = lambda_min_T(gains.kp, gains.ki)
    return Solution(gains, gains.alpha1 * lam, "alpha1 lambda_min(T)", res.status, res.success,
                    res.iterations, res.time, tuple(act),
                    {"lambda_min_T": lam, "t": float(math.exp(res.x[-1])),
                     "at_box_bounds": list(sv.at_box),
                     "solver": "IPOPT"})


def _epigraph_summary(act: list[ActiveConstraint]) -> list[ActiveConstraint]:
    """One record per joint whose block attains lambda_min(T) (not its seven minors)."""
    joints = sorted({a.joint for a in act if a.kind is ConstraintKind.EPIGRAPH})
    return [ActiveConstraint(f"lambda_min(T) attained at joint {j}", ConstraintKind.EPIGRAPH,
                             Side.UPPER, joint=j) for j in joints]
