"""Serial kinematic chains and their Euler-Lagrange terms M(q), C(q, qd), g(q) of (3.1).

A :class:`SerialChain` is what a URDF becomes once fixed (and locked) joints are folded in
(:mod:`elgain_opt.model.urdf`): n joints -- revolute (``continuous`` is a revolute joint without
limits) or prismatic -- each moving one rigid :class:`Body`. Joint i's frame sits at
``rotation, translation`` in body i-1's frame (the base for i = 1) and turns about / slides along
``axis`` (a unit vector of that frame) by q_i; body i's centre of mass and inertia tensor (about
the centre of mass) are given in joint i's frame. Gravity acts along -z of the base.

Three builders of the same terms, for three jobs:

``sympy_terms`` (exact, small n)
    The Jacobian formula M = sum_i m_i Jv_i^T Jv_i + Jw_i^T R_i I_i R_i^T Jw_i and the potential
    V = g0 sum_i m_i z_ci, computed in a polynomial ring over the rationals in c_k = cos q_k,
    s_k = sin q_k (and prismatic q_k), each polynomial reduced modulo s_k^2 + c_k^2 - 1 (a
    Groebner basis, so the result is canonical: sin^2 + cos^2 never survives). C is the
    Christoffel form from dM/dq (property (iv)), g = dV/dq. Exact rationals throughout, so the
    symbolic identity checks of :mod:`elgain_opt.model.properties` and
    :mod:`elgain_opt.model.lyapunov` apply. Its size grows steeply with n; :func:`chain_model` uses
    it for n < LAZY_MIN_JOINTS.
:class:`~elgain_opt.numeric.recursions.ChainDynamics` (CasADi SX, any n; numeric stage)
    Recursive algorithms in body coordinates (composite rigid body, Newton-Euler), used for
    models that carry their chain (``model.chain``) instead of translating SymPy terms.
:func:`reference_terms` (mpmath, any n)
    The Jacobian formula again, in 40-digit arithmetic, with C from high-precision central
    differences of M: an evaluation independent of the recursions, against which generated
    code is verified for chains too large for SymPy.
"""

from __future__ import annotations

import hashlib
import keyword
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import mpmath
import numpy as np
import sympy as sp
from sympy.polys.domains import QQ
from sympy.polys.rings import ring

from ..errors import ValidationError
from .euler_lagrange import EulerLagrangeModel
from .identities import exact_number
from .vec3 import Vec, add, cross, dot, mm, mtv, mv, rotation, scale, sub, transpose

__all__ = [
    "GRAVITY",
    "JOINT_KINDS",
    "LAZY_MIN_JOINTS",
    "Body",
    "Joint",
    "SerialChain",
    "chain_model",
    "combine_inertials",
    "reference_terms",
    "sympy_terms",
    "trace_bound",
]

#: Chains with at least this many joints get SymPy terms only on demand (lazily) and CasADi
#: terms from the recursions; smaller ones are exact SymPy models (issue 8's threshold).
LAZY_MIN_JOINTS = 4
#: Gravitational acceleration along -z of the base [m/s^2] (URDF has no gravity; 9.81 as the
#: paper and planar_arm use).
GRAVITY = sp.Rational(981, 100)
JOINT_KINDS = ("revolute", "continuous", "prismatic")
_SNAP = 1e-15  # rotation entries this close to 0 or +-1 are rounding of exact ones (rpy pi/2)



# --------------------------------------------------------------------------------------------
# Chain description
# --------------------------------------------------------------------------------------------
def _exact_vector(values: Any, size: int, field: str) -> sp.ImmutableMatrix:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ValidationError(field, f"{size} finite numbers", list(np.ravel(values)))
    return sp.ImmutableMatrix([exact_number(float(v)) for v in arr])


def exact_rotation(R: Any, field: str = "rotation") -> sp.ImmutableMatrix:
    """A float rotation matrix as exact rationals, entries within 1e-15 of 0, +-1 snapped.

    URDF origins carry rpy angles such as 1.5707963267948966; cos of that is 6e-17, the rounding
    of an exact 0. Snapping keeps axis-aligned frames exact (and sparse); every other entry is
    the rational of its double (orthogonal to rounding).
    """
    arr = np.asarray(R, dtype=float)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ValidationError(field, "a 3x3 rotation matrix", arr.tolist())
    if np.abs(arr @ arr.T - np.eye(3)).max() > 1e-9 or np.linalg.det(arr) < 0:
        raise ValidationError(field, "a proper rotation (R R^T = I, det R = 1)", arr.tolist())
    out = []
    for v in arr.ravel():
        for target in (0.0, 1.0, -1.0):
            if abs(v - target) <= _SNAP:
                v = target
        out.append(exact_number(float(v)))
    return sp.ImmutableMatrix(3, 3, out)


@dataclass(frozen=True)
class Joint:
    """One joint of a serial chain.

    Attributes
    ----------
    name : str
        Joint name (the URDF's).
    kind : str
        ``"revolute"``, ``"continuous"`` (revolute without limits) or ``"prismatic"``.
    axis : sympy.ImmutableMatrix
        Unit axis (3 x 1) in the joint frame, exact.
    rotation, translation : sympy.ImmutableMatrix
        Pose of the joint frame at q = 0 in the parent body's frame (3 x 3 and 3 x 1), exact.
    lower, upper : sympy.Expr or None
        Joint limits (rad or m); None for continuous joints, whose range is [-pi, pi].
    effort : float
        Effort (torque or force) limit; ``inf`` when the URDF gives none.
    armature : sympy.Rational
        Reflected rotor inertia (or, for a prismatic joint, mass) of the joint's drive, added
        to M's diagonal [kg m^2 or kg]; URDF has no field for it (see :meth:`SerialChain.
        with_armature`).
    """

    name: str
    kind: str
    axis: sp.ImmutableMatrix
    rotation: sp.ImmutableMatrix
    translation: sp.ImmutableMatrix
    lower: sp.Expr | None = None
    upper: sp.Expr | None = None
    effort: float = math.inf
    armature: sp.Expr = sp.S.Zero

    @classmethod
    def create(cls, name: str, kind: str, axis: Sequence[float], *,
               rotation: Any = None, translation: Sequence[float] = (0, 0, 0),
               lower: float | None = None, upper: float | None = None,
               effort: float | None = None) -> Joint:
        """A joint from floats (as parsed from a URDF), validated, stored exactly.

        Raises
        ------
        ValidationError
            Unknown kind, zero axis, bad pose, missing or inverted limits, non-positive effort
            (each naming the joint).
        """
        where = f"joint '{name}'"
        if kind not in JOINT_KINDS:
            raise ValidationError(f"{where}.type", f"one of {', '.join(JOINT_KINDS)}", kind)
        a = np.asarray(axis, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
            raise ValidationError(f"{where}.axis", "a non-zero 3-vector", np.ravel(axis).tolist())
        exact = sp.ImmutableMatrix([exact_number(float(v)) for v in a])
        if (exact.T * exact)[0] != 1:  # normalise in floats; exact when already a unit vector
            exact = _exact_vector(a / np.linalg.norm(a), 3, f"{where}.axis")
        R = exact_rotation(np.eye(3) if rotation is None else rotation, f"{where}.origin")
        p = _exact_vector(translation, 3, f"{where}.origin.xyz")
        lo = hi = None
        if kind != "continuous":
            if lower is None or upper is None:
                raise ValidationError(f"{where}.limit", "lower and upper limits (URDF requires "
                                      f"them for {kind} joints)",
                                      f"lower={lower}, upper={upper}",
                                      hint="use type continuous for an unlimited revolute joint")
            if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
                raise ValidationError(f"{where}.limit", "finite limits with lower < upper",
                                      f"lower={lower}, upper={upper}")
            lo, hi = exact_number(float(lower)), exact_number(float(upper))
        eff = math.inf
        if effort is not None:
            eff = float(effort)
            if not (math.isfinite(eff) and eff > 0):
                raise ValidationError(f"{where}.limit.effort", "a positive effort limit",
                                      effort, hint="omit it if the joint has no known limit")
        return cls(name=name, kind=kind, axis=exact, rotation=R, translation=p, lower=lo,
                   upper=hi, effort=eff)

    @property
    def revolute(self) -> bool:
        """True for revolute and continuous joints."""
        return self.kind != "prismatic"

    @property
    def range(self) -> tuple[sp.Expr, sp.Expr]:
        """(lower, upper); [-pi, pi] for a continuous joint."""
        if self.lower is None or self.upper is None:
            return (-sp.pi, sp.pi)
        return (self.lower, self.upper)


@dataclass(frozen=True)
class Body:
    """The rigid body moved by one joint (its URDF link and everything fixed to it).

    Attributes
    ----------
    name : str
        The child link of the joint.
    mass : sympy.Rational
        Total mass [kg], positive.
    com : sympy.ImmutableMatrix
        Centre of mass (3 x 1) in the joint frame.
    inertia : sympy.ImmutableMatrix
        Inertia tensor about the centre of mass, joint-frame axes (3 x 3, symmetric positive
        definite).
    links : tuple of str
        The URDF links folded into this body.
    frames : tuple of (str, sympy.ImmutableMatrix, sympy.ImmutableMatrix)
        Every URDF link folded into this body, fixed links without mass included (a tool
        frame), with its pose (rotation, origin) in the joint frame: where a fixed link's frame
        ends up once folded, e.g. for a payload (:meth:`SerialChain.with_payload`).
    """

    name: str
    mass: sp.Expr
    com: sp.ImmutableMatrix
    inertia: sp.ImmutableMatrix
    links: tuple[str, ...] = ()
    frames: tuple[tuple[str, sp.ImmutableMatrix, sp.ImmutableMatrix], ...] = ()

    def frame(self, link: str) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix] | None:
        """(rotation, origin) of a folded link's frame in the joint frame (None if absent);
        the body's own link is the joint frame itself."""
        for name, R, p in self.frames:
            if name == link:
                return R, p
        if link == self.name:
            return sp.ImmutableMatrix(sp.eye(3)), sp.ImmutableMatrix(sp.zeros(3, 1))
        return None

    @classmethod
    def create(cls, name: str, mass: float, com: Sequence[float], inertia: Any,
               links: Sequence[str] = ()) -> Body:
        """A body from floats, validated (positive mass, PD inertia), stored exactly."""
        where = f"link '{name}'"
        m = float(mass)
        if not (math.isfinite(m) and m > 0):
            raise ValidationError(f"{where}.mass", "a positive mass [kg]", mass)
        c = _exact_vector(com, 3, f"{where}.inertial.origin")
        I_ = np.asarray(inertia, dtype=float)
        if I_.shape != (3, 3) or not np.all(np.isfinite(I_)):
            raise ValidationError(f"{where}.inertia", "a 3x3 inertia tensor", I_.tolist())
        exact = sp.ImmutableMatrix(3, 3, [exact_number(float(v)) for v in I_.ravel()])
        exact = sp.ImmutableMatrix(3, 3, lambda i, j: exact[min(i, j), max(i, j)])
        return cls(name=name, mass=exact_number(m), com=c, inertia=check_inertia(exact, where),
                   links=tuple(links) or (name,))


def check_inertia(inertia: sp.ImmutableMatrix, where: str) -> sp.ImmutableMatrix:
    """Return a symmetric inertia tensor if positive definite, else raise naming ``where``."""
    eig = np.linalg.eigvalsh(np.array(inertia.tolist(), dtype=float))
    if eig[0] <= 0:
        raise ValidationError(
            f"{where}.inertia", "a positive definite inertia tensor",
            "principal moments " + ", ".join(f"{v:.6g}" for v in eig),
            hint="check ixx..izz and the products of inertia (a point mass needs a small "
                 "positive inertia)",
        )
    return inertia


def combine_inertials(parts: Sequence[tuple[sp.Expr, sp.Matrix, sp.Matrix]]
                      ) -> tuple[sp.Expr, sp.ImmutableMatrix, sp.ImmutableMatrix]:
    """Mass, centre of mass and inertia about it of rigidly joined parts (exact).

    Each part is (mass, com, inertia about its com), all in one frame. The parallel axis theorem
    moves each inertia to the common centre of mass: I = sum_k I_k + m_k (|d_k|^2 E - d_k d_k^T),
    d_k = com_k - com.
    """
    mass = sum((m for m, _, _ in parts), sp.Integer(0))
    if mass == 0:
        raise ValidationError("mass", "a positive total mass", 0)
    com = sum((m * sp.Matrix(c) for m, c, _ in parts), sp.zeros(3, 1)) / mass
    inertia = sp.zeros(3, 3)
    for m, c, I_ in parts:
        d = sp.Matrix(c) - com
        inertia += sp.Matrix(I_) + m * ((d.T * d)[0] * sp.eye(3) - d * d.T)
    return mass, sp.ImmutableMatrix(com), sp.ImmutableMatrix(inertia)


def coordinate_name(name: str, taken: set[str]) -> str:
    """A Python identifier for a joint name (``a-1`` -> ``a_1``), unique among ``taken``."""
    ident = re.sub(r"\W", "_", name) or "q"
    if ident[0].isdigit():
        ident = f"q_{ident}"
    if keyword.iskeyword(ident) or ident.endswith("_dot"):
        ident += "_"
    base, k = ident, 2
    while ident in taken or f"{ident}_dot" in taken:
        ident, k = f"{base}_{k}", k + 1
    taken.update({ident, f"{ident}_dot"})
    return ident


@dataclass(frozen=True)
class SerialChain:
    """A fixed-base serial chain: n joints, each moving one body; gravity along -z.

    Attributes
    ----------
    name : str
        Robot name.
    joints : tuple of Joint
        Joint i moves body i; joint 1's pose is in the base frame.
    bodies : tuple of Body
        One per joint.
    gravity : sympy.Rational
        g0 in V = g0 sum_i m_i z_ci [m/s^2].
    locked : tuple of str
        Joints that were held at zero and folded in (informative).
    """

    name: str
    joints: tuple[Joint, ...]
    bodies: tuple[Body, ...]
    gravity: sp.Expr = GRAVITY
    locked: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.joints:
            raise ValidationError("chain", "at least one movable joint", "none")
        if len(self.joints) != len(self.bodies):
            raise ValidationError("chain.bodies", f"one body per joint ({len(self.joints)})",
                                  f"{len(self.bodies)} bodies")

    @property
    def n(self) -> int:
        """Number of joints (degrees of freedom)."""
        return len(self.joints)

    def coordinates(self) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
        """Joint coordinates named after the joints, and velocities ``<name>_dot``."""
        taken: set[str] = set()
        names = [coordinate_name(j.name, taken) for j in self.joints]
        q = tuple(sp.Symbol(nm, real=True) for nm in names)
        qd = tuple(sp.Symbol(f"{nm}_dot", real=True) for nm in names)
        return q, qd

    @property
    def ranges(self) -> tuple[tuple[sp.Expr, sp.Expr], ...]:
        """Joint ranges (limits; [-pi, pi] for continuous joints)."""
        return tuple(j.range for j in self.joints)

    @property
    def torque_limits(self) -> tuple[float, ...] | None:
        """Effort limits (inf where none is given); None when no joint has one."""
        limits = tuple(j.effort for j in self.joints)
        return None if all(math.isinf(v) for v in limits) else limits

    def content_key(self) -> str:
        """Exact description of the chain (every number as a rational), for caching."""
        parts = [self.name, sp.srepr(self.gravity)]
        for j, b in zip(self.joints, self.bodies, strict=True):
            parts += [j.name, j.kind, sp.srepr(j.axis), sp.srepr(j.rotation),
                      sp.srepr(j.translation), sp.srepr(j.range), repr(j.effort),
                      sp.srepr(j.armature),
                      b.name, sp.srepr(b.mass), sp.srepr(b.com), sp.srepr(b.inertia)]
        return "serial-chain:" + hashlib.sha256("\0".join(parts).encode()).hexdigest()

    def describe(self) -> str:
        """Plain-text table of joints and bodies."""
        lines = [f"serial chain {self.name!r}: {self.n} joints, gravity {float(self.gravity)} "
                 "m/s^2 along -z of the base"]
        for j, b in zip(self.joints, self.bodies, strict=True):
            lo, hi = j.range
            lim = f"[{float(lo):.4g}, {float(hi):.4g}]"
            eff = "no effort limit" if math.isinf(j.effort) else f"effort {j.effort:g}"
            folded = f" (+ {', '.join(b.links[1:])})" if len(b.links) > 1 else ""
            arm = f", armature {float(j.armature):g}" if j.armature else ""
            lines.append(f"  {j.name}: {j.kind}, axis {[float(v) for v in j.axis]}, range {lim},"
                         f" {eff}{arm}; body {b.name}{folded}: m = {float(b.mass):.6g} kg")
        if self.locked:
            lines.append(f"  locked at 0 and folded in: {', '.join(self.locked)}")
        return "\n".join(lines)

    def with_armature(self, armature: Sequence[float] | None) -> SerialChain:
        """The chain with reflected drive inertias on M's diagonal (one per joint, >= 0).

        Real arms carry the rotor inertia times the gear ratio squared on each joint; URDF
        has no field for it. It also gives a certified m_* (see :meth:`inertia_floor`).
        """
        if armature is None:
            return self
        vals = list(np.atleast_1d(np.asarray(armature, dtype=object)))
        if len(vals) == 1:
            vals = vals * self.n
        if len(vals) != self.n:
            raise ValidationError("armature", f"one number or {self.n} numbers (one per joint)",
                                  f"{len(vals)} numbers")
        joints = []
        for i, (j, v) in enumerate(zip(self.joints, vals, strict=True)):
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise ValidationError(f"armature[{i}]", "a number >= 0", v) from None
            if not (math.isfinite(fv) and fv >= 0):
                raise ValidationError(f"armature[{i}]", "a finite number >= 0", v)
            joints.append(replace(j, armature=exact_number(fv)))
        return replace(self, joints=tuple(joints))

    def link_names(self) -> tuple[str, ...]:
        """Every link moved by a joint (fixed links folded into a body included)."""
        out: list[str] = []
        for b in self.bodies:
            out += [b.name, *(name for name, _, _ in b.frames if name != b.name)]
        return tuple(dict.fromkeys(out))

    def payload_site(self, link: str, offset: Sequence[float] = (0.0, 0.0, 0.0),
                     field: str = "payload_link") -> tuple[int, sp.ImmutableMatrix]:
        """(body index, position in that body's joint frame) of the point ``offset`` of
        ``link``'s frame, following fixed links to the body they were folded into."""
        for i, b in enumerate(self.bodies):
            pose = b.frame(link)
            if pose is not None:
                R, p = pose
                off = _exact_vector(offset, 3, field.replace("link", "com"))
                return i, sp.ImmutableMatrix(p + R * off)
        raise ValidationError(field, "a link moved by the chain's joints (one of "
                              + ", ".join(self.link_names()) + ")", link)

    def with_payload(self, mass: float, link: str | None = None,
                     offset: Sequence[float] = (0.0, 0.0, 0.0)) -> SerialChain:
        """The chain carrying a point mass at ``offset`` in ``link``'s frame (exact).

        ``link`` defaults to the chain's last link, fixed links included (a flange or tool
        frame). The mass joins the body the link was folded into (:func:`combine_inertials`;
        a point mass has no inertia of its own).
        """
        m = float(mass)
        if not (math.isfinite(m) and m >= 0):
            raise ValidationError("payload_mass", "a finite mass >= 0 [kg]", mass)
        if m == 0:
            return self
        link = self.link_names()[-1] if link is None else link
        i, pos = self.payload_site(link, offset)
        b = self.bodies[i]
        mass_, com, inertia = combine_inertials([(b.mass, b.com, b.inertia),
                                                 (exact_number(m), pos, sp.zeros(3, 3))])
        body = replace(b, mass=mass_, com=com, inertia=inertia)
        return replace(self, bodies=(*self.bodies[:i], body, *self.bodies[i + 1:]))

    def inertia_floor(self) -> sp.ImmutableMatrix | None:
        """diag(armature), a certified constant lower bound of M(q) (None without armature).

        M(q) - diag(armature) is the rigid-body part sum_i J_i^T G_i J_i >= 0.
        """
        if not any(j.armature for j in self.joints):
            return None
        return sp.ImmutableMatrix(sp.diag(*[j.armature for j in self.joints]))

    def inertia_ceiling(self) -> float:
        """A certified upper bound on lambda_max(M(q)) over the joint ranges: a trace bound.

        lambda_max(M) <= tr(M) = sum_i [m_i sum_{j<=i} |J_v,ij|^2 + sum_{j<=i} a_j^T I_i a_j]
        + sum_j armature_j, where J_v,ij = a_j x (c_i - o_j) for a revolute joint j (so
        |J_v,ij| <= |c_i - o_j|) and a_j for a prismatic one, and a_j^T I_i a_j <=
        lambda_max(I_i) for revolute j. |c_i - o_j| is bounded by the triangle inequality over
        the constant joint offsets, the prismatic strokes (|q_k| <= max(|low|, |high|)) and
        |com_i|. Conservative (up to a factor n) but independent of q.
        """
        return trace_bound(self._numbers(float), self.strokes())

    def strokes(self) -> tuple[float, ...]:
        """max |q_i| over the range of each prismatic joint (0 for revolute joints)."""
        return tuple(0.0 if j.revolute else max(abs(float(j.range[0])), abs(float(j.range[1])))
                     for j in self.joints)

    def _levers(self) -> tuple[np.ndarray, list[float], list[float], list[bool]]:
        """R[k, b] >= |c_b - o_k| (k <= b), masses, lambda_max of the inertias, revolute flags."""
        n = self.n
        trans = [float(np.linalg.norm(np.array(j.translation.tolist(), dtype=float)))
                 for j in self.joints]
        stroke = [0.0 if j.revolute else max(abs(float(j.range[0])), abs(float(j.range[1])))
                  for j in self.joints]
        R = np.zeros((n, n))
        masses, lams = [], []
        for b, body in enumerate(self.bodies):
            com = float(np.linalg.norm(np.array(body.com.tolist(), dtype=float)))
            masses.append(float(body.mass))
            lams.append(float(np.linalg.eigvalsh(np.array(body.inertia.tolist(),
                                                          dtype=float))[-1]))
            for k in range(b + 1):
                R[k, b] = sum(trans[j] + stroke[j] for j in range(k + 1, b + 1)) + com
        return R, masses, lams, [j.revolute for j in self.joints]

    def loop_constants(self):
        """Structural constants c^*, L_M, L_C, L_g and sup|g_i| of the closed-loop certificate.

        Sound for every q (prismatic strokes within their limits), from the chain's numbers
        only (no SymPy terms). With R_kb >= |c_b - o_k| (triangle inequality over the joint
        offsets, strokes and |com_b|, as in :meth:`inertia_ceiling`):

        * the COM velocity column of body b for joint k is a_k x (c_b - o_k) (revolute,
          |.| <= R_kb) or a_k (prismatic, |.| = 1); a derivative of a product of f rotating
          vectors (unit axes, levers, the body's rotation) w.r.t. a joint angle is a sum of f
          such products with one more factor a_j x (.), so the d-th derivative is at most
          f (f + 1) ... (f + d - 1) times the product of the factors' norms;
        * g_k = g0 sum_{b>=k} m_b dz_b/dq_k, so |g_k| <= g0 sum_b m_b |Jv_kb| and
          |dg_k/dq_l| <= g0 sum_b m_b 2 R_max(k,l),b (1 where a prismatic joint enters);
        * M_ij = sum_{b>=max(i,j)} m_b Jv_ib . Jv_jb + a_i^T R_b I_b R_b^T a_j + armature, which
          does not depend on q_k for k <= min(i, j) (a rigid motion of all its vectors); the
          other first (second) derivatives are bounded by the product rule above with
          f = f_i + f_j (two per revolute lever, one per prismatic axis) and f = 4 for the
          rotational term;
        * C_k,ij = (dM_ij/dq_k + dM_ik/dq_j - dM_kj/dq_i) / 2 (Christoffel), so c^* and L_C
          follow from the bounds of dM and d^2 M by the triangle inequality, in the Frobenius
          forms of :class:`elgain_opt.model.properties.LoopConstants`.

        Conservative; the tests check they are never below sampled values.
        """
        from .properties import LoopConstants

        n = self.n
        g0 = float(self.gravity)
        R, masses, lams, rev = self._levers()

        def jv(k: int, b: int) -> float:  # bound on |Jv_kb|
            return 0.0 if k > b else (R[k, b] if rev[k] else 1.0)

        def f(k: int) -> int:
            return 2 if rev[k] else 1

        g_joint = [g0 * sum(masses[b] * jv(k, b) for b in range(k, n)) for k in range(n)]
        G = np.zeros((n, n))
        for k in range(n):
            for l_ in range(n):
                tot = 0.0
                for b in range(max(k, l_), n):
                    if rev[k] and rev[l_]:
                        tot += masses[b] * 2 * R[max(k, l_), b]
                    elif rev[k] or rev[l_]:
                        tot += masses[b]
                G[k, l_] = g0 * tot
        D1 = np.zeros((n, n, n))  # |dM_ij/dq_k|
        D2 = np.zeros((n, n, n, n))  # |d^2 M_ij/dq_l dq_k|
        for i in range(n):
            for j in range(n):
                for b in range(max(i, j), n):
                    ff = f(i) + f(j)
                    lin = masses[b] * jv(i, b) * jv(j, b)
                    rot = lams[b] if (rev[i] and rev[j]) else 0.0
                    for k in range(n):
                        if k <= min(i, j) or k > b or not rev[k]:
                            # invariance, no dependence, or a prismatic joint: below
                            if k > min(i, j) and k <= b and not rev[k]:
                                D1[k, i, j] += masses[b] * ff  # translations: one lever
                            continue
                        D1[k, i, j] += ff * lin + 4 * rot
                        for l_ in range(n):
                            if l_ <= min(i, j) or l_ > b:
                                continue
                            D2[l_, k, i, j] += ff * (ff + 1) * lin + 20 * rot \
                                if rev[l_] else masses[b] * ff * (ff + 1)
        Ck = np.zeros((n, n, n))
        dCk = np.zeros((n, n, n, n))
        for k in range(n):
            for i in range(n):
                for j in range(n):
                    Ck[k, i, j] = (D1[k, i, j] + D1[j, i, k] + D1[i, k, j]) / 2
                    for l_ in range(n):
                        dCk[l_, k, i, j] = (D2[l_, k, i, j] + D2[l_, j, i, k]
                                            + D2[l_, i, k, j]) / 2
        up = 1 + 1e-12
        return LoopConstants(
            c_star=float(np.sqrt(np.sum(Ck ** 2))) * up,
            L_M=float(np.sqrt(np.sum(D1 ** 2))) * up,
            L_C=float(np.sqrt(np.sum(dCk ** 2))) * up,
            L_g=float(np.sqrt(np.sum(G ** 2))) * up,
            g_joint=tuple(v * up for v in g_joint),
            everywhere=all(rev), certified=True,
            method="structural bounds from the chain's masses, levers and inertias "
                   "(SerialChain.loop_constants)")

    # ---- numbers for the builders --------------------------------------------------------
    def _numbers(self, conv: Callable[[sp.Expr], Any]) -> list[dict[str, Any]]:
        """Per joint: its data (and its body's) converted to one scalar type."""
        out = []
        for j, b in zip(self.joints, self.bodies, strict=True):
            out.append({
                "revolute": j.revolute,
                "axis": [conv(v) for v in j.axis],
                "rot": [[conv(j.rotation[r, c]) for c in range(3)] for r in range(3)],
                "trans": [conv(v) for v in j.translation],
                "mass": conv(b.mass),
                "com": [conv(v) for v in b.com],
                "inertia": [[conv(b.inertia[r, c]) for c in range(3)] for r in range(3)],
                "armature": conv(j.armature),
            })
        return out


def trace_bound(data: Sequence[dict[str, Any]], strokes: Sequence[float]) -> float:
    """lambda_max(M(q)) <= tr(M) bounded over the joint ranges, from float chain data.

    ``data`` as :meth:`SerialChain._numbers` gives it (float entries), ``strokes`` as
    :meth:`SerialChain.strokes`; see :meth:`SerialChain.inertia_ceiling` for the argument.
    Monte Carlo populations of chains (varied masses, payload) bound each member with it.
    """
    trans = [float(np.linalg.norm(np.asarray(d["trans"], dtype=float))) for d in data]
    total = sum(float(d["armature"]) for d in data)
    for i, d in enumerate(data):
        m = float(d["mass"])
        com = float(np.linalg.norm(np.asarray(d["com"], dtype=float)))
        lam = float(np.linalg.eigvalsh(np.asarray(d["inertia"], dtype=float))[-1])
        for j in range(i + 1):
            if data[j]["revolute"]:
                r = sum(trans[k] + strokes[k] for k in range(j + 1, i + 1)) + com
                total += m * r * r + lam
            else:
                total += m
    return total * (1 + 1e-12)


# --------------------------------------------------------------------------------------------
# The Jacobian formula (SymPy ring and mpmath share it)
# --------------------------------------------------------------------------------------------
def _kinematics(data: list[dict[str, Any]], motion: Sequence[Any], zero: Any, one: Any
                ) -> tuple[list[Vec], list[Vec], list[Vec], list[Any]]:
    """World-frame joint axes z_j, joint origins o_j, centres of mass c_i and body rotations
    R_i. ``motion[i]`` is (c_i, s_i) for a revolute joint and q_i for a prismatic one."""
    R = [[one if r == c else zero for c in range(3)] for r in range(3)]
    p = [zero, zero, zero]
    axes, origins, coms, rotations = [], [], [], []
    for d, mo in zip(data, motion, strict=True):
        R0 = mm(R, d["rot"])
        o = add(p, mv(R, d["trans"]))
        z = mv(R0, d["axis"])
        if d["revolute"]:
            R, p = mm(R0, rotation(d["axis"], mo[0], mo[1])), o
        else:
            R, p = R0, add(o, scale(mo, z))
        axes.append(z)
        origins.append(o)
        coms.append(add(p, mv(R, d["com"])))
        rotations.append(R)
    return axes, origins, coms, rotations


def add_body_inertia(M: list, mass: Any, Jv: list, Jw: list, IJw: list,
                     dot: Callable[[Any, Any], Any]) -> None:
    """Add one body's m Jv^T Jv + Jw^T I Jw to the upper triangle of M, in place.

    ``Jw[j]`` is None for a prismatic joint; ``IJw[k]`` = I Jw[k] in world axes. The arithmetic
    is whatever ``dot`` and the entries support (SymPy here; :mod:`elgain_opt.model.chain_bounds`
    evaluates the same sums on stacked Taylor models, all bodies and joint pairs at once).
    """
    for j in range(len(Jv)):
        for k in range(j, len(Jv)):
            e = mass * dot(Jv[j], Jv[k])
            if Jw[j] is not None and Jw[k] is not None:
                e = e + dot(Jw[j], IJw[k])
            M[j][k] = M[j][k] + e


def _body_jacobians(data: list[dict[str, Any]], kin: tuple, i: int
                    ) -> tuple[list[Vec], list[Vec | None]]:
    """Columns j <= i of body i's linear (at its centre of mass) and angular Jacobians."""
    axes, origins, coms, _ = kin
    Jv, Jw = [], []
    for j in range(i + 1):
        if data[j]["revolute"]:
            Jv.append(cross(axes[j], sub(coms[i], origins[j])))
            Jw.append(axes[j])
        else:
            Jv.append(axes[j])
            Jw.append(None)
    return Jv, Jw


def _jacobian_formula(data: list[dict[str, Any]], motion: Sequence[Any], g0: Any,
                      zero: Any, one: Any) -> tuple[list[list[Any]], Any]:
    """M (n x n lists) and V from world-frame kinematics and body Jacobians:
    M = sum_i m_i Jv_i^T Jv_i + Jw_i^T R_i I_i R_i^T Jw_i, V = g0 sum_i m_i z_ci."""
    n = len(data)
    kin = _kinematics(data, motion, zero, one)
    coms = kin[2]
    inertias = [mm(mm(R, d["inertia"]), transpose(R)) for R, d in zip(kin[3], data, strict=True)]
    M = [[zero] * n for _ in range(n)]
    V = zero
    for i, d in enumerate(data):
        Jv, Jw = _body_jacobians(data, kin, i)
        IJw = [None if w is None else mv(inertias[i], w) for w in Jw]
        add_body_inertia(M, d["mass"], Jv, Jw, IJw, dot)
        V = V + g0 * d["mass"] * coms[i][2]
    for j in range(n):
        for k in range(j):
            M[j][k] = M[k][j]
    return M, V


def _momentum(data: list[dict[str, Any]], kin: tuple, qd: Sequence[Any], zero: Any
              ) -> list[Any]:
    """M(q) qd of the Jacobian formula (armature left out) without forming M.

    (M qd)_j = sum_{i >= j} m_i Jv_ij . v_i + Jw_ij . I_i w_i with v_i = Jv_i qd, w_i = Jw_i qd
    (world frame, I_i = R_i I R_i^T). For a revolute j, Jv_ij = z_j x (c_i - o_j) and
    Jw_ij = z_j, so the sum is z_j . (L_j - o_j x P_j) with L_j = sum_{i >= j} (m_i c_i x v_i +
    I_i w_i) and P_j = sum_{i >= j} m_i v_i (the momenta of the bodies beyond joint j); for a
    prismatic j it is z_j . P_j. With v_i = w_i x c_i - s_i, s_i = sum_{j <= i} qd_j z_j x o_j
    (revolute) or -qd_j z_j (prismatic), the whole vector costs n steps where M costs n^3.
    ``kin`` is :func:`_kinematics` at q.
    """
    axes, origins, coms, rotations = kin
    n = len(data)
    w, s = [zero] * 3, [zero] * 3
    ws, vs = [], []
    for j in range(n):
        if data[j]["revolute"]:
            w = add(w, scale(qd[j], axes[j]))
            s = add(s, scale(qd[j], cross(axes[j], origins[j])))
        else:
            s = sub(s, scale(qd[j], axes[j]))
        ws.append(w)
        vs.append(sub(cross(w, coms[j]), s))
    out = [zero] * n
    L, P = [zero] * 3, [zero] * 3
    for j in range(n - 1, -1, -1):
        d, R = data[j], rotations[j]
        m, v = d["mass"], vs[j]
        Iw = mv(R, mv(d["inertia"], mtv(R, ws[j])))
        L = add(L, add(scale(m, cross(coms[j], v)), Iw))
        P = add(P, scale(m, v))
        if d["revolute"]:
            out[j] = dot(axes[j], sub(L, cross(origins[j], P)))
        else:
            out[j] = dot(axes[j], P)
    return out


# --------------------------------------------------------------------------------------------
# Exact SymPy terms
# --------------------------------------------------------------------------------------------
def sympy_terms(chain: SerialChain
                ) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix, sp.ImmutableMatrix, sp.Expr]:
    """Exact M, Christoffel C, g and V of a chain, as trigonometric polynomials.

    Computed in the polynomial ring QQ[s_1, c_1, ...] (prismatic joints: their coordinate),
    every product reduced modulo s_k^2 + c_k^2 - 1, then mapped to sin q_k, cos q_k. The cost
    grows quickly with the number of joints (see benchmarks/bench_urdf.py); for chains of
    LAZY_MIN_JOINTS or more joints :func:`chain_model` builds these only on demand.
    """
    q, qd = chain.coordinates()
    names = []
    for j, qi in zip(chain.joints, q, strict=True):
        names += [f"s_{qi.name}", f"c_{qi.name}"] if j.revolute else [f"d_{qi.name}"]
    Rg, *gens = ring(names, QQ)
    motion, ideal, images, derivs = [], [], [], []
    it = iter(gens)
    for j, qi in zip(chain.joints, q, strict=True):
        if j.revolute:
            s, c = next(it), next(it)
            motion.append((c, s))
            ideal.append(s**2 + c**2 - 1)
            images += [sp.sin(qi), sp.cos(qi)]
            # d/dq of a polynomial in (s, c): ds/dq = c, dc/dq = -s
            derivs.append(lambda P, s=s, c=c: c * P.diff(s) - s * P.diff(c))
        else:
            d = next(it)
            motion.append(d)
            images.append(qi)
            derivs.append(lambda P, d=d: P.diff(d))

    def red(P):
        return P.rem(ideal) if ideal else P

    data = chain._numbers(lambda v: Rg(QQ.convert(v)))
    M, V = _jacobian_formula(data, motion, Rg(QQ.convert(chain.gravity)), Rg(0), Rg(1))
    n = chain.n
    M = [[red(e) for e in row] for row in M]
    V = red(V)
    dM = [[[red(derivs[k](M[i][j])) for j in range(n)] for i in range(n)] for k in range(n)]

    def expr(P) -> sp.Expr:
        return P.as_expr(*images)

    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sp.Add(*[expr((dM[i][k][j] + dM[j][k][i] - dM[k][i][j]) / 2) * qd[i]
                               for i in range(n)])
    g = sp.ImmutableMatrix([expr(red(derivs[k](V))) for k in range(n)])
    arm = [j.armature for j in chain.joints]
    Mx = sp.ImmutableMatrix(n, n, lambda i, j: expr(M[i][j]) + (arm[i] if i == j else 0))
    return Mx, sp.ImmutableMatrix(C), g, expr(V)


# --------------------------------------------------------------------------------------------
# Independent high-precision reference (mpmath)
# --------------------------------------------------------------------------------------------
def reference_terms(chain: SerialChain, q: Sequence[float], qd: Sequence[float],
                    dps: int = 40):
    """M, C, g at one state in ``dps``-digit arithmetic (mpmath matrices).

    The Jacobian formula (not the recursions used for the CasADi terms) for M. C is the
    Christoffel form C = (Mdot + J - J^T) / 2, with Mdot = sum_i dM/dq_i qd_i and
    J_kj = d(M qd)_k/dq_j (C_kj = 1/2 sum_i (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i, M
    symmetric), and g = dV/dq, all by central differences with step 10^-(dps+5) computed at
    2 dps + 20 digits, whose error (~10^-2(dps+5)) is far below 10^-dps. The differences are
    taken of the momenta M u of the same formula (:func:`_momentum`, n steps each): column j
    of Mdot from M e_j at q +- h qd, column j of J from M qd at q +- h e_j (where V is
    differenced too), so C and g cost O(n^2) where M costs O(n^3).
    """
    n = chain.n
    work = 2 * dps + 20
    with mpmath.workdps(work):
        data = chain._numbers(lambda v: mpmath.mpf(sp.Rational(v).p)
                              / mpmath.mpf(sp.Rational(v).q))
        g0 = mpmath.mpf(chain.gravity.p) / chain.gravity.q
        zero, one = mpmath.mpf(0), mpmath.mpf(1)
        qv = [mpmath.mpf(float(v)) for v in q]
        vv = [mpmath.mpf(float(v)) for v in qd]
        unit = [[one if i == j else zero for i in range(n)] for j in range(n)]

        def kinematics(qs):
            motion = [(mpmath.cos(x), mpmath.sin(x)) if d["revolute"] else x
                      for d, x in zip(data, qs, strict=True)]
            return _kinematics(data, motion, zero, one), motion

        def potential(kin):
            return sum((g0 * d["mass"] * c[2] for d, c in zip(data, kin[2], strict=True)), zero)

        h = mpmath.mpf(10) ** (-(dps + 5))
        M, _ = _jacobian_formula(data, kinematics(qv)[1], g0, zero, one)
        M = [[M[i][j] + (data[i]["armature"] if i == j else 0) for j in range(n)]
             for i in range(n)]
        up = kinematics([x + h * v for x, v in zip(qv, vv, strict=True)])[0]
        dn = kinematics([x - h * v for x, v in zip(qv, vv, strict=True)])[0]
        Mdot = [[zero] * n for _ in range(n)]
        for j in range(n):
            pu, pd = _momentum(data, up, unit[j], zero), _momentum(data, dn, unit[j], zero)
            for i in range(n):
                Mdot[i][j] = (pu[i] - pd[i]) / (2 * h)
        J = [[zero] * n for _ in range(n)]
        g = []
        for k in range(n):
            up = kinematics([x + h * unit[k][i] for i, x in enumerate(qv)])[0]
            dn = kinematics([x - h * unit[k][i] for i, x in enumerate(qv)])[0]
            pu, pd = _momentum(data, up, vv, zero), _momentum(data, dn, vv, zero)
            for i in range(n):
                J[i][k] = (pu[i] - pd[i]) / (2 * h)
            g.append((potential(up) - potential(dn)) / (2 * h))
        C = [[(Mdot[k][j] + J[k][j] - J[j][k]) / 2 for j in range(n)] for k in range(n)]
    with mpmath.workdps(dps):
        return (mpmath.matrix(M) * 1, mpmath.matrix(C) * 1, mpmath.matrix(g) * 1)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
def chain_model(chain: SerialChain, *, source: str = "", description: str = "",
                lazy: bool | None = None) -> EulerLagrangeModel:
    """The :class:`~elgain_opt.model.EulerLagrangeModel` of a serial chain.

    Parameters
    ----------
    chain : SerialChain
    source, description : str
        Stored on the model.
    lazy : bool, optional
        Default: ``chain.n >= LAZY_MIN_JOINTS``. Lazy models carry the chain (the numeric
        stage builds their terms by the recursions of
        :class:`~elgain_opt.numeric.recursions.ChainDynamics`) and build their (large) SymPy terms
        only when ``model.M``, ``model.C`` or ``model.g`` is first read; otherwise the model is
        built from the exact SymPy terms (like every other SymPy model).

    Notes
    -----
    Coordinates are named after the joints (``<name>``, velocities ``<name>_dot``); ranges
    are the joint limits ([-pi, pi] for continuous joints); ``torque_limits`` are the effort
    limits (inf where a joint has none), which specs take as default torque limits.

    M is positive definite for every q (property (ii)) because every body has a positive mass
    and a positive definite inertia (:class:`Body` enforces both): M = sum_i J_i^T G_i J_i with
    G_i > 0 the spatial inertia of body i, and J_i qd = 0 for all i forces qd = 0 joint by joint
    from the base (body i's twist is its parent's plus S_i qd_i with S_i != 0).
    """
    q, qd = chain.coordinates()
    lazy = chain.n >= LAZY_MIN_JOINTS if lazy is None else lazy
    desc = description or chain.describe()
    common = {"name": chain.name, "torque_limits": chain.torque_limits, "source": source,
              "description": desc, "inertia_floor": chain.inertia_floor(),
              "inertia_ceiling": chain.inertia_ceiling(),
              "joint_kinds": tuple(j.kind for j in chain.joints)}
    if not lazy:
        M, C, g, V = sympy_terms(chain)
        return EulerLagrangeModel.from_matrices(M, C, g, q, qd, ranges=list(chain.ranges),
                                                potential=V, **common)

    def build() -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix, sp.ImmutableMatrix]:
        M, C, g, _ = sympy_terms(chain)
        return M, C, g

    return EulerLagrangeModel.from_lazy_terms(
        q, qd, sympy_terms=build, chain=chain, content_key=chain.content_key(),
        ranges=list(chain.ranges), **common)
