"""Symbolic Euler-Lagrange models M(q) qdd + C(q, qd) qd + g(q) = tau + d  (paper, (3.1)).

:class:`EulerLagrangeModel` holds the exact SymPy terms of a robot and is immutable once built.
It is built in one step from a Lagrangian, from kinetic and potential energy, or from explicit
matrices; model files and built-in robots go through the same constructors
(:mod:`elgain_opt.model.modelfile`, :mod:`elgain_opt.model.robots`).

C is always the Christoffel form (first kind) when derived here, so that Mdot = C + C^T
(property (iv) of Section 3), which the Lyapunov argument of Theorem 1 uses in (4.16).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from ..errors import Problems, ValidationError
from .backend import numeric_backend
from .identities import exact_diff, exact_number, lambdify_numpy, prove_zero
from .properties import check as properties_check

if TYPE_CHECKING:  # pragma: no cover
    from .chain import SerialChain
    from .properties import PropertyReport

__all__ = [
    "EulerLagrangeModel",
    "ParametricForm",
    "christoffel_matrix",
    "mass_matrix_from_kinetic",
    "mdot",
]

Ranges = Mapping[str, Sequence[Any]] | Sequence[Sequence[Any]] | None
ParameterValues = Mapping[Any, Any] | None


# --------------------------------------------------------------------------------------------
# Derivations
# --------------------------------------------------------------------------------------------
def mass_matrix_from_kinetic(kinetic: sp.Expr, qd: Sequence[sp.Symbol]) -> sp.ImmutableMatrix:
    """M = d^2 T / d qd^2 for a kinetic energy T that is a quadratic form in qd.

    Raises
    ------
    ValidationError
        If T is not a homogeneous quadratic polynomial in the velocities (then the Hessian
        would depend on qd, or T would have linear/constant terms that (3.1) has no place for).
    """
    kinetic = sp.expand(sp.sympify(kinetic))
    try:
        poly = sp.Poly(kinetic, *qd)
    except sp.PolynomialError as exc:
        raise ValidationError(
            "kinetic", "an energy quadratic in the velocities (1/2 qd^T M(q) qd)",
            str(kinetic), hint=f"it is not polynomial in {', '.join(map(str, qd))}",
        ) from exc
    for monom, coeff in poly.terms():
        if sum(monom) != 2:
            term = coeff * sp.prod(v**k for v, k in zip(qd, monom, strict=True))
            raise ValidationError(
                "kinetic", "an energy quadratic in the velocities (1/2 qd^T M(q) qd)",
                str(kinetic),
                hint=f"term {term} has degree {sum(monom)} in the velocities, so "
                     "d^2T/dqd^2 depends on qd or T is not a quadratic form",
            )
    n = len(qd)
    rows = [[sp.Integer(0)] * n for _ in range(n)]
    for monom, coeff in poly.terms():
        idx = [i for i, k in enumerate(monom) for _ in range(k)]
        i, j = idx
        if i == j:
            rows[i][i] += 2 * coeff
        else:
            rows[i][j] += coeff
            rows[j][i] += coeff
    return sp.ImmutableMatrix(rows)


def christoffel_matrix(M: sp.Matrix, q: Sequence[sp.Symbol],
                       qd: Sequence[sp.Symbol]) -> sp.ImmutableMatrix:
    """Coriolis matrix from the Christoffel symbols of the first kind.

    C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i, which makes
    Mdot - 2C skew-symmetric, i.e. Mdot = C + C^T (property (iv)).
    """
    n = len(q)
    # entrywise diff: Matrix.diff goes through SymPy's slower array-derivative machinery
    dM = [M.applyfunc(lambda e, qi=qi: sp.diff(e, qi)) for qi in q]
    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sp.expand(sum(
                sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i]
                for i in range(n)
            ))
    return sp.ImmutableMatrix(C)


def mdot(M: sp.Matrix, q: Sequence[sp.Symbol], qd: Sequence[sp.Symbol]) -> sp.ImmutableMatrix:
    """Mdot = sum_k dM/dq_k qd_k along a trajectory."""
    return sp.ImmutableMatrix(M.applyfunc(
        lambda e: sp.expand(sum(sp.diff(e, qk) * vk for qk, vk in zip(q, qd, strict=True)))))


# --------------------------------------------------------------------------------------------
# Input normalisation (validate at the boundary)
# --------------------------------------------------------------------------------------------
def _symbols(values: Iterable[Any], field_name: str) -> tuple[sp.Symbol, ...]:
    out = []
    problems = Problems()
    for i, v in enumerate(values):
        if isinstance(v, str):
            if not v.isidentifier():
                problems.add(f"{field_name}[{i}]", "a valid identifier", v)
                continue
            v = sp.Symbol(v, real=True)
        if not isinstance(v, sp.Symbol):
            problems.add(f"{field_name}[{i}]", "a SymPy Symbol or a name", v)
            continue
        out.append(v)
    problems.raise_if_any()
    if not out:
        raise ValidationError(field_name, "at least one symbol", list(values))
    names = [s.name for s in out]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise ValidationError(f"{field_name}[{i}]", "each symbol listed once",
                                  name, hint=f"'{name}' is listed twice")
    return tuple(out)


def _unify(expr: Any, table: Mapping[str, sp.Symbol]) -> sp.Expr:
    """Sympify and replace symbols by the model's own (same name, any assumptions)."""
    expr = sp.sympify(expr)
    mapping = {s: table[s.name] for s in expr.free_symbols
               if s.name in table and s is not table[s.name]}
    return expr.xreplace(mapping) if mapping else expr


def _parameters(parameters: ParameterValues) -> tuple[tuple[sp.Symbol, sp.Expr], ...]:
    if parameters is None:
        return ()
    if not isinstance(parameters, Mapping):
        raise ValidationError("parameters", "a mapping of parameter name to number",
                              type(parameters).__name__)
    out = []
    problems = Problems()
    for key, value in parameters.items():
        name = key.name if isinstance(key, sp.Symbol) else str(key)
        if isinstance(value, bool) or not isinstance(value, (int, float, sp.Number)):
            problems.add(f"parameters.{name}", "a real number", value)
            continue
        if not np.isfinite(float(value)):
            problems.add(f"parameters.{name}", "a finite real number", value)
            continue
        out.append((sp.Symbol(name, real=True), exact_number(value)))
    problems.raise_if_any()
    return tuple(out)


def _ranges(ranges: Ranges, q: Sequence[sp.Symbol]) -> tuple[tuple[sp.Expr, sp.Expr], ...]:
    default = (-sp.pi, sp.pi)
    names = [s.name for s in q]
    if ranges is None:
        return tuple(default for _ in q)
    if isinstance(ranges, Mapping):
        unknown = [k for k in ranges if str(k) not in names]
        if unknown:
            raise ValidationError("ranges", f"keys among the coordinates {names}",
                                  unknown[0])
        items = [ranges.get(n, ranges.get(s, default)) for n, s in zip(names, q, strict=True)]
    else:
        items = list(ranges)
        if len(items) != len(q):
            raise ValidationError("ranges", f"{len(q)} [low, high] pairs", f"{len(items)} pairs")
    out = []
    problems = Problems()
    for name, item in zip(names, items, strict=True):
        try:
            lo, hi = (sp.sympify(v) for v in item)
            flo, fhi = float(lo), float(hi)
        except (TypeError, ValueError, sp.SympifyError):
            problems.add(f"ranges.{name}", "a pair [low, high] of numbers", item)
            continue
        if not (np.isfinite(flo) and np.isfinite(fhi) and flo < fhi):
            problems.add(f"ranges.{name}", "finite numbers with low < high", list(item))
            continue
        out.append((exact_number(lo) if not isinstance(lo, sp.Basic) else lo,
                    exact_number(hi) if not isinstance(hi, sp.Basic) else hi))
    problems.raise_if_any()
    return tuple(out)


def _square(M: Any, n: int, name: str) -> sp.ImmutableMatrix:
    try:
        mat = sp.ImmutableMatrix(M)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"a {n}x{n} matrix", type(M).__name__) from exc
    if mat.shape != (n, n):
        raise ValidationError(name, f"a {n}x{n} matrix (n = number of coordinates)",
                              f"shape {mat.shape[0]}x{mat.shape[1]}")
    return mat


def _vector(g: Any, n: int, name: str) -> sp.ImmutableMatrix:
    try:
        vec = sp.ImmutableMatrix(g)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"a vector of length {n}", type(g).__name__) from exc
    if vec.shape == (1, n):
        vec = vec.T
    if vec.shape != (n, 1):
        raise ValidationError(name, f"a vector of length {n} (n = number of coordinates)",
                              f"shape {vec.shape[0]}x{vec.shape[1]}")
    return vec


def _content_repr(part: Any) -> str:
    """``srepr`` of ``part`` with the operands of each sum and product in SymPy's stored order.

    What the fingerprints hash. SymPy stores the operands of ``Add`` and ``Mul`` in a
    canonical order (sorted by ``Basic.compare``, which compares classes, names and values,
    never hashes), and two expressions are equal exactly when their stored operands are, so
    this string identifies the content as ``srepr`` does and is the same in every process.
    ``srepr``'s default instead sorts every sum's terms for printing (``as_ordered_terms``),
    which was 0.3-0.8 s of a 7-link planar arm's first certificate.
    """
    return sp.srepr(part, order="none")


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParametricForm:
    """M, C, g (and V) with the physical parameters kept as symbols.

    Monte Carlo studies and the numeric layer use it to vary masses, lengths, ... without
    re-deriving the model.
    """

    symbols: tuple[sp.Symbol, ...]
    values: tuple[sp.Expr, ...]
    M: sp.ImmutableMatrix
    C: sp.ImmutableMatrix
    g: sp.ImmutableMatrix
    potential: sp.Expr | None = None
    inertia_floor: sp.ImmutableMatrix | None = None

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of the parametric terms and values (a cache key of parametric code)."""
        h = hashlib.sha256()
        for part in (self.symbols, self.values, self.M, self.C, self.g):
            h.update(_content_repr(part).encode())
        return h.hexdigest()

    def substitutions(self, values: Sequence[Any] | None = None) -> dict[sp.Symbol, sp.Expr]:
        vals = self.values if values is None else tuple(exact_number(v) for v in values)
        return dict(zip(self.symbols, vals, strict=True))


@dataclass(frozen=True, eq=False)
class EulerLagrangeModel:
    """An n-DOF Euler-Lagrange system M(q) qdd + C(q, qd) qd + g(q) = tau + d  (3.1).

    Build it with :meth:`from_lagrangian`, :meth:`from_energies` or :meth:`from_matrices`
    (or :func:`elgain_opt.load_model`); the constructors validate everything and report every
    problem at once. Instances are immutable; :meth:`with_parameters` returns a new model.

    Attributes
    ----------
    q, qd : tuple of sympy.Symbol
        Generalized coordinates and velocities.
    M, C, g : sympy.ImmutableMatrix
        Inertia matrix (n x n), Coriolis/centrifugal matrix (n x n, linear in qd) and gravity
        vector (n x 1), with all parameters substituted by their values.
    ranges : tuple of (low, high)
        Joint ranges (exact SymPy numbers) over which bounds (3.3)-(3.5) are taken.
    parameters : Mapping[str, float]
        Parameter values used.
    parametric : ParametricForm or None
        The same terms with parameters as symbols.
    potential : sympy.Expr or None
        Potential energy V(q) with g = dV/dq, when known.
    torque_limits : tuple of float or None
        Actuator limits carried by the model's source (URDF effort limits), if any.
    chain : SerialChain or None
        The serial chain the model was built from, for many-joint chains (URDF) whose SymPy
        terms are built only on first access of ``M``, ``C`` or ``g`` (see
        :meth:`from_lazy_terms`): the numeric stage builds their terms from the chain by
        recursive algorithms instead of translating SymPy expressions.
    inertia_floor : sympy.ImmutableMatrix or None
        A constant matrix with M(q) >= inertia_floor for every q, known from the model's
        structure (for a planar arm: the links' rotational inertias and the rotors, since the
        translational part of M is positive semidefinite). It gives a certified m_* where
        branch and bound over many joints cannot.
    inertia_ceiling : float or None
        A number with lambda_max(M(q)) <= inertia_ceiling for every q in the ranges, known from
        the model's structure (serial chains: a trace bound).
    content_key : str or None
        What :attr:`fingerprint` hashes instead of the SymPy terms for such models (for
        example the chain's parameters).
    joint_kinds : tuple of str or None
        ``"revolute"``, ``"continuous"`` or ``"prismatic"`` per coordinate when the model
        comes from a serial chain (an encoder's counts are per revolution or per metre);
        None otherwise (every coordinate is then taken as an angle).

    Notes
    -----
    Build with the ``from_*`` constructors; the generated ``__init__`` takes the terms as
    ``terms=(M, C, g)``.
    """

    q: tuple[sp.Symbol, ...]
    qd: tuple[sp.Symbol, ...]
    terms: tuple[sp.ImmutableMatrix, sp.ImmutableMatrix, sp.ImmutableMatrix] | None = field(
        repr=False)
    ranges: tuple[tuple[sp.Expr, sp.Expr], ...]
    name: str = "model"
    parametric: ParametricForm | None = None
    potential: sp.Expr | None = None
    torque_limits: tuple[float, ...] | None = None
    source: str = ""
    description: str = field(default="", repr=False)
    chain: SerialChain | None = field(default=None, repr=False)
    lazy_terms: Callable[[], tuple[Any, Any, Any]] | None = field(default=None, repr=False)
    content_key: str | None = field(default=None, repr=False)
    inertia_floor: sp.ImmutableMatrix | None = field(default=None, repr=False)
    inertia_ceiling: float | None = field(default=None, repr=False)
    joint_kinds: tuple[str, ...] | None = field(default=None, repr=False)

    # ---- constructors ---------------------------------------------------------------------
    @classmethod
    def from_energies(cls, T: Any, V: Any, q: Sequence[Any], qd: Sequence[Any], *,
                      parameters: ParameterValues = None, ranges: Ranges = None,
                      name: str = "model", **kwargs: Any) -> EulerLagrangeModel:
        """Model from kinetic energy T(q, qd) and potential energy V(q).

        M = d^2T/dqd^2 (T must be a quadratic form in qd), C from the Christoffel symbols
        of the first kind, g = dV/dq.

        Parameters
        ----------
        T, V : sympy.Expr or str
            Energies; may contain parameter symbols listed in ``parameters``.
        q, qd : sequence of sympy.Symbol or str
            Coordinates and velocities, in the same order.
        parameters : mapping, optional
            Parameter name (or Symbol) -> number, substituted into every term.
        ranges : mapping or sequence, optional
            Joint ranges; default [-pi, pi] for each coordinate.
        """
        q_, qd_, params, table = cls._prepare(q, qd, parameters)
        T_ = _unify(T, table)
        V_ = _unify(V, table)
        cls._check_symbols({"kinetic": T_, "potential": V_}, q_, qd_, params)
        if V_.free_symbols & set(qd_):
            raise ValidationError("potential", "a function of q only", str(V_),
                                  hint="the potential energy must not depend on velocities")
        M = mass_matrix_from_kinetic(T_, qd_)
        M = sp.ImmutableMatrix(M.applyfunc(sp.expand))
        C = christoffel_matrix(M, q_, qd_)
        g = sp.ImmutableMatrix([sp.expand(sp.diff(V_, qi)) for qi in q_])
        return cls._build(q_, qd_, M, C, g, params, ranges, name, potential=V_, **kwargs)

    @classmethod
    def from_lagrangian(cls, L: Any, q: Sequence[Any], qd: Sequence[Any], *,
                        parameters: ParameterValues = None, ranges: Ranges = None,
                        name: str = "model", **kwargs: Any) -> EulerLagrangeModel:
        """Model from a Lagrangian L(q, qd) = T - V.

        The part of L quadratic in qd is taken as T and the part free of qd as -V; terms linear
        in qd (gyroscopic or magnetic forces) have no place in (3.1) and are rejected.
        """
        q_, qd_, params, table = cls._prepare(q, qd, parameters)
        L_ = sp.expand(_unify(L, table))
        cls._check_symbols({"lagrangian": L_}, q_, qd_, params)
        try:
            poly = sp.Poly(L_, *qd_)
        except sp.PolynomialError as exc:
            raise ValidationError("lagrangian", "T - V with T quadratic in the velocities",
                                  str(L_), hint="it is not polynomial in the velocities") from exc
        T_, V_ = sp.Integer(0), sp.Integer(0)
        for monom, coeff in poly.terms():
            term = coeff * sp.prod(v**k for v, k in zip(qd_, monom, strict=True))
            deg = sum(monom)
            if deg == 2:
                T_ += term
            elif deg == 0:
                V_ -= term
            else:
                raise ValidationError(
                    "lagrangian", "T - V with T quadratic in the velocities", str(L_),
                    hint=f"term {term} has degree {deg} in the velocities",
                )
        M = mass_matrix_from_kinetic(T_, qd_)
        C = christoffel_matrix(M, q_, qd_)
        g = sp.ImmutableMatrix([sp.expand(sp.diff(V_, qi)) for qi in q_])
        return cls._build(q_, qd_, M, C, g, params, ranges, name, potential=V_, **kwargs)

    @classmethod
    def from_matrices(cls, M: Any, C: Any, g: Any, q: Sequence[Any], qd: Sequence[Any], *,
                      parameters: ParameterValues = None, ranges: Ranges = None,
                      name: str = "model", potential: Any = None,
                      **kwargs: Any) -> EulerLagrangeModel:
        """Model from explicit M(q), C(q, qd), g(q) such as the paper's printed ones.

        Checked here: sizes, symbols, M free of qd and symmetric, g free of qd, C linear in qd,
        M positive definite over the ranges. ``C=None`` derives the Christoffel C from M. A
        given C that breaks Mdot = C + C^T is accepted (it may be what the user's robot has);
        :meth:`check_properties` reports it and offers the Christoffel C.
        """
        q_, qd_, params, table = cls._prepare(q, qd, parameters)
        n = len(q_)
        M_ = _square(M, n, "M").applyfunc(lambda e: _unify(e, table))
        g_ = _vector(g, n, "g").applyfunc(lambda e: _unify(e, table))
        if C is None:
            C_ = christoffel_matrix(M_, q_, qd_)
        else:
            C_ = _square(C, n, "C").applyfunc(lambda e: _unify(e, table))
        V_ = None if potential is None else _unify(potential, table)
        exprs = {"M": M_, "C": C_, "g": g_}
        if V_ is not None:
            exprs["potential"] = V_
        cls._check_symbols(exprs, q_, qd_, params)
        problems = Problems()
        qd_set = set(qd_)
        for name_, mat in (("M", M_), ("g", g_)):
            for idx, e in enumerate(mat):
                if e.free_symbols & qd_set:
                    problems.add(f"{name_}[{idx}]", "a function of q only", str(e))
        for i in range(n):
            for j in range(i + 1, n):
                if M_[i, j] != M_[j, i] and not prove_zero(M_[i, j] - M_[j, i]):
                    problems.add(f"M[{i},{j}]", f"equal to M[{j},{i}] (M is symmetric)",
                                 f"{M_[i, j]} vs {M_[j, i]}")
        for i in range(n if C is not None else 0):  # a derived C is linear by construction
            for j in range(n):
                e = sp.expand(C_[i, j])
                try:
                    poly = sp.Poly(e, *qd_)
                    ok = all(sum(m) == 1 for m, _ in poly.terms()) or e == 0
                except sp.PolynomialError:
                    ok = False
                if not ok:
                    problems.add(f"C[{i},{j}]", "an expression linear in the velocities", str(e))
        problems.raise_if_any()
        return cls._build(q_, qd_, M_, C_, g_, params, ranges, name, potential=V_, **kwargs)

    # ---- construction helpers ---------------------------------------------------------------
    @staticmethod
    def _prepare(q: Sequence[Any], qd: Sequence[Any], parameters: ParameterValues):
        q_ = _symbols(q, "coordinates")
        qd_ = _symbols(qd, "velocities")
        if len(qd_) != len(q_):
            raise ValidationError("velocities", f"one velocity per coordinate ({len(q_)})",
                                  f"{len(qd_)} velocities")
        clash = {s.name for s in q_} & {s.name for s in qd_}
        if clash:
            raise ValidationError("velocities", "names distinct from the coordinates",
                                  sorted(clash))
        params = _parameters(parameters)
        table = {s.name: s for s in (*q_, *qd_, *(p for p, _ in params))}
        clash = {p.name for p, _ in params} & {s.name for s in (*q_, *qd_)}
        if clash:
            raise ValidationError("parameters", "names distinct from coordinates/velocities",
                                  sorted(clash))
        return q_, qd_, params, table

    @staticmethod
    def _check_symbols(exprs: Mapping[str, Any], q, qd, params) -> None:
        known = set(q) | set(qd) | {p for p, _ in params}
        problems = Problems()
        for fname, e in exprs.items():
            unknown = sorted((e.free_symbols - known), key=lambda s: s.name)
            if unknown:
                problems.add(fname, "only coordinates, velocities and declared parameters",
                             f"unknown symbol(s) {', '.join(s.name for s in unknown)}",
                             hint="declare them as parameters with numeric values")
        problems.raise_if_any()

    @classmethod
    def _build(cls, q, qd, M, C, g, params, ranges, name, potential=None,
               check_positive: bool = True, inertia_floor: Any = None,
               **kwargs: Any) -> EulerLagrangeModel:
        subs = dict(params)
        parametric = None
        if params:
            parametric = ParametricForm(
                symbols=tuple(p for p, _ in params), values=tuple(v for _, v in params),
                M=sp.ImmutableMatrix(M), C=sp.ImmutableMatrix(C), g=sp.ImmutableMatrix(g),
                potential=potential,
                inertia_floor=None if inertia_floor is None else sp.ImmutableMatrix(inertia_floor),
            )
        # No expand after substituting: numeric coefficients of like terms combine on their own.
        sub = (lambda e: e.xreplace(subs)) if subs else (lambda e: e)
        model = cls(
            q=q, qd=qd,
            terms=(sp.ImmutableMatrix(M).applyfunc(sub), sp.ImmutableMatrix(C).applyfunc(sub),
                   sp.ImmutableMatrix(g).applyfunc(sub)),
            ranges=_ranges(ranges, q), name=name,
            parametric=parametric, potential=None if potential is None else sub(potential),
            inertia_floor=(None if inertia_floor is None
                           else sp.ImmutableMatrix(inertia_floor).applyfunc(sub)),
            **kwargs,
        )
        if check_positive:
            model._check_positive_definite()
        return model

    def _check_positive_definite(self, samples: int = 512, seed: int = 0) -> None:
        """Reject an M that is not positive definite somewhere in the ranges, saying where."""
        pts = self.sample_states(samples, seed=seed, include_corners=True)
        Ms = self._lambdified("M")(pts)
        eig = np.linalg.eigvalsh(Ms)[:, 0]
        bad = int(np.argmin(eig))
        if not np.all(np.isfinite(eig)) or eig[bad] <= 0:
            where = ", ".join(f"{s.name}={v:.4g}" for s, v in zip(self.q, pts[bad], strict=True))
            raise ValidationError(
                "M", "a positive definite inertia matrix over the joint ranges",
                f"lambda_min(M) = {eig[bad]:.4g} at {where}",
                hint="check the masses, inertias and signs, or narrow the ranges",
            )

    @classmethod
    def from_lazy_terms(cls, q: Sequence[Any], qd: Sequence[Any], *,
                        sympy_terms: Callable[[], tuple[Any, Any, Any]],
                        chain: SerialChain, content_key: str,
                        ranges: Ranges = None, name: str = "model",
                        **kwargs: Any) -> EulerLagrangeModel:
        """A serial chain's model whose SymPy terms are built only when first read.

        The numeric stage builds M, C, g of such a model from ``chain`` by recursive
        algorithms; ``sympy_terms()`` builds the same terms in SymPy and runs only when
        ``model.M``, ``model.C`` or ``model.g`` is first read. The chain vouches for symmetry
        and positive definiteness (positive definite link inertias); ``content_key``
        identifies its content for caching.
        """
        q_ = _symbols(q, "coordinates")
        qd_ = _symbols(qd, "velocities")
        if len(qd_) != len(q_):
            raise ValidationError("velocities", f"one velocity per coordinate ({len(q_)})",
                                  f"{len(qd_)} velocities")
        return cls(q=q_, qd=qd_, terms=None, ranges=_ranges(ranges, q_), name=name,
                   chain=chain, lazy_terms=sympy_terms, content_key=content_key,
                   **kwargs)

    # ---- terms ----------------------------------------------------------------------------
    def _terms(self) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix, sp.ImmutableMatrix]:
        if self.terms is not None:
            return self.terms
        cached = self.__dict__.get("_lazy_cache")
        if cached is None:
            if self.lazy_terms is None:
                raise ValidationError("model", "symbolic terms or a builder of them", "neither")
            M, C, g = self.lazy_terms()
            cached = (sp.ImmutableMatrix(M), sp.ImmutableMatrix(C), sp.ImmutableMatrix(g))
            self.__dict__["_lazy_cache"] = cached
        return cached

    @property
    def M(self) -> sp.ImmutableMatrix:
        """Inertia matrix M(q), n x n (SymPy)."""
        return self._terms()[0]

    @property
    def C(self) -> sp.ImmutableMatrix:
        """Coriolis/centrifugal matrix C(q, qd), n x n, linear in qd (SymPy)."""
        return self._terms()[1]

    @property
    def g(self) -> sp.ImmutableMatrix:
        """Gravity vector g(q) = dV/dq, n x 1 (SymPy)."""
        return self._terms()[2]

    @property
    def has_symbolic_terms(self) -> bool:
        """True when M, C, g are already built in SymPy (reading them is cheap)."""
        return self.terms is not None or "_lazy_cache" in self.__dict__

    # ---- basic views ------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of degrees of freedom."""
        return len(self.q)

    @property
    def parametric_fingerprint(self) -> str:
        """Fingerprint of :attr:`parametric` ("" for a model without parameters)."""
        return "" if self.parametric is None else self.parametric.fingerprint

    @property
    def parameters(self) -> Mapping[str, float]:
        """Parameter values (name -> float)."""
        if self.parametric is None:
            return MappingProxyType({})
        return MappingProxyType({s.name: float(v) for s, v in
                                 zip(self.parametric.symbols, self.parametric.values,
                                     strict=True)})

    @property
    def ranges_float(self) -> np.ndarray:
        """Joint ranges as an (n, 2) float array."""
        return np.array([[float(lo), float(hi)] for lo, hi in self.ranges])

    @cached_property
    def mass_partials(self) -> tuple[sp.ImmutableMatrix, ...]:
        """dM/dq_k, k = 1..n, entrywise (computed once per model object).

        :attr:`Mdot`, the loop constants' L_M and the proof of (iv) all start from them (a
        7-link planar arm's take ~0.3 s of SymPy's diff, each time). Entrywise by
        :func:`~elgain_opt.model.identities.exact_diff`: the same expressions as
        ``Matrix.diff`` (SymPy's product and chain rules on the expanded terms, in canonical
        form) without its array-derivative machinery.
        """
        return tuple(sp.ImmutableMatrix(self.M.applyfunc(lambda e, k=k: exact_diff(e, k)))
                     for k in self.q)

    @cached_property
    def gravity_jacobian(self) -> sp.ImmutableMatrix:
        """G(q) = dg/dq (n x n; symmetric when g = dV/dq), computed once per model object;
        the entries of ``Matrix(g).jacobian(q)``, by
        :func:`~elgain_opt.model.identities.exact_diff`."""
        return sp.ImmutableMatrix(self.n, self.n,
                                  lambda i, j: exact_diff(self.g[i], self.q[j]))

    @cached_property
    def Mdot(self) -> sp.ImmutableMatrix:
        """Mdot = sum_k dM/dq_k qd_k (the same expressions as :func:`mdot`)."""
        dM = self.mass_partials
        return sp.ImmutableMatrix(self.n, self.n, lambda i, j: sp.expand(
            sum(dM[k][i, j] * v for k, v in enumerate(self.qd))))

    @cached_property
    def christoffel_C(self) -> sp.ImmutableMatrix:
        """The Christoffel-form C of this model's M (equal to C when C was derived here)."""
        return christoffel_matrix(self.M, self.q, self.qd)

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of the model's content (q, qd, M, C, g or content_key, ranges)."""
        h = hashlib.sha256()
        body = (self.M, self.C, self.g) if self.content_key is None else (self.content_key,)
        for part in (self.q, self.qd, *body, self.ranges):
            h.update(_content_repr(part).encode())
        return h.hexdigest()

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __getstate__(self) -> dict[str, Any]:
        # Caches (lambdified closures, derived matrices) are rebuilt on demand; dropping them
        # lets models travel to process pools and Dask workers.
        return {k: v for k, v in self.__dict__.items() if k in self.__dataclass_fields__}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EulerLagrangeModel):
            return NotImplemented
        return self.fingerprint == other.fingerprint

    def with_parameters(self, **values: float) -> EulerLagrangeModel:
        """Return the same model with some parameter values changed.

        Raises
        ------
        ValidationError
            If a name is not one of the model's parameters.
        """
        if self.parametric is None:
            if values:
                raise ValidationError("parameters", "names of the model's parameters (none)",
                                      sorted(values))
            return self
        names = [s.name for s in self.parametric.symbols]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValidationError("parameters", f"names among {names}", unknown)
        params = {s.name: values.get(s.name, v) for s, v in
                  zip(self.parametric.symbols, self.parametric.values, strict=True)}
        pf = self.parametric
        model = self._build(
            self.q, self.qd, pf.M, pf.C, pf.g, _parameters(params), self.ranges, self.name,
            potential=pf.potential, inertia_floor=pf.inertia_floor,
            torque_limits=self.torque_limits, source=self.source,
            description=self.description,
        )
        return model

    def renamed(self, name: str) -> EulerLagrangeModel:
        """The same model under another name."""
        return replace(self, name=name)

    # ---- numeric helpers (used by checks; the fast path is :meth:`numeric`) -----------------
    def _lambdified(self, which: str):
        cache = self.__dict__.setdefault("_lambdify_cache", {})
        if which not in cache:
            expr = {"M": self.M, "C": self.C, "g": self.g}[which]
            args = [*self.q, *self.qd] if which == "C" else list(self.q)
            # the entries as a flat list, evaluated on whole columns of points at once (a
            # constant entry comes back as a scalar and is broadcast); per point, as before,
            # only if an entry's function does not take arrays
            f = lambdify_numpy(args, list(expr), cse=True)
            shape = expr.shape

            def batched(points: np.ndarray, _f=f, _shape=shape) -> np.ndarray:
                points = np.atleast_2d(np.asarray(points, dtype=float))
                out = np.empty((points.shape[0], int(np.prod(_shape))))
                try:
                    for j, v in enumerate(_f(*points.T)):
                        out[:, j] = v
                except (TypeError, ValueError):
                    for k, p in enumerate(points):
                        out[k] = np.asarray(_f(*p), dtype=float).ravel()
                return out.reshape(points.shape[0], *_shape)

            cache[which] = batched
        return cache[which]

    def sample_states(self, count: int, *, seed: int = 0,
                      include_corners: bool = False) -> np.ndarray:
        """Random joint positions inside the ranges, shape (count, n); seeded."""
        rng = np.random.default_rng(seed)
        r = self.ranges_float
        pts = r[:, 0] + (r[:, 1] - r[:, 0]) * rng.random((count, self.n))
        if include_corners and self.n <= 10:
            grids = np.array(np.meshgrid(*r, indexing="ij")).reshape(self.n, -1).T
            mid = r.mean(axis=1)
            pts = np.vstack([pts, grids, mid])
        return pts

    def numeric(self):
        """CasADi-backed numeric functions of this model (cached by content).

        Returns an object with methods ``M(q)``, ``C(q, qd)``, ``g(q)``,
        ``forward_dynamics(q, qd, tau, d=None)`` and more; see
        :class:`elgain_opt.numeric.NumericModel`. The numeric stage is reached through
        :class:`~elgain_opt.model.backend.NumericBackend`.
        """
        return numeric_backend().numeric_model(self)

    def check_properties(self, **options: Any) -> PropertyReport:
        """Check properties (ii)-(iv) of Section 3; see
        :func:`elgain_opt.model.properties.check`."""
        return properties_check(self, **options)

    def __repr__(self) -> str:
        return f"EulerLagrangeModel(name={self.name!r}, n={self.n}, q={list(self.q)})"
