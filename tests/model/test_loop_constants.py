"""Model bounds the closed-loop proof stands on: never below a sampled value, and useful."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

import elgain_opt as eo
from elgain_opt.model.bounds import affine_monomials, affine_vertices, interval_function
from elgain_opt.model.properties import inertia_bounds, loop_constants

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


def _sampled_sympy(model, pts):
    q = list(model.q)
    Ck = [sp.Matrix(model.C).diff(v) for v in model.qd]
    dM = [sp.Matrix(model.M).diff(k) for k in q]
    G = sp.Matrix(model.g).jacobian(q)
    dC = [sp.Matrix(C).diff(k) for C in Ck for k in q]
    f = sp.lambdify(q, [*Ck, *dM, G, *dC, sp.Matrix(model.g)], "numpy")
    n = model.n
    out = np.zeros(5 + n)
    for p in pts:
        vals = [np.asarray(v, float) for v in f(*p)]
        C, M, Gv = vals[:n], vals[n:2 * n], vals[2 * n]
        dCv, g = vals[2 * n + 1:-1], vals[-1].ravel()
        frob = lambda mats: math.sqrt(sum(float(np.sum(m ** 2)) for m in mats))  # noqa: E731
        out[:4] = np.maximum(out[:4], [frob(C), frob(M), frob(dCv), np.linalg.norm(Gv, 2)])
        out[5:] = np.maximum(out[5:], np.abs(g))
    return out


@pytest.mark.parametrize("which", ["paper", "planar3"])
def test_interval_constants_are_never_below_samples(which):
    model = (eo.load_model("paper_2dof") if which == "paper" else
             eo.robots.planar_arm([1, 2, 1], [0.5, 0.4, 0.3], rotor_inertias=[0.1] * 3))
    lc = loop_constants(model)
    pts = model.sample_states(300, seed=1, include_corners=True)
    s = _sampled_sympy(model, pts)
    assert lc.c_star >= s[0] and lc.L_M >= s[1] and lc.L_C >= s[2] and lc.L_g >= s[3]
    assert np.all(np.array(lc.g_joint) >= s[5:])
    # and they are not vacuous: within a factor 2 of the samples on the paper's arm
    if which == "paper":
        assert lc.c_star <= 2 * s[0] and lc.L_M <= 2 * s[1] and lc.L_g <= 2 * s[3]


@pytest.mark.parametrize("urdf", ["arm7.urdf", "planar2.urdf"])
def test_structural_chain_constants_are_never_below_samples(urdf):
    import casadi as ca

    model = eo.load_model(str(ROOT / "examples" / urdf), armature=0.2)
    lc = model.chain.loop_constants() if getattr(model, "chain", None) else None
    if lc is None:  # small chains are SymPy models; their chain is rebuilt from the URDF
        from elgain_opt.model.urdf import read_chain

        lc = read_chain(str(ROOT / "examples" / urdf)).with_armature(0.2).loop_constants()
    n = model.n
    nm = model.numeric()
    q, v = ca.SX.sym("q", n), ca.SX.sym("v", n)
    M, g, C = nm.fn.M(q), nm.fn.g(q), nm.fn.C(q, v)
    Cs = ca.jacobian(ca.vec(C), v)
    F = ca.Function("f", [q, v], [ca.norm_fro(ca.jacobian(ca.vec(M), q)),
                                  ca.norm_fro(ca.jacobian(g, q)), ca.norm_fro(Cs),
                                  ca.norm_fro(ca.jacobian(ca.vec(Cs), q)), ca.fabs(g)])
    rng = np.random.default_rng(0)
    r = model.ranges_float
    mx = np.zeros(4)
    gj = np.zeros(n)
    for _ in range(300):
        a, b, c, d, e = F(rng.uniform(r[:, 0], r[:, 1]), np.zeros(n))
        mx = np.maximum(mx, [float(a), float(b), float(c), float(d)])
        gj = np.maximum(gj, np.asarray(e).ravel())
    assert lc.L_M >= mx[0] and lc.L_g >= mx[1] and lc.c_star >= mx[2] and lc.L_C >= mx[3]
    assert np.all(np.array(lc.g_joint) >= gj - 1e-12)


def test_affine_vertices_contain_the_matrix():
    model = eo.load_model("paper_2dof")
    q = list(model.q)
    box = np.array([[-0.2, 0.9], [-0.3, 0.8]])
    floats, exact = affine_vertices(model.M, q, box)
    A0, monos, mats = affine_monomials(model.M, q)
    f = sp.lambdify(q, monos, "numpy")
    lo = floats.min(axis=0)
    hi = floats.max(axis=0)
    rng = np.random.default_rng(2)
    fM = sp.lambdify(q, model.M, "numpy")
    rec = interval_function(monos, q)
    assert len(exact) == 2 ** len(monos)
    for _ in range(200):
        x = rng.uniform(box[:, 0], box[:, 1])
        Mx = np.array(fM(*x), float)
        assert np.all(Mx >= lo - 1e-12) and np.all(Mx <= hi + 1e-12)
        mu = np.atleast_1d(np.asarray(f(*x), float))
        assert np.allclose(np.array(A0.tolist(), float) +
                           sum(m * np.array(a.tolist(), float) for m, a in zip(mu, mats,
                                                                               strict=True)), Mx)
    assert rec is not None


def test_model_file_in_cartesian_form_gets_a_useful_m_lo(tmp_path):
    """The same 3-link point-mass arm (rotor inertia 0.2) as a model file in Cartesian form
    certifies the m_* that planar_arm certifies (it used to get a vacuous bound below 0)."""
    f = tmp_path / "arm3.toml"
    c = ["cos(q1)", "cos(q1+q2)", "cos(q1+q2+q3)"]
    sn = [x.replace("cos", "sin") for x in c]
    w = ["q1_dot", "(q1_dot+q2_dot)", "(q1_dot+q2_dot+q3_dot)"]
    parts = []
    for k in range(1, 4):  # link k's point mass: |v|^2 = xdot^2 + ydot^2 from x, y
        xd = " + ".join(f"l*{c[i]}*{w[i]}" for i in range(k))
        yd = " + ".join(f"l*{sn[i]}*{w[i]}" for i in range(k))
        parts.append(f"0.5*m*(({xd})**2 + ({yd})**2)")
    kinetic = " + ".join(parts) + " + 0.5*J*(q1_dot**2 + q2_dot**2 + q3_dot**2)"
    f.write_text("\n".join([
        "[model]", 'name = "arm3_xy"', 'coordinates = ["q1", "q2", "q3"]',
        f'kinetic = "{kinetic}"',
        'potential = "-g*m*(3*l*cos(q1) + 2*l*cos(q1+q2) + l*cos(q1+q2+q3))"',
        "[model.parameters]", "m = 1.0", "l = 0.5", "J = 0.2", "g = 9.81", ""]))
    lo, hi = inertia_bounds(eo.load_model(str(f)))
    ref_lo, ref_hi = inertia_bounds(eo.robots.planar_arm([1, 1, 1], [0.5] * 3, com=[0.5] * 3,
                                                         inertias=[0] * 3,
                                                         rotor_inertias=[0.2] * 3))
    assert lo.certified and lo.value > 0.2
    assert lo.value == pytest.approx(ref_lo.value, rel=1e-6)
    assert hi.value == pytest.approx(ref_hi.value, rel=1e-6)


def test_vacuous_m_lo_says_so():
    from elgain_opt.model.properties import VACUOUS_M_LO

    assert "could not be proved positive" in VACUOUS_M_LO


@pytest.mark.parametrize("which", ["paper", "planar4"])
def test_distinct_entries_give_the_constants_of_every_entry(which):
    """LoopConstantsEvaluator bounds each distinct entry (up to sign) once, weighted by its
    count: the same constants as bounding every entry of the lists (one box, no split)."""
    from mpmath import iv

    from elgain_opt.model.properties import LoopConstantsEvaluator

    model = (eo.load_model("paper_2dof") if which == "paper" else
             eo.robots.planar_arm([1, 2, 1, 0.5], [0.5, 0.4, 0.3, 0.2],
                                  rotor_inertias=[0.1] * 4))
    q = list(model.q)
    Ck = [sp.Matrix(model.C).diff(v) for v in model.qd]
    lists = {"c_star": [e for C in Ck for e in C],
             "L_M": [e for k in q for e in sp.Matrix(model.M).diff(k)],
             "L_C": [e for C in Ck for k in q for e in C.diff(k)],
             "L_g": list(sp.Matrix(model.g).jacobian(q))}
    box = model.ranges_float
    args = [iv.mpf([float(lo), float(hi)]) for lo, hi in box]
    lc = LoopConstantsEvaluator(model, splits=1)(box)
    for name, exprs in lists.items():
        vals = interval_function(exprs, q)(*args)
        mags = [float(abs(v).b) if hasattr(v, "b") else abs(float(v)) for v in vals]
        full = math.sqrt(sum(m * m for m in mags))
        assert getattr(lc, name) == pytest.approx(full, rel=1e-9)
        assert getattr(lc, name) >= full * (1 - 1e-12)


def test_coriolis_slices_read_off_the_terms_equal_the_derivatives():
    """The slices read off C's coefficient * qd_k terms equal SymPy's dC/dqd_k (planar arm:
    read off; the paper's model: differentiated), and a C not of that form falls back."""
    from elgain_opt.model.properties import _linear_slices, coriolis_slices

    for model in (eo.robots.planar_arm([1, 2, 1], [0.5, 0.4, 0.3], rotor_inertias=[0.1] * 3),
                  eo.load_model("paper_2dof")):
        got = coriolis_slices(model)
        want = [model.C.diff(v) for v in model.qd]
        assert all(sp.expand(a - b) == sp.zeros(*a.shape) for a, b in zip(got, want,
                                                                         strict=True))
    planar = eo.robots.planar_arm([1, 2, 1], [0.5, 0.4, 0.3], rotor_inertias=[0.1] * 3)
    assert _linear_slices(sp.ImmutableMatrix(planar.C), list(planar.qd)) is not None
    q, qd = sp.symbols("q1 q2"), sp.symbols("qd1 qd2")
    for C in (sp.ImmutableMatrix([[qd[0] ** 2, 0], [0, 0]]),          # not linear
              sp.ImmutableMatrix([[qd[0] * qd[1], 0], [0, 0]]),       # coefficient has qd
              sp.ImmutableMatrix([[sp.sin(q[0]), 0], [0, 0]])):       # no qd at all
        assert _linear_slices(C, list(qd)) is None
