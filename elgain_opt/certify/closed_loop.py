"""A sufficient, exactly re-proved certificate of the nonlinear closed loop (3.1) + (4.1)-(4.2).

Theorems 1 and 2 treat w of (4.3) as an external input, but w contains the error itself, so
they say nothing about whether the loop stays bounded. This module proves it does -- or says
which inequality failed -- and gives *a priori* bounds on ||eps||, ||e||, ||edot||, ||tau||
that hold for every run of the given reference class and disturbance class.

Error dynamics, shifted integrator
----------------------------------
With e = q_d - q, (3.1) and tau = alpha h + nu (nu: what sampling and noise add to the ideal law)
give M(q) eddot = rho - alpha h - nu, rho = M(q) qdd_d + C(q, qd) qd + g(q) - d. Let
ID(t) = M(q_d) qdd_d + C(q_d, qd_d) qd_d + g(q_d) be the inverse dynamics along the reference
and shift the integrator by phi = (alpha K_I)^{-1} ID(t): eps~ = eps - phi. Then

    eps~' = e - p + delta,                    p = phi' (bounded: needs qddd_d),
    M(q) eddot = -alpha h~ + Drho - d - nu,   h~ = K_I eps~ + K_P e + edot,
    Drho = [M(q) - M(q_d)] qdd_d + C(q, qd) qd - C(q_d, qd_d) qd_d + g(q) - g(q_d)
         = D1 - Gbar e - Kc(q, qd_d) edot + C(q, edot) edot,

with |D1| <= (L_M |qdd_d| + L_C |qd_d|^2) |e| (for a chain also, and used where smaller, an
entrywise bound over each slice of the reference's time: :meth:`.loop_model._LoopModel.
d1_gain`; likewise |Kc| by :meth:`.loop_model._LoopModel.kc_gain`), Gbar the mean of G =
dg/dq on the segment
[q_d, q], Kc(q, v) the Jacobian of C(q, v) v in v (|Kc| <= 2 c^* |qd_d|) and
|C(q, edot) edot| <= c^* |edot|^2. The big exogenous term (gravity) has left the loop: what
remains exogenous is p, d and nu; eps = eps~ + phi, and |phi_i| <= sup|ID_i| / (alpha K_I,i).

Lyapunov function and the LMI
-----------------------------
V = 1/2 xi^T S xi + 1/2 zeta^T (Pi (x) M(q)) zeta [+ V0],  xi = (eps~, e), zeta = (eps~, e, edot),
Pi (3 x 3, shared by the joints), S symmetric. The M-weighted part generalises (4.10)
(Pi = l l^T with l = (K_I, K_P, 1)). M multiplies only derivatives that do not contain
eddot, so Vdot + lambda V is affine in the model's matrices. The condition

    Vdot + lambda V - sum_k sigma_k |u_k|^2 + (S-procedure terms of the sectors) <= 0

for all states and inputs (u = p, d, nu, delta; and p_i per joint, |p_i| <= sup|ID_i'| /
(alpha K_I,i), a box inside p's ball) is an LMI in the multipliers for fixed lambda. Inputs
whose bound is 0 (d when D = 0, nu and delta for the continuous noise-free law) vanish: the
form is only required negative on the subspace where they are zero. It is checked

* ``vertex``: at every vertex of the polytope of the model's matrices over the region's tube,
  when they are affine in a few monomials of trigonometric atoms and velocities
  (:func:`elgain_opt.model.bounds.affine_vertices`) -- exact for affine dependence, since the
  matrices at each instant lie in the vertices' convex hull (the LMI is affine in each family
  separately, so it holds on the product of the hulls when it holds at the products of
  vertices). Two forms:

  - *skew form* (property (iv), Mdot = C + C^T, proved symbolically for the model's C, as in
    (4.15)-(4.16)): 1/2 zeta^T (Pi (x) Mdot) zeta = zeta^T (Pi (x) C(q, qd)) zeta, so the
    M-weighted part of Vdot is sum_ab Pi_ab zeta_a^T (M zeta_b' + C(q, qd) zeta_b). For
    b = edot, with qd = qd_d - edot and C linear in its velocity argument,

        M eddot + C(q, qd) edot = -alpha h~ + D1 - Gbar e - K2(q, qd_d) edot - d - nu,

    K2(q, v) w := C(q, w) v: the quadratic C(q, edot) edot of the Mdot form is gone, and so is
    any bound of Mdot. For b = eps~, e: C(q, qd) zeta_b = C(q, qd_d) zeta_b - u_b with
    u_b = C(q, edot) zeta_b, |u_b| <= c^* E_v |zeta_b| ((3.4)), a sector with its own
    multiplier. The vertices are those of (M, Gbar, [C | K2](q, qd_d)); Pi need not be >= 0.
  - *Mdot form* (for a C that breaks (iv), or too many vertices): 1/2 zeta^T (Pi (x) Mdot)
    zeta <= L_M |qd| / 2 zeta^T (Pi (x) I) zeta with Pi >= 0 (|qd| <= Q1 + E_v), and Drho
    = D1 - Gbar e - Kc(q, qd_d) edot + C(q, edot) edot with |C(q, edot) edot| <= c^* E_v
    |edot| as a sector; vertices of (M, Gbar, Kc).

  In both, V0 = xi^T W edot + 1/2 edot^T Y edot (W, Y constant) adds the freedom of a
  general constant P in the edot rows that the M-weighted part lacks (its edot block is
  Pi_22 M). V0' contains eddot, which is not affine in M; a = eddot enters as a free variable
  bound to the dynamics by Finsler's lemma: with any constant L, the slack
  2 (L w)^T (M a - R) vanishes on every trajectory (w: all the LMI's variables, R the right
  side above), so Vdot + ... <= 0 is implied by the LMI with the slack added -- affine in M,
  hence checked at the vertices. On the paper's arm (alpha1 = 16, frozen-M linear part) this
  alone moves the edot bound from 1.32 to 0.82.
* ``decoupled``: otherwise, with M = m_c I + Delta, ||Delta|| <= (m^* - m_*) / 2 as two
  norm-bounded inputs, gravity as the sector [-L_g, L_g] and Kc as a sector; every term then
  is a sum over joints, so the LMI splits into one small block per joint with shared
  multipliers (cheap at n = 7 or 30).

The tube (vertex form): the vertices' monomial ranges are taken over {(q_d(t) - e, qd_d(t)):
t, |e_j| <= E_e} by interval arithmetic on the reference's exact pieces (intersected with
the box's ranges), not over the box of q_d +- E_e: the box forgets that the joints do not peak
together, and its far corner's gravity stiffness (paper arm, E_e = 0.3: G_22 = 11.77
cos(q1 + q2) = -3.7 at the box's corner, >= -1.3 along the tube) is what the LMI would
otherwise have to stand. Gbar, the
mean of G on the segment [q_d, q], lies in the tube's hull, and closer: each of its monomials
is within the reference's own range (E_e = 0) widened by 1/2 sum_j sup_tube |d mu / d q_j| E_e
(mean value theorem under the integral, :meth:`.loop_model._Tube.mean_widening`), half of
what the tube adds. On the paper's arm at alpha1 = 16 that halving is what lets the fixed
point close: with G over the full tube the region's e bound runs from 0.29 to 0.65 in one step.

Peak-to-peak (invariant ellipsoid, Boyd et al. 1994, sec. 6.2.2): the LMI gives
Vdot <= -lambda V + sum sigma_k U_k^2 while the sectors hold, so V(t) <= max(V(0),
sum sigma_k U_k^2 / lambda) =: c. V = 1/2 x^T P(M(q)) x with P(M) = S (+) 0 + V0 +
Pi (x) M affine in M, so sup |l^T x| over {V <= c} is sqrt(2 c l^T P(M)^{-1} l), a convex
function of P, hence at most its largest value at the inertia vertices (``decoupled``: with
P_lo = S (+) 0 + Pi (x) m_* I <= the form of V, M >= m_* I, Pi >= 0).

Region and first exit (proof sketch)
------------------------------------
The sectors' gains and nu's bound depend on the state: |edot| <= E_v, |e| <= E_e,
|h~| <= H and q in the box B = q_d's box +- E_e. Choose (E_v, E_e, H); solve; if the ellipsoid
{V <= c} has sup |edot| < E_v, sup |e| < E_e, sup |h~| < H (strictly), then the state never
leaves it: let t1 be the first time any of the region's inequalities fails; on [0, t1] they
hold, so V <= c there, so at t1 all hold strictly, and by continuity of the state they hold on
[t1, t1 + h) -- contradicting the choice of t1. (E_v, E_e, H) are found by a fixed-point
iteration; B must lie within the joint ranges unless a joint is revolute with a full-turn
range and the model is 2 pi-periodic in it (an explicit checked inequality).

Sampling and noise
------------------
The controller applies tau = alpha h_meas(t_k) over [t_k, t_k + dt) and integrates
eps^c_{k+1} = eps^c_k + dt e_meas(t_k). With eps^c(t) the linear interpolation between samples
(the state certified here; it differs from the true integral of e by a rounding that grows
like t dt^2 sup|eddot| / 12), eps^c' = e + delta with |delta| <= dt E_v + sqrt(n) N_q, and
nu = alpha (h_meas(t_k) - h(t)) = nu_s + nu_n: the hold's error nu_s = alpha (h(t_k) - h(t))
and the noise's nu_n, |nu_n| <= alpha sqrt(n) (max K_P N_q + N_v). N_q, N_v bound the
position and velocity noise per joint and sample (:func:`gaussian_noise_bound`: a Gaussian
quantile with a union bound over the samples of a horizon; the result then holds with the
stated probability).

* ``vertex`` form: nu_s is a variable of the LMI, tied to the state by a Krasovskii term
  (the input-delay approach to sampled-data control, Fridman 2010; tau(t) = alpha
  h(t - eta(t)), 0 <= eta < dt). With R >= 0 diagonal,

      W(t) = int_{t-dt}^t (s - t + dt) e^{-lambda (t - s)} hdot(s)^T R hdot(s) ds >= 0,
      W' + lambda W = dt hdot^T R hdot - int_{t-dt}^t e^{-lambda (t-s)} hdot^T R hdot ds
                    <= dt hdot^T R hdot - (1 - lambda dt) / (dt alpha^2) nu_s^T R nu_s,

  since the integral covers [t_k, t], e^{-x} >= 1 - x, and by Jensen's inequality
  |int_{t_k}^t R^{1/2} hdot|^2 <= (t - t_k) int_{t_k}^t |R^{1/2} hdot|^2 with
  int_{t_k}^t hdot = -nu_s / alpha. hdot = K_I (e + delta) + K_P edot + eddot is linear in
  the LMI's variables (eddot = a, Finsler's) up to K_I delta, which Young's inequality sends
  to the level (:func:`.loop_lmi._lk_level`). The LMI then bounds d/dt (V + W) + lambda (V + W), and
  V <= V + W <= c as before: W(0) = 0 (hdot := 0 before t = 0 in W's definition), W >= 0.
  No alpha dt < m_* condition, and no sup |eddot| (which costs 1 / m_*).
* ``decoupled`` form (no eddot variable): nu_s as a bounded input, |nu_s| <= alpha dt
  sup|hdot| with |hdot| <= max K_I (E_e + sqrt(n) N_q) + max K_P E_v + (alpha H + |Drho| +
  D + |nu|) / m_* inside the region; solving for sup |nu| needs alpha dt < m_* (checked).

On the paper's arm with the README's disturbance and 1 ms, alpha1 = 32's bound is 0.2454
this way, 0.2658 with nu_s as a bounded input and 0.2379 for the continuous law; alpha1 =
16 (no disturbance) is proved at 1 ms (2.45), which the bounded input could not do.

Exact re-proof
--------------
The SDP (Clarabel, posed directly; through cvxpy only in the tests' comparison) only
proposes multipliers: a solution reported solved or almost solved is a candidate, and
everything is rebuilt in rational arithmetic (:mod:`elgain_opt.certify.exact`): the
multipliers (Pi, S, W, Y, the Finsler slack L, sigma, tau) taken exactly, every LMI block at
every exact vertex, Pi >= 0 (Mdot form only), P(M_v) > 0 at the exact inertia vertices
(P_lo > 0, decoupled), the level c, the region's strict inequalities (as Schur complements,
at every inertia vertex), m_* I <= M_v <= m^* I at the exact vertices, and the bounds (square
roots rounded up, the largest over the vertices). The exact check is the proof;
``exact_verified`` says it passed.

Solve count and size
--------------------
One certificate: a line search on lambda at region 0 (three rates of the grid, then one
refined rate, :func:`_refined_rate`), then one solve per fixed-point iteration at the rate
found, the region grown by 10 % over what it achieved, then one exact re-proof. An interior point's
cost grows with the square of each PSD cone's svec length, so the vertex blocks are kept
small: inputs with bound 0 are dropped, and p - delta and d + nu enter as one input each
(they enter the dynamics in the same direction, so one multiplier for the sum, bounded by the
sum of the bounds, is as good as two).

Where the parts are
-------------------
This module holds the entry point, :func:`closed_loop_certificate`, and the fixed point on the
region. The result types are in :mod:`.loop_result`; the model's data (loop constants, the
vertices along the tube, inertia bounds) in :mod:`.loop_model`; the LMI's quadratic forms in
:mod:`.loop_lmi`; the region and the LMI's coefficients in :mod:`.loop_region`; the SDPs in
:mod:`.loop_sdp`; the exact re-proof in :mod:`.loop_exact`. Each imports only those before it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..gains import PIDGains, as_gains
from ..model.euler_lagrange import EulerLagrangeModel
from ..model.properties import LoopConstants
from .exact import fraction
from .loop_exact import _exact_proof, _prove_inertia
from .loop_lmi import _per_joint_tighter, _Problem
from .loop_model import _LoopModel, _Tube
from .loop_region import _coeffs, _forms_positive, _Region, _region_float
from .loop_result import ClosedLoopBounds, ClosedLoopResult, Status
from .loop_sdp import _MARGIN, _solve_sdp
from .reference import NoiseBound, ReferenceBounds, gaussian_noise_bound, reference_bounds
from .regulation import RegulationTest, regulation_test

# isort: split
# not used here, re-exported: the tests and benchmarks/diag_arm7_closed_loop.py reach the
# certificate's internals through this module (``import elgain_opt.certify.closed_loop as cl``)
from .loop_lmi import _blocks_of as _blocks_of
from .loop_lmi import _joint_terms as _joint_terms
from .loop_lmi import _p_lo as _p_lo
from .loop_lmi import _theta_groups as _theta_groups
from .loop_sdp import _solve_decoupled as _solve_decoupled
from .loop_sdp import _solve_vertex as _solve_vertex

__all__ = [
    "ClosedLoopBounds",
    "ClosedLoopResult",
    "NoiseBound",
    "ReferenceBounds",
    "Status",
    "closed_loop_certificate",
    "gaussian_noise_bound",
    "reference_bounds",
]

#: Growth of the region's guesses between fixed-point iterations (decoupled form).
_GROW = 0.03
#: The same in the vertex form: its sectors grow slowly with the region (paper arm,
#: alpha1 = 32: E_v 0.2097 at region 0, 0.2174 at 1.03 x that), so a 10 % margin closes the
#: fixed point one iteration earlier at a cost below 0.1 % of the bound.
_GROW_VERTEX = 0.10
_ITERATIONS = 25
#: The vertex form covers the controller's hold by a Krasovskii term (module docstring,
#: "Sampling and noise"); False: by the bounded input nu (the decoupled form's way).
_KRASOVSKII = True


# ---- the certificate ----------------------------------------------------------------------------

#: A chain's constants and its D1 and Kc sectors are bounded slice by slice when either scalar
#: gain (L_M Q2 + L_C Q1^2, 2 c^* Q1) is above this share of the gravity sector L_g (the fixed
#: point's loop).
_SLICE_SHARE = 0.25


def _loop_model(model: EulerLagrangeModel) -> _LoopModel:
    from ..numeric.cache import memoized

    return memoized(("closed_loop_model", model.fingerprint), lambda: _LoopModel(model))


def _ref_bounds(model: EulerLagrangeModel, reference: Any, lm: _LoopModel,
                horizon: float | None) -> ReferenceBounds:
    from ..numeric.cache import memoized

    if reference is None or isinstance(reference, (str, ReferenceBounds)):
        return reference_bounds(model, reference, constants=lm.constants(lm.ranges))

    def build() -> ReferenceBounds:
        rb = reference_bounds(model, reference, horizon=horizon,
                              constants=lm.constants(lm.ranges))
        if lm.symbolic:
            return rb
        # chains: the inverse dynamics along q_d need the constants only on q_d's box (those
        # of a box containing it, shared with the region's first iterations)
        box = np.clip(np.array(rb.box, dtype=float), lm.ranges[:, :1], lm.ranges[:, 1:])
        return reference_bounds(model, reference, horizon=horizon,
                                constants=lm.constants(box))

    return memoized(("closed_loop_reference", model.fingerprint, reference, horizon), build)


def _box_check(box: np.ndarray, lm: _LoopModel) -> tuple[bool, float, str]:
    """The region's box lies in the ranges (or wraps a full-turn periodic joint)."""
    worst, where = math.inf, ""
    for i, ((lo, hi), (rlo, rhi)) in enumerate(zip(box, lm.ranges, strict=True)):
        if lm.periodic[i] and rhi - rlo >= 2 * math.pi - 1e-9:
            continue
        slack = min(lo - rlo, rhi - hi)
        if slack < worst:
            worst, where = slack, f"joint {i + 1}"
    return worst >= 0, worst, where


def _not_proved(what: str, by: float | None, method: str, reg: RegulationTest | None,
                assumptions: dict, timings: dict, margins: dict | None = None
                ) -> ClosedLoopResult:
    return ClosedLoopResult(Status.NOT_PROVED, method, None, None, margins or {}, False,
                            failed=what, failed_by=by, regulation=reg, assumptions=assumptions,
                            timings=timings)


def _attempt(template: _Problem, lams: Sequence[float], best: Any) -> Any:
    """Solve the SDP at each decay rate; keep the smallest bound (problem, solution, lambda)."""
    for lam in lams:
        cand = replace(template, co=replace(template.co, lam=lam))
        found = _checked(cand)
        if "failed" in found and template.decoupled:  # a nearby rate once (as before)
            cand = replace(template, co=replace(template.co, lam=lam * 0.93))
            found = _checked(cand)
        if "failed" not in found and (best is None or found["t"] < best[1]["t"]):
            best = (cand, found, lam)
    return best


def _checked(pb: _Problem) -> dict[str, Any]:
    """The SDP's solution, or a failure when its lower forms are not positive definite."""
    found = _solve_sdp(pb)
    if "failed" not in found and not _forms_positive(pb, found):
        return {"failed": "the solution's lower forms of V are not positive definite"}
    return found


def _lambda_grid(lam_max: float) -> list[float]:
    return [float(v) for v in lam_max * np.array([0.15, 0.4, 0.7])]


def _refined_rate(grid: Sequence[float], ts: Sequence[float], lam_max: float) -> float:
    """One more decay rate after the grid: the minimum of the parabola through (lambda,
    log t) at the grid where the best is interior and the three are convex, else the midpoint
    towards the better side (each SDP solve costs seconds, so one point, not two)."""
    k = int(np.argmin(ts))
    lo = grid[k - 1] if k > 0 else grid[k] / 2
    hi = grid[k + 1] if k + 1 < len(grid) else (grid[k] + lam_max) / 2
    if 0 < k < len(grid) - 1 and all(math.isfinite(t) for t in ts):
        x, y = np.asarray(grid, float), np.log(np.asarray(ts, float))
        c2, c1, _ = np.polyfit(x, y, 2)
        if c2 > 0:
            return float(np.clip(-c1 / (2 * c2), (lo + grid[k]) / 2, (grid[k] + hi) / 2))
    left = ts[k - 1] if k > 0 else math.inf
    right = ts[k + 1] if k + 1 < len(ts) else math.inf
    return (lo + grid[k]) / 2 if left < right else (grid[k] + hi) / 2


def closed_loop_certificate(gains: Any, model: EulerLagrangeModel, *, reference: Any = None,
                            disturbance_bound: float = 0.0, dt: float | None = None,
                            noise: NoiseBound | None = None, decoupled: bool | None = None,
                            horizon: float | None = None,
                            reference_bounds: ReferenceBounds | None = None
                            ) -> ClosedLoopResult:
    """Certify the nonlinear closed loop of ``model`` under the PID law (4.1)-(4.2).

    Parameters
    ----------
    gains : PIDGains or mapping
    model : EulerLagrangeModel
    reference : None, "regulation", ReferenceBounds or a reference with ``sympy_pieces()``
        The reference class (:func:`reference_bounds`); default regulation anywhere in the
        joint ranges.
    disturbance_bound : float
        D with |d(t)|_2 <= D for all t (any such d).
    dt : float, optional
        Controller period (zero-order hold, forward-Euler integrator); None: the continuous law.
    noise : NoiseBound, optional
        Per-joint, per-sample noise bounds (:func:`gaussian_noise_bound`).
    decoupled : bool, optional
        Force the per-joint form of the LMI (default: the vertex form where it applies).
    horizon : float, optional
        For references that are not periodic (expressions): the bounds of q_d are taken on
        [0, horizon], and the certificate covers runs of that length.
    reference_bounds : ReferenceBounds, optional
        The bounds of ``reference`` computed beforehand (e.g. from a disk cache); the exact
        pieces of ``reference`` are still used for the tube's vertices.

    Returns
    -------
    ClosedLoopResult
        ``disproved`` with a witness when regulation at some q* of the reference's box is
        unstable (:func:`elgain_opt.certify.regulation.regulation_test`); ``proved`` with a
        priori bounds when the LMI, the region's fixed point and every exact re-check hold;
        ``not_proved`` naming what failed otherwise.
    """
    g = as_gains(gains)
    if not isinstance(model, EulerLagrangeModel):
        raise ValidationError("model", "an EulerLagrangeModel", type(model).__name__)
    if model.n != g.n:
        raise ValidationError("model", f"a model with {g.n} joints like the gains",
                              f"{model.name} with n = {model.n}")
    try:
        D = float(disturbance_bound)
    except (TypeError, ValueError):
        raise ValidationError("disturbance_bound", "a number >= 0", disturbance_bound) from None
    if not (math.isfinite(D) and D >= 0):
        raise ValidationError("disturbance_bound", "a finite number >= 0", disturbance_bound)
    if dt is not None and not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValidationError("dt", "a positive controller period [s] or None", dt)
    noise = noise or NoiseBound()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    lm = _loop_model(model)
    if reference_bounds is not None and not isinstance(reference_bounds, ReferenceBounds):
        raise ValidationError("reference_bounds", "a ReferenceBounds or None",
                              type(reference_bounds).__name__)
    rb = reference_bounds if reference_bounds is not None else \
        _ref_bounds(model, reference, lm, horizon)
    regulation = rb.method.startswith("regulation")
    tube = _Tube(model, reference, horizon, lm._v) \
        if lm.symbolic and hasattr(reference, "sympy_pieces") else None
    timings["model_and_reference"] = time.perf_counter() - t0
    n = model.n
    kp, ki, alpha = np.asarray(g.kp, float), np.asarray(g.ki, float), float(g.alpha)
    assumptions: dict[str, Any] = {
        "reference": rb.to_dict(), "disturbance_bound": D, "dt": dt, "noise": noise.to_dict(),
        "class": ("every run with q(0) = q_d(0), qd(0) = qd_d(0), eps(0) = 0 of a reference "
                  "within these bounds and any disturbance with |d(t)|_2 <= D"
                  + ("" if noise.probability == 1 else
                     f"; with probability >= {noise.probability} over the noise")),
    }
    # ---- 1. the necessary test ----------------------------------------------------------
    t0 = time.perf_counter()
    ref_box = np.clip(np.array(rb.box, dtype=float), lm.ranges[:, :1], lm.ranges[:, 1:])
    reg = regulation_test(g, model, ref_box)
    timings["regulation"] = time.perf_counter() - t0
    if reg.disproved:
        return ClosedLoopResult(Status.DISPROVED, "regulation", None, None,
                                {"max_real_part": reg.max_real}, reg.witness.exact,
                                failed="regulation at q* is unstable", witness=reg.witness,
                                regulation=reg, assumptions=assumptions, timings=timings)
    if reg.max_real >= 0:
        return _not_proved("regulation at some q* is not exponentially stable (largest real "
                           "part >= 0, not confirmed exactly)", reg.max_real, "regulation", reg,
                           assumptions, timings)
    lam_max = 2 * reg.decay_rate
    # ---- 2. fixed point on the region ----------------------------------------------------
    t0 = time.perf_counter()
    region = _Region(0.0, 0.0, 0.0)
    lam = None
    sol = pb = None
    method = "decoupled" if decoupled else "vertex"
    last_fail = ("no iteration ran", None)
    for it in range(_ITERATIONS):
        if regulation:
            box = _regulation_box(lm, region.Ee)
            if box is None:
                return _not_proved("the region's e bound leaves no room for q* inside the "
                                   "joint ranges", region.Ee, method, reg, assumptions, timings)
            rb_it = replace(rb, box=tuple(map(tuple, box)))
        else:
            rb_it = rb
        qbox = np.array(rb_it.box, dtype=float) + np.array([-1.0, 1.0]) * region.Ee
        inside, slack, where = _box_check(qbox, lm)
        if not inside:
            return _not_proved(f"the region leaves the joint ranges at {where} (q_d +- e bound "
                               "must stay where the model bounds are certified)", -slack,
                               method, reg, assumptions, timings)
        lc = lm.constants(qbox)
        # a chain's constants and its D1 and Kc sectors slice by slice of the reference (about
        # 0.1 s of constants a slice and region): only where the sectors the reference's motion
        # drives are a sizeable share of gravity's (on the proved 7-joint chain of
        # bench_certify they are 2e-3 and 3e-3 of L_g, and the slices left its bound as it was
        # for 0.55 s); every bound is sound, the tighter is used
        sliced = not regulation and max(lc.L_M * rb_it.Q2 + lc.L_C * rb_it.Q1 ** 2,
                                        2 * lc.c_star * rb_it.Q1) > _SLICE_SHARE * lc.L_g
        if sliced:
            lc = lm.along_slices(lc, rb_it.slices, region.Ee)
        verts = None if decoupled else lm.vertices(qbox, rb_it.qd_joint, tube, region.Ee)
        dec = verts is None
        method = "decoupled" if dec else "vertex"
        m_lo, m_hi, m_how = lm.inertia(verts)
        if verts is None and not (lm.m_global[0].certified and lm.m_global[1].certified):
            return _not_proved("m_* and m^* are only estimated (sampled), not proved: give "
                               "rotor inertias/armature", None, method, reg, assumptions,
                               timings)
        if m_lo <= 0:
            return _not_proved("m_* could not be proved positive over the region's box: give "
                               "rotor inertias/armature or narrower ranges", m_lo, method, reg,
                               assumptions, timings)
        inputs = dict(lam=1.0, lc=lc, rb=rb_it, reg=region, kp=kp, ki=ki, alpha=alpha, D=D,
                      dt=0.0 if dt is None else dt, noise=noise, m_lo=m_lo, m_hi=m_hi,
                      k_vertex=bool(verts is not None and (verts.K is not None
                                                            or verts.CK is not None)), n=n,
                      krasovskii=bool(_KRASOVSKII and verts is not None and dt is not None))
        if sliced:
            inputs["a_e_cap"] = lm.d1_gain(rb_it.slices, region.Ee)
            inputs["kc_cap"] = lm.kc_gain(rb_it.slices, region.Ee)
        co, room = _coeffs(float, **inputs)
        if room <= 0:
            return _not_proved("sampling: alpha dt < m_* fails", -room, method, reg,
                               assumptions, timings)
        phi0 = np.array(rb_it.ID0) / (alpha * ki)
        template = _Problem(kp, ki, alpha, dec, verts, co, phi0,
                            lc if dec and _per_joint_tighter(lc, co) else None)
        best = None
        if lam is not None and sol is not None:
            best = _attempt(template, [lam], None)
        if best is None:  # a line search on the decay rate: grid, then one refined rate
            grid = _lambda_grid(lam_max)
            tried = [_attempt(template, [v], None) for v in grid]
            found = [b for b in tried if b is not None]
            if found:
                best = min(found, key=lambda b: b[1]["t"])
                ts = [math.inf if b is None else b[1]["t"] for b in tried]
                best = _attempt(template, [_refined_rate(grid, ts, lam_max)], best)
        if best is None:
            last_fail = (f"the LMI is infeasible for every decay rate tried (region E_v = "
                         f"{region.Ev:.4g}, E_e = {region.Ee:.4g}, H = {region.H:.4g})", None)
            break
        pb, sol, lam = best
        achieved, _ = _region_float(pb, sol)
        if region.Ev > 0 and achieved.below(region):
            inputs["lam"] = lam
            ok, why, margins, ex = _exact_proof(pb, sol, region, inputs)
            if verts is not None and ok:
                ok, why = _prove_inertia(verts, m_lo, m_hi)
            timings["fixed_point"] = time.perf_counter() - t0
            if not ok:
                return _not_proved(f"exact re-check: {why}", None, method, reg, assumptions,
                                   timings, margins)
            return _proved(g, pb, ex, rb_it, region, achieved, qbox, lam, it + 1, method,
                           m_how, lc, margins, reg, assumptions, timings, slack)
        if achieved.Ee >= math.pi:
            # every joint that passed the box check turns fully: an error bound of half a turn
            # says nothing, and the sectors only grow from here (on the paper's arm at alpha1
            # = 8 the next solve is infeasible after a minute of tube vertices at E_e = 160)
            last_fail = (f"the region's e bound reached half a turn (E_e = {achieved.Ee:.4g} "
                         f">= pi): no useful bound", achieved.Ee - math.pi)
            break
        region = region.grown(achieved, _GROW if dec else _GROW_VERTEX)
        last_fail = (f"the region's fixed point did not close in {_ITERATIONS} iterations "
                     f"(E_v = {region.Ev:.4g})", None)
    timings["fixed_point"] = time.perf_counter() - t0
    return _not_proved(last_fail[0], last_fail[1], method, reg, assumptions, timings)


def _regulation_box(lm: _LoopModel, Ee: float) -> np.ndarray | None:
    box = lm.ranges.copy()
    for i in range(len(box)):
        if lm.periodic[i] and box[i, 1] - box[i, 0] >= 2 * math.pi - 1e-9:
            continue
        box[i] = [box[i, 0] + Ee * (1 + 1e-9), box[i, 1] - Ee * (1 + 1e-9)]
        if box[i, 0] >= box[i, 1]:
            return None
    return box


def _proved(g: PIDGains, pb: _Problem, ex: dict, rb: ReferenceBounds, region: _Region,
            achieved: _Region, qbox: np.ndarray, lam: float, iterations: int, method: str,
            m_how: str, lc: LoopConstants, margins: dict, reg: RegulationTest,
            assumptions: dict, timings: dict, box_slack: float) -> ClosedLoopResult:
    from .exact import float_up

    n = g.n
    comps, hv, co = ex["comps"], ex["h"], ex["co"]
    alpha = fraction(g.alpha)
    eps_b, e_b, ed_b, tau_b = [], [], [], []
    for i in range(n):
        phi = fraction(rb.ID_joint[i]) / (alpha * fraction(g.ki[i]))
        eps_b.append(float_up(fraction(comps[0][i]) + phi))
        e_b.append(comps[1][i])
        ed_b.append(comps[2][i])
        tau_b.append(float_up(alpha * fraction(hv[i]) + fraction(rb.ID_joint[i]) + co.U[2]))
    margins = dict(margins)
    margins.update({
        "region_edot": (region.Ev - achieved.Ev) / region.Ev,
        "region_e": (region.Ee - achieved.Ee) / region.Ee,
        "region_h": (region.H - achieved.H) / region.H,
        "box_in_ranges": box_slack,
        "lmi_relative_margin": _MARGIN,
    })
    regdict = {"level_c": float(ex["c"]), "lambda": lam, "E_v": region.Ev, "E_e": region.Ee,
               "H": region.H, "box": qbox.tolist(), "iterations": iterations,
               "m_lo": float(co.m_lo), "m_hi": float(co.m_hi), "inertia": m_how,
               "constants": lc.to_dict(),
               "inputs": {"p": float(co.U[0]), "d": float(co.U[1]), "nu": float(co.U[2]),
                          "delta": float(co.U[3])},
               "sectors": {"a_e": float(co.a_e), "b": float(co.b), "kappa": float(co.kappa),
                           "L_g": float(co.L_g)},
               "sampling": ("Krasovskii term (input delay < dt); nu bounds the noise's part"
                            if co.dt_lk else "nu bounds the hold's error and the noise"
                            if assumptions.get("dt") else "continuous law")}
    return ClosedLoopResult(Status.PROVED, method,
                            ClosedLoopBounds(tuple(eps_b), tuple(e_b), tuple(ed_b),
                                             tuple(tau_b)),
                            regdict, margins, True, regulation=reg, assumptions=assumptions,
                            timings=timings)
