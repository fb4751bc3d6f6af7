"""Gains of the model-free PID law (4.1)-(4.2): diagonal K_P, K_I and alpha = alpha0 + alpha1.

    tau = alpha (K_I eps + K_P e + edot) = alpha h,     eps' = e,     e = q_d - q.

:class:`PIDGains` validates at construction everything Section 4 assumes: K_P and K_I diagonal
and positive definite, K_P^2 > 2 K_I joint by joint (the condition stated with (4.2), which makes
eta of (4.20) positive), alpha0 > 0 and alpha1 > 0 (Theorem 2's split of alpha). The strict
inequality K_P,i^2 > 2 K_I,i is decided in exact rational arithmetic, so gains that pass here
never fail it by rounding later.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, NamedTuple

import numpy as np

from .errors import Problems, ValidationError

__all__ = ["PIDGains", "StandardPID"]


class StandardPID(NamedTuple):
    """The same law in the usual parallel form tau_i = p_i e_i + i_i eps_i + d_i edot_i.

    From (4.2): p = alpha K_P, i = alpha K_I, d = alpha (one entry per joint).
    """

    p: np.ndarray
    i: np.ndarray
    d: np.ndarray


def _number(value: Any, field: str, problems: Problems) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        problems.add(field, "a finite positive number", value)
        return None
    if not math.isfinite(x):
        problems.add(field, "a finite positive number", value)
        return None
    if x <= 0:
        problems.add(field, "a positive number", value)
        return None
    return x


def _diagonal(value: Any, field: str, problems: Problems) -> tuple[np.ndarray | None, bool]:
    """A vector, a square diagonal matrix or a scalar as a 1-D float array; and "was scalar"."""
    scalar = False
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        problems.add(field, "a vector of numbers or a diagonal matrix", value)
        return None, False
    if arr.ndim == 0:
        arr = arr.reshape(1).copy()
        scalar = True
    elif arr.ndim == 2:
        if arr.shape[0] != arr.shape[1]:
            problems.add(field, "a vector or a square diagonal matrix",
                         f"a {arr.shape[0]}x{arr.shape[1]} matrix")
            return None, False
        off = arr - np.diag(np.diag(arr))
        if np.any(off != 0) or not np.all(np.isfinite(off)):
            i, j = np.argwhere((off != 0) | ~np.isfinite(off))[0]
            problems.add(field, "a diagonal matrix (the law (4.2) needs diagonal gains)",
                         f"nonzero off-diagonal entry {float(arr[i, j])!r} at [{i}, {j}]")
            return None, False
        arr = np.diag(arr).copy()
    elif arr.ndim != 1:
        problems.add(field, "a vector or a square diagonal matrix",
                     f"an array of shape {arr.shape}")
        return None, False
    if arr.size == 0:
        problems.add(field, "at least one joint", "an empty list")
        return None, False
    ok = True
    for i, x in enumerate(arr):
        if not math.isfinite(x):
            problems.add(f"{field}[{i}]", "a finite positive number", float(x))
            ok = False
        elif x <= 0:
            problems.add(f"{field}[{i}]", "a positive number (K_P, K_I positive definite)",
                         float(x))
            ok = False
    return (arr if ok else None), scalar


@dataclass(frozen=True, eq=False)
class PIDGains:
    """Diagonal gains K_P, K_I and alpha = alpha0 + alpha1 of the PID law (4.2).

    Parameters
    ----------
    kp, ki : array_like
        Diagonals of K_P and K_I: vectors of length n, or n x n matrices that must be
        diagonal; a scalar is broadcast to the other's length.
    alpha0 : float
        The lower bound of alpha in Theorem 2 (alpha0 > 0); it sets the disturbance
        attenuation through h^T w <= alpha0/2 |h|^2 + 1/(2 alpha0) |w|^2 (4.23).
    alpha1 : float
        The rest of alpha (alpha1 > 0).

    Raises
    ------
    ValidationError
        Naming every offending field (``kp[1]``, ``alpha0``, ...) at once; K_P,i^2 <= 2 K_I,i
        is reported for the joint i that fails it.

    Examples
    --------
    >>> g = PIDGains([15, 15], [15, 15], alpha0=2, alpha1=32)
    >>> g.n, g.alpha
    (2, 34.0)
    >>> g.standard_pid().p.tolist()
    [510.0, 510.0]
    """

    kp: np.ndarray
    ki: np.ndarray
    alpha0: float
    alpha1: float

    def __post_init__(self) -> None:
        problems = Problems()
        kp, kp_scalar = _diagonal(self.kp, "kp", problems)
        ki, ki_scalar = _diagonal(self.ki, "ki", problems)
        a0 = _number(self.alpha0, "alpha0", problems)
        a1 = _number(self.alpha1, "alpha1", problems)
        if kp is not None and ki is not None:
            if kp_scalar and not ki_scalar:
                kp = np.full(ki.size, kp[0])
            elif ki_scalar and not kp_scalar:
                ki = np.full(kp.size, ki[0])
            if kp.size != ki.size:
                problems.add("ki", f"{kp.size} entries, one per joint like kp",
                             f"{ki.size} entries")
            else:
                for i, (p, k) in enumerate(zip(kp, ki, strict=True)):
                    # Exact rationals: the strict inequality must not be decided by rounding.
                    if Fraction(float(p)) ** 2 <= 2 * Fraction(float(k)):
                        problems.add(
                            f"kp[{i}], ki[{i}]",
                            f"K_P^2 > 2 K_I at joint {i + 1} (condition of (4.2))",
                            f"kp^2 = {p * p:.6g} <= 2 ki = {2 * k:.6g}",
                            hint=f"raise kp[{i}] above {math.sqrt(2 * k):.6g} or lower ki[{i}]",
                        )
        problems.raise_if_any()
        # Reaching here means every field parsed (any None was recorded as a problem above).
        kp.setflags(write=False)  # type: ignore[union-attr]
        ki.setflags(write=False)  # type: ignore[union-attr]
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "ki", ki)
        object.__setattr__(self, "alpha0", a0)
        object.__setattr__(self, "alpha1", a1)

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.kp.size)

    @property
    def alpha(self) -> float:
        """alpha = alpha0 + alpha1, the common weight of (4.2)."""
        return self.alpha0 + self.alpha1

    def standard_pid(self) -> StandardPID:
        """Per-joint parallel-form gains p = alpha K_P, i = alpha K_I, d = alpha."""
        a = self.alpha
        return StandardPID(a * self.kp, a * self.ki, np.full(self.n, a))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready form; :meth:`from_dict` reads it back."""
        return {"kp": self.kp.tolist(), "ki": self.ki.tolist(), "alpha0": self.alpha0,
                "alpha1": self.alpha1, "alpha": self.alpha}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PIDGains:
        """Gains from a mapping with keys ``kp``, ``ki``, ``alpha0``, ``alpha1`` (``alpha``
        optional, checked against alpha0 + alpha1)."""
        if not isinstance(data, Mapping):
            raise ValidationError("gains", "a mapping with kp, ki, alpha0, alpha1", data)
        required = ("kp", "ki", "alpha0", "alpha1")
        missing = [k for k in required if k not in data]
        if missing:
            raise ValidationError("gains", f"keys {', '.join(required)}",
                                  f"missing {', '.join(missing)}")
        extra = sorted(set(data) - {*required, "alpha"})
        if extra:
            raise ValidationError("gains", f"only keys {', '.join(required)} (and alpha)",
                                  f"unknown {', '.join(map(str, extra))}")
        gains = cls(data["kp"], data["ki"], data["alpha0"], data["alpha1"])
        if "alpha" in data:
            try:
                alpha = float(data["alpha"])
            except (TypeError, ValueError):
                alpha = math.nan
            if not math.isclose(alpha, gains.alpha, rel_tol=1e-12, abs_tol=0.0):
                raise ValidationError("alpha", f"alpha0 + alpha1 = {gains.alpha!r}", data["alpha"])
        return gains

    def _key(self) -> tuple:
        return (tuple(self.kp.tolist()), tuple(self.ki.tolist()), self.alpha0, self.alpha1)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PIDGains) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (f"PIDGains(kp={self.kp.tolist()}, ki={self.ki.tolist()}, "
                f"alpha0={self.alpha0!r}, alpha1={self.alpha1!r})")
