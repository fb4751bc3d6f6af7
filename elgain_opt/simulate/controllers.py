"""Controller strategies for simulation: small immutable objects that carry their law and gains.

Each controller says which *gain inputs* the simulation horizon takes symbolically (so one
compiled horizon serves every gain value, and gradients w.r.t. the gains exist), gives the
numeric values of those inputs, and writes its torque law as a CasADi expression of the
*measured* signals. What the simulation bakes into its CasADi function is only
:meth:`Controller.structure` (the kind and, for computed torque, the nominal model).

============================  ===========================================  ================
controller                    law                                          gain inputs
============================  ===========================================  ================
:class:`ModelFreePID`         tau = alpha (K_I eps + K_P e + edot)         kp, ki, alpha
                              (4.1)-(4.2)
:class:`ComputedTorquePID`    tau = M^(q) (qdd_d + K_D edot + K_P e +      kd, kp, ki
                              K_I eps) + C^(q, qd) qd + g^(q)  (5.2)-(5.3)
:class:`ZeroTorque`           tau = 0 (the passive plant, for checks)      --
============================  ===========================================  ================

Here e = q_d - q and edot = qd_d - qd are formed from the measurements (noisy velocity), and
eps is the controller's own integrator state. Its rule (in :mod:`elgain_opt.simulate.horizon`) is
the causal forward-Euler one of the numeric layer's ``pid_step``: eps_{k+1} = eps_k + dt e_k, with
tau_k using eps_k (both controllers; (4.1) and (5.2) are the same integrator).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ..errors import Problems, ValidationError
from ..model.euler_lagrange import EulerLagrangeModel

__all__ = [
    "CONTROLLER_KINDS",
    "ComputedTorquePID",
    "Controller",
    "ModelFreePID",
    "ZeroTorque",
    "paper_ctc_gains",
]

#: Names of the controller kinds (``--controller`` of ``elgain simulate``).
CONTROLLER_KINDS = ("pid", "pid-ctc", "zero")


class Controller(ABC):
    """Interface of the controller strategies (see the module docstring)."""

    kind: ClassVar[str]

    @abstractmethod
    def gain_inputs(self, n: int) -> tuple[tuple[str, int], ...]:
        """Names and sizes of the symbolic gain inputs of the simulation horizon."""

    @abstractmethod
    def gain_values(self, n: int) -> dict[str, np.ndarray]:
        """Numeric values of :meth:`gain_inputs` (name -> array of that size)."""

    @abstractmethod
    def torque(self, q: Any, qd: Any, eps: Any, q_d: Any, qd_d: Any, qdd_d: Any,
               gains: Mapping[str, Any]) -> Any:
        """The torque law as a CasADi expression of measured q, qd and the integrator eps."""

    def structure(self) -> tuple:
        """What a simulation horizon bakes in (hashable): never the gain values."""
        return (self.kind,)

    def check_model(self, model: EulerLagrangeModel) -> None:
        """Raise :class:`ValidationError` if the controller cannot drive ``model``."""
        return  # the model-free laws drive any model; controllers with a model override this

    @abstractmethod
    def describe(self) -> str:
        """One line for reports."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """Plain data (for JSON reports)."""


def _positive_vector(value: Any, field: str, n: int | None, problems: Problems) -> tuple:
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        problems.add(field, "positive numbers", value)
        return ()
    if arr.ndim != 1 or (n is not None and arr.size not in (1, n)):
        problems.add(field, f"a number or {n} numbers (one per joint)", f"shape {arr.shape}")
        return ()
    for i, v in enumerate(arr):
        if not (math.isfinite(v) and v > 0):
            problems.add(f"{field}[{i}]", "a finite number > 0", float(v))
            return ()
    if n is not None and arr.size == 1:
        arr = np.full(n, float(arr[0]))
    return tuple(float(v) for v in arr)


# --------------------------------------------------------------------------------------------
# The model-free PID (4.1)-(4.2)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelFreePID(Controller):
    """The paper's model-free PID (4.1)-(4.2): tau = alpha (K_I eps + K_P e + edot).

    Parameters
    ----------
    gains : PIDGains
        K_P = diag(kp), K_I = diag(ki), alpha = alpha0 + alpha1, validated by
        :class:`elgain_opt.gains.PIDGains` (positive, finite, K_P,i^2 > 2 K_I,i).

    Notes
    -----
    Only alpha enters the law; alpha0 and alpha1 matter to the certificates (Theorem 2), which
    :func:`elgain_opt.simulate.horizon.simulate` evaluates for this controller.
    """

    gains: Any
    kind: ClassVar[str] = "pid"

    def __post_init__(self) -> None:
        from ..gains import PIDGains

        if not isinstance(self.gains, PIDGains):
            raise ValidationError("gains", "a PIDGains(kp, ki, alpha0, alpha1)",
                                  type(self.gains).__name__,
                                  hint="or use ModelFreePID.from_values(kp, ki, alpha0, alpha1)")

    @classmethod
    def from_values(cls, kp: Any, ki: Any, alpha0: float, alpha1: float) -> ModelFreePID:
        """Build from the diagonals of K_P, K_I and the two parts of alpha (validated)."""
        from ..gains import PIDGains

        return cls(PIDGains(kp, ki, alpha0, alpha1))

    @property
    def kp(self) -> np.ndarray:
        return np.asarray(self.gains.kp, dtype=float)

    @property
    def ki(self) -> np.ndarray:
        return np.asarray(self.gains.ki, dtype=float)

    @property
    def alpha(self) -> float:
        return float(self.gains.alpha)

    def gain_inputs(self, n: int) -> tuple[tuple[str, int], ...]:
        return (("kp", n), ("ki", n), ("alpha", 1))

    def gain_values(self, n: int) -> dict[str, np.ndarray]:
        self._check_n(n)
        return {"kp": self.kp.copy(), "ki": self.ki.copy(), "alpha": np.array([self.alpha])}

    def torque(self, q, qd, eps, q_d, qd_d, qdd_d, gains):
        # the same expression as the numeric layer's pid_step (tested equal)
        return gains["alpha"] * (gains["ki"] * eps + gains["kp"] * (q_d - q) + (qd_d - qd))

    def check_model(self, model: EulerLagrangeModel) -> None:
        self._check_n(model.n)

    def _check_n(self, n: int) -> None:
        if self.kp.size != n:
            raise ValidationError("gains", f"gains for {n} joints (the model's)",
                                  f"{self.kp.size} joints")

    def describe(self) -> str:
        return (f"model-free PID (4.1)-(4.2): K_P = diag({_fmt(self.kp)}), "
                f"K_I = diag({_fmt(self.ki)}), alpha = {self.gains.alpha0:g} + "
                f"{self.gains.alpha1:g}")

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.kind, "kp": self.kp.tolist(), "ki": self.ki.tolist(),
                "alpha0": float(self.gains.alpha0), "alpha1": float(self.gains.alpha1)}


# --------------------------------------------------------------------------------------------
# PID + computed torque (5.2)-(5.3)
# --------------------------------------------------------------------------------------------
def paper_ctc_gains(omega_c: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's PID-CTC gain rule: K_D = 2 w_c I, K_P = w_c^2 I, K_I = 2 w_c^3 I.

    Warning
    -------
    With an exact model the error dynamics are e''' + K_D e'' + K_P e' + K_I e = 0, whose
    characteristic polynomial s^3 + 2 w s^2 + w^2 s + 2 w^3 = (s + 2 w)(s^2 + w^2) sits exactly
    on the Routh-Hurwitz boundary (K_D K_P = K_I): poles at +-j w_c, marginally stable. The
    rule is reproduced as printed; only model error (the paper's nominal model is ~1.2x the
    true one, which scales K_D, K_P, K_I by ~1.2 and makes 1.2 K_D K_P > K_I) moves the poles
    off the axis.
    """
    try:
        w = float(omega_c)
    except (TypeError, ValueError):
        raise ValidationError("omega_c", "a finite number > 0 [rad/s]", omega_c) from None
    if not (math.isfinite(w) and w > 0):
        raise ValidationError("omega_c", "a finite number > 0 [rad/s]", omega_c)
    return np.full(n, 2 * w), np.full(n, w**2), np.full(n, 2 * w**3)


@dataclass(frozen=True)
class ComputedTorquePID(Controller):
    """The conventional PID + computed torque (PID-CTC) of (5.2)-(5.3) with a nominal model.

        eps' = e,   tau = M^(q) (qdd_d + K_D edot + K_P e + K_I eps) + C^(q, qd) qd + g^(q)

    Parameters
    ----------
    nominal : EulerLagrangeModel
        The estimated model M^, C^, g^ (the paper's:
        :func:`elgain_opt.model.robots.paper_2dof_nominal`).
    kd, kp, ki : sequence of float
        Diagonals of K_D^[c], K_P^[c], K_I^[c] (positive). Use :meth:`paper_rule` for the paper's
        choice from the cut-off frequency w_c.
    omega_c : float, optional
        The w_c the gains came from (informational; set by :meth:`paper_rule`).

    Warning
    -------
    The paper's rule K_D = 2 w_c, K_P = w_c^2, K_I = 2 w_c^3 puts the nominal error dynamics on
    the Routh-Hurwitz boundary (K_D K_P = K_I, poles at +-j w_c): marginally stable without
    model error. It is reproduced as printed; see :func:`paper_ctc_gains`.
    """

    nominal: EulerLagrangeModel
    kd: tuple[float, ...]
    kp: tuple[float, ...]
    ki: tuple[float, ...]
    omega_c: float | None = None
    kind: ClassVar[str] = "pid-ctc"

    def __init__(self, nominal: EulerLagrangeModel, kd: Any, kp: Any, ki: Any,
                 omega_c: float | None = None):
        if not isinstance(nominal, EulerLagrangeModel):
            raise ValidationError("nominal", "an EulerLagrangeModel (the estimated M^, C^, g^)",
                                  type(nominal).__name__)
        problems = Problems()
        n = nominal.n
        vals = {name: _positive_vector(v, name, n, problems)
                for name, v in (("kd", kd), ("kp", kp), ("ki", ki))}
        problems.raise_if_any()
        object.__setattr__(self, "nominal", nominal)
        for name, v in vals.items():
            object.__setattr__(self, name, v)
        object.__setattr__(self, "omega_c", None if omega_c is None else float(omega_c))

    @classmethod
    def paper_rule(cls, omega_c: float, nominal: EulerLagrangeModel | None = None
                   ) -> ComputedTorquePID:
        """Gains from the cut-off frequency by the paper's rule (marginal; see the class note).

        ``nominal`` defaults to the paper's estimated model (Section 5.2).
        """
        if nominal is None:
            from ..model.robots import paper_2dof_nominal

            nominal = paper_2dof_nominal()
        kd, kp, ki = paper_ctc_gains(omega_c, nominal.n)
        return cls(nominal, kd, kp, ki, omega_c=float(omega_c))

    def gain_inputs(self, n: int) -> tuple[tuple[str, int], ...]:
        return (("kd", n), ("kp", n), ("ki", n))

    def gain_values(self, n: int) -> dict[str, np.ndarray]:
        return {"kd": np.array(self.kd), "kp": np.array(self.kp), "ki": np.array(self.ki)}

    def torque(self, q, qd, eps, q_d, qd_d, qdd_d, gains):
        from ..numeric.functions import numeric_model

        fn = numeric_model(self.nominal).fn
        v = qdd_d + gains["kd"] * (qd_d - qd) + gains["kp"] * (q_d - q) + gains["ki"] * eps
        return fn.M(q) @ v + fn.C(q, qd) @ qd + fn.g(q)

    def structure(self) -> tuple:
        return (self.kind, self.nominal.fingerprint)

    def check_model(self, model: EulerLagrangeModel) -> None:
        if model.n != self.nominal.n:
            raise ValidationError("nominal", f"a nominal model with {model.n} joints (the "
                                  "plant's)", f"{self.nominal.n} joints ({self.nominal.name})")

    def describe(self) -> str:
        rule = (f"the paper's rule from w_c = {self.omega_c:g} rad/s (marginal: K_D K_P = K_I), "
                if self.omega_c is not None else "")
        return (f"PID + computed torque (5.2)-(5.3) with nominal model {self.nominal.name}, "
                f"{rule}K_D = diag({_fmt(self.kd)}), K_P = diag({_fmt(self.kp)}), "
                f"K_I = diag({_fmt(self.ki)})")

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.kind, "nominal": self.nominal.name, "omega_c": self.omega_c,
                "kd": list(self.kd), "kp": list(self.kp), "ki": list(self.ki)}


# --------------------------------------------------------------------------------------------
# No control (for checks of the plant)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ZeroTorque(Controller):
    """tau = 0: the passive plant (energy checks, free response)."""

    kind: ClassVar[str] = "zero"

    def gain_inputs(self, n: int) -> tuple[tuple[str, int], ...]:
        return ()

    def gain_values(self, n: int) -> dict[str, np.ndarray]:
        return {}

    def torque(self, q, qd, eps, q_d, qd_d, qdd_d, gains):
        return ca.SX.zeros(q.shape[0], 1)

    def describe(self) -> str:
        return "zero torque (passive plant)"

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.kind}


def _fmt(values: Any) -> str:
    return ", ".join(f"{float(v):g}" for v in np.atleast_1d(values))
