"""The closed-loop certificate's region and the LMI's coefficients it gives: :class:`_Region`
(the state bounds E_v, E_e, H the sectors assume), :func:`_coeffs` (the LMI's scalars for a
region, in floats or exactly) and :func:`_region_float` (the region an SDP solution achieves).

The fixed point on the region and its first-exit argument are in
:mod:`elgain_opt.certify.closed_loop`: "the module docstring" below is that module's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from ..model.properties import LoopConstants
from .exact import fraction, sqrt_up
from .loop_lmi import _Coeffs, _forms, _p_lo, _Problem
from .reference import NoiseBound, ReferenceBounds


@dataclass(frozen=True)
class _Region:
    Ev: float
    Ee: float
    H: float

    def grown(self, other: _Region, rate: float) -> _Region:
        return _Region(max(self.Ev, other.Ev * (1 + rate)), max(self.Ee, other.Ee * (1 + rate)),
                       max(self.H, other.H * (1 + rate)))

    def below(self, other: _Region) -> bool:
        return self.Ev < other.Ev and self.Ee < other.Ee and self.H < other.H


def _coeffs(num: Callable[[Any], Any], lam, lc: LoopConstants, rb: ReferenceBounds,
            reg: _Region, kp, ki, alpha, D, dt, noise: NoiseBound, m_lo, m_hi,
            k_vertex: bool, n: int, krasovskii: bool = False, a_e_cap: float | None = None,
            kc_cap: float | None = None) -> tuple[_Coeffs, Any]:
    """The LMI's scalars and (1 - alpha dt / m_*), in the number type ``num`` (float or exact).

    Every input is an upper bound (or a gain); the formulas only add, multiply and divide by
    positive numbers, so evaluated exactly they give upper bounds. ``krasovskii`` (vertex
    form, dt > 0): the hold's error is a term of the LMI, so nu's bound is the noise's part
    alone and alpha dt < m_* is not needed (the second value is then 1); delta keeps its
    bound (it also enters the Krasovskii term, :func:`.loop_lmi._lk_level`). ``a_e_cap``: a
    second bound of the D1 sector's gain (a chain's, slice by slice:
    :meth:`.loop_model._LoopModel.d1_gain`), ``kc_cap`` of |Kc(q, qd_d)| in place of 2 c^* Q1
    (:meth:`.loop_model._LoopModel.kc_gain`); the smaller of each two is used.
    """
    f = num
    sq_n = f(sqrt_up(Fraction(n)))
    L_M, L_C, L_g, cst = f(lc.L_M), f(lc.L_C), f(lc.L_g), f(lc.c_star)
    Q1, Q2 = f(rb.Q1), f(rb.Q2)
    Ev, Ee, H = f(reg.Ev), f(reg.Ee), f(reg.H)
    a = f(alpha)
    kpm, kim, kimin = f(max(kp)), f(max(ki)), f(min(ki))
    Nq, Nv = f(noise.position), f(noise.velocity)
    mlo, mhi, Df, dtf = f(m_lo), f(m_hi), f(D), f(dt)
    kappa = L_M * (Q1 + Ev) / 2
    a_e = L_M * Q2 + L_C * Q1 * Q1
    if a_e_cap is not None:
        a_e = min(a_e, f(a_e_cap))
    kc = 2 * cst * Q1  # |Kc(q, qd_d)|
    if kc_cap is not None:
        kc = min(kc, f(kc_cap))
    b = cst * Ev + (0 if k_vertex else kc)
    U_p = f(rb.dID) / (a * kimin)
    U_pj = None
    if rb.dID_joint is not None:  # also |p|_2^2 <= sum_i (sup|ID_i'| / (alpha K_I,i))^2
        U_pj = tuple(f(d) / (a * f(k)) for d, k in zip(rb.dID_joint, ki, strict=True))
        per_joint = f(sqrt_up(sum((fraction(d) / (fraction(alpha) * fraction(k))) ** 2
                                  for d, k in zip(rb.dID_joint, ki, strict=True))))
        U_p = min(U_p, per_joint)
    U_de = dtf * Ev + sq_n * Nq
    A_D = (a_e + L_g) * Ee + (cst * Ev + kc) * Ev
    room = 1 - a * dtf / mlo
    base = a * dtf * (kim * (Ee + sq_n * Nq) + kpm * Ev + (a * H + A_D + Df) / mlo) \
        + a * sq_n * (kpm * Nq + Nv)
    U_nu = base / room if room > 0 else f(math.inf) if num is float else None
    if krasovskii and dt > 0:
        return _Coeffs(f(lam), kappa, a_e, b, L_g, mlo, mhi,
                       (U_p, Df, a * sq_n * (kpm * Nq + Nv), U_de), U_pj, dtf), f(1)
    return _Coeffs(f(lam), kappa, a_e, b, L_g, mlo, mhi, (U_p, Df, U_nu, U_de), U_pj), room


def _forms_positive(pb: _Problem, sol: dict[str, Any]) -> bool:
    """Whether the forms that bound V from below are numerically positive definite (smallest
    eigenvalue above 1e-9 of the largest): P_lo of every joint (decoupled), P(M_v) at every
    inertia vertex (vertex form). A solution whose forms are not gives no bound at all
    (:func:`_region_float` would read its inverse's negative diagonal as 0), so the fixed point
    treats it as a failed solve; the exact re-proof checks the chosen one in rationals."""
    for P in _lower_forms(pb, sol):
        w = np.linalg.eigvalsh((P + P.T) / 2)
        if not w[0] > 1e-9 * max(abs(w[-1]), 1e-300):
            return False
    return True


def _lower_forms(pb: _Problem, sol: dict[str, Any]) -> list[np.ndarray]:
    """The float forms bounding V from below: P_lo per joint (decoupled, in joint order) or
    P(M_v) = S (+) 0 + V0 + Pi (x) M_v per inertia vertex (vertex form, see _forms)."""
    if pb.decoupled:
        return [np.asarray(_p_lo(pb, sol["Pi"], sol["S"], j), float)
                for j in range(len(pb.kp))]
    n = len(pb.kp)
    Sx = np.zeros((3 * n, 3 * n))
    S0 = np.asarray(sol["S"][0], float)
    Sx[:len(S0), :len(S0)] = S0
    return [Sx + np.kron(sol["Pi"], Mv) for Mv in _forms(pb)]


def _region_float(pb: _Problem, sol: dict[str, Any]) -> tuple[_Region, np.ndarray]:
    """sup |edot|_2, |e|_2, |h~|_2 over {x^T P_lo x <= 2} and the component bounds (3, n)."""
    n = len(pb.kp)
    comps = np.zeros((3, n))
    if pb.decoupled:
        ev = ee = hh = 0.0
        for j, P in enumerate(_lower_forms(pb, sol)):
            Pinv = np.linalg.inv(P)
            for k in range(3):
                comps[k, j] = math.sqrt(max(2 * Pinv[k, k], 0.0))
            a_h = np.array([pb.ki[j], pb.kp[j], 1.0])
            ev, ee = max(ev, comps[2, j]), max(ee, comps[1, j])
            hh = max(hh, math.sqrt(max(2 * a_h @ Pinv @ a_h, 0.0)))
        return _Region(ev, ee, hh), comps
    # vertex form: the largest over the inertia vertices of the form P(M_v) (see _forms)
    Pinvs = [np.linalg.inv(P) for P in _lower_forms(pb, sol)]
    comps = np.sqrt(np.maximum(2 * np.max([np.diag(Pi_) for Pi_ in Pinvs], axis=0),
                               0.0)).reshape(3, n)
    eye, Z = np.eye(n), np.zeros((n, n))

    def sup2(A: np.ndarray) -> float:
        return math.sqrt(max(2 * max(float(np.linalg.eigvalsh(A @ Pinv @ A.T).max())
                                     for Pinv in Pinvs), 0.0))

    return _Region(sup2(np.hstack([Z, Z, eye])), sup2(np.hstack([Z, eye, Z])),
                   sup2(np.hstack([np.diag(pb.ki), np.diag(pb.kp), eye]))), comps
