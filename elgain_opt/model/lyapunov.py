"""The Lyapunov objects of Section 4 for a model, and a symbolic proof of their identities.

With diagonal gains K_P = diag(kp_i), K_I = diag(ki_i) and a scalar alpha:

- h = K_I eps + K_P e + edot (4.2), s = qd_d + K_P e + K_I eps (4.4),
  w = M sdot + C s + g - d (4.3), x = (eps, e, edot) (4.5);
- P and V = 1/2 x^T P x (4.9), equal to 1/2 h^T M h + 1/2 xi^T alpha Q xi (4.10), xi = (eps, e);
- along closed-loop trajectories, Vdot = h^T w - alpha/2 h^T h - alpha/2 x^T D x (4.17) with
  D = diag(K_I^2, K_P^2 - 2 K_I, I);
- T = H^T H + D with H = [K_I K_P I] (Theorem 2, (4.24)).

The proof of (4.17) does not take the paper's steps on trust. It differentiates V(x, q) by the
chain rule, xdot = (e, edot, eddot) with eddot = hdot - K_I e - K_P edot, and eliminates the
closed loop M hdot + C h = w - alpha h (4.14) by writing the exogenous input as
w = M hdot + alpha h + C h (any w is reached by exactly one hdot, M being invertible). The
difference between Vdot and (4.17) is then a polynomial in (x, hdot, qd, gains) with
trigonometric coefficients, which :func:`elgain_opt.model.identities.prove_zero` decides exactly. It
vanishes precisely because Mdot = C + C^T (the paper's (4.15)-(4.16) print h^T Mdot h where
hdot^T M h is meant; (4.17) is right, and this proof confirms it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import sympy as sp

from .identities import ZeroVerdict, prove_zero

if TYPE_CHECKING:  # pragma: no cover
    from .euler_lagrange import EulerLagrangeModel

__all__ = ["LyapunovCheck", "LyapunovObjects", "lyapunov_objects", "verify_lyapunov_identity"]


def _vec(prefix: str, n: int) -> sp.ImmutableMatrix:
    return sp.ImmutableMatrix(sp.symbols(f"{prefix}1:{n + 1}", real=True))


def _diag(v: sp.Matrix) -> sp.ImmutableMatrix:
    return sp.ImmutableMatrix(sp.diag(*v))


def _blocks(rows: list[list[sp.Matrix]]) -> sp.ImmutableMatrix:
    return sp.ImmutableMatrix(sp.BlockMatrix(rows).as_explicit())


@dataclass(frozen=True)
class LyapunovObjects:
    """Symbols and expressions of Section 4 for one model (gains kept symbolic).

    Attributes
    ----------
    kp, ki : ImmutableMatrix
        Diagonal gain symbols (n x 1), positive.
    alpha : sympy.Symbol
        The scalar gain alpha > 0 of (4.2).
    eps, e, edot : ImmutableMatrix
        Integrated error, error and error rate (n x 1).
    x : ImmutableMatrix
        The state (eps, e, edot) of (4.5) (3n x 1).
    h, s, sdot, w : ImmutableMatrix
        (4.2), (4.4), its time derivative, and (4.3).
    P : ImmutableMatrix
        The matrix of (4.9).
    V, V_410 : sympy.Expr
        (4.9) and (4.10).
    D, H, T : ImmutableMatrix
        D of (4.17), H = [K_I K_P I], and T of Theorem 2.
    w_sym : ImmutableMatrix
        A free symbol vector for w, used in :attr:`vdot_417`.
    vdot_417 : sympy.Expr
        Right-hand side of (4.17) in terms of ``w_sym``.
    """

    n: int
    kp: sp.ImmutableMatrix
    ki: sp.ImmutableMatrix
    alpha: sp.Symbol
    eps: sp.ImmutableMatrix
    e: sp.ImmutableMatrix
    edot: sp.ImmutableMatrix
    x: sp.ImmutableMatrix
    qd_d: sp.ImmutableMatrix
    qdd_d: sp.ImmutableMatrix
    dist: sp.ImmutableMatrix
    h: sp.ImmutableMatrix
    s: sp.ImmutableMatrix
    sdot: sp.ImmutableMatrix
    w: sp.ImmutableMatrix
    P: sp.ImmutableMatrix
    V: sp.Expr
    V_410: sp.Expr
    D: sp.ImmutableMatrix
    H: sp.ImmutableMatrix
    T: sp.ImmutableMatrix
    w_sym: sp.ImmutableMatrix
    vdot_417: sp.Expr


def lyapunov_objects(model: EulerLagrangeModel) -> LyapunovObjects:
    """Build h, s, w, P, V, D, T of Section 4 for ``model`` with symbolic diagonal gains."""
    n = model.n
    M, C, g = model.M, model.C, model.g
    kp = sp.ImmutableMatrix(sp.symbols(f"k_P1:{n + 1}", positive=True))
    ki = sp.ImmutableMatrix(sp.symbols(f"k_I1:{n + 1}", positive=True))
    alpha = sp.Symbol("alpha", positive=True)
    KP, KI = _diag(kp), _diag(ki)
    eye, zero = sp.eye(n), sp.zeros(n, n)
    eps, e, edot = _vec("epsilon", n), _vec("e", n), _vec("edot", n)
    qd_d, qdd_d, dist = _vec("qd_d", n), _vec("qdd_d", n), _vec("d", n)
    x = sp.ImmutableMatrix.vstack(eps, e, edot)
    h = sp.ImmutableMatrix(KI * eps + KP * e + edot)
    s = sp.ImmutableMatrix(qd_d + KP * e + KI * eps)
    sdot = sp.ImmutableMatrix(qdd_d + KP * edot + KI * e)
    w = sp.ImmutableMatrix(M * sdot + C * s + g - dist)
    P = _blocks([
        [KI * M * KI + alpha * KI * KP, KI * M * KP + alpha * KI, KI * M],
        [KP * M * KI + alpha * KI, KP * M * KP + alpha * KP, KP * M],
        [M * KI, M * KP, M],
    ])
    V = sp.Rational(1, 2) * (x.T * P * x)[0, 0]
    xi = sp.ImmutableMatrix.vstack(eps, e)
    Q = _blocks([[alpha * KI * KP, alpha * KI], [alpha * KI, alpha * KP]])
    V_410 = sp.Rational(1, 2) * (h.T * M * h)[0, 0] + sp.Rational(1, 2) * (xi.T * Q * xi)[0, 0]
    D = _blocks([[KI**2, zero, zero], [zero, KP**2 - 2 * KI, zero], [zero, zero, eye]])
    H = sp.ImmutableMatrix.hstack(KI, KP, eye)
    T = _blocks([
        [2 * KI**2, KI * KP, KI],
        [KP * KI, 2 * (KP**2 - KI), KP],
        [KI, KP, 2 * eye],
    ])
    w_sym = _vec("w", n)
    vdot_417 = ((h.T * w_sym)[0, 0] - alpha / 2 * (h.T * h)[0, 0]
                - alpha / 2 * (x.T * D * x)[0, 0])
    return LyapunovObjects(n=n, kp=kp, ki=ki, alpha=alpha, eps=eps, e=e, edot=edot, x=x,
                           qd_d=qd_d, qdd_d=qdd_d, dist=dist, h=h, s=s, sdot=sdot, w=w, P=P,
                           V=V, V_410=V_410, D=D, H=H, T=T, w_sym=w_sym, vdot_417=vdot_417)


@dataclass(frozen=True)
class LyapunovCheck:
    """Verdicts of :func:`verify_lyapunov_identity`, one per identity."""

    model: str
    n: int
    verdicts: dict[str, ZeroVerdict] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def holds(self) -> bool:
        return all(v.proved for v in self.verdicts.values())

    def to_dict(self) -> dict[str, Any]:
        return {"holds": self.holds, "seconds": self.seconds,
                "identities": {k: {"proved": v.proved, "method": v.method,
                                   **({} if v.proved else {"residual": str(v.residual)})}
                               for k, v in self.verdicts.items()}}

    def summary(self, indent: str = "") -> str:
        lines = [f"{indent}Lyapunov identities (Section 4, symbolic gains): "
                 f"{'all proved' if self.holds else 'NOT all proved'} ({self.seconds:.2f} s)"]
        for k, v in self.verdicts.items():
            verdict = "proved" if v.proved else "NOT proved"
            lines.append(f"{indent}  {_LABELS.get(k, k):<42}{verdict} ({v.method})")
        return "\n".join(lines)


_LABELS = {
    "p49_eq_410": "V of (4.9) equals (4.10)",
    "s_eq_h_plus_qd": "s = h + qd (4.11)",
    "closed_loop_413": "M hdot + C h = w - tau (4.13)",
    "vdot_eq_417": "Vdot equals (4.17) along the closed loop",
    "t_eq_hth_plus_d": "T = H^T H + D (Theorem 2, (4.24))",
}


def verify_lyapunov_identity(model: EulerLagrangeModel) -> LyapunovCheck:
    """Prove the identities of Section 4 symbolically for ``model``.

    Returns
    -------
    LyapunovCheck
        Verdicts for: (4.9) = (4.10); s = h + qd (4.11); M hdot + C h = w - tau (4.13) under
        the plant (3.1); Vdot = (4.17) along the closed loop (4.14); T = H^T H + D.
    """
    t0 = time.perf_counter()
    L = lyapunov_objects(model)
    n = model.n
    q, qd = sp.ImmutableMatrix(model.q), sp.ImmutableMatrix(model.qd)
    M, C = model.M, model.C
    verdicts: dict[str, ZeroVerdict] = {}

    verdicts["p49_eq_410"] = prove_zero(sp.expand(L.V - L.V_410))

    # (4.11): with e = q_d - q, edot = qd_d - qd, the two definitions differ by qd.
    on_traj = dict(zip(L.edot, L.qd_d - qd, strict=True))
    verdicts["s_eq_h_plus_qd"] = _all_zero((L.s - L.h - qd).xreplace(on_traj))

    # (4.13): plant (3.1) gives tau = M qdd + C qd + g - d; hdot = sdot - qdd by (4.11).
    qdd = _vec("qdd", n)
    tau = M * qdd + C * qd + model.g - L.dist
    residual_413 = (M * (L.sdot - qdd) + C * L.h - (L.w - tau)).xreplace(on_traj)
    verdicts["closed_loop_413"] = _all_zero(residual_413)

    # Vdot along the closed loop, by the chain rule in (x, q).
    u = _vec("hdot", n)
    eddot = u - _diag(L.ki) * L.e - _diag(L.kp) * L.edot
    xdot = sp.ImmutableMatrix.vstack(L.e, L.edot, eddot)
    V = sp.expand(L.V)
    vdot = sum(sp.diff(V, xi) * dxi for xi, dxi in zip(L.x, xdot, strict=True))
    vdot += sum(sp.diff(V, qk) * vk for qk, vk in zip(q, qd, strict=True))
    w_closed = M * u + L.alpha * L.h + C * L.h  # (4.14) solved for w
    rhs = L.vdot_417.xreplace(dict(zip(L.w_sym, w_closed, strict=True)))
    verdicts["vdot_eq_417"] = prove_zero(sp.expand(vdot - rhs))

    verdicts["t_eq_hth_plus_d"] = _all_zero(L.T - (L.H.T * L.H + L.D))
    return LyapunovCheck(model=model.name, n=n, verdicts=verdicts,
                         seconds=time.perf_counter() - t0)


def _all_zero(mat: sp.Matrix) -> ZeroVerdict:
    for e in mat:
        v = prove_zero(sp.expand(e))
        if not v:
            return v
    return ZeroVerdict(True, "trig-polynomial reduction", sp.Integer(0))

