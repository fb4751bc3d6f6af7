"""``elgain reproduce-paper``: the paper's Table 1, Table 2 and Figures 3-8, computed."""

from __future__ import annotations

import argparse
import json
import sys

from ..errors import ValidationError
from ..parsing import whole
from ._common import Output, add_json_flag, jsonable, output_directory

ORDER = 40
EXAMPLE = "elgain reproduce-paper --out paper"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce-paper",
        help="recompute the paper's Tables 1 and 2 (and Figures 3-8) by simulation",
        description=(
            "Reproduce Section 5 of the paper on its nonlinear 2-DOF model: the proposed "
            "model-free PID with K_P = K_I = 15 I, alpha0 = 2 and alpha1 = 4, 8, 16, 32 over "
            "16 s at a 1 ms controller period (zero-order hold, zero initial state), with "
            "velocity noise n ~ N(0, 5e-3) read as a variance (std 0.0707) seen only by the "
            "controller, and a disturbance of our choice, d(t) = (0.5 sin t, 0.5 sin 2t) N m "
            "(Figure 2's is not given in the paper). Table 1: ||x||_inf of the true state "
            "x = (eps, e, edot) and the paper's measure sqrt(1/(alpha1 lambda_min(T))). "
            "Table 2: the proposed law (alpha1 = 32) against PID + computed torque with the "
            "nominal model of Section 5.2, whose w_c is searched so that its ||x||_inf matches "
            "(the smallest such w_c); ||Delta tau||_inf is the change of torque over one period. "
            "Every number is computed here and printed beside the paper's (labelled). The runs "
            "are repeated over --seeds noise seeds to show the spread. --out DIR writes "
            "Figures 3-8 as PNG and the result as JSON."
        ),
    )
    p.add_argument("--out", metavar="DIR", help="write fig3..fig8 PNGs and reproduction.json")
    p.add_argument("--seeds", default="10", metavar="N",
                   help="noise seeds 0..N-1 for the spread (default 10; 0 skips)")
    p.add_argument("--seed", default="0", metavar="K",
                   help="noise seed of the reported tables and figures (default 0)")
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> Output:
    from ..simulate.reproduce import PaperScenario, reproduce_paper  # loads when it runs

    seeds = whole(args.seeds, "--seeds")
    scenario = PaperScenario(seed=whole(args.seed, "--seed"))
    out = output_directory(args.out)
    rep = reproduce_paper(scenario, seeds=seeds,
                          progress=lambda msg: print(f"reproduce-paper: {msg}",
                                                     file=sys.stderr, flush=True))
    data = rep.to_dict()
    text = rep.summary()
    if out is not None:
        from ..outputs.plots import paper_figures  # matplotlib loads only for --out

        files = [str(f) for f in paper_figures(rep.runs, rep.conventional, out,
                                               rep.search.omega_c)]
        path = out / "reproduction.json"
        try:
            path.write_text(json.dumps(jsonable(data), indent=2))
        except OSError as exc:
            raise ValidationError("--out", "a writable directory", args.out,
                                  hint=str(exc)) from exc
        files.append(str(path))
        data["files"] = files
        text += "\n\nwrote: " + ", ".join(files)
    checks = rep.checks
    failed = [k for k, v in checks.items() if isinstance(v, bool) and not v]
    if not checks["sound_bounds_held_in_every_run"]:
        return Output(data, text, 3, "a sound bound was violated in simulation (a bug in a "
                      "bound or in the simulation)")
    return Output(data, text, 0, ("checks not met: " + ", ".join(failed)) if failed else "")
