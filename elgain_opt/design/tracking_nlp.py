"""The ``tracking`` objective (auto-tuning, the paper's stated future work).

Minimise the simulated ||x||_inf (or ||e||_inf) of the nonlinear closed loop on the spec's
trajectory, with a fixed noise realisation (the spec's seed), subject to the simulated
||tau_i||_inf and ||Delta tau_i||_inf limits and the torque model's noise constraints, started
from the ``paper`` solution. The simulation is one CasADi function of the gains
(:func:`elgain_opt.simulate.horizon.build_horizon`), so IPOPT gets exact gradients. Maxima over
time are non-smooth; they are replaced by a log-sum-exp surrogate whose sharpness grows in
stages (continuation). LSE >= max, so the surrogate limits are conservative; the values
reported, and those that select the result, are always the true maxima.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..gains import PIDGains
from .constraints import ActiveConstraint, ConstraintKind
from .nlp import GainVariables, Solution, var_names
from .problem import DesignProblem, refine_load

__all__ = ["smooth_max", "solve_tracking"]

Progress = Callable[[str], None]

#: Sharpness of the log-sum-exp surrogate of the maxima in ``tracking``, stage by stage.
_KAPPAS = (100.0, 1000.0)


def _quiet(_: str) -> None:
    return None


class _Tracker:
    """The simulated closed loop as CasADi expressions of the log gains, and a fast evaluator."""

    def __init__(self, p: DesignProblem, metric: str, seed: int):
        from ..simulate.horizon import build_horizon

        self.p = p
        s = p.spec
        n = p.n
        self.metric = metric
        self.seed = seed
        hz_sym = build_horizon(p.model, "pid", s.duration, s.period, outputs="series",
                               compiled=False)
        self.hz = build_horizon(p.model, "pid", s.duration, s.period, outputs="series",
                                compiled="auto")
        self.r = self.hz.signal_samples(p.reference, p.disturbance)
        self.noise = self.hz.noise_samples(s.velocity_noise_std, s.position_noise_std, seed)
        self.x = ca.MX.sym("x", 2 * n + 1)  # u = log K_P, v = log K_I, a = log alpha1
        u, v, a = self.x[:n], self.x[n:2 * n], self.x[2 * n]
        alpha = s.alpha0 + ca.exp(a)
        out = hz_sym.function(x0=ca.DM(self.hz.start_state(self.r)), r=ca.DM(self.r.T),
                              noise=ca.DM(self.noise.T), kp=ca.exp(u), ki=ca.exp(v),
                              alpha=alpha)
        rows = ["eps", "e", "edot"] if metric == "x" else ["e"]
        self.rows = rows
        self.X = ca.vec(ca.vertcat(*[out[k] for k in rows]))  # column-major: k * R + j
        self.TAU = out["tau"]  # n x N
        self.compiled = False
        self.note = ""
        self.fg = self._surrogates()

    def _surrogates(self) -> ca.Function:
        """FG(x, par) -> (f, g): the smoothed objective and the smoothed torque and rate limits,
        par = (1 / objective scale, kappa); compiled with its Jacobian where a C compiler is
        found (about 4x faster derivatives; built once per content, cached on disk)."""
        from ..numeric.cache import compiled_library, find_compiler

        p, n = self.p, self.p.n
        par = ca.MX.sym("par", 2)
        f = smooth_max(self.X * par[0], par[1])
        g = []
        steps = self.TAU.shape[1]
        for rows, lim in ((self.TAU, p.torque_limit),
                          (self.TAU[:, 1:] - self.TAU[:, :-1] if steps > 1 else None,
                           p.rate_limit)):
            keep = [i for i in range(n) if math.isfinite(lim[i])]
            if rows is None or not keep:
                g.append(ca.MX(0))
                continue
            # one smoothed constraint per kind over all joints and samples (each scaled by its
            # limit): few outputs keep the derivatives cheap for many joints
            g.append(smooth_max(ca.vertcat(*[rows[i, :].T / lim[i] for i in keep]), par[1]))
        h = hashlib.sha256(repr((p.model.fingerprint, self.rows, p.spec.duration,
                                 p.spec.period, p.spec.alpha0, p.torque_limit.tolist(),
                                 p.rate_limit.tolist())).encode())
        h.update(self.r.tobytes())
        h.update(self.noise.tobytes())
        tag = "elgain_tracking_" + h.hexdigest()[:16]
        fun = ca.Function(tag, [self.x, par], [f, ca.vertcat(*g)], ["x", "par"], ["f", "g"])
        if find_compiler() is None:
            self.note = "no C compiler: the tracking NLP runs in CasADi's virtual machine"
            return fun
        try:
            cg = ca.CodeGenerator(f"{tag}.c", {"with_header": False, "verbose": False})
            cg.add(fun)
            cg.add(fun.jacobian())
            lib = compiled_library({f"{tag}.c": cg.dump()}, name=tag, flags=("-std=c99", "-O2"))
        except Exception as exc:  # a compiler failure only costs speed
            self.note = f"compiling the tracking NLP failed ({type(exc).__name__}); uncompiled"
            return fun
        self.compiled = True
        return ca.external(tag, str(lib))

    def evaluate(self, gains: PIDGains) -> dict[str, Any]:
        """True peaks and the series (time-major) at ``gains`` (compiled horizon)."""
        out = self.hz.evaluate(r=self.r, noise=self.noise,
                               kp=gains.kp, ki=gains.ki, alpha=np.array([gains.alpha]))
        n = self.p.n
        pk = out["peaks"]
        per = {name: pk[k * n:(k + 1) * n] for k, name in
               enumerate(("eps", "e", "edot", "tau", "dtau"))}
        X = np.concatenate([out[k] for k in self.rows], axis=1)  # (N, R)
        metric = float(max(per[k].max() for k in self.rows))
        finite = bool(np.all(np.isfinite(pk)))
        return {"X": X, "tau": out["tau"], "per": per, "metric": metric, "finite": finite,
                "x_inf": float(max(per["eps"].max(), per["e"].max(), per["edot"].max()))}


def smooth_max(v: Any, kappa: float) -> Any:
    """log-sum-exp surrogate of max_j |v_j|: max <= LSE_kappa <= max + log(len(v)) / kappa.

    Shifted by the (non-smooth) max for numerical range; the shift cancels exactly in the value
    and in the derivative, so the result is smooth.
    """
    a = ca.sqrt(v * v + 1e-24)
    top = ca.mmax(a)
    return top + ca.log(ca.sum1(ca.exp(kappa * (a - top)))) / kappa


def solve_tracking(p: DesignProblem, start: PIDGains, *, metric: str = "x",
                   progress: Progress = _quiet,
                   kappas: Sequence[float] = _KAPPAS) -> Solution:
    """``tracking``: minimise the simulated ||x||_inf (or ||e||_inf) from ``start``.

    The maxima over the horizon are replaced by :func:`smooth_max` with sharpness kappa (in
    units of the start's value, resp. of each limit), solved for increasing kappa from the
    previous solution (continuation). Since LSE >= max, a solution meeting the smoothed limits
    meets the true ones on the optimised run. The torque model's constraints (the noise
    robustness of the limits) use a_k from a noise-free run at the previous stage's gains. The
    true maxima of every stage are evaluated and the best stage meeting every limit on the
    optimised run is kept (the start included).
    """
    t_start = time.perf_counter()
    s = p.spec
    progress("tracking: building the simulation as a CasADi function of the gains, with its "
             "derivatives (compiled once per spec and noise draw, then cached)")
    tr = _Tracker(p, metric, s.noise_seed)
    gv = GainVariables(p, extra=0)  # the shared (model) constraints, SX in (u, v, a)
    gv.shared()
    shared_mx = ca.Function("shared", [gv.x], [ca.vertcat(*gv.g.exprs)])(tr.x)

    def feasible(ev: dict[str, Any]) -> bool:
        per = ev["per"]
        return ev["finite"] and bool(np.all(per["tau"] <= p.torque_limit * (1 + 1e-9))) and \
            bool(np.all(per["dtau"] <= p.rate_limit * (1 + 1e-9)))

    ev = tr.evaluate(start)
    start_metric = ev["metric"]
    history: list[dict[str, Any]] = [{"stage": 0, "kappa": None, "metric": ev["metric"],
                                      "x_inf": ev["x_inf"], "feasible": feasible(ev),
                                      "gains": start.to_dict()}]
    best = (ev["metric"] if feasible(ev) else math.inf, start, ev)
    progress(f"tracking: start (paper solution) simulated ||{metric}||_inf = "
             f"{ev['metric']:.5f} on noise seed {s.noise_seed}")
    x_ref = max(ev["metric"], 1e-12)
    iterations = 0
    status = "not run"
    xv = np.array([*np.log(start.kp), *np.log(start.ki), math.log(start.alpha1)])
    if tr.note:
        progress(f"tracking: {tr.note}")
    for stage, kappa in enumerate(kappas, start=1):
        if stage > 1:  # the torque model's a_k from a noise-free run at the current gains
            gv = GainVariables(refine_load(p, gv.gains(xv)), extra=0)
            gv.shared()
            shared_mx = ca.Function("shared", [gv.x], [ca.vertcat(*gv.g.exprs)])(tr.x)
        out = tr.fg(tr.x, ca.DM([1.0 / x_ref, kappa]))
        lbg = [*gv.g.lb, -math.inf, -math.inf]
        ubg = [*gv.g.ub, 1.0, 1.0]
        nlp = {"x": tr.x, "f": out[0], "g": ca.vertcat(shared_mx, out[1])}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": 60,
                "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
                "ipopt.mu_strategy": "adaptive"}
        solver = ca.nlpsol(f"design_tracking_{stage}", "ipopt", nlp, opts)
        res = solver(x0=np.clip(xv, gv.lbx, gv.ubx), lbx=gv.lbx, ubx=gv.ubx, lbg=lbg, ubg=ubg)
        st = solver.stats()
        status = str(st.get("return_status"))
        iters = int(st.get("iter_count", 0))
        iterations += iters
        xv = np.asarray(res["x"]).ravel()
        cand = gv.gains(xv)
        ev_c = tr.evaluate(cand)
        ok = feasible(ev_c) and _shared_ok(gv, xv)
        history.append({"stage": stage, "kappa": kappa, "metric": ev_c["metric"],
                        "surrogate": float(res["f"]) * x_ref, "x_inf": ev_c["x_inf"],
                        "feasible": ok, "ipopt": status, "iterations": iters,
                        "gains": cand.to_dict()})
        progress(f"tracking: stage {stage} (kappa {kappa:g}): IPOPT {status} after {iters} "
                 f"iterations, simulated ||{metric}||_inf = {ev_c['metric']:.5f}"
                 f"{'' if ok else ' (breaks a limit on this run)'}")
        if ok and ev_c["metric"] < best[0]:
            best = (ev_c["metric"], cand, ev_c)
    metric_best, gains_best, ev_best = best
    if not math.isfinite(metric_best):
        gains_best, ev_best = start, ev
        metric_best = ev["metric"]
    act = _tracking_active(p, gv, gains_best, ev_best)
    return Solution(gains_best, metric_best,
                    f"simulated ||{metric}||_inf on noise seed {s.noise_seed}", status, True,
                    iterations, time.perf_counter() - t_start, tuple(act),
                    {"start_metric": start_metric, "stages": history,
                     "design_seed": s.noise_seed,
                     "smoothing": "log-sum-exp, continuation in kappa " +
                                  ", ".join(f"{k:g}" for k in kappas),
                     "compiled": tr.compiled})


def _shared_ok(gv: GainVariables, xv: np.ndarray) -> bool:
    f = ca.Function("chk", [gv.x], [ca.vertcat(*gv.g.exprs)])
    val = np.asarray(f(xv)).ravel()
    tol = 1e-6
    return all(gv.g.lb[k] - tol <= val[k] <= gv.g.ub[k] + tol for k in range(len(val)))


def _tracking_active(p: DesignProblem, gv: GainVariables, gains: PIDGains,
                     ev: dict[str, Any]) -> list[ActiveConstraint]:
    out: list[ActiveConstraint] = []
    n = p.n
    xv = np.array([*np.log(gains.kp), *np.log(gains.ki), math.log(gains.alpha1)])
    f = ca.Function("chk", [gv.x], [ca.vertcat(*gv.g.exprs)])
    val = np.asarray(f(xv)).ravel()
    for k, row in enumerate(gv.g.rows):
        lb, ub = row.lb, row.ub
        tight = (math.isfinite(ub) and ub - val[k] <= 1e-4 * max(1.0, abs(ub))) or \
            (math.isfinite(lb) and val[k] - lb <= 1e-4 * max(1.0, abs(lb)))
        if tight:
            rd = row.report(xv) if row.report is not None else None
            out.append(ActiveConstraint(
                row.name, row.kind, value=None if rd is None else rd.value,
                limit=None if rd is None else rd.limit, median=None if rd is None else rd.median,
                meaning="" if rd is None else rd.meaning, joint=row.joint))
    for i in range(n):
        for key, lim, label, kind in (
                ("tau", p.torque_limit[i], "torque", ConstraintKind.SIMULATED_TORQUE),
                ("dtau", p.rate_limit[i], "torque_rate", ConstraintKind.SIMULATED_TORQUE_RATE)):
            v = float(ev["per"][key][i])
            if math.isfinite(lim) and v >= (1 - 1e-3) * lim:
                out.append(ActiveConstraint(f"spec.limits.{label}[{i}]", kind, value=v,
                                            limit=float(lim), joint=i))
    for k, name in enumerate(var_names(n)):
        for side, lim in (("upper", gv.ubx[k]), ("lower", gv.lbx[k])):
            if abs(xv[k] - lim) <= 1e-4 * max(1.0, abs(lim)):
                out.append(ActiveConstraint(f"spec.gains.{name} {side} bound",
                                            ConstraintKind.GAIN_BOX,
                                            value=float(math.exp(xv[k])),
                                            limit=float(math.exp(lim))))
    return out
