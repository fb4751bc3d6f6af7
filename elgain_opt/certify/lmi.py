"""The semidefinite programs of the certificates, with cvxpy + Clarabel.

Two problem shapes cover every SDP of :mod:`elgain_opt.certify.certificate` and
:mod:`elgain_opt.certify.peak`:

* :func:`max_margin` -- maximise t subject to A_j - t B_j >= 0 for a list of symmetric blocks.
  With A_j = T_j, B_j = I it is lambda_min(T) (Theorem 2); with the dissipation blocks of (4.24)
  it is the decay rate certified by that inequality; with A_j = P(M_v) it is min_v lambda_min of
  P over the inertia vertices.
* :class:`PeakProblem` -- the invariant-ellipsoid SDPs of the sound ||x||_inf bound (one small
  independent problem per joint and state component, solved together).

Problems are built once per shape with cvxpy ``Parameter`` objects (DPP), so a repeated solve
only refills numbers. Every solver outcome goes through :data:`STATUS_TABLE`; only ``"optimal"``
counts as a certificate, and even then :mod:`elgain_opt.certify.exact` re-checks it.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    import cvxpy as cp

# cvxpy (with scipy.stats, ~0.5 s) is imported where a problem is built or solved, not here:
# SDPResult, the status table and a certificate rebuilt from recorded solver outputs
# (elgain_opt.certify.cache) need none of it.

__all__ = [
    "CLARABEL_TIGHT",
    "STATUS_TABLE",
    "TOLERANCE_TIERS",
    "PeakProblem",
    "SDPResult",
    "map_status",
    "max_margin",
]

#: Clarabel settings: tight tolerances so that an optimal margin agrees with the eigenvalue
#: computation to ~1e-10 (the tests ask 1e-6).
CLARABEL_TIGHT: dict[str, float | int] = {
    "tol_gap_abs": 1e-12,
    "tol_gap_rel": 1e-12,
    "tol_feas": 1e-12,
    "tol_ktratio": 1e-10,
    "max_iter": 200,
}

#: Tolerances tried in turn by :func:`max_margin` until Clarabel reports ``optimal``. Some LMIs
#: (the dissipation one, whose optimum is singular) stall just above 1e-12 and end
#: ``AlmostSolved``; an inaccurate status is never accepted -- the next tier is solved instead,
#: and the accepted value is still re-checked exactly.
TOLERANCE_TIERS: tuple[float, ...] = (1e-12, 1e-11, 1e-10, 1e-9)

#: Looser settings for the peak-bound search: its solutions are only candidates whose validity
#: is proved exactly afterwards, so solver accuracy affects tightness, never soundness.
CLARABEL_SEARCH: dict[str, float | int] = {
    "tol_gap_abs": 1e-8,
    "tol_gap_rel": 1e-8,
    "tol_feas": 1e-8,
    "tol_ktratio": 1e-6,
    "max_iter": 200,
}

#: The one table mapping solver outcomes to (reported status, counts as a certificate).
#: Keys: cvxpy's status strings (``cp.OPTIMAL`` is ``"optimal"``, ...; tests/certify/test_lmi.py
#: checks them against cvxpy's constants).
STATUS_TABLE: dict[str, tuple[str, bool]] = {
    "optimal": ("optimal", True),
    "optimal_inaccurate": ("optimal_inaccurate", False),
    "infeasible": ("infeasible", False),
    "infeasible_inaccurate": ("infeasible_inaccurate", False),
    "unbounded": ("unbounded", False),
    "unbounded_inaccurate": ("unbounded_inaccurate", False),
    "user_limit": ("user_limit", False),
    "solver_error": ("solver_error", False),
}


def map_status(raw: str | None) -> tuple[str, bool]:
    """(status, is_certificate) for a cvxpy status string; unknown outcomes never certify."""
    if raw is None:
        return "solver_error", False
    return STATUS_TABLE.get(raw, (f"unknown:{raw}", False))


def _solve(problem: cp.Problem, settings: dict[str, Any]) -> tuple[str, str | None, float]:
    """Solve with Clarabel; returns (mapped status, raw status, wall time)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # cvxpy warns on inaccurate solutions; the status table reports them instead.
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            # warm_start=False: a fresh Clarabel instance per solve; updating a cached one keeps
            # its old equilibration, which made results depend on what was solved before.
            problem.solve(solver=cp.CLARABEL, warm_start=False, **settings)
        raw = problem.status
    except cp.error.SolverError:
        raw = cp.SOLVER_ERROR
    return map_status(raw)[0], raw, time.perf_counter() - t0


@dataclass(frozen=True)
class SDPResult:
    """Outcome of one SDP.

    Attributes
    ----------
    name : str
        What was solved.
    value : float or None
        Optimal value (None when the solver gave none).
    status : str
        Status after :data:`STATUS_TABLE` (``"optimal"``, ``"optimal_inaccurate"``, ...).
    certificate : bool
        True only for ``"optimal"``; the value is still re-checked exactly before it is trusted.
    primal : dict
        Primal variables at the solution.
    dual : list of numpy.ndarray
        Dual matrices Z_j >= 0 of the constraints A_j - t B_j >= 0, with sum <B_j, Z_j> = 1 and
        sum <A_j, Z_j> = value at optimality (an upper-bound certificate on the margin).
    solve_time : float
        Wall time of ``problem.solve`` in seconds (all tiers).
    tolerance : float
        Clarabel feasibility/gap tolerance of the solve that produced the status.
    """

    name: str
    value: float | None
    status: str
    certificate: bool
    primal: dict[str, Any] = field(default_factory=dict)
    dual: list[np.ndarray] = field(default_factory=list)
    solve_time: float = 0.0
    tolerance: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "status": self.status,
                "certificate": self.certificate, "solve_time": self.solve_time,
                "tolerance": self.tolerance}


# ---- max t s.t. A_j - t B_j >= 0 ------------------------------------------------------------

_MARGIN_CACHE: dict[int, tuple[cp.Problem, cp.Parameter, cp.Parameter, cp.Variable,
                                cp.Constraint]] = {}


def _margin_problem(k: int):
    if k not in _MARGIN_CACHE:
        import cvxpy as cp

        A = cp.Parameter((k, k), symmetric=True)
        B = cp.Parameter((k, k), symmetric=True)
        t = cp.Variable()
        con = A - t * B >> 0
        _MARGIN_CACHE[k] = (cp.Problem(cp.Maximize(t), [con]), A, B, t, con)
    return _MARGIN_CACHE[k]


def _attempts(settings: dict[str, Any] | None, scale: bool) -> list[tuple[dict, bool]]:
    if settings is not None:
        return [(settings, scale)]
    tiers = [{**CLARABEL_TIGHT, "tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol}
             for tol in TOLERANCE_TIERS]
    # Interleaved: each tolerance on the block as given, then scaled. Which variant stalls
    # (AlmostSolved) depends on the data.
    return [(st, sc) for st in tiers for sc in ((True,) if scale else (False, True))]


def _one_margin(a: np.ndarray, b: np.ndarray, attempts: list[tuple[dict, bool]]):
    """max t s.t. a - t b >= 0 for one block; returns (status, ok, t, Z, time, tol, scaled)."""
    problem, pa, pb, t, con = _margin_problem(a.shape[0])
    total = 0.0
    tau = np.ones(a.shape[0])
    for st, scaled in attempts:
        tau = 1.0 / np.sqrt(np.maximum(np.abs(np.diag(a)), 1e-300)) if scaled else \
            np.ones(a.shape[0])
        w = np.outer(tau, tau)
        pa.value = (a + a.T) / 2 * w
        pb.value = (b + b.T) / 2 * w
        status, raw, dt = _solve(problem, st)
        total += dt
        if map_status(raw)[1]:
            break
    ok = map_status(raw)[1] and t.value is not None
    value = None if t.value is None else float(t.value)
    # <tau A tau, Z_s> = <A, tau Z_s tau>: the dual of the unscaled block
    Z = None if con.dual_value is None else np.asarray(con.dual_value) * np.outer(tau, tau)
    return status, ok, value, Z, total, float(st.get("tol_feas", math.nan)), scaled


def max_margin(name: str, A: Sequence[np.ndarray] | np.ndarray,
               B: Sequence[np.ndarray] | np.ndarray | None = None,
               settings: dict[str, Any] | None = None, scale: bool = False) -> SDPResult:
    """Maximise t subject to A_j - t B_j >= 0 for every j (cvxpy + Clarabel).

    The blocks share nothing but t, so the optimum is min_j of the per-block optima; each
    distinct block is solved as its own small SDP. (One SDP over all blocks is the same
    problem, but its inactive blocks make Clarabel stall short of full accuracy -- measured on
    the dissipation LMI -- while the per-block problems solve cleanly.)

    Parameters
    ----------
    name : str
        Label for the result.
    A : sequence of (k, k) symmetric arrays
        The blocks (all of the same size).
    B : sequence of (k, k) symmetric PSD arrays, optional
        Defaults to identities (then t = min_j lambda_min(A_j)).
    settings : dict, optional
        Clarabel settings for a single solve per block. By default :data:`CLARABEL_TIGHT` at
        each tolerance of :data:`TOLERANCE_TIERS` in turn until the status is ``optimal``, each
        on the block as given and then congruence-scaled (see ``scale``).
    scale : bool
        Only solve congruence-scaled blocks: A_j and B_j times diag(A_j)^{-1/2} on both sides.
        Semidefiniteness, and so the optimal t, is unchanged; it can help when entries span
        many decades.

    Returns
    -------
    SDPResult
        ``status`` is ``"optimal"`` only if every block's is (else the first other status);
        ``primal = {"t": value, "per_block": [...]}``; ``dual`` holds Z_j (of the unscaled
        blocks): the minimising block's dual, zero for the others, so that
        sum_j <B_j, Z_j> = 1 and sum_j <A_j, Z_j> = value at optimality.
    """
    A = [np.asarray(a, dtype=float) for a in A]
    k = A[0].shape[0]
    B = [np.eye(k)] * len(A) if B is None else [np.asarray(b, dtype=float) for b in B]
    attempts = _attempts(settings, scale)
    results: list[tuple] = []
    seen: list[tuple[np.ndarray, np.ndarray, tuple]] = []
    for a, b in zip(A, B, strict=True):
        hit = next((r for sa, sb, r in seen if np.array_equal(sa, a) and np.array_equal(sb, b)),
                   None)
        if hit is None:
            hit = _one_margin(a, b, attempts)
            seen.append((a, b, hit))
        results.append(hit)
    total = sum(r[4] for _, _, r in seen)
    bad = next((r for r in results if not r[1]), None)
    values = [r[2] for r in results]
    if bad is not None or any(v is None for v in values):
        status = bad[0] if bad is not None else "solver_error"
        value = min((v for v in values if v is not None), default=None)
        return SDPResult(name, value, status, False, {"t": value, "per_block": values}, [],
                         total, max(r[5] for r in results))
    j = int(np.argmin(values))
    duals = [np.zeros((k, k)) for _ in A]
    if results[j][3] is not None:
        duals[j] = results[j][3]
    return SDPResult(name, values[j], "optimal", True, {"t": values[j], "per_block": values},
                     duals, total, max(r[5] for r in results))


# ---- invariant-ellipsoid peak bounds ---------------------------------------------------------

_E44 = np.zeros((4, 4))
_E44[3, 3] = 1.0  # position of g_b in the Schur block


class PeakProblem:
    """``count`` independent invariant-ellipsoid SDPs solved as one conic program.

    Block b has variables v_b = (p11, p12, p22, s) and g_b and the constraints

        sum_i v_b[i] F_b[i] + F0_b >= 0            (Vdot + beta V <= mu |w|^2, mu fixed to 1)
        sum_i v_b[i] G_b[i] + g_b E_44 + G0_b >= 0 (l^T R^{-1} l <= g_b, in Schur form)

    with 4 x 4 coefficient matrices supplied as parameters (they hold kp, ki, alpha, beta, m_lo,
    m_hi, l); the objective is sum_b weight_b g_b. The blocks share no variable, so the sum is
    minimised by minimising every g_b; weights (about 1/g_b) only balance the solver's scaling.
    The problem is DPP: built once per ``count``, then re-solved with new numbers.
    """

    _cache: ClassVar[dict[int, PeakProblem]] = {}

    def __init__(self, count: int):
        import cvxpy as cp

        self.count = count
        # One plain (non-symmetric) parameter per LMI keeps cvxpy's per-solve work small;
        # the coefficient matrices are symmetric by construction.
        self.F = [cp.Parameter((16, 5)) for _ in range(count)]
        self.G = [cp.Parameter((16, 6)) for _ in range(count)]
        self.weight = cp.Parameter(count, nonneg=True)
        self.v = cp.Variable((count, 4))
        self.g = cp.Variable(count)
        cons = []
        for b in range(count):
            vb = cp.hstack([self.v[b, :], np.ones(1)])
            cons.append(cp.reshape(self.F[b] @ vb, (4, 4), order="C") >> 0)
            vg = cp.hstack([self.v[b, :], self.g[b:b + 1], np.ones(1)])
            cons.append(cp.reshape(self.G[b] @ vg, (4, 4), order="C") >> 0)
        self.problem = cp.Problem(cp.Minimize(self.weight @ self.g), cons)

    @classmethod
    def get(cls, count: int) -> PeakProblem:
        if count not in cls._cache:
            cls._cache[count] = cls(count)
        return cls._cache[count]

    def solve(self, F: np.ndarray, G: np.ndarray, weight: np.ndarray,
              settings: dict[str, Any] | None = None) -> tuple[str, bool, np.ndarray | None,
                                                              np.ndarray | None, float]:
        """Solve with coefficient stacks F, G of shape (count, 5, 4, 4).

        Returns (status, is_certificate, v (count, 4), g (count,), wall time).
        """
        for b in range(self.count):
            self.F[b].value = F[b].reshape(5, 16).T
            gb = np.concatenate([G[b, :4], _E44[None], G[b, 4:]]).reshape(6, 16).T
            self.G[b].value = gb
        self.weight.value = np.asarray(weight, dtype=float)
        status, raw, dt = _solve(self.problem, CLARABEL_SEARCH if settings is None else settings)
        ok = map_status(raw)[1] and self.v.value is not None
        v = None if self.v.value is None else np.array(self.v.value)
        g = None if self.g.value is None else np.array(self.g.value)
        return status, ok, v, g, dt
