import numpy as np
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt import EulerLagrangeModel
from elgain_opt.model.properties import check, inertia_bounds, inertia_vertices
from elgain_opt.model.robots import paper_2dof, planar_arm


def _true_extremes_paper(points=200001):
    q2 = np.linspace(-np.pi, np.pi, points)
    c = np.cos(q2)
    M = np.empty((points, 2, 2))
    M[:, 0, 0] = 7.96 + 2.4 * c
    M[:, 0, 1] = M[:, 1, 0] = 0.96 + 1.2 * c
    M[:, 1, 1] = 5.96
    eig = np.linalg.eigvalsh(M)
    return eig[:, 0].min(), eig[:, 1].max()


def test_paper_inertia_bounds_are_exact_and_contain_true_extremes():
    lo, hi = inertia_bounds(paper_2dof())
    tmin, tmax = _true_extremes_paper()
    assert lo.certified and hi.certified
    assert lo.value <= tmin and hi.value >= tmax
    assert tmin - lo.value < 1e-9 and hi.value - tmax < 1e-9  # exact: M affine in cos q2


def test_paper_coriolis_and_gravity_bounds_are_sound():
    report = check(paper_2dof(), lyapunov=False)
    rng = np.random.default_rng(3)
    q2 = rng.uniform(-np.pi, np.pi, 4000)
    x = rng.standard_normal((4000, 2))
    y = rng.standard_normal((4000, 2))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    s = np.sin(q2)
    Cxy = np.stack([-1.2 * s * x[:, 1] * y[:, 0] - 1.2 * s * (x[:, 0] + x[:, 1]) * y[:, 1],
                    1.2 * s * x[:, 0] * y[:, 0]], axis=1)
    assert np.linalg.norm(Cxy, axis=1).max() <= report.coriolis.value
    assert report.coriolis.estimate <= report.coriolis.value
    q = rng.uniform(-np.pi, np.pi, (4000, 2))
    g = np.stack([11.77 * np.sin(q.sum(1)) + 19.62 * np.sin(q[:, 0]), 11.77 * np.sin(q.sum(1))], 1)
    assert np.linalg.norm(g, axis=1).max() <= report.gravity.value
    assert report.gravity.value <= np.hypot(19.62 + 11.77, 11.77) + 1e-9


def test_paper_inertia_vertices_are_cos_q2_extremes():
    verts = inertia_vertices(paper_2dof())
    assert verts.shape == (2, 2, 2)
    expected = {(7.96 - 2.4, 0.96 - 1.2), (7.96 + 2.4, 0.96 + 1.2)}
    got = {(round(v[0, 0], 12), round(v[0, 1], 12)) for v in verts}
    assert got == {(round(a, 12), round(b, 12)) for a, b in expected}
    exact = inertia_vertices(paper_2dof(), exact=True)
    assert all(isinstance(e, sp.Rational) for v in exact for e in v)


def test_prismatic_model_uses_interval_arithmetic():
    q1, q2, v1, v2 = sp.symbols("q1 q2 q1_dot q2_dot", real=True)
    model = EulerLagrangeModel.from_energies(
        sp.Rational(1, 2) * (1 + q2**2) * v1**2 + v2**2, q2, [q1, q2], [v1, v2],
        ranges={"q2": [0.5, 2.0]})
    lo, hi = inertia_bounds(model)
    assert lo.certified and "interval" in lo.method
    # exact extremes: M = diag(1 + q2^2, 2) -> lambda_min = 1.25, lambda_max = 5
    assert 1.25 - 1e-3 * 1.25 - 1e-9 <= lo.value <= 1.25
    assert 5.0 <= hi.value <= 5.0 * (1 + 1e-3) + 1e-9


@given(st.lists(st.floats(0.2, 5.0), min_size=3, max_size=3),
       st.lists(st.floats(0.3, 1.5), min_size=3, max_size=3))
def test_three_link_bounds_contain_sampled_eigenvalues(ms, ls):
    arm = planar_arm(ms, ls, rotor_inertias=[0.1, 0.1, 0.1])
    lo, hi = inertia_bounds(arm, samples=300)
    pts = arm.sample_states(3000, seed=11)
    eig = np.linalg.eigvalsh(arm._lambdified("M")(pts))
    assert lo.certified and hi.certified
    assert lo.value <= eig[:, 0].min() and hi.value >= eig[:, -1].max()
    assert lo.value > 0


def test_report_keys_and_summary():
    report = check(paper_2dof())
    d = report.to_dict()
    for key in ("n", "symmetric", "skew_symmetric", "inertia_bounds", "coriolis_bound",
                "gravity_bound", "lyapunov_identity"):
        assert key in d
    assert d["skew_symmetric"] is True and d["lyapunov_identity"] is True
    assert report.ok
    text = report.summary()
    assert "certified" in text and "Mdot = C + C^T" in text


def test_sampling_only_bounds_say_so(monkeypatch):
    import elgain_opt.model.properties as props

    monkeypatch.setattr(props, "INTERVAL_MAX_OPS", 0)
    q1, v1 = sp.symbols("q1 q1_dot", real=True)
    model = EulerLagrangeModel.from_energies((2 + q1**2) * v1**2, 0, [q1], [v1],
                                             ranges={"q1": [0, 1]})
    lo, _ = props.inertia_bounds(model)
    assert not lo.certified and "not a proof" in lo.method
    assert not props.check(model, lyapunov=False).ok


def test_one_box_is_one_box():
    """A pendulum's g^* is proved on the first box: the report says "1 box", not "1 boxes"."""
    q, qd = sp.symbols("q1 q1_dot", real=True)
    pend = EulerLagrangeModel.from_energies(qd**2, sp.Rational(981, 100) * (1 - sp.cos(q)),
                                            [q], [qd], name="pendulum")
    report = check(pend, lyapunov=False)
    assert report.gravity.method == "interval arithmetic over 1 box"
    assert "1 boxes" not in report.summary()


def test_inertia_bounds_are_computed_once_per_model_object(monkeypatch):
    """The design and its certificate both ask; the second answer is the first, a caller's
    edit of the vertices does not reach the memo, and a new model computes its own."""
    import elgain_opt.model.properties as props

    calls = []
    real = props._inertia_bounds
    monkeypatch.setattr(props, "_inertia_bounds", lambda *a: calls.append(1) or real(*a))
    m = paper_2dof()
    first = inertia_bounds(m)
    assert inertia_bounds(m) == first and len(calls) == 1
    inertia_bounds(m, samples=500)  # other arguments: computed
    assert len(calls) == 2
    v = inertia_vertices(m)
    v[0, 0, 0] = -1.0
    assert inertia_vertices(m)[0, 0, 0] != -1.0
    inertia_bounds(planar_arm([1.0, 2.0], [1.0, 1.0]))  # another model: its own
    assert len(calls) == 3
    assert inertia_bounds(paper_2dof()) == first and len(calls) == 4  # per object
