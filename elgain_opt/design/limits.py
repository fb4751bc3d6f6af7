"""The actuator limits of a specification as values with a kind, and their checks.

A spec limits the commanded torque |tau_i| and its change per controller period |Delta tau_i|
of every joint ([spec.limits]); a joint without a finite limit has none. :class:`Limit` names
one (kind, joint, value); :func:`check_limits` judges the peaks of one run or of a stack of
runs (:class:`~elgain_opt.simulate.peaks.Peaks`) against all of them. A run whose peaks are not
finite (a diverging loop) meets no limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from ..simulate.peaks import PeakKind, Peaks

__all__ = ["Limit", "LimitKind", "check_limits", "spec_limits"]


class LimitKind(Enum):
    """A kind of actuator limit: its spec key and the peak it bounds."""

    TORQUE = ("torque", PeakKind.TAU)
    TORQUE_RATE = ("torque_rate", PeakKind.DTAU)

    def __init__(self, key: str, peak: PeakKind):
        self.key = key
        self.peak = peak


@dataclass(frozen=True)
class Limit:
    """One finite limit: ``spec.limits.<kind>[joint] = value``."""

    kind: LimitKind
    joint: int
    value: float

    @property
    def name(self) -> str:
        return f"spec.limits.{self.kind.key}[{self.joint}]"


def spec_limits(torque: Sequence[float], torque_rate: Sequence[float]) -> tuple[Limit, ...]:
    """The finite limits of per-joint torque and torque-rate lists."""
    out = []
    for kind, values in ((LimitKind.TORQUE, torque), (LimitKind.TORQUE_RATE, torque_rate)):
        out += [Limit(kind, i, float(v)) for i, v in enumerate(values) if math.isfinite(v)]
    return tuple(out)


def check_limits(peaks: Peaks, limits: Sequence[Limit]) -> np.ndarray:
    """``met[..., k]``: whether the peaks (one run, or a stack) respect ``limits[k]``."""
    cols = [peaks.joint(lim.kind.peak)[..., lim.joint] <= lim.value for lim in limits]
    if not cols:
        return np.ones((*np.shape(peaks.x_inf), 0), dtype=bool)
    return np.stack(cols, axis=-1)
