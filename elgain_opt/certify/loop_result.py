"""What the closed-loop certificate returns: :class:`Status`, :class:`ClosedLoopBounds` and
:class:`ClosedLoopResult`.

The certificate itself, and the proof behind the bounds, are in
:mod:`elgain_opt.certify.closed_loop`: "the module docstring" below is that module's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from .regulation import RegulationTest, RegulationWitness

__all__ = ["ClosedLoopBounds", "ClosedLoopResult", "Status"]


class Status(StrEnum):
    """Outcome of the closed-loop certificate."""

    PROVED = "proved"
    NOT_PROVED = "not_proved"
    DISPROVED = "disproved"


@dataclass(frozen=True)
class ClosedLoopBounds:
    """A priori bounds per joint (sup over every run of the reference and disturbance class).

    ``eps`` bounds the controller's integrator state (see the module docstring on sampling).
    """

    eps: tuple[float, ...]
    e: tuple[float, ...]
    edot: tuple[float, ...]
    tau: tuple[float, ...]

    @property
    def x_inf(self) -> float:
        return max(*self.eps, *self.e, *self.edot)

    def to_dict(self) -> dict[str, Any]:
        return {"eps": list(self.eps), "e": list(self.e), "edot": list(self.edot),
                "tau": list(self.tau), "x_inf": self.x_inf}


@dataclass(frozen=True)
class ClosedLoopResult:
    """What :func:`closed_loop_certificate` established.

    Attributes
    ----------
    status : Status
        ``proved`` (bounds below hold), ``not_proved`` (``failed`` names the inequality and
        ``failed_by`` how much it missed) or ``disproved`` (``witness``: regulation at q* is
        unstable, so no certificate covering it exists).
    method : str
        ``"vertex"``, ``"decoupled"`` or ``"regulation"`` (disproved by the necessary test).
    bounds : ClosedLoopBounds or None
        A priori bounds (proved only).
    region : dict or None
        The invariant region: level c, lambda, the region's (E_v, E_e, H) and box.
    margins : dict
        Slack of each checked inequality (positive: holds).
    exact_verified : bool
        Every inequality of the proof re-checked in rational arithmetic.
    regulation : RegulationTest or None
        The necessary test (always run first).
    assumptions : dict
        Reference bounds, disturbance bound, dt, noise bound, model constants used.
    timings : dict
        Seconds per step.
    """

    status: Status
    method: str
    bounds: ClosedLoopBounds | None
    region: dict[str, Any] | None
    margins: dict[str, float]
    exact_verified: bool
    failed: str = ""
    failed_by: float | None = None
    witness: RegulationWitness | None = None
    regulation: RegulationTest | None = None
    assumptions: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        return self.status is Status.PROVED

    def to_dict(self) -> dict[str, Any]:
        b = self.bounds
        return {
            "status": self.status.value, "method": self.method,
            "witness": None if self.witness is None else self.witness.to_dict(),
            "region": self.region,
            "x_inf_bound": None if b is None else b.x_inf,
            "eps_bound": None if b is None else list(b.eps),
            "e_bound": None if b is None else list(b.e),
            "edot_bound": None if b is None else list(b.edot),
            "tau_bound": None if b is None else list(b.tau),
            "margins": self.margins, "exact_verified": self.exact_verified,
            "failed": self.failed, "failed_by": self.failed_by,
            "regulation": None if self.regulation is None else self.regulation.to_dict(),
            "assumptions": self.assumptions, "timings": self.timings,
        }

    def summary(self) -> str:
        head = f"closed loop: {self.status.value.upper()} ({self.method})"
        if self.status is Status.DISPROVED and self.witness is not None:
            w = self.witness
            return (f"{head}: regulation at q* = ({', '.join(f'{v:.4g}' for v in w.q)}) is "
                    f"unstable, eigenvalue {w.eigenvalue.real:+.4g} {w.eigenvalue.imag:+.4g}j "
                    f"({w.rhp_roots} roots with Re > 0, {'exact' if w.exact else 'floating M'})")
        if self.status is Status.NOT_PROVED:
            by = "" if self.failed_by is None else f" (by {self.failed_by:.3g})"
            return f"{head}: {self.failed}{by}"
        b = self.bounds
        return (f"{head}: a priori ||x||_inf <= {b.x_inf:.4g} (eps {max(b.eps):.4g}, e "
                f"{max(b.e):.4g}, edot {max(b.edot):.4g}), ||tau||_inf <= {max(b.tau):.4g}; "
                f"exact re-check {'passed' if self.exact_verified else 'FAILED'}")
