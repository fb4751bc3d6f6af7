"""A long chain's dynamics as MX Functions that call one small SX Function per joint step.

:class:`~elgain_opt.numeric.recursions.ChainDynamics` unrolls the recursions into one SX graph
with the chain's numbers folded in. That is the fastest code for a few joints, but the graphs
grow with n^2 (M) to n^3 (C) and compilers take time superlinear in a function's size: a
20-joint chain's sources were 2 MB and took minutes of gcc -O2, most of it in register
allocation of a few huge functions.

Here every step of the recursions (one joint's transform, one composite-inertia update, one
step of an M column, one Newton-Euler step out and in) is an SX Function of the joint's data
(:func:`_joint_vector`, 59 numbers) and of the state handed from joint to joint, built from the
same per-joint functions of :mod:`elgain_opt.numeric.recursions`. The dynamics are MX Functions
that call those steps once per joint with that joint's numbers as constants: the generated C is
a handful of small functions and a sequence of calls, its size and compile time are nearly
independent of n, and its calls run as fast as the unrolled code for long chains (which
outgrows the instruction cache). M is assembled column by column (n (n - 1) / 2 steps), forward
dynamics is the articulated-body algorithm in world coordinates (4 n steps,
:meth:`ChainDynamics.forward_dynamics`),
C is 1/2 d(C qd)/d qd (:meth:`ChainDynamics.coriolis`) column by column, with one SX tangent
step of the outward Newton-Euler pass.

The Functions have the names, inputs and outputs of :class:`NumericModel`'s and compute the
same quantities; code generation verifies them, as every generated function, against the
chain's independent 40-digit reference (:func:`elgain_opt.model.chain.reference_terms`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from ..model.chain import SerialChain
from .recursions import (
    aba_acc,
    aba_in,
    aba_out,
    column_start,
    column_step,
    composite,
    composite_to_parent,
    joint_transform,
    newton_euler_in,
    newton_euler_out,
    rotation_terms,
    world_inertia,
    world_joint,
)

__all__ = ["LOOP_MIN_JOINTS", "ChainLoops"]

#: Chains with at least this many joints are code-generated as loops of joint steps: below,
#: the unrolled graphs are small and faster (7 joints: 250 ns per forward dynamics).
LOOP_MIN_JOINTS = 10
#: One joint's numbers: axis 3, rot 9, trans 3, mass 1, com 3, inertia 9, armature 1, and the
#: rotation terms P, Q, W (9 each) and ra (3) of recursions.rotation_terms.
_DATA = 59


def _joint_vector(d: dict) -> list[float]:
    """One joint's numbers in the layout of :func:`_symbolic_joint` (matrices row-major)."""
    d = rotation_terms(d)
    flat = [v for key in ("rot", "inertia", "P", "Q", "W") for row in d[key] for v in row]
    return [*d["axis"], *flat[:9], *d["trans"], d["mass"], *d["com"], *flat[9:18],
            d["armature"], *flat[18:], *d["ra"]]


def _symbolic_joint(v: ca.SX, revolute: bool) -> dict:
    def mat(k: int) -> list:
        return [[v[k + 3 * r + c] for c in range(3)] for r in range(3)]

    return {"revolute": revolute, "axis": [v[0], v[1], v[2]], "rot": mat(3),
            "trans": [v[12], v[13], v[14]], "mass": v[15], "com": [v[16], v[17], v[18]],
            "inertia": mat(19), "armature": v[28], "P": mat(29), "Q": mat(38), "W": mat(47),
            "ra": [v[56], v[57], v[58]]}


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
        self._steps: dict[tuple[str, bool], ca.Function] = {}

    # ---- the step Functions (one per kind of step and kind of joint) ----------------------
    def _step(self, name: str, revolute: bool) -> ca.Function:
        key = (name, revolute)
        if key in self._steps:
            return self._steps[key]
        v = v_data = ca.SX.sym("joint", _DATA)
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
        elif name == "world_joint":
            R, o, q = ca.SX.sym("R", 9), ca.SX.sym("o", 3), ca.SX.sym("q")
            Rw, ow, z = world_joint(d, _mat(R), _vec(o, 0), q)
            ins = [v_data, R, o, q]
            outs = [_flat(Rw), ca.vertcat(*ow), ca.vertcat(*z, *[a - b for a, b in
                                                                 zip(ow, _vec(o, 0),
                                                                     strict=True)]),
                    _pack_inertia(world_inertia(d, Rw))]
        elif name == "aba_out":
            zr, wv, qd = ca.SX.sym("zr", 6), ca.SX.sym("wv", 6), ca.SX.sym("qd")
            S, (w, vl), (cw, cv) = aba_out(d, _vec(zr, 0), _vec(zr, 3), _vec(wv, 0),
                                           _vec(wv, 3), qd)
            ins = [v_data, zr, wv, qd]
            outs = [ca.vertcat(*S[0], *S[1]), ca.vertcat(*w, *vl), ca.vertcat(*cw, *cv)]
        elif name == "aba_in":
            Ib, S, wv, c, zr = (ca.SX.sym(x, k) for x, k in (("Ib", 21), ("S", 6), ("wv", 6),
                                                              ("c", 6), ("zr", 6)))
            tau, inertia, bias = ca.SX.sym("tau"), ca.SX.sym("inertia", 21), ca.SX.sym("bias", 6)
            U, D, u, I2, b2 = aba_in(d, _unpack_inertia(Ib), _pair(S), _vec(wv, 0), _vec(wv, 3),
                                     _pair(c), _vec(zr, 3), tau, _unpack_inertia(inertia),
                                     _pair(bias))
            ins = [v_data, Ib, S, wv, c, zr, tau, inertia, bias]
            outs = [ca.vertcat(*U[0], *U[1]), ca.vertcat(D, u), _pack_inertia(I2),
                    ca.vertcat(*b2[0], *b2[1])]
        elif name == "aba_acc":
            acc, c, S, zr, U, Du = (ca.SX.sym(x, k) for x, k in (("acc", 6), ("c", 6), ("S", 6),
                                                                   ("zr", 6), ("U", 6),
                                                                   ("Du", 2)))
            (aw, av), qdd = aba_acc(_pair(acc), _pair(c), _pair(S), _vec(zr, 3), _pair(U),
                                    Du[0], Du[1])
            ins, outs = [v_data, acc, c, S, zr, U, Du], [ca.vertcat(*aw, *av), qdd]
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

    def forward_dynamics(self, q: Any, qd: Any, tau: Any) -> ca.MX:
        """qdd by the articulated-body algorithm in world axes (as
        ChainDynamics.forward_dynamics): 4 n steps, where M and its factorisation take
        n^2 / 2 steps and n^3 / 6 operations."""
        n = self.n
        R, o = ca.MX(ca.DM([1, 0, 0, 0, 1, 0, 0, 0, 1])), ca.MX(ca.DM.zeros(3))
        wv, out = ca.MX(ca.DM.zeros(6)), []
        for i in range(n):
            R, o, zr, Ib = self._call("world_joint", i, R, o, q[i])
            S, wv, c = self._call("aba_out", i, zr, wv, qd[i])
            out.append((Ib, S, wv, c, zr))
        inertia, bias = ca.MX(ca.DM.zeros(21)), ca.MX(ca.DM.zeros(6))
        passed: list[Any] = [None] * n
        for i in range(n - 1, -1, -1):
            U, Du, inertia, bias = self._call("aba_in", i, *out[i], tau[i], inertia, bias)
            passed[i] = (U, Du)
        acc = ca.MX(ca.DM([0, 0, 0, 0, 0, self._g0]))
        qdd = []
        for i in range(n):
            Ib, S, wv, c, zr = out[i]
            acc, qi = self._call("aba_acc", i, acc, c, S, zr, *passed[i])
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
