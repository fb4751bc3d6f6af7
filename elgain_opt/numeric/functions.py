"""Numeric layer: CasADi functions of an Euler-Lagrange model, and numpy evaluation of them.

``numeric_model(model)`` (or ``model.numeric()``) translates the model's SymPy M, C, g
(:mod:`elgain_opt.numeric.sx`) into CasADi SX and wraps them in :class:`casadi.Function` objects
with named inputs and outputs:

=====================  =============================================  ==================
function               inputs                                         outputs
=====================  =============================================  ==================
``M``                  q [, p]                                        M (n x n)
``C``                  q, qd [, p]                                    C (n x n)
``g``                  q [, p]                                        g (n)
``forward_dynamics``   q, qd, tau, d [, p]                            qdd (n)
``inverse_dynamics``   q, qd, qdd [, p]                               tau (n)
``closed_loop``        x = (q, qd, eps), q_d, qd_d, d, kp, ki,        xdot (3n), tau (n)
                       alpha [, p]
``pid_step``           q, qd, q_d, qd_d, eps [, kp, ki, alpha]        tau (n), eps_next (n)
                       [, dt]
=====================  =============================================  ==================

The dynamics are (3.1), M(q) qdd + C(q, qd) qd + g(q) = tau + d. Forward dynamics solves
M qdd = tau + d - C qd - g with an unrolled LDL^T factorisation of the symmetric positive definite
M (:func:`ldl_solve`), never an explicit inverse; see there for why. The closed loop is the plant
under the model-free PID law (4.1)-(4.2): e = q_d - q, edot = qd_d - qd,
tau = alpha (K_I eps + K_P e + edot), eps' = e, with diagonal K_P = diag(kp), K_I = diag(ki).

The Functions live in :attr:`NumericModel.fn`. They are SX functions, so they can be called on
``casadi.SX`` or ``casadi.MX`` symbols to build bigger graphs (integrators, ``mapaccum`` over a
horizon, NLPs), mapped, differentiated and code-generated. :class:`NumericModel` also has plain
methods (``M(q)``, ``forward_dynamics(q, qd, tau, d=None)``, ...) that take numpy arrays,
validate them, evaluate one state or many states per call (arrays of shape (N, n); one CasADi
call through ``Function.map`` so Python's per-call overhead is paid once), and return numpy arrays.

One state goes through CasADi's low-overhead interface (:meth:`casadi.Function.buffer`, no DM
conversion). Models that carry their serial chain (``model.chain``, many-joint chains) are used
as built, without reading their SymPy terms (and chains of many joints are compiled as loops of
joint steps, :meth:`NumericModel.codegen_functions`). :meth:`NumericModel.compiled` returns a
twin whose Functions are compiled C (cached on disk): one-state calls through a generated
CPython extension at the speed of a compiled binding, batches through a C loop.

``parametric=True`` keeps the physical parameters (``model.parametric.symbols``, in that
order) as an extra input ``p`` instead of baking their values in, so Monte Carlo studies vary
masses and lengths without re-deriving anything.
"""

from __future__ import annotations

import ctypes
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import sympy as sp

from ..errors import ValidationError
from ..gains import PIDGains, as_gains
from .cache import memoized
from .recursions import ChainDynamics
from .sx import to_sx

if TYPE_CHECKING:  # pragma: no cover
    from ..model.euler_lagrange import EulerLagrangeModel

__all__ = ["DynamicsFunctions", "NumericModel", "ldl_solve", "numeric_model"]

ArrayLike = Any
_MAP_CACHE_SIZE = 32


# --------------------------------------------------------------------------------------------
# Linear algebra in SX
# --------------------------------------------------------------------------------------------
def _reciprocal(d: Any) -> Any:
    """1/d as an SX node that stays one, written 2 / (2 d) (the same double: scaling by 2 is
    exact).

    CasADi simplifies ``x * (1/d)`` to ``x / d`` whenever it builds or re-traces an expression
    (also inside ``cse``), which turns every product with a pivot's reciprocal back into a
    division: an unrolled 7x7 LDL^T solve then makes 28 divisions instead of 7. A division costs
    several multiplications' time and sits on the solve's critical path. CasADi leaves
    ``x * (2 / (2 d))`` alone.
    """
    return 2.0 / (2.0 * d)


def ldl_solve(M: ca.SX, b: ca.SX) -> ca.SX:
    """Solve M x = b for a symmetric positive definite M by an unrolled LDL^T factorisation.

    Parameters
    ----------
    M : casadi.SX
        n x n symmetric positive definite matrix (only its lower triangle is read).
    b : casadi.SX
        Right-hand side (n x 1).

    Returns
    -------
    casadi.SX
        x (n x 1).

    Notes
    -----
    Why LDL^T: M is SPD for every q (property (ii)), so no pivoting is needed; LDL^T needs no
    square roots (Cholesky needs n) and n divisions only (one reciprocal per pivot, kept one by
    :func:`_reciprocal`), about n^3/6 multiply-adds. For a dense symbolic 7x7 M it is 337 SX
    instructions with the solve (a Function with ``cse``), against 917 for ``casadi.solve`` on
    SX (a QR factorisation with square roots) and 1211 for ``inv(M) @ b``; the generated C is
    correspondingly faster. An explicit symbolic inverse is also less accurate (it forms
    cofactors).
    """
    n = M.shape[0]
    if n == 2:
        # LDL^T with D_1 = det(M) / M_00 substituted: x_1 = (M_00 b_1 - M_10 b_0) / det and
        # x_0 = (M_11 b_0 - M_10 b_1) / det -- the same factorisation, but with one reciprocal
        # that depends on M only instead of a chain of two divisions
        det = M[0, 0] * M[1, 1] - M[1, 0] * M[1, 0]
        inv = _reciprocal(det)
        return ca.vertcat((M[1, 1] * b[0] - M[1, 0] * b[1]) * inv,
                          (M[0, 0] * b[1] - M[1, 0] * b[0]) * inv)
    L: list[list[Any]] = [[None] * n for _ in range(n)]
    D: list[Any] = [None] * n
    Dinv: list[Any] = [None] * n
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j] = d
        Dinv[j] = _reciprocal(d)
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                v = v - L[i][k] * L[j][k] * D[k]
            L[i][j] = v * Dinv[j]
    y: list[Any] = [None] * n
    for i in range(n):
        v = b[i]
        for k in range(i):
            v = v - L[i][k] * y[k]
        y[i] = v
    x: list[Any] = [None] * n
    for i in reversed(range(n)):
        v = y[i] * Dinv[i]
        for k in range(i + 1, n):
            v = v - L[k][i] * x[k]
        x[i] = v
    return ca.vertcat(*x)


def _finite_array(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(name, "numbers", value) from None
    if not _all_finite(arr):
        if arr.ndim == 0:
            raise ValidationError(name, "a finite number", float(arr))
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValidationError(name, "finite numbers",
                              f"{arr[idx]} at index {idx[0] if len(idx) == 1 else idx}")
    return arr


# --------------------------------------------------------------------------------------------
# The numeric model
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DynamicsFunctions:
    """The CasADi Functions of a model (see the table in :mod:`elgain_opt.numeric.functions`).

    Each is an SX :class:`casadi.Function` with named inputs and outputs; call it on numbers,
    SX or MX (``fn.forward_dynamics(q=q, qd=qd, tau=tau, d=d)["qdd"]`` or positionally).
    """

    M: ca.Function
    C: ca.Function
    g: ca.Function
    forward_dynamics: ca.Function
    inverse_dynamics: ca.Function
    closed_loop: ca.Function

    def as_dict(self) -> dict[str, ca.Function]:
        """Name -> Function, in a fixed order."""
        return {f: getattr(self, f) for f in
                ("M", "C", "g", "forward_dynamics", "inverse_dynamics", "closed_loop")}


class NumericModel:
    """CasADi-backed numeric functions of an :class:`~elgain_opt.model.EulerLagrangeModel`.

    Build with :func:`numeric_model` (cached) rather than directly.

    Attributes
    ----------
    model : EulerLagrangeModel
        The symbolic model this was built from.
    n : int
        Degrees of freedom.
    parametric : bool
        Whether the Functions take the parameter vector ``p`` as their last input.
    parameter_names : tuple of str
        Names of the entries of ``p`` (``model.parametric.symbols``); empty if not parametric.
    p0 : numpy.ndarray
        The model's own parameter values (the default ``p``); empty if not parametric.
    fn : DynamicsFunctions
        The CasADi Functions.

    Notes
    -----
    Every numpy method accepts one state (vectors of length n) or a batch (arrays of shape
    (N, n); vectors broadcast against a batch) and returns arrays with the batch axis first:
    ``M(q)`` gives (n, n) or (N, n, n), the vector-valued ones (n,) or (N, n). Inputs are
    validated: a wrong length or a NaN/inf raises :class:`~elgain_opt.errors.ValidationError`
    naming the argument.
    """

    def __init__(self, model: EulerLagrangeModel, *, parametric: bool = False,
                 expand_trig: bool = True):
        self.model = model
        self.n = model.n
        self.parametric = bool(parametric)
        if self.parametric:
            if model.parametric is None:
                raise ValidationError("parametric", "a model with physical parameters",
                                      f"model {model.name!r} has none",
                                      hint="use parametric=False")
            self.parameter_names = tuple(s.name for s in model.parametric.symbols)
            self.p0 = np.array([float(v) for v in model.parametric.values])
        else:
            self.parameter_names = ()
            self.p0 = np.zeros(0)
        self._expand_trig = expand_trig
        self._fn: DynamicsFunctions | None = None
        self._maps: OrderedDict[tuple[str, int], ca.Function] = OrderedDict()
        self._steps: dict[Any, ca.Function] = {}
        self._compiled: NumericModel | None = None
        self._native: dict[int, Any] = {}
        self._codegen: DynamicsFunctions | None = None
        self._tls = threading.local()  # per-thread evaluation buffers (_one_state)
        # the compiled twin's extension module (one-state calls), see compiled()
        self._fast: Any = None
        self._gains_memo: tuple[Any, ...] = (None,)

    @property
    def fn(self) -> DynamicsFunctions:
        """The CasADi Functions (built on first use: a long chain's take seconds)."""
        if self._fn is None:
            self._fn = self._functions()
        return self._fn

    @fn.setter
    def fn(self, value: DynamicsFunctions) -> None:
        self._fn = value

    def _functions(self) -> DynamicsFunctions:
        model, n = self.model, self.n
        expand_trig = self._expand_trig
        q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
        table: dict[sp.Symbol, Any] = {s: q[i] for i, s in enumerate(model.q)}
        table.update({s: qd[i] for i, s in enumerate(model.qd)})
        if self.parametric:
            pf = model.parametric
            p = ca.SX.sym("p", len(pf.symbols))
            table.update({s: p[i] for i, s in enumerate(pf.symbols)})
            exprs = (pf.M, pf.C, pf.g)
            extra, extra_names = [p], ["p"]
        else:
            exprs = None if model.chain is not None else (model.M, model.C, model.g)
            extra, extra_names = [], []
        bias = None
        tau, d, qdd = ca.SX.sym("tau", n), ca.SX.sym("d", n), ca.SX.sym("qdd", n)
        if model.chain is not None and not self.parametric:
            # many-joint chains build their terms by the recursions; the Newton-Euler bias
            # C qd + g and inverse dynamics are cheaper than forming C @ qd + g and M @ qdd
            dyn = ChainDynamics(model.chain)
            M, C, g = dyn(q, qd)
            bias = dyn.bias(q, qd)
            inverse = dyn.inverse_dynamics(q, qd, qdd)
        else:
            M, C, g = to_sx(exprs, table, expand_trig=expand_trig)
        opts = {"cse": True}

        def fun(name, ins, in_names, outs, out_names):
            # dense outputs: a structural zero (C[1,1] of the paper's arm) would otherwise
            # leave holes in the generated C's column-major arrays
            return ca.Function(name, [*ins, *extra], [ca.densify(o) for o in outs],
                               [*in_names, *extra_names], out_names, opts)

        if bias is None:
            bias = C @ qd + g
            inverse = M @ qdd + bias
        qdd_expr = ldl_solve(M, tau + d - bias)
        x = ca.SX.sym("x", 3 * n)
        q_d, qd_d = ca.SX.sym("q_d", n), ca.SX.sym("qd_d", n)
        kp, ki, alpha = ca.SX.sym("kp", n), ca.SX.sym("ki", n), ca.SX.sym("alpha")
        xq, xqd, xeps = x[:n], x[n:2 * n], x[2 * n:]
        fd = fun("forward_dynamics", [q, qd, tau, d], ["q", "qd", "tau", "d"], [qdd_expr],
                 ["qdd"])
        e, edot = q_d - xq, qd_d - xqd
        tau_cl = alpha * (ki * xeps + kp * e + edot)
        qdd_cl = fd(xq, xqd, tau_cl, d, *extra)
        return DynamicsFunctions(
            M=fun("M", [q], ["q"], [M], ["M"]),
            C=fun("C", [q, qd], ["q", "qd"], [C], ["C"]),
            g=fun("g", [q], ["q"], [g], ["g"]),
            forward_dynamics=fd,
            inverse_dynamics=fun("inverse_dynamics", [q, qd, qdd], ["q", "qd", "qdd"],
                                 [inverse], ["tau"]),
            closed_loop=fun("closed_loop", [x, q_d, qd_d, d, kp, ki, alpha],
                            ["x", "q_d", "qd_d", "d", "kp", "ki", "alpha"],
                            [ca.vertcat(xqd, qdd_cl, e), tau_cl], ["xdot", "tau"]),
        )

    def codegen_functions(self) -> DynamicsFunctions:
        """The Functions that are compiled to C: :attr:`fn`, except for serial chains of
        :data:`~elgain_opt.numeric.chain_loops.LOOP_MIN_JOINTS` or more joints, whose
        dynamics are compiled as loops of joint steps (:mod:`elgain_opt.numeric.chain_loops`:
        the same quantities, with code size and compile time nearly independent of n)."""
        if self._codegen is None:
            from .chain_loops import LOOP_MIN_JOINTS, ChainLoops

            chain = self.model.chain
            if chain is not None and not self.parametric and self.n >= LOOP_MIN_JOINTS:
                self._codegen = DynamicsFunctions(**ChainLoops(chain).functions())
            else:
                self._codegen = self.fn
        return self._codegen

    def compiled(self) -> NumericModel:
        """The same numeric model with its Functions compiled to native code.

        The Functions are code-generated by CasADi, compiled once per content into the disk
        cache (:func:`elgain_opt.numeric.cache.compiled_library`) and loaded with
        :func:`casadi.external`; they keep their names, inputs and outputs and work
        numerically, mapped and on MX symbols (not on SX: compiled code has no SX graph).
        The numpy methods of the returned model call the compiled code directly
        (:mod:`elgain_opt.numeric.native`): one state through a generated CPython extension
        module that reads the numpy arrays in place and checks them (a call costs a few
        hundred nanoseconds, as a compiled binding's does; anything it does not take, such
        as lists or bad values, goes the general validating way), a batch through
        :mod:`ctypes` with a C loop over the states.

        Raises
        ------
        ValidationError
            If no C compiler is available.
        """
        if self._compiled is not None:
            return self._compiled
        from .native import FastEntry, build_native  # local: only needed on request

        fns = self.codegen_functions().as_dict()
        step = self.controller_step()  # kp, ki, alpha and dt as inputs
        p0 = tuple(self.p0.tolist()) if self.parametric else None
        fast = {name: FastEntry(name, optional=("d",) if name == "forward_dynamics" else (),
                                p0=p0, matrix=name in ("M", "C"))
                for name in ("M", "C", "g", "forward_dynamics", "inverse_dynamics")}
        fast["pid_step"] = FastEntry("pid_step")
        tag = f"elgain_{self.model.fingerprint[:16]}_{'p' if self.parametric else 'c'}"
        lib = build_native([*fns.values(), step], fast, tag)
        twin = object.__new__(NumericModel)
        twin.__dict__.update(self.__dict__)
        twin.fn = DynamicsFunctions(**{name: ca.external(name, str(lib.path)) for name in fns})
        twin._maps = OrderedDict()
        twin._tls = threading.local()
        twin._compiled = twin
        twin._native = {id(f): (lib.batch[name], f) for name, f in twin.fn.as_dict().items()}
        twin._fast = lib.fast
        twin._lib = lib
        self._compiled = twin
        return twin

    def __repr__(self) -> str:
        kind = "parametric" if self.parametric else "constant parameters"
        return f"NumericModel({self.model.name!r}, n={self.n}, {kind})"

    # ---- the discrete controller ------------------------------------------------------------
    def controller_step(self, gains: Any = None, dt: float | None = None) -> ca.Function:
        """The sampled model-free PID (4.1)-(4.2) as a CasADi Function ``pid_step``.

        One controller period: with e = q_d - q and edot = qd_d - qd (qd as measured),

            tau = alpha (K_I eps + K_P e + edot),    eps_next = eps + dt e

        i.e. the integrator (4.1) is advanced by forward Euler, and tau uses the integrator state
        *before* the update (so tau at step k depends on e up to step k-1 through eps and on e at
        step k directly, as a causal sampled PID).

        Parameters
        ----------
        gains : optional
            Baked in as constants if given (any form :func:`elgain_opt.gains.as_gains` accepts,
            validated as :class:`~elgain_opt.gains.PIDGains` is); otherwise
            ``kp``, ``ki`` (n each) and ``alpha`` are inputs.
        dt : float, optional
            Controller period [s], baked in if given; otherwise ``dt`` is the last input.

        Returns
        -------
        casadi.Function
            ``pid_step(q, qd, q_d, qd_d, eps[, kp, ki, alpha][, dt]) -> (tau, eps_next)``.
        """
        n = self.n
        if dt is not None:
            dtf = float(_finite_array(dt, "dt"))
            if dtf <= 0:
                raise ValidationError("dt", "a positive controller period [s]", dt)
        else:
            dtf = None
        baked = None if gains is None else as_gains(gains, n)
        key = (None if baked is None else (tuple(baked.kp), tuple(baked.ki), baked.alpha), dtf)
        if key in self._steps:
            return self._steps[key]
        names = ["q", "qd", "q_d", "qd_d", "eps"]
        syms = [ca.SX.sym(s, n) for s in names]
        q, qd, q_d, qd_d, eps = syms
        if baked is None:
            kp, ki, alpha = ca.SX.sym("kp", n), ca.SX.sym("ki", n), ca.SX.sym("alpha")
            syms += [kp, ki, alpha]
            names += ["kp", "ki", "alpha"]
        else:
            kp, ki, alpha = ca.DM(baked.kp), ca.DM(baked.ki), baked.alpha
        if dtf is None:
            dt_sym = ca.SX.sym("dt")
            syms.append(dt_sym)
            names.append("dt")
        else:
            dt_sym = dtf
        e = q_d - q
        tau = alpha * (ki * eps + kp * e + (qd_d - qd))
        f = ca.Function("pid_step", syms, [ca.densify(tau), ca.densify(eps + dt_sym * e)],
                        names, ["tau", "eps_next"], {"cse": True})
        self._steps[key] = f
        return f

    # ---- numpy evaluation -------------------------------------------------------------------
    # The compiled twin's ``_fast`` module answers one-state calls whose inputs are float64
    # vectors of the right length with finite entries, and returns None for anything else;
    # those go the general way below, which validates (and raises) as documented.
    def M(self, q: ArrayLike, p: ArrayLike | None = None) -> np.ndarray:
        """Inertia matrix M(q): (n, n), or (N, n, n) for a batch of N states."""
        if self._fast is not None:
            out = self._fast.M(q, p)
            if out is not None:
                return out
        return self._eval("M", [("q", q, self.n)], p, matrix=True)

    def C(self, q: ArrayLike, qd: ArrayLike, p: ArrayLike | None = None) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, qd): (n, n) or (N, n, n)."""
        if self._fast is not None:
            out = self._fast.C(q, qd, p)
            if out is not None:
                return out
        return self._eval("C", [("q", q, self.n), ("qd", qd, self.n)], p, matrix=True)

    def g(self, q: ArrayLike, p: ArrayLike | None = None) -> np.ndarray:
        """Gravity vector g(q): (n,) or (N, n)."""
        if self._fast is not None:
            out = self._fast.g(q, p)
            if out is not None:
                return out
        return self._eval("g", [("q", q, self.n)], p)

    def forward_dynamics(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike,
                         d: ArrayLike | None = None, p: ArrayLike | None = None) -> np.ndarray:
        """qdd = M(q)^-1 (tau + d - C(q, qd) qd - g(q))  (3.1); d defaults to zero."""
        if self._fast is not None:
            out = self._fast.forward_dynamics(q, qd, tau, d, p)
            if out is not None:
                return out
        n = self.n
        d = np.zeros(n) if d is None else d
        return self._eval("forward_dynamics",
                          [("q", q, n), ("qd", qd, n), ("tau", tau, n), ("d", d, n)], p)

    def inverse_dynamics(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike,
                         p: ArrayLike | None = None) -> np.ndarray:
        """tau = M(q) qdd + C(q, qd) qd + g(q)  (3.1 with d = 0)."""
        if self._fast is not None:
            out = self._fast.inverse_dynamics(q, qd, qdd, p)
            if out is not None:
                return out
        n = self.n
        return self._eval("inverse_dynamics", [("q", q, n), ("qd", qd, n), ("qdd", qdd, n)], p)

    def closed_loop(self, x: ArrayLike, q_d: ArrayLike, qd_d: ArrayLike, gains: Any,
                    d: ArrayLike | None = None, p: ArrayLike | None = None) -> np.ndarray:
        """xdot of the plant under the continuous PID (4.1)-(4.2); x = (q, qd, eps)."""
        n = self.n
        g = as_gains(gains, n)
        kp, ki, alpha = g.kp, g.ki, g.alpha
        d = np.zeros(n) if d is None else d
        return self._eval("closed_loop", [("x", x, 3 * n), ("q_d", q_d, n), ("qd_d", qd_d, n),
                                          ("d", d, n), ("kp", kp, n), ("ki", ki, n),
                                          ("alpha", alpha, 1)], p)

    def pid_step(self, q: ArrayLike, qd: ArrayLike, q_d: ArrayLike, qd_d: ArrayLike,
                 eps: ArrayLike, gains: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One period of the sampled PID: returns (tau, eps_next); see :meth:`controller_step`."""
        n = self.n
        memo = self._gains_memo
        if memo[0] is not gains:
            g = as_gains(gains, n)
            memo = (gains, g.kp, g.ki, g.alpha)
            if isinstance(gains, PIDGains):  # immutable: its vectors can be kept
                self._gains_memo = memo
        _, kp, ki, alpha = memo
        if self._fast is not None:
            out = self._fast.pid_step(q, qd, q_d, qd_d, eps, kp, ki, alpha, dt, None)
            if out is not None:
                return out
        f = self.controller_step(dt=dt)
        args = [("q", q, n), ("qd", qd, n), ("q_d", q_d, n), ("qd_d", qd_d, n),
                ("eps", eps, n), ("kp", kp, n), ("ki", ki, n), ("alpha", alpha, 1)]
        outs = self._call(f, args)
        return outs[0], outs[1]

    # ---- batching machinery -----------------------------------------------------------------
    def _eval(self, name: str, args: list[tuple[str, Any, int]], p: ArrayLike | None,
              *, matrix: bool = False) -> np.ndarray:
        if self.parametric:
            args = [*args, ("p", self.p0 if p is None else p, len(self.p0))]
        elif p is not None:
            raise ValidationError("p", "None (this numeric model bakes the parameters in)",
                                  "a parameter vector",
                                  hint="use numeric_model(model, parametric=True)")
        f = getattr(self.fn, name)
        return self._call(f, args, matrix=matrix)[0]

    def _call(self, f: ca.Function, args: list[tuple[str, Any, int]], *,
              matrix: bool = False) -> list[np.ndarray]:
        arrays = [_validated(name, value, width) for name, value, width in args]
        batch = {a.shape[0] for a in arrays if a.ndim == 2}
        if len(batch) > 1:
            sizes = ", ".join(f"{name}: {a.shape[0]}" for (name, _, _), a in
                              zip(args, arrays, strict=True) if a.ndim == 2)
            raise ValidationError("batch", "the same number of states N in every (N, k) input",
                                  sizes)
        if not batch:
            return self._one_state(f, arrays, matrix)
        native = self._native.get(id(f))
        if native is not None:
            return _call_native(native[0], f, arrays, batch.pop(), matrix)
        N = batch.pop()
        # (N, k) C-ordered is the column-major storage of the (k, N) DM; passing it as a list
        # halves the cost of CasADi's numpy conversion (~35 ns per element otherwise)
        cols = [ca.DM(ca.Sparsity.dense(a.shape[-1], N),
                      (a if a.ndim == 2 else np.broadcast_to(a, (N, a.shape[0]))).ravel().tolist())
                for a in arrays]
        outs = self._mapped(f, N).call(cols)
        result = []
        for o in outs:
            arr = o.full()  # (rows, width*N), state k in columns k*width .. k*width+width-1
            rows, width = arr.shape[0], arr.shape[1] // N
            if width == 1 and not matrix:
                result.append(arr.T.copy())
            else:
                result.append(arr.reshape(rows, N, width).transpose(1, 0, 2).copy())
        return result

    def _one_state(self, f: ca.Function, arrays: list[np.ndarray], matrix: bool
                   ) -> list[np.ndarray]:
        """Evaluate ``f`` at one state through CasADi's low-overhead interface.

        One packed vector in and out (:meth:`_packed`), evaluated with
        :meth:`casadi.Function.buffer` into numpy arrays bound once per thread: no DM
        conversion (CasADi's Python layer costs ~15 us per argument and output otherwise).
        """
        slots = getattr(self._tls, "slots", None)
        if slots is None:
            slots = self._tls.slots = {}
        slot = slots.get(id(f))
        if slot is None or slot[0] is not f:
            packed, shapes = self._packed(f)
            buf, run = packed.buffer()
            inbuf, outbuf = np.empty(packed.numel_in(0)), np.empty(packed.numel_out(0))
            buf.set_arg(0, memoryview(inbuf))
            buf.set_res(0, memoryview(outbuf))
            slot = slots[id(f)] = (f, (buf, packed), run, inbuf, outbuf, shapes)
        _, _, run, inbuf, outbuf, shapes = slot
        np.concatenate(arrays, out=inbuf)  # one state: every array is a vector
        run()  # SX and compiled functions do not fail on finite input
        if len(shapes) == 1 and not matrix:
            return [outbuf.copy()]
        return [_squeeze(o, matrix) for o in _unpack(outbuf.copy(), shapes)]

    def _packed(self, f: ca.Function) -> tuple[ca.Function, list[tuple[int, int]]]:
        """``f`` with all inputs stacked into one vector and all outputs into one."""
        sym = ca.SX if f.is_a("SXFunction") else ca.MX  # compiled externals need MX
        sizes = [f.numel_in(i) for i in range(f.n_in())]
        v = sym.sym("v", sum(sizes))
        pieces, offset = [], 0
        for i, size in enumerate(sizes):
            pieces.append(ca.reshape(v[offset:offset + size], f.size1_in(i), f.size2_in(i)))
            offset += size
        outs = f.call(pieces)
        packed = ca.Function(f"{f.name()}_packed", [v], [ca.vertcat(*[ca.vec(o) for o in outs])])
        shapes = [(f.size1_out(i), f.size2_out(i)) for i in range(f.n_out())]
        return packed, shapes

    def _mapped(self, f: ca.Function, N: int) -> ca.Function:
        key = (f.name(), id(f), N)
        fmap = self._maps.get(key)
        if fmap is None:
            fmap = f.map(N, "serial")
            self._maps[key] = fmap
            if len(self._maps) > _MAP_CACHE_SIZE:
                self._maps.popitem(last=False)
        else:
            self._maps.move_to_end(key)
        return fmap


def _call_native(cfun: Any, f: ca.Function, arrays: list[np.ndarray], N: int | None,
                 matrix: bool) -> list[np.ndarray]:
    count = 1 if N is None else N
    ins = [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]
    strides = (ctypes.c_int * len(ins))(*[a.shape[-1] if a.ndim == 2 else 0 for a in ins])
    outs = [np.empty((count, f.numel_out(i))) for i in range(f.n_out())]
    in_ptrs = (ctypes.c_void_p * len(ins))(*[a.ctypes.data for a in ins])
    out_ptrs = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
    status = cfun(count, in_ptrs, strides, out_ptrs)
    if status != 0:  # pragma: no cover - generated code returns 0
        raise RuntimeError(f"compiled {f.name()} returned {status}")
    result = []
    for i, o in enumerate(outs):
        rows, width = f.size1_out(i), f.size2_out(i)
        if width == 1 and not matrix:
            arr = o
        else:  # each row holds one state's column-major (rows x width) block
            arr = o.reshape(count, width, rows).transpose(0, 2, 1)
        result.append(arr[0] if N is None else arr)
    return result


def _unpack(flat: np.ndarray, shapes: list[tuple[int, int]]) -> list[np.ndarray]:
    out, offset = [], 0
    for rows, width in shapes:
        out.append(flat[offset:offset + rows * width].reshape(width, rows).T)
        offset += rows * width
    return out


def _all_finite(arr: np.ndarray) -> bool:
    # a few numbers are checked faster in Python than by a numpy reduction (~1 us)
    if arr.ndim == 0:
        return math.isfinite(arr)
    if arr.ndim == 1 and arr.shape[0] <= 64:
        return all(map(math.isfinite, arr.tolist()))
    return bool(np.isfinite(arr).all())


def _validated(name: str, value: Any, width: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(name, f"a vector of {width} numbers or an (N, {width}) array",
                              value) from None
    if arr.ndim == 0 and width == 1:
        arr = arr.reshape(1)
    if arr.ndim == 1 and width == 1 and arr.shape[0] != 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim == 2 and width == 1 and arr.shape[1] != 1 and arr.shape[0] == 1:
        arr = arr.T
    ok = (arr.ndim == 1 and arr.shape[0] == width) or (arr.ndim == 2 and arr.shape[1] == width
                                                        and arr.shape[0] >= 1)
    if not ok:
        got = f"length {arr.shape[0]}" if arr.ndim == 1 else f"shape {arr.shape}"
        raise ValidationError(name, f"a vector of length {width} or an (N, {width}) array", got)
    if not _all_finite(arr):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValidationError(name, "finite numbers",
                              f"{arr[idx]} at index {idx[0] if len(idx) == 1 else idx}")
    return arr


def _squeeze(arr: np.ndarray, matrix: bool) -> np.ndarray:
    if matrix:
        return arr
    return arr.reshape(-1)


# --------------------------------------------------------------------------------------------
# Entry point (cached)
# --------------------------------------------------------------------------------------------
def numeric_model(model: EulerLagrangeModel, parametric: bool = False) -> NumericModel:
    """The CasADi-backed :class:`NumericModel` of ``model``, cached by content.

    Parameters
    ----------
    model : EulerLagrangeModel
        The symbolic model.
    parametric : bool
        False (default): parameter values are baked in as constants (fastest code).
        True: the Functions take a parameter vector ``p`` (order ``model.parametric.symbols``)
        as their last input, for Monte Carlo over masses, lengths, ...

    Returns
    -------
    NumericModel
        The same object for the same model content and flag within a process
        (:func:`elgain_opt.numeric.cache.clear_cache` forgets it).

    Raises
    ------
    ValidationError
        ``parametric=True`` for a model without parameters.
    UnsupportedExpression
        If M, C or g hold a function the translator does not know (named in the message).
    """
    key: tuple[Any, ...] = ("numeric_model", model.fingerprint, bool(parametric))
    if parametric:
        key += (model.parametric_fingerprint,)
    return memoized(key, lambda: NumericModel(model, parametric=parametric))

