"""Figures of simulation runs (matplotlib, Agg canvas, PNG): the paper's Figures 3-8 and more.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas, not pyplot, so no
global state or display is involved and they can be drawn from worker threads.

* :func:`paper_figures` -- Figure 3 (q and q_d), Figures 4-7 (eps, e, edot, tau), one panel
  per alpha1 (the paper's (a)-(d)), and Figure 8 ((a) q and q_d, (b) tau of the PID-CTC).
* :func:`run_figure` -- one run: positions, the state x = (eps, e, edot), the torque, and for the
  model-free PID w and w_eff with the W used for the sound bounds.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ValidationError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# matplotlib (~0.5 s to import) loads where a figure is built: a run figure already in the
# figure cache (run_figure) is copied without it.

__all__ = ["paper_figure_objects", "paper_figures", "robustness_figures", "run_figure",
           "run_figure_object", "save"]

_LETTERS = "abcdefghijklmnopqrstuvwxyz"
_JOINT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                 "tab:pink", "tab:gray")

#: Quantity -> (attribute of SimulationResult, symbol, unit).
QUANTITIES: dict[str, tuple[str, str, str]] = {
    "eps": ("eps", r"$\epsilon_i(t)$", "rad s"),
    "e": ("e", r"$e_i(t)$", "rad"),
    "edot": ("edot", r"$\dot e_i(t)$", "rad/s"),
    "tau": ("tau", r"$\tau_i(t)$", "N m"),
}


#: Lines longer than twice this are drawn through the min and max of each of this many
#: buckets of samples: a panel is ~500 pixels wide, so the figure shows the same envelope
#: (every peak is kept) while matplotlib handles ~2000 points instead of 32 000 (drawing,
#: clipping and the legend's "best" placement scale with the points: seconds per figure).
PLOT_BUCKETS = 1000


def envelope(t: np.ndarray, y: np.ndarray, buckets: int = PLOT_BUCKETS
             ) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to the first and last sample and the minimum and maximum of each of
    ``buckets`` consecutive groups, in time order (min/max decimation for drawing)."""
    t, y = np.asarray(t), np.asarray(y)
    n = y.shape[0]
    if n <= 2 * buckets:
        return t, y
    m = -(-n // buckets)  # samples per bucket (the last bucket is padded with its end)
    padded = np.concatenate([y, np.full(m * buckets - n, y[-1])]).reshape(buckets, m)
    base = np.arange(buckets) * m
    # argmin/argmax return the first NaN where there is one: a gap stays a gap
    picks = np.concatenate([[0, n - 1], base + padded.argmin(axis=1),
                            base + padded.argmax(axis=1)])
    idx = np.unique(np.minimum(picks, n - 1))
    return t[idx], y[idx]


def _plot(ax: Any, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    ax.plot(*envelope(t, y), **kw)


def _figure(rows: int, cols: int, height: float = 2.6) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.2 * cols, height * rows), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG (parent directories are created)."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=dpi, format="png")
    except OSError as exc:
        raise ValidationError("--out", "a writable directory", str(p.parent),
                              hint=str(exc)) from exc
    return p


def _positions(ax: Any, res: Any, title: str) -> None:
    for i in range(res.q.shape[1]):
        c = _JOINT_COLORS[i % len(_JOINT_COLORS)]
        _plot(ax, res.t, res.q_d[:, i], color=c, lw=1.0, ls="--", label=f"$q_{{d{i + 1}}}$")
        _plot(ax, res.t, res.q[:, i], color=c, lw=1.0, label=f"$q_{i + 1}$")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position [rad]")
    ax.legend(fontsize=7, ncol=2, loc="best")
    ax.grid(alpha=0.3)


def _quantity(ax: Any, res: Any, key: str, title: str) -> None:
    attr, sym, unit = QUANTITIES[key]
    data = getattr(res, attr)
    for i in range(data.shape[1]):
        _plot(ax, res.t, data[:, i], color=_JOINT_COLORS[i % len(_JOINT_COLORS)], lw=0.8,
                label=sym.replace("_i", f"_{i + 1}"))
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{sym} [{unit}]")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)


def paper_figures(runs: Mapping[float, Any], conventional: Any | None, out_dir: str | Path,
                  omega_c: float | None = None) -> list[Path]:
    """The paper's Figures 3-7 (one panel per alpha1) and Figure 8 (PID-CTC), as PNG files.

    See :func:`paper_figure_objects` for the figures; returns the files written.
    """
    out = Path(out_dir)
    return [save(fig, out / name) for name, fig in
            paper_figure_objects(runs, conventional, omega_c).items()]


def paper_figure_objects(runs: Mapping[float, Any], conventional: Any | None,
                         omega_c: float | None = None) -> dict[str, Figure]:
    """The paper's Figures 3-7 (one panel per alpha1) and Figure 8 (PID-CTC).

    Parameters
    ----------
    runs : mapping alpha1 -> SimulationResult
        The proposed law's runs (the paper's four alpha1 values).
    conventional : SimulationResult or None
        The PID-CTC run of Table 2 (Figure 8).
    omega_c : float, optional
        w_c of the PID-CTC, for Figure 8's title.

    Returns
    -------
    dict
        File name (``fig3_positions.png`` ... ``fig8_pid_ctc.png``) -> Figure.
    """
    items = sorted(runs.items())
    if not items:
        raise ValidationError("runs", "at least one simulation run", "none")
    cols = 2 if len(items) > 1 else 1
    rows = int(np.ceil(len(items) / cols))
    figs: dict[str, Figure] = {}
    specs = [("fig3_positions.png", None, "Figure 3: real position q(t) and reference q_d(t)"),
             ("fig4_eps.png", "eps", r"Figure 4: accumulated position error $\epsilon(t)$"),
             ("fig5_e.png", "e", "Figure 5: position error e(t)"),
             ("fig6_edot.png", "edot", r"Figure 6: velocity error $\dot e(t)$"),
             ("fig7_tau.png", "tau", r"Figure 7: control input torque $\tau(t)$")]
    for name, key, suptitle in specs:
        fig = _figure(rows, cols)
        axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
        for k, (a1, res) in enumerate(items):
            title = f"({_LETTERS[k]}) proposed law, $\\alpha_1$ = {a1:g}"
            if key is None:
                _positions(axes[k], res, title)
            else:
                _quantity(axes[k], res, key, title)
        for ax in axes[len(items):]:
            ax.set_visible(False)
        fig.suptitle(suptitle + " (computed)", fontsize=10)
        figs[name] = fig
    if conventional is not None:
        fig = _figure(1, 2)
        ax1, ax2 = fig.subplots(1, 2)
        wc = f", $\\omega_c$ = {omega_c:.3f} rad/s" if omega_c is not None else ""
        _positions(ax1, conventional, f"(a) PID-CTC{wc}: q(t) and $q_d(t)$")
        _quantity(ax2, conventional, "tau", f"(b) PID-CTC{wc}: torque")
        fig.suptitle("Figure 8: conventional law (PID + computed torque) (computed)",
                     fontsize=10)
        figs["fig8_pid_ctc.png"] = fig
    return figs


def run_figure(res: Any, path: str | Path, title: str | None = None) -> Path:
    """Write :func:`run_figure_object` of ``res`` to ``path`` (PNG).

    The PNG is kept in the disk cache (``cache_dir() / "figures"``) under a key of everything
    it is drawn from -- every plotted series by its bytes, W, the title, the settings shown,
    the package's sources and the installed matplotlib and Pillow -- so the same run (a warm
    ``elgain design --out``) is copied instead of drawn (Agg's output is deterministic).
    ``ELGAIN_CERT_CACHE=0`` draws it."""
    from ..certify.cache import cache_enabled

    key = _figure_key(res, title) if cache_enabled() else None
    kept = None if key is None else _figure_record(key)
    p = Path(path)
    if kept is not None and kept.is_file():
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(kept.read_bytes())
            return p
        except OSError:
            pass  # drawn (and any error reported) below
    out = save(run_figure_object(res, title), path)
    if kept is not None:
        try:
            kept.parent.mkdir(parents=True, exist_ok=True)
            tmp = kept.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(out.read_bytes())
            tmp.replace(kept)
        except OSError:
            pass
    return out


def _figure_key(res: Any, title: str | None) -> str | None:
    """SHA-256 of what :func:`run_figure_object` draws (None: not a run it knows)."""
    import hashlib
    import json

    from ..certify.cache import code_version, library_identity

    try:
        h = hashlib.sha256(b"run_figure 1\0")
        for lib in ("matplotlib", ("PIL", "pillow")):
            h.update(library_identity(lib).encode() + b"\0")
        h.update(code_version().encode())
        for name in ("t", "q", "q_d", "eps", "e", "edot", "tau", "w", "w_eff"):
            v = getattr(res, name, None)
            arr = None if v is None else np.ascontiguousarray(np.asarray(v, dtype=float))
            h.update(name.encode() + (b"-" if arr is None else
                                      repr(arr.shape).encode() + arr.tobytes()))
        s = res.settings
        h.update(json.dumps([title, s["model"], s["controller"],
                             float(res.metrics.get("w_eff_sup2") or math.nan).hex()]).encode())
        return h.hexdigest()
    except (AttributeError, KeyError, TypeError, ValueError):
        return None


def _figure_record(key: str) -> Path:
    from ..numeric.cache import cache_dir

    return cache_dir() / "figures" / f"{key[:40]}.png"


def run_figure_object(res: Any, title: str | None = None) -> Figure:
    """One run: q and q_d, eps, e, edot, tau, and (model-free PID) |w|_2, |w_eff|_2."""
    has_w = res.w is not None
    panels = 6 if has_w else 5
    fig = _figure(int(np.ceil(panels / 2)), 2)
    axes = np.atleast_1d(fig.subplots(int(np.ceil(panels / 2)), 2, squeeze=False)).ravel()
    _positions(axes[0], res, "positions")
    for ax, key in zip(axes[1:5], ("eps", "e", "edot", "tau"), strict=True):
        _quantity(ax, res, key, {"eps": "accumulated error", "e": "position error",
                                 "edot": "velocity error", "tau": "applied torque"}[key])
    if has_w:
        ax = axes[5]
        _plot(ax, res.t, np.linalg.norm(res.w_eff, axis=1), lw=0.6, alpha=0.7,
                color="tab:orange", label=r"$|w_{eff}(t)|_2$")
        _plot(ax, res.t, np.linalg.norm(res.w, axis=1), lw=0.9, color="tab:blue",
                label=r"$|w(t)|_2$ (4.3)")
        W = res.metrics.get("w_eff_sup2")
        if W is not None:
            ax.axhline(W, color="k", lw=0.8, ls=":", label=f"W = {W:.3g}")
        ax.set_title("exogenous input", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("norm [N m]")
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    for ax in axes[panels:]:
        ax.set_visible(False)
    s = res.settings
    fig.suptitle(title or f"{s['model']}: {s['controller']}", fontsize=9)
    return fig


def robustness_figures(result: Any, out_dir: str | Path) -> list[Path]:
    """Histograms of a robustness study (:class:`elgain_opt.design.scenarios.RobustnessResult`):
    ||x||_inf over the runs, and per joint the peak torque and the peak torque rate with the
    spec's limits drawn in (red). Writes ``hist_x_inf.png``, ``hist_torque.png``,
    ``hist_torque_rate.png`` into ``out_dir``."""
    spec = result.scenario_set.spec
    pk = result.peaks
    out = Path(out_dir)
    runs = result.runs
    bins = max(10, min(60, int(np.sqrt(runs)) * 2))
    files = []
    fig = _figure(1, 1, 3.4)
    ax = fig.axes[0] if fig.axes else fig.add_subplot(1, 1, 1)
    x = np.asarray(pk.x_inf, dtype=float)
    ax.hist(x[np.isfinite(x)], bins=bins, color="tab:blue", alpha=0.8)
    ax.set_xlabel(r"$\|x\|_\infty$ over the run")
    ax.set_ylabel("runs")
    ax.set_title(f"{spec.name}: {runs} runs of {result.scenario_set.duration:g} s")
    for target in (spec.targets.get("x_inf"),):
        if target is not None:
            ax.axvline(target, color="tab:red", lw=1.5, label="target")
            ax.legend(fontsize=8)
    files.append(save(fig, out / "hist_x_inf.png"))
    for attr, label, limits, name in (
            ("tau", r"peak $|\tau_i|$ [N m]", spec.torque_limit, "hist_torque.png"),
            ("dtau", r"peak $|\Delta\tau_i|$ [N m per period]", spec.torque_rate_limit,
             "hist_torque_rate.png")):
        values = getattr(pk, attr)
        n = values.shape[1]
        cols = min(n, 4)
        rows = (n + cols - 1) // cols
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(3.4 * cols, 2.6 * rows), layout="constrained")
        FigureCanvasAgg(fig)
        for j in range(n):
            ax = fig.add_subplot(rows, cols, j + 1)
            v = values[:, j]
            ax.hist(v[np.isfinite(v)], bins=bins, color=_JOINT_COLORS[j % len(_JOINT_COLORS)],
                    alpha=0.8)
            if np.isfinite(limits[j]):
                ax.axvline(limits[j], color="tab:red", lw=1.5, label="limit")
                ax.legend(fontsize=7)
            ax.set_title(f"joint {j + 1}", fontsize=9)
            ax.set_xlabel(label, fontsize=8)
        files.append(save(fig, out / name))
    return files
