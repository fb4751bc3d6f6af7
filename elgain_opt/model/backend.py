"""The interface through which the model stage reaches the numeric stage.

The model stage is SymPy only, yet :meth:`EulerLagrangeModel.numeric` returns CasADi-backed
functions and the property checks of many-joint chains (whose SymPy terms are too large to
build) evaluate M, C and g numerically. Both go through :class:`NumericBackend`, a protocol
the model stage owns and the numeric stage implements; the package ``elgain_opt`` installs the
implementation when it is imported (it is the one place allowed to know every stage), so the
model stage never imports a later stage.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:  # pragma: no cover
    from .euler_lagrange import EulerLagrangeModel
    from .properties import PropertyReport

__all__ = ["NumericBackend", "numeric_backend", "set_numeric_backend"]


class NumericBackend(Protocol):
    """What the model stage asks of the numeric stage."""

    def numeric_model(self, model: EulerLagrangeModel, parametric: bool = False) -> Any:
        """CasADi-backed numeric functions of ``model`` (a ``NumericModel``)."""

    def sampled_properties(self, model: EulerLagrangeModel, *, samples: int,
                           seed: int) -> PropertyReport:
        """Properties (ii)-(iv) estimated at sampled states (models without SymPy terms)."""


_backend: NumericBackend | None = None


def set_numeric_backend(backend: NumericBackend) -> None:
    """Install the numeric stage's implementation (done by ``import elgain_opt``)."""
    global _backend
    _backend = backend


def numeric_backend() -> NumericBackend:
    """The installed implementation.

    Raises
    ------
    RuntimeError
        If none is installed, which only happens when the model stage is loaded without its
        package (``import elgain_opt`` installs it).
    """
    if _backend is None:
        raise RuntimeError("no numeric backend installed: import elgain_opt first")
    return _backend
