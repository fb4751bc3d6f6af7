"""The simulated plant as a function of its physical parameters: a *plant family*.

Robustness studies run one compiled horizon over many plants: the nominal robot, the corners of
an uncertainty set and a Monte Carlo population. A :class:`Plant` says how the dynamics depend
on a parameter vector p (the horizon's input ``p``), which entries are masses, inertias,
lengths, centres of mass, rotor inertias or armatures (:class:`ParameterKind`), where a payload
sits, and gives certified inertia bounds (3.3) for any set of rows p_i. Three kinds:

``symbolic``
    A model with a SymPy parametric form (``model.parametric``): p is ``model.parametric.
    symbols``. Planar arms (:func:`elgain_opt.model.robots.planar_arm`, and
    :func:`elgain_opt.simulate.montecarlo.paper_arm_physical` for the paper's arm) name theirs
    m_i, l_i, c_i, I_i, Jr_i, g0, so their kinds are known; links ``link1`` .. ``linkn`` have
    their frame at joint i with x along the link, and ``tip`` is the end of the last link.
``chain``
    A serial chain (URDF): per body its mass, centre of mass (3), inertia tensor about it (6
    entries), per joint its frame's offset in the parent (3, the "lengths") and armature; the
    dynamics by the CasADi recursions of :class:`~elgain_opt.numeric.recursions.ChainDynamics`
    with these entries as symbols. Links are the URDF's, fixed links included (their frames are
    tracked through the folding, :attr:`elgain_opt.model.chain.Body.frames`).
``fixed``
    A model without parameters (the printed paper model, a model file without parameters): no
    p, nothing to vary.

A payload is a point mass at a point of a link's frame; it is folded into the parameters of
the body that carries the link (mass, centre of mass, inertia by the parallel-axis theorem,
exactly), so the horizon needs no payload input and a scenario is just a row p_i. Relative
ranges act first, the payload is folded in after: a chain's "lengths" are its joints' offsets
in their parents, so a payload site inside a body (a tool frame) keeps its position, while the
``tip`` of a planar arm moves with the last link's length.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
import sympy as sp

from ..errors import ValidationError
from ..model.chain import SerialChain, trace_bound
from ..model.euler_lagrange import EulerLagrangeModel
from ..model.identities import lambdify_numpy
from ..numeric.cache import memoized

__all__ = ["InertiaBounds", "ParameterGroup", "ParameterKind", "PayloadSite", "Plant",
           "PlantFunctions", "PlantKind", "population_inertia_bounds"]


class PlantKind(StrEnum):
    SYMBOLIC = "symbolic"
    CHAIN = "chain"
    FIXED = "fixed"


class ParameterKind(StrEnum):
    """What a physical parameter is (the relative ranges of a spec act per kind)."""

    MASS = "masses"
    INERTIA = "inertias"
    LENGTH = "lengths"
    COM = "com"
    ROTOR = "rotor_inertia"
    ARMATURE = "armature"
    OTHER = "other"


@dataclass(frozen=True)
class ParameterGroup:
    """Entries of p that vary together by one relative factor (an inertia tensor scales as a
    whole, so it stays positive definite; a centre of mass or a joint offset keeps its
    direction)."""

    kind: ParameterKind
    label: str
    columns: tuple[int, ...]


@dataclass(frozen=True)
class PayloadSite:
    """Where a payload sits: the body carrying ``link`` and the point in the body's frame."""

    link: str
    body: int
    position: tuple[float, float, float]
    tip: bool = False  # planar arms: at the end of the last link (moves with its length)


class InertiaBounds(NamedTuple):
    """m_lo I <= M(q; p_i) <= m_hi I for every row and every q in the ranges (3.3)."""

    lo: float
    hi: float
    certified: bool
    method: str


class PlantFunctions(NamedTuple):
    """SX Functions of a plant family; p is the last input of each."""

    M: ca.Function
    C: ca.Function
    g: ca.Function
    forward_dynamics: ca.Function


_PLANAR = re.compile(r"^(m|l|c|I|Jr)(\d+)$")
_PLANAR_KIND = {"m": ParameterKind.MASS, "l": ParameterKind.LENGTH, "c": ParameterKind.COM,
                "I": ParameterKind.INERTIA, "Jr": ParameterKind.ROTOR}
_AXES = "xyz"
_INERTIA = (("xx", 0, 0), ("xy", 0, 1), ("xz", 0, 2), ("yy", 1, 1), ("yz", 1, 2), ("zz", 2, 2))


@dataclass(frozen=True, eq=False)
class Plant:
    """A plant family; build with :meth:`of_model` or :meth:`of_chain`.

    Attributes
    ----------
    model : EulerLagrangeModel
        The nominal model (p = p0), whose coordinates, ranges and name the family shares.
    kind : PlantKind
    parameter_names : tuple of str
    p0 : numpy.ndarray
        The nominal parameter vector.
    groups : tuple of ParameterGroup
        How relative ranges act on p.
    chain : SerialChain or None
        The chain of a ``chain`` family.
    """

    model: EulerLagrangeModel
    kind: PlantKind
    parameter_names: tuple[str, ...]
    p0: np.ndarray
    groups: tuple[ParameterGroup, ...]
    chain: SerialChain | None = None

    # ---- construction -----------------------------------------------------------------
    @classmethod
    def of_model(cls, model: EulerLagrangeModel) -> Plant:
        """The family of a model: symbolic if it has a parametric form, else fixed."""
        if model.parametric is None:
            return cls(model, PlantKind.FIXED, (), np.zeros(0), ())
        names = tuple(s.name for s in model.parametric.symbols)
        p0 = np.array([float(v) for v in model.parametric.values])
        groups = []
        for j, name in enumerate(names):
            m = _PLANAR.match(name) if model.source == "planar_arm" else None
            kind = _PLANAR_KIND[m.group(1)] if m else ParameterKind.OTHER
            groups.append(ParameterGroup(kind, name, (j,)))
        return cls(model, PlantKind.SYMBOLIC, names, p0, tuple(groups))

    @classmethod
    def of_chain(cls, chain: SerialChain, model: EulerLagrangeModel) -> Plant:
        """The family of a serial chain (``model`` is its nominal model)."""
        if model.n != chain.n:
            raise ValidationError("chain", f"{model.n} joints like the model", chain.n)
        names: list[str] = []
        values: list[float] = []
        groups: list[ParameterGroup] = []

        def add(kind: ParameterKind, label: str, entries: list[tuple[str, float]]) -> None:
            start = len(names)
            for nm, v in entries:
                names.append(nm)
                values.append(v)
            groups.append(ParameterGroup(kind, label, tuple(range(start, len(names)))))

        for j, b in zip(chain.joints, chain.bodies, strict=True):
            add(ParameterKind.MASS, f"{b.name}.mass", [(f"{b.name}.mass", float(b.mass))])
            add(ParameterKind.COM, f"{b.name}.com",
                [(f"{b.name}.com_{a}", float(b.com[k])) for k, a in enumerate(_AXES)])
            add(ParameterKind.INERTIA, f"{b.name}.inertia",
                [(f"{b.name}.i{s}", float(b.inertia[r, c])) for s, r, c in _INERTIA])
            add(ParameterKind.LENGTH, f"{j.name}.origin",
                [(f"{j.name}.origin_{a}", float(j.translation[k])) for k, a in enumerate(_AXES)])
            add(ParameterKind.ARMATURE, f"{j.name}.armature",
                [(f"{j.name}.armature", float(j.armature))])
        return cls(model, PlantKind.CHAIN, tuple(names), np.array(values), tuple(groups),
                   chain)

    @property
    def parametric(self) -> bool:
        """Whether the horizon takes p (every kind but ``fixed``)."""
        return self.kind is not PlantKind.FIXED

    @property
    def fingerprint(self) -> str:
        h = hashlib.sha256()
        h.update(self.kind.value.encode())
        h.update(self.model.fingerprint.encode())
        h.update(self.model.parametric_fingerprint.encode())
        if self.chain is not None:
            h.update(self.chain.content_key().encode())
        h.update("\0".join(self.parameter_names).encode())
        return h.hexdigest()

    @property
    def revolute(self) -> tuple[bool, ...]:
        """Per joint: counts of an encoder are per revolution (True) or per metre."""
        if self.chain is not None:
            return tuple(j.revolute for j in self.chain.joints)
        kinds = self.model.joint_kinds
        return tuple(k != "prismatic" for k in kinds) if kinds else (True,) * self.model.n

    def kinds(self) -> set[ParameterKind]:
        return {g.kind for g in self.groups}

    # ---- dynamics -------------------------------------------------------------------------
    def functions(self) -> PlantFunctions:
        """M(q, p), C(q, qd, p), g(q, p), forward_dynamics(q, qd, tau, d, p) (memoized)."""
        return memoized(("plant_functions", self.fingerprint), self._functions)

    def _functions(self) -> PlantFunctions:
        from ..numeric.functions import ldl_solve, numeric_model

        if self.kind is PlantKind.SYMBOLIC:
            fn = numeric_model(self.model, parametric=True).fn
            return PlantFunctions(fn.M, fn.C, fn.g, fn.forward_dynamics)
        if self.kind is PlantKind.FIXED:
            raise ValidationError("plant", "a plant with parameters", "a fixed model")
        from ..numeric.recursions import ChainDynamics

        n = self.model.n
        q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
        tau, d = ca.SX.sym("tau", n), ca.SX.sym("d", n)
        p = ca.SX.sym("p", len(self.p0))
        dyn = ChainDynamics(self.chain, self._symbolic_data(p))
        M, C, g = dyn(q, qd)
        qdd = ldl_solve(M, tau + d - dyn.bias(q, qd))
        opts = {"cse": True}
        return PlantFunctions(
            ca.Function("M", [q, p], [ca.densify(M)], ["q", "p"], ["M"], opts),
            ca.Function("C", [q, qd, p], [ca.densify(C)], ["q", "qd", "p"], ["C"], opts),
            ca.Function("g", [q, p], [ca.densify(g)], ["q", "p"], ["g"], opts),
            ca.Function("forward_dynamics", [q, qd, tau, d, p], [qdd],
                        ["q", "qd", "tau", "d", "p"], ["qdd"], opts))

    def _symbolic_data(self, p: Any) -> list[dict[str, Any]]:
        """The chain's numbers with its parameters as entries of p (SX) or of a row (floats)."""
        data = self.chain._numbers(float)
        k = 0
        for d in data:
            d["mass"] = p[k]
            d["com"] = [p[k + 1 + a] for a in range(3)]
            I_ = [[None] * 3 for _ in range(3)]
            for s, (_, r, c) in enumerate(_INERTIA):
                I_[r][c] = I_[c][r] = p[k + 4 + s]
            d["inertia"] = I_
            d["trans"] = [p[k + 10 + a] for a in range(3)]
            d["armature"] = p[k + 13]
            k += 14
        return data

    # ---- payload --------------------------------------------------------------------------
    def link_names(self) -> tuple[str, ...]:
        """Links a payload can sit on (their frames move with a joint)."""
        if self.chain is not None:
            return self.chain.link_names()
        if self._planar():
            return (*(f"link{i + 1}" for i in range(self.model.n)), "tip")
        return ()

    def _planar(self) -> bool:
        return self.kind is PlantKind.SYMBOLIC and self.model.source == "planar_arm"

    def payload_site(self, link: str | None, offset: Sequence[float],
                     prefix: str = "payload") -> PayloadSite:
        """Validated site of a payload (default: the last link, fixed links included)."""
        names = self.link_names()
        if not names:
            raise ValidationError(f"{prefix}_mass", "a model with links (a URDF or the "
                                  "built-in paper_2dof) to carry a payload",
                                  f"model {self.model.name!r}",
                                  hint="model files have no link frames")
        link = names[-1] if link is None else link
        if link not in names:
            raise ValidationError(f"{prefix}_link", "a link moved by the chain's joints (one "
                                  "of " + ", ".join(names) + ")", link)
        off = np.asarray(offset, dtype=float).reshape(-1)
        if self.chain is not None:
            body, pos = self.chain.payload_site(link, off, f"{prefix}_link")
            return PayloadSite(link, body, tuple(float(v) for v in pos))
        if off[1] != 0:
            raise ValidationError(f"{prefix}_com", "an offset [x, 0, z] (the planar arm keeps "
                                  "centres of mass on the link's line, x along the link)",
                                  off.tolist())
        tip = link == "tip"
        body = self.model.n - 1 if tip else int(link[4:]) - 1
        return PayloadSite(link, body, (float(off[0]), 0.0, float(off[2])), tip)

    def with_payload(self, P: np.ndarray, mass: np.ndarray, site: PayloadSite) -> np.ndarray:
        """Rows of P with a point payload of ``mass[i]`` at ``site`` folded in (exact
        parallel-axis theorem)."""
        P = np.array(P, dtype=float, copy=True)
        mass = np.broadcast_to(np.asarray(mass, dtype=float), (P.shape[0],))
        idx = {nm: j for j, nm in enumerate(self.parameter_names)}
        for i, mp in enumerate(mass):
            if mp == 0:
                continue
            if self.chain is not None:
                self._fold_chain(P[i], mp, site)
            else:
                self._fold_planar(P[i], mp, site, idx)
        return P

    def _fold_chain(self, row: np.ndarray, mp: float, site: PayloadSite) -> None:
        k = 14 * site.body
        m = row[k]
        com = row[k + 1:k + 4].copy()
        I_ = np.zeros((3, 3))
        for s, (_, r, c) in enumerate(_INERTIA):
            I_[r, c] = I_[c, r] = row[k + 4 + s]
        pos = np.array(site.position)
        total = m + mp
        new = (m * com + mp * pos) / total
        for mass_, x in ((m, com - new), (mp, pos - new)):
            I_ += mass_ * (x @ x * np.eye(3) - np.outer(x, x))
        row[k] = total
        row[k + 1:k + 4] = new
        for s, (_, r, c) in enumerate(_INERTIA):
            row[k + 4 + s] = I_[r, c]

    def _fold_planar(self, row: np.ndarray, mp: float, site: PayloadSite,
                     idx: dict[str, int]) -> None:
        b = site.body + 1
        m, c, inertia = row[idx[f"m{b}"]], row[idx[f"c{b}"]], row[idx[f"I{b}"]]
        x = site.position[0] + (row[idx[f"l{b}"]] if site.tip else 0.0)
        total = m + mp
        new = (m * c + mp * x) / total
        row[idx[f"m{b}"]] = total
        row[idx[f"c{b}"]] = new
        row[idx[f"I{b}"]] = inertia + m * (c - new) ** 2 + mp * (x - new) ** 2

    # ---- inertia bounds -------------------------------------------------------------------
    def inertia_bounds(self, P: np.ndarray) -> InertiaBounds:
        """Certified bounds (3.3) containing M(q; p_i) for every row and q in the ranges.

        Symbolic: :func:`population_inertia_bounds`. Chains: per row, M(q) >= diag(armature)
        (the rigid-body part is positive semidefinite) and lambda_max(M) <= the trace bound
        of :func:`elgain_opt.model.chain.trace_bound`; the extremes over the rows.
        """
        P = np.atleast_2d(np.asarray(P, dtype=float))
        if self.kind is PlantKind.SYMBOLIC:
            return InertiaBounds(*population_inertia_bounds(self.model, P))
        if self.kind is PlantKind.FIXED:
            from ..model.properties import inertia_bounds

            lo, hi = inertia_bounds(self.model)
            return InertiaBounds(float(lo.value), float(hi.value),
                                 bool(lo.certified and hi.certified), "the model's bounds")
        strokes = self.chain.strokes()
        lo, hi = math.inf, -math.inf
        for row in P:
            data = self._symbolic_data(row)
            lo = min(lo, min(float(d["armature"]) for d in data))
            hi = max(hi, trace_bound(data, strokes))
        return InertiaBounds(lo, hi, True, f"armature floor and trace bound for each of "
                             f"{len(P)} parameter rows")


def population_inertia_bounds(model: EulerLagrangeModel, P: np.ndarray
                              ) -> tuple[float, float, bool, str]:
    """m_lo, m_hi with m_lo I <= M(q; p_i) <= m_hi I for every row p_i and q in the ranges.

    Returns ``(m_lo, m_hi, certified, method)``. When M is affine in trigonometric atoms of q
    with parameter-dependent coefficients, M(q; p) lies in the convex hull of the vertex
    matrices M0(p) + sum_k phi_k A_k(p) at the corners of the atoms' ranges, so the extreme
    eigenvalues of those vertices bound it (:mod:`elgain_opt.model.bounds`); otherwise the extremes
    over sampled states are returned with ``certified=False``.
    """
    from ..model.bounds import eig_extremes_vertices, interval_function, trig_affine_decomposition

    pf = model.parametric
    syms = list(pf.symbols)
    dec = trig_affine_decomposition(sp.Matrix(pf.M), model.q)
    if dec is not None and len(dec[0]) <= 16:
        atoms, M0, A = dec
        from mpmath import iv

        box = [iv.mpf([float(lo), float(hi)]) for lo, hi in model.ranges_float]
        ranges = []
        for atom in atoms:
            val = interval_function([atom], model.q)(*box)[0]
            ranges.append((float(val.a), float(val.b)))
        f0 = lambdify_numpy(syms, M0)
        fA = [lambdify_numpy(syms, a) for a in A]
        corners = np.array(list(itertools.product(*ranges))) if atoms else np.zeros((1, 0))
        stacks = []
        for p in P:
            m0 = np.asarray(f0(*p), dtype=float)
            ak = np.array([np.asarray(f(*p), dtype=float) for f in fA]).reshape(-1, *m0.shape)
            stacks.append(m0[None] + np.einsum("vk,kij->vij", corners, ak))
        lo, hi = eig_extremes_vertices(np.concatenate(stacks))
        return lo, hi, True, (f"vertices of the atoms ({', '.join(map(str, atoms))}) for each "
                              f"of {len(P)} parameter samples")
    from ..numeric.functions import numeric_model

    nm = numeric_model(model, parametric=True)
    qs = model.sample_states(256, seed=0, include_corners=True)
    lo, hi = math.inf, -math.inf
    for p in P:
        eig = np.linalg.eigvalsh(nm.M(qs, p=p))
        lo, hi = min(lo, float(eig[:, 0].min())), max(hi, float(eig[:, -1].max()))
    return lo, hi, False, "sampled states (not a proof)"
