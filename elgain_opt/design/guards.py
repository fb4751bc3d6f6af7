"""The loop guards: the NLPs' smooth constraints on the *closed loop* of a design.

Theorems 1 and 2 treat w of (4.3) as an external input, but w contains the error state itself
(M (K_P edot + K_I e), the C terms, g(q_d - e)). Whether the loop stays bounded is therefore a
question the paper's conditions do not answer. The closed-loop certificate
(:mod:`elgain_opt.certify.closed_loop`) answers it, and has the last word: a design is returned
only when it proves the loop (:mod:`elgain_opt.design.proof`). It is an SDP with an exact
re-check, seconds per gain set, so the NLPs carry smooth proxies of what it needs, one family,
:class:`LoopGuards`, through which every NLP, the start point and the back-off reach them.

:class:`HeuristicGuards` (the family in use):

* stability: alpha K_P,i >= f m^* K_I,i (f = ``stability_factor``, default 2). With f = 1 this
  is the certificate's own smooth *necessary* joint condition
  (:func:`elgain_opt.certify.regulation.joint_condition` at decay rate 0: the Routh-Hurwitz
  condition of m^* s^3 + alpha s^2 + alpha K_P s + alpha K_I); f = 2 keeps room for what the
  sufficient proof also needs (K_P = 50, K_I = 400, alpha = 34 diverges on the paper's arm).
* sampling: alpha dt <= m_* sin(pi / (2 (2D + 1))) with D whole periods of delay (the
  velocity loop of the zero-order-hold controller, M (qd_{k+1} - qd_k) = -alpha dt qd_{k-D},
  has the characteristic polynomial z^{D+1} - z^D + a, a = alpha dt / M, which is Schur stable
  iff a < 2 sin(pi / (2 (2D + 1))): a < 2 without delay, a < 1 with one sample; half of that is
  kept -- without delay exactly the certificate's own requirement alpha dt < m_*). With one
  scalar alpha for all joints, the lightest mode of M limits it.

A smooth *sufficient* form of the certificate would replace them; the certificate does not
offer one yet (:func:`~elgain_opt.certify.regulation.joint_condition` is necessary only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import casadi as ca
import numpy as np

from .constraints import ConstraintKind

if TYPE_CHECKING:
    from .nlp import GainVariables

__all__ = ["HeuristicGuards", "LoopGuards"]


class LoopGuards(Protocol):
    """A family of closed-loop constraints on (K_P, K_I, alpha)."""

    def add_to(self, gv: GainVariables) -> None:
        """Add the family's constraints to an NLP over the log gains."""

    def alpha_max(self) -> float:
        """The largest alpha the family allows whatever K_P, K_I (inf if none)."""

    def alpha_max_name(self) -> str:
        """What caps alpha at :meth:`alpha_max` (names the bound in the active set)."""

    def ki_cap(self, alpha: float, kp: np.ndarray) -> np.ndarray:
        """The largest K_I,i the family allows at alpha and K_P (for starts and back-off)."""

    def describe(self) -> dict[str, Any]:
        """What the family imposes, for the report."""


@dataclass(frozen=True)
class HeuristicGuards:
    """The two guards of the module docstring (heuristic: backed by tests, not by a proof).

    Attributes
    ----------
    stability_factor : float
        f of alpha K_P,i >= f m^* K_I,i.
    m_lo, m_hi : float
        m_*, m^* of (3.3).
    period : float
        Controller period dt [s].
    delay_samples : int
        Whole periods D between measurement and applied torque.
    """

    stability_factor: float
    m_lo: float
    m_hi: float
    period: float
    delay_samples: int = 0

    def add_to(self, gv: GainVariables) -> None:
        f = self.stability_factor
        for i in range(gv.n):
            gv.g.add(f"stability guard joint {i}: alpha K_P >= {f:g} m^* K_I",
                     ConstraintKind.STABILITY_GUARD,
                     ca.log(gv.alpha) + gv.u[i] - gv.v[i],
                     lb=math.log(f * self.m_hi), joint=i)

    @property
    def delay_factor(self) -> float:
        """sin(pi / (2 (2D + 1))): 1 without delay, 1/2 with one sample."""
        return math.sin(math.pi / (2 * (2 * self.delay_samples + 1)))

    def alpha_max(self) -> float:
        return self.m_lo * self.delay_factor / self.period

    def alpha_max_name(self) -> str:
        delay = (f" sin(pi / (2 (2 D + 1))) with D = {self.delay_samples} samples of delay"
                 if self.delay_samples else "")
        return (f"sampling guard: alpha dt <= m_*{delay} (alpha <= {self.alpha_max():.4g} with "
                f"m_* = {self.m_lo:.4g}, dt = {self.period:g} s)")

    def ki_cap(self, alpha: float, kp: np.ndarray) -> np.ndarray:
        return alpha * np.asarray(kp, dtype=float) / (self.stability_factor * self.m_hi)

    def describe(self) -> dict[str, Any]:
        return {"stability_factor": self.stability_factor,
                "alpha_max_sampling": self.alpha_max(), "delay_samples": self.delay_samples}
