"""Numeric layer (elgain_opt.numeric.functions): CasADi functions against the SymPy model."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt import EulerLagrangeModel
from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof, paper_2dof_nominal, planar_arm
from elgain_opt.model.urdf import read_chain
from elgain_opt.numeric.cache import clear_cache, find_compiler
from elgain_opt.numeric.functions import NumericModel, ldl_solve, numeric_model

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path_factory.mktemp("elgain_cache")))


BUILTINS = {"paper_2dof": paper_2dof(), "paper_2dof_nominal": paper_2dof_nominal()}
ARM3 = planar_arm([1.2, 0.9, 0.5], [0.6, 0.5, 0.4], rotor_inertias=[0.2, 0.1, 0.05])


def _sympy_terms(model, q, qd):
    subs = {**dict(zip(model.q, map(sp.Float, q), strict=True)),
            **dict(zip(model.qd, map(sp.Float, qd), strict=True))}
    M, C, g = (np.array(m.xreplace(subs).evalf(30), dtype=float) for m in
               (model.M, model.C, model.g))
    return M, C, g.reshape(-1)


def _close(a, b, rtol=1e-12, atol=1e-14):
    """Norm-wise: max |a - b| <= rtol * max |b| + atol."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    return np.max(np.abs(a - b)) <= rtol * np.max(np.abs(b)) + atol


angles = st.lists(st.floats(-np.pi, np.pi), min_size=2, max_size=2)
speeds = st.lists(st.floats(-5, 5), min_size=2, max_size=2)


@pytest.mark.parametrize("name", sorted(BUILTINS))
@given(q=angles, qd=speeds)
def test_builtins_match_sympy(name, q, qd):
    model = BUILTINS[name]
    nm = model.numeric()
    M, C, g = _sympy_terms(model, q, qd)
    assert _close(nm.M(q), M)
    assert _close(nm.C(q, qd), C)
    assert _close(nm.g(q), g)


@st.composite
def arms(draw):
    n = draw(st.integers(1, 3))
    pos = st.floats(0.2, 3.0)
    masses = draw(st.lists(pos, min_size=n, max_size=n))
    lengths = draw(st.lists(st.floats(0.2, 1.5), min_size=n, max_size=n))
    rotors = draw(st.lists(st.floats(0.0, 0.5), min_size=n, max_size=n))
    gravity = draw(st.sampled_from([0.0, 9.81]))
    return planar_arm(masses, lengths, rotor_inertias=rotors, gravity=gravity)


@given(model=arms(), seed=st.integers(0, 2**16))
def test_random_planar_arms_match_sympy(model, seed):
    rng = np.random.default_rng(seed)
    nm = model.numeric()
    for _ in range(2):
        q = rng.uniform(-np.pi, np.pi, model.n)
        qd = rng.normal(size=model.n)
        M, C, g = _sympy_terms(model, q, qd)
        assert _close(nm.M(q), M)
        assert _close(nm.C(q, qd), C)
        assert _close(nm.g(q), g)


@given(model=arms(), seed=st.integers(0, 2**16))
def test_forward_dynamics_inverts_inverse_dynamics(model, seed):
    rng = np.random.default_rng(seed)
    nm = model.numeric()
    q, qd, qdd = (rng.normal(size=(5, model.n)) for _ in range(3))
    tau = nm.inverse_dynamics(q, qd, qdd)
    back = nm.forward_dynamics(q, qd, tau)
    assert np.allclose(back, qdd, rtol=1e-9, atol=1e-9)
    d = rng.normal(size=model.n)
    assert np.allclose(nm.forward_dynamics(q, qd, tau - d, d), qdd, rtol=1e-9, atol=1e-9)


def test_forward_dynamics_solves_the_equation_of_motion():
    nm = ARM3.numeric()
    rng = np.random.default_rng(1)
    q, qd, tau, d = (rng.normal(size=3) for _ in range(4))
    qdd = nm.forward_dynamics(q, qd, tau, d)
    residual = nm.M(q) @ qdd + nm.C(q, qd) @ qd + nm.g(q) - tau - d
    assert np.max(np.abs(residual)) < 1e-12


def test_ldl_solve_matches_numpy():
    A = ca.SX.sym("A", 4, 4)
    b = ca.SX.sym("b", 4)
    f = ca.Function("f", [A, b], [ldl_solve(A, b)])
    rng = np.random.default_rng(0)
    R = rng.normal(size=(4, 4))
    S = R @ R.T + 4 * np.eye(4)
    rhs = rng.normal(size=4)
    assert np.allclose(np.asarray(f(S, rhs)).ravel(), np.linalg.solve(S, rhs), rtol=1e-12)


def _divisions(f: ca.Function) -> int:
    return sum(f.instruction_id(k) == ca.OP_DIV for k in range(f.n_instructions()))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_forward_dynamics_divides_once_per_pivot(n):
    # CasADi rewrites x * (1/d) into x / d whenever it builds or re-traces a graph; ldl_solve's
    # reciprocals must survive that (the Function's cse and a symbolic call of it), or an
    # n-joint solve makes n(n+1)/2 divisions instead of n (n = 2: one reciprocal of det M)
    model = planar_arm([1.0] * n, [0.5] * n, rotor_inertias=[0.1] * n)
    fd = numeric_model(model).fn.forward_dynamics
    assert _divisions(fd) == (1 if n == 2 else n)
    ins = fd.sx_in()
    retraced = ca.Function("g", ins, fd.call(ins), {"cse": True})
    assert _divisions(retraced) == _divisions(fd)
    assert _divisions(numeric_model(model).fn.closed_loop) == _divisions(fd)


def test_batches_equal_single_calls_and_broadcast():
    nm = ARM3.numeric()
    rng = np.random.default_rng(2)
    Q, QD, T = (rng.normal(size=(6, 3)) for _ in range(3))
    Ms = nm.M(Q)
    assert Ms.shape == (6, 3, 3)
    assert nm.C(Q, QD).shape == (6, 3, 3)
    assert nm.g(Q).shape == (6, 3)
    for k in range(6):
        assert np.array_equal(Ms[k], nm.M(Q[k]))
        assert np.array_equal(nm.C(Q, QD)[k], nm.C(Q[k], QD[k]))
    fd = nm.forward_dynamics(Q, QD, T[0])  # one torque vector for every state
    assert fd.shape == (6, 3)
    assert np.allclose(fd[4], nm.forward_dynamics(Q[4], QD[4], T[0]), rtol=1e-14)


def test_parametric_model_matches_with_parameters():
    model = planar_arm([1.0, 2.0], [0.5, 0.7])
    nmp = numeric_model(model, parametric=True)
    assert nmp.parameter_names[:2] == ("m1", "m2")
    q, qd = np.array([0.3, -0.4]), np.array([1.0, 0.5])
    assert np.allclose(nmp.M(q), model.numeric().M(q), rtol=1e-14)
    heavier = model.with_parameters(m2=2.5, l1=0.6)
    p = nmp.p0.copy()
    p[list(nmp.parameter_names).index("m2")] = 2.5
    p[list(nmp.parameter_names).index("l1")] = 0.6
    assert np.allclose(nmp.M(q, p=p), heavier.numeric().M(q), rtol=1e-13)
    assert np.allclose(nmp.forward_dynamics(q, qd, [1, 2], p=p),
                       heavier.numeric().forward_dynamics(q, qd, [1, 2]), rtol=1e-12)
    P = np.vstack([nmp.p0, p])  # a batch of parameter vectors (Monte Carlo)
    both = nmp.g(np.tile(q, (2, 1)), p=P)
    assert np.allclose(both[1], heavier.numeric().g(q), rtol=1e-13)


def test_closed_loop_and_pid_step_follow_the_law():
    nm = paper_2dof().numeric()
    rng = np.random.default_rng(3)
    q, qd, eps, q_d, qd_d, d = (rng.normal(size=2) for _ in range(6))
    kp, ki, alpha = np.array([15.0, 12.0]), np.array([15.0, 9.0]), 34.0
    gains = PIDGains(kp, ki, 2.0, 32.0)
    e, edot = q_d - q, qd_d - qd
    tau = alpha * (ki * eps + kp * e + edot)
    xdot = nm.closed_loop(np.concatenate([q, qd, eps]), q_d, qd_d, gains, d=d)
    assert np.allclose(xdot[:2], qd)
    assert np.allclose(xdot[2:4], nm.forward_dynamics(q, qd, tau, d), rtol=1e-13)
    assert np.allclose(xdot[4:], e)
    tau_k, eps_next = nm.pid_step(q, qd, q_d, qd_d, eps, gains, dt=0.001)
    assert np.allclose(tau_k, tau, rtol=1e-14)
    assert np.allclose(eps_next, eps + 0.001 * e, rtol=1e-14)
    baked = nm.controller_step(gains=(kp, ki, 2.0, 32.0), dt=0.001)
    assert baked.name_in() == ["q", "qd", "q_d", "qd_d", "eps"]
    out = baked(q=q, qd=qd, q_d=q_d, qd_d=qd_d, eps=eps)
    assert np.allclose(np.asarray(out["tau"]).ravel(), tau, rtol=1e-14)
    free = nm.controller_step()
    assert free.name_in() == ["q", "qd", "q_d", "qd_d", "eps", "kp", "ki", "alpha", "dt"]


def test_gains_are_read_and_checked_as_everywhere():
    """The numeric stage takes gains through elgain_opt.gains.as_gains: any form, one check."""
    nm = paper_2dof().numeric()
    x, z = np.zeros(6), [0.0, 0.0]
    ref = nm.closed_loop(x, [0.5, 0.1], z, PIDGains([15, 15], [15, 10], 2, 32))
    for form in ({"kp": 15, "ki": [15, 10], "alpha0": 2, "alpha1": 32}, "15,15,15,10,2,32",
                 (15, [15, 10], 2, 32)):
        assert np.array_equal(nm.closed_loop(x, [0.5, 0.1], z, form), ref)


def test_functions_have_named_io_and_compose_in_casadi_graphs():
    nm = paper_2dof().numeric()
    fd = nm.fn.forward_dynamics
    assert fd.name_in() == ["q", "qd", "tau", "d"] and fd.name_out() == ["qdd"]
    assert nm.fn.closed_loop.name_out() == ["xdot", "tau"]
    for sym in (ca.SX, ca.MX):
        q = sym.sym("q", 2)
        out = fd(q=q, qd=q, tau=q, d=q)["qdd"]
        assert out.shape == (2, 1)
    # inside an integrator: the closed loop from rest towards q_d = (0.5, 0)
    x = ca.MX.sym("x", 6)
    ode = nm.fn.closed_loop(x, ca.DM([0.5, 0.0]), ca.DM.zeros(2), ca.DM.zeros(2),
                            ca.DM([15, 15]), ca.DM([15, 15]), 34.0)[0]
    integ = ca.integrator("cl", "cvodes", {"x": x, "ode": ode}, 0.0, 5.0)
    xf = np.asarray(integ(x0=np.zeros(6))["xf"]).ravel()
    assert abs(xf[0] - 0.5) < 0.05 and abs(xf[1]) < 0.05
    # and mapped over a horizon of states
    many = fd.map(10)
    assert many(np.zeros((2, 10)), np.zeros((2, 10)), np.ones((2, 10)), 0).shape == (2, 10)


BAD = [
    ("M", dict(q=[0.1, 0.2, 0.3]), r"^q: expected a vector of length 2.*received length 3"),
    ("M", dict(q=[np.nan, 0.2]), r"^q: expected finite numbers, received nan at index 0"),
    ("C", dict(q=[0, 0], qd=[0, np.inf]), r"^qd: expected finite numbers, received inf at"),
    ("g", dict(q="abc"), r"^q: expected a vector of 2 numbers"),
    ("forward_dynamics", dict(q=[0, 0], qd=[0, 0], tau=[1]), r"^tau: expected a vector of length"),
    ("forward_dynamics", dict(q=[0, 0], qd=[0, 0], tau=[1, 1], d=[0, np.nan]),
     r"^d: expected finite numbers"),
    ("forward_dynamics", dict(q=np.zeros((3, 2)), qd=np.zeros((4, 2)), tau=[0, 0]),
     r"^batch: expected the same number of states"),
    ("inverse_dynamics", dict(q=np.zeros((3, 3)), qd=[0, 0], qdd=[0, 0]), r"^q: .*shape \(3, 3\)"),
    ("M", dict(q=[0, 0], p=[1.0]), r"^p: expected None"),
]


@pytest.mark.parametrize(("method", "kwargs", "message"), BAD)
def test_bad_input_names_the_argument(method, kwargs, message):
    nm = paper_2dof().numeric()
    with pytest.raises(ValidationError, match=message):
        getattr(nm, method)(**kwargs)


@pytest.mark.parametrize(("gains", "message"), [
    ((15, 15, 34), r"^gains: expected \(kp, ki, alpha0, alpha1\)"),
    (([15, 15, 15], [15] * 3, 2, 32), r"^gains: expected gains for 2 joints"),
    ((15, 15, 2, np.nan), r"^alpha1: expected a finite positive number"),
    ((1, 1, 2, 32), r"^kp\[0\], ki\[0\]: expected K_P\^2 > 2 K_I"),
    (object(), r"^gains: expected"),
])
def test_bad_gains(gains, message):
    nm = paper_2dof().numeric()
    with pytest.raises(ValidationError, match=message):
        nm.closed_loop(np.zeros(6), [0, 0], [0, 0], gains)


def test_bad_dt_and_parametric_without_parameters():
    nm = paper_2dof().numeric()
    with pytest.raises(ValidationError, match=r"^dt: expected a positive"):
        nm.controller_step(dt=-1e-3)
    with pytest.raises(ValidationError, match=r"^parametric: expected a model with physical"):
        numeric_model(paper_2dof(), parametric=True)


def test_cached_by_content():
    clear_cache(disk=False)
    a = numeric_model(paper_2dof())
    assert numeric_model(paper_2dof()) is a  # a fresh but equal model hits the cache
    assert paper_2dof().numeric() is a
    model = planar_arm([1.0], [1.0])
    assert numeric_model(model, parametric=True) is not numeric_model(model)
    clear_cache(disk=False)
    assert numeric_model(paper_2dof()) is not a


def test_chain_models_are_built_by_the_recursions_without_touching_sympy():
    def sympy_terms():
        raise AssertionError("the numeric layer must not build the SymPy terms")

    chain = read_chain(str(EXAMPLES / "planar2.urdf"))
    q, qd = chain.coordinates()
    model = EulerLagrangeModel.from_lazy_terms(
        q, qd, sympy_terms=sympy_terms, chain=chain, content_key="test-hook", name="hook")
    nm = NumericModel(model)
    ref = planar_arm([3.0, 1.5], [1.0, 0.8]).numeric()
    rng = np.random.default_rng(0)
    Q, QD, T = (rng.normal(size=(8, 2)) for _ in range(3))
    np.testing.assert_allclose(nm.forward_dynamics(Q, QD, T), ref.forward_dynamics(Q, QD, T),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(find_compiler() is None, reason="needs a C compiler")
def test_compiled_twin_matches_and_batches():
    nm = ARM3.numeric()
    cm = nm.compiled()
    assert cm is nm.compiled()
    rng = np.random.default_rng(4)
    Q, QD, T = (rng.normal(size=(50, 3)) for _ in range(3))
    assert np.allclose(cm.forward_dynamics(Q, QD, T), nm.forward_dynamics(Q, QD, T),
                       rtol=1e-13, atol=1e-13)
    assert np.allclose(cm.M(Q[0]), nm.M(Q[0]), rtol=1e-14)
    assert np.allclose(cm.C(Q, QD[0]), nm.C(Q, QD[0]), rtol=1e-13, atol=1e-14)
    with pytest.raises(ValidationError, match=r"^q: expected finite"):
        cm.M([np.nan, 0, 0])
    q = ca.MX.sym("q", 3)
    assert cm.fn.g(q).shape == (3, 1)  # usable in MX graphs
