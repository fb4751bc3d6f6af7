"""The limits and targets of a specification as values with a kind, and their checks.

A spec limits the commanded torque |tau_i| and its change per controller period |Delta tau_i|
of every joint ([spec.limits]); a joint without a finite limit has none. :class:`Limit` names
one (kind, joint, value); :func:`check_limits` judges the peaks of one run or of a stack of
runs (:class:`~elgain_opt.simulate.peaks.Peaks`) against all of them. A run whose peaks are not
finite (a diverging loop) meets no limit. ``[spec.targets]`` values (what the user hopes for:
a design that misses one is reported as such) are checked alike; :class:`LimitCheck` is one
limit or target judged on the validation, with the scenario of its worst run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from ..simulate.peaks import PeakKind, Peaks

__all__ = ["Limit", "LimitCheck", "LimitKind", "check_limits", "spec_limits"]


class LimitKind(Enum):
    """A kind of limit: its spec key and the peak it bounds (None: a target's metric)."""

    TORQUE = ("torque", PeakKind.TAU)
    TORQUE_RATE = ("torque_rate", PeakKind.DTAU)
    #: A [spec.targets] value (e.g. x_inf): the design reports whether it is reached.
    TARGET = ("target", None)

    def __init__(self, key: str, peak: PeakKind | None):
        self.key = key
        self.peak = peak

    @property
    def is_actuator_limit(self) -> bool:
        """Torque and torque-rate limits: no design may break them."""
        return self is not LimitKind.TARGET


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


@dataclass(frozen=True)
class LimitCheck:
    """One limit or target judged on the validation (the worst run).

    Attributes
    ----------
    kind : LimitKind
    value, limit : float
        The measured peak and the allowed one.
    joint : int or None
        The joint (0-based) of a torque or torque-rate limit.
    metric : str
        The target's key (``"x_inf"``, ``"e_inf"``) for targets; empty otherwise.
    scenario : str
        The validation scenario the value comes from (the worst one), if any.
    """

    kind: LimitKind
    value: float
    limit: float
    joint: int | None = None
    metric: str = ""
    scenario: str = ""

    @property
    def name(self) -> str:
        """The spec field: ``spec.limits.torque[0]``, ``spec.targets.x_inf``."""
        if self.kind is LimitKind.TARGET:
            return f"spec.targets.{self.metric}"
        return f"spec.limits.{self.kind.key}[{self.joint}]"

    @property
    def met(self) -> bool:
        return bool(self.value <= self.limit)

    @property
    def ratio(self) -> float:
        return self.value / self.limit

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "value": self.value, "limit": self.limit,
               "ratio": self.ratio, "met": self.met}
        if self.scenario:
            out["scenario"] = self.scenario
        return out
