"""Performance specifications: what a user asks of the gains (TOML, validated).

A specification names the robot, the trajectory, the controller period, the actuator limits
(torque and torque change per period, per joint), the sensor noise, the disturbance, bounds
on the gains, the objective and optional targets. ``elgain design SPEC.toml`` turns it into
gains (:mod:`elgain_opt.design.gain_design`). The shipped example is ``examples/paper_2dof.toml``::

    [spec]
    model = "paper_2dof"            # built-in name, .toml model file or .urdf
    reference = "paper"             # or one expression in t per joint
    duration = 8.0                  # s
    period = 0.001                  # controller period dt, s
    alpha0 = 2.0                    # the ISS part of alpha = alpha0 + alpha1 (Theorem 2)
    objective = "paper"             # "paper" | "bound" | "tracking"

    [spec.limits]
    torque = 40.0                   # N m, one number for every joint or one per joint
    torque_rate = 14.0              # N m per controller period

    [spec.noise]
    velocity_std = "sqrt(5e-3)"     # rad/s; numbers or expressions of numbers
    position_std = 0.0              # rad
    seed = 0

    [spec.disturbance]              # either expressions in t ...
    expressions = ["0.5*sin(t)", "0.25*cos(2*t)"]
    # bound = 1.0                   # ... or a bound on |d(t)|_2 (N m)

    [spec.gains]                    # search box of the optimisation
    kp = [1.0, 100.0]
    ki = [0.1, 1000.0]
    alpha1 = [0.1, 500.0]
    margin = 0.1                    # K_P,i^2 >= (2 + margin) K_I,i

    [spec.targets]                  # optional
    x_inf = 0.1

For a URDF, ``locked_joints = ["finger_left", ...]`` holds joints at zero and
``armature = [0.4, 0.4, ...]`` adds each drive's reflected inertia (kg m^2) to M's diagonal.

Every problem in a file is reported at once, each naming its field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import Problems, ValidationError
from ..model.euler_lagrange import EulerLagrangeModel
from ..model.load import load_model
from ..model.modelfile import read_toml
from ..parsing import number

__all__ = ["OBJECTIVES", "PerformanceSpec", "default_spec_path"]

#: Objectives of :func:`elgain_opt.design.gain_design.design`.
OBJECTIVES = ("paper", "bound", "tracking")

_KEYS = {
    "spec": {"model", "reference", "duration", "period", "alpha0", "objective", "limits",
             "noise", "disturbance", "gains", "targets", "locked_joints", "armature", "name"},
    "limits": {"torque", "torque_rate"},
    "noise": {"velocity_std", "position_std", "seed"},
    "disturbance": {"expressions", "bound"},
    "gains": {"kp", "ki", "alpha1", "margin"},
    "targets": {"x_inf", "e_inf"},
}

_DEFAULT_GAIN_BOX = {"kp": (0.5, 200.0), "ki": (0.05, 2000.0), "alpha1": (0.05, 1000.0)}


def default_spec_path() -> Path:
    """The shipped example specification (the paper's robot and reference)."""
    return Path(str(resources.files("elgain_opt") / "data" / "paper_2dof.toml"))


@dataclass(frozen=True)
class PerformanceSpec:
    """A validated performance specification.

    Attributes
    ----------
    model : str
        Built-in model name or path (resolved relative to the spec file).
    reference : str or tuple of str
        ``"paper"`` or one expression in t per joint.
    duration, period : float
        Horizon and controller period dt [s]; duration is a multiple of dt.
    alpha0 : float
        The fixed part of alpha = alpha0 + alpha1 (Theorem 2).
    objective : str
        One of :data:`OBJECTIVES`.
    torque_limit, torque_rate_limit : tuple of float or None
        Per-joint |tau_i| and |Delta tau_i| (per period) limits; ``None`` entries before the
        model is known mean "one number for every joint" (see :meth:`for_joints`).
    velocity_noise_std, position_noise_std : float
        Measurement noise standard deviations (Gaussian, seen only by the controller).
    noise_seed : int
    disturbance : tuple of str or None
        Disturbance expressions in t, one per joint.
    disturbance_bound : float or None
        A bound on |d(t)|_2 when the disturbance is not given as expressions.
    kp_bounds, ki_bounds, alpha1_bounds : (float, float)
        Search box of the gains.
    margin : float
        K_P,i^2 >= (2 + margin) K_I,i, keeping (4.2)'s strict inequality with room.
    targets : Mapping[str, float]
        Optional targets, e.g. ``{"x_inf": 0.1}``.
    locked_joints : tuple of str
        URDF joints held at zero (a gripper's fingers).
    armature : tuple of float or None
        URDF only: reflected drive inertia per joint added to M's diagonal.
    source : str
        Where the spec came from.
    """

    model: str
    reference: str | tuple[str, ...] = "paper"
    duration: float = 8.0
    period: float = 1e-3
    alpha0: float = 2.0
    objective: str = "paper"
    torque_limit: tuple[float, ...] = (math.inf,)
    torque_rate_limit: tuple[float, ...] = (math.inf,)
    velocity_noise_std: float = 0.0
    position_noise_std: float = 0.0
    noise_seed: int = 0
    disturbance: tuple[str, ...] | None = None
    disturbance_bound: float | None = None
    kp_bounds: tuple[float, float] = _DEFAULT_GAIN_BOX["kp"]
    ki_bounds: tuple[float, float] = _DEFAULT_GAIN_BOX["ki"]
    alpha1_bounds: tuple[float, float] = _DEFAULT_GAIN_BOX["alpha1"]
    margin: float = 0.1
    targets: Mapping[str, float] = field(default_factory=dict)
    locked_joints: tuple[str, ...] = ()
    armature: tuple[float, ...] | None = None
    name: str = "spec"
    source: str = ""

    # ---- construction -----------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> PerformanceSpec:
        """Read and validate a spec file (default: the shipped paper example)."""
        p = default_spec_path() if path is None else Path(path)
        return cls.from_dict(read_toml(p, "spec file"), base_dir=p.parent, source=str(p))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base_dir: str | Path | None = None,
                  source: str = "") -> PerformanceSpec:
        """Validate a parsed spec (the ``[spec]`` table); report every problem at once."""
        problems = Problems()
        if not isinstance(data, Mapping) or "spec" not in data:
            raise ValidationError("spec", "a [spec] table", sorted(data) if data else "nothing")
        for key in sorted(set(data) - {"spec"}):
            problems.add(key, "only a [spec] table", key, hint="unknown key")
        s = data["spec"]
        if not isinstance(s, Mapping):
            raise ValidationError("spec", "a table", s)
        _unknown(s, "spec", _KEYS["spec"], problems)
        tables = {}
        for t in ("limits", "noise", "disturbance", "gains", "targets"):
            sub = s.get(t, {})
            if not isinstance(sub, Mapping):
                problems.add(f"spec.{t}", "a table", sub)
                sub = {}
            _unknown(sub, f"spec.{t}", _KEYS[t], problems)
            tables[t] = sub

        kw: dict[str, Any] = {"source": source}
        model = s.get("model")
        if not isinstance(model, str) or not model:
            problems.add("spec.model", "a built-in model name or a model/URDF file path",
                         "missing" if model is None else model)
        else:
            if base_dir is not None and (model.endswith((".toml", ".urdf"))
                                         and not Path(model).is_absolute()):
                model = str((Path(base_dir) / model).resolve())
            kw["model"] = model
        kw["name"] = str(s.get("name", Path(source).stem if source else "spec"))

        ref = s.get("reference", "paper")
        if ref == "paper":
            kw["reference"] = "paper"
        elif isinstance(ref, list) and ref and all(isinstance(r, str) for r in ref):
            kw["reference"] = tuple(ref)
        else:
            problems.add("spec.reference", '"paper" or a list of expressions in t', ref)

        kw["duration"] = _positive(s, "duration", 8.0, problems, "spec")
        kw["period"] = _positive(s, "period", 1e-3, problems, "spec")
        kw["alpha0"] = _positive(s, "alpha0", 2.0, problems, "spec")
        d, dt = kw["duration"], kw["period"]
        if d and dt:
            steps = d / dt
            if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
                problems.add("spec.duration", f"a multiple of spec.period ({dt:g} s)", d)
        obj = s.get("objective", "paper")
        if obj not in OBJECTIVES:
            problems.add("spec.objective", f"one of {list(OBJECTIVES)}", obj)
        kw["objective"] = obj

        lim = tables["limits"]
        for key, attr in (("torque", "torque_limit"), ("torque_rate", "torque_rate_limit")):
            if key in lim:
                kw[attr] = _limits(lim[key], f"spec.limits.{key}", problems)
        noise = tables["noise"]
        kw["velocity_noise_std"] = _nonneg(noise, "velocity_std", 0.0, problems, "spec.noise")
        kw["position_noise_std"] = _nonneg(noise, "position_std", 0.0, problems, "spec.noise")
        seed = noise.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            problems.add("spec.noise.seed", "a non-negative integer", seed)
        kw["noise_seed"] = seed

        dist = tables["disturbance"]
        if "expressions" in dist and "bound" in dist:
            problems.add("spec.disturbance", "either expressions or bound, not both",
                         "both given")
        if "expressions" in dist:
            ex = dist["expressions"]
            if not (isinstance(ex, list) and ex and all(isinstance(e, str) for e in ex)):
                problems.add("spec.disturbance.expressions", "a list of expressions in t", ex)
            else:
                kw["disturbance"] = tuple(ex)
        if "bound" in dist:
            kw["disturbance_bound"] = _nonneg(dist, "bound", 0.0, problems, "spec.disturbance")

        gains = tables["gains"]
        for key in ("kp", "ki", "alpha1"):
            if key in gains:
                kw[f"{key}_bounds"] = _interval(gains[key], f"spec.gains.{key}", problems)
        kw["margin"] = _nonneg(gains, "margin", 0.1, problems, "spec.gains")

        targets = {}
        for key, value in tables["targets"].items():
            v = _number(value, f"spec.targets.{key}", problems)
            if v is not None and v <= 0:
                problems.add(f"spec.targets.{key}", "a positive number", value)
            elif v is not None:
                targets[key] = v
        kw["targets"] = targets
        if "armature" in s:
            arm = s["armature"]
            vals = arm if isinstance(arm, list) else [arm]
            parsed = [_number(v, f"spec.armature[{i}]", problems) for i, v in enumerate(vals)]
            if any(v is not None and v < 0 for v in parsed):
                problems.add("spec.armature", "numbers >= 0 (reflected drive inertia per "
                             "joint, kg m^2)", arm)
            elif vals and all(v is not None for v in parsed):
                kw["armature"] = tuple(parsed)
        locked = s.get("locked_joints", [])
        if not (isinstance(locked, list) and all(isinstance(j, str) for j in locked)):
            problems.add("spec.locked_joints", "a list of joint names", locked)
        else:
            kw["locked_joints"] = tuple(locked)
        problems.raise_if_any()
        return cls(**kw)

    def load_model(self) -> EulerLagrangeModel:
        """The spec's model (built-in, model file or URDF with its locked joints and armature)."""
        return load_model(self.model, locked_joints=list(self.locked_joints) or None,
                          armature=self.armature)

    def for_joints(self, n: int, default_torque: tuple[float, ...] | None = None
                   ) -> PerformanceSpec:
        """The spec with per-joint lists checked against (or broadcast to) n joints.

        ``default_torque`` (e.g. a URDF's effort limits) fills an unset torque limit.
        """
        problems = Problems()

        def per_joint(values: tuple[float, ...], field_name: str) -> tuple[float, ...]:
            if len(values) == 1:
                return values * n
            if len(values) != n:
                problems.add(field_name, f"one number or {n} numbers (the model has {n} "
                             "joints)", f"{len(values)} numbers")
            return values

        torque = self.torque_limit
        if default_torque is not None and all(math.isinf(v) for v in torque):
            torque = tuple(default_torque)
        out = replace(self, torque_limit=per_joint(torque, "spec.limits.torque"),
                      torque_rate_limit=per_joint(self.torque_rate_limit,
                                                  "spec.limits.torque_rate"))
        if isinstance(self.reference, tuple) and len(self.reference) != n:
            problems.add("spec.reference", f"{n} expressions (one per joint)",
                         f"{len(self.reference)}")
        if self.disturbance is not None and len(self.disturbance) != n:
            problems.add("spec.disturbance.expressions", f"{n} expressions (one per joint)",
                         f"{len(self.disturbance)}")
        problems.raise_if_any()
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for JSON reports)."""
        return {
            "name": self.name, "model": self.model, "reference": self.reference,
            "duration": self.duration, "period": self.period, "alpha0": self.alpha0,
            "objective": self.objective, "torque_limit": list(self.torque_limit),
            "torque_rate_limit": list(self.torque_rate_limit),
            "velocity_noise_std": self.velocity_noise_std,
            "position_noise_std": self.position_noise_std, "noise_seed": self.noise_seed,
            "disturbance": None if self.disturbance is None else list(self.disturbance),
            "disturbance_bound": self.disturbance_bound,
            "kp_bounds": list(self.kp_bounds), "ki_bounds": list(self.ki_bounds),
            "alpha1_bounds": list(self.alpha1_bounds), "margin": self.margin,
            "targets": dict(self.targets), "source": self.source,
        }


# ---- field parsers --------------------------------------------------------------------------
def _unknown(table: Mapping[str, Any], prefix: str, allowed: set[str], problems: Problems):
    for key in sorted(set(table) - allowed):
        problems.add(f"{prefix}.{key}", f"one of {sorted(allowed)}", key, hint="unknown key")


def _number(value: Any, field_name: str, problems: Problems) -> float | None:
    try:
        return number(value, field_name)
    except ValidationError as exc:
        problems.extend(exc)
        return None


def _positive(table, key, default, problems, prefix) -> float | None:
    if key not in table:
        return default
    v = _number(table[key], f"{prefix}.{key}", problems)
    if v is not None and v <= 0:
        problems.add(f"{prefix}.{key}", "a positive number", table[key])
        return None
    return v


def _nonneg(table, key, default, problems, prefix) -> float | None:
    if key not in table:
        return default
    v = _number(table[key], f"{prefix}.{key}", problems)
    if v is not None and v < 0:
        problems.add(f"{prefix}.{key}", "a number >= 0", table[key])
        return None
    return v


def _limits(value: Any, field_name: str, problems: Problems) -> tuple[float, ...]:
    values = value if isinstance(value, list) else [value]
    out = []
    for i, v in enumerate(values):
        name = f"{field_name}[{i}]" if isinstance(value, list) else field_name
        x = _number(v, name, problems)
        if x is not None and x <= 0:
            problems.add(name, "a positive limit", v)
        elif x is not None:
            out.append(x)
    if not values:
        problems.add(field_name, "one number or one per joint", value)
    return tuple(out) if len(out) == len(values) else (math.inf,)


def _interval(value: Any, field_name: str, problems: Problems) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2):
        problems.add(field_name, "a pair [low, high]", value)
        return (0.0, 0.0)
    lo = _number(value[0], f"{field_name}[0]", problems)
    hi = _number(value[1], f"{field_name}[1]", problems)
    if lo is not None and hi is not None and not (0 < lo < hi):
        problems.add(field_name, "0 < low < high", value)
    return (lo or 0.0, hi or 0.0)
