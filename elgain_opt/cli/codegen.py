"""``elgain codegen``: C99 sources of the dynamics and the sampled PID, compiled and checked."""

from __future__ import annotations

import argparse

from ..gains import as_gains
from ..parsing import number, whole
from ._common import Output, add_json_flag, add_locked_joints_flag, model_from_args

ORDER = 60
EXAMPLE = "elgain codegen paper_2dof --gains 15,15,2,32 --dt 0.001 --out c"

GAINS_HELP = (
    "bake controller gains into the generated pid_step, validated as 'elgain certify' "
    "validates them (positive, K_P^2 > 2 K_I). Either comma-separated numbers: four, "
    "KP,KI,ALPHA0,ALPHA1 (the same K_P and K_I on every joint, alpha = alpha0 + alpha1), e.g. "
    "--gains 15,15,2,32, or one K_P and K_I per joint, kp1,..,kpn,ki1,..,kin,ALPHA0,ALPHA1, "
    "e.g. --gains 15,20,15,15,2,32; or a file: gains.json or gains.yaml written by 'elgain "
    "design --out DIR', design.json, or the output of 'elgain design --json' or 'elgain "
    "certify --json'. Without --gains, kp, ki and alpha are arguments of the generated pid_step."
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
    p.add_argument("--gains", metavar="KP,KI,ALPHA0,ALPHA1|FILE", help=GAINS_HELP)
    p.add_argument("--dt", metavar="SECONDS",
                   help="bake the controller period into pid_step; without it dt is an argument")
    p.add_argument("--parametric", action="store_true",
                   help="keep the physical parameters as an input vector p of every function")
    p.add_argument("--no-verify", action="store_true",
                   help="only write the sources (no compilation or check)")
    p.add_argument("--states", default="8", metavar="K",
                   help="random states per function in the check (default 8)")
    p.add_argument("--seed", default="0", metavar="K",
                   help="seed of the check's states (default 0)")
    add_locked_joints_flag(p)
    add_json_flag(p)
    p.set_defaults(run=run, gain_source="--gains")


def run(args: argparse.Namespace) -> Output:
    from ..numeric.c_code import codegen  # the stage (CasADi) loads when the command runs

    states, seed = whole(args.states, "--states", 1), whole(args.seed, "--seed")
    dt = None if args.dt is None else number(args.dt, "--dt", "positive")
    model = model_from_args(args)
    gains = None if args.gains is None else as_gains(args.gains, n=model.n, field="--gains")
    result = codegen(model, args.out, gains=gains, dt=dt, parametric=args.parametric,
                     verify=not args.no_verify, states=states, seed=seed)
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
