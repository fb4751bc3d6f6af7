"""The ``bound`` objective: minimise the sound level-set bound on ||x||_inf.

The bound of :func:`elgain_opt.certify.peak.level_set_core`,
|x_k| <= W sqrt((P_i(m_lo I)^{-1})_kk / (alpha0 c)) with c <= lambda_min of the pencil
(Q_i, P_i(m_hi I)), written exactly as Q_i - c P_i(m_hi I) >= 0 through principal minors, and W
the modelled sup |w_eff|_2 (:meth:`DesignProblem.w_model`), which the design refines once from a
simulation (``w_offset``).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..certify.joint_blocks import p_block, q_block
from ..gains import PIDGains
from .constraints import ConstraintKind
from .nlp import GainVariables, Solution, solve_and_read, start_point
from .problem import DesignProblem
from .psd import psd3_minors

__all__ = ["solve_bound"]

_LEVEL_SET = "level-set bound"


def solve_bound(p: DesignProblem, start: PIDGains | None = None, w_offset: float = 0.0
                ) -> Solution:
    """``bound``: minimise the level-set bound on ||x||_inf at the modelled W."""
    from ..certify.peak import level_set_bound, level_set_core

    gv = GainVariables(p, extra=2)
    gv.shared()
    n = p.n
    gam, lb = gv.extra[0], gv.extra[1]  # log c, log bound
    c = ca.exp(gam)
    a0 = p.spec.alpha0
    for i in range(n):
        Q = q_block(gv.kp[i], gv.ki[i], a0, gv.alpha1)
        P = p_block(gv.kp[i], gv.ki[i], gv.alpha, p.m_hi)
        A = [[Q[r][s] - c * P[r][s] for s in range(3)] for r in range(3)]
        for k, m in enumerate(psd3_minors(A, [Q[0][0], Q[1][1], Q[2][2]])):
            gv.g.add(f"c <= lambda_min(Q, P(m_hi)) joint {i} (minor {k})",
                     ConstraintKind.EPIGRAPH, m, lb=0.0, joint=i)
    W = p.w_model(gv.alpha, [gv.kp[i] for i in range(n)], [gv.ki[i] for i in range(n)],
                  w_offset)
    level_rows = set()
    for i in range(n):
        kp, ki, alpha = gv.kp[i], gv.ki[i], gv.alpha
        den = kp * kp - ki
        pinv = (kp / (alpha * ki * den), kp / (alpha * den), kp / alpha + 1.0 / p.m_lo)
        for k, comp in enumerate(("eps", "e", "edot")):
            level_rows.add(len(gv.g.rows))
            gv.g.add(f"{_LEVEL_SET} on |{comp}_{i + 1}|", ConstraintKind.EPIGRAPH,
                     ca.log(W) + 0.5 * ca.log(pinv[k]) - 0.5 * math.log(a0) - 0.5 * gam - lb,
                     ub=0.0, joint=i)
    if start is None:
        x0 = start_point(p)
    else:
        x0 = [*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)]
    kp0, ki0 = np.exp(x0[:n]), np.exp(x0[n:2 * n])
    a10 = math.exp(x0[2 * n])
    c0, _ = level_set_core(kp0, ki0, a0, a10, p.m_lo, p.m_hi)
    W0 = float(p.w_model(a0 + a10, kp0, ki0, w_offset))
    b0 = float(level_set_bound(kp0, ki0, a0, a10, p.m_lo, p.m_hi, W0).max())
    x0 = [*x0, math.log(0.5 * c0.min()), math.log(2 * b0)]
    sv = solve_and_read(gv, lb, x0, "bound")
    res, gains, act = sv.res, sv.gains, list(sv.active)
    # of the epigraph rows only the level-set rows say something (which component binds)
    names = {gv.g.rows[k].name for k in level_rows}
    act = [a for a in act if a.kind is not ConstraintKind.EPIGRAPH] + [
        type(a)(a.name, a.kind, a.side, joint=a.joint) for a in act
        if a.kind is ConstraintKind.EPIGRAPH and a.name in names]
    Wf = float(p.w_model(gains.alpha, gains.kp, gains.ki, w_offset))
    bound = float(level_set_bound(gains.kp, gains.ki, a0, gains.alpha1, p.m_lo, p.m_hi,
                                  Wf).max())
    return Solution(gains, bound, "level-set bound on ||x||_inf at the modelled W (float; the "
                    "certificate re-proves it exactly)", res.status, res.success,
                    res.iterations, res.time, tuple(act),
                    {"W_model": Wf, "at_box_bounds": list(sv.at_box),
                     "solver": "IPOPT"})
