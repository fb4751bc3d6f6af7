import pytest
import sympy as sp

from elgain_opt import EulerLagrangeModel
from elgain_opt.model.lyapunov import lyapunov_objects, verify_lyapunov_identity
from elgain_opt.model.robots import paper_2dof, planar_arm


@pytest.mark.parametrize("model", [
    paper_2dof(),
    planar_arm([1.0, 2.0], [1.0, 0.8], rotor_inertias=[0.5, 0.2]),
    planar_arm([1.0, 0.7, 0.4], [0.9, 0.6, 0.3]),
], ids=["paper_2dof", "planar2", "planar3"])
def test_lyapunov_identities_are_proved(model):
    result = verify_lyapunov_identity(model)
    assert result.holds, result.summary()
    assert set(result.verdicts) == {"p49_eq_410", "s_eq_h_plus_qd", "closed_loop_413",
                                    "vdot_eq_417", "t_eq_hth_plus_d"}


def test_vdot_identity_fails_without_skew_property():
    """The proof is not vacuous: a C breaking Mdot = C + C^T breaks (4.17)."""
    p = paper_2dof()
    wrong = sp.Matrix(p.C)
    wrong[0, 1] = 0
    model = EulerLagrangeModel.from_matrices(p.M, wrong, p.g, p.q, p.qd)
    result = verify_lyapunov_identity(model)
    assert not result.verdicts["vdot_eq_417"].proved
    assert result.verdicts["p49_eq_410"].proved
    assert not result.holds


def test_objects_have_paper_shapes_and_T_block():
    L = lyapunov_objects(paper_2dof())
    assert L.P.shape == (6, 6) and L.T.shape == (6, 6) and L.x.shape == (6, 1)
    kp1, ki1 = L.kp[0], L.ki[0]
    assert L.T[0, 0] == 2 * ki1**2 and L.T[2, 2] == 2 * (L.kp[0] ** 2 - ki1)
    assert L.T[4, 4] == 2 and L.T[0, 2] == ki1 * kp1
    assert (L.P - L.P.T) == sp.zeros(6, 6)


def test_summary_lists_each_identity():
    text = verify_lyapunov_identity(paper_2dof()).summary()
    assert "(4.17)" in text and "(4.10)" in text and "T = H^T H + D" in text
