"""elgain_opt: certified model-free PID gain design for Euler-Lagrange systems.

The data flow (design.md) is ``model -> numeric -> certify -> simulate -> design -> outputs``.
Most names load on first use. ``certify``, ``simulate`` and ``design`` are functions named like
the modules that define them; they are imported here, at the end, because importing a submodule
binds the package attribute to the module and would otherwise shadow the function.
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
    "PerformanceSpec": "spec",
    "build_horizon": "simulate",
    "Horizon": "simulate",
    "monte_carlo": "montecarlo",
    "MonteCarloResult": "montecarlo",
    "reproduce_paper": "reproduce",
    "PaperReproduction": "reproduce",
    "ModelFreePID": "controllers",
    "ComputedTorquePID": "controllers",
    "ZeroTorque": "controllers",
    "load_urdf": "urdf",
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
    "Certificate",
    "SimulationResult",
    "GainDesign",
    "certify",
    "design",
    "simulate",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'elgain_opt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


# Functions named like their modules: bind them after importing the modules (see docstring).
from .certify import Certificate, certify  # noqa: E402
from .design import GainDesign, design  # noqa: E402
from .simulate import SimulationResult, simulate  # noqa: E402
