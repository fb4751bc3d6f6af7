"""How the simulation horizon is built, compiled and loaded (elgain_opt.simulate.horizon):
the accumulated step, the background build and its switch to compiled code."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest

from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof
from elgain_opt.numeric.cache import clear_cache, find_compiler
from elgain_opt.simulate import horizon as H
from elgain_opt.simulate.controllers import ModelFreePID
from elgain_opt.simulate.effects import Effects

PAPER = paper_2dof()
GAINS = PIDGains([15, 15], [15, 15], 2, 32)
needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty disk cache and no horizons in memory."""
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    clear_cache(disk=False)
    yield tmp_path / "cache"
    clear_cache(disk=False)


EFFECTS = {
    "ideal": Effects(),
    "delay, saturation, friction, difference velocity": Effects.of(
        {"delay_samples": 1, "saturation": True, "torque_limit": [40.0, 40.0],
         "quantization": [2 ** 17, 2 ** 17], "velocity": "difference"},
        {"viscous": [0.5, 0.2], "coulomb": [0.3, 0.1]}).for_joints(2),
}


def _step(effects: Effects):
    return H._Parts(PAPER, ModelFreePID(GAINS), 1e-3, 1, "zoh", False, effects).step()


@pytest.mark.parametrize("effects", sorted(EFFECTS))
@pytest.mark.parametrize("steps", [1, 2, 15, 16, 17, 33, 257, 1000])
@pytest.mark.parametrize("base", [2, 3, 16])
def test_accumulated_step_equals_casadis_mapaccum(steps, base, effects):
    step = _step(EFFECTS[effects])
    ours, theirs = H._accumulate(step, steps, base), step.mapaccum("steps", steps)
    rng = np.random.default_rng(steps)
    # the per-step inputs (r, noise) one column per step, the others (gains, effects) one
    args = [rng.uniform(0.5, 1.5, size=(step.size1_in(i),
                                        steps if step.name_in(i) in ("r", "noise") else 1))
            * (0.1 if step.name_in(i) in ("S", "r", "noise") else 1.0)
            for i in range(step.n_in())]
    mine, full = ours.call(args), theirs.call(args)
    # ours keeps only the final state; the other outputs stacked as mapaccum stacks them
    full[0] = full[0][:, -1]
    assert len(mine) == len(full) == step.n_out() > 1
    for a, b in zip(mine, full):
        assert a.shape == b.shape
        np.testing.assert_array_equal(np.array(a), np.array(b))  # same operations, same order
    assert ours.name_in() == step.name_in() and ours.name_out() == step.name_out()


def test_horizon_source_keeps_casadis_helpers_static():
    hz = H.build_horizon(PAPER, "pid", 0.05, 1e-3)
    text = H._sources(hz.function, "hz", derivatives=False)["hz.c"]
    helpers = re.findall(r"^(?:\w+ )*\w+\s+\**casadi_\w+\(", text, re.MULTILINE)
    assert helpers and all(h.startswith("static ") for h in helpers), helpers


def _run(hz):
    r = hz.signal_samples(H.make_reference("paper", 2), H.expression_signal(None, 2))
    noise = hz.noise_samples(0.05, 0.0, 3)
    return hz.evaluate(r=r, noise=noise, kp=np.array([15.0, 15.0]), ki=np.array([15.0, 15.0]),
                       alpha=34.0)


@needs_cc
def test_background_horizon_runs_the_graph_then_the_library(fresh_cache):
    graph = H.build_horizon(PAPER, "pid", 0.2, 1e-3)
    hz = H.build_horizon(PAPER, "pid", 0.2, 1e-3, compiled="background")
    assert hz.compiled and hz is H.build_horizon(PAPER, "pid", 0.2, 1e-3,
                                                 compiled="background")
    assert hz._pending is not None and hz.function.is_a("MXFunction")  # nothing cached yet
    before = _run(hz)
    ref = _run(graph)
    for k in ref:
        np.testing.assert_array_equal(before[k], ref[k])
    assert hz.compiled_ready(wait=True)
    assert not hz.function.is_a("MXFunction") and hz._pending is None
    after = _run(hz)
    for k in ref:
        np.testing.assert_allclose(after[k], ref[k], rtol=1e-13, atol=1e-15)
    # the library was published in the cache by the separate process, no work directory was
    # left (only the build's lock file beside it)
    entries = sorted(e.name for e in fresh_cache.iterdir() if e.is_dir())
    assert len(entries) == 2 and "horizons" in entries and not any(e[0] == "." for e in entries)
    assert all(e.is_dir() or e.name.endswith(".lock") for e in fresh_cache.iterdir())


@needs_cc
def test_a_new_process_loads_the_compiled_horizon_without_building_it(fresh_cache,
                                                                      monkeypatch):
    first = H.build_horizon(PAPER, "pid", 0.1, 1e-3, compiled=True)
    ref = _run(first)
    clear_cache(disk=False)  # as a new process: nothing in memory, the library on disk

    def no_graph(*args, **kwargs):
        raise AssertionError("the graph was built again")

    monkeypatch.setattr(H, "_build", no_graph)
    for mode in (True, "background"):
        hz = H.build_horizon(PAPER, "pid", 0.1, 1e-3, compiled=mode)
        assert hz.compiled_ready() and hz.peak_names == first.peak_names
        out = _run(hz)
        for k in ref:
            np.testing.assert_array_equal(out[k], ref[k])
    monkeypatch.undo()
    # an unreadable record is rebuilt, not trusted
    clear_cache(disk=False)
    for record in (fresh_cache / "horizons").iterdir():
        record.write_bytes(b"not a record")
    hz = H.build_horizon(PAPER, "pid", 0.1, 1e-3, compiled=True)
    assert hz.compiled_ready()
    np.testing.assert_array_equal(_run(hz)["q"], ref["q"])


@needs_cc
def test_simulate_by_default_does_not_wait_for_the_compiler(fresh_cache):
    kw = dict(disturbance=["0.5*sin(t)", "0.5*sin(2*t)"], noise_std=0.07, seed=1,
              bounds=False)
    first = H.simulate(PAPER, GAINS, "paper", 0.3, 1e-3, **kw)
    assert first.settings["compiled"]
    graph = H.simulate(PAPER, GAINS, "paper", 0.3, 1e-3, compiled=False, **kw)
    np.testing.assert_array_equal(first.q, graph.q)
    hz = H.build_horizon(PAPER, ModelFreePID(GAINS), 0.3, 1e-3, compiled="background")
    assert hz.compiled_ready(wait=True)
    later = H.simulate(PAPER, GAINS, "paper", 0.3, 1e-3, **kw)
    np.testing.assert_allclose(later.q, graph.q, rtol=1e-13, atol=1e-15)
    assert later.metrics == pytest.approx(graph.metrics, rel=1e-12)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_signals_with_inf_are_still_rejected_when_cached():
    hz = H.build_horizon(PAPER, "pid", 0.05, 1e-3)
    good = hz.signal_samples(H.make_reference("paper", 2), H.expression_signal(None, 2))
    bad = hz.signal_samples(H.make_reference(["1/(t - 0.02)", "0"], 2),
                            H.expression_signal(None, 2))  # inf at t = 0.02, not at the start
    gains = dict(kp=np.array([15.0, 15.0]), ki=np.array([15.0, 15.0]), alpha=34.0)
    assert np.all(np.isfinite(hz.evaluate(r=good, **gains)["q"]))
    with pytest.raises(H.ValidationError, match=r"^r: expected finite numbers"):
        hz.evaluate(r=bad, **gains)


@pytest.mark.parametrize("effects", sorted(EFFECTS))
@pytest.mark.parametrize("sampling", ["zoh", "continuous"])
def test_running_peaks_equal_the_reduced_series(effects, sampling):
    """The peaks carried along the horizon (the step's running state) are exactly the sups
    of the series that a reduction over the stacked steps gives: tau and dtau per joint
    (taken at the samples only), x and w_eff's 2-norm at least those of the series, and with
    zero-order hold the left limits w_eff(t_k^-) = w_eff(t_k^+) + tau_a,k - tau_a,k-1."""
    fx = EFFECTS[effects]
    if sampling == "continuous" and not fx.actuator.ideal:
        pytest.skip("actuator effects act on the sampled loop only")
    hz = H.build_horizon(PAPER, "pid", 0.3, 1e-3, sampling=sampling, effects=fx)
    r = hz.signal_samples(H.make_reference("paper", 2), H.expression_signal(None, 2))
    out = hz.evaluate(r=r, noise=hz.noise_samples(0.2, 0.0, 5), kp=np.array([15.0, 15.0]),
                      ki=np.array([15.0, 15.0]), alpha=34.0,
                      **hz.effect_inputs(fx))
    pk = hz.peaks_of(out["peaks"])
    tau = out["tau"]
    np.testing.assert_array_equal(pk.tau, np.abs(tau).max(axis=0))
    np.testing.assert_array_equal(pk.dtau, np.abs(np.diff(tau, axis=0)).max(axis=0))
    X = np.hstack([out["eps"], out["e"], out["edot"]])
    assert np.all(np.hstack([pk.eps, pk.e, pk.edot]) >= np.abs(X).max(axis=0))
    w2 = np.linalg.norm(out["w_eff"], axis=1)
    if sampling == "zoh":
        tau_a = out.get("tau_applied", tau)
        left = out["w_eff"][1:] + tau_a[1:] - tau_a[:-1]
        w2 = np.concatenate([w2, np.linalg.norm(left, axis=1)])
        # the left limits matter here: the noisy torque jumps at every sample
        assert np.linalg.norm(left, axis=1).max() != np.linalg.norm(out["w_eff"], axis=1).max()
        # only the final point t_N^- is not in the series
        assert w2.max() <= pk.w_eff_2 <= w2.max() * 1.01
    else:  # the continuous law also takes each period's end (the noise is held per period)
        assert pk.w_eff_2 >= w2.max()


def test_horizon_source_has_fmax_inline():
    hz = H.build_horizon(PAPER, "pid", 0.05, 1e-3)
    text = H._sources(hz.function, "hz", derivatives=False)["hz.c"]
    # CasADi's helper text changed if this fails: the libm call would silently stay
    assert H._FMAX_INLINE in text and H._FMAX_LIBM not in text


@needs_cc
def test_inline_fmax_is_libms_fmax_bit_for_bit(tmp_path):
    """The inline rule returns libm's fmax for every pair of special and ordinary doubles,
    signed zeros and NaNs included (so compiled code and CasADi's VM agree)."""
    src = tmp_path / "fmax.c"
    src.write_text(r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
static double inline_fmax(double x, double y) {
""" + H._FMAX_INLINE + r"""}
int main(void) {
  volatile double v[] = {0.0, -0.0, 1.0, -1.0, NAN, -NAN, INFINITY, -INFINITY, 4.9e-324,
                         -2.5, 2.5, 1e308};
  int n = sizeof v / sizeof v[0], bad = 0, i, j;
  for (i = 0; i < n; ++i) for (j = 0; j < n; ++j) {
    double a = fmax(v[i], v[j]), b = inline_fmax(v[i], v[j]);
    if (memcmp(&a, &b, sizeof a) != 0 && !(isnan(a) && isnan(b))) ++bad;
  }
  printf("%d\n", bad);
  return 0;
}
""")
    exe = tmp_path / "fmax"
    subprocess.run([find_compiler(), "-std=c99", "-O3", str(src), "-o", str(exe), "-lm"],
                   check=True)
    assert subprocess.run([str(exe)], capture_output=True, text=True,
                          check=True).stdout.strip() == "0"
