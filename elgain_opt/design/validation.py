"""Out-of-sample validation of designed gains, and the back-off of alpha1.

The NLPs see the plant only through the torque model and (``tracking``) through design runs;
the validation has the last word. A design is accepted only if every limit holds on every run
of the spec's scenario set (:class:`~elgain_opt.design.scenarios.ScenarioSet`: the nominal
plant, the corners of the uncertainty set that matter and a Monte Carlo population, with the
spec's actuator effects and friction), each run with a fresh noise seed (never one a design
optimised on), over the validation horizon T_v = ``horizon_factor`` x the design duration (at
least twice it by default), on the real nonlinear loop; the set has at least
:data:`~elgain_opt.design.validation_plan.MIN_RUNS` runs unless [spec.validation] says
otherwise.

:func:`validate` returns a :class:`Validation`: per run its peaks (:class:`RunPeaks`), per limit
the worst run (:class:`~elgain_opt.design.limits.LimitCheck` naming its scenario), the worst run
simulated again with its time series (for the report's figure), and that run as a replayable
spec. :func:`back_off` scales alpha1 down until every actuator limit holds on every run.

What a passed validation says (:meth:`Validation.guarantee`): with zero failures in R
independent runs, the probability that a run over T_v breaks a limit is at most
1 - (1 - c)^(1/R) at confidence c (the one-sided Clopper-Pearson bound); the torque model's own
statement (per limit 1 - beta, every limit together >= the design confidence, over T_v) is
reported beside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import SpecificationInfeasible, ValidationError
from ..gains import PIDGains
from .limits import LimitCheck, LimitKind
from .problem import DesignProblem
from .scenarios import Scenario
from .validation_plan import ValidationPlan

__all__ = ["BackOff", "BackOffStep", "RunPeaks", "Validation", "back_off", "reseeded",
           "run_scenarios", "scenario_set", "simulate_scenario", "validate"]

Progress = Callable[[str], None]

#: Back-off steps of alpha1 before the design gives up.
MAX_BACKOFF = 12
#: The worst validation run's replay spec, as ``elgain design --out`` writes it.
REPLAY_FILE = "worst_x_inf.spec.json"

_COMPONENTS = ("eps", "e", "edot", "tau", "dtau")


def scenario_set(p: DesignProblem) -> tuple[Scenario, ...]:
    """The scenarios every design is validated on (the problem's scenario set)."""
    return p.scenarios.scenarios


def reseeded(p: DesignProblem, seeds: Sequence[int]) -> tuple[Scenario, ...]:
    """The set's plants (cycled, nominal first) run with the given noise seeds: more fresh runs
    (out-of-sample studies) or the design seed itself (``bound``'s calibration)."""
    plants: list[Scenario] = []
    for sc in p.scenarios.scenarios:
        if all(sc.parameters != q.parameters for q in plants):
            plants.append(sc)
    return tuple(replace(plants[k % len(plants)], index=k, noise_seed=int(seed),
                         name=f"{plants[k % len(plants)].name.split(' #')[0]} (seed {seed})")
                 for k, seed in enumerate(seeds))


@dataclass(frozen=True)
class RunPeaks:
    """The peaks of one run (sup over the horizon) per joint and overall."""

    scenario: Scenario
    per_joint: dict[str, list[float]]
    w_eff_sup2: float
    finite: bool

    @property
    def x_inf(self) -> float:
        return max(max(self.per_joint[c]) for c in ("eps", "e", "edot"))

    def metric(self, key: str) -> float:
        """``x_inf``, ``eps_inf``, ``e_inf``, ``edot_inf``, ``tau_inf``, ``dtau_inf``."""
        if key == "x_inf":
            return self.x_inf
        return max(self.per_joint[key.removesuffix("_inf")])


def run_scenarios(p: DesignProblem, gains: PIDGains,
                  scenarios: Sequence[Scenario] | None = None) -> tuple[RunPeaks, ...]:
    """Each scenario over the validation horizon: its plant, its noise seed, the spec's
    effects (:class:`~elgain_opt.design.design_loop.DesignLoop`; the same peaks as
    :meth:`ScenarioSet.run`)."""
    s = p.spec
    out = []
    for sc in scenario_set(p) if scenarios is None else scenarios:
        pk = p.loop.peaks(gains, sc, s.velocity_noise_std, s.position_noise_std)
        finite = bool(np.isfinite(pk.x_inf) and np.all(np.isfinite(pk.tau))
                      and np.all(np.isfinite(pk.dtau)))
        out.append(RunPeaks(sc, pk.per_joint(), float(pk.w_eff_2), finite))
    return tuple(out)


def simulate_scenario(p: DesignProblem, gains: PIDGains, scenario: Scenario) -> Any:
    """The scenario's run with its time series (:meth:`ScenarioSet.simulate`)."""
    return p.scenarios.simulate(gains, scenario, bounds=False)


def _checks(p: DesignProblem, runs: Sequence[RunPeaks]) -> tuple[LimitCheck, ...]:
    """Per limit and target the worst run (ties: the first)."""
    out = []
    limits = [(LimitKind.TORQUE, "tau", p.torque_limit), (LimitKind.TORQUE_RATE, "dtau",
                                                           p.rate_limit)]
    for i in range(p.n):
        for kind, comp, lim in limits:
            if math.isfinite(lim[i]):
                worst = max(runs, key=lambda r: _nan_high(r.per_joint[comp][i]))
                out.append(LimitCheck(kind, float(worst.per_joint[comp][i]), float(lim[i]), i,
                                      scenario=_label(worst.scenario)))
    for key, target in p.spec.targets.items():
        worst = max(runs, key=lambda r: _nan_high(r.metric(key)))
        out.append(LimitCheck(LimitKind.TARGET, float(worst.metric(key)), float(target),
                              metric=key, scenario=_label(worst.scenario)))
    return tuple(out)


def _label(sc: Scenario) -> str:
    return f"{sc.name}, noise seed {sc.noise_seed}"


def _nan_high(v: float) -> float:
    return math.inf if not math.isfinite(v) else v


@dataclass(frozen=True, eq=False)
class Validation:
    """Every validation run of a design, the worst case per limit, and the worst run.

    Attributes
    ----------
    plan : ValidationPlan
    horizon : float
        T_v [s].
    runs : tuple of RunPeaks
    limits : tuple of LimitCheck
        Per limit and target the worst run (its scenario named).
    worst : RunPeaks
        The run with the largest ||x||_inf.
    result : SimulationResult
        That run simulated again with its time series (for the report's figure).
    settings : dict
        What was simulated.
    x_bound : tuple of dict, optional
        The certificate's sound bounds on the worst run (after certification).
    bounds_held : bool, optional
        The sound bounds held on every run, each at its own W.
    """

    plan: ValidationPlan
    horizon: float
    runs: tuple[RunPeaks, ...]
    limits: tuple[LimitCheck, ...]
    worst: RunPeaks
    result: Any
    settings: dict[str, Any]
    x_bound: tuple[dict[str, Any], ...] | None = None
    bounds_held: bool | None = None

    @property
    def seed(self) -> int:
        return self.worst.scenario.noise_seed

    @property
    def finite(self) -> bool:
        return all(r.finite for r in self.runs)

    @property
    def all_limits_met(self) -> bool:
        return bool(self.finite and all(c.met for c in self.limits))

    @property
    def metrics(self) -> dict[str, Any]:
        """Peaks over every run (the worst case), and W of the worst run."""
        out = {key: max(_nan_high(r.metric(key)) for r in self.runs)
               for key in ("x_inf", "eps_inf", "e_inf", "edot_inf", "tau_inf", "dtau_inf")}
        m = self.result.metrics
        out.update(w_inf=m["w_inf"], w_eff_inf=m["w_eff_inf"],
                   w_eff_sup2=max(_nan_high(r.w_eff_sup2) for r in self.runs))
        return out

    def broken(self, *, actuator_only: bool = False) -> tuple[LimitCheck, ...]:
        """The limits (optionally only the actuator limits) some run breaks."""
        return tuple(c for c in self.limits if not c.met and
                     (c.kind.is_actuator_limit or not actuator_only))

    def with_bounds(self, certificate: Any) -> Validation:
        """The validation with the certificate's sound bounds checked on every run."""
        from ..simulate.horizon import check_bounds

        if certificate is None or certificate.peak is None or not self.finite:
            return self
        held = all(all(b["held"] for b in check_bounds(certificate.peak, r.w_eff_sup2,
                                                        r.per_joint))
                   for r in self.runs)
        shown = check_bounds(certificate.peak, self.worst.w_eff_sup2, self.worst.per_joint)
        return replace(self, x_bound=tuple(shown), bounds_held=held)

    def guarantee(self, p: DesignProblem) -> dict[str, Any]:
        """Over what horizon and with what probability each limit holds, and why."""
        R = len(self.runs)
        failed = sum(1 for r in self.runs if not _run_meets(p, r))
        c = self.plan.confidence
        bound = 1 - (1 - c) ** (1 / R) if failed == 0 else None
        return {
            "horizon_s": self.horizon,
            "model_per_limit": 1 - p.beta, "model_all_limits": p.confidence,
            "runs": R, "runs_failed": failed, "empirical_confidence": c,
            "empirical_failure_bound": bound,
            "statement": (
                f"under the torque model each limit holds over {self.horizon:g} s with "
                f"probability >= {1 - p.beta:.4g} and all together >= {p.confidence:g} (union "
                f"bound); {R - failed} of {R} validation runs over {self.horizon:g} s met every "
                "limit" + ("" if bound is None else
                           f", so with confidence {c:g} a run breaks a limit with probability "
                           f"<= {bound:.3g} (Clopper-Pearson, no failure in {R} runs)"))}

    def replay(self) -> dict[str, Any]:
        """The worst run as a spec that replays exactly it (its plant pinned, its seed, T_v),
        and the command that runs it (``elgain design --out DIR`` writes both files)."""
        sc = self.worst.scenario
        return {"scenario": _label(sc), "kind": sc.kind.value, "noise_seed": sc.noise_seed,
                "spec": sc.to_spec(), "file": REPLAY_FILE,
                "command": f"elgain robustness DIR/{REPLAY_FILE} --gains DIR/gains.json"}

    def to_dict(self, p: DesignProblem, gains: PIDGains) -> dict[str, Any]:
        """The report's ``validation`` record: the worst case over every run first."""
        m = self.metrics
        per = {c: [max(_nan_high(r.per_joint[c][i]) for r in self.runs) for i in range(p.n)]
               for c in _COMPONENTS}
        out: dict[str, Any] = {"seed": self.seed, **m, "per_joint": per,
                               "limits": [c.to_dict() for c in self.limits],
                               "all_limits_met": self.all_limits_met, "finite": self.finite,
                               "settings": self.settings, "horizon": self.horizon,
                               "runs": len(self.runs),
                               "worst": {"scenario": _label(self.worst.scenario),
                                         "x_inf": self.worst.x_inf},
                               "guarantee": self.guarantee(p),
                               "replay": self.replay(),
                               "per_run": [{"scenario": _label(r.scenario),
                                            "kind": r.scenario.kind.value,
                                            "seed": r.scenario.noise_seed,
                                            "x_inf": r.x_inf, "tau_inf": r.metric("tau_inf"),
                                            "dtau_inf": r.metric("dtau_inf"),
                                            "limits_met": _run_meets(p, r)}
                                           for r in self.runs]}
        if self.x_bound is not None:
            out["x_bound"] = list(self.x_bound)
            out["bounds_held"] = self.bounds_held
        return out


def _run_meets(p: DesignProblem, r: RunPeaks) -> bool:
    """Every actuator limit met on one run."""
    return r.finite and all(
        r.per_joint[comp][i] <= lim[i] for i in range(p.n)
        for comp, lim in (("tau", p.torque_limit), ("dtau", p.rate_limit)))


def validate(p: DesignProblem, gains: PIDGains,
             scenarios: Sequence[Scenario] | None = None) -> Validation:
    """Every scenario of the validation set over T_v; every limit and target per joint.

    Parameters
    ----------
    p : DesignProblem
    gains : PIDGains
    scenarios : sequence of Scenario, optional
        Default :func:`scenario_set` (fresh seeds on the nominal plant).
    """
    scenarios = scenario_set(p) if scenarios is None else tuple(scenarios)
    if not scenarios:
        raise ValidationError("scenarios", "at least one validation scenario", "none")
    runs = run_scenarios(p, gains, scenarios)
    worst = max(runs, key=lambda r: _nan_high(r.x_inf))
    res = simulate_scenario(p, gains, worst.scenario)
    s = p.spec
    settings = {"duration": p.horizon, "design_duration": s.duration, "dt": s.period,
                "runs": len(runs),
                "noise": (f"velocity noise std {s.velocity_noise_std:.6g} rad/s, position noise "
                          f"std {s.position_noise_std:.6g} rad, per controller sample, seen by "
                          "the controller only"),
                "disturbance": p.disturbance_text, "reference": res.settings["reference"],
                "sampling": res.settings["sampling"],
                "scenarios": sorted({sc.kind.value for sc in scenarios}),
                "effects": p.scenarios.effects.describe(),
                "seeds": [sc.noise_seed for sc in scenarios]}
    return Validation(p.plan, p.horizon, runs, _checks(p, runs), worst, res, settings)


@dataclass(frozen=True)
class BackOffStep:
    """alpha1 scaled down because a validation run broke these limits."""

    reason: tuple[str, ...]
    measured: tuple[float, ...]
    alpha1_from: float
    alpha1_to: float

    def to_dict(self, stage: str) -> dict[str, Any]:
        return {"stage": stage, "reason": list(self.reason), "measured": list(self.measured),
                "alpha1_from": self.alpha1_from, "alpha1_to": self.alpha1_to}


@dataclass(frozen=True, eq=False)
class BackOff:
    """Gains that meet every actuator limit on every validation run, and how they were reached."""

    gains: PIDGains
    validation: Validation
    steps: tuple[BackOffStep, ...]


def back_off(p: DesignProblem, gains: PIDGains, progress: Progress) -> BackOff:
    """Scale alpha1 down until every validation run meets every actuator limit.

    Noise torque scales with alpha = alpha0 + alpha1, so alpha is scaled by a little less than
    the worst limit / measured ratio; K_I follows where the loop guards need it.

    Raises
    ------
    SpecificationInfeasible
        When alpha1 would leave its box, or after :data:`MAX_BACKOFF` steps.
    """
    steps: list[BackOffStep] = []
    val = validate(p, gains)
    s = p.spec
    for _ in range(MAX_BACKOFF):
        broken = val.broken(actuator_only=True)
        if val.finite and not broken:
            return BackOff(gains, val, tuple(steps))
        if val.finite:
            factor = 0.98 * min(c.limit / c.value for c in broken)
            new_a1 = gains.alpha * factor - s.alpha0
        else:
            new_a1 = gains.alpha1 * 0.5
        if new_a1 < s.alpha1_bounds[0]:
            worst = max(broken, key=lambda c: c.ratio) if broken else None
            raise SpecificationInfeasible(
                worst.name if worst else "validation", worst.value if worst else math.inf,
                worst.limit if worst else 0.0,
                f"a validation run ({worst.scenario if worst else val.worst.scenario.name}) "
                f"breaks it even after backing alpha1 off to {gains.alpha1:.4g}; the smallest "
                f"alpha1 allowed is {s.alpha1_bounds[0]:g}")
        ki = np.minimum(gains.ki, p.guards.ki_cap(s.alpha0 + new_a1, gains.kp))
        steps.append(BackOffStep(tuple(c.name for c in broken) or ("non-finite run",),
                                 tuple(c.value for c in broken), gains.alpha1, new_a1))
        progress(f"validation breaks {', '.join(steps[-1].reason)}: backing alpha1 off "
                 f"from {gains.alpha1:.4g} to {new_a1:.4g}")
        gains = PIDGains(gains.kp, ki, s.alpha0, new_a1)
        val = validate(p, gains)
    broken = val.broken(actuator_only=True)
    worst = max(broken, key=lambda c: c.ratio) if broken else None
    raise SpecificationInfeasible(
        worst.name if worst else "validation", worst.value if worst else math.inf,
        worst.limit if worst else 0.0, f"still broken after {MAX_BACKOFF} back-off steps of alpha1")
