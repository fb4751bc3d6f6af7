"""Out-of-sample scenario sets: the plants and noise seeds a design is validated on.

A specification's [spec.uncertainty] (payload range, relative ranges on the robot's physical
parameters), [spec.actuator], [spec.friction] and [spec.validation] define a set of runs:

* the **nominal** plant (every parameter at its value, the payload at the middle of its range);
* the **corners** that matter: the lightest plant (every relative range and the payload at
  their low ends: the smallest m_*, the fastest joint modes, where sampling and delay hurt most)
  and the heaviest (all at their high ends: the most torque), and, with both a payload and
  relative ranges, the heavy payload on the light arm and the light payload on the heavy arm;
* a **Monte Carlo** population of ``samples`` plants, each relative factor and the payload
  drawn uniformly from its range;

each run with a fresh noise seed (never the spec's own seed nor the design's validation seed
seed + 1) over ``horizon_factor`` x the design duration (default 2), with the spec's actuator
effects and friction. ``runs`` (default one per plant) cycles through the plants with fresh
seeds. The certificate's sound bounds are checked against inertia bounds (3.3) that contain
every plant of the set (:meth:`ScenarioSet.inertia_bounds`).

Every scenario is replayable: :meth:`Scenario.to_spec` is a spec (the ``{"spec": ...}`` table,
JSON-ready) that reproduces exactly that run: the same plant (its parameters pinned in
[spec.scenario]), noise seed, horizon and effects.

API for the design's validation step::

    sset = ScenarioSet.from_spec(spec)             # or from_spec(spec, runs=500, model=model)
    result = sset.run(gains)                       # RobustnessResult
    result.all_limits_met, result.worst("x_inf").scenario.to_spec()
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..gains import PIDGains, as_gains
from ..model.euler_lagrange import EulerLagrangeModel
from ..simulate.controllers import ModelFreePID
from ..simulate.effects import Effects
from ..simulate.peaks import PeakKind, Peaks
from ..simulate.plant import InertiaBounds, ParameterKind, Plant
from ..simulate.signals import Reference, Signal, expression_signal, make_reference
from .limits import Limit, LimitKind, check_limits, spec_limits
from .spec import PerformanceSpec, ScenarioPin

__all__ = ["QUANTILES", "RobustnessResult", "Scenario", "ScenarioKind", "ScenarioSet",
           "WorstCase"]

#: Quantile levels reported by :meth:`RobustnessResult.quantiles`.
QUANTILES = (0.5, 0.9, 0.99)


class ScenarioKind(StrEnum):
    NOMINAL = "nominal"
    CORNER = "corner"
    MONTE_CARLO = "monte_carlo"
    PINNED = "pinned"


@dataclass(frozen=True)
class Scenario:
    """One validation run: a plant (its parameter row), a noise seed, the horizon.

    Attributes
    ----------
    index : int
        Position in the set (run number).
    name : str
        ``nominal``, ``light``, ``heavy``, ``heavy payload, light arm``, ``mc 17``, ...
        (``#k`` when a plant is run again with another seed).
    kind : ScenarioKind
    parameters : tuple of float
        The plant's physical parameters (empty for a plant without parameters).
    noise_seed : int
    payload_mass : float
        The payload folded into ``parameters`` [kg].
    deviations : mapping
        The relative deviation of each varied parameter group (for reports).
    duration : float
        The horizon [s].
    """

    index: int
    name: str
    kind: ScenarioKind
    parameters: tuple[float, ...]
    noise_seed: int
    payload_mass: float
    deviations: Mapping[str, float]
    duration: float
    spec: PerformanceSpec = field(repr=False, compare=False)
    parameter_names: tuple[str, ...] = field(default=(), repr=False)

    def to_spec(self) -> dict[str, Any]:
        """A spec (``{"spec": {...}}``) that reproduces exactly this run.

        The plant is pinned by its parameter values in [spec.scenario], the noise seed and the
        horizon are the run's, the uncertainty is gone and the validation is this one run
        (``horizon_factor = 1``, ``runs = 1``). ``PerformanceSpec.from_dict`` reads it back;
        ``ScenarioSet.from_spec`` of it is this single scenario.
        """
        table = self.spec.to_table()
        s = table["spec"]
        s["name"] = f"{self.spec.name} [{self.name}]"
        s["duration"] = self.duration
        s["noise"]["seed"] = self.noise_seed
        s.pop("uncertainty", None)
        s["validation"] = {"horizon_factor": 1.0, "runs": 1,
                           "confidence": self.spec.validation.confidence}
        s["scenario"] = {"name": self.name, "parameters": dict(zip(
            self.parameter_names, self.parameters, strict=True))}
        return table

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "name": self.name, "kind": self.kind.value,
                "noise_seed": self.noise_seed, "payload_mass": self.payload_mass,
                "deviations": dict(self.deviations), "duration": self.duration}


@dataclass(frozen=True)
class _Member:
    """A plant of the set before seeds are given to runs."""

    name: str
    kind: ScenarioKind
    row: np.ndarray
    payload: float
    deviations: Mapping[str, float]


@dataclass(frozen=True, eq=False)
class ScenarioSet:
    """The validation scenarios of a specification (see the module text).

    Attributes
    ----------
    spec : PerformanceSpec
        The specification, per-joint lists broadcast.
    model : EulerLagrangeModel
        Its nominal model (what the design sees).
    plant : Plant
        The plant family the runs vary (the physical planar form for ``paper_2dof``).
    scenarios : tuple of Scenario
    duration : float
        ``horizon_factor`` x the design duration.
    effects : Effects
    reference, disturbance
        The signals every run follows.
    """

    spec: PerformanceSpec
    model: EulerLagrangeModel
    plant: Plant
    scenarios: tuple[Scenario, ...]
    duration: float
    effects: Effects
    reference: Reference
    disturbance: Signal

    # ---- construction -----------------------------------------------------------------
    @classmethod
    def from_spec(cls, spec: PerformanceSpec, *, runs: int | None = None,
                  model: EulerLagrangeModel | None = None) -> ScenarioSet:
        """The scenario set of ``spec`` (``runs`` overrides [spec.validation] runs).

        Raises
        ------
        ValidationError
            Naming the spec field: a payload on a link that does not exist, a relative range
            on parameters the model does not have, a friction or quantization list of the
            wrong length, a pinned scenario whose parameters do not match the plant.
        """
        if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int)
                                 or runs < 1):
            raise ValidationError("runs", "a whole number >= 1", runs)
        model = spec.load_model() if model is None else model
        spec = spec.for_joints(model.n, default_torque=model.torque_limits)
        plant = _plant(spec, model)
        members = _members(spec, plant)
        duration = spec.duration * spec.validation.horizon_factor
        count = runs or spec.validation.runs or len(members)
        seeds = _seeds(spec, count)
        scenarios = []
        for i in range(count):
            m = members[i % len(members)]
            again = i // len(members)
            scenarios.append(Scenario(
                i, m.name + (f" #{again + 1}" if again else ""), m.kind,
                tuple(float(v) for v in m.row), int(seeds[i]), m.payload,
                dict(m.deviations), duration, spec, plant.parameter_names))
        reference = make_reference(spec.reference, model.n, field="spec.reference")
        disturbance = expression_signal(_disturbance(spec, model.n), model.n,
                                        field="spec.disturbance.expressions")
        return cls(spec, model, plant, tuple(scenarios), duration, spec.effects(),
                   reference, disturbance)

    def __getstate__(self) -> dict[str, Any]:
        # the design's compiled loop (DesignProblem.loop) is memoised in __dict__; it holds a
        # loaded library and is rebuilt on demand, so it stays out of pickles
        return {k: v for k, v in self.__dict__.items() if k != "_design_loop"}

    # ---- views --------------------------------------------------------------------------
    def parameter_rows(self) -> np.ndarray:
        """(runs, len(p)) parameter rows of the runs."""
        return np.array([s.parameters for s in self.scenarios], dtype=float).reshape(
            len(self.scenarios), -1)

    def seeds(self) -> np.ndarray:
        return np.array([s.noise_seed for s in self.scenarios], dtype=np.int64)

    def inertia_bounds(self) -> InertiaBounds:
        """Certified m_lo, m_hi (3.3) containing every plant of the set."""
        rows = np.unique(self.parameter_rows(), axis=0)
        return self.plant.inertia_bounds(rows if rows.size else np.zeros((1, 0)))

    def limits(self) -> tuple[Limit, ...]:
        return spec_limits(self.spec.torque_limit, self.spec.torque_rate_limit)

    def certificate(self, gains: PIDGains, sdp: bool = True) -> Any:
        """The peak-bound certificate of ``gains`` over the whole set."""
        from ..simulate.horizon import bounds_certificate

        return bounds_certificate(gains, self.inertia_bounds(), sdp)

    # ---- runs ---------------------------------------------------------------------------
    def run(self, gains: Any, *, executor: Any = None, threads: int = 2,
            chunk: int | None = None, progress: bool | Callable[[int, int], None] = False,
            bounds: bool = True) -> RobustnessResult:
        """Every scenario of the set with ``gains`` (any form of
        :func:`elgain_opt.gains.as_gains`); the result judges every limit.

        ``executor`` is a ``concurrent.futures``-style executor (a Dask ``Client``): chunks of
        runs are submitted to it; the result is the same with or without one.
        """
        from ..simulate.montecarlo import check_population, run_population

        gains = as_gains(gains, n=self.model.n)
        controller = ModelFreePID(gains)
        controller.check_model(self.model)
        s = self.spec
        pop = run_population(self.plant, controller, self.reference, self.disturbance,
                             self.duration, s.period, P=self.parameter_rows(),
                             seeds=self.seeds(), noise_std=s.velocity_noise_std,
                             position_noise_std=s.position_noise_std, effects=self.effects,
                             threads=threads, chunk=chunk, executor=executor,
                             progress=progress)
        held = None
        cert = None
        if bounds:
            cert = self.certificate(gains)
            tab = check_population(cert, pop.peaks)
            held = np.logical_and.reduce([b["held"] for b in tab.values()]) if tab else None
            if held is not None:  # only where the inertia bounds apply: q in the ranges
                held = held & self._inside_ranges(pop.peaks)
        return RobustnessResult(self, gains, pop.peaks, self.limits(),
                                check_limits(pop.peaks, self.limits()), held, pop.elapsed,
                                self.inertia_bounds() if bounds else None)

    def _inside_ranges(self, peaks: Peaks) -> np.ndarray:
        """Runs that provably kept q inside the joint ranges (where the certificate's inertia
        bounds hold): sup|q_d - centre| + sup|e| <= half-width on every joint. A diverged or
        range-leaving run does not count as a bound that held."""
        t = np.arange(round(self.duration / self.spec.period) + 1) * self.spec.period
        q_d = self.reference.evaluate(t)[0]
        rng = self.model.ranges_float
        centre, half = rng.mean(axis=1), (rng[:, 1] - rng[:, 0]) / 2
        reach = np.max(np.abs(q_d - centre), axis=0)
        inside = np.all(reach + np.nan_to_num(peaks.e, nan=np.inf) <= half, axis=1)
        return _finite_runs(peaks) & inside

    def simulate(self, gains: PIDGains, scenario: Scenario | int, *, bounds: bool = True
                 ) -> Any:
        """One scenario with every time series (:func:`elgain_opt.simulate.horizon.simulate`);
        its peaks equal the set's run of it."""
        from ..simulate.horizon import simulate

        sc = self.scenarios[scenario] if isinstance(scenario, int) else scenario
        gains = as_gains(gains, n=self.model.n)
        s = self.spec
        parametric = self.plant.parametric
        return simulate(self.plant.model, gains, self.reference, self.duration, s.period,
                        disturbance=self.disturbance, noise_std=s.velocity_noise_std,
                        position_noise_std=s.position_noise_std, seed=sc.noise_seed,
                        actuator=self.effects.actuator, friction=self.effects.friction,
                        plant=self.plant if parametric else None,
                        p=np.array(sc.parameters) if parametric else None, bounds=bounds)


# ---- the steps of from_spec ------------------------------------------------------------------
def _plant(spec: PerformanceSpec, model: EulerLagrangeModel) -> Plant:
    """The plant family: the URDF's chain, the paper arm's physical form, or the model's own
    parametric form when something varies; the model itself otherwise."""
    varies = spec.uncertainty.active or (spec.scenario is not None
                                         and spec.scenario.parameters)
    if not varies:
        return Plant.of_model(model)
    if spec.model.lower().endswith(".urdf"):
        from ..model.urdf import read_chain

        chain = read_chain(spec.model, list(spec.locked_joints) or None)
        return Plant.of_chain(chain.with_armature(spec.armature), model)
    if spec.model == "paper_2dof":
        from ..simulate.montecarlo import paper_arm_physical

        return Plant.of_model(paper_arm_physical())
    if model.parametric is not None:
        return Plant.of_model(model)
    raise ValidationError("spec.uncertainty", "a model with physical parameters (a URDF, "
                          "paper_2dof or a model file with [model.parameters])",
                          f"model {model.name!r} has none")


def _members(spec: PerformanceSpec, plant: Plant) -> list[_Member]:
    """Nominal, corners and the Monte Carlo population (or the one pinned plant)."""
    if spec.scenario is not None:
        return [_pinned(spec.scenario, plant)]
    unc = spec.uncertainty
    groups = _varied_groups(spec, plant)
    site = None
    if unc.payload:
        site = plant.payload_site(unc.payload_link, unc.payload_com,
                                  prefix="spec.uncertainty.payload")
    lo_p, hi_p = unc.payload_mass

    def member(name: str, kind: ScenarioKind, dev: Mapping[str, float], payload: float
               ) -> _Member:
        row = plant.p0.copy()
        for label, (group, _range) in groups.items():
            cols = list(group.columns)
            row[cols] = plant.p0[cols] * (1 + dev[label])
        if site is not None and payload:
            row = plant.with_payload(row[None], np.array([payload]), site)[0]
        return _Member(name, kind, row, float(payload), dict(dev))

    out = [member("nominal", ScenarioKind.NOMINAL, {k: 0.0 for k in groups},
                  (lo_p + hi_p) / 2)]
    if groups or unc.payload:
        low = {k: r[0] for k, (_, r) in groups.items()}
        high = {k: r[1] for k, (_, r) in groups.items()}
        corners = [("light", low, lo_p), ("heavy", high, hi_p)]
        if groups and unc.payload:
            corners += [("heavy payload, light arm", low, hi_p),
                        ("light payload, heavy arm", high, lo_p)]
        for name, dev, pay in corners:
            m = member(name, ScenarioKind.CORNER, dev, pay)
            if not any(np.array_equal(m.row, o.row) for o in out):
                out.append(m)
    rng = np.random.default_rng([unc.seed, 5])
    for i in range(unc.population):
        dev = {k: float(rng.uniform(r[0], r[1])) for k, (_, r) in groups.items()}
        pay = float(rng.uniform(lo_p, hi_p)) if unc.payload else lo_p
        out.append(member(f"mc {i}", ScenarioKind.MONTE_CARLO, dev, pay))
    return out


def _varied_groups(spec: PerformanceSpec, plant: Plant) -> dict[str, tuple[Any, tuple]]:
    """Parameter group label -> (group, relative range) for every range of the spec."""
    unc = spec.uncertainty
    out: dict[str, tuple[Any, tuple]] = {}
    have = plant.kinds()
    for key, rng in unc.relative.items():
        kind = ParameterKind(key)
        if kind not in have:
            present = sorted(k.value for k in have if k is not ParameterKind.OTHER)
            raise ValidationError(f"spec.uncertainty.{key}", "a kind of parameter the model "
                                  "has (" + (", ".join(present) or "none") + ")",
                                  f"model {plant.model.name!r} has no {key}",
                                  hint="name its parameters in spec.uncertainty.parameters"
                                  if ParameterKind.OTHER in have else None)
        for g in plant.groups:
            if g.kind is kind:
                out[g.label] = (g, rng)
    by_name = {g.label: g for g in plant.groups}
    for name, rng in unc.parameters.items():
        if name not in by_name:
            raise ValidationError(f"spec.uncertainty.parameters.{name}", "a parameter of the "
                                  "model (one of " + ", ".join(by_name) + ")", name)
        out[name] = (by_name[name], rng)
    return out


def _pinned(pin: ScenarioPin, plant: Plant) -> _Member:
    names = plant.parameter_names
    given = dict(pin.parameters)
    if set(given) != set(names):
        missing = sorted(set(names) - set(given))
        extra = sorted(set(given) - set(names))
        raise ValidationError("spec.scenario.parameters", "every parameter of the plant ("
                              + ", ".join(names) + ")",
                              ("missing " + ", ".join(missing) if missing else "")
                              + ("; unknown " + ", ".join(extra) if extra else ""))
    row = np.array([given[nm] for nm in names], dtype=float)
    return _Member(pin.name, ScenarioKind.PINNED, row, 0.0, {})


def _seeds(spec: PerformanceSpec, count: int) -> np.ndarray:
    """Fresh noise seeds: never the spec's seed nor the design's validation seed (seed + 1);
    a pinned scenario keeps the spec's own seed (its replay)."""
    if spec.scenario is not None:
        return np.full(count, spec.noise_seed)
    taken = {spec.noise_seed, spec.noise_seed + 1}
    rng = np.random.default_rng([spec.uncertainty.seed, 6])
    out: list[int] = []
    while len(out) < count:
        s = int(rng.integers(0, 2**31 - 1))
        if s not in taken:
            taken.add(s)
            out.append(s)
    return np.array(out, dtype=np.int64)


def _disturbance(spec: PerformanceSpec, n: int) -> list[str] | None:
    if spec.disturbance is not None:
        return list(spec.disturbance)
    if spec.disturbance_bound:
        # the design validates against the same representative d(t) (gain_design)
        from .problem import _representative_disturbance

        return list(_representative_disturbance(spec.disturbance_bound, n))
    return None


# ---- results -------------------------------------------------------------------------------
@dataclass(frozen=True)
class WorstCase:
    """The worst run of one quantity: its value (and joint, limit, ratio) and scenario."""

    quantity: str
    value: float
    scenario: Scenario
    joint: int | None = None
    limit: float | None = None

    @property
    def ratio(self) -> float | None:
        return None if self.limit is None else self.value / self.limit

    def to_dict(self, with_spec: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {"value": self.value}
        if self.joint is not None:
            out.update(joint=self.joint, limit=self.limit, ratio=self.ratio)
        out["scenario"] = self.scenario.to_dict()
        if with_spec:
            out["scenario"]["spec"] = self.scenario.to_spec()
        return out


@dataclass(frozen=True, eq=False)
class RobustnessResult:
    """The runs of a scenario set with one set of gains, judged against every limit.

    Attributes
    ----------
    scenario_set : ScenarioSet
    gains : PIDGains
    peaks : Peaks
        One row per run (commanded torque and its rate).
    limits : tuple of Limit
    met : numpy.ndarray (runs, limits)
        Whether each run respects each limit.
    bounds_held : numpy.ndarray (runs,) or None
        Whether every sound bound of the certificate (over the whole set) held in a run that
        provably stayed inside the joint ranges (a diverged run never counts as held).
    elapsed : float
        Wall time of the runs [s].
    inertia : InertiaBounds or None
        The inertia bounds the certificate used.
    """

    scenario_set: ScenarioSet
    gains: PIDGains
    peaks: Peaks
    limits: tuple[Limit, ...]
    met: np.ndarray
    bounds_held: np.ndarray | None
    elapsed: float
    inertia: InertiaBounds | None = None

    @property
    def runs(self) -> int:
        return len(self.scenario_set.scenarios)

    @property
    def finite(self) -> np.ndarray:
        """Runs whose peaks are finite (the loop did not diverge to overflow)."""
        return _finite_runs(self.peaks)

    @property
    def run_met(self) -> np.ndarray:
        """Per run: every limit met (and the run finite)."""
        return self.finite & np.all(self.met, axis=1)

    @property
    def all_limits_met(self) -> bool:
        return bool(np.all(self.run_met))

    @property
    def fraction_limits_met(self) -> float:
        return float(np.mean(self.run_met))

    @property
    def fraction_bounds_held(self) -> float | None:
        return None if self.bounds_held is None else float(np.mean(self.bounds_held))

    def failure_probability_bound(self, confidence: float | None = None) -> float:
        """Upper bound, at ``confidence`` (default the spec's), on the probability that a run
        breaks a limit: Clopper-Pearson for the failures seen in these runs (treated as
        independent draws; with none, 1 - (1 - c)^(1/runs))."""
        from scipy.stats import beta

        c = self.scenario_set.spec.validation.confidence if confidence is None else confidence
        k, n = int(np.sum(~self.run_met)), self.runs
        return 1.0 if k >= n else float(beta.ppf(c, k + 1, n - k))

    def worst(self, quantity: str) -> WorstCase:
        """``"x_inf"``, ``"torque"`` or ``"torque_rate"``: the run with the largest value
        (for the limits: the largest ratio to its limit, over joints; a non-finite run is
        the worst)."""
        sc = self.scenario_set.scenarios
        if quantity == "x_inf":
            v = _nan_as_inf(np.asarray(self.peaks.x_inf, dtype=float))
            i = int(np.argmax(v))
            return WorstCase("x_inf", float(v[i]), sc[i])
        kinds = {k.key: k for k in LimitKind}
        if quantity not in kinds:
            raise ValidationError("quantity", "one of x_inf, torque, torque_rate", quantity)
        kind = kinds[quantity]
        values = _nan_as_inf(self.peaks.joint(kind.peak))
        lim = np.array(self.scenario_set.spec.torque_limit if kind is LimitKind.TORQUE else
                       self.scenario_set.spec.torque_rate_limit, dtype=float)
        ratio = values / np.where(np.isfinite(lim), lim, 1.0)
        i, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        limit = float(lim[j]) if math.isfinite(lim[j]) else None
        return WorstCase(quantity, float(values[i, j]), sc[i], int(j), limit)

    def quantiles(self) -> dict[str, Any]:
        """Quantiles (:data:`QUANTILES`) of ||x||_inf, and per joint of the peak torque and
        torque rate, over the runs."""
        def q(a: np.ndarray) -> list:
            return np.quantile(_nan_as_inf(a), QUANTILES, axis=0).tolist()

        return {"levels": list(QUANTILES), "x_inf": q(np.asarray(self.peaks.x_inf)),
                "torque": q(self.peaks.tau), "torque_rate": q(self.peaks.dtau)}

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``elgain robustness``."""
        s = self.scenario_set
        return {
            "runs": self.runs,
            "all_limits_met": self.all_limits_met,
            "fraction_limits_met": self.fraction_limits_met,
            "worst": {q: self.worst(q).to_dict() for q in ("x_inf", "torque", "torque_rate")},
            "fraction_bounds_held": self.fraction_bounds_held,
            "quantiles": self.quantiles(),
            "limits": {"torque": list(s.spec.torque_limit),
                       "torque_rate": list(s.spec.torque_rate_limit)},
            "broken": [{"limit": lim.name, "runs": int(np.sum(~self.met[:, k]))}
                       for k, lim in enumerate(self.limits) if not np.all(self.met[:, k])],
            "failure_probability": {"confidence": s.spec.validation.confidence,
                                    "bound": self.failure_probability_bound()},
            "horizon_s": s.duration, "design_duration_s": s.spec.duration,
            "scenarios": {k.value: sum(1 for x in s.scenarios if x.kind is k)
                          for k in ScenarioKind},
            "plant": {"kind": s.plant.kind.value, "model": s.plant.model.name,
                      "varied": sorted({g for sc in s.scenarios for g in sc.deviations})},
            "effects": s.effects.to_dict(),
            "inertia_bounds": None if self.inertia is None else self.inertia._asdict(),
            "gains": self.gains.to_dict(),
            "elapsed_s": self.elapsed,
        }

    def rows(self) -> list[dict[str, Any]]:
        """One row per run (the CSV of ``elgain robustness --out``)."""
        pk = self.peaks
        out = []
        for i, sc in enumerate(self.scenario_set.scenarios):
            row: dict[str, Any] = {"run": i, "scenario": sc.name, "kind": sc.kind.value,
                                   "noise_seed": sc.noise_seed,
                                   "payload_mass": sc.payload_mass,
                                   "x_inf": float(pk.x_inf[i])}
            for kind, label in ((PeakKind.TAU, "torque"), (PeakKind.DTAU, "torque_rate")):
                for j, v in enumerate(pk.joint(kind)[i]):
                    row[f"{label}[{j}]"] = float(v)
            row["limits_met"] = bool(self.run_met[i])
            row["bounds_held"] = None if self.bounds_held is None else bool(
                self.bounds_held[i])
            out.append(row)
        return out


def _finite_runs(pk: Peaks) -> np.ndarray:
    return np.isfinite(pk.x_inf) & np.all(np.isfinite(pk.tau), axis=1) & np.all(
        np.isfinite(pk.dtau), axis=1)


def _nan_as_inf(a: Any) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return np.where(np.isnan(a), np.inf, a)

