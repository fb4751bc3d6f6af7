"""elgain_opt: certified model-free PID gain design for Euler-Lagrange systems.

The data flow (design.md) is ``model -> numeric -> certify -> simulate -> design -> outputs``.
Heavy stages (CasADi, cvxpy) load on first use, so ``import elgain_opt`` stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import robots
from ._version import __version__
from .errors import (
    CertificateFailed,
    ElgainError,
    SpecificationInfeasible,
    UnsupportedExpression,
    ValidationError,
)
from .load import load_model
from .model import EulerLagrangeModel

# name -> module that defines it; imported on first access.
_LAZY = {
    "check_properties": "properties",
    "PropertyReport": "properties",
    "LyapunovObjects": "lyapunov",
    "lyapunov_objects": "lyapunov",
    "verify_lyapunov_identity": "lyapunov",
    "numeric_model": "numeric",
    "NumericModel": "numeric",
    "PIDGains": "gains",
    "certify": "certify",
    "Certificate": "certify",
    "simulate": "simulate",
    "SimulationResult": "simulate",
    "PerformanceSpec": "spec",
    "design": "design",
    "GainDesign": "design",
}

__all__ = [
    "CertificateFailed",
    "ElgainError",
    "EulerLagrangeModel",
    "SpecificationInfeasible",
    "UnsupportedExpression",
    "ValidationError",
    "__version__",
    "load_model",
    "robots",
    *sorted(_LAZY),
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'elgain_opt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
