"""``elgain codegen``: C99 sources of the dynamics and the sampled PID, compiled and checked."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..errors import ValidationError
from ._common import Output, add_json_flag, add_locked_joints_flag, float_list, model_from_args

ORDER = 60

GAINS_HELP = (
    "bake controller gains into the generated pid_step. Either four comma-separated numbers "
    "KP,KI,ALPHA0,ALPHA1 (the same K_P and K_I on every joint, alpha = alpha0 + alpha1), e.g. "
    "--gains 15,15,2,32; or the path of a JSON file with keys kp, ki (a number or one per "
    "joint) and alpha0, alpha1 (or alpha), such as the output of 'elgain design --json'. "
    "Without --gains, kp, ki and alpha are arguments of the generated pid_step."
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "codegen",
        help="generate C99 code of the dynamics and the PID controller step, compile and check",
        description=(
            "Generate self-contained C99 sources for embedding: the inertia matrix M(q), C(q, qd), "
            "g(q), forward dynamics (3.1), inverse dynamics, the closed-loop right-hand side "
            "under the model-free PID (4.1)-(4.2), and one sampled controller step "
            "(tau = alpha (K_I eps + K_P e + edot), eps_next = eps + dt e). Writes PREFIX.h "
            "(documented signatures), PREFIX.c (compile this one; it includes PREFIX_casadi.c), "
            "PREFIX_casadi.c/.h (CasADi-generated, CasADi's own calling convention), "
            "example_main.c and a Makefile into --out; no generated function allocates memory. "
            "When a C compiler is present the sources are compiled with "
            "'gcc -std=c99 -Wall -Wextra -Werror -O2', the example is run, and every function is "
            "loaded back and compared with the SymPy model (40-digit arithmetic) at random "
            "states; the largest relative error is reported (it must be below 1e-12)."
        ),
    )
    p.add_argument("model", metavar="NAME_OR_FILE",
                   help="built-in name (paper_2dof, paper_2dof_nominal), .toml or .urdf file")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created if missing)")
    p.add_argument("--gains", metavar="KP,KI,ALPHA0,ALPHA1|FILE.json", help=GAINS_HELP)
    p.add_argument("--dt", type=float, metavar="SECONDS",
                   help="bake the controller period into pid_step; without it dt is an argument")
    p.add_argument("--parametric", action="store_true",
                   help="keep the physical parameters as an input vector p of every function")
    p.add_argument("--no-verify", action="store_true",
                   help="only write the sources (no compilation or check)")
    p.add_argument("--states", type=int, default=8,
                   help="random states per function in the check (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the check's states (default 0)")
    add_locked_joints_flag(p)
    add_json_flag(p)
    p.set_defaults(run=run)


def parse_gains(text: str | None) -> Any:
    """``--gains``: four numbers KP,KI,ALPHA0,ALPHA1 or a JSON file; returns (kp, ki, alpha)."""
    if text is None:
        return None
    path = Path(text)
    if text.lower().endswith(".json") or path.is_file():
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise ValidationError("--gains", "a readable JSON gains file", text,
                                  hint=exc.strerror or str(exc)) from None
        except json.JSONDecodeError as exc:
            raise ValidationError("--gains", "a JSON file", text, hint=str(exc)) from None
        if not isinstance(data, dict) or "kp" not in data or "ki" not in data:
            raise ValidationError("--gains", "a JSON object with kp, ki, alpha0, alpha1", text)
        if "alpha" in data:
            alpha = data["alpha"]
        elif "alpha0" in data and "alpha1" in data:
            try:
                alpha = float(data["alpha0"]) + float(data["alpha1"])
            except (TypeError, ValueError):
                raise ValidationError("--gains", "numbers alpha0, alpha1",
                                      [data["alpha0"], data["alpha1"]]) from None
        else:
            raise ValidationError("--gains", "alpha0 and alpha1 (or alpha) in the JSON file",
                                  sorted(data))
        return (data["kp"], data["ki"], alpha)
    kp, ki, a0, a1 = float_list(text, "--gains", n=4)
    return (kp, ki, a0 + a1)


def run(args: argparse.Namespace) -> Output:
    from ..numeric.c_code import codegen

    if args.states < 1:
        raise ValidationError("--states", "a positive integer", args.states)
    gains = parse_gains(args.gains)
    model = model_from_args(args)
    result = codegen(model, args.out, gains=gains, dt=args.dt, parametric=args.parametric,
                     verify=not args.no_verify, states=args.states, seed=args.seed)
    data = result.to_dict()
    data["model"] = model.name
    data["n"] = model.n
    lines = [f"wrote {len(result.files)} files to {result.out_dir}: {', '.join(result.files)}",
             f"build: (cd {result.out_dir} && {result.build_command})"]
    lines += [f"  {f.signature()}" for f in result.functions]
    exit_code, message = 0, ""
    if not args.no_verify:
        lines.append(f"compiled: {result.compiled}; example ran: {result.example_ran}")
        lines.append(f"max relative error vs SymPy ({result.verified_against}, "
                     f"{result.states_checked} states per function): {result.max_error:.3g} "
                     f"(tolerance {result.tolerance:g})")
        lines += [f"note: {n}" for n in result.notes]
        if any(n.startswith("compile failed") for n in result.notes):
            exit_code = 1
            message = "the generated C did not compile; this is a bug, please report it"
        elif not result.verified:
            exit_code = 1
            message = (f"generated code differs from the model by {result.max_error:.3g} "
                       f"(> {result.tolerance:g}); this is a bug, please report it")
        elif result.compiled and not result.example_ran:
            exit_code = 1
            message = "example_main failed to run"
    return Output(data=data, text="\n".join(lines), exit_code=exit_code, message=message)
