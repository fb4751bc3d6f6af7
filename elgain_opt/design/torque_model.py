"""The torque model of the design stage: what peak |tau| and |Delta tau| gains will cause.

:func:`elgain_opt.design.gain_design.design` needs the torque-magnitude and torque-rate limits of a
specification as constraints on the gains *before* any simulation. This module states the model
it uses and computes its pieces; the validation run (a fresh simulation with noise) then checks
every limit, and the design backs off where this model was optimistic.

The model
---------
The applied torque at controller sample t_k is tau_k = alpha h^c_k with the *measured* signals
(4.2). Splitting off the measurement noise,

    tau_k = alpha h_k - alpha (n_v,k + K_P n_q,k - K_I eps^n_k),    eps^n_k = -dt sum_{j<k} n_q,j,

where h_k is built from the true state. By (4.13) the plant's torque is also
tau = M(q) qdd + C(q, qd) qd + g(q) - d along the *actual* motion, so where the loop tracks
(q ~ q_d) the noise-free part alpha h_k is close to the torque the reference needs,

    a_k = tau_ref(t_k) = M(q_d) qdd_d + C(q_d, qd_d) qd_d + g(q_d) - d(t_k)

(inverse dynamics along the reference, :func:`reference_load`). The model is

    tau_i,k       ~ a_i,k        + s_i zeta_k,   s_i = alpha sqrt(s_v^2 + K_P,i^2 s_q^2
                                                                 + K_I,i^2 dt T s_q^2),
    Delta tau_i,k ~ Delta a_i,k  + r_i zeta'_k,  r_i = alpha sqrt(2 s_v^2 + (K_P,i^2 +
                                                                 (K_P,i - K_I,i dt)^2) s_q^2),

with zeta, zeta' standard normal and s_v, s_q the velocity and position noise standard
deviations (T the horizon; the K_I term is the integrated position noise at its largest, t = T).
The plant's own response to the noise over one period is neglected (its time constant M/alpha is
far longer than dt). That fails for a joint whose effective inertia is close to alpha dt: the
7-link benchmark arm's last joint (reflected inertia 0.02 kg m^2, alpha ~ 15, dt = 1 ms) reacts
within a period, and its torque peak came out 5% above the model's quantile -- the validation
run caught it and the design backed alpha1 off (benchmarks/bench_design.py). The peaks of the
model are taken as maxima of independent Gaussians:

    P(max_k |a_k + s zeta_k| <= L) = prod_k [Phi((L - a_k)/s) - Phi((-L - a_k)/s)],

exact for independent zeta_k (the velocity noise of Section 5) and an approximation for the
increments (consecutive Delta n share a sample: correlation -1/2, which leaves the extremes of a
long sequence as for independent ones). A specification's limit L_i is met by the model with
probability at least 1 - beta when s_i <= S_i, the largest noise level with
P(max <= L_i) >= 1 - beta (:func:`max_noise_std`); with beta = (1 - p) / (number of limits)
every limit holds together with probability >= p (union bound), p the design ``confidence``.

With velocity noise only (Section 5) both constraints bound alpha alone: the torque-rate limit
14 N m per period with s_v = sqrt(5e-3) at 1 ms allowed alpha = 29.2 over 8 s at p = 0.95, and
allows alpha = 26.7 over the validation horizon of 16 s at p = 0.99 (the design's defaults: a
limit is meant over T_v, and a run of 32 s at alpha = 29.2 reached 14.45). The paper's
alpha = 34 meets it on a typical 8-s noise draw (its own reported 14.00 "just meets" it) but
not at any such confidence. The model *closely tracks* the simulated peaks (the median of the
model's peak is within a few per cent of simulated runs, tests/design/test_torque_model.py) and
its 1 - beta quantile bounds them for all but a fraction beta of noise draws; it is not a
worst-case bound. The magnitude part takes a_k from the reference (or from a noise-free run at
the gains), so what noise adds through the tracking error is not in it: the validation runs
check it.

The exogenous input w of (4.3) -- for the ``bound`` objective's W = sup_t |w_eff(t)|_2 -- is
modelled the same way: W(alpha) ~ sup_k |a_k|_2 + (median of sup_k |noise torque_k|_2), refined
once from a simulation by the design.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..certify.cache import cached_number
from ..model.euler_lagrange import EulerLagrangeModel
from ..simulate.signals import Reference, Signal


def _special():
    # scipy loads on first use: `import elgain_opt` binds design() eagerly (see __init__)
    from scipy import special

    return special


def _brentq():
    from scipy.optimize import brentq

    return brentq


__all__ = [
    "ArrayRecord",
    "NoiseLevels",
    "ReferenceLoad",
    "array_record",
    "cached_array",
    "log_prob_peak_within",
    "max_noise_std",
    "peak_quantile",
    "reference_load",
]


@dataclass(frozen=True)
class ReferenceLoad:
    """The torque the reference needs at the controller samples (a_k of the model).

    Attributes
    ----------
    t : ndarray (N,)
        Controller sample instants t_k = k dt.
    tau : ndarray (N, n)
        a_k = M(q_d) qdd_d + C(q_d, qd_d) qd_d + g(q_d) - d(t_k).
    dtau : ndarray (N - 1, n)
        a_{k+1} - a_k, the change per period.
    """

    t: np.ndarray
    tau: np.ndarray
    dtau: np.ndarray

    @property
    def n(self) -> int:
        return int(self.tau.shape[1])

    @property
    def peak(self) -> np.ndarray:
        """max_k |a_i,k| per joint."""
        return np.abs(self.tau).max(axis=0)

    @property
    def peak_time(self) -> np.ndarray:
        """t_k of each joint's peak."""
        return self.t[np.abs(self.tau).argmax(axis=0)]

    @property
    def rate_peak(self) -> np.ndarray:
        """max_k |a_i,k+1 - a_i,k| per joint (per period)."""
        if self.dtau.shape[0] == 0:
            return np.zeros(self.n)
        return np.abs(self.dtau).max(axis=0)

    @property
    def w_peak(self) -> float:
        """sup_k |a_k|_2: w of (4.3) at zero tracking error."""
        return float(np.linalg.norm(self.tau, axis=1).max())


def cached_array(kind: str, parts: list[Any], compute: Callable[[], Any]) -> np.ndarray:
    """``compute()``, a deterministic float array of exactly ``parts``, kept on disk.

    For the design's long series (a torque sample per controller period over T_v: 16 000 x n
    floats for the shipped example), which the JSON records of
    :func:`elgain_opt.certify.cache.cached_vector` would take longer to parse than to
    recompute. The record is ``cache_dir() / "numbers" / <key>.f64``: one JSON header line
    (the key and the shape) and the float64 bytes. The key is the SHA-256 of ``kind``,
    ``parts`` (JSON-able; arrays given as :func:`~elgain_opt.certify.cache.array_key`) and
    :func:`~elgain_opt.certify.cache.code_version` (the package's sources and libraries), so
    any other input is a miss; a record that does not read back whole is recomputed and
    overwritten, one that cannot be written only costs the next run the computation;
    ``ELGAIN_CERT_CACHE=0`` bypasses it. Used for nothing a certificate reads: the torque
    model's inputs and the NLPs' IPOPT answers only.

    Parameters
    ----------
    kind : str
        What is kept (part of the key).
    parts : list
        Every input of ``compute`` (JSON-able).
    compute : callable
        Returns the array (any shape).

    Returns
    -------
    numpy.ndarray
        float64, the shape ``compute`` gave.
    """
    from ..certify.cache import cache_enabled

    if not cache_enabled():
        return np.asarray(compute(), dtype=float)
    record = array_record(kind, parts)
    found = record.read()
    if found is not None:
        return found
    value = np.asarray(compute(), dtype=float)
    record.write(value)
    return value


@dataclass(frozen=True)
class ArrayRecord:
    """Where :func:`cached_array` keeps the array of one key (see there)."""

    key: str
    path: Any

    def read(self) -> np.ndarray | None:
        """The recorded array, or None (no record, or one that does not read back whole)."""
        import json

        try:
            head, _, body = self.path.read_bytes().partition(b"\n")
            meta = json.loads(head)
            shape = tuple(int(k) for k in meta["shape"])
            if meta["key"] == self.key and len(body) == 8 * math.prod(shape):
                return np.frombuffer(body, dtype="<f8").reshape(shape).copy()
        except Exception:  # missing, partial or foreign: a miss
            pass
        return None

    def write(self, value: np.ndarray) -> None:
        """Record ``value`` (atomically; a failure to write is not an error)."""
        import json
        import os

        value = np.asarray(value, dtype=float)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(json.dumps({"key": self.key, "shape": list(value.shape)}).encode()
                            + b"\n" + np.ascontiguousarray(value, dtype="<f8").tobytes())
            tmp.replace(self.path)  # a reader sees the old record or the new one
        except OSError:
            pass


def array_record(kind: str, parts: list[Any]) -> ArrayRecord:
    """The record of ``kind`` and ``parts`` under this code version (:func:`cached_array`)."""
    import hashlib
    import json

    from ..certify.cache import code_version, record_path

    key = hashlib.sha256(json.dumps([kind, code_version(), parts], sort_keys=True)
                         .encode()).hexdigest()
    return ArrayRecord(key, record_path("numbers", key).with_suffix(".f64"))


def reference_load(model: EulerLagrangeModel, reference: Reference, disturbance: Signal,
                   duration: float, dt: float) -> ReferenceLoad:
    """Inverse dynamics along the reference at the controller samples, minus the disturbance.

    Parameters
    ----------
    model : EulerLagrangeModel
    reference : Reference
        q_d, qd_d, qdd_d (exact derivatives).
    disturbance : Signal
        d(t) of (3.1).
    duration, dt : float
        Horizon and controller period; N = duration / dt samples.
    """
    import casadi as ca  # its version is part of the key: CasADi evaluates the dynamics

    from ..certify.cache import array_key

    steps = round(duration / dt)
    t = np.arange(steps) * dt
    q_d, qd_d, qdd_d = reference.evaluate(t)

    def inverse_dynamics() -> np.ndarray:
        nm = model.numeric()
        return np.asarray(nm.inverse_dynamics(q_d, qd_d, qdd_d), dtype=float).reshape(steps, -1)

    # ~50 ms on CasADi's VM for the shipped example (and the model's numeric functions), the
    # same every run: kept on disk under the model's content and the exact samples
    tau = cached_array("reference_inverse_dynamics",
                       [model.fingerprint, ca.__version__, array_key(q_d), array_key(qd_d),
                        array_key(qdd_d)], inverse_dynamics)
    tau = tau - disturbance.evaluate(t)
    return ReferenceLoad(t=t, tau=tau, dtau=np.diff(tau, axis=0))


@dataclass(frozen=True)
class NoiseLevels:
    """Measurement noise of a specification and the noise torque it causes (the model above).

    Attributes
    ----------
    velocity_std, position_std : float
        s_v, s_q (per controller sample, Gaussian, seen only by the controller).
    dt, duration : float
        Controller period and the horizon T of the model (the validation horizon).
    quantization_step : tuple of float
        Encoder resolution Delta_i per joint (2 pi / counts or 1 / counts; empty: none). Its
        rounding error is modelled as independent per sample with variance Delta_i^2 / 12
        (uniform), added to the position noise. Rounding errors are bounded (|eta| <=
        Delta / 2) and, on a slowly moving joint sampled fast, correlated: for a differenced
        velocity, where they dominate, the model overestimates the torque rate (about 3x for
        a 2^14-count encoder at 1 kHz, tests/design/test_torque_model.py): an upper model.
    difference_velocity : bool
        The law's velocity is the backward difference of the measured position, (q_m,k -
        q_m,k-1) / dt, instead of qd + n_v: its noise is then that of the position error eta,
        differenced.

    Notes
    -----
    With eta_k the position measurement error (variance s_e^2 = s_q^2 + Delta^2 / 12) the
    noise part of tau / alpha is, for a measured velocity, -n_v - K_P eta_k - K_I dt
    sum_{j<k} eta_j, and for the differenced one -(1/dt + K_P) eta_k + (1/dt - K_I dt)
    eta_{k-1} - K_I dt sum_{j<k-1} eta_j; its change per period follows by differencing
    (:meth:`torque_std`, :meth:`rate_std`).
    """

    velocity_std: float
    position_std: float
    dt: float
    duration: float
    quantization_step: tuple[float, ...] = ()
    difference_velocity: bool = False

    def _var_eta(self, joint: int) -> float:
        q = self.quantization_step[joint] if self.quantization_step else 0.0
        return self.position_std ** 2 + q * q / 12.0

    def torque_std(self, alpha: Any, kp: Any, ki: Any, joint: int = 0) -> Any:
        """s_i: standard deviation of the noise part of tau_i (numbers or CasADi symbols)."""
        ve, dt = self._var_eta(joint), self.dt
        if self.difference_velocity:
            var = ve * ((1 / dt + kp) ** 2 + (1 / dt - ki * dt) ** 2
                        + ki * ki * dt * self.duration)
        else:
            sv = self.velocity_std
            var = sv * sv + (kp * kp + ki * ki * dt * self.duration) * ve
        return alpha * var ** 0.5

    def rate_std(self, alpha: Any, kp: Any, ki: Any, joint: int = 0) -> Any:
        """r_i: standard deviation of the noise part of Delta tau_i over one period."""
        ve, dt = self._var_eta(joint), self.dt
        if self.difference_velocity:
            var = ve * ((1 / dt + kp) ** 2 + (2 / dt + kp - ki * dt) ** 2 + 1 / (dt * dt))
        else:
            sv = self.velocity_std
            var = 2 * sv * sv + (kp * kp + (kp - ki * dt) ** 2) * ve
        return alpha * var ** 0.5

    @property
    def zero(self) -> bool:
        no_position = self.position_std == 0 and not any(self.quantization_step)
        return no_position and (self.difference_velocity or self.velocity_std == 0)


# ---- maxima of independent Gaussians around a known signal ---------------------------------

def log_prob_peak_within(a: np.ndarray, s: float, limit: float) -> float:
    """log P(max_k |a_k + s zeta_k| <= limit) for independent standard normal zeta_k."""
    a = np.asarray(a, dtype=float).ravel()
    if np.any(np.abs(a) >= limit):
        return -math.inf
    if s <= 0:
        return 0.0
    # P(|a + s zeta| > L) = Phi((-L - a)/s) + Phi((a - L)/s); log1p keeps tiny tails exact
    tail = _special().ndtr((-limit - a) / s) + _special().ndtr((a - limit) / s)
    if np.any(tail >= 1):
        return -math.inf
    return float(np.sum(np.log1p(-tail)))


def max_noise_std(a: np.ndarray, limit: float, beta: float) -> float:
    """S: the largest s with P(max_k |a_k + s zeta_k| <= limit) >= 1 - beta.

    Returns 0 when the noise-free signal itself reaches the limit (no noise level is admissible)
    and +inf for an infinite limit.
    """
    if not math.isfinite(limit):
        return math.inf
    a = np.asarray(a, dtype=float).ravel()
    peak = float(np.abs(a).max()) if a.size else 0.0
    if peak >= limit:
        return 0.0
    # a root search over N samples (~0.1 s, and scipy's import): the same every run of a spec
    return cached_number("max_noise_std", [a], [limit, beta],
                         lambda: _max_noise_std(a, peak, limit, beta))


def _max_noise_std(a: np.ndarray, peak: float, limit: float, beta: float) -> float:
    target = math.log1p(-beta)

    def f(s: float) -> float:
        return log_prob_peak_within(a, s, limit) - target

    hi = (limit - peak) / 2 + 1e-300
    while f(hi) > 0:
        hi *= 2
    lo = hi / 2
    while f(lo) < 0 and lo > 1e-300:
        lo /= 2
    return float(_brentq()(f, lo, hi, xtol=1e-12 * hi, rtol=1e-12))


def peak_quantile(a: np.ndarray, s: float, q: float) -> float:
    """x with P(max_k |a_k + s zeta_k| <= x) = q: the model's predicted peak at level q."""
    a = np.asarray(a, dtype=float).ravel()
    peak = float(np.abs(a).max()) if a.size else 0.0
    if s <= 0:
        return peak
    return cached_number("peak_quantile", [a], [s, q], lambda: _peak_quantile(a, peak, s, q))


def _peak_quantile(a: np.ndarray, peak: float, s: float, q: float) -> float:
    target = math.log(q)

    def f(x: float) -> float:
        return log_prob_peak_within(a, s, x) - target

    lo = peak * (1 + 1e-12) + 1e-12 * s
    hi = peak + s
    while f(hi) < 0:
        hi = peak + 2 * (hi - peak)
    if f(lo) >= 0:
        return lo
    return float(_brentq()(f, lo, hi, xtol=1e-10 * hi, rtol=1e-12))


def vector_peak_median(n: int, count: int) -> float:
    """Median of max over ``count`` draws of |zeta|_2, zeta standard normal in R^n (chi_n)."""
    # chi_n quantile via the inverse regularised gamma (cheaper to import than scipy.stats)
    return math.sqrt(2.0 * float(_special().gammaincinv(n / 2, 0.5 ** (1.0 / max(count, 1)))))


def per_limit_beta(confidence: float, limits: Sequence[float]) -> float:
    """beta = (1 - p) / (number of finite limits): each limit's allowed failure probability."""
    count = sum(1 for v in limits if math.isfinite(v))
    return (1.0 - confidence) / max(count, 1)
