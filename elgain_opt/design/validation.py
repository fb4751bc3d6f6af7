"""Validation of designed gains by fresh simulations, and the back-off of alpha1.

The torque model the NLPs use is an approximation; the validation runs have the last word.
:func:`validate` simulates the real nonlinear loop with fresh noise and checks every limit
and target per joint (:class:`~elgain_opt.design.limits.LimitCheck`); :func:`back_off` scales
alpha1 down until every actuator limit holds, or gives up naming the limit that still breaks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import SpecificationInfeasible
from ..gains import PIDGains
from .limits import LimitCheck, LimitKind
from .problem import DesignProblem

__all__ = ["BackOff", "BackOffStep", "ValidationRun", "back_off", "validate"]

Progress = Callable[[str], None]

#: Back-off steps of alpha1 before the design gives up.
MAX_BACKOFF = 12

_PEAKS = ("x_inf", "eps_inf", "e_inf", "edot_inf", "tau_inf", "dtau_inf", "w_inf",
          "w_eff_inf", "w_eff_sup2")


@dataclass(frozen=True, eq=False)
class ValidationRun:
    """One validation simulation and every limit and target checked on it.

    Attributes
    ----------
    seed : int
        Noise seed of the run.
    metrics : dict
        The run's peaks (``x_inf``, ``tau_inf``, ..., ``w_eff_sup2``).
    per_joint : dict
        Peaks per joint (``eps``, ``e``, ``edot``, ``tau``, ``dtau``).
    limits : tuple of LimitCheck
    finite : bool
        The run stayed finite.
    settings : dict
        What was simulated.
    result : SimulationResult
        The run itself (for plots and the sound-bound check).
    x_bound : tuple of dict, optional
        The certificate's sound bounds checked on the run (after certification).
    """

    seed: int
    metrics: dict[str, Any]
    per_joint: dict[str, list[float]]
    limits: tuple[LimitCheck, ...]
    finite: bool
    settings: dict[str, Any]
    result: Any
    x_bound: tuple[dict[str, Any], ...] | None = None

    @property
    def all_limits_met(self) -> bool:
        return bool(self.finite and all(c.met for c in self.limits))

    def broken(self, *, actuator_only: bool = False) -> tuple[LimitCheck, ...]:
        """The limits (optionally only the actuator limits) the run breaks."""
        return tuple(c for c in self.limits if not c.met and
                     (c.kind.is_actuator_limit or not actuator_only))

    def with_bounds(self, certificate: Any) -> ValidationRun:
        """The run with the certificate's sound bounds checked on it."""
        from ..simulate.horizon import check_bounds

        if certificate is None or certificate.peak is None or not self.finite:
            return self
        res = self.result
        x0 = [*res.eps[0], *res.e[0], *res.edot[0]]
        checked = check_bounds(certificate.peak, self.metrics["w_eff_sup2"], res.per_joint, x0)
        return replace(self, x_bound=tuple(checked))

    def to_dict(self) -> dict[str, Any]:
        """The report's ``validation`` record."""
        out: dict[str, Any] = {"seed": self.seed}
        out.update({k: self.metrics[k] for k in _PEAKS})
        out.update({"per_joint": self.per_joint, "limits": [c.to_dict() for c in self.limits],
                    "all_limits_met": self.all_limits_met, "finite": self.finite,
                    "settings": self.settings})
        if self.x_bound is not None:
            out["x_bound"] = list(self.x_bound)
            out["bounds_held"] = all(b["held"] for b in self.x_bound)
        return out


def validate(p: DesignProblem, gains: PIDGains, seed: int | None = None) -> ValidationRun:
    """A fresh simulation with noise; every limit and target checked per joint.

    Parameters
    ----------
    p : DesignProblem
    gains : PIDGains
    seed : int, optional
        Noise seed (default the problem's validation seed).
    """
    from ..simulate.horizon import simulate

    s = p.spec
    seed = p.validation_seed if seed is None else seed
    res = simulate(p.model, gains, p.reference, s.duration, s.period, disturbance=p.disturbance,
                   noise_std=s.velocity_noise_std, position_noise_std=s.position_noise_std,
                   seed=seed, bounds=False)
    m = res.metrics
    limits = []
    for i in range(p.n):
        for key, lim, kind in (("tau", p.torque_limit[i], LimitKind.TORQUE),
                               ("dtau", p.rate_limit[i], LimitKind.TORQUE_RATE)):
            if math.isfinite(lim):
                limits.append(LimitCheck(kind, float(res.per_joint[key][i]), float(lim), i))
    for key, target in s.targets.items():
        limits.append(LimitCheck(LimitKind.TARGET, float(m[key]), float(target), metric=key))
    finite = all(v is not None and math.isfinite(v) for v in
                 (m["x_inf"], m["tau_inf"], m["dtau_inf"]))
    settings = {"duration": s.duration, "dt": s.period, "noise": res.settings["noise"],
                "disturbance": p.disturbance_text, "reference": res.settings["reference"],
                "sampling": res.settings["sampling"]}
    return ValidationRun(seed, dict(m), res.per_joint, tuple(limits), finite, settings, res)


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
    """Gains that meet every actuator limit on the validation run, and how they were reached."""

    gains: PIDGains
    run: ValidationRun
    steps: tuple[BackOffStep, ...]


def back_off(p: DesignProblem, gains: PIDGains, progress: Progress) -> BackOff:
    """Scale alpha1 down until the validation run meets every actuator limit.

    Noise torque scales with alpha = alpha0 + alpha1, so alpha is scaled by a little less than
    the worst limit / measured ratio; K_I follows where the loop guards need it.

    Raises
    ------
    SpecificationInfeasible
        When alpha1 would leave its box, or after :data:`MAX_BACKOFF` steps.
    """
    steps: list[BackOffStep] = []
    run = validate(p, gains)
    s = p.spec
    for _ in range(MAX_BACKOFF):
        broken = run.broken(actuator_only=True)
        if run.finite and not broken:
            return BackOff(gains, run, tuple(steps))
        if run.finite:
            factor = 0.98 * min(c.limit / c.value for c in broken)
            new_a1 = gains.alpha * factor - s.alpha0
        else:
            new_a1 = gains.alpha1 * 0.5
        if new_a1 < s.alpha1_bounds[0]:
            worst = max(broken, key=lambda c: c.ratio) if broken else None
            raise SpecificationInfeasible(
                worst.name if worst else "validation", worst.value if worst else math.inf,
                worst.limit if worst else 0.0,
                f"the validation run (seed {run.seed}) breaks it even after backing alpha1 "
                f"off to {gains.alpha1:.4g}; the smallest alpha1 allowed is "
                f"{s.alpha1_bounds[0]:g}")
        ki = np.minimum(gains.ki, p.guards.ki_cap(s.alpha0 + new_a1, gains.kp))
        steps.append(BackOffStep(tuple(c.name for c in broken) or ("non-finite run",),
                                 tuple(c.value for c in broken), gains.alpha1, new_a1))
        progress(f"validation breaks {', '.join(steps[-1].reason)}: backing alpha1 off "
                 f"from {gains.alpha1:.4g} to {new_a1:.4g}")
        gains = PIDGains(gains.kp, ki, s.alpha0, new_a1)
        run = validate(p, gains)
    broken = run.broken(actuator_only=True)
    worst = max(broken, key=lambda c: c.ratio) if broken else None
    raise SpecificationInfeasible(
        worst.name if worst else "validation", worst.value if worst else math.inf,
        worst.limit if worst else 0.0, f"still broken after {MAX_BACKOFF} back-off steps of alpha1")
