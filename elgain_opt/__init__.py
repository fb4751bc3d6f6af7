"""elgain_opt: certified model-free PID gain design for Euler-Lagrange systems.

The data flow is ``model -> numeric -> certify -> simulate -> design -> outputs -> cli``, one
subpackage per stage (the README's package map; ``docs/architecture.md``). This package is the
one place that knows every stage: it exposes the public API, loading each name on first use,
and installs the numeric stage behind the model stage's
:class:`~elgain_opt.model.backend.NumericBackend` interface.

``certify``, ``simulate`` and ``design`` are the stage packages themselves, which are callable:
``elgain_opt.design(spec)`` runs ``elgain_opt.design.design(spec)``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from ._version import __version__
from .errors import (
    CertificateFailed,
    ElgainError,
    SpecificationInfeasible,
    UnsupportedExpression,
    ValidationError,
)
from .model import backend as _backend


class _NumericStage:
    """:class:`~elgain_opt.model.backend.NumericBackend` of the numeric stage, loaded on use."""

    def numeric_model(self, model: Any, parametric: bool = False) -> Any:
        from .numeric.functions import numeric_model  # CasADi loads on first numeric use

        return numeric_model(model, parametric=parametric)

    def sampled_properties(self, model: Any, *, samples: int, seed: int) -> Any:
        from .numeric.sampled import sampled_properties  # CasADi loads on first numeric use

        return sampled_properties(model, samples=samples, seed=seed)


_backend.set_numeric_backend(_NumericStage())

# name -> module that defines it; imported on first access.
_LAZY = {
    "EulerLagrangeModel": "model.euler_lagrange",
    "load_model": "model.load",
    "robots": None,  # the module elgain_opt.model.robots
    "check_properties": "model.properties",
    "PropertyReport": "model.properties",
    "LyapunovObjects": "model.lyapunov",
    "lyapunov_objects": "model.lyapunov",
    "verify_lyapunov_identity": "model.lyapunov",
    "load_urdf": "model.urdf",
    "numeric_model": "numeric.functions",
    "NumericModel": "numeric.functions",
    "codegen": "numeric.c_code",
    "PIDGains": "gains",
    "Certificate": "certify.certificate",
    "build_horizon": "simulate.horizon",
    "Horizon": "simulate.horizon",
    "SimulationResult": "simulate.horizon",
    "monte_carlo": "simulate.montecarlo",
    "MonteCarloResult": "simulate.montecarlo",
    "reproduce_paper": "simulate.reproduce",
    "PaperReproduction": "simulate.reproduce",
    "ModelFreePID": "simulate.controllers",
    "ComputedTorquePID": "simulate.controllers",
    "ZeroTorque": "simulate.controllers",
    "Actuator": "simulate.effects",
    "Friction": "simulate.effects",
    "Effects": "simulate.effects",
    "Plant": "simulate.plant",
    "ScenarioSet": "design.scenarios",
    "RobustnessResult": "design.scenarios",
    "PerformanceSpec": "design.spec",
    "GainDesign": "design.gain_design",
}
# the callable stage packages (see elgain_opt._stage)
_STAGES = ("certify", "simulate", "design")

__all__ = [
    "CertificateFailed",
    "example_path",
    "ElgainError",
    "SpecificationInfeasible",
    "UnsupportedExpression",
    "ValidationError",
    "__version__",
    *sorted(_LAZY),
    *_STAGES,
]


def example_path(name: str) -> Path:
    """The path of an example file shipped inside the package, so it works from any directory.

    ``"paper_2dof.toml"`` is the paper's specification (the repository's
    ``examples/paper_2dof.toml``, the default of ``PerformanceSpec.from_toml()``);
    ``"rp_arm.toml"`` a model file (a revolute-prismatic arm); ``"arm7_real.toml"`` the
    7-joint arm of ``"arm7.urdf"`` with a payload range, delay, saturation, friction and an
    encoder-differenced velocity.

    Raises
    ------
    ValidationError
        Naming the shipped files when ``name`` is none of them.
    """
    # the package's own directory (as resources.files gives for an installed package);
    # importlib.resources (with tempfile, shutil, zipfile...) was ~10 ms of every start-up
    data = Path(__file__).parent / "data"
    shipped = sorted(p.name for p in data.iterdir() if p.suffix in (".toml", ".urdf"))
    if name not in shipped:
        raise ValidationError("name", f"one of the shipped examples {shipped}", name)
    return data / name


def __getattr__(name: str) -> Any:
    if name in _STAGES:
        value = importlib.import_module(f".{name}", __name__)
    elif name == "robots":
        value = importlib.import_module(".model.robots", __name__)
    elif name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    else:
        raise AttributeError(f"module 'elgain_opt' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_STAGES))
