"""Gain design from a performance specification: ``design(spec) -> GainDesign``.

Three objectives, each a CasADi NLP solved by IPOPT over the diagonals of K_P, K_I and alpha1
(alpha0 fixed by the spec), in logarithmic variables (positivity for free, uniform scaling):

``paper`` (Section 4.2)
    maximise alpha1 lambda_min(T) (Theorem 2), i.e. minimise the paper's measure
    sqrt(1 / (alpha1 lambda_min(T))). lambda_min(T) enters through an epigraph variable t and
    the joint blocks T_i of T (T is a permutation of n 3 x 3 blocks): t <= lambda_min(T) iff
    T_i - t I >= 0 for every joint, and a symmetric 3 x 3 matrix is positive *semi*definite iff
    all seven of its principal minors are >= 0 -- an exact description, not only a necessary one
    (leading minors alone would not do). Each minor is divided by the product of the
    corresponding diagonal entries of T_i (positive), which keeps its sign and scales it to O(1).
``bound``
    minimise the sound level-set bound on ||x||_inf
    (:func:`elgain_opt.certify.peak.level_set_core`):
    |x_k| <= W sqrt((P_i(m_lo I)^{-1})_kk / (alpha0 c)) with c <= lambda_min of the pencil
    (Q_i, P_i(m_hi I)), written exactly as Q_i - c P_i(m_hi I) >= 0 through principal minors,
    and W the modelled sup |w_eff|_2 (:mod:`elgain_opt.design.torque_model`), refined once from a
    simulation.
``tracking`` (auto-tuning, the paper's stated future work)
    minimise the simulated ||x||_inf (or ||e||_inf) of the nonlinear closed loop on the spec's
    trajectory, with a fixed noise realisation (the spec's seed), subject to the simulated
    ||tau_i||_inf and ||Delta tau_i||_inf limits and the torque model's noise constraints,
    started from the ``paper`` solution. The simulation is one CasADi function of the gains
    (:func:`elgain_opt.simulate.horizon.build_horizon`), so IPOPT gets exact gradients. Maxima over
    time are non-smooth; they are replaced by a log-sum-exp surrogate whose sharpness grows in
    stages (continuation). LSE >= max, so the surrogate limits are conservative; the values
    reported, and those that select the result, are always the true maxima.

Constraints shared by all objectives:

* K_P,i^2 >= (2 + margin) K_I,i (the condition of (4.2), with room);
* the torque model of :mod:`elgain_opt.design.torque_model` for every torque and torque-rate limit,
at
  the design confidence (default 0.95 that a fresh noise draw meets every limit). Its
  noise-free torque a_k starts as the inverse dynamics along q_d; ``paper`` and ``bound`` are
  then solved once more with a_k from a noise-free simulation at the first solution
  (:func:`refine_load`), which adds what the tracking error costs in torque;
* a stability guard alpha K_P,i >= f m^* K_I,i (f = ``stability_factor``, default 2). The
  theory treats w of (4.3) as exogenous, but w contains M (K_P edot + K_I e): the loop
  M e''' + alpha e'' + alpha K_P e' + alpha K_I e = 0 (constant M, no gravity) is unstable when
  alpha K_P < M K_I, whatever Theorem 1 says (e.g. K_P = 50, K_I = 400, alpha = 34 diverges on
  the paper's arm). alpha K_P,i > m^* K_I,i is the Routh-Hurwitz condition with M = m^* I and,
  for constant M between m_lo I and m^* I with diagonal gains, implies Hurwitz stability in our
  randomised tests (tests/test_design.py); the factor f keeps room for the nonlinear terms;
* a sampling guard alpha dt <= m_lo (the velocity loop of the zero-order-hold controller,
  M (qd_{k+1} - qd_k) = -alpha dt qd_k, needs alpha dt < 2 m_lo; half of that is kept). With one
  scalar alpha for all joints, the lightest mode of M limits it: a light distal link without
  reflected drive inertia allows only a small alpha.

Every result is certified (:func:`elgain_opt.certify.certificate.certify`) and validated by a fresh
simulation with noise (seed ``noise_seed + 1``; ``tracking`` optimises on ``noise_seed``). If
the validation run breaks a limit -- the torque model is an approximation -- alpha1 is scaled
down (K_I with it where the stability guard needs) until the run meets every limit; the report
says so. A specification that cannot be met raises
:class:`~elgain_opt.errors.SpecificationInfeasible` naming the binding limit and the best value
reached; gains that break a limit in the validation run are never returned.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from ..certify.joint_blocks import p_block, q_block, t_block
from ..errors import SpecificationInfeasible, ValidationError
from ..gains import PIDGains
from ..model.euler_lagrange import EulerLagrangeModel
from ..simulate.signals import Reference, Signal, expression_signal, make_reference
from .spec import OBJECTIVES, PerformanceSpec
from .torque_model import (
    NoiseLevels,
    ReferenceLoad,
    max_noise_std,
    peak_quantile,
    per_limit_beta,
    reference_load,
    vector_peak_median,
)

__all__ = ["DesignProblem", "GainDesign", "design", "prepare", "psd3_minors"]

Progress = Callable[[str], None]

#: Paper's hand-picked gains of Section 5 (for comparison only; never a computed result).
PAPER_HAND_PICKED = {"kp": 15.0, "ki": 15.0, "alpha0": 2.0, "alpha1": 32.0}

_MAX_BACKOFF = 12
#: Sharpness of the log-sum-exp surrogate of the maxima in ``tracking``, stage by stage.
_KAPPAS = (100.0, 1000.0)


def _quiet(_: str) -> None:
    return None


# ---- exact PSD conditions of 3 x 3 blocks ---------------------------------------------------

_SUBSETS = ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2))


def psd3_minors(A: Sequence[Sequence[Any]], scale: Sequence[Any] | None = None) -> list[Any]:
    """The seven principal minors of a symmetric 3 x 3 matrix, optionally normalised.

    A symmetric matrix is positive semidefinite iff every principal minor is >= 0 (not only the
    leading ones), so ``all(m >= 0 for m in psd3_minors(A))`` is exactly ``A >= 0``. With
    ``scale`` (positive numbers d_i) minor S is divided by prod_{i in S} d_i, which keeps its
    sign. Works on floats, Fractions and CasADi symbols.
    """
    out = []
    for s in _SUBSETS:
        if len(s) == 1:
            m = A[s[0]][s[0]]
        elif len(s) == 2:
            i, j = s
            m = A[i][i] * A[j][j] - A[i][j] * A[j][i]
        else:
            m = (A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1])
                 - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0])
                 + A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]))
        if scale is not None:
            for i in s:
                m = m / scale[i]
        out.append(m)
    return out


# ---- the problem shared by the objectives -----------------------------------------------------

@dataclass(frozen=True, eq=False)
class DesignProblem:
    """A specification resolved against its model: everything the objectives share.

    Attributes
    ----------
    spec : PerformanceSpec
        Per-joint limits broadcast (:meth:`PerformanceSpec.for_joints`).
    load_source : str
        Where a_k (the noise-free torque) comes from: the reference's inverse dynamics, or a
        noise-free simulation at a solution (:func:`refine_load`).
    model : EulerLagrangeModel
    reference : Reference
    disturbance : Signal
    disturbance_text : str
        What disturbance is simulated (a representative one when the spec gives only a bound).
    load : ReferenceLoad
        Torque the reference needs at the controller samples.
    noise : NoiseLevels
    inertia : (Bound, Bound)
        m_lo, m^* of (3.3) (certified where the model allows).
    torque_limit, rate_limit : ndarray (n,)
    confidence, beta : float
        Design confidence p and the per-limit failure probability (1 - p) / (number of limits).
    S_tau, S_rate : ndarray (n,)
        Largest admissible noise-torque standard deviations per joint (torque model).
    stability_factor : float
    validation_seed : int
    """

    spec: PerformanceSpec
    model: EulerLagrangeModel
    reference: Reference
    disturbance: Signal
    disturbance_text: str
    load: ReferenceLoad
    noise: NoiseLevels
    inertia: tuple[Any, Any]
    torque_limit: np.ndarray
    rate_limit: np.ndarray
    confidence: float
    beta: float
    S_tau: np.ndarray
    S_rate: np.ndarray
    stability_factor: float
    validation_seed: int
    timings: dict[str, float] = field(default_factory=dict)
    load_source: str = "inverse dynamics along the reference minus the disturbance"

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def m_lo(self) -> float:
        return float(self.inertia[0].value)

    @property
    def m_hi(self) -> float:
        return float(self.inertia[1].value)

    @property
    def alpha_max_sampling(self) -> float:
        """Sampling guard: alpha dt <= m_lo."""
        return self.m_lo / self.spec.period

    def predicted_peaks(self, gains: PIDGains) -> dict[str, list[float]]:
        """The torque model's predicted peaks per joint: median and 1 - beta quantile."""
        out: dict[str, list[float]] = {"tau_median": [], "tau_bound": [], "dtau_median": [],
                                       "dtau_bound": []}
        for i in range(self.n):
            s = float(self.noise.torque_std(gains.alpha, gains.kp[i], gains.ki[i]))
            r = float(self.noise.rate_std(gains.alpha, gains.kp[i], gains.ki[i]))
            a, da = self.load.tau[:, i], self.load.dtau[:, i]
            out["tau_median"].append(peak_quantile(a, s, 0.5))
            out["tau_bound"].append(peak_quantile(a, s, 1 - self.beta))
            out["dtau_median"].append(peak_quantile(da, r, 0.5))
            out["dtau_bound"].append(peak_quantile(da, r, 1 - self.beta))
        return out

    def w_model(self, alpha: Any, kp: Sequence[Any], ki: Sequence[Any], offset: float = 0.0
                ) -> Any:
        """Modelled W = sup |w_eff|_2: sup |a_k|_2 + median sup |noise torque|_2 (+ offset)."""
        n = self.n
        if self.noise.zero:
            return self.load.w_peak + offset + 0 * alpha
        ss = sum(self.noise.torque_std(alpha, kp[i], ki[i]) ** 2 for i in range(n))
        q = vector_peak_median(n, len(self.load.t))
        return self.load.w_peak + offset + q * (ss / n) ** 0.5

    def describe_model(self) -> dict[str, Any]:
        return {
            "load": self.load_source,
            "torque_needed_by_reference": self.load.peak.tolist(),
            "torque_needed_at_t": self.load.peak_time.tolist(),
            "rate_needed_by_reference": self.load.rate_peak.tolist(),
            "w_at_zero_error": self.load.w_peak,
            "max_noise_torque_std": [None if not math.isfinite(v) else float(v)
                                     for v in self.S_tau],
            "max_noise_rate_std": [None if not math.isfinite(v) else float(v)
                                   for v in self.S_rate],
            "confidence": self.confidence, "beta_per_limit": self.beta,
            "inertia_bounds": [self.m_lo, self.m_hi],
            "inertia_certified": bool(self.inertia[0].certified and self.inertia[1].certified),
            "stability_factor": self.stability_factor,
            "alpha_max_sampling": self.alpha_max_sampling,
            "description": (
                "tau_i(t_k) ~ a_i(t_k) + s_i zeta, Delta tau_i ~ Delta a_i + r_i zeta' with "
                "a = inverse dynamics along q_d minus d, s_i = alpha sqrt(s_v^2 + K_P,i^2 s_q^2 "
                "+ K_I,i^2 dt T s_q^2), r_i = alpha sqrt(2 s_v^2 + (K_P,i^2 + (K_P,i - K_I,i "
                "dt)^2) s_q^2); each limit met with probability >= 1 - beta (independent "
                "Gaussian maxima), all with >= confidence (union bound)"),
        }


def _representative_disturbance(bound: float, n: int) -> tuple[str, ...]:
    """A smooth d(t) with |d(t)|_2 <= bound and d(0) = 0, for validation when only a bound is
    given: d_i = bound / sqrt(n) sin((i + 1) t / 2)."""
    amp = math.floor(bound / math.sqrt(n) * 1e6) / 1e6  # rounded down: |d|_2 stays <= bound
    return tuple(f"{amp:.6f}*sin({(i + 1) / 2:g}*t)" for i in range(n))


def prepare(spec: PerformanceSpec, *, model: EulerLagrangeModel | None = None,
            inertia: tuple[Any, Any] | None = None, confidence: float = 0.95,
            stability_factor: float = 2.0, validation_seed: int | None = None) -> DesignProblem:
    """Resolve a spec against its model, build the torque model and check the obvious limits.

    Raises
    ------
    SpecificationInfeasible
        When the reference alone needs more torque or torque rate than a limit allows, or the
        noise at the smallest admissible alpha already breaks a limit.
    """
    from ..model.properties import inertia_bounds

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if not 0.5 <= confidence < 1:
        raise ValidationError("confidence", "a probability in [0.5, 1)", confidence)
    if not (math.isfinite(stability_factor) and stability_factor >= 1):
        raise ValidationError("stability_factor", "a number >= 1", stability_factor)
    if model is None:
        model = spec.load_model()
    n = model.n
    default_torque = getattr(model, "torque_limits", None)
    spec = spec.for_joints(n, default_torque=tuple(default_torque) if default_torque else None)
    reference = make_reference(spec.reference, n, field="spec.reference")
    if spec.disturbance is not None:
        dist_exprs = spec.disturbance
        dist_text = "spec.disturbance.expressions"
    elif spec.disturbance_bound:
        dist_exprs = _representative_disturbance(spec.disturbance_bound, n)
        dist_text = (f"representative d(t) with |d|_2 <= spec.disturbance.bound = "
                     f"{spec.disturbance_bound:g} N m")
    else:
        dist_exprs = None
        dist_text = "none"
    disturbance = expression_signal(list(dist_exprs) if dist_exprs else None, n,
                                    field="spec.disturbance.expressions")
    if dist_exprs:
        shown = ", ".join(f"d{i + 1}(t) = {e}" for i, e in enumerate(dist_exprs))
        dist_text = f"{shown} N m ({dist_text})"
    load = reference_load(model, reference, disturbance, spec.duration, spec.period)
    if spec.disturbance is None and spec.disturbance_bound:
        # the bound, not the sample, is what the design must tolerate
        extra = spec.disturbance_bound
        load = ReferenceLoad(load.t, load.tau + np.sign(load.tau) * extra, load.dtau)
    timings["reference_load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if inertia is None:
        inertia = inertia_bounds(model)
    else:
        inertia = tuple(_as_bound(b, f"inertia[{k}]") for k, b in enumerate(inertia))
    timings["inertia_bounds"] = time.perf_counter() - t0

    noise = NoiseLevels(spec.velocity_noise_std, spec.position_noise_std, spec.period,
                        spec.duration)
    tl = np.array(spec.torque_limit, dtype=float)
    rl = np.array(spec.torque_rate_limit, dtype=float)
    beta = per_limit_beta(confidence, [*tl, *rl])
    S_tau = np.array([max_noise_std(load.tau[:, i], tl[i], beta) for i in range(n)])
    S_rate = np.array([max_noise_std(load.dtau[:, i], rl[i], beta) for i in range(n)])
    problem = DesignProblem(
        spec=spec, model=model, reference=reference, disturbance=disturbance,
        disturbance_text=dist_text, load=load, noise=noise, inertia=tuple(inertia),
        torque_limit=tl, rate_limit=rl, confidence=confidence, beta=beta, S_tau=S_tau,
        S_rate=S_rate, stability_factor=stability_factor,
        validation_seed=spec.noise_seed + 1 if validation_seed is None else validation_seed,
        timings=timings)
    _check_reachable(problem)
    return problem


def refine_load(p: DesignProblem, gains: PIDGains) -> DesignProblem:
    """The problem with a_k replaced by the noise-free simulated torque at ``gains``.

    Inverse dynamics along q_d leaves out what the tracking error adds to the torque (a few
    per cent at moderate gains); one noise-free simulation at the current solution puts it in.
    The design re-solves once with this load (a fixed-point step).
    """
    from ..simulate.horizon import simulate

    s = p.spec
    res = simulate(p.model, gains, p.reference, s.duration, s.period, disturbance=p.disturbance,
                   bounds=False)
    tau = np.asarray(res.tau, dtype=float)
    if not np.all(np.isfinite(tau)):
        return p
    if s.disturbance is None and s.disturbance_bound:
        tau = tau + np.sign(tau) * s.disturbance_bound
    load = ReferenceLoad(p.load.t, tau, np.diff(tau, axis=0))
    S_tau = np.array([max_noise_std(tau[:, i], p.torque_limit[i], p.beta) for i in range(p.n)])
    S_rate = np.array([max_noise_std(load.dtau[:, i], p.rate_limit[i], p.beta)
                       for i in range(p.n)])
    return replace(p, load=load, S_tau=S_tau, S_rate=S_rate, load_source=(
        f"noise-free simulated torque at K_P = {_short(gains.kp)}, K_I = {_short(gains.ki)}, "
        f"alpha = {gains.alpha:.4g}"))


def _short(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.asarray(v)) + "]"


def _as_bound(b: Any, name: str) -> Any:
    from ..model.bounds import Bound

    if hasattr(b, "value"):
        return b
    try:
        v = float(b)
    except (TypeError, ValueError):
        raise ValidationError(name, "a number or a Bound", b) from None
    return Bound(v, True, "given", v)


def _check_reachable(p: DesignProblem) -> None:
    """Limits no gains can meet: the reference needs more, or the least noise is too much."""
    for i in range(p.n):
        need, lim = float(p.load.peak[i]), float(p.torque_limit[i])
        if need >= lim:
            raise SpecificationInfeasible(
                f"spec.limits.torque[{i}]", need, lim,
                f"following the reference against gravity and the disturbance needs |tau_{i + 1}|"
                f" = {need:.4g} N m at t = {p.load.peak_time[i]:.4g} s (inverse dynamics along "
                "q_d); no gains can track it with less")
        rneed, rlim = float(p.load.rate_peak[i]), float(p.rate_limit[i])
        if rneed >= rlim:
            raise SpecificationInfeasible(
                f"spec.limits.torque_rate[{i}]", rneed, rlim,
                "the reference's own torque changes this much per period")
    # the smallest noise torque any admissible gains give: alpha and K_P at their lower bounds
    s = p.spec
    a_min = s.alpha0 + s.alpha1_bounds[0]
    kp_min = s.kp_bounds[0]
    ki_min = s.ki_bounds[0]
    for i in range(p.n):
        for kind, std, S, lim, a in (
                ("torque", p.noise.torque_std(a_min, kp_min, ki_min), p.S_tau[i],
                 p.torque_limit[i], p.load.tau[:, i]),
                ("torque_rate", p.noise.rate_std(a_min, kp_min, ki_min), p.S_rate[i],
                 p.rate_limit[i], p.load.dtau[:, i])):
            if std > S:
                best = peak_quantile(a, float(std), 1 - p.beta)
                raise SpecificationInfeasible(
                    f"spec.limits.{kind}[{i}]", best, float(lim),
                    f"even the smallest alpha = alpha0 + alpha1_min = {a_min:g} makes the "
                    f"measurement noise alone reach {best:.4g} (torque model, "
                    f"{100 * (1 - p.beta):.3g}% quantile of the peak over the horizon)")


# ---- model-based NLPs (paper, bound) --------------------------------------------------------

@dataclass
class _NamedConstraints:
    """g(x) with names, kinds and bounds, to report which are active."""

    exprs: list[Any] = field(default_factory=list)
    lb: list[float] = field(default_factory=list)
    ub: list[float] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)
    report: list[Callable[[np.ndarray], dict[str, Any]] | None] = field(default_factory=list)

    def add(self, name: str, kind: str, expr: Any, lb: float = -math.inf,
            ub: float = math.inf, report: Callable[[np.ndarray], dict[str, Any]] | None = None
            ) -> None:
        self.exprs.append(expr)
        self.lb.append(lb)
        self.ub.append(ub)
        self.names.append(name)
        self.kinds.append(kind)
        self.report.append(report)


@dataclass(frozen=True)
class _Solution:
    gains: PIDGains
    objective: float
    status: str
    success: bool
    iterations: int
    time: float
    active: list[dict[str, Any]]
    extra: dict[str, Any]


class _GainVariables:
    """Log variables u = log K_P, v = log K_I, a = log alpha1 and the shared constraints."""

    def __init__(self, p: DesignProblem, extra: int):
        n = p.n
        self.p = p
        self.x = ca.SX.sym("x", 2 * n + 1 + extra)
        self.u = self.x[:n]
        self.v = self.x[n:2 * n]
        self.a = self.x[2 * n]
        self.extra = self.x[2 * n + 1:]
        self.kp = ca.exp(self.u)
        self.ki = ca.exp(self.v)
        self.alpha1 = ca.exp(self.a)
        self.alpha = p.spec.alpha0 + self.alpha1
        s = p.spec
        self.lbx = [math.log(s.kp_bounds[0])] * n + [math.log(s.ki_bounds[0])] * n + \
            [math.log(s.alpha1_bounds[0])]
        a1_hi = min(s.alpha1_bounds[1], p.alpha_max_sampling - s.alpha0)
        if a1_hi <= s.alpha1_bounds[0]:
            raise SpecificationInfeasible(
                "spec.period", p.alpha_max_sampling, s.alpha0 + s.alpha1_bounds[0],
                "the sampling guard alpha dt <= m_lo leaves no room for alpha1 in its box (the "
                "lightest mode of M is too light for this controller period)")
        self.ubx = [math.log(s.kp_bounds[1])] * n + [math.log(s.ki_bounds[1])] * n + \
            [math.log(a1_hi)]
        self.a1_hi = a1_hi
        self.g = _NamedConstraints()

    def shared(self) -> None:
        p, g, n = self.p, self.g, self.p.n
        margin = max(p.spec.margin, 1e-9)
        for i in range(n):
            g.add(f"K_P[{i}]^2 >= (2 + margin) K_I[{i}]", "gain condition (4.2)",
                  2 * self.u[i] - self.v[i], lb=math.log(2 + margin))
        for i in range(n):
            g.add(f"stability guard joint {i}: alpha K_P >= {p.stability_factor:g} m^* K_I",
                  "stability guard", ca.log(self.alpha) + self.u[i] - self.v[i],
                  lb=math.log(p.stability_factor * p.m_hi))
        if p.noise.zero:
            return
        for i in range(n):
            for kind, std, S, lim, a in (
                    ("torque", p.noise.torque_std, p.S_tau[i], p.torque_limit[i],
                     p.load.tau[:, i]),
                    ("torque_rate", p.noise.rate_std, p.S_rate[i], p.rate_limit[i],
                     p.load.dtau[:, i])):
                if not math.isfinite(S):
                    continue
                expr = ca.log(std(self.alpha, self.kp[i], self.ki[i]))
                g.add(f"spec.limits.{kind}[{i}]", "torque model", expr, ub=math.log(S),
                      report=_model_report(p, std, i, a, lim, kind))

    def gains(self, xv: np.ndarray) -> PIDGains:
        n = self.p.n
        s = self.p.spec
        # IPOPT may relax bounds by ~1e-8: clip to the spec's box
        kp = np.clip(np.exp(xv[:n]), *s.kp_bounds)
        ki = np.clip(np.exp(xv[n:2 * n]), *s.ki_bounds)
        a1 = float(np.clip(np.exp(xv[2 * n]), s.alpha1_bounds[0], self.a1_hi))
        margin = max(s.margin, 1e-9)
        ki = np.minimum(ki, kp * kp / (2 + margin) / (1 + 1e-9))  # exact (4.2) after rounding
        return PIDGains(kp, ki, s.alpha0, a1)


def _model_report(p: DesignProblem, std: Callable, i: int, a: np.ndarray, lim: float,
                  kind: str) -> Callable[[np.ndarray], dict[str, Any]]:
    def rep(xv: np.ndarray) -> dict[str, Any]:
        n = p.n
        kp, ki = math.exp(xv[i]), math.exp(xv[n + i])
        alpha = p.spec.alpha0 + math.exp(xv[2 * n])
        s = float(std(alpha, kp, ki))
        return {"value": peak_quantile(a, s, 1 - p.beta), "limit": float(lim),
                "median": peak_quantile(a, s, 0.5),
                "meaning": f"predicted peak |{'Delta ' if kind == 'torque_rate' else ''}tau_"
                           f"{i + 1}| at the {100 * (1 - p.beta):.3g}% quantile"}
    return rep


def _solve(gv: _GainVariables, f: Any, x0: Sequence[float], name: str,
           options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any], float]:
    g = gv.g
    nlp = {"x": gv.x, "f": f, "g": ca.vertcat(*g.exprs)}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-9, "ipopt.max_iter": 500, "ipopt.mu_strategy": "adaptive"}
    opts.update(options or {})
    solver = ca.nlpsol(name, "ipopt", nlp, opts)
    t0 = time.perf_counter()
    lbx = [*gv.lbx, *[-math.inf] * int(gv.extra.numel())]
    ubx = [*gv.ubx, *[math.inf] * int(gv.extra.numel())]
    x0 = np.clip(np.asarray(x0, dtype=float), lbx, ubx)
    res = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=g.lb, ubg=g.ub)
    dt = time.perf_counter() - t0
    stats = solver.stats()
    xv = np.asarray(res["x"]).ravel()
    info = {"status": stats.get("return_status"), "success": bool(stats.get("success")),
            "iterations": int(stats.get("iter_count", 0)),
            "g": np.asarray(res["g"]).ravel(), "lam_g": np.asarray(res["lam_g"]).ravel(),
            "lam_x": np.asarray(res["lam_x"]).ravel(), "lbx": lbx, "ubx": ubx}
    return xv, info, dt


def _active(gv: _GainVariables, xv: np.ndarray, info: dict[str, Any],
            var_names: Sequence[str]) -> list[dict[str, Any]]:
    """Constraints and variable bounds that are tight at the solution."""
    out: list[dict[str, Any]] = []
    g = gv.g
    gval, lam = info["g"], info["lam_g"]
    for k, name in enumerate(g.names):
        lb, ub = g.lb[k], g.ub[k]
        side = None
        if math.isfinite(ub) and ub - gval[k] <= 1e-4 * max(1.0, abs(ub)):
            side = "upper"
        elif math.isfinite(lb) and gval[k] - lb <= 1e-4 * max(1.0, abs(lb)):
            side = "lower"
        if side is None:
            continue
        entry: dict[str, Any] = {"name": name, "kind": g.kinds[k], "side": side,
                                 "multiplier": float(lam[k])}
        if g.report[k] is not None:
            entry.update(g.report[k](xv))
        out.append(entry)
    lbx, ubx = info["lbx"], info["ubx"]
    for k, name in enumerate(var_names):
        for side, lim in (("upper", ubx[k]), ("lower", lbx[k])):
            if math.isfinite(lim) and abs(xv[k] - lim) <= 1e-6 * max(1.0, abs(lim)):
                out.append({"name": f"spec.gains.{name} {side} bound", "kind": "gain box",
                            "side": side, "value": float(math.exp(xv[k])),
                            "limit": float(math.exp(lim)),
                            "multiplier": float(info["lam_x"][k])})
    return out


def _var_names(n: int) -> list[str]:
    return [*(f"kp[{i}]" for i in range(n)), *(f"ki[{i}]" for i in range(n)), "alpha1"]


def _start(p: DesignProblem) -> list[float]:
    """A start inside the box: moderate K_P, K_I meeting the (4.2) and stability conditions."""
    s = p.spec
    kp = float(np.clip(15.0, *s.kp_bounds))
    a1 = float(np.clip(1.0, *s.alpha1_bounds))
    alpha = s.alpha0 + a1
    ki_cap = min(kp * kp / (2 * (2 + s.margin)), alpha * kp / (2 * p.stability_factor * p.m_hi))
    ki = float(np.clip(min(15.0, ki_cap), *s.ki_bounds))
    n = p.n
    return [math.log(kp)] * n + [math.log(ki)] * n + [math.log(a1)]


def _raise_if_failed(gv: _GainVariables, xv: np.ndarray, info: dict[str, Any],
                     objective: str) -> None:
    """An NLP that ends infeasible names its most violated constraint."""
    if info["success"]:
        return
    g = gv.g
    worst, wname, k_worst = 0.0, None, None
    for k, name in enumerate(g.names):
        viol = max(g.lb[k] - info["g"][k], info["g"][k] - g.ub[k], 0.0)
        if viol > worst:
            worst, wname, k_worst = viol, name, k
    if wname is None or worst <= 1e-6:
        return  # stopped early at a feasible point: usable
    rep = g.report[k_worst](xv) if g.report[k_worst] is not None else {}
    best = rep.get("value", float(info["g"][k_worst]))
    limit = rep.get("limit", g.ub[k_worst] if math.isfinite(g.ub[k_worst]) else g.lb[k_worst])
    raise SpecificationInfeasible(wname, float(best), float(limit),
                                  f"IPOPT ({objective} objective) ended {info['status']!r}")


def solve_paper(p: DesignProblem) -> _Solution:
    """``paper``: maximise alpha1 lambda_min(T) under the shared constraints (see module)."""
    gv = _GainVariables(p, extra=1)
    gv.shared()
    tau_ = gv.extra[0]
    t = ca.exp(tau_)
    for i in range(p.n):
        T = t_block(gv.kp[i], gv.ki[i])
        scale = [T[0][0], T[1][1], T[2][2]]
        shifted = [[T[r][c] - (t if r == c else 0) for c in range(3)] for r in range(3)]
        for k, m in enumerate(psd3_minors(shifted, scale)):
            gv.g.add(f"t <= lambda_min(T) joint {i} (minor {k})", "epigraph", m, lb=0.0)
    x0 = _start(p)
    n = p.n
    lam0 = min(np.linalg.eigvalsh(np.array(t_block(math.exp(x0[i]), math.exp(x0[n + i])),
                                           float))[0] for i in range(n))
    x0 = [*x0, math.log(0.5 * lam0)]
    xv, info, dt = _solve(gv, -(gv.a + tau_), x0, "design_paper")
    _raise_if_failed(gv, xv, info, "paper")
    gains = gv.gains(xv)
    act = _active(gv, xv, info, _var_names(n))
    act = [a for a in act if a["kind"] != "epigraph"] + _epigraph_summary(act)
    from ..certify.certificate import lambda_min_T

    lam, _ = lambda_min_T(gains.kp, gains.ki)
    return _Solution(gains, gains.alpha1 * lam, info["status"], info["success"],
                     info["iterations"], dt, act,
                     {"lambda_min_T": lam, "t": float(math.exp(xv[-1])),
                      "objective_name": "alpha1 lambda_min(T)"})


def _epigraph_summary(act: list[dict[str, Any]]) -> list[dict[str, Any]]:
    joints = sorted({a["name"].split("joint ")[1].split(" ")[0] for a in act
                     if a["kind"] == "epigraph"})
    return [{"name": f"lambda_min(T) attained at joint {j}", "kind": "epigraph",
             "side": "upper"} for j in joints]


def solve_bound(p: DesignProblem, start: PIDGains | None = None, w_offset: float = 0.0
                ) -> _Solution:
    """``bound``: minimise the level-set bound on ||x||_inf at the modelled W."""
    gv = _GainVariables(p, extra=2)
    gv.shared()
    n = p.n
    gam, lb = gv.extra[0], gv.extra[1]  # log c, log bound
    c = ca.exp(gam)
    a0 = p.spec.alpha0
    for i in range(n):
        Q = q_block(gv.kp[i], gv.ki[i], a0, gv.alpha1)
        P = p_block(gv.kp[i], gv.ki[i], gv.alpha, p.m_hi)
        A = [[Q[r][s] - c * P[r][s] for s in range(3)] for r in range(3)]
        for k, m in enumerate(psd3_minors(A, [Q[0][0], Q[1][1], Q[2][2]])):
            gv.g.add(f"c <= lambda_min(Q, P(m_hi)) joint {i} (minor {k})", "epigraph", m,
                     lb=0.0)
    W = p.w_model(gv.alpha, [gv.kp[i] for i in range(n)], [gv.ki[i] for i in range(n)],
                  w_offset)
    for i in range(n):
        kp, ki, alpha = gv.kp[i], gv.ki[i], gv.alpha
        den = kp * kp - ki
        pinv = (kp / (alpha * ki * den), kp / (alpha * den), kp / alpha + 1.0 / p.m_lo)
        for k, comp in enumerate(("eps", "e", "edot")):
            gv.g.add(f"level-set bound on |{comp}_{i + 1}|", "epigraph",
                     ca.log(W) + 0.5 * ca.log(pinv[k]) - 0.5 * math.log(a0) - 0.5 * gam - lb,
                     ub=0.0)
    from ..certify.peak import level_set_bound

    if start is None:
        x0 = _start(p)
    else:
        x0 = [*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)]
    kp0, ki0 = np.exp(x0[:n]), np.exp(x0[n:2 * n])
    a10 = math.exp(x0[2 * n])
    from ..certify.peak import level_set_core

    c0, _ = level_set_core(kp0, ki0, a0, a10, p.m_lo, p.m_hi)
    W0 = float(p.w_model(a0 + a10, kp0, ki0, w_offset))
    b0 = float(level_set_bound(kp0, ki0, a0, a10, p.m_lo, p.m_hi, W0).max())
    x0 = [*x0, math.log(0.5 * c0.min()), math.log(2 * b0)]
    xv, info, dt = _solve(gv, lb, x0, "design_bound")
    _raise_if_failed(gv, xv, info, "bound")
    gains = gv.gains(xv)
    act = _active(gv, xv, info, _var_names(n))
    act = [a for a in act if a["kind"] != "epigraph"] + [
        {"name": a["name"], "kind": "epigraph", "side": a["side"]} for a in act
        if a["kind"] == "epigraph" and a["name"].startswith("level-set")]
    Wf = float(p.w_model(gains.alpha, gains.kp, gains.ki, w_offset))
    bound = float(level_set_bound(gains.kp, gains.ki, a0, gains.alpha1, p.m_lo, p.m_hi,
                                  Wf).max())
    return _Solution(gains, bound, info["status"], info["success"], info["iterations"], dt, act,
                     {"W_model": Wf, "objective_name": "level-set bound on ||x||_inf at the "
                      "modelled W (float; the certificate re-proves it exactly)"})


# ---- tracking: simulation in the loop --------------------------------------------------------

class _Tracker:
    """The simulated closed loop as CasADi expressions of the log gains, and a fast evaluator."""

    def __init__(self, p: DesignProblem, metric: str, seed: int):
        from ..simulate.horizon import build_horizon

        self.p = p
        s = p.spec
        n = p.n
        self.metric = metric
        self.seed = seed
        hz_sym = build_horizon(p.model, "pid", s.duration, s.period, outputs="series",
                               compiled=False)
        self.hz = build_horizon(p.model, "pid", s.duration, s.period, outputs="series",
                                compiled="auto")
        self.r = self.hz.signal_samples(p.reference, p.disturbance)
        self.noise = self.hz.noise_samples(s.velocity_noise_std, s.position_noise_std, seed)
        self.x = ca.MX.sym("x", 2 * n + 1)  # u = log K_P, v = log K_I, a = log alpha1
        u, v, a = self.x[:n], self.x[n:2 * n], self.x[2 * n]
        alpha = s.alpha0 + ca.exp(a)
        out = hz_sym.function(x0=ca.DM(self.hz.start_state(self.r)), r=ca.DM(self.r.T),
                              noise=ca.DM(self.noise.T), kp=ca.exp(u), ki=ca.exp(v),
                              alpha=alpha)
        rows = ["eps", "e", "edot"] if metric == "x" else ["e"]
        self.rows = rows
        self.X = ca.vec(ca.vertcat(*[out[k] for k in rows]))  # column-major: k * R + j
        self.TAU = out["tau"]  # n x N
        self.compiled = False
        self.note = ""
        self.fg = self._surrogates()

    def _surrogates(self) -> ca.Function:
        """FG(x, par) -> (f, g): the smoothed objective and the smoothed torque and rate limits,
        par = (1 / objective scale, kappa); compiled with its Jacobian where a C compiler is
        found (about 4x faster derivatives; built once per content, cached on disk)."""
        from ..numeric.cache import compiled_library, find_compiler

        p, n = self.p, self.p.n
        par = ca.MX.sym("par", 2)
        f = smooth_max(self.X * par[0], par[1])
        g = []
        steps = self.TAU.shape[1]
        for rows, lim in ((self.TAU, p.torque_limit),
                          (self.TAU[:, 1:] - self.TAU[:, :-1] if steps > 1 else None,
                           p.rate_limit)):
            keep = [i for i in range(n) if math.isfinite(lim[i])]
            if rows is None or not keep:
                g.append(ca.MX(0))
                continue
            # one smoothed constraint per kind over all joints and samples (each scaled by its
            # limit): few outputs keep the derivatives cheap for many joints
            g.append(smooth_max(ca.vertcat(*[rows[i, :].T / lim[i] for i in keep]), par[1]))
        h = hashlib.sha256(repr((p.model.fingerprint, self.rows, p.spec.duration,
                                 p.spec.period, p.spec.alpha0, p.torque_limit.tolist(),
                                 p.rate_limit.tolist())).encode())
        h.update(self.r.tobytes())
        h.update(self.noise.tobytes())
        tag = "elgain_tracking_" + h.hexdigest()[:16]
        fun = ca.Function(tag, [self.x, par], [f, ca.vertcat(*g)], ["x", "par"], ["f", "g"])
        if find_compiler() is None:
            self.note = "no C compiler: the tracking NLP runs in CasADi's virtual machine"
            return fun
        try:
            cg = ca.CodeGenerator(f"{tag}.c", {"with_header": False, "verbose": False})
            cg.add(fun)
            cg.add(fun.jacobian())
            lib = compiled_library({f"{tag}.c": cg.dump()}, name=tag, flags=("-std=c99", "-O2"))
        except Exception as exc:  # a compiler failure only costs speed
            self.note = f"compiling the tracking NLP failed ({type(exc).__name__}); uncompiled"
            return fun
        self.compiled = True
        return ca.external(tag, str(lib))

    def evaluate(self, gains: PIDGains) -> dict[str, Any]:
        """True peaks and the series (time-major) at ``gains`` (compiled horizon)."""
        out = self.hz.evaluate(r=self.r, noise=self.noise,
                               kp=gains.kp, ki=gains.ki, alpha=np.array([gains.alpha]))
        n = self.p.n
        pk = out["peaks"]
        per = {name: pk[k * n:(k + 1) * n] for k, name in
               enumerate(("eps", "e", "edot", "tau", "dtau"))}
        X = np.concatenate([out[k] for k in self.rows], axis=1)  # (N, R)
        metric = float(max(per[k].max() for k in self.rows))
        finite = bool(np.all(np.isfinite(pk)))
        return {"X": X, "tau": out["tau"], "per": per, "metric": metric, "finite": finite,
                "x_inf": float(max(per["eps"].max(), per["e"].max(), per["edot"].max()))}


def smooth_max(v: Any, kappa: float) -> Any:
    """log-sum-exp surrogate of max_j |v_j|: max <= LSE_kappa <= max + log(len(v)) / kappa.

    Shifted by the (non-smooth) max for numerical range; the shift cancels exactly in the value
    and in the derivative, so the result is smooth.
    """
    a = ca.sqrt(v * v + 1e-24)
    top = ca.mmax(a)
    return top + ca.log(ca.sum1(ca.exp(kappa * (a - top)))) / kappa


def solve_tracking(p: DesignProblem, start: PIDGains, *, metric: str = "x",
                   progress: Progress = _quiet,
                   kappas: Sequence[float] = _KAPPAS) -> _Solution:
    """``tracking``: minimise the simulated ||x||_inf (or ||e||_inf) from ``start``.

    The maxima over the horizon are replaced by :func:`smooth_max` with sharpness kappa (in
    units of the start's value, resp. of each limit), solved for increasing kappa from the
    previous solution (continuation). Since LSE >= max, a solution meeting the smoothed limits
    meets the true ones on the optimised run. The torque model's constraints (the noise
    robustness of the limits) use a_k from a noise-free run at the previous stage's gains. The
    true maxima of every stage are evaluated and the best stage meeting every limit on the
    optimised run is kept (the start included).
    """
    t_start = time.perf_counter()
    s = p.spec
    progress("tracking: building the simulation as a CasADi function of the gains, with its "
             "derivatives (compiled once per spec and noise draw, then cached)")
    tr = _Tracker(p, metric, s.noise_seed)
    gv = _GainVariables(p, extra=0)  # the shared (model) constraints, SX in (u, v, a)
    gv.shared()
    shared_mx = ca.Function("shared", [gv.x], [ca.vertcat(*gv.g.exprs)])(tr.x)

    def feasible(ev: dict[str, Any]) -> bool:
        per = ev["per"]
        return ev["finite"] and bool(np.all(per["tau"] <= p.torque_limit * (1 + 1e-9))) and \
            bool(np.all(per["dtau"] <= p.rate_limit * (1 + 1e-9)))

    ev = tr.evaluate(start)
    start_metric = ev["metric"]
    history: list[dict[str, Any]] = [{"stage": 0, "kappa": None, "metric": ev["metric"],
                                      "x_inf": ev["x_inf"], "feasible": feasible(ev),
                                      "gains": start.to_dict()}]
    best = (ev["metric"] if feasible(ev) else math.inf, start, ev)
    progress(f"tracking: start (paper solution) simulated ||{metric}||_inf = "
             f"{ev['metric']:.5f} on noise seed {s.noise_seed}")
    x_ref = max(ev["metric"], 1e-12)
    iterations = 0
    status = "not run"
    xv = np.array([*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)])
    if tr.note:
        progress(f"tracking: {tr.note}")
    for stage, kappa in enumerate(kappas, start=1):
        if stage > 1:  # the torque model's a_k from a noise-free run at the current gains
            gv = _GainVariables(refine_load(p, gv.gains(xv)), extra=0)
            gv.shared()
            shared_mx = ca.Function("shared", [gv.x], [ca.vertcat(*gv.g.exprs)])(tr.x)
        out = tr.fg(tr.x, ca.DM([1.0 / x_ref, kappa]))
        lbg = [*gv.g.lb, -math.inf, -math.inf]
        ubg = [*gv.g.ub, 1.0, 1.0]
        nlp = {"x": tr.x, "f": out[0], "g": ca.vertcat(shared_mx, out[1])}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": 60,
                "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
                "ipopt.mu_strategy": "adaptive"}
        solver = ca.nlpsol(f"design_tracking_{stage}", "ipopt", nlp, opts)
        res = solver(x0=np.clip(xv, gv.lbx, gv.ubx), lbx=gv.lbx, ubx=gv.ubx, lbg=lbg, ubg=ubg)
        st = solver.stats()
        status = str(st.get("return_status"))
        iters = int(st.get("iter_count", 0))
        iterations += iters
        xv = np.asarray(res["x"]).ravel()
        cand = gv.gains(xv)
        ev_c = tr.evaluate(cand)
        ok = feasible(ev_c) and _shared_ok(gv, xv)
        history.append({"stage": stage, "kappa": kappa, "metric": ev_c["metric"],
                        "surrogate": float(res["f"]) * x_ref, "x_inf": ev_c["x_inf"],
                        "feasible": ok, "ipopt": status, "iterations": iters,
                        "gains": cand.to_dict()})
        progress(f"tracking: stage {stage} (kappa {kappa:g}): IPOPT {status} after {iters} "
                 f"iterations, simulated ||{metric}||_inf = {ev_c['metric']:.5f}"
                 f"{'' if ok else ' (breaks a limit on this run)'}")
        if ok and ev_c["metric"] < best[0]:
            best = (ev_c["metric"], cand, ev_c)
    metric_best, gains_best, ev_best = best
    if not math.isfinite(metric_best):
        gains_best, ev_best = start, ev
        metric_best = ev["metric"]
    act = _tracking_active(p, gv, gains_best, ev_best)
    return _Solution(gains_best, metric_best, status, True, iterations,
                     time.perf_counter() - t_start, act,
                     {"objective_name": f"simulated ||{metric}||_inf on noise seed "
                                        f"{s.noise_seed}", "start_metric": start_metric,
                      "stages": history, "design_seed": s.noise_seed,
                      "smoothing": "log-sum-exp, continuation in kappa " +
                                   ", ".join(f"{k:g}" for k in kappas),
                      "compiled": tr.compiled})


def _shared_ok(gv: _GainVariables, xv: np.ndarray) -> bool:
    f = ca.Function("chk", [gv.x], [ca.vertcat(*gv.g.exprs)])
    val = np.asarray(f(xv)).ravel()
    tol = 1e-6
    return all(gv.g.lb[k] - tol <= val[k] <= gv.g.ub[k] + tol for k in range(len(val)))


def _tracking_active(p: DesignProblem, gv: _GainVariables, gains: PIDGains,
                     ev: dict[str, Any]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    n = p.n
    xv = np.array([*np.log(gains.kp), *np.log(gains.ki), math.log(gains.alpha1)])
    f = ca.Function("chk", [gv.x], [ca.vertcat(*gv.g.exprs)])
    val = np.asarray(f(xv)).ravel()
    for k, name in enumerate(gv.g.names):
        lb, ub = gv.g.lb[k], gv.g.ub[k]
        tight = (math.isfinite(ub) and ub - val[k] <= 1e-4 * max(1.0, abs(ub))) or \
            (math.isfinite(lb) and val[k] - lb <= 1e-4 * max(1.0, abs(lb)))
        if tight:
            entry = {"name": name, "kind": gv.g.kinds[k]}
            if gv.g.report[k] is not None:
                entry.update(gv.g.report[k](xv))
            out.append(entry)
    for i in range(n):
        for key, lim, label in (("tau", p.torque_limit[i], "torque"),
                                ("dtau", p.rate_limit[i], "torque_rate")):
            v = float(ev["per"][key][i])
            if math.isfinite(lim) and v >= (1 - 1e-3) * lim:
                out.append({"name": f"spec.limits.{label}[{i}]", "kind": "simulated " +
                            label.replace("_", " "), "value": v, "limit": float(lim)})
    for k, name in enumerate(_var_names(n)):
        for side, lim in (("upper", gv.ubx[k]), ("lower", gv.lbx[k])):
            if abs(xv[k] - lim) <= 1e-4 * max(1.0, abs(lim)):
                out.append({"name": f"spec.gains.{name} {side} bound", "kind": "gain box",
                            "value": float(math.exp(xv[k])), "limit": float(math.exp(lim))})
    return out


# ---- validation, back-off, certification ----------------------------------------------------

def validate(p: DesignProblem, gains: PIDGains, seed: int | None = None,
             certificate: Any = None) -> tuple[dict[str, Any], Any]:
    """A fresh simulation with noise; every limit and target checked per joint.

    Returns the validation dict and the :class:`~elgain_opt.simulate.horizon.SimulationResult`.
    """
    from ..simulate.horizon import check_bounds, simulate

    s = p.spec
    seed = p.validation_seed if seed is None else seed
    res = simulate(p.model, gains, p.reference, s.duration, s.period, disturbance=p.disturbance,
                   noise_std=s.velocity_noise_std, position_noise_std=s.position_noise_std,
                   seed=seed, bounds=False)
    m = res.metrics
    limits = []
    for i in range(p.n):
        for key, lim, label in (("tau", p.torque_limit[i], "torque"),
                                ("dtau", p.rate_limit[i], "torque_rate")):
            v = float(res.per_joint[key][i])
            if not math.isfinite(lim):
                continue
            limits.append({"name": f"spec.limits.{label}[{i}]", "value": v,
                           "limit": float(lim), "ratio": v / lim, "met": bool(v <= lim)})
    for key, target in s.targets.items():
        v = float(m[key])
        limits.append({"name": f"spec.targets.{key}", "value": v, "limit": float(target),
                       "ratio": v / target, "met": bool(v <= target)})
    finite = all(v is not None and math.isfinite(v) for v in
                 (m["x_inf"], m["tau_inf"], m["dtau_inf"]))
    out: dict[str, Any] = {
        "seed": seed,
        "x_inf": m["x_inf"], "eps_inf": m["eps_inf"], "e_inf": m["e_inf"],
        "edot_inf": m["edot_inf"], "tau_inf": m["tau_inf"], "dtau_inf": m["dtau_inf"],
        "w_inf": m["w_inf"], "w_eff_inf": m["w_eff_inf"], "w_eff_sup2": m["w_eff_sup2"],
        "per_joint": res.per_joint, "limits": limits,
        "all_limits_met": bool(finite and all(item["met"] for item in limits)),
        "finite": finite,
        "settings": {"duration": s.duration, "dt": s.period, "noise": res.settings["noise"],
                     "disturbance": p.disturbance_text, "reference": res.settings["reference"],
                     "sampling": res.settings["sampling"]},
    }
    if certificate is not None and certificate.peak is not None and finite:
        x0 = [*res.eps[0], *res.e[0], *res.edot[0]]
        out["x_bound"] = check_bounds(certificate.peak, m["w_eff_sup2"], res.per_joint, x0)
        out["bounds_held"] = all(b["held"] for b in out["x_bound"])
    return out, res


def _back_off(p: DesignProblem, gains: PIDGains, progress: Progress
              ) -> tuple[PIDGains, dict[str, Any], Any, list[dict[str, Any]]]:
    """Scale alpha1 down until the validation run meets every limit (or give up: exit 3)."""
    steps: list[dict[str, Any]] = []
    val, res = validate(p, gains)
    s = p.spec
    for _ in range(_MAX_BACKOFF):
        broken = [item for item in val["limits"]
                  if not item["met"] and item["name"].startswith("spec.limits")]
        if val["finite"] and not broken:
            return gains, val, res, steps
        if not val["finite"]:
            factor = 0.5
        else:
            factor = 0.98 * min(item["limit"] / item["value"] for item in broken)
        new_a1 = gains.alpha1 * factor
        # noise torque scales with alpha = alpha0 + alpha1; shrink alpha1 so alpha scales
        new_a1 = (gains.alpha * factor) - s.alpha0 if val["finite"] else new_a1
        if new_a1 < s.alpha1_bounds[0]:
            worst = max(broken, key=lambda item: item["ratio"]) if broken else None
            raise SpecificationInfeasible(
                worst["name"] if worst else "validation",
                worst["value"] if worst else math.inf,
                worst["limit"] if worst else 0.0,
                f"the validation run (seed {val['seed']}) breaks it even after backing alpha1 "
                f"off to {gains.alpha1:.4g}; the smallest alpha1 allowed is "
                f"{s.alpha1_bounds[0]:g}")
        ki = gains.ki
        alpha_new = s.alpha0 + new_a1
        cap = alpha_new * gains.kp / (p.stability_factor * p.m_hi)
        ki = np.minimum(ki, cap)
        steps.append({"reason": [item["name"] for item in broken] or ["non-finite run"],
                      "measured": [item["value"] for item in broken],
                      "alpha1_from": gains.alpha1, "alpha1_to": new_a1})
        progress(f"validation breaks {', '.join(steps[-1]['reason'])}: backing alpha1 off "
                 f"from {gains.alpha1:.4g} to {new_a1:.4g}")
        gains = PIDGains(gains.kp, ki, s.alpha0, new_a1)
        val, res = validate(p, gains)
    broken = [item for item in val["limits"] if not item["met"]]
    worst = max(broken, key=lambda item: item["ratio"]) if broken else None
    raise SpecificationInfeasible(
        worst["name"] if worst else "validation", worst["value"] if worst else math.inf,
        worst["limit"] if worst else 0.0,
        f"still broken after {_MAX_BACKOFF} back-off steps of alpha1")


# ---- the result -----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class GainDesign:
    """Designed gains with their certificate, validation run and active constraints.

    Attributes
    ----------
    gains : PIDGains
    objective : str
    certificate : Certificate
        :func:`elgain_opt.certify.certificate.certify` of the gains on the spec's model.
    validation : dict
        The fresh noisy simulation: seed, peaks, per-joint limits met, sound bounds held.
    active_constraints : list of dict
        Limits and bounds tight at the solution (name, kind, value, limit).
    solution : dict
        Solver record: objective value, IPOPT status and iterations, time, extras.
    backoff : list of dict
        Back-off steps taken because the validation run broke a limit (empty if none).
    notes : list of str
    problem : DesignProblem
    timings : dict
    result : SimulationResult
        The validation run itself (for plots).
    """

    gains: PIDGains
    objective: str
    certificate: Any
    validation: dict[str, Any]
    active_constraints: list[dict[str, Any]]
    solution: dict[str, Any]
    backoff: list[dict[str, Any]]
    notes: list[str]
    problem: DesignProblem
    timings: dict[str, float]
    result: Any = None

    @property
    def kp(self) -> list[float]:
        return self.gains.kp.tolist()

    @property
    def ki(self) -> list[float]:
        return self.gains.ki.tolist()

    @property
    def alpha0(self) -> float:
        return self.gains.alpha0

    @property
    def alpha1(self) -> float:
        return self.gains.alpha1

    @property
    def alpha(self) -> float:
        return self.gains.alpha

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, the keys of docs/architecture.md first."""
        std = self.gains.standard_pid()
        return {
            "kp": self.kp, "ki": self.ki, "alpha0": self.alpha0, "alpha1": self.alpha1,
            "objective": self.objective,
            "certificate": self.certificate.to_dict(),
            "validation": self.validation,
            "active_constraints": self.active_constraints,
            "alpha": self.alpha,
            "standard_pid": {"p": std.p.tolist(), "i": std.i.tolist(), "d": std.d.tolist()},
            "model": self.problem.model.name, "n": self.problem.n,
            "solution": self.solution, "backoff": self.backoff, "notes": self.notes,
            "torque_model": self.problem.describe_model(),
            "predicted": self.problem.predicted_peaks(self.gains),
            "seeds": {"validation": self.validation["seed"],
                      "design": self.solution.get("design_seed")},
            "spec": self.problem.spec.to_dict(), "timings": self.timings,
        }

    def summary(self) -> str:
        """Readable report."""
        g, c, v = self.gains, self.certificate, self.validation
        p = self.problem
        std = g.standard_pid()

        def vec(a: Sequence[float], fmt: str = ".4g") -> str:
            return "[" + ", ".join(format(float(x), fmt) for x in a) + "]"

        lines = [f"gain design for {p.model.name} ({p.n} joints), objective {self.objective!r}",
                 f"  K_P = diag{vec(g.kp)}   K_I = diag{vec(g.ki)}",
                 f"  alpha = alpha0 + alpha1 = {g.alpha0:g} + {g.alpha1:.4g} = {g.alpha:.4g}",
                 f"  standard PID per joint: p = {vec(std.p)}, i = {vec(std.i)}, "
                 f"d = {vec(std.d)}",
                 f"  solver: {self.solution['objective_name']} = "
                 f"{self.solution['objective']:.6g} (IPOPT {self.solution['status']}, "
                 f"{self.solution['iterations']} iterations, {self.solution['time']:.3g} s)",
                 "certificate:",
                 f"  lambda_min(T) = {c.lambda_min_T:.6g}, paper's measure "
                 f"sqrt(1/(alpha1 lambda_min(T))) = {c.paper_measure:.4f}, ISS (Theorem 1): "
                 f"{'yes' if c.iss else 'NO'}, exact re-check: "
                 f"{'verified' if c.exact_verified else 'NOT verified'}"]
        if "x_bound" in v:
            for b in v["x_bound"]:
                lines.append(f"  sound ||x||_inf bound ({b['method']}) at W = {b['W']:.4g}: "
                             f"{b['x']:.4g} -- {'held' if b['held'] else 'VIOLATED'}")
        lines.append(f"validation run (fresh noise, seed {v['seed']}; {v['settings']['noise']}; "
                     f"disturbance {v['settings']['disturbance']}):")
        lines.append(f"  ||x||_inf = {v['x_inf']:.5f} (eps {v['eps_inf']:.5f}, e "
                     f"{v['e_inf']:.5f}, edot {v['edot_inf']:.5f})")
        for item in v["limits"]:
            lines.append(f"  {item['name']:<28} {item['value']:10.4f} <= {item['limit']:<8.4g}"
                         f" {'met' if item['met'] else 'BROKEN'} ({100 * item['ratio']:.1f}%)")
        lines.append("active constraints at the solution:")
        for a in self.active_constraints or [{"name": "none", "kind": ""}]:
            extra = ""
            if "value" in a and "limit" in a:
                extra = f": {a['value']:.4g} vs {a['limit']:.4g}"
            lines.append(f"  {a['name']} [{a['kind']}]{extra}")
        for note in self.notes:
            lines.append(f"note: {note}")
        return "\n".join(lines)


# ---- the entry point ------------------------------------------------------------------------

def design(spec: PerformanceSpec | str | None = None, *, objective: str | None = None,
           progress: Progress | None = None, model: EulerLagrangeModel | None = None,
           inertia: tuple[Any, Any] | None = None, confidence: float = 0.95,
           stability_factor: float = 2.0, validation_seed: int | None = None,
           tracking_metric: str = "x", certify_sdp: bool = True) -> GainDesign:
    """Design gains for a performance specification (see the module docstring).

    Parameters
    ----------
    spec : PerformanceSpec, path or None
        The specification (None: the shipped ``paper_2dof.toml``).
    objective : {"paper", "bound", "tracking"}, optional
        Overrides ``spec.objective``.
    progress : callable, optional
        Called with one line of text per stage (the CLI prints them on stderr).
    model : EulerLagrangeModel, optional
        The model, if already loaded (else ``spec.model`` is loaded).
    inertia : (m_lo, m_hi), optional
        Inertia bounds (numbers or ``Bound`` objects) instead of
        :func:`elgain_opt.model.properties.inertia_bounds`.
    confidence : float
        Probability, under the torque model, that a fresh noise draw meets every limit.
    stability_factor : float
        f of the stability guard alpha K_P,i >= f m^* K_I,i.
    validation_seed : int, optional
        Noise seed of the validation run (default ``spec.noise_seed + 1``).
    tracking_metric : {"x", "e"}
        What ``tracking`` minimises: ||x||_inf or ||e||_inf.
    certify_sdp : bool
        Include the SDP certificates (cvxpy + Clarabel) and the SDP peak bound.

    Returns
    -------
    GainDesign

    Raises
    ------
    SpecificationInfeasible
        The spec cannot be met (names the binding limit and the best value reached).
    ValidationError
        Malformed input.
    """
    from ..certify.certificate import certify

    say = progress or _quiet
    t_all = time.perf_counter()
    if spec is None or isinstance(spec, str):
        spec = PerformanceSpec.from_toml(spec)
    if not isinstance(spec, PerformanceSpec):
        raise ValidationError("spec", "a PerformanceSpec or a TOML path", type(spec).__name__)
    obj = spec.objective if objective is None else objective
    if obj not in OBJECTIVES:
        raise ValidationError("objective", f"one of {list(OBJECTIVES)}", obj)
    if tracking_metric not in ("x", "e"):
        raise ValidationError("tracking_metric", "'x' or 'e'", tracking_metric)
    spec = replace(spec, objective=obj)
    say(f"design: loading {spec.model} and the torque the reference needs")
    p = prepare(spec, model=model, inertia=inertia, confidence=confidence,
                stability_factor=stability_factor, validation_seed=validation_seed)
    timings = dict(p.timings)
    notes: list[str] = []
    if not (p.inertia[0].certified and p.inertia[1].certified):
        notes.append("inertia bounds are estimates, not proved: the design's guards use them, "
                     "the certificate says so")

    t0 = time.perf_counter()
    say("design: solving the paper objective (max alpha1 lambda_min(T)) with IPOPT")
    sol = solve_paper(p)
    p = refine_load(p, sol.gains)
    sol = solve_paper(p)
    timings["solve_paper"] = time.perf_counter() - t0
    backoff: list[dict[str, Any]] = []
    extra: dict[str, Any] = {}
    if obj == "bound":
        t0 = time.perf_counter()
        say("design: solving the bound objective (min level-set ||x||_inf bound)")
        sol = solve_bound(p, start=sol.gains)
        p = refine_load(p, sol.gains)
        sol = solve_bound(p, start=sol.gains)
        # refine W once from a simulation at the solution (on the design seed, not the
        # validation one)
        val, _ = validate(p, sol.gains, seed=spec.noise_seed)
        if val["finite"]:
            W_pred = float(p.w_model(sol.gains.alpha, sol.gains.kp, sol.gains.ki))
            offset = float(val["w_eff_sup2"]) - W_pred
            extra["W_calibration"] = {"predicted": W_pred, "simulated": val["w_eff_sup2"],
                                      "offset": offset}
            if abs(offset) > 0.02 * W_pred:
                say(f"design: W model {W_pred:.4g} vs simulated {val['w_eff_sup2']:.4g}: "
                    "re-solving with the simulated offset")
                sol = solve_bound(p, start=sol.gains, w_offset=offset)
        timings["solve_bound"] = time.perf_counter() - t0
    say("design: validating (fresh noisy simulation, seed "
        f"{p.validation_seed})")
    t0 = time.perf_counter()
    gains, val, res, steps = _back_off(p, sol.gains, say)
    backoff += [{"stage": "paper" if obj == "tracking" else obj, **st_} for st_ in steps]
    timings["validate"] = time.perf_counter() - t0
    if obj == "tracking":
        t0 = time.perf_counter()
        paper_gains, paper_val = gains, val
        say(f"design: tracking objective from the paper solution (noise seed "
            f"{spec.noise_seed}, gradients through the CasADi simulation)")
        sol_t = solve_tracking(p, paper_gains, metric=tracking_metric, progress=say)
        timings["solve_tracking"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        gains_t, val_t, res_t, steps_t = _back_off(p, sol_t.gains, say)
        timings["validate_tracking"] = time.perf_counter() - t0
        key = "x_inf" if tracking_metric == "x" else "e_inf"
        extra["paper_start"] = {"gains": paper_gains.to_dict(), "validation_" + key:
                                paper_val[key]}
        if val_t[key] <= paper_val[key]:
            gains, val, res = gains_t, val_t, res_t
            backoff += [{"stage": "tracking", **st_} for st_ in steps_t]
            sol = sol_t
        else:
            notes.append(f"tracking's gains gave ||{tracking_metric}||_inf = {val_t[key]:.5g} "
                         f"on the validation run, worse than its paper start "
                         f"({paper_val[key]:.5g}); the start is returned")
            sol = replace(sol_t, gains=paper_gains)
    if backoff:
        notes.append(f"the validation run broke a limit; alpha1 was backed off in "
                     f"{len(backoff)} step(s) (see 'backoff')")
    t0 = time.perf_counter()
    say("design: certifying (Theorems 1-2, SDPs, exact re-check, sound peak bounds)")
    cert = certify(gains, p.model, inertia_bounds=p.inertia, sdp=certify_sdp,
                   peak_sdp=certify_sdp)
    timings["certify"] = time.perf_counter() - t0
    if cert.peak is not None and val["finite"]:
        from ..simulate.horizon import check_bounds

        x0 = [*res.eps[0], *res.e[0], *res.edot[0]]
        val["x_bound"] = check_bounds(cert.peak, val["w_eff_sup2"], res.per_joint, x0)
        val["bounds_held"] = all(b["held"] for b in val["x_bound"])
    for item in val["limits"]:
        if item["name"].startswith("spec.targets") and not item["met"]:
            raise SpecificationInfeasible(
                item["name"], item["value"], item["limit"],
                f"objective {obj!r} reaches {item['value']:.5g} on the validation run"
                + ("" if obj == "tracking" else
                   "; objective 'tracking' minimises the simulated ||x||_inf directly"))
    if not cert.holds:
        notes.append("certificate: " + "; ".join(cert.failures()))
    timings["total"] = time.perf_counter() - t_all
    solution = {"objective": sol.objective, "objective_name": sol.extra["objective_name"],
                "status": sol.status, "success": sol.success, "iterations": sol.iterations,
                "time": sol.time, **{k: v for k, v in sol.extra.items()
                                     if k != "objective_name"}, **extra}
    active = list(sol.active)
    for item in val["limits"]:
        if item["met"] and item["ratio"] >= 0.95:
            active.append({"name": item["name"], "kind": "validation run (within 5%)",
                           "value": item["value"], "limit": item["limit"]})
    return GainDesign(gains=gains, objective=obj, certificate=cert, validation=val,
                      active_constraints=active, solution=solution, backoff=backoff,
                      notes=notes, problem=p, timings=timings, result=res)
