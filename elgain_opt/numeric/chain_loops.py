"""A long chain's dynamics as MX Functions that call one small SX Function per joint step.

:class:`~elgain_opt.numeric.recursions.ChainDynamics` unrolls the recursions into one SX graph
with the chain's numbers folded in. That is the fastest code for a few joints, but the graphs
grow with n^2 (M) to n^3 (C) and compilers take time superlinear in a function's size: a
20-joint chain's sources were 2 MB and took minutes of gcc -O2, most of it in register
allocation of a few huge functions.

Here every step of the recursions (one joint's transform, one composite-inertia update, one
step of an M column, one Newton-Euler step out and in) is an SX Function of the joint's data
(:func:`_joint_vector`, 29 numbers) and of the state handed from joint to joint, built from the
same per-joint functions of :mod:`elgain_opt.numeric.recursions`. The dynamics are MX Functions
that call those steps once per joint with that joint's numbers as constants: the generated C is
a handful of small functions and a sequence of calls, its size and compile time are nearly
independent of n, and its calls run as fast as the unrolled code for long chains (which
outgrows the instruction cache). M is assembled column by column (n (n - 1) / 2 steps), forward
dynamics is the articulated-body algorithm in frames whose z axes are the joint axes (3 n
steps, :func:`axis_frames`; the same quantity as :meth:`ChainDynamics.forward_dynamics`, which
works in world axes),
C is 1/2 d(C qd)/d qd (:meth:`ChainDynamics.coriolis`) column by column, with one SX tangent
step of the outward Newton-Euler pass.

The Functions have the names, inputs and outputs of :class:`NumericModel`'s and compute the
same quantities; code generation verifies them, as every generated function, against the
chain's independent 40-digit reference (:func:`elgain_opt.model.chain.reference_terms`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import mpmath
import numpy as np
import sympy as sp

from ..model.chain import SerialChain
from ..model.vec3 import add, cross, dot, mm, mtv, mv, scale, sub
from .recursions import (
    column_start,
    column_step,
    composite,
    composite_to_parent,
    joint_transform,
    newton_euler_in,
    newton_euler_out,
)

__all__ = ["LOOP_MIN_JOINTS", "ChainLoops"]

#: Chains with at least this many joints are code-generated as loops of joint steps: below,
#: the unrolled graphs are small and faster (7 joints: 250 ns per forward dynamics).
LOOP_MIN_JOINTS = 10
#: One joint's numbers: axis 3, rot 9, trans 3, mass 1, com 3, inertia 9, armature 1.
_DATA = 29


def _joint_vector(d: dict) -> list[float]:
    """One joint's numbers in the layout of :func:`_symbolic_joint` (matrices row-major)."""
    flat = [v for key in ("rot", "inertia") for row in d[key] for v in row]
    return [*d["axis"], *flat[:9], *d["trans"], d["mass"], *d["com"], *flat[9:], d["armature"]]


def _symbolic_joint(v: ca.SX, revolute: bool) -> dict:
    def mat(k: int) -> list:
        return [[v[k + 3 * r + c] for c in range(3)] for r in range(3)]

    return {"revolute": revolute, "axis": [v[0], v[1], v[2]], "rot": mat(3),
            "trans": [v[12], v[13], v[14]], "mass": v[15], "com": [v[16], v[17], v[18]],
            "inertia": mat(19), "armature": v[28]}


def _pack_T(R: list, p: list) -> ca.SX:
    return ca.vertcat(*[R[r][c] for r in range(3) for c in range(3)], *p)


def _unpack_T(T: Any) -> tuple[list, list]:
    return [[T[3 * r + c] for c in range(3)] for r in range(3)], [T[9], T[10], T[11]]


def _vec(x: Any, k: int, size: int = 3) -> list:
    return [x[k + i] for i in range(size)]


_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _pack_inertia(inertia: tuple) -> Any:
    """(A, B, Cm) with symmetric A, Cm as 6 + 9 + 6 numbers."""
    A, B, Cm = inertia
    return ca.vertcat(*[A[r][c] for r, c in _SYM], *[B[r][c] for r in range(3) for c in range(3)],
                      *[Cm[r][c] for r, c in _SYM])


def _unpack_inertia(x: Any) -> tuple:
    def sym(k: int) -> list:
        e = {rc: x[k + i] for i, rc in enumerate(_SYM)}
        return [[e[min(r, c), max(r, c)] for c in range(3)] for r in range(3)]

    return sym(0), [[x[6 + 3 * r + c] for c in range(3)] for r in range(3)], sym(15)


_SYM6 = tuple((r, c) for r in range(6) for c in range(r, 6))


def _pack21(M: list) -> Any:
    """A symmetric 6x6 as its upper triangle, row by row."""
    return ca.vertcat(*[M[r][c] for r, c in _SYM6])


def _unpack21(x: Any) -> list:
    e = {rc: x[i] for i, rc in enumerate(_SYM6)}
    return [[e[min(r, c), max(r, c)] for c in range(6)] for r in range(6)]


def _pair(x: Any) -> tuple[list, list]:
    return _vec(x, 0), _vec(x, 3)


def _mat(x: Any) -> list:
    return [[x[3 * r + c] for c in range(3)] for r in range(3)]


def _flat(M: list) -> Any:
    return ca.vertcat(*[M[r][c] for r in range(3) for c in range(3)])


def _pack_comp(comp: list) -> Any:
    m, h, IO = comp
    return ca.vertcat(m, *h, *[IO[r][c] for r in range(3) for c in range(3)])


def _unpack_comp(x: Any) -> list:
    return [x[0], _vec(x, 1), [[x[4 + 3 * r + c] for c in range(3)] for r in range(3)]]


class ChainLoops:
    """MX Functions of a chain's dynamics that call per-joint SX step Functions.

    Parameters
    ----------
    chain : SerialChain
    """

    def __init__(self, chain: SerialChain):
        self.n = chain.n
        self._data = chain._numbers(float)
        self._g0 = float(chain.gravity)
        self._tables = [ca.DM(_joint_vector(d)) for d in self._data]
        self._steps: dict[tuple, ca.Function] = {}
        with mpmath.workdps(_DPS):  # the chain's exact numbers (as reference_terms reads them)
            exact = chain._numbers(lambda v: mpmath.mpf(sp.Rational(v).p) / sp.Rational(v).q)
            g0 = mpmath.mpf(chain.gravity.p) / chain.gravity.q
        axis, self._axis_gravity = axis_frames(exact, g0)
        self._axis_dh = [bool(dh) for dh, _ in axis]
        self._axis_tables = [ca.DM(t) for _, t in axis]

    # ---- the step Functions (one per kind of step and kind of joint) ----------------------
    def _step(self, name: str, revolute: bool) -> ca.Function:
        key = (name, revolute)
        if key in self._steps:
            return self._steps[key]
        v = ca.SX.sym("joint", _DATA)
        d = _symbolic_joint(v, revolute)
        kind = "rev" if revolute else "pri"
        if name == "transform":
            q = ca.SX.sym("q")
            ins, outs = [v, q], [_pack_T(*joint_transform(d, q))]
        elif name == "composite":
            parent, child, T = ca.SX.sym("parent", 13), ca.SX.sym("child", 13), ca.SX.sym("T", 12)
            comp = composite_to_parent(_unpack_comp(parent), _unpack_comp(child), *_unpack_T(T))
            ins, outs = [parent, child, T], [_pack_comp(comp)]
        elif name == "column_start":
            comp = ca.SX.sym("comp", 13)
            nf, ff, Mii = column_start(d, _unpack_comp(comp))
            ins, outs = [v, comp], [ca.vertcat(*nf, *ff), Mii]
        elif name == "column_step":
            force, T = ca.SX.sym("force", 6), ca.SX.sym("T", 12)
            nf, ff, Mij = column_step(d, _vec(force, 0), _vec(force, 3), *_unpack_T(T))
            ins, outs = [v, force, T], [ca.vertcat(*nf, *ff), Mij]
        elif name == "newton_euler_out":
            T, state = ca.SX.sym("T", 12), ca.SX.sym("state", 9)
            qd, qdd = ca.SX.sym("qd"), ca.SX.sym("qdd")
            w, wd, a, F, N = newton_euler_out(d, *_unpack_T(T), _vec(state, 0), _vec(state, 3),
                                              _vec(state, 6), qd, qdd)
            ins, outs = [v, T, state, qd, qdd], [ca.vertcat(*w, *wd, *a), ca.vertcat(*F, *N)]
        elif name == "newton_euler_out_tangent":
            # d(outputs)/d(state, qd) along (state_dot, qd_dot): the step of C's passes
            T, state = ca.SX.sym("T", 12), ca.SX.sym("state", 9)
            qd, sdot, qddot = ca.SX.sym("qd"), ca.SX.sym("state_dot", 9), ca.SX.sym("qd_dot")
            w, wd, a, F, N = newton_euler_out(d, *_unpack_T(T), _vec(state, 0), _vec(state, 3),
                                              _vec(state, 6), qd, None)
            res = ca.vertcat(*w, *wd, *a, *F, *N)
            tan = ca.jtimes(res, ca.vertcat(state, qd), ca.vertcat(sdot, qddot))
            ins, outs = [v, T, state, qd, sdot, qddot], [tan[:9], tan[9:]]
        else:  # newton_euler_in
            force, FN, T = ca.SX.sym("force", 6), ca.SX.sym("FN", 6), ca.SX.sym("T", 12)
            qdd = ca.SX.sym("qdd")
            f, nm, tau = newton_euler_in(d, _vec(force, 0), _vec(force, 3), _vec(FN, 0),
                                         _vec(FN, 3), _unpack_T(T), qdd)
            ins, outs = [v, force, FN, T, qdd], [ca.vertcat(*f, *nm), tau]
        fn = ca.Function(f"chain_{name}_{kind}", ins, outs, {"cse": True})
        self._steps[key] = fn
        return fn

    def _call(self, name: str, i: int, *args: Any) -> list:
        return self._step(name, self._data[i]["revolute"]).call([self._tables[i], *args])

    # ---- passes ---------------------------------------------------------------------------
    def transforms(self, q: ca.MX) -> list:
        """(R, p) of every joint at q, as 12-vectors."""
        return [self._call("transform", i, q[i])[0] for i in range(self.n)]

    def mass_matrix(self, T: list) -> ca.MX:
        """M by the composite-rigid-body algorithm (as ChainDynamics.mass_matrix)."""
        n = self.n
        comp = [ca.MX(ca.DM(_flat_comp(composite(d)))) for d in self._data]
        for i in range(n - 1, 0, -1):
            comp[i - 1] = self._step("composite", True).call([comp[i - 1], comp[i], T[i]])[0]
        entries: dict[tuple[int, int], Any] = {}
        for i in range(n):
            force, entries[i, i] = self._call("column_start", i, comp[i])
            for j in range(i - 1, -1, -1):
                force, entries[i, j] = self._call("column_step", j, force, T[j + 1])
                entries[j, i] = entries[i, j]
        return ca.reshape(ca.vertcat(*[entries[i, j] for j in range(n) for i in range(n)]), n, n)

    def newton_euler(self, T: list, qd: Any, qdd: Any, gravity: bool = True) -> ca.MX:
        """tau = M qdd + C qd (+ g) by Newton-Euler (as ChainDynamics.inverse_dynamics)."""
        n = self.n
        state = ca.MX(ca.DM([0, 0, 0, 0, 0, 0, 0, 0, self._g0 if gravity else 0.0]))
        forces = []
        for i in range(n):
            state, FN = self._call("newton_euler_out", i, T[i], state, qd[i], qdd[i])
            forces.append(FN)
        tau: list[Any] = [None] * n
        force = ca.MX(ca.DM.zeros(6))
        last = ca.MX(ca.DM([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]))  # no child: identity
        for i in range(n - 1, -1, -1):
            force, tau[i] = self._call("newton_euler_in", i, force, forces[i],
                                       T[i + 1] if i + 1 < n else last, qdd[i])
        return ca.vertcat(*tau)

    def _axis_step(self, name: str, revolute: bool, dh: bool, armature: bool) -> ca.Function:
        """One step of the joint-axis ABA (:func:`axis_out`, :func:`axis_in`,
        :func:`axis_acc`) as an SX Function of the joint's numbers and the handed-on state."""
        key = (name, revolute, dh, armature)
        if key in self._steps:
            return self._steps[key]
        v = ca.SX.sym("joint", 20 if dh else 27)  # the layout of axis_frames
        j = _axis_joint(v, revolute, dh, armature)
        cs, q, qd, tau = ca.SX.sym("cs", 2), ca.SX.sym("q"), ca.SX.sym("qd"), ca.SX.sym("tau")
        c4 = ca.SX.sym("c", 4)
        if name == "axis_out":
            wv = ca.SX.sym("wv", 6)
            cs_o, (w, vl), c_o, p = axis_out(j, q, qd, _vec(wv, 0), _vec(wv, 3))
            ins = [v, q, qd, wv]
            outs = [ca.vertcat(*cs_o), ca.vertcat(*w, *vl), ca.vertcat(*c_o),
                    ca.vertcat(*p[0], *p[1])]
        elif name == "axis_in":
            p, inertia, bias = ca.SX.sym("p", 6), ca.SX.sym("inertia", 21), ca.SX.sym("bias", 6)
            U, Du, blocks, (nf, ff) = axis_in(j, cs, q, _vec(c4, 0, 4), _pair(p), tau,
                                              _blocks(_unpack21(inertia)), _pair(bias))
            ins = [v, cs, q, c4, p, tau, inertia, bias]
            outs = [ca.vertcat(*U), ca.vertcat(*Du), _pack21(_full6(blocks)),
                    ca.vertcat(*nf, *ff)]
        else:  # axis_acc
            acc, U, Du = ca.SX.sym("acc", 6), ca.SX.sym("U", 6), ca.SX.sym("Du", 2)
            (aw, av), qdd = axis_acc(j, cs, q, _pair(acc), _vec(c4, 0, 4), _vec(U, 0, 6),
                                     [Du[0], Du[1]])
            ins, outs = [v, cs, q, acc, c4, U, Du], [ca.vertcat(*aw, *av), qdd]
        kind = ("rev" if revolute else "pri") + ("" if dh else "_general") + (
            "_armature" if armature else "")
        fn = ca.Function(f"chain_{name}_{kind}", ins, outs, {"cse": True})
        self._steps[key] = fn
        return fn

    def forward_dynamics(self, q: Any, qd: Any, tau: Any) -> ca.MX:
        """qdd by the articulated-body algorithm in joint-axis frames (see
        :func:`axis_frames`; the same quantity as ChainDynamics.forward_dynamics): 3 n steps,
        where M and its factorisation take n^2 / 2 steps and n^3 / 6 operations."""
        n = self.n

        def call(name: str, i: int, *args: Any) -> list:
            step = self._axis_step(name, self._data[i]["revolute"], self._axis_dh[i],
                                   self._data[i]["armature"] != 0.0)
            return step.call([self._axis_tables[i], *args])

        wv, out = ca.MX(ca.DM.zeros(6)), []
        for i in range(n):
            cs, wv, c4, p = call("axis_out", i, q[i], qd[i], wv)
            out.append((cs, c4, p))
        inertia, bias = ca.MX(ca.DM.zeros(21)), ca.MX(ca.DM.zeros(6))
        passed: list[Any] = [None] * n
        for i in range(n - 1, -1, -1):
            cs, c4, p = out[i]
            U, Du, inertia, bias = call("axis_in", i, cs, q[i], c4, p, tau[i], inertia, bias)
            passed[i] = (U, Du)
        acc = ca.MX(ca.DM([0.0, 0.0, 0.0, *self._axis_gravity]))
        qdd = []
        for i in range(n):
            cs, c4, _ = out[i]
            acc, qi = call("axis_acc", i, cs, q[i], acc, c4, *passed[i])
            qdd.append(qi)
        return ca.vertcat(*qdd)

    def coriolis(self, T: list, qd: Any) -> ca.MX:
        """C = 1/2 d h / d qd, h the velocity terms of Newton-Euler (ChainDynamics.coriolis),
        column by column: the tangent of the outward pass from joint j on (the joints before
        j do not move with qd_j), then the inward pass, which is linear, on the tangents."""
        n = self.n
        state = ca.MX(ca.DM.zeros(9))
        incoming = []
        for i in range(n):
            incoming.append(state)
            state, _ = self._call("newton_euler_out", i, T[i], state, qd[i], 0.0)
        zero6, zero9 = ca.MX(ca.DM.zeros(6)), ca.MX(ca.DM.zeros(9))
        last = ca.MX(ca.DM([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]))
        columns = []
        for j in range(n):
            sdot, FNdot = zero9, [zero6] * n
            for i in range(j, n):
                sdot, FNdot[i] = self._call("newton_euler_out_tangent", i, T[i], incoming[i],
                                            qd[i], sdot, 1.0 if i == j else 0.0)
            force, col = zero6, [None] * n
            for i in range(n - 1, -1, -1):
                force, col[i] = self._call("newton_euler_in", i, force, FNdot[i],
                                           T[i + 1] if i + 1 < n else last, 0.0)
            columns.append(ca.vertcat(*col))
        return 0.5 * ca.horzcat(*columns)

    # ---- the Functions ----------------------------------------------------------------------
    def functions(self) -> dict[str, ca.Function]:
        """M, C, g, forward_dynamics, inverse_dynamics, closed_loop (NumericModel's names,
        inputs and outputs), as MX Functions of the step Functions."""
        n = self.n
        q, qd, qdd = ca.MX.sym("q", n), ca.MX.sym("qd", n), ca.MX.sym("qdd", n)
        tau, d = ca.MX.sym("tau", n), ca.MX.sym("d", n)
        zero = ca.MX(ca.DM.zeros(n))

        def fn(name: str, ins: list, names: list, outs: list, out_names: list) -> ca.Function:
            return ca.Function(name, ins, outs, names, out_names)

        T = self.transforms(q)
        M = self.mass_matrix(T)
        out = {
            "M": fn("M", [q], ["q"], [M], ["M"]),
            "C": fn("C", [q, qd], ["q", "qd"], [self.coriolis(T, qd)], ["C"]),
            "g": fn("g", [q], ["q"], [self.newton_euler(T, zero, zero)], ["g"]),
            "inverse_dynamics": fn("inverse_dynamics", [q, qd, qdd], ["q", "qd", "qdd"],
                                   [self.newton_euler(T, qd, qdd)], ["tau"]),
        }
        out["forward_dynamics"] = fd = fn("forward_dynamics", [q, qd, tau, d],
                                          ["q", "qd", "tau", "d"],
                                          [self.forward_dynamics(q, qd, tau + d)], ["qdd"])
        x = ca.MX.sym("x", 3 * n)
        q_d, qd_d = ca.MX.sym("q_d", n), ca.MX.sym("qd_d", n)
        kp, ki, alpha = ca.MX.sym("kp", n), ca.MX.sym("ki", n), ca.MX.sym("alpha")
        xq, xqd, xeps = x[:n], x[n:2 * n], x[2 * n:]
        e, edot = q_d - xq, qd_d - xqd
        tau_cl = alpha * (ki * xeps + kp * e + edot)
        out["closed_loop"] = fn("closed_loop", [x, q_d, qd_d, d, kp, ki, alpha],
                                ["x", "q_d", "qd_d", "d", "kp", "ki", "alpha"],
                                [ca.vertcat(xqd, fd(xq, xqd, tau_cl, d), e), tau_cl],
                                ["xdot", "tau"])
        return {name: out[name] for name in ("M", "C", "g", "forward_dynamics",
                                             "inverse_dynamics", "closed_loop")}


def _flat_comp(comp: list) -> list[float]:
    m, h, IO = comp
    return [m, *h, *(v for row in IO for v in row)]


# ---- forward dynamics in joint-axis frames ---------------------------------------------------
# The articulated-body algorithm (Featherstone 2008, ch. 7) with every body's quantities in a
# frame fixed to the body whose z axis is its joint's axis. Frames are placed by the modified
# Denavit-Hartenberg convention (Craig 1986) where that is well conditioned: body i's frame on
# joint i's axis where the common normal to joint i + 1's axis meets it, x along that normal,
# so that body i's frame in body i-1's is Rx(alpha) Tx(a) Rz(theta) Tz(d) with one variable
# (theta = q + theta0 for a revolute joint, d = q + d0 for a prismatic one). Then
# * the motion subspace S is a coordinate axis (angular or linear e_z): U = I^A S is a column of
#   I^A, D one of its entries, and without armature I^a = I^A - U U^T / D has that row and
#   column exactly zero (I^a S = U armature / D), which stays so through the Rz and Tz moves;
# * body inertias are constants (the world-axes version rotates one per joint and step);
# * moving a vector or an inertia to the parent is two rotations about coordinate axes (2-D
#   rotations of the 3x3 blocks: a symmetric 2x2 block costs 12 operations with cos and sin of
#   twice the angle, against 21 as products) and two shifts along them (cross products with
#   one-entry vectors).
# A revolute joint without armature costs 467 arithmetic operations over the three passes,
# against 723 in world axes (CasADi's instruction counts of the steps). Where the convention is
# ill conditioned (axes parallel up to the rounding of a URDF's rpy, or a common normal far from
# the joints: inertias about far points lose digits) that joint's move is a general rotation E
# and shift p instead (the "general" steps).
_DH_ALIGNED = 1e-14  # residual (rounding) up to which a move is taken as Rx Tx Rz Tz
_DPS = 30  # digits of the constants' computation (rounded once to floats)
_FAR = 4.0  # a foot farther than this many joint distances (+ 0.1 m) from the previous one


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _perpendicular(z: np.ndarray, hints: list) -> np.ndarray:
    """A unit vector perpendicular to z: the first hint with a part perpendicular to z."""
    for cand in [*hints, *np.eye(3)[np.argsort(np.abs(z))]]:
        if cand is None:
            continue
        x = cand - np.dot(cand, z) * z
        if np.linalg.norm(x) > 1e-6 * max(1.0, np.linalg.norm(cand)):
            return _unit(x)
    raise AssertionError("unreachable: some coordinate axis is not parallel to z")


def _choose_frames(data: list[dict]) -> list[tuple[np.ndarray, float]]:
    """Body i's joint-axis frame in its URDF frame as (x axis, origin t z_i), in floats: a
    choice (any orthonormal frame with z the joint axis is exact once completed in
    :func:`axis_frames`), made with joint i + 1's axis (p + s u in body i's frame) in view."""
    n = len(data)
    z = [np.array([float(v) for v in d["axis"]]) for d in data]
    rot = [np.array([[float(v) for v in row] for row in d["rot"]]) for d in data]
    trans = [np.array([float(v) for v in d["trans"]]) for d in data]
    frames = []
    t_prev, x_prev = 0.0, None  # previous normal's foot on axis i, previous x (body i, q = 0)
    for i in range(n):
        zi, t = z[i], t_prev
        if i + 1 < n:
            p, u = trans[i + 1], rot[i + 1] @ z[i + 1]
            nrm = np.cross(zi, u)
            if np.linalg.norm(nrm) > 1e-6:  # skew or intersecting: the common normal
                b, dz, du = np.dot(zi, u), np.dot(zi, p), np.dot(u, p)
                tf = (dz - b * du) / (1.0 - b * b)
                scale = np.linalg.norm(p - t_prev * zi) + 0.1
                if abs(tf - t_prev) <= _FAR * scale:
                    t = tf
                x = _unit(nrm)
            else:  # parallel: the normal through the previous foot (x along the offset)
                w = p - t * zi
                x = _perpendicular(zi, [w - np.dot(w, u) * u, x_prev])
            # where this frame's x line comes closest to axis i + 1, and x, in body i + 1's
            # frame at q = 0
            o = t * zi
            t_prev = float(np.dot(u, o + np.dot(x, p - o) * x - p))
            x_prev = rot[i + 1].T @ x
        else:  # the last body: the previous x (theta0 = 0) and the previous foot (d = 0)
            x = _perpendicular(zi, [x_prev])
        frames.append((x, float(t)))
    return frames


def _frame(z: list, x: Any, origin: list) -> tuple[list, list]:
    """The rotation with columns (x', z x', z), x' = x made a unit vector normal to z, and
    the origin (mpmath lists, at the working precision)."""
    xm = [mpmath.mpf(v) for v in x]
    xm = [a - dot(xm, z) * b for a, b in zip(xm, z, strict=True)]
    xm = scale(1 / mpmath.sqrt(dot(xm, xm)), xm)
    y = cross(z, xm)
    return [[xm[r], y[r], z[r]] for r in range(3)], origin


def axis_frames(data: list[dict], g0: Any) -> tuple[list[tuple[bool, list[float]]], list]:
    """Every joint's numbers for the joint-axis ABA steps, and gravity in the base frame.

    The frames are chosen in floats (:func:`_choose_frames`); the numbers are then computed
    at 30 digits from the chain's exact data and rounded once: the steps' constants are within
    half an ulp of the chain's, where float arithmetic here (a pose inverse, products, atan2)
    cost 3 times the world-axes version's error on a 30-joint chain.

    Parameters
    ----------
    data : list of dict
        The chain's numbers (:meth:`SerialChain._numbers`): mpmath numbers (exact) or floats.
    g0 : number
        Gravity, an upward acceleration g0 e_z of the base in world axes.

    Returns
    -------
    tables : list of (bool, list of float)
        Per joint: whether its move is Rx Tx (the convention), and its numbers in the layout
        of :func:`_axis_joint`.
    gravity : list of float
        The base's linear acceleration in the base frame.
    """
    choice = _choose_frames(data)
    with mpmath.workdps(_DPS):
        mp = mpmath.mpf
        data = [{k: (v if k == "revolute" else
                     [[mp(x) for x in row] for row in v] if k in ("rot", "inertia") else
                     [mp(x) for x in v] if k in ("axis", "trans", "com") else mp(v))
                 for k, v in d.items()} for d in data]
        frames = [_frame(d["axis"], x, scale(mp(t), d["axis"])) for d, (x, t) in
                  zip(data, choice, strict=True)]
        R0, p0 = data[0]["rot"], data[0]["trans"]
        x0 = mv(R0, [row[0] for row in frames[0][0]])  # theta0 = 0 for joint 0
        base = _frame(mv(R0, data[0]["axis"]), x0, add(p0, mv(R0, frames[0][1])))
        tables = []
        for i, d in enumerate(data):
            (Rp, pp), (Rf, pf) = base if i == 0 else frames[i - 1], frames[i]
            # body i's frame in body i-1's at q = 0: parent^-1 (rot, trans) frame
            R = mm([[Rp[k][r] for k in range(3)] for r in range(3)], mm(d["rot"], Rf))
            p = mtv(Rp, add(sub(d["trans"], pp), mv(d["rot"], pf)))
            alpha = mpmath.atan2(-R[1][2], R[2][2])
            c, s = mpmath.cos(alpha), mpmath.sin(alpha)
            Rx = [[1, 0, 0], [0, c, -s], [0, s, c]]
            Rz = mm([[Rx[k][r] for k in range(3)] for r in range(3)], R)  # Rx^T R
            theta0 = mpmath.atan2(Rz[1][0], Rz[0][0])
            ct, st = mpmath.cos(theta0), mpmath.sin(theta0)
            d0 = s * -p[1] + c * p[2]
            back = mm(Rx, [[ct, -st, 0], [st, ct, 0], [0, 0, 1]])
            off = max(abs(back[r][k] - R[r][k]) for r in range(3) for k in range(3))
            gap = max(abs(-s * d0 - p[1]), abs(c * d0 - p[2]))  # p = (a, 0, 0) + d0 Rx e_z
            dh = off <= _DH_ALIGNED and gap <= _DH_ALIGNED * (1 + max(abs(v) for v in p))
            if dh:
                outer = [c, s, mpmath.cos(2 * alpha), mpmath.sin(2 * alpha), p[0]]
            else:  # E Rz(theta) with theta0 = 0, and the origin p + E d e_z with d0 = 0
                theta0, ct, st, d0 = mp(0), mp(1), mp(0), mp(0)
                outer = [*(R[r][k] for r in range(3) for k in range(3)), *p]
            m = d["mass"]
            com = mtv(Rf, sub(d["com"], pf))
            Ic = mm(mm([[Rf[k][r] for k in range(3)] for r in range(3)], d["inertia"]), Rf)
            cc = dot(com, com)
            A = [[Ic[r][k] + m * ((cc if r == k else 0) - com[r] * com[k]) for k in range(3)]
                 for r in range(3)]
            tables.append((bool(dh), [float(v) for v in (
                *outer, theta0, ct, st, d0, m, *scale(m, com), *(A[r][k] for r, k in _SYM),
                d["armature"])]))
        gravity = [float(v) for v in mtv(base[0], [0, 0, mp(g0)])]
    return tables, gravity


def _axis_joint(v: ca.SX, revolute: bool, dh: bool, armature: bool) -> dict:
    """The symbolic joint of the joint-axis steps (layout of :func:`axis_frames`); without
    ``armature`` its armature is a structural zero (its table entry is 0)."""
    k = 5 if dh else 12
    if dh:
        c, s, c2, s2, a = (v[i] for i in range(5))
        outer = {"rot": ("x", c, s, c2, s2), "shift": [a, 0.0, 0.0]}
    else:
        outer = {"rot": [[v[3 * r + j] for j in range(3)] for r in range(3)],
                 "shift": [v[9], v[10], v[11]]}
    sym = {rc: v[k + 8 + i] for i, rc in enumerate(_SYM)}
    return {"revolute": revolute, **outer, "theta0": v[k], "ct0": v[k + 1], "st0": v[k + 2],
            "d0": v[k + 3], "mass": v[k + 4], "h": [v[k + 5], v[k + 6], v[k + 7]],
            "A": [[sym[min(r, j), max(r, j)] for j in range(3)] for r in range(3)],
            "armature": v[k + 14] if armature else 0.0}


# spatial algebra on (angular, linear) pairs of 3-vectors and inertias (A, B, C), A and C
# symmetric, momentum (A w + B v, B^T w + C v); structural zeros are Python 0.0 and CasADi
# folds them away
def _rot_vec(R: Any, v: list, transpose: bool = False) -> list:
    """R v (R^T v) for a rotation about a coordinate axis ("x" or "z", c, s, ...) or a 3x3."""
    if isinstance(R, tuple):
        i, j = (1, 2) if R[0] == "x" else (0, 1)
        c, s = R[1], -R[2] if transpose else R[2]
        out = list(v)
        out[i], out[j] = c * v[i] - s * v[j], s * v[i] + c * v[j]
        return out
    return mtv(R, v) if transpose else mv(R, v)


def _rot_block(R: Any, M: list, symmetric: bool) -> list:
    """R M R^T."""
    if not isinstance(R, tuple):
        RM = mm(R, M)
        if symmetric:
            return _sym(lambda i, k: dot(RM[i], R[k]))
        return [[dot(RM[i], R[k]) for k in range(3)] for i in range(3)]
    # the plane block [[p, r1], [r2, t]] turns as a 2-D tensor: its symmetric part with twice
    # the angle, its antisymmetric part not at all; the axis' row and column turn as vectors
    i, j = (1, 2) if R[0] == "x" else (0, 1)
    ax = 3 - i - j
    c2, s2 = R[3], R[4]
    p, t = M[i][i], M[j][j]
    r = M[i][j] if symmetric else 0.5 * (M[i][j] + M[j][i])
    tot, hdif = p + t, 0.5 * (p - t)
    pp = 0.5 * tot + hdif * c2 - r * s2
    rr = hdif * s2 + r * c2
    out = [list(row) for row in M]
    out[i][i], out[j][j] = pp, tot - pp
    col = _rot_vec(R, [M[0][ax], M[1][ax], M[2][ax]])
    if symmetric:
        out[i][j] = out[j][i] = rr
        out[i][ax] = out[ax][i] = col[i]
        out[j][ax] = out[ax][j] = col[j]
        return out
    w = 0.5 * (M[i][j] - M[j][i])
    out[i][j], out[j][i] = rr + w, rr - w
    row = _rot_vec(R, M[ax])
    out[i][ax], out[j][ax], out[ax][i], out[ax][j] = col[i], col[j], row[i], row[j]
    return out


def _rot_inertia(R: Any, inertia: tuple) -> tuple:
    A, B, C = inertia
    return _rot_block(R, A, True), _rot_block(R, B, False), _rot_block(R, C, True)


def _shift_inertia_at(inertia: tuple, r: list) -> tuple:
    """An inertia about P + r as one about P (same axes): B' = B + [r]x C and A' = A - B [r]x
    + [r]x B^T - [r]x C [r]x = A + X^T + [r]x B'^T with X = [r]x B^T (each entry of [r]x M^T
    is one component of r x (a row of M): cheap for a one-entry r)."""
    A, B, C = inertia
    rC = [cross(r, [C[0][k], C[1][k], C[2][k]]) for k in range(3)]  # columns of [r]x C
    B2 = [[B[i][k] + rC[k][i] for k in range(3)] for i in range(3)]
    xB = [cross(r, B[k]) for k in range(3)]  # xB[k][i] = ([r]x B^T)_{ik}
    xB2 = [cross(r, B2[k]) for k in range(3)]
    return _sym(lambda i, k: A[i][k] + xB[i][k] + xB2[k][i]), B2, C


def _motion_to_child(j: dict, R_in: Any, d: Any, w: list, v: list) -> tuple[list, list]:
    """A motion at the parent's origin in its axes, at the child's in the child's."""
    v = add(v, cross(w, j["shift"]))
    w, v = _rot_vec(j["rot"], w, True), _rot_vec(j["rot"], v, True)
    v = add(v, cross(w, [0.0, 0.0, d]))
    return _rot_vec(R_in, w, True), _rot_vec(R_in, v, True)


def _inner(j: dict, cs: Any, q: Any) -> tuple[tuple, Any]:
    """Rz(theta) and d of the joint's inner move (cos, sin of theta from the first pass)."""
    if j["revolute"]:
        c, s = cs[0], cs[1]
        return ("z", c, s, c * c - s * s, 2.0 * c * s), j["d0"]
    c, s = j["ct0"], j["st0"]
    return ("z", c, s, c * c - s * s, 2.0 * c * s), j["d0"] + q


def axis_out(j: dict, q: Any, qd: Any, w: list, v: list) -> tuple:
    """Pass 1 for body i: cos and sin of theta (computed once, used by all passes), its
    velocity (the parent's moved in, plus S qd), c = v x S qd (4 entries: the rest are zero)
    and the velocity-product force v x* (I v)."""
    if j["revolute"]:
        # theta = q + theta0 by the angle sum: q + theta0 would round the angle by up to
        # 4e-16 absolute, where cos q and sin q are within half an ulp of the exact state's
        cq, sq, ct, st = ca.cos(q), ca.sin(q), j["ct0"], j["st0"]
        cs = [cq * ct - sq * st, sq * ct + cq * st]
    else:
        cs = [j["ct0"], j["st0"]]
    R_in, d = _inner(j, cs, q)
    w, v = _motion_to_child(j, R_in, d, w, v)
    if j["revolute"]:
        w = [w[0], w[1], w[2] + qd]
        c4 = [qd * w[1], -qd * w[0], qd * v[1], -qd * v[0]]  # (w, v) x e_z qd
    else:
        v = [v[0], v[1], v[2] + qd]
        c4 = [0.0, 0.0, qd * w[1], -qd * w[0]]
    m, h, A = j["mass"], j["h"], j["A"]
    n0 = add(mv(A, w), cross(h, v))
    f0 = add(scale(m, v), cross(w, h))
    p = (add(cross(w, n0), cross(v, f0)), cross(w, f0))
    return cs, (w, v), c4, p


def _c6(c4: list) -> list:
    return [c4[0], c4[1], 0.0, c4[2], c4[3], 0.0]


def axis_in(j: dict, cs: Any, q: Any, c4: list, p: tuple, tau: Any, inertia: tuple,
            bias: tuple) -> tuple:
    """Pass 2 for body i: I^A (its inertia plus what its child handed on, in its frame), p^A,
    U = I^A S (a column), D = S^T U + armature, u = tau - S^T p^A, I^a = I^A - U U^T / D
    (its S row and column zero), p^a = p^A + I^a c + U u / D, both moved to the parent."""
    m, h, A = j["mass"], j["h"], j["A"]
    hx = [[0.0, -h[2], h[1]], [h[2], 0.0, -h[0]], [-h[1], h[0], 0.0]]  # B = [h]x, C = m E
    IA = _full6((_madd(A, inertia[0]), _madd(hx, inertia[1]),
                 _madd([[m if r == k else 0.0 for k in range(3)] for r in range(3)],
                       inertia[2])))
    pA = [a + b for a, b in zip([*p[0], *p[1]], [*bias[0], *bias[1]], strict=True)]
    k = 2 if j["revolute"] else 5
    U = [IA[r][k] for r in range(6)]
    D = U[k] + j["armature"]
    Dinv = 2.0 / (2.0 * D)  # one reciprocal, kept one (see functions._reciprocal)
    u = tau - pA[k]
    UD = [x * Dinv for x in U]
    # I^a S = U armature / D: zero (and kept an exact zero) without armature
    bare = isinstance(j["armature"], float) and j["armature"] == 0.0
    e = {(r, s): 0.0 if bare and k in (r, s) else IA[r][s] - U[r] * UD[s]
         for r in range(6) for s in range(r, 6)}
    Ia = [[e[min(r, s), max(r, s)] for s in range(6)] for r in range(6)]
    c6 = _c6(c4)
    uD = u * Dinv
    pa = [pA[r] + sum(Ia[r][s] * c6[s] for s in range(6)) + U[r] * uD for r in range(6)]
    R_in, d = _inner(j, cs, q)
    blocks = _rot_inertia(R_in, _blocks(Ia))
    blocks = _shift_inertia_at(blocks, [0.0, 0.0, d])
    blocks = _shift_inertia_at(_rot_inertia(j["rot"], blocks), j["shift"])
    n_, f_ = _rot_vec(R_in, pa[:3]), _rot_vec(R_in, pa[3:])
    n_ = add(n_, cross([0.0, 0.0, d], f_))
    n_, f_ = _rot_vec(j["rot"], n_), _rot_vec(j["rot"], f_)
    n_ = add(n_, cross(j["shift"], f_))
    return U, (Dinv, u), blocks, (n_, f_)


def axis_acc(j: dict, cs: Any, q: Any, acc: tuple[list, list], c4: list, U: list, Du: Any
             ) -> tuple[tuple[list, list], Any]:
    """Pass 3: the parent's acceleration moved in, plus c; qdd = (u - U^T a') / D; body i's
    acceleration a' + S qdd."""
    R_in, d = _inner(j, cs, q)
    aw, av = _motion_to_child(j, R_in, d, *acc)
    c6 = _c6(c4)
    acc = [*add(aw, c6[:3]), *add(av, c6[3:])]
    qdd = (Du[1] - sum(U[r] * acc[r] for r in range(6))) * Du[0]
    k = 2 if j["revolute"] else 5
    acc[k] = acc[k] + qdd
    return (acc[:3], acc[3:]), qdd


def _sym(f: Any) -> list:
    """The symmetric 3x3 matrix with entries f(i, k), i <= k, each computed once."""
    e = {(i, k): f(i, k) for i in range(3) for k in range(i, 3)}
    return [[e[min(i, k), max(i, k)] for k in range(3)] for i in range(3)]


def _madd(X: list, Y: list) -> list:
    return [[X[r][k] + Y[r][k] for k in range(3)] for r in range(3)]


def _full6(inertia: tuple) -> list:
    A, B, C = inertia
    return [[*A[r], *B[r]] for r in range(3)] + [[*(B[k][r] for k in range(3)), *C[r]]
                                                 for r in range(3)]


def _blocks(M: list) -> tuple:
    return ([row[:3] for row in M[:3]], [row[3:] for row in M[:3]],
            [row[3:] for row in M[3:]])
