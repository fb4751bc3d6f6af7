"""``elgain certify``: the closed-loop certificate first, then Theorems 1 and 2, SDP
certificates, exact re-checks and the peak bounds conditional on w being external."""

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
        help="certify PID gains: closed-loop certificate, lambda_min(T), LMIs, exact re-checks",
        description=(
            "Certify diagonal gains K_P, K_I and alpha = alpha0 + alpha1 of the PID law (4.2). "
            "First, with --model, the closed-loop certificate of the nonlinear loop: 'proved' "
            "with a priori bounds on ||eps||, ||e||, ||edot||, ||tau|| for every run of the "
            "reference (--reference; default the paper's for paper_2dof, regulation anywhere "
            "in the joint ranges otherwise) and every disturbance with |d|_2 <= "
            "--disturbance-bound, 'not_proved' naming the inequality that failed, or "
            "'disproved' with a configuration q* where regulation is unstable. Then, from the "
            "gains alone (conditional on w of (4.3) being external, which it is not): "
            "lambda_min(T) of Theorem 2 (per-joint 3x3 blocks), the "
            "paper's measure sqrt(1/(alpha1 lambda_min(T))) (Table 1's last row) and L_inf gain "
            "(4.22) -- the paper's quantities, which bound gamma of Theorem 2, not ||x||_inf --, "
            "eta (4.20) and Theorem 1's conditions; SDP versions with cvxpy + Clarabel: (a) "
            "lambda_min(T) as max t s.t. T - tI >= 0, (b) the decay rate of the dissipation "
            "inequality (4.24) as an LMI in (x, w); and an exact rational re-check (LDL^T) of "
            "every margin. With --model or --inertia also (c) P(M) > 0 over the inertia range "
            "and sound bounds on ||x||_inf (level set of V, and invariant ellipsoids by SDP), "
            "printed for --w-bound W = sup_t |w(t)|_2. Exit code 3 when a certificate does not "
            "hold (the closed loop not proved -- or not computed, without --model --, an SDP "
            "not solved to 'optimal', a failed exact proof, uncertified inertia bounds with "
            "--w-bound, or a bound above --x-max)."
        ),
        epilog="example: elgain certify --kp 15,15 --ki 15,15 --alpha0 2 --alpha1 32 "
               "--model paper_2dof --disturbance-bound 0.7072 --dt 0.001",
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
    p.add_argument("--reference", nargs="+", metavar="EXPR",
                   help="closed loop: 'paper', 'regulation' or one expression in t per joint "
                        "(default: paper for paper_2dof, regulation anywhere in the ranges "
                        "otherwise)")
    p.add_argument("--horizon", metavar="SECONDS",
                   help="closed loop: length of the runs covered, for expression references "
                        "and for the noise bound's union bound (default 16)")
    p.add_argument("--disturbance-bound", default="0", metavar="D",
                   help="closed loop: every disturbance with sup_t |d(t)|_2 <= D (default 0)")
    p.add_argument("--dt", metavar="SECONDS",
                   help="closed loop: controller period (zero-order hold); default the "
                        "continuous law")
    p.add_argument("--noise-std", default="0", metavar="S",
                   help="closed loop: velocity noise std per sample (Gaussian), bounded with "
                        "probability --noise-confidence over --horizon (needs --dt)")
    p.add_argument("--noise-confidence", default="0.99", metavar="P",
                   help="probability with which the noise bound holds (default 0.99)")
    p.add_argument("--no-sdp", action="store_true",
                   help="skip the SDPs (eigenvalues, exact re-checks and level-set bound only)")
    add_locked_joints_flag(p)
    add_json_flag(p)
    p.set_defaults(run=run)


def _scenario(args: argparse.Namespace, model: Any) -> dict[str, Any]:
    """The closed-loop certificate's reference, disturbance bound, period and noise bound."""
    from ..certify.closed_loop import gaussian_noise_bound

    D = number(args.disturbance_bound, "--disturbance-bound", "nonnegative")
    dt = None if args.dt is None else number(args.dt, "--dt", "positive")
    horizon = 16.0 if args.horizon is None else number(args.horizon, "--horizon", "positive")
    std = number(args.noise_std, "--noise-std", "nonnegative")
    conf = number(args.noise_confidence, "--noise-confidence", "positive")
    if conf >= 1:
        raise ValidationError("--noise-confidence", "a probability in (0, 1)",
                              args.noise_confidence)
    noise = None
    if std > 0:
        if dt is None:
            raise ValidationError("--noise-std", "--dt as well (noise is drawn per sample)",
                                  args.noise_std)
        n = 0 if model is None else model.n
        noise = gaussian_noise_bound(std, joints=max(n, 1), samples=round(horizon / dt),
                                     confidence=conf)
    reference = None
    if args.reference is not None:
        words = args.reference
        if words == ["regulation"]:
            reference = "regulation"
        else:
            from ..simulate.signals import make_reference

            reference = make_reference("paper" if words == ["paper"] else words,
                                       None if model is None else model.n, "--reference")
    return {"reference": reference, "disturbance_bound": D, "dt": dt, "noise": noise,
            "horizon": horizon}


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
    scenario = _scenario(args, model)
    cert = certify(gains, model, inertia_bounds=inertia, sdp=not args.no_sdp,
                   peak_sdp=not args.no_sdp, inertia_certified=inertia is not None, **scenario)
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


def _closed_loop_lines(cert) -> list[str]:
    cl = cert.closed_loop
    if cl is None:
        return ["Closed loop: NOT COMPUTED (give --model): nothing below says the loop stays "
                "bounded"]
    lines = ["Closed loop: " + cl.summary().split("closed loop: ", 1)[-1]]
    a = cl.assumptions
    ref = a.get("reference", {})
    lines.append(f"  for: {ref.get('method', '')}; |d|_2 <= {_fmt(a.get('disturbance_bound'))}; "
                 f"dt = {_fmt(a.get('dt'))}; noise: {a.get('noise', {}).get('description')}")
    if cl.bounds is not None:
        b = cl.bounds
        lines.append("  a priori bounds (every run of this class): "
                     f"||eps||_inf <= {_fmt(max(b.eps), 4)}, ||e||_inf <= {_fmt(max(b.e), 4)}, "
                     f"||edot||_inf <= {_fmt(max(b.edot), 4)}, ||x||_inf <= {_fmt(b.x_inf, 4)}, "
                     f"||tau||_inf <= {_fmt(max(b.tau), 4)}")
    return lines


def _text(cert, data: dict[str, Any], W: float | None) -> str:
    g = cert.gains
    lo, hi = cert.lambda_min_T_interval
    lines = [
        *_closed_loop_lines(cert),
        f"Gains: K_P = diag({', '.join(_fmt(v) for v in g.kp)}), "
        f"K_I = diag({', '.join(_fmt(v) for v in g.ki)}), alpha0 = {_fmt(g.alpha0)}, "
        f"alpha1 = {_fmt(g.alpha1)} (alpha = {_fmt(g.alpha)}), n = {cert.n}",
        "Conditional on w of (4.3) being external (it contains the error, so these are not "
        "stability):",
        f"Theorem 1 (disturbance ISS if w external): "
        f"{'conditions hold' if cert.iss_if_w_external else 'conditions FAIL'}; "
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
                     "(zero initial state; conditional on w being external):")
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
