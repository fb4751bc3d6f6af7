"""How designs are validated: the horizon, the number of runs, the seeds (disjoint from the
seeds any design optimises on) and the confidence of the statement about the runs.

Kept apart from :mod:`elgain_opt.design.validation` because the problem itself depends on it:
the validation horizon T_v is also the horizon over which the torque model states its limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ValidationError

__all__ = ["DESIGN_SEED_OFFSET", "ValidationPlan", "design_seeds"]

#: Design runs (``tracking``) use seeds from here on, validation runs seeds below it.
DESIGN_SEED_OFFSET = 100_000


@dataclass(frozen=True)
class ValidationPlan:
    """How designs are validated.

    Attributes
    ----------
    horizon_factor : float
        T_v = horizon_factor x the spec's duration (>= 1; default 2).
    runs : int
        Runs of the scenario set (each scenario with a fresh noise seed).
    confidence : float
        Confidence of the statistical statement about the runs (Clopper-Pearson).
    first_seed : int or None
        Seed of the first run (default: the spec's noise seed + 1); runs take consecutive
        seeds.
    """

    horizon_factor: float = 2.0
    runs: int = 20
    confidence: float = 0.95
    first_seed: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.horizon_factor) and self.horizon_factor >= 1):
            raise ValidationError("validation.horizon_factor", "a number >= 1 (T_v = factor x "
                                  "duration)", self.horizon_factor)
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or \
                not 1 <= self.runs < DESIGN_SEED_OFFSET // 2:
            raise ValidationError("validation.runs", f"a whole number in [1, "
                                  f"{DESIGN_SEED_OFFSET // 2})", self.runs)
        if not 0.5 <= self.confidence < 1:
            raise ValidationError("validation.confidence", "a probability in [0.5, 1)",
                                  self.confidence)
        if self.first_seed is not None and (
                isinstance(self.first_seed, bool) or not isinstance(self.first_seed, int)
                or not 0 <= self.first_seed < DESIGN_SEED_OFFSET // 2):
            raise ValidationError("validation_seed", f"a whole number in [0, "
                                  f"{DESIGN_SEED_OFFSET // 2})", self.first_seed)

    def horizon(self, duration: float, dt: float) -> float:
        """T_v: ``horizon_factor`` x duration, rounded up to whole controller periods."""
        return math.ceil(self.horizon_factor * duration / dt - 1e-9) * dt

    def seeds(self, noise_seed: int) -> tuple[int, ...]:
        first = noise_seed + 1 if self.first_seed is None else self.first_seed
        return tuple(range(first, first + self.runs))


def design_seeds(noise_seed: int, count: int) -> tuple[int, ...]:
    """Seeds a design may optimise on: the spec's seed, then seeds no validation run uses."""
    return (noise_seed, *(DESIGN_SEED_OFFSET + noise_seed + j for j in range(1, count)))
