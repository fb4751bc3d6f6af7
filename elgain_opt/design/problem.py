"""A specification resolved against its model: what every design objective shares.

:func:`prepare` loads the model, samples the reference and the disturbance, computes the
torque the reference needs (:mod:`elgain_opt.design.torque_model`), the inertia bounds m_*, m^*
of (3.3), the torque model's admissible noise levels per limit and the loop guards
(:mod:`elgain_opt.design.guards`), and rejects at once a specification no gains can meet.
:func:`refine_load` replaces the reference's torque by a simulated one at given gains.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import SpecificationInfeasible, ValidationError
from ..gains import PIDGains
from ..model.euler_lagrange import EulerLagrangeModel
from ..simulate.effects import VelocitySource
from ..simulate.signals import Reference, Signal
from .design_loop import DesignLoop
from .guards import HeuristicGuards, LoopGuards
from .scenarios import ScenarioSet
from .spec import PerformanceSpec, Validation
from .torque_model import (
    NoiseLevels,
    ReferenceLoad,
    max_noise_std,
    peak_quantile,
    per_limit_beta,
    reference_load,
    vector_peak_median,
)
from .validation_plan import ValidationPlan

__all__ = ["DEFAULT_CONFIDENCE", "DesignProblem", "prepare", "refine_load",
           "with_simulated_load"]

#: Default design confidence: under the torque model, one run over the validation horizon meets
#: every limit with at least this probability.
DEFAULT_CONFIDENCE = 0.99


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
    plan : ValidationPlan
        How designs are validated; its horizon T_v is the horizon of the torque model too.
    horizon : float
        T_v [s]: every limit is meant over this horizon (the torque model's peaks, the
        validation runs).
    scenarios : ScenarioSet
        The validation scenario set (:mod:`elgain_opt.design.scenarios`): its nominal plant
        is what the design simulates (:attr:`loop`).
    disturbance_exprs : tuple of str
        The simulated disturbance d(t), one expression per joint (empty: none).
    alpha_cap : (float, str) or None
        An upper bound on alpha found by a validation back-off, and why (the limit that a
        validation run broke above it).
    ki_floor : (tuple of float, str) or None
        Lower bounds on K_I per joint, and why (``tracking``: the proved start's).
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
    plan: ValidationPlan
    horizon: float
    scenarios: ScenarioSet
    disturbance_exprs: tuple[str, ...] = ()
    alpha_cap: tuple[float, str] | None = None
    ki_floor: tuple[tuple[float, ...], str] | None = None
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
    def validation_seed(self) -> int:
        """Noise seed of the first validation run."""
        return self.scenarios.scenarios[0].noise_seed

    @property
    def loop(self) -> DesignLoop:
        """The scenario set's plant as a compiled horizon of the gains (effects included).

        One per scenario set object (:meth:`DesignLoop.of` reads only the set), so the
        problems that ``replace`` makes from this one -- the refined torque load, the
        tracking stage's caps -- share it instead of sampling the signals again."""
        memo = self.scenarios.__dict__
        if "_design_loop" not in memo:
            memo["_design_loop"] = DesignLoop.of(self.scenarios)
        return memo["_design_loop"]

    @property
    def guards(self) -> LoopGuards:
        """The closed-loop constraint family every NLP, start and back-off uses."""
        return HeuristicGuards(self.stability_factor, self.m_lo, self.m_hi, self.spec.period,
                               self.scenarios.effects.actuator.delay_samples)

    @property
    def alpha_max_sampling(self) -> float:
        """Sampling guard: alpha dt <= m_lo."""
        return self.guards.alpha_max()

    def predicted_peaks(self, gains: PIDGains) -> dict[str, list[float]]:
        """The torque model's predicted peaks per joint: median and 1 - beta quantile."""
        out: dict[str, list[float]] = {"tau_median": [], "tau_bound": [], "dtau_median": [],
                                       "dtau_bound": []}
        for i in range(self.n):
            s = float(self.noise.torque_std(gains.alpha, gains.kp[i], gains.ki[i], i))
            r = float(self.noise.rate_std(gains.alpha, gains.kp[i], gains.ki[i], i))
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
        ss = sum(self.noise.torque_std(alpha, kp[i], ki[i], i) ** 2 for i in range(n))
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
            inertia: tuple[Any, Any] | None = None, confidence: float = DEFAULT_CONFIDENCE,
            stability_factor: float = 2.0, plan: ValidationPlan | None = None) -> DesignProblem:
    """Resolve a spec against its model and scenario set, build the torque model, and check
    the obvious limits.

    Raises
    ------
    SpecificationInfeasible
        When the reference alone needs more torque or torque rate than a limit allows, or the
        noise at the smallest admissible alpha already breaks a limit.
    """
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if not 0.5 <= confidence < 1:
        raise ValidationError("confidence", "a probability in [0.5, 1)", confidence)
    if not (math.isfinite(stability_factor) and stability_factor >= 1):
        raise ValidationError("stability_factor", "a number >= 1", stability_factor)
    if model is None:
        model = spec.load_model()
    n = model.n
    default_torque = model.torque_limits
    spec = spec.for_joints(n, default_torque=tuple(default_torque) if default_torque else None)
    plan = ValidationPlan.from_spec(spec) if plan is None else plan
    sset = _scenario_set(spec, model, plan)
    dist_exprs, dist_text = _disturbance_text(spec, n)
    horizon = sset.duration
    load = reference_load(model, sset.reference, sset.disturbance, horizon, spec.period)
    if spec.disturbance is None and spec.disturbance_bound:
        # the bound, not the sample, is what the design must tolerate
        extra = spec.disturbance_bound
        load = ReferenceLoad(load.t, load.tau + np.sign(load.tau) * extra, load.dtau)
    timings["reference_load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    inertia = _inertia(model, sset, inertia)
    timings["inertia_bounds"] = time.perf_counter() - t0
    noise = _noise_levels(spec, sset, horizon)
    tl = np.array(spec.torque_limit, dtype=float)
    rl = np.array(spec.torque_rate_limit, dtype=float)
    beta = per_limit_beta(confidence, [*tl, *rl])
    S_tau = np.array([max_noise_std(load.tau[:, i], tl[i], beta) for i in range(n)])
    S_rate = np.array([max_noise_std(load.dtau[:, i], rl[i], beta) for i in range(n)])
    problem = DesignProblem(
        spec=spec, model=model, reference=sset.reference, disturbance=sset.disturbance,
        disturbance_text=dist_text, load=load, noise=noise, inertia=tuple(inertia),
        torque_limit=tl, rate_limit=rl, confidence=confidence, beta=beta, S_tau=S_tau,
        S_rate=S_rate, stability_factor=stability_factor,
        plan=plan, horizon=horizon, scenarios=sset, disturbance_exprs=tuple(dist_exprs or ()),
        timings=timings)
    _check_reachable(problem)
    return problem


def _scenario_set(spec: PerformanceSpec, model: EulerLagrangeModel, plan: ValidationPlan
                  ) -> ScenarioSet:
    """The spec's scenario set (:mod:`elgain_opt.design.scenarios`) with the plan's horizon
    and number of runs; with ``plan.first_seed``, the runs take consecutive seeds from it."""
    v = Validation(plan.horizon_factor, plan.runs, plan.confidence)
    sset = ScenarioSet.from_spec(replace(spec, validation=v), model=model)
    count = plan.run_count(len({sc.parameters for sc in sset.scenarios}))
    if count != len(sset.scenarios):
        sset = ScenarioSet.from_spec(replace(spec, validation=replace(v, runs=count)),
                                     model=model)
    if plan.first_seed is not None:
        sset = replace(sset, scenarios=tuple(
            replace(sc, noise_seed=plan.first_seed + k) for k, sc in enumerate(sset.scenarios)))
    return sset


def _disturbance_text(spec: PerformanceSpec, n: int) -> tuple[tuple[str, ...] | None, str]:
    """The simulated d(t) as expressions, and what they are."""
    if spec.disturbance is not None:
        exprs, what = tuple(spec.disturbance), "spec.disturbance.expressions"
    elif spec.disturbance_bound:
        exprs = _representative_disturbance(spec.disturbance_bound, n)
        what = (f"representative d(t) with |d|_2 <= spec.disturbance.bound = "
                f"{spec.disturbance_bound:g} N m")
    else:
        return None, "none"
    shown = ", ".join(f"d{i + 1}(t) = {e}" for i, e in enumerate(exprs))
    return exprs, f"{shown} N m ({what})"


def _inertia(model: EulerLagrangeModel, sset: ScenarioSet, given: tuple[Any, Any] | None
             ) -> tuple[Any, Any]:
    """m_*, m^* of (3.3): given, or over every plant of the scenario set (certified where
    the model allows), or the model's own."""
    from ..model.bounds import Bound
    from ..model.properties import inertia_bounds

    if given is not None:
        return tuple(_as_bound(b, f"inertia[{k}]") for k, b in enumerate(given))
    if sset.plant.parametric and len({sc.parameters for sc in sset.scenarios}) > 1:
        ib = sset.inertia_bounds()
        what = f"over every plant of the scenario set ({ib.method})"
        return (Bound(ib.lo, ib.certified, what, ib.lo), Bound(ib.hi, ib.certified, what, ib.hi))
    return inertia_bounds(model)


def _noise_levels(spec: PerformanceSpec, sset: ScenarioSet, horizon: float) -> NoiseLevels:
    """The measurement noise the law sees: the spec's, the encoder's rounding, and a
    differenced velocity (:class:`~elgain_opt.design.torque_model.NoiseLevels`)."""
    act = sset.effects.for_joints(sset.model.n).actuator
    steps: tuple[float, ...] = ()
    if act.quantization:
        steps = tuple((2 * math.pi if rev else 1.0) / counts
                      for counts, rev in zip(act.quantization, sset.plant.revolute,
                                             strict=True))
    return NoiseLevels(spec.velocity_noise_std, spec.position_noise_std, spec.period, horizon,
                       steps, act.velocity is VelocitySource.DIFFERENCE)


def refine_load(p: DesignProblem, gains: PIDGains) -> DesignProblem:
    """The problem with a_k replaced by the noise-free simulated torque at ``gains``.

    Inverse dynamics along q_d leaves out what the tracking error (and friction, and the
    payload of the nominal scenario) adds to the torque; one noise-free simulation of the
    nominal scenario at the current solution puts it in. The design re-solves once with this
    load (a fixed-point step).
    """
    return with_simulated_load(p, p.loop.nominal_torque(gains), gains)


def with_simulated_load(p: DesignProblem, tau: np.ndarray, gains: PIDGains) -> DesignProblem:
    """The problem with a_k = ``tau`` (N x n, a noise-free run at ``gains`` over T_v) and the
    torque model's admissible noise levels recomputed from it (unchanged if not finite)."""
    s = p.spec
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
                ("torque", p.noise.torque_std(a_min, kp_min, ki_min, i), p.S_tau[i],
                 p.torque_limit[i], p.load.tau[:, i]),
                ("torque_rate", p.noise.rate_std(a_min, kp_min, ki_min, i), p.S_rate[i],
                 p.rate_limit[i], p.load.dtau[:, i])):
            if std > S:
                best = peak_quantile(a, float(std), 1 - p.beta)
                raise SpecificationInfeasible(
                    f"spec.limits.{kind}[{i}]", best, float(lim),
                    f"even the smallest alpha = alpha0 + alpha1_min = {a_min:g} makes the "
                    f"measurement noise alone reach {best:.4g} (torque model, "
                    f"{100 * (1 - p.beta):.3g}% quantile of the peak over the horizon)")
