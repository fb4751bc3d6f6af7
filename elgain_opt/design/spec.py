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

Optional tables describe the real robot and how the design is validated out of sample:
``[spec.actuator]`` (``delay_samples``, ``saturation`` -- default true, at the torque limit --,
``quantization`` in encoder counts, ``velocity = "measured" | "difference"``), ``[spec.friction]``
(``viscous``, ``coulomb``, ``smoothing_velocity``; see :mod:`elgain_opt.simulate.effects`),
``[spec.uncertainty]`` (``payload_mass = [lo, hi]``, ``payload_link``, ``payload_com``, relative
ranges ``masses``, ``inertias``, ``lengths``, ``com``, ``rotor_inertia``, ``armature``, named
``parameters``, ``samples``, ``seed``), ``[spec.validation]`` (``horizon_factor``, ``runs``,
``confidence``) and ``[spec.scenario]`` (one plant pinned by its parameters: a replayed
scenario); :mod:`elgain_opt.design.scenarios` turns them into a scenario set.

For a URDF, ``locked_joints = ["finger_left", ...]`` holds joints at zero and
``armature = [0.4, 0.4, ...]`` adds each drive's reflected inertia (kg m^2) to M's diagonal.

Every problem in a file is reported at once, each naming its field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import Problems, ValidationError
from ..model.euler_lagrange import EulerLagrangeModel
from ..model.load import load_model
from ..model.modelfile import read_toml
from ..parsing import number
from ..simulate.effects import Actuator, Effects, Friction

__all__ = ["OBJECTIVES", "RELATIVE_KINDS", "PerformanceSpec", "ScenarioPin", "Uncertainty",
           "Validation", "default_spec_path"]

#: Objectives of :func:`elgain_opt.design.gain_design.design`.
OBJECTIVES = ("paper", "bound", "tracking")

#: Relative ranges of [spec.uncertainty], by kind of physical parameter.
RELATIVE_KINDS = ("masses", "inertias", "lengths", "com", "rotor_inertia", "armature")

_KEYS = {
    "spec": {"model", "reference", "duration", "period", "alpha0", "objective", "limits",
             "noise", "disturbance", "gains", "targets", "locked_joints", "armature", "name",
             "actuator", "friction", "uncertainty", "validation", "scenario"},
    "limits": {"torque", "torque_rate"},
    "noise": {"velocity_std", "position_std", "seed"},
    "disturbance": {"expressions", "bound"},
    "gains": {"kp", "ki", "alpha1", "margin"},
    "targets": {"x_inf", "e_inf"},
    "actuator": {"delay_samples", "saturation", "quantization", "velocity"},
    "friction": {"viscous", "coulomb", "smoothing_velocity"},
    "uncertainty": {"payload_mass", "payload_link", "payload_com", *RELATIVE_KINDS,
                    "parameters", "samples", "seed"},
    "validation": {"horizon_factor", "runs", "confidence"},
    "scenario": {"name", "parameters"},
}


@dataclass(frozen=True)
class Uncertainty:
    """[spec.uncertainty]: what is not known of the robot.

    Attributes
    ----------
    payload_mass : (float, float)
        Range of a point payload [kg] at ``payload_com`` in ``payload_link``'s frame
        (default the chain's last link, fixed links included).
    payload_link : str or None
    payload_com : (float, float, float)
    masses, inertias, lengths, com, rotor_inertia, armature : (float, float)
        Relative deviations [low, high] of each parameter of that kind (e.g. (-0.2, 0.2):
        +-20 %); inertia tensors scale as a whole, centres of mass and joint offsets keep
        their direction.
    parameters : mapping name -> (float, float)
        Relative deviations of named parameters (models with a parametric form).
    samples : int
        Size of the Monte Carlo population of plants (default 100 when anything is
        uncertain).
    seed : int
        Seed of the population and of the scenarios' noise seeds.
    """

    payload_mass: tuple[float, float] = (0.0, 0.0)
    payload_link: str | None = None
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    masses: tuple[float, float] = (0.0, 0.0)
    inertias: tuple[float, float] = (0.0, 0.0)
    lengths: tuple[float, float] = (0.0, 0.0)
    com: tuple[float, float] = (0.0, 0.0)
    rotor_inertia: tuple[float, float] = (0.0, 0.0)
    armature: tuple[float, float] = (0.0, 0.0)
    parameters: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    samples: int | None = None
    seed: int = 0

    @property
    def relative(self) -> dict[str, tuple[float, float]]:
        """The non-zero relative ranges by kind."""
        return {k: getattr(self, k) for k in RELATIVE_KINDS if getattr(self, k) != (0.0, 0.0)}

    @property
    def payload(self) -> bool:
        return self.payload_mass != (0.0, 0.0)

    @property
    def active(self) -> bool:
        """True when anything is uncertain."""
        return bool(self.payload or self.relative
                    or any(r != (0.0, 0.0) for r in self.parameters.values()))

    @property
    def population(self) -> int:
        """The number of Monte Carlo plants."""
        if self.samples is not None:
            return self.samples
        return 100 if self.active else 0

    def to_table(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.payload_mass != (0.0, 0.0):
            out["payload_mass"] = list(self.payload_mass)
        if self.payload_link is not None:
            out["payload_link"] = self.payload_link
        if self.payload_com != (0.0, 0.0, 0.0):
            out["payload_com"] = list(self.payload_com)
        out.update({k: list(v) for k, v in self.relative.items()})
        if self.parameters:
            out["parameters"] = {k: list(v) for k, v in self.parameters.items()}
        if self.samples is not None:
            out["samples"] = self.samples
        out["seed"] = self.seed
        return out


@dataclass(frozen=True)
class Validation:
    """[spec.validation]: the out-of-sample scenario set's horizon, size and confidence.

    Attributes
    ----------
    horizon_factor : float
        Validation runs last ``horizon_factor`` x the design duration (default 2).
    runs : int or None
        Number of validation runs (default one per plant of the scenario set).
    confidence : float
        Confidence of the reported bound on the probability of breaking a limit.
    """

    horizon_factor: float = 2.0
    runs: int | None = None
    confidence: float = 0.95

    def to_table(self) -> dict[str, Any]:
        out: dict[str, Any] = {"horizon_factor": self.horizon_factor,
                               "confidence": self.confidence}
        if self.runs is not None:
            out["runs"] = self.runs
        return out


@dataclass(frozen=True)
class ScenarioPin:
    """[spec.scenario]: one plant pinned by the values of its physical parameters (the
    replay spec of a scenario, :meth:`elgain_opt.design.scenarios.Scenario.to_spec`)."""

    name: str
    parameters: Mapping[str, float]

    def to_table(self) -> dict[str, Any]:
        return {"name": self.name, "parameters": dict(self.parameters)}

_DEFAULT_GAIN_BOX = {"kp": (0.5, 200.0), "ki": (0.05, 2000.0), "alpha1": (0.05, 1000.0)}


def default_spec_path() -> Path:
    """The shipped example specification (the paper's robot and reference)."""
    # beside the package's modules, as resources.files finds it (without importing
    # importlib.resources and its readers at every start-up)
    return Path(__file__).parents[1] / "data" / "paper_2dof.toml"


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
    actuator : Actuator
        [spec.actuator]: delay, saturation (default on, at ``torque_limit``), encoder
        quantization, velocity source (:mod:`elgain_opt.simulate.effects`).
    friction : Friction
        [spec.friction]: viscous and smooth Coulomb friction of the plant.
    uncertainty : Uncertainty
        [spec.uncertainty]: payload range, relative parameter ranges, population size.
    validation : Validation
        [spec.validation]: horizon factor, runs, confidence of the scenario set.
    scenario : ScenarioPin or None
        [spec.scenario]: one pinned plant (a replayed scenario).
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
    actuator: Actuator = field(default_factory=lambda: Actuator(saturation=True,
                                                                prefix="spec.actuator"))
    friction: Friction = field(default_factory=lambda: Friction(prefix="spec.friction"))
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    validation: Validation = field(default_factory=Validation)
    scenario: ScenarioPin | None = None

    # ---- construction -----------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> PerformanceSpec:
        """Read and validate a spec file (default: the shipped paper example).

        TOML, or JSON (``.json``: the same tables, as :meth:`to_table` writes them, e.g. a
        scenario's replay spec from ``elgain robustness --out``).
        """
        p = default_spec_path() if path is None else Path(path)
        return cls.from_dict(_read_spec_file(p), base_dir=p.parent, source=str(p))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base_dir: str | Path | None = None,
                  source: str = "") -> PerformanceSpec:
        """Validate a parsed spec (the ``[spec]`` table); report every problem at once.

        Each table is read by its own step (below), each returning the fields it sets.
        """
        problems = Problems()
        s, tables = _spec_tables(data, problems)
        kw: dict[str, Any] = {"source": source}
        kw.update(_model_fields(s, base_dir, source, problems))
        kw.update(_run_fields(s, problems))
        kw.update(_limit_fields(tables["limits"], problems))
        kw.update(_noise_fields(tables["noise"], problems))
        kw.update(_disturbance_fields(tables["disturbance"], problems))
        kw.update(_gain_box_fields(tables["gains"], problems))
        kw["targets"] = _targets(tables["targets"], problems)
        kw.update(_urdf_fields(s, problems))
        kw["actuator"] = _actuator(tables["actuator"], problems)
        kw["friction"] = _friction(tables["friction"], problems)
        kw["uncertainty"] = _uncertainty(tables["uncertainty"], problems)
        kw["validation"] = _validation(tables["validation"], kw.get("duration"),
                                       kw.get("period"), problems)
        kw["scenario"] = _scenario(tables["scenario"], problems)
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
        try:
            out.effects().for_joints(n)
        except ValidationError as exc:
            problems.extend(exc)
        problems.raise_if_any()
        return out

    def effects(self) -> Effects:
        """The actuator chain (saturating at the torque limit) and the friction of the
        spec."""
        act = replace(self.actuator, torque_limit=tuple(self.torque_limit))
        return Effects(act, self.friction)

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
            "actuator": self.actuator.to_dict(), "friction": self.friction.to_dict(),
            "uncertainty": self.uncertainty.to_table(),
            "validation": self.validation.to_table(),
            "scenario": None if self.scenario is None else self.scenario.to_table(),
        }

    def to_table(self) -> dict[str, Any]:
        """The spec in its input form, ``{"spec": {...}}``: :meth:`from_dict` of it gives an
        equal spec (JSON-ready; infinite limits are left out, i.e. unset)."""
        s: dict[str, Any] = {
            "name": self.name, "model": self.model,
            "reference": "paper" if self.reference == "paper" else list(self.reference),
            "duration": self.duration, "period": self.period, "alpha0": self.alpha0,
            "objective": self.objective,
        }
        limits = {}
        for key, values in (("torque", self.torque_limit),
                            ("torque_rate", self.torque_rate_limit)):
            if not all(math.isinf(v) for v in values):
                limits[key] = list(values) if len(values) > 1 else values[0]
        s["limits"] = limits
        s["noise"] = {"velocity_std": self.velocity_noise_std,
                      "position_std": self.position_noise_std, "seed": self.noise_seed}
        if self.disturbance is not None:
            s["disturbance"] = {"expressions": list(self.disturbance)}
        elif self.disturbance_bound is not None:
            s["disturbance"] = {"bound": self.disturbance_bound}
        s["gains"] = {"kp": list(self.kp_bounds), "ki": list(self.ki_bounds),
                      "alpha1": list(self.alpha1_bounds), "margin": self.margin}
        if self.targets:
            s["targets"] = dict(self.targets)
        if self.locked_joints:
            s["locked_joints"] = list(self.locked_joints)
        if self.armature is not None:
            s["armature"] = list(self.armature)
        a = self.actuator
        s["actuator"] = {"delay_samples": a.delay_samples, "saturation": bool(a.saturation),
                         "velocity": a.velocity.value}
        if a.quantization is not None:
            s["actuator"]["quantization"] = list(a.quantization)
        f = self.friction
        s["friction"] = {"viscous": list(f.viscous), "coulomb": list(f.coulomb),
                         "smoothing_velocity": f.smoothing_velocity}
        if not f.viscous:
            del s["friction"]["viscous"]
        if not f.coulomb:
            del s["friction"]["coulomb"]
        s["uncertainty"] = self.uncertainty.to_table()
        s["validation"] = self.validation.to_table()
        if self.scenario is not None:
            s["scenario"] = self.scenario.to_table()
        return {"spec": s}


# ---- the steps of from_dict ------------------------------------------------------------------
_TABLES = ("limits", "noise", "disturbance", "gains", "targets", "actuator", "friction",
           "uncertainty", "validation", "scenario")


def _read_spec_file(path: Path) -> Mapping[str, Any]:
    if path.suffix.lower() != ".json":
        return read_toml(path, "spec file")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValidationError("spec file", "a readable file", str(path),
                              hint=exc.strerror) from None
    except json.JSONDecodeError as exc:
        raise ValidationError("spec file", "valid JSON", str(path), hint=str(exc)) from None


def _spec_tables(data: Any, problems: Problems
                 ) -> tuple[Mapping[str, Any], dict[str, Mapping[str, Any]]]:
    """The [spec] table and its sub-tables (unknown keys reported)."""
    if not isinstance(data, Mapping) or "spec" not in data:
        raise ValidationError("spec", "a [spec] table", sorted(data) if data else "nothing")
    for key in sorted(set(data) - {"spec"}):
        problems.add(key, "only a [spec] table", key, hint="unknown key")
    s = data["spec"]
    if not isinstance(s, Mapping):
        raise ValidationError("spec", "a table", s)
    _unknown(s, "spec", _KEYS["spec"], problems)
    tables = {}
    for t in _TABLES:
        sub = s.get(t, {})
        if not isinstance(sub, Mapping):
            problems.add(f"spec.{t}", "a table", sub)
            sub = {}
        _unknown(sub, f"spec.{t}", _KEYS[t], problems)
        tables[t] = sub
    return s, tables


def _model_fields(s: Mapping[str, Any], base_dir: Any, source: str, problems: Problems
                  ) -> dict[str, Any]:
    """model (resolved against the spec file's folder), name, reference."""
    kw: dict[str, Any] = {}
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
    return kw


def _run_fields(s: Mapping[str, Any], problems: Problems) -> dict[str, Any]:
    """duration, period (duration a multiple of it), alpha0, objective."""
    kw = {"duration": _positive(s, "duration", 8.0, problems, "spec"),
          "period": _positive(s, "period", 1e-3, problems, "spec"),
          "alpha0": _positive(s, "alpha0", 2.0, problems, "spec")}
    d, dt = kw["duration"], kw["period"]
    if d and dt:
        steps = d / dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            problems.add("spec.duration", f"a multiple of spec.period ({dt:g} s)", d)
    obj = s.get("objective", "paper")
    if obj not in OBJECTIVES:
        problems.add("spec.objective", f"one of {list(OBJECTIVES)}", obj)
    kw["objective"] = obj
    return kw


def _limit_fields(lim: Mapping[str, Any], problems: Problems) -> dict[str, Any]:
    return {attr: _limits(lim[key], f"spec.limits.{key}", problems)
            for key, attr in (("torque", "torque_limit"), ("torque_rate", "torque_rate_limit"))
            if key in lim}


def _noise_fields(noise: Mapping[str, Any], problems: Problems) -> dict[str, Any]:
    seed = noise.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        problems.add("spec.noise.seed", "a non-negative integer", seed)
    return {"velocity_noise_std": _nonneg(noise, "velocity_std", 0.0, problems, "spec.noise"),
            "position_noise_std": _nonneg(noise, "position_std", 0.0, problems, "spec.noise"),
            "noise_seed": seed}


def _disturbance_fields(dist: Mapping[str, Any], problems: Problems) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    if "expressions" in dist and "bound" in dist:
        problems.add("spec.disturbance", "either expressions or bound, not both", "both given")
    if "expressions" in dist:
        ex = dist["expressions"]
        if not (isinstance(ex, list) and ex and all(isinstance(e, str) for e in ex)):
            problems.add("spec.disturbance.expressions", "a list of expressions in t", ex)
        else:
            kw["disturbance"] = tuple(ex)
    if "bound" in dist:
        kw["disturbance_bound"] = _nonneg(dist, "bound", 0.0, problems, "spec.disturbance")
    return kw


def _gain_box_fields(gains: Mapping[str, Any], problems: Problems) -> dict[str, Any]:
    kw = {f"{key}_bounds": _interval(gains[key], f"spec.gains.{key}", problems)
          for key in ("kp", "ki", "alpha1") if key in gains}
    kw["margin"] = _nonneg(gains, "margin", 0.1, problems, "spec.gains")
    return kw


def _targets(table: Mapping[str, Any], problems: Problems) -> dict[str, float]:
    targets = {}
    for key, value in table.items():
        v = _number(value, f"spec.targets.{key}", problems)
        if v is not None and v <= 0:
            problems.add(f"spec.targets.{key}", "a positive number", value)
        elif v is not None:
            targets[key] = v
    return targets


def _urdf_fields(s: Mapping[str, Any], problems: Problems) -> dict[str, Any]:
    """armature and locked_joints (URDF only)."""
    kw: dict[str, Any] = {}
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
    return kw


def _numbers_of(value: Any, field_name: str, problems: Problems) -> Any:
    """Numbers and expressions of numbers as floats (lists kept as lists)."""
    if isinstance(value, list):
        out = [_number(v, f"{field_name}[{i}]", problems) for i, v in enumerate(value)]
        return None if any(v is None for v in out) else out
    return _number(value, field_name, problems)


def _actuator(table: Mapping[str, Any], problems: Problems) -> Actuator:
    """[spec.actuator]: saturation defaults to true (at the spec's torque limit)."""
    kw: dict[str, Any] = {"saturation": table.get("saturation", True),
                          "delay_samples": table.get("delay_samples", 0),
                          "velocity": table.get("velocity", "measured")}
    if "quantization" in table:
        kw["quantization"] = _numbers_of(table["quantization"], "spec.actuator.quantization",
                                         problems)
        if kw["quantization"] is None:
            return Actuator(prefix="spec.actuator")
    try:
        return Actuator(**kw, prefix="spec.actuator")
    except ValidationError as exc:
        problems.extend(exc)
        return Actuator(prefix="spec.actuator")


def _friction(table: Mapping[str, Any], problems: Problems) -> Friction:
    kw = {}
    for key in ("viscous", "coulomb", "smoothing_velocity"):
        if key in table:
            v = _numbers_of(table[key], f"spec.friction.{key}", problems)
            if v is None:
                return Friction(prefix="spec.friction")
            kw[key] = v
    try:
        return Friction(**kw, prefix="spec.friction")
    except ValidationError as exc:
        problems.extend(exc)
        return Friction(prefix="spec.friction")


def _relative_range(value: Any, field_name: str, problems: Problems
                    ) -> tuple[float, float]:
    """A relative range: s for [-s, s], or [low, high] with -1 < low <= high."""
    if isinstance(value, list):
        if len(value) != 2:
            problems.add(field_name, "a relative half-width s or a range [low, high]", value)
            return (0.0, 0.0)
        lo = _number(value[0], f"{field_name}[0]", problems)
        hi = _number(value[1], f"{field_name}[1]", problems)
    else:
        s = _number(value, field_name, problems)
        if s is not None and s < 0:
            problems.add(field_name, "a relative half-width s >= 0", value)
            return (0.0, 0.0)
        lo, hi = (None, None) if s is None else (-s, s)
    if lo is None or hi is None:
        return (0.0, 0.0)
    if lo > hi:
        problems.add(field_name, "a range [low, high] with low <= high", value,
                     hint="an empty range")
        return (0.0, 0.0)
    if lo <= -1:
        problems.add(field_name, "relative deviations above -1 (a parameter stays positive)",
                     value)
        return (0.0, 0.0)
    return (lo, hi)


def _uncertainty(table: Mapping[str, Any], problems: Problems) -> Uncertainty:
    """[spec.uncertainty]: payload, relative ranges per kind or per name, samples, seed."""
    p = "spec.uncertainty"
    kw: dict[str, Any] = {}
    if "payload_mass" in table:
        value = table["payload_mass"]
        pair = value if isinstance(value, list) else [value, value]
        if len(pair) != 2:
            problems.add(f"{p}.payload_mass", "a range [low, high] of masses [kg]", value)
        else:
            lo = _number(pair[0], f"{p}.payload_mass[0]", problems)
            hi = _number(pair[1], f"{p}.payload_mass[1]", problems)
            if lo is not None and hi is not None:
                if lo > hi:
                    problems.add(f"{p}.payload_mass", "a range [low, high] with low <= high",
                                 value, hint="an empty range")
                elif lo < 0:
                    problems.add(f"{p}.payload_mass", "masses >= 0 [kg]", value)
                else:
                    kw["payload_mass"] = (lo, hi)
    if "payload_link" in table:
        link = table["payload_link"]
        if not isinstance(link, str) or not link:
            problems.add(f"{p}.payload_link", "a link name", link)
        else:
            kw["payload_link"] = link
    if "payload_com" in table:
        com = _numbers_of(table["payload_com"], f"{p}.payload_com", problems)
        if not (isinstance(com, list) and len(com) == 3):
            if com is not None:
                problems.add(f"{p}.payload_com", "an offset [x, y, z] in the link's frame [m]",
                             table["payload_com"])
        else:
            kw["payload_com"] = tuple(com)
    for key in RELATIVE_KINDS:
        if key in table:
            kw[key] = _relative_range(table[key], f"{p}.{key}", problems)
    if "parameters" in table:
        named = table["parameters"]
        if not isinstance(named, Mapping):
            problems.add(f"{p}.parameters", "a table of parameter name = relative range",
                         named)
        else:
            kw["parameters"] = {str(k): _relative_range(v, f"{p}.parameters.{k}", problems)
                                for k, v in named.items()}
    for key in ("samples", "seed"):
        if key in table:
            v = table[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                problems.add(f"{p}.{key}", "a whole number >= 0", v)
            else:
                kw[key] = v
    return Uncertainty(**kw)


def _validation(table: Mapping[str, Any], duration: float | None, period: float | None,
                problems: Problems) -> Validation:
    """[spec.validation]: horizon_factor (the horizon a whole number of periods), runs,
    confidence."""
    p = "spec.validation"
    kw: dict[str, Any] = {}
    if "horizon_factor" in table:
        f = _number(table["horizon_factor"], f"{p}.horizon_factor", problems)
        if f is not None and f < 1:
            problems.add(f"{p}.horizon_factor", "a number >= 1 (validation runs at least the "
                         "design's duration)", table["horizon_factor"])
        elif f is not None:
            kw["horizon_factor"] = f
            if duration and period:
                steps = duration * f / period
                if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
                    problems.add(f"{p}.horizon_factor", "a factor that makes the horizon a "
                                 f"whole number of periods ({period:g} s)", f)
    if "runs" in table:
        v = table["runs"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            problems.add(f"{p}.runs", "a whole number >= 1", v)
        else:
            kw["runs"] = v
    if "confidence" in table:
        c = _number(table["confidence"], f"{p}.confidence", problems)
        if c is not None and not 0 < c < 1:
            problems.add(f"{p}.confidence", "a probability 0 < c < 1", table["confidence"])
        elif c is not None:
            kw["confidence"] = c
    return Validation(**kw)


def _scenario(table: Mapping[str, Any], problems: Problems) -> ScenarioPin | None:
    """[spec.scenario]: one plant pinned by its parameter values (a replayed scenario)."""
    if not table:
        return None
    params = table.get("parameters", {})
    if not isinstance(params, Mapping):  # empty: the model itself (a plant without parameters)
        problems.add("spec.scenario.parameters", "a table of parameter name = value", params)
        return None
    values = {str(k): _number(v, f"spec.scenario.parameters.{k}", problems)
              for k, v in params.items()}
    if any(v is None for v in values.values()):
        return None
    return ScenarioPin(name=str(table.get("name", "scenario")), parameters=values)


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
