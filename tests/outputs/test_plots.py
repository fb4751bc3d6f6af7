"""Figures (elgain_opt.outputs.plots): the paper's Figures 3-8 and single-run figures, with labelled
axes (units) and legends, written as PNG."""

from __future__ import annotations

import pytest

from elgain_opt.errors import ValidationError
from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.outputs.plots import (
    paper_figure_objects,
    paper_figures,
    run_figure,
    run_figure_object,
)
from elgain_opt.simulate.controllers import ComputedTorquePID
from elgain_opt.simulate.horizon import simulate


@pytest.fixture(scope="module")
def runs():
    m = paper_2dof()
    out = {a1: simulate(m, PIDGains([15, 15], [15, 15], 2, a1), "paper", 0.5, 1e-3,
                        noise_std=0.07, compiled=False, bounds=False) for a1 in (4, 8, 16, 32)}
    conv = simulate(m, ComputedTorquePID.paper_rule(3.0), "paper", 0.5, 1e-3, noise_std=0.07,
                    compiled=False)
    return out, conv


def _labels_ok(fig):
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        assert ax.get_xlabel() == "t [s]"
        y = ax.get_ylabel()
        assert "[" in y and y.endswith("]"), y  # a unit
        legend = ax.get_legend()
        assert legend is not None and len(legend.get_texts()) >= 2


def test_paper_figures_have_labelled_axes_and_legends(runs):
    per_alpha, conv = runs
    figs = paper_figure_objects(per_alpha, conv, omega_c=3.0)
    assert list(figs) == ["fig3_positions.png", "fig4_eps.png", "fig5_e.png", "fig6_edot.png",
                          "fig7_tau.png", "fig8_pid_ctc.png"]
    for name, fig in figs.items():
        _labels_ok(fig)
        panels = [ax for ax in fig.axes if ax.get_visible()]
        assert len(panels) == (2 if name == "fig8_pid_ctc.png" else 4)
    titles = [ax.get_title() for ax in figs["fig7_tau.png"].axes]
    assert titles[0].startswith("(a)") and "= 4" in titles[0] and "= 32" in titles[3]
    assert figs["fig7_tau.png"].axes[0].get_ylabel() == r"$\tau_i(t)$ [N m]"
    assert figs["fig4_eps.png"].axes[0].get_ylabel().endswith("[rad s]")


def test_png_files_are_written(runs, tmp_path):
    per_alpha, conv = runs
    files = paper_figures(per_alpha, conv, tmp_path / "figs")
    assert len(files) == 6
    for f in files:
        assert f.read_bytes()[:4] == b"\x89PNG"
    one = run_figure(per_alpha[32], tmp_path / "run.png")
    assert one.stat().st_size > 10_000


def test_run_figure_shows_w_for_the_pid_only(runs):
    per_alpha, conv = runs
    pid = run_figure_object(per_alpha[32])
    assert len([a for a in pid.axes if a.get_visible()]) == 6
    _labels_ok(pid)
    ctc = run_figure_object(conv)
    assert len([a for a in ctc.axes if a.get_visible()]) == 5


def test_unwritable_directory_names_out(runs, tmp_path):
    per_alpha, _ = runs
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValidationError, match=r"^--out: expected a writable directory"):
        run_figure(per_alpha[4], blocker / "sub" / "run.png")


def test_no_runs():
    with pytest.raises(ValidationError, match=r"^runs: expected at least one simulation run"):
        paper_figure_objects({}, None)


def test_envelope_keeps_every_peak_and_short_lines():
    import numpy as np

    from elgain_opt.outputs.plots import envelope

    t = np.arange(32_003) * 1e-3
    y = np.sin(7 * t) + 0.05 * np.random.default_rng(0).standard_normal(t.size)
    y[12_345] = 9.0  # a one-sample spike must survive
    y[20_000] = np.nan  # and a gap stay a gap
    te, ye = envelope(t, y, buckets=1000)
    assert te.size <= 2 * 1000 + 2 and np.all(np.diff(te) > 0)
    assert te[0] == t[0] and te[-1] == t[-1]
    assert np.nanmax(ye) == 9.0 and np.nanmin(ye) == np.nanmin(y) and np.isnan(ye).any()
    # every bucket's extremes are drawn: the drawn line's envelope is the data's
    m = -(-t.size // 1000)
    for b in range(0, 1000, 7):
        seg_t, seg_y = t[b * m:(b + 1) * m], y[b * m:(b + 1) * m]
        if seg_t.size == 0 or np.isnan(seg_y).any():
            continue
        inside = (te >= seg_t[0]) & (te <= seg_t[-1])
        assert ye[inside].max() == seg_y.max() and ye[inside].min() == seg_y.min()
    short_t, short_y = envelope(t[:500], y[:500])
    assert np.array_equal(short_t, t[:500])
    assert np.array_equal(short_y, y[:500])


def test_run_figure_is_kept_and_copied_byte_for_byte(runs, tmp_path, monkeypatch):
    import elgain_opt.outputs.plots as plots

    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    res = runs[0][32]
    drawn = []
    real = plots.run_figure_object
    monkeypatch.setattr(plots, "run_figure_object",
                        lambda *a, **k: drawn.append(1) or real(*a, **k))
    first = plots.run_figure(res, tmp_path / "a.png", "t").read_bytes()
    again = plots.run_figure(res, tmp_path / "b.png", "t").read_bytes()
    assert len(drawn) == 1 and again == first
    monkeypatch.setenv("ELGAIN_CERT_CACHE", "0")  # drawn afresh: the same bytes
    assert plots.run_figure(res, tmp_path / "c.png", "t").read_bytes() == first
    monkeypatch.delenv("ELGAIN_CERT_CACHE")
    plots.run_figure(res, tmp_path / "d.png", "another title")
    plots.run_figure(runs[0][16], tmp_path / "e.png", "t")
    assert len(drawn) == 4
