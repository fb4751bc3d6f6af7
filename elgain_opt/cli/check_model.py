"""``elgain check-model``: properties (ii)-(iv) of Section 3 and the Lyapunov identity."""

from __future__ import annotations

import argparse

from ..parsing import whole
from ._common import Output, add_json_flag, add_locked_joints_flag, model_from_args

ORDER = 10
EXAMPLE = "elgain check-model paper_2dof"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check-model",
        help="check a model's properties (3.3)-(3.5), Mdot = C + C^T and the Lyapunov identity",
        description=(
            "Load a model (built-in name such as paper_2dof or paper_2dof_nominal, a TOML model "
            "file, or a URDF) and check the properties the method relies on: M symmetric and "
            "positive definite, inertia bounds m_* and m^* (3.3), the Coriolis bound c^* (3.4), "
            "the gravity bound g^* (3.5), Mdot = C + C^T (property (iv)), and the identities of "
            "Section 4 (V of (4.9) = (4.10), Vdot = (4.17) along the closed loop, T = H^T H + D) "
            "proved symbolically. Each bound says whether it is certified or only estimated by "
            "sampling. Exit code 3 when a property fails."
        ),
    )
    p.add_argument("model", metavar="NAME_OR_FILE",
                   help="built-in name (paper_2dof, paper_2dof_nominal), .toml or .urdf file")
    p.add_argument("--no-lyapunov", action="store_true",
                   help="skip the symbolic Lyapunov identity (faster for large models)")
    p.add_argument("--samples", default="2000", metavar="K",
                   help="sample count for the estimates printed beside bounds (default 2000)")
    p.add_argument("--seed", default="0", metavar="K", help="sampling seed (default 0)")
    add_locked_joints_flag(p)
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> Output:
    from ..model.properties import check  # the stage (SymPy) loads when the command runs

    samples, seed = whole(args.samples, "--samples", 1), whole(args.seed, "--seed")
    model = model_from_args(args)
    report = check(model, lyapunov=not args.no_lyapunov, samples=samples, seed=seed)
    failed = [name for name, ok in (
        ("M symmetric", report.symmetric),
        ("Mdot = C + C^T", report.skew_symmetric),
        ("M positive definite", report.positive_definite is not False),
        ("Lyapunov identity", report.lyapunov is None or report.lyapunov.holds),
    ) if not ok]
    return Output(
        data=report.to_dict(), text=report.summary(),
        exit_code=3 if failed else 0,
        message=f"property fails: {', '.join(failed)}" if failed else "",
    )
