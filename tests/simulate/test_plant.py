"""Plant families (elgain_opt.simulate.plant): the chain family reproduces the model, payloads
fold exactly, inertia bounds contain every member."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.chain import chain_model
from elgain_opt.model.urdf import load_urdf, read_chain
from elgain_opt.simulate.horizon import simulate
from elgain_opt.simulate.montecarlo import paper_arm_physical
from elgain_opt.simulate.plant import ParameterKind, Plant, PlantKind

ARM7 = "examples/arm7.urdf"
ARMATURE = [0.6, 0.6, 0.3, 0.3, 0.15, 0.1, 0.1]
CHAIN = read_chain(ARM7).with_armature(ARMATURE)
MODEL = load_urdf(ARM7, armature=ARMATURE)
PLANT = Plant.of_chain(CHAIN, MODEL)
GAINS = PIDGains([20.0] * 7, [40.0] * 7, 1.0, 20.0)
REF = ["0.4*sin(0.5*t)", "0.6 + 0.3*sin(0.4*t)", "0.3*sin(0.5*t)", "-1.0 + 0.3*sin(0.6*t)",
       "0.3*sin(0.7*t)", "0.5 + 0.2*sin(0.8*t)", "0.5*sin(t)"]
RNG = np.random.default_rng(0)
Q = RNG.uniform(-1, 1, (5, 7))
QD = RNG.normal(size=(5, 7))


def _eval(fn, *args):
    return np.array(fn(*args)).astype(float)


def test_chain_family_at_its_nominal_parameters_is_the_model():
    fn = PLANT.functions()
    nm = MODEL.numeric()
    for q, qd in zip(Q, QD):
        assert np.allclose(_eval(fn.M, q, PLANT.p0), nm.M(q), rtol=1e-13, atol=1e-13)
        assert np.allclose(_eval(fn.C, q, qd, PLANT.p0), nm.C(q, qd), rtol=1e-12, atol=1e-12)
        assert np.allclose(_eval(fn.g, q, PLANT.p0).ravel(), nm.g(q), rtol=1e-12, atol=1e-12)
    assert {g.kind for g in PLANT.groups} == {ParameterKind.MASS, ParameterKind.COM,
                                               ParameterKind.INERTIA, ParameterKind.LENGTH,
                                               ParameterKind.ARMATURE}


@settings(max_examples=4, deadline=None)
@given(mass=st.floats(0.1, 5.0), link=st.sampled_from(["tool0", "flange", "link7", "link4"]),
       off=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)))
def test_a_folded_payload_is_the_chain_carrying_it(mass, link, off):
    site = PLANT.payload_site(link, off)
    row = PLANT.with_payload(PLANT.p0[None], np.array([mass]), site)[0]
    exact = chain_model(CHAIN.with_payload(mass, link, off)).numeric()
    fn = PLANT.functions()
    for q in Q[:2]:
        assert np.allclose(_eval(fn.M, q, row), exact.M(q), rtol=1e-12, atol=1e-12)
        assert np.allclose(_eval(fn.g, q, row).ravel(), exact.g(q), rtol=1e-12, atol=1e-10)


def test_fixed_links_are_followed_to_their_body():
    # tool0 sits 0.045 + 0.07 m along link7's z, through flange (rotated by pi/4 about z)
    body, pos = CHAIN.payload_site("tool0", (0.0, 0.0, 0.0))
    assert body == 6 and [float(v) for v in pos] == pytest.approx([0, 0, 0.115])
    _, pos = CHAIN.payload_site("flange", (0.1, 0.0, 0.0))
    assert [float(v) for v in pos] == pytest.approx([0.1 / np.sqrt(2), 0.1 / np.sqrt(2), 0.045])
    assert CHAIN.link_names()[-1] == "tool0"


def test_payload_site_errors_name_the_field():
    with pytest.raises(ValidationError, match=r"^spec\.uncertainty\.payload_link: expected a "
                                              r"link moved by the chain's joints \(one of "
                                              r"link1, .*tool0\), received gripper"):
        PLANT.payload_site("gripper", (0, 0, 0), prefix="spec.uncertainty.payload")
    with pytest.raises(ValidationError, match=r"^spec\.uncertainty\.payload_com: expected an "
                                              r"offset \[x, 0, z\]"):
        Plant.of_model(paper_arm_physical()).payload_site("tip", (0, 0.1, 0),
                                                         prefix="spec.uncertainty.payload")


def test_planar_payload_at_the_tip_is_a_heavier_last_link():
    plant = Plant.of_model(paper_arm_physical())
    site = plant.payload_site(None, (0, 0, 0))
    assert site.link == "tip" and site.tip
    row = plant.with_payload(plant.p0[None], np.array([2.0]), site)[0]
    names = list(plant.parameter_names)
    m2, c2, i2 = (row[names.index(k)] for k in ("m2", "c2", "I2"))
    # 2 kg rod (c = 0.6, I = 0.24) + 2 kg at l2 = 1.2: m 4, c 0.9, I = 0.24 + 2 0.3^2 * 2
    assert (m2, c2, i2) == pytest.approx((4.0, 0.9, 0.24 + 2 * 2 * 0.3**2))
    assert plant.kind is PlantKind.SYMBOLIC


def test_inertia_bounds_contain_every_member():
    rows = PLANT.p0 * (1 + RNG.uniform(-0.2, 0.2, (6, PLANT.p0.size)))
    ib = PLANT.inertia_bounds(rows)
    assert ib.certified
    fn = PLANT.functions()
    for row in rows:
        for q in Q:
            eig = np.linalg.eigvalsh(_eval(fn.M, q, row))
            assert ib.lo <= eig[0] and eig[-1] <= ib.hi


def test_a_chain_run_at_p0_equals_the_model_run():
    a = simulate(MODEL, GAINS, REF, 0.2, 1e-3, noise_std=0.01, seed=1, bounds=False)
    b = simulate(MODEL, GAINS, REF, 0.2, 1e-3, noise_std=0.01, seed=1, bounds=False,
                 plant=PLANT)
    assert np.allclose(a.q, b.q, rtol=0, atol=1e-12)
    assert b.settings["parameters"]["link7.mass"] == pytest.approx(0.7)  # link7 + flange
