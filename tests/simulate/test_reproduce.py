"""Reproduction of Section 5 (elgain_opt.simulate.reproduce, ``elgain reproduce-paper``): Table 1
within 15% of the paper, decreasing in alpha1; Table 2 with matched ||x||_inf and lower torque and
torque rate for the proposed law; bounds held; the paper's numbers only as labelled values."""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math

import pytest

from elgain_opt.cli import main
from elgain_opt.simulate.reproduce import (
    PAPER_DISTURBANCE,
    PAPER_NOISE_STD,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PaperScenario,
    match_omega_c,
)


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["reproduce-paper", "--json", "--seeds", "2", "--out", str(out)])
    return code, json.loads(stdout.getvalue()), stderr.getvalue(), out


def test_exit_code_and_design_keys(reproduction, json_contract):
    code, data, err, _ = reproduction
    assert code == 0, err
    json_contract("reproduce-paper", data)  # the keys of docs/architecture.md
    assert len(data["table1"]) == 4
    for row in data["table1"]:
        assert set(row) >= {"alpha1", "x_inf", "x_inf_paper", "measure", "measure_paper"}
    t2 = data["table2"]
    assert set(t2) >= {"proposed", "conventional", "omega_c"}
    for key in ("proposed", "conventional"):
        assert set(t2[key]) == {"x_inf", "dtau_inf", "tau_inf"}
    assert "reproduce-paper: simulating alpha1 = 4" in err  # progress on stderr only


def test_table1_within_15_percent_and_decreasing(reproduction):
    _, data, _, _ = reproduction
    rows = data["table1"]
    assert [r["alpha1"] for r in rows] == [4, 8, 16, 32]
    for r in rows:
        paper_x, paper_m = PAPER_TABLE1[int(r["alpha1"])]
        assert r["x_inf_paper"] == paper_x and r["measure_paper"] == paper_m
        assert abs(r["x_inf"] - paper_x) <= 0.15 * paper_x, r
        assert r["x_inf"] != paper_x  # computed, not copied
        assert r["measure"] == pytest.approx(paper_m, abs=5e-5)  # T alone: 4 decimals
        assert r["bounds_held"] is True
        lo, hi = r["x_inf_seed_range"]
        assert lo <= r["x_inf"] <= hi
    xs = [r["x_inf"] for r in rows]
    assert all(a > b for a, b in itertools.pairwise(xs))
    assert data["checks"]["table1_all_within_15pct"] is True


def test_table2_proposed_is_smoother_at_matched_tracking(reproduction):
    _, data, _, _ = reproduction
    t2 = data["table2"]
    prop, conv = t2["proposed"], t2["conventional"]
    assert conv["x_inf"] == pytest.approx(prop["x_inf"], rel=1e-4)
    assert prop["dtau_inf"] < conv["dtau_inf"]
    assert prop["tau_inf"] < conv["tau_inf"]
    assert prop["x_inf"] == data["table1"][-1]["x_inf"]
    assert t2["paper"] == PAPER_TABLE2
    assert t2["conventional_gains"]["ki"] == pytest.approx(2 * t2["omega_c"] ** 3)
    assert data["seeds"]["table2_dtau_lower"] == data["seeds"]["count"] == 2
    # the search: everything scanned below the bracket stays above the target
    search = t2["search"]
    below = [x for w, x in search["scan"] if w < search["bracket"][0]]
    assert all(x > search["target_x_inf"] for x in below)


def test_settings_state_the_disturbance_and_noise_reading(reproduction):
    _, data, _, _ = reproduction
    s = data["settings"]
    assert "not given in the paper" in s["disturbance_note"]
    assert "variance 5e-3" in s["noise_reading"]
    assert "velocity" in s["noise_reading"]
    assert s["duration_s"] == 16.0 and s["dt_s"] == 0.001
    assert PAPER_NOISE_STD == pytest.approx(math.sqrt(5e-3))
    assert PAPER_DISTURBANCE == ("0.5*sin(t)", "0.5*sin(2*t)")
    assert "paper_values" in data and "for comparison only" in data["paper_values"]["note"]


def test_figures_are_written(reproduction):
    _, data, _, out = reproduction
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["fig3_positions.png", "fig4_eps.png", "fig5_e.png", "fig6_edot.png",
                     "fig7_tau.png", "fig8_pid_ctc.png"]
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "reproduction.json").read_text())["table2"]["omega_c"] == \
        data["table2"]["omega_c"]


def test_match_omega_c_reaches_the_target():
    sc = PaperScenario(duration=4.0)
    s = match_omega_c(0.08, sc)
    assert s.achieved == pytest.approx(0.08, rel=1e-6)
    assert s.bracket[0] < s.omega_c <= s.bracket[1]


def test_bad_seed_count():
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["reproduce-paper", "--seeds", "-1"]) == 2
    assert err.getvalue().strip() == ("elgain: error: --seeds: expected a whole number >= 0, "
                                      "received -1")
