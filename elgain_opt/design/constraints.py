"""What a design's constraints are, and which of them bind at the solution.

Every constraint of the design NLPs carries a :class:`ConstraintKind`; the report lists the
binding ones as :class:`ActiveConstraint` records (frozen), so code that asks "which limit
binds?" tests a kind, never a prefix of a name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

__all__ = ["ActiveConstraint", "ConstraintKind", "Side"]


class ConstraintKind(Enum):
    """The families of constraints of the design NLPs (the value is the report's label)."""

    #: K_P,i^2 >= (2 + margin) K_I,i, the gain condition of (4.2) with room.
    GAIN_CONDITION = "gain condition (4.2)"
    #: alpha K_P,i >= f m^* K_I,i (a guard the paper does not state; see guards).
    STABILITY_GUARD = "stability guard"
    #: alpha dt <= m_* (the fastest joint mode slow against the controller period).
    SAMPLING_GUARD = "sampling guard"
    #: A torque or torque-rate limit through the torque model (noise at the design confidence).
    TORQUE_MODEL = "torque model"
    #: Epigraph rows of an objective (lambda_min(T), the level-set bound).
    EPIGRAPH = "epigraph"
    #: A bound of the spec's gain search box.
    GAIN_BOX = "gain box"
    #: A torque limit on the simulated runs the tracking objective optimises.
    SIMULATED_TORQUE = "simulated torque"
    #: A torque-rate limit on those runs.
    SIMULATED_TORQUE_RATE = "simulated torque rate"
    #: A limit the validation runs reach within 5 % (reported, not imposed).
    VALIDATION = "validation run (within 5%)"
    #: alpha capped where an earlier stage's validation runs broke a limit (the torque model
    #: was optimistic there): ``tracking`` does not go back above it.
    VALIDATION_CAP = "validation back-off cap"
    #: K_I,i kept at least the ``paper`` start's in ``tracking``: the closed-loop proof shifts
    #: the integrator by (alpha K_I)^{-1} ID(t), which grows as K_I falls, and fails beyond.
    PROOF_GUARD = "proof guard"


class Side(Enum):
    """Which bound of a constraint binds."""

    UPPER = "upper"
    LOWER = "lower"


@dataclass(frozen=True)
class ActiveConstraint:
    """A constraint that binds at the solution.

    Attributes
    ----------
    name : str
        What it is, in the spec's field names where it comes from the spec.
    kind : ConstraintKind
    side : Side or None
        The binding bound (None for reported-only records).
    multiplier : float or None
        IPOPT's Lagrange multiplier, where the NLP gives one.
    value, limit : float or None
        The constrained quantity at the solution and its bound, in the spec's units.
    median : float or None
        Torque-model records: the median predicted peak.
    meaning : str
        What ``value`` is, in words.
    joint : int or None
        The joint (0-based) the constraint belongs to, if any.
    """

    name: str
    kind: ConstraintKind
    side: Side | None = None
    multiplier: float | None = None
    value: float | None = None
    limit: float | None = None
    median: float | None = None
    meaning: str = ""
    joint: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``name``, ``kind`` and the fields that are set."""
        out: dict[str, Any] = {"name": self.name, "kind": self.kind.value}
        if self.side is not None:
            out["side"] = self.side.value
        if self.multiplier is not None:
            out["multiplier"] = self.multiplier
        for key in ("value", "limit", "median"):
            v = getattr(self, key)
            if v is not None:
                out[key] = float(v) if math.isfinite(v) else None
        if self.meaning:
            out["meaning"] = self.meaning
        return out
