"""The peaks a simulation horizon returns, as named values instead of offsets into a vector.

A horizon's ``peaks`` output is one vector (per run): the sup over time of |eps_i|, |e_i|,
|edot_i|, |tau_i| and |tau_i(t_{k+1}) - tau_i(t_k)| per joint, and for the model-free PID the
sup of |w|_inf, |w|_2, |w_eff|_inf and |w_eff|_2 of (4.3). :class:`PeakLayout` says where each
:class:`PeakKind` sits; :class:`Peaks` holds them by name, for one run (arrays of shape (n,) and
floats) or for many (leading run axis), so Monte Carlo studies and single runs read them alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

__all__ = ["PeakKind", "PeakLayout", "Peaks"]


class PeakKind(Enum):
    """One quantity of a horizon's ``peaks``; ``per_joint`` kinds have n entries."""

    EPS = ("eps", True)
    E = ("e", True)
    EDOT = ("edot", True)
    TAU = ("tau", True)
    DTAU = ("dtau", True)
    W_INF = ("w_inf", False)
    W_2 = ("w_2", False)
    W_EFF_INF = ("w_eff_inf", False)
    W_EFF_2 = ("w_eff_2", False)

    def __init__(self, label: str, per_joint: bool):
        self.label = label
        self.per_joint = per_joint


_JOINT_KINDS = tuple(k for k in PeakKind if k.per_joint)
_W_KINDS = tuple(k for k in PeakKind if not k.per_joint)


@dataclass(frozen=True)
class PeakLayout:
    """Where each kind sits in the ``peaks`` vector of a horizon with n joints."""

    n: int
    with_w: bool

    @property
    def kinds(self) -> tuple[PeakKind, ...]:
        return _JOINT_KINDS + (_W_KINDS if self.with_w else ())

    @property
    def size(self) -> int:
        return len(_JOINT_KINDS) * self.n + (len(_W_KINDS) if self.with_w else 0)

    def slice(self, kind: PeakKind) -> slice:
        """The entries of ``kind`` (a slice of n entries, or of one for the w norms)."""
        if kind.per_joint:
            i = _JOINT_KINDS.index(kind)
            return slice(i * self.n, (i + 1) * self.n)
        if not self.with_w:
            raise KeyError(f"{kind.label}: this horizon has no w (not the model-free PID)")
        i = len(_JOINT_KINDS) * self.n + _W_KINDS.index(kind)
        return slice(i, i + 1)

    def labels(self) -> tuple[str, ...]:
        """One label per entry: ``eps[0]``, ..., ``w_eff_2``."""
        out: list[str] = []
        for kind in self.kinds:
            out += ([f"{kind.label}[{i}]" for i in range(self.n)] if kind.per_joint
                    else [kind.label])
        return tuple(out)


@dataclass(frozen=True, eq=False)
class Peaks:
    """Peaks of one run (per-joint arrays (n,), floats) or of many (leading run axis).

    Attributes
    ----------
    eps, e, edot, tau, dtau : numpy.ndarray
        sup_t |.| per joint; ``tau`` and ``dtau`` of the commanded torque.
    w_inf, w_2, w_eff_inf, w_eff_2 : numpy.ndarray or float or None
        sup_t of |w|_inf, |w|_2, |w_eff|_inf, |w_eff|_2 (None without w).
    """

    eps: np.ndarray
    e: np.ndarray
    edot: np.ndarray
    tau: np.ndarray
    dtau: np.ndarray
    w_inf: Any = None
    w_2: Any = None
    w_eff_inf: Any = None
    w_eff_2: Any = None

    @classmethod
    def from_vector(cls, values: Any, layout: PeakLayout) -> Peaks:
        """Read a ``peaks`` vector (k,) or a stack of them (runs, k)."""
        arr = np.asarray(values, dtype=float)
        if arr.shape[-1] != layout.size:
            raise ValueError(f"peaks of {arr.shape[-1]} entries for a layout of {layout.size}")
        single = arr.ndim == 1

        def get(kind: PeakKind) -> Any:
            part = arr[..., layout.slice(kind)]
            if kind.per_joint:
                return part.copy()
            return float(part[0]) if single else part[..., 0].copy()

        kw = {k.name.lower(): get(k) for k in layout.kinds}
        return cls(**kw)

    @property
    def n(self) -> int:
        return int(np.shape(self.eps)[-1])

    @property
    def with_w(self) -> bool:
        return self.w_inf is not None

    @property
    def x_inf(self) -> Any:
        """||x||_inf = max over joints of eps, e, edot (per run)."""
        return np.maximum.reduce([self.eps.max(axis=-1), self.e.max(axis=-1),
                                  self.edot.max(axis=-1)])

    def joint(self, kind: PeakKind) -> np.ndarray:
        """The per-joint array of a kind."""
        return getattr(self, kind.name.lower())

    def run(self, i: int) -> Peaks:
        """The peaks of run ``i`` of a stack."""
        def pick(v: Any) -> Any:
            if v is None:
                return None
            return v[i].copy() if np.ndim(v) > 1 else float(v[i])

        return Peaks(**{k.name.lower(): pick(getattr(self, k.name.lower())) for k in PeakKind})

    def metrics(self) -> dict[str, float | None]:
        """The headline numbers of one run (the keys of ``SimulationResult.metrics``)."""
        def f(v: Any) -> float | None:
            return None if v is None else float(v)

        return {"x_inf": float(self.x_inf), "eps_inf": float(self.eps.max()),
                "e_inf": float(self.e.max()), "edot_inf": float(self.edot.max()),
                "tau_inf": float(self.tau.max()), "dtau_inf": float(self.dtau.max()),
                "w_inf": f(self.w_inf), "w_eff_inf": f(self.w_eff_inf), "w_sup2": f(self.w_2),
                "w_eff_sup2": f(self.w_eff_2)}

    def per_joint(self) -> dict[str, list[float]]:
        """The per-joint sups of one run, as lists (``SimulationResult.per_joint``)."""
        return {k.label: self.joint(k).tolist() for k in _JOINT_KINDS}
