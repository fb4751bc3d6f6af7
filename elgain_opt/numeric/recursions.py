"""CasADi SX recursions of a serial chain's dynamics (any number of joints).

The composite-rigid-body algorithm for M, the recursive Newton-Euler algorithm for the bias
C(q, qd) qd + g(q) and inverse dynamics, the Christoffel C by automatic differentiation of the
Newton-Euler velocity terms (C = 1/2 d(C(q, qd) qd)/dqd, see :meth:`ChainDynamics.coriolis`),
and g by automatic differentiation of V. The numeric stage uses them for models that carry a
:class:`~elgain_opt.model.chain.SerialChain` instead of translating (large) SymPy terms.

Each algorithm is written once, joint by joint, in the functions ``joint_transform``,
``composite_to_parent``, ``column_start``, ``column_step``, ``newton_euler_out`` and
``newton_euler_in``: functions of one joint's data (a dict of numbers, or of SX symbols) and of
the state passed from joint to joint. :class:`ChainDynamics` runs them over the chain with the
numbers in place (one unrolled SX graph, constants folded);
:mod:`elgain_opt.numeric.chain_loops` makes each an SX Function of symbolic joint data and
calls it once per joint from an MX graph (generated C that is a sequence of calls, for long
chains).
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from ..model.chain import SerialChain
from ..model.vec3 import Mat, Vec, add, cross, dot, mm, mtv, mv, rotation, scale

__all__ = [
    "ChainDynamics",
    "aba_acc",
    "aba_in",
    "aba_out",
    "column_start",
    "column_step",
    "composite",
    "composite_to_parent",
    "joint_transform",
    "newton_euler_in",
    "newton_euler_out",
    "rotation_terms",
    "world_inertia",
    "world_joint",
]

Joint = dict  # one joint's data: see SerialChain._numbers (numbers or SX symbols)


# ---- one joint at a time ---------------------------------------------------------------------
def joint_transform(d: Joint, q: Any) -> tuple[Mat, Vec]:
    """(R, p): joint i's frame in body i-1's frame at q_i."""
    if d["revolute"]:
        R = mm(d["rot"], rotation(d["axis"], ca.cos(q), ca.sin(q)))
        return R, list(d["trans"])
    return d["rot"], add(d["trans"], scale(q, mv(d["rot"], d["axis"])))


def composite(d: Joint) -> list:
    """A body's own (mass, first moment h = m c, inertia about the frame origin)."""
    m, c, Ic = d["mass"], d["com"], d["inertia"]
    cc = dot(c, c)
    IO = [[Ic[r][k] + m * ((cc if r == k else 0.0) - c[r] * c[k]) for k in range(3)]
          for r in range(3)]
    return [m, scale(m, c), IO]


def composite_to_parent(parent: list, child: list, R: Mat, p: Vec) -> list:
    """The parent's composite plus the child's, moved into the parent's frame by (R, p).

    (m, h, I) moves to (m, R h + m p, R I R^T + m(|p|^2 E - p p^T) + 2(p . Rh) E - p Rh^T -
    Rh p^T).
    """
    m, h, IO = child
    Rh = mv(R, h)
    RI = mm(R, IO)
    RIRt = [[dot(RI[r], R[k]) for k in range(3)] for r in range(3)]
    pp, pRh = dot(p, p), dot(p, Rh)
    pm, ph, pI = parent
    return [
        pm + m,
        add(ph, add(Rh, scale(m, p))),
        [[pI[r][k] + RIRt[r][k] + m * ((pp if r == k else 0.0) - p[r] * p[k])
          + ((2 * pRh) if r == k else 0.0) - p[r] * Rh[k] - Rh[r] * p[k]
          for k in range(3)] for r in range(3)],
    ]


def column_start(d: Joint, comp: list) -> tuple[Vec, Vec, Any]:
    """The force (moment nf, force ff) that unit motion of joint i needs from its composite
    body, in body i's frame, and M_ii."""
    m, h, IO = comp
    a = d["axis"]
    if d["revolute"]:
        nf, ff = mv(IO, a), cross(a, h)
        return nf, ff, dot(a, nf) + d["armature"]
    nf, ff = cross(h, a), scale(m, a)
    return nf, ff, dot(a, ff) + d["armature"]


def column_step(d: Joint, nf: Vec, ff: Vec, R: Mat, p: Vec) -> tuple[Vec, Vec, Any]:
    """That force moved into body j's frame across joint j + 1 (R, p), and M_ij."""
    ff = mv(R, ff)
    nf = add(mv(R, nf), cross(p, ff))
    return nf, ff, dot(d["axis"], nf) if d["revolute"] else dot(d["axis"], ff)


def newton_euler_out(d: Joint, R: Mat, p: Vec, w: Vec, wd: Vec, a: Vec, qd: Any, qdd: Any
                     ) -> tuple[Vec, Vec, Vec, Vec, Vec]:
    """Outward pass of Newton-Euler: body i's angular velocity and acceleration and the
    acceleration of its frame origin from body i-1's, and the force (F) and moment (N) body i
    needs (qdd None: zero)."""
    ax = d["axis"]
    w_in, wd_in = mtv(R, w), mtv(R, wd)
    a_in = mtv(R, add(a, add(cross(wd, p), cross(w, cross(w, p)))))
    qdd_i = 0.0 if qdd is None else qdd
    if d["revolute"]:
        w = add(w_in, scale(qd, ax))
        wd = add(wd_in, add(scale(qdd_i, ax), cross(w_in, scale(qd, ax))))
        a = a_in
    else:
        w, wd = w_in, wd_in
        a = add(a_in, add(scale(2.0, cross(w_in, scale(qd, ax))), scale(qdd_i, ax)))
    c, m, Ic = d["com"], d["mass"], d["inertia"]
    ac = add(a, add(cross(wd, c), cross(w, cross(w, c))))
    F = scale(m, ac)
    N = add(mv(Ic, wd), cross(w, mv(Ic, w)))
    return w, wd, a, F, N


def newton_euler_in(d: Joint, f: Vec, nm: Vec, F: Vec, N: Vec, child: tuple[Mat, Vec] | None,
                    qdd: Any) -> tuple[Vec, Vec, Any]:
    """Inward pass of Newton-Euler: the force and moment joint i transmits, from the child's
    (f, nm) across joint i + 1 (``child`` = its (R, p); None for the last body), and tau_i."""
    if child is not None:
        R, p = child
        Rf = mv(R, f)
        nm = add(mv(R, nm), cross(p, Rf))
        f = Rf
    nm = add(nm, add(N, cross(d["com"], F)))
    f = add(f, F)
    tau = dot(d["axis"], nm if d["revolute"] else f)
    if qdd is not None:
        tau = tau + d["armature"] * qdd
    return f, nm, tau


# ---- the articulated-body algorithm (forward dynamics in O(n)) --------------------------------
# Featherstone 2008, ch. 7, with body i's quantities in world-aligned axes about its own origin
# o_i: moving between bodies is a pure translation by r_i = o_i - o_{i-1} (no rotation of the
# inertias, which is most of the work in body coordinates), and every inertia is taken about a
# point on its body (about the world origin, the |c|^2 terms of long chains cost digits).
# Spatial vectors are (angular, linear) pairs of 3-vectors; a spatial inertia is (A, B, Cm)
# with symmetric A and Cm: the momentum of motion (w, v) is (A w + B v, B^T w + Cm v).
def _sym(f: Any) -> Mat:
    """The symmetric 3x3 matrix with entries f(i, k), i <= k, each computed once."""
    e = {(i, k): f(i, k) for i in range(3) for k in range(i, 3)}
    return [[e[min(i, k), max(i, k)] for k in range(3)] for i in range(3)]


def rotation_terms(d: Joint) -> Joint:
    """``d`` with the constant parts of joint i's rotation at q: rot Rot(a, c, s) =
    P + c Q + s W with P = rot a a^T, Q = rot (E - a a^T), W = rot [a]x; and ra = rot a."""
    rot, a = d["rot"], d["axis"]
    aa = [[a[i] * a[k] for k in range(3)] for i in range(3)]
    E_aa = [[(1.0 if i == k else 0.0) - aa[i][k] for k in range(3)] for i in range(3)]
    K = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
    return {**d, "P": mm(rot, aa), "Q": mm(rot, E_aa), "W": mm(rot, K), "ra": mv(rot, a)}


def world_joint(d: Joint, R: Mat, o: Vec, q: Any) -> tuple[Mat, Vec, Vec]:
    """Body i's world rotation and origin, and joint i's world axis, from body i-1's (R, o)
    (``d`` with :func:`rotation_terms`)."""
    z = mv(R, d["ra"])
    o = add(o, mv(R, d["trans"]))
    if d["revolute"]:
        c, s = ca.cos(q), ca.sin(q)
        local = [[d["P"][i][k] + c * d["Q"][i][k] + s * d["W"][i][k] for k in range(3)]
                 for i in range(3)]
        return mm(R, local), o, z
    return mm(R, d["rot"]), add(o, scale(q, z)), z


def world_inertia(d: Joint, R: Mat) -> tuple[Mat, Mat, Mat]:
    """A body's spatial inertia in world axes about its frame origin: A = R Ic R^T +
    m (|r|^2 E - r r^T), B = m [r]x, Cm = m E, with r = R c its centre of mass."""
    m = d["mass"]
    r = mv(R, d["com"])
    RI = mm(R, d["inertia"])
    rr = dot(r, r)
    A = _sym(lambda i, k: dot(RI[i], R[k]) + m * ((rr if i == k else 0.0) - r[i] * r[k]))
    B = [[0.0, -m * r[2], m * r[1]], [m * r[2], 0.0, -m * r[0]], [-m * r[1], m * r[0], 0.0]]
    Cm = [[m if i == k else 0.0 for k in range(3)] for i in range(3)]
    return A, B, Cm


def _momentum6(inertia: tuple[Mat, Mat, Mat], w: Vec, v: Vec) -> tuple[Vec, Vec]:
    A, B, Cm = inertia
    return add(mv(A, w), mv(B, v)), add(mtv(B, w), mv(Cm, v))


def _hat_times(p: Vec, M: Mat) -> Mat:
    """[p]x M."""
    cols = [cross(p, [M[0][k], M[1][k], M[2][k]]) for k in range(3)]
    return [[cols[k][r] for k in range(3)] for r in range(3)]


def _madd(*Ms: Mat) -> Mat:
    return [[sum(M[r][k] for M in Ms) for k in range(3)] for r in range(3)]


def _shift_inertia(inertia: tuple[Mat, Mat, Mat], r: Vec) -> tuple[Mat, Mat, Mat]:
    """A spatial inertia about point P + r, as one about P (same axes): A - B [r]x +
    [r]x B^T - [r]x Cm [r]x, B + [r]x Cm, Cm."""
    A, B, Cm = inertia
    rC = _hat_times(r, Cm)
    rB = _hat_times(r, [[B[k][i] for k in range(3)] for i in range(3)])  # [r]x B^T
    # -B [r]x = ([r]x B^T)^T, and -[r]x Cm [r]x = [r]x ([r]x Cm)^T as Cm is symmetric
    rrC = _hat_times(r, [[rC[k][i] for k in range(3)] for i in range(3)])
    A2 = _sym(lambda i, k: A[i][k] + rB[k][i] + rB[i][k] + rrC[i][k])
    return A2, _madd(B, rC), Cm


def aba_out(d: Joint, z: Vec, r: Vec, w: Vec, v: Vec, qd: Any
            ) -> tuple[tuple[Vec, Vec], tuple[Vec, Vec], tuple[Vec, Vec]]:
    """Pass 1: joint i's motion subspace S, body i's velocity (body i-1's moved by r_i, plus
    S qd) and its velocity-product acceleration c = v_i x S qd."""
    v = add(v, cross(w, r))
    if d["revolute"]:
        sw = scale(qd, z)
        w = add(w, sw)
        return (z, [0.0] * 3), (w, v), (cross(w, sw), cross(v, sw))
    sv = scale(qd, z)
    v = add(v, sv)
    return ([0.0] * 3, z), (w, v), ([0.0] * 3, cross(w, sv))


def aba_in(d: Joint, inertia_b: tuple[Mat, Mat, Mat], S: tuple[Vec, Vec], w: Vec, v: Vec,
           c: tuple[Vec, Vec], r: Vec, tau: Any, inertia: tuple[Mat, Mat, Mat],
           bias: tuple[Vec, Vec]
           ) -> tuple[tuple[Vec, Vec], Any, Any, tuple[Mat, Mat, Mat], tuple[Vec, Vec]]:
    """Pass 2 for body i: its inertia and velocity-product force v x* (I v) added to what its
    child handed on (``inertia``, ``bias``, about o_i), U = I^A S, D = S^T U + armature,
    u = tau - S^T p^A, and what it hands on to its parent, moved to o_{i-1} (r = o_i -
    o_{i-1}): I^a = I^A - U U^T / D and p^a = p^A + I^a c + U u / D."""
    A, B, Cm = (_madd(X, Y) for X, Y in zip(inertia_b, inertia, strict=True))
    n0, f0 = _momentum6(inertia_b, w, v)
    pn = add(bias[0], add(cross(w, n0), cross(v, f0)))
    pf = add(bias[1], cross(w, f0))
    if d["revolute"]:  # S = (z, 0)
        Un, Uf = mv(A, S[0]), mtv(B, S[0])
        D, u = dot(S[0], Un), tau - dot(S[0], pn)
    else:  # S = (0, z)
        Un, Uf = mv(B, S[1]), mv(Cm, S[1])
        D, u = dot(S[1], Uf), tau - dot(S[1], pf)
    D = D + d["armature"]
    Dinv = 2.0 / (2.0 * D)  # one reciprocal, kept one (see functions._reciprocal)
    Un_D, Uf_D = scale(Dinv, Un), scale(Dinv, Uf)
    Aa = _sym(lambda i, k: A[i][k] - Un[i] * Un_D[k])
    Ba = [[B[i][k] - Un[i] * Uf_D[k] for k in range(3)] for i in range(3)]
    Ca = _sym(lambda i, k: Cm[i][k] - Uf[i] * Uf_D[k])
    uD = u * Dinv
    qn, qf = _momentum6((Aa, Ba, Ca), *c)
    fn, ff = add(pn, add(qn, scale(uD, Un))), add(pf, add(qf, scale(uD, Uf)))
    return ((Un, Uf), D, u, _shift_inertia((Aa, Ba, Ca), r), (add(fn, cross(r, ff)), ff))


def aba_acc(a: tuple[Vec, Vec], c: tuple[Vec, Vec], S: tuple[Vec, Vec], r: Vec,
            U: tuple[Vec, Vec], D: Any, u: Any) -> tuple[tuple[Vec, Vec], Any]:
    """Pass 3: body i-1's acceleration moved by r_i, plus c; qdd_i = (u - U^T a') / D, and
    body i's acceleration a' + S qdd_i."""
    aw = add(a[0], c[0])
    av = add(add(a[1], cross(a[0], r)), c[1])
    qdd = (u - dot(U[0], aw) - dot(U[1], av)) * (2.0 / (2.0 * D))
    return (add(aw, scale(qdd, S[0])), add(av, scale(qdd, S[1]))), qdd


# ---- the chain -------------------------------------------------------------------------------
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

    def _relative(self, q: ca.SX) -> list[tuple[Mat, Vec]]:
        """(R_i, p_i): joint i's frame in body i-1's frame at q."""
        return [joint_transform(d, q[i]) for i, d in enumerate(self._data)]

    # ---- M by the composite-rigid-body algorithm -----------------------------------------
    def mass_matrix(self, q: ca.SX) -> ca.SX:
        """M(q) by the composite-rigid-body algorithm (Featherstone 2008, ch. 6).

        Composite inertias are kept as (mass, first moment h = m c, inertia about the frame
        origin) in body coordinates (:func:`composite_to_parent`).
        """
        n, data = self.n, self._data
        rel = self._relative(q)
        comp = [composite(d) for d in data]
        for i in range(n - 1, 0, -1):
            comp[i - 1] = composite_to_parent(comp[i - 1], comp[i], *rel[i])
        Mrows: list[list[Any]] = [[None] * n for _ in range(n)]
        for i in range(n):
            nf, ff, Mrows[i][i] = column_start(data[i], comp[i])
            for j in range(i - 1, -1, -1):
                nf, ff, Mrows[i][j] = column_step(data[j], nf, ff, *rel[j + 1])
                Mrows[j][i] = Mrows[i][j]
        return ca.blockcat([[ca.SX(e) for e in row] for row in Mrows])

    # ---- Newton-Euler ---------------------------------------------------------------------
    def inverse_dynamics(self, q: ca.SX, qd: ca.SX, qdd: ca.SX | None, *,
                         gravity: bool = True) -> ca.SX:
        """tau = M qdd + C qd + g by the recursive Newton-Euler algorithm (qdd None: zero;
        ``gravity=False``: without g).

        Gravity enters as an upward acceleration g0 e_z of the base (Luh, Walker and Paul 1980).
        """
        n, data = self.n, self._data
        rel = self._relative(q)
        w, wd, a = [0.0] * 3, [0.0] * 3, [0.0, 0.0, self._g0 if gravity else 0.0]
        forces = []
        for i, d in enumerate(data):
            w, wd, a, F, N = newton_euler_out(d, *rel[i], w, wd, a, qd[i],
                                              None if qdd is None else qdd[i])
            forces.append((F, N))
        tau: list[Any] = [None] * n
        f, nm = [0.0] * 3, [0.0] * 3
        for i in range(n - 1, -1, -1):
            f, nm, tau[i] = newton_euler_in(data[i], f, nm, *forces[i],
                                            rel[i + 1] if i + 1 < n else None,
                                            None if qdd is None else qdd[i])
        return ca.vertcat(*[ca.SX(t) for t in tau])

    def forward_dynamics(self, q: ca.SX, qd: ca.SX, tau: ca.SX) -> ca.SX:
        """qdd by the articulated-body algorithm (Featherstone 2008, ch. 7), O(n), in world
        axes about each body's origin; gravity as an upward acceleration of the base, as in
        :meth:`inverse_dynamics`."""
        n, data = self.n, [rotation_terms(d) for d in self._data]
        R = [[float(r == c) for c in range(3)] for r in range(3)]
        o, zero3 = [0.0] * 3, [0.0] * 3
        w, v, out = zero3, zero3, []
        for i, d in enumerate(data):
            R, o_i, z = world_joint(d, R, o, q[i])
            r, o = [a - b for a, b in zip(o_i, o, strict=True)], o_i
            S, (w, v), c = aba_out(d, z, r, w, v, qd[i])
            out.append((world_inertia(d, R), S, w, v, c, r))
        zero33 = [[0.0] * 3 for _ in range(3)]
        inertia, bias = (zero33, zero33, zero33), (zero3, zero3)
        passed: list[Any] = [None] * n
        for i in range(n - 1, -1, -1):
            Ib, S, w, v, c, r = out[i]
            U, D, u, inertia, bias = aba_in(data[i], Ib, S, w, v, c, r, tau[i], inertia, bias)
            passed[i] = (U, D, u)
        acc = (zero3, [0.0, 0.0, self._g0])
        qdd = []
        for i in range(n):
            acc, qi = aba_acc(acc, out[i][4], out[i][1], out[i][5], *passed[i])
            qdd.append(qi)
        return ca.vertcat(*[ca.SX(x) for x in qdd])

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
        """The Christoffel C(q, qd) = 1/2 d h / d qd, h = C(q, qd) qd by Newton-Euler.

        With Christoffel symbols of the first kind, Gamma_kij = 1/2 (dM_kj/dq_i + dM_ki/dq_j -
        dM_ij/dq_k), symmetric in i and j, h_k = sum_ij Gamma_kij qd_i qd_j is quadratic in qd
        and dh_k/dqd_j = 2 sum_i Gamma_kij qd_i = 2 C_kj: the C with Mdot = C + C^T (property
        (iv)). h is Newton-Euler's velocity terms (no gravity, no acceleration), so C costs
        about n Newton-Euler passes -- a third of differentiating M (``M`` is not needed; the
        argument is kept for callers that pass it).
        """
        return 0.5 * ca.jacobian(self.inverse_dynamics(q, qd, None, gravity=False), qd)

    def __call__(self, q: ca.SX, qd: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        return self.mass_matrix(q), self.coriolis(q, qd), self.gravity(q)
