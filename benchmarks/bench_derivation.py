"""Model derivation for n-link planar arms: elgain_opt against sympy's LagrangesMethod.

Both derive M, C qd and g of the same uniform-rod arms (n = 2..6) symbolically. elgain_opt
assembles M in closed form (cos of joint-angle differences, no trigonometric simplification),
takes C from Christoffel symbols and g = dV/dq; the baseline is
``sympy.physics.mechanics.LagrangesMethod`` on rigid bodies. Expression sizes are SymPy
operation counts of M, C qd and g for ours, and of the mass matrix and forcing vector
(= -(C qd + g)) for the baseline. The two are checked equal numerically before timing counts.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import sympy as sp
import sympy.physics.mechanics as me

from elgain_opt.model.robots import planar_arm

GRAVITY = sp.Rational(981, 100)


def lagranges_method_arm(n: int):
    """Uniform rods of unit mass and length, angles from the downward vertical."""
    q = me.dynamicsymbols(f"q1:{n + 1}")
    qd = [me.dynamicsymbols(f"q{i}", 1) for i in range(1, n + 1)]
    N = me.ReferenceFrame("N")
    origin = me.Point("O")
    origin.set_vel(N, 0)
    frame, joint, bodies = N, origin, []
    for i in range(n):
        F = frame.orientnew(f"F{i + 1}", "Axis", [q[i], N.z])
        F.set_ang_vel(N, sum(qd[: i + 1]) * N.z)
        G = joint.locatenew(f"G{i + 1}", -sp.Rational(1, 2) * F.y)
        G.v2pt_theory(joint, N, F)
        inertia = me.inertia(F, 0, 0, sp.Rational(1, 12))
        body = me.RigidBody(f"B{i + 1}", G, F, 1, (inertia, G))
        body.potential_energy = GRAVITY * G.pos_from(origin).dot(N.y)
        bodies.append(body)
        nxt = joint.locatenew(f"J{i + 2}", -F.y)
        nxt.v2pt_theory(joint, N, F)
        frame, joint = F, nxt
    L = me.Lagrangian(N, *bodies)
    lm = me.LagrangesMethod(L, q)
    lm.form_lagranges_equations()
    return q, qd, lm.mass_matrix, lm.forcing


def ours(n: int):
    return planar_arm([1] * n, [1] * n)


def _ops(*exprs) -> int:
    return int(sum(sp.count_ops(e) for e in exprs))


def _check_equal(model, q, qd, mm, forcing, rng) -> float:
    state = rng.uniform(-2, 2, 2 * model.n)
    subs_lm = dict(zip([*q, *qd], state))
    M_lm = np.array(mm.subs(subs_lm).evalf(), dtype=float)
    f_lm = np.array(forcing.subs(subs_lm).evalf(), dtype=float).ravel()
    subs = dict(zip([*model.q, *model.qd], state))
    M = np.array(model.M.subs(subs).evalf(), dtype=float)
    rhs = -np.array((model.C * sp.Matrix(model.qd) + model.g).subs(subs).evalf(),
                    dtype=float).ravel()
    return max(np.abs(M - M_lm).max(), np.abs(rhs - f_lm).max())


def run(ns=(2, 3, 4, 5, 6)) -> dict:
    rng = np.random.default_rng(0)
    ours(1)  # warm SymPy's caches and lambdify once, so n = 2 is not charged for them
    rows = []
    for n in ns:
        t0 = time.perf_counter()
        model = ours(n)
        t_ours = time.perf_counter() - t0
        t0 = time.perf_counter()
        q, qd, mm, forcing = lagranges_method_arm(n)
        t_lm = time.perf_counter() - t0
        err = _check_equal(model, q, qd, mm, forcing, rng)
        ops_ours = _ops(model.M, model.C * sp.Matrix(model.qd), model.g)
        ops_lm = _ops(mm, forcing)
        rows.append([n, f"{t_ours:.3f}", f"{t_lm:.3f}", f"{t_lm / t_ours:.1f}x",
                     ops_ours, ops_lm, f"{err:.1e}"])
        print(f"  n={n}: ours {t_ours:.3f} s, LagrangesMethod {t_lm:.3f} s", file=sys.stderr)
    return {
        "title": "Model derivation of n-link planar arms (M, C, g), elgain_opt vs LagrangesMethod",
        "columns": ["n", "elgain_opt [s]", "LagrangesMethod [s]", "speed-up",
                    "ops (M, C qd, g)", "ops LagrangesMethod (M, forcing)", "max abs difference"],
        "rows": rows,
        "notes": "Uniform rods, unit masses and lengths; elgain_opt's time includes the "
                 "positive-definiteness check of M at construction. Target: >= 3x at n = 6.",
    }


if __name__ == "__main__":
    from _table import markdown

    print(markdown(run()))
