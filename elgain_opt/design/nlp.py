"""The design NLPs' common parts: log gain variables, named constraints, IPOPT, active sets.

Every objective optimises over u = log K_P, v = log K_I (diagonals) and a = log alpha1
(alpha0 is the spec's): logarithms give positivity for free and a uniform scale. Constraints
are added by name and :class:`~elgain_opt.design.constraints.ConstraintKind`, so the report can
say which bind and why.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..errors import SpecificationInfeasible
from ..gains import PIDGains
from .constraints import ActiveConstraint, ConstraintKind, Side
from .torque_model import peak_quantile

if TYPE_CHECKING:
    from .problem import DesignProblem

__all__ = ["ConstraintSet", "GainVariables", "NamedConstraint", "NlpResult", "Reading",
           "Solution", "Solved", "active_set", "at_box", "binds", "bound_record", "raise_if_failed",
           "solve_and_read", "solve_nlp", "start_point", "var_names"]


@dataclass(frozen=True)
class Reading:
    """A constraint read in the spec's units at a solution (for the report)."""

    value: float
    limit: float
    median: float | None = None
    meaning: str = ""


@dataclass(frozen=True)
class NamedConstraint:
    """One row lb <= g(x) <= ub of an NLP, with what it means.

    ``report`` (optional) reads the constraint in the spec's units at a point x.
    """

    name: str
    kind: ConstraintKind
    lb: float
    ub: float
    joint: int | None = None
    report: Callable[[np.ndarray], Reading] | None = None


@dataclass
class ConstraintSet:
    """The rows g(x) of an NLP (a builder: objectives add rows, the solver reads them)."""

    exprs: list[Any] = field(default_factory=list)
    rows: list[NamedConstraint] = field(default_factory=list)

    def add(self, name: str, kind: ConstraintKind, expr: Any, lb: float = -math.inf,
            ub: float = math.inf, joint: int | None = None,
            report: Callable[[np.ndarray], Reading] | None = None) -> None:
        self.exprs.append(expr)
        self.rows.append(NamedConstraint(name, kind, lb, ub, joint, report))

    @property
    def lb(self) -> list[float]:
        return [r.lb for r in self.rows]

    @property
    def ub(self) -> list[float]:
        return [r.ub for r in self.rows]


class GainVariables:
    """Log variables u = log K_P, v = log K_I, a = log alpha1 (plus ``extra`` epigraph ones),
    their box from the spec, and the constraints every objective shares."""

    def __init__(self, p: DesignProblem, extra: int):
        n = self.n = p.n
        self.p = p
        self.x = ca.SX.sym("x", 2 * n + 1 + extra)
        self.u = self.x[:n]
        self.v = self.x[n:2 * n]
        self.a = self.x[2 * n]
        self.extra = self.x[2 * n + 1:]
        self.kp = ca.exp(self.u)
        self.ki = ca.exp(self.v)
        self.alpha1 = ca.exp(self.a)
        self.alpha = p.spec.alpha0 + self.alpha1
        s = p.spec
        self.lbx = [math.log(s.kp_bounds[0])] * n + [math.log(s.ki_bounds[0])] * n + \
            [math.log(s.alpha1_bounds[0])]
        caps = [(s.alpha1_bounds[1], ConstraintKind.GAIN_BOX),
                (p.guards.alpha_max() - s.alpha0, ConstraintKind.SAMPLING_GUARD)]
        if p.alpha_cap is not None:
            caps.append((p.alpha_cap[0] - s.alpha0, ConstraintKind.VALIDATION_CAP))
        a1_hi, cap_kind = min(caps, key=lambda c: c[0])
        #: what alpha1's upper bound is: the spec's box, the loop guards' cap on alpha, or a
        #: cap a validation back-off found
        self.alpha1_cap = cap_kind
        if a1_hi <= s.alpha1_bounds[0]:
            raise SpecificationInfeasible(
                "spec.period", p.alpha_max_sampling, s.alpha0 + s.alpha1_bounds[0],
                "the sampling guard alpha dt <= m_lo leaves no room for alpha1 in its box (the "
                "lightest mode of M is too light for this controller period)")
        #: joints whose K_I lower bound is the problem's floor, not the spec's box
        self.ki_floored = [False] * n
        if p.ki_floor is not None:
            for i, v in enumerate(p.ki_floor[0]):
                if math.log(v) > self.lbx[n + i]:
                    self.lbx[n + i] = math.log(v)
                    self.ki_floored[i] = True
        self.ubx = [math.log(s.kp_bounds[1])] * n + [math.log(s.ki_bounds[1])] * n + \
            [math.log(a1_hi)]
        self.a1_hi = a1_hi
        self.g = ConstraintSet()

    def shared(self) -> None:
        """(4.2) with margin, the loop guards and the torque model's limits."""
        p, g, n = self.p, self.g, self.n
        margin = max(p.spec.margin, 1e-9)
        for i in range(n):
            g.add(f"K_P[{i}]^2 >= (2 + margin) K_I[{i}]", ConstraintKind.GAIN_CONDITION,
                  2 * self.u[i] - self.v[i], lb=math.log(2 + margin), joint=i)
        p.guards.add_to(self)
        if p.noise.zero:
            return
        for i in range(n):
            for kind, std, S, lim, a in (
                    ("torque", p.noise.torque_std, p.S_tau[i], p.torque_limit[i],
                     p.load.tau[:, i]),
                    ("torque_rate", p.noise.rate_std, p.S_rate[i], p.rate_limit[i],
                     p.load.dtau[:, i])):
                if not math.isfinite(S):
                    continue
                expr = ca.log(std(self.alpha, self.kp[i], self.ki[i], i))
                g.add(f"spec.limits.{kind}[{i}]", ConstraintKind.TORQUE_MODEL, expr,
                      ub=math.log(S), joint=i,
                      report=_model_report(p, std, i, a, lim, kind))

    def gains(self, xv: np.ndarray) -> PIDGains:
        """The gains at a point, clipped into the box and onto (4.2) exactly."""
        n = self.n
        s = self.p.spec
        # IPOPT may relax bounds by ~1e-8: clip to the spec's box
        kp = np.clip(np.exp(xv[:n]), *s.kp_bounds)
        ki = np.clip(np.exp(xv[n:2 * n]), *s.ki_bounds)
        a1 = float(np.clip(np.exp(xv[2 * n]), s.alpha1_bounds[0], self.a1_hi))
        margin = max(s.margin, 1e-9)
        ki = np.minimum(ki, kp * kp / (2 + margin) / (1 + 1e-9))  # exact (4.2) after rounding
        return PIDGains(kp, ki, s.alpha0, a1)


def _model_report(p: DesignProblem, std: Callable, i: int, a: np.ndarray, lim: float,
                  kind: str) -> Callable[[np.ndarray], Reading]:
    def rep(xv: np.ndarray) -> Reading:
        n = p.n
        kp, ki = math.exp(xv[i]), math.exp(xv[n + i])
        alpha = p.spec.alpha0 + math.exp(xv[2 * n])
        s = float(std(alpha, kp, ki, i))
        return Reading(peak_quantile(a, s, 1 - p.beta), float(lim), peak_quantile(a, s, 0.5),
                       f"predicted peak |{'Delta ' if kind == 'torque_rate' else ''}tau_"
                       f"{i + 1}| at the {100 * (1 - p.beta):.3g}% quantile")
    return rep


@dataclass(frozen=True)
class NlpResult:
    """IPOPT's answer: the point, its status, constraint values and multipliers."""

    x: np.ndarray
    status: str
    success: bool
    iterations: int
    time: float
    g: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    lbx: list[float]
    ubx: list[float]


def solve_nlp(gv: GainVariables, f: Any, x0: Sequence[float], name: str,
              options: dict[str, Any] | None = None) -> NlpResult:
    """Minimise f over gv's variables and constraints with IPOPT from x0 (clipped to the box).

    IPOPT's answer is kept on disk (:func:`~elgain_opt.design.torque_model.cached_array`)
    under the exact problem: the serialised CasADi function of the objective and the
    constraints (every constant by its bytes), the start, every bound, the options and
    CasADi's version (which ships IPOPT); IPOPT is deterministic, so a warm design's two
    ``paper`` solves neither load IPOPT nor iterate. Only a solve that succeeded is kept (a
    failure is solved, and reported, again). Nothing downstream trusts the answer: the gains
    are validated and certified from scratch. A kept answer reports ``time`` 0.
    """
    from ..certify.cache import cache_enabled
    from .torque_model import array_record

    g = gv.g
    nlp = {"x": gv.x, "f": f, "g": ca.vertcat(*g.exprs)}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-9, "ipopt.max_iter": 500, "ipopt.mu_strategy": "adaptive"}
    opts.update(options or {})
    lbx = [*gv.lbx, *[-math.inf] * int(gv.extra.numel())]
    ubx = [*gv.ubx, *[math.inf] * int(gv.extra.numel())]
    x0 = np.clip(np.asarray(x0, dtype=float), lbx, ubx)
    record = None
    if cache_enabled():
        graph = ca.Function("nlp", [nlp["x"]], [nlp["f"], nlp["g"]]).serialize()
        hexes = [[float(v).hex() for v in vec] for vec in (x0, lbx, ubx, g.lb, g.ub)]
        record = array_record("ipopt", [ca.__version__, name, _digest(graph), hexes,
                                        _json_options(opts)])
        kept = _from_vector(record.read(), lbx, ubx)
        if kept is not None:
            return kept
    solver = ca.nlpsol(name, "ipopt", nlp, opts)
    t0 = time.perf_counter()
    res = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=g.lb, ubg=g.ub)
    dt = time.perf_counter() - t0
    stats = solver.stats()
    out = NlpResult(x=np.asarray(res["x"]).ravel(), status=str(stats.get("return_status")),
                    success=bool(stats.get("success")),
                    iterations=int(stats.get("iter_count", 0)), time=dt,
                    g=np.asarray(res["g"]).ravel(), lam_g=np.asarray(res["lam_g"]).ravel(),
                    lam_x=np.asarray(res["lam_x"]).ravel(), lbx=lbx, ubx=ubx)
    if record is not None and out.success and out.status in _KEPT_STATUSES:
        record.write(_to_vector(out))
    return out


#: IPOPT outcomes an answer is kept for (by their index in this tuple)
_KEPT_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _digest(text: str) -> str:
    import hashlib

    return hashlib.sha256(text.encode()).hexdigest()


def _json_options(opts: dict[str, Any]) -> list[list[Any]]:
    """Solver options as a sorted, JSON-able key part (values by their repr)."""
    return sorted([k, repr(v)] for k, v in opts.items())


def _to_vector(r: NlpResult) -> np.ndarray:
    """An answer as one float vector: status, iterations, sizes, then x, g, lam_g, lam_x."""
    return np.concatenate([[_KEPT_STATUSES.index(r.status), r.iterations, r.x.size, r.g.size],
                           r.x, r.g, r.lam_g, r.lam_x])


def _from_vector(v: np.ndarray | None, lbx: list[float], ubx: list[float]) -> NlpResult | None:
    """The answer :func:`_to_vector` wrote (None: no record, or not one of this shape)."""
    if v is None or v.ndim != 1 or v.size < 4:
        return None
    status, iters, nx, ng = (int(k) for k in v[:4])
    if not (0 <= status < len(_KEPT_STATUSES)) or v.size != 4 + 2 * nx + 2 * ng \
            or nx != len(lbx):
        return None
    x, g, lam_g, lam_x = np.split(v[4:], np.cumsum([nx, ng, ng]))
    return NlpResult(x=x, status=_KEPT_STATUSES[status], success=True, iterations=iters,
                     time=0.0, g=g, lam_g=lam_g, lam_x=lam_x, lbx=lbx, ubx=ubx)


#: Smallest multiplier (elasticity of the objective w.r.t. the limit) of a binding constraint.
ACTIVE_MULTIPLIER = 1e-4


def binds(multiplier: float, slack: float) -> bool:
    """Does a constraint bind at an IPOPT solution?

    The constraints and the objectives of the model NLPs are logarithms of the limited
    quantities, so the slack ``s`` is a relative distance to the limit and the multiplier
    ``lambda`` the elasticity of the objective with respect to the limit (relaxing it by 1 %
    improves the objective by about lambda %). At an interior-point solution
    lambda s ~ mu (complementarity), so whichever of the two is larger is the one that is not
    zero: a constraint binds when |lambda| > s and |lambda| >= :data:`ACTIVE_MULTIPLIER`.
    """
    lam = abs(multiplier)
    return lam >= ACTIVE_MULTIPLIER and lam > max(slack, 0.0)


def active_set(gv: GainVariables, res: NlpResult) -> list[ActiveConstraint]:
    """Constraints and variable bounds that bind at the solution (:func:`binds`)."""
    out: list[ActiveConstraint] = []
    for k, row in enumerate(gv.g.rows):
        lam = float(res.lam_g[k])  # CasADi: > 0 at an upper bound, < 0 at a lower one
        side, lim = (Side.UPPER, row.ub) if lam > 0 else (Side.LOWER, row.lb)
        if not math.isfinite(lim):
            continue
        slack = lim - res.g[k] if side is Side.UPPER else res.g[k] - lim
        if binds(lam, slack):
            out.append(_record(row, side, lam, res.x))
    for k, name in enumerate(var_names(gv.n)):
        lam = float(res.lam_x[k])
        side, lim = (Side.UPPER, res.ubx[k]) if lam > 0 else (Side.LOWER, res.lbx[k])
        if not math.isfinite(lim):
            continue
        slack = lim - res.x[k] if side is Side.UPPER else res.x[k] - lim
        if not binds(lam, slack):
            continue
        out.append(bound_record(gv, k, name, side, lam, res.x[k], lim))
    return out


def bound_record(gv: GainVariables, k: int, name: str, side: Side, lam: float, x: float,
                 lim: float) -> ActiveConstraint:
    """A binding variable bound, named for what it is: the spec's gain box, or alpha1's cap
    by the loop guards or by a validation back-off."""
    p = gv.p
    if name == "alpha1" and side is Side.UPPER and gv.alpha1_cap is not ConstraintKind.GAIN_BOX:
        alpha = float(p.spec.alpha0 + math.exp(x))
        if gv.alpha1_cap is ConstraintKind.SAMPLING_GUARD:
            label, cap = p.guards.alpha_max_name(), p.guards.alpha_max()
        else:
            cap = p.alpha_cap[0]
            label = f"validation back-off: alpha <= {cap:.4g} ({p.alpha_cap[1]})"
        return ActiveConstraint(label, gv.alpha1_cap, side, lam, alpha, float(cap),
                                meaning="alpha = alpha0 + alpha1")
    if side is Side.LOWER and gv.n <= k < 2 * gv.n and gv.ki_floored[k - gv.n]:
        return ActiveConstraint(f"proof guard: {name} >= {math.exp(lim):.4g} ({p.ki_floor[1]})",
                                ConstraintKind.PROOF_GUARD, side, lam, float(math.exp(x)),
                                float(math.exp(lim)), joint=k - gv.n)
    return ActiveConstraint(f"spec.gains.{name} {side.value} bound", ConstraintKind.GAIN_BOX,
                            side, lam, float(math.exp(x)), float(math.exp(lim)),
                            joint=_joint_of(k, gv.n))


def at_box(gv: GainVariables, res: NlpResult) -> list[str]:
    """Variables on a bound of the spec's box that do *not* bind (the objective hardly depends
    on them there), e.g. ``kp[0] = 200 (upper bound, multiplier 4.6e-05)``."""
    out = []
    for k, name in enumerate(var_names(gv.n)):
        for side, lim in (("upper", res.ubx[k]), ("lower", res.lbx[k])):
            if abs(res.x[k] - lim) <= 1e-6 * max(1.0, abs(lim)) and not binds(res.lam_x[k], 0.0):
                out.append(f"{name} = {math.exp(res.x[k]):.4g} ({side} bound, multiplier "
                           f"{abs(float(res.lam_x[k])):.2g})")
    return out


def _record(row: NamedConstraint, side: Side | None, multiplier: float | None,
            xv: np.ndarray) -> ActiveConstraint:
    rd = row.report(xv) if row.report is not None else None
    return ActiveConstraint(row.name, row.kind, side, multiplier,
                            None if rd is None else rd.value, None if rd is None else rd.limit,
                            None if rd is None else rd.median, "" if rd is None else rd.meaning,
                            row.joint)


def _joint_of(k: int, n: int) -> int | None:
    return k % n if k < 2 * n else None


def var_names(n: int) -> list[str]:
    """Spec names of the variables, in order: kp[i], ki[i], alpha1."""
    return [*(f"kp[{i}]" for i in range(n)), *(f"ki[{i}]" for i in range(n)), "alpha1"]


def start_point(p: DesignProblem) -> list[float]:
    """A start inside the box: moderate K_P, K_I meeting (4.2) and the loop guards."""
    s = p.spec
    kp = float(np.clip(15.0, *s.kp_bounds))
    a1 = float(np.clip(1.0, *s.alpha1_bounds))
    alpha = s.alpha0 + a1
    ki_cap = min(kp * kp / (2 * (2 + s.margin)), float(p.guards.ki_cap(alpha, [kp])[0]) / 2)
    ki = float(np.clip(min(15.0, ki_cap), *s.ki_bounds))
    n = p.n
    return [math.log(kp)] * n + [math.log(ki)] * n + [math.log(a1)]


def raise_if_failed(gv: GainVariables, res: NlpResult, objective: str) -> None:
    """An NLP that ends infeasible names its most violated constraint."""
    if res.success:
        return
    worst, k_worst = 0.0, None
    for k, row in enumerate(gv.g.rows):
        viol = max(row.lb - res.g[k], res.g[k] - row.ub, 0.0)
        if viol > worst:
            worst, k_worst = viol, k
    if k_worst is None or worst <= 1e-6:
        return  # stopped early at a feasible point: usable
    row = gv.g.rows[k_worst]
    rd = row.report(res.x) if row.report is not None else None
    best = rd.value if rd is not None else float(res.g[k_worst])
    limit = rd.limit if rd is not None else (row.ub if math.isfinite(row.ub) else row.lb)
    raise SpecificationInfeasible(row.name, float(best), float(limit),
                                  f"IPOPT ({objective} objective) ended {res.status!r}")


@dataclass(frozen=True, eq=False)
class Solved:
    """A model NLP solved and read: IPOPT's answer, the gains, what binds, what sits on the box."""

    res: NlpResult
    gains: PIDGains
    active: tuple[ActiveConstraint, ...]
    at_box: tuple[str, ...]


def solve_and_read(gv: GainVariables, f: Any, x0: Sequence[float], objective: str) -> Solved:
    """:func:`solve_nlp`, then :func:`raise_if_failed`, :func:`active_set` and :func:`at_box`."""
    res = solve_nlp(gv, f, x0, f"design_{objective}")
    raise_if_failed(gv, res, objective)
    return Solved(res, gv.gains(res.x), tuple(active_set(gv, res)), tuple(at_box(gv, res)))


@dataclass(frozen=True)
class Solution:
    """One objective's result: gains, objective value, solver record, binding constraints.

    ``extra`` holds the objective's own figures (JSON-ready).
    """

    gains: PIDGains
    objective: float
    objective_name: str
    status: str
    success: bool
    iterations: int
    time: float
    active: tuple[ActiveConstraint, ...]
    extra: dict[str, Any] = field(default_factory=dict)
