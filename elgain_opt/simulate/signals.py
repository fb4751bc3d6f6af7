"""Signals of time for simulation: reference trajectories and disturbances.

A reference gives q_d(t), qd_d(t), qdd_d(t) exactly (no finite differences), both on numpy time
grids and as CasADi expressions (for the continuous-time closed loop). A disturbance d(t) does
the same for one signal. All are small immutable objects.

The paper's reference (Section 5) is periodic and piecewise:

    q_d1(t) = -sin(pi t / 2) / pi^2 + t / (2 pi)          0 <= t <= 4,
            =  sin(pi t / 2) / pi^2 - (t - 8) / (2 pi)    4 <= t <= 8,    period 8;
    q_d2(t) = -sin(pi t) / pi^2 + t / pi                  0 <= t <= 2,
            =  sin(pi t) / pi^2 - (t - 4) / pi            2 <= t <= 4,    period 4.

q_d, qd_d and qdd_d are continuous (qd_d and qdd_d vanish at every joint of the pieces), but the
jerk jumps there: qdd_d has kinks at t = 4k (joint 1) and t = 2k (joint 2). Integrators should
take steps that end on those instants; the controller period does (1 ms divides 2 s).
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
import sympy as sp

from ..errors import Problems, ValidationError
from ..model.identities import lambdify_numpy
from ..model.modelfile import parse_expression

__all__ = ["ExpressionReference", "ExpressionSignal", "PaperReference", "Reference", "Signal",
           "ZeroSignal", "expression_signal", "make_reference"]

T_SYMBOL = sp.Symbol("t", real=True)


class _Compiled:
    """Pickles without the compiled evaluators (closures), rebuilt on first use."""

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_compiled"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)


class Reference(ABC):
    """Interface of reference trajectories (q_d, qd_d, qdd_d as functions of t)."""

    n: int

    @abstractmethod
    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_d, qd_d, qdd_d at the times ``t`` (array of shape (N,)) -> three (N, n) arrays."""

    @abstractmethod
    def casadi(self, t: Any) -> tuple[Any, Any, Any]:
        """q_d, qd_d, qdd_d as CasADi column vectors of the scalar symbol ``t``."""

    def kinks(self, duration: float) -> np.ndarray:
        """Instants in [0, duration] where qdd_d is not smooth."""
        return np.array([])

    @abstractmethod
    def describe(self) -> str:
        """One line for reports."""


def _paper_piece(tau: Any, period: float, slope: float, freq: float, lib: Any):
    """One joint of the paper's reference at local time tau in [0, period)."""
    half = period / 2
    s, c = lib.sin(freq * tau), lib.cos(freq * tau)
    a = 1 / math.pi**2
    first = (-a * s + slope * tau, -a * freq * c + slope, a * freq**2 * s)
    second = (a * s - slope * (tau - period), a * freq * c - slope, -a * freq**2 * s)
    if lib is np:
        on_first = tau <= half
        return tuple(np.where(on_first, f, g) for f, g in zip(first, second, strict=True))
    return tuple(ca.if_else(tau <= half, f, g) for f, g in zip(first, second, strict=True))


@dataclass(frozen=True)
class PaperReference(Reference):
    """The periodic reference trajectories of the paper's Section 5 (two joints)."""

    n: int = 2

    # (period, slope, angular frequency) of joints 1 and 2
    _JOINTS = ((8.0, 1 / (2 * math.pi), math.pi / 2), (4.0, 1 / math.pi, math.pi))

    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        cols = [_paper_piece(np.mod(t, p), p, k, w, np) for p, k, w in self._JOINTS]
        return tuple(np.stack([c[i] for c in cols], axis=1) for i in range(3))

    def casadi(self, t: Any) -> tuple[Any, Any, Any]:
        cols = [_paper_piece(ca.fmod(t, p), p, k, w, ca) for p, k, w in self._JOINTS]
        return tuple(ca.vertcat(*[c[i] for c in cols]) for i in range(3))

    def kinks(self, duration: float) -> np.ndarray:
        return np.arange(2.0, duration + 1e-12, 2.0)

    def sympy_pieces(self, horizon: float | None = None
                     ) -> tuple[sp.Symbol, list[tuple[float, float, list[sp.Expr]]], bool]:
        """The exact pieces over one common period [0, 8] (for the closed-loop certificate)."""
        from ..model.robots import paper_reference_pieces

        return paper_reference_pieces()

    def describe(self) -> str:
        return "paper (Section 5): periodic q_d1 (period 8 s), q_d2 (period 4 s)"


_PAPER = PaperReference()


def _compile(exprs: Sequence[sp.Expr]):
    """numpy and CasADi evaluators of expressions in t (sharing one translation table)."""
    f_np = lambdify_numpy([T_SYMBOL], list(exprs))

    def numpy_eval(t: np.ndarray) -> np.ndarray:
        vals = f_np(t)
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), t.shape) for v in vals],
                        axis=1)

    built: list[ca.Function] = []

    def casadi_eval(t: Any) -> Any:
        if not built:  # translate on first use only
            from ..numeric.sx import to_sx  # numeric layer's translator (shared subexpressions)

            sym = ca.SX.sym("t")
            out = ca.vertcat(*to_sx(list(exprs), {T_SYMBOL: sym}))
            built.append(ca.Function("signal", [sym], [out]))
        return built[0](t)

    return numpy_eval, casadi_eval


def _parse_exprs(exprs: Sequence[Any], field: str) -> tuple[sp.Expr, ...]:
    if isinstance(exprs, (str, sp.Expr)) or not isinstance(exprs, Sequence):
        raise ValidationError(field, "a list of expressions in t, one per joint", exprs)
    out = []
    problems = Problems()
    for i, e in enumerate(exprs):
        try:
            ex = parse_expression(e, f"{field}[{i}]") if not isinstance(e, sp.Expr) else e
        except ValidationError as exc:
            problems.extend(exc)
            continue
        ex = ex.xreplace({s: T_SYMBOL for s in ex.free_symbols if s.name == "t"})
        extra = sorted(s.name for s in ex.free_symbols if s != T_SYMBOL)
        if extra:
            problems.add(f"{field}[{i}]", "an expression in t only",
                         f"{e} (unknown symbol(s) {', '.join(extra)})")
            continue
        out.append(ex)
    problems.raise_if_any()
    return tuple(out)


@dataclass(frozen=True)
class ExpressionReference(_Compiled, Reference):
    """A reference given by one expression in t per joint; derivatives are exact (SymPy).

    Parameters
    ----------
    exprs : sequence of str or sympy.Expr
        q_d,i(t), e.g. ``["0.5*sin(t)", "0.3*(1 - cos(2*t))"]``.
    """

    exprs: tuple[sp.Expr, ...]

    def __init__(self, exprs: Sequence[Any]):
        object.__setattr__(self, "exprs", _parse_exprs(exprs, "reference"))

    @property
    def n(self) -> int:  # type: ignore[override]
        return len(self.exprs)

    @cached_property
    def _compiled(self):
        d1 = [sp.diff(e, T_SYMBOL) for e in self.exprs]
        d2 = [sp.diff(e, T_SYMBOL) for e in d1]
        return _compile([*self.exprs, *d1, *d2])

    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        vals = self._compiled[0](t)
        n = self.n
        return vals[:, :n], vals[:, n:2 * n], vals[:, 2 * n:]

    def casadi(self, t: Any) -> tuple[Any, Any, Any]:
        out = self._compiled[1](t)
        n = self.n
        return out[:n], out[n:2 * n], out[2 * n:]

    def describe(self) -> str:
        return self._description

    @cached_property
    def _description(self) -> str:  # printing SymPy expressions: once per reference
        return "expressions: " + ", ".join(f"q_d{i + 1}(t) = {e}" for i, e in
                                           enumerate(self.exprs))

    def sympy_pieces(self, horizon: float | None = None
                     ) -> tuple[sp.Symbol, list[tuple[float, float, list[sp.Expr]]], bool]:
        """One piece on [0, horizon] (the closed-loop certificate then holds up to horizon)."""
        if horizon is None or not (math.isfinite(horizon) and horizon > 0):
            raise ValidationError("horizon", "a positive duration over which the expression "
                                  "reference is bounded", horizon)
        return T_SYMBOL, [(0.0, float(horizon), list(self.exprs))], False


class Signal(ABC):
    """Interface of a vector signal of time (disturbances)."""

    n: int

    @abstractmethod
    def evaluate(self, t: Any) -> np.ndarray:
        """The signal at the times ``t`` (N,) -> (N, n)."""

    @abstractmethod
    def casadi(self, t: Any) -> Any:
        """The signal as a CasADi column vector of the scalar ``t``."""

    @abstractmethod
    def describe(self) -> str:
        """One line for reports."""


@dataclass(frozen=True)
class ZeroSignal(Signal):
    """d(t) = 0."""

    n: int

    def evaluate(self, t: Any) -> np.ndarray:
        return np.zeros((np.atleast_1d(t).shape[0], self.n))

    def casadi(self, t: Any) -> Any:
        return ca.DM.zeros(self.n, 1)

    def describe(self) -> str:
        return "none"


@dataclass(frozen=True)
class ExpressionSignal(_Compiled, Signal):
    """A signal given by one expression in t per component, e.g. a disturbance torque."""

    exprs: tuple[sp.Expr, ...]

    def __init__(self, exprs: Sequence[Any], field: str = "disturbance"):
        object.__setattr__(self, "exprs", _parse_exprs(exprs, field))

    @property
    def n(self) -> int:  # type: ignore[override]
        return len(self.exprs)

    def evaluate(self, t: Any) -> np.ndarray:
        return self._compiled[0](np.atleast_1d(np.asarray(t, dtype=float)))

    def casadi(self, t: Any) -> Any:
        return self._compiled[1](t)

    @cached_property
    def _compiled(self):
        return _compile(self.exprs)

    def describe(self) -> str:
        return self._description

    @cached_property
    def _description(self) -> str:  # printing SymPy expressions: once per signal
        return ", ".join(f"d{i + 1}(t) = {e}" for i, e in enumerate(self.exprs))


def _text_key(spec: Any) -> tuple[str, ...] | None:
    """``spec`` as a hashable key when it is a list or tuple of expression strings."""
    if isinstance(spec, (list, tuple)) and all(isinstance(e, str) for e in spec):
        return tuple(spec)
    return None


# Parsing an expression string costs ~0.2 ms (SymPy's tokenizer); simulate() is called with the
# same strings over and over (a design's validation runs, a benchmark's repeats). The signals
# are immutable, so one object per distinct text serves every call (with its compiled
# evaluators and description); a text that does not parse raises and is not kept.
@functools.lru_cache(maxsize=128)
def _expression_reference(exprs: tuple[str, ...]) -> ExpressionReference:
    return ExpressionReference(exprs)


@functools.lru_cache(maxsize=128)
def _expression_signal(exprs: tuple[str, ...], field: str) -> ExpressionSignal:
    return ExpressionSignal(exprs, field)


def make_reference(spec: Any, n: int | None = None, field: str = "reference") -> Reference:
    """A reference from ``"paper"``, a list of expressions, or a Reference (passed through)."""
    if isinstance(spec, Reference):
        ref = spec
    elif isinstance(spec, str) and spec == "paper":
        ref = _PAPER
    elif isinstance(spec, str):
        raise ValidationError(field, '"paper" or a list of expressions in t', spec)
    else:
        key = _text_key(spec)
        ref = ExpressionReference(spec) if key is None else _expression_reference(key)
    if n is not None and ref.n != n:
        raise ValidationError(field, f"{n} joint trajectories (the model has {n} joints)",
                              f"{ref.n}")
    return ref


def expression_signal(spec: Any, n: int, field: str = "disturbance") -> Signal:
    """A disturbance from None (zero), a list of expressions, or a Signal (passed through)."""
    if spec is None:
        return ZeroSignal(n)
    if isinstance(spec, Signal):
        sig = spec
    else:
        key = _text_key(spec)
        sig = ExpressionSignal(spec, field) if key is None else _expression_signal(key, field)
    if sig.n != n:
        raise ValidationError(field, f"{n} expressions (one per joint)", f"{sig.n}")
    return sig
