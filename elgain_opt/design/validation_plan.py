"""How designs are validated: the horizon, the number of runs, the seeds (disjoint from the
seeds any design optimises on) and the confidence of the statement about the runs.

Kept apart from :mod:`elgain_opt.design.validation` because the problem itself depends on it:
the validation horizon T_v is also the horizon over which the torque model states its limits.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from ..errors import ValidationError

__all__ = ["DESIGN_SEED_OFFSET", "MIN_RUNS", "ValidationPlan", "design_seeds"]

#: Design runs (``tracking``) use seeds from here on, validation runs seeds below it.
DESIGN_SEED_OFFSET = 100_000


#: Validation runs of a design when [spec.validation] gives no ``runs``: at least this many
#: (and at least one per plant of the scenario set).
MIN_RUNS = 20


@dataclass(frozen=True)
class ValidationPlan:
    """How designs are validated (from [spec.validation], design options on top).

    Attributes
    ----------
    horizon_factor : float
        T_v = horizon_factor x the spec's duration (>= 1; default 2).
    runs : int or None
        Runs of the scenario set (each with a fresh noise seed); None: max(20, plants).
    confidence : float
        Confidence of the statistical statement about the runs (Clopper-Pearson).
    first_seed : int or None
        Noise seed of the first run, the runs taking consecutive seeds (default: the scenario
        set's fresh seeds).
    """

    horizon_factor: float = 2.0
    runs: int | None = None
    confidence: float = 0.95
    first_seed: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.horizon_factor) and self.horizon_factor >= 1):
            raise ValidationError("validation.horizon_factor", "a number >= 1 (T_v = factor x "
                                  "duration)", self.horizon_factor)
        if self.runs is not None and (isinstance(self.runs, bool)
                                      or not isinstance(self.runs, int) or self.runs < 1):
            raise ValidationError("validation.runs", "a whole number >= 1", self.runs)
        if not 0.5 <= self.confidence < 1:
            raise ValidationError("validation.confidence", "a probability in [0.5, 1)",
                                  self.confidence)
        if self.first_seed is not None and (
                isinstance(self.first_seed, bool) or not isinstance(self.first_seed, int)
                or not 0 <= self.first_seed < DESIGN_SEED_OFFSET // 2):
            raise ValidationError("validation_seed", f"a whole number in [0, "
                                  f"{DESIGN_SEED_OFFSET // 2})", self.first_seed)

    @classmethod
    def from_spec(cls, spec: Any, first_seed: int | None = None) -> ValidationPlan:
        """The plan of a spec's [spec.validation]."""
        v = spec.validation
        return cls(v.horizon_factor, v.runs, v.confidence, first_seed)

    def run_count(self, plants: int) -> int:
        """How many validation runs a set of ``plants`` plants gets."""
        return self.runs if self.runs is not None else max(MIN_RUNS, plants)

    def horizon(self, duration: float, dt: float) -> float:
        """T_v: ``horizon_factor`` x duration, rounded up to whole controller periods."""
        return math.ceil(self.horizon_factor * duration / dt - 1e-9) * dt


def design_seeds(noise_seed: int, count: int, avoid: Iterable[int] = ()) -> tuple[int, ...]:
    """Seeds a design may optimise on: the spec's seed, then seeds from
    :data:`DESIGN_SEED_OFFSET` on, none of them in ``avoid`` (the validation seeds)."""
    taken = set(avoid)
    out: list[int] = []
    candidate = noise_seed
    while len(out) < count:
        if candidate not in taken:
            out.append(candidate)
        candidate = DESIGN_SEED_OFFSET + noise_seed + len(out) if candidate == noise_seed \
            else candidate + 1
    return tuple(out)
