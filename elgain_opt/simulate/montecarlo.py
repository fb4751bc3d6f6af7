"""Monte Carlo robustness: many closed-loop runs over sampled model parameters and noise seeds.

Each run is exactly :func:`elgain_opt.simulate.horizon.simulate` of the parametric model with one
sampled parameter vector p_i and one noise seed s_i (a test checks this). The runs are evaluated by
the compiled horizon :func:`~elgain_opt.simulate.horizon.build_horizon` (``outputs="peaks"``:
nothing of size N leaves C) mapped over chunks of runs with CasADi's ``map`` and ``"thread"``
parallelism; chunks run one after another (progress on stderr) or on a ``concurrent.futures``-style
executor (anything with ``submit(fn, *args) -> future`` and ``future.result()``; a Dask
``distributed.Client`` is one).

Sound bounds hold for every run: the certificate is computed once for inertia bounds m_lo, m_hi
that contain every sampled plant's M(q) over the joint ranges (the extreme eigenvalues of the
vertex matrices of each sample, when M is affine in trigonometric atoms, widened against
rounding as :mod:`elgain_opt.model.bounds` does), and each run's bound is evaluated at its own
W = sup_t |w_eff(t)|_2.

The paper's model is printed with numbers only; :func:`paper_arm_physical` is its physical
reading (a planar arm whose M, C equal the paper's and whose g matches to the printed digits),
whose masses, lengths, centres of mass and link inertias can be varied.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import Problems, ValidationError
from ..gains import as_gains
from ..model.euler_lagrange import EulerLagrangeModel
from ..numeric.cache import memoized
from ..parsing import number
from .controllers import Controller, ModelFreePID
from .effects import Effects
from .peaks import PeakKind, PeakLayout, Peaks
from .plant import InertiaBounds, Plant, PlantKind, population_inertia_bounds
from .signals import Reference, Signal, expression_signal, make_reference

__all__ = [
    "DEFAULT_VARIED",
    "MonteCarloResult",
    "PopulationRuns",
    "bound_certificate",
    "check_population",
    "monte_carlo",
    "paper_arm_physical",
    "population_inertia_bounds",
    "run_population",
    "run_seeds",
    "sample_parameters",
]

#: Parameters varied by default: link masses, lengths, centre-of-mass distances and inertias
#: (not rotor inertias, not gravity).
DEFAULT_VARIED = r"^(m|l|c|I)\d+$"
PAPER_ARM = dict(masses=[1.0, 2.0], lengths=[1.0, 1.2], com=[0.0, 0.6], inertias=[0.0, 0.24],
                 rotor_inertias=[5.0, 5.0], gravity=9.81)


def paper_arm_physical() -> EulerLagrangeModel:
    """The paper's 2-DOF arm as a planar arm with physical parameters (for Monte Carlo).

    Link 2 a uniform rod (2 kg, 1.2 m, centre of mass 0.6 m, 0.24 kg m^2), link 1 of 1 m with its
    centre of mass on the joint axis, rotor inertia 5 kg m^2 per joint, g = 9.81 m/s^2 (the
    reading in :func:`elgain_opt.model.robots.paper_2dof`'s docstring; M and C are the paper's
    exactly, g differs by m2 lc2 g = 11.772 against the printed 11.77).
    """
    from ..model.robots import planar_arm

    return planar_arm(**PAPER_ARM, name="paper_2dof_physical")


def sample_parameters(model: EulerLagrangeModel, runs: int, *, spread: float | Mapping = 0.2,
                      vary: str | Sequence[str] = DEFAULT_VARIED, seed: int = 0
                      ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Parameter vectors p_i, uniform in [v (1 - s), v (1 + s)] for the varied parameters.

    Parameters
    ----------
    model : EulerLagrangeModel
        Must have physical parameters (``model.parametric``).
    runs : int
        Number of samples.
    spread : float or mapping name -> float
        Relative half-width s (0 <= s < 1); a mapping gives it per parameter.
    vary : str or sequence of str
        A regular expression on parameter names, or the names themselves.
    seed : int
        Seed of the draw.

    Returns
    -------
    (runs, len(p)) array in the order of ``model.parametric.symbols``, and the varied names.
    """
    if model.parametric is None:
        raise ValidationError("model", "a model with physical parameters to vary",
                              f"{model.name!r} has none",
                              hint="for the paper's arm use paper_arm_physical()")
    names = [s.name for s in model.parametric.symbols]
    p0 = np.array([float(v) for v in model.parametric.values])
    if isinstance(vary, str):
        pattern = re.compile(vary)
        varied = [nm for nm in names if pattern.search(nm)]
    else:
        varied = list(vary)
        unknown = sorted(set(varied) - set(names))
        if unknown:
            raise ValidationError("vary", f"parameter names among {names}", unknown)
    problems = Problems()
    spreads = {}
    for nm in varied:
        s = spread.get(nm, 0.0) if isinstance(spread, Mapping) else spread
        try:
            sf = float(s)
        except (TypeError, ValueError):
            sf = math.nan
        if not (0 <= sf < 1):
            problems.add(f"spread[{nm}]" if isinstance(spread, Mapping) else "spread",
                         "a relative half-width 0 <= s < 1", s)
        spreads[nm] = sf
    problems.raise_if_any()
    rng = np.random.default_rng([seed, 1])
    P = np.repeat(p0[None, :], runs, axis=0)
    for nm in varied:
        j = names.index(nm)
        P[:, j] = p0[j] * (1 + spreads[nm] * rng.uniform(-1.0, 1.0, runs))
    return P, tuple(varied)


@dataclass(frozen=True)
class _Loop:
    """What every run of a population shares: the controller, the signals, the grid, the
    noise levels and the effects."""

    controller: Controller
    reference: Reference
    disturbance: Signal
    duration: float
    dt: float
    substeps: int
    noise_std: float
    position_noise_std: float = 0.0
    effects: Effects = field(default_factory=Effects)


@dataclass(frozen=True)
class _Chunk:
    """A picklable piece of a population of runs (runs on any executor).

    Run i of the chunk is :func:`elgain_opt.simulate.horizon.simulate` of ``plant`` at
    parameters ``P[i]`` with noise seed ``seeds[i]`` (velocity noise drawn first, as
    :meth:`~elgain_opt.simulate.horizon.Horizon.noise_samples` does).
    """

    plant: Plant
    loop: _Loop
    P: np.ndarray
    seeds: tuple[int, ...]
    threads: int


def _chunk_horizon(job: _Chunk) -> Any:
    from .horizon import build_horizon

    # symbolic families run the model's own parametric horizon (the plant adds nothing)
    chain = job.plant if job.plant.kind is PlantKind.CHAIN else None
    loop = job.loop
    return build_horizon(job.plant.model, loop.controller, loop.duration, loop.dt,
                         substeps=loop.substeps, parametric=job.plant.parametric,
                         outputs="peaks", compiled="auto", effects=loop.effects, plant=chain)


def _run_chunk(job: _Chunk) -> np.ndarray:
    """Peaks of every run of a chunk, (runs, peaks); see :class:`Horizon`'s ``peaks``."""
    hz = _chunk_horizon(job)
    count = len(job.seeds)
    f = hz.function
    names = list(f.name_in())
    per_run = {"noise", "p"}
    shared = [i for i, nm in enumerate(names) if nm not in per_run]
    mapped = memoized(("mc_map", f.name(), hz.compiled, count, job.threads),
                      lambda: f.map(f"{f.name()}_mc", "thread" if job.threads > 1 else "serial",
                                    count, shared, []))
    loop = job.loop
    noise = np.stack([hz.noise_samples(loop.noise_std, loop.position_noise_std, s)
                      for s in job.seeds])
    r = hz.signal_samples(loop.reference, loop.disturbance)
    values = {"x0": hz.start_state(r), "r": r, "noise": noise,
              **loop.controller.gain_values(hz.n),
              **hz.effect_inputs(loop.effects, job.plant.revolute)}
    if job.plant.parametric:
        values["p"] = np.ascontiguousarray(job.P, dtype=float)
    local = memoized(("mc_buffers", id(mapped)), threading.local)
    if getattr(local, "buffer", None) is None:  # sizing the work memory is costly: once per thread
        local.buffer = mapped.buffer()
    buf, run = local.buffer
    keep = []
    for i, nm in enumerate(names):
        arr = np.ascontiguousarray(values[nm], dtype=float)
        if arr.size != mapped.numel_in(i):
            raise ValidationError(nm, f"{mapped.numel_in(i)} values", arr.size)
        keep.append(arr)
        buf.set_arg(i, memoryview(arr))
    out = np.empty((count, f.numel_out(0)))
    buf.set_res(0, memoryview(out))
    xf = np.empty((count, f.numel_out(1)))
    buf.set_res(1, memoryview(xf))
    run()
    return out


@dataclass(frozen=True, eq=False)
class PopulationRuns:
    """The peaks of a population of runs (one row per run) and how long they took."""

    peaks: Peaks
    raw: np.ndarray
    elapsed: float


def run_population(plant: Plant, controller: Controller, reference: Reference,
                   disturbance: Signal, duration: float, dt: float, *, P: np.ndarray,
                   seeds: Sequence[int], noise_std: float = 0.0,
                   position_noise_std: float = 0.0, effects: Effects | None = None,
                   substeps: int = 1, threads: int = 2, chunk: int | None = None,
                   executor: Any = None,
                   progress: bool | Callable[[int, int], None] = True) -> PopulationRuns:
    """Run ``len(seeds)`` closed loops: run i at parameters ``P[i]`` with noise seed
    ``seeds[i]`` (arguments validated by the caller, e.g. :func:`monte_carlo`).

    Chunks of runs are mapped over CasADi threads (``threads``) one after another, or submitted
    to ``executor`` (``concurrent.futures`` style, e.g. a Dask ``distributed.Client``; one
    thread per chunk there, the executor supplies the parallelism). The result does not depend
    on the chunking or the executor.
    """
    runs = len(seeds)
    P = np.asarray(P, dtype=float).reshape(runs, -1)
    size = int(chunk) if chunk else (max(1, math.ceil(runs / 8)) if executor else 50)
    if size < 1:
        raise ValidationError("chunk", "a whole number >= 1", chunk)
    loop = _Loop(controller, reference, disturbance, duration, dt, substeps, noise_std,
                 position_noise_std, Effects() if effects is None else effects)
    size = min(size, runs)
    jobs = []
    for a in range(0, runs, size):
        # every chunk has the same number of runs (the last is padded by repeating its last
        # run; the copies are dropped): one mapped function per process, whose set-up (about
        # a second) is paid once
        idx = np.minimum(np.arange(a, a + size), runs - 1)
        jobs.append(_Chunk(plant, loop, P[idx], tuple(int(seeds[i]) for i in idx),
                           1 if executor is not None else int(threads)))
    report = _progress_printer(progress)
    t0 = time.perf_counter()
    results: list[np.ndarray] = []
    done = 0
    if executor is None:
        for job in jobs:
            results.append(_run_chunk(job))
            done = min(runs, done + size)
            report(done, runs)
    else:
        futures = [executor.submit(_run_chunk, job) for job in jobs]
        for fut in futures:
            results.append(np.asarray(fut.result()))
            done = min(runs, done + size)
            report(done, runs)
    elapsed = time.perf_counter() - t0
    raw = np.vstack(results)[:runs]
    layout = PeakLayout(plant.model.n, isinstance(controller, ModelFreePID))
    return PopulationRuns(Peaks.from_vector(raw, layout), raw, elapsed)


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Distribution of peaks over the runs, and the sound-bound check of every run.

    Attributes
    ----------
    runs : int
    parameters : ndarray (runs, len(p))
        The sampled parameter vectors (order ``parameter_names``).
    varied : tuple of str
        Names of the varied parameters.
    seeds : ndarray (runs,)
        Noise seed of each run.
    peaks : dict of ndarray (runs,)
        ``x_inf``, ``eps_inf``, ``e_inf``, ``edot_inf``, ``tau_inf``, ``dtau_inf``,
        ``w_eff_sup2`` per run.
    bounds : dict of ndarray
        Per method (``level_set``, ``sdp``): the bound on ||x||_inf of each run and whether
        every component of the run stayed within its bound (``held``).
    inertia : dict
        m_lo, m_hi over the population, whether certified, how.
    elapsed : float
        Wall time of the runs [s] (not the certificate).
    settings : dict
    """

    runs: int
    parameters: np.ndarray
    parameter_names: tuple[str, ...]
    varied: tuple[str, ...]
    seeds: np.ndarray
    peaks: dict[str, np.ndarray]
    bounds: dict[str, dict[str, np.ndarray]]
    inertia: dict[str, Any]
    elapsed: float
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def fraction_held(self) -> float | None:
        """Fraction of runs in which every sound bound held (None without bounds)."""
        if not self.bounds:
            return None
        ok = np.ones(self.runs, dtype=bool)
        for b in self.bounds.values():
            ok &= b["held"]
        return float(ok.mean())

    def distribution(self, key: str) -> dict[str, float]:
        v = self.peaks[key]
        return {"min": float(v.min()), "p05": float(np.percentile(v, 5)),
                "median": float(np.median(v)), "mean": float(v.mean()),
                "p95": float(np.percentile(v, 95)), "max": float(v.max())}

    def to_dict(self) -> dict[str, Any]:
        return {
            "runs": self.runs, "varied": list(self.varied),
            "distribution": {k: self.distribution(k) for k in self.peaks},
            "bounds": {m: {"sound": bool(b["sound"]), "held_fraction": float(b["held"].mean()),
                           "x_bound": {"min": float(b["x"].min()), "max": float(b["x"].max())},
                           "worst_ratio": float(b["worst_ratio"].max())}
                       for m, b in self.bounds.items()},
            "fraction_all_bounds_held": self.fraction_held, "inertia": self.inertia,
            "elapsed_s": self.elapsed, "settings": self.settings,
        }

    def summary(self) -> str:
        lines = [f"Monte Carlo: {self.runs} runs, {', '.join(self.varied) or 'no parameter'} "
                 f"+-{self.settings.get('spread')}, noise seeds varied ({self.elapsed:.2f} s)"]
        for k in ("x_inf", "tau_inf", "dtau_inf"):
            d = self.distribution(k)
            lines.append(f"  {k:9s} min {d['min']:.4g}  median {d['median']:.4g}  p95 "
                         f"{d['p95']:.4g}  max {d['max']:.4g}")
        for m, b in self.bounds.items():
            lines.append(f"  sound bound {m}: held in {int(b['held'].sum())}/{self.runs} runs "
                         f"(largest peak/bound {b['worst_ratio'].max():.3g}"
                         f"{'' if b['sound'] else ', NOT sound'})")
        return "\n".join(lines)


def _progress_printer(progress: bool | Callable[[int, int], None]) -> Callable[[int, int], None]:
    if callable(progress):
        return progress
    start = time.perf_counter()

    def show(done: int, total: int) -> None:
        if progress:
            print(f"monte carlo: {done}/{total} runs ({time.perf_counter() - start:.1f} s)",
                  file=sys.stderr, flush=True)

    return show


@dataclass(frozen=True)
class _Study:
    """The validated settings of a Monte Carlo study."""

    model: EulerLagrangeModel
    loop: _Loop
    runs: int
    threads: int


def _study(model: Any, gains: Any, reference: Any, duration: Any, dt: Any, runs: Any,
           disturbance: Any, noise_std: Any, threads: Any, substeps: Any,
           effects: Any) -> _Study:
    """Validate the arguments of :func:`monte_carlo` (each error names its argument)."""
    from .horizon import _effects, _grid, _substeps

    if not isinstance(model, EulerLagrangeModel):
        raise ValidationError("model", "an EulerLagrangeModel", type(model).__name__)
    controller = gains if isinstance(gains, ModelFreePID) else ModelFreePID(as_gains(gains))
    controller.check_model(model)
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValidationError("runs", "a whole number >= 1", runs)
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValidationError("threads", "a whole number >= 1", threads)
    duration, dt, _steps = _grid(duration, dt)
    sub = _substeps(substeps)
    ref = make_reference(reference, model.n)
    dist = expression_signal(disturbance, model.n)
    vstd = number(noise_std, "noise_std", "nonnegative", "standard deviation")
    loop = _Loop(controller, ref, dist, duration, dt, sub, vstd,
                 effects=_effects(effects, model.n, "zoh"))
    return _Study(model, loop, int(runs), int(threads))


def run_seeds(seed: int, runs: int) -> np.ndarray:
    """The noise seed of each run of a study seeded ``seed``."""
    return np.random.default_rng([seed, 2]).integers(0, 2**31 - 1, int(runs))


def monte_carlo(model: EulerLagrangeModel, gains: Any, reference: Any = "paper",
                duration: float = 8.0, dt: float = 1e-3, *, runs: int = 1000,
                spread: float | Mapping = 0.2, vary: str | Sequence[str] = DEFAULT_VARIED,
                disturbance: Any = None, noise_std: float = 0.0, seed: int = 0,
                threads: int = 2, chunk: int | None = None, executor: Any = None,
                progress: bool | Callable[[int, int], None] = True, substeps: int = 1,
                bounds: bool = True, sdp: bool = True,
                effects: Effects | None = None) -> MonteCarloResult:
    """Run ``runs`` simulations over sampled parameters and noise seeds.

    Parameters
    ----------
    model : EulerLagrangeModel
        A model with physical parameters (e.g. :func:`paper_arm_physical`, ``planar_arm``).
    gains : ModelFreePID, or gains in any form :func:`elgain_opt.gains.as_gains` accepts
        The model-free PID under test.
    reference, duration, dt, disturbance, substeps
        As for :func:`elgain_opt.simulate.horizon.simulate`.
    runs : int
        Number of runs.
    spread, vary
        Parameter sampling (:func:`sample_parameters`).
    noise_std : float
        Velocity-noise standard deviation; run i uses seed ``seeds[i]``.
    seed : int
        Seed of the parameter draw and of the per-run noise seeds.
    threads : int
        CasADi ``map`` threads per chunk.
    chunk : int, optional
        Runs per chunk (default 50, or runs / 8 on an executor).
    executor : optional
        ``concurrent.futures``-style executor (or Dask client); chunks are submitted to it.
    progress : bool or callable(done, total)
        Progress on stderr (default) or to a callback.
    bounds, sdp : bool
        Check the certificate's sound bounds (level set; and SDP if ``sdp``) in every run.
    effects : Effects, optional
        Actuator chain and friction of every run (:mod:`elgain_opt.simulate.effects`).
    """
    st = _study(model, gains, reference, duration, dt, runs, disturbance, noise_std, threads,
                substeps, effects)
    P, varied = sample_parameters(model, st.runs, spread=spread, vary=vary, seed=seed)
    seeds = run_seeds(seed, st.runs)
    plant = Plant.of_model(model)
    lp = st.loop
    pop = run_population(plant, lp.controller, lp.reference, lp.disturbance, lp.duration,
                         lp.dt, P=P, seeds=seeds, noise_std=lp.noise_std, effects=lp.effects,
                         substeps=lp.substeps, threads=st.threads, chunk=chunk,
                         executor=executor, progress=progress)
    peaks = _peak_table(pop.peaks)
    bound_tab: dict[str, dict[str, np.ndarray]] = {}
    inertia: dict[str, Any] = {}
    if bounds:
        bound_tab, inertia = _check_all(lp.controller, plant.inertia_bounds(P), pop.peaks, sdp)
    names = tuple(s.name for s in model.parametric.symbols)
    settings = {"model": model.name, "controller": lp.controller.describe(),
                "reference": lp.reference.describe(), "disturbance": lp.disturbance.describe(),
                "noise_std": lp.noise_std, "duration": lp.duration, "dt": lp.dt,
                "substeps": lp.substeps,
                "spread": spread if not isinstance(spread, Mapping) else dict(spread),
                "seed": seed, "threads": st.threads,
                "chunk": int(chunk) if chunk else (max(1, math.ceil(st.runs / 8)) if executor
                                                   else 50),
                "executor": None if executor is None else type(executor).__name__,
                "effects": lp.effects.to_dict()}
    return MonteCarloResult(st.runs, P, names, varied, seeds, peaks, bound_tab, inertia,
                            pop.elapsed, settings)


def _peak_table(pk: Peaks) -> dict[str, np.ndarray]:
    """The per-run headline peaks of :class:`MonteCarloResult` (``peaks``)."""
    return {"x_inf": pk.x_inf, "eps_inf": pk.eps.max(axis=1), "e_inf": pk.e.max(axis=1),
            "edot_inf": pk.edot.max(axis=1), "tau_inf": pk.tau.max(axis=1),
            "dtau_inf": pk.dtau.max(axis=1), "w_eff_sup2": pk.w_eff_2}


def bound_certificate(controller: ModelFreePID, inertia: InertiaBounds, sdp: bool = True
                      ) -> Any:
    """The peak-bound certificate of ``controller``'s gains for inertia bounds covering a
    population (:meth:`Plant.inertia_bounds`)."""
    from .horizon import bounds_certificate

    return bounds_certificate(controller.gains, inertia, sdp)


def check_population(cert: Any, peaks: Peaks) -> dict[str, dict[str, Any]]:
    """Each sound bound of ``cert`` against every run of a population, per method: the bound
    on ||x||_inf (``x``), whether it held (``held``), the largest peak/bound (``worst_ratio``)
    and whether it is ``sound``. Every run starts at rest on the reference: x(0) = 0."""
    from .horizon import check_bounds

    tab: dict[str, dict[str, list]] = {}
    W = np.atleast_1d(peaks.w_eff_2)
    finite = np.isfinite(W)
    probe = float(W[finite][0]) if finite.any() else 0.0
    for i in range(len(W)):
        pj = {comp: peaks.joint(kind)[i].tolist() for comp, kind in
              (("eps", PeakKind.EPS), ("e", PeakKind.E), ("edot", PeakKind.EDOT))}
        checks = check_bounds(cert, float(W[i]) if finite[i] else probe, pj, None)
        if not finite[i]:  # a run that overflowed: no W, no bound, nothing held
            checks = [dict(b, x=math.inf, held=False, worst_ratio=math.inf) for b in checks]
        for b in checks:
            t = tab.setdefault(b["method"], {"x": [], "held": [], "worst_ratio": [],
                                              "sound": b["sound"]})
            t["x"].append(b["x"])
            t["held"].append(b["held"])
            t["worst_ratio"].append(b["worst_ratio"])
    return {m: {"x": np.array(t["x"]), "held": np.array(t["held"], dtype=bool),
                "worst_ratio": np.array(t["worst_ratio"]), "sound": t["sound"]}
            for m, t in tab.items()}


def _check_all(controller: ModelFreePID, inertia: InertiaBounds, peaks: Peaks, sdp: bool
               ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    cert = bound_certificate(controller, inertia, sdp)
    return check_population(cert, peaks), {"m_lo": inertia.lo, "m_hi": inertia.hi,
                                           "certified": inertia.certified,
                                           "method": inertia.method}
