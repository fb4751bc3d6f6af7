"""Long chains as loops of joint steps (elgain_opt.numeric.chain_loops) and the recursions they
are made of: the same dynamics as the unrolled graphs, and generated C verified at 40 digits."""

from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from elgain_opt.model.chain import Body, Joint, SerialChain, chain_model
from elgain_opt.numeric.c_code import codegen
from elgain_opt.numeric.cache import find_compiler
from elgain_opt.numeric.chain_loops import LOOP_MIN_JOINTS, ChainLoops
from elgain_opt.numeric.functions import NumericModel, ldl_solve
from elgain_opt.numeric.recursions import ChainDynamics

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "model"))
from test_chain import random_chain

NAMES = ("M", "C", "g", "forward_dynamics", "inverse_dynamics", "closed_loop")


def _inputs(f: ca.Function, rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.normal(size=f.sparsity_in(i).shape) for i in range(f.n_in())]


@given(seed=st.integers(0, 10_000), n=st.integers(1, 6))
@settings(max_examples=10)
def test_loops_equal_the_unrolled_functions(seed, n):
    chain = random_chain(seed, n).with_armature(list(np.linspace(0.0, 0.2, n)))
    loops = ChainLoops(chain).functions()
    unrolled = NumericModel(chain_model(chain, lazy=True)).fn.as_dict()
    rng = np.random.default_rng(seed)
    for name in NAMES:
        f, g = loops[name], unrolled[name]
        assert f.name_in() == g.name_in() and f.name_out() == g.name_out()
        for _ in range(2):
            args = _inputs(f, rng)
            for a, b in zip(f.call(args), g.call(args)):
                a, b = np.array(a), np.array(b)
                assert a.shape == b.shape
                assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b))), name


@given(seed=st.integers(0, 10_000), n=st.integers(1, 7))
@settings(max_examples=10)
def test_articulated_body_algorithm_solves_the_equation_of_motion(seed, n):
    chain = random_chain(seed, n).with_armature(list(np.linspace(0.05, 0.3, n)))
    dyn = ChainDynamics(chain)
    q, qd, tau = (ca.SX.sym(s, n) for s in ("q", "qd", "tau"))
    f = ca.Function("f", [q, qd, tau], [dyn.forward_dynamics(q, qd, tau),
                                        ldl_solve(dyn.mass_matrix(q), tau - dyn.bias(q, qd))])
    rng = np.random.default_rng(seed)
    for _ in range(3):
        aba, crba = (np.array(o) for o in f(rng.uniform(-3, 3, n), rng.normal(size=n),
                                            rng.normal(size=n) * 5))
        assert np.max(np.abs(aba - crba)) <= 1e-11 * max(1.0, np.max(np.abs(crba)))


def _aba_pair(chain: SerialChain) -> ca.Function:
    """The loops' joint-axis ABA and ChainDynamics' world-axes ABA, side by side."""
    n = chain.n
    q, qd, tau = (ca.MX.sym(s, n) for s in ("q", "qd", "tau"))
    loops = ca.Function("f", [q, qd, tau], [ChainLoops(chain).forward_dynamics(q, qd, tau)])
    dyn = ChainDynamics(chain)
    q, qd, tau = (ca.SX.sym(s, n) for s in ("q", "qd", "tau"))
    world = ca.Function("g", [q, qd, tau], [dyn.forward_dynamics(q, qd, tau)])
    return lambda *args: (np.array(loops(*args)), np.array(world(*args)))


@given(seed=st.integers(0, 10_000), n=st.integers(1, 8), aligned=st.booleans(),
       armature=st.booleans())
@settings(max_examples=20, deadline=None)
def test_the_joint_axis_frames_give_the_world_axes_forward_dynamics(seed, n, aligned, armature):
    # aligned chains have parallel, perpendicular and intersecting axes: the convention's
    # degenerate cases; armature 0 takes the steps with I^a's S row and column exact zeros
    chain = random_chain(seed, n, aligned=aligned)
    if armature:
        chain = chain.with_armature(list(np.linspace(0.3, 0.0, n)))
    f = _aba_pair(chain)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        a, b = f(rng.uniform(-3, 3, n), rng.normal(size=n), rng.normal(size=n) * 5)
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))


def test_ill_conditioned_joints_take_general_steps_and_keep_the_digits():
    # axes parallel but for 1e-7 rad (a URDF's rounded rpy), and skew by 1e-3 rad 0.2 m apart:
    # the convention's origins would be kilometres or metres away (digits lost), or its frames
    # off by the rounding of a near-zero cross product
    tilt = [0.0, 1e-7, 0.0, 1e-3, 0.4, 0.0]
    joints, bodies = [], []
    for i, t in enumerate(tilt):
        joints.append(Joint.create(f"j{i}", "prismatic" if i == 2 else "revolute", [0, 0, 1],
                                   rotation=Rotation.from_euler("x", t).as_matrix(),
                                   translation=[0.2, 0.05 * i, 0.1], effort=10.0, lower=-2.0,
                                   upper=2.0))
        bodies.append(Body.create(f"b{i}", 1.0 + 0.3 * i, [0.1, 0.02, -0.03],
                                  np.diag([0.02, 0.03, 0.04]) + 0.004))
    chain = SerialChain(name="tilted", joints=tuple(joints), bodies=tuple(bodies))
    loops = ChainLoops(chain)
    assert not all(loops._axis_dh) and any(loops._axis_dh)
    f = _aba_pair(chain)
    rng = np.random.default_rng(5)
    for _ in range(5):
        a, b = f(rng.uniform(-3, 3, 6), rng.normal(size=6), rng.normal(size=6) * 5)
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))


def test_chain_models_from_the_threshold_on_are_generated_as_loops():
    short = NumericModel(chain_model(random_chain(3, LOOP_MIN_JOINTS - 1), lazy=True))
    long = NumericModel(chain_model(random_chain(3, LOOP_MIN_JOINTS), lazy=True))
    assert short.codegen_functions() is short.fn
    fns = long.codegen_functions().as_dict()
    assert all(not f.is_a("SXFunction") for f in fns.values())
    assert long._fn is None  # the unrolled graphs were not needed for it


@pytest.mark.skipif(find_compiler() is None, reason="needs a C compiler")
def test_a_long_chain_generates_compiles_and_matches_the_reference(tmp_path, monkeypatch):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    chain = random_chain(11, LOOP_MIN_JOINTS + 2).with_armature([0.1] * (LOOP_MIN_JOINTS + 2))
    model = chain_model(chain, lazy=True)
    result = codegen(model, tmp_path / "cg", gains=(15, 10, 2, 28), dt=1e-3, states=3)
    assert result.compiled and result.example_ran, result.notes
    assert result.verified and result.max_error <= 1e-12, result.errors
    assert result.verified_against.startswith("compiled C vs the chain's Jacobian formula")
    source = (tmp_path / "cg" / f"{result.prefix}_casadi.c").read_text()
    assert "chain_axis_in_rev" in source and "chain_column_step_rev" in source
