"""The ``tracking`` objective (auto-tuning, the paper's stated future work).

minimise   (1/S) sum_s  max_{t <= T_v} |x_s(t)|_inf        (or |e_s(t)|_inf)
subject to the shared constraints of every objective (:meth:`GainVariables.shared`: (4.2) with
           margin, the loop guards, and the torque model of every limit over T_v, its a_k the
           noise-free simulated torque at the gains)

over log K_P, log K_I, log alpha1, where x_s is the simulated nonlinear closed loop of design run
s: the spec's trajectory over the validation horizon T_v, once without noise and once per noise
seed of :func:`~elgain_opt.design.validation_plan.design_seeds` (never a validation seed). Why
this formulation (figures in the README and benchmarks/bench_design.py):

* the horizon T_v, not the spec's duration: the slow mode of the integral action (time
  constant about K_P/K_I) is not settled after one duration, and optimising over it alone
  learns to keep K_I small so eps has no time to grow (K_I,2 = 4.6 on the shipped example:
  ||x||_inf 0.0168 over 8 s but 0.0385 over 32 s);
* the noise-free run beside noisy ones, and their *mean* peak: with velocity noise the peak
  of x is often the peak of edot, an extreme of the noise; a minimax over noisy runs alone
  leaves the deterministic error (eps) free to grow up to that extreme, which fresh seeds
  then expose (over 32 s of design runs with 3 seeds: 0.0270 worst over 20 fresh seeds at
  32 s against paper's 0.0267; with the noise-free run and one seed over 16 s: 0.0265);
* the limits through the torque model, as for ``paper``: a limit checked on the design runs
  themselves would be fitted to their noise the same way; the validation runs (fresh seeds)
  check them.

The max over time is kept exact (no smoothing): the problem is solved by trust-region
sequential linear programming for minimax problems (Madsen, "An algorithm for minimax solution
of overdetermined systems of non-linear equations", J. Inst. Maths Applics 16, 1975). Each
iteration linearises |x_s(t_j)| at the samples j that can become the maximum (per state
component the largest sample in every window of 50 ms that reaches half the run's peak) and the
shared constraints, solves the LP (HiGHS through CasADi) for a step within the trust region,
and accepts it if the true objective falls by at least a tenth of the predicted decrease at a
feasible point. The sensitivities dx_s(t_j)/dtheta come from forward differences of the
compiled horizon (n_theta extra simulations per run give the whole trajectory's), which is
cheaper than its forward or reverse derivatives here (benchmarks/bench_design.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ValidationError
from ..gains import PIDGains
from .constraints import ActiveConstraint, ConstraintKind, Side
from .nlp import GainVariables, Solution, binds, bound_record, var_names
from .problem import DesignProblem, with_simulated_load
from .validation_plan import design_seeds

__all__ = ["DesignRuns", "TrackingOptions", "solve_tracking", "window_peaks"]

Progress = Callable[[str], None]


def _quiet(_: str) -> None:
    return None


@dataclass(frozen=True)
class TrackingOptions:
    """Settings of the tracking SLP.

    Attributes
    ----------
    seeds : int
        Noisy design runs (noise seeds), besides the noise-free one.
    iterations : int
        At most this many LPs.
    radius, min_radius, max_radius : float
        Trust region in log gains (initial, stop below, largest).
    window : float
        Candidate window [s]: one sample per window and state component.
    fraction : float
        Candidates reach at least this fraction of their run's peak.
    fd_step : float
        Forward-difference step in log gains.
    rtol : float
        Stop when the predicted decrease is below rtol x the objective (0.1 %: less is below
        what a fresh noise seed changes).
    stay : float
        Weight of the L1 norm of the step (relative to the objective, per unit of log gain).
    """

    seeds: int = 1
    iterations: int = 12
    radius: float = 0.3
    min_radius: float = 1e-3
    max_radius: float = 2.0
    window: float = 0.05
    fraction: float = 0.5
    fd_step: float = 1e-6
    rtol: float = 1e-3
    stay: float = 1e-4

    def __post_init__(self) -> None:
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise ValidationError("tracking.seeds", "a whole number >= 1", self.seeds)


def window_peaks(a: np.ndarray, width: int, threshold: float) -> np.ndarray:
    """Indices of the largest sample of ``a`` in every window of ``width`` samples, of those
    that reach ``threshold``."""
    a = np.asarray(a, dtype=float)
    N = a.size
    full = N // width * width
    parts = []
    if full:
        parts.append(a[:full].reshape(-1, width).argmax(axis=1) + np.arange(full // width) * width)
    if full < N:
        parts.append(np.array([full + int(a[full:].argmax())]))
    idx = np.concatenate(parts)
    return idx[a[idx] >= threshold]


class DesignRuns:
    """The design runs as compiled simulations of the log gains theta over T_v: the noise-free
    run (the deterministic tracking error, which a noise peak could otherwise hide, and the
    torque model's a_k) and one noisy run per design seed."""

    def __init__(self, p: DesignProblem, seeds: Sequence[int], metric: str):
        self.p = p
        self.loop = p.loop  # the nominal scenario, with the spec's effects
        s = p.spec
        self.seeds = tuple(seeds)
        self.noises = [None, *(self.loop.noise(s.velocity_noise_std, s.position_noise_std, seed)
                               for seed in self.seeds)]
        self.labels = ("noise-free", *(f"noise seed {seed}" for seed in self.seeds))
        self.rows = ("eps", "e", "edot") if metric == "x" else ("e",)
        self.simulations = 0
        self._tau: tuple[bytes, np.ndarray] | None = None

    def gains(self, theta: np.ndarray) -> PIDGains:
        n = self.p.n
        return PIDGains(np.exp(theta[:n]), np.exp(theta[n:2 * n]), self.p.spec.alpha0,
                        float(math.exp(theta[2 * n])))

    def _eval(self, g: PIDGains, noise: np.ndarray | None) -> dict[str, np.ndarray]:
        self.simulations += 1
        return self.loop.run(g, noise)

    def states(self, theta: np.ndarray) -> list[np.ndarray]:
        """Per design run the metric's states, (N, R), time-major."""
        g = self.gains(theta)
        out = []
        for noise in self.noises:
            res = self._eval(g, noise)
            if noise is None:  # kept for the torque model at this theta
                self._tau = (theta.tobytes(), np.array(res["tau"]))
            out.append(np.concatenate([res[k] for k in self.rows], axis=1))
        return out

    def noise_free_torque(self, theta: np.ndarray) -> np.ndarray:
        """tau of the noise-free run at theta (N x n), from :meth:`states` when it ran there."""
        if self._tau is not None and self._tau[0] == theta.tobytes():
            return self._tau[1]
        return np.array(self._eval(self.gains(theta), None)["tau"])


def _objective(states: Sequence[np.ndarray]) -> float:
    peaks = [float(np.abs(X).max()) if np.all(np.isfinite(X)) else math.inf for X in states]
    return float(np.mean(peaks))


@dataclass(frozen=True, eq=False)
class _Point:
    """An iterate: theta, its runs, objective, and the problem with a_k simulated there."""

    theta: np.ndarray
    states: list[np.ndarray]
    value: float
    problem: DesignProblem
    shared: ca.Function  # theta -> (g, dg/dtheta) of the shared constraints
    lb: np.ndarray
    ub: np.ndarray
    gv: GainVariables

    def feasible(self) -> bool:
        g = np.asarray(self.shared(self.theta)[0]).ravel()
        return bool(math.isfinite(self.value) and np.all(g >= self.lb - 1e-9)
                    and np.all(g <= self.ub + 1e-9))


def _point(p: DesignProblem, runs: DesignRuns, theta: np.ndarray, *,
           own_load: bool = True, states: list[np.ndarray] | None = None) -> _Point:
    """The iterate at theta; with ``own_load`` its torque model's a_k is simulated at theta
    (a trial point keeps its parent's: it is re-read at theta once accepted)."""
    states = runs.states(theta) if states is None else states
    pt = with_simulated_load(p, runs.noise_free_torque(theta), runs.gains(theta)) \
        if own_load else p
    gv = GainVariables(pt, extra=0)
    gv.shared()
    g = ca.vertcat(*gv.g.exprs)
    fun = ca.Function("shared", [gv.x], [g, ca.jacobian(g, gv.x)])
    return _Point(theta, states, _objective(states), pt, fun, np.array(gv.g.lb),
                  np.array(gv.g.ub), gv)


def _restored(p: DesignProblem, runs: DesignRuns, pt: _Point) -> _Point:
    """The start, with alpha scaled onto the torque model if it is just outside it.

    The paper solution sits on a torque-model limit computed from a_k at an earlier iterate;
    with a_k simulated at the start itself it may be outside by a hair. Noise torque is
    proportional to alpha, so alpha times min(S / std) restores it (K_I capped by the guards).
    """
    for _ in range(3):  # a_k moves a little with alpha: a second pass settles it
        if pt.feasible():
            return pt
        g = np.asarray(pt.shared(pt.theta)[0]).ravel()
        model_rows = [k for k, row in enumerate(pt.gv.g.rows)
                      if row.kind is ConstraintKind.TORQUE_MODEL]
        excess = max((g[k] - pt.ub[k] for k in model_rows), default=0.0)
        gains = runs.gains(pt.theta)
        alpha = gains.alpha * math.exp(-excess - 1e-6)
        a1 = alpha - gains.alpha0
        if excess <= 0 or a1 <= p.spec.alpha1_bounds[0]:
            return pt
        ki = np.minimum(gains.ki, p.guards.ki_cap(alpha, gains.kp) * (1 - 1e-9))
        pt = _point(p, runs, np.r_[np.log(gains.kp), np.log(ki), math.log(a1)])
    return pt


def _lp_rows(runs: DesignRuns, pt: _Point, opts: TrackingOptions
             ) -> tuple[np.ndarray, np.ndarray, int]:
    """Linearised |x_s(t_j)| <= t_s at the candidate samples, scaled by the objective:
    rows [sign J_sj / f, -e_s] z <= -|x_sj| / f, z = (step, t_1..t_S). Costs n_theta
    simulations per run (forward differences)."""
    nth = pt.theta.size
    S = len(pt.states)
    width = max(1, round(opts.window / runs.p.spec.period))
    f = pt.value
    shifted = []
    for k in range(nth):
        th = pt.theta.copy()
        th[k] += opts.fd_step
        shifted.append(runs.states(th))
    A, b = [], []
    for s, X in enumerate(pt.states):
        absX = np.abs(X)
        for c in range(X.shape[1]):
            for j in window_peaks(absX[:, c], width, opts.fraction * absX.max()):
                J = np.array([(shifted[k][s][j, c] - X[j, c]) / opts.fd_step
                              for k in range(nth)])
                t = np.zeros(S)
                t[s] = -1.0
                A.append(np.r_[np.sign(X[j, c]) * J / f, t])
                b.append(-absX[j, c] / f)
    return np.array(A), np.array(b), len(A)


def _solve_lp(pt: _Point, A: np.ndarray, b: np.ndarray, radius: float, stay: float
              ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """The trust-region LP in z = (step, t_1..t_S, w): minimise mean t_s + stay sum w_k with
    w_k >= |step_k|. The small L1 term keeps gains the objective does not depend on where
    they are (a minimax LP leaves them anywhere in the trust region). Returns the step, the
    predicted objective / f, and the multipliers of the shared rows and of the step bounds."""
    nth, S = pt.theta.size, A.shape[1] - pt.theta.size
    g, Jg = pt.shared(pt.theta)
    g, Jg = np.asarray(g).ravel(), np.asarray(Jg)
    eye = np.eye(nth)
    A_all = np.vstack([np.c_[A, np.zeros((A.shape[0], nth))],
                       np.c_[Jg, np.zeros((Jg.shape[0], S + nth))],
                       np.c_[eye, np.zeros((nth, S)), -eye],      # step - w <= 0
                       np.c_[-eye, np.zeros((nth, S)), -eye]])    # -step - w <= 0
    lba = np.r_[np.full(A.shape[0], -np.inf), pt.lb - g, np.full(2 * nth, -np.inf)]
    uba = np.r_[b, pt.ub - g, np.zeros(2 * nth)]
    lbx, ubx = np.array(pt.gv.lbx), np.array(pt.gv.ubx)
    lbz = np.r_[np.maximum(lbx - pt.theta, -radius), np.full(S, -np.inf), np.zeros(nth)]
    ubz = np.r_[np.minimum(ubx - pt.theta, radius), np.full(S, np.inf), np.full(nth, np.inf)]
    cost = np.r_[np.zeros(nth), np.full(S, 1.0 / S), np.full(nth, stay)]
    dm = ca.DM(A_all)
    size = nth + S + nth
    lp = ca.conic("tracking_lp", "highs", {"a": dm.sparsity(), "h": ca.Sparsity(size, size)},
                  {"highs": {"output_flag": False}, "error_on_fail": False})
    sol = lp(g=cost, a=dm, lba=lba, uba=uba, lbx=lbz, ubx=ubz)
    z = np.asarray(sol["x"]).ravel()
    lam_a = np.asarray(sol["lam_a"]).ravel()[A.shape[0]:A.shape[0] + Jg.shape[0]]
    lam_x = np.asarray(sol["lam_x"]).ravel()[:nth]
    return z[:nth], float(np.mean(z[nth:nth + S])), lam_a, lam_x


def solve_tracking(p: DesignProblem, start: PIDGains, *, metric: str = "x",
                   progress: Progress = _quiet,
                   options: TrackingOptions | None = None) -> Solution:
    """``tracking``: minimise the mean simulated ||x||_inf (or ||e||_inf) of the design runs.

    Starts from ``start`` (the validated ``paper`` gains, which meet the shared constraints)
    and keeps every iterate feasible; the result is the last accepted iterate.
    """
    t0 = time.perf_counter()
    opts = TrackingOptions() if options is None else options
    seeds = design_seeds(p.spec.noise_seed, opts.seeds,
                         avoid=(sc.noise_seed for sc in p.scenarios.scenarios))
    runs = DesignRuns(p, seeds, metric)
    theta0 = np.array([*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)])
    pt = _restored(p, runs, _point(p, runs, theta0))
    start_value = pt.value
    if not pt.feasible():
        progress("tracking: the paper start breaks a shared constraint at its own simulated "
                 "torque; it is kept")
    progress(f"tracking: start (paper solution): mean ||{metric}||_inf of {len(runs.noises)} "
             f"design runs over {p.horizon:g} s = {pt.value:.5f}")
    radius = opts.radius
    history: list[dict[str, Any]] = []
    last = (pt, np.zeros(len(pt.lb)), np.zeros(pt.theta.size), 0.0)  # the last LP's duals
    lps = 0
    converged = False
    while pt.feasible() and lps < opts.iterations and radius >= opts.min_radius:
        A, b, rows = _lp_rows(runs, pt, opts)
        while lps < opts.iterations and radius >= opts.min_radius:
            lps += 1
            step, pred, lam_a, lam_x = _solve_lp(pt, A, b, radius, opts.stay)
            last = (pt, lam_a, lam_x, radius)
            predicted = pt.value * (1 - pred)
            trial = _point(pt.problem, runs, pt.theta + step, own_load=False)
            if not trial.feasible() and math.isfinite(trial.value):
                # a step to the LP's vertex leaves a curved constraint by its linearisation
                # error: bring alpha (and K_I) back onto it rather than shrink the region
                trial = _restored(p, runs, _point(p, runs, trial.theta, states=trial.states))
            rho = (pt.value - trial.value) / predicted if predicted > 0 else -math.inf
            accepted = trial.feasible() and rho > 0.1
            history.append({"lp": lps, "radius": radius, "objective": pt.value,
                            "predicted": pt.value * pred, "trial": trial.value,
                            "accepted": bool(accepted), "candidates": rows,
                            "simulations": runs.simulations})
            if accepted:
                if rho > 0.75 and np.abs(step).max() > 0.9 * radius:
                    radius = min(2 * radius, opts.max_radius)
                converged = predicted < opts.rtol * pt.value
                pt = trial if trial.problem is not pt.problem else _restored(
                    p, runs, _point(p, runs, trial.theta, states=trial.states))
                break
            radius /= 4
        else:
            break
        if converged:
            break
    gains = runs.gains(pt.theta)
    progress(f"tracking: {lps} LPs, {runs.simulations} simulations: mean ||{metric}||_inf "
             f"= {pt.value:.5f}")
    return Solution(gains, pt.value, f"mean simulated ||{metric}||_inf of {len(runs.noises)} "
                    f"design runs over {p.horizon:g} s ({', '.join(runs.labels)})",
                    "converged" if lps < opts.iterations else "iteration limit", True, lps,
                    time.perf_counter() - t0,
                    tuple(_active(*last)),
                    {"start_metric": start_value, "design_seeds": list(seeds),
                     "design_seed": seeds[0], "horizon": p.horizon,
                     "simulations": runs.simulations, "history": history,
                     "solver": "trust-region SLP (HiGHS)",
                     "method": "trust-region SLP for minimax (exact maxima), forward-difference "
                               "sensitivities of the compiled horizon, LPs by HiGHS"})


def _active(pt: _Point, lam_a: np.ndarray, lam_x: np.ndarray, radius: float
            ) -> list[ActiveConstraint]:
    """Binding shared rows and box bounds at the point of the last LP, by its multipliers (the
    objective is scaled by its value and the constraints are logs, so they are elasticities as
    in the model NLPs; :func:`~elgain_opt.design.nlp.binds`). A step bound is the box's only
    where the box is nearer than the trust region."""
    out = []
    g = np.asarray(pt.shared(pt.theta)[0]).ravel()
    for k, row in enumerate(pt.gv.g.rows):
        lam = float(lam_a[k]) if k < lam_a.size else 0.0
        side, lim = (Side.UPPER, row.ub) if lam > 0 else (Side.LOWER, row.lb)
        if not math.isfinite(lim):
            continue
        slack = lim - g[k] if side is Side.UPPER else g[k] - lim
        if binds(lam, slack):
            rd = row.report(pt.theta) if row.report is not None else None
            out.append(ActiveConstraint(row.name, row.kind, side, lam,
                                        None if rd is None else rd.value,
                                        None if rd is None else rd.limit,
                                        None if rd is None else rd.median,
                                        "" if rd is None else rd.meaning, row.joint))
    n = pt.problem.n
    for k, name in enumerate(var_names(n)):
        lam = float(lam_x[k])
        side, lim = (Side.UPPER, pt.gv.ubx[k]) if lam > 0 else (Side.LOWER, pt.gv.lbx[k])
        slack = lim - pt.theta[k] if side is Side.UPPER else pt.theta[k] - lim
        if slack < radius and binds(lam, slack):
            out.append(bound_record(pt.gv, k, name, side, lam, pt.theta[k], lim))
    return out
