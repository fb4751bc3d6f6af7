"""Closed-loop simulation of the real nonlinear model on CasADi (Section 5's test bench).

The plant (3.1), M(q) qdd + C(q, qd) qd + g(q) = tau + d, runs under a controller from
:mod:`elgain_opt.simulate.controllers` sampled at period dt with zero-order hold (or, with
``sampling="continuous"``, the law evaluated continuously). The whole horizon is ONE CasADi
function, :func:`build_horizon`: a step function (controller sample, then the plant integrated
by CasADi's fixed-step ``rk`` integrator over the period) folded over the N steps as
``mapaccum`` would (:func:`_fold`: only the final state is kept, the peaks are running maxima
in the state); gains, noise and model parameters are its symbolic inputs, so one function (and
one compiled library) serves every gain value, is differentiable w.r.t. the gains (no
branching on them), and maps in parallel over Monte Carlo samples.

State and signals
-----------------
x = (eps, e, edot) is the TRUE state (4.5): e = q_d - q, edot = qd_d - qd from the plant's
q and qd, and eps the real integral of e, integrated alongside the plant (eps' = e). The
controller sees y = (q + n_q, qd + n_v) (noise drawn with numpy from the seed, per controller
sample; Section 5 has velocity noise only) and keeps its own integrator
eps^c_{k+1} = eps^c_k + dt (q_d(t_k) - q_meas,k), the forward-Euler rule of the numeric layer's
``pid_step`` (tau_k uses eps^c_k). The torque tau_k is held over [t_k, t_k + dt).

The exogenous input (4.3) is w = M(q) sdot + C(q, qd) s + g(q) - d with s = qd_d + K_P e +
K_I eps (4.4), from the true state (sdot = qdd_d + K_P edot + K_I e needs no qdd). With
h = K_I eps + K_P e + edot, (4.13) gives M hdot + C h = w - tau_applied exactly, i.e.

    M hdot + C h = w_eff - alpha h,     w_eff := w - (tau_applied - alpha h),

the closed loop (4.14) of the theory with input w_eff. Sampling and noise are thus inside
w_eff, and the certificates' sound bounds evaluated at W = sup_t |w_eff(t)|_2 must hold in
every run. The sup is taken over the sample instants, both one-sided limits at each sample
(tau jumps there), and the ``substeps - 1`` interior points of every period.

Real-robot effects
------------------
With :class:`~elgain_opt.simulate.effects.Effects` (delay, saturation, encoder quantization,
backward-difference velocity, friction) the step's state also carries the torques in flight and
the previous measured position; the structure of the effects is baked in, their numbers are
inputs. ``tau`` is then the commanded torque (peaks and limits judge it) and ``tau_applied``
what the drive applies; friction is part of the disturbance in w, so (4.13) and the sound-bound
check stay exact. With every effect off the horizon is exactly the ideal one.

Integration
-----------
CasADi's ``rk`` integrator (classical RK4, ``simplify=True`` so it is an expandable, code-
generatable function) takes ``substeps`` steps per controller period. The reference q_d, qd_d,
qdd_d and the disturbance d are sampled with numpy at the half-substep instants (the only
instants at which RK4 evaluates a right-hand side), passed in as the input ``r``, and
reproduced inside each substep by the quadratic through those three samples -- exact at
RK4's evaluation points, so the integration equals one with the signals evaluated inside,
without sin/cos/fmod per stage. The paper's reference has jerk kinks every 2 s; with a period
dividing 2 s every kink falls on a step boundary.

Speed
-----
``compiled=True`` (the default where a C compiler exists) code-generates the horizon, compiles
it once per content into the disk cache (:func:`elgain_opt.numeric.cache.compiled_library`) and
loads it with :func:`casadi.external`; the paper's 16 s at 1 kHz then takes a few milliseconds.
What the compiled horizon spends its time on, and why it is built as it is:

* the arithmetic of the step and libm's ``sincos`` (gcc pairs the sin and cos of each angle:
  two calls per RK4 stage, eight per step for two joints; the controller and w at t_k share
  the first stage's, CasADi's CSE merging them) -- about three quarters of the time;
* the peaks are running maxima carried in the step's state (:meth:`_Parts.running`), the
  fold keeps only the final state, and each series is an output of its own, so nothing of
  size N is reduced or gathered after the loop; ``fmax`` is inline (:data:`_FMAX_INLINE`);
* a few steps form one expanded SX unit (:data:`_UNIT_INSTRUCTIONS`), levels of calls of
  those fold the rest (:func:`_fold`).

gcc's ``-fno-math-errno`` was measured and changes nothing here (no call it would inline);
``-ffast-math`` is not used (it reassociates: other doubles).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import pickle
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..errors import Problems, ValidationError
from ..gains import as_gains
from ..model.euler_lagrange import EulerLagrangeModel
from ..numeric.cache import (
    BuildJob,
    cache_dir,
    compile_in_background,
    compiled_library,
    find_compiler,
    memoized,
    source_digest,
)
from ..numeric.csource import static_helpers
from ..numeric.functions import numeric_model
from ..parsing import number
from .controllers import Controller, ModelFreePID
from .effects import Effects, VelocitySource
from .peaks import PeakLayout, Peaks
from .signals import Reference, Signal, expression_signal, make_reference

__all__ = [
    "SAMPLINGS",
    "Horizon",
    "SimulationResult",
    "build_horizon",
    "simulate",
]

#: Controller sampling modes: zero-order hold at dt, or the law evaluated continuously.
SAMPLINGS = ("zoh", "continuous")
#: Horizon output sets: every time series, or only the peaks and the final state.
OUTPUT_SETS = ("series", "peaks")
MAX_STEPS = 20_000_000
#: A run whose error state exceeds this (rad, rad/s, rad s) is reported as diverged.
DIVERGENCE_THRESHOLD = 1e3
_SERIES = ("q", "qd", "eps", "e", "edot", "tau")


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------
def _grid(duration: Any, dt: Any) -> tuple[float, float, int]:
    """(duration, dt, N) with N dt = duration; errors name the field."""
    dtf = number(dt, "dt", "positive", "controller period [s]")
    dur = number(duration, "duration", "positive", "duration [s]")
    ratio = dur / dtf
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
        raise ValidationError("duration", f"a whole multiple of dt = {dtf:g} s",
                              f"{dur:g} s ({ratio:.6g} periods)")
    if steps > MAX_STEPS:
        raise ValidationError("duration", f"at most {MAX_STEPS} controller periods",
                              f"{steps} periods")
    return steps * dtf, dtf, steps


def _substeps(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValidationError("substeps", "a whole number >= 1 of RK4 steps per period", value)
    return int(value)


def _choice(value: Any, field_name: str, options: Sequence[str]) -> str:
    if value not in options:
        raise ValidationError(field_name, "one of " + ", ".join(repr(o) for o in options), value)
    return str(value)


# --------------------------------------------------------------------------------------------
# The step function and the horizon
# --------------------------------------------------------------------------------------------
def _interp3(u: Any, s0: Any, s1: Any, s2: Any) -> Any:
    """The quadratic through (0, s0), (1/2, s1), (1, s2) at u; exact at u = 0, 1/2, 1."""
    return (2 * u - 1) * (u - 1) * s0 + 4 * u * (1 - u) * s1 + u * (2 * u - 1) * s2


class _Parts:
    """The SX building blocks of one horizon: the measurement and the law, the actuator
    chain, the quantities at a point (X, w, w_eff), the plant integrator over a substep, one
    step, the final point.

    The step's state S is (q, qd, eps, eps^c) and, with the effects of
    :mod:`elgain_opt.simulate.effects`, the torques in flight (delay: D n entries, oldest
    first) and the previous measured position (backward-difference velocity: n entries).
    With every effect off the expressions are exactly those of the ideal loop.
    """

    def __init__(self, model: EulerLagrangeModel, controller: Controller, dt: float,
                 substeps: int, sampling: str, parametric: bool, effects: Effects,
                 dynamics: Any = None):
        n = self.n = model.n
        if dynamics is None:
            nm = numeric_model(model, parametric=parametric)
            dynamics = nm.fn
            self.npar = len(nm.p0) if parametric else 0
        else:  # a plant family's functions (simulate.plant): p is their last input
            self.npar = dynamics.M.numel_in(1)
        self.fn = dynamics
        self.controller = controller
        self.with_w = isinstance(controller, ModelFreePID)
        self.blk, self.npts = 4 * n, 2 * substeps + 1
        self.dt, self.substeps, self.h = dt, substeps, dt / substeps
        self.continuous = sampling == "continuous"
        self.parametric = parametric
        self.effects = effects
        act = effects.actuator
        self.delay = act.delay_samples
        self.difference = act.velocity is VelocitySource.DIFFERENCE
        self.nz = ca.SX.sym("noise", 2 * n)  # position noise, velocity noise (controller only)
        self.gsym = {name: ca.SX.sym(name, size) for name, size in controller.gain_inputs(n)}
        self.p = ca.SX.sym("p", self.npar)
        self.extra = [self.p] if parametric else []
        self.fx = {name: ca.SX.sym(name, size) for name, size in effects.input_sizes(n)}
        #: state size: q, qd, eps, eps^c, torques in flight, previous measured position
        self.nstate = 4 * n + self.delay * n + (n if self.difference else 0)

    def signals(self, vec: Any) -> tuple[Any, Any, Any, Any]:
        n = self.n
        return vec[:n], vec[n:2 * n], vec[2 * n:3 * n], vec[3 * n:]

    # ---- sensors, law, actuator ------------------------------------------------------------
    def quantize(self, q: Any) -> Any:
        """The encoder's reading: a whole number of counts of resolution Delta."""
        if "resolution" not in self.fx:
            return q
        res = self.fx["resolution"]
        return res * ca.floor(q / res + 0.5)

    def measure(self, q: Any, qd: Any, q_prev: Any) -> tuple[Any, Any]:
        """The measurements the law sees: position (noisy, quantized) and velocity."""
        n = self.n
        q_m = self.quantize(q + self.nz[:n])
        if self.difference:
            return q_m, (q_m - q_prev) / self.dt
        return q_m, qd + self.nz[n:]

    def law(self, q: Any, qd: Any, eps_c: Any, sig: tuple, q_prev: Any = None
            ) -> tuple[Any, Any]:
        """The controller's (commanded) torque, and the measured position it used."""
        q_d, qd_d, qdd_d, _ = sig
        q_m, v_m = self.measure(q, qd, q_prev)
        return self.controller.torque(q_m, v_m, eps_c, q_d, qd_d, qdd_d, self.gsym), q_m

    def actuate(self, tau_c: Any, in_flight: Any) -> tuple[Any, Any]:
        """The applied torque (delayed, clipped) and the torques left in flight."""
        n = self.n
        if self.delay:
            tau_a, in_flight = in_flight[:n], ca.vertcat(in_flight[n:], tau_c)
        else:
            tau_a = tau_c
        if "tau_max" in self.fx:
            lim = self.fx["tau_max"]
            tau_a = ca.fmin(ca.fmax(tau_a, -lim), lim)
        return tau_a, in_flight

    def disturbance(self, qd: Any, d: Any) -> Any:
        """d - f(qd): the disturbance with the plant's friction (module effects)."""
        if "viscous" not in self.fx:
            return d
        fx = self.fx
        return d - (fx["viscous"] * qd + fx["coulomb"] * ca.tanh(qd / fx["v_s"]))

    # ---- the quantities of Section 4 at a point --------------------------------------------
    def point(self, x: Any, sig: tuple, tau: Any) -> tuple[Any, Any, Any]:
        """The true state X = (eps, e, edot), and w (4.3), w_eff at a point (None if no w);
        ``tau`` is the applied torque. Friction is part of the disturbance, so w carries
        +f(qd) and (4.13) holds exactly."""
        n = self.n
        q_d, qd_d, qdd_d, d = sig
        q, qd, eps = x[:n], x[n:2 * n], x[2 * n:3 * n]
        e, edot = q_d - q, qd_d - qd
        X = ca.vertcat(eps, e, edot)
        if not self.with_w:
            return X, None, None
        kp, ki, alpha = self.gsym["kp"], self.gsym["ki"], self.gsym["alpha"]
        s = qd_d + kp * e + ki * eps  # (4.4)
        sdot = qdd_d + kp * edot + ki * e
        fn, extra = self.fn, self.extra
        w = fn.M(q, *extra) @ sdot + fn.C(q, qd, *extra) @ s + fn.g(q, *extra) \
            - self.disturbance(qd, d)
        h = ki * eps + kp * e + edot
        return X, w, w - (tau - alpha * h)

    def plant(self) -> ca.Function:
        """The plant (and the true integral eps) over one substep: CasADi's RK4 integrator."""
        n, blk = self.n, self.blk
        nx = 4 * n if self.continuous else 3 * n
        xi = ca.SX.sym("x", nx)
        tl = ca.SX.sym("t")
        tau_in = ca.SX.sym("tau", 0 if self.continuous else n)
        samples = ca.SX.sym("samples", 3 * blk)
        u = tl / self.h
        sig = self.signals(_interp3(u, samples[:blk], samples[blk:2 * blk], samples[2 * blk:]))
        q, qd = xi[:n], xi[n:2 * n]
        tau = self.law(q, qd, xi[3 * n:], sig)[0] if self.continuous else tau_in
        rhs = [qd, self.fn.forward_dynamics(q, qd, tau, self.disturbance(qd, sig[3]),
                                            *self.extra), sig[0] - q]
        if self.continuous:  # the controller integrates the measured error continuously
            rhs.append(sig[0] - (q + self.nz[:n]))
        pint = ca.vertcat(tau_in, samples, self.nz, *self.gsym.values(), *self.extra,
                          *self.fx.values())
        dae = {"x": xi, "p": pint, "t": tl, "ode": ca.vertcat(*rhs)}
        return ca.integrator("plant", "rk", dae, 0.0, self.h,
                             {"number_of_finite_elements": 1, "simplify": True}).expand()

    def inputs(self) -> tuple[list[Any], list[str]]:
        names = ["noise", *self.gsym, *(["p"] if self.parametric else []), *self.fx]
        return [self.nz, *self.gsym.values(), *self.extra, *self.fx.values()], names

    def rows(self) -> tuple[str, ...]:
        """The series rows of a step, each n long (see :meth:`step`)."""
        return (*_SERIES,
                *(("tau_applied", "q_measured") if not self.effects.actuator.ideal else ()),
                *(("w", "w_eff") if self.with_w else ()))

    def running(self) -> tuple[tuple[str, int], ...]:
        """The running peaks the step carries after the loop state, (name, size) in order.

        ``x`` (3n), ``tau`` (n): sup |X_i|, |tau_i| (commanded); ``w`` (4, model-free PID):
        sup |w|_inf, |w|_2^2, |w_eff|_inf, |w_eff|_2^2; ``dtau`` (n): sup |tau_k - tau_{k-1}|;
        ``left`` (2, zero-order hold with w): sup |w_eff(t_k^-)|_inf and |w_eff(t_k^-)|_2^2
        over k >= 1; ``tau_prev`` (n): the last sample's commanded torque; ``tau_a_prev`` (n,
        zero-order hold with a non-ideal actuator): its applied torque; ``started`` (1): 0
        before the first sample (no previous torque yet), then 1.
        """
        n, zoh = self.n, not self.continuous
        return (("x", 3 * n), ("tau", n), *((("w", 4),) if self.with_w else ()),
                ("dtau", n), *((("left", 2),) if zoh and self.with_w else ()),
                ("tau_prev", n),
                *((("tau_a_prev", n),) if zoh and not self.effects.actuator.ideal else ()),
                ("started", 1))

    def step(self, series: bool = True) -> ca.Function:
        """One controller period: S -> S_next (and, with ``series``, the series at t_k).

        S is the loop state followed by the running peaks (:meth:`running`): the peaks are
        accumulated along the horizon, not stacked per step and reduced afterwards -- a
        stacked peaks row and its reduction over N columns cost a third of the compiled
        horizon's time. The running ``x``, ``tau`` (and ``w``) peaks take the largest |X_i|,
        |tau_i| (commanded) (and |w|_inf, |w|_2^2, |w_eff|_inf, |w_eff|_2^2) over the points
        of the period other than its end t_{k+1}^-, which the next step (its left limit) or
        the horizon's final point covers (zero-order hold), or over all of them (continuous
        law). ``dtau`` and ``left`` use the previous sample's torque kept in the state.

        The series outputs are :meth:`rows` at t_k just after the sample, one output each
        (``tau`` the commanded torque; when the actuator is not ideal, ``tau_applied`` what
        the drive applies and ``q_measured`` the position the law saw): each is then an
        output of the horizon as it is, with no rows to gather from a stacked block.
        """
        n, blk = self.n, self.blk
        nrun = sum(size for _, size in self.running())
        S = ca.SX.sym("S", self.nstate + nrun)
        r = ca.SX.sym("r", blk * self.npts)

        def block(j: int) -> Any:
            return r[j * blk:(j + 1) * blk]

        run, at = {}, self.nstate
        for name, size in self.running():
            run[name] = S[at:at + size]
            at += size
        q0, qd0, epsc0 = S[:n], S[n:2 * n], S[3 * n:4 * n]
        in_flight = S[4 * n:4 * n + self.delay * n]
        q_prev = S[4 * n + self.delay * n:self.nstate] if self.difference else None
        sig0 = self.signals(block(0))
        tau_k, q_m = self.law(q0, qd0, epsc0, sig0, q_prev)
        tau_a, in_flight = self.actuate(tau_k, in_flight)
        plant = self.plant()
        if self.continuous:
            x = S[:self.nstate]
        else:
            epsc_next = epsc0 + self.dt * (sig0[0] - q_m)
            x = S[:3 * n]
        gains_extra = [self.nz, *self.gsym.values(), *self.extra, *self.fx.values()]
        points = [(x, 0)]
        for i in range(self.substeps):
            pv = ca.vertcat(ca.SX(0, 1) if self.continuous else tau_a, block(2 * i),
                            block(2 * i + 1), block(2 * i + 2), *gains_extra)
            x = plant(x0=x, p=pv)["xf"]
            points.append((x, 2 * i + 2))
        if self.continuous:
            S_next = x
        else:
            S_next = ca.vertcat(x, epsc_next, in_flight, *([q_m] if self.difference else []))
            points = points[:-1]  # t_{k+1}^-: the next step's left limit, or the final point
        xpk, taupk, wpk = run["x"], run["tau"], run.get("w")
        outs = None
        for xj, j in points:
            sig = self.signals(block(j))
            if j > 0 and self.continuous:
                tau_j = tau_aj = self.law(xj[:n], xj[n:2 * n], xj[3 * n:], sig)[0]
            else:
                tau_j, tau_aj = tau_k, tau_a
            X, w, w_eff = self.point(xj, sig, tau_aj)
            xpk, taupk = ca.fmax(xpk, ca.fabs(X)), ca.fmax(taupk, ca.fabs(tau_j))
            row = [xj[:n], xj[n:2 * n], X[:n], X[n:2 * n], X[2 * n:], tau_j]
            if not self.effects.actuator.ideal:
                row += [tau_aj, q_m]
            if self.with_w:
                wpk = ca.fmax(wpk, _norms(w, w_eff))
                row += [w, w_eff]
            if j == 0:
                outs, w_eff0 = row, w_eff
        # the previous sample counts from the second step on: ``started`` is 0 at the first,
        # and 0 * |d| = 0 leaves a (nonnegative) running peak as it is
        started = run["started"]
        dtau = ca.fmax(run["dtau"], started * ca.fabs(tau_k - run["tau_prev"]))
        nxt = {"x": xpk, "tau": taupk, "w": wpk, "dtau": dtau, "tau_prev": tau_k,
               "tau_a_prev": tau_a, "started": ca.SX(1.0)}
        if "left" in run:
            # w_eff(t_k^-): x and w are continuous at t_k, only the applied torque jumps
            prev_a = run["tau_a_prev"] if "tau_a_prev" in run else run["tau_prev"]
            left = w_eff0 + tau_a - prev_a
            nxt["left"] = ca.fmax(run["left"], started * ca.vertcat(ca.mmax(ca.fabs(left)),
                                                                   ca.sumsqr(left)))
        S_next = ca.vertcat(S_next, *[nxt[name] for name, _ in self.running()])
        ins, names = self.inputs()
        rows = self.rows() if series else ()
        return ca.Function("step", [S, r, *ins], [S_next, *(outs[:len(rows)])],
                           ["S", "r", *names], ["S_next", *rows], {"cse": True})

    def running_start(self) -> Any:
        """The running peaks before the first step: every peak 0 (all are of nonnegative
        quantities), no previous torque, ``started`` 0."""
        return ca.MX.zeros(sum(size for _, size in self.running()), 1)

    def start(self, x0: Any, fx: Mapping[str, Any]) -> Any:
        """The step's initial state from x0 = (q, qd, eps)(0) (MX): the controller's integrator
        at eps(0), no torque in flight, and the previous measured position as if the robot
        had moved at qd(0) over the last period (quantized, without noise)."""
        n = self.n
        parts = [x0, x0[2 * n:3 * n]]
        if self.delay:
            parts.append(ca.MX.zeros(self.delay * n, 1))
        if self.difference:
            prev = x0[:n] - self.dt * x0[n:2 * n]
            if "resolution" in fx:
                res = fx["resolution"]
                prev = res * ca.floor(prev / res + 0.5)
            parts.append(prev)
        return ca.vertcat(*parts)

    def final_point(self) -> ca.Function:
        """X, w, w_eff at t_N^- from the final state, the last sample's applied torque and
        signals."""
        n = self.n
        x = ca.SX.sym("xf", 3 * n)
        sig = ca.SX.sym("sig", self.blk)
        tau = ca.SX.sym("tau", n)
        X, w, w_eff = self.point(x, self.signals(sig), tau)
        outs = [X, *([_norms(w, w_eff)] if self.with_w else [])]
        ins, _ = self.inputs()
        return ca.Function("final_point", [x, sig, tau, *ins], outs, {"cse": True})


def _norms(w: Any, w_eff: Any) -> Any:
    """|w|_inf, |w|_2^2, |w_eff|_inf, |w_eff|_2^2: squares, because the derivative of the
    2-norm at w = 0 (the paper's loop starts there) is 0/0 and would poison gradients; the
    horizon takes the square root after the sup."""
    return ca.vertcat(ca.mmax(ca.fabs(w)), ca.sumsqr(w), ca.mmax(ca.fabs(w_eff)),
                      ca.sumsqr(w_eff))


@dataclass(frozen=True, eq=False)
class Horizon:
    """A simulation horizon as one CasADi Function, with what is needed to call it.

    Attributes
    ----------
    function : casadi.Function
        Inputs (by name): ``x0`` (3n: q, qd, eps at t = 0; the controller's integrator starts
        at the same eps), ``r`` (4n (2 substeps + 1) x N: q_d, qd_d, qdd_d, d at the half-
        substep instants of each period; the transpose of :meth:`signal_samples`), ``noise``
        (2n x N: position then velocity measurement noise per controller sample; the transpose
        of :meth:`noise_samples`), the controller's
        gains (:meth:`Controller.gain_inputs`, e.g. ``kp``, ``ki``, ``alpha``) and, if
        parametric, ``p`` (the model's parameter vector).
        Outputs: with ``outputs="series"``, ``q``, ``qd``, ``eps``, ``e``, ``edot``, ``tau``
        (n x N, at t_k = k dt, k < N; tau is the torque held over [t_k, t_k + dt)) and, for
        the model-free PID, ``w`` and ``w_eff`` (n x N, at t_k just after the sample); always
        ``peaks`` (:attr:`peak_names`: sup over time of |eps_i|, |e_i|, |edot_i|, |tau_i|,
        |tau_i(t_{k+1}) - tau_i(t_k)|, and for the PID sup |w|_inf, sup |w|_2, sup |w_eff|_inf,
        sup |w_eff|_2) and ``xf`` (3n: q, qd, eps at t = N dt).
    n, steps, dt, substeps, sampling, outputs, parametric, compiled
        How it was built.
    controller_kind : str
        ``"pid"``, ``"pid-ctc"`` or ``"zero"``.
    gain_names : tuple of str
        Names of the gain inputs, in order.
    parameter_names : tuple of str
        Names of the entries of ``p`` (parametric horizons).
    p0 : numpy.ndarray
        The model's own parameter values (parametric horizons).
    peak_names : tuple of str
        Names of the entries of ``peaks``.
    effects : Effects
        The actuator chain and friction of the first build: only their structure is baked in;
        their numbers are the inputs ``tau_max``, ``resolution``, ``viscous``, ``coulomb``,
        ``v_s`` where used (:meth:`effect_inputs` gives them for any effects of the structure).
    layout : PeakLayout
        Where each kind of peak sits in ``peaks`` (:meth:`peaks_of` reads them by name).
    series_names : tuple of str
        The series outputs (``tau`` commanded; ``tau_applied`` and ``q_measured`` when the
        actuator is not ideal).
    """

    function: ca.Function
    n: int
    steps: int
    dt: float
    substeps: int
    sampling: str
    outputs: str
    parametric: bool
    compiled: bool
    controller_kind: str
    gain_names: tuple[str, ...]
    parameter_names: tuple[str, ...]
    p0: np.ndarray
    peak_names: tuple[str, ...]
    with_w: bool
    effects: Effects = field(default_factory=Effects)
    layout: PeakLayout | None = None
    series_names: tuple[str, ...] = ()

    _signal_cache: dict = field(default_factory=dict, repr=False, compare=False)
    # q_d and qd_d at the samples, contiguous, per read-only ``r`` (see _reference_columns)
    _columns: dict = field(default_factory=dict, repr=False, compare=False)
    _local: threading.local = field(default_factory=threading.local, repr=False, compare=False)
    # a library still compiling (compiled="background"): evaluate() runs the graph until then
    _pending: BuildJob | None = field(default=None, repr=False, compare=False)

    @property
    def duration(self) -> float:
        return self.steps * self.dt

    def times(self) -> np.ndarray:
        """The controller sample instants t_k = k dt, k = 0..N-1."""
        return np.arange(self.steps) * self.dt

    def sample_times(self) -> np.ndarray:
        """(N, 2 substeps + 1) instants t_k + j dt / (2 substeps) at which signals are sampled."""
        frac = np.arange(2 * self.substeps + 1) / (2 * self.substeps)
        return (np.arange(self.steps)[:, None] + frac[None, :]) * self.dt

    def signal_samples(self, reference: Reference, disturbance: Signal) -> np.ndarray:
        """The ``r`` input, time-major (N, 4n (2 substeps + 1)): q_d, qd_d, qdd_d, d sampled
        exactly at :meth:`sample_times` (the CasADi function takes its transpose).

        Cached per (reference, disturbance) on this horizon; the array is read-only.
        """
        key = (reference, disturbance)
        hit = self._signal_cache.get(key)
        if hit is not None:
            return hit
        flat = self.sample_times().ravel()
        q_d, qd_d, qdd_d = reference.evaluate(flat)
        d = disturbance.evaluate(flat)
        stacked = np.concatenate([q_d, qd_d, qdd_d, d], axis=1)  # (N * npts, 4n)
        out = np.ascontiguousarray(stacked.reshape(self.steps, -1))
        out.setflags(write=False)
        if len(self._signal_cache) >= 16:  # 8 signals and their finiteness marks
            self._signal_cache.pop(next(iter(self._signal_cache)))
            self._signal_cache.pop(next(iter(self._signal_cache)))
        self._signal_cache[key] = out
        if np.isfinite(out).all():  # checked once: evaluate() need not scan it again
            self._signal_cache[("finite", key)] = out
        return out

    def _reference_columns(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q_d(t_k) and qd_d(t_k) (the first 2n columns of ``r``), contiguous. Kept for a
        read-only ``r`` (from :meth:`signal_samples`, immutable): gathering them from the
        strided ``r`` reads its whole 3 MB again on every simulate() of the paper scenario."""
        n = self.n
        hit = self._columns.get(id(r))
        if hit is not None and hit[0] is r:
            return hit[1], hit[2]
        q_d, qd_d = np.ascontiguousarray(r[:, :n]), np.ascontiguousarray(r[:, n:2 * n])
        if not r.flags.writeable:
            q_d.setflags(write=False)
            qd_d.setflags(write=False)
            if len(self._columns) >= 8:
                self._columns.pop(next(iter(self._columns)))
            self._columns[id(r)] = (r, q_d, qd_d)  # r kept alive: its id stays its own
        return q_d, qd_d

    def start_state(self, r: np.ndarray) -> np.ndarray:
        """The default ``x0``: at rest on the reference, q = q_d(0), qd = qd_d(0), eps = 0.

        The error state x(0) = (eps, e, edot)(0) is then zero, as property (i) of Section 3
        assumes; for the paper's reference this is q = qd = 0.
        """
        row = np.asarray(r, dtype=float)[0]
        n = self.n
        return np.concatenate([row[:n], row[n:2 * n], np.zeros(n)])

    def noise_samples(self, velocity_std: float = 0.0, position_std: float = 0.0,
                      seed: int = 0) -> np.ndarray:
        """The ``noise`` input, time-major (N, 2n): position then velocity noise, Gaussian,
        zero mean, the given standard deviations, seeded (numpy ``default_rng(seed)``).

        Velocity noise is drawn first, so adding position noise leaves it unchanged.
        """
        rng = np.random.default_rng(seed)
        out = np.zeros((self.steps, 2 * self.n))
        if velocity_std > 0:
            out[:, self.n:] = velocity_std * rng.standard_normal((self.steps, self.n))
        if position_std > 0:
            out[:, :self.n] = position_std * rng.standard_normal((self.steps, self.n))
        return out

    def effect_inputs(self, effects: Effects, revolute: Sequence[bool] | None = None
                      ) -> dict[str, np.ndarray]:
        """The values of the effect inputs for ``effects`` (of this horizon's structure; the
        horizon serves every value), ``revolute`` per joint for the encoder resolution
        (default every joint revolute)."""
        effects = effects.for_joints(self.n)
        if effects.structure() != self.effects.structure():
            raise ValidationError("effects", "effects of the horizon's structure "
                                  f"({self.effects.describe()})", effects.describe())
        rev = (True,) * self.n if revolute is None else tuple(revolute)
        return effects.inputs(self.n, rev)

    def peaks_of(self, values: Any) -> Peaks:
        """The ``peaks`` output (one run, or a stack of runs) read by name."""
        return Peaks.from_vector(values, self.layout or PeakLayout(self.n, self.with_w))

    def evaluate(self, **inputs: Any) -> dict[str, np.ndarray]:
        """Evaluate numerically, without copies: time-major arrays in and out.

        Inputs by name as for :attr:`function`, except that matrix inputs are given
        time-major, (N, k) -- as :meth:`signal_samples` and :meth:`noise_samples` return them
        -- and matrix outputs come back time-major, (N, n). ``x0``, ``noise`` and ``p``
        default to zeros, zeros and ``p0``.
        """
        if self._pending is not None:
            self._load_compiled()
        f = self.function
        args = dict(inputs)
        if "x0" not in args:
            args["x0"] = self.start_state(args["r"]) if "r" in args else np.zeros(3 * self.n)
        args.setdefault("noise", np.zeros((self.steps, 2 * self.n)))
        if self.parametric:
            args.setdefault("p", self.p0)
        unknown = sorted(set(args) - set(f.name_in()))
        if unknown:
            raise ValidationError("inputs", "names among " + ", ".join(f.name_in()), unknown)
        # one evaluation buffer per thread (it sizes the work memory once)
        cached = getattr(self._local, "buffer", None)
        if cached is None or cached[0] is not f:
            cached = self._local.buffer = (f, *f.buffer())
        _, buf, run = cached
        keep = []
        for i, name in enumerate(f.name_in()):
            if name not in args:
                raise ValidationError(name, "a value for this input of the horizon", "nothing")
            rows, cols = f.size1_in(i), f.size2_in(i)
            value = args[name]
            trusted = name == "r" and any(value is v for k, v in self._signal_cache.items()
                                          if isinstance(k[0], str))  # ("finite", ...)
            arr = _time_major(value, rows, cols, name, check=not trusted)
            keep.append(arr)
            buf.set_arg(i, memoryview(arr))
        outs = {}
        for i, name in enumerate(f.name_out()):
            rows, cols = f.size1_out(i), f.size2_out(i)
            arr = np.empty((cols, rows) if cols > 1 else (rows,))
            buf.set_res(i, memoryview(arr))
            outs[name] = arr
        run()
        if buf.ret() != 0:  # pragma: no cover - generated code does not fail on finite input
            raise RuntimeError(f"evaluation of {f.name()} failed (code {buf.ret()})")
        return outs


    def compiled_ready(self, wait: bool = False) -> bool:
        """Whether evaluations run compiled code; ``wait``: first wait for a background build.

        Only horizons built with ``compiled="background"`` (the default of :func:`simulate`)
        can be not ready: their library compiles in a separate process while
        :meth:`evaluate` runs the CasADi graph (the same operations in the same order, so the
        same numbers), and :meth:`evaluate` switches to the library once it is there.
        """
        if self._pending is not None:
            if wait:
                self._pending.wait()
            self._load_compiled()
        return self.compiled and self._pending is None and not self.function.is_a("MXFunction")

    def _load_compiled(self) -> None:
        job = self._pending
        if job is None or not job.done():
            return
        lib = job.wait(0)
        if lib is not None:
            object.__setattr__(self, "function", ca.external(self.function.name(), str(lib)))
        object.__setattr__(self, "_pending", None)  # a failed build: the graph goes on


def _time_major(value: Any, rows: int, cols: int, name: str, check: bool = True
                ) -> np.ndarray:
    """A C-contiguous float array whose memory is the column-major (rows x cols) input
    (``check``: and finite)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(name, "numbers", value) from None
    if cols == 1:
        if arr.size == 1 and rows > 1 and name not in ("x0", "p"):
            arr = np.full(rows, float(arr.reshape(-1)[0]))
        if arr.size != rows:
            raise ValidationError(name, f"{rows} numbers", f"{arr.size}")
        arr = arr.reshape(rows)
    elif arr.shape != (cols, rows):
        raise ValidationError(name, f"a time-major ({cols}, {rows}) array", f"shape {arr.shape}")
    if check and not np.all(np.isfinite(arr)):
        raise ValidationError(name, "finite numbers", "NaN or inf")
    return np.ascontiguousarray(arr)


def build_horizon(model: EulerLagrangeModel, controller: Controller | str, duration: float,
                  dt: float, *, substeps: int = 1, sampling: str = "zoh",
                  parametric: bool = False, outputs: str = "series",
                  compiled: bool | str = False, derivatives: bool = False,
                  effects: Effects | None = None, plant: Any = None) -> Horizon:
    """The simulation over ``duration`` at controller period ``dt`` as one CasADi Function.

    Parameters
    ----------
    model : EulerLagrangeModel
        The real plant.
    controller : Controller or str
        Its strategy; only :meth:`Controller.structure` is baked in (the kind, and the nominal
        model of computed torque), never the gains. ``"pid"`` and ``"zero"`` may be given by
        name.
    duration, dt : float
        Horizon and controller period [s]; duration must be a whole multiple of dt.
    substeps : int
        RK4 steps of the plant per controller period (default 1). Peaks are taken at every
        sample instant from both sides (the torque jumps there) and at the ``substeps - 1``
        interior points of each period.
    sampling : {"zoh", "continuous"}
        Zero-order hold at dt (default), or the law evaluated continuously (the noise is then
        held per period, and the controller integrates the measured error exactly).
    parametric : bool
        Take the model's physical parameters as input ``p`` (Monte Carlo).
    outputs : {"series", "peaks"}
        All time series (plots, trajectory objectives) or only ``peaks`` and ``xf`` (Monte
        Carlo; nothing of size N leaves the function).
    compiled : bool, "auto" or "background"
        Code-generate and compile (disk cache) for speed; ``"auto"`` does so if a C compiler
        is found. The uncompiled function is a plain CasADi MX graph (embeddable in NLPs).
        ``"background"`` (if a compiler is found): a library already in the disk cache is
        loaded; otherwise it is compiled in a separate process and, until it is there,
        :meth:`Horizon.evaluate` runs the graph on CasADi's virtual machine (a few times
        slower per call, but no wait for the C compiler; ``.function`` is the graph until
        then, see :meth:`Horizon.compiled_ready`).
    derivatives : bool
        With ``compiled``, also generate the forward and reverse derivatives so the compiled
        function stays differentiable (gain tuning with IPOPT).
    effects : Effects, optional
        The actuator chain and friction (:mod:`elgain_opt.simulate.effects`); their structure
        is baked in, their numbers are inputs. Default: the ideal loop (the horizon is then
        exactly the one without effects). Actuator effects need ``sampling="zoh"``.
    plant : Plant, optional
        A plant family (:class:`elgain_opt.simulate.plant.Plant`) whose parameter vector is the
        input ``p`` (implies ``parametric``): e.g. a URDF chain with varied masses and payload.

    Returns
    -------
    Horizon
        ``.function`` is the :class:`casadi.Function` (named inputs and outputs, documented in
        :class:`Horizon`); the Horizon also builds its ``r`` and ``noise`` inputs.

    Notes
    -----
    Built once per content in a process (memoized), compiled once per content on disk.
    Differentiable w.r.t. every input: the law has no branch on the gains; the peaks use
    ``fmax``/``fabs`` (non-smooth where two candidates tie, as any max).
    """
    if not isinstance(model, EulerLagrangeModel):
        raise ValidationError("model", "an EulerLagrangeModel", type(model).__name__)
    if isinstance(controller, str):
        controller = _controller_by_name(controller)
    if not isinstance(controller, Controller):
        raise ValidationError("controller", "a Controller (ModelFreePID, ComputedTorquePID, "
                              "ZeroTorque)", type(controller).__name__)
    controller.check_model(model)
    _, dtf, steps = _grid(duration, dt)
    sub = _substeps(substeps)
    sampling = _choice(sampling, "sampling", SAMPLINGS)
    outputs = _choice(outputs, "outputs", OUTPUT_SETS)
    background = compiled == "background"
    if compiled in ("auto", "background"):
        compiled = find_compiler() is not None
    compiled = bool(compiled)
    effects = _effects(effects, model.n, sampling)
    if plant is not None:
        if plant.model.n != model.n:
            raise ValidationError("plant", f"a plant with {model.n} joints (the model's)",
                                  f"{plant.model.n} joints")
        parametric = True
    elif parametric and model.parametric is None:
        raise ValidationError("parametric", "a model with physical parameters",
                              f"model {model.name!r} has none")
    key = ("horizon", model.fingerprint, model.parametric_fingerprint if parametric else "",
           controller.structure(), steps, dtf, sub, sampling, bool(parametric), outputs,
           compiled, bool(derivatives))
    if not effects.ideal or plant is not None:
        key += (effects.structure(), None if plant is None else plant.fingerprint)
    graph_key = (*key[:10], False, False, *key[12:])

    def graph() -> Horizon:  # the CasADi graph, shared by every compiled form of it
        return memoized(graph_key, lambda: _build(model, controller, steps, dtf, sub, sampling,
                                                  bool(parametric), outputs, False, False,
                                                  effects, plant))

    if not compiled:
        return graph()
    return memoized((*key, "background") if background else key,
                    lambda: _load_or_compile(key, graph, bool(derivatives), background))


def _effects(effects: Any, n: int, sampling: str) -> Effects:
    """The effects for n joints, checked against the sampling mode."""
    if effects is None:
        return Effects()
    if not isinstance(effects, Effects):
        raise ValidationError("effects", "an Effects (actuator and friction)",
                              type(effects).__name__)
    effects = effects.for_joints(n)
    if sampling == "continuous" and not effects.actuator.ideal:
        raise ValidationError("sampling", "'zoh' with actuator effects (delay, saturation, "
                              "quantization, difference velocity act on the sampled loop)",
                              sampling)
    return effects


def _controller_by_name(name: str) -> Controller:
    from .controllers import ZeroTorque

    if name == "zero":
        return ZeroTorque()
    if name == "pid":  # structure only: the gains are inputs
        from ..gains import PIDGains

        return _StructurePID(PIDGains(1.0, 0.25, 1.0, 1.0))
    raise ValidationError("controller", "a Controller object, or 'pid' or 'zero' by name",
                          name, hint="pid-ctc needs its nominal model: pass ComputedTorquePID")


class _StructurePID(ModelFreePID):
    """A model-free PID used only for its structure (the horizon's gains are inputs)."""

    def check_model(self, model: EulerLagrangeModel) -> None:
        return None

    def _check_n(self, n: int) -> None:
        return None


def _build(model: EulerLagrangeModel, controller: Controller, steps: int, dt: float,
           substeps: int, sampling: str, parametric: bool, outputs: str, compiled: bool,
           derivatives: bool, effects: Effects, plant: Any) -> Horizon:
    n = model.n
    dynamics = None if plant is None else plant.functions()
    parts = _Parts(model, controller, dt, substeps, sampling, parametric, effects, dynamics)
    with_w = parts.with_w
    if plant is None:
        nm = numeric_model(model, parametric=parametric)
        p_names, p0 = (nm.parameter_names, nm.p0) if parametric else ((), np.zeros(0))
    else:
        p_names, p0 = plant.parameter_names, plant.p0
    npts = 2 * substeps + 1
    blk = 4 * n
    x0 = ca.MX.sym("x0", 3 * n)
    R = ca.MX.sym("r", blk * npts, steps)
    NZ = ca.MX.sym("noise", 2 * n, steps)
    gains = [ca.MX.sym(name, size) for name, size in controller.gain_inputs(n)]
    gain_names = tuple(name for name, _ in controller.gain_inputs(n))
    extra = [ca.MX.sym("p", len(p0))] if parametric else []
    fx = {name: ca.MX.sym(name, size) for name, size in effects.input_sizes(n)}
    S0 = ca.vertcat(parts.start(x0, fx), parts.running_start())
    step = parts.step(series=outputs == "series")
    SF, *SER = _fold(step, steps, [S0, R, NZ, *gains, *extra, *fx.values()])
    xf = SF[:3 * n]
    run, at = {}, parts.nstate
    for name, size in parts.running():
        run[name] = SF[at:at + size]
        at += size
    xpk, taupk, dtau, wp = run["x"], run["tau"], run["dtau"], run.get("w")
    if sampling == "zoh":
        # the step leaves out its end t_{k+1}^-. There x and w equal their values at
        # t_{k+1}^+ (continuous), and the next step took w_eff's left limit there (only the
        # applied torque jumps); the end of the last period, t_N^-, is evaluated from the
        # final state and the last applied torque.
        tau_a = run["tau_a_prev"] if "tau_a_prev" in run else run["tau_prev"]
        fin = parts.final_point()(xf, R[(npts - 1) * blk:, steps - 1], tau_a,
                                  NZ[:, steps - 1], *gains, *extra, *fx.values())
        xpk = ca.fmax(xpk, ca.fabs(fin[0]))
        if with_w:
            wp = ca.fmax(wp, fin[1])
            wp = ca.fmax(wp, ca.vertcat(0, 0, run["left"]))
    wpk = [ca.vertcat(wp[0], ca.sqrt(wp[1]), wp[2], ca.sqrt(wp[3]))] if with_w else []
    peaks = ca.vertcat(xpk, taupk, dtau, *wpk)
    layout = PeakLayout(n, with_w)
    out_names = ["peaks", "xf"]
    outs = [peaks, xf]
    rows = parts.rows()
    if outputs == "series":
        outs += SER
        out_names += list(rows)
    structure: tuple = (model.fingerprint, model.parametric_fingerprint if parametric else "",
                        controller.structure(), steps, dt, substeps, sampling, parametric,
                        outputs)
    if not effects.ideal or plant is not None:  # the ideal loop keeps its old tag (cache)
        structure += (effects.structure(), None if plant is None else plant.fingerprint)
    tag = "elgain_horizon_" + hashlib.sha256(repr(structure).encode()).hexdigest()[:16]
    in_names = ["x0", "r", "noise", *gain_names, *(["p"] if parametric else []), *fx]
    fun = ca.Function(tag, [x0, R, NZ, *gains, *extra, *fx.values()], outs, in_names,
                      out_names)
    if compiled:
        fun = _compile(fun, tag, derivatives)
    return Horizon(function=fun, n=n, steps=steps, dt=dt, substeps=substeps, sampling=sampling,
                   outputs=outputs, parametric=parametric, compiled=compiled,
                   controller_kind=controller.kind, gain_names=gain_names,
                   parameter_names=tuple(p_names) if parametric else (),
                   p0=np.array(p0, dtype=float) if parametric else np.zeros(0),
                   peak_names=layout.labels(), with_w=with_w, effects=effects,
                   layout=layout, series_names=rows if outputs == "series" else ())


#: Inputs of the step that change from step to step; the others (gains, parameters, ...) are
#: the same at every step and are handed to each call as they are.
_PER_STEP = ("r", "noise")
#: Calls per level of the accumulated step (see :func:`_accumulate`): for 16 000 steps, 32
#: makes three levels and 5 % fewer instructions than 16, for 0.2 s more of gcc.
_ACCUMULATE_BASE = 32


def _accumulate(step: ca.Function, steps: int, base: int = _ACCUMULATE_BASE) -> ca.Function:
    """``step`` folded over ``steps`` as one Function (see :func:`_fold`)."""
    args = [ca.MX.sym(step.name_in(i), step.size1_in(i),
                      steps if step.name_in(i) in _PER_STEP else step.size2_in(i))
            for i in range(step.n_in())]
    return ca.Function("steps", args, _fold(step, steps, args, base), step.name_in(),
                       step.name_out())


def _fold(step: ca.Function, steps: int, args: Sequence[Any],
          base: int = _ACCUMULATE_BASE) -> list[Any]:
    """``step`` folded over ``steps`` on ``args``: the final state, every other output stacked.

    What ``step.mapaccum("steps", steps)`` computes, except that only the FINAL state is
    returned (the horizon needs no other; stacking every state and copying it at every level
    was part of the copies that took a quarter of the compiled horizon's time), built as
    CasADi's mapaccum builds it -- levels
    of ``base`` calls of the level below, and one chain of those for ``steps`` in base
    ``base`` -- but (i) without the level above the last one, which CasADi's builder makes and
    throws away (for 16 000 steps in base 10 a function over 100 000 columns: 0.7 s of the
    0.8 s it takes), (ii) with the inputs other than :data:`_PER_STEP` (gains, parameters)
    passed to every call once, instead of repeated to one column per step and split again at
    every level (copies that cost a third of the compiled horizon's run time), and (iii) with
    the top chain called in the caller's graph rather than wrapped in a Function of its own
    (one level less of output copies).
    """
    block = _block_size(step, steps)
    unit = step if block == 1 else _chain(step, [step] * block, f"{step.name()}_x{block}"
                                          ).expand()
    units, tail = divmod(steps, block)
    levels, size = [unit], base
    while size <= units:
        levels.append(_chain(step, [levels[-1]] * base, f"{step.name()}_{size * block}"))
        size *= base
    chain, rest = [], units
    for k in range(len(levels) - 1, -1, -1):
        count, rest = divmod(rest, base ** k)
        chain += [levels[k]] * count
    return _call_chain(step, chain + [step] * tail, args)


#: The innermost unit of :func:`_fold` is a few steps expanded into one SX function of at
#: most this many instructions: the state then stays in locals between those steps, with no
#: call, argument set-up or output copy in between. For the paper's step (467 instructions)
#: 4 steps: 6 % less CPU per compiled horizon and 25 % less on CasADi's VM (the first run),
#: for ~0.5 s more of gcc; 8 steps gain 4 % more for another ~0.5 s, and larger units make
#: gcc superlinearly slower (16 steps: 5 s).
_UNIT_INSTRUCTIONS = 2000


def _block_size(step: ca.Function, steps: int) -> int:
    """Steps per innermost unit of :func:`_fold` (1 for large steps: long chains, many
    substeps, where a call's overhead is small beside the step)."""
    return max(1, min(steps, _UNIT_INSTRUCTIONS // max(1, step.n_instructions())))


def _call_chain(step: ca.Function, chain: list[ca.Function], args: Sequence[Any]
                ) -> list[Any]:
    """Call ``chain`` in turn on ``args``, each call on the previous one's final state and on
    its own columns of the :data:`_PER_STEP` inputs; the last final state and the other
    outputs stacked.

    The per-step inputs are cut with one ``horzsplit`` each, not assembled from pieces with
    ``horzcat``: in generated C both are pointer offsets into the input, but building a
    horzcat costs ~0.1 us per nonzero (50 ms for the paper's 24 x 16 000 ``r``).
    """
    mapped = [step.name_in(i) in _PER_STEP for i in range(step.n_in())]
    offsets = [0]
    for f in chain:
        offsets.append(offsets[-1] + f.size2_in(1))
    cols = [ca.horzsplit(arg, offsets) if mapped[j] else None for j, arg in enumerate(args)]
    state, outs = args[0], [[] for _ in range(step.n_out() - 1)]
    for i, f in enumerate(chain):
        res = f.call([state, *[cols[j][i] if mapped[j] else args[j]
                               for j in range(1, len(args))]])
        state = res[0]
        for j, r in enumerate(res[1:]):
            outs[j].append(r)
    return [state, *[ca.horzcat(*v) for v in outs]]


def _chain(step: ca.Function, chain: list[ca.Function], name: str) -> ca.Function:
    """:func:`_call_chain` as a Function of its own (a level of :func:`_fold`)."""
    width = sum(f.size2_in(1) for f in chain)
    args = [ca.MX.sym(step.name_in(i), step.size1_in(i),
                      width if step.name_in(i) in _PER_STEP else step.size2_in(i))
            for i in range(step.n_in())]
    return ca.Function(name, args, _call_chain(step, chain, args), step.name_in(),
                       step.name_out())


#: Flags of the horizon's library. -O3: 11 % fewer instructions per evaluation than -O2 for the
#: paper's scenario (9 % with the running peaks), and the same doubles (ISO C: no fused
#: multiply-add, no reassociation). -fno-math-errno: the same instructions, so not used.
_FLAGS = ("-std=c99", "-O3")


#: CasADi's C99 ``casadi_fmax`` calls libm's ``fmax``, out of line (the running peaks make
#: ~16 calls per step: 6 % of the paper horizon's instructions). It is replaced by glibc's own
#: rule written inline, which returns x on ties and the other argument when one is NaN --
#: the same double as glibc's ``fmax`` (and CasADi's VM, which calls it) for every pair of
#: inputs, signed zeros and NaNs included; see tests/simulate/test_horizon_compile.py.
_FMAX_LIBM = "  return fmax(x, y);\n"
_FMAX_INLINE = "  return (x >= y || y != y) ? x : y;\n"


def _sources(fun: ca.Function, tag: str, derivatives: bool) -> dict[str, str]:
    """The C file of ``fun`` (and its first derivatives), CasADi's helpers made static and
    ``casadi_fmax`` inline (:data:`_FMAX_INLINE`)."""
    cg = ca.CodeGenerator(f"{tag}.c", {"with_header": False, "verbose": False})
    cg.add(fun)
    if derivatives:
        cg.add(fun.forward(1))
        cg.add(fun.reverse(1))
    return {f"{tag}.c": static_helpers(cg.dump()).replace(_FMAX_LIBM, _FMAX_INLINE)}


def _compile(fun: ca.Function, tag: str, derivatives: bool) -> ca.Function:
    """Code-generate ``fun`` (and its first derivatives), compile once per content, load."""
    lib = compiled_library(_sources(fun, tag, derivatives), name=tag, flags=_FLAGS)
    return ca.external(tag, str(lib))


def _load_or_compile(key: tuple, graph: Any, derivatives: bool, background: bool) -> Horizon:
    """The compiled horizon of memo key ``key``: loaded from the disk cache without building
    its graph (:func:`_from_disk`), or ``graph()`` code-generated and compiled -- waiting for
    the compiler, or (``background``) evaluated on CasADi's VM while the library compiles in a
    separate process (see :meth:`Horizon.evaluate`)."""
    entry = _entry(key)
    hz = _from_disk(entry)
    if hz is not None:
        return hz
    hz = graph()
    tag = hz.function.name()
    sources = _sources(hz.function, tag, derivatives)
    if background:
        job = compile_in_background(sources, name=tag, flags=_FLAGS)
        if isinstance(job, BuildJob):
            _to_disk(entry, hz, job.library)
            return replace(hz, compiled=True, _pending=job, _local=threading.local())
        lib = job
    else:
        lib = compiled_library(sources, name=tag, flags=_FLAGS)
    _to_disk(entry, hz, lib)
    return replace(hz, function=ca.external(tag, str(lib)), compiled=True,
                   _local=threading.local())


@functools.lru_cache(maxsize=1)
def _code_version() -> str:
    """A digest of what builds a horizon's graph: the package's sources and CasADi's version
    (the model enters the memo key by its content fingerprint). Read once per process, a few
    milliseconds."""
    h = hashlib.sha256(ca.__version__.encode())
    h.update(source_digest().encode())
    return h.hexdigest()


def _entry(key: tuple) -> Path:
    """Where the disk cache describes the compiled horizon of memo key ``key``."""
    digest = hashlib.sha256(repr((key, _code_version())).encode()).hexdigest()[:32]
    return cache_dir() / "horizons" / f"{digest}.pkl"


def _to_disk(entry: Path, hz: Horizon, library: Path) -> None:
    """Record the horizon's fields and its library (which may still be compiling); a cache
    that cannot be written only costs the next process the graph."""
    fields = {f.name: getattr(hz, f.name) for f in dataclasses.fields(hz)
              if f.init and not f.name.startswith("_") and f.name != "function"}
    fields["compiled"] = True
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp = entry.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps({"tag": hz.function.name(), "library": str(library),
                                      "fields": fields}))
        tmp.replace(entry)
    except OSError:
        pass


def _from_disk(entry: Path) -> Horizon | None:
    """The horizon recorded at ``entry`` with its library loaded, or None (no record, its
    library not (yet) built, or a record this version cannot read: the graph is rebuilt)."""
    try:
        record = pickle.loads(entry.read_bytes())
        if not Path(record["library"]).exists():
            return None
        return Horizon(function=ca.external(record["tag"], record["library"]),
                       **record["fields"])
    except Exception:  # any unreadable record means: build it again
        return None


# --------------------------------------------------------------------------------------------
# simulate and its result
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Time series, peaks and sound-bound checks of one closed-loop run.

    Attributes
    ----------
    t : numpy.ndarray
        Controller sample instants t_k (N,).
    q, qd, q_d, qd_d : numpy.ndarray
        True joint positions/velocities and the reference at t_k, (N, n).
    eps, e, edot : numpy.ndarray
        The true state x = (eps, e, edot) of (4.5) at t_k, (N, n).
    tau : numpy.ndarray
        The controller's (commanded) torque held over [t_k, t_k + dt), (N, n); the applied
        torque too when the actuator is ideal.
    tau_applied : numpy.ndarray or None
        The torque the drive applies (delayed, clipped) when the actuator is not ideal (see
        :mod:`elgain_opt.simulate.effects`); None otherwise.
    q_measured : numpy.ndarray or None
        The position the law saw (noisy, quantized) at t_k, (N, n), when the actuator is not
        ideal; None otherwise.
    w, w_eff : numpy.ndarray or None
        w of (4.3) and w_eff = w - (tau - alpha h) at t_k just after the sample, (N, n);
        None for controllers other than the model-free PID.
    metrics : dict
        ``x_inf``, ``eps_inf``, ``e_inf``, ``edot_inf``, ``tau_inf``, ``dtau_inf``, ``w_inf``,
        ``w_eff_inf`` (sup over time of the largest component, the paper's ||.||_inf, over the
        sample instants, both one-sided limits and interior points), ``w_sup2`` and
        ``w_eff_sup2`` (sup_t |w(t)|_2, |w_eff(t)|_2: the W of the sound bounds).
    per_joint : dict
        The same sups per joint for eps, e, edot, tau, dtau.
    x_bound : list of dict
        Each sound bound of the certificate evaluated at W = ``w_eff_sup2``: its name, the
        bounds on ||eps||_inf, ||e||_inf, ||edot||_inf and ||x||_inf, and ``held`` (the
        simulated peaks do not exceed them). Empty for controllers without a certificate.
    paper_bound : dict or None
        The paper's (4.22) at this run, sqrt(n/alpha0) sqrt(1/(alpha1 lambda_min(T)))
        ||w_eff||_inf: it bounds gamma of Theorem 2, NOT ||x||_inf (kept apart, for comparison).
    settings : dict
        What was simulated (model, controller, reference, disturbance, noise, grid).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    eps: np.ndarray
    e: np.ndarray
    edot: np.ndarray
    tau: np.ndarray
    w: np.ndarray | None
    w_eff: np.ndarray | None
    metrics: dict[str, float | None]
    per_joint: dict[str, list[float]]
    x_bound: list[dict[str, Any]]
    settings: dict[str, Any]
    controller: Controller | None = field(default=None, repr=False)
    paper_bound: dict[str, Any] | None = None
    tau_applied: np.ndarray | None = None
    q_measured: np.ndarray | None = None
    #: First sample instant at which the state was non-finite or past DIVERGENCE_THRESHOLD.
    diverged_at: float | None = None
    #: Whether q stayed inside the model's joint ranges over the run.
    q_in_ranges: bool = True

    @property
    def diverged(self) -> bool:
        return self.diverged_at is not None

    @property
    def x_inf(self) -> float:
        return float(self.metrics["x_inf"])  # type: ignore[arg-type]

    @property
    def bounds_held(self) -> bool | None:
        """True if every sound bound held, None if there was none to check (or q left the
        ranges, where the bounds are not certified)."""
        if not self.x_bound or any(b["held"] is None for b in self.x_bound):
            return None
        return all(b["held"] for b in self.x_bound)

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        """JSON-ready: the metrics at top level, bounds, settings (docs/architecture.md keys)."""
        out: dict[str, Any] = {k: (v if v is None or math.isfinite(v) else None)
                               for k, v in self.metrics.items()}
        out["diverged_at"] = self.diverged_at
        out["q_in_ranges"] = self.q_in_ranges
        out["x_bound"] = self.x_bound
        out["bounds_held"] = self.bounds_held
        out["paper_bound"] = self.paper_bound
        out["per_joint"] = self.per_joint
        out["settings"] = self.settings
        if series:
            out["series"] = {k: getattr(self, k).tolist() for k in
                             ("t", "q", "qd", "q_d", "qd_d", "eps", "e", "edot", "tau",
                              "tau_applied", "q_measured", "w", "w_eff")
                             if getattr(self, k) is not None}
        return out

    def summary(self) -> str:
        m = self.metrics
        s = self.settings
        lines = [f"simulation of {s['model']} over {s['duration']:g} s, controller period "
                 f"{s['dt'] * 1e3:g} ms ({s['sampling']}, {s['substeps']} RK4 "
                 f"step{'s' if s['substeps'] != 1 else ''} per period)",
                 f"  controller:   {s['controller']}",
                 f"  reference:    {s['reference']}",
                 f"  disturbance:  {s['disturbance']}",
                 f"  noise:        {s['noise']}",
                 *([f"  effects:      {s['effects_description']}"]
                   if not s.get("effects", {}).get("ideal", True) else [])]
        if self.diverged:
            lines.append(f"  DIVERGED at t = {self.diverged_at:.4g} s (|x| non-finite or above "
                         f"{DIVERGENCE_THRESHOLD:g}); peaks are not reported")
            return "\n".join(lines)
        lines += [f"  ||x||_inf     = {m['x_inf']:.4f}   (eps {m['eps_inf']:.4f}, e "
                 f"{m['e_inf']:.4f}, edot {m['edot_inf']:.4f})",
                 f"  ||tau||_inf   = {m['tau_inf']:.4f} N m,  ||Delta tau||_inf = "
                 f"{m['dtau_inf']:.4f} N m per period"]
        if m.get("w_inf") is not None:
            lines.append(f"  ||w||_inf     = {m['w_inf']:.4f},  ||w_eff||_inf = "
                         f"{m['w_eff_inf']:.4f},  W = sup|w_eff|_2 = {m['w_eff_sup2']:.4f}")
        for b in self.x_bound:
            lines.append(
                f"  sound bound ({b['method']}) at W: ||eps||_inf <= {max(b['eps']):.4g}, "
                f"||e||_inf <= {max(b['e']):.4g}, ||edot||_inf <= {max(b['edot']):.4g}, "
                f"||x||_inf <= {b['x']:.4g}: "
                f"{_held_word(b['held'])} (largest "
                f"peak/bound {b['worst_ratio']:.3g}{'' if b['sound'] else '; NOT sound'})")
        if self.controller is not None and not self.x_bound and m.get("w_inf") is None:
            lines.append("  (no certificate applies to this controller)")
        return "\n".join(lines)


def _held_word(held: bool | None) -> str:
    if held is None:
        return "not applicable (q left the model's ranges, where the bound is certified)"
    return "held" if held else "VIOLATED"


def _divergence(t: np.ndarray, *series: np.ndarray) -> float | None:
    """First t_k with a non-finite state or |x|_inf above DIVERGENCE_THRESHOLD (the state's
    ``series`` side by side, each (N, k))."""
    # the common case first: a NaN makes max() NaN and the comparison False, so only a run
    # with a non-finite or too large entry takes the row-by-row scan below
    # (max and -min, not max(abs): no temporary array of the series' size)
    if all(a.size == 0 or (a.max() <= DIVERGENCE_THRESHOLD and -a.min() <= DIVERGENCE_THRESHOLD)
           for a in series):
        return None
    X = np.hstack(series)
    bad = ~np.isfinite(X).all(axis=1) | (np.abs(np.nan_to_num(X, nan=np.inf)).max(axis=1)
                                         > DIVERGENCE_THRESHOLD)
    k = np.flatnonzero(bad)
    return None if k.size == 0 else float(t[k[0]])


def _as_controller(controller: Any) -> Controller:
    """A Controller, or the model-free PID of gains in any form :func:`as_gains` accepts."""
    if isinstance(controller, Controller):
        return controller
    try:
        return ModelFreePID(as_gains(controller, field="controller"))
    except ValidationError as exc:
        if exc.field != "controller":  # gains, but bad ones: the error names the gain
            raise
        raise ValidationError("controller", "a Controller (ModelFreePID, ComputedTorquePID, "
                              "ZeroTorque) or gains", exc.received,
                              hint=f"as gains it needs {exc.expected}") from None


def _x0(x0: Any, n: int) -> np.ndarray:
    if x0 is None:
        return np.zeros(3 * n)
    try:
        arr = np.asarray(x0, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValidationError("x0", f"{3 * n} numbers (q, qd, eps at t = 0)", x0) from None
    if arr.size == 2 * n:
        arr = np.concatenate([arr, np.zeros(n)])
    if arr.size != 3 * n or not np.all(np.isfinite(arr)):
        raise ValidationError("x0", f"{2 * n} or {3 * n} finite numbers (q, qd[, eps])",
                              x0)
    return arr


def noise_description(velocity_std: float, position_std: float, seed: int) -> str:
    parts = []
    if velocity_std > 0:
        parts.append(f"velocity n ~ N(0, {velocity_std:.6g}^2) (std {velocity_std:.6g}, "
                     f"variance {velocity_std ** 2:.6g})")
    if position_std > 0:
        parts.append(f"position n ~ N(0, {position_std:.6g}^2)")
    if not parts:
        return "none"
    return "; ".join(parts) + f", per controller sample, seed {seed}, seen by the controller only"


def simulate(model: EulerLagrangeModel | str, controller: Any, reference: Any = "paper",
             duration: float = 8.0, dt: float = 1e-3, *, disturbance: Any = None,
             noise_std: float = 0.0, position_noise_std: float = 0.0, seed: int = 0,
             noise: np.ndarray | None = None, x0: Any = None, sampling: str = "zoh",
             substeps: int = 1, p: Any = None, compiled: bool | str = "auto",
             bounds: bool = True, actuator: Any = None, friction: Any = None,
             plant: Any = None) -> SimulationResult:
    """Simulate the closed loop of ``model`` under ``controller`` (Section 5).

    Parameters
    ----------
    model : EulerLagrangeModel or str
        The real plant (a model or a name/path for :func:`elgain_opt.load_model`).
    controller : Controller, or gains
        :class:`~elgain_opt.simulate.controllers.ModelFreePID` (gains in any form
        :func:`elgain_opt.gains.as_gains` accepts are wrapped in it),
        :class:`~elgain_opt.simulate.controllers.ComputedTorquePID` or
        :class:`~elgain_opt.simulate.controllers.ZeroTorque`.
    reference : "paper", list of str, or Reference
        q_d(t): the paper's periodic trajectories or one expression in t per joint.
    duration, dt : float
        Horizon and controller period [s]; duration a whole multiple of dt.
    disturbance : list of str, Signal or None
        d(t) of (3.1), one expression in t per joint (default none).
    noise_std, position_noise_std : float
        Standard deviations of the velocity and position measurement noise (Gaussian, one draw
        per controller sample and joint). The paper's n ~ N(0, 5e-3) is a variance:
        ``noise_std = sqrt(5e-3)``.
    seed : int
        Seed of the noise (numpy ``default_rng``).
    noise : array (N, 2n), optional
        The noise itself (per period: position, then velocity noise), instead of drawing it.
    x0 : array, optional
        q, qd (and eps) at t = 0; default on the reference, q_d(0), qd_d(0), eps = 0, so that
        the error state starts at zero (property (i)).
    sampling : {"zoh", "continuous"}
        Zero-order hold at dt, or the continuous law (4.1)-(4.2).
    substeps : int
        RK4 steps per period (default 1); peaks are taken at both one-sided limits of every
        sample instant and at the ``substeps - 1`` interior points of each period.
    p : array, optional
        Physical parameter values (order ``model.parametric.symbols``, or ``plant``'s
        ``parameter_names``): runs the parametric form of the model with them.
    compiled : bool or "auto"
        Use the compiled horizon. ``"auto"`` (default, where a C compiler is found): a
        horizon not yet in the disk cache runs on CasADi's virtual machine while its library
        compiles in the background, for the next calls and the next runs (``build_horizon``'s
        ``compiled="background"``); True waits for the compiler first.
    bounds : bool
        For the model-free PID, evaluate the certificate's sound ||x||_inf bounds at this run's
        W = sup_t |w_eff(t)|_2 and record whether they held.
    actuator : Actuator or mapping, optional
        Delay, saturation, encoder quantization and the velocity source
        (:class:`elgain_opt.simulate.effects.Actuator`); default ideal.
    friction : Friction or mapping, optional
        Viscous and smooth Coulomb friction of the plant
        (:class:`elgain_opt.simulate.effects.Friction`); default none.
    plant : Plant, optional
        A plant family (:class:`elgain_opt.simulate.plant.Plant`) to run at ``p`` (default
        its nominal parameters) instead of the model's parametric form.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValidationError
        For bad input (dt <= 0, duration not a multiple of dt, wrong number of disturbance
        expressions, NaN gains, a negative delay, ...), naming the field.
    """
    run = _run_inputs(model, controller, reference, duration, dt, disturbance, noise_std,
                      position_noise_std, seed, x0, actuator, friction, plant, p)
    hz = build_horizon(run.model, run.controller, run.duration, run.dt, substeps=substeps,
                       sampling=sampling, parametric=run.p is not None, outputs="series",
                       compiled="background" if compiled == "auto" else compiled,
                       effects=run.effects, plant=run.plant)
    noise_arr, noise_text = _noise_input(hz, run, noise)
    r = hz.signal_samples(run.reference, run.disturbance)
    args = _horizon_args(hz, run, r, noise_arr)
    out = hz.evaluate(**args)
    return _result(hz, out, r, run, noise_text, bounds)


@dataclass(frozen=True)
class _RunInputs:
    """The validated inputs of one :func:`simulate` call."""

    model: EulerLagrangeModel
    controller: Controller
    reference: Reference
    disturbance: Signal
    duration: float
    dt: float
    velocity_std: float
    position_std: float
    seed: int
    x0: np.ndarray | None
    effects: Effects
    plant: Any
    p: np.ndarray | None


def _run_inputs(model: Any, controller: Any, reference: Any, duration: Any, dt: Any,
                disturbance: Any, noise_std: Any, position_noise_std: Any, seed: Any, x0: Any,
                actuator: Any, friction: Any, plant: Any, p: Any) -> _RunInputs:
    """Validate what a run needs; every problem of the signals and noise is reported at once."""
    if isinstance(model, str):
        from ..model.load import load_model

        model = load_model(model)
    if not isinstance(model, EulerLagrangeModel):
        raise ValidationError("model", "an EulerLagrangeModel or a model name",
                              type(model).__name__)
    ctrl = _as_controller(controller)
    ctrl.check_model(model)
    n = model.n
    duration, dt, _steps = _grid(duration, dt)
    problems = Problems()
    ref = dist = None
    try:
        ref = make_reference(reference, n)
    except ValidationError as exc:
        problems.extend(exc)
    try:
        dist = expression_signal(disturbance, n)
    except ValidationError as exc:
        problems.extend(exc)
    stds = []
    for value, name in ((noise_std, "noise_std"), (position_noise_std, "position_noise_std")):
        try:
            stds.append(number(value, name, "nonnegative", "standard deviation"))
        except ValidationError as exc:
            problems.extend(exc)
            stds.append(0.0)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        problems.add("seed", "a whole number >= 0", seed)
    effects = None
    try:
        effects = Effects.of(actuator, friction).for_joints(n)
    except ValidationError as exc:
        problems.extend(exc)
    problems.raise_if_any()
    pv = None
    if plant is not None or p is not None:
        pv, plant = _parameters(model, plant, p)
    return _RunInputs(model, ctrl, ref, dist, duration, dt, stds[0], stds[1], int(seed),
                      None if x0 is None else _x0(x0, n), effects, plant, pv)


def _parameters(model: EulerLagrangeModel, plant: Any, p: Any) -> tuple[np.ndarray, Any]:
    """The parameter vector of a parametric run (and the plant family, if any)."""
    if plant is None:
        if model.parametric is None:
            raise ValidationError("parametric", "a model with physical parameters",
                                  f"model {model.name!r} has none")
        names = tuple(s.name for s in model.parametric.symbols)
        p0 = np.array([float(v) for v in model.parametric.values])
    else:
        names, p0 = plant.parameter_names, plant.p0
    pv = p0 if p is None else np.asarray(p, dtype=float).reshape(-1)
    if pv.shape != p0.shape or not np.all(np.isfinite(pv)):
        raise ValidationError("p", f"{p0.size} finite parameter values ({', '.join(names)})",
                              p)
    return pv, plant


def _noise_input(hz: Horizon, run: _RunInputs, noise: Any) -> tuple[np.ndarray, str]:
    """The noise input (drawn from the seed, or given) and its description."""
    if noise is None:
        return (_seeded_noise(hz, run.velocity_std, run.position_std, run.seed),
                noise_description(run.velocity_std, run.position_std, run.seed))
    arr = np.asarray(noise, dtype=float)
    if arr.shape != (hz.steps, 2 * hz.n) or not np.all(np.isfinite(arr)):
        raise ValidationError("noise", f"a finite ({hz.steps}, {2 * hz.n}) array (one row per "
                              "period: position noise, then velocity noise)",
                              f"shape {arr.shape}")
    return arr, "given sequence"


#: Seeded noise kept for repeated runs (simulate() with the same seed and levels), read-only:
#: drawing 16 000 x 2 normals costs more than the rest of a call outside the horizon.
_NOISE: dict[tuple, np.ndarray] = {}
_NOISE_LOCK = threading.Lock()
_NOISE_MAX_BYTES = 8 << 20  # per entry; larger draws are not kept
_NOISE_ENTRIES = 8


def _seeded_noise(hz: Horizon, velocity_std: float, position_std: float, seed: int
                  ) -> np.ndarray:
    """:meth:`Horizon.noise_samples` (the same numbers), read-only and kept per
    (steps, n, levels, seed) for the next call."""
    key = (hz.steps, hz.n, float(velocity_std), float(position_std), int(seed))
    with _NOISE_LOCK:
        hit = _NOISE.get(key)
    if hit is not None:
        return hit
    arr = hz.noise_samples(velocity_std, position_std, seed)
    arr.setflags(write=False)
    if arr.nbytes <= _NOISE_MAX_BYTES:
        with _NOISE_LOCK:
            while len(_NOISE) >= _NOISE_ENTRIES:
                _NOISE.pop(next(iter(_NOISE)))
            _NOISE[key] = arr
    return arr


def _horizon_args(hz: Horizon, run: _RunInputs, r: np.ndarray, noise: np.ndarray
                  ) -> dict[str, Any]:
    """The named inputs of the horizon for one run."""
    revolute = run.plant.revolute if run.plant is not None else _revolute(run.model)
    args: dict[str, Any] = {"x0": hz.start_state(r) if run.x0 is None else run.x0, "r": r,
                            "noise": noise, **run.controller.gain_values(hz.n),
                            **hz.effect_inputs(run.effects, revolute)}
    if run.p is not None:
        args["p"] = run.p
    return args


def _revolute(model: EulerLagrangeModel) -> tuple[bool, ...]:
    kinds = model.joint_kinds
    return tuple(k != "prismatic" for k in kinds) if kinds else (True,) * model.n


def peak_certificate(gains: Any, model: EulerLagrangeModel, p: Any = None,
                     plant: Any = None) -> Any:
    """The certificate of ``gains`` on ``model`` with its sound ||x||_inf bounds (memoized).

    :func:`elgain_opt.certify.certificate.certify` with the model's certified inertia bounds (3.3)
    (with ``p``: those of the model with these parameter values; with a ``plant`` family:
    :meth:`~elgain_opt.simulate.plant.Plant.inertia_bounds` of that row), the level-set bound
    (a) and the SDP bound (b); the Section 4 SDPs (a)-(c) are skipped (not needed for the peak
    bounds).
    """
    from ..certify.certificate import certify

    key_p = None if p is None else tuple(float(v) for v in np.asarray(p).reshape(-1))
    if plant is not None:
        return memoized(("peak_certificate", gains, plant.fingerprint, key_p),
                        lambda: bounds_certificate(gains, plant.inertia_bounds(
                            np.array([key_p if key_p is not None else plant.p0]))))

    def build() -> Any:
        plant_model = model
        if key_p is not None:
            names = [sym.name for sym in model.parametric.symbols]
            plant_model = model.with_parameters(**dict(zip(names, key_p, strict=True)))
        return certify(gains, plant_model, sdp=False, closed_loop=False)

    return memoized(("peak_certificate", gains, model.fingerprint, key_p), build)


def bounds_certificate(gains: Any, inertia: Sequence[Any], sdp: bool = True) -> Any:
    """The peak-bound certificate of ``gains`` for given inertia bounds
    ``(m_lo, m_hi, certified, method)`` (e.g. covering a population of plants)."""
    from ..certify.certificate import certify
    from ..model.bounds import Bound

    lo, hi, certified, how = inertia
    return certify(gains, inertia_bounds=(Bound(lo, certified, how, lo),
                                          Bound(hi, certified, how, hi)),
                   sdp=False, peak_sdp=sdp)


def check_bounds(certificate: Any, W: float, per_joint: Mapping[str, Sequence[float]],
                 x0: Sequence[float] | None = None) -> list[dict[str, Any]]:
    """Each sound bound at W against simulated per-joint peaks; one dict per method.

    Parameters
    ----------
    certificate : Certificate or PeakBounds
        From :func:`peak_certificate` / :func:`elgain_opt.certify.certificate.certify` (anything
        with ``x_bound(W, x0)`` returning the ``level_set`` and ``sdp`` entries).
    W : float
        sup_t |w_eff(t)|_2 of the run.
    per_joint : mapping
        Simulated sup_t |eps_i|, |e_i|, |edot_i| per joint (keys ``eps``, ``e``, ``edot``).
    x0 : sequence of 3n floats, optional
        The run's initial true state (eps, e, edot); the bounds then include V(x0).

    Returns
    -------
    list of dict
        ``method``, ``description``, ``W``, ``eps``/``e``/``edot`` (bounds per joint),
        ``x_inf`` (bound on ||x||_inf), ``sound`` (exactly re-checked with certified inertia
        bounds), ``held`` (every simulated peak within its bound), ``worst_ratio`` (largest
        simulated peak / bound).
    """
    x0v = None if x0 is None or not np.any(np.asarray(x0) != 0) else list(x0)
    xb = certificate.x_bound(float(W), x0v)
    out = []
    for method in ("level_set", "sdp"):
        entry = xb.get(method)
        if entry is None:
            continue
        ratios = [sim / bnd if bnd > 0 else math.inf
                  for comp in ("eps", "e", "edot")
                  for sim, bnd in zip(per_joint[comp], entry[comp], strict=True)]
        worst = max(ratios)
        out.append({"method": method, "description": entry["method"], "W": float(W),
                    "eps": entry["eps"], "e": entry["e"], "edot": entry["edot"],
                    "x": entry["x_inf"], "sound": bool(entry["sound"]),
                    "held": bool(worst <= 1.0), "worst_ratio": float(worst)})
    return out


def _ranges(model: EulerLagrangeModel) -> np.ndarray:
    """``model.ranges_float`` once per model content (it evaluates SymPy numbers: ~0.1 ms)."""
    def build() -> np.ndarray:
        arr = model.ranges_float
        arr.setflags(write=False)
        return arr

    return memoized(("ranges_float", model.fingerprint), build)


def _q_in_ranges(qs: np.ndarray, rng: np.ndarray) -> bool:
    """Every q_k finite and inside its joint's range (``qs`` (N, n), ``rng`` (n, 2))."""
    # first the whole series against the narrowest common range (two reductions, no
    # temporaries): that holding proves every joint inside its own finite range; otherwise
    # (a NaN makes min/max NaN and fails it) the exact per-joint check, where a NaN fails both
    # comparisons and an inf fails a finite range -- finiteness is scanned only for an
    # infinite range
    finite_rng = bool(np.all(np.isfinite(rng)))
    if qs.size and finite_rng and qs.min() >= rng[:, 0].max() and qs.max() <= rng[:, 1].min():
        return True
    return bool(np.all(qs >= rng[:, 0]) and np.all(qs <= rng[:, 1])
                and (finite_rng or np.all(np.isfinite(qs))))


def _result(hz: Horizon, out: Mapping[str, np.ndarray], r: np.ndarray, run: _RunInputs,
            noise_text: str, bounds: bool) -> SimulationResult:
    ctrl, model = run.controller, run.model
    peaks = hz.peaks_of(out["peaks"])
    metrics, per = peaks.metrics(), peaks.per_joint()
    t = hz.times()
    q_d, qd_d = hz._reference_columns(r)
    diverged_at = _divergence(t, out["eps"], out["e"], out["edot"])
    rng = _ranges(model)
    qs = np.asarray(out["q"], dtype=float)
    q_in = _q_in_ranges(qs, rng)
    x_bound: list[dict[str, Any]] = []
    paper_bound = None
    if bounds and isinstance(ctrl, ModelFreePID) and diverged_at is None:
        cert = peak_certificate(ctrl.gains, model, run.p, run.plant)
        x0_true = [*out["eps"][0], *out["e"][0], *out["edot"][0]]
        x_bound = check_bounds(cert, metrics["w_eff_sup2"], per, x0_true)
        if not q_in:  # the bounds rest on model bounds over the ranges
            x_bound = [dict(b, held=None) for b in x_bound]
        paper_bound = {
            "gamma_bound": cert.linf_gain * metrics["w_eff_inf"],
            "linf_gain": cert.linf_gain, "paper_measure": cert.paper_measure,
            "x_inf_below": metrics["x_inf"] <= cert.linf_gain * metrics["w_eff_inf"],
            "note": "the paper's (4.22) with ||w_eff||_inf: bounds gamma of Theorem 2, not "
                    "||x||_inf"}
    settings = {
        "model": model.name, "controller": ctrl.describe(), "controller_kind": ctrl.kind,
        "reference": run.reference.describe(), "disturbance": run.disturbance.describe(),
        "noise": noise_text, "duration": run.duration, "dt": hz.dt, "steps": hz.steps,
        "sampling": hz.sampling, "substeps": hz.substeps, "compiled": hz.compiled,
        "parameters": None if run.p is None else dict(zip(hz.parameter_names, run.p.tolist(),
                                                          strict=True)),
        "effects": run.effects.to_dict(), "effects_description": run.effects.describe(),
    }
    return SimulationResult(
        t=t, q=out["q"], qd=out["qd"], q_d=q_d.copy(), qd_d=qd_d.copy(), eps=out["eps"],
        e=out["e"], edot=out["edot"],
        tau=out["tau"], w=out["w"] if hz.with_w else None,
        w_eff=out["w_eff"] if hz.with_w else None, metrics=metrics, per_joint=per,
        x_bound=x_bound, settings=settings, controller=ctrl, paper_bound=paper_bound,
        tau_applied=out.get("tau_applied"), q_measured=out.get("q_measured"),
        diverged_at=diverged_at, q_in_ranges=q_in)
