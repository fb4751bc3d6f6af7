"""The compiled twin's native library (elgain_opt.numeric.native): one-state calls through
its extension module equal the CasADi Functions, and anything unusual goes the validating way."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof, planar_arm
from elgain_opt.model.urdf import load_urdf
from elgain_opt.numeric.cache import find_compiler
from elgain_opt.numeric.functions import numeric_model
from elgain_opt.numeric.native import python_headers

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="needs a C compiler")
needs_headers = pytest.mark.skipif(python_headers() is None,
                                   reason="needs Python's and numpy's C headers")


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path_factory.mktemp("elgain_cache")))


MODELS = {
    "paper_2dof": paper_2dof,
    "planar_1link": lambda: planar_arm([1.0], [0.5], rotor_inertias=[0.1]),
    "arm7_urdf": lambda: load_urdf(EXAMPLES / "arm7.urdf", armature=0.1),
}


def _states(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return tuple(rng.normal(size=n) for _ in range(5))


@pytest.fixture(scope="module", params=sorted(MODELS))
def pair(request, tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("ELGAIN_CACHE_DIR", str(tmp_path_factory.mktemp("twin_cache")))
    try:
        nm = MODELS[request.param]().numeric()
        return nm, nm.compiled()
    finally:
        mp.undo()


@needs_headers
def test_one_state_calls_equal_the_casadi_functions(pair):
    nm, cm = pair
    assert cm._fast is not None  # the extension module answers these calls
    n = nm.n
    gains = PIDGains(np.full(n, 15.0), np.full(n, 10.0), 2.0, 30.0)
    for seed in range(4):
        q, qd, tau, qdd, eps = _states(n, seed)
        pairs = [
            (cm.M(q), nm.M(q)),
            (cm.C(q, qd), nm.C(q, qd)),
            (cm.g(q), nm.g(q)),
            (cm.forward_dynamics(q, qd, tau), nm.forward_dynamics(q, qd, tau)),
            (cm.forward_dynamics(q, qd, tau, d=qdd), nm.forward_dynamics(q, qd, tau, d=qdd)),
            (cm.inverse_dynamics(q, qd, qdd), nm.inverse_dynamics(q, qd, qdd)),
            *zip(cm.pid_step(q, qd, qdd, tau, eps, gains, 1e-3),
                 nm.pid_step(q, qd, qdd, tau, eps, gains, 1e-3), strict=True),
        ]
        for fast, ref in pairs:
            assert fast.shape == ref.shape and fast.dtype == np.float64
            assert fast.flags.c_contiguous
            np.testing.assert_allclose(fast, ref, rtol=1e-13, atol=1e-13)


@needs_headers
def test_one_state_results_are_fresh_arrays(pair):
    _, cm = pair
    q = np.linspace(-1, 1, cm.n)
    a, b = cm.M(q), cm.M(q)
    assert a is not b and not np.shares_memory(a, b)
    a[...] = 0
    assert np.any(cm.M(q) != 0)


@needs_headers
def test_the_extension_declines_what_it_does_not_check():
    cm = paper_2dof().numeric().compiled()
    fast, z = cm._fast, np.zeros(2)
    ok = fast.forward_dynamics(z, z, z, None, None)
    assert ok is not None and ok.shape == (2,)
    declined = [
        ([0.0, 0.0], z, z, None, None),                   # a list
        (z.astype(np.float32), z, z, None, None),         # another dtype
        (np.zeros(3), z, z, None, None),                  # a wrong length
        (np.zeros((1, 2)), z, z, None, None),             # a batch
        (np.array([0.0, np.nan]), z, z, None, None),      # NaN
        (z, z, np.array([np.inf, 0.0]), None, None),      # inf
        (np.zeros(4)[::2], z, z, None, None),             # not contiguous
        (z, z, z, np.array([0.0, np.nan]), None),         # a bad d
        (z, z, z, None, z),                               # p for a non-parametric model
        (z, z, z),                                        # too few arguments
    ]
    for args in declined:
        assert fast.forward_dynamics(*args) is None, args
    gains = (z + 15, z + 15, 34.0)
    assert fast.pid_step(z, z, z, z, z, *gains, 1e-3, None) is not None
    for dt in (0.0, -1e-3, float("nan"), "0.001", None):
        assert fast.pid_step(z, z, z, z, z, *gains, dt, None) is None, dt


BAD = [
    ("M", dict(q=[0.0]), r"^q: expected a vector of length 2"),
    ("M", dict(q=[0.0, np.nan]), r"^q: expected finite numbers"),
    ("forward_dynamics", dict(q=[0, 0], qd=[0, 0], tau=[1, 1], d=[0, np.nan]),
     r"^d: expected finite numbers"),
    ("forward_dynamics", dict(q=np.zeros(2), qd=np.zeros(2), tau=np.array([1.0, np.inf])),
     r"^tau: expected finite numbers"),
    ("inverse_dynamics", dict(q=np.zeros((3, 3)), qd=[0, 0], qdd=[0, 0]),
     r"^q: .*shape \(3, 3\)"),
    ("g", dict(q=np.zeros(2), p=[1.0]), r"^p: expected None"),
]


@pytest.mark.parametrize(("method", "kwargs", "message"), BAD)
def test_bad_input_is_rejected_with_the_same_messages(method, kwargs, message):
    nm = paper_2dof().numeric()
    for model in (nm, nm.compiled()):
        with pytest.raises(ValidationError, match=message):
            getattr(model, method)(**kwargs)


def test_lists_batches_and_bad_gains_take_the_general_path():
    nm = paper_2dof().numeric()
    cm = nm.compiled()
    rng = np.random.default_rng(1)
    Q, QD, T = (rng.normal(size=(6, 2)) for _ in range(3))
    np.testing.assert_allclose(cm.forward_dynamics(Q[0].tolist(), QD[0], T[0]),
                               nm.forward_dynamics(Q[0], QD[0], T[0]), rtol=1e-13)
    batch = cm.forward_dynamics(Q, QD, T)
    np.testing.assert_allclose(batch, np.array([cm.forward_dynamics(*r) for r in zip(Q, QD, T)]),
                               rtol=1e-15, atol=0)
    for model in (nm, cm):  # the same messages either way
        with pytest.raises(ValidationError, match=r"^gains: expected \(kp, ki, alpha0, alpha1"):
            model.pid_step(Q[0], QD[0], Q[1], QD[1], T[0], ([1, 2, 3], 1, 1), 1e-3)
        with pytest.raises(ValidationError, match=r"^dt: expected a positive"):
            model.pid_step(Q[0], QD[0], Q[1], QD[1], T[0], (15, 15, 2, 32), -1e-3)


def test_parametric_twin_defaults_to_the_models_parameters():
    model = planar_arm([1.0, 0.7], [0.5, 0.4], rotor_inertias=[0.1, 0.1])
    pm = numeric_model(model, parametric=True)
    cm = pm.compiled()
    q, qd, tau, _, _ = _states(2, 3)
    np.testing.assert_allclose(cm.forward_dynamics(q, qd, tau), pm.forward_dynamics(q, qd, tau),
                               rtol=1e-13)
    p = pm.p0 * 1.1
    np.testing.assert_allclose(cm.M(q, p=p), pm.M(q, p=p), rtol=1e-13)
    assert not np.allclose(cm.M(q, p=p), cm.M(q))
