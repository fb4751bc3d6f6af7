"""Real-robot effects of a closed-loop simulation: the actuator chain and joint friction.

The paper's loop (Section 5) is ideal: the torque the law computes at t_k is applied at once,
without limit, from exact positions. A real joint controller differs in four ways, each an
option of :class:`Actuator`, and the plant has friction (:class:`Friction`):

``delay_samples`` D
    Whole controller periods between the measurement and the applied torque: the torque
    computed from the sample at t_k is applied over [t_{k+D}, t_{k+D+1}). Before the pipeline
    fills (k < D) the drive applies zero torque (the law's own output at a start at rest on the
    reference is zero up to the noise).
``saturation``
    The drive clips the applied torque at +-``torque_limit`` per joint. Peaks and limits are
    judged on the *commanded* torque (the law's output), so a command beyond the limit is
    reported as a broken limit even though the drive clipped it.
``quantization``
    Encoder counts per revolution (revolute joints) or per metre (prismatic): the controller
    sees Delta round((q + n_q) / Delta) with Delta = 2 pi / counts (or 1 / counts), a whole
    number of counts.
``velocity``
    ``"measured"``: qd + n_v (the spec's velocity noise); ``"difference"``: the backward
    difference (q_m,k - q_m,k-1) / dt of the measured (noisy, quantized) position; the velocity
    noise is then not used. The sample before t = 0 is taken as if the robot had moved at
    qd(0) over the last period, so a start at rest on the reference starts with x(0) = 0.

Friction acts in the plant only (the controller does not know it):

    M(q) qdd + C(q, qd) qd + g(q) = tau_applied + d - f(qd),
    f_i(qd_i) = viscous_i qd_i + coulomb_i tanh(qd_i / v_s),

a smooth Coulomb model with v_s = ``smoothing_velocity`` (default 0.01 rad/s or m/s): within
0.1 % of coulomb_i sign(qd_i) for |qd_i| >= 4 v_s. Its slope coulomb_i / v_s near qd = 0 is a
stiff damping: RK4 at step h stays stable while coulomb_i h / (v_s m_ii) is below about 2.5,
so raise ``substeps`` (or v_s) for large Coulomb torques on light joints.

The sound-bound check stays exact: friction is a state-dependent part of the disturbance,
d - f(qd), so w of (4.3) becomes M sdot + C s + g - d + f(qd) and (4.13),
M hdot + C h = w - tau_applied, holds exactly for the plant above; delay, saturation and
quantization only change tau_applied, which w_eff = w - (tau_applied - alpha h) carries.

Every option is validated here, naming the field; per-joint values are checked against the
number of joints by :meth:`Effects.for_joints`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np

from ..errors import Problems, ValidationError

__all__ = ["Actuator", "Effects", "Friction", "VelocitySource"]

#: Smoothing velocity of the Coulomb model when none is given [rad/s or m/s].
DEFAULT_SMOOTHING_VELOCITY = 0.01
#: The largest delay accepted, in controller periods (each adds n states to the horizon).
MAX_DELAY = 1000


class VelocitySource(StrEnum):
    """Where the law's velocity comes from."""

    MEASURED = "measured"
    DIFFERENCE = "difference"


def _per_joint(value: Any, field_name: str, problems: Problems, *, positive: bool,
               allow_inf: bool = False) -> tuple[float, ...]:
    """A number or a list of numbers (> 0, or >= 0; +inf if allowed), as a tuple; problems
    name the entry."""
    values = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value]
    if not values:
        problems.add(field_name, "a number or one number per joint", "an empty list")
        return ()
    out = []
    for i, v in enumerate(values):
        name = f"{field_name}[{i}]" if isinstance(value, (list, tuple, np.ndarray)) else \
            field_name
        try:
            x = float(v) if not isinstance(v, bool) else math.nan
        except (TypeError, ValueError):
            x = math.nan
        ok = (math.isfinite(x) or (allow_inf and x == math.inf)) and (
            x > 0 if positive else x >= 0)
        if not ok:
            problems.add(name, ("a number" if allow_inf else "a finite number")
                         + (" > 0" if positive else " >= 0"), v)
            continue
        out.append(x)
    return tuple(out) if len(out) == len(values) else ()


def _broadcast(values: tuple[float, ...], n: int, field_name: str, problems: Problems
               ) -> tuple[float, ...]:
    if len(values) == 1:
        return values * n
    if len(values) != n:
        problems.add(field_name, f"one number or {n} numbers (one per joint)",
                     f"{len(values)} numbers")
    return values


@dataclass(frozen=True)
class Actuator:
    """The actuator chain between the sensors and the joint torque (see the module text).

    Parameters
    ----------
    delay_samples : int
        Whole controller periods of computation and communication delay (>= 0).
    saturation : bool
        Clip the applied torque at +-``torque_limit`` (no effect without a finite limit).
    torque_limit : sequence of float, optional
        The drive's torque limit per joint (or one for all) [N m or N].
    quantization : sequence of float, optional
        Encoder counts per revolution (revolute) or per metre (prismatic), per joint or one
        for all; None for exact positions.
    velocity : {"measured", "difference"}
        The velocity the law sees.
    prefix : str
        Prefix of the field names in error messages (``"spec.actuator"`` for a spec).
    """

    delay_samples: int = 0
    saturation: bool = False
    torque_limit: tuple[float, ...] | None = None
    quantization: tuple[float, ...] | None = None
    velocity: VelocitySource = VelocitySource.MEASURED
    prefix: str = field(default="actuator", compare=False, repr=False)

    def __post_init__(self) -> None:
        problems = Problems()
        p = self.prefix
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d <= MAX_DELAY:
            problems.add(f"{p}.delay_samples", f"a whole number of controller periods, 0 to "
                         f"{MAX_DELAY}", d)
        else:
            object.__setattr__(self, "delay_samples", int(d))
        if not isinstance(self.saturation, (bool, np.bool_)):
            problems.add(f"{p}.saturation", "true or false", self.saturation)
        if self.torque_limit is not None:
            lim = _per_joint(self.torque_limit, f"{p}.torque_limit", problems, positive=True,
                             allow_inf=True)
            object.__setattr__(self, "torque_limit", lim or None)
        if self.quantization is not None:
            cnt = _per_joint(self.quantization, f"{p}.quantization", problems, positive=True)
            object.__setattr__(self, "quantization", cnt or None)
        try:
            object.__setattr__(self, "velocity", VelocitySource(self.velocity))
        except ValueError:
            problems.add(f"{p}.velocity", "one of " + ", ".join(repr(v.value) for v in
                                                                VelocitySource),
                         self.velocity)
        problems.raise_if_any()

    @property
    def clips(self) -> bool:
        """True when the drive clips the torque (saturation on and some finite limit)."""
        return bool(self.saturation) and self.torque_limit is not None and any(
            math.isfinite(v) for v in self.torque_limit)

    @property
    def ideal(self) -> bool:
        """True when the actuator chain changes nothing (the paper's loop)."""
        return (self.delay_samples == 0 and not self.clips and self.quantization is None
                and self.velocity is VelocitySource.MEASURED)

    def to_dict(self) -> dict[str, Any]:
        return {"delay_samples": self.delay_samples, "saturation": bool(self.saturation),
                "torque_limit": None if self.torque_limit is None else list(self.torque_limit),
                "quantization": None if self.quantization is None else list(self.quantization),
                "velocity": self.velocity.value}


@dataclass(frozen=True)
class Friction:
    """Viscous and smooth Coulomb friction of the joints, in the plant only.

    f_i(qd_i) = viscous_i qd_i + coulomb_i tanh(qd_i / smoothing_velocity).

    Parameters
    ----------
    viscous, coulomb : sequence of float
        Per joint (or one for all), >= 0 [N m s/rad and N m]; empty for none.
    smoothing_velocity : float
        v_s of the tanh [rad/s or m/s], > 0.
    prefix : str
        Prefix of the field names in error messages.
    """

    viscous: tuple[float, ...] = ()
    coulomb: tuple[float, ...] = ()
    smoothing_velocity: float = DEFAULT_SMOOTHING_VELOCITY
    prefix: str = field(default="friction", compare=False, repr=False)

    def __post_init__(self) -> None:
        problems = Problems()
        p = self.prefix
        for name in ("viscous", "coulomb"):
            value = getattr(self, name)
            if value is None or (isinstance(value, (list, tuple)) and not value):
                object.__setattr__(self, name, ())
                continue
            object.__setattr__(self, name, _per_joint(value, f"{p}.{name}", problems,
                                                      positive=False))
        vs = self.smoothing_velocity
        try:
            vsf = float(vs) if not isinstance(vs, bool) else math.nan
        except (TypeError, ValueError):
            vsf = math.nan
        if not (math.isfinite(vsf) and vsf > 0):
            problems.add(f"{p}.smoothing_velocity", "a positive velocity [rad/s or m/s]", vs)
        else:
            object.__setattr__(self, "smoothing_velocity", vsf)
        problems.raise_if_any()

    @property
    def active(self) -> bool:
        """True when some joint has friction."""
        return any(v > 0 for v in (*self.viscous, *self.coulomb))

    def to_dict(self) -> dict[str, Any]:
        return {"viscous": list(self.viscous), "coulomb": list(self.coulomb),
                "smoothing_velocity": self.smoothing_velocity,
                "model": "f = viscous qd + coulomb tanh(qd / smoothing_velocity)"}


@dataclass(frozen=True)
class Effects:
    """The actuator chain and the friction of one simulation (both ideal by default)."""

    actuator: Actuator = field(default_factory=Actuator)
    friction: Friction = field(default_factory=Friction)

    @classmethod
    def of(cls, actuator: Actuator | Mapping[str, Any] | None = None,
           friction: Friction | Mapping[str, Any] | None = None) -> Effects:
        """From objects or keyword mappings (``simulate(actuator={"delay_samples": 1})``)."""
        def make(value: Any, kind: type, name: str) -> Any:
            if value is None:
                return kind()
            if isinstance(value, kind):
                return value
            if isinstance(value, Mapping):
                unknown = sorted(set(value) - {f for f in kind.__dataclass_fields__
                                               if f != "prefix"})
                if unknown:
                    raise ValidationError(name, "keys among " + ", ".join(
                        f for f in kind.__dataclass_fields__ if f != "prefix"), unknown)
                return kind(**value)
            article = "an" if kind.__name__[0] in "AEIOU" else "a"
            raise ValidationError(name, f"{article} {kind.__name__} or a mapping of its options",
                                  type(value).__name__)

        return cls(make(actuator, Actuator, "actuator"), make(friction, Friction, "friction"))

    @property
    def ideal(self) -> bool:
        """True when nothing differs from the paper's loop (the horizon is the old one)."""
        return self.actuator.ideal and not self.friction.active

    def for_joints(self, n: int) -> Effects:
        """Per-joint values broadcast to (or checked against) ``n`` joints."""
        problems = Problems()
        a, f = self.actuator, self.friction
        lim = None if a.torque_limit is None else _broadcast(
            a.torque_limit, n, f"{a.prefix}.torque_limit", problems)
        cnt = None if a.quantization is None else _broadcast(
            a.quantization, n, f"{a.prefix}.quantization", problems)
        vis = _broadcast(f.viscous, n, f"{f.prefix}.viscous", problems) if f.viscous else ()
        cou = _broadcast(f.coulomb, n, f"{f.prefix}.coulomb", problems) if f.coulomb else ()
        problems.raise_if_any()
        if (lim, cnt, vis, cou) == (a.torque_limit, a.quantization, f.viscous, f.coulomb):
            # already per joint (always so for the ideal loop): the same frozen object, not
            # two re-validated copies -- simulate() asks four times per call
            return self
        return Effects(replace(a, torque_limit=lim, quantization=cnt),
                       replace(f, viscous=vis, coulomb=cou))

    def structure(self) -> tuple:
        """What a horizon bakes in (hashable); the numbers are inputs of the horizon."""
        a = self.actuator
        return ("effects", a.delay_samples, a.clips, a.quantization is not None,
                a.velocity.value, self.friction.active)

    def inputs(self, n: int, revolute: Sequence[bool]) -> dict[str, np.ndarray]:
        """Numeric values of the horizon's effect inputs (see :meth:`input_sizes`)."""
        e = self.for_joints(n)
        a, f = e.actuator, e.friction
        out: dict[str, np.ndarray] = {}
        if a.clips:
            # an infinite limit (a joint without one) becomes the largest double: fmin/fmax
            # then leave that joint's torque unchanged
            out["tau_max"] = np.array([v if math.isfinite(v) else np.finfo(float).max
                                       for v in a.torque_limit])
        if a.quantization is not None:
            out["resolution"] = np.array([(2 * math.pi if rev else 1.0) / c
                                          for c, rev in zip(a.quantization, revolute,
                                                            strict=True)])
        if f.active:
            out["viscous"] = np.array(f.viscous or (0.0,) * n, dtype=float)
            out["coulomb"] = np.array(f.coulomb or (0.0,) * n, dtype=float)
            out["v_s"] = np.array([f.smoothing_velocity])
        return out

    def input_sizes(self, n: int) -> tuple[tuple[str, int], ...]:
        """Names and sizes of the horizon inputs these effects add (in order)."""
        a = self.actuator
        sizes: list[tuple[str, int]] = []
        if a.clips:
            sizes.append(("tau_max", n))
        if a.quantization is not None:
            sizes.append(("resolution", n))
        if self.friction.active:
            sizes += [("viscous", n), ("coulomb", n), ("v_s", 1)]
        return tuple(sizes)

    def describe(self) -> str:
        """One line for reports."""
        if self.ideal:
            return "ideal actuator, no friction (the paper's loop)"
        a, f = self.actuator, self.friction
        parts = []
        if a.delay_samples:
            parts.append(f"{a.delay_samples} sample(s) of delay")
        if a.clips:
            parts.append("saturation at the torque limit")
        if a.quantization is not None:
            parts.append("encoder of " + "/".join(f"{c:g}" for c in
                                                  dict.fromkeys(a.quantization)) + " counts")
        if a.velocity is VelocitySource.DIFFERENCE:
            parts.append("velocity by backward difference")
        if f.active:
            parts.append(f"friction (viscous {list(f.viscous)}, Coulomb {list(f.coulomb)}, "
                         f"tanh with v_s = {f.smoothing_velocity:g})")
        return "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {"actuator": self.actuator.to_dict(), "friction": self.friction.to_dict(),
                "ideal": self.ideal}
