"""certify(): every claimed margin recomputed from the gains alone, and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from elgain_opt import CertificateFailed, PIDGains, ValidationError, certify, robots
from elgain_opt.certify.joint_blocks import dense_P, dense_T
from elgain_opt.cli import main

# The paper's Table 1, last row (alpha0 = 2, K_P = K_I = 15 I_2), for comparison only.
PAPER_TABLE1_MEASURE = {4: 0.4359, 8: 0.3082, 16: 0.2180, 32: 0.1541}


def _dense_dissipation(g: PIDGains, rho: float) -> np.ndarray:
    """The (x, w) LMI of (4.24) written densely from the printed matrices (state eps, e, edot)."""
    n = g.n
    KP, KI, eye = np.diag(g.kp), np.diag(g.ki), np.eye(n)
    H = np.hstack([KI, KP, eye])
    D = np.diag(np.concatenate([g.ki ** 2, g.kp ** 2 - 2 * g.ki, np.ones(n)]))
    top = g.alpha * (H.T @ H + D) - g.alpha1 * rho * np.eye(3 * n)
    return np.block([[top, -H.T], [-H, eye / g.alpha0]])


def _others_hold(c) -> bool:
    """Every check holds apart from the closed-loop certificate (not computed without model)."""
    return not [f for f in c.failures() if not f.startswith("closed-loop certificate not")]


@pytest.mark.parametrize("alpha1", [4, 8, 16, 32])
def test_table1_last_row_is_reproduced(alpha1):
    c = certify(PIDGains([15, 15], [15, 15], 2, alpha1))
    assert round(c.paper_measure, 4) == PAPER_TABLE1_MEASURE[alpha1]
    assert c.exact_verified and _others_hold(c)
    # without a model nothing says the loop stays bounded: the certificate does not hold
    assert c.closed_loop is None and not c.holds
    assert c.lmi["status"] == "optimal"


def test_every_claimed_margin_recomputed_from_the_gains():
    g = PIDGains([15, 9, 30], [15, 20, 100], 2.5, 12)
    c = certify(g)
    T = dense_T(g.kp, g.ki)  # T as printed in Theorem 2, 3n x 3n
    lam = np.linalg.eigvalsh(T)[0]
    assert abs(c.lambda_min_T - lam) < 1e-10 * np.abs(T).max()
    lo, hi = c.lambda_min_T_interval
    assert lo <= lam + 1e-12 and hi >= lam - 1e-12 and hi - lo < 1e-9
    assert np.linalg.eigvalsh(T - lo * np.eye(9))[0] > -1e-9  # the certified lower bound holds
    assert c.paper_measure == pytest.approx(math.sqrt(1 / (g.alpha1 * lam)), rel=1e-12)
    assert c.linf_gain == pytest.approx(math.sqrt(3 / g.alpha0) * c.paper_measure, rel=1e-12)
    eta = min(np.min(g.ki ** 2), np.min(g.kp ** 2 - 2 * g.ki), 1.0)
    assert c.eta == eta and c.iss_if_w_external and c.iss
    # (a) the SDP value against numpy
    assert abs(c.lmi["lambda"] - lam) < 1e-6
    assert c.lmi["certified_lower"] <= lam
    # (b) the dissipation LMI: its rate is lambda_min(T + alpha0/alpha1 D) >= lambda_min(T)
    D = np.diag(np.concatenate([g.ki ** 2, g.kp ** 2 - 2 * g.ki, np.ones(3)]))
    rho = np.linalg.eigvalsh(T + g.alpha0 / g.alpha1 * D)[0]
    d = c.lmi["dissipation"]
    assert d["status"] == "optimal"
    assert abs(d["rho"] - rho) < 1e-6 * max(1.0, rho)
    assert d["rho"] >= lam - 1e-9
    assert np.linalg.eigvalsh(_dense_dissipation(g, d["certified_lower"]))[0] > -1e-8
    assert np.linalg.eigvalsh(_dense_dissipation(g, rho * (1 + 1e-4)))[0] < 0
    assert all(e.verified for e in c.exact)


def test_dissipation_rate_gain_over_lambda_min_T():
    """The LMI keeps the alpha0 D term that (4.24) drops: strictly better, vanishing as
    alpha0/alpha1 -> 0."""
    small = certify(PIDGains([15, 15], [15, 15], 2, 2))
    large = certify(PIDGains([15, 15], [15, 15], 2, 2000))
    for c in (small, large):
        assert c.lmi["dissipation"]["rho"] > c.lambda_min_T
    gap_small = small.lmi["dissipation"]["rho"] - small.lambda_min_T
    gap_large = large.lmi["dissipation"]["rho"] - large.lambda_min_T
    assert gap_large < 1e-2 * gap_small


@st.composite
def random_gains(draw):
    n = draw(st.integers(1, 3))
    kp = [draw(st.floats(0.5, 60)) for _ in range(n)]
    ki = [draw(st.floats(0.02, 0.98)) * p * p / 2 for p in kp]
    return PIDGains(kp, ki, draw(st.floats(0.05, 50)), draw(st.floats(0.05, 100)))


@settings(max_examples=25, deadline=None)
@given(random_gains(), st.floats(1.01, 10))
def test_random_gains(g, factor):
    c = certify(g)
    lam = np.linalg.eigvalsh(dense_T(g.kp, g.ki))[0]
    assert lam > 0 and c.lambda_min_T_interval[0] > 0  # T > 0, proved exactly
    assert c.exact_verified, c.failures()
    assert abs(c.lmi["lambda"] - lam) < 1e-6
    assert c.lmi["dissipation"]["rho"] >= lam - 1e-6
    # the paper's measure decreases in alpha1 (lambda_min(T) does not depend on alpha)
    c2 = certify(PIDGains(g.kp, g.ki, g.alpha0, g.alpha1 * factor), sdp=False, peak=False)
    assert c2.paper_measure < c.paper_measure


def test_paper_model_inertia_and_positivity_of_P():
    model = robots.paper_2dof()
    c = certify(PIDGains([15, 15], [15, 15], 2, 32), model)
    assert c.holds, c.failures()
    # m_lo, m_hi against M(q) sampled over q2 (M depends on q2 only)
    q2 = np.linspace(-math.pi, math.pi, 2001)
    eig = np.array([np.linalg.eigvalsh([[7.96 + 2.4 * math.cos(a), 0.96 + 1.2 * math.cos(a)],
                                        [0.96 + 1.2 * math.cos(a), 5.96]]) for a in q2])
    assert c.inertia.m_lo <= eig[:, 0].min() + 1e-9 and c.inertia.m_hi >= eig[:, 1].max() - 1e-9
    assert c.inertia.certified and len(c.inertia.vertices) == 2
    # P(M) > 0 on the range, the proved bound below every sampled lambda_min(P(M(q)))
    pmins = [np.linalg.eigvalsh(dense_P(c.gains.kp, c.gains.ki, c.gains.alpha,
                                        [[7.96 + 2.4 * math.cos(a), 0.96 + 1.2 * math.cos(a)],
                                         [0.96 + 1.2 * math.cos(a), 5.96]]))[0]
             for a in q2[::20]]
    assert 0 < c.inertia_P_min <= min(pmins) + 1e-9
    assert c.lmi["inertia"]["status"] == "optimal"
    xb = c.x_bound(10.0)
    assert xb["sound"] and xb["sdp"]["x_inf"] <= xb["level_set"]["x_inf"]
    assert xb["paper"]["gamma_bound"] == pytest.approx(10 * c.linf_gain)
    assert "not a bound on ||x||_inf" in xb["paper"]["note"]


def test_explicit_inertia_without_vertices_uses_m_lo():
    c = certify(PIDGains([15, 15], [15, 15], 2, 32), inertia_bounds=(5.0, 11.3),
                inertia_certified=True)
    assert _others_hold(c)
    # plain numbers count as proved only when the caller says so
    c_unsaid = certify(PIDGains([15, 15], [15, 15], 2, 32), inertia_bounds=(5.0, 11.3))
    assert not c_unsaid.inertia.certified
    assert any("estimates, not proved" in f for f in c_unsaid.failures())
    assert "m_lo" in c.lmi["inertia"]["method"]
    Plo = dense_P([15, 15], [15, 15], 34.0, 5.0 * np.eye(2))
    assert c.inertia_P_min <= np.linalg.eigvalsh(Plo)[0]


class _Est:
    """A Bound-like estimate that is not proved."""

    def __init__(self, value):
        self.value, self.certified = value, False


def test_uncertified_inertia_fails_strictly():
    g = PIDGains([15, 15], [15, 15], 2, 32)
    c = certify(g, inertia_bounds=(_Est(5.0), _Est(11.3)))
    assert not c.holds and any("not proved" in f for f in c.failures())
    with pytest.raises(CertificateFailed, match="inertia bounds are estimates"):
        certify(g, inertia_bounds=(_Est(5.0), _Est(11.3)), strict=True)


def test_inaccurate_solver_status_is_never_a_certificate(monkeypatch):
    import elgain_opt.certify.lmi as lmi

    real = lmi.max_margin

    def inaccurate(name, *args, **kwargs):
        res = real(name, *args, **kwargs)
        return lmi.SDPResult(res.name, res.value, "optimal_inaccurate", False)

    monkeypatch.setattr(lmi, "max_margin", inaccurate)
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")  # the solver must run, not a recorded output
    c = certify(PIDGains([15, 15], [15, 15], 2, 32))
    assert not c.exact_verified and not c.holds
    assert any("optimal_inaccurate" in f for f in c.failures())


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(gains=[1, 2]), r"gains: expected \(kp, ki, alpha0, alpha1\), received a sequence of 2"),
    (dict(model=robots.planar_arm([1.0], [1.0])), r"model: expected a model with 2 joints"),
    (dict(inertia_bounds=(1.0,)), r"inertia_bounds: expected a pair"),
    (dict(inertia_bounds=(2.0, 1.0)), r"inertia_bounds: expected finite 0 < m_lo <= m_hi"),
    (dict(inertia_vertices=[np.eye(3)]), r"inertia_vertices\[0\]: expected a finite symmetric"),
])
def test_certify_bad_inputs(kwargs, message):
    args = {"gains": PIDGains([15, 15], [15, 15], 2, 32), **kwargs}
    with pytest.raises(ValidationError, match=message):
        certify(args.pop("gains"), **args)


def test_x_bound_needs_inertia():
    c = certify(PIDGains([15], [15], 2, 32), sdp=False)
    with pytest.raises(ValidationError, match="model: expected a model or inertia_bounds"):
        c.x_bound(1.0)


def test_to_dict_is_json_ready():
    from elgain_opt.cli._common import jsonable

    c = certify(PIDGains([15, 15], [15, 15], 2, 32), inertia_bounds=(5.0, 11.3))
    text = json.dumps(jsonable(c.to_dict()), allow_nan=False)
    d = json.loads(text)
    for key in ("n", "lambda_min_T", "paper_measure", "linf_gain", "eta", "iss_if_w_external",
                "lmi", "exact_verified", "closed_loop"):
        assert key in d
    assert "iss" not in d  # renamed: Theorem 1 is conditional on w being external
    assert set(d["lmi"]) >= {"lambda", "status"}


# ---- CLI ------------------------------------------------------------------------------------

def _cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("alpha1", [4, 8, 16, 32])
def test_cli_json_table1(capsys, alpha1):
    code, out, err = _cli(capsys, "certify", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2",
                          "--alpha1", str(alpha1), "--json")
    # without --model the closed loop is not certified: exit 3, and the JSON says why
    assert code == 3, err
    d = json.loads(out)
    for key in ("n", "lambda_min_T", "paper_measure", "linf_gain", "eta", "iss_if_w_external",
                "lmi", "exact_verified", "closed_loop"):
        assert key in d
    assert d["n"] == 2 and d["iss_if_w_external"] is True and d["exact_verified"] is True
    assert d["closed_loop"] is None and d["holds"] is False
    assert d["failures"][0].startswith("closed-loop certificate not computed")
    assert d["lmi"]["status"] == "optimal" and isinstance(d["lmi"]["lambda"], float)
    assert round(d["paper_measure"], 4) == PAPER_TABLE1_MEASURE[alpha1]


def test_cli_text_and_peak_bounds(capsys):
    code, out, _ = _cli(capsys, "certify", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2",
                        "--alpha1", "32", "--inertia", "5,11.3", "--w-bound", "20")
    assert code == 3  # no model: no closed-loop certificate
    assert out.startswith("Closed loop: NOT COMPUTED")
    assert "paper's measure" in out and "0.1541" in out
    assert "Sound ||x||_inf bounds" in out and "conditional on w being external" in out


def test_cli_x_max_exit_3(capsys):
    code, out, err = _cli(capsys, "certify", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2",
                          "--alpha1", "32", "--inertia", "5,11.3", "--w-bound", "20",
                          "--x-max", "1e-6", "--json")
    assert code == 3
    d = json.loads(out)
    assert d["holds"] is False and any("exceeds --x-max" in f for f in d["failures"])
    assert "certificate does not hold" in err


def test_cli_closed_loop_disproved_exit_3(capsys):
    code, out, err = _cli(capsys, "certify", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2",
                          "--alpha1", "4", "--model", "paper_2dof", "--json")
    assert code == 3
    cl = json.loads(out)["closed_loop"]
    assert cl["status"] == "disproved" and cl["witness"]["rhp_roots"] >= 1
    assert cl["witness"]["exact"] and "disproved" in err


def test_cli_closed_loop_proved_leads_the_text(capsys):
    code, out, err = _cli(capsys, "certify", "--kp", "15,15", "--ki", "15,15", "--alpha0", "2",
                          "--alpha1", "32", "--model", "paper_2dof", "--disturbance-bound",
                          "0.7072", "--dt", "0.001")
    assert code == 0, err
    first = out.splitlines()[0]
    assert first.startswith("Closed loop: PROVED") and "a priori ||x||_inf <=" in first
    assert "Conditional on w of (4.3) being external" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["--kp", "15,-1", "--ki", "15,15"], "--kp (joint 2): expected a positive number"),
    (["--kp", "15,abc", "--ki", "15,15"], "--kp (joint 2): expected a number"),
    (["--kp", "1,15", "--ki", "1,15"], "K_P^2 > 2 K_I at joint 1"),
    (["--kp", "15,15,15", "--ki", "15,15"], "--ki: expected 3 entries"),
    (["--kp", "15,15", "--ki", "15,15", "--alpha0", "nan"], "--alpha0: expected a finite"),
    (["--kp", "15,15", "--ki", "15,15", "--alpha0", "0"], "--alpha0: expected a positive number"),
    (["--kp", "15,15", "--ki", "15,15", "--w-bound", "3"], "--w-bound: expected --model or"),
    (["--kp", "15,15", "--ki", "15,15", "--inertia", "5"], "--inertia: expected 2"),
    (["--kp", "15,15", "--ki", "15,15", "--model", "no_such_model"], "model: expected"),
])
def test_cli_bad_input_exit_2(capsys, argv, message):
    full = ["certify", "--alpha0", "2", "--alpha1", "32", *argv]
    code, out, err = _cli(capsys, *full)
    assert code == 2
    assert out == ""
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
