"""Reproduction of the paper's Section 5: Table 1, Table 2 and the runs behind Figures 3-8.

Everything here is computed by :func:`elgain_opt.simulate.horizon.simulate` on the paper's nonlinear
2-DOF model; the paper's own numbers appear only as labelled reference values
(:data:`PAPER_TABLE1`, :data:`PAPER_TABLE2`) beside ours.

The scenario and how the paper was read (:class:`PaperScenario`):

* plant ``paper_2dof`` (Section 5, as printed), reference the periodic q_d1, q_d2, zero initial
  state (property (i): q(0) = q_d(0) = 0, qd(0) = qd_d(0) = 0, eps(0) = 0);
* x = (eps, e, edot) is the true state; the controller sees the velocity with noise
  n ~ N(0, 5e-3) read as a *variance* (std sqrt(5e-3) ~ 0.0707), one draw per controller
  sample and joint, seeded, and nothing else (positions exact);
* controller period 1 ms with zero-order hold, 16 s (two periods of q_d1);
* Delta tau is the change of the applied torque over one controller period (Table 2);
* Figure 2's disturbance is not given in the paper. We use d(t) = (0.5 sin t, 0.5 sin 2t) N m:
  small against the gravity torques (~30 N m), smooth, d(0) = 0 as property (i) asks. It was
  fixed before any comparison with the paper's numbers and is not tuned to them.

Table 2's cut-off frequency w_c of the PID + computed torque is found by a search so that the
conventional law's ||x||_inf equals the proposed law's (alpha1 = 32), as the paper does:
x_inf(w_c) is not monotone (small w_c track poorly, large w_c amplify the velocity noise through
M^ K_D), so we take the smallest w_c that reaches the target -- the least aggressive matching
law -- by a geometric scan and Brent's method on the bracketing interval.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import brentq

from ..errors import ValidationError
from ..gains import PIDGains
from ..model.euler_lagrange import EulerLagrangeModel
from .controllers import ComputedTorquePID, ModelFreePID
from .horizon import SimulationResult, build_horizon, noise_description, simulate
from .signals import PaperReference, expression_signal

__all__ = [
    "PAPER_DISTURBANCE",
    "PAPER_NOISE_STD",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "OmegaSearch",
    "PaperReproduction",
    "PaperScenario",
    "match_omega_c",
    "reproduce_paper",
]

#: The paper's Table 1 (reference values, not computed here): alpha1 -> (||x||_inf, measure).
PAPER_TABLE1: dict[int, tuple[float, float]] = {4: (0.9483, 0.4359), 8: (0.3451, 0.3082),
                                                16: (0.1622, 0.2180), 32: (0.0702, 0.1541)}
#: The paper's Table 2 (reference values, not computed here).
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "proposed": {"x_inf": 0.0702, "dtau_inf": 14.00, "tau_inf": 32.38},
    "conventional": {"x_inf": 0.0701, "dtau_inf": 26.42, "tau_inf": 40.52},
}
#: n ~ N(0, 5e-3) read as a variance.
PAPER_NOISE_STD = math.sqrt(5e-3)
#: Our choice for Figure 2's disturbance (not given in the paper), N m.
PAPER_DISTURBANCE = ("0.5*sin(t)", "0.5*sin(2*t)")
#: Relative tolerance of the Table 1 comparison (issue 5's acceptance criterion).
TABLE1_TOLERANCE = 0.15


@dataclass(frozen=True)
class PaperScenario:
    """The simulation settings of the reproduction (defaults: our reading of Section 5)."""

    duration: float = 16.0
    dt: float = 1e-3
    noise_std: float = PAPER_NOISE_STD
    seed: int = 0
    disturbance: tuple[str, ...] = PAPER_DISTURBANCE
    kp: float = 15.0
    ki: float = 15.0
    alpha0: float = 2.0
    alpha1: tuple[float, ...] = (4.0, 8.0, 16.0, 32.0)

    def gains(self, alpha1: float) -> PIDGains:
        return PIDGains([self.kp, self.kp], [self.ki, self.ki], self.alpha0, alpha1)

    def describe(self) -> dict[str, Any]:
        return {
            "model": "paper_2dof (Section 5, as printed)",
            "reference": PaperReference().describe(),
            "initial_state": "zero (property (i)): q = qd = eps = 0 at t = 0",
            "duration_s": self.duration, "dt_s": self.dt,
            "sampling": "zero-order hold at the controller period",
            "noise": noise_description(self.noise_std, 0.0, self.seed),
            "noise_reading": "the paper's n ~ N(0, 5e-3) read as variance 5e-3 (std "
                             f"{PAPER_NOISE_STD:.4f}); velocity measurement only, seen by the "
                             "controller only",
            "disturbance": expression_signal(list(self.disturbance), 2).describe() + " N m",
            "disturbance_note": "Figure 2's disturbance is not given in the paper; this small "
                                "smooth one (d(0) = 0) is our choice, fixed before comparing "
                                "and not tuned to the paper's numbers",
            "state": "x = (eps, e, edot), the true state; eps the exact integral of e",
            "controller_integrator": "eps_{k+1} = eps_k + dt e_k (forward Euler on measured "
                                     "positions), tau_k uses eps_k",
            "delta_tau": "change of the applied torque over one controller period",
            "gains": {"kp": self.kp, "ki": self.ki, "alpha0": self.alpha0,
                      "alpha1": list(self.alpha1)},
            "seed": self.seed,
        }


def _run(scenario: PaperScenario, controller: Any, seed: int | None = None,
         bounds: bool = True) -> SimulationResult:
    return simulate("paper_2dof", controller, "paper", scenario.duration, scenario.dt,
                    disturbance=list(scenario.disturbance), noise_std=scenario.noise_std,
                    seed=scenario.seed if seed is None else seed, bounds=bounds)


@dataclass(frozen=True)
class OmegaSearch:
    """How w_c of the PID-CTC was matched to a target ||x||_inf."""

    omega_c: float
    target: float
    achieved: float
    scan: list[tuple[float, float]]
    bracket: tuple[float, float]
    note: str

    def to_dict(self) -> dict[str, Any]:
        return {"omega_c": self.omega_c, "target_x_inf": self.target,
                "achieved_x_inf": self.achieved, "bracket": list(self.bracket),
                "scan": [[w, x] for w, x in self.scan], "note": self.note}


def match_omega_c(target: float, scenario: PaperScenario | None = None, *,
                  nominal: EulerLagrangeModel | None = None, seed: int | None = None,
                  start: float = 0.5, stop: float = 200.0, factor: float = 1.15,
                  xtol: float = 1e-7) -> OmegaSearch:
    """The smallest w_c whose PID-CTC run (paper's gain rule) has ||x||_inf = ``target``.

    A geometric scan from ``start`` (ratio ``factor``) finds the first w_c with
    ||x||_inf <= target; Brent's method then solves ||x||_inf(w_c) = target on the bracket.
    Unstable runs (non-finite peaks) count as above the target.
    """
    from ..model.robots import paper_2dof, paper_2dof_nominal

    sc = scenario or PaperScenario()
    nominal = nominal or paper_2dof_nominal()
    if not (math.isfinite(target) and target > 0):
        raise ValidationError("target", "a positive ||x||_inf", target)
    probe = ComputedTorquePID.paper_rule(1.0, nominal)
    hz = build_horizon(paper_2dof(), probe, sc.duration, sc.dt, outputs="peaks",
                       compiled="auto")
    r = hz.signal_samples(PaperReference(), expression_signal(list(sc.disturbance), 2))
    noise = hz.noise_samples(sc.noise_std, 0.0, sc.seed if seed is None else seed)
    n = 2

    def x_inf(w: float) -> float:
        g = ComputedTorquePID.paper_rule(w, nominal).gain_values(n)
        pk = hz.evaluate(r=r, noise=noise, **g)["peaks"]
        v = float(np.max(pk[:3 * n]))
        return v if math.isfinite(v) else math.inf

    scan: list[tuple[float, float]] = []
    w = start
    prev = None
    while w <= stop:
        v = x_inf(w)
        scan.append((w, v))
        if v <= target:
            break
        prev = w
        w *= factor
    else:
        raise ValidationError("omega_c", f"a cut-off frequency in [{start}, {stop}] rad/s "
                              f"reaching ||x||_inf = {target:.4g}",
                              f"best {min(v for _, v in scan):.4g}")
    if prev is None:
        return OmegaSearch(w, target, scan[-1][1], scan, (w, w),
                           "the scan's first point already reaches the target")
    wc = brentq(lambda s: x_inf(s) - target, prev, w, xtol=xtol * w, rtol=4 * np.finfo(float).eps)
    return OmegaSearch(float(wc), target, x_inf(wc), scan, (prev, w),
                       "smallest w_c reaching the target (x_inf(w_c) is not monotone: larger "
                       "w_c amplify the velocity noise); geometric scan then Brent's method")


@dataclass(frozen=True, eq=False)
class PaperReproduction:
    """Table 1, Table 2 and the runs of the reproduction."""

    scenario: PaperScenario
    table1: list[dict[str, Any]]
    table2: dict[str, Any]
    runs: dict[float, SimulationResult]
    conventional: SimulationResult
    search: OmegaSearch
    seeds: dict[str, Any] = field(default_factory=dict)
    #: Per alpha1: the closed-loop certificate's status on the noise-free paper scenario.
    closed_loop: dict[float, dict[str, Any]] = field(default_factory=dict)
    #: Long noise-free runs of the gains the closed-loop certificate disproves (peaks per 8 s).
    growth: dict[float, dict[str, Any]] = field(default_factory=dict)

    @property
    def checks(self) -> dict[str, Any]:
        """The acceptance checks of issue 5, each a bool."""
        xs = [row["x_inf"] for row in self.table1]
        prop, conv = self.table2["proposed"], self.table2["conventional"]
        bounds = [r.bounds_held for r in self.runs.values()]
        return {
            "table1_within_15pct": [row["within_15pct"] for row in self.table1],
            "table1_all_within_15pct": all(row["within_15pct"] for row in self.table1),
            "table1_decreasing_in_alpha1": all(a > b for a, b in itertools.pairwise(xs)),
            "table2_dtau_proposed_below_conventional": prop["dtau_inf"] < conv["dtau_inf"],
            "table2_tau_proposed_below_conventional": prop["tau_inf"] < conv["tau_inf"],
            "table2_x_inf_matched": abs(conv["x_inf"] - prop["x_inf"]) <= 1e-4 * prop["x_inf"],
            "sound_bounds_held_in_every_run": all(b is True for b in bounds),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"table1": self.table1, "table2": self.table2, "checks": self.checks,
                "seeds": self.seeds, "settings": self.scenario.describe(),
                "closed_loop": {str(k): v for k, v in self.closed_loop.items()},
                "growth": {str(k): v for k, v in self.growth.items()},
                "paper_values": {"table1": {str(k): {"x_inf": v[0], "measure": v[1]}
                                            for k, v in PAPER_TABLE1.items()},
                                 "table2": PAPER_TABLE2,
                                 "note": "the paper's printed numbers, for comparison only"}}

    def summary(self) -> str:
        s = self.scenario.describe()
        lines = ["Reproduction of the paper's Section 5 (computed here; paper values for "
                 "comparison)", f"  disturbance: {s['disturbance']}  [{s['disturbance_note']}]",
                 f"  noise: {s['noise_reading']}; {s['noise']}",
                 f"  {self.scenario.duration:g} s at dt = {self.scenario.dt * 1e3:g} ms, "
                 "zero-order hold, zero initial state", "",
                 "Table 1  ||x||_inf and sqrt(1/(alpha1 lambda_min(T))), alpha0 = 2, "
                 "K_P = K_I = 15 I",
                 "  alpha1   ||x||_inf  (paper)   rel.diff   seeds min..max     measure  "
                 "(paper)"]
        lines[-1] += "   closed loop"
        for row in self.table1:
            rng = row.get("x_inf_seed_range")
            rtxt = f"{rng[0]:.4f}..{rng[1]:.4f}" if rng else "-"
            cl = self.closed_loop.get(row["alpha1"])
            lines.append(f"  {row['alpha1']:>6g}   {row['x_inf']:.4f}     "
                         f"({row['x_inf_paper']:.4f})  {row['relative_error']:+7.1%}   "
                         f"{rtxt:17s}  {row['measure']:.4f}   ({row['measure_paper']:.4f})"
                         f"   {'' if cl is None else cl['column']}")
        if self.closed_loop:
            lines.append("  closed loop: the closed-loop certificate on the noise-free scenario "
                         "(this disturbance bound, 1 ms zero-order hold); 'unstable' = "
                         "disproved: regulation at the witness q* has an eigenvalue with "
                         "positive real part")
        for a1, g in self.growth.items():
            peaks = ", ".join(f"{v:.3g}" for v in g["window_peaks"])
            lines.append(f"  FINDING: alpha1 = {a1:g} is unstable (the paper's Table 1 shows it "
                         f"bounded over 16 s): noise-free, peak |x| per {g['window']:g} s over "
                         f"{g['duration']:g} s: {peaks}")
        t2 = self.table2
        lines += ["", f"Table 2  proposed (alpha1 = 32) vs PID-CTC with w_c = {t2['omega_c']:.4f} "
                  "rad/s (matched ||x||_inf)",
                  "                 ||x||_inf  ||Delta tau||_inf  ||tau||_inf     (paper: x, "
                  "dtau, tau)"]
        for key, label in (("proposed", "proposed"), ("conventional", "conventional")):
            r, p = t2[key], PAPER_TABLE2[key]
            lines.append(f"  {label:13s}  {r['x_inf']:.4f}     {r['dtau_inf']:8.2f}          "
                         f"{r['tau_inf']:7.2f}      ({p['x_inf']:.4f}, {p['dtau_inf']:.2f}, "
                         f"{p['tau_inf']:.2f})")
        ratio_d = t2["proposed"]["dtau_inf"] / t2["conventional"]["dtau_inf"]
        ratio_t = t2["proposed"]["tau_inf"] / t2["conventional"]["tau_inf"]
        lines.append(f"  proposed/conventional: Delta tau {ratio_d:.0%}, tau {ratio_t:.0%} "
                     "(paper: 53%, 80%)")
        if self.seeds:
            sd = self.seeds
            lines.append(f"  over {sd['count']} noise seeds (w_c matched per seed): proposed "
                         f"below conventional in Delta tau {sd['table2_dtau_lower']}/"
                         f"{sd['count']}, in tau {sd['table2_tau_lower']}/{sd['count']}")
        lines += ["", "Checks:"]
        for k, v in self.checks.items():
            lines.append(f"  {k}: {v}")
        return "\n".join(lines)


def reproduce_paper(scenario: PaperScenario | None = None, *, seeds: int = 10,
                    progress: Callable[[str], None] | None = None,
                    closed_loop: bool = True) -> PaperReproduction:
    """Compute Table 1 and Table 2 of the paper by simulation (see the module docstring).

    Parameters
    ----------
    scenario : PaperScenario, optional
        Settings; the defaults are our reading of Section 5.
    seeds : int
        Also repeat Table 1 and Table 2 (with w_c matched per seed) over this many noise seeds
        0..seeds-1, to show how much the noise realisation moves the numbers (0: skip).
    progress : callable(str), optional
        Receives a line per stage.
    closed_loop : bool
        Add the closed-loop certificate per alpha1 (Table 1's closed-loop column) and, for the
        gains it disproves, a long noise-free run that shows the growth.
    """
    from ..certify.certificate import certify

    sc = scenario or PaperScenario()
    say = progress or (lambda _msg: None)
    runs: dict[float, SimulationResult] = {}
    table1 = []
    for a1 in sc.alpha1:
        say(f"simulating alpha1 = {a1:g}")
        g = sc.gains(a1)
        res = _run(sc, ModelFreePID(g))
        runs[a1] = res
        measure = certify(g, sdp=False, peak=False).paper_measure
        paper = PAPER_TABLE1.get(int(a1)) if float(a1).is_integer() else None
        x = res.metrics["x_inf"]
        row = {"alpha1": a1, "x_inf": x, "x_inf_paper": None if paper is None else paper[0],
               "measure": measure, "measure_paper": None if paper is None else paper[1]}
        if paper is not None:
            row["relative_error"] = (x - paper[0]) / paper[0]
            row["within_15pct"] = abs(x - paper[0]) <= TABLE1_TOLERANCE * paper[0]
        row["x_bound"] = {b["method"]: b["x"] for b in res.x_bound}
        row["bounds_held"] = res.bounds_held
        row["dominant"] = max(("eps", "e", "edot"), key=lambda k: res.metrics[f"{k}_inf"])
        table1.append(row)
    proposed = runs[max(sc.alpha1)]
    target = proposed.metrics["x_inf"]
    say(f"matching w_c of the PID-CTC to ||x||_inf = {target:.4f}")
    search = match_omega_c(target, sc)
    conv = _run(sc, ComputedTorquePID.paper_rule(search.omega_c))

    def cols(r: SimulationResult) -> dict[str, float]:
        return {k: r.metrics[k] for k in ("x_inf", "dtau_inf", "tau_inf")}

    table2 = {"proposed": cols(proposed), "conventional": cols(conv),
              "omega_c": search.omega_c, "alpha1": max(sc.alpha1),
              "conventional_gains": {"kd": 2 * search.omega_c, "kp": search.omega_c ** 2,
                                     "ki": 2 * search.omega_c ** 3},
              "search": search.to_dict(),
              "paper": PAPER_TABLE2}
    seed_info: dict[str, Any] = {}
    if seeds:
        say(f"repeating over {seeds} noise seeds")
        seed_info = _seed_spread(sc, seeds, table1)
    closed, growth = {}, {}
    if closed_loop:
        say("closed-loop certificates")
        closed = {a1: _closed_loop(sc, a1) for a1 in sc.alpha1}
        for a1, cl in closed.items():
            if cl["status"] == "disproved":
                say(f"long noise-free run of alpha1 = {a1:g}")
                growth[a1] = _growth(sc, a1)
    return PaperReproduction(sc, table1, table2, runs, conv, search, seed_info, closed, growth)


#: sup |d(t)|_2 of PAPER_DISTURBANCE: each component is at most 0.5 (sound, not tight).
PAPER_DISTURBANCE_BOUND = 0.5 * math.sqrt(2) * (1 + 1e-12)
#: Length and window of the long runs that show the growth of the unstable loops.
GROWTH_DURATION, GROWTH_WINDOW = 96.0, 8.0


def _closed_loop(sc: PaperScenario, alpha1: float) -> dict[str, Any]:
    """The closed-loop certificate of one Table 1 column (noise-free paper scenario)."""
    from ..certify.certificate import PAPER_REFERENCE, closed_loop_step
    from ..model.load import load_model

    res = closed_loop_step(sc.gains(alpha1), load_model("paper_2dof"), PAPER_REFERENCE,
                           PAPER_DISTURBANCE_BOUND if sc.disturbance == PAPER_DISTURBANCE
                           else float("inf"), sc.dt, None, None)
    out = {"status": res.status.value, "summary": res.summary()}
    if res.witness is not None:
        w = res.witness
        out.update(witness_q=list(w.q), eigenvalue=[w.eigenvalue.real, w.eigenvalue.imag],
                   column=f"unstable (Re {w.eigenvalue.real:+.3g} at q* = "
                          f"({w.q[0]:.3g}, {w.q[1]:.3g}))")
    elif res.bounds is not None:
        out.update(x_inf_bound=res.bounds.x_inf,
                   column=f"proved, ||x|| <= {res.bounds.x_inf:.3g}")
    else:
        out.update(failed=res.failed, column="not proved")
    return out


def _growth(sc: PaperScenario, alpha1: float) -> dict[str, Any]:
    """Peak |x| per window of a long noise-free run (the growth of an unstable loop)."""
    res = simulate("paper_2dof", ModelFreePID(sc.gains(alpha1)), "paper", GROWTH_DURATION,
                   sc.dt, disturbance=list(sc.disturbance), bounds=False)
    X = np.abs(np.hstack([res.eps, res.e, res.edot]))
    X = np.where(np.isfinite(X), X, np.inf).max(axis=1)
    k = round(GROWTH_WINDOW / sc.dt)
    peaks = [float(X[i:i + k].max()) for i in range(0, len(X), k)]
    return {"duration": GROWTH_DURATION, "window": GROWTH_WINDOW, "window_peaks": peaks,
            "diverged_at": res.diverged_at, "noise": "none"}


def _seed_spread(sc: PaperScenario, count: int, table1: list[dict[str, Any]]) -> dict[str, Any]:
    per_alpha: dict[float, list[float]] = {a1: [] for a1 in sc.alpha1}
    dlow = tlow = 0
    ratios = []
    for s in range(count):
        for a1 in sc.alpha1:
            res = _run(sc, ModelFreePID(sc.gains(a1)), seed=s, bounds=False)
            per_alpha[a1].append(res.metrics["x_inf"])
        prop = _run(sc, ModelFreePID(sc.gains(max(sc.alpha1))), seed=s, bounds=False)
        search = match_omega_c(prop.metrics["x_inf"], sc, seed=s)
        conv = _run(sc, ComputedTorquePID.paper_rule(search.omega_c), seed=s, bounds=False)
        dlow += prop.metrics["dtau_inf"] < conv.metrics["dtau_inf"]
        tlow += prop.metrics["tau_inf"] < conv.metrics["tau_inf"]
        ratios.append((prop.metrics["dtau_inf"] / conv.metrics["dtau_inf"],
                       prop.metrics["tau_inf"] / conv.metrics["tau_inf"], search.omega_c))
    for row in table1:
        vals = per_alpha[row["alpha1"]]
        row["x_inf_seed_range"] = [min(vals), max(vals)]
        if row["x_inf_paper"] is not None:
            p = row["x_inf_paper"]
            row["seeds_within_15pct"] = int(sum(abs(v - p) <= TABLE1_TOLERANCE * p
                                                for v in vals))
    arr = np.array(ratios)
    return {"count": count, "seeds": list(range(count)),
            "table2_dtau_lower": int(dlow), "table2_tau_lower": int(tlow),
            "dtau_ratio_range": [float(arr[:, 0].min()), float(arr[:, 0].max())],
            "tau_ratio_range": [float(arr[:, 1].min()), float(arr[:, 1].max())],
            "omega_c_range": [float(arr[:, 2].min()), float(arr[:, 2].max())]}
