"""Properties (ii)-(iv) of Section 3 estimated at sampled states, through CasADi.

For models whose SymPy terms are too large to build (many-joint chains); the model stage's
:func:`elgain_opt.model.properties.check` reaches it through the numeric backend.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..model.euler_lagrange import EulerLagrangeModel
from ..model.properties import (
    PropertyReport,
    _numeric_coriolis_bound,
    _numeric_inertia_bounds,
    gravity_bound,
)
from .recursions import ChainDynamics

__all__ = ["sampled_properties"]


def sampled_properties(model: EulerLagrangeModel, *, samples: int = 2000, seed: int = 0,
                       skew_states: int = 200, directions: int = 64) -> PropertyReport:
    """Properties (ii)-(iv) checked numerically, through CasADi, at sampled states.

    * symmetry of M and m_*, m^* (3.3): M at ``samples`` random joint positions in the ranges
      plus the range corners (n <= 10), one batched call;
    * Mdot = C + C^T (iv): at ``skew_states`` random (q, qd), with Mdot = sum_k dM/dq_k qd_k by
      automatic differentiation of M (independent of how the model computes C); it holds when
      the residual is below 1e-10 relative to |Mdot| + |C|;
    * c^* (3.4): ||C(q, x)||_2 for unit x, using C(q, x) = sum_k x_k C(q, e_k), over a fifth
      of the positions and ``directions`` random directions plus the unit vectors;
    * g^* (3.5): |g(q)| at the same positions as M.

    Every bound is an estimate (``certified=False``): sampling gives no guarantee between the
    samples. Uses the chain's recursions (``model.chain``) or the model's SymPy terms.
    """
    n = model.n
    nm = model.numeric()
    lo, hi, Ms = _numeric_inertia_bounds(model, samples, seed)
    scale = float(np.abs(Ms).max())
    asym = float(np.abs(Ms - Ms.transpose(0, 2, 1)).max())
    symmetric = asym <= 1e-12 * scale

    rng = np.random.default_rng(seed)
    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    if model.chain is not None:
        M, C, _ = ChainDynamics(model.chain)(q, qd)
    else:
        M, C = nm.fn.M(q), nm.fn.C(q, qd)
    Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, qd), n, n)
    resid = ca.Function("skew", [q, qd], [ca.mmax(ca.fabs(Mdot - C - C.T)),
                                          ca.mmax(ca.fabs(Mdot)) + ca.mmax(ca.fabs(C))])
    qs = model.sample_states(skew_states, seed=seed + 1)
    vs = rng.standard_normal((skew_states, n))
    r, s = (np.asarray(v).ravel() for v in resid.map(skew_states)(qs.T, vs.T))
    worst = int(np.argmax(r / np.maximum(s, 1e-300)))
    rel = float(r[worst] / max(s[worst], 1e-300))
    skew = rel <= 1e-10
    method = (f"numerically verified at {skew_states} random states (Mdot by automatic "
              f"differentiation of M), largest relative residual {rel:.2g}; not proved")

    coriolis = _numeric_coriolis_bound(model, max(1, samples // 5), seed, directions)
    gravity = gravity_bound(model, samples=samples, seed=seed)
    npts = len(Ms)
    return PropertyReport(
        name=model.name, n=n, symmetric=symmetric, skew_symmetric=skew, skew_method=method,
        christoffel_C=None, inertia_lower=lo, inertia_upper=hi, coriolis=coriolis,
        gravity=gravity, lyapunov=None, numeric=True,
        symmetric_method=f"numerically, at {npts} states: max |M - M^T| = {asym:.2g}",
    )
