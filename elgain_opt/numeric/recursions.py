"""CasADi SX recursions of a serial chain's dynamics (any number of joints).

The composite-rigid-body algorithm for M, the recursive Newton-Euler algorithm for the bias
C(q, qd) qd + g(q) (and inverse dynamics), the Christoffel C by automatic differentiation of M
(C = (Mdot + J - J^T) / 2 with J = d(M qd)/dq, the first-kind Christoffel form, so that
Mdot = C + C^T, property (iv)), and g by automatic differentiation of V. The numeric stage uses
them for models that carry a :class:`~elgain_opt.model.chain.SerialChain` instead of
translating (large) SymPy terms.
"""

from __future__ import annotations

import casadi as ca

from ..model.chain import SerialChain
from ..model.vec3 import Mat, Vec, add, cross, dot, mm, mtv, mv, rotation, scale

__all__ = ["ChainDynamics"]


class ChainDynamics:
    """CasADi SX builders of a chain's dynamics (for models with ``model.chain``).

    Calling it, ``dyn(q, qd) -> (M, C, g)``, gives SX expressions (q, qd SX column vectors).
    The numeric layer also uses :meth:`bias` (C qd + g by Newton-Euler) for forward and
    inverse dynamics, which is cheaper than forming C; code generation verifies against the
    independent :func:`elgain_opt.model.chain.reference_terms`.

    Parameters
    ----------
    chain : SerialChain
    data : list of dict, optional
        The chain's numbers in the form of :meth:`SerialChain._numbers` with any entries
        replaced, e.g. by SX symbols (masses, centres of mass, inertias, joint offsets,
        armature as parameters of a Monte Carlo plant); default the chain's own floats.
    """

    def __init__(self, chain: SerialChain, data: list[dict] | None = None):
        self.chain = chain
        self.n = chain.n
        self._data = chain._numbers(float) if data is None else data
        self._g0 = float(chain.gravity)

    # ---- joint transforms ----------------------------------------------------------------
    def _relative(self, q: ca.SX) -> list[tuple[Mat, Vec]]:
        """(R_i, p_i): joint i's frame in body i-1's frame at q."""
        out = []
        for i, d in enumerate(self._data):
            if d["revolute"]:
                c, s = ca.cos(q[i]), ca.sin(q[i])
                R = mm(d["rot"], rotation(d["axis"], c, s))
                p = list(d["trans"])
            else:
                R = d["rot"]
                p = add(d["trans"], scale(q[i], mv(d["rot"], d["axis"])))
            out.append((R, p))
        return out

    # ---- M by the composite-rigid-body algorithm -----------------------------------------
    def mass_matrix(self, q: ca.SX) -> ca.SX:
        """M(q) by the composite-rigid-body algorithm (Featherstone 2008, ch. 6).

        Composite inertias are kept as (mass, first moment h = m c, inertia about the frame
        origin) in body coordinates; moving one into its parent's frame by (R, p) gives
        (m, R h + m p, R I R^T + m(|p|^2 E - p p^T) + 2(p . Rh) E - p Rh^T - Rh p^T).
        """
        n, data = self.n, self._data
        rel = self._relative(q)
        comp = []
        for d in data:
            m, c, Ic = d["mass"], d["com"], d["inertia"]
            cc = dot(c, c)
            IO = [[Ic[r][k] + m * ((cc if r == k else 0.0) - c[r] * c[k]) for k in range(3)]
                  for r in range(3)]
            comp.append([m, scale(m, c), IO])
        for i in range(n - 1, 0, -1):
            m, h, IO = comp[i]
            R, p = rel[i]
            Rh = mv(R, h)
            RI = mm(R, IO)
            RIRt = [[dot(RI[r], R[k]) for k in range(3)] for r in range(3)]
            pp, pRh = dot(p, p), dot(p, Rh)
            pm, ph, pI = comp[i - 1]
            comp[i - 1] = [
                pm + m,
                add(ph, add(Rh, scale(m, p))),
                [[pI[r][k] + RIRt[r][k] + m * ((pp if r == k else 0.0) - p[r] * p[k])
                  + ((2 * pRh) if r == k else 0.0) - p[r] * Rh[k] - Rh[r] * p[k]
                  for k in range(3)] for r in range(3)],
            ]
        Mrows = [[None] * n for _ in range(n)]
        for i in range(n):
            m, h, IO = comp[i]
            a = data[i]["axis"]
            if data[i]["revolute"]:
                nf, ff = mv(IO, a), cross(a, h)
            else:
                nf, ff = cross(h, a), scale(m, a)
            Mrows[i][i] = (dot(a, nf) if data[i]["revolute"] else dot(a, ff)) + data[i][
                "armature"]
            for j in range(i - 1, -1, -1):
                R, p = rel[j + 1]
                ff = mv(R, ff)
                nf = add(mv(R, nf), cross(p, ff))
                aj = data[j]["axis"]
                Mrows[i][j] = Mrows[j][i] = dot(aj, nf) if data[j]["revolute"] else dot(aj, ff)
        return ca.blockcat([[ca.SX(e) for e in row] for row in Mrows])

    # ---- Newton-Euler ---------------------------------------------------------------------
    def inverse_dynamics(self, q: ca.SX, qd: ca.SX, qdd: ca.SX | None) -> ca.SX:
        """tau = M qdd + C qd + g by the recursive Newton-Euler algorithm (qdd None: zero).

        Gravity enters as an upward acceleration g0 e_z of the base (Luh, Walker and Paul 1980).
        """
        n, data = self.n, self._data
        rel = self._relative(q)
        w, wd, a = [0.0] * 3, [0.0] * 3, [0.0, 0.0, self._g0]
        forces = []
        for i, d in enumerate(data):
            R, p = rel[i]
            ax = d["axis"]
            w_in, wd_in = mtv(R, w), mtv(R, wd)
            a_in = mtv(R, add(a, add(cross(wd, p), cross(w, cross(w, p)))))
            qdd_i = 0.0 if qdd is None else qdd[i]
            if d["revolute"]:
                w = add(w_in, scale(qd[i], ax))
                wd = add(wd_in, add(scale(qdd_i, ax), cross(w_in, scale(qd[i], ax))))
                a = a_in
            else:
                w, wd = w_in, wd_in
                a = add(a_in, add(scale(2.0, cross(w_in, scale(qd[i], ax))),
                                    scale(qdd_i, ax)))
            c, m, Ic = d["com"], d["mass"], d["inertia"]
            ac = add(a, add(cross(wd, c), cross(w, cross(w, c))))
            F = scale(m, ac)
            N = add(mv(Ic, wd), cross(w, mv(Ic, w)))
            forces.append((F, N))
        tau = [None] * n
        f, nm = [0.0] * 3, [0.0] * 3
        for i in range(n - 1, -1, -1):
            F, N = forces[i]
            if i + 1 < n:
                R, p = rel[i + 1]
                Rf = mv(R, f)
                nm = add(mv(R, nm), cross(p, Rf))
                f = Rf
            c = data[i]["com"]
            nm = add(nm, add(N, cross(c, F)))
            f = add(f, F)
            tau[i] = dot(data[i]["axis"], nm if data[i]["revolute"] else f)
            if qdd is not None:
                tau[i] = tau[i] + data[i]["armature"] * qdd[i]
        return ca.vertcat(*[ca.SX(t) for t in tau])

    def bias(self, q: ca.SX, qd: ca.SX) -> ca.SX:
        """C(q, qd) qd + g(q) by Newton-Euler with qdd = 0 (numeric layer hook)."""
        return self.inverse_dynamics(q, qd, None)

    # ---- potential, g, C ---------------------------------------------------------------
    def potential(self, q: ca.SX) -> ca.SX:
        """V(q) = g0 sum_i m_i z_ci (world-frame heights of the centres of mass)."""
        R = [[float(r == c) for c in range(3)] for r in range(3)]
        p = [0.0] * 3
        V = 0.0
        for (Ri, pi), d in zip(self._relative(q), self._data, strict=True):
            p = add(p, mv(R, pi))
            R = mm(R, Ri)
            V = V + self._g0 * d["mass"] * (p[2] + dot(R[2], d["com"]))
        return ca.SX(V)

    def gravity(self, q: ca.SX) -> ca.SX:
        """g(q) = dV/dq by automatic differentiation."""
        return ca.gradient(self.potential(q), q)

    def coriolis(self, q: ca.SX, qd: ca.SX, M: ca.SX | None = None) -> ca.SX:
        """The Christoffel C(q, qd) from dM/dq by automatic differentiation.

        C_kj = 1/2 sum_i (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i, i.e.
        C = (Mdot + J - J^T) / 2 with Mdot = sum_i dM/dq_i qd_i and J = d(M qd)/dq (M symmetric),
        so that Mdot = C + C^T (property (iv)).
        """
        M = self.mass_matrix(q) if M is None else M
        n = self.n
        Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, qd), n, n)
        J = ca.jacobian(M @ qd, q)
        return 0.5 * (Mdot + J - J.T)

    def __call__(self, q: ca.SX, qd: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        M = self.mass_matrix(q)
        return M, self.coriolis(q, qd, M), self.gravity(q)
