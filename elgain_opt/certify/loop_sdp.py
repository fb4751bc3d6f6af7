"""The closed-loop certificate's SDPs: one (lambda, region) solve, minimising the largest
component bound at level 1, posed to Clarabel directly (:func:`_solve_vertex`,
:func:`_solve_decoupled`) or through cvxpy (:func:`_solve_sdp` with ``_VIA_CVXPY``, the
tests' comparison). A solution only proposes multipliers: the exact re-proof
(:mod:`elgain_opt.certify.loop_exact`) decides.

The LMI solved here is argued in :mod:`elgain_opt.certify.closed_loop`: "the module docstring"
below is that module's.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from .loop_lmi import (
    _PI,
    _blocks_of,
    _forms,
    _input_bounds,
    _lk_level,
    _n_v0,
    _pi_matrix,
    _Problem,
    _problem_joint_terms,
    _s_matrix,
    _theta_groups,
    _v0_matrix,
)

#: Relative margin of the SDP's strict inequalities (F <= -margin * scale * I).
_MARGIN = 1e-7
#: Pose the SDPs through cvxpy instead of directly (the tests compare the two).
_VIA_CVXPY = False
_VERBOSE = False


def _svec(G: np.ndarray) -> np.ndarray:
    """Clarabel's PSD-triangle vector: upper triangle by columns, off-diagonals x sqrt 2."""
    iu = np.triu_indices(G.shape[-1])
    order = np.lexsort((iu[0], iu[1]))  # column-major
    r, c = iu[0][order], iu[1][order]
    w = np.where(r == c, 1.0, math.sqrt(2.0))
    return G[..., r, c] * w


def _clarabel_min_t(rows_A: list, rows_b: list, cones: list, nz: int, it: int,
                    **settings: Any) -> np.ndarray | str:
    """Minimise z[it] subject to b - A z in the cones; the solution, or the status string.

    Only ``Solved`` and ``AlmostSolved`` give a solution: either is a candidate that the exact
    re-proof accepts or rejects. ``settings`` are Clarabel's (each form's are argued there).
    """
    import clarabel
    from scipy import sparse

    opts = clarabel.DefaultSettings()
    opts.verbose = _VERBOSE
    for key, value in settings.items():
        setattr(opts, key, value)
    q = np.zeros(nz)
    q[it] = 1.0
    args = (sparse.csc_matrix((nz, nz)), q, sparse.csc_matrix(np.vstack(rows_A)),
            np.concatenate(rows_b), cones)
    try:
        solver = clarabel.DefaultSolver(*args, opts)
    except Exception as exc:  # Clarabel raises a bare Exception for a setting it lacks
        if settings.get("direct_solve_method", "qdldl") == "qdldl" or \
                "direct_solve_method" not in str(exc):
            raise
        # a Clarabel built without the faer feature: its built-in LDL^T, the same problem
        opts.direct_solve_method = "qdldl"
        solver = clarabel.DefaultSolver(*args, opts)
    out = solver.solve()
    status = str(out.status)
    if status not in ("Solved", "AlmostSolved"):
        return status
    return np.array(out.x, dtype=float)


def _solve_vertex(pb: _Problem) -> dict[str, Any]:
    """The vertex-form SDP of one (lambda, region), posed to Clarabel directly.

    The same problem as the cvxpy form of :func:`_solve_sdp` (minimise t, the largest squared
    component bound at c = 1), without cvxpy's compilation, which cost more than the solve.
    Variables z = (theta, t, D); every constraint is G0 + sum_k z_k G_k in a cone.
    """
    import clarabel

    n = len(pb.kp)
    ns = (2 * n) * (2 * n + 1) // 2
    built = list(_blocks_of(pb, exact=False))
    groups0 = built[0][1]
    ntau, nsig = len(groups0["tau"]), len(groups0["sig"])
    nfin = len(groups0.get("fin", []))
    s0 = 6 + ns
    f0 = s0 + nsig + ntau
    n_theta = f0 + nfin
    it = n_theta
    use_d = bool(np.any(pb.phi0 > 0))
    nz = n_theta + 1 + (n if use_d else 0)
    scale = max(1.0, pb.alpha * float(np.max(pb.kp)))
    eps = _MARGIN * scale
    U = [float(u) for u in _input_bounds(pb.co, False)]
    skew = pb.verts.CK is not None
    rows_A, rows_b, cones = [], [], []

    def add(kind: str, G0: np.ndarray, Gk: np.ndarray) -> None:
        """G0 + Gk @ z in the cone (Gk: (..., nz) coefficient array)."""
        if kind == "psd":
            size = G0.shape[0]
            rows_b.append(_svec(G0))
            rows_A.append(-_svec(np.moveaxis(Gk, -1, 0)).T)
            cones.append(clarabel.PSDTriangleConeT(size))
        else:
            rows_b.append(np.atleast_1d(G0))
            rows_A.append(-np.atleast_2d(Gk))
            cones.append(clarabel.ZeroConeT(len(rows_b[-1])) if kind == "zero"
                         else clarabel.NonnegativeConeT(len(rows_b[-1])))

    zero_sig = [k for k, u in enumerate(U) if not u]
    if zero_sig:
        Z = np.zeros((len(zero_sig), nz))
        for r, k in enumerate(zero_sig):
            Z[r, s0 + k] = 1.0
        add("zero", np.zeros(len(zero_sig)), Z)
    # sigma >= 0, tau >= 0, lam - sigma . U^2 (- the Krasovskii R's share) >= 0
    Nn = np.zeros((nsig + ntau + 1, nz))
    Nn[np.arange(nsig + ntau), s0 + np.arange(nsig + ntau)] = 1.0
    Nn[-1, s0: s0 + nsig] = -np.array(U) ** 2
    lk = np.array([float(v) for v in _lk_level(pb.co, [float(k) for k in pb.ki], 0.0)])
    if lk.size:
        Nn[-1, s0 + nsig + ntau - lk.size: s0 + nsig + ntau] = -lk
    g0 = np.zeros(nsig + ntau + 1)
    g0[-1] = float(pb.co.lam)
    add("nonneg", g0, Nn)
    # the linear map theta -> Pi (3 x 3)
    Pi_map = np.zeros((3, 3, nz))
    for k, (a, b) in enumerate(_PI):
        Pi_map[a, b, k] = Pi_map[b, a, k] = 1.0
    if not skew:
        add("psd", -eps * np.eye(3), Pi_map)
    # every vertex block: -F(theta) - eps I >= 0
    for _, groups, N in built:
        mats = np.array(_theta_groups(groups), dtype=float)  # (n_theta, N, N)
        Fk = np.zeros((N, N, nz))
        Fk[:, :, :n_theta] = -np.moveaxis((mats + np.swapaxes(mats, 1, 2)) / 2, 0, -1)
        add("psd", -eps * np.eye(N), Fk)
    # the constant part of V: S (+) 0 + V0, and P(M_v) = that + Pi (x) M_v
    Sx = np.zeros((3 * n, 3 * n, nz))
    basis = np.eye(ns)
    for k in range(ns):
        Sk = np.array(_s_matrix(basis[k], 2 * n), float)
        Sx[:2 * n, :2 * n, 6 + k] = Sk
    if nfin:
        bv = np.eye(_n_v0(n))
        for k in range(_n_v0(n)):
            Sx[:, :, f0 + k] += np.array(_v0_matrix(bv[k], n), float)
    if use_d:  # V(0) <= 1/2 phi0^T diag(D) phi0 <= 1
        for m_ in (pb.co.m_hi, pb.co.m_lo):
            G = np.zeros((n, n, nz))
            G[np.arange(n), np.arange(n), n_theta + 1 + np.arange(n)] = 1.0
            G -= Sx[:n, :n] + float(m_) * Pi_map[0, 0][None, None, :] * np.eye(n)[:, :, None]
            add("psd", np.zeros((n, n)), G)
        row = np.zeros((n + 1, nz))
        row[np.arange(n), n_theta + 1 + np.arange(n)] = 1.0
        row[-1, n_theta + 1:] = -pb.phi0 ** 2
        add("nonneg", np.r_[np.zeros(n), 2.0], row)
    size = 3 * n
    for Mv in _forms(pb):
        P = Sx + np.einsum("abz,ij->aibjz", Pi_map, Mv).reshape(size, size, nz)
        for k in range(size):
            G = np.zeros((size + 1, size + 1, nz))
            G[:size, :size] = P
            G[size, size, it] = 0.5
            G0 = np.zeros((size + 1, size + 1))
            G0[k, size] = G0[size, k] = 1.0
            add("psd", G0, G)
    # measured on the paper's arm: without the chordal decomposition of the small Schur
    # cones each solve is about 30 % faster; the KKT matrix holds a dense block per vertex
    # cone (210 x 210 at 32 vertices), which faer's supernodal LDL^T factors 2.5x faster
    # than QDLDL (1.8 s against 4.5 s a solve, 35 iterations), on one thread (2.8 s on two:
    # the blocks are too small to share); the solution only proposes multipliers (the
    # exact re-proof decides), and t is a bound wanted to a few digits: the default 1e-8 gap
    # costs about a third more iterations, and iterative refinement of each KKT solve about
    # a quarter of the solve's time
    z = _clarabel_min_t(rows_A, rows_b, cones, nz, it, chordal_decomposition_enable=False,
                        direct_solve_method="faer", max_threads=1, tol_gap_abs=1e-7,
                        tol_gap_rel=1e-4, tol_feas=1e-7, iterative_refinement_enable=False)
    if isinstance(z, str):
        return {"failed": z}
    th = z[:n_theta].copy()
    th[s0: f0] = np.maximum(th[s0: f0], 0.0)
    Pi_v = np.array(_pi_matrix(th[:6]), dtype=float)
    S_v = np.array(_s_matrix(th[6: 6 + ns], 2 * n), dtype=float)
    S_full = np.pad(S_v, (0, n))
    if nfin:
        S_full = S_full + np.array(_v0_matrix(th[f0: f0 + _n_v0(n)], n), float)
    return {"theta": th, "Pi": Pi_v, "S": [S_full], "sig": th[s0: s0 + nsig],
            "tau": th[s0 + nsig: f0], "t": float(z[it]), "ns": ns, "nsig": nsig,
            "ntau": ntau, "nfin": nfin, "nblocks": 1}


def _solve_decoupled(pb: _Problem) -> dict[str, Any]:
    """The decoupled-form SDP of one (lambda, region), posed to Clarabel directly.

    The same problem as the cvxpy form of :func:`_solve_sdp` (minimise t, the largest squared
    component bound at c = 1, over every joint's block with the shared Pi, sigma, tau), laid
    out like :func:`_solve_vertex`: variables z = (theta, t, D), every constraint G0 +
    sum_k z_k G_k in a cone. At n = 7 cvxpy's compilation of the 7 blocks, 21 Schur cones and
    the V(0) rows cost about 5 times Clarabel's own solve.

    Parameters
    ----------
    pb : _Problem
        A decoupled problem (``pb.decoupled``); ``pb.joint`` selects the per-joint terms.

    Returns
    -------
    dict
        ``{"failed": status}``, or the candidate multipliers in the layout of
        :func:`_solve_sdp`'s (theta, Pi, one 2 x 2 S per joint, sigma, tau, t, sizes); only a
        candidate: :func:`.loop_exact._exact_proof` decides.
    """
    import clarabel

    n = len(pb.kp)
    ns = 3  # S of one joint: 2 x 2 over (eps~, e)
    built = list(_blocks_of(pb, exact=False))
    groups0 = built[0][1]
    ntau, nsig = len(groups0["tau"]), len(groups0["sig"])
    s0 = 6 + ns * n
    n_theta = s0 + nsig + ntau
    it = n_theta
    use_d = bool(np.any(pb.phi0 > 0))
    nz = n_theta + 1 + (n if use_d else 0)
    d0 = n_theta + 1
    eps = _MARGIN * max(1.0, pb.alpha * float(np.max(pb.kp)))
    U = np.array([float(u) for u in _input_bounds(pb.co, True)])
    jts = None if pb.joint is None else _problem_joint_terms(pb, False)
    rows_A: list[np.ndarray] = []
    rows_b: list[np.ndarray] = []
    cones: list[Any] = []

    def psd(G0: np.ndarray, Gk: np.ndarray) -> None:
        """G0 + Gk @ z >= 0 (Gk: (N, N, nz)); Clarabel's s = b - A z in the cone."""
        rows_b.append(_svec(G0))
        rows_A.append(-_svec(np.moveaxis(Gk, -1, 0)).T)
        cones.append(clarabel.PSDTriangleConeT(G0.shape[0]))

    # sigma >= 0, tau >= 0, lam - sigma . U^2 >= 0 (a zero-bound input keeps a free
    # multiplier here: its block rows stay, as in the cvxpy form)
    nn = nsig + ntau
    Nn = np.zeros((nn + 1 + (n + 1 + n if use_d else 0), nz))
    g0 = np.zeros(len(Nn))
    Nn[np.arange(nn), s0 + np.arange(nn)] = 1.0
    Nn[nn, s0: s0 + nsig] = -U ** 2
    g0[nn] = float(pb.co.lam)
    if use_d:  # D >= 0, D_j >= S_j,00 + mu_up,j Pi_00 (V(0) per joint), phi0^T D phi0 <= 2
        ups = [pb.co.m_hi] * n if jts is None else [t["mu_up"] for t in jts]
        r = nn + 1
        Nn[r + np.arange(n), d0 + np.arange(n)] = 1.0
        r += n
        for j in range(n):
            Nn[r + j, d0 + j] = 1.0
            Nn[r + j, 6 + ns * j] = -1.0
            Nn[r + j, 0] = -float(ups[j])
        r += n
        Nn[r, d0:] = -pb.phi0 ** 2
        g0[r] = 2.0
    rows_b.append(g0)
    rows_A.append(-Nn)
    cones.append(clarabel.NonnegativeConeT(len(g0)))
    # Pi >= eps I: the Mdot bound kappa Pi (x) I and P_lo need it
    Pi_map = np.zeros((3, 3, nz))
    for k, (a, b) in enumerate(_PI):
        Pi_map[a, b, k] = Pi_map[b, a, k] = 1.0
    psd(-eps * np.eye(3), Pi_map)
    S_map = np.zeros((2, 2, ns))
    for k, (a, b) in enumerate(((0, 0), (0, 1), (1, 1))):  # the order of _s_matrix
        S_map[a, b, k] = S_map[b, a, k] = 1.0
    shared = np.arange(s0, n_theta)
    for blk, groups, N in built:
        # -F(theta) - eps I >= 0, F's columns: Pi, the joint's own S, sigma, tau
        cols = np.r_[np.arange(6), 6 + ns * blk + np.arange(ns), shared]
        mats = np.array(_theta_groups(groups), dtype=float)
        Fk = np.zeros((N, N, nz))
        Fk[:, :, cols] = -np.moveaxis((mats + np.swapaxes(mats, 1, 2)) / 2, 0, -1)
        psd(-eps * np.eye(N), Fk)
        # P_lo,j = S_j (+) 0 + floor_j Pi: [[P_lo, e_k], [e_k^T, t / 2]] >= 0 per component
        floor = pb.co.m_lo if jts is None else jts[blk]["floor"]
        G = np.zeros((4, 4, nz))
        G[:3, :3] = float(floor) * Pi_map
        G[:2, :2, 6 + ns * blk: 6 + ns * (blk + 1)] += S_map
        G[3, 3, it] = 0.5
        for k in range(3):
            G0 = np.zeros((4, 4))
            G0[k, 3] = G0[3, k] = 1.0
            psd(G0, G)
    # Clarabel's defaults otherwise (cvxpy's): the tolerances of the vertex form cost 30-50 %
    # of the bound here, no iterative refinement 5-10 %. Without the Ruiz equilibration the
    # optimum is reached more closely (the multipliers span 1e-1 .. 1e4 and the equilibrated
    # iterates stall about 1 % above it): on the 7-joint chain of test_closed_loop_chain
    # every solve's t is at or below cvxpy's, and each solve is 10-20 % faster
    z = _clarabel_min_t(rows_A, rows_b, cones, nz, it, equilibrate_enable=False)
    if isinstance(z, str):
        return {"failed": z}
    th = z[:n_theta].copy()
    th[s0:] = np.maximum(th[s0:], 0.0)
    return {"theta": th, "Pi": np.array(_pi_matrix(th[:6]), dtype=float),
            "S": [np.array(_s_matrix(th[6 + ns * j: 6 + ns * (j + 1)], 2), dtype=float)
                  for j in range(n)],
            "sig": th[s0: s0 + nsig], "tau": th[s0 + nsig:], "t": float(z[it]), "ns": ns,
            "nsig": nsig, "ntau": ntau, "nfin": 0, "nblocks": n}


def _solve_sdp(pb: _Problem) -> dict[str, Any] | None:
    """The SDP of one (lambda, region): minimise the largest component bound (c = 1)."""
    if not _VIA_CVXPY:
        return _solve_decoupled(pb) if pb.decoupled else _solve_vertex(pb)
    import cvxpy as cp  # only here: importing it costs about 1.3 s of a first certificate

    n = len(pb.kp)
    nb = 1 if pb.decoupled else n
    nblocks = n if pb.decoupled else 1
    ns = (2 * nb) * (2 * nb + 1) // 2
    built = list(_blocks_of(pb, exact=False))
    ntau = len(built[0][1]["tau"])
    nsig = len(built[0][1]["sig"])
    nfin = len(built[0][1].get("fin", []))
    # theta = [Pi (6), S (ns per block), sigma (nsig), tau (ntau), W, Y, L (nfin)]
    s0 = 6 + ns * nblocks
    n_theta = s0 + nsig + ntau + nfin
    theta = cp.Variable(n_theta)
    t = cp.Variable()
    sig = theta[s0: s0 + nsig]
    tau = theta[s0 + nsig: s0 + nsig + ntau]
    scale = max(1.0, pb.alpha * float(np.max(pb.kp)))
    eps = _MARGIN * scale
    U = _input_bounds(pb.co, pb.decoupled)
    lk = [float(v) for v in _lk_level(pb.co, [float(k) for k in pb.ki], 0.0)]
    budget = sig @ np.array([float(u) ** 2 for u in U])
    if lk:  # the Krasovskii R's share of the level
        budget = budget + tau[ntau - len(lk):] @ np.array(lk)
    cons = [sig >= 0, tau >= 0, budget <= pb.co.lam]
    if not pb.decoupled:  # a vanished input (dropped from the vertex blocks, see _block)
        cons += [sig[k] == 0 for k, u in enumerate(U) if not u]
    Pi = cp.bmat(_pi_matrix([theta[k] for k in range(6)]))
    skew = not pb.decoupled and pb.verts.CK is not None
    if not skew:  # the Mdot bound kappa Pi (x) I needs Pi >= 0; the skew form uses (iv)
        cons.append(Pi >> eps * np.eye(3))
    for blk, groups, N in built:
        mats = _theta_groups(groups)
        # columns of the block's matrix in theta: Pi, its own S, sigma, tau
        cols = [*range(6), *range(6 + ns * blk, 6 + ns * (blk + 1)), *range(s0, n_theta)]
        A = np.zeros((N * N, n_theta))
        for c, B in zip(cols, mats, strict=True):
            A[:, c] = np.asarray(B, float).ravel()
        F = cp.reshape(A @ theta, (N, N), order="C")
        cons.append((F + F.T) / 2 << -eps * np.eye(N))
    S_blocks = [cp.bmat(_s_matrix([theta[6 + ns * b + k] for k in range(ns)], 2 * nb))
                for b in range(nblocks)]
    if np.any(pb.phi0 > 0):
        D = cp.Variable(n, nonneg=True)
        if pb.decoupled:
            ups = [pb.co.m_hi] * n if pb.joint is None else \
                [t["mu_up"] for t in _problem_joint_terms(pb, False)]
            for j in range(n):
                cons.append(S_blocks[j][0, 0] + ups[j] * Pi[0, 0] <= D[j])
        else:
            for m_ in (pb.co.m_hi, pb.co.m_lo):  # V(0) <= 1/2 phi0^T D phi0 whatever Pi_00's sign
                cons.append(cp.diag(D) - S_blocks[0][:n, :n] - m_ * Pi[0, 0] * np.eye(n) >> 0)
        cons.append(D @ (pb.phi0 ** 2) <= 2)
    Z1 = np.zeros((2 * nb, nb))
    floors = [pb.co.m_lo] * nblocks if not (pb.decoupled and pb.joint is not None) else \
        [t["floor"] for t in _problem_joint_terms(pb, False)]
    forms = _forms(pb)
    f0 = s0 + nsig + ntau
    for blk in range(nblocks):
        Sx = cp.bmat([[S_blocks[blk], Z1], [Z1.T, np.zeros((nb, nb))]])
        if nfin:
            basis = np.eye(_n_v0(nb))
            Sx = Sx + sum(theta[f0 + k] * np.array(_v0_matrix(basis[k], nb), float)
                          for k in range(_n_v0(nb)))
        Ps = [Sx + cp.kron(Pi, Mv) for Mv in forms] if forms else \
            [Sx + cp.kron(Pi, floors[blk] * np.eye(nb))]
        size = 3 * nb
        for P in Ps:
            for k in range(size):
                ell = np.zeros((size, 1))
                ell[k] = 1.0
                cons.append(cp.bmat([[P, ell], [ell.T, cp.reshape(t / 2, (1, 1), order="C")]])
                            >> 0)
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver=cp.CLARABEL, warm_start=False)
    except cp.error.SolverError:
        return {"failed": "solver_error"}
    # an inaccurate solution is only a candidate, like every other: the exact re-proof decides
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or theta.value is None:
        return {"failed": str(prob.status)}
    th = np.array(theta.value, dtype=float)
    th[s0: s0 + nsig + ntau] = np.maximum(th[s0: s0 + nsig + ntau], 0.0)
    Pi_v = np.array(_pi_matrix(th[:6]), dtype=float)
    S_v = [np.array(_s_matrix(th[6 + ns * b: 6 + ns * (b + 1)], 2 * nb), dtype=float)
           for b in range(nblocks)]
    if nfin:  # S_v then carries the whole constant part of V: S (+) 0 + V0
        S_v = [np.array(_v0_matrix(th[f0: f0 + _n_v0(nb)], nb), float) + np.pad(S_v[0],
                                                                                   (0, nb))]
    return {"theta": th, "Pi": Pi_v, "S": S_v, "sig": th[s0: s0 + nsig],
            "tau": th[s0 + nsig: s0 + nsig + ntau], "t": float(t.value), "ns": ns,
            "nsig": nsig, "ntau": ntau, "nfin": nfin, "nblocks": nblocks}
