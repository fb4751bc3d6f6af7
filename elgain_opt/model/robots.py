"""Reference robots: the paper's 2-DOF manipulator and n-link planar arms.

Canned systems next to the general machinery (sympy.physics.mechanics' habit). All numbers are
exact rationals so that symbolic identities hold exactly.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from ..errors import Problems, ValidationError
from .euler_lagrange import EulerLagrangeModel
from .identities import exact_number

__all__ = ["BUILTIN_MODELS", "paper_2dof", "paper_2dof_nominal", "paper_reference_pieces",
           "planar_arm"]


def _q_qd(n: int) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
    q = sp.symbols(f"q1:{n + 1}", real=True)
    qd = sp.symbols(" ".join(f"q{i}_dot" for i in range(1, n + 1)), real=True, seq=True)
    return tuple(q), tuple(qd)


def _r(text: str) -> sp.Rational:
    return sp.Rational(text)


def _two_link_printed(a: str, b: str, c: str, d: str, e: str, g1: str, g2: str,
                      name: str, description: str) -> EulerLagrangeModel:
    """M, C, g of the form printed in Section 5 with the given coefficients."""
    q, qd = _q_qd(2)
    q1, q2 = q
    v1, v2 = qd
    A, B, Cc, D, E = (_r(x) for x in (a, b, c, d, e))
    M = [[A + B * sp.cos(q2), Cc + E * sp.cos(q2)],
         [Cc + E * sp.cos(q2), D]]
    C = [[-E * sp.sin(q2) * v2, -E * sp.sin(q2) * (v1 + v2)],
         [E * sp.sin(q2) * v1, 0]]
    g = [_r(g2) * sp.sin(q1 + q2) + _r(g1) * sp.sin(q1), _r(g2) * sp.sin(q1 + q2)]
    return EulerLagrangeModel.from_matrices(
        M, C, g, q, qd, name=name, source=f"builtin:{name}", description=description,
        potential=-_r(g1) * sp.cos(q1) - _r(g2) * sp.cos(q1 + q2),
    )


def paper_2dof() -> EulerLagrangeModel:
    """The 2-DOF planar manipulator of the paper's Section 5, exactly as printed.

    M = [[7.96 + 2.4 cos q2, 0.96 + 1.2 cos q2], [0.96 + 1.2 cos q2, 5.96]],
    C = [[-1.2 sin q2 qd2, -1.2 sin q2 (qd1 + qd2)], [1.2 sin q2 qd1, 0]],
    g = [11.77 sin(q1 + q2) + 19.62 sin q1, 11.77 sin(q1 + q2)].

    Physical reading (a test derives it with :func:`planar_arm`): angles from the downward
    vertical, gravity 9.81 m/s^2; link 2 a uniform rod of mass 2 kg and length 1.2 m
    (centre of mass 0.6 m, 0.24 kg m^2 about it); link 1 of length 1 m with its centre of mass
    on the joint axis (counterbalanced, so its mass does not appear) and no inertia of its own
    beyond the motor; a reflected rotor inertia of 5.0 kg m^2 on each joint. Then
    m2 l1 lc2 = 1.2, 2 m2 l1 lc2 = 2.4, m2 lc2^2 + I2 = 0.96, 0.96 + 5 = 5.96,
    m2 l1^2 + 0.96 + 5 = 7.96, (m2 l1) g = 19.62 and m2 lc2 g = 11.772 (printed 11.77).

    The potential energy V = -19.62 cos q1 - 11.77 cos(q1 + q2) has g = dV/dq.
    """
    return _two_link_printed("7.96", "2.4", "0.96", "5.96", "1.2", "19.62", "11.77",
                             "paper_2dof", paper_2dof.__doc__ or "")


def paper_reference_pieces() -> tuple[sp.Symbol, list[tuple[float, float, list[sp.Expr]]], bool]:
    """The reference trajectories of Section 5 as exact pieces over their common period [0, 8].

    q_d1 = -sin(pi t / 2) / pi^2 + t / (2 pi) on [0, 4], sin(pi t / 2) / pi^2 - (t - 8) / (2 pi)
    on [4, 8]; q_d2 the same shape with period 4. Returns (t, [(t0, t1, [q_d1, q_d2])], True):
    the pieces repeat with period 8. The numeric signal is
    :class:`elgain_opt.simulate.signals.PaperReference`; the closed-loop certificate bounds the
    reference and its derivatives on these pieces.
    """
    t, pi = sp.Symbol("t", real=True), sp.pi
    a = 1 / pi ** 2
    j1 = (-a * sp.sin(pi * t / 2) + t / (2 * pi), a * sp.sin(pi * t / 2) - (t - 8) / (2 * pi))
    j2 = (-a * sp.sin(pi * t) + t / pi, a * sp.sin(pi * t) - (t - 4) / pi)
    later = [e.subs(t, t - 4) for e in j2]
    return t, [(0.0, 2.0, [j1[0], j2[0]]), (2.0, 4.0, [j1[0], j2[1]]),
               (4.0, 6.0, [j1[1], later[0]]), (6.0, 8.0, [j1[1], later[1]])], True


def paper_2dof_nominal() -> EulerLagrangeModel:
    """The nominal (hatted) model of Section 5.2 used by PID + computed torque, as printed.

    M^ = [[9.52 + 2.88 cos q2, 1.15 + 1.44 cos q2], [1.15 + 1.44 cos q2, 7.15]],
    C^ = [[-1.44 sin q2 qd2, -1.44 sin q2 (qd1 + qd2)], [1.44 sin q2 qd1, 0]],
    g^ = [14.12 sin(q1 + q2) + 23.54 sin q1, 14.12 sin(q1 + q2)].

    Every coefficient is 1.2x the true one (rounded to the printed digits) except M^_11's
    constant: 1.2 x 7.96 = 9.552, printed 9.52. We keep 9.52 as printed.
    """
    return _two_link_printed("9.52", "2.88", "1.15", "7.15", "1.44", "23.54", "14.12",
                             "paper_2dof_nominal", paper_2dof_nominal.__doc__ or "")


def _positive_list(values: Sequence[float] | None, n: int, field: str, problems: Problems,
                   *, allow_zero: bool = False, default=None) -> list:
    if values is None:
        return default
    vals = list(np.atleast_1d(np.asarray(values, dtype=object)))
    if len(vals) != n:
        problems.add(field, f"{n} values (one per link)", f"{len(vals)} values")
        return default
    out = []
    for i, v in enumerate(vals):
        try:
            fv = float(v)
        except (TypeError, ValueError):
            problems.add(f"{field}[{i}]", "a real number", v)
            continue
        ok = np.isfinite(fv) and (fv >= 0 if allow_zero else fv > 0)
        if not ok:
            problems.add(f"{field}[{i}]", "a finite number " + (">= 0" if allow_zero else "> 0"),
                         v)
            continue
        out.append(v)
    return out if len(out) == n else default


def planar_arm(masses: Sequence[float], lengths: Sequence[float],
               com: Sequence[float] | None = None, inertias: Sequence[float] | None = None,
               rotor_inertias: Sequence[float] | None = None, gravity: float = 9.81,
               *, name: str | None = None) -> EulerLagrangeModel:
    """An n-link planar arm in a vertical plane, revolute joints, angles from the downward vertical.

    Parameters
    ----------
    masses, lengths : sequence of float
        Link masses [kg] and lengths [m]; n = len(masses).
    com : sequence of float, optional
        Distance of each link's centre of mass from its joint [m]; default lengths / 2
        (uniform rods).
    inertias : sequence of float, optional
        Each link's inertia about its centre of mass, about the joint axis [kg m^2];
        default m l^2 / 12 (uniform rods).
    rotor_inertias : sequence of float, optional
        Reflected motor inertia on each joint's diagonal of M [kg m^2]; default 0.
    gravity : float
        Gravitational acceleration [m/s^2] (0 for a horizontal arm).

    Notes
    -----
    With theta_i = q_1 + ... + q_i and u_j = (sin theta_j, -cos theta_j), link i's centre of
    mass sits at sum_{j<i} l_j u_j + c_i u_i. Its Jacobian column k is
    sum_{k<=j<=i} r_ij v_j with v_j = (cos theta_j, sin theta_j), and v_a . v_b = cos(theta_a -
    theta_b), so M is assembled in closed form without trigonometric simplification:
    M_kl = sum_i m_i sum_{a>=k, b>=l} r_ia r_ib cos(theta_a - theta_b) + sum_{i>=max(k,l)} I_i
    + J_k delta_kl. C follows from Christoffel symbols and g = dV/dq with
    V = -g0 sum_i m_i (sum_{j<i} l_j cos theta_j + c_i cos theta_i).
    The parameters stay symbolic in ``model.parametric`` (m1, l1, c1, I1, Jr1, ..., g0).
    """
    problems = Problems()
    try:
        n = len(masses)
    except TypeError:
        raise ValidationError("masses", "a sequence of link masses", masses) from None
    if n < 1:
        raise ValidationError("masses", "at least one link", list(masses))
    m_v = _positive_list(masses, n, "masses", problems)
    l_v = _positive_list(lengths, n, "lengths", problems)
    c_v = _positive_list(com, n, "com", problems, allow_zero=True,
                         default=None if com is not None else
                         ([exact_number(x) / 2 for x in l_v] if l_v else None))
    default_inertia = ([exact_number(m) * exact_number(x) ** 2 / 12
                        for m, x in zip(m_v, l_v, strict=True)] if (m_v and l_v) else None)
    i_v = _positive_list(inertias, n, "inertias", problems, allow_zero=True,
                         default=default_inertia if inertias is None else None)
    j_v = _positive_list(rotor_inertias, n, "rotor_inertias", problems, allow_zero=True,
                         default=[0] * n if rotor_inertias is None else None)
    try:
        g_ok = np.isfinite(float(gravity)) and float(gravity) >= 0
    except (TypeError, ValueError):
        g_ok = False
    if not g_ok:
        problems.add("gravity", "a finite number >= 0", gravity)
    problems.raise_if_any()

    q, qd = _q_qd(n)
    m = sp.symbols(f"m1:{n + 1}", real=True)
    ll = sp.symbols(f"l1:{n + 1}", real=True)
    c = sp.symbols(f"c1:{n + 1}", real=True)
    inertia = sp.symbols(f"I1:{n + 1}", real=True)
    jr = sp.symbols(f"Jr1:{n + 1}", real=True)
    g0 = sp.Symbol("g0", real=True)
    theta = [sum(q[: i + 1]) for i in range(n)]

    def r(i: int, j: int) -> sp.Expr:  # lever of direction j in link i's COM position
        return ll[j] if j < i else (c[i] if j == i else sp.Integer(0))

    M = sp.zeros(n, n)
    for k in range(n):
        for l_ in range(k, n):
            entry = sp.Integer(0)
            for i in range(max(k, l_), n):
                for a in range(k, i + 1):
                    for b in range(l_, i + 1):
                        entry += m[i] * r(i, a) * r(i, b) * sp.cos(theta[a] - theta[b])
                entry += inertia[i]
            if k == l_:
                entry += jr[k]
            M[k, l_] = M[l_, k] = sp.expand(entry)
    V = -g0 * sum(m[i] * (sum(ll[j] * sp.cos(theta[j]) for j in range(i))
                          + c[i] * sp.cos(theta[i])) for i in range(n))
    C = None  # Christoffel form, derived from M
    values = {}
    for syms, vals in ((m, m_v), (ll, l_v), (c, c_v), (inertia, i_v), (jr, j_v)):
        for s, v in zip(syms, vals, strict=True):
            values[s] = v
    values[g0] = gravity
    g = [sp.expand(sp.diff(V, qi)) for qi in q]
    # M minus its translational part sum_i m_i J_i^T J_i (positive semidefinite) is constant:
    # a certified floor M(q) >= sum_i I_i e_i e_i^T + diag(J) for every q.
    floor = sp.diag(*jr) + sum((inertia[i] * sp.Matrix([[1 if max(k, l_) <= i else 0
                                                           for l_ in range(n)]
                                                          for k in range(n)])
                                for i in range(n)), sp.zeros(n, n))
    return EulerLagrangeModel.from_matrices(
        M, C, g, q, qd, parameters=values, name=name or f"planar_{n}link",
        potential=V, source="planar_arm", description=planar_arm.__doc__ or "",
        inertia_floor=floor,
    )


BUILTIN_MODELS = {
    "paper_2dof": paper_2dof,
    "paper_2dof_nominal": paper_2dof_nominal,
}
