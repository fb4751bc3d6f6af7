"""``elgain certify``: Theorems 1 and 2, SDP certificates, exact re-checks, sound peak bounds."""

from __future__ import annotations

import argparse
import math
from typing import Any

from ..errors import ValidationError
from ..gains import as_gains
from ..parsing import number, numbers
from ._common import Output, add_json_flag, add_locked_joints_flag, model_from_args

ORDER = 20
EXAMPLE = ("elgain certify --kp 15,15 --ki 15,15 --alpha0 2 --alpha1 32 --model paper_2dof "
           "--w-bound 20")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "certify",
        help="certify PID gains: lambda_min(T), the paper's measure, LMIs, exact re-checks",
        description=(
            "Certify diagonal gains K_P, K_I and alpha = alpha0 + alpha1 of the PID law (4.2). "
            "From the gains alone: lambda_min(T) of Theorem 2 (per-joint 3x3 blocks), the "
            "paper's measure sqrt(1/(alpha1 lambda_min(T))) (Table 1's last row) and L_inf gain "
            "(4.22) -- the paper's quantities, which bound gamma of Theorem 2, not ||x||_inf --, "
            "eta (4.20) and Theorem 1's conditions; SDP versions with cvxpy + Clarabel: (a) "
            "lambda_min(T) as max t s.t. T - tI >= 0, (b) the decay rate of the dissipation "
            "inequality (4.24) as an LMI in (x, w); and an exact rational re-check (LDL^T) of "
            "every margin. With --model or --inertia also (c) P(M) > 0 over the inertia range "
            "and sound bounds on ||x||_inf (level set of V, and invariant ellipsoids by SDP), "
            "printed for --w-bound W = sup_t |w(t)|_2. Exit code 3 when a certificate does not "
            "hold (an SDP not solved to 'optimal', a failed exact proof, uncertified inertia "
            "bounds with --w-bound, or a bound above --x-max)."
        ),
    )
    p.add_argument("--kp", required=True, metavar="LIST", help="diagonal of K_P, e.g. 15,15")
    p.add_argument("--ki", required=True, metavar="LIST", help="diagonal of K_I, e.g. 15,15")
    p.add_argument("--alpha0", required=True, metavar="A0", help="alpha0 > 0 (Theorem 2)")
    p.add_argument("--alpha1", required=True, metavar="A1", help="alpha1 > 0 (Theorem 2)")
    p.add_argument("--model", metavar="NAME_OR_FILE",
                   help="model for the inertia bounds m_*, m^* (3.3) and vertices (built-in "
                        "name, .toml or .urdf)")
    p.add_argument("--inertia", metavar="LO,HI",
                   help="inertia bounds m_lo,m_hi given directly (taken as proved)")
    p.add_argument("--w-bound", metavar="W",
                   help="bound on sup_t |w(t)|_2 (w of (4.3)) for the sound ||x||_inf bounds")
    p.add_argument("--x-max", metavar="X",
                   help="require the sound ||x||_inf bound for --w-bound to be <= X (else exit 3)")
    p.add_argument("--no-sdp", action="store_true",
                   help="skip the SDPs (eigenvalues, exact re-checks and level-set bound only)")
    add_locked_joints_flag(p)
    add_json_flag(p)
    p.set_defaults(run=run)


def _fmt(x: Any, digits: int = 6) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "inf"
    return f"{x:.{digits}g}"


def run(args: argparse.Namespace) -> Output:
    from ..certify.certificate import certify  # the stage loads when the command runs

    # the numbers here; signs, lengths and (4.2) as every stage checks them (as_gains)
    gains = as_gains((numbers(args.kp, "--kp"), numbers(args.ki, "--ki"),
                      number(args.alpha0, "--alpha0"), number(args.alpha1, "--alpha1")))
    inertia = None
    if args.inertia is not None:
        inertia = numbers(args.inertia, "--inertia", n=2, check="positive")
    W = None if args.w_bound is None else number(args.w_bound, "--w-bound", "nonnegative")
    x_max = None if args.x_max is None else number(args.x_max, "--x-max", "positive")
    if x_max is not None and W is None:
        raise ValidationError("--x-max", "to be used together with --w-bound", args.x_max)
    if W is not None and args.model is None and inertia is None:
        raise ValidationError("--w-bound", "--model or --inertia as well (the sound bound "
                              "needs inertia bounds m_lo, m_hi)", args.w_bound)
    model = None if args.model is None else model_from_args(args)
    cert = certify(gains, model, inertia_bounds=inertia, sdp=not args.no_sdp,
                   peak_sdp=not args.no_sdp)
    data = cert.to_dict()
    problems = cert.failures()
    if W is not None:
        xb = cert.x_bound(W)
        data["x_bound"] = xb
        if not xb["sound"]:
            problems.append("no sound ||x||_inf bound (inertia bounds not certified or a proof "
                            "failed)")
        elif x_max is not None and xb["x_inf"] > x_max:
            problems.append(f"sound ||x||_inf bound {xb['x_inf']:.6g} exceeds --x-max "
                            f"{x_max:.6g} for W = {W:.6g}")
    data["holds"] = not problems
    data["failures"] = problems
    return Output(data=data, text=_text(cert, data, W), exit_code=3 if problems else 0,
                  message=("certificate does not hold: " + "; ".join(problems)) if problems
                  else "")


def _text(cert, data: dict[str, Any], W: float | None) -> str:
    g = cert.gains
    lo, hi = cert.lambda_min_T_interval
    lines = [
        f"Gains: K_P = diag({', '.join(_fmt(v) for v in g.kp)}), "
        f"K_I = diag({', '.join(_fmt(v) for v in g.ki)}), alpha0 = {_fmt(g.alpha0)}, "
        f"alpha1 = {_fmt(g.alpha1)} (alpha = {_fmt(g.alpha)}), n = {cert.n}",
        f"Theorem 1 (disturbance ISS): {'holds' if cert.iss else 'FAILS'}; "
        f"eta (4.20) = {_fmt(cert.eta)}",
        f"Theorem 2: lambda_min(T) = {cert.lambda_min_T:.10g}, proved exactly in "
        f"[{lo:.12g}, {hi:.12g}]",
        f"  paper's measure sqrt(1/(alpha1 lambda_min(T))) = {cert.paper_measure:.4f}  "
        "(the paper's Table 1 quantity)",
        f"  paper's L_inf gain (4.22) = {cert.linf_gain:.4f}  "
        "(bounds ||gamma||_inf/||w||_inf, not ||x||_inf)",
    ]
    lmi = cert.lmi
    if lmi is not None:
        d = lmi["dissipation"]
        lines += [
            "SDP certificates (cvxpy + Clarabel; only 'optimal' counts):",
            f"  (a) max t: T - tI >= 0          t = {_fmt(lmi['lambda'], 10)}  "
            f"[{lmi['status']}]  exact: >= {_fmt(lmi['certified_lower'], 10)}",
            f"  (b) dissipation LMI of (4.24)   rho = {_fmt(d['rho'], 10)}  [{d['status']}]  "
            f"exact: >= {_fmt(d['certified_lower'], 10)}; measure with rho "
            f"{_fmt(d['measure'], 4)}",
        ]
        if lmi["inertia"] is not None:
            c = lmi["inertia"]
            lines.append(f"  (c) P(M) > 0 over the range     min lambda = {_fmt(c['lambda'], 10)}"
                         f"  [{c['status']}]  exact: >= {_fmt(c['certified_lower'], 10)} "
                         f"({c['method']})")
    n_ok = sum(e.verified for e in cert.exact)
    lines.append(f"Exact re-check (rational LDL^T): {n_ok}/{len(cert.exact)} proofs succeeded; "
                 f"exact_verified = {str(cert.exact_verified).lower()}")
    if cert.inertia is not None:
        inert = cert.inertia
        lines.append(f"Inertia bounds: m_lo = {_fmt(inert.m_lo, 10)}, m_hi = {_fmt(inert.m_hi, 10)}"
                     f" ({'certified' if inert.certified else 'NOT certified'}; {inert.source})")
    if W is not None and "x_bound" in data:
        xb = data["x_bound"]
        lines.append(f"Sound ||x||_inf bounds for sup_t |w(t)|_2 <= {_fmt(W)} "
                     "(zero initial state):")
        lines.append(f"  {'method':<10} {'||eps||':>11} {'||e||':>11} {'||edot||':>11} "
                     f"{'||x||':>11}  sound")
        for key, label in (("level_set", "level set"), ("sdp", "SDP")):
            m = xb.get(key)
            if m is None:
                continue
            lines.append(f"  {label:<10} {_fmt(m['eps_inf']):>11} {_fmt(m['e_inf']):>11} "
                         f"{_fmt(m['edot_inf']):>11} {_fmt(m['x_inf']):>11}  "
                         f"{'yes' if m['sound'] else 'NO'}")
        pap = xb["paper"]
        lines.append(f"  the paper's gamma bound (4.22) * W = {_fmt(pap['gamma_bound'])} "
                     "(bounds gamma of Theorem 2, not ||x||_inf)")
    lines.append("Result: " + ("certificate holds" if data["holds"] else
                               "certificate does NOT hold: " + "; ".join(data["failures"])))
    return "\n".join(lines)
