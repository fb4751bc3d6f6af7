"""The closed-loop proof a design must have before it is returned (issue 13's requirement).

Theorems 1 and 2 treat w of (4.3) as external; the closed-loop certificate of
:mod:`elgain_opt.certify.closed_loop` proves the nonlinear loop bounded, with a priori bounds, or
says which inequality failed. The design certifies its gains for the spec's own scenario
(:class:`ProofScenario`): the spec's reference over the validation horizon, a sound bound on
its disturbance, and the controller period (zero-order hold). What the proof does not cover is
said in :meth:`ProofScenario.uncovered` -- the validation runs cover it:

* measurement noise: the proof is of the noise-free loop. As a bounded input (its Gaussian
  bound at 99 % over the horizon, 0.35 rad/s per sample of velocity noise on the shipped
  example) the shipped design is proved too, with probability 0.99, but its a priori
  ||x||_inf bound grows from 0.26 to 2.26 (``elgain certify ... --noise-std 0.0707``), too
  loose to judge a design by; the validation runs cover the noise;
* actuator delay, saturation, encoder rounding, friction (not in the certificate's loop);
* the plants of an uncertainty set other than the nominal model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..gains import PIDGains
from .problem import DesignProblem

__all__ = ["ProofScenario", "certify_design", "proof_scenario"]


@dataclass(frozen=True)
class ProofScenario:
    """What the closed-loop certificate of a design assumes.

    Attributes
    ----------
    reference : Reference
        The spec's q_d (its exact pieces over the horizon).
    disturbance_bound : float
        D >= sup_t |d(t)|_2 over the horizon: the spec's bound, or a sound upper bound of its
        expressions (interval branch and bound).
    dt : float
        The controller period (zero-order hold).
    horizon : float
        T_v: the bounds of a non-periodic reference are taken on [0, T_v].
    uncovered : tuple of str
        What the validation runs cover and the proof does not.
    """

    reference: Any
    disturbance_bound: float
    dt: float
    horizon: float
    uncovered: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"reference": self.reference.describe(),
                "disturbance_bound": self.disturbance_bound, "dt": self.dt,
                "horizon": self.horizon, "not_covered": list(self.uncovered)}


def _disturbance_bound(p: DesignProblem) -> float:
    """D >= sup_t |d(t)|_2 on [0, T_v], sound."""
    s = p.spec
    if s.disturbance is None:
        return float(s.disturbance_bound or 0.0)
    import sympy as sp

    from ..certify.cache import cached_number

    # a branch and bound on the expressions (~0.1 s): the same for the same d(t) and horizon
    return cached_number("disturbance_bound", [], [p.horizon], lambda: _sup_norm(p),
                         texts=(sp.srepr(tuple(p.disturbance.exprs)),))


def _sup_norm(p: DesignProblem) -> float:
    from ..model.bounds import interval_sup
    from ..simulate.signals import T_SYMBOL

    exprs = list(p.disturbance.exprs)
    t = np.linspace(0.0, p.horizon, 2001)
    est = float(np.linalg.norm(p.disturbance.evaluate(t), axis=1).max())
    ub, _ = interval_sup(exprs, [T_SYMBOL], np.array([[0.0, p.horizon]]),
                         lambda v: float(np.sqrt(np.sum(np.asarray(v) ** 2))), est,
                         max_boxes=200, rel_tol=0.02)
    return float(ub)


def proof_scenario(p: DesignProblem) -> ProofScenario:
    """The scenario the design's gains are proved for (see the module text)."""
    s = p.spec
    uncovered = []
    if s.velocity_noise_std or s.position_noise_std:
        uncovered.append("measurement noise (the proof is of the noise-free loop)")
    eff = p.scenarios.effects.for_joints(p.n)
    act = eff.actuator
    if act.delay_samples:
        uncovered.append(f"{act.delay_samples} sample(s) of delay")
    if act.clips and any(math.isfinite(v) for v in p.torque_limit):
        uncovered.append("saturation (the commanded torque is judged against the limits)")
    if act.quantization:
        uncovered.append("encoder rounding")
    if act.velocity.value == "difference":
        uncovered.append("the differenced velocity")
    if eff.friction.active:
        uncovered.append("friction")
    if len({sc.parameters for sc in p.scenarios.scenarios}) > 1:
        uncovered.append("the uncertain plants (the proof is of the nominal model)")
    return ProofScenario(p.reference, _disturbance_bound(p), s.period, p.horizon,
                         tuple(uncovered))


def certify_design(p: DesignProblem, gains: PIDGains, sdp: bool) -> Any:
    """The certificate of ``gains``: the closed loop proved for the design's scenario first,
    then Theorems 1-2, the SDPs, the exact re-checks and the sound peak bounds."""
    from ..certify.certificate import certify

    sc = proof_scenario(p)
    return certify(gains, p.model, inertia_bounds=p.inertia, sdp=sdp, peak_sdp=sdp,
                   reference=sc.reference, disturbance_bound=sc.disturbance_bound, dt=sc.dt,
                   horizon=sc.horizon)
