"""The model stage's shortcuts give what the direct SymPy / interval computations give.

Each shortcut (exact_diff, the trig-affine read-off, the remembered atom ranges, the proof of
(iv) per velocity, the fingerprint's stored-order srepr, the interval functions' common
subexpressions) is checked against the computation it replaces, expression for expression,
bit for bit, or enclosure for enclosure.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp
from mpmath import iv

from elgain_opt.model import bounds as B
from elgain_opt.model import properties as P
from elgain_opt.model.euler_lagrange import EulerLagrangeModel, mdot
from elgain_opt.model.identities import exact_diff
from elgain_opt.model.robots import paper_2dof, planar_arm

x, y, z = sp.symbols("x y z", real=True)


def _models():
    return [paper_2dof(), planar_arm([1.0, 0.7, 0.5], [0.3, 0.2, 0.4], rotor_inertias=[0.1] * 3),
            planar_arm([1.0] * 5, [0.3] * 5)]


@pytest.mark.parametrize("expr", [
    3 * x ** 2 * sp.cos(x + 2 * y) - sp.Rational(1, 3) * y * sp.sin(x - y) * sp.cos(y),
    sp.sin(x) ** 2 + x * y * z,
    sp.sqrt(x) * sp.cos(x),  # not a trigonometric polynomial: sp.diff's answer
    sp.cos(x ** 2) + sp.exp(x),
    sp.Integer(5), y * sp.cos(z),
])
def test_exact_diff_is_sympy_diff(expr):
    for s in (x, y, z):
        assert sp.srepr(exact_diff(expr, s)) == sp.srepr(sp.diff(expr, s))


def test_exact_diff_matches_sympy_on_model_terms():
    for m in _models():
        for e in [*m.M, *m.C, *m.g]:
            for s in (*m.q, *m.qd):
                assert exact_diff(e, s) == sp.diff(e, s)
        assert all(a == sp.ImmutableMatrix(m.M.diff(k)) for a, k in zip(m.mass_partials, m.q))
        assert m.gravity_jacobian == sp.Matrix(m.g).jacobian(list(m.q))
        assert m.Mdot == mdot(m.M, m.q, m.qd)


def _poly_decomposition(M, q):
    """The decomposition by Poly alone (what the read-off replaces)."""
    atoms = sorted({f for e in M for f in sp.expand(e).atoms(sp.sin, sp.cos)},
                   key=sp.default_sort_key)
    phis = sp.symbols(f"phi0:{len(atoms)}")
    rep = dict(zip(atoms, phis))
    n = M.shape[0]
    M0, A = sp.zeros(n, n), [sp.zeros(n, n) for _ in atoms]
    for i in range(n):
        for j in range(n):
            for monom, c in sp.Poly(sp.expand(M[i, j]).xreplace(rep), *phis).terms():
                if sum(monom) == 0:
                    M0[i, j] = c
                else:
                    A[monom.index(1)][i, j] = c
    return atoms, sp.ImmutableMatrix(M0), [sp.ImmutableMatrix(a) for a in A]


def test_trig_affine_read_off_is_the_poly_decomposition():
    for m in _models():
        Mx = P.trig_reduced(m.M, m.q)
        got = B._trig_affine_decomposition.__wrapped__(sp.ImmutableMatrix(Mx), tuple(m.q))
        atoms, M0, A = _poly_decomposition(Mx, m.q)
        assert list(got[0]) == atoms and got[1] == M0 and list(got[2]) == A
    # a quadratic term in an atom is not affine: None, as before
    M = sp.ImmutableMatrix([[2 + sp.cos(x) ** 2, 0], [0, 1]])
    assert B.trig_affine_decomposition(M, [x, y]) is None


def test_remembered_atom_ranges_are_the_interval_functions_bit_for_bit():
    m = planar_arm([1.0] * 4, [0.3] * 4)
    atoms = B.trig_affine_decomposition(P.trig_reduced(m.M, m.q), m.q)[0]
    direct = B.interval_function(atoms, m.q)
    ranges = B._atom_ranges(atoms, m.q)
    rng = np.random.default_rng(3)
    for _ in range(60):
        a, b = rng.uniform(-np.pi, np.pi, (2, m.n))
        box = np.column_stack([np.minimum(a, b), np.maximum(a, b)])
        if rng.random() < 0.5:  # a child box: one coordinate halved, as the branch and bound
            box[1, 1] = box[1].mean()
        want = [[float(v.a), float(v.b)] for v in direct(*[iv.mpf([lo, hi]) for lo, hi in box])]
        assert ranges(box).tolist() == want
        got = ranges(box)
        assert np.all(got[:, 0] <= got[:, 1])


def test_interval_functions_with_common_subexpressions_enclose_as_without():
    """interval_function evaluates shared subexpressions once (lambdify's cse): on the
    paper arm's inverse dynamics along a sinusoidal reference and on a 3-link arm's M, every
    interval contains the point values and agrees with the one without cse to rounding."""
    t = sp.Symbol("t", real=True)
    p = paper_2dof()
    qd = [sp.sin(t / 2) + sp.cos(t) / 3, sp.Rational(1, 2) * sp.sin(t) ** 2]
    sub = {**dict(zip(p.q, qd)), **dict(zip(p.qd, [sp.diff(e, t) for e in qd]))}
    acc = [sp.diff(e, t, 2) for e in qd]
    ID = list((sp.Matrix(p.M) * sp.Matrix(acc) + sp.Matrix(p.C) * sp.Matrix(
        [sp.diff(e, t) for e in qd]) + sp.Matrix(p.g)).subs(sub))
    arm = planar_arm([1.0, 0.7, 0.5], [0.3, 0.2, 0.4])
    rng = np.random.default_rng(5)
    for exprs, args in ((ID, [t]), (list(arm.M), list(arm.q))):
        fast = B.interval_function(exprs, args)
        plain = B.interval_function(exprs, args, cse=False)
        point = sp.lambdify(args, exprs, "math")
        for _ in range(25):
            a, b = rng.uniform(-2, 2, (2, len(args)))
            box = np.column_stack([np.minimum(a, b), np.maximum(a, b)])
            ivs = [iv.mpf([lo, hi]) for lo, hi in box]
            got, want = fast(*ivs), plain(*ivs)
            for g, w in zip(got, want, strict=True):
                g, w = iv.mpf(g), iv.mpf(w)
                scale = 1e-12 * max(1.0, float(abs(w).b))
                assert abs(float(g.a) - float(w.a)) <= scale
                assert abs(float(g.b) - float(w.b)) <= scale
            for _ in range(4):
                vals = point(*rng.uniform(box[:, 0], box[:, 1]))
                assert all(float(iv.mpf(g).a) <= v <= float(iv.mpf(g).b)
                           for g, v in zip(got, vals, strict=True))


def test_skew_by_velocity_agrees_and_a_wrong_c_is_still_reported():
    for m in _models():
        assert P.skew_property(m)[0] is True
        # a derived (Christoffel, expanded) C is read off per velocity; the paper's printed
        # C has (q1_dot + q2_dot) factors, so it goes the direct way
        assert (P._skew_by_velocity(m) is not None) == (m.name != "paper_2dof")
    p = planar_arm([1.0, 0.7], [0.3, 0.2])
    q2, dq1 = p.q[1], p.qd[0]
    bad_C = sp.Matrix(p.C) + sp.Matrix([[0, sp.sin(q2) * dq1], [0, 0]])
    bad = EulerLagrangeModel.from_matrices(p.M, bad_C, p.g, p.q, p.qd, ranges=p.ranges)
    assert bad.fingerprint not in P._SLICES  # not read yet
    assert P._skew_by_velocity(bad) is None and P._SLICES[bad.fingerprint][1]
    ok, method = P.skew_property(bad)
    assert ok is False and "Mdot - C - C^T has entry" in method


def test_fingerprint_is_the_same_in_another_process_and_follows_content():
    code = ("from elgain_opt.model.robots import planar_arm; "
            "print(planar_arm([1.0, 0.7, 0.5], [0.3, 0.2, 0.4]).fingerprint)")
    prints = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, env={**os.environ, "PYTHONHASHSEED": seed},
                             ).stdout.strip() for seed in ("1", "2")}
    here = planar_arm([1.0, 0.7, 0.5], [0.3, 0.2, 0.4]).fingerprint
    assert prints == {here}
    assert planar_arm([1.0, 0.7, 0.6], [0.3, 0.2, 0.4]).fingerprint != here
