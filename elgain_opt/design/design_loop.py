"""The closed loop the design simulates: the scenario set's plant over the validation horizon.

The design's own simulations -- the torque-load refinement and the ``tracking`` design runs
on the *nominal* plant of the spec's scenario set (:mod:`elgain_opt.design.scenarios`: every
parameter at its value, the payload at the middle of its range), and the validation runs on
every plant of the set -- run with the spec's actuator effects and friction over the
validation horizon T_v. :class:`DesignLoop` holds that compiled horizon (one, memoized) and
evaluates it for given gains, noise and plant parameters, one buffered call per run (a few
milliseconds each: cheaper than setting up a mapped population for the twenty-odd runs of a
design).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ..gains import PIDGains
from ..simulate.horizon import Horizon, build_horizon
from ..simulate.peaks import Peaks
from .scenarios import Scenario, ScenarioSet

__all__ = ["DesignLoop"]


@dataclass(frozen=True, eq=False)
class DesignLoop:
    """The plant family of a scenario set as a compiled horizon of the gains.

    Attributes
    ----------
    horizon : Horizon
        Series outputs over T_v, with the set's effects (and parameters, for a plant family).
    r : numpy.ndarray
        The signal samples (reference, disturbance).
    fixed : dict
        The inputs other than gains, noise and parameters (x0, effects).
    nominal : numpy.ndarray or None
        The nominal scenario's parameters (None for a plant without parameters).
    """

    horizon: Horizon
    r: np.ndarray
    fixed: dict[str, Any]
    nominal: np.ndarray | None

    @classmethod
    def of(cls, sset: ScenarioSet) -> DesignLoop:
        plant = sset.plant
        chain = plant if plant.chain is not None else None
        hz = build_horizon(plant.model, "pid", sset.duration, sset.spec.period,
                           parametric=plant.parametric, outputs="series", compiled="auto",
                           effects=sset.effects, plant=chain)
        r = hz.signal_samples(sset.reference, sset.disturbance)
        fixed: dict[str, Any] = {"x0": hz.start_state(r),
                                 **hz.effect_inputs(sset.effects, plant.revolute)}
        nominal = np.array(sset.scenarios[0].parameters, dtype=float) if plant.parametric \
            else None
        return cls(hz, r, fixed, nominal)

    def noise(self, velocity_std: float, position_std: float, seed: int) -> np.ndarray:
        return self.horizon.noise_samples(velocity_std, position_std, seed)

    def run(self, gains: PIDGains, noise: np.ndarray | None = None,
            parameters: Sequence[float] | None = None) -> dict[str, np.ndarray]:
        """Every series (time-major) and the peaks of one run at ``gains``: noise-free by
        default, on the nominal plant unless ``parameters`` are given."""
        args = {"r": self.r, **self.fixed, "kp": gains.kp, "ki": gains.ki,
                "alpha": np.array([gains.alpha])}
        if noise is not None:
            args["noise"] = noise
        if self.nominal is not None:
            args["p"] = self.nominal if parameters is None else np.asarray(parameters, float)
        return self.horizon.evaluate(**args)

    def nominal_torque(self, gains: PIDGains) -> np.ndarray:
        """tau (time-major, N x n) of the noise-free run on the nominal plant at ``gains``.

        Kept on disk (:func:`~elgain_opt.design.torque_model.cached_array`) like
        :meth:`peaks`: the run is a deterministic function of the horizon and of exactly
        these inputs, and the torque-load refinement of every warm design repeats it."""
        from ..certify.cache import array_key
        from .torque_model import cached_array

        parts = [*self._identity, [array_key(gains.kp), array_key(gains.ki),
                                   float(gains.alpha).hex()], "noise-free, nominal plant"]
        return cached_array("design_nominal_tau", parts,
                            lambda: np.asarray(self.run(gains)["tau"], dtype=float))

    def peaks(self, gains: PIDGains, scenario: Scenario, velocity_std: float,
              position_std: float) -> Peaks:
        """The peaks of one scenario of the set (its plant, its noise seed).

        Kept on disk (:func:`elgain_opt.certify.cache.cached_vector`): the run is a
        deterministic function of the horizon (its content tag, CasADi's version and the
        package's sources) and of exactly these inputs, and a warm ``elgain design`` repeats
        its twenty-odd validation runs (~10 ms each) with the same ones."""
        from ..certify.cache import array_key, cached_vector

        params = scenario.parameters if self.nominal is not None else None

        def compute() -> np.ndarray:
            noise = self.noise(velocity_std, position_std, scenario.noise_seed)
            return self.run(gains, noise, params)["peaks"]

        parts = [*self._identity, [array_key(gains.kp), array_key(gains.ki),
                                   float(gains.alpha).hex()],
                 [float(velocity_std).hex(), float(position_std).hex(), int(scenario.noise_seed)],
                 None if params is None else array_key(np.asarray(params, dtype=float))]
        return self.horizon.peaks_of(cached_vector("design_peaks", parts, compute))

    @cached_property
    def _identity(self) -> list[Any]:
        """What fixes the horizon's function and its other inputs (hashed once per loop)."""
        import casadi as ca

        from ..certify.cache import array_key

        hz = self.horizon
        return [hz.function.name(), ca.__version__, hz.steps, float(hz.dt).hex(), hz.n,
                array_key(self.r),
                sorted((k, array_key(v)) for k, v in self.fixed.items()),
                None if self.nominal is None else array_key(self.nominal)]
